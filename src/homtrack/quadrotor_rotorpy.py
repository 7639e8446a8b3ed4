"""The old address of :mod:`homtrack.quadrotor.rotorpy`, rotorpy's client (extra ``homtrack[rotorpy]``).

Kept so that ``from homtrack.quadrotor_rotorpy import RotorpyController`` (and the bridge's other
names) works as before; new code imports :mod:`homtrack.quadrotor.rotorpy`.
"""

from homtrack.quadrotor.rotorpy import (  # noqa: F401
    CONTROLLERS,
    Quadrotor,
    RotorpyController,
    _rotor_speeds,
    hover_flight,
    vehicle_from_params,
)
