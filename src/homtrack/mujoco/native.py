"""The MuJoCo tracking controller as generated C: a ctypes call, and MuJoCo's control callback
with no Python in the loop.

:func:`tracking_export` is :func:`homtrack.mujoco.control.generalized_force` (Corollary 2, eq.
``lie_group_tracking_control``, through Remark 1, eq. ``feedback_transformation``, with MuJoCo's
own ``M(q)`` and bias forces) as a :class:`homtrack.codegen.exports.Export`: the reference is
baked in by tracing, the gains (``I``, ``I^-1``, ``D`` and the navigation function's gains) are
run-time inputs, and the call is guarded like every export (status codes in
:mod:`homtrack.codegen.exports`; a refused call returns the last good force).

``TrackingController(..., backend="c")`` calls it through :mod:`homtrack.codegen.native`.
:class:`NativeCallback` compiles it with a small C shim into one shared library linked against
the wheel's ``libmujoco`` and installs the shim as ``mjcb_control``: the MuJoCo bindings accept a
ctypes function pointer there and hand MuJoCo the raw C address (``GetCFuncPtr`` in the
bindings' ``callbacks.cc``), so ``mj_step`` runs the controller at every integrator stage without
entering Python. The shim keeps no per-call state: the held output is ``d->qfrc_applied`` itself
(the last force it wrote), the work array is on the stack and the gains are read-only while it
is installed, so threads stepping their own ``MjData`` may share it (:func:`rollout`).
``mjcb_control`` is one process-global pointer: one controller's callback at a time.
"""

from __future__ import annotations

import contextlib
import ctypes
import pathlib
import threading
from typing import Any, Iterator

import jax.numpy as jnp
import numpy as np

from homtrack.codegen import build, exports
from homtrack.codegen.emit import Port
from homtrack.codegen.exports import Export

__all__ = ["tracking_export", "tracking_gains", "CBackend", "NativeCallback", "rollout"]

OK = exports.OK


def _quaternion_slices(lay) -> list[int]:
    """The first ``qpos`` index of each quaternion (free and ball joints)."""
    return [a + 3 if k == "free" else a for k, a in zip(lay.kinds, lay.qposadr) if k in ("free", "ball")]


def _identity_qpos(lay) -> np.ndarray:
    q = np.zeros(lay.nq)
    q[_quaternion_slices(lay)] = 1.0
    return q


def tracking_export(controller: Any, prefix: str | None = None) -> Export:
    """The per-step force of a :class:`~homtrack.mujoco.TrackingController` as an export.

    ``int <prefix>(state, t, measurement, M, bias, gains, qfrc, new_state, work)``:

    * ``state (nv)``: the last good force (N m, N), returned on a refused call; start with zeros;
    * ``t (1)``: time (s); ``measurement (nq + nv)``: ``[qpos, qvel]`` (unit quaternions to
      :data:`homtrack.core.validation.UNIT_TOL`, then normalised, as the JAX path does);
    * ``M (nv x nv)``: the dense mass matrix (``mj_fullM``); ``bias (nv)``: ``qfrc_bias -
      qfrc_passive``;
    * ``gains``: ``[I (nv x nv), I^-1 (nv x nv), D (nv x nv), the navigation function's gains]``
      (:func:`tracking_gains`); ``I`` and ``D`` SPD, ``I I^-1 = 1`` to 1e-9, the navigation gains
      positive, else status 3.

    Output ``qfrc = M a + bias`` with ``a = I^-1 (ad*_xi(I xi) + tau)`` and ``tau`` Corollary 2's
    torque (eq. ``lie_group_tracking_control``): Remark 1's feedback transformation.
    """
    from homtrack.core import validation
    from homtrack.mujoco.control import TrackingController, generalized_force

    if not isinstance(controller, TrackingController):
        raise ValueError(f"controller must be a homtrack.mujoco.TrackingController, got {type(controller).__name__}")
    lay, nav, reference = controller.layout, controller.nav, controller.reference
    nq, nv = lay.nq, lay.nv
    quats = _quaternion_slices(lay)
    leaves = exports._nav_leaves(nav)
    nav_size = sum(a.size for _, a in leaves)
    q_identity = _identity_qpos(lay)
    eye = np.eye(nv)
    prefix = prefix or "homtrack_mujoco_" + "_".join(lay.kinds)

    def step(state, t, measurement, M, bias, gains):
        qpos, qvel = measurement[:nq], measurement[nq:]
        M = M.reshape(nv, nv)
        inertia = gains[: nv * nv].reshape(nv, nv)
        inertia_inv = gains[nv * nv : 2 * nv * nv].reshape(nv, nv)
        damping = gains[2 * nv * nv : 3 * nv * nv].reshape(nv, nv)
        nav_t, _ = exports._nav_rebuild(nav, gains[3 * nv * nv :])
        finite = exports._all_finite(state, t, measurement, M, bias, gains)
        safe = exports._safe
        qpos_f = safe(finite, qpos, q_identity)
        # Off the manifold: a quaternion's norm (to_group normalises it, as on the JAX path).
        off = jnp.max(jnp.stack([jnp.abs(jnp.sqrt(qpos_f[s : s + 4] @ qpos_f[s : s + 4]) - 1.0)
                                 for s in quats])) / validation.UNIT_TOL if quats else jnp.zeros(())
        I_f, Iinv_f, D_f = (safe(finite, x, eye) for x in (inertia, inertia_inv, damping))
        nav_arrays = [safe(finite, a, jnp.ones_like(a)) for a in exports._flat_leaves(nav_t)]
        inverse_ok = jnp.max(jnp.abs(I_f @ Iinv_f - eye)) <= 1e-9
        gains_ok = exports._spd_ok(I_f) & exports._spd_ok(D_f) & inverse_ok \
            & exports._nav_gains_ok(nav_t, nav_arrays)
        status = exports._status(finite, off, gains_ok)
        ok = status == OK

        def compute():
            f = generalized_force(lay, nav_t, reference, safe(ok, t[0], 0.0), safe(ok, qpos, q_identity),
                                  safe(ok, qvel, jnp.zeros(nv)), safe(ok, M, eye), safe(ok, bias, jnp.zeros(nv)),
                                  safe(ok, inertia, eye), safe(ok, inertia_inv, eye), safe(ok, damping, eye))
            return [f, f]

        (qfrc, new_state), code = exports._guarded(status, compute, [state, state])
        return qfrc, new_state, code

    nav_doc = ", ".join(f"{n} ({'x'.join(map(str, a.shape)) or 'scalar'})" for n, a in leaves)
    inputs = (
        Port("state", (nv,), "[last force]: the last good qfrc, returned on a refused call; start with zeros"),
        Port("t", (1,), "time (s), the reference's argument"),
        Port("measurement", (nq + nv,), f"[qpos ({nq}), qvel ({nv})]: MuJoCo's state (quaternions w, x, y, z)"),
        Port("M", (nv, nv), "the dense mass matrix at qpos (mj_fullM)"),
        Port("bias", (nv,), "qfrc_bias - qfrc_passive (N m, N)"),
        Port("gains", (3 * nv * nv + nav_size,), f"[I ({nv}x{nv}), I^-1 ({nv}x{nv}), D ({nv}x{nv}), {nav_doc}]: "
                                                 f"SPD design metric, its inverse, SPD damping and "
                                                 f"{type(nav).__name__}'s gains"),
    )
    outputs = (Port("qfrc", (nv,), "the generalised force for qfrc_applied (N m, N)"),
               Port("new_state", (nv,), "the state after this call (a different array from state)"))
    example = (np.zeros(nv), np.zeros(1), np.concatenate([q_identity, np.zeros(nv)]), eye, np.zeros(nv),
               tracking_gains(controller))
    return Export(prefix, f"Corollary 2 through Remark 1 on the MuJoCo joint group {lay.group!r}: the generalised "
                          "force, eq. (lie_group_tracking_control) and eq. (feedback_transformation)",
                  step, inputs, outputs, "homtrack.mujoco.control.generalized_force", example)


def tracking_gains(controller: Any) -> np.ndarray:
    """The ``gains`` input of :func:`tracking_export`: ``[I, I^-1, D, nav's gains]`` flat."""
    return np.concatenate([np.asarray(controller.inertia, float).reshape(-1),
                           np.asarray(controller.inertia_inv, float).reshape(-1),
                           np.asarray(controller.damping, float).reshape(-1),
                           *[a.reshape(-1) for _, a in exports._nav_leaves(controller.nav)]])


class CBackend:
    """A controller's export compiled and loaded (``TrackingController(backend="c")``).

    ``__call__(t, qpos (nq), qvel (nv), M (nv, nv), bias (nv)) -> qfrc (nv,)`` and
    :meth:`from_data`; the status of the last call is :attr:`status` (0 ok; a refused call returns
    the last good force). Compiling needs a C compiler (``RuntimeError`` from
    :func:`homtrack.codegen.build.compiler` otherwise)."""

    def __init__(self, controller: Any) -> None:
        from homtrack.codegen import native

        self.export = tracking_export(controller)
        (self.function,) = native.load([self.export])
        self.gains = tracking_gains(controller)
        self.nq, self.nv = controller.layout.nq, controller.layout.nv
        self.function.inputs[0][:] = 0.0  # no good force yet
        self._lock = threading.Lock()  # the native function's buffers are shared
        self.status = OK

    def _run(self) -> np.ndarray:
        # Written into the function's own buffers in place: copying six arrays in costs more
        # than the controller itself. The gains are rewritten too, so nothing written into the
        # buffers by another caller of the function lingers.
        state, gains = self.function.inputs[0], self.function.inputs[5]
        qfrc, new_state = self.function.outputs
        gains[:] = self.gains
        self.status = self.function.call_in_place()
        state[:] = new_state
        return qfrc.copy()

    def __call__(self, t: float, qpos: np.ndarray, qvel: np.ndarray, M: np.ndarray, bias: np.ndarray) -> np.ndarray:
        _, t_in, x, M_in, bias_in, _ = self.function.inputs
        with self._lock:
            t_in[0] = t
            x[: self.nq], x[self.nq :] = qpos, qvel
            M_in[:] = np.ravel(M)
            bias_in[:] = bias
            return self._run()

    def from_data(self, model: Any, data: Any) -> np.ndarray:
        """The force for ``data``'s state: ``M`` by ``mj_fullM``, ``bias = qfrc_bias - qfrc_passive``."""
        import mujoco

        _, t_in, x, M_in, bias_in, _ = self.function.inputs
        with self._lock:
            t_in[0] = data.time
            x[: self.nq], x[self.nq :] = data.qpos, data.qvel
            mujoco.mj_fullM(model, data, M_in.reshape(self.nv, self.nv))
            np.subtract(data.qfrc_bias, data.qfrc_passive, out=bias_in)
            return self._run()


# --- MuJoCo's control callback in C --------------------------------------------------------

def _mujoco_paths() -> tuple[pathlib.Path, pathlib.Path]:
    """``(include directory, libmujoco)`` of the installed wheel: the callback must link the
    very library the bindings loaded, whose global ``mjcb_control`` MuJoCo reads."""
    import mujoco

    root = pathlib.Path(mujoco.__file__).parent
    libs = sorted(root.glob("libmujoco.so*")) + sorted(root.glob("libmujoco*.dylib"))
    if not (root / "include" / "mujoco" / "mujoco.h").exists() or not libs:
        raise RuntimeError(f"the mujoco wheel at {root} has no include/mujoco/mujoco.h or libmujoco: the native "
                           "callback needs both")
    return root / "include", libs[0]


def callback_source(export: Export, nq: int, nv: int) -> str:
    """The C text of ``void <prefix>_mjcb(const mjModel *m, mjData *d)`` around ``export``.

    It reads ``d->time``, ``d->qpos``, ``d->qvel``, the dense ``M`` (``mj_fullM``) and
    ``d->qfrc_bias - d->qfrc_passive``, passes ``d->qfrc_applied`` as the held force, and writes
    the force to ``d->qfrc_applied``. A model of other sizes is left alone and counted as
    refused (status -1)."""
    p = export.prefix
    P = p.upper()
    return f"""/* MuJoCo's control callback around {p}: no Python in the loop. Generated by homtrack. */
#include <mujoco/mujoco.h>
#include "{p}.h"

/* Read-only while installed (set before mjcb_control is): threads may share the callback. */
static {p}_real {p}_cb_gains[{P}_GAINS_SIZE];
/* The last refusal's status and the number of refused calls, for the caller to read. */
static int {p}_cb_last_status;
static long {p}_cb_refused;

void {p}_cb_set_gains(const {p}_real *gains) {{
  int i;
  for (i = 0; i < {P}_GAINS_SIZE; ++i) {p}_cb_gains[i] = gains[i];
}}

long {p}_cb_refused_calls(int *last_status) {{
  *last_status = __atomic_load_n(&{p}_cb_last_status, __ATOMIC_RELAXED);
  return __atomic_load_n(&{p}_cb_refused, __ATOMIC_RELAXED);
}}

void {p}_cb_reset(void) {{
  __atomic_store_n(&{p}_cb_last_status, 0, __ATOMIC_RELAXED);
  __atomic_store_n(&{p}_cb_refused, 0L, __ATOMIC_RELAXED);
}}

static void {p}_refused(int status) {{
  __atomic_store_n(&{p}_cb_last_status, status, __ATOMIC_RELAXED);
  __atomic_fetch_add(&{p}_cb_refused, 1L, __ATOMIC_RELAXED);
}}

void {p}_mjcb(const mjModel *m, mjData *d) {{
  /* Everything on the stack: one call per thread, no shared mutable state. */
  {p}_real t[1], x[{nq + nv}], M[{nv * nv}], bias[{nv}], held[{nv}], qfrc[{nv}], next[{nv}];
  {p}_real work[{P}_WORK_SIZE];
  int i, status;
  if (m->nq != {nq} || m->nv != {nv}) {{
    {p}_refused(-1);
    return;
  }}
  t[0] = d->time;
  for (i = 0; i < {nq}; ++i) x[i] = d->qpos[i];
  for (i = 0; i < {nv}; ++i) {{
    x[{nq} + i] = d->qvel[i];
    bias[i] = d->qfrc_bias[i] - d->qfrc_passive[i];
    held[i] = d->qfrc_applied[i];
  }}
  mj_fullM(m, d, M);
  status = {p}(held, t, x, M, bias, {p}_cb_gains, qfrc, next, work);
  for (i = 0; i < {nv}; ++i) d->qfrc_applied[i] = qfrc[i];
  if (status != 0) {p}_refused(status);
}}
"""


_CALLBACK = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p)


class NativeCallback:
    """A :class:`~homtrack.mujoco.TrackingController`'s force as MuJoCo's ``mjcb_control`` in C.

    The generated function and the shim (:func:`callback_source`) are compiled into one shared
    library linked against the wheel's ``libmujoco`` (cached; needs a C compiler). Use
    :meth:`installed` (a context manager that restores the previous callback) around
    ``mj_step`` calls; :attr:`refused` counts refused calls since it was installed."""

    def __init__(self, controller: Any) -> None:
        from homtrack.mujoco.control import TrackingController

        if not isinstance(controller, TrackingController):
            raise ValueError(f"controller must be a homtrack.mujoco.TrackingController, got "
                             f"{type(controller).__name__}")
        self.controller = controller
        self.export = tracking_export(controller)
        lay = controller.layout
        function = build.casadi_function(self.export)
        header, source = build.c_source(self.export, function)
        p = self.export.prefix
        include, lib = _mujoco_paths()
        texts = {f"{p}.h": header, f"{p}.c": source, f"{p}_mjcb.c": callback_source(self.export, lay.nq, lay.nv)}
        # -isystem: MuJoCo's headers are not -pedantic clean; --no-as-needed keeps the link to
        # the very libmujoco the bindings use (its mjcb_control is the one MuJoCo reads);
        # -Bsymbolic: the shim calls this library's own function, even where another loaded
        # controller's library exports the same name (the prefix names the joints, not the reference).
        flags = ("-isystem", str(include), "-Wl,-Bsymbolic", "-Wl,--no-as-needed", str(lib),
                 f"-Wl,-rpath,{lib.parent}")
        self.path = build.shared_library(texts, flags)
        self._lib = lib = ctypes.CDLL(str(self.path))
        # getattr, not lib[name]: indexing makes a fresh function object without these types.
        self._set_gains, self._reset = getattr(lib, f"{p}_cb_set_gains"), getattr(lib, f"{p}_cb_reset")
        self._set_gains.argtypes, self._set_gains.restype = [ctypes.c_void_p], None
        self._reset.argtypes, self._reset.restype = [], None
        self._refused_calls = getattr(lib, f"{p}_cb_refused_calls")
        self._refused_calls.argtypes = [ctypes.POINTER(ctypes.c_int)]
        self._refused_calls.restype = ctypes.c_long
        self.function = _CALLBACK(("%s_mjcb" % p, self._lib))
        self.gains = tracking_gains(controller)

    @property
    def refused(self) -> tuple[int, int]:
        """``(refused calls, the last refusal's status)`` since :meth:`installed` began."""
        status = ctypes.c_int(0)
        n = self._refused_calls(ctypes.byref(status))
        return int(n), int(status.value)

    @contextlib.contextmanager
    def installed(self) -> Iterator["NativeCallback"]:
        """Install as ``mjcb_control`` (process-global in MuJoCo), restoring the previous callback
        on exit, however the block ends."""
        import mujoco

        gains = np.ascontiguousarray(self.gains, dtype=float)
        self._set_gains(gains.ctypes.data)
        self._reset()
        previous = mujoco.get_mjcb_control()
        mujoco.set_mjcb_control(self.function)
        try:
            yield self
        finally:
            mujoco.set_mjcb_control(previous)


def rollout(model: Any, controller: Any, qpos0: Any, qvel0: Any, *, t_final: float, save_every: int | None = None,
            t0: float = 0.0, nthread: int | None = None, callback: NativeCallback | None = None):
    """:func:`homtrack.mujoco.rollout` in continuous time (``control_dt=None``) with the native
    callback: the same loop (``mj_resetData``, the initial state, ``mj_step``), with the ``N``
    states shared among ``nthread`` Python threads, each stepping its own ``MjData``.

    The bindings release the GIL inside ``mj_step`` and the callback never enters Python, so the
    threads run at once. (``mujoco.rollout`` also runs the callback on its threads, but it clears
    ``qfrc_applied`` at the start of every call, where the callback keeps its held force.)

    Same arguments and result as :func:`homtrack.mujoco.rollout` (a
    :class:`homtrack.mujoco.MujocoRollout`); ``nthread``: default the CPUs, at most ``N``;
    ``callback``: a compiled :class:`NativeCallback` of ``controller`` to reuse.
    """
    import os

    import mujoco

    from homtrack.core import validation
    from homtrack.mujoco.joints import check_qpos
    from homtrack.mujoco.rollout import MujocoRollout, _steps

    lay = controller.layout
    if model.nq != lay.nq or model.nv != lay.nv:
        raise ValueError(f"model (nq = {model.nq}, nv = {model.nv}) is not the controller's model "
                         f"(nq = {lay.nq}, nv = {lay.nv})")
    if callback is not None and callback.controller is not controller:
        raise ValueError("callback must be a NativeCallback of this controller")
    qpos = np.atleast_2d(check_qpos(lay, "qpos0", qpos0, validation.MANIFOLD_TOL))
    qvel = np.atleast_2d(validation.as_array("qvel0", qvel0, last=lay.nv))
    if qpos.ndim != 2 or qvel.shape != (qpos.shape[0], lay.nv) or qpos.shape[0] == 0:
        raise ValueError(f"qpos0 and qvel0 must be (nq,), (nv,) or (N, nq), (N, nv) with the same N >= 1; got "
                         f"{np.shape(qpos0)} and {np.shape(qvel0)}")
    h = float(model.opt.timestep)
    num_steps = _steps("t_final", validation.positive("t_final", t_final), h)
    if save_every is None:
        save_every = max(1, round(num_steps / 200))
    save_every = validation.positive_int("save_every", save_every)
    if save_every > num_steps:
        raise ValueError(f"save_every = {save_every} must not exceed the {num_steps} steps of the horizon")
    n = qpos.shape[0]
    nthread = min(n, validation.positive_int("nthread", nthread or os.cpu_count() or 1))
    cb = NativeCallback(controller) if callback is None else callback
    num_saves = num_steps // save_every
    Q = np.empty((num_saves + 1, n, model.nq))
    V = np.empty((num_saves + 1, n, model.nv))
    errors: list[BaseException] = []

    def run(states: range) -> None:
        try:
            data = mujoco.MjData(model)
            for i in states:
                mujoco.mj_resetData(model, data)
                data.time, data.qpos[:], data.qvel[:] = t0, qpos[i], qvel[i]
                Q[0, i], V[0, i] = data.qpos, data.qvel
                for s in range(1, num_saves + 1):
                    mujoco.mj_step(model, data, nstep=save_every)
                    Q[s, i], V[s, i] = data.qpos, data.qvel
        except BaseException as exc:  # re-raised in the caller's thread
            errors.append(exc)

    with cb.installed():
        threads = [threading.Thread(target=run, args=(range(k, n, nthread),)) for k in range(nthread)]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
    if errors:
        raise errors[0]
    t = t0 + h * save_every * np.arange(num_saves + 1)
    pe, ve = (np.stack(x) for x in zip(*(controller.errors_batch(tk, qk, vk) for tk, qk, vk in zip(t, Q, V))))
    return MujocoRollout(t, Q, V, pe, ve, None)
