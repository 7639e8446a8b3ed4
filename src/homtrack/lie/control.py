"""Corollary 2: almost-global tracking on a Lie group with a left-invariant metric (unchecked
jittable cores; :func:`homtrack.lie.api.tracking_torque` is the checked entry point)."""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from homtrack.core.shapes import Array
from homtrack.lie.groups import LieGroup
from homtrack.lie.navigation import NavigationFunction


def _mv(A: Array, x: Array) -> Array:
    return jnp.einsum("...ij,...j->...i", A, x)


def errors(group: LieGroup, g: Any, xi: Array, g_d: Any, xi_d: Array) -> tuple[Any, Array]:
    """``e = g_d^-1 g`` (eq. ``lie_group_error_map``) and ``xi_e = xi - Ad_{e^-1} xi_d``."""
    e = group.between(g_d, g)
    return e, xi - group.Ad_inv_apply(e, xi_d)


def tracking_torque(
    group: LieGroup,
    g: Any,
    xi: Array,
    g_d: Any,
    xi_d: Array,
    xi_d_dot: Array,
    inertia: Array,
    damping: Array,
    nav: NavigationFunction,
) -> Array:
    """Corollary 2, eq. ``lie_group_tracking_control``:

    ``tau = -zeta_P(e) - D xi_e + I (Ad_{e^-1} xi_d_dot + [xi, xi_e]) + ad*_{xi_e}(I xi_e) - ad*_xi(I xi)``.

    ``tau`` is the left-trivialised force ``dL_g^* f`` (body torque/force), ``(*batch, dim)``.
    """
    e, xi_e = errors(group, g, xi, g_d, xi_d)
    feedforward = group.Ad_inv_apply(e, xi_d_dot) + group.bracket(xi, xi_e)
    return (
        -nav.zeta(e)
        - _mv(damping, xi_e)
        + _mv(inertia, feedforward)
        + group.ad_star(xi_e, _mv(inertia, xi_e))
        - group.ad_star(xi, _mv(inertia, xi))
    )


def error_dynamics(group: LieGroup, e: Any, xi_e: Array, inertia: Array, damping: Array, nav: NavigationFunction) -> Array:
    """The closed-loop error system (eq. ``mechanical_error_dynamics`` on a group), ``xi_e_dot`` from
    ``I xi_e_dot = ad*_{xi_e}(I xi_e) - zeta_P(e) - D xi_e`` (with ``e_dot = e xi_e``)."""
    rhs = group.ad_star(xi_e, _mv(inertia, xi_e)) - nav.zeta(e) - _mv(damping, xi_e)
    return jnp.linalg.solve(inertia, rhs[..., None])[..., 0]
