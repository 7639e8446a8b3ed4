"""Checked public entry points for Lie groups: :func:`tracking_torque` and :func:`simulate`.

Inputs are validated once, in numpy, and bad input raises ``ValueError`` naming the argument.
"""

from __future__ import annotations

import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core import validation as check
from homtrack.core.compile import setup_jit
from homtrack.core.shapes import Array
from homtrack.lie import control
from homtrack.lie.groups import SE3, SO3, LieGroup, Product
from homtrack.lie.navigation import NavigationFunction
from homtrack.lie.closed_loop import EulerPoincare, Gains, LieRollout, Plant, rollout

GroupReference = Callable[[Array], tuple[Any, Array, Array]]


def _check_nav(group: LieGroup, nav: Any) -> None:
    if not isinstance(nav, NavigationFunction):
        raise ValueError(f"nav must be a homtrack.navigation.NavigationFunction, got {type(nav).__name__}")
    if nav.group != group:
        raise ValueError(f"nav is a navigation function on {nav.group}, but the group is {group}")


def _check_velocity(name: str, xi: Any, group: LieGroup, batch: tuple[int, ...] | None = None) -> np.ndarray:
    v = check.as_array(name, xi, last=group.dim)
    if batch is not None and v.shape[:-1] != batch:
        raise ValueError(f"{name} must have shape {batch + (group.dim,)}, got {v.shape}")
    return v


def _check_rigid_body_inertia(group: LieGroup, I: np.ndarray) -> None:
    """The rotational blocks of ``I (dim, dim)``, those of each SO(3) factor and the ``w`` block of
    each SE(3) factor, must have principal moments (their eigenvalues, kg m^2) that a rigid body
    can have: ``J_i <= J_j + J_k`` (:func:`homtrack.core.validation.principal_moments`). About a
    point other than the centre of mass the block adds a point mass's inertia, which keeps it so."""
    factors = group.factors if isinstance(group, Product) else (group,)
    start = 0
    for f in factors:
        rot = {SO3: 0, SE3: 3}.get(type(f))
        if rot is not None:
            lo = start + rot
            block = I[lo : lo + 3, lo : lo + 3]
            where = "inertia" if block.shape == I.shape else (
                f"inertia[{lo}:{lo + 3}, {lo}:{lo + 3}] (the rotational block of the {type(f).__name__} factor)")
            check.principal_moments(where, np.linalg.eigvalsh(block))
        start += f.dim


_jit_torque = jax.jit(control.tracking_torque, static_argnums=(0, 8))


def tracking_torque(
    group: LieGroup,
    g: Any,
    xi: Any,
    g_d: Any,
    xi_d: Any,
    xi_d_dot: Any,
    *,
    inertia: Any,
    damping: Any,
    nav: NavigationFunction,
) -> Array:
    """Corollary 2, eq. ``lie_group_tracking_control``, checked; batched over leading axes.

    Args:
        group: a :class:`~homtrack.lie.groups.LieGroup` (``SO3()``, ``SE3()``, ``Product(...)``).
        g, xi: state: configuration (an element, leading batch axes allowed) and body velocity
            ``(*batch, dim)``.
        g_d, xi_d, xi_d_dot: reference configuration, body velocity and its time derivative.
        inertia, damping: ``dim x dim`` symmetric positive-definite ``I`` and ``D`` (or their
            ``dim`` diagonal entries); the rotational block of each SO(3) or SE(3) factor of ``I``
            must be a rigid body's inertia (kg m^2, principal moments ``J_i <= J_j + J_k``).
        nav: a navigation function on ``group`` (``homtrack.navigation``).

    Returns:
        ``tau = dL_g^* f``, ``(*batch, dim)``. Under the Euler-Poincare plant the errors obey
            ``I xi_e_dot = ad*_{xi_e}(I xi_e) - zeta_P(e) - D xi_e``, ``e_dot = e xi_e``.
    """
    if not isinstance(group, LieGroup):
        raise ValueError(f"group must be a homtrack LieGroup, got {type(group).__name__}")
    I = check.spd("inertia", inertia, group.dim)
    _check_rigid_body_inertia(group, I)
    D = check.spd("damping", damping, group.dim)
    _check_nav(group, nav)
    g_, gd_ = group.check("g", g), group.check("g_d", g_d)
    xi_ = _check_velocity("xi", xi, group)
    xid_ = _check_velocity("xi_d", xi_d, group)
    xidd_ = _check_velocity("xi_d_dot", xi_d_dot, group)
    shapes = {"g": group.batch_shape(g_), "xi": xi_.shape[:-1], "g_d": group.batch_shape(gd_),
              "xi_d": xid_.shape[:-1], "xi_d_dot": xidd_.shape[:-1]}
    try:
        np.broadcast_shapes(*shapes.values())
    except ValueError as err:
        raise ValueError("the batch shapes of " + ", ".join(f"{k} {v}" for k, v in shapes.items())
                         + " do not broadcast") from err
    return _jit_torque(group, g_, xi_, gd_, xid_, xidd_, jnp.asarray(I), jnp.asarray(D), nav)


@functools.partial(setup_jit, static_argnums=(0, 1))
def _probe_reference(reference: GroupReference, group: LieGroup, times: Array, h: Array):
    """``reference`` at ``times = (c - h, c + h)`` (``2K``) in one program: the configurations and
    velocities there, and at each ``c`` the body velocity ``log(g(c - h)^-1 g(c + h)) / 2h`` and
    the central difference of ``xi_d`` (both their values at ``c`` + O(h^2), as is the mean of
    ``xi_d``, ``xi_d_dot`` at ``c -+ h``), ``(K, dim)`` each: two evaluations per probe."""
    g, xi, xid = jax.vmap(reference)(times)
    k = times.shape[0] // 2
    lo, hi = (jax.tree_util.tree_map(lambda x, s=s: x[s], g) for s in (slice(0, k), slice(k, 2 * k)))
    xi_fd = group.log(group.compose(group.inverse(lo), hi)) / (2 * h)
    return g, xi, xid, xi_fd, (xi[k:] - xi[:k]) / (2 * h)


def group_reference(reference: GroupReference, group: LieGroup, t_span: tuple[float, float], *,
                    num_steps: int | None = None) -> None:
    """Check that ``reference(t) -> (g_d, xi_d, xi_d_dot)`` is a valid curve on ``group`` over
    ``t_span`` (s) whose velocities match finite differences of its configuration, at
    :func:`homtrack.core.validation.probe_times` (one per step of ``num_steps``, within limits)."""
    if not callable(reference):
        raise ValueError(f"reference must be callable as reference(t) -> (g_d, xi_d, xi_d_dot), got {reference!r}")
    check.hashable("reference", reference)
    lo, hi = (float(x) for x in t_span)
    spec = check.returns_arrays(reference, ("g_d", "xi_d", "xi_d_dot"), (1, 2))
    if spec is not None and check.output_dtype(spec) != np.dtype(np.float64):
        raise ValueError(f"reference(t) must return float64 arrays, got {check.output_dtype(spec)}: the derivative "
                         "checks difference its configuration, which float32 round-off swamps")
    h = check.difference_step(lo, hi, float(np.finfo(np.float64).eps))
    # Every stencil inside the span: the loop never reads the reference outside it, where a curve
    # may legitimately be less smooth (a spline that holds its end configuration).
    centres = check.probe_times(lo, hi, h, num_steps)
    k = check.PROBE_CHUNK
    gaps: dict[str, list[np.ndarray]] = {"xi_d": [], "xi_d_dot": []}
    peaks = {"xi_d": 0.0, "xi_d_dot": 0.0}
    for c in centres.reshape(-1, k):
        try:
            g, xi, xid, xi_fd, xid_fd = _probe_reference(reference, group, jnp.asarray(np.concatenate([c - h, c + h])),
                                                         jnp.asarray(h))
        except Exception as err:  # a reference that cannot be traced is reported as the user's error
            raise ValueError("reference(t) must be a jax.numpy function returning (g_d, xi_d, xi_d_dot): "
                             f"{type(err).__name__}: {err}") from err
        group.check("reference(t)[0]", jax.tree_util.tree_map(np.asarray, g))
        xi = _check_velocity("reference(t)[1]", np.asarray(xi), group, (2 * k,))
        xid = _check_velocity("reference(t)[2]", np.asarray(xid), group, (2 * k,))
        for name, fd, val in (("xi_d", xi_fd, xi), ("xi_d_dot", xid_fd, xid)):
            gaps[name].append(np.abs(np.asarray(fd) - 0.5 * (val[:k] + val[k:])).max(-1))
        peaks["xi_d"] = max(peaks["xi_d"], float(np.abs(xi).max()))
        peaks["xi_d_dot"] = max(peaks["xi_d_dot"], float(np.abs(xid).max()))
    scale = 1.0 + peaks["xi_d_dot"]
    for name in ("xi_d", "xi_d_dot"):
        gap = np.concatenate(gaps[name])
        bad = gap > 1e-4 * scale * max(1.0, peaks[name])
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(
                f"reference(t): {name} disagrees with the finite difference of the configuration by {gap[i]:.3g} at "
                f"t = {centres[i]:.6g} s ({int(bad.sum())} of {bad.size} probes across [{lo:g}, {hi:g}] disagree, the "
                f"last at t = {centres[np.flatnonzero(bad)[-1]]:.6g} s); xi_d must be the body velocity "
                "vee(g_d^-1 g_d_dot) and xi_d_dot its derivative"
            )


def simulate(
    group: LieGroup,
    reference: GroupReference,
    g0: Any,
    xi0: Any,
    *,
    inertia: Any,
    damping: Any,
    nav: NavigationFunction,
    t_final: float,
    dt: float,
    save_every: int = 1,
    t0: float = 0.0,
    plant: Plant | None = None,
    progress: bool = False,
) -> LieRollout:
    """Closed-loop rollouts of N initial states under Corollary 2 (RKMK4, fixed step).

    Args:
        group, reference: the group and ``reference(t) -> (g_d, xi_d, xi_d_dot)`` in jax.numpy
            (hashable; the shipped references are frozen dataclasses).
        g0, xi0: N initial states (leading axis N on every leaf; ``xi0 (N, dim)``).
        inertia, damping, nav: Corollary 2's design data, ``(dim, dim)`` or ``dim`` diagonal
            entries (``inertia`` is also the plant's, unless ``plant`` is given; the rotational
            block of each SO(3) or SE(3) factor must be a rigid body's inertia, kg m^2, with
            principal moments ``J_i <= J_j + J_k``).
        t_final, dt, save_every, t0: the run's duration (s, an integer multiple of ``dt``; not its
            end time: the run covers ``[t0, t0 + t_final]``, and with ``t0 > 0`` a ``t_final <= t0``
            is refused as an end time before the start), step (s), decimation, start time (s).
        plant: the system driven by the controller; default ``EulerPoincare(group, inertia)``.
        progress: print a progress bar on stderr.

    Returns:
        :class:`~homtrack.lie.closed_loop.LieRollout` with ``t_final / (dt save_every) + 1`` samples
            at times ``t0 .. t0 + t_final``, the first being the initial state.

    Raises:
        ValueError: on bad input, naming it; also when the saved ``g, xi`` would exceed
            :data:`homtrack.core.validation.SAVED_MEMORY_FRACTION` of the memory, naming the GiB
            (:func:`homtrack.core.validation.saved_samples_fit`).
    """
    if not isinstance(group, LieGroup):
        raise ValueError(f"group must be a homtrack LieGroup, got {type(group).__name__}")
    I = check.spd("inertia", inertia, group.dim)
    _check_rigid_body_inertia(group, I)
    D = check.spd("damping", damping, group.dim)
    _check_nav(group, nav)
    dt = check.positive("dt", dt)
    t_final = check.positive("t_final", t_final)
    save_every = check.positive_int("save_every", save_every)
    t0 = float(check.as_array("t0", t0, ndim=0))
    check.duration(t0, t_final)
    g0_ = group.check("g0", g0)
    batch = group.batch_shape(g0_)
    if len(batch) != 1 or batch[0] < 1:
        raise ValueError(f"g0 must hold N >= 1 elements along one leading axis, got batch shape {batch}")
    xi0_ = _check_velocity("xi0", xi0, group, batch)
    num_steps = check.num_steps(t_final, dt, save_every)
    # g's leaves and xi at every saved step and the initial one, before anything allocates them
    per_state = sum(np.size(leaf) for leaf in jax.tree_util.tree_leaves(g0_)) // batch[0] + group.dim
    check.saved_samples_fit("homtrack.lie.simulate", batch[0], num_steps // save_every + 1, per_state)
    group_reference(reference, group, (t0, t0 + t_final), num_steps=num_steps)
    if plant is None:
        plant = EulerPoincare(group, tuple(map(tuple, I.tolist())))
    elif not isinstance(plant, Plant) or plant.group != group:
        raise ValueError(f"plant must be a homtrack Plant on {group}")
    gains = Gains(tuple(map(tuple, I.tolist())), tuple(map(tuple, D.tolist())), nav)
    g0j = jax.tree_util.tree_map(jnp.asarray, g0_)
    out = rollout(group, plant, gains, reference, g0j, jnp.asarray(xi0_), t0=t0, dt=dt,
                  num_steps=num_steps, save_every=save_every, progress=progress)
    check.warn_nonfinite("homtrack.lie.simulate", out.t, (out.g, out.xi), reference=reference,
                         steps=(t0, dt, num_steps))
    return out
