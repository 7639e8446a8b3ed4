"""Small dense solves without LAPACK, for matrices batched over states inside compiled loops.

The matrices here are small (a metric on R^N with N <= ~12, a constraint Gram matrix, a group
element), so Gauss-Jordan elimination with partial pivoting, unrolled over the columns, costs
little and is plain XLA arithmetic: no custom call, no thread pool, differentiable (the pivot
choice is piecewise constant), fused with the arithmetic around it. (jaxlib 0.10's batched LAPACK
kernels, ``getrf`` behind ``jnp.linalg.solve``, split a batch over the intra-op pool and could
deadlock it; fixed in 0.11.1, and the elimination is kept for the reasons above.)
"""

from __future__ import annotations

import jax.numpy as jnp

from homtrack.core.shapes import Array


def solve(A: Array, B: Array, *, pivot: bool = True) -> Array:
    """``A^-1 B`` for ``A (*batch, n, n)`` and ``B (*batch, n)`` or ``(*batch, n, k)`` (as
    ``jnp.linalg.solve``), by Gauss-Jordan elimination unrolled over the ``n`` columns. ``A``
    must be nonsingular.

    ``pivot=True``: partial pivoting (row swaps). ``pivot=False`` (for a symmetric positive-
    definite ``A``, whose elimination is stable without swaps, as Cholesky's is): no argmax and
    no row gathers, so the elimination fuses into a few elementwise kernels. ``n = 1`` is a
    division either way."""
    A = jnp.asarray(A)
    B = jnp.asarray(B)
    kernel = _solve if pivot else _solve_unpivoted
    if B.ndim == A.ndim - 1:
        return jnp.vectorize(kernel, signature="(n,n),(n)->(n)")(A, B)
    return jnp.vectorize(kernel, signature="(n,n),(n,k)->(n,k)")(A, B)


def _solve_unpivoted(A: Array, B: Array) -> Array:
    return _solve(A, B, pivot=False)


def _solve(A: Array, B: Array, pivot: bool = True) -> Array:
    vector = B.ndim == 1
    n = A.shape[0]
    if n == 1:
        return B / A[0, 0]
    M = jnp.concatenate([A, B[:, None] if vector else B], axis=1)
    rows = jnp.arange(n)
    for k in range(n):
        if pivot:
            # Swap row k with the row of the largest |entry| in column k at or below k.
            p = k + jnp.argmax(jnp.abs(M[k:, k]))
            order = jnp.where(rows == k, p, jnp.where(rows == p, k, rows))
            M = M[order]
        pivot_row = M[k] / M[k, k]
        M = M - M[:, k : k + 1] * pivot_row[None, :]
        M = M.at[k].set(pivot_row)
    X = M[:, n:]
    return X[:, 0] if vector else X


def inv(A: Array, *, pivot: bool = True) -> Array:
    """``A^-1`` for ``A (*batch, n, n)`` (:func:`solve` against the identity)."""
    A = jnp.asarray(A)
    return solve(A, jnp.broadcast_to(jnp.eye(A.shape[-1], dtype=A.dtype), A.shape), pivot=pivot)
