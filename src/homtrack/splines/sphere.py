"""The spline on S^n: :class:`SphereSpline`, frames in SO(n+1) with horizontal differences."""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core import validation
from homtrack.core.shapes import Array
from homtrack.core.so import rodrigues_coefficients
from homtrack.sphere.references import SphereCurve
from homtrack.splines.basis import _greville, cumulative_coefficients
from homtrack.splines.curve import _TREE, _evaluate, _position, _Space
from homtrack.splines.fit import _check_degree, _check_fit, _check_times, _end_conditions, _fit, _miss


@dataclasses.dataclass(frozen=True)
class _OnSphere(_Space):
    """Frames ``X`` in SO(n+1) with horizontal differences. A target is a frame ``L`` at the
    waypoint (``L e_n = w``); the mismatch is the logarithm at ``w`` of ``X e_n`` in that frame,
    ``atan2(r, c) y / r`` with ``y = L^T X e_n = (y, c)`` and ``r = |y|``: zero at ``X e_n = w``
    only (a plain ``B^T X e_n`` also vanishes at ``-w``, where Newton can land)."""

    n: int

    @property
    def dim(self) -> int:
        return self.n

    def compose(self, a, b):
        return a @ b

    def exp(self, u):
        from homtrack.sphere.space import horizontal

        K = horizontal(u)
        a, b = rodrigues_coefficients(jnp.sum(u * u, axis=-1))
        return jnp.eye(self.n + 1) + a[..., None, None] * K + b[..., None, None] * (K @ K)

    def mismatch(self, target, X):
        z = jnp.einsum("...ij,...i->...j", target, X[..., :, self.n])
        y, c = z[..., : self.n], z[..., self.n]
        r2 = jnp.sum(y * y, axis=-1)
        small = r2 < 1e-12
        r = jnp.sqrt(jnp.where(small, 1.0, r2))
        # atan2(r, c) / r -> (1 - r^2 / (3 c^2)) / c near w (c ~ 1): double where, finite gradients
        scale = jnp.where(small, (1.0 - r2 / (3.0 * c * c)) / c, jnp.arctan2(r, c) / r)
        return scale[..., None] * y

    def point(self, X):
        return X[..., :, self.n]

    def identity(self):
        return jnp.eye(self.n + 1)

    def transport(self, S, v):
        from homtrack.sphere.space import horizontal

        return S.T @ horizontal(v) @ S  # so(n+1) matrices: the body velocity of a frame

    def bracket(self, a, b):
        return a @ b - b @ a

    def jet(self, X, xi, xi_dot):
        # q = X e_n, q_dot = X xi e_n, q_ddot = X (xi^2 + xi_dot) e_n
        return [X[:, self.n], X @ xi[:, self.n], X @ (xi @ xi + xi_dot)[:, self.n]]

    def end_rates(self, points, diffs, rates, frames):
        from homtrack.sphere.space import horizontal

        (s1, s11, s12), (e1, e22, e21) = rates[:3], rates[3:]
        n = self.n
        # At the start the frame is the lift itself, so the body quantities are the answer.
        start = [s1 * diffs[0], s11 * diffs[0] + s12 * diffs[1]]
        # At the end, X = ... A_{M-2} A_{M-1} with only these two moving: body velocity
        # hat(e1 u_{M-1}), its derivative A^T hat(e22 u_{M-2}) A + hat(e21 u_{M-1}), A = Exp(u_{M-1});
        # q' = X hat(xi) e_n and q'' = X (hat(xi)^2 + hat(xi)') e_n, seen in the target's frame.
        P, A = _TREE(lambda x: x[-1], points), self.exp(diffs[-1])
        xi = horizontal(e1 * diffs[-1])
        xi_dot = A.T @ horizontal(e22 * diffs[-2]) @ A + horizontal(e21 * diffs[-1])
        B = frames[1][:, :n]
        end = [B.T @ (P @ xi[:, n]), B.T @ (P @ (xi @ xi + xi_dot)[:, n])]
        return jnp.stack([start[0], start[1], end[0], end[1]])


@functools.partial(jax.jit, static_argnums=0)
def _sphere_guess(n: int, t: Array, w: Array, s: Array, P0: Array) -> Array:
    """Horizontal differences that carry ``P_0 e_n`` along the great circles through ``w``,
    sampled at ``s``: ``u_j`` is the logarithm at ``e_n`` of the next sample seen from ``P_{j-1}``."""
    k = jnp.clip(jnp.searchsorted(t, s, side="right") - 1, 0, t.shape[0] - 2)
    frac = (s - t[k]) / (t[k + 1] - t[k])
    a, b = w[k], w[k + 1]
    angle = jnp.arccos(jnp.clip(jnp.sum(a * b, -1), -1.0, 1.0))
    moving = angle > 1e-12
    sin = jnp.where(moving, jnp.sin(angle), 1.0)
    ca = jnp.where(moving, jnp.sin((1 - frac) * angle) / sin, 1.0 - frac)
    cb = jnp.where(moving, jnp.sin(frac * angle) / sin, frac)
    g = ca[:, None] * a + cb[:, None] * b
    g = g / jnp.linalg.norm(g, axis=-1, keepdims=True)
    space = _OnSphere(n)
    P, out = P0, []
    for j in range(1, s.shape[0]):
        c = P.T @ g[j]
        r2 = jnp.sum(c[:n] ** 2)
        nonzero = r2 > 0.0
        r = jnp.sqrt(jnp.where(nonzero, r2, 1.0))
        u = jnp.where(nonzero, jnp.arctan2(r, c[n]) / r, 0.0) * c[:n]
        out.append(u)
        P = P @ space.exp(u)
    return jnp.stack(out)


@jax.jit
def _contract_sphere(P: Array, lam: Array) -> Array:
    """The points drawn along great circles towards the first: ``exp_{w_0}(lam log_{w_0} w_m)``."""
    c = jnp.clip(P @ P[0], -1.0, 1.0)
    v = P - c[:, None] * P[0]
    r2 = jnp.sum(v * v, axis=-1)
    nonzero = r2 > 0.0
    v = jnp.where(nonzero[:, None], v / jnp.sqrt(jnp.where(nonzero, r2, 1.0))[:, None], 0.0)
    angle = lam * jnp.arccos(c)
    return jnp.cos(angle)[:, None] * P[0] + jnp.sin(angle)[:, None] * v


@jax.jit
def _lifts(P: Array) -> Array:
    from homtrack.sphere.lift import default_initial

    return default_initial(P)


class SphereSpline(SphereCurve):
    """An interpolating C^2 (degree 3) or C^4 (degree 5) spline on S^n, any ``n``: ``spline(t) ->
    (q_d, q_d_dot, q_d_ddot)``, each ``(n+1,)``, through every point at its time (the notes of
    :mod:`homtrack.splines`).

    Args:
        times: ``(K,)`` strictly increasing times (s), ``K >= 2``.
        points: ``(K, n+1)`` unit vectors (checked to the tolerance policy and normalised).
        degree: 3 or 5.
        velocities: ``(v_start, v_end)``, ambient velocities ``(n+1,)`` tangent at the end points;
            default zero (rest to rest).
        accelerations: ``(a_start, a_end)`` ``(n+1,)``, degree 5 only: their tangential parts are
            imposed (the normal part of a curve's acceleration on the sphere is ``-|v|^2 q``,
            fixed by the velocity).

    Consecutive antipodal points are refused (the great circle between them is not unique).
    """

    def __init__(self, times: Any, points: Any, *, degree: int = 3, velocities: Any = None,
                 accelerations: Any = None) -> None:
        P = validation.as_array("points", points, ndim=2)
        if P.shape[-1] < 2:
            raise ValueError(f"points must be (K, n+1) with n >= 1, got shape {P.shape}")
        norm = np.linalg.norm(P, axis=-1)
        if np.max(np.abs(norm - 1.0)) > validation.MANIFOLD_TOL:
            raise ValueError(f"points must be unit vectors on S^n to {validation.MANIFOLD_TOL:g}; |p| - 1 reaches "
                             f"{np.max(np.abs(norm - 1.0)):.3g}")
        P = P / norm[:, None]
        self.n = n = P.shape[-1] - 1
        self.degree = p = _check_degree(degree)
        t = _check_times(times, P.shape[0])
        dots = np.sum(P[:-1] * P[1:], axis=-1)
        if np.any(dots < -1.0 + 1e-9):
            k = int(np.argmin(dots))
            raise ValueError(f"points {k} and {k + 1} are antipodal: the shortest great circle between them is not "
                             "unique; add a point between them")
        lifts = np.asarray(_lifts(jnp.asarray(P)))  # (K, n+1, n+1), lifts[m] e_n = P[m]
        tangent = lifts[..., :n]  # an orthonormal basis of T_{P[m]} S^n
        ends = tangent[[0, -1]]
        boundary = _end_conditions(p, velocities, accelerations, n, n + 1)
        for k, (v, q) in enumerate(zip(boundary[:2], P[[0, -1]])):
            if abs(v @ q) > validation.MANIFOLD_TOL * max(1.0, float(np.linalg.norm(v))):
                raise ValueError(f"velocities[{k}] must be tangent to S^{n} at its end point")
        boundary = np.einsum("kin,ki->kn", np.concatenate([ends] * (boundary.shape[0] // 2)), boundary)
        self.points_on_sphere = P
        self.times = t
        self._times = jnp.asarray(t)
        self._coeffs = jnp.asarray(cumulative_coefficients(t, p))
        self._space = _OnSphere(n)
        guess = np.asarray(_sphere_guess(n, self._times, jnp.asarray(P), jnp.asarray(_greville(t, p)),
                                         jnp.asarray(lifts[0])))
        self.frames, self.diffs = _fit(self._space, p, t, np.asarray(self._coeffs), jnp.asarray(lifts[0]),
                                       jnp.asarray(lifts), jnp.asarray(lifts[[0, -1]]), boundary, guess,
                                       lambda lam: _lifts(_contract_sphere(jnp.asarray(P), lam)))
        _check_fit(_miss(self._space, p, self._times, self._coeffs, self.frames, self.diffs, P))

    def position(self, t: Array) -> Array:
        return self._space.point(_position(self._space, self.degree, *self._data, t))

    def __call__(self, t: Any) -> tuple[Array, Array, Array]:
        """``(q_d, q_d_dot, q_d_ddot)`` at ``t`` (s), each ``(*t.shape, n+1)``."""
        return tuple(_evaluate(self._space, self.degree, self._data, jnp.asarray(t, dtype=float)))

    def derivatives(self, t: Any, order: int) -> list[Array]:
        """``q_d_dot(t)`` and its next ``order - 1`` derivatives, each ``(*t.shape, n+1)`` (exact)."""
        order = validation.positive_int("order", order)
        return _evaluate(self._space, self.degree, self._data, jnp.asarray(t, dtype=float), order)[1:]

    @property
    def _data(self) -> tuple:
        return self._times, self._coeffs, self.frames, self.diffs
