"""Corollary 2 on a MuJoCo model's joint group through Remark 1: the law alone, shared by the
JAX controller (:mod:`homtrack.mujoco.control`) and its generated C (:mod:`homtrack.mujoco.cbackend`)."""

from __future__ import annotations

from typing import Callable

from homtrack.core.shapes import Array
from homtrack.lie.control import tracking_torque
from homtrack.lie.navigation import NavigationFunction
from homtrack.lie.plant import acceleration
from homtrack.mujoco.joints import JointLayout, to_group

__all__ = ["generalized_force"]


def generalized_force(lay: JointLayout, nav: NavigationFunction, reference: Callable, t: Array, qpos: Array,
                      qvel: Array, M: Array, bias: Array, inertia: Array, inertia_inv: Array, damping: Array) -> Array:
    """``qfrc (nv,)`` for one state: Corollary 2 (eq. ``lie_group_tracking_control``) on the joint
    group with design metric ``inertia``, through Remark 1 (eq. ``feedback_transformation``).

    Args:
        t: time (s); ``qpos (nq,)``, ``qvel (nv,)``: MuJoCo's state.
        M: the model's mass matrix ``(nv, nv)`` at ``qpos``; bias: ``qfrc_bias - qfrc_passive (nv,)``.
        inertia, inertia_inv, damping: ``I``, ``I^-1``, ``D`` ``(nv, nv)``.
    """
    group = lay.group
    g, xi = to_group(lay, qpos), qvel
    g_d, xi_d, xi_d_dot = reference(t)
    tau = tracking_torque(group, g, xi, g_d, xi_d, xi_d_dot, inertia, damping, nav)
    return M @ acceleration(group, xi, tau, inertia, inertia_inv) + bias
