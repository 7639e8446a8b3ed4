"""homtrack's plants as exports: one RK4 step, written once in JAX, for closed loops in C.

Two kinds of step per space, both built from the functions :func:`homtrack.sphere.simulate` and
:func:`homtrack.lie.simulate` run (the plant's acceleration, :func:`homtrack.core.integrators.rk_step`,
the projection onto TS^n, the RKMK chart), so the C is the simulator's arithmetic, not a copy:

* the **plant** alone under an input held over the step (:func:`sphere_plant`, :func:`lie_plant`):
  what a sampled-data loop (controller once per period, zero-order hold) integrates;
* the **closed loop** (:func:`sphere_closed_loop`, :func:`lie_closed_loop`): the plant with
  Corollary 1 or 2 evaluated at every RK stage, i.e. the discrete map of ``simulate``'s rollouts.
  The reference enters as its samples at the step's three distinct stage times ``t, t + dt/2,
  t + dt`` (a reference export's output, three calls per step), shared by every state of a batch
  as ``simulate``'s table is.

On S^n ``simulate`` reads the lift at the stage times from Magnus steps; here the lift is carried
in the state and turned onto each stage's ``q_d`` (:func:`homtrack.sphere.tracker.advance_sampled`).
Corollary 1's force does not depend on where in the fibre over ``q_d`` the lift sits (the notes
of :mod:`homtrack.sphere.tracker`), so the two give the same force to round-off.

Each step returns a status: 0 ok, 1 a non-finite input, 4 a non-finite result (then the state
comes back unchanged).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.codegen import exports
from homtrack.codegen.emit import Port
from homtrack.codegen.exports import NONFINITE_INPUT, NONFINITE_OUTPUT, OK, Export

#: The distinct RK4 stage nodes whose reference samples a closed-loop step takes, in order.
STAGE_NODES = (0.0, 0.5, 1.0)

_STATUS = "0 ok; 1 a non-finite input; 4 a non-finite result (the state is then returned unchanged)"


def _finite(*xs) -> jax.Array:
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in xs]))


def _guard(inputs_ok: jax.Array, new: jax.Array, old: jax.Array):
    """``new`` if the inputs were finite and ``new`` is, else ``old``; and the status."""
    status = jnp.where(~inputs_ok, NONFINITE_INPUT, jnp.where(jnp.all(jnp.isfinite(new)), OK, NONFINITE_OUTPUT))
    return jnp.where(status == OK, new, old), status.astype(float)


# --- S^n ------------------------------------------------------------------------------------

def _sphere_rk4(field, ctx, q, qdot, dt):
    """One RK4 step of ``(q, qdot)`` then the projection onto TS^n, as ``simulate``'s state step."""
    from homtrack.core.integrators import RK4, rk_step
    from homtrack.sphere.space import project_state

    q1, v1 = rk_step(RK4, field, ctx, (q, qdot), dt)
    return project_state(q1, v1)


def sphere_plant(n: int, prefix: str | None = None) -> Export:
    """The mechanical system on (S^n, m rho), eq. ``mechanical_system_dynamics``
    (:func:`homtrack.sphere.plant.acceleration`), one RK4 step of ``dt`` under a force held over
    the step, then projected onto TS^n.

    Inputs ``state [q, qdot] (2, n+1)``, ``force (n+1,)`` (N), ``params [mass (kg), dt (s)]``;
    output ``new_state [q, qdot]``."""
    from homtrack.sphere.plant import acceleration

    d = n + 1
    prefix = prefix or f"homtrack_s{n}_plant"

    def step(state, force, params):
        state = state.reshape(-1)
        q, qdot, mass, dt = state[:d], state[d:], params[0], params[1]
        ok = _finite(state, force, params)
        field = lambda _, y: (y[1], acceleration(y[0], y[1], force, mass))  # noqa: E731
        new = jnp.concatenate(_sphere_rk4(field, lambda c: None, q, qdot, dt))
        return _guard(ok, new, state)

    e_n = np.zeros(d)
    e_n[-1] = 1.0
    return Export(prefix, f"The mechanical system on S^{n}: one RK4 step under a held force",
                  step, (Port("state", (2, d), "[q, qdot]: unit q, qdot tangent at q (1/s)"),
                         Port("force", (d,), "the force (N), held over the step (its normal part is absorbed)"),
                         Port("params", (2,), "[mass (kg), dt (s)]")),
                  (Port("new_state", (2, d), "[q, qdot] after dt, projected onto TS^n"),),
                  "homtrack.sphere.plant.acceleration", (np.stack([e_n, 0 * e_n]), np.zeros(d), np.array([1.0, 0.01])))


def sphere_closed_loop(n: int, prefix: str | None = None) -> Export:
    """One step of ``homtrack.sphere.simulate``'s loop: RK4 of ``(q, qdot)`` under Corollary 1
    (eq. ``sphere_mechanical_tracking_controller``) at every stage, then the projection.

    Inputs ``state [Rd ((n+1)^2, row-major), q, qdot]`` (start ``Rd`` at the lift of
    ``q_d(t0)``, :func:`homtrack.sphere.lift.default_initial`, the ``_init`` export's first block),
    ``samples (3, 3, n+1)``: the reference's ``[q_d, q_d_dot, q_d_ddot]`` at ``t, t + dt/2,
    t + dt``; ``params [kp, kd, mass, dt]``. Output ``new_state`` in the state's layout (the lift
    at ``t + dt``)."""
    import homtrack.sphere.lift as lifts
    from homtrack.sphere.closed_loop import _closed_loop_field
    from homtrack.sphere.stepping import advance_sampled

    d = n + 1
    prefix = prefix or f"homtrack_s{n}_loop"

    def step(state, samples, params):
        samples = samples.reshape(len(STAGE_NODES), 3, d)
        Rd, q, qdot = state[: d * d].reshape(d, d), state[d * d : d * d + d], state[d * d + d :]
        kp, kd, mass, dt = (params[k] for k in range(4))
        ok = _finite(state, samples, params)
        lifted = {}
        for k, c in enumerate(STAGE_NODES):
            qd, qd_dot, qd_ddot = samples[k]
            Rc = advance_sampled(Rd, qd)
            lifted[c] = (Rc, *lifts.derivatives(Rc, qd_dot, qd_ddot))
        field = functools.partial(_closed_loop_field, kp=kp, kd=kd, mass=mass)
        q1, v1 = _sphere_rk4(field, lifted.__getitem__, q, qdot, dt)
        new = jnp.concatenate([lifted[1.0][0].reshape(-1), q1, v1])
        return _guard(ok, new, state)

    e_n = np.zeros(d)
    e_n[-1] = 1.0
    sample = np.stack([e_n, 0 * e_n, 0 * e_n])
    state_doc = f"[Rd ({d}x{d} row-major, Rd e_n = q_d(t)), q ({d}), qdot ({d}, 1/s)]"
    return Export(prefix, f"Corollary 1 on S^{n} closed around the mechanical system: one RK4 step",
                  step, (Port("state", (d * d + 2 * d,), state_doc),
                         Port("samples", (len(STAGE_NODES), 3, d), "[q_d, q_d_dot, q_d_ddot] at t, t + dt/2, t + dt"),
                         Port("params", (4,), "[kp, kd, mass (kg), dt (s)]")),
                  (Port("new_state", (d * d + 2 * d,), state_doc + " at t + dt"),),
                  "homtrack.sphere.closed_loop._state_step",
                  (np.concatenate([np.eye(d).reshape(-1), e_n, 0 * e_n]), np.stack([sample] * 3),
                   np.array([1.0, 1.0, 1.0, 0.01])))


def sphere_closed_loop_lifted(n: int, prefix: str | None = None) -> Export:
    """:func:`sphere_closed_loop` with the lift data given instead of the reference samples: one
    step of ``homtrack.sphere.closed_loop._state_step`` exactly (``simulate``'s chunk step), for a
    batch whose states share one table (:func:`homtrack.sphere.closed_loop.lift_table`).

    Inputs ``state [q, qdot] (2, n+1)``; ``lift (3, 3, n+1, n+1)``: ``[Rd, Rd_dot, Rd_ddot]`` at
    ``t, t + dt/2, t + dt`` (row-major; checked finite once by whoever builds the table, not per
    state: the check would cost a tenth of the step); ``params [kp, kd, mass, dt]``. Output
    ``new_state [q, qdot]``, projected onto TS^n."""
    from homtrack.sphere.closed_loop import _state_step

    d = n + 1
    prefix = prefix or f"homtrack_s{n}_loop_lifted"

    def step(state, lift, params):
        state = state.reshape(-1)
        lift = lift.reshape(len(STAGE_NODES), 3, d, d)
        ctx = tuple(lift[:, j] for j in range(3))  # (Rd, Rd_dot, Rd_ddot), each (nodes, d, d)
        ok = _finite(state, params)
        q1, v1 = _state_step(tuple(params[k] for k in range(4)), ctx, (state[:d], state[d:]))
        return _guard(ok, jnp.concatenate([q1, v1]), state)

    e_n = np.zeros(d)
    e_n[-1] = 1.0
    lift = np.zeros((len(STAGE_NODES), 3, d, d))
    lift[:, 0] = np.eye(d)
    return Export(prefix, f"Corollary 1 on S^{n} closed around the mechanical system: one RK4 step on a lift table",
                  step, (Port("state", (2, d), "[q, qdot]: unit q, qdot tangent at q (1/s)"),
                         Port("lift", (len(STAGE_NODES), 3, d, d), "[Rd, Rd_dot, Rd_ddot] at t, t + dt/2, t + dt"),
                         Port("params", (4,), "[kp, kd, mass (kg), dt (s)]")),
                  (Port("new_state", (2, d), "[q, qdot] at t + dt, projected onto TS^n"),),
                  "homtrack.sphere.closed_loop._state_step",
                  (np.stack([e_n, 0 * e_n]), lift, np.array([1.0, 1.0, 1.0, 0.01])))


# --- Lie groups ------------------------------------------------------------------------------

def _lie_state(group, flat):
    size = exports.element_size(group)
    return exports.unflatten(group, flat[:size]), flat[size:]


def _lie_flat(group, g, xi):
    parts = g if isinstance(g, tuple) else (g,)
    return jnp.concatenate([*(jnp.ravel(p) for p in parts), xi])


def lie_plant(group, inertia, prefix: str | None = None) -> Export:
    """The Euler-Poincare system ``I xi_dot = ad*_xi(I xi) + tau``, ``g_dot = g xi``
    (:class:`homtrack.lie.closed_loop.EulerPoincare`), one RKMK4 step of ``dt`` under a torque
    held over the step (:func:`homtrack.lie.plant.rkmk_step`; ``g`` stays on the group).

    Inputs ``state [g (exports.element_layout), xi (dim)]``, ``torque (dim,)``, ``dt (1,)`` (s);
    ``inertia`` (``dim x dim``, SPD) is baked in. Output ``new_state``."""
    from homtrack.core.integrators import RK4
    from homtrack.lie.closed_loop import EulerPoincare
    from homtrack.lie.plant import rkmk_step

    inertia = np.asarray(inertia, dtype=float)
    plant = EulerPoincare(group, tuple(map(tuple, inertia)))
    name = "".join(ch for ch in repr(group).lower() if ch.isalnum())
    prefix = prefix or f"homtrack_{name}_plant"
    size, dim = exports.element_size(group), group.dim

    def step(state, tau, dt):
        g, xi = _lie_state(group, state)
        ok = _finite(state, tau, dt)
        g1, xi1 = rkmk_step(RK4, group, lambda _, gg, x: plant.acceleration(gg, x, tau), lambda c: None, g, xi,
                            dt[0])
        return _guard(ok, _lie_flat(group, g1, xi1), state)

    layout = exports.element_layout(group)
    identity = exports.flatten(group, jax.tree_util.tree_map(np.asarray, group.identity()))
    return Export(prefix, f"The Euler-Poincare system on {group!r}: one RKMK4 step under a held torque", step,
                  (Port("state", (size + dim,), f"[g ({layout}), xi ({dim}, body velocity)]"),
                   Port("torque", (dim,), "the body torque/force tau (N m, N), held over the step"),
                   Port("dt", (1,), "the step (s)")),
                  (Port("new_state", (size + dim,), "[g, xi] after dt"),), "homtrack.lie.plant.rkmk_step",
                  (np.concatenate([identity, np.zeros(dim)]), np.zeros(dim), np.array([0.01])))


def lie_closed_loop(group, inertia, damping, nav, prefix: str | None = None) -> Export:
    """One step of ``homtrack.lie.simulate``'s loop: RKMK4 of the Euler-Poincare plant (inertia
    ``inertia``) under Corollary 2 (eq. ``lie_group_tracking_control``, gains ``inertia``,
    ``damping``, ``nav``, baked in) at every stage.

    Inputs ``state [g, xi]``, ``samples (3, size + 2 dim)``: the reference's ``[g_d, xi_d,
    xi_d_dot]`` (a reference export's layout) at ``t, t + dt/2, t + dt``; ``dt (1,)`` (s).
    Output ``new_state``."""
    from homtrack.core.integrators import RK4
    from homtrack.lie.closed_loop import EulerPoincare, Gains, _closed_loop_field
    from homtrack.lie.plant import rkmk_step

    inertia, damping = np.asarray(inertia, dtype=float), np.asarray(damping, dtype=float)
    gains = Gains(tuple(map(tuple, inertia)), tuple(map(tuple, damping)), nav)
    field = _closed_loop_field(group, EulerPoincare(group, gains.inertia), gains)
    name = "".join(ch for ch in repr(group).lower() if ch.isalnum())
    prefix = prefix or f"homtrack_{name}_loop"
    size, dim = exports.element_size(group), group.dim
    width = size + 2 * dim

    def step(state, samples, dt):
        samples = samples.reshape(len(STAGE_NODES), width)
        g, xi = _lie_state(group, state)
        ok = _finite(state, samples, dt)
        ctx = {c: (exports.unflatten(group, samples[k, :size]), samples[k, size : size + dim], samples[k, size + dim :])
               for k, c in enumerate(STAGE_NODES)}
        g1, xi1 = rkmk_step(RK4, group, field, ctx.__getitem__, g, xi, dt[0])
        return _guard(ok, _lie_flat(group, g1, xi1), state)

    layout = exports.element_layout(group)
    identity = exports.flatten(group, jax.tree_util.tree_map(np.asarray, group.identity()))
    sample = np.concatenate([identity, np.zeros(2 * dim)])
    return Export(prefix, f"Corollary 2 on {group!r} closed around the Euler-Poincare system: one RKMK4 step",
                  step, (Port("state", (size + dim,), f"[g ({layout}), xi ({dim}, body velocity)]"),
                         Port("samples", (len(STAGE_NODES), width), "[g_d, xi_d, xi_d_dot] at t, t + dt/2, t + dt"),
                         Port("dt", (1,), "the step (s)")),
                  (Port("new_state", (size + dim,), "[g, xi] after dt"),), "homtrack.lie.closed_loop._run_chunk",
                  (np.concatenate([identity, np.zeros(dim)]), np.stack([sample] * 3), np.array([0.01])))
