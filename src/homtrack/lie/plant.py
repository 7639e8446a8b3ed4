"""Euler-Poincare systems on a Lie group and the Runge-Kutta-Munthe-Kaas integrator.

The plant (``DESIGN.md``): ``I xi_dot = ad*_xi(I xi) + tau``, ``g_dot = g xi``, for a
left-invariant kinetic energy with inertia ``I`` (symmetric positive definite, ``dim x dim``).
"""

from __future__ import annotations

from typing import Any, Callable

import jax.numpy as jnp

from homtrack.core.integrators import ButcherTableau, rk_step
from homtrack.core.shapes import Array
from homtrack.lie.groups import LieGroup


def acceleration(group: LieGroup, xi: Array, tau: Array, inertia: Array, inertia_inv: Array | None = None) -> Array:
    """``xi_dot = I^-1 (ad*_xi(I xi) + tau)``; ``xi, tau (*b, dim)``, ``inertia (dim, dim)``.

    Pass ``inertia_inv`` when it is known: a matrix product is much cheaper than a batched solve.
    """
    rhs = group.ad_star(xi, jnp.einsum("ij,...j->...i", inertia, xi)) + tau
    if inertia_inv is None:
        return jnp.linalg.solve(inertia, rhs[..., None])[..., 0]
    return jnp.einsum("ij,...j->...i", inertia_inv, rhs)


def dexpinv_neg(group: LieGroup, u: Array, xi: Array) -> Array:
    """``dexp^-1_{-u}(xi) = xi + [u, xi] / 2 + [u, [u, xi]] / 12 + O(u^4)``.

    With ``g = g_n exp(u)``, ``g_dot = g xi`` is ``u_dot = dexp^-1_{-u}(xi)``; the series to
    second order is enough for an order-4 RKMK method (Munthe-Kaas 1999).
    """
    a = group.bracket(u, xi)
    return xi + 0.5 * a + group.bracket(u, a) / 12.0


def rkmk_step(
    tableau: ButcherTableau,
    group: LieGroup,
    field: Callable[[Any, Any, Array], Array],
    stage_context: Callable[[float], Any],
    g: Any,
    xi: Array,
    h: float | Array,
) -> tuple[Any, Array]:
    """One Runge-Kutta-Munthe-Kaas step of ``g_dot = g xi``, ``xi_dot = field(ctx, g, xi)``.

    The RK method runs on ``(u, xi)`` in the chart ``u -> g exp(u)`` from ``u = 0``, and the step
    ends with ``g exp(u_1)``: the configuration stays on the group to round-off, and the order is
    the tableau's. ``g`` and ``xi`` may carry leading batch axes that ``field`` broadcasts over.
    """

    u0 = jnp.zeros_like(xi)

    def vf(ctx, y):
        u, v = y
        if u is u0:  # the first stage sits at the chart's origin: exp(0) = I, dexp^-1_0 = id
            return v, field(ctx, g, v)
        gi = group.retract(g, u)
        return dexpinv_neg(group, u, v), field(ctx, gi, v)

    u1, xi1 = rk_step(tableau, vf, stage_context, (u0, xi), h)
    return group.retract(g, u1), xi1
