"""The cumulative B-spline basis on a clamped, non-uniform knot vector: its exact power-basis
coefficients on each span, its value and rates at a time, and its rates at the two ends."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core.shapes import Array


def clamped_knots(times: np.ndarray, degree: int) -> np.ndarray:
    """The clamped knot vector ``[t_0]*(p+1) + t_1..t_{K-2} + [t_{K-1}]*(p+1)``: ``K + p - 1``
    control points for ``K`` waypoint times."""
    p = degree
    return np.concatenate([np.full(p + 1, times[0]), times[1:-1], np.full(p + 1, times[-1])])


def cumulative_coefficients(times: np.ndarray, degree: int) -> np.ndarray:
    """Power-basis coefficients of the cumulative basis on each span, ``(K - 1, p, p + 1)``:

        Btilde_{s+r}(t) = sum_k C[s, r-1, k] (t - t_s)^k      on [t_s, t_{s+1}], r = 1..p,

    from the exact conversion of each cumulative B-spline (control values 0..0, 1..1) to a
    piecewise polynomial (``scipy.interpolate.PPoly.from_spline``)."""
    from scipy.interpolate import BSpline, PPoly

    p, K = degree, times.size
    knots = clamped_knots(times, p)
    M = K + p - 1
    C = np.zeros((K - 1, p, p + 1))
    for j in range(1, M):
        pp = PPoly.from_spline(BSpline(knots, (np.arange(M) >= j).astype(float), p))
        for s in range(max(0, j - p), min(K - 1, j)):
            C[s, j - s - 1] = pp.c[::-1, s + p]  # interval s + p of the clamped knots is [t_s, t_{s+1}]
    return C


def _greville(times: np.ndarray, p: int) -> np.ndarray:
    U = clamped_knots(times, p)
    return np.array([U[j + 1 : j + p + 1].mean() for j in range(times.size + p - 1)])


def _end_basis_rates(p: int, times: np.ndarray, coeffs: np.ndarray) -> np.ndarray:
    """The cumulative basis' derivatives that the end conditions involve: at a clamped end only
    the outermost factors move, ``xi(t_0) = Btilde_1' d_1``, ``xi'(t_0) = Btilde_1'' d_1 +
    Btilde_2'' d_2`` (every factor is the identity at ``t_0``, so no brackets), and at the last
    time ``xi = Btilde_{M-1}' d_{M-1}`` and ``xi' = Ad_{Exp(-d_{M-1})} Btilde_{M-2}'' d_{M-2} +
    Btilde_{M-1}'' d_{M-1}``. Returns ``[B1', B1'', B2''](t_0)`` and ``[B_{M-1}', B_{M-2}'',
    B_{M-1}''](t_{K-1})``."""
    k = np.arange(p + 1)

    def rate(span: np.ndarray, u: float, order: int) -> np.ndarray:
        falling = np.prod([k - i for i in range(order)], axis=0)
        return span @ np.where(k >= order, falling * u ** np.maximum(k - order, 0), 0.0)

    h = times[-1] - times[-2]
    first, last = coeffs[0], coeffs[-1]
    return np.array([rate(first, 0.0, 1)[0], rate(first, 0.0, 2)[0], rate(first, 0.0, 2)[1],
                     rate(last, h, 1)[-1], rate(last, h, 2)[-2], rate(last, h, 2)[-1]])


def _span(p: int, times: Array, coeffs: Array, diffs: Array, t: Array, rates: int = 0):
    """The span ``s`` of ``t``, the factors' differences ``d (p, dim)`` and the cumulative basis
    ``Btilde_{s+r}`` at ``t`` with its first ``rates`` time derivatives, ``(1 + rates, p)``.
    Outside ``[t_0, t_K-1]`` the spline is held: its basis is frozen and its rates are zero."""
    lo, hi = times[0], times[-1]
    inside = (t >= lo) & (t <= hi)
    # where, not clip, so the derivative at t_0 itself is the spline's (clip's at its bounds is 1/2)
    t = jnp.where(t < lo, lo, jnp.where(t > hi, hi, t))
    s = jnp.clip(jnp.searchsorted(times, t, side="right", method="compare_all") - 1, 0, times.shape[0] - 2)
    u = t - times[s]
    powers = [jnp.ones_like(u)]
    for _ in range(p):
        powers.append(powers[-1] * u)
    zero = jnp.zeros_like(u)
    # d^j/du^j u^k = k! / (k - j)! u^(k - j)
    rows = [jnp.stack([float(np.prod(np.arange(k - j + 1, k + 1))) * powers[k - j] if k >= j else zero
                       for k in range(p + 1)]) for j in range(rates + 1)]
    lam = jnp.stack([coeffs[s] @ row for row in rows])
    lam = lam.at[1:].multiply(inside)
    return s, jax.lax.dynamic_slice_in_dim(diffs, s, p, axis=0), lam
