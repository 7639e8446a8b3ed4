"""Plants on Lie groups and batch closed-loop simulation under Corollary 2.

A :class:`Plant` maps the controller's left-trivialised output ``tau`` to the acceleration
``xi_dot`` of the body velocity; :class:`EulerPoincare` is the abstract mechanical system of the
paper, and :class:`homtrack.lie.aerial.AerialRobot` the physical robot with gravity and actuator
wrench. One simulation step: the reference at the RK stage times is read from a table computed
once per block of steps for all states, every state takes an RKMK4 step (``vmap``), time is a
``lax.scan``; the layout (chunks, threads) is :func:`homtrack.core.driver.run_blocks`.
"""

from __future__ import annotations

import abc
import dataclasses
import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core import validation as check
from homtrack.core.integrators import RK4
from homtrack.core.shapes import Array
from homtrack.lie.control import errors, tracking_torque
from homtrack.lie.groups import LieGroup
from homtrack.lie.navigation import NavigationFunction
from homtrack.lie.plant import acceleration, rkmk_step
from homtrack.core.driver import run_blocks, scan_table, stage_row, stage_times

GroupReference = Callable[[Array], tuple[Any, Array, Array]]


class Plant(abc.ABC):
    """A fully-actuated mechanical system on ``group`` driven by a left-trivialised input."""

    group: LieGroup

    @abc.abstractmethod
    def acceleration(self, g: Any, xi: Array, tau: Array) -> Array:
        """``xi_dot`` for one state ``(g, xi)`` under the controller output ``tau`` (``(dim,)``)."""


@dataclasses.dataclass(frozen=True)
class EulerPoincare(Plant):
    """``I xi_dot = ad*_xi(I xi) + tau``, ``g_dot = g xi`` (``inertia`` as nested tuples)."""

    group: LieGroup
    inertia: tuple[tuple[float, ...], ...]

    def acceleration(self, g, xi, tau):
        inertia = np.asarray(self.inertia)
        return acceleration(self.group, xi, tau, jnp.asarray(inertia), jnp.asarray(np.linalg.inv(inertia)))


@dataclasses.dataclass(frozen=True)
class LieRollout:
    """Saved samples of N rollouts on a group; the first sample is the initial state.

    ``t (T,)``; ``g`` the states' configurations with leading ``(T, N)`` (a tuple for a
    product); ``xi (T, N, dim)``; ``g_d`` with leading ``(T,)``; ``xi_d (T, dim)``.
    """

    group: LieGroup
    t: Array
    g: Any
    xi: Array
    g_d: Any
    xi_d: Array

    @property
    def finite(self) -> np.ndarray:
        """``(N,)``: True for the rollouts whose every saved state is finite."""
        return check.finite_rollouts(self.g, self.xi)

    def _errors(self) -> tuple[Any, Array]:
        g_d = jax.tree_util.tree_map(lambda x: x[:, None], self.g_d)
        return errors(self.group, self.g, self.xi, g_d, self.xi_d[:, None])

    @property
    def error(self) -> Any:
        """``e = g_d^-1 g`` with leading ``(T, N)``."""
        return self._errors()[0]

    @property
    def xi_error(self) -> Array:
        """``xi_e = xi - Ad_{e^-1} xi_d``: ``(T, N, dim)``."""
        return self._errors()[1]

    @property
    def log_error_norm(self) -> Array:
        """``|log(e)|``: ``(T, N)``."""
        return jnp.linalg.norm(self.group.log(self.error), axis=-1)

    @property
    def xi_error_norm(self) -> Array:
        """``|xi_e|``: ``(T, N)``."""
        return jnp.linalg.norm(self.xi_error, axis=-1)


@dataclasses.dataclass(frozen=True)
class Gains:
    """Design data of Corollary 2: inertia ``I`` (the invariant metric), damping ``D``, and ``P``."""

    inertia: tuple[tuple[float, ...], ...]
    damping: tuple[tuple[float, ...], ...]
    nav: NavigationFunction


def _closed_loop_field(group: LieGroup, plant: Plant, gains: Gains):
    """``xi_dot`` of one state ``(g, xi)`` under Corollary 2, given the reference ``ctx``."""
    inertia, damping = jnp.asarray(gains.inertia), jnp.asarray(gains.damping)

    def one(ctx, g, xi):
        g_d, xi_d, xi_d_dot = ctx
        tau = tracking_torque(group, g, xi, g_d, xi_d, xi_d_dot, inertia, damping, gains.nav)
        return plant.acceleration(g, xi, tau)

    return one


@functools.partial(jax.jit, static_argnames=("reference", "num_steps", "save_every"))
def _reference_table(reference, t0, dt, *, num_steps: int, save_every: int):
    """The reference at the RK stage times of ``num_steps`` steps from ``t0`` (leaves
    ``(num_steps, nodes, ...)``, shared by every state), and at the block's save times."""
    table = jax.vmap(jax.vmap(reference))(stage_times(t0, dt, num_steps))
    t_s = t0 + dt * save_every * jnp.arange(1, num_steps // save_every + 1, dtype=dt.dtype)
    g_d, xi_d, _ = jax.vmap(reference)(t_s)
    return table, (t_s, g_d, xi_d)


# The chunk's states are donated: the driver replaces them by the result, which reuses their buffers.
@functools.partial(jax.jit, static_argnames=("group", "plant", "gains", "save_every"), donate_argnames=("g", "xi"))
def _run_chunk(group, plant, gains, table, dt, g, xi, *, save_every: int):
    """One chunk of states, structure-of-arrays (state axis last), through a block of the
    reference table; returns the final states and the samples every ``save_every`` steps."""
    field = _closed_loop_field(group, plant, gains)

    def one(ctx, y):
        return rkmk_step(RK4, group, field, functools.partial(stage_row, ctx), *y, dt)

    step = jax.vmap(one, in_axes=(None, -1), out_axes=-1)
    return scan_table(step, (g, xi), table, save_every)


def rollout(group, plant, gains, reference, g0, xi0, *, t0: float, dt: float, num_steps: int, save_every: int,
            progress: bool = False, chunk: int = 1024, workers: int | None = None) -> LieRollout:
    """Unchecked core of :func:`homtrack.lie.simulate`: the reference tabulated once per time
    block at the RK stage times, the states in chunks stored structure-of-arrays on ``workers``
    threads (the layout of :func:`homtrack.core.driver.run_blocks`)."""
    t_start, h = jnp.asarray(t0, dtype=jnp.float64), jnp.asarray(dt, dtype=jnp.float64)

    def block(done: int, m: int):
        table, ref_samples = _reference_table(reference, t_start + h * (done * save_every), h,
                                              num_steps=m * save_every, save_every=save_every)
        return (lambda y: _run_chunk(group, plant, gains, table, h, *y, save_every=save_every)), ref_samples

    (g, xi), (t, g_d, xi_d) = run_blocks(block, (g0, jnp.asarray(xi0)), num_samples=num_steps // save_every,
                                         save_every=save_every, chunk=chunk, workers=workers, progress=progress)
    g_d0, xi_d0, _ = check.reference_at(reference, jnp.asarray(t0))
    cat = lambda first, rest: jnp.concatenate([jnp.asarray(first)[None], rest])  # noqa: E731
    return LieRollout(group=group, t=cat(t0, t), g=g, xi=xi, g_d=jax.tree_util.tree_map(cat, g_d0, g_d),
                      xi_d=cat(xi_d0, xi_d))
