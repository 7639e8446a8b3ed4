"""Corollary 1: almost-global tracking on (S^n, Psi, m rho).

This module holds the unchecked, jittable formulas; :mod:`homtrack.sphere` is the checked public
entry point.
"""

from __future__ import annotations

import jax.numpy as jnp

from homtrack.core.shapes import Array


def _times_qqT_minus_I(w: Array, q: Array) -> Array:
    """``(q q^T - I) w`` for ``w, q`` of shape ``(*b, n+1)`` (a row vector times a symmetric)."""
    return jnp.sum(w * q, axis=-1, keepdims=True) * q - w


def tracking_force(
    q: Array,
    qdot: Array,
    Rd: Array,
    Rd_dot: Array,
    Rd_ddot: Array,
    kp: float | Array,
    kd: float | Array,
    mass: float | Array = 1.0,
) -> Array:
    """Corollary 1, eq. ``sphere_mechanical_tracking_controller``, with metric ``m rho``.

    ``f = -kP q_d^T (q q^T - I) - kD (qdot^T + q^T Rd_dot Rd^T)
          + m (q^T Rd_ddot + 2 qdot^T Rd_dot) Rd^T (q q^T - I)``

    with ``q_d = Rd e_n``. The paper states it for ``m = 1``; with ``kappa = m rho`` the
    covariant-derivative term of Theorem 1 (eq. ``mechanical_tracking_control``) is scaled by
    ``m`` through ``kappa^flat``, while the potential and dissipation terms are not. Shapes:
    ``q, qdot (*b, n+1)``, ``Rd, Rd_dot, Rd_ddot (*b, n+1, n+1)``; returns the force's transpose
    ``(*b, n+1)``, tangent at ``q``.
    """
    qd = Rd[..., :, -1]
    potential = -kp * _times_qqT_minus_I(qd, q)
    # (q^T Rd_dot Rd^T)^T = Rd Rd_dot^T q
    damping = -kd * (qdot + jnp.einsum("...ij,...kj,...k->...i", Rd, Rd_dot, q))
    w = jnp.einsum("...ji,...j->...i", Rd_ddot, q) + 2.0 * jnp.einsum("...ji,...j->...i", Rd_dot, qdot)
    feedforward = mass * _times_qqT_minus_I(jnp.einsum("...ij,...j->...i", Rd, w), q)
    return potential + damping + feedforward


def error_dynamics(e: Array, edot: Array, kp: float, kd: float, mass: float = 1.0) -> Array:
    """The autonomous closed-loop error system (eq. ``mechanical_error_dynamics`` on S^n):

    ``m e_ddot = -m |e_dot|^2 e + kP (e_n - (e . e_n) e) - kD e_dot``; returns ``e_ddot``.
    """
    en = jnp.zeros(e.shape[-1]).at[-1].set(1.0)
    speed2 = jnp.sum(edot * edot, axis=-1, keepdims=True)
    pull = en - e[..., -1:] * e
    return -speed2 * e + (kp * pull - kd * edot) / mass
