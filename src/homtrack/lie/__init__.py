"""Lie groups, Corollary 2 tracking, Euler-Poincare plants and their batch simulation."""

from homtrack.lie.groups import (
    SE2,
    SE3,
    SO2,
    SO3,
    LieGroup,
    Product,
    Rn,
    matrix_to_quat,
    quat_to_matrix,
)

__all__ = ["LieGroup", "SO2", "SO3", "SE2", "SE3", "Rn", "Product", "quat_to_matrix", "matrix_to_quat"]

from homtrack.lie.api import simulate, tracking_torque  # noqa: E402
from homtrack.lie.simulate import EulerPoincare, LieRollout, Plant  # noqa: E402

__all__ += ["tracking_torque", "simulate", "EulerPoincare", "LieRollout", "Plant"]
