"""The catalogue of exports: every family's stepping function, guarded, with a flat memory layout.

The guard, the status codes and :class:`Export` are :mod:`homtrack.codegen.guard`'s; S^n and the
Lie groups are :mod:`homtrack.sphere.native`'s and :mod:`homtrack.lie.native`'s (their trackers'
C backends live there); the satellite, the quadrotor and a user's space are here.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.codegen.emit import Port
from homtrack.core import validation
from homtrack.codegen.guard import (  # noqa: F401 - the shared pieces, reached from here too
    BAD_GAINS,
    NONFINITE_INPUT,
    NONFINITE_OUTPUT,
    OFF_MANIFOLD,
    OK,
    STATUS_DOC,
    STATUS_NAMES,
    Export,
    _all_finite,
    _det,
    _guarded,
    _rotation,
    _safe,
    _spd_ok,
    _sphere_point,
    _status,
    with_reference,
)
from homtrack.lie.native import (  # noqa: F401
    _element_shape,
    _factors,
    _flat_leaves,
    _identity_flat,
    _nav_gains_ok,
    _nav_leaves,
    _nav_rebuild,
    _project_element,
    element_layout,
    element_size,
    flatten,
    lie_gains,
    lie_sample,
    unflatten,
)
from homtrack.lie.native import export as lie_group
from homtrack.sphere.native import export as sphere
from homtrack.sphere.native import lift_init as _lift_init
from homtrack.sphere.native import sphere_sample  # noqa: F401


# --- the satellite ------------------------------------------------------------------------

def satellite(prefix: str = "homtrack_satellite") -> tuple[Export, Export]:
    """Example 3 (eq. ``axisymmetric_satellite_example``): Corollary 1 on the bearing ``y = R e3``
    with ``m = J1`` and Remark 1's gyroscopic cancellation, as :func:`homtrack.satellite.torque`
    computes it, the S^2 lift advanced as :func:`homtrack.sphere.tracker.step` does: ``(step, init)``.

    State ``[Rd 3x3, last torque (3)]``; sample ``[y_d, y_d_dot, y_d_ddot]``; measurement
    ``[R 3x3, Omega (3)]``; gains ``[kp, kd, J1, J3]``."""
    import homtrack.satellite as sat
    import homtrack.sphere.lift as lifts
    import homtrack.sphere.stepping as tracker

    e3 = np.array([0.0, 0.0, 1.0])

    def step(state, sample, measurement, gains):
        Rd, last = state[:9].reshape(3, 3), state[9:]
        y_d, yd_dot, yd_ddot = sample[:3], sample[3:6], sample[6:]
        R, Om = measurement[:9].reshape(3, 3), measurement[9:]
        finite = _all_finite(state, sample, measurement, gains)
        R_s, off_R = _rotation(_safe(finite, R, jnp.eye(3)))
        yds, vds, off_d = _sphere_point(_safe(finite, y_d, e3), _safe(finite, yd_dot, 0 * e3))
        kp, kd, J1, J3 = (gains[k] for k in range(4))
        gains_ok = (kp > 0) & (kd > 0) & (J1 > 0) & (J3 > 0) & (J3 <= 2.0 * J1)
        status = _status(finite, jnp.maximum(off_R, off_d), gains_ok)
        ok = status == OK
        kp, kd, J1, J3 = (_safe(ok, x, 1.0) for x in (kp, kd, J1, J3))

        def compute():
            Rd1 = tracker.advance_sampled(_safe(ok, Rd, jnp.eye(3)), yds)
            Rd_dot, Rd_ddot = lifts.derivatives(Rd1, vds, _safe(ok, yd_ddot, 0 * e3))
            t12 = sat.transverse_torque(R_s, _safe(ok, Om, 0 * e3), Rd1, Rd_dot, Rd_ddot, J1, J3, kp, kd)
            tau = jnp.concatenate([t12, jnp.zeros(1)])
            return [tau, jnp.concatenate([Rd1.reshape(-1), tau])]

        (tau, new_state), code = _guarded(status, compute, [last, state])
        return tau, new_state, code

    state_doc = "[Rd (3x3, row-major), last torque (3)]: the S^2 lift at the last call and the last good torque"
    inputs = (Port("state", (12,), state_doc + "; start it with the _init function"),
              Port("sample", (3, 3), "[y_d, y_d_dot, y_d_ddot]: the pointing reference on S^2 (unit; 1/s, 1/s^2)"),
              Port("measurement", (12,), "[R (3x3, body to world, row-major), Omega (3, body, rad/s)]"),
              Port("gains", (4,), "[kp, kd, J1, J3]: Corollary 1's gains (> 0) and the moments of inertia "
                                  "(kg m^2, 0 < J3 <= 2 J1)"))
    outputs = (Port("torque", (3,), "the body torque (tau_1, tau_2, 0) (N m)"),
               Port("new_state", (12,), "the state after this call (a different array from state)"))
    example = (np.concatenate([np.eye(3).reshape(-1), np.zeros(3)]), np.stack([e3, 0 * e3, 0 * e3]),
               np.concatenate([np.eye(3).reshape(-1), np.zeros(3)]), np.array([1.0, 1.0, 1.0, 1.0]))
    step_export = Export(prefix, "Example 3: the axisymmetric satellite's transverse torque with Remark 1's "
                                 "cancellation", lambda s, smp, m, g: step(s, smp.reshape(-1), m, g), inputs, outputs,
                         "homtrack.satellite.transverse_torque", example)
    init = _lift_init(3, prefix + "_init", 12, state_doc, lambda Rd: jnp.concatenate([Rd.reshape(-1), jnp.zeros(3)]),
                      lifts.default_initial)
    return step_export, init


# --- the quadrotor ------------------------------------------------------------------------

def _traced_quadrotor(quad, mass, J, gravity):
    """``quad`` with its mass, inertia and gravity replaced by traced values (the C's run-time
    parameters); the rotor geometry stays as exported."""
    out = object.__new__(type(quad))
    for f in dataclasses.fields(quad):
        object.__setattr__(out, f.name, getattr(quad, f.name))
    object.__setattr__(out, "mass", mass)
    object.__setattr__(out, "J", J)
    object.__setattr__(out, "gravity", gravity)
    return out


def quadrotor(quad=None, controller: str = "homtrack", prefix: str | None = None) -> Export:
    """The quadrotor's controller and mixer, as :mod:`homtrack.quadrotor`'s closed loop calls them:
    :func:`homtrack.quadrotor.control.cascade_wrench` (the thrust direction by Corollary 1 on S^2)
    or ``controller="lee"`` (Lee 2010), then :meth:`Quadrotor.mix`.

    State ``[last thrust f, M (3), rotor thrusts (4)]``; sample the flat outputs' jets
    ``[x_d, v_d, a_d, j_d, s_d (3 each), psi, psi_dot, psi_ddot]``; measurement ``[x (3), R 3x3,
    v (3), Omega (3)]``; gains ``[kx (3), kv (3), attitude gains, mass, J (3), gravity]``."""
    from homtrack.quadrotor.control import CONTROLLERS
    from homtrack.quadrotor.plant import Quadrotor

    quad = Quadrotor() if quad is None else quad
    if controller not in CONTROLLERS:
        raise ValueError(f"controller must be one of {sorted(CONTROLLERS)}, got {controller!r}")
    wrench, gains_cls = CONTROLLERS[controller]
    names = _runtime_gains(gains_cls)
    sizes = [int(np.size(getattr(gains_cls(), n))) for n in names]
    n_gains = sum(sizes)
    may_be_zero = np.concatenate([np.full(s, n in ZERO_GAINS) for n, s in zip(names, sizes)] + [np.zeros(4, bool)])
    prefix = prefix or f"homtrack_quadrotor_{controller}"

    def step(state, sample, measurement, gains):
        x, R, v, Om = measurement[:3], measurement[3:12].reshape(3, 3), measurement[12:15], measurement[15:]
        finite = _all_finite(state, sample, measurement, gains)
        R_s, off = _rotation(_safe(finite, R, jnp.eye(3)))
        g_vals, at = {}, 0
        for n, s in zip(names, sizes):
            g_vals[n] = gains[at : at + s] if s > 1 else gains[at]
            at += s
        mass, J, gravity = gains[n_gains], gains[n_gains + 1 : n_gains + 4], gains[n_gains + 4]
        gains_ok = jnp.all(jnp.where(may_be_zero, gains[: n_gains + 4] >= 0, gains[: n_gains + 4] > 0)) & (gravity >= 0)
        status = _status(finite, off, gains_ok)
        ok = status == OK
        safe_gains = gains_cls(**{n: _safe(ok, val, 1.0) for n, val in g_vals.items()})
        q = _traced_quadrotor(quad, _safe(ok, mass, quad.mass), _safe(ok, J, jnp.asarray(quad.J)),
                              _safe(ok, gravity, quad.gravity))
        smp = _safe(finite, sample, jnp.zeros(18))
        jets = (tuple(smp[3 * k : 3 * k + 3] for k in range(5)), (smp[15], smp[16], smp[17]))
        z3 = jnp.zeros(3)

        def compute():
            f, M = wrench(q, safe_gains, (_safe(ok, x, z3), R_s), jnp.concatenate([_safe(ok, v, z3), _safe(ok, Om, z3)]),
                          jets)
            T = q.mix(f, M)
            return [jnp.concatenate([f[None], M, T])] * 2

        (out, new_state), code = _guarded(status, compute, [state, state])
        return out, new_state, code

    gains_doc = ", ".join(f"{n} ({s})" for n, s in zip(names, sizes))
    lo, hi = quad.thrust_limits
    inputs = (
        Port("state", (8,), "[f, M (3), T (4)]: the last good output; start with zeros"),
        Port("sample", (18,), "[x_d, v_d, a_d, j_d, s_d (world, m, m/s, ..., m/s^4), psi, psi_dot, psi_ddot "
                              "(heading, rad, rad/s, rad/s^2)]: the flat outputs' jets"),
        Port("measurement", (18,), "[x (3, world, m), R (3x3 body to world, row-major), v (3, world, m/s), "
                                   "Omega (3, body, rad/s)]"),
        Port("gains", (n_gains + 5,), f"[{gains_doc}, mass (kg), J (3, principal, kg m^2), gravity (m/s^2)]"),
    )
    outputs = (Port("command", (8,), f"[f (N), M (3, body, N m), T (4, rotor thrusts through the mixer, N, within "
                                     f"[{lo:.4g}, {hi:.4g}])]: the wrench asked for and the rotor commands"),
               Port("new_state", (8,), "the state after this call (a different array from state)"))
    g_default = gains_cls()
    example_gains = np.concatenate([np.atleast_1d(np.asarray(getattr(g_default, n), float)) for n in names]
                                   + [[quad.mass], np.asarray(quad.J), [quad.gravity]])
    meas = np.concatenate([np.zeros(3), np.eye(3).reshape(-1), np.zeros(6)])
    return Export(prefix, f"The quadrotor's {controller} controller and mixer (geometry and rotor limits of the "
                          "exported vehicle)", step, inputs, outputs,
                  f"homtrack.quadrotor.control.{wrench.__name__} and Quadrotor.mix",
                  (np.zeros(8), np.zeros(18), meas, example_gains))


ZERO_GAINS = frozenset({"flip_stiffness"})
"""Run-time gains that may be 0 (every other one must be > 0)."""


def _runtime_gains(gains_cls) -> list[str]:
    # the outer loop's thrust-vector limit is a choice of structure, not a run-time gain: the
    # export is the loop without it
    return [f.name for f in dataclasses.fields(gains_cls) if f.name != "thrust_limit"]


def quadrotor_gains(controller: str = "homtrack", gains=None, quad=None) -> np.ndarray:
    """The ``gains`` input of :func:`quadrotor`'s export for a gains object and vehicle; a
    ``ValueError`` for gains that :func:`homtrack.quadrotor.check_gains` refuses, or with a
    ``thrust_limit``, which the export does not have."""
    from homtrack.quadrotor.control import CONTROLLERS, check_gains
    from homtrack.quadrotor.plant import Quadrotor

    quad = Quadrotor() if quad is None else quad
    gains = check_gains(controller, gains)
    gains_cls = CONTROLLERS[controller][1]
    if gains.thrust_limit is not None:
        raise ValueError("gains.thrust_limit must be None: the exported quadrotor controller has no thrust-vector limit")
    return np.concatenate([np.atleast_1d(np.asarray(getattr(gains, n), float)) for n in _runtime_gains(gains_cls)]
                          + [[quad.mass], np.asarray(quad.J), [quad.gravity]])


# --- a user-defined space (Theorem 1) -----------------------------------------------------

def general(space, design, actual=None, prefix: str = "homtrack_general") -> tuple[Export, Export]:
    """Theorem 1, eq. ``mechanical_tracking_control``, on a user's homogeneous space
    (:mod:`homtrack.general`), with Remark 1's feedback transformation when ``actual`` is given:
    ``(step, init)``. The lift advances by :func:`homtrack.general.control.lift_step_sampled`
    (RK4 over the step ``h`` from the reference's jets at ``t - h``, ``t - h/2`` and ``t``).

    State ``[g_d (d x d), last force (N)]``; sample ``[h, (q_d, q_d_dot, q_d_ddot) at the three
    nodes]``; measurement ``[q, qdot]``; gains ``[kd]`` (the design's potential is exported as is)."""
    import homtrack.general.control as gc

    N, d = space.ambient_dim, space.group_size
    origin = np.asarray(space.origin, dtype=float)

    def constraint_off(q):
        if space.codim == 0:
            return jnp.zeros(())
        return jnp.max(jnp.abs(jnp.atleast_1d(space.constraint(q)))) / validation.MANIFOLD_TOL

    def step(state, sample, measurement, gains):
        g, last = state[: d * d].reshape(d, d), state[d * d :]
        h, jets = sample[0], sample[1:].reshape(3, 3, N)
        q, qdot = measurement[:N], measurement[N:]
        finite = _all_finite(state, sample, measurement, gains)
        q_safe = _safe(finite, q, origin)
        off = jnp.maximum(constraint_off(q_safe), constraint_off(_safe(finite, jets[2, 0], origin)))
        gains_ok = (gains[0] > 0) & (h >= 0)
        status = _status(finite, off, gains_ok)
        ok = status == OK
        qs, vs = space.project_state(_safe(ok, q, origin), _safe(ok, qdot, jnp.zeros(N)))
        jets_s = _safe(ok, jets, jnp.broadcast_to(jnp.stack([origin, 0 * origin, 0 * origin]), (3, 3, N)))
        des = dataclasses.replace(design, kd=_safe(ok, gains[0], 1.0))

        def compute():
            g1 = gc.lift_step_sampled(space, _safe(ok, g, jnp.eye(d)), _safe(ok, h, 0.0),
                                      (jets_s[:, 0], jets_s[:, 1], jets_s[:, 2]))
            Xi, Xi_dot = gc.lift_velocity(space, g1, jets_s[2, 0], jets_s[2, 1], jets_s[2, 2])
            f = gc.tracking_force(space, des, qs, vs, g1, Xi, Xi_dot)
            if actual is not None:
                f = gc.feedback_transformation(space, actual, qs, vs, f)
            return [f, jnp.concatenate([g1.reshape(-1), f])]

        (f, new_state), code = _guarded(status, compute, [last, state])
        return f, new_state, code

    def init(q_d0):
        finite = _all_finite(q_d0)
        q = _safe(finite, q_d0, origin)
        status = jnp.where(~finite, NONFINITE_INPUT, jnp.where(constraint_off(q) > 1.0, OFF_MANIFOLD, OK))
        g0 = gc.correct_fiber(space, jnp.eye(d), q, iterations=8)
        state = jnp.concatenate([g0.reshape(-1), jnp.zeros(N)])
        return jnp.where(status == OK, state, jnp.zeros(d * d + N)), status.astype(float)

    state_doc = f"[g_d ({d}x{d}, row-major), last force ({N})]: the lift and the last good force"
    inputs = (Port("state", (d * d + N,), state_doc + "; start it with the _init function"),
              Port("sample", (1 + 9 * N,), f"[h (s), then at t - h, t - h/2, t: q_d, q_d_dot, q_d_ddot ({N} each)]: "
                                           "the step since the last call and the reference's jets over it"),
              Port("measurement", (2 * N,), f"[q, qdot] in R^{N}, on {space.name}"),
              Port("gains", (1,), "[kd]: the dissipation's scale (> 0)"))
    outputs = (Port("force", (N,), "the ambient covector f at q (Theorem 1" + (", through Remark 1)" if actual else ")")),
               Port("new_state", (d * d + N,), "the state after this call (a different array from state)"))
    jet0 = np.stack([origin, 0 * origin, 0 * origin])
    example = (np.concatenate([np.eye(d).reshape(-1), np.zeros(N)]),
               np.concatenate([[0.0], np.broadcast_to(jet0, (3, 3, N)).reshape(-1)]),
               np.concatenate([origin, np.zeros(N)]), np.array([float(design.kd)]))
    step_export = Export(prefix, f"Theorem 1 on {space.name}: the tracking force by autodiff", step, inputs, outputs,
                         "homtrack.general.control.tracking_force", example)
    init_export = Export(prefix + "_init", f"The starting state of {prefix}: the lift over the first reference point",
                         init, (Port("q_d0", (N,), "the reference's first point"),),
                         (Port("state", (d * d + N,), state_doc),), "homtrack.general.closed_loop.initial_lift",
                         (origin,))
    return step_export, init_export
