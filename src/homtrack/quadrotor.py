"""The quadrotor: a cascade whose thrust-direction loop is Corollary 1 on S^2, beside Lee 2010.

A quadrotor is not fully actuated: its four rotors push along the body axis ``b3 = R e3``, so it
tracks a position by tilting. With ``z`` up and gravity ``-g0 e3``, rotor thrusts ``T (4,)`` (N),
mass ``m`` (kg) and body inertia ``J`` (kg m^2):

    m x_ddot = f b3 - m g0 e3,     J Omega_dot = M - Omega x J Omega,     R_dot = R hat(Omega),

with ``(f, M) = A T`` (:meth:`Quadrotor.allocation`), every ``T_i`` limited to
``[k_eta w_min^2, k_eta w_max^2]`` (rotor speeds in rad/s).

**Thrust direction on S^2** (derived here; checked in the tests). With ``omega = R Omega`` the
world angular velocity, ``b3_dot = omega x b3`` and

    b3_ddot = omega_dot x b3 + (omega . b3) omega_perp - |b3_dot|^2 b3,    omega_perp = omega - (omega . b3) b3.

So the thrust direction is the mechanical system ``b3_ddot = -|b3_dot|^2 b3 + u`` on (S^2, rho)
(unit mass) as soon as the torque makes ``omega_dot x b3 = u - (omega . b3) omega_perp``, i.e.
``omega_dot_perp = b3 x (u - (omega . b3) omega_perp)``: any tangent ``u`` is realised exactly,
and the component ``omega_dot . b3`` is left free. The cascade (:func:`cascade_wrench`) uses

1. the outer loop: ``F_d = m (-k_x e_x - k_v e_v + x_d_ddot + g0 e3)`` and ``f = F_d . b3``
   (Lee 2010's force), whose direction ``b3_c = F_d / |F_d|`` is a curve on S^2; its first two
   derivatives follow in closed form from the state and the reference's jerk and snap;
2. the inner loop: Corollary 1, eq. ``sphere_mechanical_tracking_controller``, tracking ``b3_c``
   (:func:`thrust_direction_force`, the controller in terms of ``b3_c`` and its horizontal lift's
   angular velocity ``b3_c x b3_c_dot``, which is all of the lift the formula reads);
3. yaw on S^1 = SO(2): the angle ``phi`` from ``b1_c`` (the heading ``(cos psi, sin psi, 0)``
   projected orthogonally to the actual ``b3``) to ``b1``, driven by ``omega_dot . b3`` to
   ``phi_ddot = -k_psi sin(phi) - k_psi_d phi_dot`` (Corollary 2 on SO(2) with ``P = k_psi (1 - cos phi)``)
   wherever ``|b3 x heading|^2 >= 0.4``; closer to the heading (where the frame is singular) the
   loop hands over smoothly (:data:`YAW_GATE`) to damping the spin ``omega . b3``.

**What is guaranteed.** With the rotors unsaturated, the thrust-direction error obeys exactly the
autonomous error system of Corollary 1 (eq. ``mechanical_error_dynamics`` on S^2) about the curve
``b3_c(t)``: almost-global convergence of the inner loop, whatever ``b3_c(t)`` the outer loop
asks for, including from upside down. The yaw error obeys the damped pendulum on S^1 where
``|b3 x heading|^2 >= 0.4`` (not wherever the heading frame is defined: nearer the heading the
loop is blended with spin damping). The
position loop and the cascade as a whole carry **no** proof here: their convergence (and what
rotor saturation does to it) is measured, not claimed. The heading is undefined where ``b3`` is
parallel to ``(cos psi, sin psi, 0)`` (the thrust axis horizontal along the heading), as in
Lee 2010; near there the yaw loop is handed over to damping.

:func:`lee_wrench` is the geometric SE(3) controller of Lee, Leok & McClamroch (2010) on the same
outer loop, with the command attitude's rates and accelerations in closed form.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core import validation as check
from homtrack.core.driver import run_blocks, scan_table, stage_row, stage_times
from homtrack.core.integrators import RK4
from homtrack.core.shapes import Array
from homtrack.core.so import so3_log, vee
from homtrack.lie.groups import SO3, Product, Rn
from homtrack.lie.plant import rkmk_step

GROUP = Product(Rn(3), SO3())
E3 = (0.0, 0.0, 1.0)
_EPS = 1e-9  # below this |F_d| (N) or |b3 x heading| the direction is taken as undefined


# --------------------------------------------------------------------------------------------
# the vehicle


@dataclasses.dataclass(frozen=True)
class Quadrotor:
    """A quadrotor's physical parameters (SI units). Defaults: the AscTec Hummingbird as rotorpy
    3.0 parameterises it (``hummingbird_params``): 0.5 kg, arms 0.17 m at 45 degrees (X layout).

    ``rotors``: body-frame rotor positions ``(4, 3)`` (m); ``directions``: each rotor's spin sign
    (its drag torque about ``b3`` is ``direction k_m w^2``); ``k_eta`` (N / (rad/s)^2) thrust and
    ``k_m`` (N m / (rad/s)^2) drag-torque coefficients; ``speed_limits`` (rad/s).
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

    def __post_init__(self) -> None:
        check.positive("mass", self.mass)
        object.__setattr__(self, "J", check.principal_moments("J", self.J))
        r = np.asarray(self.rotors, dtype=float)
        if r.shape != (4, 3) or not np.all(np.isfinite(r)):
            raise ValueError(f"rotors must be 4 finite body-frame positions (4, 3), got shape {r.shape}")
        if not (self.k_eta > 0 and self.k_m > 0):
            raise ValueError(f"k_eta and k_m must be > 0, got {self.k_eta}, {self.k_m}")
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
        """Rotor thrust commands ``(4,)`` (N) for the wrench ``(f, M)``, torque first (the mixer
        both controllers go through, as PX4's "airmode"): the torque's rotor thrusts ``A^-1 (0,
        M)`` are scaled down only if their spread exceeds the rotors' range, and the collective
        thrust is the one closest to ``f`` that keeps every rotor within its limits. Without
        this, a commanded ``f <= 0`` (upside down: ``F_d . b3 < 0``) clips every rotor to zero
        and leaves no torque to turn over with."""
        lo, hi = self.thrust_limits
        Ainv = jnp.asarray(np.linalg.inv(self.allocation()))
        d = Ainv[:, 0]  # rotor thrusts per newton of collective thrust (all > 0 for a quadrotor)
        a = (Ainv[:, 1:] @ M) / d
        spread = jnp.max(a) - jnp.min(a)
        width = jnp.min((hi - lo) / d)
        s = jnp.where(spread > width, width / jnp.where(spread > 0, spread, 1.0), 1.0)
        c_lo, c_hi = jnp.max(lo / d - s * a), jnp.min(hi / d - s * a)
        c = jnp.clip(f, c_lo, jnp.maximum(c_lo, c_hi))
        return d * (c + s * a)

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


def hummingbird() -> Quadrotor:
    """The default :class:`Quadrotor` (AscTec Hummingbird, rotorpy 3.0's parameters)."""
    return Quadrotor()


# --------------------------------------------------------------------------------------------
# flat outputs and the flatness map


class FlatReference:
    """A quadrotor reference: a C^4 position ``position(t) (3,)`` (m) and a C^2 yaw ``yaw(t)``
    (rad, default 0). ``reference(t)`` returns the jets ``((x, v, a, jerk, snap), (psi,
    psi_dot, psi_ddot))`` by automatic differentiation. Subclasses are frozen dataclasses."""

    def position(self, t: Array) -> Array:
        raise NotImplementedError

    def yaw(self, t: Array) -> Array:
        return 0.0 * t

    def __call__(self, t: Array):
        return _jets(self.position, t, 5), _jets(self.yaw, t, 3)


def _jets(fn: Callable, t: Array, k: int) -> tuple[Array, ...]:
    """``(fn(t), fn'(t), ..., fn^(k-1)(t))`` by nested forward-mode derivatives."""
    derivs = [fn]
    for _ in range(k - 1):
        derivs.append(lambda s, d=derivs[-1]: jax.jvp(d, (s,), (jnp.ones_like(s),))[1])
    return tuple(d(t) for d in derivs)


@dataclasses.dataclass(frozen=True)
class Hover(FlatReference):
    """Hold ``point`` (m) with yaw ``heading`` (rad)."""

    point: tuple[float, float, float] = (0.0, 0.0, 1.0)
    heading: float = 0.0

    def position(self, t):
        return jnp.asarray(self.point) + 0.0 * t

    def yaw(self, t):
        return self.heading + 0.0 * t


@dataclasses.dataclass(frozen=True)
class Circle(FlatReference):
    """A horizontal circle of ``radius`` (m) at ``rate`` (rad/s) and ``height`` (m), yaw turning at
    ``yaw_rate`` (rad/s)."""

    radius: float = 1.0
    rate: float = 1.0
    height: float = 1.0
    yaw_rate: float = 0.3

    def position(self, t):
        w = self.rate * t
        return jnp.stack([self.radius * jnp.cos(w), self.radius * jnp.sin(w), self.height + 0.0 * t])

    def yaw(self, t):
        return self.yaw_rate * t


@dataclasses.dataclass(frozen=True)
class Loop(FlatReference):
    """A vertical loop in the y-z plane (a flip): radius ``radius`` (m) about ``(0, 0, height)``
    at ``rate`` (rad/s), starting at the bottom. With ``radius rate^2 > g0`` the thrust direction
    points down at the top: the vehicle is upside down there. Yaw 0, so the heading ``e1`` is
    never along the thrust axis (which stays in the y-z plane)."""

    radius: float = 1.0
    rate: float = 4.0
    height: float = 2.0

    def position(self, t):
        w = self.rate * t
        return jnp.stack([0.0 * t, self.radius * jnp.sin(w), self.height - self.radius * jnp.cos(w)])


def _unit_jets(F: Array, F1: Array, F2: Array) -> tuple[Array, Array, Array]:
    """``b = F / |F|`` and its first two derivatives from those of ``F`` (closed form: from
    ``b f = F`` with ``f = |F|``, ``f_dot = b . F_dot`` and ``f_ddot = b_dot . F_dot + b . F_ddot``)."""
    f = jnp.sqrt(jnp.maximum(jnp.sum(F * F), _EPS**2))
    b = F / f
    f1 = b @ F1
    b1 = (F1 - f1 * b) / f
    f2 = b1 @ F1 + b @ F2
    b2 = (F2 - 2.0 * f1 * b1 - f2 * b) / f
    return b, b1, b2


def _heading_jets(psi: tuple[Array, Array, Array]) -> tuple[Array, Array, Array]:
    p, p1, p2 = psi
    c, s, z = jnp.cos(p), jnp.sin(p), jnp.zeros_like(p)
    h = jnp.stack([c, s, z])
    h1 = p1 * jnp.stack([-s, c, z])
    h2 = p2 * jnp.stack([-s, c, z]) - p1**2 * h
    return h, h1, h2


def _frame(b3: Array, heading: Array) -> tuple[Array, Array]:
    """``(b1, b2)`` completing ``b3`` with ``b1`` along ``heading`` projected orthogonally to ``b3``."""
    c = jnp.cross(b3, heading)
    n2 = jnp.sum(c * c)
    ok = n2 > _EPS**2
    b2 = c / jnp.sqrt(jnp.where(ok, n2, 1.0))
    return jnp.cross(b2, b3), b2


def _frame_jets(b3j, hj):
    """The frame ``(b1, b2)`` of :func:`_frame` and its first two time derivatives, given the jets
    of ``b3`` and of the heading (exact: a second-order Taylor path has the same 2-jet)."""

    def path(s):
        return _frame(b3j[0] + s * b3j[1] + 0.5 * s * s * b3j[2], hj[0] + s * hj[1] + 0.5 * s * s * hj[2])

    def d1(s):
        return jax.jvp(path, (s,), (jnp.ones_like(s),))

    zero = jnp.zeros(())
    (fr, fr1), (_, fr2) = jax.jvp(d1, (zero,), (jnp.ones_like(zero),))
    return fr, fr1, fr2


def _attitude_jets(b3j, hj) -> tuple[Array, Array, Array]:
    """``(R, Omega, Omega_dot)`` of the frame ``[b1, b2, b3]`` built on ``b3`` and the heading, from
    their jets (``R^T R_ddot = hat(Omega_dot) + hat(Omega)^2``, whose skew part is ``hat(Omega_dot)``)."""
    (b1, b2), (b11, b21), (b12, b22) = _frame_jets(b3j, hj)
    R = jnp.stack([b1, b2, b3j[0]], axis=1)
    R1 = jnp.stack([b11, b21, b3j[1]], axis=1)
    R2 = jnp.stack([b12, b22, b3j[2]], axis=1)
    return R, vee(R.T @ R1), vee(R.T @ R2)


def flat_state(quad: Quadrotor, jets) -> dict[str, Array]:
    """The flatness map (Mellinger & Kumar 2011): the reference's jets ``((x, v, a, jerk, snap),
    (psi, psi_dot, psi_ddot))`` give the thrust direction ``b3 (3,)`` and its two derivatives,
    the thrust ``f`` (N), the attitude ``R (3, 3)``, body rates ``Omega`` (rad/s), body angular
    acceleration ``Omega_dot`` (rad/s^2) and the torque ``M = J Omega_dot + Omega x J Omega``
    (N m) that fly the reference exactly."""
    (_, _, a, j, s), psi = jets
    m, g0 = quad.mass, quad.gravity
    F = m * (a + g0 * jnp.asarray(E3))
    b3, b31, b32 = _unit_jets(F, m * j, m * s)
    R, Om, Om1 = _attitude_jets((b3, b31, b32), _heading_jets(psi))
    J = jnp.asarray(quad.J)
    return dict(b3=b3, b3_dot=b31, b3_ddot=b32, thrust=jnp.sqrt(F @ F), R=R, Omega=Om, Omega_dot=Om1,
                torque=J * Om1 + jnp.cross(Om, J * Om))


# --------------------------------------------------------------------------------------------
# controllers (one vehicle; vmap for batches)


@dataclasses.dataclass(frozen=True)
class CascadeGains:
    """Gains of :func:`cascade_wrench`: position ``kx, kv`` (1/s^2, 1/s, per axis), the S^2
    thrust-direction loop ``kp, kd`` (Corollary 1 with unit mass: 1/s^2, 1/s) and yaw
    ``k_psi, k_psi_d`` (1/s^2, 1/s)."""

    kx: tuple[float, float, float] = (6.5, 6.5, 15.0)
    kv: tuple[float, float, float] = (4.0, 4.0, 9.0)
    kp: float = 544.0
    kd: float = 46.64
    k_psi: float = 100.0
    k_psi_d: float = 20.0


@dataclasses.dataclass(frozen=True)
class LeeGains:
    """Gains of :func:`lee_wrench` (Lee, Leok & McClamroch 2010): position ``kx, kv`` as in
    :class:`CascadeGains`; attitude ``kR, kOmega`` scaled by the inertia (``M = -J (kR e_R +
    kOmega e_Omega) + ...``: 1/s^2, 1/s), rotorpy ``SE3Control``'s defaults."""

    kx: tuple[float, float, float] = (6.5, 6.5, 15.0)
    kv: tuple[float, float, float] = (4.0, 4.0, 9.0)
    kR: float = 544.0
    kOmega: float = 46.64


def thrust_direction_force(b3: Array, b3_dot: Array, b3c: Array, w_c: Array, w_c_dot: Array,
                           kp: float | Array, kd: float | Array) -> Array:
    """Corollary 1, eq. ``sphere_mechanical_tracking_controller``, on S^2 with unit mass, written
    with the horizontal lift's world angular velocity ``w_c = b3c x b3c_dot`` and ``w_c_dot =
    b3c x b3c_ddot`` instead of the lift itself (``Rd Rd_dot^T = -hat(w_c)``, ``Rd Rd_ddot^T =
    -hat(w_c_dot) + hat(w_c)^2``: the formula reads nothing else of ``Rd``). All ``(3,)``."""
    damping = -kd * (b3_dot + jnp.cross(b3, w_c))
    z = -jnp.cross(w_c_dot, b3) + jnp.cross(w_c, jnp.cross(w_c, b3)) - 2.0 * jnp.cross(w_c, b3_dot)
    return -kp * ((b3 @ b3c) * b3 - b3c) + damping + ((z @ b3) * b3 - z)


def _outer_loop(quad: Quadrotor, kx, kv, g, xi, jets):
    """The shared position loop: ``F_d`` and its first two derivatives along the closed loop,
    the thrust ``f = F_d . b3``, and ``b3, b3_dot, omega``."""
    (xd, vd, ad, jd, sd), _ = jets
    x, R = g
    v, Om = xi[:3], xi[3:]
    m, g0 = quad.mass, quad.gravity
    kx, kv = jnp.asarray(kx), jnp.asarray(kv)
    e3 = jnp.asarray(E3)
    b3 = R[:, 2]
    omega = R @ Om
    b3_dot = jnp.cross(omega, b3)
    ex, ev = x - xd, v - vd
    F = m * (-kx * ex - kv * ev + ad + g0 * e3)
    f = F @ b3
    acc = f / m * b3 - g0 * e3
    ev1 = acc - ad
    F1 = m * (-kx * ev - kv * ev1 + jd)
    f1 = F1 @ b3 + F @ b3_dot
    ev2 = (f1 * b3 + f * b3_dot) / m - jd
    F2 = m * (-kx * ev1 - kv * ev2 + sd)
    return (F, F1, F2), f, b3, b3_dot, omega


YAW_GATE = (0.1, 0.4)
"""The yaw loop is fully on where ``|b3 x heading|^2 >= 0.4`` and off below 0.1 (smoothstep between)."""


def _smoothstep(r: Array) -> Array:
    r = jnp.clip(r, 0.0, 1.0)
    return r * r * (3.0 - 2.0 * r)


def cascade_wrench(quad: Quadrotor, gains: CascadeGains, g, xi: Array, jets) -> tuple[Array, Array]:
    """homtrack's cascade (module docstring): thrust ``f`` (N) and body torque ``M (3,)`` (N m)
    for one state ``g = (x, R)``, ``xi = (v, Omega) (6,)`` and the reference's jets."""
    (F, F1, F2), f, b3, b3_dot, omega = _outer_loop(quad, gains.kx, gains.kv, g, xi, jets)
    _, R = g
    b3c, b3c1, b3c2 = _unit_jets(F, F1, F2)
    u = thrust_direction_force(b3, b3_dot, b3c, jnp.cross(b3c, b3c1), jnp.cross(b3c, b3c2), gains.kp, gains.kd)
    w_par = omega @ b3
    w_perp = omega - w_par * b3
    wdot_perp = jnp.cross(b3, u - w_par * w_perp)
    # yaw on S^1 about the actual thrust axis, whose second derivative the inner loop just set
    b3_ddot = -(b3_dot @ b3_dot) * b3 + u
    hj = _heading_jets(jets[1])
    (b1c, b2c), (b1c1, b2c1), (b1c2, _) = _frame_jets((b3, b3_dot, b3_ddot), hj)
    b1 = R[:, 0]
    phi = jnp.arctan2(b1 @ b2c, b1 @ b1c)
    phi_dot = w_par - b1c1 @ b2c
    # The heading frame, and its derivatives even more, blow up as b3 turns towards the heading
    # (|b3 x h| -> 0): there the yaw loop hands over smoothly to damping the spin about b3.
    w = _smoothstep((jnp.sum(jnp.cross(b3, hj[0]) ** 2) - YAW_GATE[0]) / (YAW_GATE[1] - YAW_GATE[0]))
    yaw = -gains.k_psi * jnp.sin(phi) - gains.k_psi_d * phi_dot + b1c2 @ b2c + b1c1 @ b2c1
    wdot_par = jnp.where(w > 0, w * jnp.where(w > 0, yaw, 0.0), 0.0) - (1.0 - w) * gains.k_psi_d * w_par
    Om = xi[3:]
    J = jnp.asarray(quad.J)
    Om_dot = R.T @ (wdot_perp + wdot_par * b3)
    return f, J * Om_dot + jnp.cross(Om, J * Om)


def lee_wrench(quad: Quadrotor, gains: LeeGains, g, xi: Array, jets) -> tuple[Array, Array]:
    """Lee, Leok & McClamroch (2010), the geometric controller on SE(3): ``f = F_d . R e3``, and
    ``M = -J (kR e_R + kOmega e_Omega) + Omega x J Omega - J (hat(Omega) R^T R_c Omega_c - R^T R_c
    Omega_c_dot)`` with ``R_c = [b1_c, b3_c x b1_c, b3_c]``, ``b3_c = F_d / |F_d|``, and
    ``Omega_c, Omega_c_dot`` from the closed-form derivatives of ``R_c``."""
    (F, F1, F2), f, _, _, _ = _outer_loop(quad, gains.kx, gains.kv, g, xi, jets)
    _, R = g
    b3j = _unit_jets(F, F1, F2)
    Rc, Om_c, Om_c_dot = _attitude_jets(b3j, _heading_jets(jets[1]))
    Om = xi[3:]
    J = jnp.asarray(quad.J)
    eR = 0.5 * vee(Rc.T @ R - R.T @ Rc)
    E = R.T @ Rc
    eOm = Om - E @ Om_c
    M = -J * (gains.kR * eR + gains.kOmega * eOm) + jnp.cross(Om, J * Om) - J * (jnp.cross(Om, E @ Om_c) - E @ Om_c_dot)
    return f, M


CONTROLLERS = {"homtrack": (cascade_wrench, CascadeGains), "lee": (lee_wrench, LeeGains)}


# --------------------------------------------------------------------------------------------
# batch simulation


@dataclasses.dataclass(frozen=True)
class QuadrotorRollout:
    """Saved samples: ``t (T,)``, ``x, v (T, N, 3)`` (m, m/s), ``R (T, N, 3, 3)``, ``Omega (T, N, 3)``
    (rad/s), and the reference's flat state at the saved times: ``x_d (T, 3)``, ``R_d (T, 3, 3)``."""

    t: Array
    x: Array
    v: Array
    R: Array
    Omega: Array
    x_d: Array
    R_d: Array

    @property
    def position_error(self) -> Array:
        """``|x - x_d|`` (m): ``(T, N)``."""
        return jnp.linalg.norm(self.x - self.x_d[:, None], axis=-1)

    @property
    def attitude_error(self) -> Array:
        """The angle of ``R_d^T R`` (rad, in [0, pi]): ``(T, N)``."""
        return jnp.linalg.norm(so3_log(jnp.einsum("tji,tnjk->tnik", self.R_d, self.R)), axis=-1)

    @property
    def thrust_direction_error(self) -> Array:
        """The angle between ``b3`` and the reference's ``b3`` (rad): ``(T, N)``."""
        c = jnp.einsum("tni,ti->tn", self.R[..., :, 2], self.R_d[..., :, 2])
        return jnp.arccos(jnp.clip(c, -1.0, 1.0))


def _field(quad, controller, gains):
    wrench = CONTROLLERS[controller][0]

    def one(jets, g, xi):
        return quad.acceleration(g, xi, quad.mix(*wrench(quad, gains, g, xi, jets)))

    return one


@functools.partial(jax.jit, static_argnames=("reference", "quad", "num_steps", "save_every"))
def _table_block(reference, quad, t0, dt, *, num_steps: int, save_every: int):
    table = jax.vmap(jax.vmap(reference))(stage_times(t0, dt, num_steps))
    t_s = t0 + dt * save_every * jnp.arange(1, num_steps // save_every + 1, dtype=dt.dtype)
    flat = jax.vmap(lambda t: flat_state(quad, reference(t)))(t_s)
    return table, (t_s, flat["R"], jax.vmap(reference.position)(t_s))


# The chunk's states are donated: the driver replaces them by the result, which reuses their buffers.
@functools.partial(jax.jit, static_argnames=("quad", "controller", "gains", "save_every"),
                   donate_argnames=("g", "xi"))
def _run_chunk(quad, controller, gains, table, dt, g, xi, *, save_every: int):
    """One chunk of vehicles, structure-of-arrays (vehicle axis last), through a table block."""
    field = _field(quad, controller, gains)

    def one(ctx, y):
        return rkmk_step(RK4, GROUP, field, functools.partial(stage_row, ctx), *y, dt)

    step = jax.vmap(one, in_axes=(None, -1), out_axes=-1)
    return scan_table(step, (g, xi), table, save_every)


def simulate(reference: FlatReference, x0, v0, R0, Omega0, *, controller: str = "homtrack", gains=None,
             quad: Quadrotor | None = None, t_final: float, dt: float = 2e-3, save_every: int = 1, t0: float = 0.0,
             progress: bool = False) -> QuadrotorRollout:
    """Closed-loop rollouts of N quadrotors (RKMK4 on R^3 x SO(3), fixed step ``dt`` in s).

    Args:
        reference: a :class:`FlatReference` (frozen dataclass: it keys the compiled program).
        x0, v0: ``(N, 3)`` positions (m) and world velocities (m/s).
        R0: ``(N, 3, 3)`` attitudes (projected onto SO(3) within the documented tolerance).
        Omega0: ``(N, 3)`` body rates (rad/s).
        controller: ``"homtrack"`` (:func:`cascade_wrench`) or ``"lee"`` (:func:`lee_wrench`).
        gains: :class:`CascadeGains` / :class:`LeeGains` (default: the class's defaults).
        quad: the vehicle (default :func:`hummingbird`); the rotor limits are always on.
    """
    if controller not in CONTROLLERS:
        raise ValueError(f"controller must be one of {sorted(CONTROLLERS)}, got {controller!r}")
    gains_cls = CONTROLLERS[controller][1]
    gains = gains_cls() if gains is None else gains
    if not isinstance(gains, gains_cls):
        raise ValueError(f"gains must be a {gains_cls.__name__} for controller {controller!r}, got {type(gains).__name__}")
    quad = hummingbird() if quad is None else quad
    if not isinstance(quad, Quadrotor):
        raise ValueError(f"quad must be a homtrack.quadrotor.Quadrotor, got {type(quad).__name__}")
    if not isinstance(reference, FlatReference):
        raise ValueError(f"reference must be a homtrack.quadrotor.FlatReference, got {type(reference).__name__}")
    dt = check.positive("dt", dt)
    t_final = check.positive("t_final", t_final)
    save_every = check.positive_int("save_every", save_every)
    t0 = float(check.as_array("t0", t0, ndim=0))
    x = check.as_array("x0", x0, ndim=2, last=3)
    N = x.shape[0]
    v = check.as_array("v0", v0, ndim=2, last=3)
    Om = check.as_array("Omega0", Omega0, ndim=2, last=3)
    R = check.as_array("R0", R0, ndim=3)
    for name, a in (("v0", v), ("Omega0", Om)):
        if a.shape[0] != N:
            raise ValueError(f"{name} must have shape ({N}, 3) like x0, got {a.shape}")
    if R.shape != (N, 3, 3):
        raise ValueError(f"R0 must have shape ({N}, 3, 3), got {R.shape}")
    R = check.project_rotation("R0", R)
    num_steps = check.num_steps(t_final, dt, save_every)
    t_start, h = jnp.asarray(t0), jnp.asarray(dt)

    def block(done: int, m: int):
        table, samples = _table_block(reference, quad, t_start + h * (done * save_every), h,
                                      num_steps=m * save_every, save_every=save_every)
        return (lambda y: _run_chunk(quad, controller, gains, table, h, *y, save_every=save_every)), samples

    ((xs, Rs), xis), (t, R_d, x_d) = run_blocks(
        block, ((jnp.asarray(x), jnp.asarray(R)), jnp.asarray(np.concatenate([v, Om], axis=1))),
        num_samples=num_steps // save_every, save_every=save_every, chunk=1024, workers=None, progress=progress)
    flat0 = flat_state(quad, reference(jnp.asarray(t0)))
    cat = lambda first, rest: jnp.concatenate([jnp.asarray(first)[None], rest])  # noqa: E731
    out = QuadrotorRollout(t=cat(t0, t), x=xs, v=xis[..., :3], R=Rs, Omega=xis[..., 3:],
                           x_d=cat(reference.position(jnp.asarray(t0)), x_d), R_d=cat(flat0["R"], R_d))
    check.warn_nonfinite("homtrack.quadrotor.simulate", out.t, (out.x, out.R))
    return out


def random_states(key: Array, N: int, *, around=(0.0, 0.0, 1.0), position_std: float = 0.5,
                  speed_std: float = 0.5, rate_std: float = 1.0):
    """``(x0, v0, R0, Omega0)``: positions ``around + N(0, position_std^2)`` (m), velocities
    ``N(0, speed_std^2)`` (m/s), attitudes uniform on SO(3) (upside down included), body rates
    ``N(0, rate_std^2)`` (rad/s)."""
    k1, k2, k3, k4 = jax.random.split(key, 4)
    x0 = jnp.asarray(around) + position_std * jax.random.normal(k1, (N, 3))
    v0 = speed_std * jax.random.normal(k2, (N, 3))
    R0 = SO3().random(k3, (N,))
    Om0 = rate_std * jax.random.normal(k4, (N, 3))
    return x0, v0, R0, Om0


__all__ = ["Quadrotor", "hummingbird", "FlatReference", "Hover", "Circle", "Loop", "flat_state", "CascadeGains",
           "LeeGains", "thrust_direction_force", "cascade_wrench", "lee_wrench", "simulate", "random_states",
           "QuadrotorRollout", "GROUP"]
