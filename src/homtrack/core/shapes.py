"""Shape conventions used in every docstring of homtrack.

``*batch`` means any number of leading axes (including none); functions documented with it
broadcast over those axes like numpy ufuncs. For the sphere S^n embedded in R^(n+1):

=====================  ======================================  =============================
name                   shape                                   meaning
=====================  ======================================  =============================
``q``, ``qdot``        ``(*batch, n+1)``                       configuration, velocity (rad/s)
``R``, ``Rd``          ``(*batch, n+1, n+1)``                  element of SO(n+1)
``f``                  ``(*batch, n+1)``                       force (a tangent covector,
                                                               stored as its transpose)
``w`` (so(3))          ``(*batch, 3)``                         angular velocity / rotation
                                                               vector (rad/s or rad)
``v`` (so(n))          ``(*batch, n(n-1)/2)``                  coordinates of a skew matrix
rollout arrays         ``(T, N, n+1)``                         T saved times, N initial states
=====================  ======================================  =============================

Time is in seconds. Masses and gains are in consistent units: with metric ``m * rho`` the
plant is ``m qddot = -m |qdot|^2 q + f``.
"""

from __future__ import annotations

from typing import Union

import jax
import numpy as np

Array = jax.Array
"""A JAX array; every public function returns these."""

ArrayLike = Union[jax.Array, np.ndarray, float, int]
"""Anything ``jnp.asarray`` accepts; every public function accepts these."""

__all__ = ["Array", "ArrayLike"]
