"""Corollary 2 in a user's own control loop: ``tracker(t, g, xi) -> torque`` from numpy.

On a Lie group acting on itself the reference is its own lift, so the tracker needs no lift
state: its pure core is :func:`step` ``(t, g, xi, sample, inertia, damping) -> torque`` with
``sample = (g_d, xi_d, xi_d_dot)``, or :func:`step_reference` evaluating a reference callable at
``t`` inside the same compiled call. :class:`Tracker` wraps them: compiled once, design data
and reference checked once, time monotone, cheap per-call checks, or streamed samples from a
planner; a lock around each call.
"""

from __future__ import annotations

import math
import threading
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core import validation
from homtrack.lie.groups import LieGroup
from homtrack.lie.navigation import NavigationFunction
from homtrack.lie.stepping import step, step_reference


_jit_step = jax.jit(step, static_argnums=(0, 1))
_jit_step_reference = jax.jit(step_reference, static_argnums=(0, 1, 2))


class Tracker:
    """Corollary 2 for a user's own loop: ``tracker(t, g, xi) -> tau`` (numpy in, numpy out).

    Args:
        group: the group (``SO3()``, ``SE3()``, ``Product(...)``).
        reference: ``reference(t) -> (g_d, xi_d, xi_d_dot)`` in ``jax.numpy`` (hashable), or
            ``None`` to stream samples: each call then passes ``sample=(g_d, xi_d, xi_d_dot)``.
        inertia, damping: ``dim x dim`` SPD ``I`` and ``D``; nav: a navigation function on
            ``group``. Checked once, here.
        backend: ``"jax"`` (default) or ``"c"``: the same step as generated C
            (:mod:`homtrack.codegen`), compiled at first use (cached) and called through ctypes.
            The C applies the tolerance policy itself (``g`` projected within the tolerance,
            refused beyond it); a refused call raises ``ValueError`` naming the C's status.
        check: check each call's input (finite ``t``, monotone between calls; ``g`` on the group
            to the tolerance policy, then projected; finite ``xi``; a streamed sample likewise)
            and its output (a finite torque). A refused call raises ``ValueError`` and leaves
            the tracker as it was. ``check=False`` skips all but the conversion.

    A reference callable is checked once, at :meth:`warmup` or the first call, with the checks
    of :func:`homtrack.lie.simulate` (``g_d`` on the group, ``xi_d`` the body velocity
    ``vee(g_d^-1 g_d_dot)`` and ``xi_d_dot`` its derivative) over
    ``validation.TRACKER_WINDOW`` s from that time, whatever ``check`` is. Calls are serialised
    by a lock, so threads may share a tracker, but their calls must reach it in time order.

    For a loop at kHz rates, make JAX's CPU dispatch synchronous first thing in the program,
    ``jax.config.update("jax_cpu_enable_async_dispatch", False)``, before any JAX computation
    (it is read when the CPU backend starts): a call of tens of microseconds otherwise waits on
    a thread hand-off (``bench/own_loop.py`` measures both).
    """

    def __init__(self, group: LieGroup, reference: Callable | None = None, *, inertia: Any, damping: Any,
                 nav: NavigationFunction, check: bool = True, backend: str = "jax") -> None:
        from homtrack.lie.api import _check_nav

        if not isinstance(group, LieGroup):
            raise ValueError(f"group must be a homtrack LieGroup, got {type(group).__name__}")
        if reference is not None:
            if not callable(reference):
                raise ValueError(f"reference must be callable as reference(t) -> (g_d, xi_d, xi_d_dot) or None, "
                                 f"got {type(reference).__name__}")
            validation.hashable("reference", reference)
        _check_nav(group, nav)
        self.group, self.reference, self.nav = group, reference, nav
        self.inertia = jnp.asarray(validation.spd("inertia", inertia, group.dim))
        self.damping = jnp.asarray(validation.spd("damping", damping, group.dim))
        self.check = bool(check)
        if backend not in ("jax", "c"):
            raise ValueError(f"backend must be 'jax' or 'c', got {backend!r}")
        self.backend = backend
        self._native = None
        self.t_last: float | None = None
        self._reference_checked = False
        self._lock = threading.Lock()
        self._caller: int | None = None  # the thread of the last call, for the monotone-time error

    def reset(self) -> None:
        """Forget the last time (the next call may be at any time)."""
        with self._lock:
            self.t_last = None
            if self._native is not None:
                self._native.reset()

    def _check_reference(self, t0: float) -> None:
        # Once per tracker: the simulation's checks compile and evaluate the reference (~1 s).
        if self.reference is not None and not self._reference_checked:
            from homtrack.lie.api import group_reference

            group_reference(self.reference, self.group, (t0, t0 + validation.TRACKER_WINDOW))
            self._reference_checked = True

    def warmup(self, t0: float = 0.0) -> "Tracker":
        """Check the reference callable (see the class notes) and compile the call (at the
        identity, with the reference at ``t0`` or a resting sample), without moving the tracker."""
        t0 = float(validation.as_array("t0", t0, ndim=0))
        e = jax.tree_util.tree_map(np.asarray, self.group.identity())
        xi = np.zeros(self.group.dim)
        sample = None if self.reference is not None else (e, xi, xi)
        with self._lock:
            self._check_reference(t0)
            if self.backend == "c":
                self._native_step()
                return self
            saved = self.t_last, self._caller
            self.t_last = None
            try:
                self._call(t0, e, xi, sample)
            finally:
                self.t_last, self._caller = saved
        return self

    def __call__(self, t: float, g: Any, xi: Any, sample=None) -> np.ndarray:
        """The body torque/force ``tau (dim,)`` at time ``t`` (s) for the state ``(g, xi)``."""
        # An uncontended lock costs well under a microsecond; it keeps the time check and the
        # update of the last time of one call together when threads share the tracker.
        with self._lock:
            native = self._native
            if native is not None and native.fast is not None and sample is None:
                tau = native.fast(t, -np.inf if self.t_last is None else self.t_last, g, xi)
                if tau is not None:
                    self.t_last = t
                    self._caller = threading.get_ident()
                    return tau
            return self._call(t, g, xi, sample)

    def _native_step(self):
        if self._native is None:
            from homtrack.lie.native import LieStep

            self._native = LieStep(self.group, self.nav, self.reference, np.asarray(self.inertia),
                                   np.asarray(self.damping))
        return self._native

    def _call_c(self, t: float, g: Any, xi: Any, sample) -> np.ndarray:
        if (self.reference is None) != (sample is not None):
            raise ValueError("this Tracker streams its reference: pass sample=(g_d, xi_d, xi_d_dot) at t"
                             if self.reference is None else "this Tracker follows its reference callable: do not pass sample")
        tau = self._native_step()(t, g, xi, sample)
        self.t_last, self._caller = t, threading.get_ident()
        return tau

    def _call(self, t, g, xi, sample) -> np.ndarray:
        t = float(t)
        if self.reference is not None and not self._reference_checked:
            if not math.isfinite(t):
                raise ValueError(f"t must be finite, got {t}")
            self._check_reference(t)
        if self.check:
            if not math.isfinite(t):  # a NaN would also pass the monotone test and disable it for good
                raise ValueError(f"t must be finite, got {t}")
            if self.t_last is not None and t < self.t_last:
                raise ValueError(validation.decreasing_time(t, self.t_last, self._caller))
        if self.backend == "c":
            return self._call_c(t, g, xi, sample)
        if self.check:
            g = self.group.check("g", g)
            if self.group.batch_shape(g) != ():
                raise ValueError(f"g must be one element of {self.group} (no batch axes); batch with jax.vmap over step")
            xi = validation.as_array("xi", xi, ndim=1, last=self.group.dim)
        else:
            g = jax.tree_util.tree_map(lambda x: np.asarray(x, dtype=float), g)
            xi = np.asarray(xi, dtype=float)
        if self.reference is None:
            if sample is None:
                raise ValueError("this Tracker streams its reference: pass sample=(g_d, xi_d, xi_d_dot) at t")
            if self.check:
                g_d, xi_d, xi_d_dot = sample
                sample = (self.group.check("sample g_d", g_d),
                          validation.as_array("sample xi_d", xi_d, ndim=1, last=self.group.dim),
                          validation.as_array("sample xi_d_dot", xi_d_dot, ndim=1, last=self.group.dim))
            tau = np.asarray(_jit_step(self.group, self.nav, g, xi, sample, self.inertia, self.damping))
        else:
            if sample is not None:
                raise ValueError("this Tracker follows its reference callable: do not pass sample")
            tau = np.asarray(_jit_step_reference(self.group, self.nav, self.reference, t, g, xi, self.inertia,
                                                 self.damping))
        # One dot product (the cheapest test on the host); the exact one runs only when it fails.
        if self.check and not math.isfinite(float(tau.dot(tau))) and not np.isfinite(tau).all():
            raise ValueError(f"the torque at t = {t} is NaN or infinite for finite input"
                             + (" because reference(t) is there" if sample is None and not _finite(self.reference(t))
                                else " (is |xi| or the reference's velocity too large?)") + "; the tracker is unchanged")
        self.t_last, self._caller = t, threading.get_ident()
        return tau


def _finite(tree) -> bool:
    return all(np.isfinite(np.asarray(x)).all() for x in jax.tree_util.tree_leaves(tree))


