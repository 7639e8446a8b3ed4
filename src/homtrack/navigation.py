"""Navigation functions on Lie groups, at their stable public address.

They live with their family in :mod:`homtrack.lie.navigation`; this module re-exports them so
that ``from homtrack.navigation import SO3Trace`` keeps working.
"""

from homtrack.lie.navigation import (
    NavigationFunction,
    ProductSum,
    QuadraticRn,
    SE3Navigation,
    SO2Cosine,
    SO3Trace,
)

__all__ = ["NavigationFunction", "SO3Trace", "QuadraticRn", "SO2Cosine", "SE3Navigation", "ProductSum"]
