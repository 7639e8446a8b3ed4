"""Batch closed-loop simulation on a user-defined homogeneous space under Theorem 1.

State ``(q, qdot)`` in the embedding, RK4 then projection back onto TQ (Gauss-Newton on the
constraint, kappa-orthogonal velocity projection); the general lift is advanced alongside, once
per RK stage for all states. With ``actual`` given, the plant is that (non-invariant, forced)
system and the controller's output passes through Remark 1's feedback transformation.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from homtrack.core.integrators import RK4, rk_step
from homtrack.core.shapes import Array
from homtrack.general import control
from homtrack.general.space import HomogeneousSpace


@dataclasses.dataclass(frozen=True)
class GeneralRollout:
    """``t (T,)``, ``q, qdot (T, N, ambient)``, ``q_d, qd_dot (T, ambient)``, lift ``g_d (T, d, d)``."""

    t: Array
    q: Array
    qdot: Array
    q_d: Array
    qd_dot: Array
    g_d: Array


def _closed_loop(space, design, actual):
    def one(ctx, y):
        g_d, Xi, Xi_dot = ctx
        q, qdot = y
        f = control.tracking_force(space, design, q, qdot, g_d, Xi, Xi_dot)
        if actual is None:
            return qdot, space.acceleration(q, qdot, space.sharp(q, f))
        u = control.feedback_transformation(space, actual, q, qdot, f)
        return qdot, control.actual_acceleration(space, actual, q, qdot, u)

    return jax.vmap(one, in_axes=(None, 0))


@functools.partial(jax.jit, static_argnames=("space", "design", "actual", "reference", "num_samples", "save_every"))
def _run(space, design, actual, reference, carry, dt, t0, *, num_samples, save_every):
    field = _closed_loop(space, design, actual)
    project = jax.vmap(space.project_state)

    def step(c, _):
        k, g, q, qdot = c
        t = t0 + k * dt
        cache = {}

        def context(cc):
            if cc not in cache:
                gc = g if cc == 0.0 else control.lift_step(space, reference, g, t, cc * dt)
                qd, qdd, qddd = reference(t + cc * dt)
                Xi, Xi_dot = control.lift_velocity(space, gc, qd, qdd, qddd)
                cache[cc] = (gc, Xi, Xi_dot)
            return cache[cc]

        q, qdot = project(*rk_step(RK4, field, context, (q, qdot), dt, unroll=False))
        return (k + 1, context(1.0)[0], q, qdot), None

    def sample(c):
        k, g, q, qdot = c
        t = t0 + k * dt
        qd, qd_dot, _ = reference(t)
        return t, q, qdot, qd, qd_dot, g

    def outer(c, _):
        c, _ = jax.lax.scan(step, c, None, length=save_every)
        return c, sample(c)

    return jax.lax.scan(outer, carry, None, length=num_samples)[1], sample(carry)


def simulate(space: HomogeneousSpace, design: control.TrackingDesign, reference, q0, qdot0, *, t_final: float, dt: float,
             save_every: int = 1, t0: float = 0.0, g0=None, actual: control.ActualSystem | None = None) -> GeneralRollout:
    """N rollouts of ``nabla_qdot qdot = kappa^sharp(f)`` (or of ``actual`` through Remark 1) under
    Theorem 1, tracking ``reference(t) -> (q_d, q_d_dot, q_d_ddot)`` (ambient vectors).

    ``q0, qdot0 (N, ambient)`` are projected onto TQ first; ``g0`` is the lift at ``t0``
    (default: the identity corrected onto the fiber over ``q_d(t0)``)."""
    from homtrack.core import validation as check

    dt = check.positive("dt", dt)
    t_final = check.positive("t_final", t_final)
    save_every = check.positive_int("save_every", save_every)
    num = check.num_steps(t_final, dt, save_every)
    q0_ = check.as_array("q0", q0, ndim=2, last=space.ambient_dim)
    qd0_ = check.as_array("qdot0", qdot0, ndim=2, last=space.ambient_dim)
    if q0_.shape != qd0_.shape:
        raise ValueError(f"qdot0 must have the shape of q0 {q0_.shape}, got {qd0_.shape}")
    q, qdot = jax.vmap(space.project_state)(jnp.asarray(q0_), jnp.asarray(qd0_))
    if g0 is None:
        g0 = control.correct_fiber(space, jnp.eye(space.group_size), reference(jnp.asarray(t0))[0], iterations=8)
    carry = (jnp.asarray(0, dtype=jnp.int64), jnp.asarray(g0), q, qdot)
    samples, first = _run(space, design, actual, reference, carry, jnp.asarray(dt), jnp.asarray(t0),
                          num_samples=num // save_every, save_every=save_every)
    out = [jnp.concatenate([f[None], s]) for f, s in zip(first, samples)]
    return GeneralRollout(*out)
