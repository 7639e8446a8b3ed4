"""Batch closed-loop simulation on a user-defined homogeneous space under Theorem 1.

State ``(q, qdot)`` in the embedding, RK4 then projection back onto TQ (one Gauss-Newton step
on the constraint and the velocity's projection, sharing one elimination:
:meth:`HomogeneousSpace.project_step`). The general lift is tabulated at the RK stage
times once per block of steps for all states (:func:`lift_table`), and the states advance
through the table in the corollaries' layout (:func:`homtrack.core.driver.run_blocks`: chunks
stored structure-of-arrays, one thread per CPU). With ``actual`` given, the plant is that
(non-invariant, forced) system and the controller's output passes through Remark 1's feedback
transformation.
"""

from __future__ import annotations

import dataclasses
import functools
import weakref

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core.compile import setup_jit
from homtrack.core.driver import run_blocks, scan_table, stage_row
from homtrack.core.integrators import RK4, rk_step
from homtrack.core.shapes import Array
from homtrack.core.validation import finite_rollouts
from homtrack.general import control
from homtrack.general.space import HomogeneousSpace, _origin_data, user_code


@dataclasses.dataclass(frozen=True)
class GeneralRollout:
    """``t (T,)``, ``q, qdot (T, N, ambient)``, ``q_d, qd_dot (T, ambient)``, lift ``g_d (T, d, d)``."""

    t: Array
    q: Array
    qdot: Array
    q_d: Array
    qd_dot: Array
    g_d: Array

    @property
    def finite(self) -> np.ndarray:
        """``(N,)``: True for the rollouts whose every saved state is finite."""
        return finite_rollouts(self.q, self.qdot)


def _closed_loop_field(space, design, actual):
    """The vector field of one state ``(q, qdot)`` under Theorem 1, for the stage's inverse-lift
    jet ``ctx = inverse_lift_jet(g_d, Xi, Xi_dot)``: the invariant plant, or ``actual`` through Remark 1."""
    def field(ctx, y):
        q, qdot = y
        f = control.tracking_force_from_jet(space, design, q, qdot, ctx, tangent=False)
        if actual is None:
            return qdot, space.force_acceleration(q, qdot, f)
        u = control.feedback_transformation(space, actual, q, qdot, f, tangent=False)
        return qdot, control.actual_acceleration(space, actual, q, qdot, u)

    return field


# An RK4 stage of Theorem 1 by autodiff is a large graph: traced once and looped over the four
# stages (lax.scan), compilation is about four times cheaper than unrolled, for the same arithmetic.
UNROLL_STAGES = False
# States per chunk: a quarter of the corollaries' 1024. Each chunk's intermediates (a Jacobian
# of the constraint, a Gram matrix, jets of the action per state) are arrays of the chunk's width
# between XLA's kernels, and at 1024 states they outgrow the cache (a quarter to a fifth fewer ns
# per state-step at N = 10^4 on SO(3), the heavy top and V_2(R^4)); each chunk-step also has a
# fixed cost, so the best width depends on the space (docs/performance.md).
CHUNK = 256


def _chunk_step(space, design, actual, dt, ctx, y):
    """One RK4 step of a chunk ``y = (q, qdot)``, each ``(ambient, C)``, with the inverse-lift jet
    at the stage nodes ``ctx`` (leaves ``(len(NODES), d, d)``), then back onto TQ
    (:meth:`HomogeneousSpace.project_step`: one elimination, not four).

    The field is vmapped inside the RK stages, not the step inside a vmap: the stages' sums then
    stay in the chunk's structure-of-arrays layout instead of being transposed at every stage."""
    field = jax.vmap(_closed_loop_field(space, design, actual), in_axes=(None, -1), out_axes=-1)
    q, qdot = rk_step(RK4, field, functools.partial(stage_row, ctx), y, dt, unroll=UNROLL_STAGES)
    return jax.vmap(space.project_step, in_axes=-1, out_axes=-1)(q, qdot)


# The chunk's states are donated: the driver replaces them by the result, which reuses their buffers.
@functools.partial(jax.jit, static_argnames=("space", "design", "actual", "save_every"),
                   donate_argnames=("q", "qdot"))
def _run_chunk(space, design, actual, dt, table, q, qdot, *, save_every: int):
    """Advance one chunk of states, stored structure-of-arrays ``(ambient, C)``, through a block
    of the inverse-lift jet table (leaves ``(m save_every, len(NODES), d, d)``); returns the final
    states and ``m`` saved samples ``(m, ambient, C)``. The state axis is last, as for the
    corollaries: each coordinate is a contiguous vector, so the vmapped arithmetic fills SIMD lanes."""
    return scan_table(functools.partial(_chunk_step, space, design, actual, dt), (q, qdot), table, save_every)


@functools.partial(jax.jit, static_argnames=("space", "reference", "num_steps", "save_every"))
def _table_block(space, reference, g0, t0, dt, *, num_steps: int, save_every: int):
    """The chunks' table of one time block (the inverse-lift jet at every stage node), the lift at
    its end and the reference at its save times."""
    table, g_end = lift_table(space, reference, g0, t0, dt, num_steps)
    t_s = t0 + dt * save_every * jnp.arange(1, num_steps // save_every + 1, dtype=dt.dtype)
    g_s = jnp.concatenate([table[0][save_every::save_every, 0], g_end[None]])
    qd, qd_dot, _ = jax.vmap(reference)(t_s)
    return jet_table(table), g_end, (t_s, qd, qd_dot, g_s)


def jet_table(table):
    """:func:`homtrack.general.control.inverse_lift_jet` at every entry of a lift table (leaves
    ``(steps, nodes, d, d)``): what the states' force needs, computed once for all of them."""
    flat = jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), table)
    # lax.map, not vmap: see lift_table.
    jets = jax.lax.map(lambda x: control.inverse_lift_jet(*x), flat)
    return jax.tree_util.tree_map(lambda x: x.reshape(table[0].shape), jets)


def lift_table(space: HomogeneousSpace, reference, g0: Array, t0: Array, dt: Array, num_steps: int):
    """The general lift along ``reference`` at the RK4 stage nodes of ``num_steps`` steps from
    ``(t0, g0)``, shared by every state: ``((g_d, Xi, Xi_dot), g_end)``, the table's leaves
    ``(num_steps, 3, ...)`` at ``t0 + (k + c) dt`` for ``c`` in :data:`homtrack.core.driver.NODES`,
    and the lift at ``t0 + num_steps dt``.

    Each step takes the lift to ``t + dt/2`` and ``t + dt`` as one batched lift step from ``(t, g)``;
    every reference value they and the stage contexts use comes from one batched evaluation at
    ``t + dt * (0, 1/4, 1/2, 1)``, so each expensive graph is traced once per step."""
    offsets = jnp.asarray([0.0, 0.25, 0.5, 1.0])
    per_step = jnp.asarray([[0, 1, 2], [0, 2, 3]])  # the offsets each lift step (dt/2, dt) samples

    # lax.map, not vmap: one traced copy either way, and vmap compiles 1-2 s longer and runs the
    # heavy top's table much slower.
    def step(g, k):
        t = t0 + k * dt
        jets = jax.vmap(reference)(t + dt * offsets)
        g_new = jax.lax.map(lambda x: control.lift_step_sampled(space, g, x[0], x[1]),
                            (dt * jnp.asarray([0.5, 1.0]), jax.tree_util.tree_map(lambda x: x[per_step], jets)))
        gs = jnp.concatenate([g[None], g_new])  # the lift at t, t + dt/2, t + dt
        at_nodes = jax.tree_util.tree_map(lambda x: x[jnp.asarray([0, 2, 3])], jets)
        Xi, Xi_dot = jax.lax.map(lambda x: control.lift_velocity(space, *x), (gs, *at_nodes))
        return gs[2], (gs, Xi, Xi_dot)

    g_end, rows = jax.lax.scan(step, g0, jnp.arange(num_steps, dtype=dt.dtype))
    return rows, g_end


def initial_lift(space: HomogeneousSpace, reference, t0: Array) -> Array:
    """The default lift at ``t0``: the identity corrected onto the fiber over ``q_d(t0)``."""
    return control.correct_fiber(space, jnp.eye(space.group_size), reference(t0)[0], iterations=8)


@functools.partial(setup_jit, static_argnames=("space", "reference"))
def _constraint_residuals(space, reference, q0, qdot0, times):
    """``|c(q0)|``, the tangency defect of ``qdot0`` and the same for the reference at ``times``."""
    def defects(q, v):
        c = jnp.abs(jnp.atleast_1d(space.constraint(q))).max(initial=0.0)
        Cv = jnp.abs(space.constraint_jacobian(q) @ v).max(initial=0.0) / jnp.maximum(1.0, jnp.linalg.norm(v))
        return c, Cv

    qd, qdd, _ = jax.vmap(reference)(times)
    return jax.vmap(defects)(q0, qdot0), jax.vmap(defects)(qd, qdd)


def _check_on_space(space, design, reference, q0, qdot0, t0, t1):
    from homtrack.core import validation as check

    if not callable(reference):
        raise ValueError(f"reference must be callable as reference(t) -> (q_d, q_d_dot, q_d_ddot), got {reference!r}")
    times = np.linspace(t0, t1, 9)
    (c, Cv), (rc, rCv) = (tuple(np.asarray(x) for x in pair) for pair in
                          _constraint_residuals(space, reference, jnp.asarray(q0), jnp.asarray(qdot0), jnp.asarray(times)))
    if c.max() > check.MANIFOLD_TOL:
        i = int(np.argmax(c))
        raise ValueError(f"q0 must lie on {space.name}: |constraint(q0[{i}])| = {c[i]:.3g} > {check.MANIFOLD_TOL:g}")
    if Cv.max() > check.MANIFOLD_TOL:
        i = int(np.argmax(Cv))
        raise ValueError(f"qdot0 must be tangent to {space.name} at q0: |C(q0[{i}]) qdot0[{i}]| / max(1, |qdot0|) = "
                         f"{Cv[i]:.3g} > {check.MANIFOLD_TOL:g}")
    if not (np.isfinite(rc).all() and np.isfinite(rCv).all()):
        raise ValueError("reference(t) returned NaN or infinite values")
    if rc.max() > check.REFERENCE_TOL:
        i = int(np.argmax(rc))
        raise ValueError(f"reference(t) must lie on {space.name}: |constraint(q_d)| = {rc[i]:.3g} at t = {times[i]:.6g}")
    if rCv.max() > 1e-6:
        i = int(np.argmax(rCv))
        raise ValueError(f"reference(t): q_d_dot must be tangent to {space.name}: defect {rCv[i]:.3g} at t = {times[i]:.6g}")
    if design.dissipation is not None:
        _check_dissipation(space, design.dissipation)


# (dissipation, space) pairs already checked. The check used to build a HomogeneousSpace with the
# dissipation as its metric at every call, and each new space compiled its own programs: 0.2 s
# per call of simulate (measured on SO(3) in R^9), about 1 us per state-step of a 1000-state,
# 300-step run.
_DISSIPATION_CHECKED: "weakref.WeakKeyDictionary[object, weakref.WeakSet]" = weakref.WeakKeyDictionary()


def _check_dissipation(space: HomogeneousSpace, dissipation) -> None:
    """``dissipation`` must be positive definite on ``T_{0_Q} Q`` (once per pair)."""
    try:
        checked = _DISSIPATION_CHECKED.setdefault(dissipation, weakref.WeakSet())
    except TypeError:  # not weak-referenceable: checked each time
        checked = weakref.WeakSet()
    if space in checked:
        return
    o = jnp.asarray(space.origin)
    C = np.asarray(_origin_data(space)[2])  # compiled once per space (validate runs it too)
    D = np.asarray(dissipation(o), dtype=float)
    try:
        space._check_metric_positive(o, "the origin", data=(C, D))
    except ValueError as err:
        raise ValueError(f"design.dissipation must be positive definite on T Q: {err}") from err
    checked.add(space)


@functools.partial(setup_jit, static_argnames=("reference",))
def _reference_sample(reference, t):
    qd, qd_dot, _ = reference(t)
    return t, qd, qd_dot


# Each in one compiled call (op by op, they would compile dozens of small programs), and apart:
# the lift's program, the larger (Newton steps on the fiber), serves every batch shape.
@functools.partial(setup_jit, static_argnames=("space",))
def _project_states(space, q0, qdot0):
    """The initial states ``(N, ambient)`` projected onto TQ."""
    return jax.vmap(space.project_state)(q0, qdot0)


@functools.partial(setup_jit, static_argnames=("space", "reference"))
def _default_lift(space, reference, t0):
    """:func:`initial_lift` at ``t0``."""
    return initial_lift(space, reference, t0)


def simulate(space: HomogeneousSpace, design: control.TrackingDesign, reference, q0, qdot0, *, t_final: float, dt: float,
             save_every: int = 1, t0: float = 0.0, g0=None, actual: control.ActualSystem | None = None,
             progress: bool = False) -> GeneralRollout:
    """N rollouts of ``nabla_qdot qdot = kappa^sharp(f)`` (or of ``actual`` through Remark 1) under
    Theorem 1, tracking ``reference(t) -> (q_d, q_d_dot, q_d_ddot)`` (ambient vectors).

    ``q0, qdot0 (N, ambient)`` are projected onto TQ first; ``g0`` is the lift at ``t0``
    (default: the identity corrected onto the fiber over ``q_d(t0)``). The layout is the
    corollaries' (:func:`homtrack.core.driver.run_blocks`): time in equal blocks of about
    ``BLOCK_STEPS`` steps, the lift tabulated once per block for all states, the states in chunks
    stored structure-of-arrays on one thread per CPU, with a progress bar on stderr if asked."""
    from homtrack.core import validation as check

    if not isinstance(space, HomogeneousSpace):
        raise ValueError(f"space must be a homtrack.general.HomogeneousSpace, got {type(space).__name__}")
    if not isinstance(design, control.TrackingDesign):
        raise ValueError(f"design must be a homtrack.general.TrackingDesign, got {type(design).__name__}")
    if actual is not None and not isinstance(actual, control.ActualSystem):
        raise ValueError(f"actual must be a homtrack.general.ActualSystem or None, got {type(actual).__name__}")
    check.positive("design.kd", design.kd)
    with user_code("the space"):
        if not space.validated:
            space.validate()
    dt = check.positive("dt", dt)
    t_final = check.positive("t_final", t_final)
    save_every = check.positive_int("save_every", save_every)
    num = check.num_steps(t_final, dt, save_every)
    q0_ = check.as_array("q0", q0, ndim=2, last=space.ambient_dim)
    qd0_ = check.as_array("qdot0", qdot0, ndim=2, last=space.ambient_dim)
    if q0_.shape != qd0_.shape:
        raise ValueError(f"qdot0 must have the shape of q0 {q0_.shape}, got {qd0_.shape}")
    if q0_.shape[0] < 1:
        raise ValueError("q0 must hold at least one state, got an empty batch")
    with user_code("the space, design or reference"):
        _check_on_space(space, design, reference, q0_, qd0_, float(t0), float(t0) + t_final)
    q, qdot = _project_states(space, jnp.asarray(q0_), jnp.asarray(qd0_))
    g = _default_lift(space, reference, jnp.asarray(t0, dtype=float)) if g0 is None else jnp.asarray(g0, dtype=float)
    t_start, h = jnp.asarray(t0, dtype=float), jnp.asarray(dt, dtype=float)
    first = (*_reference_sample(reference, t_start), g)

    def block(done: int, m: int):
        nonlocal g
        table, g, ref_samples = _table_block(space, reference, g, t_start + h * (done * save_every), h,
                                             num_steps=m * save_every, save_every=save_every)
        return (lambda y: _run_chunk(space, design, actual, h, table, *y, save_every=save_every)), ref_samples

    (q, qdot), ref = run_blocks(block, (q, qdot), num_samples=num // save_every, save_every=save_every,
                                chunk=CHUNK, workers=None, progress=progress)
    t, qd, qd_dot, g_d = (jnp.concatenate([f[None], x]) for f, x in zip(first, ref))
    out = GeneralRollout(t=t, q=q, qdot=qdot, q_d=qd, qd_dot=qd_dot, g_d=g_d)
    check.warn_nonfinite("homtrack.general.simulate", out.t, (out.q, out.qdot), reference=reference,
                         steps=(t0, dt, num))
    return out
