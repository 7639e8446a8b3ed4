"""A rigid body on SO(3), or the omnidirectional aerial robot under gravity on R^3 x SO(3):
Corollary 2 against Lee-Leok-McClamroch, Maithripala and Euler angles."""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core.integrators import RK4
from homtrack.lie.aerial import AerialRobot
from homtrack.lie.closed_loop import EulerPoincare, Plant
from homtrack.lie.control import errors as group_errors
from homtrack.lie.control import tracking_torque as corollary2
from homtrack.lie.groups import SO3, LieGroup
from homtrack.lie.navigation import ProductSum, QuadraticRn, SO3Trace
from homtrack.lie.plant import acceleration as rigid_body_acceleration
from homtrack.lie.plant import rkmk_step
from homtrack.lie.references import FlippingHelix, TumblingAttitude
from homtrack.study import baselines
from homtrack.study.metrics import Settings, modal_norm
from homtrack.study.perturbations import Loop
from homtrack.study.systems.base import System, _group_measure, _perturbed_scan, _reference_rows, _rigid_bodies


GROUP_CONTROLLERS = {
    "homtrack": "Corollary 2 (Welde & Kumar 2024)",
    "lee": "geometric SO(3) tracking (Lee, Leok & McClamroch 2010)",
    "maithripala": "right error E = R_d R^T, dissipative PD + feedforward (Maithripala et al. 2006)",
    "euler_angles": "ZYX Euler angles PD + feedforward by computed torque (local coordinates)",
}


@dataclasses.dataclass(frozen=True)
class GroupSystem(System):
    """A rigid body on SO(3) (``aerial=False``: Euler-Poincare, :class:`TumblingAttitude`) or the
    omnidirectional aerial robot under gravity on R^3 x SO(3) (:class:`FlippingHelix`).

    The paper's controller uses ``P`` (``SO3Trace(K)`` [+ ``QuadraticRn(Kx)``]), damping ``D`` and
    the body inertia. Each baseline's gains are mapped so that its closed loop has the paper's
    linearisation at a reference at rest (:meth:`closed_loop_matrix` checks it per controller):

    * Lee-Leok-McClamroch with the weighted error ``G = 2 K``, ``kR = 1``, ``kW = D``: the same
      torque but for the gyroscopic term ``(J xi_e) x xi_e``, quadratic in the velocity error;
    * Maithripala's unit-metric spatial error system ``eta_dot = -zeta_K'(E) - D' eta`` with
      ``D' = J^-1 D`` and ``K'`` such that its stiffness ``tr(K') I - K'`` is ``J^-1 H``
      (``H = tr(K) I - K``): the same spectrum, with the modes in the spatial frame (rotated by
      ``R_d`` from the paper's body-frame error coordinates);
    * the Euler-angle PD with ``J^-1 H`` and ``J^-1 D``.

    ``J``, ``K`` and ``D`` are diagonal, so the mapped gains are too; ``K'`` must be positive
    (``J^-1 H`` satisfying the triangle inequality), which these defaults do. The position part
    (aerial) is the paper's for every controller.
    """

    aerial: bool = False
    J: tuple[float, float, float] = (0.03, 0.05, 0.04)
    K: tuple[float, float, float] = (0.5, 0.8, 1.1)
    D: tuple[float, float, float] = (0.2, 0.3, 0.25)
    mass: float = 1.5
    Kx: tuple[float, float, float] = (3.0, 3.3, 3.6)
    Dx: tuple[float, float, float] = (6.0, 6.3, 6.6)
    position_spread: float = 2.0

    @property
    def name(self) -> str:
        return "aerial" if self.aerial else "so3"

    def with_gains(self, kp, kd):
        """Here ``kp`` and ``kd`` are *factors* on the default ``K`` (and ``Kx``) and ``D`` (and
        ``Dx``): the gains are diagonal matrices (scaling ``K`` keeps Maithripala's ``K'`` positive)."""
        self._check_gains(kp, kd)
        scale = lambda v, f: tuple(float(f) * x for x in v)  # noqa: E731
        return dataclasses.replace(self, K=scale(self.K, kp), Kx=scale(self.Kx, kp), D=scale(self.D, kd),
                                   Dx=scale(self.Dx, kd))

    @property
    def controllers(self):
        return GROUP_CONTROLLERS

    @property
    def reference(self):
        return FlippingHelix() if self.aerial else TumblingAttitude()

    @property
    def group(self) -> LieGroup:
        return self.reference.group

    @property
    def plant(self) -> Plant:
        if self.aerial:
            return AerialRobot(mass=self.mass, J=self.J)
        return EulerPoincare(SO3(), tuple(map(tuple, np.diag(self.J).tolist())))

    @property
    def nav(self):
        att = SO3Trace(self.K)
        return ProductSum(QuadraticRn(self.Kx), att) if self.aerial else att

    @property
    def inertia(self) -> np.ndarray:
        return np.diag(([self.mass] * 3 if self.aerial else []) + list(self.J))

    @property
    def damping(self) -> np.ndarray:
        return np.diag((list(self.Dx) if self.aerial else []) + list(self.D))

    def sample(self, key, num, speed):
        kg, kv, kx = jax.random.split(key, 3)
        R = SO3().random(kg, (num,))
        xi = speed * jax.random.normal(kv, (num, self.group.dim))
        if not self.aerial:
            return R, xi
        x0 = self.reference(jnp.asarray(0.0))[0][0]
        return (x0 + self.position_spread * jax.random.normal(kx, (num, 3)), R), xi

    def linearised_eigenvalues(self):
        Minv = np.linalg.inv(self.inertia)
        H = np.asarray(self.nav.stiffness())
        d = H.shape[0]
        A = np.block([[np.zeros((d, d)), np.eye(d)], [-Minv @ H, -Minv @ self.damping]])
        return np.linalg.eigvals(A)

    def _torque(self, controller, kp=1.0, kd=1.0):
        """Every controller's gains are linear in ``K, Kx`` and in ``D, Dx``: with factors ``kp``,
        ``kd`` (traced in the study's rollouts) the torque is this system's with those gains scaled."""
        group, nav = self.group, _ScaledNavigation(self.nav, kp)
        I, D = jnp.asarray(self.inertia), kd * jnp.asarray(self.damping)
        J = jnp.diag(jnp.asarray(self.J))
        H = np.sum(self.K) * np.eye(3) - np.diag(self.K)  # SO3Trace(K).stiffness(), in numpy
        K, Da = kp * jnp.asarray(np.diag(self.K)), kd * jnp.asarray(np.diag(self.D))

        def paper(g, xi, ref):
            return corollary2(group, g, xi, *ref, I, D, nav)

        if controller == "homtrack":
            return paper
        Hu = np.diag(np.diag(H) / np.asarray(self.J))  # J^-1 H: the unit-metric stiffness
        Du = kd * jnp.asarray(np.diag(np.asarray(self.D) / np.asarray(self.J)))
        Ku = np.trace(Hu) / 2 * np.eye(3) - Hu  # tr(Ku) I - Ku = Hu
        attitude = {
            "lee": lambda R, W, r: baselines.lee_so3(R, W, r, J, 1.0, Da, G=2.0 * K),
            "maithripala": lambda R, W, r: baselines.maithripala_so3(R, W, r, J, kp * jnp.asarray(Ku), Du),
            "euler_angles": lambda R, W, r: baselines.euler_angles_so3(R, W, r, J, kp * jnp.asarray(Hu), Du),
        }[controller]
        if not self.aerial:
            return attitude

        def combined(g, xi, ref):
            g_d, xi_d, xi_d_dot = ref
            att_ref = (g_d[1], xi_d[3:], xi_d_dot[3:])
            return jnp.concatenate([paper(g, xi, ref)[:3], attitude(g[1], xi[3:], att_ref)])

        return combined

    @property
    def force_dim(self):
        return self.group.dim

    @property
    def model_dim(self):
        return 4 if self.aerial else 3

    def closed_loop_field(self, controller, kp=1.0, kd=1.0):
        """In the paper's coordinates ``g = g_d exp(a)``, ``xi_e = xi = b`` (the reference at rest),
        to first order ``a_dot = b``; ``b_dot`` is the plant's response to the controller (with
        its gains scaled by ``kp, kd``, as :meth:`_torque`'s)."""
        g_d = self.reference(jnp.asarray(0.0))[0]
        d = self.group.dim
        torque, plant, group = self._torque(controller, kp, kd), self.plant, self.group
        ref = (g_d, jnp.zeros(d), jnp.zeros(d))

        def field(x):
            a, b = x[:d], x[d:]
            g = group.retract(g_d, a)
            return jnp.concatenate([b, plant.acceleration(g, b, torque(g, b, ref))])

        return field, d

    def _linearisation_key(self):
        unit, kp, kd = self.unit_gains()
        return unit, jnp.asarray([kp, kd])

    def _closed_loop_field_with(self, controller, gains):
        return self.closed_loop_field(controller, gains[0], gains[1])

    def measure(self, y, key, sigma):
        """A noisy measurement of one state ``(g, xi (dim,))``: ``g exp(n)`` and ``xi + n'`` with
        ``n, n'`` i.i.d. ``N(0, sigma^2)`` per coordinate."""
        return _group_measure(self.group, y, key, sigma)

    def valid_model(self, scales):
        return _rigid_bodies(self.J, scales[:, -3:])

    def config_from_lists(self, g):
        return tuple(jnp.asarray(x) for x in g) if self.aerial else jnp.asarray(g)

    def unit_gains(self) -> tuple["GroupSystem", float, float]:
        """``(unit, kp, kd)``: this system with ``K, Kx`` divided by ``kp = K[0]`` and ``D, Dx`` by
        ``kd = D[0]``, rounded to 12 decimals so that the systems of a gain sweep (scaled by
        :meth:`with_gains`) have one unit system; ``unit._torque(c, kp, kd)`` is this system's
        torque (to that rounding). The study's rollouts trace ``kp, kd``: one compiled rollout per
        controller serves a whole gain sweep."""
        kp, kd = self.K[0], self.D[0]
        unit = lambda v, c: tuple(round(x / c, 12) for x in v)  # noqa: E731
        return dataclasses.replace(self, K=unit(self.K, kp), Kx=unit(self.Kx, kp), D=unit(self.D, kd),
                                   Dx=unit(self.Dx, kd)), kp, kd

    def _run(self, controller, settings, perturbations, state, draws):
        unit, kp, kd = self.unit_gains()
        gains = jnp.asarray([kp, kd, *self.rate_form])
        return _group_run(unit, controller, settings, perturbations.loop(settings.dt), gains,
                          _reference_rows(self.reference, settings), *state, draws)


@dataclasses.dataclass(frozen=True)
class _ScaledNavigation:
    """``c P`` for a navigation function ``P`` (inside a compiled rollout ``c`` may be traced);
    only what the tracking torque reads: ``zeta``."""

    nav: Any
    c: Any

    def zeta(self, g):
        return self.c * self.nav.zeta(g)


@functools.partial(jax.jit, static_argnames=("system", "controller", "settings"))
def _group_run(system: GroupSystem, controller, settings: Settings, loop: Loop, gains, table, g0, xi0,
               draws):
    group, ref, plant = system.group, system.reference, system.plant
    dt = settings.dt
    kp, kd, *form = gains
    torque = system._torque(controller, kp, kd)

    # The actuators' outputs: the aerial robot's body wrench (gravity compensation included), the
    # rigid body's torque. Saturation and disturbances act there, on the physical plant.
    def control(ctx, y):
        g, xi = y
        tau = torque(g, xi, ctx)
        u = jnp.concatenate(plant.wrench(g, tau), -1) if system.aerial else tau
        return loop.saturate(u)

    def effort(g, u):
        """The applied actuation's norm; for the aerial robot that of the wrench beyond gravity
        compensation, ``|(R f_b - m g e3, tau_b)|``: Corollary 2's own output when nothing clips."""
        if not system.aerial:
            return jnp.linalg.norm(u, axis=-1)
        up = jnp.array([0.0, 0.0, plant.mass * plant.gravity])
        f = jnp.einsum("...ij,...j->...i", g[1], u[..., :3]) - up
        return jnp.linalg.norm(jnp.concatenate([f, u[..., 3:]], -1), axis=-1)

    J = jnp.asarray(system.J)

    def respond(g, xi, u, scale):
        """The true plant's response: the model's mass and moments times ``scale``."""
        if system.aerial:
            return plant.physical_acceleration(g, xi, u[..., :3], u[..., 3:], mass=plant.mass * scale[0], J=J * scale[1:])
        return rigid_body_acceleration(group, xi, u, jnp.diag(J * scale), jnp.diag(1.0 / (J * scale)))

    def noisy(y, key):
        return system.measure(y, key, loop.noise)

    def errors_at(ref_t, g, xi):
        g_d, xi_d, _ = ref_t
        e, xi_e = group_errors(group, g, xi, g_d, xi_d)
        log_e = group.log(e)
        return jnp.linalg.norm(log_e, axis=-1), jnp.linalg.norm(xi_e, axis=-1), modal_norm(log_e, xi_e, form)

    def field(draw):
        return lambda c, s, v: respond(*s, v + draw["disturbance"], draw["model"])

    def advance(vector_field, context, y):
        return rkmk_step(RK4, group, lambda c, a, b: vector_field(c, (a, b)), context, *y, dt)

    def measure(ctx, y):
        err, verr, z = errors_at(ctx, *y)
        if system.aerial:  # off to infinity in R^3 counts as divergence, like a runaway speed
            verr = jnp.maximum(verr, jnp.where(err > settings.diverge, err, 0.0))
        return err, verr, z

    def errors(t, g, xi):
        return errors_at(ref(t), g, xi)

    return _perturbed_scan(loop, settings, table, draws, (g0, xi0), jnp.zeros_like(xi0), control=control,
                           field=field, noisy=noisy, advance=advance, measure=measure,
                           effort=lambda y, u: effort(y[0], u), errors=errors)
