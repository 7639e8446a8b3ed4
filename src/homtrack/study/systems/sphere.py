"""The point mass on S^2 tracking the figure-eight: Corollary 1 against Bullo & Lewis, Lee and
spherical angles."""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core.integrators import RK4, rk_step
from homtrack.sphere import lift as lifts
from homtrack.sphere.control import tracking_force as corollary1
from homtrack.sphere.plant import acceleration as sphere_acceleration
from homtrack.sphere.references import FigureEight
from homtrack.sphere.space import project_state, random_states
from homtrack.study import baselines
from homtrack.study.metrics import Settings, modal_norm
from homtrack.study.perturbations import Loop
from homtrack.study.systems.base import System, _perturbed_scan, _sphere_tables, _traced_gains, _with_gains


SPHERE_CONTROLLERS = {
    "homtrack": "Corollary 1 (Welde & Kumar 2024), horizontal lift",
    "bullo_lewis": "PD + feedforward, transport by minimal rotation (Bullo & Lewis 2004, Thm. 11.29)",
    "lee": "e_q = q_d x q, e_w = w + q^2 w_d (Bullo & Murray 1999; Lee 2016 Sec. III)",
    "spherical_angles": "PD + feedforward in (theta, phi) by computed torque (local coordinates)",
}


@dataclasses.dataclass(frozen=True)
class SphereSystem(System):
    """A point mass ``mass`` on the unit S^2 tracking a :class:`FigureEight` (all four controllers
    use ``kp``, ``kd``, ``mass`` with the same linearisation ``m x'' + kd x' + kp x = 0``)."""

    kp: float = 8.0
    kd: float = 6.0
    mass: float = 1.0
    reference: Any = FigureEight()
    name: str = "sphere"

    def with_gains(self, kp, kd):
        self._check_gains(kp, kd)
        return dataclasses.replace(self, kp=float(kp), kd=float(kd))

    @property
    def controllers(self):
        return SPHERE_CONTROLLERS

    def sample(self, key, num, speed):
        return random_states(key, num, 2, speed_std=speed)

    def linearised_eigenvalues(self):
        return np.roots([self.mass, self.kd, self.kp])

    def _force(self, controller):
        kp, kd, m = self.kp, self.kd, self.mass
        if controller == "homtrack":
            return lambda q, qdot, lift, ref: corollary1(q, qdot, *lift, kp, kd, m)
        fn = {"bullo_lewis": baselines.bullo_lewis_sphere, "lee": baselines.lee_sphere,
              "spherical_angles": baselines.spherical_angles}[controller]
        return lambda q, qdot, lift, ref: fn(q, qdot, ref, kp, kd, m)

    @property
    def force_dim(self):
        return 3

    @property
    def model_dim(self):
        return 1

    def closed_loop_field(self, controller):
        """In gnomonic coordinates ``a`` about ``q_d`` (``q = (q_d + B a) / |q_d + B a|``, ``B``
        an orthonormal basis of ``T_{q_d} S^2``) and ``b = a_dot``: to first order ``q_dot = B b``
        and ``b_dot = B^T q_ddot``, which is all a Jacobian at ``(0, 0)`` sees."""
        q_d = self.reference(jnp.asarray(0.0))[0]
        R0 = lifts.default_initial(q_d)
        B = R0[:, :2]  # R0 e_3 = q_d, so its first columns span the tangent plane
        zero3, zero33 = jnp.zeros(3), jnp.zeros((3, 3))
        force = self._force(controller)
        lift, ref = (R0, zero33, zero33), (q_d, zero3, zero3)

        def field(x):
            a, b = x[:2], x[2:]
            q = (q_d + B @ a) / jnp.linalg.norm(q_d + B @ a)
            qdot = B @ b - jnp.dot(q, B @ b) * q
            qddot = sphere_acceleration(q, qdot, force(q, qdot, lift, ref), self.mass)
            return jnp.concatenate([b, B.T @ qddot])

        return field, 2

    def _linearisation_key(self):
        return _traced_gains(self)

    def _closed_loop_field_with(self, controller, gains):
        return _with_gains(self, gains)[0].closed_loop_field(controller)

    def measure(self, y, key, sigma):
        """A noisy measurement of one state ``(q (3,), q_dot (3,))``: ``q + n`` re-projected, ``n``
        tangent with ``N(0, sigma^2)`` coordinates; the velocity's noise projected onto the
        measured configuration's tangent space."""
        q, qdot = y
        kq, kv = jax.random.split(key)
        n = sigma * jax.random.normal(kq, q.shape)
        q_seen = q + n - jnp.dot(n, q) * q
        q_seen = q_seen / jnp.linalg.norm(q_seen)
        v = qdot + sigma * jax.random.normal(kv, qdot.shape)
        return q_seen, v - jnp.dot(v, q_seen) * q_seen

    def _run(self, controller, settings, perturbations, state, draws):
        R0 = lifts.default_initial(self.reference(jnp.asarray(0.0))[0])
        static, gains = _traced_gains(self)
        return _sphere_run(static, controller, settings, perturbations.loop(settings.dt), gains,
                           _sphere_tables(self.reference, settings, R0), *state, draws)


@functools.partial(jax.jit, static_argnames=("system", "controller", "settings"))
def _sphere_run(system: SphereSystem, controller, settings: Settings, loop: Loop, gains, table, q0, qdot0,
                draws):
    system, form = _with_gains(system, gains)
    ref, m, dt = system.reference, system.mass, settings.dt
    force = system._force(controller)

    def control(ctx, y):
        return loop.saturate(force(*y, *ctx), norm=True)

    def plant(ctx, y, u, w, mass):
        q, qdot = y
        return qdot, sphere_acceleration(q, qdot, u + w, mass)

    def noisy(y, key):
        return system.measure(y, key, loop.noise)

    def measure(q, qdot, q_d, qd_dot):
        e, e_dot = q - q_d, qdot - qd_dot
        return jnp.linalg.norm(e, axis=-1), jnp.linalg.norm(e_dot, axis=-1), modal_norm(e, e_dot, form)

    def errors(t, q, qdot):
        q_d, qd_dot, _ = ref(t)
        return measure(q, qdot, q_d, qd_dot)

    def field(draw):
        return lambda c, s, v: plant(c, s, v, draw["disturbance"], m * draw["model"][0])

    def advance(vector_field, context, y):
        return project_state(*rk_step(RK4, vector_field, context, y, dt))

    def measure_row(ctx, y):
        _, (q_d, qd_dot, _) = ctx
        return measure(*y, q_d, qd_dot)

    return _perturbed_scan(loop, settings, table, draws, (q0, qdot0), jnp.zeros_like(q0), control=control,
                           field=field, noisy=noisy, advance=advance, measure=measure_row,
                           effort=lambda y, u: jnp.linalg.norm(u, axis=-1), errors=errors)
