"""The quadrotor: homtrack's cascade (Corollary 1 on the thrust direction in S^2) against Lee
2010's SE(3) controller, rotor limits on."""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core.integrators import RK4, rk_step
from homtrack.lie.control import errors as group_errors
from homtrack.lie.groups import SO3
from homtrack.lie.plant import dexpinv_neg, rkmk_step
from homtrack.quadrotor import GROUP as QUADROTOR_GROUP
from homtrack.quadrotor import (CascadeGains, Circle, LeeGains, Quadrotor, RateGains, TiltGains, cascade_wrench,
                                flat_state, lee_wrench, rate_mode_wrench, tilt_prioritized_wrench)
from homtrack.study.metrics import Settings, modal_norm
from homtrack.study.perturbations import Loop, Perturbations
from homtrack.study.systems.base import System, _group_measure, _perturbed_scan, _reference_rows, _rigid_bodies


QUADROTOR_CONTROLLERS = {
    "homtrack": "cascade: Lee's thrust, Corollary 1 on the thrust direction in S^2, yaw on S^1 (Welde & Kumar 2024)",
    "lee": "geometric SE(3) controller, rotorpy SE3Control's gains (Lee, Leok & McClamroch 2010)",
    "homtrack_lee_yaw": "the cascade with Lee's attitude gains on its yaw loop too (the same linearisation as lee)",
    "homtrack_flip": "the cascade with its thrust direction's navigation function stiffened beyond a quarter turn "
                     "(flip_stiffness, 3 by default), where no rotor can give the commanded thrust (Theorem 1 on S^2)",
    "tilt": "tilt-prioritised attitude control, PX4's law (Brescianini & D'Andrea 2018), Lee's linearisation at hover",
    "homtrack_rates": "the cascade in rate mode: thrust and a body-rate setpoint (Corollary 1's first-order law on S^2) "
                      "through a modelled rate loop with feedforward",
}


FLIP_STIFFNESS = 3.0
"""``homtrack_flip``'s default :attr:`~homtrack.quadrotor.CascadeGains.flip_stiffness`: the
restoring force four times Corollary 1's upside down (``bench/quadrotor_flip.py`` sweeps it)."""


@dataclasses.dataclass(frozen=True)
class QuadrotorSystem(System):
    """The quadrotor of :mod:`homtrack.quadrotor` (the Hummingbird, rotor limits always on)
    tracking a :class:`~homtrack.quadrotor.Circle`: homtrack's cascade against Lee 2010 on the
    same plant and outer loop.

    Every controller has Lee's position gains (rotorpy ``SE3Control``), and the cascade's
    thrust-direction loop Lee's attitude gains (``kp = kR``, ``kd = kOmega``), so the position
    and tilt modes of the linearisation at hover are the same (:meth:`closed_loop_matrix`; the
    tests check it). The cascade's yaw loop keeps its own gains (``k_psi, k_psi_d = 100, 20``:
    a double mode at -10 1/s, against Lee's -23.3 on yaw); ``homtrack_lee_yaw`` gives it Lee's,
    which makes the whole linearisation Lee's; ``homtrack_flip`` stiffens its thrust direction's
potential beyond a quarter turn only, which leaves the linearisation the cascade's. The errors are on
    R^3 x SO(3): ``|(x - x_d, log(R_d^T R))|`` and ``|(v - v_d, Omega - R^T R_d Omega_d)|``, with
    ``R_d, Omega_d`` the flatness map's. A disturbance is a world force (N) and a body torque
    (N m), six channels; a mismatch scales the mass and the three moments; ``saturation`` is
    the rotors' thrust limit (N per rotor, the vehicle's own by default), which the mixer knows;
    ``flip_stiffness`` is ``homtrack_flip``'s (:class:`~homtrack.quadrotor.CascadeGains`);
    the saturation duty counts the steps where a rotor sits at a limit. ``thrust_limit`` puts
    PX4's thrust-vector limit (:func:`~homtrack.quadrotor.control.limit_thrust_vector`) on every
    controller's outer loop.
    """

    reference: Any = Circle()
    quad: Quadrotor = Quadrotor()
    lee_gains: LeeGains = LeeGains()
    position_spread: float = 0.5
    thrust_limit: tuple[float, float] | None = None
    flip_stiffness: float = FLIP_STIFFNESS
    name: str = "quadrotor"
    rotors: ClassVar[bool] = True

    def __post_init__(self) -> None:
        if not self.flip_stiffness >= 0.0:
            raise ValueError(f"flip_stiffness must be >= 0, got {self.flip_stiffness}")

    @property
    def controllers(self):
        return QUADROTOR_CONTROLLERS

    @property
    def gains(self) -> dict[str, Any]:
        """Each controller's gains: Lee's position and attitude gains for all, the cascade's own
        yaw loop (:class:`~homtrack.quadrotor.CascadeGains`) or Lee's attitude gains on yaw."""
        lee = dataclasses.replace(self.lee_gains, thrust_limit=self.thrust_limit)
        shared = dict(kx=lee.kx, kv=lee.kv, kp=lee.kR, kd=lee.kOmega, thrust_limit=self.thrust_limit)
        return {"homtrack": CascadeGains(**shared), "lee": lee,
                "homtrack_lee_yaw": CascadeGains(**shared, k_psi=lee.kR, k_psi_d=lee.kOmega),
                "homtrack_flip": CascadeGains(**shared, flip_stiffness=self.flip_stiffness),
                "tilt": TiltGains(kx=lee.kx, kv=lee.kv, kR=lee.kR, kOmega=lee.kOmega, thrust_limit=self.thrust_limit),
                # the tilt loop's double pole at half Lee's kOmega, the cascade's yaw pole
                "homtrack_rates": RateGains(kx=lee.kx, kv=lee.kv, k_tilt=lee.kOmega / 2, k_yaw=10.0,
                                            k_rate=(lee.kOmega / 2, lee.kOmega / 2, 10.0),
                                            thrust_limit=self.thrust_limit)}

    def sample(self, key, num, speed):
        """Positions ``x_d(0) + N(0, position_spread^2)`` (m), attitudes uniform on SO(3) (upside
        down included), velocities (m/s) and body rates (rad/s) ``N(0, speed^2)`` per component."""
        kx, kg, kv = jax.random.split(key, 3)
        x0 = self.reference.position(jnp.asarray(0.0))
        x = x0 + self.position_spread * jax.random.normal(kx, (num, 3))
        return (x, SO3().random(kg, (num,))), speed * jax.random.normal(kv, (num, 6))

    @functools.cached_property
    def _eigenvalues(self) -> np.ndarray:
        return self.controller_eigenvalues("homtrack")

    def linearised_eigenvalues(self):
        """Of the cascade's closed loop at hover (computed: the position loop through the tilt
        has no closed form here)."""
        return self._eigenvalues

    @property
    def force_dim(self):
        return 6

    @property
    def model_dim(self):
        return 4

    def valid_model(self, scales):
        return _rigid_bodies(self.quad.J, scales[:, -3:])

    def config_from_lists(self, g):
        return tuple(jnp.asarray(x) for x in g)

    def vehicle(self, perturbations: Perturbations) -> Quadrotor:
        """The vehicle under ``perturbations.saturation`` (N per rotor) if set."""
        if perturbations.saturation_norm:
            raise ValueError(f"saturation_norm does not apply to {self.name}: its saturation is a thrust limit per rotor")
        if perturbations.saturation is None:
            return self.quad
        weight = self.quad.mass * self.quad.gravity / 4.0
        if perturbations.saturation <= weight:
            raise ValueError(f"saturation (the rotors' thrust limit, N per rotor) must exceed a quarter of the weight, "
                             f"{weight:.4g} N, for {self.name}, got {perturbations.saturation}")
        return dataclasses.replace(self.quad, speed_limits=(self.quad.speed_limits[0],
                                                            math.sqrt(perturbations.saturation / self.quad.k_eta)))

    def _thrusts(self, controller, quad):
        gains = self.gains[controller]
        wrench = {CascadeGains: cascade_wrench, LeeGains: lee_wrench, TiltGains: tilt_prioritized_wrench,
                  RateGains: rate_mode_wrench}[type(gains)]
        return lambda g, xi, jets: quad.mix(*wrench(quad, gains, g, xi, jets))

    def closed_loop_field(self, controller):
        """Hovering at the reference's initial point and yaw (its jets frozen): ``g = (x_d + a_x,
        R_d exp(a_R))``, ``xi = b``; to first order ``a_dot = b``."""
        t0 = jnp.asarray(0.0)
        jets = ((self.reference.position(t0),) + (jnp.zeros(3),) * 4, (self.reference.yaw(t0), 0.0 * t0, 0.0 * t0))
        R_d = flat_state(self.quad, jets)["R"]
        thrusts = self._thrusts(controller, self.quad)

        def field(x):
            a, b = x[:6], x[6:]
            g = QUADROTOR_GROUP.retract((jets[0][0], R_d), a)
            return jnp.concatenate([b, self.quad.acceleration(g, b, thrusts(g, b, jets))])

        return field, 6

    def measure(self, y, key, sigma):
        """``(x + n_x, R exp(n_R))`` and ``xi + n'``, every ``n`` i.i.d. ``N(0, sigma^2)``."""
        return _group_measure(QUADROTOR_GROUP, y, key, sigma)

    def _run(self, controller, settings, perturbations, state, draws):
        loop = perturbations.loop(settings.dt)
        return _quadrotor_run(self, controller, settings, loop, self.vehicle(perturbations),
                              _reference_rows(self.reference, settings), *state, draws)


@functools.partial(jax.jit, static_argnames=("system", "controller", "settings", "quad"))
def _quadrotor_run(system: QuadrotorSystem, controller, settings: Settings, loop: Loop,
                   quad: Quadrotor, table, g0, xi0, draws):
    """The study's rollout. Under a motor lag the state is ``(T, g, xi)``, with the rotors'
    thrust ``T (4,)`` first (the metrics read the last two), ``T_dot = (clip(T_cmd) - T) /
    motor_lag``, integrated with the rigid body (RKMK4 on its chart, RK4 on ``T``) from hover
    thrust; otherwise the state is ``(g, xi)`` and the rotors give the command at once."""
    ref, dt = system.reference, settings.dt
    thrusts = system._thrusts(controller, quad)
    lo, hi = quad.thrust_limits
    J = jnp.asarray(quad.J)

    def control(ctx, y):
        T = thrusts(y[-2], y[-1], ctx)
        return T, jnp.any((T <= lo + 1e-9 * hi) | (T >= hi * (1.0 - 1e-9)))

    def field(draw):
        scale = draw["model"]

        def acceleration(s, T):
            return quad.acceleration(s[-2], s[-1], T, mass=quad.mass * scale[0], J=J * scale[1:],
                                     disturbance=draw["disturbance"])

        if not loop.lagged:
            return lambda c, s, T: acceleration(s, T)
        return lambda c, s, T: ((jnp.clip(T, lo, hi) - s[0]) / loop.motor_lag, acceleration(s, s[0]))

    form = system.rate_form

    def errors_at(jets, *y):
        g, xi = y[-2:]
        flat = flat_state(system.quad, jets)
        g_d, xi_d = (jets[0][0], flat["R"]), jnp.concatenate([jets[0][1], flat["Omega"]])
        e, xi_e = group_errors(QUADROTOR_GROUP, g, xi, g_d, xi_d)
        log_e = QUADROTOR_GROUP.log(e)
        err = jnp.linalg.norm(log_e, axis=-1)
        verr = jnp.linalg.norm(xi_e, axis=-1)
        # the largest position error and height below the reference over the flight are metrics
        away = {"position_error": jnp.linalg.norm(g[0] - jets[0][0], axis=-1), "height_below_reference":
                jnp.maximum(jets[0][0][..., 2] - g[0][..., 2], 0.0)}
        # off to infinity in R^3 counts as divergence, like a runaway speed
        return (err, jnp.maximum(verr, jnp.where(err > settings.diverge, err, 0.0)), modal_norm(log_e, xi_e, form),
                away)

    def advance(vector_field, context, y):
        if not loop.lagged:
            return rkmk_step(RK4, QUADROTOR_GROUP, lambda c, a, b: vector_field(c, (a, b)), context, *y, dt)
        T, g, xi = y

        def chart(c, z):  # rkmk_step's chart u -> g exp(u), with the rotors alongside
            Tz, u, v = z
            T_dot, acc = vector_field(c, (Tz, QUADROTOR_GROUP.retract(g, u), v))
            return T_dot, dexpinv_neg(QUADROTOR_GROUP, u, v), acc

        T1, u1, xi1 = rk_step(RK4, chart, context, (T, jnp.zeros_like(xi), xi), dt)
        return T1, QUADROTOR_GROUP.retract(g, u1), xi1

    y0 = (g0, xi0)
    if loop.lagged:
        hover = np.linalg.inv(quad.allocation())[:, 0] * quad.mass * quad.gravity
        y0 = (jnp.broadcast_to(jnp.asarray(hover), xi0.shape[:-1] + (4,)), g0, xi0)

    def noisy(y, key):
        return (*y[:-2], *system.measure(y[-2:], key, loop.noise))

    return _perturbed_scan(loop, settings, table, draws, y0, jnp.zeros(xi0.shape[:-1] + (4,)),
                           control=control, field=field, noisy=noisy,
                           advance=advance, measure=lambda ctx, y: errors_at(ctx, *y),
                           effort=lambda y, u: jnp.linalg.norm(u, axis=-1), errors=lambda t, *y: errors_at(ref(t), *y))
