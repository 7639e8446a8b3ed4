"""Fitting a spline: the differences ``d_j`` solved from the interpolation and end conditions
(Levenberg-Marquardt, continuation where it stalls), the argument checks, and the check of the fit."""

from __future__ import annotations

import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core import validation
from homtrack.core.compile import setup_jit
from homtrack.core.shapes import Array
from homtrack.splines.basis import _end_basis_rates
from homtrack.splines.curve import _TREE, _chain, _chain_jit, _position, _Space

_FIT_TOL = 1e-10


@functools.partial(setup_jit, static_argnums=(0, 1))
def _fit_step(space: _Space, p: int, times: Array, coeffs: Array, rates: Array, p0: Any, targets: Any, frames: Any,
              boundary: Array, x: Array) -> tuple[Array, Array]:
    """The fit's residual and its Jacobian in the differences ``x`` (flattened). Everything is an
    argument, so fits on one space with one degree and number of waypoints share one program."""

    def residual(x: Array) -> Array:
        diffs = x.reshape(-1, space.dim)
        points = _chain(space, p0, diffs)
        inner = jax.vmap(lambda s: _position(space, p, times, coeffs, points, diffs, s))(times[1:-1])
        ends = space.end_rates(points, diffs, rates, frames)
        keep = np.array([0, 2, 1, 3][: 2 if p == 3 else 4])  # v0, v1, then a0, a1 for degree 5
        rows = [space.mismatch(_TREE(lambda w: w[1:-1], targets), inner).reshape(-1),
                space.mismatch(_TREE(lambda w: w[-1], targets), _TREE(lambda x: x[-1], points)),
                (ends[keep] - boundary).reshape(-1)]
        return jnp.concatenate(rows)

    return residual(x), jax.jacfwd(residual)(x)


def _fit(space: _Space, p: int, times: np.ndarray, coeffs: np.ndarray, p0: Any, targets: Any, frames: Any,
         boundary: np.ndarray, guess: np.ndarray, contract: Callable[[float], Any]) -> tuple[Any, Array]:
    """Solve the interpolation and boundary conditions for the differences: Levenberg-Marquardt
    from ``guess``; where that ends in a local minimum (waypoints far apart for their times make
    the spline overshoot a long way), by continuation from the waypoints ``contract(lam)`` drawn
    towards the first one (``lam = 0``, every difference at rest) out to ``lam = 1``, each solve
    started from the last."""
    rates = _end_basis_rates(p, times, coeffs)
    args = (space, p, jnp.asarray(times), jnp.asarray(coeffs), jnp.asarray(rates), p0)

    def solve(targets: Any, boundary: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, float]:
        return _levenberg_marquardt(functools.partial(_fit_step, *args, targets, frames, jnp.asarray(boundary)), x)

    x, worst = solve(targets, boundary, _with_end_conditions(p, rates, boundary, guess).reshape(-1))
    if not worst < 1e-12:
        # lam = 0: every waypoint at the first and the ends at rest, solved by x = 0
        x, lam, step = np.zeros(guess.size), 0.0, 0.25
        while lam < 1.0 and step > 1e-3:
            to = min(1.0, lam + step)
            trial, worst = solve(contract(to), to * boundary, x)
            if worst < 1e-12:
                x, lam, step = trial, to, step * 1.5
            else:
                step /= 2.0
    diffs = jnp.asarray(x.reshape(-1, space.dim))
    return _chain_jit(space, p0, diffs), diffs


def _levenberg_marquardt(step: Callable, x: np.ndarray) -> tuple[np.ndarray, float]:
    """Drive ``step(x) -> (r, J)`` to ``r = 0``; returns ``x`` and ``max |r|``. A damped Newton
    step: far from the solution plain Newton can stall, and as ``mu -> 0`` near it the full
    Newton step is taken and the convergence is quadratic. numpy between the compiled steps:
    each eager JAX operation would compile on its own."""
    r, J = (np.asarray(y) for y in step(x))
    cost = float(r @ r)
    mu = 1e-6 * float(np.max(np.sum(J * J, axis=0)))
    for _ in range(200):
        if float(np.max(np.abs(r))) < 1e-13:
            break
        JTJ = J.T @ J
        trial = x - np.linalg.solve(JTJ + mu * np.diag(np.diag(JTJ) + 1e-12), J.T @ r)
        r_trial, J_trial = (np.asarray(y) for y in step(trial))
        trial_cost = float(r_trial @ r_trial)
        if np.isfinite(trial_cost) and trial_cost < cost:
            x, r, J, cost, mu = trial, r_trial, J_trial, trial_cost, mu / 5.0
        else:
            mu *= 4.0
            if mu > 1e12:
                break
    return x, float(np.max(np.abs(r)))


def _with_end_conditions(p: int, rates: np.ndarray, boundary: np.ndarray, guess: np.ndarray) -> np.ndarray:
    """The guess with its end differences solved from the boundary conditions (exact at the
    start, up to the adjoint map and the frame at the end), so that Newton starts near them:
    from the geodesic guess alone it can be too far away to converge."""
    (s1, s11, s12), (e1, e22, e21) = rates[:3], rates[3:]
    d = guess.copy()
    d[0], d[-1] = boundary[0] / s1, boundary[1] / e1
    if p == 5:
        d[1], d[-2] = (boundary[2] - s11 * d[0]) / s12, (boundary[3] - e21 * d[-1]) / e22
    return d


def _check_degree(degree: Any) -> int:
    if degree not in (3, 5):
        raise ValueError(f"degree must be 3 (C^2) or 5 (C^4), got {degree!r}")
    return int(degree)


def _check_times(times: Any, count: int) -> np.ndarray:
    t = validation.as_array("times", times, ndim=1)
    if t.size != count:
        raise ValueError(f"times must have one entry per waypoint ({count}), got {t.size}")
    if t.size < 2:
        raise ValueError(f"a spline needs at least 2 waypoints, got {t.size}")
    if np.any(np.diff(t) <= 0):
        k = int(np.argmax(np.diff(t) <= 0))
        raise ValueError(f"times must be strictly increasing: times[{k}] = {t[k]} >= times[{k + 1}] = {t[k + 1]}")
    return t


def _end_conditions(p: int, velocities: Any, accelerations: Any, dim: int, last: int) -> np.ndarray:
    """``(2, last)`` or, for degree 5, ``(4, last)``: start and end velocity (then acceleration)."""
    if accelerations is not None and p == 3:
        raise ValueError("accelerations are boundary conditions of degree 5; degree 3 takes velocities only")
    rows = []
    for name, pair in (("velocities", velocities), ("accelerations", accelerations))[: 1 if p == 3 else 2]:
        if pair is None:
            rows += [np.zeros(last), np.zeros(last)]
            continue
        if not isinstance(pair, (tuple, list)) or len(pair) != 2:
            raise ValueError(f"{name} must be a pair (start, end)")
        rows += [validation.as_array(f"{name}[{k}]", x, ndim=1, last=last) for k, x in enumerate(pair)]
    return np.stack(rows)


@functools.partial(jax.jit, static_argnums=(0, 1))
def _at(space: _Space, p: int, times: Array, coeffs: Array, points: Any, diffs: Array, t: Array) -> Any:
    return space.point(jax.vmap(lambda s: _position(space, p, times, coeffs, points, diffs, s))(t))


def _miss(space: _Space, p: int, times: Array, coeffs: Array, points: Any, diffs: Array, targets: Any) -> float:
    """The largest entrywise distance between the fitted spline at the waypoint times and the
    waypoints (group elements, or points on S^n)."""
    at = _at(space, p, times, coeffs, points, diffs, times)
    return max(float(np.max(np.abs(np.asarray(a) - b))) for a, b in
               zip(jax.tree_util.tree_leaves(at), jax.tree_util.tree_leaves(targets)))


def _check_fit(worst: float) -> None:
    if not worst < _FIT_TOL:
        raise ValueError(f"the spline could not be fitted through the waypoints (miss {worst:.3g}); waypoints far "
                         "apart in rotation for their times can do this: add waypoints")
