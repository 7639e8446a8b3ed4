"""Homogeneous spaces shipped as :class:`HomogeneousSpace` definitions, with navigation functions.

Each ``*_space`` function returns a validated space; each ``*_navigation`` a potential
``P(q) -> ()`` with ``0_Q`` as unique local minimiser (checked numerically in the tests).
"""

from __future__ import annotations

import itertools
import math

import jax.numpy as jnp
import numpy as np

from homtrack.general.space import HomogeneousSpace


def so_basis(n: int) -> np.ndarray:
    """Frobenius-orthonormal basis ``(E_ij - E_ji) / sqrt 2`` of so(n), ``(n(n-1)/2, n, n)``."""
    out = []
    for i, j in itertools.combinations(range(n), 2):
        B = np.zeros((n, n))
        B[i, j], B[j, i] = -1 / math.sqrt(2), 1 / math.sqrt(2)
        out.append(B)
    return np.array(out)


def _blockdiag_basis(*bases: np.ndarray) -> np.ndarray:
    sizes = [b.shape[1] for b in bases]
    d = sum(sizes)
    out, off = [], 0
    for b, s in zip(bases, sizes):
        for B in b:
            M = np.zeros((d, d))
            M[off : off + s, off : off + s] = B
            out.append(M)
        off += s
    return np.array(out)


def sphere_space(n: int, mass: float = 1.0) -> HomogeneousSpace:
    """(S^n, SO(n+1), m rho) of Example ``example:sphere``, origin ``e_n``."""
    o = np.zeros(n + 1)
    o[n] = 1.0
    return HomogeneousSpace(
        name=f"S^{n}",
        constraint=lambda q: jnp.atleast_1d(q @ q - 1.0),
        basis=so_basis(n + 1),
        action=lambda g, q: g @ q,
        origin=o,
        metric=lambda q: mass * jnp.eye(n + 1),
    ).validate()


def sphere_navigation(n: int, kp: float) -> callable:
    """Eq. ``sphere_navigation``: ``P(q) = -kP e_n . q`` (plus kP so that ``P(0_Q) = 0``)."""
    return lambda q: kp * (1.0 - q[n])


def so3_metric(inertia, *, constant: bool | None = None):
    """Ambient metric on R^9 (row-major ``vec R``) restricting to the left-invariant metric of
    ``inertia`` on SO(3): ``kappa(R A, R B) = vee(A) . I vee(B)`` for skew ``A, B``. Only the
    restriction to T SO(3) affects the connection on Q (Gauss formula), so two extensions:

    * ``constant=True``: the constant ``I_3 (x) J_d`` with ``J_d = tr(I)/2 I_3 - I``, from
      ``vee(A) . I vee(B) = tr(A J_d B^T) = tr(R A J_d (R B)^T)`` (``R^T R = I``). It has no
      Christoffel symbols, and its solves are one product. It is positive definite on R^9
      exactly when ``J_d`` is, i.e. when the principal moments satisfy the strict triangle
      inequality, as every rigid body's but a planar lamina's do.
    * ``constant=False``: ``M(R) = P^T K0 P`` for the map ``P: vec V -> vec(R^T V)``, with ``K0``
      the form ``vee(A) . I vee(A) + |sym A|^2``, positive definite on R^9 for every positive-definite
      inertia, but varying with R (its Christoffel symbols come from autodiff). ``R^T``, not
      ``R^-1``: they agree on SO(3) with their first derivatives along it, which is all the
      connection on Q sees. Written as ``M[(k,j),(l,m)] = sum R_ki K0[(i,j),(n,m)] R_ln``.

    ``constant=None`` (default) takes the constant extension where it is positive definite.

    Args:
        inertia: ``(3, 3)`` symmetric positive-definite inertia (body frame).
        constant: which extension; ``True`` raises ``ValueError`` where ``J_d`` is not positive definite.
    """
    I = np.asarray(inertia, dtype=float)
    if I.shape != (3, 3) or not np.allclose(I, I.T) or np.linalg.eigvalsh(0.5 * (I + I.T)).min() <= 0.0:
        raise ValueError(f"inertia must be a symmetric positive-definite (3, 3) matrix, got {I.tolist()}")
    Jd = 0.5 * np.trace(I) * np.eye(3) - I
    eig = np.linalg.eigvalsh(Jd)
    definite = eig.min() > 1e-9 * np.abs(eig).max()
    if constant and not definite:
        raise ValueError(f"constant=True needs tr(inertia)/2 - inertia positive definite (the strict triangle "
                         f"inequality of the principal moments); its eigenvalues are {eig.tolist()}")
    if constant or (constant is None and definite):
        K = jnp.asarray(np.kron(np.eye(3), Jd))
        return lambda q: K
    E = np.eye(9).reshape(9, 3, 3)  # A = E_k for the k-th coordinate of vec A
    W = 0.5 * np.stack([E[:, 2, 1] - E[:, 1, 2], E[:, 0, 2] - E[:, 2, 0], E[:, 1, 0] - E[:, 0, 1]], -1)
    Sym = 0.5 * (E + np.swapaxes(E, -1, -2)).reshape(9, 9)
    K0 = jnp.asarray((W @ I @ W.T + Sym @ Sym.T).reshape(3, 3, 3, 3))

    def metric(q):
        R = q.reshape(3, 3)
        return jnp.einsum("ki,ijnm,ln->kjlm", R, K0, R).reshape(9, 9)

    return metric


def so3_space(inertia) -> HomogeneousSpace:
    """SO(3) acting on itself by left multiplication, in R^9 (row-major ``vec R``), with the
    left-invariant metric of ``inertia`` (:func:`so3_metric`: the constant extension where it is
    positive definite)."""
    iu = np.triu_indices(3)
    return HomogeneousSpace(
        name="SO(3)",
        constraint=lambda q: (q.reshape(3, 3).T @ q.reshape(3, 3) - jnp.eye(3))[iu],
        basis=so_basis(3),
        action=lambda g, q: (g @ q.reshape(3, 3)).reshape(9),
        origin=np.eye(3).reshape(9),
        metric=so3_metric(inertia),
        complement=so_basis(3),
    ).validate()


def stiefel_space(n: int, k: int, mass: float = 1.0) -> HomogeneousSpace:
    """The Stiefel manifold V_k(R^n) of orthonormal k-frames (``X^T X = I``, row-major ``vec X``)
    under SO(n) by left multiplication, origin the first k columns of I, metric ``m |.|_F^2``.
    It is not a Lie group for ``k < n - 1``; the stabilizer of the origin is SO(n - k)."""
    if not 1 <= k <= n - 1:
        raise ValueError(f"k must satisfy 1 <= k <= n - 1, got n = {n}, k = {k}")
    iu = np.triu_indices(k)
    E = np.eye(n)[:, :k]
    return HomogeneousSpace(
        name=f"V_{k}(R^{n})",
        constraint=lambda q: (q.reshape(n, k).T @ q.reshape(n, k) - jnp.eye(k))[iu],
        basis=so_basis(n),
        action=lambda g, q: (g @ q.reshape(n, k)).reshape(n * k),
        origin=E.reshape(n * k),
        metric=lambda q: mass * jnp.eye(n * k),
    ).validate()


def stiefel_navigation(n: int, k: int, weights) -> callable:
    """``P(X) = sum_i w_i (1 - X_ii)`` = ``tr(W (I - E^T X))`` with distinct weights ``w_1 > ... > w_k > 0``."""
    w = jnp.asarray(np.asarray(weights, dtype=float))
    return lambda q: jnp.sum(w * (1.0 - jnp.diagonal(q.reshape(n, k)[:k, :k])))


def hyperbolic_plane(mass: float = 1.0) -> HomogeneousSpace:
    """The hyperbolic plane ``H^2 = {x : x0^2 + x1^2 - x2^2 = -1, x2 > 0}`` = SO+(2,1)/SO(2), a
    non-compact homogeneous space that is not a Lie group, with the metric induced by the
    Minkowski form ``eta = diag(1, 1, -1)`` (Riemannian on H^2 though indefinite on R^3)."""
    eta = np.diag([1.0, 1.0, -1.0])
    K1 = np.zeros((3, 3))
    K1[0, 2] = K1[2, 0] = 1.0
    K2 = np.zeros((3, 3))
    K2[1, 2] = K2[2, 1] = 1.0
    L = np.zeros((3, 3))
    L[0, 1], L[1, 0] = -1.0, 1.0
    return HomogeneousSpace(
        name="H^2",
        constraint=lambda x: jnp.atleast_1d(x @ jnp.asarray(eta) @ x + 1.0),
        basis=np.array([K1, K2, L]),
        action=lambda g, x: g @ x,
        origin=np.array([0.0, 0.0, 1.0]),
        metric=lambda x: mass * jnp.asarray(eta),
        complement=np.array([K1, K2]),
    ).validate()


def hyperbolic_navigation(k: float) -> callable:
    """``P(x) = k (cosh d(x, 0) - 1) = k (x2 - 1)``: proper, with the origin its only critical point."""
    return lambda x: k * (x[2] - 1.0)


def sphere_product_space(m1: float = 1.0, m2: float = 1.0) -> HomogeneousSpace:
    """S^2 x S^2 under SO(3) x SO(3) (6x6 block-diagonal matrices), metric ``m1 rho + m2 rho``."""
    o = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 1.0])
    M = np.diag([m1] * 3 + [m2] * 3)
    return HomogeneousSpace(
        name="S^2 x S^2",
        constraint=lambda q: jnp.stack([q[:3] @ q[:3] - 1.0, q[3:] @ q[3:] - 1.0]),
        basis=_blockdiag_basis(so_basis(3), so_basis(3)),
        action=lambda g, q: g @ q,
        origin=o,
        metric=lambda q: jnp.asarray(M),
    ).validate()


def sphere_product_navigation(k1: float, k2: float) -> callable:
    return lambda q: k1 * (1.0 - q[2]) + k2 * (1.0 - q[5])


def position_pointing_space(mass: float = 1.0, inertia: float = 1.0) -> HomogeneousSpace:
    """R^3 x S^2 (a position and a pointing direction: 5-DOF tracking) under R^3 x SO(3), written
    as 7x7 matrices ``blockdiag([[I, x], [0, 1]], R)``; metric ``m |x_dot|^2 + J |y_dot|^2``."""
    trans = []
    for i in range(3):
        B = np.zeros((4, 4))
        B[i, 3] = 1.0
        trans.append(B)
    basis = _blockdiag_basis(np.array(trans), so_basis(3))

    def action(g, q):
        return jnp.concatenate([q[:3] + g[:3, 3], g[4:, 4:] @ q[3:]])

    return HomogeneousSpace(
        name="R^3 x S^2",
        constraint=lambda q: jnp.atleast_1d(q[3:] @ q[3:] - 1.0),
        basis=basis,
        action=action,
        origin=np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0]),
        metric=lambda q: jnp.diag(jnp.array([mass] * 3 + [inertia] * 3)),
    ).validate()


def position_pointing_navigation(Kx, k: float) -> callable:
    K = jnp.asarray(np.diag(np.asarray(Kx, dtype=float)))
    return lambda q: q[:3] @ K @ q[:3] + k * (1.0 - q[5])


def spherical_double_pendulum_metric(m1: float, m2: float, l1: float, l2: float) -> callable:
    """Kinetic energy of two point masses on massless rods, ``p1 = l1 q1``, ``p2 = p1 + l2 q2``:
    ``T = (m1 |p1'|^2 + m2 |p2'|^2) / 2``. Constant in the embedding, but its restriction to
    T(S^2 x S^2) couples the factors through ``q1 . q2``-dependent terms: not product-invariant."""
    a, b, c = (m1 + m2) * l1 * l1, m2 * l1 * l2, m2 * l2 * l2
    M = np.block([[a * np.eye(3), b * np.eye(3)], [b * np.eye(3), c * np.eye(3)]])
    return lambda q: jnp.asarray(M)



# --- Remark 1 systems: a non-invariant kinetic energy and/or extra forces on a shipped space --------
def spherical_pendulum(mass: float, length: float, gravity: float = 9.81):
    """A point mass ``mass`` (kg) on a massless rod of ``length`` (m) about a fixed pivot, on S^2
    (``q`` the rod's direction, z up): kinetic energy ``m l^2 |q_dot|^2 / 2`` and gravity's covector
    ``F = -m g l e_3``. Track it on :func:`sphere_space` (any mass) through Remark 1."""
    from homtrack.general.control import ActualSystem

    M = mass * length**2 * np.eye(3)
    weight = -mass * gravity * length * np.array([0.0, 0.0, 1.0])
    return ActualSystem(metric=lambda q: jnp.asarray(M), force=lambda q, qdot: jnp.asarray(weight))


def heavy_top(inertia, mass: float, offset, gravity: float = 9.81):
    """A fully-actuated heavy top on SO(3) (R^9, row-major ``vec R``): a rigid body pinned at a
    point, with ``inertia`` (kg m^2, about the pivot, body frame) and centre of mass at body-frame
    ``offset`` (m). Gravity's potential ``V = m g e_3 . R c`` gives the covector ``-m g vec(e_3 c^T)``.
    Tracked on :func:`so3_space` with a different (e.g. isotropic, bi-invariant) design inertia, its
    Levi-Civita connection differs from the design one: the difference tensor is the gyroscopic term."""
    from homtrack.general.control import ActualSystem

    weight = -mass * gravity * np.outer([0.0, 0.0, 1.0], np.asarray(offset, dtype=float)).reshape(9)
    return ActualSystem(metric=so3_metric(inertia), force=lambda q, qdot: jnp.asarray(weight))
