"""The n-sphere S^n as a homogeneous space of SO(n+1): Corollary 1 end to end.

The room holds, from the geometry up:

* :mod:`~homtrack.sphere.space`: the action (eq. ``sphere_action``), origin ``e_n``, metric,
  reductive split (Example ``kinematic_n_sphere``) and local sections (Remarks 2 and 3);
* :mod:`~homtrack.sphere.lift`: the horizontal lift of a reference (Proposition 2, eq.
  ``fiber_IVP``, eq. ``lift_reconstruction``);
* :mod:`~homtrack.sphere.control`: Corollary 1 (eq. ``sphere_mechanical_tracking_controller``)
  and the error dynamics (eq. ``mechanical_error_dynamics``);
* :mod:`~homtrack.sphere.plant`: the mechanical system (eq. ``mechanical_system_dynamics``);
* :mod:`~homtrack.sphere.references`: reference curves ``t -> (q_d, q_d_dot, q_d_ddot)``;
* :mod:`~homtrack.sphere.closed_loop`: the batch closed loop on the shared driver;
* :mod:`~homtrack.sphere.tracker`: Corollary 1 for a user's own loop (:class:`~homtrack.sphere.tracker.Tracker`);
* :mod:`~homtrack.sphere.api`: the checked public functions re-exported here.

>>> import homtrack.sphere as hs
>>> out = hs.simulate(reference, q0, qdot0, kp=4.0, kd=4.0, t_final=10.0)  # doctest: +SKIP
"""

from homtrack.sphere.api import horizontal_lift, simulate, tracking_force
from homtrack.sphere.tracker import Tracker
from homtrack.sphere.closed_loop import SphereRollout
from homtrack.sphere.control import error_dynamics
from homtrack.sphere.lift import SphereLift
from homtrack.sphere.plant import acceleration
from homtrack.sphere.space import action, origin, project_state, project_tangent, random_states, section

__all__ = [
    "Tracker",
    "tracking_force",
    "horizontal_lift",
    "simulate",
    "error_dynamics",
    "acceleration",
    "random_states",
    "origin",
    "action",
    "section",
    "project_state",
    "project_tangent",
    "SphereRollout",
    "SphereLift",
]
