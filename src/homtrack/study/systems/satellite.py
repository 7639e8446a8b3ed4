"""The axisymmetric satellite's bearing on S^2 (Remark 1's example): output tracking through
the full body, Corollary 1 on the bearing against Bullo & Lewis and Lee."""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from homtrack import satellite
from homtrack.core.integrators import RK4
from homtrack.core.so import hat
from homtrack.lie.groups import SO3
from homtrack.lie.plant import rkmk_step
from homtrack.sphere import lift as lifts
from homtrack.sphere.references import Loxodrome
from homtrack.study import baselines
from homtrack.study.metrics import Settings, modal_norm
from homtrack.study.perturbations import Loop
from homtrack.study.systems.base import System, _perturbed_scan, _sphere_tables, _traced_gains, _with_gains


SATELLITE_CONTROLLERS = {
    "homtrack": "Corollary 1 on the bearing (m = J1) with Remark 1's spin cancellation (Welde & Kumar 2024)",
    "homtrack_uncancelled": "Corollary 1 on the bearing without the spin cancellation (the paper's s = 0 law as is)",
    "bullo_lewis": "PD + feedforward on the bearing (Bullo & Lewis 2004), with the same spin cancellation",
    "lee": "e_q = q_d x q on the bearing (Bullo & Murray 1999; Lee 2016), with the same spin cancellation",
}


@dataclasses.dataclass(frozen=True)
class SatelliteSystem(System):
    """The axisymmetric satellite (:mod:`homtrack.satellite`): the full rigid body ``diag(J1, J1,
    J3)`` on SO(3), torque about ``e1, e2`` only, spinning at ``spin`` (rad/s) about ``e3``, whose
    bearing ``y = R e3`` tracks a :class:`Loxodrome`. Every controller computes a force on S^2 for
    the bearing (``m = J1``, gains ``kp, kd``: the same linearisation) that the torque map
    realises; the errors are the bearing's, ``|y - y_d|`` and ``|y_dot - y_d_dot|``. A
    disturbance acts on the two torque channels; a mismatch scales ``J1`` (both transverse
    moments) and ``J3``."""

    spin: float = 0.0
    J1: float = 1.0
    J3: float = 0.6
    kp: float = 4.0
    kd: float = 4.0
    reference: Any = Loxodrome(max_latitude=1.45, bearing=1.35, omega=0.25)

    @property
    def name(self) -> str:
        return "satellite_spin" if self.spin else "satellite"

    def with_gains(self, kp, kd):
        self._check_gains(kp, kd)
        return dataclasses.replace(self, kp=float(kp), kd=float(kd))

    @property
    def controllers(self):
        return SATELLITE_CONTROLLERS

    def sample(self, key, num, speed):
        """Haar-uniform attitudes; transverse rates ``N(0, speed^2)``, axial rate ``spin``."""
        return satellite.random_states(key, num, rate_std=speed, spin=self.spin)

    def linearised_eigenvalues(self):
        return np.roots([self.J1, self.kd, self.kp])

    @property
    def force_dim(self):
        return 2

    @property
    def model_dim(self):
        return 2

    def valid_model(self, scales):
        return self.J3 * scales[:, 1] <= 2.0 * self.J1 * scales[:, 0]

    def _linearisation_key(self):
        return _traced_gains(self)

    def _closed_loop_field_with(self, controller, gains):
        return _with_gains(self, gains)[0].closed_loop_field(controller)

    def measure(self, y, key, sigma):
        """``R exp(n)``, ``Omega + n'``, ``n, n'`` i.i.d. ``N(0, sigma^2)`` per coordinate."""
        R, Om = y
        kg, kv = jax.random.split(key)
        return SO3().retract(R, sigma * jax.random.normal(kg, (3,))), Om + sigma * jax.random.normal(kv, (3,))

    def _torque(self, controller):
        """``(R, Omega, lift, ref) -> (tau_1, tau_2)``: the controller's force on S^2 for the bearing,
        the spin cancellation (all but ``homtrack_uncancelled``), the torque map."""
        kp, kd, J1, J3 = self.kp, self.kd, self.J1, self.J3
        if controller in ("homtrack", "homtrack_uncancelled"):
            cancel = controller == "homtrack"
            return lambda R, Om, lift, ref: satellite.transverse_torque(R, Om, *lift, J1, J3, kp, kd, cancel)
        fn = {"bullo_lewis": baselines.bullo_lewis_sphere, "lee": baselines.lee_sphere}[controller]

        def torque(R, Om, lift, ref):
            y, ydot = satellite.bearing(R, Om)
            f = fn(y, ydot, ref, kp, kd, J1) - J3 * Om[2] * jnp.cross(y, ydot)
            fb = R.T @ f
            return jnp.stack([-fb[1], fb[0]])

        return torque

    def closed_loop_field(self, controller):
        """In gnomonic coordinates of the bearing about ``y_d`` (as :class:`SphereSystem`); the body
        is the minimal rotation taking ``y_d`` to ``y`` after the lift's attitude, its transverse
        rates those giving ``y_dot``, its axial rate the spin."""
        q_d = self.reference(jnp.asarray(0.0))[0]
        R0 = lifts.default_initial(q_d)
        B = R0[:, :2]
        zero3, zero33 = jnp.zeros(3), jnp.zeros((3, 3))
        torque = self._torque(controller)
        lift, ref = (R0, zero33, zero33), (q_d, zero3, zero3)
        e3 = jnp.array([0.0, 0.0, 1.0])

        def field(x):
            a, b = x[:2], x[2:]
            y = (q_d + B @ a) / jnp.linalg.norm(q_d + B @ a)
            ydot = B @ b - jnp.dot(y, B @ b) * y
            v = hat(jnp.cross(q_d, y))
            R = (jnp.eye(3) + v + v @ v / (1.0 + jnp.dot(q_d, y))) @ R0  # R e3 = y
            w = R.T @ jnp.cross(y, ydot)
            Om = jnp.array([w[0], w[1], self.spin])
            Om_dot = satellite.acceleration(Om, torque(R, Om, lift, ref), self.J1, self.J3)
            yddot = R @ (jnp.cross(Om, jnp.cross(Om, e3)) + jnp.cross(Om_dot, e3))
            return jnp.concatenate([b, B.T @ yddot])

        return field, 2

    def _run(self, controller, settings, perturbations, state, draws):
        R0 = lifts.default_initial(self.reference(jnp.asarray(0.0))[0])
        static, gains = _traced_gains(self)
        return _satellite_run(static, controller, settings, perturbations.loop(settings.dt), gains,
                              _sphere_tables(self.reference, settings, R0), *state, draws)


@functools.partial(jax.jit, static_argnames=("system", "controller", "settings"))
def _satellite_run(system: SatelliteSystem, controller, settings: Settings, loop: Loop, gains, table, R0,
                   Om0, draws):
    system, form = _with_gains(system, gains)
    ref, dt, G = system.reference, settings.dt, SO3()
    torque = system._torque(controller)

    def control(ctx, y):
        return loop.saturate(torque(*y, *ctx))

    def respond(y, u, w, scale):
        return satellite.acceleration(y[1], u + w, system.J1 * scale[0], system.J3 * scale[1])

    def measure_errors(R, Om, y_d, yd_dot):
        y, ydot = satellite.bearing(R, Om)
        e, e_dot = y - y_d, ydot - yd_dot
        return jnp.linalg.norm(e, axis=-1), jnp.linalg.norm(e_dot, axis=-1), modal_norm(e, e_dot, form)

    def errors(t, R, Om):
        y_d, yd_dot, _ = ref(t)
        return measure_errors(R, Om, y_d, yd_dot)

    def field(draw):
        return lambda c, s, v: respond(s, v, draw["disturbance"], draw["model"])

    def advance(vector_field, context, y):
        return rkmk_step(RK4, G, lambda c, a, b: vector_field(c, (a, b)), context, *y, dt)

    def measure(ctx, y):
        _, (y_d, yd_dot, _) = ctx
        return measure_errors(*y, y_d, yd_dot)

    return _perturbed_scan(loop, settings, table, draws, (R0, Om0), jnp.zeros(Om0.shape[:-1] + (2,)),
                           control=control, field=field, noisy=lambda y, key: system.measure(y, key, loop.noise),
                           advance=advance, measure=measure, effort=lambda y, u: jnp.linalg.norm(u, axis=-1),
                           errors=errors)
