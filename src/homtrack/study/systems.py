"""The systems a study runs: a plant, a reference, gains, and the controllers that may drive it.

* :class:`SphereSystem`: a point mass on S^2 tracking the figure-eight; Corollary 1 against
  Bullo & Lewis, Lee and spherical angles;
* :class:`GroupSystem`: a rigid body on SO(3), or the omnidirectional aerial robot under gravity
  on R^3 x SO(3); Corollary 2 against Lee-Leok-McClamroch, Maithripala and Euler angles;
* :class:`SatelliteSystem`: the axisymmetric satellite's bearing on S^2 (Remark 1's example);
* :class:`QuadrotorSystem`: the quadrotor, homtrack's cascade (Corollary 1 on the thrust
  direction) against Lee 2010's SE(3) controller, rotor limits on;
* :class:`GeneralSystem`: Theorem 1 on a user-defined space of :mod:`homtrack.general.problems`.

Every controller of a system shares its plant, reference, integrator and gains' linearisation;
the errors are the same measure for all: on S^2 ``|q - q_d|`` and ``|q_dot - q_d_dot|``, on groups
``|log(g_d^-1 g)|`` and ``|xi - Ad_{e^-1} xi_d|``.
"""

from __future__ import annotations

import abc
import dataclasses
import functools
import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core.compile import setup_jit
from homtrack.core.driver import stage_row, stage_times
from homtrack.core.integrators import RK4, rk_step
from homtrack.core.shapes import Array
from homtrack.core.so import hat
from homtrack import satellite
from homtrack.general import control as general_control
from homtrack.general.closed_loop import initial_lift
from homtrack.general.closed_loop import lift_table as general_lift_table
from homtrack.general.problems import PROBLEMS, Problem, random_states as general_random_states
from homtrack.lie.aerial import AerialRobot
from homtrack.lie.closed_loop import EulerPoincare, Plant
from homtrack.lie.control import errors as group_errors
from homtrack.lie.control import tracking_torque as corollary2
from homtrack.lie.groups import SO3, LieGroup
from homtrack.lie.navigation import ProductSum, QuadraticRn, SO3Trace
from homtrack.lie.plant import acceleration as rigid_body_acceleration
from homtrack.lie.plant import rkmk_step
from homtrack.lie.references import FlippingHelix, TumblingAttitude
from homtrack.quadrotor import GROUP as QUADROTOR_GROUP
from homtrack.quadrotor import CascadeGains, Circle, LeeGains, Quadrotor, cascade_wrench, flat_state, lee_wrench
from homtrack.sphere import lift as lifts
from homtrack.sphere.closed_loop import lift_table
from homtrack.sphere.control import tracking_force as corollary1
from homtrack.sphere.plant import acceleration as sphere_acceleration
from homtrack.sphere.references import FigureEight, Loxodrome
from homtrack.sphere.space import project_state, random_states
from homtrack.study import baselines
from homtrack.study.metrics import Settings, modal_norm, rate_form, scan_with_metrics, track
from homtrack.study.perturbations import Loop, Perturbations, sampled_loop


class System(abc.ABC):
    """A plant, a reference, gains, and the controllers that may drive it."""

    name: str

    @property
    @abc.abstractmethod
    def controllers(self) -> dict[str, str]:
        """Controller name -> one-line description with its citation."""

    @abc.abstractmethod
    def sample(self, key: Array, num: int, speed: float) -> tuple[Any, Array]:
        """``num`` initial states: configurations uniform (invariant measure), velocities with
        i.i.d. N(0, speed^2) components (rad/s, m/s) in the tangent space."""

    @abc.abstractmethod
    def linearised_eigenvalues(self) -> np.ndarray:
        """Eigenvalues of the paper's error system linearised at ``0_TQ``."""

    @abc.abstractmethod
    def closed_loop_field(self, controller: str) -> tuple[Callable[[Array], Array], int]:
        """``(field, d)``: ``controller``'s closed loop with the reference frozen at rest at its
        initial configuration, as ``x_dot = field(x)`` for ``x = (e, e_dot) (2d,)`` in error
        coordinates about the reference; ``x = 0`` is the reference."""

    def _linearisation_key(self) -> tuple["System", Array] | None:
        """``(static, gains)``: the part of this system that keys the compiled Jacobian of
        :meth:`closed_loop_field` and the gains traced into it, so that the systems of a gain
        sweep, which differ only in their gains, share one compilation per controller; ``None``
        for a system without swept gains (its field is built outside the compiled Jacobian)."""
        return None

    def _closed_loop_field_with(self, controller: str, gains: Array):
        """:meth:`closed_loop_field` of ``static`` (of :meth:`_linearisation_key`) with ``gains``;
        a system that overrides :meth:`_linearisation_key` defines it."""
        raise NotImplementedError(f"{type(self).__name__} traces no gains into its linearisation")

    def closed_loop_matrix(self, controller: str) -> np.ndarray:
        """``A (2d, 2d)``: the Jacobian of :meth:`closed_loop_field` at the reference (exact
        forward-mode derivatives; the tests check them against finite differences). A baseline's
        linearisation along a moving reference may vary with time; at rest it is a property of
        its gains, which is what a fair comparison matches."""
        return _closed_loop_matrix(self, controller).copy()

    def controller_eigenvalues(self, controller: str) -> np.ndarray:
        """Eigenvalues of :meth:`closed_loop_matrix`, sorted by real part then imaginary part."""
        return _sorted_eigenvalues(self.closed_loop_matrix(controller))

    def with_gains(self, kp: float, kd: float) -> "System":
        """This system with potential gain ``kp`` and damping gain ``kd`` (what a gain sweep
        varies; every controller's gains follow, by the system's fair mapping)."""
        raise ValueError(f"the gains of {self.name} are not swept here (they live in its definition: a general "
                         f"problem's design, the quadrotor's LeeGains)")

    def _check_gains(self, kp: float, kd: float) -> None:
        for name, v in (("kp", kp), ("kd", kd)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")

    @property
    def rate_form(self) -> tuple[float, float]:
        """The modal norm's coefficients for the decay rate (:func:`homtrack.study.metrics.rate_form`)."""
        with jax.ensure_compile_time_eval():  # read inside the jitted runs: the gains are constants
            return rate_form(self.linearised_eigenvalues())

    @property
    @abc.abstractmethod
    def force_dim(self) -> int:
        """The number of actuator channels a disturbance acts on."""

    @property
    @abc.abstractmethod
    def model_dim(self) -> int:
        """The number of the plant's mass and inertia parameters a model mismatch scales."""

    def valid_model(self, scales: np.ndarray) -> np.ndarray:
        """``(N,)``: whether the factors ``scales (N, model_dim)`` make a physical plant."""
        return np.ones(scales.shape[0], dtype=bool)

    @abc.abstractmethod
    def measure(self, y: tuple[Any, Array], key: Array, sigma: float) -> tuple[Any, Array]:
        """A noisy measurement of one state (on the manifold), noise ``sigma`` per coordinate."""

    def config_from_lists(self, g) -> Any:
        """A configuration (a batch of them) from the nested lists a replay file holds."""
        return jnp.asarray(g)

    def nominal_draws(self, num: int) -> dict[str, Array]:
        """The draws of an unperturbed cell: no disturbance, the model's plant, unused noise keys."""
        return {"disturbance": jnp.zeros((num, self.force_dim)), "model": jnp.ones((num, self.model_dim)),
                "noise": jax.random.key_data(jax.random.split(jax.random.key(0), num))}

    @abc.abstractmethod
    def _run(self, controller: str, settings: Settings, perturbations: Perturbations, state: tuple[Any, Array],
             draws: dict[str, Array]) -> dict[str, Array]:
        """Jitted rollout of one chunk; returns per-state metrics (see :func:`_per_state_scan`)."""

    def run(self, controller: str, settings: Settings, state: tuple[Any, Array], *,
            perturbations: Perturbations = Perturbations(), draws: dict[str, Array] | None = None) -> dict[str, np.ndarray]:
        """Per-state metrics of ``state`` under ``controller`` and ``perturbations``; ``draws`` those
        of :meth:`Perturbations.draws` for these N states (default :meth:`nominal_draws`)."""
        if controller not in self.controllers:
            raise ValueError(f"controller must be one of {sorted(self.controllers)} for {self.name}, got {controller!r}")
        n = state[1].shape[0]
        draws = {**self.nominal_draws(n), **(draws or {})}
        for k, shape in (("disturbance", (n, self.force_dim)), ("model", (n, self.model_dim)), ("noise", (n, 2))):
            if tuple(np.shape(draws[k])) != shape:
                raise ValueError(f"draws[{k!r}] must have shape {shape}, got {tuple(np.shape(draws[k]))}")
        perturbations.hold_steps(settings.dt)  # dt must divide the control period, the delay be whole samples
        out = self._run(controller, settings, perturbations, state, {k: jnp.asarray(v) for k, v in draws.items()})
        return {k: np.asarray(v) for k, v in out.items()}


def _group_measure(group: LieGroup, y, key: Array, sigma: float):
    """A noisy measurement of one state ``(g, xi (dim,))`` on a group: ``g exp(n)`` and ``xi + n'``
    with ``n, n'`` i.i.d. ``N(0, sigma^2)`` per coordinate."""
    g, xi = y
    kg, kv = jax.random.split(key)
    return group.retract(g, sigma * jax.random.normal(kg, xi.shape)), xi + sigma * jax.random.normal(kv, xi.shape)


def _rigid_bodies(J, scales: np.ndarray) -> np.ndarray:
    """``(N,)``: whether the moments ``J (3,)`` times ``scales (N, 3)`` satisfy the triangle
    inequality ``J_i < J_j + J_k`` (a rigid body's principal moments)."""
    moments = np.asarray(J) * scales
    return np.all(moments.sum(-1, keepdims=True) - 2 * moments > 0, axis=-1)


def _sorted_eigenvalues(A: np.ndarray) -> np.ndarray:
    """Eigenvalues of ``A``, sorted by real part then imaginary part."""
    eig = np.linalg.eigvals(A)
    return eig[np.lexsort((eig.imag, eig.real))]


def _tangent_basis(space, q) -> Array:
    """``(ambient, dim)``: an orthonormal basis of ``T_q Q``, the null space of the constraint's
    Jacobian at ``q`` (whose rows are independent on the manifold)."""
    C = np.asarray(space.constraint_jacobian(q)).reshape(-1, space.ambient_dim)
    return jnp.asarray(np.linalg.svd(C)[2][C.shape[0]:].T if C.shape[0] else np.eye(space.ambient_dim))


@functools.lru_cache(maxsize=64)
def _error_system_matrix(system: GeneralSystem) -> np.ndarray:
    # once per problem and process, like the closed loop's below
    field, d = system.error_system_field()
    return np.asarray(setup_jit(jax.jacfwd(field))(jnp.zeros(2 * d)))


@functools.lru_cache(maxsize=256)
def _closed_loop_matrix(system: System, controller: str) -> np.ndarray:
    # once per (system, controller) and process: every study reports it; compiled once per
    # (system but for its gains, controller): a sweep's grid points share the program
    key = system._linearisation_key()
    if key is None:
        field, d = system.closed_loop_field(controller)
        return np.asarray(setup_jit(jax.jacfwd(field))(jnp.zeros(2 * d)))
    return np.asarray(_closed_loop_jacobian(key[0], controller, key[1]))


@functools.partial(setup_jit, static_argnums=(0, 1))
def _closed_loop_jacobian(static: System, controller: str, gains: Array) -> Array:
    field, d = static._closed_loop_field_with(controller, gains)
    return jax.jacfwd(field)(jnp.zeros(2 * d))


# --- S^2 -------------------------------------------------------------------------------------------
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


def _per_state_scan(step_one, table, state, errors_one, settings: Settings):
    """:func:`_scan_with_metrics` for a step written for one state, ``step_one(ctx, k, y,
    metrics)`` with ``ctx`` the table's row for step ``k`` (shared); ``y = (..., config,
    velocity)``. States are stored with the state axis last inside the scan (structure-of-arrays:
    the vmapped arithmetic runs on contiguous lanes)."""
    step = jax.vmap(step_one, in_axes=(None, None, -1, 0), out_axes=(-1, 0))
    errors = jax.vmap(errors_one, in_axes=(None, -1, -1))

    def body(c, xs):
        k, ctx = xs
        y, metrics = step(ctx, k, c[:-1], c[-1])
        return (*y, metrics), None

    soa = jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, 0, -1), state)
    ks = jnp.arange(settings.num_steps)
    return scan_with_metrics(body, soa, errors, settings, xs=(ks, table))


def _perturbed_scan(loop: Loop, settings: Settings, table, draws, y0, u0, *, control, field,
                    noisy, advance, measure, effort, errors):
    """The per-state loop every system's study rollout shares: the perturbations' actuation
    (:func:`homtrack.study.perturbations.sampled_loop`), one integrator step, the metrics.

    For one state ``y = (config, velocity)`` and its ``draw`` (a row of ``draws``):
    ``control(ctx, y) -> (u, saturated)``; ``field(draw) -> (ctx, y, u) -> y_dot``, the true
    plant; ``noisy(y, key) -> y``; ``advance(vector_field, context, y) -> y`` one step;
    ``measure(ctx, y) -> (err, verr, z)`` the errors against the table row's node ``1.0``;
    ``effort(y, u)`` of the step from ``y``. ``y0 (N, ...)``, ``u0 (N, k)`` the held output
    before the first sample; ``errors(t, *y)`` as :func:`_per_state_scan`'s."""
    dt = settings.dt

    def actuation(draw):
        return sampled_loop(loop, control, field(draw), noisy)

    def step_one(ctx, k, c, metrics):
        draw, memory, *y = c
        y = tuple(y)
        context = functools.partial(stage_row, ctx)
        _, actuate, vector_field = actuation(draw)
        u, saturated, memory = actuate(k, context(0.0), y, memory, draw["noise"])
        y_next = advance(vector_field(u), context, y)
        err, verr, z = measure(context(1.0), y_next)
        return (draw, memory, *y_next), track(metrics, (k + 1) * dt, err, verr, z, effort(y, u), settings, saturated)

    memory = jax.vmap(lambda d, y, u: actuation(d)[0](y, u))(draws, y0, u0)
    return _per_state_scan(step_one, table, (draws, memory, *y0), errors, settings)


def _traced_gains(system):
    """``(static, gains)``: ``system`` with its gains ``kp, kd`` replaced by placeholders (the
    compiled rollout's static part) and ``gains = (kp, kd, a, b)`` with the modal norm's form
    ``(a, b)`` (:attr:`System.rate_form`), traced: the cells of a gain sweep share one program."""
    return dataclasses.replace(system, kp=1.0, kd=1.0), jnp.asarray([system.kp, system.kd, *system.rate_form])


def _with_gains(system, gains):
    """Inside the compiled rollout: the system with its traced gains, and the modal norm's form."""
    kp, kd, a, b = gains
    return dataclasses.replace(system, kp=kp, kd=kd), (a, b)


# The reference (and lift) at every stage time of the horizon, ``(num_steps, len(NODES), ...)``,
# in programs of their own: they depend on the reference and the settings only, so every
# controller's rollout of a cell (and every cell of a sweep) takes the same table instead of
# compiling its computation into each rollout (measured at XLA's default level: SO(3)'s table
# alone compiles in 1.3 s, and a second controller's rollout compiled 0.7-2.0 s faster apart).
@functools.partial(jax.jit, static_argnames=("reference", "settings"))
def _reference_rows(reference, settings: Settings):
    return jax.vmap(jax.vmap(reference))(stage_times(jnp.asarray(0.0), jnp.asarray(settings.dt), settings.num_steps))


@functools.partial(jax.jit, static_argnames=("reference", "settings"))
def _sphere_tables(reference, settings: Settings, R0):
    """Corollary 1's lift from ``R0`` and the reference, each at every stage time."""
    lift, _ = lift_table(reference, R0, jnp.asarray(0.0), jnp.asarray(settings.dt), settings.num_steps)
    return lift, _reference_rows(reference, settings)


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


# --- Lie groups: SO(3) and the aerial robot --------------------------------------------------------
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


# --- the axisymmetric satellite: output tracking on S^2 through the full body ------------------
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


# --- the quadrotor: a cascade through the thrust direction on S^2 --------------------------------
QUADROTOR_CONTROLLERS = {
    "homtrack": "cascade: Lee's thrust, Corollary 1 on the thrust direction in S^2, yaw on S^1 (Welde & Kumar 2024)",
    "lee": "geometric SE(3) controller, rotorpy SE3Control's gains (Lee, Leok & McClamroch 2010)",
    "homtrack_lee_yaw": "the cascade with Lee's attitude gains on its yaw loop too (the same linearisation as lee)",
}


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
    which makes the whole linearisation Lee's. The errors are on
    R^3 x SO(3): ``|(x - x_d, log(R_d^T R))|`` and ``|(v - v_d, Omega - R^T R_d Omega_d)|``, with
    ``R_d, Omega_d`` the flatness map's. A disturbance is a world force (N) and a body torque
    (N m), six channels; a mismatch scales the mass and the three moments; ``saturation`` is
    the rotors' thrust limit (N per rotor, the vehicle's own by default), which the mixer knows;
    the saturation duty counts the steps where a rotor sits at a limit.
    """

    reference: Any = Circle()
    quad: Quadrotor = Quadrotor()
    lee_gains: LeeGains = LeeGains()
    position_spread: float = 0.5
    name: str = "quadrotor"

    @property
    def controllers(self):
        return QUADROTOR_CONTROLLERS

    @property
    def gains(self) -> dict[str, Any]:
        """Each controller's gains: Lee's position and attitude gains for all, the cascade's own
        yaw loop (:class:`~homtrack.quadrotor.CascadeGains`) or Lee's attitude gains on yaw."""
        lee = self.lee_gains
        shared = dict(kx=lee.kx, kv=lee.kv, kp=lee.kR, kd=lee.kOmega)
        return {"homtrack": CascadeGains(**shared), "lee": lee,
                "homtrack_lee_yaw": CascadeGains(**shared, k_psi=lee.kR, k_psi_d=lee.kOmega)}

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
        wrench = cascade_wrench if isinstance(gains, CascadeGains) else lee_wrench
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
    ref, dt = system.reference, settings.dt
    thrusts = system._thrusts(controller, quad)
    lo, hi = quad.thrust_limits
    J = jnp.asarray(quad.J)

    def control(ctx, y):
        T = thrusts(*y, ctx)
        return T, jnp.any((T <= lo + 1e-9 * hi) | (T >= hi * (1.0 - 1e-9)))

    def field(draw):
        scale = draw["model"]
        return lambda c, s, T: quad.acceleration(*s, T, mass=quad.mass * scale[0], J=J * scale[1:],
                                                 disturbance=draw["disturbance"])

    form = system.rate_form

    def errors_at(jets, g, xi):
        flat = flat_state(system.quad, jets)
        g_d, xi_d = (jets[0][0], flat["R"]), jnp.concatenate([jets[0][1], flat["Omega"]])
        e, xi_e = group_errors(QUADROTOR_GROUP, g, xi, g_d, xi_d)
        log_e = QUADROTOR_GROUP.log(e)
        err = jnp.linalg.norm(log_e, axis=-1)
        verr = jnp.linalg.norm(xi_e, axis=-1)
        # off to infinity in R^3 counts as divergence, like a runaway speed
        return err, jnp.maximum(verr, jnp.where(err > settings.diverge, err, 0.0)), modal_norm(log_e, xi_e, form)

    def advance(vector_field, context, y):
        return rkmk_step(RK4, QUADROTOR_GROUP, lambda c, a, b: vector_field(c, (a, b)), context, *y, dt)

    return _perturbed_scan(loop, settings, table, draws, (g0, xi0), jnp.zeros(xi0.shape[:-1] + (4,)),
                           control=control, field=field, noisy=lambda y, key: system.measure(y, key, loop.noise),
                           advance=advance, measure=lambda ctx, y: errors_at(ctx, *y),
                           effort=lambda y, u: jnp.linalg.norm(u, axis=-1), errors=lambda t, g, xi: errors_at(ref(t), g, xi))


# --- user-defined spaces: Theorem 1 through homtrack.general ------------------------------------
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


SYSTEMS: dict[str, Callable[[], System]] = {
    "sphere": SphereSystem,
    "so3": GroupSystem,
    "aerial": functools.partial(GroupSystem, aerial=True),
    "satellite": SatelliteSystem,
    "satellite_spin": functools.partial(SatelliteSystem, spin=2.0),
    "quadrotor": QuadrotorSystem,
    **{f"general:{name}": functools.partial(GeneralSystem, problem=name) for name in PROBLEMS},
}
