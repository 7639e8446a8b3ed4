"""Batch closed-loop simulation on S^n: N rollouts at once, sharing one tabulated lift.

One step of the loop, for every state:

1. the lifted reference at the step's RK stage times is read from a table, computed once per
   block of steps for all states by Magnus steps of the fiber IVP (:func:`lift_table`,
   :func:`homtrack.sphere.lift.advance`);
2. the state takes an RK4 step of ``qddot = -|qdot|^2 q + f/m`` under Corollary 1's force;
3. ``(q, qdot)`` is projected back onto TS^n, so ``|q| = 1`` and ``q . qdot = 0`` hold to
   round-off at every step.

The formulas are written for one state; the layout (time blocks, state chunks stored
structure-of-arrays on one thread per CPU, saving by an outer scan) is the shared driver's,
:func:`homtrack.core.driver.run_blocks`.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core.compile import setup_jit
from homtrack.core.driver import NODES, run_blocks, scan_table, stage_row
from homtrack.core.integrators import RK4, rk_step
from homtrack.core.shapes import Array
from homtrack.core.validation import finite_rollouts
from homtrack.sphere import lift as lifts
from homtrack.sphere.control import tracking_force
from homtrack.sphere.plant import acceleration
from homtrack.sphere.space import project_state

Reference = Callable[[Array], tuple[Array, Array, Array]]


@dataclasses.dataclass(frozen=True)
class SphereRollout:
    """Saved samples of N closed-loop rollouts on S^n; the first sample is the initial state.

    Attributes (T saved times, N rollouts):
        t: ``(T,)`` times (s).
        q, qdot: ``(T, N, n+1)`` states.
        q_d, qd_dot: ``(T, n+1)`` reference.
        Rd, Rd_dot: ``(T, n+1, n+1)`` lifted reference (``Rd e_n = q_d``).
    """

    t: Array
    q: Array
    qdot: Array
    q_d: Array
    qd_dot: Array
    Rd: Array
    Rd_dot: Array

    @property
    def finite(self) -> np.ndarray:
        """``(N,)``: True for the rollouts whose every saved state is finite."""
        return finite_rollouts(self.q, self.qdot)

    @property
    def error(self) -> Array:
        """Configuration error ``e = Rd^T q`` (eq. ``sphere_error_map``): ``(T, N, n+1)``."""
        return jnp.einsum("tji,tnj->tni", self.Rd, self.q)

    @property
    def error_velocity(self) -> Array:
        """``e_dot = Rd_dot^T q + Rd^T qdot``: ``(T, N, n+1)``."""
        return jnp.einsum("tji,tnj->tni", self.Rd_dot, self.q) + jnp.einsum(
            "tji,tnj->tni", self.Rd, self.qdot
        )

    @property
    def position_error(self) -> Array:
        """``|q - q_d|`` (chordal distance, = 2 sin(angle / 2)): ``(T, N)``."""
        return jnp.linalg.norm(self.q - self.q_d[:, None, :], axis=-1)

    @property
    def velocity_error(self) -> Array:
        """``|qdot - qd_dot|`` (rad/s): ``(T, N)``."""
        return jnp.linalg.norm(self.qdot - self.qd_dot[:, None, :], axis=-1)


def _closed_loop_field(ctx, y, kp, kd, mass):
    """Vector field of one state ``(q, qdot)`` under Corollary 1, for lift data ``ctx``."""
    Rd, Rd_dot, Rd_ddot = ctx
    q, qdot = y
    f = tracking_force(q, qdot, Rd, Rd_dot, Rd_ddot, kp, kd, mass)
    return qdot, acceleration(q, qdot, f, mass)


def _lift_data(reference, Rd, t):
    _, qd_dot, qd_ddot = reference(t)
    Rd_dot, Rd_ddot = lifts.derivatives(Rd, qd_dot, qd_ddot)
    return Rd, Rd_dot, Rd_ddot


def lift_stage_context(reference, Rd: Array, t: Array, dt: Array) -> Callable[[float], tuple[Array, Array, Array]]:
    """Stage context for an RK step from ``t`` of size ``dt``: ``c -> (Rd, Rd_dot, Rd_ddot)`` at
    ``t + c dt``, the lift advanced from ``(t, Rd)`` by one Magnus step, computed once per node."""
    cache: dict[float, tuple[Array, Array, Array]] = {}

    def context(c: float):
        if c not in cache:
            Rc = Rd if c == 0.0 else lifts.advance(reference, Rd, t, c * dt)
            cache[c] = _lift_data(reference, Rc, t + c * dt)
        return cache[c]

    return context


def lift_table(reference: Reference, R0: Array, t0: Array, dt: Array, num_steps: int,
               nodes: tuple[float, ...] = NODES, extra_times: Array | None = None):
    """The lift data at the RK stage times of ``num_steps`` steps from ``(t0, R0)``, shared by
    every state: ``(Rd, Rd_dot, Rd_ddot)`` each ``(num_steps, len(nodes), n+1, n+1)`` at
    ``t0 + (k + c) dt``, and the lift at the end, ``(n+1, n+1)``.

    The same Magnus steps as :func:`lift_stage_context`, arranged so that only the chain
    ``R_{k+1} = apply_step(R_k, .)`` is sequential: the reference, the Magnus exponentials and the
    derivatives are evaluated for all steps at once (``vmap`` over time). The reference is called
    once, on every time the block reads it, so its program appears once in the block's (a spline
    reference's is large: compiling one copy instead of about ten is most of the block's
    compilation). ``extra_times`` (``(m,)``), if given, are evaluated in the same call and their
    ``(q_d, qd_dot, qd_ddot)`` returned third.
    """
    times = t0 + dt * jnp.arange(num_steps, dtype=dt.dtype)
    middle = [c for c in nodes if c not in (0.0, 1.0)]
    # Per step: the Magnus times of the step, then those of each partial step to t + c dt.
    stamps = [*lifts.magnus_times(times, dt)]
    for c in middle:
        stamps += lifts.magnus_times(times, c * dt)[1:]
    T = jnp.stack(stamps, axis=1)
    flat = T.reshape(-1) if extra_times is None else jnp.concatenate([T.reshape(-1), extra_times])
    values = jax.vmap(reference)(flat)
    q, qdot, qddot = (v[: T.size].reshape(*T.shape, -1) for v in values)

    def at(*cols):  # the reference at the given stamp columns, (num_steps, len(cols), n+1) each
        cols = jnp.asarray(cols)
        return q[:, cols], qdot[:, cols]

    full = jax.vmap(lifts.magnus_step_from, in_axes=(0, 0, None))(*at(0, 1, 2, 3), dt)

    def chain(R, step):
        R1 = lifts.apply_step(R, step)
        return R1, R

    R_end, R_start = jax.lax.scan(chain, R0, full)
    per_node = []
    for c in nodes:
        if c == 0.0:
            Rc, k = R_start, 0
        elif c == 1.0:
            Rc, k = jnp.concatenate([R_start[1:], R_end[None]]), 3
        else:
            j = 4 + 3 * middle.index(c)
            partial = jax.vmap(lifts.magnus_step_from, in_axes=(0, 0, None))(*at(0, j, j + 1, j + 2), c * dt)
            Rc, k = jax.vmap(lifts.apply_step)(R_start, partial), j + 2
        per_node.append((Rc, *lifts.derivatives(Rc, qdot[:, k], qddot[:, k])))
    table = tuple(jnp.stack(x, axis=1) for x in zip(*per_node))
    if extra_times is None:
        return table, R_end
    return table, R_end, tuple(v[T.size:] for v in values)


def _state_step(params, ctx, y):
    """One RK4 step of one state ``y = (q, qdot)``, ``(n+1,)`` each, with the stage lift data
    ``ctx`` (each ``(len(NODES), n+1, n+1)``), then the projection onto TS^n."""
    kp, kd, mass, dt = params
    field = lambda cx, yy: _closed_loop_field(cx, yy, kp, kd, mass)  # noqa: E731
    return project_state(*rk_step(RK4, field, functools.partial(stage_row, ctx), y, dt))


# The chunk's states are donated: the driver replaces them by the result, which reuses their buffers.
@functools.partial(jax.jit, static_argnames=("save_every",), donate_argnames=("q", "qdot"))
def _run_chunk(params, table, q, qdot, *, save_every: int):
    """Advance one chunk of states, stored structure-of-arrays ``(n+1, C)``, through a block of
    the lift table (``(m save_every, nodes, n+1, n+1)`` leaves); returns the final states and the
    ``m`` saved samples ``(m, n+1, C)`` (one every ``save_every`` steps)."""
    # The state axis is last: each component is a contiguous (C,) vector, so the vmapped stage
    # arithmetic runs on full SIMD lanes and a chunk's working set stays in cache.
    step = jax.vmap(functools.partial(_state_step, params), in_axes=(None, -1), out_axes=-1)
    return scan_table(step, (q, qdot), table, save_every)


@functools.partial(jax.jit, static_argnames=("reference", "num_steps", "save_every"))
def _table_block(reference, R0, t0, dt, *, num_steps: int, save_every: int):
    """The lift table of one time block and the reference sampled at its save times."""
    t_s = t0 + dt * save_every * jnp.arange(1, num_steps // save_every + 1, dtype=dt.dtype)
    table, R_end, (qd, qd_dot, qd_ddot) = lift_table(reference, R0, t0, dt, num_steps, extra_times=t_s)
    Rd_s = jnp.concatenate([table[0][save_every::save_every, 0], R_end[None]])
    Rd_dot_s, _ = lifts.derivatives(Rd_s, qd_dot, qd_ddot)
    return table, R_end, (t_s, qd, qd_dot, Rd_s, Rd_dot_s)


@functools.partial(setup_jit, static_argnames=("reference",))
def _reference_sample(reference, Rd, t):
    qd, qd_dot, qd_ddot = reference(t)
    Rd_dot, _ = lifts.derivatives(Rd, qd_dot, qd_ddot)
    return t, qd, qd_dot, Rd, Rd_dot


def rollout(
    reference: Reference,
    q0: Array,
    qdot0: Array,
    R0: Array,
    *,
    kp: float,
    kd: float,
    mass: float,
    t0: float,
    dt: float,
    num_steps: int,
    save_every: int,
    progress: bool = False,
    chunk: int = 1024,
    workers: int | None = None,
) -> SphereRollout:
    """Unchecked core of :func:`homtrack.sphere.simulate` (inputs already validated).

    Layout, not mathematics, is decided here: the formulas are written for one state and
    ``vmap``-ed. Time runs in blocks of about :data:`BLOCK_STEPS` steps; for each block the lift
    is tabulated once at the RK stage times (:func:`lift_table`, shared by every state), then the
    states advance through it in chunks of ``chunk`` stored structure-of-arrays ``(n+1, chunk)``
    (a chunk's working set stays in cache: XLA on CPU materialises each intermediate of the
    vmapped step), on ``workers`` threads at once (default: one per CPU; XLA runs each call on
    the calling thread). The last chunk is padded so that all chunks share one compilation.

    The states' dtype sets the arithmetic: float32 states run the loop in float32, with the lift
    computed in float64 and rounded once into the table.
    """
    q0, qdot0 = jnp.asarray(q0), jnp.asarray(qdot0)
    dtype = q0.dtype
    params = tuple(jnp.asarray(x, dtype=dtype) for x in (kp, kd, mass, dt))
    t_start, h = jnp.asarray(t0, dtype=jnp.float64), jnp.asarray(dt, dtype=jnp.float64)
    R = jnp.asarray(R0, dtype=jnp.float64)
    first = _reference_sample(reference, R, t_start)

    def block(done: int, m: int):
        nonlocal R
        table, R, ref_samples = _table_block(reference, R, t_start + h * (done * save_every), h,
                                             num_steps=m * save_every, save_every=save_every)
        table = jax.tree_util.tree_map(lambda x: x.astype(dtype), table)
        return (lambda y: _run_chunk(params, table, *y, save_every=save_every)), ref_samples

    (q, qdot), ref = run_blocks(block, (q0, qdot0), num_samples=num_steps // save_every, save_every=save_every,
                                chunk=chunk, workers=workers, progress=progress)
    t, qd, qd_dot, Rd, Rd_dot = (jnp.concatenate([f[None], x]) for f, x in zip(first, ref))
    return SphereRollout(t=t, q=q, qdot=qdot, q_d=qd, qd_dot=qd_dot, Rd=Rd, Rd_dot=Rd_dot)


def force_at_samples(reference: Reference, rollout: SphereRollout, kp: float, kd: float, mass: float) -> Array:
    """Corollary 1's force at every saved sample, ``(T, N, n+1)`` (N): the force the loop applied
    at those instants, recomputed from the saved states and the lift (``Rd``, ``Rd_dot`` saved;
    ``Rd_ddot`` from the reference's jet), for effort plots."""
    return _force_at_samples(reference, rollout.t, rollout.Rd, rollout.q, rollout.qdot, kp, kd, mass)


@functools.partial(jax.jit, static_argnames=("reference",))
def _force_at_samples(reference, t, Rd, q, qdot, kp, kd, mass):
    _, qd_dot, qd_ddot = jax.vmap(reference)(t)
    Rd_dot, Rd_ddot = lifts.derivatives(Rd, qd_dot, qd_ddot)

    def at(Rd, R1, R2, q, qdot):
        return tracking_force(q, qdot, Rd[None], R1[None], R2[None], kp, kd, mass)

    return jax.vmap(at)(Rd, Rd_dot, Rd_ddot, q, qdot)


def as_numpy(r: SphereRollout) -> dict[str, np.ndarray]:
    """The rollout's arrays as a dict of numpy arrays (for saving with ``np.savez``)."""
    return {f.name: np.asarray(getattr(r, f.name)) for f in dataclasses.fields(r)}
