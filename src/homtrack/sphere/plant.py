"""The fully-actuated mechanical system on (S^n, m rho): Definition 3,
eq. ``mechanical_system_dynamics``, ``nabla_qdot qdot = kappa^sharp(f)``.

In the embedding, ``m qddot = -m |qdot|^2 q + (I - q q^T) f``: the normal part of an applied
force is absorbed by the constraint.
"""

from __future__ import annotations

import jax.numpy as jnp

from homtrack.core.shapes import Array


def acceleration(q: Array, qdot: Array, f: Array, mass: float | Array = 1.0) -> Array:
    """``qddot`` for state ``(q, qdot)`` and force ``f`` (all ``(*b, n+1)``), mass ``m > 0``."""
    f_t = f - jnp.sum(f * q, axis=-1, keepdims=True) * q
    return -jnp.sum(qdot * qdot, axis=-1, keepdims=True) * q + f_t / mass
