"""Monte-Carlo verification of almost-global tracking, the paper's controller and the baselines
of :mod:`homtrack.baselines` side by side on the same seeded initial states.

A *study* samples N initial states on TQ (configurations uniform for the invariant measure,
velocities Gaussian with a chosen speed scale), rolls every controller out on the same plant and
reference with the same integrator, and classifies each rollout at the horizon:

* ``converged``: configuration and velocity errors both below ``tol`` at ``t_final``;
* ``not_converged``: finite, but not within ``tol`` by the horizon;
* ``diverged``: finite with a velocity (or, on non-compact spaces, configuration) error above
  ``diverge`` (the controller drove the state off);
* ``nan``: the state became non-finite (a controller singularity, e.g. a chart's pole).

Nothing is saved along time (memory O(N)): each rollout carries its last time outside the
tolerance (its convergence time), its peak control effort, and its error at two late times
(``t_a = t_final / 2``, ``t_b = 3 t_final / 4``) from which a decay rate is estimated and compared
with the eigenvalues of the linearised error system at ``0_TQ``. States are processed in chunks
(cache-sized, with a progress bar).

Errors: on S^2 ``|q - q_d|`` and ``|q_dot - q_d_dot|``; on groups ``|log(g_d^-1 g)|`` and
``|xi - Ad_{e^-1} xi_d|`` (the same measure for every controller).
"""

from __future__ import annotations

import abc
import concurrent.futures
import dataclasses
import functools
import json
import math
import os
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from homtrack import baselines, lifts
from homtrack.aerial import AerialRobot
from homtrack.control.sphere import tracking_force as corollary1
from homtrack.integrators import RK4, project_sphere_state, rk_step
from homtrack.lie.control import errors as group_errors
from homtrack.lie.control import tracking_torque as corollary2
from homtrack.lie.groups import SO3, LieGroup
from homtrack.lie.plant import rkmk_step
from homtrack.lie.references import FlippingHelix, TumblingAttitude
from homtrack.lie.simulate import EulerPoincare, Plant
from homtrack.navigation import ProductSum, QuadraticRn, SO3Trace
from homtrack.plants.sphere import acceleration as sphere_acceleration
from homtrack.references import FigureEight
from homtrack.simulate import _Progress, lift_table, stage_row, stage_times
from homtrack.spaces.sphere import random_states
from homtrack.typing import Array

OUTCOMES = ("converged", "not_converged", "diverged", "nan")


@dataclasses.dataclass(frozen=True)
class Settings:
    """Horizon ``t_final`` (s), RK4 step ``dt`` (s), tolerance ``tol`` on both errors, the
    divergence threshold ``diverge``, and the number of states per compiled chunk."""

    t_final: float = 15.0
    dt: float = 1e-2
    tol: float = 1e-6
    diverge: float = 1e4
    chunk: int = 1024

    def __post_init__(self) -> None:
        for name in ("t_final", "dt", "tol", "diverge"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")
        steps = self.t_final / self.dt
        if abs(steps - round(steps)) > 1e-9 * steps:
            raise ValueError(f"t_final must be an integer multiple of dt, got t_final / dt = {steps}")
        if self.chunk < 1:
            raise ValueError(f"chunk must be >= 1, got {self.chunk}")

    @property
    def num_steps(self) -> int:
        return int(round(self.t_final / self.dt))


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
    def _run(self, controller: str, settings: Settings, state: tuple[Any, Array]) -> dict[str, Array]:
        """Jitted rollout of one chunk; returns per-state metrics (see :func:`_metrics_scan`)."""

    def run(self, controller: str, settings: Settings, state: tuple[Any, Array]) -> dict[str, np.ndarray]:
        if controller not in self.controllers:
            raise ValueError(f"controller must be one of {sorted(self.controllers)} for {self.name}, got {controller!r}")
        return {k: np.asarray(v) for k, v in self._run(controller, settings, state).items()}


RATE_BAND = (1e-2, 1e-5)  # the decay rate is measured while hypot(err, verr) falls through this band


def _track(carry_metrics, t, err, verr, effort, settings: Settings):
    """Update the per-state metrics with the errors at time ``t``."""
    last_bad, peak, t_hi, t_lo = carry_metrics
    bad = ~((err < settings.tol) & (verr < settings.tol))
    last_bad = jnp.where(bad, t, last_bad)
    peak = jnp.maximum(peak, jnp.where(jnp.isfinite(effort), effort, jnp.inf))
    z = jnp.hypot(err, verr)
    z = jnp.where(jnp.isfinite(z), z, jnp.inf)
    t_hi = jnp.where(z > RATE_BAND[0], t, t_hi)
    t_lo = jnp.where(z > RATE_BAND[1], t, t_lo)
    return last_bad, peak, t_hi, t_lo


def _scan_with_metrics(step, state, errors, settings: Settings, xs):
    """Run ``step((*state, metrics), x)`` over ``xs`` (one entry per step) from
    ``state = (.., config, velocity)``, the metrics starting from the errors at t = 0; return
    the per-state metrics at the horizon."""
    err0, verr0 = errors(0.0, *state[-2:])
    zeros = jnp.zeros_like(err0)
    metrics = _track((zeros, zeros, zeros, zeros), 0.0, err0, verr0, zeros, settings)
    final, _ = jax.lax.scan(step, (*state, metrics), xs)
    err, verr = errors(settings.num_steps * settings.dt, *final[-3:-1])
    return _metrics_out(final[-1], err, verr) | {"initial_error": err0}


def _metrics_out(metrics, err, verr):
    last_bad, peak, t_hi, t_lo = metrics
    return {"final_error": err, "final_velocity_error": verr, "time_to_converge": last_bad,
            "peak_effort": peak, "t_band_enter": t_hi, "t_band_exit": t_lo}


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

    def _run(self, controller, settings, state):
        R0 = lifts.default_initial(self.reference(jnp.asarray(0.0))[0])
        return _sphere_run(self, controller, settings, R0, *state)


def _per_state_scan(step_one, table, state, errors_one, settings: Settings):
    """:func:`_scan_with_metrics` for a step written for one state, ``step_one(ctx, t, y, metrics)``
    with ``ctx`` the table's row for the step (shared); states are stored with the state axis
    last inside the scan (structure-of-arrays: the vmapped arithmetic runs on contiguous lanes)."""
    step = jax.vmap(step_one, in_axes=(None, None, -1, 0), out_axes=(-1, 0))
    errors = jax.vmap(errors_one, in_axes=(None, -1, -1))

    def body(c, xs):
        k, ctx = xs
        y, metrics = step(ctx, k * settings.dt, c[:-1], c[-1])
        return (*y, metrics), None

    soa = jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, 0, -1), state)
    ks = jnp.arange(settings.num_steps)
    return _scan_with_metrics(body, soa, errors, settings, xs=(ks, table))


@functools.partial(jax.jit, static_argnames=("system", "controller", "settings"))
def _sphere_run(system: SphereSystem, controller, settings: Settings, R0, q0, qdot0):
    ref, m, dt = system.reference, system.mass, settings.dt
    force = system._force(controller)
    # The lift and the reference at every stage time, once per chunk: ~5 us per step.
    lift, _ = lift_table(ref, R0, jnp.asarray(0.0), jnp.asarray(dt), settings.num_steps)
    table = (lift, jax.vmap(jax.vmap(ref))(stage_times(jnp.asarray(0.0), jnp.asarray(dt), settings.num_steps)))

    def field(ctx, y):
        q, qdot = y
        return qdot, sphere_acceleration(q, qdot, force(q, qdot, *ctx), m)

    def errors(t, q, qdot):
        q_d, qd_dot, _ = ref(t)
        return jnp.linalg.norm(q - q_d, axis=-1), jnp.linalg.norm(qdot - qd_dot, axis=-1)

    def step_one(ctx, t, y, metrics):
        context = functools.partial(stage_row, ctx)
        effort = jnp.linalg.norm(force(*y, *context(0.0)), axis=-1)
        q, qdot = project_sphere_state(rk_step(RK4, field, context, y, dt))
        _, (q_d, qd_dot, _) = context(1.0)
        err, verr = jnp.linalg.norm(q - q_d, axis=-1), jnp.linalg.norm(qdot - qd_dot, axis=-1)
        return (q, qdot), _track(metrics, t + dt, err, verr, effort, settings)

    return _per_state_scan(step_one, table, (q0, qdot0), errors, settings)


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
    the body inertia. The baselines replace the attitude part with the same linearisation:
    Lee's scalar ``kR`` is the mean stiffness eigenvalue of ``P`` and ``kW`` the mean of ``D``;
    Maithripala's unit-metric error system is scaled by the mean inertia; the Euler-angle PD uses
    ``J^-1`` times the stiffness and damping. The position part (aerial) is the same for all.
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

    def _torque(self, controller):
        group, nav = self.group, self.nav
        I, D = jnp.asarray(self.inertia), jnp.asarray(self.damping)
        J = jnp.diag(jnp.asarray(self.J))
        H = np.sum(self.K) * np.eye(3) - np.diag(self.K)  # SO3Trace(K).stiffness(), in numpy
        K, Da = jnp.asarray(np.diag(self.K)), jnp.asarray(np.diag(self.D))

        def paper(g, xi, ref):
            return corollary2(group, g, xi, *ref, I, D, nav)

        if controller == "homtrack":
            return paper
        attitude = {
            "lee": lambda R, W, r: baselines.lee_so3(R, W, r, J, float(np.mean(np.linalg.eigvalsh(H))), float(np.mean(self.D))),
            "maithripala": lambda R, W, r: baselines.maithripala_so3(R, W, r, J, K / np.mean(self.J), Da / np.mean(self.J)),
            "euler_angles": lambda R, W, r: baselines.euler_angles_so3(
                R, W, r, J, jnp.asarray(np.linalg.solve(np.diag(self.J), H)), jnp.asarray(np.diag(np.asarray(self.D) / np.asarray(self.J)))),
        }[controller]
        if not self.aerial:
            return attitude

        def combined(g, xi, ref):
            g_d, xi_d, xi_d_dot = ref
            att_ref = (g_d[1], xi_d[3:], xi_d_dot[3:])
            return jnp.concatenate([paper(g, xi, ref)[:3], attitude(g[1], xi[3:], att_ref)])

        return combined

    def _run(self, controller, settings, state):
        return _group_run(self, controller, settings, *state)


@functools.partial(jax.jit, static_argnames=("system", "controller", "settings"))
def _group_run(system: GroupSystem, controller, settings: Settings, g0, xi0):
    group, ref, plant = system.group, system.reference, system.plant
    dt = settings.dt
    torque = system._torque(controller)
    table = jax.vmap(jax.vmap(ref))(stage_times(jnp.asarray(0.0), jnp.asarray(dt), settings.num_steps))

    def field(ctx, g, xi):
        return plant.acceleration(g, xi, torque(g, xi, ctx))

    def errors_at(ref_t, g, xi):
        g_d, xi_d, _ = ref_t
        e, xi_e = group_errors(group, g, xi, g_d, xi_d)
        return jnp.linalg.norm(group.log(e), axis=-1), jnp.linalg.norm(xi_e, axis=-1)

    def step_one(ctx, t, y, metrics):
        context = functools.partial(stage_row, ctx)
        g, xi = y
        effort = jnp.linalg.norm(torque(g, xi, context(0.0)), axis=-1)
        g, xi = rkmk_step(RK4, group, field, context, g, xi, dt)
        err, verr = errors_at(context(1.0), g, xi)
        if system.aerial:  # off to infinity in R^3 counts as divergence, like a runaway speed
            verr = jnp.maximum(verr, jnp.where(err > settings.diverge, err, 0.0))
        return (g, xi), _track(metrics, t + dt, err, verr, effort, settings)

    def errors(t, g, xi):
        return errors_at(ref(t), g, xi)

    return _per_state_scan(step_one, table, (g0, xi0), errors, settings)


SYSTEMS: dict[str, Callable[[], System]] = {
    "sphere": SphereSystem,
    "so3": GroupSystem,
    "aerial": functools.partial(GroupSystem, aerial=True),
}


# --- studies ----------------------------------------------------------------------------------------
def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Exact two-sided binomial confidence interval for ``k`` successes in ``n`` trials."""
    from scipy.stats import beta

    if not 0 <= k <= n or n < 1:
        raise ValueError(f"need 0 <= k <= n and n >= 1, got k={k}, n={n}")
    a = 1.0 - confidence
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def classify(metrics: dict[str, np.ndarray], settings: Settings) -> np.ndarray:
    """Outcome index into :data:`OUTCOMES` for each state."""
    err, verr = metrics["final_error"], metrics["final_velocity_error"]
    finite = np.isfinite(err) & np.isfinite(verr) & np.isfinite(metrics["peak_effort"])
    conv = finite & (err < settings.tol) & (verr < settings.tol)
    div = finite & ~conv & (verr > settings.diverge)
    return np.where(~finite, 3, np.where(conv, 0, np.where(div, 2, 1)))


def decay_rate(metrics: dict[str, np.ndarray], settings: Settings) -> np.ndarray:
    """Per-state exponential decay rate of ``z = hypot(err, verr)``: ``log(hi / lo) / (t_lo - t_hi)``
    with ``t_hi, t_lo`` the last times ``z`` exceeded :data:`RATE_BAND` ``(hi, lo)`` (an envelope
    estimate, insensitive to oscillation); NaN where ``z`` did not fall through the band."""
    t_hi, t_lo = metrics["t_band_enter"], metrics["t_band_exit"]
    ok = (t_lo > t_hi) & (t_lo < settings.t_final - settings.dt / 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        rate = math.log(RATE_BAND[0] / RATE_BAND[1]) / (t_lo - t_hi)
    return np.where(ok, rate, np.nan)


def run_cell(system: System, controller: str, settings: Settings, state, *, progress: bool = True,
             label: str = "") -> dict[str, np.ndarray]:
    """All metrics for ``state`` (N states) under ``controller``, in chunks of ``settings.chunk``."""
    g, xi = state
    n = xi.shape[0]
    bar = _Progress(n, label or controller) if progress and n > settings.chunk else None
    chunks = []
    for start in range(0, n, settings.chunk):
        sl = slice(start, min(n, start + settings.chunk))
        chunk_state = (jax.tree_util.tree_map(lambda a: a[sl], g), xi[sl])
        # A fixed chunk shape compiles once: pad the last chunk by repeating its first state.
        m = sl.stop - sl.start
        if 0 < m < settings.chunk and n > settings.chunk:
            pad = lambda a: jnp.concatenate([a, jnp.repeat(a[:1], settings.chunk - m, 0)])  # noqa: E731
            chunk_state = jax.tree_util.tree_map(pad, chunk_state)
        chunks.append((chunk_state, m))
    # The first chunk compiles; the rest run on one thread per CPU (XLA runs each call on its
    # calling thread), in order.
    pieces = [system.run(controller, settings, chunks[0][0])]
    if bar is not None:
        bar.update(chunks[0][1])
    with concurrent.futures.ThreadPoolExecutor(os.cpu_count() or 1) as pool:
        done = chunks[0][1]
        for out, (_, m) in zip(pool.map(lambda c: system.run(controller, settings, c[0]), chunks[1:]), chunks[1:]):
            pieces.append(out)
            done += m
            if bar is not None:
                bar.update(done)
    return {k: np.concatenate([p[k][:m] for p, (_, m) in zip(pieces, chunks)]) for k in pieces[0]}


def summarise(metrics: dict[str, np.ndarray], settings: Settings) -> dict:
    outcome = classify(metrics, settings)
    n = outcome.size
    k = int((outcome == 0).sum())
    lo, hi = clopper_pearson(k, n)
    conv_t = metrics["time_to_converge"][outcome == 0]
    rate = decay_rate(metrics, settings)
    q = lambda x, p: float(np.quantile(x, p)) if x.size else float("nan")  # noqa: E731
    return {
        "n": n,
        "counts": {name: int((outcome == i).sum()) for i, name in enumerate(OUTCOMES)},
        "fraction_converged": k / n,
        "ci95": [lo, hi],
        "time_to_converge_s": {"median": q(conv_t, 0.5), "p95": q(conv_t, 0.95), "max": q(conv_t, 1.0)},
        "peak_effort": {"median": q(metrics["peak_effort"][np.isfinite(metrics["peak_effort"])], 0.5),
                        "max": float(np.nanmax(np.where(np.isfinite(metrics["peak_effort"]), metrics["peak_effort"], np.nan)))
                        if np.isfinite(metrics["peak_effort"]).any() else float("nan")},
        "decay_rate_median": float(np.nanmedian(rate)) if np.isfinite(rate).any() else float("nan"),
        "decay_rate_states": int(np.isfinite(rate).sum()),
    }


def _state_to_json(state, idx) -> dict:
    g, xi = state
    return {"g": jax.tree_util.tree_map(lambda a: np.asarray(a)[idx].tolist(), g), "xi": np.asarray(xi)[idx].tolist()}


def _state_from_json(d: dict, system: System):
    g = d["g"]
    g = tuple(jnp.asarray(x) for x in g) if isinstance(system, GroupSystem) and system.aerial else jnp.asarray(g)
    return g, jnp.asarray(d["xi"])


def study(system_name: str, *, controllers: tuple[str, ...] | None = None, speeds: tuple[float, ...] = (1.0, 10.0),
          num: int = 10_000, seed: int = 0, settings: Settings = Settings(), out: str | None = None,
          progress: bool = True, keep_worst: int = 8) -> dict:
    """Run every controller at every speed scale on the same seeded states; return the summary.

    With ``out``, writes ``report.json`` (every number), ``report.md`` (the table and figures),
    figures, and ``replay_<controller>_v<speed>.json`` holding the worst initial states (those that
    failed, else the slowest to converge) for :func:`replay`.
    """
    if system_name not in SYSTEMS:
        raise ValueError(f"system must be one of {sorted(SYSTEMS)}, got {system_name!r}")
    system = SYSTEMS[system_name]()
    controllers = tuple(controllers or system.controllers)
    unknown = [c for c in controllers if c not in system.controllers]
    if unknown:
        raise ValueError(f"controllers must be among {sorted(system.controllers)} for {system_name}, got {unknown}")
    if num < 1:
        raise ValueError(f"num must be >= 1, got {num}")
    if not speeds or any(not (math.isfinite(s) and s >= 0) for s in speeds):
        raise ValueError(f"speeds must be finite and >= 0, got {speeds}")
    eig = system.linearised_eigenvalues()
    result = {
        "system": system_name, "num": num, "seed": seed, "speeds": list(speeds), "controllers": list(controllers),
        "descriptions": {c: system.controllers[c] for c in controllers},
        "settings": dataclasses.asdict(settings), "outcomes": list(OUTCOMES),
        "linearised_eigenvalues": [[float(z.real), float(z.imag)] for z in eig],
        "predicted_decay_rate": float(-np.max(eig.real)), "cells": {},
    }
    raw = {}
    outdir = None
    if out is not None:
        outdir = Path(out)
        outdir.mkdir(parents=True, exist_ok=True)
    for si, speed in enumerate(speeds):
        state = system.sample(jax.random.fold_in(jax.random.key(seed), si), num, speed)
        for c in controllers:
            metrics = run_cell(system, c, settings, state, progress=progress, label=f"{system_name} {c} v={speed:g}")
            cell = summarise(metrics, settings)
            outcome = classify(metrics, settings)
            failed = np.flatnonzero(outcome != 0)
            order = failed if failed.size else np.argsort(-metrics["time_to_converge"])
            worst = np.asarray(order[:keep_worst])
            cell["worst_indices"] = worst.tolist()
            key = f"{c}@{speed:g}"
            result["cells"][key] = cell
            raw[key] = (state, metrics, outcome)
            if outdir is not None:
                replay_file = outdir / f"replay_{c}_v{speed:g}.json"
                replay_file.write_text(json.dumps({
                    "system": system_name, "controller": c, "speed": speed, "seed": seed, "indices": worst.tolist(),
                    "settings": dataclasses.asdict(settings), "states": _state_to_json(state, worst),
                }))
                cell["replay"] = replay_file.name  # next to report.json
    if outdir is not None:
        from homtrack import plot

        figures = plot.verify_figures(result, raw, outdir)
        result["figures"] = figures
        (outdir / "report.json").write_text(json.dumps(result, indent=2))
        (outdir / "report.md").write_text(markdown_report(result))
    return result


def markdown_table(result: dict) -> str:
    lines = ["| controller | speed std | converged | 95% CI (Clopper-Pearson) | not conv. | diverged | NaN | "
             "median / max t_conv (s) | median / max effort | decay rate |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for c in result["controllers"]:
        for s in result["speeds"]:
            cell = result["cells"][f"{c}@{s:g}"]
            k = cell["counts"]
            lo, hi = cell["ci95"]
            t = cell["time_to_converge_s"]
            e = cell["peak_effort"]
            lines.append(
                f"| {c} | {s:g} | {k['converged']}/{cell['n']} ({100 * cell['fraction_converged']:.3f}%) | "
                f"[{100 * lo:.3f}%, {100 * hi:.3f}%] | {k['not_converged']} | {k['diverged']} | {k['nan']} | "
                f"{t['median']:.2f} / {t['max']:.2f} | {e['median']:.3g} / {e['max']:.3g} | {cell['decay_rate_median']:.3f} |"
            )
    return "\n".join(lines)


def markdown_report(result: dict) -> str:
    s = result["settings"]
    eig = ", ".join(f"{re:.3f}{im:+.3f}j" for re, im in result["linearised_eigenvalues"])
    parts = [
        f"# Verification study: {result['system']}",
        "",
        f"{result['num']} initial states per cell (seed {result['seed']}; configurations uniform, velocity "
        f"components N(0, speed^2)); RK4, dt = {s['dt']} s, horizon {s['t_final']} s; converged = both errors "
        f"< {s['tol']:g} at the horizon; diverged = velocity error > {s['diverge']:g}; NaN = the state became non-finite.",
        "",
        "Controllers:",
        *[f"- `{c}`: {d}" for c, d in result["descriptions"].items()],
        "",
        markdown_table(result),
        "",
        f"Linearised error system of the paper's controller at 0_TQ: eigenvalues {eig}; predicted decay rate "
        f"{result['predicted_decay_rate']:.3f} 1/s (the slowest mode), against the measured median rate in the table "
        f"(envelope of hypot(err, verr) from 1e-2 to 1e-5).",
        "",
        "Worst initial states of each cell are saved for replay: `homtrack verify --replay <file>`.",
        "",
    ]
    for title, path in result.get("figures", {}).items():
        parts += [f"![{title}]({Path(path).name})", ""]
    return "\n".join(parts)


def replay(path: str, controllers: tuple[str, ...] | None = None, progress: bool = False) -> dict:
    """Re-run the states saved by :func:`study` under ``controllers`` (default: the one that
    produced the file, and the paper's); return ``{controller: {"outcomes": [...], ...}}``."""
    d = json.loads(open(path).read())
    system = SYSTEMS[d["system"]]()
    settings = Settings(**d["settings"])
    state = _state_from_json(d["states"], system)
    out = {}
    for c in controllers or tuple(dict.fromkeys((d["controller"], "homtrack"))):
        m = run_cell(system, c, settings, state, progress=progress)
        out[c] = {"outcomes": [OUTCOMES[i] for i in classify(m, settings)],
                  "final_error": m["final_error"].tolist(), "time_to_converge": m["time_to_converge"].tolist()}
    return out
