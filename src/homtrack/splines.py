"""References from a planner's waypoints: interpolating cumulative B-splines on Lie groups and S^n.

A planner gives samples ``(t_m, W_m)``; the controllers need a smooth curve with its first and
second derivatives (the lift of Corollary 1 needs ``q_d, q_d_dot, q_d_ddot``; Corollary 2 needs
``g_d, xi_d, xi_d_dot``). :class:`GroupSpline` is the cumulative B-spline of Kim, Kim & Shin
(1995) on a :class:`~homtrack.lie.groups.LieGroup`,

    X(t) = P_0 prod_{j=1}^{M-1} Exp(Btilde_j(t) d_j),     d_j = Log(P_{j-1}^{-1} P_j),

with ``Btilde_j = sum_{l >= j} N_{l,p}`` the cumulative basis of a degree-``p`` B-spline on a
clamped, *non-uniform* knot vector whose interior knots are the waypoint times. The cumulative
form holds for any knot vector, and on the span ``[t_s, t_{s+1}]`` only ``p`` factors are
neither the identity nor a whole step: ``X(t) = P_s prod_{r=1}^{p} Exp(Btilde_{s+r}(t) d_{s+r})``.
Each ``Btilde_{s+r}`` is a polynomial of degree ``p`` on the span; its coefficients are computed
once, exactly (:func:`cumulative_coefficients`), so evaluating the spline is ``p`` exponentials
and products and its derivatives are those of polynomials. With simple interior knots it is
C^{p-1}: degree 3 gives C^2, degree 5 C^4.

**Interpolation.** A B-spline does not pass through its control points. The ``M - 1 = K + p - 2``
differences ``d_j`` are fitted so that ``X(t_m) = W_m`` at the ``K`` waypoints (``P_0 = W_0``)
and the ``p - 1`` boundary conditions hold (rest to rest by default: zero velocity at both ends,
and for degree 5 zero acceleration too; or given end velocities and accelerations). The unknowns
are the differences themselves, so no logarithm between two control points is ever taken (no
branch cut between them); Newton's method with backtracking from the piecewise geodesic through
the waypoints sampled at the Greville abscissae, Jacobian by ``jax.jacfwd``. Every waypoint is
then checked to 1e-10.

**Derivatives.** ``spline(t) -> (g_d, xi_d, xi_d_dot)`` in homtrack's conventions (body
velocities; for ``Product(Rn(3), SO3())`` the linear velocity in world coordinates), exact: the
velocity and its derivative in closed form, since each factor moves along its own one-parameter
subgroup (:func:`_jet`), and further derivatives by forward mode. ``spline.derivatives(t, order)``
returns the body velocity and its next ``order - 1`` derivatives (the quadrotor's flatness needs 4).

Times before the first waypoint or after the last hold the end configuration.

:class:`SphereSpline` is the same construction on S^n for any ``n``, in the frame bundle
``SO(n+1) -> S^n``: ``q(t) = X(t) e_n`` with every difference horizontal, ``d_j =
horizontal(u_j)`` (``u_j`` in R^n, a rotation in one plane through ``e_n``, whose exponential is
Rodrigues' formula). So ``q`` is on the sphere to round-off, and the fit has ``n`` unknowns per
difference, as many as the conditions ``q(t_m) = w_m``.
"""

from __future__ import annotations

import abc
import dataclasses
import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core import validation
from homtrack.core.compile import setup_jit
from homtrack.core.shapes import Array
from homtrack.core.so import quat_to_matrix, rodrigues_coefficients
from homtrack.lie.groups import SE3, SO2, SO3, LieGroup, Product
from homtrack.lie.references import GroupCurve
from homtrack.sphere.references import SphereCurve

__all__ = ["GroupSpline", "SphereSpline", "clamped_knots", "cumulative_coefficients", "retime"]

_TREE = jax.tree_util.tree_map
_FIT_TOL = 1e-10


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


# -- the two spaces a spline is built on ---------------------------------------------------------


class _Space(abc.ABC):
    """Where the control points live and how a point is compared with a target."""

    dim: int

    @abc.abstractmethod
    def compose(self, a: Any, b: Any) -> Any: ...

    @abc.abstractmethod
    def exp(self, d: Array) -> Any: ...

    @abc.abstractmethod
    def mismatch(self, target: Any, X: Any) -> Array:
        """``(*b, dim)``, zero where ``X`` meets ``target``."""

    @abc.abstractmethod
    def point(self, X: Any) -> Any:
        """What the spline's value is: the element itself, or ``X e_n`` on the sphere."""

    @abc.abstractmethod
    def identity(self) -> Any: ...

    @abc.abstractmethod
    def transport(self, S: Any, v: Array) -> Any:
        """``Ad_{S^-1} v`` for ``v`` in the differences' coordinates, as a Lie algebra element."""

    @abc.abstractmethod
    def bracket(self, a: Any, b: Any) -> Any:
        """``[a, b]`` of two Lie algebra elements as :meth:`transport` returns them."""

    @abc.abstractmethod
    def jet(self, X: Any, xi: Any, xi_dot: Any) -> list:
        """``[value, velocity, its derivative]`` from ``X``, its body velocity ``xi`` and ``xi_dot``:
        ``[X, xi, xi_dot]`` on a group, ``[q, q_dot, q_ddot]`` on the sphere."""

    @abc.abstractmethod
    def end_rates(self, points: Any, diffs: Array, rates: Array, frames: Any) -> Array:
        """``(4, dim)``: velocity and acceleration at the first time, then at the last, in the
        coordinates of the boundary conditions, in closed form (:func:`_end_basis_rates`)."""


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


# -- evaluation and fitting, module level so that splines of one shape share compiled code -----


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


def _position(space: _Space, p: int, times: Array, coeffs: Array, points: Any, diffs: Array, t: Array) -> Any:
    """``X(t) = P_s prod_{r=1}^{p} Exp(Btilde_{s+r}(t) d_{s+r})`` on the span ``s`` of ``t``."""
    s, d, (lam,) = _span(p, times, coeffs, diffs, t)
    g = _TREE(lambda x: x[s], points)
    for r in range(p):
        g = space.compose(g, space.exp(lam[r] * d[r]))
    return g


def _jet(space: _Space, p: int, times: Array, coeffs: Array, points: Any, diffs: Array, t: Array) -> list:
    """``[value, velocity, its derivative]`` at one ``t``, in closed form. Each factor ``E_r =
    Exp(lam_r d_r)`` moves along its own one-parameter subgroup, so its body velocity is
    ``lam_r' d_r``; with ``S_r = E_{r+1} ... E_p``, ``w_r = Ad_{S_r^-1}(lam_r' d_r)`` and
    ``eta_r = w_{r+1} + ... + w_p`` (the body velocity of ``S_r``),

        xi = sum_r w_r,     xi_dot = sum_r Ad_{S_r^-1}(lam_r'' d_r) - [eta_r, w_r],

    from ``d/dt Ad_{S^-1} v = -[eta_S, Ad_{S^-1} v]``. No differentiation is traced, so the program
    is a few times smaller than nested forward mode's."""
    s, d, (lam, lam1, lam2) = _span(p, times, coeffs, diffs, t, rates=2)
    S, xi, xi_dot = space.identity(), None, None
    for r in reversed(range(p)):
        w, a = space.transport(S, lam1[r] * d[r]), space.transport(S, lam2[r] * d[r])
        xi, xi_dot = (w, a) if xi is None else (xi + w, xi_dot + a - space.bracket(xi, w))
        S = space.compose(space.exp(lam[r] * d[r]), S)
    return space.jet(space.compose(_TREE(lambda x: x[s], points), S), xi, xi_dot)


@functools.partial(jax.jit, static_argnums=(0, 1, 4))
def _evaluate(space: _Space, p: int, data: tuple, t: Array, order: int = 2) -> list:
    """``[value, velocity, ..., (order - 1)-th derivative of the velocity]`` at ``t`` (any
    shape; outputs gain its leading axes): up to the velocity's first derivative in closed form
    (:func:`_jet`), each further one by forward-mode differentiation of the one before. The
    spline's data are arguments, so splines of one shape share one compiled program."""

    def one_more(f):  # [x, ..., x^(k)] -> [x, ..., x^(k), x^(k+1)], from one jvp of f
        def g(s):
            out, tangent = jax.jvp(f, (s,), (jnp.ones_like(s),))
            return out + [tangent[-1]]
        return g

    def at(s):
        f = functools.partial(_jet, space, p, *data)
        for _ in range(order - 2):
            f = one_more(f)
        return f(s)[: order + 1]

    if t.ndim == 0:
        return at(t)
    return _TREE(lambda x: x.reshape(t.shape + x.shape[1:]), jax.vmap(at)(t.reshape(-1)))


def _chain(space: _Space, p0: Any, diffs: Array) -> Any:
    """Control points ``P_j = P_0 Exp(d_1) ... Exp(d_j)``, stacked."""
    def step(g, d):
        g = space.compose(g, space.exp(d))
        return g, g

    # a scan, not an unrolled loop: the fit's program then does not grow with the waypoints
    _, rest = jax.lax.scan(step, p0, diffs)
    return _TREE(lambda a, b: jnp.concatenate([a[None], b]), p0, rest)


_chain_jit = jax.jit(_chain, static_argnums=0)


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


# -- checks ------------------------------------------------------------------------------------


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


def _greville(times: np.ndarray, p: int) -> np.ndarray:
    U = clamped_knots(times, p)
    return np.array([U[j + 1 : j + p + 1].mean() for j in range(times.size + p - 1)])


# -- Lie groups ---------------------------------------------------------------------------------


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


def _as_elements(group: LieGroup, waypoints: Any, name: str = "waypoints") -> Any:
    """Waypoints as a stack of group elements (numpy), from the forms planners emit (see GroupSpline)."""
    if isinstance(group, Product):
        if not isinstance(waypoints, (tuple, list)) or len(waypoints) != len(group.factors):
            raise ValueError(f"{name} must be a tuple of {len(group.factors)} stacks, one per factor of {group}")
        return tuple(_as_elements(f, w, f"{name}[{i}]") for i, (f, w) in enumerate(zip(group.factors, waypoints)))
    arr = validation.as_array(name, waypoints)
    if isinstance(group, SO3) and arr.ndim == 2 and arr.shape[-1] == 4:
        norm = np.linalg.norm(arr, axis=-1)
        if np.max(np.abs(norm - 1.0)) > validation.MANIFOLD_TOL:
            raise ValueError(f"{name}: quaternions must be unit to {validation.MANIFOLD_TOL:g}, "
                             f"|q| - 1 reaches {np.max(np.abs(norm - 1.0)):.3g}")
        arr = np.asarray(_quat_to_matrix(jnp.asarray(arr / norm[:, None])))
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
    """An interpolating cumulative B-spline on ``group`` (module notes): ``spline(t) -> (g_d,
    xi_d, xi_d_dot)``, through every waypoint at its time, C^2 (degree 3) or C^4 (degree 5).

    Args:
        group: ``SO3()``, ``SE3()``, ``SO2()``, ``Rn(n)`` or a ``Product`` of them.
        times: ``(K,)`` strictly increasing waypoint times (s), ``K >= 2``.
        waypoints: ``K`` elements stacked, in the forms planners emit: rotation matrices
            ``(K, 3, 3)`` or scipy quaternions ``(K, 4)`` ``(x, y, z, w)`` for SO(3), poses
            ``(K, 4, 4)`` for SE(3), matrices ``(K, 2, 2)`` or angles ``(K,)`` (rad) for SO(2),
            points ``(K, n)`` for R^n, a tuple of such stacks for a product (e.g. positions and
            quaternions). Checked and projected onto the group to the tolerance policy.
        degree: 3 (C^2) or 5 (C^4).
        velocities: ``(xi_start, xi_end)``, the body velocities ``(dim,)`` at the ends (in the
            group's conventions: rad/s, m/s); default zero (rest to rest).
        accelerations: ``(start, end)`` body accelerations ``(dim,)``, degree 5 only; default zero.

    Consecutive waypoints a half-turn apart are refused: the shortest rotation between them is
    not unique. Equality is identity, so a compiled simulation is reused for the same spline.
    """

    def __init__(self, group: LieGroup, times: Any, waypoints: Any, *, degree: int = 3,
                 velocities: Any = None, accelerations: Any = None) -> None:
        if not isinstance(group, LieGroup):
            raise ValueError(f"group must be a homtrack LieGroup, got {type(group).__name__}")
        self.group = group
        self.degree = p = _check_degree(degree)
        W = _as_elements(group, waypoints)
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


# -- spheres --------------------------------------------------------------------------------------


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
    (q_d, q_d_dot, q_d_ddot)``, each ``(n+1,)``, through every point at its time (module notes).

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


def retime(waypoints: Any, *, max_speed: Any, max_acceleration: Any, group: LieGroup | None = None,
           degree: int = 3, start: float = 0.0, samples: int = 64) -> GroupSpline | SphereSpline:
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

    Returns:
        The spline; its ``times`` are the chosen waypoint times.
    """
    samples = validation.positive_int("samples", samples)
    if group is None:
        P = validation.as_array("waypoints", waypoints, ndim=2)
        P = P / np.linalg.norm(P, axis=-1, keepdims=True)
        length = np.arccos(np.clip(np.sum(P[:-1] * P[1:], -1), -1.0, 1.0))
        dim = 1
    else:
        W = _as_elements(group, waypoints)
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
