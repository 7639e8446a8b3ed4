"""Lie groups with left-trivialised (body) algebra coordinates, batched over leading axes.

Every group is a small final frozen dataclass implementing :class:`LieGroup`. Elements of the
matrix groups are their matrices (SO(2): 2x2, SO(3): 3x3, SE(2): 3x3, SE(3): 4x4 homogeneous);
an element of ``Rn(n)`` is a vector ``(n,)``; an element of a :class:`Product` is a tuple of its
factors' elements. Algebra elements are always vectors ``(*batch, dim)``; a product's is the
concatenation of its factors'. Coordinates:

* SO(3): ``w`` with ``hat(w) b = w x b``;       SO(2): ``(w,)``, ``hat = [[0, -w], [w, 0]]``;
* SE(3): ``(v, w)``, ``hat = [[hat(w), v], [0, 0]]``; SE(2): ``(v1, v2, w)``;
* R^n: the vector itself (the group is additive, ``g xi`` means ``g + xi``).

Conventions (``DESIGN.md``): ``ad_x y = [x, y]``, ``Ad_g x = vee(g hat(x) g^-1)``, and
``ad*_x mu = ad_x^T mu``, the dual with respect to the standard pairing ``<mu, x> = mu . x``, so
the Euler-Poincare equation is ``I xi_dot = ad*_xi(I xi) + tau``.

Nothing here is an operator overload: composition is ``group.compose(a, b)``.
"""

from __future__ import annotations

import abc
import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core.shapes import Array

from homtrack.core.so import (
    _SMALL_ANGLE,
    hat,
    quat_to_matrix,
    so3_exp,
    so3_log,
    vee,
)

Element = Any  # an array for a single group, a tuple of arrays for a Product


class LieGroup(abc.ABC):
    """The interface every group implements; all maps broadcast over leading axes."""

    dim: int

    @abc.abstractmethod
    def identity(self) -> Element: ...

    @abc.abstractmethod
    def compose(self, a: Element, b: Element) -> Element: ...

    @abc.abstractmethod
    def inverse(self, g: Element) -> Element: ...

    @abc.abstractmethod
    def exp(self, xi: Array) -> Element:
        """``(*b, dim) -> element``."""

    @abc.abstractmethod
    def log(self, g: Element) -> Array:
        """``element -> (*b, dim)``, the inverse of :meth:`exp` away from the cut locus."""

    @abc.abstractmethod
    def Ad(self, g: Element) -> Array:
        """Adjoint matrix ``(*b, dim, dim)``: ``Ad_g xi = vee(g hat(xi) g^-1)``."""

    @abc.abstractmethod
    def ad(self, xi: Array) -> Array:
        """Matrix of ``ad_xi = [xi, .]``, ``(*b, dim, dim)``."""

    @abc.abstractmethod
    def body_velocity(self, g: Element, g_dot: Element) -> Array:
        """``vee(g^-1 g_dot)``: the left-trivialised velocity ``(*b, dim)`` of a curve."""

    @abc.abstractmethod
    def random(self, key: Array, shape: tuple[int, ...] = (), scale: float = 1.0) -> Element:
        """Random elements: Haar-uniform on compact factors, ``scale``-wide Gaussian otherwise."""

    @abc.abstractmethod
    def check(self, name: str, g: Any) -> Element:
        """Validate (numpy, at the API boundary) and return ``g`` as float arrays."""

    def bracket(self, x: Array, y: Array) -> Array:
        return jnp.einsum("...ij,...j->...i", self.ad(x), y)

    def ad_star(self, x: Array, mu: Array) -> Array:
        """``ad*_x mu = ad_x^T mu``."""
        return jnp.einsum("...ji,...j->...i", self.ad(x), mu)

    def Ad_inv(self, g: Element) -> Array:
        return self.Ad(self.inverse(g))

    def Ad_inv_apply(self, g: Element, xi: Array) -> Array:
        """``Ad_{g^-1} xi`` (``(*b, dim)``) without forming the matrix where a group can."""
        return jnp.einsum("...ij,...j->...i", self.Ad_inv(g), xi)

    def between(self, a: Element, b: Element) -> Element:
        """``a^-1 b``: the right group error (eq. ``lie_group_error_map`` with ``a = g_d``)."""
        return self.compose(self.inverse(a), b)

    def retract(self, g: Element, xi: Array) -> Element:
        """``g exp(xi)``."""
        return self.compose(g, self.exp(xi))

    def batch_shape(self, g: Element) -> tuple[int, ...]:
        return _batch_shape(self, g)


def _batch_shape(group: LieGroup, g: Element) -> tuple[int, ...]:
    if isinstance(group, Product):
        return _batch_shape(group.factors[0], g[0])
    if isinstance(group, Rn):
        return tuple(jnp.shape(g)[:-1])
    return tuple(jnp.shape(g)[:-2])


def _check_matrix(name: str, g: Any, d: int) -> np.ndarray:
    from homtrack.core import validation as check

    arr = check.as_array(name, g)
    if arr.ndim < 2 or arr.shape[-2:] != (d, d):
        raise ValueError(f"{name} must have shape (*batch, {d}, {d}), got {arr.shape}")
    return arr


def _check_rotation(name: str, R: np.ndarray) -> np.ndarray:
    """The nearest rotation to ``R``, which must be within the tolerance policy's distance
    (:data:`homtrack.core.validation.MANIFOLD_TOL`)."""
    from homtrack.core import validation as check

    return check.project_rotation(name, R)


def _mv(A: Array, x: Array) -> Array:
    return jnp.einsum("...ij,...j->...i", A, x)


@dataclasses.dataclass(frozen=True)
class SO3(LieGroup):
    """The rotation group SO(3); algebra coordinates ``w`` (rad), ``hat(w) b = w x b``."""

    dim: int = dataclasses.field(default=3, init=False)

    def identity(self) -> Array:
        return jnp.eye(3)

    def compose(self, a, b):
        return jnp.asarray(a) @ jnp.asarray(b)

    def inverse(self, g):
        return jnp.swapaxes(jnp.asarray(g), -1, -2)

    def exp(self, xi):
        return so3_exp(xi)

    def log(self, g):
        return so3_log(g)

    def Ad(self, g):
        return jnp.asarray(g)

    def ad(self, xi):
        return hat(xi)

    def bracket(self, x, y):
        return jnp.cross(x, y)

    def ad_star(self, x, mu):
        return jnp.cross(mu, x)  # ad_x^T mu = -hat(x) mu = mu x x

    def Ad_inv_apply(self, g, xi):
        return jnp.einsum("...ji,...j->...i", g, xi)  # R^T xi

    def body_velocity(self, g, g_dot):
        return vee(jnp.swapaxes(g, -1, -2) @ g_dot)

    def random(self, key, shape=(), scale=1.0):
        # A normalised Gaussian quaternion is Haar-uniform on SO(3).
        qv = jax.random.normal(key, shape + (4,))
        return quat_to_matrix(qv / jnp.linalg.norm(qv, axis=-1, keepdims=True))

    def check(self, name, g):
        return _check_rotation(name, _check_matrix(name, g, 3))


@dataclasses.dataclass(frozen=True)
class SO2(LieGroup):
    """The rotation group SO(2) as 2x2 matrices; algebra coordinate ``(w,)`` (rad)."""

    dim: int = dataclasses.field(default=1, init=False)

    def identity(self):
        return jnp.eye(2)

    def compose(self, a, b):
        return jnp.asarray(a) @ jnp.asarray(b)

    def inverse(self, g):
        return jnp.swapaxes(jnp.asarray(g), -1, -2)

    def exp(self, xi):
        w = jnp.asarray(xi)[..., 0]
        c, s = jnp.cos(w), jnp.sin(w)
        return jnp.stack([jnp.stack([c, -s], -1), jnp.stack([s, c], -1)], -2)

    def log(self, g):
        g = jnp.asarray(g)
        return jnp.arctan2(g[..., 1, 0] - g[..., 0, 1], g[..., 0, 0] + g[..., 1, 1])[..., None]

    def Ad(self, g):
        return jnp.ones(jnp.shape(g)[:-2] + (1, 1))

    def ad(self, xi):
        return jnp.zeros(jnp.shape(xi)[:-1] + (1, 1))

    def body_velocity(self, g, g_dot):
        W = jnp.swapaxes(g, -1, -2) @ g_dot
        return (0.5 * (W[..., 1, 0] - W[..., 0, 1]))[..., None]

    def random(self, key, shape=(), scale=1.0):
        return self.exp(jax.random.uniform(key, shape + (1,), minval=-math.pi, maxval=math.pi))

    def check(self, name, g):
        return _check_rotation(name, _check_matrix(name, g, 2))


@dataclasses.dataclass(frozen=True)
class Rn(LieGroup):
    """The additive group (R^n, +); elements and algebra elements are vectors ``(n,)``."""

    n: int = 3

    def __post_init__(self) -> None:
        if self.n < 1:
            raise ValueError(f"n must be >= 1, got {self.n}")

    @property
    def dim(self) -> int:  # type: ignore[override]
        return self.n

    def identity(self):
        return jnp.zeros(self.n)

    def compose(self, a, b):
        return jnp.asarray(a) + jnp.asarray(b)

    def inverse(self, g):
        return -jnp.asarray(g)

    def exp(self, xi):
        return jnp.asarray(xi)

    def log(self, g):
        return jnp.asarray(g)

    def Ad(self, g):
        return jnp.broadcast_to(jnp.eye(self.n), jnp.shape(g)[:-1] + (self.n, self.n))

    def ad(self, xi):
        return jnp.zeros(jnp.shape(xi)[:-1] + (self.n, self.n))

    def bracket(self, x, y):  # abelian
        return jnp.zeros(jnp.broadcast_shapes(jnp.shape(x), jnp.shape(y)))

    def ad_star(self, x, mu):
        return jnp.zeros(jnp.broadcast_shapes(jnp.shape(x), jnp.shape(mu)))

    def Ad_inv_apply(self, g, xi):
        return jnp.broadcast_to(xi, jnp.broadcast_shapes(jnp.shape(g), jnp.shape(xi)))

    def body_velocity(self, g, g_dot):
        return jnp.asarray(g_dot)

    def random(self, key, shape=(), scale=1.0):
        return scale * jax.random.normal(key, shape + (self.n,))

    def check(self, name, g):
        from homtrack.core import validation as check

        return check.as_array(name, g, last=self.n)


def _se3_coeffs(theta2: Array) -> tuple[Array, Array, Array]:
    """``A = sin t / t``, ``B = (1 - cos t) / t^2``, ``C = (t - sin t) / t^3`` with Taylor branches."""
    small = theta2 < _SMALL_ANGLE**2
    t2 = jnp.where(small, 1.0, theta2)
    t = jnp.sqrt(t2)
    A = jnp.where(small, 1.0 - theta2 / 6.0 + theta2**2 / 120.0, jnp.sin(t) / t)
    B = jnp.where(small, 0.5 - theta2 / 24.0 + theta2**2 / 720.0, (1.0 - jnp.cos(t)) / t2)
    C = jnp.where(small, 1.0 / 6.0 - theta2 / 120.0 + theta2**2 / 5040.0, (t - jnp.sin(t)) / (t2 * t))
    return A, B, C


@dataclasses.dataclass(frozen=True)
class SE3(LieGroup):
    """Rigid motions as 4x4 homogeneous matrices ``[[R, p], [0, 1]]``.

    Algebra coordinates ``xi = (v, w)`` (linear velocity in m/s, angular in rad/s, both in the
    body frame): ``hat(xi) = [[hat(w), v], [0, 0]]``.
    """

    dim: int = dataclasses.field(default=6, init=False)

    @staticmethod
    def from_parts(R: Array, p: Array) -> Array:
        R, p = jnp.asarray(R), jnp.asarray(p)
        top = jnp.concatenate([R, p[..., :, None]], axis=-1)
        bottom = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 1.0], dtype=top.dtype), top.shape[:-2] + (1, 4))
        return jnp.concatenate([top, bottom], axis=-2)

    @staticmethod
    def hat(xi: Array) -> Array:
        xi = jnp.asarray(xi)
        top = jnp.concatenate([hat(xi[..., 3:]), xi[..., :3, None]], axis=-1)
        return jnp.concatenate([top, jnp.zeros(top.shape[:-2] + (1, 4), dtype=top.dtype)], axis=-2)

    @staticmethod
    def vee(X: Array) -> Array:
        X = jnp.asarray(X)
        return jnp.concatenate([X[..., :3, 3], vee(X[..., :3, :3])], axis=-1)

    def identity(self):
        return jnp.eye(4)

    def compose(self, a, b):
        return jnp.asarray(a) @ jnp.asarray(b)

    def inverse(self, g):
        g = jnp.asarray(g)
        Rt = jnp.swapaxes(g[..., :3, :3], -1, -2)
        return self.from_parts(Rt, -_mv(Rt, g[..., :3, 3]))

    def exp(self, xi):
        xi = jnp.asarray(xi)
        v, w = xi[..., :3], xi[..., 3:]
        _, B, C = _se3_coeffs(jnp.sum(w * w, -1))
        K = hat(w)
        V = jnp.eye(3) + B[..., None, None] * K + C[..., None, None] * (K @ K)
        return self.from_parts(so3_exp(w), _mv(V, v))

    def log(self, g):
        g = jnp.asarray(g)
        w = so3_log(g[..., :3, :3])
        theta2 = jnp.sum(w * w, -1)
        A, B, _ = _se3_coeffs(theta2)
        small = theta2 < _SMALL_ANGLE**2
        # V^-1 = I - K/2 + D K^2 with D = (1 - A / (2B)) / t^2 (-> 1/12 at 0).
        D = jnp.where(small, 1.0 / 12.0 + theta2 / 720.0, (1.0 - A / (2.0 * B)) / jnp.where(small, 1.0, theta2))
        K = hat(w)
        Vinv = jnp.eye(3) - 0.5 * K + D[..., None, None] * (K @ K)
        return jnp.concatenate([_mv(Vinv, g[..., :3, 3]), w], axis=-1)

    def Ad(self, g):
        g = jnp.asarray(g)
        R, p = g[..., :3, :3], g[..., :3, 3]
        Z = jnp.zeros_like(R)
        return jnp.concatenate(
            [jnp.concatenate([R, hat(p) @ R], -1), jnp.concatenate([Z, R], -1)], -2
        )

    def ad(self, xi):
        xi = jnp.asarray(xi)
        W, Vh = hat(xi[..., 3:]), hat(xi[..., :3])
        return jnp.concatenate(
            [jnp.concatenate([W, Vh], -1), jnp.concatenate([jnp.zeros_like(W), W], -1)], -2
        )

    def body_velocity(self, g, g_dot):
        return self.vee(self.inverse(g) @ g_dot)

    def random(self, key, shape=(), scale=1.0):
        kr, kp = jax.random.split(key)
        return self.from_parts(SO3().random(kr, shape), scale * jax.random.normal(kp, shape + (3,)))

    def check(self, name, g):
        arr = _check_matrix(name, g, 4).copy()
        arr[..., :3, :3] = _check_rotation(f"{name}[..., :3, :3]", arr[..., :3, :3])
        bottom = np.abs(arr[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max()
        if bottom > 1e-12:
            raise ValueError(f"{name} must have last row (0, 0, 0, 1); it differs by {bottom:.3g}")
        return arr


_J2 = np.array([[0.0, -1.0], [1.0, 0.0]])


@dataclasses.dataclass(frozen=True)
class SE2(LieGroup):
    """Planar rigid motions as 3x3 matrices ``[[R, p], [0, 1]]``; algebra ``(v1, v2, w)``."""

    dim: int = dataclasses.field(default=3, init=False)

    @staticmethod
    def from_parts(R: Array, p: Array) -> Array:
        R, p = jnp.asarray(R), jnp.asarray(p)
        top = jnp.concatenate([R, p[..., :, None]], axis=-1)
        bottom = jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0], dtype=top.dtype), top.shape[:-2] + (1, 3))
        return jnp.concatenate([top, bottom], axis=-2)

    @staticmethod
    def hat(xi: Array) -> Array:
        xi = jnp.asarray(xi)
        w = xi[..., 2]
        z = jnp.zeros_like(w)
        return jnp.stack(
            [jnp.stack([z, -w, xi[..., 0]], -1), jnp.stack([w, z, xi[..., 1]], -1), jnp.stack([z, z, z], -1)], -2
        )

    @staticmethod
    def vee(X: Array) -> Array:
        X = jnp.asarray(X)
        return jnp.stack([X[..., 0, 2], X[..., 1, 2], 0.5 * (X[..., 1, 0] - X[..., 0, 1])], -1)

    def identity(self):
        return jnp.eye(3)

    def compose(self, a, b):
        return jnp.asarray(a) @ jnp.asarray(b)

    def inverse(self, g):
        g = jnp.asarray(g)
        Rt = jnp.swapaxes(g[..., :2, :2], -1, -2)
        return self.from_parts(Rt, -_mv(Rt, g[..., :2, 2]))

    def _V(self, w: Array) -> Array:
        t2 = w * w
        A, B, _ = _se3_coeffs(t2)
        J = jnp.asarray(_J2)
        return A[..., None, None] * jnp.eye(2) + (B * w)[..., None, None] * J

    def exp(self, xi):
        xi = jnp.asarray(xi)
        R = SO2().exp(xi[..., 2:])
        return self.from_parts(R, _mv(self._V(xi[..., 2]), xi[..., :2]))

    def log(self, g):
        g = jnp.asarray(g)
        w = SO2().log(g[..., :2, :2])[..., 0]
        V = self._V(w)
        v = jnp.linalg.solve(V, g[..., :2, 2:3])[..., 0]
        return jnp.concatenate([v, w[..., None]], -1)

    def Ad(self, g):
        g = jnp.asarray(g)
        R, p = g[..., :2, :2], g[..., :2, 2]
        col = jnp.stack([p[..., 1], -p[..., 0]], -1)
        top = jnp.concatenate([R, col[..., None]], -1)
        bottom = jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0]), top.shape[:-2] + (1, 3))
        return jnp.concatenate([top, bottom], -2)

    def ad(self, xi):
        xi = jnp.asarray(xi)
        w = xi[..., 2]
        J = jnp.asarray(_J2)
        top = jnp.concatenate([w[..., None, None] * J, -_mv(J, xi[..., :2])[..., None]], -1)
        return jnp.concatenate([top, jnp.zeros(top.shape[:-2] + (1, 3))], -2)

    def body_velocity(self, g, g_dot):
        return self.vee(self.inverse(g) @ g_dot)

    def random(self, key, shape=(), scale=1.0):
        kr, kp = jax.random.split(key)
        return self.from_parts(SO2().random(kr, shape), scale * jax.random.normal(kp, shape + (2,)))

    def check(self, name, g):
        arr = _check_matrix(name, g, 3).copy()
        arr[..., :2, :2] = _check_rotation(f"{name}[..., :2, :2]", arr[..., :2, :2])
        bottom = np.abs(arr[..., 2, :] - np.array([0.0, 0.0, 1.0])).max()
        if bottom > 1e-12:
            raise ValueError(f"{name} must have last row (0, 0, 1); it differs by {bottom:.3g}")
        return arr


@dataclasses.dataclass(frozen=True, init=False)
class Product(LieGroup):
    """Direct product ``G_1 x ... x G_k``: elements are tuples, algebra vectors concatenated.

    ``Product(Rn(3), SO3())`` is R^3 x SO(3) with algebra ``(v, w)``: ``v`` is the velocity of
    the R^3 factor in world coordinates (the factor is additive), ``w`` the body angular velocity.
    """

    factors: tuple[LieGroup, ...]

    def __init__(self, *factors: LieGroup) -> None:
        if not factors or not all(isinstance(f, LieGroup) for f in factors):
            raise ValueError("Product needs one or more LieGroup factors")
        object.__setattr__(self, "factors", tuple(factors))

    @property
    def dim(self) -> int:  # type: ignore[override]
        return sum(f.dim for f in self.factors)

    def _split(self, xi: Array) -> list[Array]:
        xi = jnp.asarray(xi)
        cuts = np.cumsum([f.dim for f in self.factors])[:-1]
        return jnp.split(xi, cuts, axis=-1)

    def _blockdiag(self, mats: list[Array]) -> Array:
        batch = jnp.broadcast_shapes(*(m.shape[:-2] for m in mats))
        out = jnp.zeros(batch + (self.dim, self.dim), dtype=jnp.result_type(*mats))
        i = 0
        for m, f in zip(mats, self.factors):
            out = out.at[..., i : i + f.dim, i : i + f.dim].set(jnp.broadcast_to(m, batch + m.shape[-2:]))
            i += f.dim
        return out

    def identity(self):
        return tuple(f.identity() for f in self.factors)

    def compose(self, a, b):
        return tuple(f.compose(x, y) for f, x, y in zip(self.factors, a, b))

    def inverse(self, g):
        return tuple(f.inverse(x) for f, x in zip(self.factors, g))

    def exp(self, xi):
        return tuple(f.exp(x) for f, x in zip(self.factors, self._split(xi)))

    def log(self, g):
        return jnp.concatenate([f.log(x) for f, x in zip(self.factors, g)], -1)

    def Ad(self, g):
        return self._blockdiag([f.Ad(x) for f, x in zip(self.factors, g)])

    def ad(self, xi):
        return self._blockdiag([f.ad(x) for f, x in zip(self.factors, self._split(xi))])

    # Factor by factor: the block-diagonal (dim x dim) matrices of Ad and ad are never formed on
    # the hot path (for R^3 x SO(3) they are 6x6, three quarters zeros, per state and stage).
    def bracket(self, x, y):
        return jnp.concatenate([f.bracket(a, b) for f, a, b in zip(self.factors, self._split(x), self._split(y))], -1)

    def ad_star(self, x, mu):
        return jnp.concatenate([f.ad_star(a, m) for f, a, m in zip(self.factors, self._split(x), self._split(mu))], -1)

    def Ad_inv_apply(self, g, xi):
        return jnp.concatenate([f.Ad_inv_apply(h, a) for f, h, a in zip(self.factors, g, self._split(xi))], -1)

    def body_velocity(self, g, g_dot):
        return jnp.concatenate([f.body_velocity(x, y) for f, x, y in zip(self.factors, g, g_dot)], -1)

    def random(self, key, shape=(), scale=1.0):
        keys = jax.random.split(key, len(self.factors))
        return tuple(f.random(k, shape, scale) for f, k in zip(self.factors, keys))

    def check(self, name, g):
        if not isinstance(g, (tuple, list)) or len(g) != len(self.factors):
            raise ValueError(f"{name} must be a tuple of {len(self.factors)} factor elements for {self}")
        return tuple(f.check(f"{name}[{i}]", x) for i, (f, x) in enumerate(zip(self.factors, g)))

    def __repr__(self) -> str:
        return " x ".join(repr(f) for f in self.factors)
