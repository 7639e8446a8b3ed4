"""The homogeneous Riemannian manifold (S^n, Psi, m rho) of Example 1 (label ``example:sphere``).

S^n is the unit sphere in R^(n+1); SO(n+1) acts by ``Psi(R, q) = R q`` (eq. ``sphere_action``);
the origin is ``0_{S^n} = e_n``, the last basis vector; the metric is ``m`` times the round metric
``rho``. The reductive split (Example ``kinematic_n_sphere``) is

    f = {[[X, 0], [0, 0]] : X in so(n)}        (the stabilizer algebra of e_n)
    q = {[[0, u], [-u^T, 0]] : u in R^n}       (Ad_F-invariant complement).

The principal bundle ``pi: SO(n+1) -> S^n, R -> R e_n`` is trivialised over two charts by the
sections of :func:`section`: chart 0 is singular only at ``-e_n``, chart 1 only at ``+e_n``.
Shapes follow :mod:`homtrack.core.shapes`.
Each map but :func:`random_states` is jitted, as in :mod:`homtrack.core.so`: an eager call compiles
one program per shape. (Eager, the sampler's two Gaussian draws share one compiled program.)
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from homtrack.core import validation as check
from homtrack.core.shapes import Array, ArrayLike


@functools.partial(jax.jit, static_argnums=0)
def origin(n: int) -> Array:
    """The origin ``e_n`` of S^n: shape ``(n+1,)``."""
    return jnp.zeros(n + 1).at[n].set(1.0)


@jax.jit
def action(R: ArrayLike, q: ArrayLike) -> Array:
    """The action ``Psi(R, q) = R q`` (eq. ``sphere_action``): ``(*b, n+1, n+1), (*b, n+1)``."""
    return jnp.einsum("...ij,...j->...i", jnp.asarray(R), jnp.asarray(q))


@jax.jit
def project_tangent(q: ArrayLike, v: ArrayLike) -> Array:
    """Orthogonal projection of ``v`` onto ``T_q S^n``: ``(I - q q^T) v``, shape ``(*b, n+1)``."""
    q, v = jnp.asarray(q), jnp.asarray(v)
    return v - jnp.sum(q * v, axis=-1, keepdims=True) * q


@jax.jit
def project_state(q: ArrayLike, qdot: ArrayLike) -> tuple[Array, Array]:
    """Nearest point of TS^n: normalise ``q`` and make ``qdot`` tangent at it."""
    q = jnp.asarray(q)
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    return q, project_tangent(q, qdot)


@jax.jit
def metric(v: ArrayLike, w: ArrayLike, mass: float = 1.0) -> Array:
    """The invariant metric ``m rho(v, w) = m v . w`` on tangent vectors at the same point."""
    return mass * jnp.sum(jnp.asarray(v) * jnp.asarray(w), axis=-1)


@jax.jit
def horizontal(u: ArrayLike) -> Array:
    """The element ``[[0, u], [-u^T, 0]]`` of q: ``(*b, n) -> (*b, n+1, n+1)``."""
    u = jnp.asarray(u)
    n = u.shape[-1]
    X = jnp.zeros(u.shape[:-1] + (n + 1, n + 1), dtype=u.dtype)
    X = X.at[..., :n, n].set(u)
    return X.at[..., n, :n].set(-u)


@jax.jit
def split(X: ArrayLike) -> tuple[Array, Array]:
    """Reductive split of ``X`` in so(n+1) into its f and q parts (each ``(*b, n+1, n+1)``)."""
    X = jnp.asarray(X)
    n = X.shape[-1] - 1
    Xf = jnp.zeros_like(X).at[..., :n, :n].set(X[..., :n, :n])
    return Xf, X - Xf


@jax.jit
def embed_fiber(F: ArrayLike) -> Array:
    """Stabilizer element ``blockdiag(F, 1)`` from ``F`` in SO(n): ``(*b, n, n) -> (*b, n+1, n+1)``."""
    F = jnp.asarray(F)
    n = F.shape[-1]
    out = jnp.zeros(F.shape[:-2] + (n + 1, n + 1), dtype=F.dtype)
    return out.at[..., :n, :n].set(F).at[..., n, n].set(1.0)


@jax.jit
def rotation_between(a: ArrayLike, b: ArrayLike) -> Array:
    """The rotation in the plane of unit vectors ``a`` and ``b`` taking ``a`` to ``b``.

    ``I + W + W^2 / (1 + a.b)`` with ``W = b a^T - a b^T``; singular only at ``b = -a``. The
    denominator is guarded so that the unused branch of a ``where`` stays finite.
    """
    a, b = jnp.asarray(a), jnp.asarray(b)
    a, b = jnp.broadcast_arrays(a, b)
    W = b[..., :, None] * a[..., None, :] - a[..., :, None] * b[..., None, :]
    den = 1.0 + jnp.sum(a * b, axis=-1)
    den = jnp.where(den > 1e-300, den, 1.0)
    eye = jnp.eye(a.shape[-1], dtype=W.dtype)
    return eye + W + (W @ W) / den[..., None, None]


@functools.partial(jax.jit, static_argnums=0)
def _flip(n: int) -> Array:
    """A fixed rotation ``S`` with ``S e_n = -e_n``: the half-turn in the (e_{n-1}, e_n) plane."""
    return jnp.diag(jnp.ones(n + 1).at[n - 1].set(-1.0).at[n].set(-1.0))


@jax.jit
def section(q: ArrayLike, chart: ArrayLike) -> Array:
    """Local section ``sigma_j`` of ``pi: SO(n+1) -> S^n``, ``sigma_j(q) e_n = q``.

    ``chart = 0``: ``sigma_0(q) = rotation_between(e_n, q)``, smooth away from ``q = -e_n``.
    ``chart = 1``: ``sigma_1(q) = rotation_between(-e_n, q) S``, smooth away from ``q = +e_n``.
    ``q``: ``(*b, n+1)``, ``chart``: integer array broadcastable to ``*b``.
    """
    q = jnp.asarray(q)
    n = q.shape[-1] - 1
    e = origin(n).astype(q.dtype)
    s0 = rotation_between(e, q)
    s1 = rotation_between(-e, q) @ _flip(n)
    return jnp.where((jnp.asarray(chart) == 0)[..., None, None], s0, s1)


@jax.jit
def chart_for(q: ArrayLike) -> Array:
    """The chart whose singularity is farther from ``q``: 0 if ``q . e_n >= 0``, else 1."""
    q = jnp.asarray(q)
    return jnp.where(q[..., -1] >= 0.0, 0, 1)


def random_states(
    key: Array, num: int, n: int, *, speed_std: float = 1.0
) -> tuple[Array, Array]:
    """``num`` random states of TS^n: q uniform on S^n, qdot isotropic Gaussian in T_q S^n.

    Each tangent component has standard deviation ``speed_std`` (rad/s), so the speed follows a
    chi distribution with n degrees of freedom (``speed_std >= 0``, else a ValueError). Returns
    arrays of shape ``(num, n+1)``.
    """
    speed_std = check.nonnegative("speed_std", speed_std)
    kq, kv = jax.random.split(key)
    q = jax.random.normal(kq, (num, n + 1))
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    v = speed_std * jax.random.normal(kv, (num, n + 1))
    return q, project_tangent(q, v)
