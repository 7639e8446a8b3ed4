"""The rotation groups SO(n), the one home of their helpers: skew <-> vector maps,
exponential, logarithm, quaternions.

Conventions (``DESIGN.md``):

* ``hat(w) @ b == cross(w, b)`` for ``w, b`` in R^3 and ``vee`` is its inverse;
* for general n, ``skew(v)`` fills the strict upper triangle of an n x n skew matrix row by row
  (``W[i, j] = v_k`` for the k-th pair ``i < j`` in lexicographic order) and ``unskew`` reads it
  back. For n = 3 this ordering is *not* the cross-product one: use ``hat``/``vee`` there.

All maps broadcast over leading axes and are safe to differentiate at the identity and, for
``so3_log``, at rotation angle pi (Taylor branches and the double-``where`` trick keep both
values and gradients finite). Quaternions are scipy's scalar-last ``(x, y, z, w)``.

Each map is jitted: called on arrays outside a compiled function it compiles one program per
input shape rather than one per operation inside it; inside a compiled function it is inlined.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp

from homtrack.core.shapes import Array, ArrayLike

# Below this angle (rad) the Taylor branches are used; their truncation error is O(theta^6),
# i.e. below 1e-18 here, while the closed forms lose digits to cancellation.
_SMALL_ANGLE = 1e-3

__all__ = ["hat", "vee", "skew", "unskew", "so3_exp", "rodrigues_coefficients", "so3_log", "expm_skew", "quat_to_matrix", "matrix_to_quat"]


@jax.jit
def hat(w: ArrayLike) -> Array:
    """so(3) hat map: ``(*batch, 3) -> (*batch, 3, 3)`` with ``hat(w) @ b = w x b``."""
    w = jnp.asarray(w)
    w1, w2, w3 = w[..., 0], w[..., 1], w[..., 2]
    z = jnp.zeros_like(w1)
    return jnp.stack(
        [
            jnp.stack([z, -w3, w2], axis=-1),
            jnp.stack([w3, z, -w1], axis=-1),
            jnp.stack([-w2, w1, z], axis=-1),
        ],
        axis=-2,
    )


@jax.jit
def vee(W: ArrayLike) -> Array:
    """Inverse of :func:`hat`: ``(*batch, 3, 3) -> (*batch, 3)``.

    Reads the skew part ``(W - W^T) / 2``, so it is also the orthogonal projection of any 3 x 3
    matrix onto so(3) followed by ``vee``.
    """
    W = jnp.asarray(W)
    return 0.5 * jnp.stack(
        [W[..., 2, 1] - W[..., 1, 2], W[..., 0, 2] - W[..., 2, 0], W[..., 1, 0] - W[..., 0, 1]],
        axis=-1,
    )


def _dim_from_coords(k: int) -> int:
    n = int(round((1 + math.sqrt(1 + 8 * k)) / 2))
    if n * (n - 1) // 2 != k:
        raise ValueError(f"v has {k} coordinates, which is not n(n-1)/2 for any integer n")
    return n


@functools.partial(jax.jit, static_argnames="n")
def skew(v: ArrayLike, n: int | None = None) -> Array:
    """General so(n) map: ``(*batch, n(n-1)/2) -> (*batch, n, n)``, upper triangle row-major.

    ``n`` is inferred from the last axis when omitted (``n = 1`` needs ``n`` explicitly, its
    algebra being zero-dimensional).
    """
    v = jnp.asarray(v)
    k = v.shape[-1]
    n = _dim_from_coords(k) if n is None else n
    if n * (n - 1) // 2 != k:
        raise ValueError(f"v has {k} coordinates; so({n}) needs {n * (n - 1) // 2}")
    rows, cols = jnp.triu_indices(n, k=1)
    W = jnp.zeros(v.shape[:-1] + (n, n), dtype=v.dtype)
    W = W.at[..., rows, cols].set(v)
    return W - jnp.swapaxes(W, -1, -2)


@jax.jit
def unskew(W: ArrayLike) -> Array:
    """Inverse of :func:`skew`: ``(*batch, n, n) -> (*batch, n(n-1)/2)`` of the skew part."""
    W = jnp.asarray(W)
    n = W.shape[-1]
    rows, cols = jnp.triu_indices(n, k=1)
    A = 0.5 * (W - jnp.swapaxes(W, -1, -2))
    return A[..., rows, cols]


def _safe_norm(v: Array) -> tuple[Array, Array]:
    """Norm of the last axis and a mask of where it is nonzero, with finite gradients at 0."""
    sq = jnp.sum(v * v, axis=-1)
    nonzero = sq > 0.0
    return jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, sq, 1.0)), 0.0), nonzero


@jax.jit
def rodrigues_coefficients(theta2: Array) -> tuple[Array, Array]:
    """``(sin t / t, (1 - cos t) / t^2)`` for ``theta2 = t^2``: the coefficients of
    ``exp(K) = I + a K + b K^2`` for any skew ``K`` with ``K^3 = -t^2 K`` (so(3), or a rotation
    in one plane of so(n)). Taylor series below 1e-3 rad, so values and gradients are exact at 0
    (double ``where``: the unused branch never sees 0/0)."""
    small = theta2 < _SMALL_ANGLE**2
    theta2_safe = jnp.where(small, 1.0, theta2)
    theta = jnp.sqrt(theta2_safe)
    a = jnp.where(small, 1.0 - theta2 / 6.0 + theta2**2 / 120.0, jnp.sin(theta) / theta)
    b = jnp.where(small, 0.5 - theta2 / 24.0 + theta2**2 / 720.0, (1.0 - jnp.cos(theta)) / theta2_safe)
    return a, b


@jax.jit
def so3_exp(w: ArrayLike) -> Array:
    """Exponential map so(3) -> SO(3), Rodrigues' formula: ``(*batch, 3) -> (*batch, 3, 3)``.

    ``exp(hat(w)) = I + (sin t / t) hat(w) + ((1 - cos t) / t^2) hat(w)^2`` with ``t = |w|`` (rad),
    evaluated by its Taylor series below 1e-3 rad so that values and gradients are exact at 0.
    """
    w = jnp.asarray(w)
    a, b = rodrigues_coefficients(jnp.sum(w * w, axis=-1))
    K = hat(w)
    eye = jnp.eye(3, dtype=K.dtype)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


@jax.jit
def so3_log(R: ArrayLike) -> Array:
    """Logarithm SO(3) -> so(3): ``(*batch, 3, 3) -> (*batch, 3)``, angle in [0, pi] (rad).

    Uses ``theta = atan2(|v|, (tr R - 1) / 2)`` with ``v = vee(R - R^T) / 2 = sin(theta) a``
    (accurate at every angle, unlike ``arccos``). Near pi, where ``v`` vanishes, the axis comes
    from the symmetric part ``(R + R^T) / 2 - cos(theta) I = (1 - cos(theta)) a a^T``. At exactly
    pi the sign of the axis is a convention (both are logarithms).
    """
    R = jnp.asarray(R)
    v = vee(R)
    c = 0.5 * (jnp.trace(R, axis1=-2, axis2=-1) - 1.0)
    c = jnp.clip(c, -1.0, 1.0)
    s, _ = _safe_norm(v)
    theta = jnp.arctan2(s, c)

    # Branch 1 (theta <= 2pi/3): w = theta / sin(theta) * v, Taylor-expanded in s near 0.
    small = s < _SMALL_ANGLE
    s_safe = jnp.where(small, 1.0, s)
    ratio = jnp.where(small, 1.0 + s * s / 6.0 + 3.0 * s**4 / 40.0, theta / s_safe)
    w_regular = ratio[..., None] * v

    # Branch 2 (theta > 2pi/3): axis from the largest diagonal entry of (1 - c) a a^T.
    near_pi = c < -0.5
    eye = jnp.eye(3, dtype=R.dtype)
    M = 0.5 * (R + jnp.swapaxes(R, -1, -2)) - c[..., None, None] * eye
    k = jnp.argmax(jnp.diagonal(M, axis1=-2, axis2=-1), axis=-1)
    col = jnp.take_along_axis(M, k[..., None, None], axis=-1)[..., 0]
    mkk = jnp.take_along_axis(col, k[..., None], axis=-1)[..., 0]
    den = jnp.where(near_pi, mkk * (1.0 - c), 1.0)
    axis = col / jnp.sqrt(den)[..., None]
    sign = jnp.where(jnp.sum(axis * v, axis=-1) < 0.0, -1.0, 1.0)
    w_pi = (sign * theta)[..., None] * axis

    return jnp.where(near_pi[..., None], w_pi, w_regular)


@jax.jit
def expm_skew(W: ArrayLike) -> Array:
    """Exponential of skew matrices so(n) -> SO(n): ``(*batch, n, n) -> (*batch, n, n)``.

    Closed forms for n <= 3 (n = 3 by :func:`so3_exp`); otherwise scaling and squaring of a
    degree-12 Taylor polynomial (:func:`_expm_taylor`), which needs no LAPACK call: plain XLA
    arithmetic that fuses and batches under ``vmap`` with no custom call (jaxlib 0.10's batched LU
    inside ``jax.scipy.linalg.expm`` could also deadlock its thread pool, a bug fixed in 0.11.1).
    The input is assumed skew (its symmetric part is discarded for n <= 3).
    """
    W = jnp.asarray(W)
    n = W.shape[-1]
    if n == 1:
        return jnp.ones_like(W)
    if n == 2:
        a = 0.5 * (W[..., 1, 0] - W[..., 0, 1])
        c, s = jnp.cos(a), jnp.sin(a)
        return jnp.stack([jnp.stack([c, -s], -1), jnp.stack([s, c], -1)], -2)
    if n == 3:
        return so3_exp(vee(W))
    return _expm_taylor(W)


def _expm_taylor(W: Array, degree: int = 12, max_squarings: int = 40) -> Array:
    """``exp(W)`` for ``(*batch, n, n)``: ``W / 2^s`` with ``|W / 2^s|_1 <= 1/4``, a degree-12
    Taylor sum (truncation below 3e-18 relative there), then ``s`` squarings. ``s`` is chosen per
    matrix; the squaring loop runs to the batch's largest ``s``, each matrix squaring only
    while its own count lasts, so small arguments (a Magnus step) cost a few squarings."""
    norm = jnp.max(jnp.sum(jnp.abs(W), axis=-2), axis=-1)  # the 1-norm, (*batch,)
    s = jnp.clip(jnp.ceil(jnp.log2(jnp.maximum(norm, 1e-300) / 0.25)), 0, max_squarings).astype(jnp.int32)
    Y = W / (2.0 ** s.astype(W.dtype))[..., None, None]
    eye = jnp.broadcast_to(jnp.eye(W.shape[-1], dtype=W.dtype), W.shape)
    term, out = eye, eye
    for k in range(1, degree + 1):
        term = term @ Y / k
        out = out + term

    def square(i, E):
        return jnp.where((i < s)[..., None, None], E @ E, E)

    return jax.lax.fori_loop(0, jnp.max(s, initial=0), square, out)


@jax.jit
def quat_to_matrix(quat: Array) -> Array:
    """Unit quaternion ``(x, y, z, w)`` (scalar last, as ``scipy.spatial.transform.Rotation``)
    to a rotation matrix: ``(*b, 4) -> (*b, 3, 3)``. The input is normalised first."""
    quat = jnp.asarray(quat)
    quat = quat / jnp.linalg.norm(quat, axis=-1, keepdims=True)
    x, y, z, w = (quat[..., i] for i in range(4))
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            jnp.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            jnp.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


@jax.jit
def matrix_to_quat(R: Array) -> Array:
    """Rotation matrix to the unit quaternion ``(x, y, z, w)`` (scalar last) with ``w >= 0``.

    Shepperd's method: of the four algebraically equal formulas, the one with the largest
    pivot is used, so the result is accurate for every rotation.
    """
    R = jnp.asarray(R)
    tr = jnp.trace(R, axis1=-2, axis2=-1)
    d = jnp.diagonal(R, axis1=-2, axis2=-1)
    pivots = jnp.stack([d[..., 0], d[..., 1], d[..., 2], tr], -1)
    k = jnp.argmax(pivots, axis=-1)
    r = lambda i, j: R[..., i, j]  # noqa: E731
    cands = jnp.stack(
        [
            jnp.stack([1 + 2 * d[..., 0] - tr, r(0, 1) + r(1, 0), r(0, 2) + r(2, 0), r(2, 1) - r(1, 2)], -1),
            jnp.stack([r(0, 1) + r(1, 0), 1 + 2 * d[..., 1] - tr, r(1, 2) + r(2, 1), r(0, 2) - r(2, 0)], -1),
            jnp.stack([r(0, 2) + r(2, 0), r(1, 2) + r(2, 1), 1 + 2 * d[..., 2] - tr, r(1, 0) - r(0, 1)], -1),
            jnp.stack([r(2, 1) - r(1, 2), r(0, 2) - r(2, 0), r(1, 0) - r(0, 1), 1 + tr], -1),
        ],
        -2,
    )
    q = jnp.take_along_axis(cands, k[..., None, None], axis=-2)[..., 0, :]
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    return jnp.where(q[..., 3:4] < 0, -q, q)
