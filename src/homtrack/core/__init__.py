"""Shared machinery under every family: nothing here knows a space.

* :mod:`homtrack.core.shapes`: the array aliases and the shape conventions of every docstring.
* :mod:`homtrack.core.so`: the one home of SO(n) helpers (``hat``, ``vee``, ``skew``,
  ``so3_exp``, ``so3_log``, ``expm_skew``, quaternions), used by S^n, the Lie groups and the
  study alike.
* :mod:`homtrack.core.integrators`: explicit Runge-Kutta methods as Butcher tableaux.
* :mod:`homtrack.core.driver`: the batch layout (time blocks, state chunks on threads) that the
  family simulators share.
* :mod:`homtrack.core.linalg`: small solves without LAPACK, for matrices batched over states
  inside compiled loops (jaxlib's batched LU can deadlock on a small thread pool).
* :mod:`homtrack.core.validation`: the input checks run once at each public boundary.
* :mod:`homtrack.core.compile`: :func:`~homtrack.core.compile.setup_jit`, how the programs that run
  once per call (checks, set-up derivations) are compiled.

Imports run only downwards: ``core`` imports no other homtrack package.
"""
