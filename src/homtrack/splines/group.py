"""The spline on a Lie group: :class:`GroupSpline`, the group as a space of control points, and
the waypoints in the forms planners emit."""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core import validation
from homtrack.core.compile import setup_jit
from homtrack.core.shapes import Array
from homtrack.core.so import quat_to_matrix
from homtrack.lie.groups import SE3, SO2, SO3, LieGroup, Product
from homtrack.lie.references import GroupCurve
from homtrack.splines.basis import _greville, cumulative_coefficients
from homtrack.splines.curve import _TREE, _evaluate, _position, _Space
from homtrack.splines.fit import _check_degree, _check_fit, _check_times, _end_conditions, _fit, _miss


@dataclasses.dataclass(frozen=True)
class _OnGroup(_Space):
    group: LieGroup

    @property
    def dim(self) -> int:
        return self.group.dim

    def compose(self, a, b):
        return self.group.compose(a, b)

    def exp(self, d):
        return self.group.exp(d)

    def mismatch(self, target, X):
        return self.group.log(self.group.between(target, X))

    def point(self, X):
        return X

    def identity(self):
        return self.group.identity()

    def transport(self, S, v):
        return self.group.Ad_inv_apply(S, v)

    def bracket(self, a, b):
        return self.group.bracket(a, b)

    def jet(self, X, xi, xi_dot):
        return [X, xi, xi_dot]

    def end_rates(self, points, diffs, rates, frames):
        (s1, s11, s12), (e1, e22, e21) = rates[:3], rates[3:]
        last = self.group.exp(diffs[-1])
        return jnp.stack([s1 * diffs[0], s11 * diffs[0] + s12 * diffs[1],
                          e1 * diffs[-1], self.group.Ad_inv_apply(last, e22 * diffs[-2]) + e21 * diffs[-1]])


_quat_to_matrix = jax.jit(quat_to_matrix)


@functools.partial(jax.jit, static_argnums=0)
def _log_between(group: LieGroup, a: Any, b: Any) -> Array:
    return group.log(group.between(a, b))


def _rotation_angle(group: LieGroup, a: Any, b: Any) -> np.ndarray:
    """The rotation angle of ``a^-1 b`` per compact rotation factor (SO(2), SO(3), SE(3)'s)."""
    factors = group.factors if isinstance(group, Product) else (group,)
    parts_a = a if isinstance(group, Product) else (a,)
    parts_b = b if isinstance(group, Product) else (b,)
    out = [np.zeros(np.shape(jax.tree_util.tree_leaves(a)[0])[:1])]
    for f, x, y in zip(factors, parts_a, parts_b):
        if isinstance(f, (SO3, SO2, SE3)):
            d = np.asarray(_log_between(f, jnp.asarray(x), jnp.asarray(y)))
            w = d[..., 3:] if isinstance(f, SE3) else d
            out.append(np.linalg.norm(w, axis=-1))
    return np.max(np.stack(out), axis=0)


def _as_elements(group: LieGroup, waypoints: Any, name: str = "waypoints", quat_order: str = "xyzw") -> Any:
    """Waypoints as a stack of group elements (numpy), from the forms planners emit (see GroupSpline)."""
    if quat_order not in validation.QUATERNION_ORDERS:
        raise ValueError(f"quat_order must be one of {validation.QUATERNION_ORDERS}, got {quat_order!r}")
    if isinstance(group, Product):
        if not isinstance(waypoints, (tuple, list)) or len(waypoints) != len(group.factors):
            raise ValueError(f"{name} must be a tuple of {len(group.factors)} stacks, one per factor of {group}")
        return tuple(_as_elements(f, w, f"{name}[{i}]", quat_order) for i, (f, w) in enumerate(zip(group.factors, waypoints)))
    arr = validation.as_array(name, waypoints)
    if isinstance(group, SO3) and arr.ndim == 2 and arr.shape[-1] == 4:
        norm = np.linalg.norm(arr, axis=-1)
        if np.max(np.abs(norm - 1.0)) > validation.MANIFOLD_TOL:
            raise ValueError(f"{name}: quaternions must be unit to {validation.MANIFOLD_TOL:g}, "
                             f"|q| - 1 reaches {np.max(np.abs(norm - 1.0)):.3g}")
        xyzw = validation.quaternion_order(name, arr / norm[:, None], quat_order)
        arr = np.asarray(_quat_to_matrix(jnp.asarray(xyzw)))
    if isinstance(group, SO2) and arr.ndim == 1:
        c, s = np.cos(arr), np.sin(arr)
        arr = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
    g = _TREE(np.asarray, group.check(name, arr))  # numpy: slicing it eagerly in JAX would compile each slice
    if len(group.batch_shape(g)) != 1:
        raise ValueError(f"{name} must be a stack (K, ...) of elements of {group}, got shape {arr.shape}")
    return g


@functools.partial(setup_jit, static_argnums=0)
def _geodesic_guess(group: LieGroup, t: Array, W: Any, s: Array) -> Array:
    """The differences between the piecewise geodesic through ``W`` sampled at ``s``."""
    k = jnp.clip(jnp.searchsorted(t, s, side="right") - 1, 0, t.shape[0] - 2)
    u = (s - t[k]) / (t[k + 1] - t[k])
    a, b = _TREE(lambda x: x[k], W), _TREE(lambda x: x[k + 1], W)
    g = group.compose(a, group.exp(u[:, None] * group.log(group.between(a, b))))
    return group.log(group.between(_TREE(lambda x: x[:-1], g), _TREE(lambda x: x[1:], g)))


@functools.partial(jax.jit, static_argnums=0)
def _contract_group(group: LieGroup, W: Any, lam: Array) -> Any:
    """``W_0 Exp(lam Log(W_0^-1 W_m))``: the waypoints drawn towards the first."""
    first = _TREE(lambda x: x[0], W)
    return group.compose(first, group.exp(lam * group.log(group.between(first, W))))


class GroupSpline(GroupCurve):
    """An interpolating cumulative B-spline on ``group`` (the notes of :mod:`homtrack.splines`):
    ``spline(t) -> (g_d, xi_d, xi_d_dot)``, through every waypoint at its time, C^2 (degree 3) or
    C^4 (degree 5).

    Args:
        group: ``SO3()``, ``SE3()``, ``SO2()``, ``Rn(n)`` or a ``Product`` of them.
        times: ``(K,)`` strictly increasing waypoint times (s), ``K >= 2``.
        waypoints: ``K`` elements stacked, in the forms planners emit: rotation matrices
            ``(K, 3, 3)`` or quaternions ``(K, 4)`` in ``quat_order`` for SO(3), poses
            ``(K, 4, 4)`` for SE(3), matrices ``(K, 2, 2)`` or angles ``(K,)`` (rad) for SO(2),
            points ``(K, n)`` for R^n, a tuple of such stacks for a product (e.g. positions and
            quaternions). Checked and projected onto the group to the tolerance policy.
        degree: 3 (C^2) or 5 (C^4).
        velocities: ``(xi_start, xi_end)``, the body velocities ``(dim,)`` at the ends (in the
            group's conventions: rad/s, m/s); default zero (rest to rest).
        accelerations: ``(start, end)`` body accelerations ``(dim,)``, degree 5 only; default zero.
        quat_order: ``"xyzw"`` (scipy's, ROS's; the default) or ``"wxyz"`` (MuJoCo's, Eigen's)
            for quaternion waypoints; the identity written in the other order is warned of.

    Consecutive waypoints a half-turn apart are refused: the shortest rotation between them is
    not unique. Equality is identity, so a compiled simulation is reused for the same spline.
    """

    def __init__(self, group: LieGroup, times: Any, waypoints: Any, *, degree: int = 3,
                 velocities: Any = None, accelerations: Any = None, quat_order: str = "xyzw") -> None:
        if not isinstance(group, LieGroup):
            raise ValueError(f"group must be a homtrack LieGroup, got {type(group).__name__}")
        self.group = group
        self.degree = p = _check_degree(degree)
        W = _as_elements(group, waypoints, quat_order=quat_order)
        K = group.batch_shape(W)[0]
        t = _check_times(times, K)
        angle = _rotation_angle(group, _TREE(lambda x: x[:-1], W), _TREE(lambda x: x[1:], W))
        if np.any(angle > np.pi - 1e-6):
            k = int(np.argmax(angle))
            raise ValueError(f"waypoints {k} and {k + 1} are a half-turn apart ({angle[k]:.6f} rad): the shortest "
                             "rotation between them is not unique; add a waypoint between them")
        boundary = _end_conditions(p, velocities, accelerations, group.dim, group.dim)
        self.times = t
        self._times = jnp.asarray(t)
        self._coeffs = jnp.asarray(cumulative_coefficients(t, p))
        self._space = _OnGroup(group)
        guess = np.asarray(_geodesic_guess(group, self._times, W, jnp.asarray(_greville(t, p))))
        frames = np.zeros((2, 1))  # the group's boundary conditions need no frame
        self.points, self.diffs = _fit(self._space, p, t, np.asarray(self._coeffs), _TREE(lambda x: x[0], W), W,
                                       frames, boundary, guess, lambda lam: _contract_group(group, W, lam))
        _check_fit(_miss(self._space, p, self._times, self._coeffs, self.points, self.diffs, W))

    def position(self, t: Array) -> Any:
        return _position(self._space, self.degree, self._times, self._coeffs, self.points, self.diffs, t)

    def __call__(self, t: Any) -> tuple[Any, Array, Array]:
        """``(g_d, xi_d, xi_d_dot)`` at ``t`` (s): for an array of times of shape ``S`` every
        output gains leading ``S``."""
        return tuple(_evaluate(self._space, self.degree, self._data, jnp.asarray(t, dtype=float)))

    def derivatives(self, t: Any, order: int) -> list[Array]:
        """The body velocity ``xi_d(t)`` and its first ``order - 1`` time derivatives, each
        ``(*t.shape, dim)``, by nested forward-mode differentiation (exact)."""
        order = validation.positive_int("order", order)
        return _evaluate(self._space, self.degree, self._data, jnp.asarray(t, dtype=float), order)[1:]

    @property
    def _data(self) -> tuple:
        return self._times, self._coeffs, self.points, self.diffs
