"""Checks of a MuJoCo model and its data at the public boundary, shared by the controllers."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["check_data"]


def _check_model(model: Any) -> None:
    try:
        import mujoco
    except ImportError as exc:  # pragma: no cover - the extra is installed by make test
        raise ImportError("homtrack.mujoco needs MuJoCo: pip install 'homtrack[mujoco]'") from exc
    if not isinstance(model, mujoco.MjModel):
        raise ValueError(f"model must be a mujoco.MjModel, got {type(model).__name__}")
    if model.neq > 0:
        raise ValueError(f"model has {model.neq} equality constraint(s): they change the configuration space, "
                         "which the joint group does not describe; remove them")


def check_data(model: Any, data: Any, *, mass: bool = True) -> None:
    """A ``ValueError`` for ``MjData`` the controller cannot read: a non-finite ``time``, ``qpos``
    or ``qvel``, or (``mass``: for a controller that reads it) a mass matrix not yet computed (all
    zeros: ``mj_forward`` has not run)."""
    for name in ("time", "qpos", "qvel"):
        value = getattr(data, name)
        if not np.all(np.isfinite(value)):
            where = "" if name == "time" else f" at indices {np.flatnonzero(~np.isfinite(value)).tolist()}"
            raise ValueError(f"data.{name} is not finite{where}: the controller would return NaN forces")
    if mass and model.nv and not np.any(data.M):
        raise ValueError("data's mass matrix is all zeros: MuJoCo has not computed this state yet; call "
                         "mujoco.mj_forward(model, data) first (inside the control callback it is current)")
