"""Lie groups acting on themselves: Corollary 2 end to end, and the omnidirectional aerial robot.

The room holds, from the geometry up:

* :mod:`~homtrack.lie.groups`: ``SO2``, ``SO3``, ``SE2``, ``SE3``, ``Rn``, ``Product`` with ``exp``,
  ``log``, ``Ad``, ``ad``, ``ad_star``; the left-invariant metric of eq.
  ``invariant_metric_on_lie_group`` is an inertia matrix;
* :mod:`~homtrack.lie.navigation`: navigation functions and ``zeta_P = dL_g^* dP`` (eq.
  ``se3_navigation`` for SE(3), sums on products);
* :mod:`~homtrack.lie.control`: the error map (eq. ``lie_group_error_map``), Corollary 2 (eq.
  ``lie_group_tracking_control``) and its error dynamics (eq. ``mechanical_error_dynamics``);
* :mod:`~homtrack.lie.plant`: the Euler-Poincare plant and the RKMK4 integrator;
* :mod:`~homtrack.lie.references`: reference curves ``t -> (g_d, xi_d, xi_d_dot)``;
* :mod:`~homtrack.lie.closed_loop`: the plant interface and the batch closed loop on the shared driver;
* :mod:`~homtrack.lie.aerial`: the omnidirectional aerial robot under gravity (Example 4);
* :mod:`~homtrack.lie.tracker`: Corollary 2 for a user's own loop (:class:`~homtrack.lie.tracker.Tracker`);
* :mod:`~homtrack.lie.api`: the checked :func:`tracking_torque` and :func:`simulate` re-exported here.
"""

from homtrack.lie.groups import (
    SE2,
    SE3,
    SO2,
    SO3,
    LieGroup,
    Product,
    Rn,
)
from homtrack.core.so import matrix_to_quat, quat_to_matrix  # SO(3) helpers, re-exported for users of lie

__all__ = ["LieGroup", "SO2", "SO3", "SE2", "SE3", "Rn", "Product", "quat_to_matrix", "matrix_to_quat"]

from homtrack.lie.api import simulate, tracking_torque  # noqa: E402
from homtrack.lie.closed_loop import EulerPoincare, LieRollout, Plant  # noqa: E402
from homtrack.lie.tracker import Tracker  # noqa: E402

__all__ += ["tracking_torque", "simulate", "EulerPoincare", "LieRollout", "Plant", "Tracker"]
