"""Tracking on the n-sphere: the public, checked entry points (Corollary 1 end to end).

>>> import homtrack.sphere as hs
>>> from homtrack.sphere.references import FigureEight
>>> ref = FigureEight()
>>> q0, qdot0 = hs.random_states(jax.random.key(0), 100, n=2, speed_std=2.0)  # doctest: +SKIP
>>> out = hs.simulate(ref, q0, qdot0, kp=4.0, kd=4.0, t_final=10.0, dt=1e-3)  # doctest: +SKIP
>>> out.position_error[-1].max()  # doctest: +SKIP

Every function here validates its input once, in numpy, and raises ``ValueError`` naming the
argument and the broken condition; the jitted cores in :mod:`homtrack.sphere.control`,
:mod:`homtrack.sphere.lift` and :mod:`homtrack.sphere.closed_loop` do not check anything.
Shapes follow :mod:`homtrack.core.shapes`.
"""

from __future__ import annotations

import functools

import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core import validation as check
from homtrack.core.shapes import Array, ArrayLike
from homtrack.sphere import control as _control
from homtrack.sphere import lift as lifts
from homtrack.sphere.closed_loop import SphereRollout, rollout
from homtrack.sphere.space import project_state

Reference = Callable[[Array], tuple[Array, Array, Array]]

_jit_force = jax.jit(_control.tracking_force)


def tracking_force(
    q: ArrayLike,
    qdot: ArrayLike,
    Rd: ArrayLike,
    Rd_dot: ArrayLike,
    Rd_ddot: ArrayLike,
    *,
    kp: float,
    kd: float,
    mass: float = 1.0,
) -> Array:
    """Corollary 1, eq. ``sphere_mechanical_tracking_controller``, with metric ``m rho``.

    Args:
        q, qdot: state, ``(*batch, n+1)``; ``|q| = 1``, ``q . qdot = 0``.
        Rd, Rd_dot, Rd_ddot: a lift of the reference (``Rd e_n = q_d``) and its first two time
            derivatives, ``(*batch, n+1, n+1)`` (any lift works; :func:`horizontal_lift` gives
            one with bounded body velocity).
        kp, kd: potential and damping gains (> 0); mass: ``m`` in ``kappa = m rho`` (> 0).

    Returns:
        The force ``f`` (as a column vector), ``(*batch, n+1)``, tangent at ``q``. Under it the
            error ``e = Rd^T q`` obeys :func:`error_dynamics`.
    """
    kp = check.positive("kp", kp)
    kd = check.positive("kd", kd)
    mass = check.positive("mass", mass)
    q_, qdot_ = check.as_array("q", q), check.as_array("qdot", qdot)
    if q_.ndim < 1 or q_.shape[-1] < 2:
        raise ValueError(f"q must have shape (*batch, n+1) with n >= 1, got {q_.shape}")
    d = q_.shape[-1]
    if qdot_.shape[-1:] != (d,):
        raise ValueError(f"qdot must have last axis {d} like q, got shape {qdot_.shape}")
    mats = {}
    for name, R in (("Rd", Rd), ("Rd_dot", Rd_dot), ("Rd_ddot", Rd_ddot)):
        mats[name] = check.as_array(name, R)
        if mats[name].shape[-2:] != (d, d):
            raise ValueError(f"{name} must have shape (*batch, {d}, {d}) to match q, got {mats[name].shape}")
    # Before the projections and checks below, which combine the arrays elementwise.
    try:
        np.broadcast_shapes(q_.shape[:-1], qdot_.shape[:-1], *(m.shape[:-2] for m in mats.values()))
    except ValueError as err:
        raise ValueError(
            f"the batch shapes of q {q_.shape[:-1]}, qdot {qdot_.shape[:-1]}, Rd {mats['Rd'].shape[:-2]}, Rd_dot "
            f"{mats['Rd_dot'].shape[:-2]} and Rd_ddot {mats['Rd_ddot'].shape[:-2]} do not broadcast"
        ) from None
    q_, qdot_ = check.project_sphere_state("q", q_, "qdot", qdot_)
    Rd_ = check.project_rotation("Rd", mats["Rd"])
    _check_lift_derivative(Rd_, mats["Rd_dot"])
    return _jit_force(q_, qdot_, Rd_, mats["Rd_dot"], mats["Rd_ddot"], kp, kd, mass)


def _check_lift_derivative(Rd: np.ndarray, Rd_dot: np.ndarray) -> None:
    """``Rd_dot`` must be ``Rd`` times a skew matrix (a tangent vector of SO(n+1) at ``Rd``)."""
    W = np.swapaxes(Rd, -1, -2) @ Rd_dot
    sym = np.abs(W + np.swapaxes(W, -1, -2)).max() if W.size else 0.0
    scale = max(1.0, float(np.abs(Rd_dot).max(initial=0.0)))
    if sym > check.MANIFOLD_TOL * scale:
        raise ValueError(
            f"Rd_dot must be Rd times a skew matrix (Rd^T Rd_dot + Rd_dot^T Rd = 0), but that sum reaches {sym:.3g}: "
            "pass the time derivative of Rd, e.g. Rd @ hat(w) for a body rate w, not hat(w)"
        )


def _check_initial_lift(R0: ArrayLike | None, q_d0: np.ndarray) -> Array:
    if R0 is None:
        return lifts.default_initial(jnp.asarray(q_d0))
    R = check.as_array("R0", R0)
    d = q_d0.size
    if R.shape != (d, d):
        raise ValueError(f"R0 must have shape ({d}, {d}), got {R.shape}")
    R = check.project_rotation("R0", R)
    gap = np.abs(R[:, -1] - q_d0).max()
    if gap > check.MANIFOLD_TOL:
        raise ValueError(
            f"R0 must lift the reference's start: R0 e_n must equal q_d(t0), but they differ by {gap:.3g}"
        )
    # Within the tolerance: turn R0 onto the fiber over q_d(t0) exactly.
    from homtrack.sphere.space import rotation_between

    return rotation_between(jnp.asarray(R[:, -1]), jnp.asarray(q_d0)) @ jnp.asarray(R)


def horizontal_lift(
    reference: Reference,
    t_span: tuple[float, float],
    *,
    R0: ArrayLike | None = None,
    dt: float = 1e-3,
) -> lifts.SphereLift:
    """The horizontal lift of ``reference`` through ``R0`` (Proposition 2, Remark 3).

    Integrates the fiber IVP (eq. ``fiber_IVP``) on a grid of step ``dt`` (s) over ``t_span`` by
    fourth-order Magnus steps in the two charts of :func:`section`, switching charts as the
    reference moves between the hemispheres. The returned lift is evaluated just in time:
    ``lift(t) -> (Rd, Rd_dot, Rd_ddot)`` for a scalar ``t`` or an array of times in ``t_span``.
    ``Rd e_n = q_d`` holds to round-off at every time whatever ``dt`` is; ``Rd^T Rd_dot`` lies in
    q exactly; the lift itself is horizontal up to the O(dt^4) integration error.

    Args:
        reference: ``reference(t) -> (q_d, q_d_dot, q_d_ddot)``, written in ``jax.numpy``.
        t_span: ``(t0, t1)`` with ``t1 > t0`` (s).
        R0: the lift's value at ``t0``, a rotation with ``R0 e_n = q_d(t0)``; by default the
            section ``sigma_j(q_d(t0))`` of the nearer chart.
        dt: grid step (s), > 0; the last step is shortened to end at ``t1``.
    """
    t0, t1 = (float(x) for x in check.as_array("t_span", t_span, ndim=1, last=2))
    if not t1 > t0:
        raise ValueError(f"t_span must satisfy t1 > t0, got ({t0}, {t1})")
    dt = check.positive("dt", dt)
    reference = check.check_sphere_reference(reference, (t0, t1), num_steps=math.ceil((t1 - t0) / dt - 1e-9)).reference
    q_d0 = np.asarray(check.reference_at(reference, jnp.asarray(t0))[0], dtype=float)
    R_start = _check_initial_lift(R0, q_d0)
    num = max(1, math.ceil((t1 - t0) / dt - 1e-9))
    h = (t1 - t0) / num
    return lifts.build_lift(reference, t0, h, num, R_start)


@functools.partial(jax.jit, static_argnames=("dtype",))
def _projected(q, qd, *, dtype):
    """The nearest point of TS^n to each ``(q, qd)``, in ``dtype``."""
    return tuple(x.astype(dtype) for x in project_state(q, qd))


def simulate(
    reference: Reference,
    q0: ArrayLike,
    qdot0: ArrayLike,
    *,
    kp: float,
    kd: float,
    mass: float = 1.0,
    t_final: float,
    dt: float,
    save_every: int = 1,
    t0: float = 0.0,
    R0: ArrayLike | None = None,
    progress: bool = False,
    dtype: str | np.dtype = "float64",
) -> SphereRollout:
    """Closed-loop rollouts of N initial states under Corollary 1 (RK4 + projection, fixed step).

    Args:
        reference: ``reference(t) -> (q_d, q_d_dot, q_d_ddot)`` in ``jax.numpy``; hashable
            (the shipped references are frozen dataclasses), it is a compile-time constant.
        q0, qdot0: initial states, ``(N, n+1)``, ``|q0| = 1``, ``q0 . qdot0 = 0``. They are
            projected onto TS^n (a change within the 1e-8 tolerance) before simulating.
        kp, kd, mass: gains and ``m`` of the metric ``m rho``, all > 0.
        t_final: the run's duration (s), not its end time: it covers ``[t0, t0 + t_final]``; an
            integer multiple of ``dt``. With ``t0 > 0``, ``t_final <= t0`` is refused (it reads
            as an end time before the start). dt: step (s) > 0, at most
            :data:`~homtrack.core.validation.STEP_RATE_LIMIT` over the loop's fastest rate
            (the reference's peak speed, ``sqrt(kp / mass)``, ``kd / mass``), else a
            ``UserWarning`` suggests a finer one.
        save_every: keep every ``save_every``-th step (it must divide ``t_final / dt``).
        t0: start time (s); R0: the lift at ``t0`` (default: the section at ``q_d(t0)``).
        progress: print a progress bar on stderr.
        dtype: ``"float64"`` (default) or ``"float32"``, the arithmetic of the state loop. In
            float32 the lift is still computed in float64 and rounded once; the states stay on
            TS^n to ~1e-7 and differ from float64 by ~1e-5 (``bench/float32.py`` measures it).
            Inputs are checked in float64 either way.

    Returns:
        :class:`SphereRollout` with ``T = t_final / (dt save_every) + 1`` samples at times
            ``t0 .. t0 + t_final``, the first being the initial state at ``t0``.

    Raises:
        ValueError: on bad input, naming it; also when the saved ``q, qdot`` (``2 T N (n+1)``
            floats) would exceed :data:`homtrack.core.validation.SAVED_MEMORY_FRACTION` of the
            memory, naming the GiB (:func:`homtrack.core.validation.saved_samples_fit`).
    """
    kp = check.positive("kp", kp)
    kd = check.positive("kd", kd)
    mass = check.positive("mass", mass)
    dt = check.positive("dt", dt)
    t_final = check.positive("t_final", t_final)
    save_every = check.positive_int("save_every", save_every)
    t0 = float(check.as_array("t0", t0, ndim=0))
    check.duration(t0, t_final)
    q = check.as_array("q0", q0, ndim=2)
    qd = check.as_array("qdot0", qdot0, ndim=2)
    if q.shape[1] < 2 or q.shape[0] < 1:
        raise ValueError(f"q0 must have shape (N, n+1) with N >= 1 and n >= 1, got {q.shape}")
    if qd.shape != q.shape:
        raise ValueError(f"qdot0 must have the shape of q0 {q.shape}, got {qd.shape}")
    check.unit_vectors("q0", q)
    check.tangent_vectors("qdot0", q, qd, "q0")
    n = q.shape[1] - 1
    num_steps = check.num_steps(t_final, dt, save_every)
    dtype = check.float_dtype("dtype", dtype)
    # q and qdot (n+1 each) at every saved step and the initial one, before anything allocates them
    check.saved_samples_fit("homtrack.sphere.simulate", q.shape[0], num_steps // save_every + 1, 2 * (n + 1),
                            dtype.itemsize)
    ref = check.check_sphere_reference(reference, (t0, t0 + t_final), n, num_steps=num_steps)
    reference = ref.reference  # a float32 reference is used in float64, projected
    check.warn_coarse_step("homtrack.sphere.simulate", dt, ref.peak_speed, kp, kd, mass)
    R_start = _check_initial_lift(R0, np.asarray(check.reference_at(reference, jnp.asarray(t0))[0], dtype=float))
    # Projected once, in one compiled program: the only copy of the states the loop keeps
    # besides its chunks (memory at N = 1e6 is measured in make bench).
    qj, qdj = _projected(q, qd, dtype=dtype)
    del q, qd
    out = rollout(
        reference, qj, qdj, R_start, kp=kp, kd=kd, mass=mass, t0=t0, dt=dt,
        num_steps=num_steps, save_every=save_every, progress=progress,
    )
    check.warn_nonfinite("homtrack.sphere.simulate", out.t, (out.q, out.qdot), reference=reference,
                         steps=(t0, dt, num_steps))
    return out

