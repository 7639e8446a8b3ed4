"""Theorem 1 (eq. ``mechanical_tracking_control``) on a user-defined homogeneous space, the
general horizontal lift, and Remark 1's feedback transformation (eq. ``feedback_transformation``).

The lift is passed as its 2-jet at the current time: ``g_d (d, d)``, its body velocity
``Xi = g_d^-1 g_d_dot`` and ``Xi_dot`` (algebra matrices). Any curve with that jet gives the same
covariant derivatives, so the second-order polynomial with that jet is used.
"""

from __future__ import annotations

import copy
import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core import linalg
from homtrack.core.shapes import Array
from homtrack.general.space import HomogeneousSpace, expm, metric_facts

Potential = Callable[[Array], Array]
MetricField = Callable[[Array], Array]


@dataclasses.dataclass(frozen=True, eq=False)
class TrackingDesign:
    """Theorem 1's design data: a ``0_Q``-navigation function ``P(q) -> ()`` and a dissipation
    metric ``nu(q) -> (N, N)`` (by default ``kd`` times the space's metric)."""

    potential: Potential
    kd: float = 1.0
    dissipation: MetricField | None = None

    def nu(self, space: HomogeneousSpace, q: Array) -> Array:
        return self.kd * space.metric(q) if self.dissipation is None else self.dissipation(q)


def inverse_lift_jet(g_d: Array, Xi: Array, Xi_dot: Array, *,
                     inverse: Callable[[Array], Array] = linalg.inv) -> tuple[Array, Array, Array]:
    """``(A0, A1, A2)``, each ``(d, d)``, with ``g_d(r)^-1 = A0 + r A1 + r^2 A2`` to second order for
    the lift with 2-jet ``(g_d, g_d Xi, g_d (Xi^2 + Xi_dot))``: ``A0 = g_d^-1``, ``A1 = -Xi g_d^-1``,
    ``A2 = (Xi^2 - Xi_dot) g_d^-1 / 2``. Only this jet enters Theorem 1 (the covariant derivative at
    ``r = 0`` uses two derivatives of ``e^q`` and one of ``X^qdot``), and the polynomial is far
    cheaper to differentiate than a matrix exponential and an inverse. It depends on the lift
    alone, so a batch loop computes it once per RK stage for all states (the lift table).
    ``inverse``: the group's inverse (:meth:`HomogeneousSpace.group_inverse` exploits its blocks)."""
    g_inv = inverse(g_d)
    return g_inv, -Xi @ g_inv, 0.5 * (Xi @ Xi - Xi_dot) @ g_inv


def _inverse_curve(jet) -> Callable[[Array], Array]:
    A0, A1, A2 = jet
    return lambda r: A0 + r * (A1 + r * A2)


def error_state(space: HomogeneousSpace, q, qdot, g_d, Xi, Xi_dot) -> tuple[Array, Array]:
    """``e = Phi(g_d^-1, q)`` (eq. ``error_curve``) and ``e_dot`` for the moving lift."""
    gd_inv = _inverse_curve(inverse_lift_jet(g_d, Xi, Xi_dot, inverse=space.group_inverse))
    curve = lambda r: space.action(gd_inv(r), q + r * qdot)  # noqa: E731
    return jax.jvp(curve, (jnp.zeros(()),), (jnp.ones(()),))


def tracking_force(space: HomogeneousSpace, design: TrackingDesign, q, qdot, g_d, Xi, Xi_dot) -> Array:
    """Theorem 1, eq. ``mechanical_tracking_control``, as an ambient covector ``(N,)`` at ``q``:

    ``f = -dPhi*_{g_d^-1}(dP(e) + nu^flat(e_dot) + kappa^flat(nabla_{e^q'}(e^q' + 2 X^qdot)))``

    with ``e^q(r) = Phi(g_d(r)^-1, q)`` and ``X^qdot(r) = dPhi_{g_d(r)^-1}(qdot)``, all derivatives
    by autodiff and the covariant derivative from the space's Levi-Civita connection. ``f`` is
    defined up to the annihilator of ``T_q Q``; ``space.sharp(q, f)`` is the acceleration it asks for.
    The lift ``g_d (d, d)`` enters through its 2-jet (:func:`inverse_lift_jet`).
    """
    jet = inverse_lift_jet(g_d, Xi, Xi_dot, inverse=space.group_inverse)
    return tracking_force_from_jet(space, design, q, qdot, jet)


def tracking_force_from_jet(space: HomogeneousSpace, design: TrackingDesign, q, qdot, jet, *,
                            tangent: bool = True) -> Array:
    """:func:`tracking_force` for the lift given by ``jet = inverse_lift_jet(g_d, Xi, Xi_dot)``.

    ``tangent=False`` skips the kappa-projection of the covariant derivative onto ``T_e Q``. What it
    removes is ``M^-1 C(e)^T mu``, whose covector ``C(e)^T mu`` vanishes on ``T_e Q``, and pulled back
    by ``dPhi_{g_d^-1}`` (which maps ``T_q Q`` onto ``T_e Q``) it still vanishes on ``T_q Q``. So the
    force changes only in the annihilator of ``T_q Q``, which a plant that solves for the
    constraint's multiplier (:meth:`HomogeneousSpace.force_acceleration`) or applies ``sharp``
    ignores: the closed loop saves a Gram solve per stage. (A caller that needs the force itself,
    e.g. to saturate its norm, keeps the default.)"""
    gd_inv = _inverse_curve(jet)

    def e_q(r):
        return space.action(gd_inv(r), q)

    def X(r):
        return jax.jvp(lambda x: space.action(gd_inv(r), x), (q,), (qdot,))[1]

    def Y(r):
        return jax.jvp(e_q, (r,), (jnp.ones_like(r),))[1] + 2.0 * X(r)

    r0 = jnp.zeros(())
    e = e_q(r0)
    e_dot = jax.jvp(e_q, (r0,), (jnp.ones(()),))[1] + X(r0)
    cov = space.covariant_derivative(e_q, Y, r0, tangent=tangent)
    omega = jax.grad(design.potential)(e) + design.nu(space, e) @ e_dot + space.flat(e, cov)
    # -dPhi*_{g_d^-1}(omega) = -omega o dPhi_{g_d^-1}: a vector-Jacobian product.
    _, vjp = jax.vjp(lambda x: space.action(jet[0], x), q)
    return -vjp(omega)[0]


def error_dynamics(space: HomogeneousSpace, design: TrackingDesign, e: Array, e_dot: Array) -> Array:
    """``nabla_{e_dot} e_dot = -kappa^sharp(dP(e) + nu^flat(e_dot))`` (eq. ``mechanical_error_dynamics``),
    returned as the tangent vector."""
    return -space.sharp(e, jax.grad(design.potential)(e) + design.nu(space, e) @ e_dot)


# --- the general horizontal lift (Proposition 2 with a fiber correction, Remark 3) -----------
def _horizontal_coeffs(space: HomogeneousSpace, g: Array, q_d: Array, qd_dot: Array) -> Array:
    v = jax.jvp(lambda x: space.action(space.group_inverse(g), x), (q_d,), (qd_dot,))[1]
    return jnp.asarray(space.complement_action_pinv) @ v


def lift_velocity(space: HomogeneousSpace, g: Array, q_d: Array, qd_dot: Array, qd_ddot: Array, g_dot_dir: Array | None = None):
    """Body velocity ``Xi in q`` of the horizontal lift through ``g`` and its time derivative."""
    Q = jnp.asarray(space.complement)

    def xi_of(g_, q_, v_):
        return jnp.einsum("i,ijk->jk", _horizontal_coeffs(space, g_, q_, v_), Q)

    Xi = xi_of(g, q_d, qd_dot)
    _, Xi_dot = jax.jvp(xi_of, (g, q_d, qd_dot), (g @ Xi, qd_dot, qd_ddot))
    return Xi, Xi_dot


def correct_fiber(space: HomogeneousSpace, g: Array, q_d: Array, iterations: int = 3) -> Array:
    """Newton steps ``g <- g expm(X)``, ``X in q``, until ``Phi(g, 0_Q) = q_d`` to round-off."""
    o = jnp.asarray(space.origin)
    Q = jnp.asarray(space.complement)
    pinv = jnp.asarray(space.complement_action_pinv)

    def newton(_, g):
        c = pinv @ (space.action(space.group_inverse(g), q_d) - o)
        return g @ expm(jnp.einsum("i,ijk->jk", c, Q))

    # a loop, not unrolled: the step (an inverse, the action, an exponential) compiles once
    return jax.lax.fori_loop(0, iterations, newton, g)


LIFT_NODES = (0.0, 0.5, 1.0)
"""Fractions of a lift step ``h`` at which :func:`lift_step_sampled` needs the reference's jet."""


def lift_step_sampled(space: HomogeneousSpace, g: Array, h: Array, jets) -> Array:
    """Advance the lift ``g`` by ``h`` given the reference's jet ``jets = (q_d, q_d_dot, q_d_ddot)``,
    each ``(3, N)``, at ``t + h * LIFT_NODES``: RK4 in the chart ``u -> g expm(u)`` on
    ``u_dot = dexp^-1_{-u}(Xi)``, then the fiber correction (so the lift stays exact).

    Taking samples rather than the reference lets a caller evaluate the reference once, batched,
    for every lift step and stage context it needs (one traced copy instead of one per call)."""
    q, v, a = jets

    def u_dot(i, u):
        Xi, _ = lift_velocity(space, g @ expm(u), q[i], v[i], a[i])
        c1 = u @ Xi - Xi @ u
        return Xi + 0.5 * c1 + (u @ c1 - c1 @ u) / 12.0

    u0 = jnp.zeros_like(g)
    k1 = u_dot(0, u0)
    k2 = u_dot(1, u0 + 0.5 * h * k1)
    k3 = u_dot(1, u0 + 0.5 * h * k2)
    k4 = u_dot(2, u0 + h * k3)
    g1 = g @ expm(h * (k1 + 2 * k2 + 2 * k3 + k4) / 6.0)
    return correct_fiber(space, g1, q[2])


def lift_step(space: HomogeneousSpace, reference, g: Array, t: Array, h: Array) -> Array:
    """Advance the lift from ``(t, g)`` by ``h`` (:func:`lift_step_sampled` on ``reference``'s jet)."""
    jets = jax.vmap(reference)(t + h * jnp.asarray(LIFT_NODES))
    return lift_step_sampled(space, g, h, jets)


# --- Remark 1: feedback transformation ----------------------------------------------------------
@dataclasses.dataclass(frozen=True, eq=False)
class ActualSystem:
    """A system on the same Q whose kinetic-energy metric ``metric(q) -> (N, N)`` need not be
    invariant, with extra forces ``force(q, qdot) -> (N,)`` (a covector, e.g. gravity)."""

    metric: MetricField
    force: Callable[[Array, Array], Array] | None = None


def _with_metric(space: HomogeneousSpace, metric: MetricField) -> HomogeneousSpace:
    # A copy, not dataclasses.replace: this runs while tracing, where __post_init__'s numpy
    # set-up cannot, and the group data are unchanged.
    other = copy.copy(space)
    inverse, spd = metric_facts(space, metric)
    object.__setattr__(other, "metric", metric)
    object.__setattr__(other, "metric_inverse", inverse)
    object.__setattr__(other, "metric_spd", spd)
    return other


def difference_tensor(space: HomogeneousSpace, actual: ActualSystem, q: Array, v: Array, *, a0: Array | None = None,
                      tangent: bool = True) -> Array:
    """``(nabla~ - nabla)(v, v)`` at ``q``: the two connections applied to one curve through q with
    velocity v; the curve's tangential acceleration cancels, leaving the tensor. ``a0``: the
    ambient acceleration of kappa's geodesic with velocity v (``space.acceleration(q, v, 0)``), if
    known. ``tangent=False`` leaves out the final kappa~-projection, i.e. returns the tensor plus
    some ``M~^-1 C^T mu``, whose ``kappa~^flat`` vanishes on ``T_q Q``."""
    other = _with_metric(space, actual.metric)
    if a0 is None:
        a0 = space.acceleration(q, v, jnp.zeros_like(v))  # a geodesic of kappa: nabla_v v = 0
    x = a0 + other.christoffel(q, v, v)
    return other.project(q, x) if tangent else x


def feedback_transformation(space: HomogeneousSpace, actual: ActualSystem, q, qdot, f_virtual, *,
                            tangent: bool = True) -> Array:
    """Eq. ``feedback_transformation``: the actual input that makes the actual system obey the
    invariant form ``nabla_qdot qdot = kappa^sharp(f_virtual)``:

    ``f = kappa~^flat((nabla~ - nabla)(qdot, qdot) + kappa^sharp(f_virtual)) - F``.

    The paper writes ``kappa~^flat((nabla~ - nabla)(qdot, qdot) - F + kappa~^sharp(f'))``; a force F
    is a covector, so it leaves ``kappa~^flat`` as ``-F``, and the invariant form needs
    ``kappa^sharp(f')`` (with ``kappa~^sharp`` the result would be ``nabla_qdot qdot = kappa~^sharp(f')``).
    The tests check that the actual system then follows the invariant dynamics exactly.

    ``tangent=False`` skips the difference tensor's kappa~-projection, which changes ``f`` only in
    the annihilator of ``T_q Q``: the actual plant's constraint multiplier absorbs it
    (:func:`actual_acceleration`), so the closed loop saves a Gram solve per stage.
    """
    other = _with_metric(space, actual.metric)
    a0, s = space.geodesic_acceleration_and_sharp(q, qdot, f_virtual)
    D = difference_tensor(space, actual, q, qdot, a0=a0, tangent=tangent)
    F = jnp.zeros_like(q) if actual.force is None else actual.force(q, qdot)
    return other.flat(q, D + s) - F


def actual_acceleration(space: HomogeneousSpace, actual: ActualSystem, q, qdot, f) -> Array:
    """Ambient ``q_ddot`` of the actual system ``nabla~_qdot qdot = kappa~^sharp(f + F)``."""
    other = _with_metric(space, actual.metric)
    F = jnp.zeros_like(q) if actual.force is None else actual.force(q, qdot)
    return other.force_acceleration(q, qdot, f + F)


def check_navigation(space: HomogeneousSpace, potential: Potential, *, num: int = 64, seed: int = 0,
                     steps: int = 4000, step_size: float = 0.02) -> None:
    """Look for a second local minimum of ``potential`` numerically; raise ``ValueError`` if found.

    Projected gradient descent (with retraction onto Q) from ``num`` random points of Q: a
    navigation function sends almost every start to ``0_Q``, so an end point away from it with
    vanishing gradient is a second local minimum (saddles attract only a null set of starts).
    """
    o = jnp.asarray(space.origin)

    @jax.jit
    def descend(c):
        q = space.action(expm(space.algebra(c)), o)

        def body(q, _):
            return space.retract(q - step_size * space.project(q, jax.grad(potential)(q))), None

        q = jax.lax.scan(body, q, None, length=steps)[0]
        return q, potential(q), jnp.linalg.norm(space.project(q, jax.grad(potential)(q)))

    coeffs = jnp.asarray(np.random.default_rng(seed).normal(scale=2.0, size=(num, space.basis.shape[0])))
    ends, values, grads = (np.asarray(x) for x in jax.vmap(descend)(coeffs))
    p0 = float(potential(o))
    bad = (np.abs(ends - np.asarray(o)).max(axis=-1) > 1e-4) & (grads < 1e-6)
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(
            f"{space.name}: the potential is not a navigation function: gradient descent from "
            f"{int(bad.sum())} of {num} random starts stops at another local minimum, e.g. q = "
            f"{np.round(ends[i], 6).tolist()} with P = {values[i]:.6g} (P(0_Q) = {p0:.6g})"
        )
