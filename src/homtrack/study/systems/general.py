"""Theorem 1 on a user-defined space of :mod:`homtrack.general.problems`, through
:mod:`homtrack.general`."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core.compile import setup_jit
from homtrack.core.driver import stage_times
from homtrack.core.integrators import RK4, rk_step
from homtrack.general import control as general_control
from homtrack.general.closed_loop import initial_lift
from homtrack.general.closed_loop import lift_table as general_lift_table
from homtrack.general.problems import PROBLEMS, Problem, random_states as general_random_states
from homtrack.study.metrics import Settings, modal_norm
from homtrack.study.perturbations import Loop
from homtrack.study.systems.base import System, _perturbed_scan, _sorted_eigenvalues, _tangent_basis


@functools.lru_cache(maxsize=64)
def _error_system_matrix(system: GeneralSystem) -> np.ndarray:
    # once per problem and process, like the closed loop's (base._closed_loop_matrix)
    field, d = system.error_system_field()
    return np.asarray(setup_jit(jax.jacfwd(field))(jnp.zeros(2 * d)))


@dataclasses.dataclass(frozen=True)
class GeneralSystem(System):
    """A tracking problem of :mod:`homtrack.general.problems` (a user-defined space, its design,
    reference and, for Remark 1, the actual system) under Theorem 1, the one controller there is
    on such a space. The errors are ambient, ``|q - q_d|`` and ``|q_dot - q_d_dot|``; the
    linearisation is computed (:meth:`linearised_eigenvalues` from the error system,
    :meth:`closed_loop_matrix` from the closed loop), there being no closed form for a space
    given by its constraint and action. A disturbance is an ambient covector (its tangent
    part acts); a mismatch scales the plant's kinetic energy by one factor (gravity's
    acceleration is unchanged: the force scales with the masses); the noise is an ambient
    Gaussian step projected onto the tangent space, then re-projected onto the manifold."""

    problem: str = "stiefel"

    def __post_init__(self) -> None:
        if self.problem not in PROBLEMS:
            raise ValueError(f"problem must be one of {sorted(PROBLEMS)}, got {self.problem!r}")

    @functools.cached_property
    def spec(self) -> Problem:
        return PROBLEMS[self.problem]()

    @property
    def name(self) -> str:
        return f"general:{self.problem}"

    @property
    def controllers(self):
        via = " through Remark 1's feedback transformation" if self.spec.actual is not None else ""
        return {"homtrack": f"Theorem 1 by automatic differentiation on {self.spec.space.name}{via} (Welde & Kumar 2024)"}

    def sample(self, key, num, speed):
        return general_random_states(self.spec.space, key, num, speed, self.spec.spread)

    @functools.cached_property
    def _eigenvalues(self) -> np.ndarray:
        return _sorted_eigenvalues(_error_system_matrix(self))

    def linearised_eigenvalues(self):
        """Eigenvalues of the Jacobian of Theorem 1's error system at ``(0_Q, 0)``
        (:meth:`error_system_field`), sorted as :meth:`controller_eigenvalues`. The closed loop
        obeys that system (``tests/test_general.py`` integrates both), so these are the closed
        loop's eigenvalues too (:meth:`closed_loop_matrix`, which differentiates the lift, the
        reference and Remark 1's transformation as well: several times the compilation)."""
        return self._eigenvalues

    def error_system_field(self):
        """``(field, d)``: Theorem 1's error system, eq. (mechanical_error_dynamics), near its
        equilibrium, in coordinates ``(a, b)`` of an orthonormal basis ``B`` of ``T_{0_Q} Q``
        (ambient): ``e`` the retraction of ``0_Q + B a``, ``e_dot`` the projection of ``B b``,
        ``b_dot = B^T e_ddot``; first-order exact, so the Jacobian at ``0`` is the linearisation."""
        space, design = self.spec.space, self.spec.design
        o = jnp.asarray(space.origin)
        B = _tangent_basis(space, o)
        d = B.shape[1]

        def field(x):
            e, e_dot = space.project_state(o + B @ x[:d], B @ x[d:])
            return jnp.concatenate([x[d:], B.T @ space.acceleration(
                e, e_dot, general_control.error_dynamics(space, design, e, e_dot))])

        return field, d

    @property
    def force_dim(self):
        return self.spec.space.ambient_dim

    @property
    def model_dim(self):
        return 1

    def measure(self, y, key, sigma):
        space = self.spec.space
        q, qdot = y
        kq, kv = jax.random.split(key)
        step = space.project(q, sigma * jax.random.normal(kq, q.shape))
        return space.project_state(q + step, qdot + sigma * jax.random.normal(kv, qdot.shape))

    def _acceleration(self, q, qdot, f, w, scale):
        """The plant's ``q_ddot`` under the controller's force ``f`` (a virtual force on the
        invariant system: through Remark 1 for an actual system) and a disturbance ``w`` on the
        applied force, its kinetic energy ``scale`` times the model's."""
        space, actual = self.spec.space, self.spec.actual
        if actual is None:
            return space.force_acceleration(q, qdot, (f + w) / scale)
        u = general_control.feedback_transformation(space, actual, q, qdot, f)
        return general_control.actual_acceleration(space, actual, q, qdot, (u + w) / scale)

    def closed_loop_field(self, controller):
        """In coordinates ``a`` of an orthonormal basis ``B`` of ``T_{q_d} Q`` (ambient), ``q`` the
        retraction of ``q_d + B a``, ``q_dot`` the projection of ``B b``, ``b_dot = B^T q_ddot``:
        first-order exact, so the Jacobian at ``(0, 0)`` is the linearisation."""
        space, design = self.spec.space, self.spec.design
        q_d = self.spec.reference(jnp.asarray(0.0))[0]
        g_d = initial_lift(space, self.spec.reference, jnp.asarray(0.0))
        B = _tangent_basis(space, q_d)
        zero = jnp.zeros((space.group_size, space.group_size))
        d = B.shape[1]

        def field(x):
            a, b = x[:d], x[d:]
            q, qdot = space.project_state(q_d + B @ a, B @ b)
            f = general_control.tracking_force(space, design, q, qdot, g_d, zero, zero)
            return jnp.concatenate([b, B.T @ self._acceleration(q, qdot, f, 0.0, 1.0)])

        return field, d

    def _run(self, controller, settings, perturbations, state, draws):
        return _general_run(self, settings, perturbations.loop(settings.dt), *state, draws)


@functools.partial(jax.jit, static_argnames=("system", "settings"))
def _general_run(system: GeneralSystem, settings: Settings, loop: Loop, q0, qdot0, draws):
    space, design, ref, dt = system.spec.space, system.spec.design, system.spec.reference, settings.dt
    t0 = jnp.asarray(0.0)
    lift, _ = general_lift_table(space, ref, initial_lift(space, ref, t0), t0, jnp.asarray(dt), settings.num_steps)
    table = (lift, jax.vmap(jax.vmap(ref))(stage_times(t0, jnp.asarray(dt), settings.num_steps)))
    q0, qdot0 = jax.vmap(space.project_state)(q0, qdot0)

    def control(ctx, y):
        (g_d, Xi, Xi_dot), _ = ctx
        return loop.saturate(general_control.tracking_force(space, design, *y, g_d, Xi, Xi_dot), norm=True)

    form = system.rate_form

    def measure_errors(q, qdot, q_d, qd_dot):
        e, e_dot = q - q_d, qdot - qd_dot
        return jnp.linalg.norm(e, axis=-1), jnp.linalg.norm(e_dot, axis=-1), modal_norm(e, e_dot, form)

    def errors(t, q, qdot):
        q_d, qd_dot, _ = ref(t)
        return measure_errors(q, qdot, q_d, qd_dot)

    def field(draw):
        def plant(c, y, u):
            q, qdot = y
            return qdot, system._acceleration(q, qdot, u, draw["disturbance"], draw["model"][0])

        return plant

    def advance(vector_field, context, y):
        return space.project_step(*rk_step(RK4, vector_field, context, y, dt, unroll=False))

    def measure(ctx, y):
        _, (q_d, qd_dot, _) = ctx
        return measure_errors(*y, q_d, qd_dot)

    return _perturbed_scan(loop, settings, table, draws, (q0, qdot0), jnp.zeros_like(q0), control=control,
                           field=field, noisy=lambda y, key: system.measure(y, key, loop.noise),
                           advance=advance, measure=measure, effort=lambda y, u: jnp.linalg.norm(u, axis=-1),
                           errors=errors)
