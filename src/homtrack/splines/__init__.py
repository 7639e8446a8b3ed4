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

The package holds, from the basis up:

* :mod:`~homtrack.splines.basis`: the clamped knot vector, the cumulative basis' exact power-basis
  coefficients (:func:`cumulative_coefficients`) and its rates at a time;
* :mod:`~homtrack.splines.curve`: the spline on either space, its value and closed-form jet;
* :mod:`~homtrack.splines.fit`: fitting the differences through the waypoints and end conditions;
* :mod:`~homtrack.splines.group`: :class:`GroupSpline` on a Lie group;
* :mod:`~homtrack.splines.sphere`: :class:`SphereSpline` on S^n;
* :mod:`~homtrack.splines.timing`: :func:`retime`, waypoint times from speed and acceleration limits.
"""

from homtrack.splines.basis import _end_basis_rates, _greville, _span, clamped_knots, cumulative_coefficients
from homtrack.splines.curve import _TREE, _chain, _chain_jit, _evaluate, _jet, _position, _Space
from homtrack.splines.fit import (
    _FIT_TOL,
    _at,
    _check_degree,
    _check_fit,
    _check_times,
    _end_conditions,
    _fit,
    _fit_step,
    _levenberg_marquardt,
    _miss,
    _with_end_conditions,
)
from homtrack.splines.group import (
    GroupSpline,
    _as_elements,
    _contract_group,
    _geodesic_guess,
    _log_between,
    _OnGroup,
    _quat_to_matrix,
    _rotation_angle,
)
from homtrack.splines.sphere import SphereSpline, _contract_sphere, _lifts, _OnSphere, _sphere_guess
from homtrack.splines.timing import _limit, _peak_ratio, retime

__all__ = ["GroupSpline", "SphereSpline", "clamped_knots", "cumulative_coefficients", "retime"]
