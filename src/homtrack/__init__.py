"""homtrack: almost-global trajectory tracking for fully-actuated mechanical systems on
homogeneous Riemannian manifolds (Welde & Kumar, IEEE L-CSS 2024).

Importing homtrack enables float64 in JAX (see :mod:`homtrack._config`).
"""

from homtrack import _config  # noqa: F401  (must run before any array is created)
from homtrack import groups, lie, lifts, navigation, references, spaces, sphere

__version__ = "0.1.0"

__all__ = ["groups", "lie", "lifts", "navigation", "references", "spaces", "sphere", "__version__"]
