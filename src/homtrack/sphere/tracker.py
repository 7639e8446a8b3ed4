"""Corollary 1 in a user's own control loop: the lift advanced call by call, no ``t_span``.

The pure core is an ``init``/``step`` pair whose state (the last time and the lift there) is
passed in and out, so it can sit inside a user's own ``jax.jit`` or ``lax.scan``:

* :func:`init` ``(t0, q_d0, R0=None) -> TrackerState``;
* :func:`step` ``(state, t, q, qdot, sample, gains) -> (force, state)`` for a reference sample
  ``(q_d, q_d_dot, q_d_ddot)`` at ``t`` (streamed from a planner, or :func:`step_reference`'s
  ``reference(t)``): the lift moves by the rotation in the plane of its old and new base points
  (:func:`advance_sampled`), so ``Rd e_n = q_d`` holds to round-off.

Where in the fibre over ``q_d`` the lift sits does not change the force: right translation by
the stabiliser maps horizontal lifts to horizontal lifts, and P and nu are invariant under it,
so Corollary 1's force (eq. ``sphere_mechanical_tracking_controller``) computed with the jets of
the horizontal lift through any ``Rd`` over ``q_d`` is the same vector (the tests check it
against the Magnus-integrated lift of :func:`homtrack.sphere.horizontal_lift` to round-off).
Hence one rotation per call suffices, with no Magnus step and no ``t_span``.

:class:`Tracker` is the thin stateful wrapper a user calls as ``tracker(t, q, qdot) -> force``
from numpy: compiled once, gains and reference checked once, time monotone, cheap per-call
checks, a lock around each call. """

from __future__ import annotations

import functools
import math
import threading
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core import validation
from homtrack.core.shapes import Array, ArrayLike
from homtrack.sphere.stepping import (  # noqa: F401 - the pure core, also reached from here
    Gains,
    Sample,
    TrackerState,
    _force,
    _orthonormalise,
    advance_sampled,
    init,
    step,
    step_reference,
)

# The wrapper's compiled calls take (t, q, qdot) packed into one array: each numpy argument of a
# jitted call costs a transfer of a few microseconds, a large part of a control period's budget.
def _unpack(x: Array) -> tuple[Array, Array, Array]:
    d = (x.shape[0] - 1) // 2
    return x[0], x[1 : d + 1], x[d + 1 :]


@functools.partial(jax.jit, static_argnums=0)
def _call_reference(reference, state, x, gains):
    t, q, qdot = _unpack(x)
    return step_reference(reference, state, t, q, qdot, gains)


@jax.jit
def _call_sampled(state, x, sample, gains):
    t, q, qdot = _unpack(x)
    return step(state, t, q, qdot, sample, gains)


_jit_init = jax.jit(init)


@functools.partial(jax.jit, static_argnums=0)
def _reference_start(reference, t):
    return reference(t)


class Tracker:
    """Corollary 1 for a user's own loop: ``tracker(t, q, qdot) -> force`` (numpy in, numpy out).

    Args:
        reference: ``reference(t) -> (q_d, q_d_dot, q_d_ddot)`` in ``jax.numpy`` (hashable; the
            shipped curves are), or ``None`` to stream samples: then each call passes
            ``sample=(q_d, q_d_dot, q_d_ddot)`` at ``t``, as a planner produces them.
        kp, kd: gains (> 0); mass: ``m`` in ``kappa = m rho`` (> 0). Checked once, here.
        n: the sphere's dimension (needed to compile before the first call when streaming).
        R0: the lift at the first call (default: the section of the nearer chart).
        backend: ``"jax"`` (default) or ``"c"``: the same step as generated C
            (:mod:`homtrack.codegen`), compiled with the system's C compiler at first use (cached)
            and called through ctypes, a few microseconds a call. The C applies the same
            tolerance policy itself (``check`` then only governs the time checks); a refused call
            raises ``ValueError`` naming the C's status and leaves the tracker as it was.
        check: check each call's input (finite ``t``, monotone between calls; unit ``q``,
            tangent ``qdot``, finite; a streamed sample likewise) and its output (a finite
            force); about 10 us. Input within the tolerance of :mod:`homtrack.core.validation`
            is projected and used; a refused call raises ``ValueError`` and leaves the tracker as
            it was, so the next good call goes on. ``check=False`` skips everything but the
            conversion.

    A reference callable is checked once, at :meth:`warmup` or the first call, with the checks
    of :func:`homtrack.sphere.simulate` (on the sphere, derivatives those of the curve) over
    ``validation.TRACKER_WINDOW`` s from that time, whatever ``check`` is. A streamed sample is
    checked per call (``check=True``) for the point and its velocity; that its derivatives are
    those of the planner's curve cannot be seen in one sample.

    The first call starts the lift at its time; each later call advances it from the previous
    call's time (which must not be later). :meth:`reset` starts again. :meth:`warmup` compiles.
    Calls are serialised by a lock, so one tracker may be shared by threads (a ROS executor's,
    say): the state is never torn, but their calls must still reach it in time order.

    For a loop at kHz rates, make JAX's CPU dispatch synchronous first thing in the program,
    ``jax.config.update("jax_cpu_enable_async_dispatch", False)``, before any JAX computation
    (it is read when the CPU backend starts): a call of tens of microseconds otherwise waits on
    a thread hand-off (``bench/own_loop.py`` measures both).
    """

    def __init__(self, reference: Callable | None = None, *, kp: float, kd: float, mass: float = 1.0,
                 n: int | None = None, R0: ArrayLike | None = None, check: bool = True,
                 backend: str = "jax") -> None:
        if backend not in ("jax", "c"):
            raise ValueError(f"backend must be 'jax' or 'c', got {backend!r}")
        self.backend = backend
        self._native = None
        if reference is not None:
            if not callable(reference):
                raise ValueError(f"reference must be callable as reference(t) -> (q_d, q_d_dot, q_d_ddot) or None, "
                                 f"got {type(reference).__name__}")
            validation.hashable("reference", reference)
        self.reference = reference
        self.gains = Gains(*(jnp.asarray(validation.positive(name, v)) for name, v in (("kp", kp), ("kd", kd),
                                                                                       ("mass", mass))))
        self.n = None if n is None else validation.positive_int("n", n)
        self.check = bool(check)
        self._R0 = None
        if R0 is not None:
            R = validation.as_array("R0", R0, ndim=2)
            self._R0 = jnp.asarray(validation.project_rotation("R0", R))
        self._reference_checked = False
        self._sphere_source = "the tracker's sphere (its n)"  # for the error of a state of another dimension
        self._lock = threading.Lock()
        self.state: TrackerState | None = None
        self._t_last = -np.inf  # a host copy of state.t: reading the device copy would sync
        self._caller: int | None = None  # the thread of the last call, for the monotone-time error

    def reset(self) -> None:
        """Forget the lift: the next call starts it again at its time."""
        with self._lock:
            self.state = None
            self._t_last = -np.inf
            if self._native is not None:
                self._native.reset()

    def _check_reference(self, t0: float) -> None:
        # Once per tracker: the simulation's checks compile and evaluate the reference (~1 s).
        if self.reference is not None and not self._reference_checked:
            self.n = validation.sphere_reference(self.reference, (t0, t0 + validation.TRACKER_WINDOW), self.n)
            self._reference_checked = True
            self._sphere_source = "the reference's sphere"

    def warmup(self, t0: float = 0.0) -> "Tracker":
        """Check the reference callable (see the class notes) and compile every program a call
        uses (about a second), without moving the tracker."""
        t0 = float(validation.as_array("t0", t0, ndim=0))
        if self.reference is None and self.n is None:
            raise ValueError("warmup needs n (the sphere's dimension) when samples are streamed: Tracker(None, n=2, ...)")
        with self._lock:
            self._check_reference(t0)
            if self.backend == "c":
                self._native_step(self.n)
                return self
            saved = self.state, self._t_last, self._caller
            if self.reference is not None:
                q_d = np.asarray(_reference_start(self.reference, jnp.asarray(t0))[0])
                sample = None
            else:
                q_d = np.zeros(self.n + 1)
                q_d[-1] = 1.0
                sample = (q_d, np.zeros_like(q_d), np.zeros_like(q_d))
            self.state, self._t_last = None, -np.inf
            try:
                self._call(t0, q_d, np.zeros_like(q_d), sample)
                self._call(t0, q_d, np.zeros_like(q_d), sample)
            finally:
                self.state, self._t_last, self._caller = saved
        return self

    def __call__(self, t: float, q: ArrayLike, qdot: ArrayLike, sample: Sample | None = None) -> np.ndarray:
        """The force ``(n+1,)`` (N) at time ``t`` (s) for the state ``q, qdot (n+1,)``."""
        # An uncontended lock costs well under a microsecond; it keeps the time check and the
        # state update of one call together when threads share the tracker.
        with self._lock:
            native = self._native
            if native is not None and native.fast is not None and native.started and sample is None:
                f = native.fast(t, self._t_last, q, qdot)
                if f is not None:
                    self._t_last = t
                    self._caller = threading.get_ident()
                    return f
            return self._call(t, q, qdot, sample)

    def _call(self, t, q, qdot, sample) -> np.ndarray:
        t = float(t)
        q = np.asarray(q, dtype=float)
        qdot = np.asarray(qdot, dtype=float)
        if self.reference is not None and not self._reference_checked:
            if not math.isfinite(t):
                raise ValueError(f"t must be finite, got {t}")
            self._check_reference(t)
        if self.check:
            if not math.isfinite(t):  # also a NaN would pass the monotone test below, and poison the lift
                raise ValueError(f"t must be finite, got {t}")
            if t < self._t_last:
                raise ValueError(validation.decreasing_time(t, self._t_last, self._caller))
            if self.backend == "jax":
                q, qdot = _checked_state(q, qdot, self.n, source=self._sphere_source)
        if self.backend == "c":
            return self._call_c(t, q, qdot, sample)
        # Nothing below changes the tracker until the force is known to be good.
        if self.reference is None:
            if sample is None:
                raise ValueError("this Tracker streams its reference: pass sample=(q_d, q_d_dot, q_d_ddot) at t")
            sample = _checked_sample(sample, q.shape[-1]) if self.check else tuple(np.asarray(x, float) for x in sample)
            state = self.state if self.state is not None else _jit_init(t, sample[0], self._R0)
            f, state = _call_sampled(state, np.concatenate(((t,), q, qdot)), sample, self.gains)
        else:
            if sample is not None:
                raise ValueError("this Tracker follows its reference callable: do not pass sample")
            state = self.state
            if state is None:
                state = _jit_init(t, _reference_start(self.reference, jnp.asarray(t))[0], self._R0)
            f, state = _call_reference(self.reference, state, np.concatenate(((t,), q, qdot)), self.gains)
        f = np.asarray(f)
        # One dot product (the cheapest test on the host); the exact one runs only when it fails.
        if self.check and not math.isfinite(float(f.dot(f))) and not np.isfinite(f).all():
            raise ValueError(self._nonfinite_force(t, sample))
        self.state, self._t_last, self._caller = state, t, threading.get_ident()
        return f

    def _native_step(self, n: int):
        if self._native is None:
            from homtrack.sphere.native import SphereStep

            R0 = None if self._R0 is None else np.asarray(self._R0)
            self._native = SphereStep(n, self.reference, np.array([float(g) for g in self.gains]), R0)
        return self._native

    def _call_c(self, t: float, q: np.ndarray, qdot: np.ndarray, sample) -> np.ndarray:
        d = (self.n + 1) if self.n is not None else q.shape[-1]
        if q.shape != qdot.shape or q.shape != (d,):
            raise ValueError(f"q and qdot must both have shape ({d},), got {q.shape} and {qdot.shape}")
        if self.reference is None:
            if sample is None:
                raise ValueError("this Tracker streams its reference: pass sample=(q_d, q_d_dot, q_d_ddot) at t")
            sample = tuple(np.asarray(x, dtype=float) for x in sample)
            if len(sample) != 3 or any(x.shape != (d,) for x in sample):
                raise ValueError(f"sample must hold three vectors of shape ({d},) like q")
            first = lambda: sample[0]  # noqa: E731
        else:
            if sample is not None:
                raise ValueError("this Tracker follows its reference callable: do not pass sample")
            first = lambda: np.asarray(_reference_start(self.reference, jnp.asarray(t))[0])  # noqa: E731
        f = self._native_step(d - 1)(t, q, qdot, sample, first)
        self._t_last, self._caller = t, threading.get_ident()
        return f

    def _nonfinite_force(self, t: float, sample) -> str:
        """Why the force came out NaN or infinite (the failure path only)."""
        if sample is None:
            sample = _reference_start(self.reference, jnp.asarray(t))
        if not all(np.isfinite(np.asarray(x)).all() for x in sample):
            return (f"the force at t = {t} is NaN or infinite because the reference is: reference(t) returned NaN or "
                    "infinite values there (the tracker is unchanged)")
        return (f"the force at t = {t} is NaN or infinite for finite input (is |qdot| or the reference's speed "
                "too large?); the tracker is unchanged")


def _checked_state(q: np.ndarray, qdot: np.ndarray, n: int | None, qname: str = "q",
                   vname: str = "qdot", source: str = "the tracker's sphere") -> tuple[np.ndarray, np.ndarray]:
    """The tolerance policy of :mod:`homtrack.core.validation` for one state, in three dot
    products (a control period's budget is microseconds): sums of squares are finite exactly
    when every entry is, and |q|, q . qdot come out of the same products. ``source`` says where
    ``n`` came from, for the error."""
    if q.ndim != 1 or q.shape != qdot.shape or q.size < 2:
        want = "(n+1,)" if n is None else f"({n + 1},)"
        raise ValueError(f"{qname} and {vname} must both have shape {want}, got {q.shape} and {qdot.shape}")
    if n is not None and q.size != n + 1:
        raise ValueError(f"{qname} has n+1 = {q.size} entries (a point of S^{q.size - 1}), but {source} is "
                         f"S^{n}, with {n + 1} entries: the dimensions of the state and the reference must agree")
    qq, vv, qv = float(q @ q), float(qdot @ qdot), float(q @ qdot)
    if not (math.isfinite(qq) and math.isfinite(vv)):
        raise ValueError(f"{qname} and {vname} must be finite, got {q} and {qdot}")
    norm = math.sqrt(qq)
    if abs(norm - 1.0) > validation.UNIT_TOL:
        raise ValueError(f"{qname} must have unit norm (lie on the sphere): |{qname}| differs from 1 by "
                         f"{abs(norm - 1.0):.3g} > {validation.UNIT_TOL:g}")
    if abs(qv) / norm > validation.TANGENT_TOL * max(1.0, math.sqrt(vv)):
        raise ValueError(f"{vname} must be tangent to the sphere at {qname} ({qname} . {vname} = 0), but "
                         f"|{qname} . {vname}| = {abs(qv):.3g}")
    return q / norm, qdot - (qv / qq) * q


def _checked_sample(sample, d: int):
    try:
        q_d, qd_dot, qd_ddot = (np.asarray(x, dtype=float) for x in sample)
    except (TypeError, ValueError) as err:
        raise ValueError("sample must be three arrays (q_d, q_d_dot, q_d_ddot)") from err
    if not (q_d.shape == qd_dot.shape == qd_ddot.shape == (d,)):
        raise ValueError(f"sample must hold three vectors of shape ({d},) like q, got {q_d.shape}, {qd_dot.shape}, "
                         f"{qd_ddot.shape}")
    q_d, qd_dot = _checked_state(q_d, qd_dot, d - 1, "sample q_d", "sample q_d_dot", source="q's sphere")
    if not np.isfinite(qd_ddot).all():
        raise ValueError("sample q_d_ddot must be finite")
    return q_d, qd_dot, qd_ddot
