"""What a real loop does to the paper's continuous-time, exact-model guarantee, applied
identically to every controller of a study's cell.

* ``control_rate`` (Hz): the controller is sampled and its output held (a zero-order hold); the
  plant is integrated at the study's ``dt``, which must divide the period.
* ``saturation``: the actuators' outputs are clipped at this level, per channel (a body force or
  torque component: the aerial robot's body wrench, the rigid body's torque), or by their norm
  with ``saturation_norm`` (on S^n, where the force is an ambient vector, always by its norm).
* ``disturbance``: a constant force or torque of this size, unknown to the controller, in a
  direction drawn per state from the study's seed (the same for every controller).

The remaining perturbations of the robustness plan (delay, model mismatch, measurement noise)
are not here yet.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from homtrack.core.shapes import Array


@dataclasses.dataclass(frozen=True)
class Perturbations:
    """The perturbations of a study (module notes); the defaults perturb nothing."""

    control_rate: float | None = None
    saturation: float | None = None
    saturation_norm: bool = False
    disturbance: float = 0.0

    def __post_init__(self) -> None:
        for name in ("control_rate", "saturation"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0 (or None), got {v}")
        if not (math.isfinite(self.disturbance) and self.disturbance >= 0):
            raise ValueError(f"disturbance must be finite and >= 0, got {self.disturbance}")

    @property
    def active(self) -> bool:
        return self != Perturbations()

    def hold_steps(self, dt: float) -> int | None:
        """Plant steps per control period, or ``None`` for the continuous-time controller."""
        if self.control_rate is None:
            return None
        steps = 1.0 / (self.control_rate * dt)
        if abs(steps - round(steps)) > 1e-9 * steps or round(steps) < 1:
            raise ValueError(f"dt must divide the control period 1 / control_rate = {1.0 / self.control_rate:g} s, "
                             f"got dt = {dt:g} s")
        return int(round(steps))

    def saturate(self, u: Array, *, norm: bool = False) -> tuple[Array, Array]:
        """``u (..., k)`` clipped, and whether the clip was active ``(...)``."""
        if self.saturation is None:
            return u, jnp.zeros(u.shape[:-1], dtype=bool)
        U = self.saturation
        if norm or self.saturation_norm:
            size = jnp.linalg.norm(u, axis=-1, keepdims=True)
            scale = jnp.where(size > U, U / jnp.where(size > U, size, 1.0), 1.0)
            return u * scale, size[..., 0] > U
        return jnp.clip(u, -U, U), jnp.any(jnp.abs(u) > U, axis=-1)

    def disturbances(self, key: Array, num: int, dim: int) -> Array:
        """``(num, dim)`` constant disturbances of size ``disturbance`` in uniform directions."""
        d = jax.random.normal(key, (num, dim))
        return self.disturbance * d / jnp.linalg.norm(d, axis=-1, keepdims=True)
