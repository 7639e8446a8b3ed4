"""Waypoint times from speed and acceleration limits (:func:`retime`), for a planner that gives
only the path."""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
import numpy as np

from homtrack.core import validation
from homtrack.lie.groups import LieGroup
from homtrack.splines.curve import _TREE
from homtrack.splines.group import GroupSpline, _as_elements, _log_between
from homtrack.splines.sphere import SphereSpline


def retime(waypoints: Any, *, max_speed: Any, max_acceleration: Any, group: LieGroup | None = None,
           degree: int = 3, start: float = 0.0, samples: int = 64, quat_order: str = "xyzw") -> GroupSpline | SphereSpline:
    """Waypoint times from speed and acceleration limits, for a planner that gives only the path.

    Each segment first gets the duration ``max(L / v, sqrt(L / a))`` for its geodesic length
    ``L`` (rad on S^n and rotation factors, the norm of the logarithm on a group); the spline is
    fitted rest to rest, its peak speed and acceleration are measured on ``samples`` times per
    segment, and all times are scaled by ``c = max(1, v_peak / v, sqrt(a_peak / a))``. With zero
    end velocities scaling the times scales the fitted spline exactly (``X_c(t) = X(t / c)``, speed
    ``/ c``, acceleration ``/ c^2``), so one refit is exact and the binding limit is met with
    equality on the sample grid.

    Args:
        waypoints: points ``(K, n+1)`` on S^n (``group=None``) or a group's waypoints in any form
            :class:`GroupSpline` takes.
        max_speed: on S^n a scalar bound on ``|q_dot|`` (rad/s); on a group a scalar bound on
            ``|xi|`` or a ``(dim,)`` bound per component of the body velocity.
        max_acceleration: likewise for the covariant acceleration ``(I - q q^T) q_ddot`` on S^n
            and for ``xi_dot`` on a group.
        group: the group, or ``None`` for S^n.
        degree, start: the spline's degree and its first time (s).
        samples: sample times per segment for the peaks.
        quat_order: the order of quaternion waypoints, as :class:`GroupSpline`'s.

    Returns:
        The spline; its ``times`` are the chosen waypoint times.
    """
    samples = validation.positive_int("samples", samples)
    if group is None:
        P = validation.as_array("waypoints", waypoints, ndim=2)
        P = P / np.linalg.norm(P, axis=-1, keepdims=True)
        # 2 atan2(|a - b|, |a + b|): the angle between unit vectors, accurate at every angle (arccos of
        # the dot product loses half the digits near 0 and pi)
        length = 2.0 * np.arctan2(np.linalg.norm(P[1:] - P[:-1], axis=-1), np.linalg.norm(P[1:] + P[:-1], axis=-1))
        dim = 1
    else:
        W = _as_elements(group, waypoints, quat_order=quat_order)
        length = np.linalg.norm(np.asarray(_log_between(group, _TREE(lambda x: x[:-1], W), _TREE(lambda x: x[1:], W))),
                                axis=-1)
        dim = group.dim
    v = _limit("max_speed", max_speed, dim)
    a = _limit("max_acceleration", max_acceleration, dim)
    if length.size < 1 or not np.any(length > 0):
        raise ValueError("waypoints: a path needs at least 2 distinct waypoints")
    duration = np.maximum(length / np.min(v), np.sqrt(length / np.min(a)))
    duration = np.maximum(duration, 1e-3 * duration.max())  # a repeated waypoint still takes time
    times = start + np.concatenate([[0.0], np.cumsum(duration)])

    def make(t):
        return SphereSpline(t, P, degree=degree) if group is None else GroupSpline(group, t, W, degree=degree)

    spline = make(times)
    grid = np.concatenate([np.linspace(t0, t1, samples, endpoint=False) for t0, t1 in zip(times[:-1], times[1:])]
                          + [times[-1:]])  # the acceleration of a rest-to-rest cubic peaks at its ends
    _, vel, acc = spline(jnp.asarray(grid))
    vel, acc = np.asarray(vel), np.asarray(acc)
    if group is None:
        q = np.asarray(spline(jnp.asarray(grid))[0])
        acc = acc - np.sum(acc * q, -1, keepdims=True) * q
    c = max(1.0, _peak_ratio(vel, v), np.sqrt(_peak_ratio(acc, a)))
    return make(start + c * (times - start))


def _limit(name: str, value: Any, dim: int) -> np.ndarray:
    x = validation.as_array(name, value)
    if x.ndim > 1 or (x.ndim == 1 and x.size != dim) or not np.all(x > 0):
        raise ValueError(f"{name} must be positive, a scalar or one entry per velocity component ({dim}), got {value!r}")
    return x


def _peak_ratio(x: np.ndarray, limit: np.ndarray) -> float:
    """The peak of ``|x| / limit`` (a norm bound) or of ``max_i |x_i| / limit_i`` (per component)."""
    if limit.ndim == 0:
        return float(np.max(np.linalg.norm(x, axis=-1)) / limit)
    return float(np.max(np.abs(x) / limit))
