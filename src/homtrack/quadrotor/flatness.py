"""Flat outputs and the flatness map: references ``t -> (position, yaw)`` with their jets by
automatic differentiation, and the thrust, attitude, rates and torque that fly them exactly."""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp

from homtrack.core.shapes import Array
from homtrack.core.so import vee
from homtrack.quadrotor.plant import E3, Quadrotor, apply_inertia

_EPS = 1e-9  # below this |F_d| (N) or |b3 x heading| the direction is taken as undefined


class FlatReference:
    """A quadrotor reference: a C^4 position ``position(t) (3,)`` (m) and a C^2 yaw ``yaw(t)``
    (rad, default 0). ``reference(t)`` returns the jets ``((x, v, a, jerk, snap), (psi,
    psi_dot, psi_ddot))`` by automatic differentiation. Subclasses are frozen dataclasses."""

    def position(self, t: Array) -> Array:
        raise NotImplementedError

    def yaw(self, t: Array) -> Array:
        return 0.0 * t

    def __call__(self, t: Array):
        return _jets(self.position, t, 5), _jets(self.yaw, t, 3)


def _jets(fn: Callable, t: Array, k: int) -> tuple[Array, ...]:
    """``(fn(t), fn'(t), ..., fn^(k-1)(t))`` by nested forward-mode derivatives."""
    derivs = [fn]
    for _ in range(k - 1):
        derivs.append(lambda s, d=derivs[-1]: jax.jvp(d, (s,), (jnp.ones_like(s),))[1])
    return tuple(d(t) for d in derivs)


@dataclasses.dataclass(frozen=True)
class Hover(FlatReference):
    """Hold ``point`` (m) with yaw ``heading`` (rad)."""

    point: tuple[float, float, float] = (0.0, 0.0, 1.0)
    heading: float = 0.0

    def position(self, t):
        return jnp.asarray(self.point) + 0.0 * t

    def yaw(self, t):
        return self.heading + 0.0 * t


@dataclasses.dataclass(frozen=True)
class Circle(FlatReference):
    """A horizontal circle of ``radius`` (m) at ``rate`` (rad/s) and ``height`` (m), yaw turning at
    ``yaw_rate`` (rad/s)."""

    radius: float = 1.0
    rate: float = 1.0
    height: float = 1.0
    yaw_rate: float = 0.3

    def position(self, t):
        w = self.rate * t
        return jnp.stack([self.radius * jnp.cos(w), self.radius * jnp.sin(w), self.height + 0.0 * t])

    def yaw(self, t):
        return self.yaw_rate * t


@dataclasses.dataclass(frozen=True)
class Loop(FlatReference):
    """A vertical loop in the y-z plane (a flip): radius ``radius`` (m) about ``(0, 0, height)``
    at ``rate`` (rad/s), starting at the bottom. With ``radius rate^2 > g0`` the thrust direction
    points down at the top: the vehicle is upside down there. Yaw 0, so the heading ``e1`` is
    never along the thrust axis (which stays in the y-z plane)."""

    radius: float = 1.0
    rate: float = 4.0
    height: float = 2.0

    def position(self, t):
        w = self.rate * t
        return jnp.stack([0.0 * t, self.radius * jnp.sin(w), self.height - self.radius * jnp.cos(w)])


def _unit_jets(F: Array, F1: Array, F2: Array) -> tuple[Array, Array, Array]:
    """``b = F / |F|`` and its first two derivatives from those of ``F`` (closed form: from
    ``b f = F`` with ``f = |F|``, ``f_dot = b . F_dot`` and ``f_ddot = b_dot . F_dot + b . F_ddot``)."""
    f = jnp.sqrt(jnp.maximum(jnp.sum(F * F), _EPS**2))
    b = F / f
    f1 = b @ F1
    b1 = (F1 - f1 * b) / f
    f2 = b1 @ F1 + b @ F2
    b2 = (F2 - 2.0 * f1 * b1 - f2 * b) / f
    return b, b1, b2


def _heading_jets(psi: tuple[Array, Array, Array]) -> tuple[Array, Array, Array]:
    p, p1, p2 = psi
    c, s, z = jnp.cos(p), jnp.sin(p), jnp.zeros_like(p)
    h = jnp.stack([c, s, z])
    h1 = p1 * jnp.stack([-s, c, z])
    h2 = p2 * jnp.stack([-s, c, z]) - p1**2 * h
    return h, h1, h2


def _frame(b3: Array, heading: Array) -> tuple[Array, Array]:
    """``(b1, b2)`` completing ``b3`` with ``b1`` along ``heading`` projected orthogonally to ``b3``."""
    c = jnp.cross(b3, heading)
    n2 = jnp.sum(c * c)
    ok = n2 > _EPS**2
    b2 = c / jnp.sqrt(jnp.where(ok, n2, 1.0))
    return jnp.cross(b2, b3), b2


def _frame_jets(b3j, hj):
    """The frame ``(b1, b2)`` of :func:`_frame` and its first two time derivatives, given the jets
    of ``b3`` and of the heading (exact: a second-order Taylor path has the same 2-jet)."""

    def path(s):
        return _frame(b3j[0] + s * b3j[1] + 0.5 * s * s * b3j[2], hj[0] + s * hj[1] + 0.5 * s * s * hj[2])

    def d1(s):
        return jax.jvp(path, (s,), (jnp.ones_like(s),))

    zero = jnp.zeros(())
    (fr, fr1), (_, fr2) = jax.jvp(d1, (zero,), (jnp.ones_like(zero),))
    return fr, fr1, fr2


def _attitude_jets(b3j, hj) -> tuple[Array, Array, Array]:
    """``(R, Omega, Omega_dot)`` of the frame ``[b1, b2, b3]`` built on ``b3`` and the heading, from
    their jets (``R^T R_ddot = hat(Omega_dot) + hat(Omega)^2``, whose skew part is ``hat(Omega_dot)``)."""
    (b1, b2), (b11, b21), (b12, b22) = _frame_jets(b3j, hj)
    R = jnp.stack([b1, b2, b3j[0]], axis=1)
    R1 = jnp.stack([b11, b21, b3j[1]], axis=1)
    R2 = jnp.stack([b12, b22, b3j[2]], axis=1)
    return R, vee(R.T @ R1), vee(R.T @ R2)


def flat_state(quad: Quadrotor, jets) -> dict[str, Array]:
    """The flatness map (Mellinger & Kumar 2011): the reference's jets ``((x, v, a, jerk, snap),
    (psi, psi_dot, psi_ddot))`` give the thrust direction ``b3 (3,)`` and its two derivatives,
    the thrust ``f`` (N), the attitude ``R (3, 3)``, body rates ``Omega`` (rad/s), body angular
    acceleration ``Omega_dot`` (rad/s^2) and the torque ``M = J Omega_dot + Omega x J Omega``
    (N m) that fly the reference exactly."""
    (_, _, a, j, s), psi = jets
    m, g0 = quad.mass, quad.gravity
    F = m * (a + g0 * jnp.asarray(E3))
    b3, b31, b32 = _unit_jets(F, m * j, m * s)
    R, Om, Om1 = _attitude_jets((b3, b31, b32), _heading_jets(psi))
    return dict(b3=b3, b3_dot=b31, b3_ddot=b32, thrust=jnp.sqrt(F @ F), R=R, Omega=Om, Omega_dot=Om1,
                torque=apply_inertia(quad.J, Om1) + jnp.cross(Om, apply_inertia(quad.J, Om)))
