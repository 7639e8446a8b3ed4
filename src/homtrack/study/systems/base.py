"""The interface every study system implements (:class:`System`) and what the systems share:
the linearisations' helpers and the perturbed rollout every system's study runs
(:func:`_perturbed_scan`)."""

from __future__ import annotations

import abc
import dataclasses
import functools
from typing import Any, Callable, ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core.compile import setup_jit
from homtrack.core.driver import stage_row, stage_times
from homtrack.core.shapes import Array
from homtrack.lie.groups import LieGroup
from homtrack.sphere.closed_loop import lift_table
from homtrack.study.metrics import Settings, rate_form, scan_with_metrics, track
from homtrack.study.perturbations import Loop, Perturbations, sampled_loop


class System(abc.ABC):
    """A plant, a reference, gains, and the controllers that may drive it."""

    name: str
    rotors: ClassVar[bool] = False  # whether a motor lag applies (Perturbations.motor_lag)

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
        if perturbations.motor_lag and not self.rotors:
            raise ValueError(f"motor_lag applies to a system with rotors (quadrotor), not {self.name}")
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
    ``measure(ctx, y) -> (err, verr, z)`` the errors against the table row's node ``1.0``, or
    ``(err, verr, z, extremes)`` with a dict whose maxima are metrics (:func:`track`);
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
        err, verr, z, *extremes = measure(context(1.0), y_next)
        return (draw, memory, *y_next), track(metrics, (k + 1) * dt, err, verr, z, effort(y, u), settings, saturated,
                                              extremes[0] if extremes else None)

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
# compiling its computation into each rollout (a second controller's rollout compiles seconds faster).
@functools.partial(jax.jit, static_argnames=("reference", "settings"))
def _reference_rows(reference, settings: Settings):
    return jax.vmap(jax.vmap(reference))(stage_times(jnp.asarray(0.0), jnp.asarray(settings.dt), settings.num_steps))


@functools.partial(jax.jit, static_argnames=("reference", "settings"))
def _sphere_tables(reference, settings: Settings, R0):
    """Corollary 1's lift from ``R0`` and the reference, each at every stage time."""
    lift, _ = lift_table(reference, R0, jnp.asarray(0.0), jnp.asarray(settings.dt), settings.num_steps)
    return lift, _reference_rows(reference, settings)
