"""How homtrack compiles what runs once per call: the checks and derivations at set-up.

A loop that steps thousands of states is worth XLA's full optimisation. A program that checks a
user's reference at twenty times, or derives a space's complement at its origin, runs once on a
few numbers: there LLVM's optimisation passes cost more than they save. :func:`setup_jit` compiles
such programs with the backend at optimisation level 0. Measured on two of homtrack's programs,
one process, medians of four (2 cores): compilation 2 to 3 times shorter, each run 2 to 7 times
longer, i.e. milliseconds once against a second of compilation.
"""

from __future__ import annotations

import jax

SETUP_OPTIONS = {"xla_backend_optimization_level": 0}
"""XLA options of :func:`setup_jit`'s programs."""


def setup_jit(fun, **jit_kwargs):
    """``jax.jit`` for a program that runs once per call on small inputs (checks, set-up
    derivations): compiled with :data:`SETUP_OPTIONS`. Use as ``@setup_jit`` or
    ``@functools.partial(setup_jit, static_argnums=0)``; not for a loop over states."""
    return jax.jit(fun, compiler_options=SETUP_OPTIONS, **jit_kwargs)
