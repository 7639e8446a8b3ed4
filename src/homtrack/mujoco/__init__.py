"""homtrack controllers on MuJoCo models (extra ``homtrack[mujoco]``).

A model's joints are a product Lie group whose velocity is MuJoCo's ``qvel``
(:mod:`homtrack.mujoco.joints`); its kinetic energy is not invariant and gravity acts, so the
tracking controller is Corollary 2 on that group with an invariant design metric, mapped
through Remark 1 with MuJoCo's own ``M(q)`` and bias forces (:mod:`homtrack.mujoco.control`).
:func:`rollout` runs it on MuJoCo, continuously (the control callback) or sampled and held for
a whole batch (``mujoco.batch``). Shipped models (:func:`load`): ``satellite``,
``aerial_robot``, ``double_pendulum``, ``gimbal``, the 7-joint arm ``arm7`` on position servos, and
the quadrotors ``x2`` and ``crazyflie``,
which :class:`MultirotorController` flies with :mod:`homtrack.quadrotor`'s controllers
(:mod:`homtrack.mujoco.multirotor`).

In short (``reference``, ``nav`` and ``damping`` as on the docs page)::

    import homtrack.mujoco as hm
    model = hm.load("double_pendulum")
    ctrl = hm.TrackingController(model, reference, nav=nav, damping=damping)
    out = hm.rollout(model, ctrl, qpos0, qvel0, t_final=10.0)                     # continuous time
    out = hm.rollout(model, ctrl, qpos0, qvel0, t_final=10.0, control_dt=0.002)  # held at 500 Hz
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from homtrack.mujoco.control import SatelliteController, TrackingController, design_gains, mass_matrix
from homtrack.mujoco.joints import JointLayout, from_group, layout, to_group, to_velocity
from homtrack.mujoco.multirotor import Multirotor, MultirotorController, hover_states, multirotor, producible_torque
from homtrack.mujoco.rollout import MujocoRollout, rollout

__all__ = ["TrackingController", "SatelliteController", "rollout", "MujocoRollout", "load", "model_path",
           "MODELS", "layout", "to_group", "from_group", "to_velocity", "JointLayout", "mass_matrix", "design_gains",
           "QUADROTORS", "ARMS", "Multirotor", "MultirotorController", "multirotor", "hover_states", "producible_torque"]

MODELS = ("satellite", "aerial_robot", "double_pendulum", "gimbal")
QUADROTORS = ("x2", "crazyflie")
"""The shipped multirotors: an X2-like vehicle (allocation of rank 3) and a Crazyflie-like one."""
ARMS = ("arm7",)
"""The shipped arms: a Panda-like 7-joint arm on position servos, implicitfast, as Menagerie ships it."""
_DIR = Path(__file__).parent / "models"


def model_path(name: str) -> Path:
    """The MJCF file of a shipped model (one of :data:`MODELS`, :data:`QUADROTORS` or :data:`ARMS`)."""
    if name not in MODELS + QUADROTORS + ARMS:
        raise ValueError(f"name must be one of {MODELS + QUADROTORS + ARMS}, got {name!r}")
    return _DIR / f"{name}.xml"


def load(name: str) -> Any:
    """A shipped model as a ``mujoco.MjModel``."""
    import mujoco

    return mujoco.MjModel.from_xml_path(str(model_path(name)))
