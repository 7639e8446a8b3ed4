"""The C backend of :class:`homtrack.sphere.Tracker` and :class:`homtrack.lie.Tracker`.

Each wraps one exported step (:mod:`homtrack.codegen.exports`), compiled at first use and
called through ctypes. The generated C applies the tolerance policy itself (projection within
``validation.MANIFOLD_TOL``, refusal beyond it, held output on a refusal), so the Python side
only checks time and turns a nonzero status into the ``ValueError`` the JAX backend raises.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from homtrack.codegen import exports, native


def _raise(status: int, t: float, what: str) -> None:
    reason = exports.STATUS_NAMES.get(status, f"status {status}")
    hints = {exports.NONFINITE_INPUT: f"{what} or the gains hold NaN or infinite values",
             exports.OFF_MANIFOLD: f"{what} is off the manifold beyond the tolerance "
                                   f"(homtrack.core.validation.MANIFOLD_TOL)",
             exports.BAD_GAINS: "the gains are not positive (definite)",
             exports.NONFINITE_OUTPUT: "the output is NaN or infinite for finite input (is the velocity or the "
                                       "reference's speed too large?)"}
    raise ValueError(f"the C tracker refused the call at t = {t} ({reason}): {hints.get(status, '')}; "
                     "the tracker is unchanged")


class SphereStep:
    """Corollary 1 on S^n in C: ``(t, q, qdot, sample) -> force`` with the lift kept here."""

    def __init__(self, n: int, reference: Callable | None, gains: np.ndarray, R0: np.ndarray | None) -> None:
        step, init = exports.sphere(n)
        self.d = n + 1
        if reference is not None:
            step = exports.with_reference(step, reference, exports.sphere_sample)
        self._step, self._init = native.load([step, init])
        self._state_in, self._time_or_sample, self._meas, self._gains = self._step.inputs
        self._force, self._new_state = self._step.outputs
        self._gains[:] = gains
        self.reference, self.R0 = reference, R0
        self.started = False  # the state lives in the C call's memory block, between calls too

    def reset(self) -> None:
        self.started = False

    def __call__(self, t: float, q: np.ndarray, qdot: np.ndarray, sample, q_d0: Callable) -> np.ndarray:
        d = self.d
        if not self.started:
            if self.R0 is not None:
                state = np.concatenate([np.asarray(self.R0, float).reshape(-1), np.zeros(d)])
            else:
                state, status = self._init(q_d0())
                if status:
                    _raise(status, t, "the reference's first point")
            self._state_in[:] = state
            self.started = True
        if self.reference is None:
            self._time_or_sample[:d], self._time_or_sample[d : 2 * d], self._time_or_sample[2 * d :] = sample
        else:
            self._time_or_sample[0] = t
        self._meas[:d] = q
        self._meas[d:] = qdot
        status = self._step.call_in_place()
        if status:
            _raise(status, t, "q, qdot" + (" or the sample" if self.reference is None else " or reference(t)"))
        self._state_in[:] = self._new_state
        return self._force.copy()


class LieStep:
    """Corollary 2 in C: ``(t, g, xi, sample) -> torque``."""

    def __init__(self, group: Any, nav: Any, reference: Callable | None, inertia: np.ndarray,
                 damping: np.ndarray) -> None:
        step = exports.lie_group(group, nav)
        if reference is not None:
            step = exports.with_reference(step, reference, exports.lie_sample(group))
        (self._step,) = native.load([step])
        self.group, self.reference = group, reference
        self._state_in, self._time_or_sample, self._meas, gains = self._step.inputs
        self._torque, self._new_state = self._step.outputs
        gains[:] = exports.lie_gains(group, nav, inertia, damping)
        self._size = exports.element_size(group)

    def reset(self) -> None:
        self._state_in[:] = 0.0

    def __call__(self, t: float, g: Any, xi: np.ndarray, sample) -> np.ndarray:
        size = self._size
        self._meas[:size] = exports.flatten(self.group, g)
        self._meas[size:] = xi
        if self.reference is None:
            g_d, xi_d, xi_d_dot = sample
            self._time_or_sample[:size] = exports.flatten(self.group, g_d)
            self._time_or_sample[size:] = np.concatenate([np.ravel(xi_d), np.ravel(xi_d_dot)])
        else:
            self._time_or_sample[0] = t
        status = self._step.call_in_place()
        if status:
            _raise(status, t, "g, xi" + (" or the sample" if self.reference is None else " or reference(t)"))
        self._state_in[:] = self._new_state
        return self._torque.copy()
