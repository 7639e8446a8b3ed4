"""Reference curves on S^n, at their stable public address.

They live with their family in :mod:`homtrack.sphere.references`; this module re-exports them
so that ``from homtrack.references import FigureEight`` keeps working.
"""

from homtrack.sphere.references import (
    CurveFromPosition,
    FigureEight,
    GreatCircle,
    Loxodrome,
    PoleToPole,
    SphereCurve,
    SphereSweep,
)

__all__ = ["SphereCurve", "CurveFromPosition", "GreatCircle", "FigureEight", "PoleToPole", "Loxodrome", "SphereSweep"]
