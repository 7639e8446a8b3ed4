"""Reference trajectories on Lie groups: callables ``reference(t) -> (g_d, xi_d, xi_d_dot)``.

:class:`GroupCurve` turns a position function ``t -> g_d(t)`` into such a callable; the body
velocity ``xi_d = vee(g_d^-1 g_d_dot)`` and its derivative come from forward-mode autodiff, so
they are exact derivatives of the formula. The shipped curves are frozen dataclasses (hashable,
so a compiled simulation is reused). Times in s, angles in rad, lengths in m.
"""

from __future__ import annotations

import abc
import dataclasses
import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp

from homtrack.core.shapes import Array, ArrayLike
from homtrack.lie.groups import SE3, SO3, LieGroup, Product, Rn

__all__ = ["GroupCurve", "GroupCurveFromPosition", "ConstantScrew", "TumblingAttitude", "FlippingHelix"]


class GroupCurve(abc.ABC):
    """A reference on ``group`` given by its position; velocities by automatic differentiation.

    ``curve(t)`` for a scalar ``t`` returns ``(g_d, xi_d, xi_d_dot)`` with ``xi_d`` the body
    velocity ``(dim,)``; for an array of times of shape ``S`` every output gains leading ``S``.
    """

    group: LieGroup

    @abc.abstractmethod
    def position(self, t: Array) -> Any:
        """``g_d(t)`` for a scalar time (s)."""

    def _velocity(self, t: Array) -> tuple[Any, Array]:
        g, g_dot = jax.jvp(self.position, (t,), (jnp.ones_like(t),))
        return g, self.group.body_velocity(g, g_dot)

    def _derivatives(self, t: Array):
        (g, xi), (_, xi_dot) = jax.jvp(self._velocity, (t,), (jnp.ones_like(t),))
        return g, xi, xi_dot

    def __call__(self, t: ArrayLike):
        # Compiled once per curve and shape of t (eager, a call costs tens of milliseconds).
        return _evaluate(self, jnp.asarray(t, dtype=float))


@functools.partial(jax.jit, static_argnums=0)
def _evaluate(curve: GroupCurve, t: Array):
    if t.ndim == 0:
        return curve._derivatives(t)
    out = jax.vmap(curve._derivatives)(t.reshape(-1))
    return jax.tree_util.tree_map(lambda x: x.reshape(t.shape + x.shape[1:]), out)


@dataclasses.dataclass(frozen=True)
class GroupCurveFromPosition(GroupCurve):
    """Wrap a user's JAX function ``t -> g_d(t)`` (an element of ``group``) as a reference. Two
    wraps of the same function object are equal and share compiled simulations."""

    fn: Callable[[Array], Any]
    group: LieGroup

    def position(self, t):
        return self.fn(t)


@dataclasses.dataclass(frozen=True)
class ConstantScrew(GroupCurve):
    """``g_d(t) = g0 exp(t xi)`` on any group: constant body velocity ``xi``, ``xi_dot = 0``.

    On SE(3) this is a screw motion. ``xi`` is a tuple of ``group.dim`` floats; ``g0`` is the
    identity unless given as ``exp(g0_log)`` (a tuple of ``dim`` floats).
    """

    group: LieGroup
    xi: tuple[float, ...]
    g0_log: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        for name, v in (("xi", self.xi), ("g0_log", self.g0_log)):
            if v is not None and len(v) != self.group.dim:
                raise ValueError(f"{name} must have {self.group.dim} entries for {self.group}, got {len(v)}")

    def position(self, t):
        g0 = self.group.identity() if self.g0_log is None else self.group.exp(jnp.asarray(self.g0_log))
        return self.group.compose(g0, self.group.exp(t * jnp.asarray(self.xi)))


def _flipping_attitude(t: Array, yaw_rate: float, flip_rate: float, wobble: float) -> Array:
    e = jnp.eye(3)
    return (
        SO3().exp(yaw_rate * t * e[2])
        @ SO3().exp(flip_rate * t * e[0])
        @ SO3().exp(wobble * jnp.sin(0.7 * t) * e[1])
    )


@dataclasses.dataclass(frozen=True)
class TumblingAttitude(GroupCurve):
    """A tumbling attitude on SO(3): full flips about body x at ``flip_rate`` (rad/s), a slow yaw
    about world z and a pitch wobble ``wobble sin(0.7 t)`` about the flipped y axis."""

    flip_rate: float = 1.5
    yaw_rate: float = 0.4
    wobble: float = 0.5
    group: LieGroup = dataclasses.field(default=SO3(), init=False)

    def position(self, t):
        return _flipping_attitude(t, self.yaw_rate, self.flip_rate, self.wobble)


@dataclasses.dataclass(frozen=True)
class FlippingHelix(GroupCurve):
    """A climbing helix with a flipping attitude, on R^3 x SO(3) (default) or SE(3).

    Position ``(r cos(w t), r sin(w t), climb t)`` (m); attitude :class:`TumblingAttitude`'s
    with ``yaw_rate = w`` so the body follows the heading while it flips at ``flip_rate``.
    ``on_se3=True`` gives the same motion as an SE(3) curve (4x4 matrices, body velocity
    ``(v, w)`` in the body frame); otherwise the group is ``Product(Rn(3), SO3())`` with the
    linear velocity in world coordinates.
    """

    radius: float = 2.0
    rate: float = 0.5
    climb: float = 0.3
    flip_rate: float = 1.0
    wobble: float = 0.3
    on_se3: bool = False

    @property
    def group(self) -> LieGroup:  # type: ignore[override]
        return SE3() if self.on_se3 else Product(Rn(3), SO3())

    def position(self, t):
        w = self.rate * t
        x = jnp.stack([self.radius * jnp.cos(w), self.radius * jnp.sin(w), self.climb * t])
        R = _flipping_attitude(t, self.rate, self.flip_rate, self.wobble)
        return SE3.from_parts(R, x) if self.on_se3 else (x, R)
