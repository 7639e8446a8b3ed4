"""The MuJoCo tracking controller's per-step force as generated C, called through ctypes
(``TrackingController(..., backend="c")``).

:func:`tracking_export` is :func:`homtrack.mujoco.force.generalized_force` (Corollary 2, eq.
``lie_group_tracking_control``, through Remark 1, eq. ``feedback_transformation``, with MuJoCo's
own ``M(q)`` and bias forces) as a :class:`homtrack.codegen.guard.Export`: the reference is
baked in by tracing, the gains (``I``, ``I^-1``, ``D`` and the navigation function's gains) are
run-time inputs, and the call is guarded like every export (status codes in
:mod:`homtrack.codegen.guard`; a refused call returns the last good force). It takes the
controller's data, not the controller's type: :mod:`homtrack.mujoco.control` calls it with
itself, and :mod:`homtrack.mujoco.native` after checking what it was given.
"""

from __future__ import annotations

import threading
from typing import Any

import jax.numpy as jnp
import numpy as np

from homtrack.codegen import guard
from homtrack.codegen.emit import Port
from homtrack.codegen.guard import Export
from homtrack.lie import native as lie_native

__all__ = ["tracking_export", "tracking_gains", "CBackend"]

OK = guard.OK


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
    from homtrack.mujoco.force import generalized_force

    lay, nav, reference = controller.layout, controller.nav, controller.reference
    nq, nv = lay.nq, lay.nv
    quats = _quaternion_slices(lay)
    leaves = lie_native._nav_leaves(nav)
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
        nav_t, _ = lie_native._nav_rebuild(nav, gains[3 * nv * nv :])
        finite = guard._all_finite(state, t, measurement, M, bias, gains)
        safe = guard._safe
        qpos_f = safe(finite, qpos, q_identity)
        # Off the manifold: a quaternion's norm (to_group normalises it, as on the JAX path).
        off = jnp.max(jnp.stack([jnp.abs(jnp.sqrt(qpos_f[s : s + 4] @ qpos_f[s : s + 4]) - 1.0)
                                 for s in quats])) / validation.UNIT_TOL if quats else jnp.zeros(())
        I_f, Iinv_f, D_f = (safe(finite, x, eye) for x in (inertia, inertia_inv, damping))
        nav_arrays = [safe(finite, a, jnp.ones_like(a)) for a in lie_native._flat_leaves(nav_t)]
        inverse_ok = jnp.max(jnp.abs(I_f @ Iinv_f - eye)) <= 1e-9
        gains_ok = guard._spd_ok(I_f) & guard._spd_ok(D_f) & inverse_ok \
            & lie_native._nav_gains_ok(nav_t, nav_arrays)
        status = guard._status(finite, off, gains_ok)
        ok = status == OK

        def compute():
            f = generalized_force(lay, nav_t, reference, safe(ok, t[0], 0.0), safe(ok, qpos, q_identity),
                                  safe(ok, qvel, jnp.zeros(nv)), safe(ok, M, eye), safe(ok, bias, jnp.zeros(nv)),
                                  safe(ok, inertia, eye), safe(ok, inertia_inv, eye), safe(ok, damping, eye))
            return [f, f]

        (qfrc, new_state), code = guard._guarded(status, compute, [state, state])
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
                  step, inputs, outputs, "homtrack.mujoco.force.generalized_force", example)


def tracking_gains(controller: Any) -> np.ndarray:
    """The ``gains`` input of :func:`tracking_export`: ``[I, I^-1, D, nav's gains]`` flat."""
    return np.concatenate([np.asarray(controller.inertia, float).reshape(-1),
                           np.asarray(controller.inertia_inv, float).reshape(-1),
                           np.asarray(controller.damping, float).reshape(-1),
                           *[a.reshape(-1) for _, a in lie_native._nav_leaves(controller.nav)]])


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
        self.implicit = controller.implicit  # the integrator's implicit part of the step's mass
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
            M_in[:] = np.ravel(M + self.implicit.full(self.nv))
            bias_in[:] = bias
            return self._run()

    def from_data(self, model: Any, data: Any, actuated: bool = False) -> np.ndarray:
        """The force for ``data``'s state: ``M`` by ``mj_fullM``, ``bias = qfrc_bias - qfrc_passive``,
        less ``qfrc_actuator`` where ``actuated`` (the model's own actuators' share, current)."""
        import mujoco

        _, t_in, x, M_in, bias_in, _ = self.function.inputs
        with self._lock:
            t_in[0] = data.time
            x[: self.nq], x[self.nq :] = data.qpos, data.qvel
            mujoco.mj_fullM(model, data, M_in.reshape(self.nv, self.nv))
            M_in += self.implicit.shift.reshape(-1)
            if self.implicit.dofs.size:  # the servos', as clamped now (all of them for ctrl)
                M_in[:: self.nv + 1] += self.implicit.servo_diagonal(data.actuator_force if actuated else None, self.nv)
            np.subtract(data.qfrc_bias, data.qfrc_passive, out=bias_in)
            if actuated:
                bias_in -= data.qfrc_actuator
            return self._run()
