"""Theorem 1 on homogeneous spaces a user defines (autodiff geometry), and Remark 1."""

from homtrack.general.control import (
    ActualSystem,
    TrackingDesign,
    check_navigation,
    difference_tensor,
    error_dynamics,
    error_state,
    feedback_transformation,
    lift_velocity,
    tracking_force,
)
from homtrack.general.closed_loop import GeneralRollout, simulate
from homtrack.general.space import HomogeneousSpace

__all__ = [
    "HomogeneousSpace",
    "TrackingDesign",
    "ActualSystem",
    "tracking_force",
    "check_navigation",
    "error_dynamics",
    "error_state",
    "lift_velocity",
    "difference_tensor",
    "feedback_transformation",
    "simulate",
    "GeneralRollout",
]
