"""A homogeneous Riemannian manifold (Q, Phi, kappa) that a user defines, with its geometry.

Q is embedded in R^N as the zero set of a ``constraint(q) -> (k,)`` (so ``dim Q = N - k``); G is
a matrix Lie group (``d x d`` matrices) given by a basis of its algebra; ``action(g, q)`` is Phi
as a JAX function; ``metric(q) -> (N, N)`` is a symmetric positive-definite ambient matrix whose
restriction to ``T_q Q`` is kappa (only that restriction matters: any smooth extension off Q
gives the same Levi-Civita connection on Q, by the Gauss formula). Everything geometric is
computed by automatic differentiation:

* tangent projection: the kappa-orthogonal projector onto ``ker C(q)``, ``C = d constraint``;
* Levi-Civita connection: ``nabla_X Y = P_kappa(dY[X] + Gamma(X, Y))`` with ``Gamma`` the
  Christoffel symbols of the ambient metric;
* the plant ``nabla_qdot qdot = kappa^sharp(f)`` (Definition ``mechanical_system``).

The reductive complement q is the Frobenius-orthogonal complement of the stabilizer algebra
``f = ker dPhi^{0_Q}`` unless given. :meth:`HomogeneousSpace.validate` checks the definition
numerically (transitivity near the origin, invariance of the metric, Ad_F-invariance of q) and
raises ``ValueError`` naming the property that failed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import weakref
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core import linalg
from homtrack.core.compile import setup_jit
from homtrack.core.shapes import Array


@contextlib.contextmanager
def user_code(what: str):
    """Turn JAX's tracing errors from numpy-written callables into a ValueError with the hint."""
    try:
        yield
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError,
            jax.errors.TracerBoolConversionError) as err:
        raise ValueError(
            f"{what} must be written with jax.numpy (jnp), not numpy or Python branching on values: JAX traces "
            f"every function given to homtrack.general. Original error: {type(err).__name__}: {str(err)[:300]}"
        ) from err


@functools.partial(jax.jit, static_argnames=("squarings", "order"))
def expm(X: Array, squarings: int = 10, order: int = 10) -> Array:
    """Matrix exponential by scaling and squaring with a fixed Taylor order, ``(*b, d, d)``.

    Branch-free (unlike ``jax.scipy.linalg.expm``), so it compiles in a fraction of the time and
    differentiates cleanly; the truncation error is below 1e-16 relative for ``|X| < 100``.
    """
    Y = X / (2.0**squarings)
    eye = jnp.broadcast_to(jnp.eye(X.shape[-1], dtype=X.dtype), X.shape)

    # Horner's form of the Taylor polynomial, then the squarings, as loops with static trip
    # counts: the lift table traces about twenty of these per step, and unrolled they dominated
    # its compilation. Static bounds lower to scans, which reverse-mode differentiates.
    def horner(i, out):
        k = order - i
        return eye + (out @ Y) / k

    out = jax.lax.fori_loop(0, order, horner, eye)
    return jax.lax.fori_loop(0, squarings, lambda _, m: m @ m, out)


def _inverse_blocks(basis: np.ndarray) -> tuple[tuple[int, int, bool], ...]:
    """The finest split of ``0..d`` into intervals ``[a, b)`` that no basis matrix couples, each
    with whether its block of the basis is skew-symmetric. G is block-diagonal in that split
    (exponentials and products keep it), and a block's group lies in SO(b - a) where its basis is
    skew."""
    d = basis.shape[1]
    coupled = np.any(np.abs(basis) > 0.0, axis=0)
    coupled = coupled | coupled.T
    blocks, a, reach = [], 0, 0
    for i in range(d):
        reach = max(reach, i, int(np.flatnonzero(coupled[i]).max(initial=i)))
        if reach == i:
            B = basis[:, a : i + 1, a : i + 1]
            blocks.append((a, i + 1, bool(np.allclose(B, -np.swapaxes(B, 1, 2), rtol=0.0, atol=1e-14))))
            a = i + 1
    return tuple(blocks)


def _block_inverse(g: Array, a: int, b: int, orthogonal: bool) -> Array:
    block = g[a:b, a:b]
    return block.T if orthogonal else linalg.inv(block)


@dataclasses.dataclass(frozen=True, eq=False)
class HomogeneousSpace:
    """A user-defined homogeneous Riemannian manifold; hashable by identity (a static jit argument).

    Args:
        name: for messages.
        constraint: ``q (N,) -> (k,)``, zero exactly on Q (``k = 0``: Q is all of R^N).
        basis: ``(m, d, d)`` basis of the Lie algebra of G (matrices).
        action: ``(g (d, d), q (N,)) -> (N,)``, a left action: ``action(g h, q) = action(g, action(h, q))``.
        origin: ``0_Q``, ``(N,)``.
        metric: ``q -> (N, N)`` SPD, the invariant metric kappa in the embedding.
        complement: optional ``(m_q, d, d)`` basis of the reductive complement q.
    """

    name: str
    constraint: Callable[[Array], Array]
    basis: np.ndarray
    action: Callable[[Array, Array], Array]
    origin: np.ndarray
    metric: Callable[[Array], Array]
    complement: np.ndarray | None = None
    complement_action: np.ndarray = dataclasses.field(init=False, repr=False)
    complement_action_pinv: np.ndarray = dataclasses.field(init=False, repr=False)
    metric_inverse: np.ndarray | None = dataclasses.field(init=False, repr=False)
    metric_spd: bool = dataclasses.field(init=False, repr=False)
    inverse_blocks: tuple = dataclasses.field(init=False, repr=False)

    def __post_init__(self) -> None:
        basis = np.asarray(self.basis, dtype=float)
        if basis.ndim != 3 or basis.shape[1] != basis.shape[2]:
            raise ValueError(f"{self.name}: basis must have shape (m, d, d), got {basis.shape}")
        object.__setattr__(self, "basis", basis)
        object.__setattr__(self, "inverse_blocks", _inverse_blocks(basis))
        object.__setattr__(self, "origin", np.asarray(self.origin, dtype=float))
        with user_code(f"{self.name}: the action"):
            if self.complement is None:
                object.__setattr__(self, "complement", self._complement())
            else:
                object.__setattr__(self, "complement", np.asarray(self.complement, dtype=float))
        # dPhi^{0_Q} restricted to q and its pseudo-inverse, computed once: the lift solves with
        # them at every stage, and a constant matrix keeps SVDs (and their derivatives) out of
        # the compiled loop.
        with user_code(f"{self.name}: the action"):
            A = self._complement_action()
        object.__setattr__(self, "complement_action", A)
        object.__setattr__(self, "complement_action_pinv", np.linalg.pinv(A) if A.size else A.T)
        with user_code(f"{self.name}: the metric"):
            inverse, spd = metric_facts(self, self.metric)
        object.__setattr__(self, "metric_inverse", inverse)
        object.__setattr__(self, "metric_spd", spd)

    # --- sizes -------------------------------------------------------------------------------
    @property
    def ambient_dim(self) -> int:
        return int(self.origin.size)

    @property
    def codim(self) -> int:
        return int(np.prod(jax.eval_shape(self.constraint, jax.ShapeDtypeStruct(self.origin.shape, jnp.float64)).shape))

    @property
    def dim(self) -> int:
        return self.ambient_dim - self.codim

    @property
    def group_size(self) -> int:
        return int(self.basis.shape[1])

    # --- group helpers -----------------------------------------------------------------------
    def algebra(self, coeffs: Array, basis: np.ndarray | None = None) -> Array:
        """``sum_i coeffs_i B_i`` for ``coeffs (*b, m)``."""
        B = jnp.asarray(self.basis if basis is None else basis)
        return jnp.einsum("...i,ijk->...jk", coeffs, B)

    def group_inverse(self, g: Array) -> Array:
        """``g^-1`` for ``g (d, d)`` in G, block by block (:attr:`inverse_blocks`): a transpose
        where the block's group is orthogonal, else Gauss-Jordan elimination with partial
        pivoting. (A pivoted elimination's symbolic row swaps cost O(d^4) in generated C.)"""
        if len(self.inverse_blocks) == 1:
            return _block_inverse(g, *self.inverse_blocks[0])
        d = self.group_size
        rows = [jnp.concatenate([jnp.zeros((b - a, a)), _block_inverse(g, a, b, orth), jnp.zeros((b - a, d - b))],
                                axis=1) for a, b, orth in self.inverse_blocks]
        return jnp.concatenate(rows, axis=0)

    def group_exp(self, X: Array) -> Array:
        return expm(X)

    def infinitesimal_action(self, q: Array) -> Array:
        """``dPhi^q``: the matrix ``(N, m)`` whose column i is ``d/ds Phi(exp(s B_i), q)``."""
        eye = jnp.eye(self.group_size)
        cols = [jax.jvp(lambda g: self.action(g, q), (eye,), (jnp.asarray(B),))[1] for B in self.basis]
        return jnp.stack(cols, -1)

    def _complement_action(self) -> np.ndarray:
        """``(N, m_q)``: column i is ``d/ds Phi(exp(s Q_i), 0_Q)`` for the complement basis ``Q_i``."""
        if not len(self.complement):
            return np.zeros((self.origin.size, 0))
        return np.asarray(_complement_action_at(self, jnp.asarray(self.complement)))

    def _complement(self) -> np.ndarray:
        A = np.asarray(_infinitesimal_action_at(self, jnp.asarray(self.origin)))
        _, s, Vt = np.linalg.svd(A)
        rank = int(np.sum(s > 1e-9 * max(1.0, s.max())))
        # Rows of Vt beyond the rank span ker dPhi^0 (coefficients of the stabilizer algebra).
        # The complement is orthogonal to it in the coefficient inner product, which is the
        # Frobenius one when the basis is orthonormal; validate() checks Ad_F-invariance.
        return np.einsum("ij,jkl->ikl", Vt[:rank], self.basis)

    # --- geometry ----------------------------------------------------------------------------
    # Derived once per space, at trace time: a constant metric has no Christoffel symbols (its
    # jvp and grad are never traced); a positive-definite metric (and a constraint Gram matrix
    # built from one) is solved without pivoting (no argmax, no row gathers); the kappa-
    # projection onto T_q Q and M^-1 share one elimination with several right-hand sides.
    @property
    def metric_constant(self) -> bool:
        """Whether the ambient metric is one constant matrix (detected once, at construction)."""
        return self.metric_inverse is not None

    def constraint_jacobian(self, q: Array) -> Array:
        if self.codim == 0:
            return jnp.zeros((0, self.ambient_dim))
        return jax.jacrev(self.constraint)(q)

    def _gram_solve(self, G: Array, b: Array) -> Array:
        # C M^-1 C^T is positive definite when M is; a codimension-1 Gram "matrix" is a division.
        return linalg.solve(G, b, pivot=not self.metric_spd)

    def project(self, q: Array, v: Array) -> Array:
        """kappa-orthogonal projection of ``v`` onto ``T_q Q``."""
        if self.codim == 0:
            return v
        C = self.constraint_jacobian(q)
        Minv_Ct = self.metric_solve(q, C.T)
        lam = self._gram_solve(C @ Minv_Ct, C @ v)
        return v - Minv_Ct @ lam

    def metric_solve(self, q: Array, B: Array) -> Array:
        """``M(q)^-1 B``: one matrix product when the ambient metric is constant (detected once,
        at construction), else :func:`homtrack.core.linalg.solve` (unpivoted when ``M`` is
        positive definite)."""
        if self.metric_inverse is not None:
            return jnp.asarray(self.metric_inverse) @ B
        return linalg.solve(self.metric(q), B, pivot=not self.metric_spd)

    def christoffel(self, q: Array, u: Array, w: Array) -> Array:
        """Ambient ``Gamma(u, w)^k = M^{kl} (dM[u]_{lj} w^j + dM[w]_{li} u^i - d_l (u^T M w)) / 2``
        (zero, without tracing a derivative, for a constant metric)."""
        if self.metric_constant:
            return jnp.zeros_like(u)
        return self.metric_solve(q, self._christoffel_lowered(q, u, w))

    def _christoffel_lowered(self, q: Array, u: Array, w: Array) -> Array:
        """``M Gamma(u, w)``, the covector ``(dM[u] w + dM[w] u - d(u^T M w)) / 2``."""
        if self.metric_constant:
            return jnp.zeros_like(u)
        dMu = jax.jvp(self.metric, (q,), (u,))[1]
        if u is w:  # Gamma(v, v), as the plant asks: one jvp and one gradient
            return dMu @ u - 0.5 * jax.grad(lambda x: u @ self.metric(x) @ u)(q)
        dMw = jax.jvp(self.metric, (q,), (w,))[1]
        grad = jax.grad(lambda x: u @ self.metric(x) @ w)(q)
        return 0.5 * (dMu @ w + dMw @ u - grad)

    def covariant_derivative(self, curve: Callable[[Array], Array], field: Callable[[Array], Array], r: Array, *,
                             tangent: bool = True) -> Array:
        """``(nabla_{gamma'} Y)(r)`` for a curve ``gamma = curve`` in Q and a field ``Y`` along it.
        ``tangent=False`` leaves out the final kappa-projection onto ``T_gamma Q``: the result is then
        the covariant derivative plus some ``M^-1 C^T mu``."""
        gamma, gamma_dot = jax.jvp(curve, (r,), (jnp.ones_like(r),))
        Y, Y_dot = jax.jvp(field, (r,), (jnp.ones_like(r),))
        cov = Y_dot + self.christoffel(gamma, gamma_dot, Y)
        return self.project(gamma, cov) if tangent else cov

    def flat(self, q: Array, v: Array) -> Array:
        """``kappa^flat(v)`` as an ambient covector (row), ``M(q) v``."""
        return self.metric(q) @ v

    def sharp(self, q: Array, f: Array) -> Array:
        """``kappa^sharp(f)``: the tangent vector ``P_kappa(M^-1 f)`` (annihilator of T_q Q ignored)."""
        return self.project(q, self.metric_solve(q, f))

    def _constraint_curvature(self, q: Array, qdot: Array) -> Array:
        """``dC[qdot] qdot = d^2/ds^2 c(q + s qdot)``: one second-order directional derivative,
        not the Jacobian's (N columns) derivative."""
        return jax.jvp(lambda x: jax.jvp(self.constraint, (x,), (qdot,))[1], (q,), (qdot,))[1]

    def _constrained(self, q: Array, qdot: Array, C: Array, base: Array, Minv_Ct: Array) -> Array:
        """``base + M^-1 C^T lam`` with ``lam`` such that ``C q_ddot = -dC[qdot] qdot``."""
        lam = self._gram_solve(C @ Minv_Ct, -self._constraint_curvature(q, qdot) - C @ base)
        return base + Minv_Ct @ lam

    def acceleration(self, q: Array, qdot: Array, a: Array) -> Array:
        """Ambient ``q_ddot`` of the curve with ``nabla_qdot qdot = a`` (a tangent): the covariant
        equation plus the normal acceleration that keeps the constraint, ``C q_ddot = -dC[qdot] qdot``."""
        base = a - self.christoffel(q, qdot, qdot)
        if self.codim == 0:
            return base
        C = self.constraint_jacobian(q)
        return self._constrained(q, qdot, C, base, self.metric_solve(q, C.T))

    def geodesic_acceleration_and_sharp(self, q: Array, qdot: Array, f: Array) -> tuple[Array, Array]:
        """``(acceleration(q, qdot, 0), sharp(q, f))`` with one elimination of the constraint's Gram
        matrix for both right-hand sides (Remark 1's feedback transformation needs both at ``q``)."""
        base = -self.christoffel(q, qdot, qdot)
        if self.codim == 0:
            return base, self.metric_solve(q, f)
        C = self.constraint_jacobian(q)
        X = self.metric_solve(q, jnp.concatenate([f[:, None], C.T], axis=1))
        Minv_f, Minv_Ct = X[:, 0], X[:, 1:]
        rhs = jnp.stack([-self._constraint_curvature(q, qdot) - C @ base, C @ Minv_f], axis=1)
        lam = self._gram_solve(C @ Minv_Ct, rhs)
        return base + Minv_Ct @ lam[:, 0], Minv_f - Minv_Ct @ lam[:, 1]

    def force_acceleration(self, q: Array, qdot: Array, f: Array) -> Array:
        """Ambient ``q_ddot`` of ``nabla_qdot qdot = kappa^sharp(f)`` for a covector ``f (N,)``:
        ``acceleration(q, qdot, sharp(q, f))`` in one elimination. The kappa-projection in
        ``sharp`` only removes a component along ``M^-1 C^T``, which the constraint's multiplier
        absorbs, so ``M q_ddot = f - M Gamma(qdot, qdot) + C^T lam`` is solved directly."""
        w = f - self._christoffel_lowered(q, qdot, qdot)
        if self.codim == 0:
            return self.metric_solve(q, w)
        C = self.constraint_jacobian(q)
        X = self.metric_solve(q, jnp.concatenate([w[:, None], C.T], axis=1))
        return self._constrained(q, qdot, C, X[:, 0], X[:, 1:])

    def retract(self, q: Array, iterations: int = 3) -> Array:
        """Nearest point of Q by Gauss-Newton on the constraint (quadratic convergence)."""
        if self.codim == 0:
            return q
        for _ in range(iterations):
            C = self.constraint_jacobian(q)
            q = q - C.T @ linalg.solve(C @ C.T, self.constraint(q), pivot=False)
        return q

    def project_state(self, q: Array, qdot: Array) -> tuple[Array, Array]:
        q = self.retract(q)
        return q, self.project(q, qdot)

    def project_step(self, q: Array, qdot: Array) -> tuple[Array, Array]:
        """The state at the end of an integrator step, back onto TQ for the next: one Gauss-Newton
        step of :meth:`retract` and the velocity's projection along ``C^T`` (orthogonal in R^N),
        sharing one elimination of ``C C^T`` at ``q`` (two right-hand sides).

        For the loop, not for arbitrary input (that is :meth:`project_state`): the step's flow
        keeps ``c(q) = 0`` and ``C qdot = 0``, so the RK step leaves ``q`` within its local
        error ``eps`` of Q, and Gauss-Newton's quadratic convergence makes one step enough:
        ``|c| = O(eps^2)`` after it; ``qdot`` is made tangent at the step's ``q``, so at the
        returned point ``C qdot = O(eps |qdot|)``, the order of the step's own error. Either
        projection onto T_q Q removes only an ``O(eps)`` normal part, so the kappa-orthogonal one
        of :meth:`project_state` is not needed here."""
        if self.codim == 0:
            return q, qdot
        C = self.constraint_jacobian(q)
        rhs = jnp.stack([jnp.atleast_1d(self.constraint(q)), C @ qdot], axis=1)
        X = linalg.solve(C @ C.T, rhs, pivot=False)
        return q - C.T @ X[:, 0], qdot - C.T @ X[:, 1]

    # --- validation --------------------------------------------------------------------------
    def random_group(self, key: Array, scale: float = 1.0) -> Array:
        c = scale * jax.random.normal(key, (self.basis.shape[0],))
        return self.group_exp(self.algebra(c))

    def random_point(self, key: Array, scale: float = 1.0) -> Array:
        return self.action(self.random_group(key, scale), jnp.asarray(self.origin))

    def validate(self, *, trials: int = 8, seed: int = 0, tol: float = 1e-8) -> "HomogeneousSpace":
        """Check the definition numerically; raise ``ValueError`` naming the failed property."""
        with user_code(f"{self.name}: the constraint, action and metric"):
            return self._validate(trials=trials, seed=seed, tol=tol)

    def _validate(self, *, trials: int, seed: int, tol: float) -> "HomogeneousSpace":
        o = jnp.asarray(self.origin)
        c_o, A, C, M = (np.asarray(x) for x in _origin_data(self))
        c0 = np.abs(c_o).max(initial=0.0)
        if c0 > tol:
            raise ValueError(f"{self.name}: the origin does not satisfy the constraint (|c(0_Q)| = {c0:.3g})")
        if C.size and np.abs(C @ A).max() > tol * max(1.0, np.abs(A).max()):
            raise ValueError(f"{self.name}: the action does not preserve Q (its generators leave T_0 Q)")
        rank = np.linalg.matrix_rank(A, tol=1e-9 * max(1.0, np.abs(A).max()))
        if rank < self.dim:
            raise ValueError(
                f"{self.name}: the action is not transitive near the origin: dPhi^0 has rank {rank} < dim Q = {self.dim}"
            )
        Aq = self.complement_action
        if np.linalg.matrix_rank(Aq, tol=1e-9) != self.dim or self.complement.shape[0] != self.dim:
            raise ValueError(f"{self.name}: the complement q does not map isomorphically onto T_0 Q")
        # Ad_F-invariance of q: [f, q] must lie in q for f in the stabilizer algebra.
        stab = self._stabilizer_basis(A)
        Qflat = self.complement.reshape(self.complement.shape[0], -1).T
        for F in stab:
            for X in self.complement:
                br = (F @ X - X @ F).reshape(-1)
                resid = br - Qflat @ np.linalg.lstsq(Qflat, br, rcond=None)[0]
                if np.abs(resid).max() > 1e-8 * max(1.0, np.abs(br).max()):
                    raise ValueError(f"{self.name}: the complement q is not Ad_F-invariant ([f, q] leaves q)")
        self._check_metric_positive(o, "the origin", data=(C, M))
        rng = np.random.default_rng(seed)
        m = self.basis.shape[0]
        draws = [jnp.asarray(rng.standard_normal((trials, size))) for size in (m, m, m, o.size, o.size)]
        gaps, lhs, rhs = (np.asarray(x) for x in _invariance_trials(self, *draws))
        if gaps.max() > 1e-8:
            raise ValueError(f"{self.name}: action(g h, q) != action(g, action(h, q)): not a left action")
        bad = np.abs(lhs - rhs) > 1e-8 * np.maximum(1.0, np.abs(lhs))
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(
                f"{self.name}: the metric is not invariant under the action: kappa(v, w) = {lhs[i]:.6g} but "
                f"kappa(dPhi_g v, dPhi_g w) = {rhs[i]:.6g}"
            )
        _VALIDATED.add(self)
        return self

    def _check_metric_positive(self, q: Array, where: str, data=None) -> None:
        """kappa restricted to ``T_q Q`` must be positive definite (an indefinite ambient metric,
        like H^2's Minkowski form, is fine as long as its restriction is). ``data``: ``(C, M)``
        at ``q`` if already computed."""
        C, M = (np.asarray(x) for x in (data if data is not None else _jacobian_and_metric(self, q)))
        if C.size:
            _, s, Vt = np.linalg.svd(C)
            B = Vt[int(np.sum(s > 1e-12 * max(1.0, s.max()))):].T
        else:
            B = np.eye(self.ambient_dim)
        eig = np.linalg.eigvalsh(0.5 * (B.T @ (M + M.T) @ B))
        if eig.min() <= 1e-12 * max(1.0, np.abs(eig).max()):
            raise ValueError(
                f"{self.name}: the metric is not positive definite on T_q Q at {where}: the smallest eigenvalue "
                f"of its restriction is {eig.min():.3g}"
            )

    @property
    def validated(self) -> bool:
        """Whether :meth:`validate` has passed for this space (``simulate`` runs it once if not)."""
        return self in _VALIDATED

    def _stabilizer_basis(self, A: np.ndarray) -> np.ndarray:
        _, s, Vt = np.linalg.svd(A)
        rank = int(np.sum(s > 1e-9 * max(1.0, s.max())))
        return np.einsum("ij,jkl->ikl", Vt[rank:], self.basis)


_VALIDATED: "weakref.WeakSet[HomogeneousSpace]" = weakref.WeakSet()
_FACTS: "weakref.WeakKeyDictionary[Callable, weakref.WeakKeyDictionary]" = weakref.WeakKeyDictionary()


def metric_facts(space: HomogeneousSpace, metric: Callable[[Array], Array]) -> tuple[np.ndarray | None, bool]:
    """``(M^-1 or None, spd)`` for an ambient ``metric`` on ``space``'s embedding, derived once
    per (callable, space) and evaluated eagerly even while a caller is being traced:

    * ``M^-1`` if ``metric`` returns the same nonsingular matrix at the origin and at random
      points of the ambient space (a metric that varies differs there almost surely): its
      Christoffel symbols vanish and its solves are one product;
    * ``spd``: whether it is symmetric positive definite on all of R^N at the origin and at random
      points of Q, so that its solves (and the constraint's Gram matrices) need no pivoting.
    """
    try:
        per_space = _FACTS.setdefault(metric, weakref.WeakKeyDictionary())
    except TypeError:  # not weak-referenceable: derived again each time
        per_space = weakref.WeakKeyDictionary()
    if space in per_space:
        return per_space[space]
    o = np.asarray(space.origin)
    rng = np.random.default_rng(0)
    ambient = o + np.concatenate([np.zeros((1, o.size)), rng.standard_normal((3, o.size))])
    coeffs = rng.standard_normal((4, space.basis.shape[0]))
    with jax.ensure_compile_time_eval():
        M_ambient, M_on_Q = (np.asarray(x, dtype=float) for x in _metric_samples(space, metric, ambient, coeffs))
    M0 = M_ambient[0]
    inverse = None
    if M0.shape == (o.size, o.size) and np.linalg.matrix_rank(M0) == o.size and all(
            np.array_equal(M, M0) for M in M_ambient[1:]):
        inverse = np.linalg.inv(M0)
    spd = True
    for M in (M0, *M_on_Q):
        if M.shape != (o.size, o.size) or not np.allclose(M, M.T, rtol=1e-12, atol=1e-14):
            spd = False
            break
        eig = np.linalg.eigvalsh(M)
        if eig.min() <= 1e-10 * max(1.0, np.abs(eig).max()):
            spd = False
            break
    per_space[space] = (inverse, spd)
    return inverse, spd


# Construction and validation evaluate a handful of small functions at the origin and at random
# points: compiled as a few programs, not op by op (which compiles every primitive once: seconds).
@functools.partial(setup_jit, static_argnums=(0, 1))
def _metric_samples(space: HomogeneousSpace, metric, ambient, coeffs):
    """``metric`` at the ambient points ``ambient (k, N)`` and at ``Phi(expm(c . B), 0_Q)`` for
    each row ``c`` of ``coeffs``."""
    o = jnp.asarray(space.origin)
    on_Q = jax.vmap(lambda c: space.action(space.group_exp(space.algebra(c)), o))(coeffs)
    return jax.vmap(metric)(ambient), jax.vmap(metric)(on_Q)


@functools.partial(setup_jit, static_argnums=0)
def _infinitesimal_action_at(space: HomogeneousSpace, q):
    return space.infinitesimal_action(q)


@functools.partial(setup_jit, static_argnums=0)
def _complement_action_at(space: HomogeneousSpace, complement):
    o, eye = jnp.asarray(space.origin), jnp.eye(space.group_size)
    return jax.vmap(lambda X: jax.jvp(lambda g: space.action(g, o), (eye,), (X,))[1], out_axes=-1)(complement)


@functools.partial(jax.jit, static_argnums=0)
def _jacobian_and_metric(space: HomogeneousSpace, q):
    return space.constraint_jacobian(q), space.metric(q)


@functools.partial(setup_jit, static_argnums=0)
def _origin_data(space: HomogeneousSpace):
    """``c(0_Q)``, ``dPhi^{0_Q}``, ``C(0_Q)`` and ``M(0_Q)``."""
    o = jnp.asarray(space.origin)
    return (jnp.atleast_1d(space.constraint(o)), space.infinitesimal_action(o), space.constraint_jacobian(o),
            space.metric(o))


@functools.partial(setup_jit, static_argnums=0)
def _invariance_trials(space: HomogeneousSpace, cg, ch, cq, nv, nw):
    """Random checks of the left-action law and of the metric's invariance (vmapped over trials)."""

    def one(cg, ch, cq, nv, nw):
        g, h = space.group_exp(space.algebra(cg)), space.group_exp(space.algebra(ch))
        q = space.action(space.group_exp(space.algebra(cq)), jnp.asarray(space.origin))
        gap = jnp.abs(space.action(g @ h, q) - space.action(g, space.action(h, q))).max()
        v, w = space.project(q, nv), space.project(q, nw)
        dv = jax.jvp(lambda x: space.action(g, x), (q,), (v,))[1]
        dw = jax.jvp(lambda x: space.action(g, x), (q,), (w,))[1]
        gq = space.action(g, q)
        return gap, v @ space.metric(q) @ w, dv @ space.metric(gq) @ dw

    return jax.vmap(one)(cg, ch, cq, nv, nw)
