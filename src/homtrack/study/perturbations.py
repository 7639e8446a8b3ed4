"""What a real loop does to the paper's continuous-time, exact-model guarantee, applied
identically to every controller of a study's cell (the same seeded draws for each).

* ``control_rate`` (Hz): the controller is sampled and its output held (a zero-order hold); the
  plant is integrated at the study's ``dt``, which must divide the period.
* ``delay`` (s): the controller sees the measurement taken ``delay`` seconds before (a whole
  number of control periods), against the reference at the present time (it knows the clock).
  Before ``t = 0`` the measurements are the initial state.
* ``mismatch``: the plant's mass and principal moments of inertia are the model's times factors
  drawn per state, independently, uniform in ``[1 - mismatch, 1 + mismatch]``; the moments are
  redrawn until they make a rigid body (``J_i < J_j + J_k``). The controller keeps the model.
* ``saturation``: the actuators' outputs are clipped at this level, per channel (a body force or
  torque component: the aerial robot's body wrench, the rigid body's torque), or by their norm
  with ``saturation_norm`` (on S^n, where the force is an ambient vector, always by its norm).
* ``noise``: each measurement is perturbed: the configuration by a random step of standard
  deviation ``noise`` per tangent coordinate (rad, or the length unit), re-projected onto the
  manifold (``q -> (q + n) / |q + n|`` with ``n`` tangent; ``g -> g exp(n)``), the velocity by
  i.i.d. ``N(0, noise^2)`` per coordinate (rad/s, m/s).
* ``disturbance``: a constant force or torque of this size, unknown to the controller, in a
  direction drawn per state.
* ``motor_lag`` (s): rotors reach their commanded thrust as a first-order lag of this time
  constant, ``T_dot = (T_cmd - T) / motor_lag``, integrated with the plant from hover thrust
  (systems with rotors only: the quadrotor).

A delay or noise with no ``control_rate`` samples the controller once per plant step (a hold of
one step ``dt``), since a measurement exists only at the steps.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core.shapes import Array

MAX_REDRAWS = 200  # mismatch draws that break the triangle inequality are redrawn at most this often


@dataclasses.dataclass(frozen=True)
class Perturbations:
    """The perturbations of a study (module notes); the defaults perturb nothing."""

    control_rate: float | None = None
    delay: float = 0.0
    mismatch: float = 0.0
    saturation: float | None = None
    saturation_norm: bool = False
    noise: float = 0.0
    disturbance: float = 0.0
    motor_lag: float = 0.0

    def __post_init__(self) -> None:
        for name in ("control_rate", "saturation"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0 (or None), got {v}")
        for name in ("delay", "noise", "disturbance", "motor_lag"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        if not (math.isfinite(self.mismatch) and 0 <= self.mismatch < 1):
            raise ValueError(f"mismatch must be in [0, 1) (a fraction of the model's mass and inertia), got {self.mismatch}")

    @property
    def active(self) -> bool:
        return self != Perturbations()

    @property
    def sampled(self) -> bool:
        """Whether the controller runs on samples (held between them) rather than continuously."""
        return self.control_rate is not None or self.delay > 0 or self.noise > 0

    def hold_steps(self, dt: float) -> int | None:
        """Plant steps per control sample, or ``None`` for the continuous-time controller."""
        if not self.sampled:
            return None
        if self.control_rate is None:
            steps = 1
        else:
            ratio = 1.0 / (self.control_rate * dt)
            if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
                raise ValueError(f"dt must divide the control period 1 / control_rate = {1.0 / self.control_rate:g} s, "
                                 f"got dt = {dt:g} s")
            steps = int(round(ratio))
        period = steps * dt
        samples = self.delay / period
        if abs(samples - round(samples)) > 1e-9 * max(samples, 1.0):
            what = "control period" if self.control_rate is not None else "plant step dt"
            raise ValueError(f"delay must be a whole number of the {what} ({period:g} s), got delay = {self.delay:g} s")
        return steps

    def delay_samples(self, dt: float) -> int:
        """The delay in control samples."""
        steps = self.hold_steps(dt)
        return 0 if steps is None else int(round(self.delay / (steps * dt)))

    def loop(self, dt: float) -> "Loop":
        """What a compiled rollout at plant step ``dt`` sees of these perturbations (:class:`Loop`)."""
        hold = self.hold_steps(dt)
        return Loop(sampled=hold is not None, lag=self.delay_samples(dt), noisy=self.noise > 0,
                    clipped=self.saturation is not None, clip_norm=self.saturation_norm,
                    lagged=self.motor_lag > 0, hold=hold or 1, noise=float(self.noise),
                    saturation=float(self.saturation or 0.0), motor_lag=float(self.motor_lag))

    def disturbances(self, key: Array, num: int, dim: int) -> Array:
        """``(num, dim)`` constant disturbances of size ``disturbance`` in uniform directions."""
        d = jax.random.normal(key, (num, dim))
        return self.disturbance * d / jnp.linalg.norm(d, axis=-1, keepdims=True)

    def model_scales(self, key: Array, num: int, dim: int,
                     valid: Callable[[np.ndarray], np.ndarray] | None = None) -> np.ndarray:
        """``(num, dim)`` factors on the plant's mass and moments, uniform in ``[1 - mismatch, 1 +
        mismatch]``; rows for which ``valid(scales) -> (num,) bool`` is false are redrawn."""
        lo, hi = 1.0 - self.mismatch, 1.0 + self.mismatch
        scales = np.array(jax.random.uniform(key, (num, dim), minval=lo, maxval=hi))
        if valid is None:
            return scales
        for attempt in range(MAX_REDRAWS):
            bad = ~valid(scales)
            if not bad.any():
                return scales
            fresh = np.asarray(jax.random.uniform(jax.random.fold_in(key, attempt + 1), (num, dim), minval=lo, maxval=hi))
            scales[bad] = fresh[bad]
        raise ValueError(f"mismatch = {self.mismatch} leaves too few valid rigid bodies (triangle inequality) to draw")

    def draws(self, key: Array, num: int, system) -> dict[str, Array]:
        """Everything random a cell runs under, per state: ``disturbance (num, force_dim)``,
        ``model (num, model_dim)`` (the plant's factors), ``noise (num, 2)`` (a PRNG key each)."""
        kd, km, kn = jax.random.split(key, 3)
        model = (self.model_scales(km, num, system.model_dim, system.valid_model) if self.mismatch > 0
                 else np.ones((num, system.model_dim)))
        return {"disturbance": self.disturbances(kd, num, system.force_dim), "model": jnp.asarray(model),
                "noise": jax.random.key_data(jax.random.split(kn, num))}


@functools.partial(jax.tree_util.register_dataclass, data_fields=["hold", "noise", "saturation", "motor_lag"],
                   meta_fields=["sampled", "lag", "noisy", "clipped", "clip_norm", "lagged"])
@dataclasses.dataclass(frozen=True)
class Loop:
    """:class:`Perturbations` as a compiled rollout sees them (:meth:`Perturbations.loop`), a pytree.

    Its structure is static and decides the program: whether the controller is sampled, the delay
    line's length ``lag`` (samples), whether measurements are ``noisy``, whether outputs are
    ``clipped`` and by their norm (``clip_norm``), whether rotors lag (``lagged``). Its sizes are
    traced: the ``hold`` period (plant steps per sample), the ``noise`` level, the ``saturation``
    level and the ``motor_lag`` time constant. So cells that differ only
    in those sizes, or only in their draws (a mismatch, a disturbance), share one compiled program:
    a sweep of a noise or saturation level compiles once."""

    sampled: bool = False
    lag: int = 0
    noisy: bool = False
    clipped: bool = False
    clip_norm: bool = False
    lagged: bool = False
    hold: int = 1
    noise: float = 0.0
    saturation: float = 0.0
    motor_lag: float = 0.0

    def saturate(self, u: Array, *, norm: bool = False) -> tuple[Array, Array]:
        """``u (..., k)`` clipped, and whether the clip was active ``(...)``: per channel, or by
        its norm with ``norm`` or :attr:`clip_norm`."""
        if not self.clipped:
            return u, jnp.zeros(u.shape[:-1], dtype=bool)
        U = self.saturation
        if norm or self.clip_norm:
            size = jnp.linalg.norm(u, axis=-1, keepdims=True)
            scale = jnp.where(size > U, U / jnp.where(size > U, size, 1.0), 1.0)
            return u * scale, size[..., 0] > U
        return jnp.clip(u, -U, U), jnp.any(jnp.abs(u) > U, axis=-1)


def fingerprint(draws: dict[str, Array]) -> float:
    """One number that differs between different draws (equal draws give equal numbers)."""
    total = 0.0
    for name in sorted(draws):
        a = np.asarray(draws[name], dtype=float).reshape(len(draws[name]), -1)
        total += float(np.sum(a * np.arange(1, a.shape[0] + 1)[:, None] * np.arange(1, a.shape[1] + 1)))
    return total


def sampled_loop(loop: Loop, control: Callable, field: Callable, noisy: Callable):
    """The step's actuation and vector field for the perturbations' ``loop``.

    ``control(ctx, y) -> (u, saturated)`` evaluates the controller on a measurement ``y`` with the
    reference row ``ctx``; ``field(ctx, y, u) -> y_dot``; ``noisy(y, key) -> y`` a noisy
    measurement of the true state. Returns ``(init, actuate, vector_field)``:

    * ``init(y0, u0) -> memory``, the loop's memory (the held output, initially ``u0``, and the
      delay line, initially full of ``y0``);
    * ``actuate(k, ctx0, y, memory, key) -> (u, saturated, memory)`` at step ``k``;
    * ``vector_field(u) -> (ctx, y) -> y_dot``: with a continuous controller ``u`` is ignored and
      the controller is evaluated at every stage.
    """
    if not loop.sampled:
        return ((lambda y0, u0: ()), (lambda k, ctx0, y, memory, key: (*control(ctx0, y), memory)),
                (lambda u: lambda ctx, y: field(ctx, y, control(ctx, y)[0])))
    lag = loop.lag

    def init(y0, u0):
        line = jax.tree_util.tree_map(lambda a: jnp.repeat(a[None], lag, 0), y0) if lag else ()
        return u0, line

    def actuate(k, ctx0, y, memory, key):
        u_prev, line = memory

        def fresh():
            seen = noisy(y, jax.random.fold_in(key, k)) if loop.noisy else y
            if not lag:
                return (*control(ctx0, seen), line)
            oldest = jax.tree_util.tree_map(lambda a: a[0], line)
            shifted = jax.tree_util.tree_map(lambda a, s: jnp.concatenate([a[1:], s[None]]), line, seen)
            return (*control(ctx0, oldest), shifted)

        def held():
            return u_prev, jnp.zeros((), dtype=bool), line

        # k is shared by every state, so this is a real branch, not a select
        u, saturated, line = jax.lax.cond(k % loop.hold == 0, fresh, held)
        return u, saturated, (u, line)

    return init, actuate, (lambda u: lambda ctx, y: field(ctx, y, u))
