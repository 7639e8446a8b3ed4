"""Plants on Lie groups and batch closed-loop simulation under Corollary 2.

A :class:`Plant` maps the controller's left-trivialised output ``tau`` to the acceleration
``xi_dot`` of the body velocity; :class:`EulerPoincare` is the abstract mechanical system of the
paper, and :class:`homtrack.aerial.AerialRobot` the physical robot with gravity and actuator
wrench. One simulation step, for all N states together: the reference is evaluated once per RK
stage (shared), every state takes an RKMK4 step (``vmap``), time is a ``lax.scan``.
"""

from __future__ import annotations

import abc
import dataclasses
import functools
import os
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from homtrack import validation as check
from homtrack.integrators import RK4
from homtrack.lie.control import errors, tracking_torque
from homtrack.lie.groups import LieGroup
from homtrack.lie.plant import acceleration, rkmk_step
from homtrack.navigation import NavigationFunction
from homtrack.typing import Array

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


def _field(group: LieGroup, plant: Plant, gains: Gains):
    inertia, damping = jnp.asarray(gains.inertia), jnp.asarray(gains.damping)

    def one(ctx, g, xi):
        g_d, xi_d, xi_d_dot = ctx
        tau = tracking_torque(group, g, xi, g_d, xi_d, xi_d_dot, inertia, damping, gains.nav)
        return plant.acceleration(g, xi, tau)

    return jax.vmap(one, in_axes=(None, 0, 0))


@functools.partial(jax.jit, static_argnames=("group", "plant", "gains", "reference", "num_samples", "save_every"))
def _run(group, plant, gains, reference, carry, dt, t0, *, num_samples: int, save_every: int):
    field = _field(group, plant, gains)

    def step(c, _):
        k, g, xi = c
        t = t0 + k * dt
        g, xi = rkmk_step(RK4, group, field, lambda cc: reference(t + cc * dt), g, xi, dt)
        return (k + 1, g, xi), None

    def outer(c, _):
        c, _ = jax.lax.scan(step, c, None, length=save_every)
        k, g, xi = c
        t = t0 + k * dt
        g_d, xi_d, _ = reference(t)
        return c, (t, g, xi, g_d, xi_d)

    return jax.lax.scan(outer, carry, None, length=num_samples)


def rollout(group, plant, gains, reference, g0, xi0, *, t0: float, dt: float, num_steps: int, save_every: int,
            progress: bool = False, chunk: int = 1024, workers: int | None = None) -> LieRollout:
    """Unchecked core of :func:`homtrack.lie.simulate` (in 20 chunks when ``progress``); more than
    ``chunk`` states run ``chunk`` at a time (cache-sized working set, see
    :func:`homtrack.simulate.rollout`), on ``workers`` threads (default: one per CPU)."""
    from homtrack.simulate import _chunked, run_in_chunks

    N = jnp.shape(xi0)[0]
    workers = workers or os.cpu_count() or 1
    chunk = min(chunk, max(128, -(-N // workers)))  # enough chunks for every worker
    if N > chunk:
        return _chunked(lambda g, xi: rollout(group, plant, gains, reference, g, xi, t0=t0, dt=dt, num_steps=num_steps,
                                              save_every=save_every, chunk=chunk, workers=1),
                        (g0, xi0), chunk, progress, shared=("t", "g_d", "xi_d"), batched=("g", "xi"), workers=workers)

    carry = (jnp.asarray(0, dtype=jnp.int64), g0, jnp.asarray(xi0))
    _, (t, g, xi, g_d, xi_d) = run_in_chunks(
        lambda c, m: _run(group, plant, gains, reference, c, jnp.asarray(dt), jnp.asarray(t0),
                          num_samples=m, save_every=save_every),
        carry, num_steps // save_every, progress,
    )
    g_d0, xi_d0, _ = check.reference_at(reference, jnp.asarray(t0))
    cat = lambda first, rest: jnp.concatenate([jnp.asarray(first)[None], rest])  # noqa: E731
    return LieRollout(
        group=group,
        t=cat(t0, t),
        g=jax.tree_util.tree_map(cat, g0, g),
        xi=cat(xi0, xi),
        g_d=jax.tree_util.tree_map(cat, g_d0, g_d),
        xi_d=cat(xi_d0, xi_d),
    )
