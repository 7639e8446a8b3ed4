"""Corollary 1 on S^n as generated C: the export of :func:`homtrack.sphere.stepping.step` and
the C backend of :class:`homtrack.sphere.Tracker` (``backend="c"``)."""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.codegen import native
from homtrack.codegen.emit import Port
from homtrack.codegen.guard import (NONFINITE_INPUT, OFF_MANIFOLD, OK, Export, _all_finite, _guarded, _safe,
                                    _sphere_point, _status, with_reference)
from homtrack.core import validation

__all__ = ["export", "sphere_sample", "lift_init", "SphereStep"]


def export(n: int, prefix: str | None = None) -> tuple[Export, Export]:
    """Corollary 1 on S^n, eq. ``sphere_mechanical_tracking_controller``, as
    :func:`homtrack.sphere.tracker.step` advances it: ``(step, init)``.

    State ``[Rd (n+1)x(n+1), last force (n+1)]``; sample ``[q_d, q_d_dot, q_d_ddot]``;
    measurement ``[q, qdot]``; gains ``[kp, kd, mass]``."""
    import homtrack.sphere.lift as lifts
    import homtrack.sphere.stepping as tracker

    n = validation.positive_int("n", n)
    d = n + 1
    prefix = prefix or f"homtrack_s{n}"
    e_n = np.zeros(d)
    e_n[-1] = 1.0

    def step(state, sample, measurement, gains):
        Rd, last = state[: d * d].reshape(d, d), state[d * d :]
        q_d, qd_dot, qd_ddot = sample[:d], sample[d : 2 * d], sample[2 * d :]
        q, qdot = measurement[:d], measurement[d:]
        finite = _all_finite(state, sample, measurement, gains)
        qs, vs, off_q = _sphere_point(_safe(finite, q, e_n), _safe(finite, qdot, 0 * e_n))
        qds, vds, off_d = _sphere_point(_safe(finite, q_d, e_n), _safe(finite, qd_dot, 0 * e_n))
        gains_ok = jnp.all(gains > 0)
        status = _status(finite, jnp.maximum(off_q, off_d), gains_ok)
        ok = status == OK
        g = tracker.Gains(*(_safe(ok, gains[k], 1.0) for k in range(3)))
        Rd_safe = _safe(ok, Rd, jnp.eye(d))

        def compute():
            st = tracker.TrackerState(jnp.zeros(()), Rd_safe)
            f, new = tracker.step(st, jnp.zeros(()), qs, vs, (qds, vds, _safe(ok, qd_ddot, 0 * e_n)), g)
            return [f, jnp.concatenate([new.Rd.reshape(-1), f])]

        (f, new_state), code = _guarded(status, compute, [last, state])
        return f, new_state, code

    state_doc = (f"[Rd ({d}x{d}, row-major), last force ({d})]: the lift at the last call (Rd e_n = q_d) "
                 "and the last good force; start it with the _init function")
    ports_state = Port("state", (d * d + d,), state_doc)
    ports = (ports_state,
             Port("sample", (3, d), "[q_d, q_d_dot, q_d_ddot] of the reference at this call (unit q_d; "
                                    "1/s, 1/s^2)"),
             Port("measurement", (2, d), "[q, qdot]: the configuration (unit vector) and velocity (1/s)"),
             Port("gains", (3,), "[kp, kd, mass]: Corollary 1's gains (> 0) and m in kappa = m rho (kg)"))
    ex_state = np.concatenate([np.eye(d).reshape(-1), np.zeros(d)])
    ex_sample = np.stack([e_n, 0 * e_n, 0 * e_n])
    step_export = Export(
        prefix, f"Corollary 1 on S^{n}: the tracking force, eq. (sphere_mechanical_tracking_controller)",
        lambda s, smp, m, g: step(s, smp.reshape(-1), m.reshape(-1), g), ports,
        (Port("force", (d,), "the force (N), tangent at q"), Port("new_state", (d * d + d,), "the state after this call "
                                                                  "(a different array from state)")),
        "homtrack.sphere.tracker.step", (ex_state, ex_sample, np.stack([e_n, 0 * e_n]), np.ones(3)))
    init_export = lift_init(d, prefix + "_init", d * d + d, state_doc,
                             lambda Rd: jnp.concatenate([Rd.reshape(-1), jnp.zeros(d)]), lifts.default_initial)
    return step_export, init_export


def lift_init(d: int, prefix: str, size: int, state_doc: str, pack: Callable, lift0: Callable) -> Export:
    """The starting state of a sphere-lift export: ``lift0(q_d0)`` packed, refused for a
    non-finite or non-unit ``q_d0``."""
    e_n = np.zeros(d)
    e_n[-1] = 1.0

    def init(q_d0):
        finite = _all_finite(q_d0)
        q = _safe(finite, q_d0, e_n)
        norm = jnp.sqrt(q @ q)
        status = jnp.where(~finite, NONFINITE_INPUT,
                           jnp.where(jnp.abs(norm - 1.0) > validation.UNIT_TOL, OFF_MANIFOLD, OK))
        state = pack(lift0(q / norm))
        return jnp.where(status == OK, state, jnp.zeros(size)), status.astype(float)

    return Export(prefix, f"The starting state of {prefix[:-5]}: the lift at the first reference point", init,
                  (Port("q_d0", (d,), "the reference's first point (unit vector)"),),
                  (Port("state", (size,), state_doc),), "homtrack.sphere.lift.default_initial", (e_n,))



def sphere_sample(sample) -> jax.Array:
    """``(q_d, q_d_dot, q_d_ddot)`` as the S^n step's flat sample."""
    return jnp.concatenate([jnp.ravel(x) for x in sample])


class SphereStep:
    """Corollary 1 on S^n in C: ``(t, q, qdot, sample) -> force`` with the lift kept here."""

    def __init__(self, n: int, reference: Callable | None, gains: np.ndarray, R0: np.ndarray | None) -> None:
        step, init = export(n)
        self.d = n + 1
        if reference is not None:
            step = with_reference(step, reference, sphere_sample)
        self._step, self._init = native.load([step, init])
        self._state_in, self._time_or_sample, self._meas, self._gains = self._step.inputs
        self._force, self._new_state = self._step.outputs
        self._gains[:] = gains
        self.reference, self.R0 = reference, R0
        self.started = False  # the state lives in the C call's memory block, between calls too
        d = self.d
        self._q, self._qdot = self._meas[:d], self._meas[d:]  # views made once: a call is microseconds
        self._sample_views = [self._time_or_sample[k * d : (k + 1) * d] for k in range(3)]
        self.fast = (native.fast_call(self._step._fn, self._step._address, [self._q, self._qdot], self._time_or_sample,
                               self._force) if reference is not None else None)

    def reset(self) -> None:
        self.started = False

    def __call__(self, t: float, q: np.ndarray, qdot: np.ndarray, sample, q_d0: Callable) -> np.ndarray:
        d = self.d
        if not self.started:
            if self.R0 is not None:
                state = np.concatenate([np.asarray(self.R0, float).reshape(-1), np.zeros(d)])
            else:
                state, status = self._init(q_d0())
                if status:
                    native.refuse(status, t, "the reference's first point")
            self._state_in[:] = state
            self.started = True
        if self.reference is None:
            for view, x in zip(self._sample_views, sample):
                view[...] = x
        else:
            self._time_or_sample[0] = t
        self._q[...] = q
        self._qdot[...] = qdot
        status = self._step.call_in_place()  # the C also moves new_state into state
        if status:
            native.refuse(status, t, "q, qdot" + (" or the sample" if self.reference is None else " or reference(t)"))
        return self._force.copy()
