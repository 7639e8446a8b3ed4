"""Reference trajectories on S^n: callables ``reference(t) -> (q_d, q_d_dot, q_d_ddot)``.

Any callable with that signature is a reference, as long as it is written in ``jax.numpy`` (so
that simulations can ``jit`` through it) and returns arrays of shape ``(n+1,)`` for a scalar
``t``. :class:`SphereCurve` turns a position function into such a callable, with the first and
second derivatives computed exactly by forward-mode automatic differentiation (nested
``jax.jvp``): they are the analytic derivatives of the formula, not finite differences. The
curves shipped here are frozen dataclasses, hence hashable, so a simulation compiled for one is
reused for an equal one.

Times are in seconds, angles in radians, rates in rad/s.
"""

from __future__ import annotations

import abc
import dataclasses
import functools
import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core.shapes import Array, ArrayLike

__all__ = [
    "SphereCurve",
    "CurveFromPosition",
    "GreatCircle",
    "FigureEight",
    "PoleToPole",
    "Loxodrome",
    "SphereSweep",
]


class SphereCurve(abc.ABC):
    """A reference curve on S^n given by its position; derivatives by automatic differentiation.

    Subclasses implement :meth:`position` for a scalar time and set :attr:`n`. Calling the curve
    with a scalar ``t`` returns ``(q_d, q_d_dot, q_d_ddot)``, each ``(n+1,)``; with an array of
    times of shape ``S`` each output has shape ``S + (n+1,)``.
    """

    n: int

    @abc.abstractmethod
    def position(self, t: Array) -> Array:
        """``q_d(t)`` on S^n for a scalar time ``t`` (s): shape ``(n+1,)``."""

    def _derivatives(self, t: Array) -> tuple[Array, Array, Array]:
        one = jnp.ones_like(t)

        def velocity(s: Array) -> tuple[Array, Array]:
            return jax.jvp(self.position, (s,), (one,))

        (q, qdot), (_, qddot) = jax.jvp(velocity, (t,), (one,))
        return q, qdot, qddot

    def __call__(self, t: ArrayLike) -> tuple[Array, Array, Array]:
        # Compiled once per curve and shape of t: eager, the nested jvp costs milliseconds a call
        # (one dispatch per operation), too slow for a user's own control loop.
        return _evaluate(self, jnp.asarray(t, dtype=float))


@functools.partial(jax.jit, static_argnums=0)
def _evaluate(curve: SphereCurve, t: Array) -> tuple[Array, Array, Array]:
    if t.ndim == 0:
        return curve._derivatives(t)
    flat = jax.vmap(curve._derivatives)(t.reshape(-1))
    return tuple(x.reshape(t.shape + x.shape[-1:]) for x in flat)  # type: ignore[return-value]


@dataclasses.dataclass(frozen=True)
class CurveFromPosition(SphereCurve):
    """Wrap a user's JAX position function ``position(t) -> (n+1,)`` as a reference.

    The function must return unit vectors; its derivatives are computed by autodiff. Two wraps
    of the same function object are equal (and share compiled simulations); a function defined
    anew, such as a ``lambda`` written inside a loop, is a new reference and compiles again.
    """

    fn: Callable[[Array], Array]
    n: int

    def position(self, t: Array) -> Array:
        return jnp.asarray(self.fn(t))


def _orthonormal_pair(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    a_ = np.asarray(a, dtype=float)
    b_ = np.asarray(b, dtype=float)
    if a_.shape != b_.shape or a_.ndim != 1 or a_.size < 2:
        raise ValueError(f"a and b must be vectors of the same length >= 2, got {a_.shape}, {b_.shape}")
    na = np.linalg.norm(a_)
    if not np.isfinite(na) or na == 0:
        raise ValueError("a must be a finite nonzero vector")
    a_ = a_ / na
    b_ = b_ - (a_ @ b_) * a_
    nb = np.linalg.norm(b_)
    if not np.isfinite(nb) or nb < 1e-9:
        raise ValueError("b must be finite and not parallel to a")
    return a_, b_ / nb


@dataclasses.dataclass(frozen=True)
class GreatCircle(SphereCurve):
    """``q_d(t) = cos(w t + phase) a + sin(w t + phase) b`` on S^n, n = len(a) - 1.

    ``a`` and ``b`` are orthonormalised (Gram-Schmidt) at construction; ``omega`` in rad/s.
    The default is a great circle on S^2 tilted 45 degrees from the equator.
    """

    a: tuple[float, ...] = (1.0, 0.0, 0.0)
    b: tuple[float, ...] = (0.0, math.sqrt(0.5), math.sqrt(0.5))
    omega: float = 1.0
    phase: float = 0.0

    def __post_init__(self) -> None:
        a, b = _orthonormal_pair(self.a, self.b)
        object.__setattr__(self, "a", tuple(float(x) for x in a))
        object.__setattr__(self, "b", tuple(float(x) for x in b))

    @property
    def n(self) -> int:  # type: ignore[override]
        return len(self.a) - 1

    def position(self, t: Array) -> Array:
        th = self.omega * t + self.phase
        return jnp.cos(th) * jnp.asarray(self.a) + jnp.sin(th) * jnp.asarray(self.b)


def _spherical(lat: Array, lon: Array) -> Array:
    return jnp.stack([jnp.cos(lat) * jnp.cos(lon), jnp.cos(lat) * jnp.sin(lon), jnp.sin(lat)])


@dataclasses.dataclass(frozen=True)
class FigureEight(SphereCurve):
    """A 1:2 Lissajous figure-eight on S^2 centred at (1, 0, 0).

    Longitude ``lon_amplitude sin(w t)``, latitude ``lat_amplitude sin(2 w t)`` (rad, rad/s).
    """

    lon_amplitude: float = 1.2
    lat_amplitude: float = 0.6
    omega: float = 0.5
    n: int = dataclasses.field(default=2, init=False)

    def position(self, t: Array) -> Array:
        w = self.omega * t
        return _spherical(self.lat_amplitude * jnp.sin(2.0 * w), self.lon_amplitude * jnp.sin(w))


@dataclasses.dataclass(frozen=True)
class PoleToPole(SphereCurve):
    """A meridian sweep on S^2 through both poles ``+e_2`` and ``-e_2``, again and again.

    Colatitude ``w t`` and a longitude that wobbles, ``wobble sin(nu t)``: the curve passes
    through ``+e_2`` at ``t = 2 k pi / w`` and ``-e_2`` at ``t = (2k+1) pi / w``, the two
    singularities of the two charts of the lift.
    """

    omega: float = 1.0
    wobble: float = 0.5
    wobble_rate: float = 0.7
    n: int = dataclasses.field(default=2, init=False)

    def position(self, t: Array) -> Array:
        colat = self.omega * t
        lon = self.wobble * jnp.sin(self.wobble_rate * t)
        return jnp.stack(
            [jnp.sin(colat) * jnp.cos(lon), jnp.sin(colat) * jnp.sin(lon), jnp.cos(colat)]
        )


@dataclasses.dataclass(frozen=True)
class Loxodrome(SphereCurve):
    """A loxodrome (rhumb line) on S^2 swept back and forth: constant bearing to the meridians.

    Latitude ``max_latitude sin(w t)``; longitude ``tan(bearing) * atanh(sin(latitude))`` (the
    Mercator ordinate), so the curve crosses every meridian at the angle ``bearing`` (rad) and
    spirals towards the poles as ``max_latitude`` approaches pi/2.
    """

    max_latitude: float = 1.3
    bearing: float = 1.4
    omega: float = 0.3
    n: int = dataclasses.field(default=2, init=False)

    def __post_init__(self) -> None:
        if not 0.0 < self.max_latitude < math.pi / 2:
            raise ValueError(f"max_latitude must lie in (0, pi/2), got {self.max_latitude}")

    def position(self, t: Array) -> Array:
        lat = self.max_latitude * jnp.sin(self.omega * t)
        lon = math.tan(self.bearing) * jnp.arctanh(jnp.sin(lat))
        return _spherical(lat, lon)


@dataclasses.dataclass(frozen=True)
class SphereSweep(SphereCurve):
    """A curve on S^n for any n >= 1 through both poles ``+-e_n``, with a spinning azimuth.

    ``q_d(t) = cos(w t) e_n + sin(w t) v(t)`` where ``v(t)`` is a unit vector of
    ``span(e_0, ..., e_{n-1})`` that rotates in the planes ``(e_0, e_1), (e_2, e_3), ...`` at the
    rates ``spin_rates[k]`` (rad/s, cycled), with equal weight on each plane (and on the last
    coordinate when n is odd). For n = 1 it is a great circle.
    """

    n: int = 3
    omega: float = 0.8
    spin_rates: tuple[float, ...] = (0.5, 1.1, 0.3)

    def __post_init__(self) -> None:
        if self.n < 1:
            raise ValueError(f"n must be >= 1, got {self.n}")
        if not self.spin_rates:
            raise ValueError("spin_rates must be non-empty")

    def position(self, t: Array) -> Array:
        n = self.n
        planes = n // 2
        parts = planes + (n % 2)
        wgt = 1.0 / math.sqrt(parts)
        coords = []
        for k in range(planes):
            rate = self.spin_rates[k % len(self.spin_rates)]
            coords += [wgt * jnp.cos(rate * t), wgt * jnp.sin(rate * t)]
        if n % 2:
            coords.append(wgt * jnp.ones_like(t))
        v = jnp.stack(coords)
        th = self.omega * t
        return jnp.concatenate([jnp.sin(th) * v, jnp.cos(th)[None]])
