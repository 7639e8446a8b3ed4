"""Corollary 2 for one state and a reference sample: the pure step behind
:class:`homtrack.lie.Tracker` (and its generated C, :mod:`homtrack.codegen`)."""

from __future__ import annotations

from typing import Any, Callable

from homtrack.core.shapes import Array
from homtrack.lie.control import tracking_torque
from homtrack.lie.groups import LieGroup
from homtrack.lie.navigation import NavigationFunction

__all__ = ["step", "step_reference"]


def step(group: LieGroup, nav: NavigationFunction, g: Any, xi: Array, sample, inertia: Array, damping: Array) -> Array:
    """Corollary 2's body torque/force ``(dim,)`` for one state and a reference sample
    ``(g_d, xi_d, xi_d_dot)`` (eq. ``lie_group_tracking_control``)."""
    g_d, xi_d, xi_d_dot = sample
    return tracking_torque(group, g, xi, g_d, xi_d, xi_d_dot, inertia, damping, nav)


def step_reference(group: LieGroup, nav: NavigationFunction, reference: Callable, t: Array, g: Any, xi: Array,
                   inertia: Array, damping: Array) -> Array:
    """As :func:`step`, with the sample ``reference(t)``."""
    return step(group, nav, g, xi, reference(t), inertia, damping)
