"""homtrack: almost-global trajectory tracking for fully-actuated mechanical systems on
homogeneous Riemannian manifolds (Welde & Kumar, IEEE L-CSS 2024).

The packages are the families of spaces, on top of one layer of shared machinery:

* :mod:`homtrack.sphere`: S^n, Corollary 1 (space, lift, controller, plant, references,
  simulation); :mod:`homtrack.satellite` builds Example 3 on it;
* :mod:`homtrack.lie`: Lie groups, navigation functions, Corollary 2, Euler-Poincare plants and
  the omnidirectional aerial robot;
* :mod:`homtrack.general`: Theorem 1 and Remark 1 on a homogeneous space the user defines;
* :mod:`homtrack.study`: the Monte-Carlo verification study and the baseline controllers;
* :mod:`homtrack.core`: integrators, the batch driver, validation, shapes, SO(n) helpers.

Importing homtrack enables float64 in JAX (see :mod:`homtrack._config`).
:func:`enable_compilation_cache` keeps compiled programs on disk between processes
(:mod:`homtrack.core.cache`; the ``homtrack`` command line turns it on by default).
"""

from homtrack import (
    _config,  # noqa: F401  (must run before any array is created)
    lie,
    navigation,
    references,
    sphere,
)
from homtrack.core.cache import enable_compilation_cache

__version__ = "0.1.0"

__all__ = ["enable_compilation_cache", "lie", "navigation", "references", "sphere", "__version__"]
