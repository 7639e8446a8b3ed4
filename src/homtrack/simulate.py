"""Batch closed-loop simulation on S^n: N rollouts at once, the lift advanced alongside.

One step of the loop, for all N states together:

1. the lifted reference is advanced once (it is shared by every rollout) to each RK stage
   time by one Magnus step of the fiber IVP (:func:`homtrack.lifts.advance`);
2. each state takes an RK4 step of ``qddot = -|qdot|^2 q + f/m`` under Corollary 1's force;
3. ``(q, qdot)`` is projected back onto TS^n, so ``|q| = 1`` and ``q . qdot = 0`` hold to
   round-off at every step.

Time is ``lax.scan``; the N states are ``vmap``-ed; saving every ``save_every`` steps is an
outer scan, so memory is O(N) plus the saved samples.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from homtrack import lifts
from homtrack.control.sphere import tracking_force
from homtrack.integrators import RK4, project_sphere_state, rk_step
from homtrack.plants.sphere import acceleration
from homtrack.typing import Array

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


def _step(reference, params, carry):
    kp, kd, mass, dt, t0 = params
    k, Rd, q, qdot = carry
    t = t0 + k * dt
    context = lift_stage_context(reference, Rd, t, dt)
    field = jax.vmap(lambda ctx, y: _closed_loop_field(ctx, y, kp, kd, mass), in_axes=(None, 0))
    q, qdot = project_sphere_state(rk_step(RK4, field, context, (q, qdot), dt))
    return k + 1, context(1.0)[0], q, qdot


def _sample(reference, params, carry):
    kp, kd, mass, dt, t0 = params
    k, Rd, q, qdot = carry
    t = t0 + k * dt
    qd, qd_dot, qd_ddot = reference(t)
    Rd_dot, _ = lifts.derivatives(Rd, qd_dot, qd_ddot)
    return t, q, qdot, qd, qd_dot, Rd, Rd_dot


@functools.partial(jax.jit, static_argnames=("reference", "num_samples", "save_every"))
def _run(reference, params, carry, *, num_samples: int, save_every: int):
    def inner(c, _):
        return _step(reference, params, c), None

    def outer(c, _):
        c, _ = jax.lax.scan(inner, c, None, length=save_every)
        return c, _sample(reference, params, c)

    return jax.lax.scan(outer, carry, None, length=num_samples)


@functools.partial(jax.jit, static_argnames=("reference",))
def _initial_sample(reference, params, carry):
    return _sample(reference, params, carry)


class _Progress:
    """A minimal stderr progress bar (no dependency), shown for runs of more than a few chunks."""

    def __init__(self, total: int, label: str) -> None:
        self.total, self.label, self.start = total, label, time.perf_counter()

    def update(self, done: int) -> None:
        frac = done / self.total
        el = time.perf_counter() - self.start
        eta = el / frac - el if frac > 0 else float("nan")
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\r{self.label} {100 * frac:5.1f}% |{bar:<30}| {el:6.1f} s, eta {eta:5.1f} s")
        if done >= self.total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def run_in_chunks(run_chunk, carry, total: int, progress: bool):
    """Produce ``total`` saved samples with ``run_chunk(carry, m) -> (carry, samples)``: in one
    call, or in about 20 equal chunks with a progress bar. Returns the last carry and the samples
    concatenated along the time axis."""
    chunk = total if not progress else max(1, -(-total // 20))
    bar = _Progress(total, "simulating") if progress else None
    pieces, done = [], 0
    while done < total:
        m = min(chunk, total - done)
        carry, samples = run_chunk(carry, m)
        pieces.append(samples)
        done += m
        if bar is not None:
            jax.block_until_ready(carry)
            bar.update(done)
    return carry, jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *pieces)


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
) -> SphereRollout:
    """Unchecked core of :func:`homtrack.sphere.simulate` (inputs already validated).

    More than ``chunk`` states run ``chunk`` at a time, each chunk over the whole horizon: the
    working set of a step then stays in cache (XLA on CPU materialises every intermediate of the
    vmapped step, so one (N, 3) pass per operation is memory-bound for large N), and the per-state
    cost stays flat in N. The last chunk is padded so that every chunk reuses one compilation.
    """
    N = jnp.shape(q0)[0]
    if N > chunk:
        return _chunked(lambda q, qd: rollout(reference, q, qd, R0, kp=kp, kd=kd, mass=mass, t0=t0, dt=dt,
                                              num_steps=num_steps, save_every=save_every, chunk=chunk),
                        (q0, qdot0), chunk, progress, shared=("t", "q_d", "qd_dot", "Rd", "Rd_dot"), batched=("q", "qdot"))
    dtype = jnp.asarray(q0).dtype
    params = tuple(jnp.asarray(x, dtype=dtype) for x in (kp, kd, mass, dt, t0))
    carry = (jnp.asarray(0, dtype=jnp.int64), jnp.asarray(R0, dtype), jnp.asarray(q0), jnp.asarray(qdot0))
    first = _initial_sample(reference, params, carry)
    _, samples = run_in_chunks(
        lambda c, m: _run(reference, params, c, num_samples=m, save_every=save_every),
        carry, num_steps // save_every, progress,
    )
    stacked = [jnp.concatenate([f[None], x]) for f, x in zip(first, samples)]
    t, q, qdot, qd, qd_dot, Rd, Rd_dot = stacked
    return SphereRollout(t=t, q=q, qdot=qdot, q_d=qd, qd_dot=qd_dot, Rd=Rd, Rd_dot=Rd_dot)


def _chunked(run, states, chunk: int, progress: bool, *, shared: tuple[str, ...], batched: tuple[str, ...]):
    """Run ``run(*states_chunk)`` on consecutive chunks of ``chunk`` states (leading axis of every
    leaf of ``states``) and join the rollouts: ``batched`` fields along their state axis (1),
    ``shared`` fields (the reference, the same for every chunk) from the first chunk."""
    leaves = jax.tree_util.tree_leaves(states)
    N = leaves[0].shape[0]
    bar = _Progress(N, "simulating") if progress else None
    outs = []
    for start in range(0, N, chunk):
        m = min(chunk, N - start)
        piece = jax.tree_util.tree_map(lambda a: a[start:start + m], states)
        if m < chunk:  # pad with copies of the first state: one compiled shape for every chunk
            piece = jax.tree_util.tree_map(lambda a: jnp.concatenate([a, jnp.repeat(a[:1], chunk - m, 0)]), piece)
        out = run(*piece)
        outs.append((out, m))
        if bar is not None:
            jax.block_until_ready(jax.tree_util.tree_leaves(getattr(out, batched[0])))
            bar.update(start + m)
    first = outs[0][0]
    joined = {name: jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs, axis=1),
                                           *[jax.tree_util.tree_map(lambda a, m=m: a[:, :m], getattr(o, name)) for o, m in outs])
              for name in batched}
    return dataclasses.replace(first, **joined)


def as_numpy(r: SphereRollout) -> dict[str, np.ndarray]:
    """The rollout's arrays as a dict of numpy arrays (for saving with ``np.savez``)."""
    return {f.name: np.asarray(getattr(r, f.name)) for f in dataclasses.fields(r)}
