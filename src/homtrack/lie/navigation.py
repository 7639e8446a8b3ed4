"""Navigation functions on Lie groups and their left-trivialised differentials.

A navigation function ``P`` (Koditschek 1989) is a proper Morse function with the identity as
its unique local minimiser. Corollary 2 needs ``zeta_P(g) = dL_g^* dP(g)`` in algebra
coordinates: ``zeta_P(g) . xi = d/ds P(g exp(s xi))`` at ``s = 0``. Each class here is a frozen
dataclass holding its gains (as tuples, so it is hashable) and its ``group``; ``value`` and
``zeta`` broadcast over leading axes. Sums over the factors of a product are navigation
functions on the product (Cowan 2007): :class:`ProductSum`.

Gains are validated when the object is made: symmetric positive definite, and for the SO(3)
trace function also with distinct eigenvalues, without which ``tr(K (I - R))`` has a circle of
critical points and is not Morse.
"""

from __future__ import annotations

import abc
import dataclasses
from typing import Any

import jax.numpy as jnp
import numpy as np

from homtrack.core import validation as check
from homtrack.core.shapes import Array
from homtrack.core.so import vee
from homtrack.lie.groups import SE3, SO2, SO3, LieGroup, Product, Rn

__all__ = ["NavigationFunction", "SO3Trace", "QuadraticRn", "SO2Cosine", "SE3Navigation", "ProductSum"]


def _spd(name: str, K: Any, d: int, *, distinct: bool = False) -> tuple[tuple[float, ...], ...]:
    """Validated gains as nested tuples (hashable, so navigation functions can be static)."""
    return tuple(tuple(float(x) for x in row) for row in check.spd(name, K, d, distinct=distinct))


class NavigationFunction(abc.ABC):
    """``P: G -> R`` with the identity as unique minimiser; ``zeta(g) = dL_g^* dP(g)``."""

    group: LieGroup

    @abc.abstractmethod
    def value(self, g: Any) -> Array:
        """``P(g)``, shape ``(*batch,)``."""

    @abc.abstractmethod
    def zeta(self, g: Any) -> Array:
        """``zeta_P(g)``, shape ``(*batch, dim)`` (a covector in algebra coordinates)."""

    @abc.abstractmethod
    def stiffness(self) -> Array:
        """Hessian of ``P o exp`` at 0, ``(dim, dim)``: ``zeta(exp(xi)) ~ stiffness @ xi``."""


@dataclasses.dataclass(frozen=True)
class SO3Trace(NavigationFunction):
    """``P(R) = tr(K (I - R))``, ``zeta(R) = vee(K R - R^T K)`` (``DESIGN.md``).

    Critical points: the identity and the three half-turns about the eigenvectors of K (four,
    the minimum for SO(3)); ``K`` SPD with distinct eigenvalues (3 entries mean a diagonal).
    """

    K: Any = (1.0, 1.5, 2.0)
    group: LieGroup = dataclasses.field(default=SO3(), init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", _spd("K", self.K, 3, distinct=True))

    def value(self, g):
        K = jnp.asarray(self.K)
        return jnp.trace(K) - jnp.einsum("ij,...ji->...", K, g)

    def zeta(self, g):
        K = jnp.asarray(self.K)
        return 2.0 * vee(K @ g)

    def stiffness(self):
        K = jnp.asarray(self.K)
        return jnp.trace(K) * jnp.eye(3) - K

    def critical_points(self) -> Array:
        """The identity and the half-turns ``2 u u^T - I`` about K's eigenvectors: ``(4, 3, 3)``."""
        _, U = np.linalg.eigh(np.asarray(self.K))
        return jnp.asarray(np.stack([np.eye(3)] + [2 * np.outer(u, u) - np.eye(3) for u in U.T]))


@dataclasses.dataclass(frozen=True)
class QuadraticRn(NavigationFunction):
    """``P(x) = x^T K x`` on (R^n, +), ``zeta(x) = 2 K x``; ``K`` SPD (n entries: diagonal)."""

    K: Any = (1.0, 1.0, 1.0)
    group: LieGroup = dataclasses.field(default=Rn(3), init=False)

    def __post_init__(self) -> None:
        A = np.asarray(self.K, dtype=float)
        n = A.shape[0] if A.ndim >= 1 else 0
        object.__setattr__(self, "K", _spd("K", self.K, n))
        object.__setattr__(self, "group", Rn(n))

    def value(self, g):
        return jnp.einsum("...i,ij,...j->...", g, jnp.asarray(self.K), g)

    def zeta(self, g):
        return 2.0 * jnp.einsum("ij,...j->...i", jnp.asarray(self.K), g)

    def stiffness(self):
        return 2.0 * jnp.asarray(self.K)


@dataclasses.dataclass(frozen=True)
class SO2Cosine(NavigationFunction):
    """``P(R) = k (1 - cos w)`` on SO(2) (= ``(k/2) tr(I - R)``), ``zeta = k sin w``; k > 0."""

    k: float = 1.0
    group: LieGroup = dataclasses.field(default=SO2(), init=False)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.k) and self.k > 0):
            raise ValueError(f"k must be finite and > 0, got {self.k}")

    def value(self, g):
        return self.k * (1.0 - g[..., 0, 0])

    def zeta(self, g):
        return (self.k * g[..., 1, 0])[..., None]

    def stiffness(self):
        return jnp.array([[self.k]])


@dataclasses.dataclass(frozen=True)
class SE3Navigation(NavigationFunction):
    """Eq. ``se3_navigation``: ``P = tr(K_R (I - R)) + x^T K_x x`` on SE(3).

    In SE(3)'s body coordinates ``(v, w)``: ``zeta = (2 R^T K_x x, vee(K_R R - R^T K_R))``.
    """

    K_R: Any = (1.0, 1.5, 2.0)
    K_x: Any = (1.0, 1.0, 1.0)
    group: LieGroup = dataclasses.field(default=SE3(), init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "K_R", _spd("K_R", self.K_R, 3, distinct=True))
        object.__setattr__(self, "K_x", _spd("K_x", self.K_x, 3))

    # The parts' formulas on the gains directly (not through SO3Trace/QuadraticRn objects, whose
    # construction validates numbers): the gains may be traced, as in the generated C's.
    def value(self, g):
        R, x = g[..., :3, :3], g[..., :3, 3]
        K_R, K_x = jnp.asarray(self.K_R), jnp.asarray(self.K_x)
        return jnp.trace(K_R) - jnp.einsum("ij,...ji->...", K_R, R) + jnp.einsum("...i,ij,...j->...", x, K_x, x)

    def zeta(self, g):
        R, x = g[..., :3, :3], g[..., :3, 3]
        zx = 2.0 * jnp.einsum("ij,...j->...i", jnp.asarray(self.K_x), x)
        return jnp.concatenate([jnp.einsum("...ji,...j->...i", R, zx), 2.0 * vee(jnp.asarray(self.K_R) @ R)], -1)

    def stiffness(self):
        S = jnp.zeros((6, 6))
        return S.at[:3, :3].set(QuadraticRn(self.K_x).stiffness()).at[3:, 3:].set(SO3Trace(self.K_R).stiffness())


@dataclasses.dataclass(frozen=True, init=False)
class ProductSum(NavigationFunction):
    """``P(g_1, ..., g_k) = sum_i P_i(g_i)`` on ``Product(P_1.group, ..., P_k.group)``."""

    parts: tuple[NavigationFunction, ...]

    def __init__(self, *parts: NavigationFunction) -> None:
        if not parts or not all(isinstance(p, NavigationFunction) for p in parts):
            raise ValueError("ProductSum needs one or more navigation functions")
        object.__setattr__(self, "parts", tuple(parts))

    @property
    def group(self) -> LieGroup:  # type: ignore[override]
        return Product(*(p.group for p in self.parts))

    def value(self, g):
        return sum(p.value(x) for p, x in zip(self.parts, g))

    def zeta(self, g):
        return jnp.concatenate([p.zeta(x) for p, x in zip(self.parts, g)], -1)

    def stiffness(self):
        mats = [p.stiffness() for p in self.parts]
        d = sum(m.shape[0] for m in mats)
        S = jnp.zeros((d, d))
        i = 0
        for m in mats:
            S = S.at[i : i + m.shape[0], i : i + m.shape[0]].set(m)
            i += m.shape[0]
        return S

