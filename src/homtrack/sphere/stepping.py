"""Corollary 1 stepped call by call: the pure ``init``/``step`` pair behind
:class:`homtrack.sphere.Tracker` (and its generated C, :mod:`homtrack.codegen`).

* :func:`init` ``(t0, q_d0, R0=None) -> TrackerState``;
* :func:`step` ``(state, t, q, qdot, sample, gains) -> (force, state)`` for a reference sample
  ``(q_d, q_d_dot, q_d_ddot)`` at ``t``: the lift moves by the rotation in the plane of its old
  and new base points (:func:`advance_sampled`), so ``Rd e_n = q_d`` holds to round-off.

See :mod:`homtrack.sphere.tracker` for why one rotation per call suffices.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax.numpy as jnp

from homtrack.core.shapes import Array, ArrayLike
from homtrack.sphere import lift as lifts
from homtrack.sphere.control import tracking_force
from homtrack.sphere.space import rotation_between

__all__ = ["Sample", "TrackerState", "Gains", "init", "advance_sampled", "step", "step_reference"]

Sample = tuple[Array, Array, Array]


class TrackerState(NamedTuple):
    """``t ()`` the time of the last call (s); ``Rd (n+1, n+1)`` the lift there (``Rd e_n = q_d(t)``)."""

    t: Array
    Rd: Array


class Gains(NamedTuple):
    """``kp, kd, mass`` of Corollary 1 (arrays, so new values do not recompile)."""

    kp: Array
    kd: Array
    mass: Array


def init(t0: ArrayLike, q_d0: ArrayLike, R0: ArrayLike | None = None) -> TrackerState:
    """The tracker state at ``t0``: the lift ``R0`` (default: the section of the nearer chart at
    ``q_d0``). Unchecked (see :class:`Tracker` for the checked entry point)."""
    q_d0 = jnp.asarray(q_d0, dtype=float)
    Rd = lifts.default_initial(q_d0) if R0 is None else jnp.asarray(R0, dtype=float)
    return TrackerState(jnp.asarray(t0, dtype=float), Rd)


def _orthonormalise(R: Array) -> Array:
    """One Newton-Schulz step towards the nearest rotation: quadratic, so round-off that
    accumulates over millions of calls stays at round-off."""
    return 0.5 * R @ (3.0 * jnp.eye(R.shape[-1], dtype=R.dtype) - R.T @ R)


def advance_sampled(Rd: Array, q_d: Array) -> Array:
    """A lift at a new base point ``q_d`` from the lift ``Rd`` at the last one: ``Rd`` turned by
    the rotation in the plane of ``Rd e_n`` and ``q_d`` (:func:`rotation_between`), so that
    ``Rd e_n = q_d`` exactly. The turn is horizontal, so the sequence follows the horizontal lift
    to first order in the step; the force does not depend on the rest (see the module notes)."""
    Rd = _orthonormalise(Rd)
    return rotation_between(Rd[:, -1], q_d) @ Rd


def _force(Rd: Array, q: Array, qdot: Array, sample: Sample, gains: Gains) -> Array:
    _, qd_dot, qd_ddot = sample
    Rd_dot, Rd_ddot = lifts.derivatives(Rd, qd_dot, qd_ddot)
    return tracking_force(q, qdot, Rd, Rd_dot, Rd_ddot, gains.kp, gains.kd, gains.mass)


def step(state: TrackerState, t: Array, q: Array, qdot: Array, sample: Sample, gains: Gains) -> tuple[Array, TrackerState]:
    """Corollary 1's force at ``(t, q, qdot)`` for a streamed reference sample
    ``(q_d, q_d_dot, q_d_ddot)`` at ``t``, and the state at ``t``. Eq.
    ``sphere_mechanical_tracking_controller`` with the lift advanced by :func:`advance_sampled`.

    ``q, qdot (n+1,)`` on TS^n; returns the force ``(n+1,)`` (N, tangent at ``q``)."""
    Rd = advance_sampled(state.Rd, sample[0])
    return _force(Rd, q, qdot, sample, gains), TrackerState(t, Rd)


def step_reference(reference: Callable, state: TrackerState, t: Array, q: Array, qdot: Array,
                   gains: Gains) -> tuple[Array, TrackerState]:
    """As :func:`step`, with the sample ``reference(t)`` evaluated in the same compiled call."""
    return step(state, t, q, qdot, reference(t), gains)
