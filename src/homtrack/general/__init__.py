"""Theorem 1 on a homogeneous space the user defines, with its geometry by automatic differentiation.

* :mod:`~homtrack.general.space`: :class:`HomogeneousSpace`, a definition of (Q, Phi, kappa) by a
  constraint, a Lie-algebra basis, the action, the origin and the metric, with ``validate()``
  and the Levi-Civita connection;
* :mod:`~homtrack.general.control`: Theorem 1 (eq. ``mechanical_tracking_control``), the general
  horizontal lift (Proposition 2 with the fiber correction of Remark 3), the error state, and
  Remark 1's feedback transformation (eq. ``feedback_transformation``) for systems whose kinetic
  energy is not invariant;
* :mod:`~homtrack.general.closed_loop`: the batch closed loop;
* :mod:`~homtrack.general.spaces`: shipped spaces (S^n, SO(3), Stiefel, H^2, S^2 x S^2,
  R^3 x S^2) and Remark 1 systems (spherical pendulums, the heavy top).
* :mod:`~homtrack.general.problems`: tracking problems on those spaces (space, design, reference,
  actual system) with a sampler of initial states, for demos, tests and the study.
"""

from homtrack.general.closed_loop import GeneralRollout, simulate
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
