"""Numerical configuration applied when :mod:`homtrack` is imported.

homtrack computes in float64: the lift's exactness (``|R_d e_n - q_d| <= 1e-12``) and the
error-dynamics identities the tests check are float64 statements. JAX defaults to float32,
so importing homtrack turns on ``jax_enable_x64`` before any array is created. The checked
public functions convert their inputs to float64; :func:`homtrack.sphere.simulate` can run its
state loop in float32 on request (``dtype="float32"``), with the lift still computed in float64.
"""

import jax

jax.config.update("jax_enable_x64", True)
