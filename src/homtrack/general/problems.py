"""Tracking problems on user-defined spaces, shipped as data for demos, tests and the study:
each a :class:`HomogeneousSpace`, a Theorem 1 design, a reference and (Remark 1) the actual
system, with a sampler of initial states that covers the space (:func:`random_states`).

* ``stiefel``: V_2(R^4) (orthonormal 2-frames in R^4; not a Lie group), a frame tumbling along a
  one-parameter subgroup with varying speed;
* ``double_pendulum``: a fully-actuated spherical double pendulum on S^2 x S^2 under gravity, whose
  kinetic energy couples the links, through Remark 1's feedback transformation
  (eq. ``feedback_transformation``) onto the invariant product metric;
* ``hyperbolic`` (H^2, non-compact), ``pointing`` (R^3 x S^2), ``sphere_pair`` (S^2 x S^2),
  ``spherical_pendulum`` and ``heavy_top`` (Remark 1 under gravity).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core import validation as check
from homtrack.core.compile import setup_jit
from homtrack.general import control as gc
from homtrack.general import spaces as S
from homtrack.general.space import HomogeneousSpace, expm


@dataclasses.dataclass(frozen=True, eq=False)
class OrbitReference:
    """``q_d(t) = Phi(g(t), 0_Q)``, ``g(t) = expm(s(t) A)`` with ``s(t) = sin(0.7 t) + 0.4 t``.

    The derivatives go through the group in closed form, ``g' = s' A g`` and
    ``g'' = (s'^2 A^2 + s'' A) g`` (A commutes with its exponential), and then through the action
    by autodiff along the curve ``r -> g + r g' + r^2 g'' / 2``, which has g's 2-jet: one matrix
    exponential per call, not two derivatives of its scaling-and-squaring loops."""

    space: HomogeneousSpace
    A: np.ndarray

    @staticmethod
    def _s(t):
        return jnp.sin(0.7 * t) + 0.4 * t

    def position(self, t):
        return self.space.action(expm(self._s(t) * jnp.asarray(self.A)), jnp.asarray(self.space.origin))

    def __call__(self, t):
        (s, s1), (_, s2) = jax.jvp(lambda u: jax.jvp(self._s, (u,), (jnp.ones_like(u),)), (t,), (jnp.ones_like(t),))
        A = jnp.asarray(self.A)
        g = expm(s * A)
        g1 = s1 * (A @ g)
        g2 = (s1 * s1 * (A @ A) + s2 * A) @ g
        o = jnp.asarray(self.space.origin)
        curve = lambda r: self.space.action(g + r * g1 + 0.5 * r * r * g2, o)  # noqa: E731
        r0 = jnp.zeros_like(t)
        (q, v), (_, a) = jax.jvp(lambda r: jax.jvp(curve, (r,), (jnp.ones_like(r),)), (r0,), (jnp.ones_like(r0),))
        return q, v, a


@dataclasses.dataclass(frozen=True, eq=False)
class PendulumReference:
    """Both links sweep: link 1 on a tilted circle, link 2 on a figure-eight (unit vectors)."""

    def position(self, t):
        a = 0.6 + 0.3 * jnp.sin(0.5 * t)
        q1 = jnp.stack([jnp.sin(a) * jnp.cos(0.8 * t), jnp.sin(a) * jnp.sin(0.8 * t), -jnp.cos(a)])
        lon, lat = 1.0 * jnp.sin(0.6 * t), 0.5 * jnp.sin(1.2 * t)
        q2 = jnp.stack([jnp.cos(lat) * jnp.cos(lon), jnp.cos(lat) * jnp.sin(lon), jnp.sin(lat)])
        return jnp.concatenate([q1, q2])

    def __call__(self, t):
        (q, v), (_, a) = jax.jvp(lambda s: jax.jvp(self.position, (s,), (jnp.ones_like(s),)), (t,), (jnp.ones_like(t),))
        return q, v, a


@dataclasses.dataclass(frozen=True, eq=False)
class Problem:
    """One tracking problem: the invariant space and design, a reference, and (Remark 1) the actual
    system, with the spread of random initial configurations (``random_states``)."""

    label: str
    space: HomogeneousSpace
    design: gc.TrackingDesign
    reference: object
    actual: gc.ActualSystem | None = None
    spread: float = 3.0


def _orbit(space, coeffs):
    return OrbitReference(space, np.asarray(space.algebra(jnp.asarray(np.asarray(coeffs, dtype=float)))))


def stiefel_problem() -> Problem:
    sp = S.stiefel_space(4, 2)
    design = gc.TrackingDesign(S.stiefel_navigation(4, 2, (8.0, 4.0)), kd=4.0)
    return Problem("V_2(R^4), Theorem 1 by autodiff", sp, design, _orbit(sp, [0.8, -0.5, 0.3, 0.6, -0.4, 0.7]))


PENDULUM = dict(m1=1.0, m2=0.6, l1=1.0, l2=0.8, gravity=9.81)


def pendulum_problem() -> Problem:
    m1, m2, l1, l2, g0 = (PENDULUM[k] for k in ("m1", "m2", "l1", "l2", "gravity"))
    base = S.sphere_product_space()
    invariant = HomogeneousSpace(
        name="S^2 x S^2 (invariant product metric)", constraint=base.constraint, basis=base.basis,
        action=base.action, origin=base.origin,
        metric=lambda q: jnp.diag(jnp.array([(m1 + m2) * l1**2] * 3 + [m2 * l2**2] * 3)),
        complement=base.complement,
    ).validate()
    up = jnp.array([0.0, 0.0, 1.0])
    actual = gc.ActualSystem(
        metric=S.spherical_double_pendulum_metric(m1, m2, l1, l2),
        force=lambda q, qd: -g0 * jnp.concatenate([(m1 + m2) * l1 * up, m2 * l2 * up]),
    )
    design = gc.TrackingDesign(S.sphere_product_navigation(12.0, 4.0), kd=4.0)
    return Problem("spherical double pendulum under gravity, Remark 1", invariant, design, PendulumReference(), actual)


def hyperbolic_problem() -> Problem:
    # An elliptic one-parameter subgroup (rotation part dominates the boost): a bounded orbit.
    sp = S.hyperbolic_plane(mass=1.0)
    return Problem("H^2 = SO+(2,1)/SO(2), non-compact", sp, gc.TrackingDesign(S.hyperbolic_navigation(4.0), kd=4.0),
                   _orbit(sp, [0.5, 0.2, 1.0]), spread=1.0)


def pointing_problem() -> Problem:
    sp = S.position_pointing_space(mass=2.0, inertia=0.5)
    design = gc.TrackingDesign(S.position_pointing_navigation((4.0, 4.0, 6.0), 4.0), kd=4.0)
    return Problem("R^3 x S^2, position + pointing (5 DOF)", sp, design, _orbit(sp, [0.3, -0.2, 0.1, 0.7, -0.4, 0.5]))


def sphere_pair_problem() -> Problem:
    sp = S.sphere_product_space(1.0, 0.5)
    design = gc.TrackingDesign(S.sphere_product_navigation(6.0, 3.0), kd=4.0)
    return Problem("S^2 x S^2, product metric", sp, design, _orbit(sp, [0.6, -0.3, 0.8, -0.7, 0.5, 0.4]))


def spherical_pendulum_problem() -> Problem:
    sp = S.sphere_space(2, mass=1.0)
    return Problem("spherical pendulum under gravity, Remark 1", sp,
                   gc.TrackingDesign(S.sphere_navigation(2, 6.0), kd=4.0), _orbit(sp, [0.9, -0.6, 0.4]),
                   actual=S.spherical_pendulum(mass=0.8, length=1.2))


def heavy_top_problem() -> Problem:
    sp = S.so3_space(np.eye(3))  # the bi-invariant design metric; the body is not isotropic
    design = gc.TrackingDesign(S.stiefel_navigation(3, 3, (6.0, 5.0, 4.0)), kd=4.0)
    actual = S.heavy_top(np.diag([0.3, 0.5, 0.7]), mass=1.0, offset=(0.05, -0.02, 0.2))
    return Problem("heavy top, J != design metric, gravity, Remark 1", sp, design,
                   _orbit(sp, [0.7, -0.4, 0.9]), actual=actual)


# Each factory builds its problem once per process: a space compares by identity, so the study, the
# demo and a user's own simulate of one problem then share its compiled programs (the space's
# checks and derivations at construction are not repeated either). A problem is immutable.
PROBLEMS = {name: functools.cache(factory) for name, factory in {
    "stiefel": stiefel_problem,
    "double_pendulum": pendulum_problem,
    "hyperbolic": hyperbolic_problem,
    "pointing": pointing_problem,
    "sphere_pair": sphere_pair_problem,
    "spherical_pendulum": spherical_pendulum_problem,
    "heavy_top": heavy_top_problem,
}.items()}


def random_states(space: HomogeneousSpace, key, num: int, speed: float, spread: float = 3.0):
    """``num`` states: ``q = Phi(expm(sum c_i B_i), 0_Q)`` with ``c ~ N(0, spread^2)`` (on a compact
    space this covers it), and ``qdot`` an isotropic Gaussian of std ``speed`` projected onto T_q Q;
    ``speed`` and ``spread`` must be >= 0 (else a ValueError). Returns ``(q, qdot)``, ``(num, N)`` each."""
    return _random_states(space, key, num, check.nonnegative("speed", speed), check.nonnegative("spread", spread))


@functools.partial(setup_jit, static_argnames=("space", "num"))
def _random_states(space: HomogeneousSpace, key, num: int, speed: float, spread: float):
    m = space.basis.shape[0]
    k1, k2 = jax.random.split(key)
    coeffs = spread * jax.random.normal(k1, (num, m))
    q = jax.vmap(lambda c: space.action(expm(space.algebra(c)), jnp.asarray(space.origin)))(coeffs)
    v = speed * jax.random.normal(k2, q.shape)
    return q, jax.vmap(space.project)(q, v)
