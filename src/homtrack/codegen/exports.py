"""What is exported: each family's stepping function, guarded, with a flat memory layout.

Every export is ``step(state, sample, measurement, gains) -> (output, new_state, status)``
written in ``jax.numpy`` around the same functions the Python trackers call, plus the guard a
firmware needs (the Python API's tolerance policy, :mod:`homtrack.core.validation`):

* every input finite, else :data:`NONFINITE_INPUT`;
* the measurement and the sample on the manifold to ``validation.MANIFOLD_TOL`` and then
  projected (the unit sphere and its tangent space; the nearest rotation, by two Newton-Schulz
  steps, which reach the polar factor to round-off from within the tolerance), else
  :data:`OFF_MANIFOLD`;
* positive scalar gains, else :data:`BAD_GAINS`; a finite output, else :data:`NONFINITE_OUTPUT`.

A refused step returns the last good output (kept in the state) and leaves the state as it was.
The same function runs in JAX (:attr:`Export.fn`), in CasADi and in C: the tests compare them.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.codegen.emit import Port
from homtrack.core import validation

OK = 0
NONFINITE_INPUT = 1
OFF_MANIFOLD = 2
BAD_GAINS = 3
NONFINITE_OUTPUT = 4
STATUS_DOC = ("0 ok (input within the tolerance was projected and used); 1 a non-finite input; 2 a "
              "measurement or sample off the manifold beyond the tolerance; 3 gains not positive; "
              "4 a non-finite output for finite input. On any nonzero status the outputs are the last "
              "good output and the state unchanged.")
STATUS_NAMES = {OK: "ok", NONFINITE_INPUT: "non-finite input", OFF_MANIFOLD: "off the manifold",
                BAD_GAINS: "gains not positive", NONFINITE_OUTPUT: "non-finite output"}


@dataclasses.dataclass(frozen=True)
class Export:
    """One generated C function ``int <prefix>(inputs..., outputs..., work)``.

    ``fn`` takes the inputs' flat arrays (in order) and returns the outputs' flat arrays and the
    status (a scalar); ``inputs``/``outputs`` document the layout. ``example`` gives inputs of
    the right shapes (a valid point: the translation traces there)."""

    prefix: str
    title: str
    fn: Callable
    inputs: tuple[Port, ...]
    outputs: tuple[Port, ...]
    provenance: str
    example: tuple[np.ndarray, ...]

    def __call__(self, *args):
        return self.fn(*args)


# --- guards -------------------------------------------------------------------------------

def _all_finite(*xs) -> jax.Array:
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in xs]))


def _sphere_point(q: jax.Array, v: jax.Array):
    """``(q, v)`` projected to TS^n and the distance that decides refusal, as
    ``homtrack.sphere.tracker._checked_state`` measures it."""
    qq, vv, qv = q @ q, v @ v, q @ v
    norm = jnp.sqrt(qq)
    off = jnp.maximum(jnp.abs(norm - 1.0) / validation.UNIT_TOL,
                      jnp.abs(qv) / norm / (validation.TANGENT_TOL * jnp.maximum(1.0, jnp.sqrt(vv))))
    return q / norm, v - (qv / qq) * q, off


def _rotation(R: jax.Array):
    """The nearest rotation to ``R`` (two Newton-Schulz steps) and ``max|R^T R - I| / tol``
    (infinite for a reflection)."""
    eye = jnp.eye(R.shape[-1], dtype=R.dtype)
    err = jnp.max(jnp.abs(R.T @ R - eye))
    det = _det(R)
    off = jnp.where(det > 0, err / validation.ROTATION_TOL, jnp.inf)
    for _ in range(2):
        R = 0.5 * R @ (3.0 * eye - R.T @ R)
    return R, off


def _det(R: jax.Array) -> jax.Array:
    if R.shape == (2, 2):
        return R[0, 0] * R[1, 1] - R[0, 1] * R[1, 0]
    return jnp.dot(R[0], jnp.cross(R[1], R[2]))


def _guarded(status_in: jax.Array, compute: Callable, held: Sequence[jax.Array]):
    """``compute()`` where ``status_in`` is OK and its outputs finite, else ``held``; and the status."""
    outs = compute()
    finite_out = _all_finite(*outs)
    status = jnp.where(status_in != OK, status_in, jnp.where(finite_out, OK, NONFINITE_OUTPUT))
    good = status == OK
    return [jnp.where(good, o, h) for o, h in zip(outs, held)], status.astype(float)


def _status(finite: jax.Array, off: jax.Array, gains_ok: jax.Array) -> jax.Array:
    return jnp.where(~finite, NONFINITE_INPUT,
                     jnp.where(off > 1.0, OFF_MANIFOLD, jnp.where(gains_ok, OK, BAD_GAINS)))


def _safe(ok: jax.Array, x: jax.Array, fallback: jax.Array) -> jax.Array:
    """``x`` where ``ok``, else a harmless value: the computation on refused input stays finite
    (both branches of a ``where`` are computed, in C as in XLA)."""
    return jnp.where(ok, x, fallback)


# --- S^n ----------------------------------------------------------------------------------

def sphere(n: int, prefix: str | None = None) -> tuple[Export, Export]:
    """Corollary 1 on S^n, eq. ``sphere_mechanical_tracking_controller``, as
    :func:`homtrack.sphere.tracker.step` advances it: ``(step, init)``.

    State ``[Rd (n+1)x(n+1), last force (n+1)]``; sample ``[q_d, q_d_dot, q_d_ddot]``;
    measurement ``[q, qdot]``; gains ``[kp, kd, mass]``."""
    from homtrack.sphere import lift as lifts
    from homtrack.sphere import tracker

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
    init_export = _lift_init(d, prefix + "_init", d * d + d, state_doc,
                             lambda Rd: jnp.concatenate([Rd.reshape(-1), jnp.zeros(d)]), lifts.default_initial)
    return step_export, init_export


# --- Lie groups ---------------------------------------------------------------------------

def _factors(group) -> list:
    from homtrack.lie.groups import Product

    return list(group.factors) if isinstance(group, Product) else [group]


def _element_shape(factor) -> tuple[int, ...]:
    from homtrack.lie.groups import SE2, SE3, SO2, SO3, Rn

    if isinstance(factor, SO3):
        return (3, 3)
    if isinstance(factor, SO2):
        return (2, 2)
    if isinstance(factor, SE3):
        return (4, 4)
    if isinstance(factor, SE2):
        return (3, 3)
    if isinstance(factor, Rn):
        return (factor.dim,)
    raise ValueError(f"no C layout for the group {factor!r}: export supports SO2, SO3, SE2, SE3, Rn and their "
                     "products (a user-defined space goes through homtrack.general)")


def element_layout(group) -> str:
    """The element's flat layout, for the header: factors in order, matrices row-major."""
    parts = []
    for f in _factors(group):
        shape = _element_shape(f)
        parts.append(f"{f!r} {'x'.join(map(str, shape))}" + (" row-major" if len(shape) == 2 else ""))
    return ", ".join(parts)


def element_size(group) -> int:
    return sum(int(np.prod(_element_shape(f))) for f in _factors(group))


def unflatten(group, flat: jax.Array):
    """A group element from its flat layout (:func:`element_layout`)."""
    from homtrack.lie.groups import Product

    out, at = [], 0
    for f in _factors(group):
        shape = _element_shape(f)
        size = int(np.prod(shape))
        out.append(flat[at : at + size].reshape(shape))
        at += size
    return tuple(out) if isinstance(group, Product) else out[0]


def flatten(group, g) -> np.ndarray:
    from homtrack.lie.groups import Product

    parts = g if isinstance(group, Product) else (g,)
    return np.concatenate([np.asarray(p, dtype=float).reshape(-1) for p in parts])


def _project_factor(factor, x: jax.Array):
    """``x`` projected onto ``factor`` and its distance in units of the tolerance (> 1 refuses)."""
    from homtrack.lie.groups import SE2, SE3, SO2, SO3

    if isinstance(factor, (SO3, SO2)):
        return _rotation(x)
    if isinstance(factor, (SE3, SE2)):
        k = x.shape[0] - 1
        R, off = _rotation(x[:k, :k])
        bottom = jnp.zeros(k + 1, dtype=x.dtype).at[k].set(1.0)
        off_b = jnp.max(jnp.abs(x[k] - bottom)) / validation.ROTATION_TOL
        top = jnp.concatenate([R, x[:k, k:]], axis=1)
        return jnp.concatenate([top, bottom[None]], axis=0), jnp.maximum(off, off_b)
    return x, jnp.zeros((), dtype=x.dtype)


def _project_element(group, flat: jax.Array):
    g = unflatten(group, flat)
    parts = g if isinstance(g, tuple) else (g,)
    projected, offs = zip(*(_project_factor(f, x) for f, x in zip(_factors(group), parts)))
    off = jnp.max(jnp.stack(offs))
    return (tuple(projected) if isinstance(g, tuple) else projected[0]), off


def _identity_flat(group) -> np.ndarray:
    return flatten(group, jax.tree_util.tree_map(np.asarray, group.identity()))


def _spd_ok(M: jax.Array) -> jax.Array:
    """Symmetric (to 1e-9 of its size) with every pivot of its unpivoted elimination positive:
    positive definite, by Sylvester's criterion."""
    sym = jnp.max(jnp.abs(M - M.T)) <= 1e-9 * jnp.maximum(1.0, jnp.max(jnp.abs(M)))
    ok = sym
    A = M
    for k in range(M.shape[0]):
        piv = A[k, k]
        ok = ok & (piv > 0)
        safe = jnp.where(piv > 0, piv, 1.0)
        A = A - jnp.outer(A[:, k], A[k]) / safe
    return ok


def _nav_leaves(nav) -> list[tuple[str, np.ndarray]]:
    """The navigation function's gains as named arrays (a product's parts in order)."""
    from homtrack.lie.navigation import ProductSum

    if isinstance(nav, ProductSum):
        return [(f"parts[{i}].{n}", a) for i, p in enumerate(nav.parts) for n, a in _nav_leaves(p)]
    return [(f.name, np.asarray(getattr(nav, f.name), dtype=float)) for f in dataclasses.fields(nav)
            if f.name != "group"]


def _nav_rebuild(nav, flat: jax.Array):
    """``nav`` with its gains replaced by entries of ``flat`` (traced: the C takes them at run
    time), in :func:`_nav_leaves`'s order; returns the navigation function and the rest of ``flat``."""
    from homtrack.lie.navigation import ProductSum

    if isinstance(nav, ProductSum):
        parts = []
        for p in nav.parts:
            q, flat = _nav_rebuild(p, flat)
            parts.append(q)
        out = object.__new__(ProductSum)
        object.__setattr__(out, "parts", tuple(parts))
        return out, flat
    out = object.__new__(type(nav))
    for f in dataclasses.fields(nav):
        value = getattr(nav, f.name)
        if f.name != "group":
            shape = np.shape(np.asarray(value, dtype=float))
            size = int(np.prod(shape, dtype=int))
            value, flat = flat[:size].reshape(shape), flat[size:]
        object.__setattr__(out, f.name, value)
    return out, flat


def _nav_gains_ok(nav, leaves) -> jax.Array:
    oks = [jnp.all(a > 0) if a.ndim < 2 else _spd_ok(a) for a in leaves]
    return jnp.all(jnp.stack(oks)) if oks else jnp.array(True)


def lie_group(group, nav, prefix: str | None = None) -> Export:
    """Corollary 2, eq. ``lie_group_tracking_control``, as :func:`homtrack.lie.tracker.step`.

    State ``[last torque (dim)]``; sample ``[g_d, xi_d, xi_d_dot]``; measurement ``[g, xi]``;
    gains ``[inertia (dim x dim), damping (dim x dim), the navigation function's gains]``."""
    from homtrack.lie import tracker
    from homtrack.lie.api import _check_nav

    _check_nav(group, nav)
    dim, size = group.dim, element_size(group)
    leaves = _nav_leaves(nav)
    nav_size = sum(a.size for _, a in leaves)
    identity = _identity_flat(group)
    name = "".join(ch for ch in repr(group).lower() if ch.isalnum())
    prefix = prefix or f"homtrack_{name}"

    def step(state, sample, measurement, gains):
        g_d, xi_d, xi_d_dot = sample[:size], sample[size : size + dim], sample[size + dim :]
        g, xi = measurement[:size], measurement[size:]
        inertia = gains[: dim * dim].reshape(dim, dim)
        damping = gains[dim * dim : 2 * dim * dim].reshape(dim, dim)
        nav_t, _ = _nav_rebuild(nav, gains[2 * dim * dim :])
        nav_arrays = [a for a in _flat_leaves(nav_t)]
        finite = _all_finite(state, sample, measurement, gains)
        g_s, off_g = _project_element(group, _safe(finite, g, identity))
        gd_s, off_d = _project_element(group, _safe(finite, g_d, identity))
        gains_ok = _spd_ok(_safe(finite, inertia, jnp.eye(dim))) & _spd_ok(_safe(finite, damping, jnp.eye(dim))) \
            & _nav_gains_ok(nav_t, [_safe(finite, a, jnp.ones_like(a)) for a in nav_arrays])
        status = _status(finite, jnp.maximum(off_g, off_d), gains_ok)
        ok = status == OK
        zero = jnp.zeros(dim)

        def compute():
            tau = tracker.step(group, nav_t, g_s, _safe(ok, xi, zero), (gd_s, _safe(ok, xi_d, zero),
                                                                     _safe(ok, xi_d_dot, zero)),
                               _safe(ok, inertia, jnp.eye(dim)), _safe(ok, damping, jnp.eye(dim)))
            return [tau, tau]

        (tau, new_state), code = _guarded(status, compute, [state, state])
        return tau, new_state, code

    layout = element_layout(group)
    nav_doc = ", ".join(f"{n} ({'x'.join(map(str, a.shape)) or 'scalar'})" for n, a in leaves)
    inputs = (
        Port("state", (dim,), "[last torque]: the last good output, returned on a refused call; start with zeros"),
        Port("sample", (size + 2 * dim,), f"[g_d ({layout}), xi_d ({dim}), xi_d_dot ({dim})]: the reference and "
                                          "its body velocity and acceleration"),
        Port("measurement", (size + dim,), f"[g ({layout}), xi ({dim})]: the configuration and body velocity"),
        Port("gains", (2 * dim * dim + nav_size,), f"[inertia ({dim}x{dim}), damping ({dim}x{dim}), {nav_doc}]: "
                                                   f"SPD I and D, and {type(nav).__name__}'s gains"),
    )
    outputs = (Port("torque", (dim,), "the body torque/force tau = dL_g^* f (N m, N)"),
               Port("new_state", (dim,), "the state after this call (a different array from state)"))
    example = (np.zeros(dim), np.concatenate([identity, np.zeros(2 * dim)]), np.concatenate([identity, np.zeros(dim)]),
               lie_gains(group, nav, np.eye(dim), np.eye(dim)))
    return Export(prefix, f"Corollary 2 on {group!r}: the tracking torque, eq. (lie_group_tracking_control), "
                          f"with {type(nav).__name__}", step, inputs, outputs, "homtrack.lie.tracker.step", example)


def _flat_leaves(nav) -> list:
    from homtrack.lie.navigation import ProductSum

    if isinstance(nav, ProductSum):
        return [a for p in nav.parts for a in _flat_leaves(p)]
    return [jnp.asarray(getattr(nav, f.name)) for f in dataclasses.fields(nav) if f.name != "group"]


def lie_gains(group, nav, inertia, damping) -> np.ndarray:
    """The ``gains`` input of :func:`lie_group`'s export: ``[I, D, nav's gains]`` flat."""
    return np.concatenate([np.asarray(inertia, float).reshape(-1), np.asarray(damping, float).reshape(-1),
                           *[a.reshape(-1) for _, a in _nav_leaves(nav)]])


# --- the satellite ------------------------------------------------------------------------

def satellite(prefix: str = "homtrack_satellite") -> tuple[Export, Export]:
    """Example 3 (eq. ``axisymmetric_satellite_example``): Corollary 1 on the bearing ``y = R e3``
    with ``m = J1`` and Remark 1's gyroscopic cancellation, as :func:`homtrack.satellite.torque`
    computes it, the S^2 lift advanced as :func:`homtrack.sphere.tracker.step` does: ``(step, init)``.

    State ``[Rd 3x3, last torque (3)]``; sample ``[y_d, y_d_dot, y_d_ddot]``; measurement
    ``[R 3x3, Omega (3)]``; gains ``[kp, kd, J1, J3]``."""
    from homtrack import satellite as sat
    from homtrack.sphere import lift as lifts
    from homtrack.sphere import tracker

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


def _lift_init(d: int, prefix: str, size: int, state_doc: str, pack: Callable, lift0: Callable) -> Export:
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
    names = [f.name for f in dataclasses.fields(gains_cls)]
    sizes = [int(np.size(getattr(gains_cls(), n))) for n in names]
    n_gains = sum(sizes)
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
        gains_ok = jnp.all(gains[: n_gains + 4] > 0) & (gravity >= 0)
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


def quadrotor_gains(controller: str = "homtrack", gains=None, quad=None) -> np.ndarray:
    """The ``gains`` input of :func:`quadrotor`'s export for a gains object and vehicle."""
    from homtrack.quadrotor.control import CONTROLLERS
    from homtrack.quadrotor.plant import Quadrotor

    quad = Quadrotor() if quad is None else quad
    _, gains_cls = CONTROLLERS[controller]
    gains = gains_cls() if gains is None else gains
    return np.concatenate([np.atleast_1d(np.asarray(getattr(gains, f.name), float))
                           for f in dataclasses.fields(gains_cls)] + [[quad.mass], np.asarray(quad.J), [quad.gravity]])


# --- a user-defined space (Theorem 1) -----------------------------------------------------

def general(space, design, actual=None, prefix: str = "homtrack_general") -> tuple[Export, Export]:
    """Theorem 1, eq. ``mechanical_tracking_control``, on a user's homogeneous space
    (:mod:`homtrack.general`), with Remark 1's feedback transformation when ``actual`` is given:
    ``(step, init)``. The lift advances by :func:`homtrack.general.control.lift_step_sampled`
    (RK4 over the step ``h`` from the reference's jets at ``t - h``, ``t - h/2`` and ``t``).

    State ``[g_d (d x d), last force (N)]``; sample ``[h, (q_d, q_d_dot, q_d_ddot) at the three
    nodes]``; measurement ``[q, qdot]``; gains ``[kd]`` (the design's potential is exported as is)."""
    from homtrack.general import control as gc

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


# --- a reference evaluated inside the step ------------------------------------------------

def with_reference(step: Export, reference: Callable, flatten_sample: Callable, prefix: str | None = None) -> Export:
    """``step`` with its ``sample`` input replaced by the time ``t`` (s): the sample is
    ``flatten_sample(reference(t))``, traced into the same C function (a whole mission: the
    reference's coefficients are baked in, its time is a run-time input)."""
    names = [p.name for p in step.inputs]
    k = names.index("sample")

    def fn(*args):
        t = args[k][0]
        sample = flatten_sample(reference(t))
        finite_t = jnp.isfinite(t)
        sample = jnp.where(finite_t, sample, jnp.full(sample.shape, jnp.nan))
        return step.fn(*args[:k], sample.reshape(np.shape(step.example[k])), *args[k + 1 :])

    inputs = list(step.inputs)
    inputs[k] = Port("t", (1,), "the time (s) at which the baked-in reference is evaluated")
    example = list(step.example)
    example[k] = np.zeros(1)
    ref_name = getattr(reference, "__name__", type(reference).__name__)
    return Export(prefix or step.prefix + "_mission", step.title + f", following the reference {ref_name}", fn,
                  tuple(inputs), step.outputs, step.provenance + " with the reference traced in", tuple(example))


def sphere_sample(sample) -> jax.Array:
    """``(q_d, q_d_dot, q_d_ddot)`` as the S^n step's flat sample."""
    return jnp.concatenate([jnp.ravel(x) for x in sample])


def lie_sample(sample) -> jax.Array:
    """``(g_d, xi_d, xi_d_dot)`` as :func:`lie_group`'s flat sample (a product's factors in order)."""
    g_d, xi_d, xi_d_dot = sample
    parts = g_d if isinstance(g_d, tuple) else (g_d,)
    return jnp.concatenate([jnp.ravel(x) for x in (*parts, xi_d, xi_d_dot)])
