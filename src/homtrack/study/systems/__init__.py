"""The systems a study runs: a plant, a reference, gains, and the controllers that may drive it.

* :class:`SphereSystem`: a point mass on S^2 tracking the figure-eight; Corollary 1 against
  Bullo & Lewis, Lee and spherical angles;
* :class:`GroupSystem`: a rigid body on SO(3), or the omnidirectional aerial robot under gravity
  on R^3 x SO(3); Corollary 2 against Lee-Leok-McClamroch, Maithripala and Euler angles;
* :class:`SatelliteSystem`: the axisymmetric satellite's bearing on S^2 (Remark 1's example);
* :class:`QuadrotorSystem`: the quadrotor, homtrack's cascade (Corollary 1 on the thrust
  direction) against Lee 2010's SE(3) controller, rotor limits on;
* :class:`GeneralSystem`: Theorem 1 on a user-defined space of :mod:`homtrack.general.problems`.

Every controller of a system shares its plant, reference, integrator and gains' linearisation;
the errors are the same measure for all: on S^2 ``|q - q_d|`` and ``|q_dot - q_d_dot|``, on groups
``|log(g_d^-1 g)|`` and ``|xi - Ad_{e^-1} xi_d|``.
"""

from __future__ import annotations

import functools
from typing import Callable

from homtrack.general.problems import PROBLEMS
from homtrack.quadrotor import Quadrotor, crazyflie
from homtrack.study.systems.base import System
from homtrack.study.systems.general import GeneralSystem
from homtrack.study.systems.groups import GROUP_CONTROLLERS, GroupSystem
from homtrack.study.systems.quadrotor import QUADROTOR_CONTROLLERS, QuadrotorSystem
from homtrack.study.systems.satellite import SATELLITE_CONTROLLERS, SatelliteSystem
from homtrack.study.systems.sphere import SPHERE_CONTROLLERS, SphereSystem

# The compiled programs whose cache sizes the tests read (a gain sweep compiles each once).
from homtrack.study.systems.base import _closed_loop_jacobian  # noqa: F401
from homtrack.study.systems.groups import _group_run  # noqa: F401
from homtrack.study.systems.sphere import _sphere_run  # noqa: F401

SYSTEMS: dict[str, Callable[[], System]] = {
    "sphere": SphereSystem,
    "so3": GroupSystem,
    "aerial": functools.partial(GroupSystem, aerial=True),
    "satellite": SatelliteSystem,
    "satellite_spin": functools.partial(SatelliteSystem, spin=2.0),
    "quadrotor": QuadrotorSystem,
    # the same vehicle with the mixer that keeps roll and pitch, then thrust, and gives up yaw first
    "quadrotor_tilt_first": functools.partial(QuadrotorSystem, quad=Quadrotor(mixer="tilt_first"),
                                              name="quadrotor_tilt_first"),
    # every controller's outer loop bounded as PX4 bounds its thrust vector (MPC_THR_MAX 1, MPC_THR_XY_MARG 0.3)
    "quadrotor_px4_limit": functools.partial(QuadrotorSystem, quad=Quadrotor(mixer="tilt_first"), thrust_limit=(1.0, 0.3),
                                             name="quadrotor_px4_limit"),
    # the Bitcraze Crazyflie 2 (rotorpy's parameters, T/W 1.96) with the tilt-first mixer
    "quadrotor_crazyflie": functools.partial(QuadrotorSystem, quad=crazyflie(), name="quadrotor_crazyflie"),
    **{f"general:{name}": functools.partial(GeneralSystem, problem=name) for name in PROBLEMS},
}

__all__ = [
    "SYSTEMS", "System", "SphereSystem", "GroupSystem", "SatelliteSystem", "QuadrotorSystem", "GeneralSystem",
    "SPHERE_CONTROLLERS", "GROUP_CONTROLLERS", "SATELLITE_CONTROLLERS", "QUADROTOR_CONTROLLERS",
]
