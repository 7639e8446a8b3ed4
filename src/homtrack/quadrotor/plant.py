"""The quadrotor itself: its parameters, rotor allocation and mixer, and its rigid-body dynamics
on ``GROUP = R^3 x SO(3)`` (the equations of motion in :mod:`homtrack.quadrotor`'s notes)."""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from homtrack.core import validation as check
from homtrack.core.shapes import Array
from homtrack.lie.groups import SO3, Product, Rn

GROUP = Product(Rn(3), SO3())
E3 = (0.0, 0.0, 1.0)


MIXERS = ("torque_first", "tilt_first")
"""What :meth:`Quadrotor.mix` keeps first when the rotors cannot realise the wrench."""


@dataclasses.dataclass(frozen=True)
class Quadrotor:
    """A quadrotor's physical parameters (SI units). Defaults: the AscTec Hummingbird as rotorpy
    3.0 parameterises it (``hummingbird_params``): 0.5 kg, arms 0.17 m at 45 degrees (X layout).

    ``rotors``: body-frame rotor positions ``(4, 3)`` (m); ``directions``: each rotor's spin sign
    (its drag torque about ``b3`` is ``direction k_m w^2``); ``k_eta`` (N / (rad/s)^2) thrust and
    ``k_m`` (N m / (rad/s)^2) drag-torque coefficients; ``speed_limits`` (rad/s); ``mixer``: what
    :meth:`mix` keeps first when the rotors saturate (:data:`MIXERS`).
    """

    mass: float = 0.5
    J: tuple[float, float, float] = (3.65e-3, 3.68e-3, 7.03e-3)
    rotors: tuple[tuple[float, float, float], ...] = tuple(
        (0.17 * sx / math.sqrt(2), 0.17 * sy / math.sqrt(2), 0.0) for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1)))
    directions: tuple[float, float, float, float] = (1.0, -1.0, 1.0, -1.0)
    k_eta: float = 5.57e-6
    k_m: float = 1.36e-7
    speed_limits: tuple[float, float] = (0.0, 1500.0)
    gravity: float = 9.81
    mixer: str = "torque_first"

    def __post_init__(self) -> None:
        check.positive("mass", self.mass)
        object.__setattr__(self, "J", check.principal_moments("J", self.J))
        r = np.asarray(self.rotors, dtype=float)
        if r.shape != (4, 3) or not np.all(np.isfinite(r)):
            raise ValueError(f"rotors must be 4 finite body-frame positions (4, 3), got shape {r.shape}")
        if not (self.k_eta > 0 and self.k_m > 0):
            raise ValueError(f"k_eta and k_m must be > 0, got {self.k_eta}, {self.k_m}")
        if self.mixer not in MIXERS:
            raise ValueError(f"mixer must be one of {MIXERS}, got {self.mixer!r}")
        lo, hi = self.speed_limits
        if not (0 <= lo < hi and np.isfinite(hi)):
            raise ValueError(f"speed_limits must be 0 <= min < max < inf (rad/s), got {self.speed_limits}")
        if abs(np.linalg.det(self.allocation())) < 1e-12:
            raise ValueError("rotors and directions give a singular allocation: (f, M) cannot be reached")
        if self.max_thrust <= self.mass * self.gravity:
            hover = float(np.sqrt(self.mass * self.gravity / (4 * self.k_eta)))
            raise ValueError(f"the rotors' maximum thrust {self.max_thrust:.3g} N (4 k_eta speed_limits[1]^2, "
                             f"speed_limits[1] = {hi:g} rad/s) cannot lift the weight {self.mass * self.gravity:.3g} N "
                             f"(mass * gravity): raise speed_limits[1] above the hover speed {hover:.4g} rad/s, or lower mass")

    def allocation(self) -> np.ndarray:
        """``A (4, 4)`` with ``(f, M_x, M_y, M_z) = A T``: thrust along ``b3``, and torques
        ``r_i x (T_i e3)`` plus the drag torque ``direction_i (k_m / k_eta) T_i e3``."""
        r = np.asarray(self.rotors, dtype=float)
        return np.stack([np.ones(4), r[:, 1], -r[:, 0], np.asarray(self.directions) * self.k_m / self.k_eta])

    @property
    def thrust_limits(self) -> tuple[float, float]:
        """Per-rotor thrust range ``(T_min, T_max)`` (N)."""
        lo, hi = self.speed_limits
        return self.k_eta * lo**2, self.k_eta * hi**2

    @property
    def max_thrust(self) -> float:
        return 4.0 * self.thrust_limits[1]

    def mix(self, f: Array, M: Array) -> Array:
        """Rotor thrust commands ``(4,)`` (N) for the wrench ``(f, M)``: ``A^-1 (f, M)`` exactly
        whenever that is within the rotors' range, else what :attr:`mixer` keeps first.

        * ``"torque_first"`` (PX4's "airmode"): the torque's rotor thrusts ``A^-1 (0, M)`` are
          scaled down only if their spread exceeds the rotors' range, and the collective thrust
          is the one closest to ``f`` that keeps every rotor within its limits. Without this, a
          commanded ``f <= 0`` (upside down: ``F_d . b3 < 0``) clips every rotor to zero and
          leaves no torque to turn over with.
        * ``"tilt_first"``: roll and pitch first (the thrust direction's torque, scaled down only
          if it alone does not fit), the collective thrust next (closest to ``f``), and of the yaw
          torque whatever still fits: yaw is given up first, as PX4's sequential
          desaturation does."""
        lo, hi = self.thrust_limits
        return mix_thrusts(np.linalg.inv(self.allocation()), lo, hi, f, M, self.mixer)

    def acceleration(self, g, xi: Array, T: Array, *, mass: Array | None = None, J: Array | None = None,
                     disturbance: Array | None = None) -> Array:
        """``(x_ddot, Omega_dot)`` as ``(6,)`` for one state under rotor thrust commands ``T (4,)``,
        which the rotors realise up to their limits (clipped).

        ``mass`` (kg) and ``J (3,)`` (kg m^2) replace the vehicle's (a plant that differs from the
        controller's model); ``disturbance (6,)`` adds a world force (N) and a body torque (N m)."""
        _, R = g
        lo, hi = self.thrust_limits
        W = jnp.asarray(self.allocation()) @ jnp.clip(T, lo, hi)
        m = self.mass if mass is None else mass
        J = jnp.asarray(self.J) if J is None else J
        if disturbance is not None:
            W = W + jnp.concatenate([jnp.zeros(1), disturbance[3:]])
        Om = xi[3:]
        acc = W[0] / m * R[:, 2] - self.gravity * jnp.asarray(E3)
        if disturbance is not None:
            acc = acc + disturbance[:3] / m
        return jnp.concatenate([acc, (W[1:] - jnp.cross(Om, J * Om)) / J])


def mix_thrusts(Ainv: np.ndarray, lo: Array, hi: Array, f: Array, M: Array, mixer: str) -> Array:
    """Thrust commands ``(n,)`` (N) for the wrench ``(f, M)`` through a right inverse ``Ainv (n, 4)``
    of the allocation (``A Ainv = I``, or ``Ainv[:, 3] = 0`` where yaw cannot be commanded on its
    own), each thrust within ``[lo, hi]`` (scalars or ``(n,)``), by ``mixer``
    (:meth:`Quadrotor.mix` describes the two). ``Ainv[:, 0]``, the thrusts of one newton of
    collective thrust, must be positive."""
    Ainv = jnp.asarray(Ainv)
    d = Ainv[:, 0]
    width = jnp.min((hi - lo) / d)
    tilt = (Ainv[:, 1:] @ M) / d if mixer == "torque_first" else (Ainv[:, 1:3] @ M[:2]) / d
    spread = jnp.max(tilt) - jnp.min(tilt)
    s = jnp.where(spread > width, width / jnp.where(spread > 0, spread, 1.0), 1.0)
    c_lo, c_hi = jnp.max(lo / d - s * tilt), jnp.min(hi / d - s * tilt)
    c = jnp.clip(f, c_lo, jnp.maximum(c_lo, c_hi))
    base = c + s * tilt
    if mixer == "torque_first":
        return d * base  # A^-1 (f, M) to round-off when feasible: s = 1 and c = f there
    # the largest share k of the yaw torque that keeps every rotor within its limits
    yaw = Ainv[:, 3] * M[2] / d
    room = jnp.where(yaw > 0, (hi / d - base) / jnp.where(yaw > 0, yaw, 1.0),
                     jnp.where(yaw < 0, (lo / d - base) / jnp.where(yaw < 0, yaw, 1.0), jnp.inf))
    k = jnp.clip(jnp.min(room), 0.0, 1.0)
    exact = Ainv @ jnp.concatenate([jnp.reshape(f, (1,)), M])
    # a feasible command is realised as it is: without yaw the collective could have been
    # clipped where only the yaw torque's share made the command fit
    return jnp.where(jnp.all((exact >= lo) & (exact <= hi)), exact, d * (base + k * yaw))


def apply_inertia(J: Array, w: Array) -> Array:
    """``J w`` for an inertia given as principal moments ``(3,)`` or as a full ``(3, 3)`` matrix."""
    J = jnp.asarray(J)
    return J @ w if J.ndim == 2 else J * w


def hummingbird() -> Quadrotor:
    """The default :class:`Quadrotor` (AscTec Hummingbird, rotorpy 3.0's parameters)."""
    return Quadrotor()


CRAZYFLIE_MOTOR_LAG = 0.072
"""The Crazyflie's motor time constant (s), rotorpy 3.0's ``tau_m`` (the study's ``--motor-lag``)."""


def crazyflie(mixer: str = "tilt_first") -> Quadrotor:
    """The Bitcraze Crazyflie 2 as rotorpy 3.0 parameterises it (``crazyflie_params``): 30 g,
    rotors at (+-0.0304, +-0.0304) m, 0-2500 rad/s, so 0.144 N a rotor (thrust-to-weight 1.96);
    its motor lag is :data:`CRAZYFLIE_MOTOR_LAG`. ``mixer`` as :class:`Quadrotor`'s.

    One change: rotorpy's ``Izz = 2.89e-5`` exceeds ``Ixx + Iyy = 2.86e-5``, which no rigid body
    does (homtrack refuses it), so ``Izz`` is that sum, the flat plate's limit (1% less)."""
    a = 0.03040559
    return Quadrotor(mass=0.03, J=(1.43e-5, 1.43e-5, 2.86e-5),
                     rotors=tuple((a * sx, a * sy, 0.0) for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1))),
                     directions=(1.0, -1.0, 1.0, -1.0), k_eta=2.3e-8, k_m=7.8e-10, speed_limits=(0.0, 2500.0),
                     mixer=mixer)
