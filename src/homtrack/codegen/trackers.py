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


def fast_call(fn, address: int, views: list[np.ndarray], t_view: np.ndarray | None, output: np.ndarray):
    """The C backend's common call as one short function: ``(t, t_last, *arrays) -> output``, or
    ``None`` where the arrays are not float64 of the views' shapes, or time went back or is
    not finite; the caller then takes its full path, which raises the right error. Microseconds
    count here: a control loop at kHz spends its budget on Python lines."""
    shapes = [v.shape for v in views]
    f64 = np.dtype(np.float64)

    def call(t, t_last, *arrays):
        if not t >= t_last:  # also NaN
            return None
        for a, shape, view in zip(arrays, shapes, views):
            if type(a) is not np.ndarray or a.shape != shape or a.dtype != f64:
                return None
            view[...] = a
        if t_view is not None:
            t_view[0] = t
        if fn(address):
            return None
        return output.copy()

    return call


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
        d = self.d
        self._q, self._qdot = self._meas[:d], self._meas[d:]  # views made once: a call is microseconds
        self._sample_views = [self._time_or_sample[k * d : (k + 1) * d] for k in range(3)]
        self.fast = (fast_call(self._step._fn, self._step._address, [self._q, self._qdot], self._time_or_sample,
                               self._force) if reference is not None else None)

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
            for view, x in zip(self._sample_views, sample):
                view[...] = x
        else:
            self._time_or_sample[0] = t
        self._q[...] = q
        self._qdot[...] = qdot
        status = self._step.call_in_place()  # the C also moves new_state into state
        if status:
            _raise(status, t, "q, qdot" + (" or the sample" if self.reference is None else " or reference(t)"))
        return self._force.copy()


class LieStep:
    """Corollary 2 in C: ``(t, g, xi, sample) -> torque``."""

    def __init__(self, group: Any, nav: Any, reference: Callable | None, inertia: np.ndarray,
                 damping: np.ndarray) -> None:
        step = exports.lie_group(group, nav)
        if reference is not None:
            step = exports.with_reference(step, reference, exports.lie_sample)
        (self._step,) = native.load([step])
        self.group, self.reference = group, reference
        self._state_in, self._time_or_sample, self._meas, gains = self._step.inputs
        self._torque, self._new_state = self._step.outputs
        gains[:] = exports.lie_gains(group, nav, inertia, damping)
        self._size = size = exports.element_size(group)
        # views of the element's place in the measurement and the sample, one per factor
        self._g_views = self._views(self._meas)
        self._gd_views = self._views(self._time_or_sample) if reference is None else None
        self.fast = (fast_call(self._step._fn, self._step._address, [self._g_views[0], self._meas[size:]],
                               self._time_or_sample, self._torque)
                     if reference is not None and len(self._g_views) == 1 else None)

    def _views(self, block: np.ndarray) -> list[np.ndarray]:
        views, at = [], 0
        for factor in exports._factors(self.group):
            shape = exports._element_shape(factor)
            size = int(np.prod(shape))
            views.append(block[at : at + size].reshape(shape))
            at += size
        return views

    def _write(self, views: list[np.ndarray], g: Any) -> None:
        parts = g if isinstance(g, (tuple, list)) else (g,)
        if len(parts) != len(views):
            raise ValueError(f"{len(parts)} factors for {len(views)}")
        for view, part in zip(views, parts):
            view[...] = part

    def reset(self) -> None:
        self._state_in[:] = 0.0

    def __call__(self, t: float, g: Any, xi: np.ndarray, sample) -> np.ndarray:
        size, dim = self._size, self.group.dim
        try:  # numpy's broadcasting refuses any shape but the element's
            self._write(self._g_views, g)
            self._meas[size:] = xi
            if self.reference is None:
                g_d, xi_d, xi_d_dot = sample
                self._write(self._gd_views, g_d)
                self._time_or_sample[size : size + dim] = xi_d
                self._time_or_sample[size + dim :] = xi_d_dot
            else:
                self._time_or_sample[0] = t
        except (TypeError, ValueError) as err:
            raise ValueError(f"g (and a sample's g_d) must be one element of {self.group} and xi (xi_d, xi_d_dot) "
                             f"have shape ({dim},): {err}") from None
        status = self._step.call_in_place()  # the C also moves new_state into state
        if status:
            _raise(status, t, "g, xi" + (" or the sample" if self.reference is None else " or reference(t)"))
        return self._torque.copy()
