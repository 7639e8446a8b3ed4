"""The controllers, for one vehicle (vmap for batches): homtrack's cascade, whose thrust-direction
loop is Corollary 1 on S^2 (:mod:`homtrack.quadrotor`'s notes), and Lee 2010 on the same outer loop."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from homtrack.core.shapes import Array
from homtrack.core.so import hat, matrix_to_quat, vee
from homtrack.quadrotor.flatness import _attitude_jets, _frame_jets, _heading_jets, _unit_jets
from homtrack.quadrotor.plant import E3, Quadrotor, apply_inertia


@dataclasses.dataclass(frozen=True)
class CascadeGains:
    """Gains of :func:`cascade_wrench`: position ``kx, kv`` (1/s^2, 1/s, per axis), the S^2
    thrust-direction loop ``kp, kd`` (Corollary 1 with unit mass: 1/s^2, 1/s) and yaw
    ``k_psi, k_psi_d`` (1/s^2, 1/s). ``thrust_limit``: ``(fraction, margin)`` of the collective
    thrust for PX4's thrust-vector limit on the outer loop (:func:`limit_thrust_vector`; every
    controller's gains take it), or ``None``. ``flip_stiffness`` (>= 0, dimensionless) stiffens
    the thrust direction's navigation function beyond a quarter turn, where no rotor can give
    the commanded thrust (:func:`thrust_direction_force`); 0 is Corollary 1's."""

    kx: tuple[float, float, float] = (6.5, 6.5, 15.0)
    kv: tuple[float, float, float] = (4.0, 4.0, 9.0)
    kp: float = 544.0
    kd: float = 46.64
    k_psi: float = 100.0
    k_psi_d: float = 20.0
    thrust_limit: tuple[float, float] | None = None
    flip_stiffness: float = 0.0


@dataclasses.dataclass(frozen=True)
class LeeGains:
    """Gains of :func:`lee_wrench` (Lee, Leok & McClamroch 2010): position ``kx, kv`` as in
    :class:`CascadeGains`; attitude ``kR, kOmega`` scaled by the inertia (``M = -J (kR e_R +
    kOmega e_Omega) + ...``: 1/s^2, 1/s), rotorpy ``SE3Control``'s defaults."""

    kx: tuple[float, float, float] = (6.5, 6.5, 15.0)
    kv: tuple[float, float, float] = (4.0, 4.0, 9.0)
    kR: float = 544.0
    kOmega: float = 46.64
    thrust_limit: tuple[float, float] | None = None


@dataclasses.dataclass(frozen=True)
class TiltGains:
    """Gains of :func:`tilt_prioritized_wrench`: position ``kx, kv`` as in :class:`CascadeGains`,
    and the attitude gains as Lee's (``kR`` 1/s^2, ``kOmega`` 1/s), mapped so that the two
    controllers' linearisations at hover are equal: body-rate gain ``kOmega``, attitude gain
    ``kR / kOmega`` on roll and pitch and ``kR / (kOmega yaw_weight)`` on yaw, which the law
    weights by ``yaw_weight`` (PX4's ``MC_YAW_WEIGHT``)."""

    kx: tuple[float, float, float] = (6.5, 6.5, 15.0)
    kv: tuple[float, float, float] = (4.0, 4.0, 9.0)
    kR: float = 544.0
    kOmega: float = 46.64
    yaw_weight: float = 0.4
    thrust_limit: tuple[float, float] | None = None


def thrust_direction_force(b3: Array, b3_dot: Array, b3c: Array, w_c: Array, w_c_dot: Array,
                           kp: float | Array, kd: float | Array, flip_stiffness: float | Array = 0.0) -> Array:
    """Corollary 1, eq. ``sphere_mechanical_tracking_controller``, on S^2 with unit mass, written
    with the horizontal lift's world angular velocity ``w_c = b3c x b3c_dot`` and ``w_c_dot =
    b3c x b3c_ddot`` instead of the lift itself (``Rd Rd_dot^T = -hat(w_c)``, ``Rd Rd_ddot^T =
    -hat(w_c_dot) + hat(w_c)^2``: the formula reads nothing else of ``Rd``). All ``(3,)``.

    ``flip_stiffness = a > 0`` is Theorem 1 with the navigation function ``P = kp (1 - c +
    (a / 4) max(-c, 0)^4)``, ``c = b3 . b3c``, in place of eq. ``sphere_navigation``'s ``kp (1 -
    c)``. ``P`` is C^3 and a function of ``c`` with ``dP/dc <= -kp < 0``, so its critical points
    are those of ``c`` (``b3c``, the minimum, and ``-b3c``, nondegenerate): a navigation function,
    and Theorem 1's guarantee holds. It equals Corollary 1's wherever ``c >= 0``; where ``c < 0``
    the commanded thrust ``f = F_d . b3`` is negative, no rotor can give it, and the vehicle falls
    until it turns over, so the restoring force there is made up to ``1 + a`` times stiffer."""
    damping = -kd * (b3_dot + jnp.cross(b3, w_c))
    z = -jnp.cross(w_c_dot, b3) + jnp.cross(w_c, jnp.cross(w_c, b3)) - 2.0 * jnp.cross(w_c, b3_dot)
    c = b3 @ b3c
    stiffening = 1.0 + flip_stiffness * jnp.maximum(-c, 0.0) ** 3  # -dP/dc / kp
    return -kp * stiffening * (c * b3 - b3c) + damping + ((z @ b3) * b3 - z)


def limit_thrust_vector(F: Array, F_max: float | Array, margin: float | Array) -> Array:
    """PX4's thrust-vector limit (``PositionControl::_velocityControl``) on a world force
    ``F (3,)`` (N, z up): the vertical part first, ``|F_z| <= sqrt(F_max^2 - min(|F_xy|,
    margin)^2)`` so that ``margin`` (N) of horizontal force is kept, then the horizontal part
    scaled to ``|F_xy| <= sqrt(F_max^2 - F_z^2)``. The identity wherever ``|F| <= F_max``."""
    Fxy = F[:2]
    n2 = Fxy @ Fxy
    nxy = jnp.sqrt(jnp.where(n2 > 0, n2, 1.0)) * (n2 > 0)
    keep = jnp.minimum(nxy, margin)
    z_max = jnp.sqrt(jnp.maximum(F_max**2 - keep**2, 0.0))
    Fz = jnp.clip(F[2], -z_max, z_max)
    xy_max = jnp.sqrt(jnp.maximum(F_max**2 - Fz**2, 0.0))
    scale = jnp.where(nxy > xy_max, xy_max / jnp.where(nxy > xy_max, nxy, 1.0), 1.0)
    return jnp.concatenate([Fxy * scale, Fz[None]])


def _outer_loop(quad: Quadrotor, kx, kv, g, xi, jets, limit=None):
    """The shared position loop: ``F_d`` and its first two derivatives along the closed loop,
    the thrust ``f = F_d . b3``, and ``b3, b3_dot, omega``. ``limit = (fraction, margin)``
    bounds ``F_d`` by :func:`limit_thrust_vector` at ``fraction`` of the rotors' collective
    thrust with ``margin`` of it kept horizontal (PX4's ``MPC_THR_MAX``, ``MPC_THR_XY_MARG``),
    and differentiates the bounded force (the closed loop flies with it)."""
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
    if limit is None:
        bound = lambda F: F  # noqa: E731
    else:
        bound = lambda F: limit_thrust_vector(F, limit[0] * quad.max_thrust, limit[1] * quad.max_thrust)  # noqa: E731
    F_raw = m * (-kx * ex - kv * ev + ad + g0 * e3)
    F = bound(F_raw)
    f = F @ b3
    acc = f / m * b3 - g0 * e3
    ev1 = acc - ad
    F1_raw = m * (-kx * ev - kv * ev1 + jd)
    F1 = F1_raw if limit is None else jax.jvp(bound, (F_raw,), (F1_raw,))[1]
    f1 = F1 @ b3 + F @ b3_dot
    ev2 = (f1 * b3 + f * b3_dot) / m - jd
    F2_raw = m * (-kx * ev1 - kv * ev2 + sd)
    if limit is None:
        F2 = F2_raw
    else:  # the second derivative of bound along F_raw + s F1_raw + s^2 F2_raw / 2
        def d1(r):
            return jax.jvp(lambda u: bound(F_raw + u * F1_raw + 0.5 * u * u * F2_raw), (r,), (jnp.ones_like(r),))[1]

        F2 = jax.jvp(d1, (jnp.zeros(()),), (jnp.ones(()),))[1]
    return (F, F1, F2), f, b3, b3_dot, omega


YAW_GATE = (0.1, 0.4)
"""The yaw loop is fully on where ``|b3 x heading|^2 >= 0.4`` and off below 0.1 (smoothstep between)."""


def _smoothstep(r: Array) -> Array:
    r = jnp.clip(r, 0.0, 1.0)
    return r * r * (3.0 - 2.0 * r)


def cascade_wrench(quad: Quadrotor, gains: CascadeGains, g, xi: Array, jets, *,
                   yaw_constraint: Array | None = None) -> tuple[Array, Array]:
    """homtrack's cascade (the notes of :mod:`homtrack.quadrotor`): thrust ``f`` (N) and body torque
    ``M (3,)`` (N m) for one state ``g = (x, R)``, ``xi = (v, Omega) (6,)`` and the reference's jets.

    ``yaw_constraint``: for a vehicle whose rotors cannot produce a yaw torque of its own (an
    allocation of rank 3), the covector ``c (3,)`` with ``c . M = 0`` on every torque the rotors
    produce; the yaw loop is then given up and the free angular acceleration about ``b3`` keeps the
    torque producible, so the thrust-direction loop is still exact. ``quad.J`` may be ``(3,)``
    or a full ``(3, 3)``."""
    (F, F1, F2), f, b3, b3_dot, omega = _outer_loop(quad, gains.kx, gains.kv, g, xi, jets, gains.thrust_limit)
    _, R = g
    b3c, b3c1, b3c2 = _unit_jets(F, F1, F2)
    u = thrust_direction_force(b3, b3_dot, b3c, jnp.cross(b3c, b3c1), jnp.cross(b3c, b3c2), gains.kp, gains.kd,
                               gains.flip_stiffness)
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
    J = quad.J
    gyro = jnp.cross(Om, apply_inertia(J, Om))
    if yaw_constraint is not None:
        # yaw cannot be commanded on its own: spend the free omega_dot . b3 on keeping the torque
        # where the rotors can produce it (c . M = 0), so the thrust direction's loop is exact
        c = jnp.asarray(yaw_constraint)
        base = c @ (apply_inertia(J, R.T @ wdot_perp) + gyro)
        wdot_par = -base / (c @ apply_inertia(J, jnp.asarray(E3)))
    Om_dot = R.T @ (wdot_perp + wdot_par * b3)
    return f, apply_inertia(J, Om_dot) + gyro


def lee_wrench(quad: Quadrotor, gains: LeeGains, g, xi: Array, jets) -> tuple[Array, Array]:
    """Lee, Leok & McClamroch (2010), the geometric controller on SE(3): ``f = F_d . R e3``, and
    ``M = -J (kR e_R + kOmega e_Omega) + Omega x J Omega - J (hat(Omega) R^T R_c Omega_c - R^T R_c
    Omega_c_dot)`` with ``R_c = [b1_c, b3_c x b1_c, b3_c]``, ``b3_c = F_d / |F_d|``, and
    ``Omega_c, Omega_c_dot`` from the closed-form derivatives of ``R_c``."""
    (F, F1, F2), f, _, _, _ = _outer_loop(quad, gains.kx, gains.kv, g, xi, jets, gains.thrust_limit)
    _, R = g
    b3j = _unit_jets(F, F1, F2)
    Rc, Om_c, Om_c_dot = _attitude_jets(b3j, _heading_jets(jets[1]))
    Om = xi[3:]
    eR = 0.5 * vee(Rc.T @ R - R.T @ Rc)
    E = R.T @ Rc
    eOm = Om - E @ Om_c
    J = quad.J
    M = (apply_inertia(J, -(gains.kR * eR + gains.kOmega * eOm) - (jnp.cross(Om, E @ Om_c) - E @ Om_c_dot))
         + jnp.cross(Om, apply_inertia(J, Om)))
    return f, M


def _shortest_arc(a: Array, b: Array) -> Array:
    """The rotation taking unit ``a`` to unit ``b`` about ``a x b`` (``b . a > -1``)."""
    c = a @ b
    K = hat(jnp.cross(a, b))
    return jnp.eye(3) + K + (K @ K) / jnp.where(1.0 + c > 1e-12, 1.0 + c, 1.0)


def tilt_prioritized_wrench(quad: Quadrotor, gains: TiltGains, g, xi: Array, jets) -> tuple[Array, Array]:
    """The tilt-prioritised attitude law (Brescianini & D'Andrea, IEEE TCST 2018), as PX4's
    ``AttitudeControl::update`` writes it, on the shared outer loop: the reduced attitude ``R_red``
    (the shortest rotation taking ``b3`` to the commanded ``b3_c``, applied to ``R``) first, the
    yaw between ``R_red`` and ``R_c`` weighted by ``yaw_weight``, the error quaternion ``q_e`` of
    ``R^T R_d`` as the rate setpoint ``Omega_sp = P (2 sgn(w_e) v_e) + E Omega_c`` (``E = R^T R_c``),
    and a body-rate loop ``M = J (kOmega (Omega_sp - Omega) + E Omega_c_dot - Omega x E Omega_c) +
    Omega x J Omega`` with Lee's feedforward. Within 1e-6 of a half-turn of the thrust axis the
    shortest arc is undefined and the full attitude is used, as PX4 does."""
    (F, F1, F2), f, b3, _, _ = _outer_loop(quad, gains.kx, gains.kv, g, xi, jets, gains.thrust_limit)
    _, R = g
    Rc, Om_c, Om_c_dot = _attitude_jets(_unit_jets(F, F1, F2), _heading_jets(jets[1]))
    b3c = Rc[:, 2]
    flipped = 1.0 + b3 @ b3c < 1e-12
    R_red = _shortest_arc(b3, b3c) @ R
    mix = R_red.T @ Rc  # a turn about the common thrust axis
    psi = jnp.arctan2(mix[1, 0], mix[0, 0])
    w = gains.yaw_weight * psi
    Rz = jnp.array([[jnp.cos(w), -jnp.sin(w), 0.0], [jnp.sin(w), jnp.cos(w), 0.0], [0.0, 0.0, 1.0]])
    R_d = jnp.where(flipped, Rc, R_red @ Rz)
    q_e = matrix_to_quat(R.T @ R_d)  # (x, y, z, w) with w >= 0: the canonical error
    e = 2.0 * q_e[:3]
    P = gains.kR / gains.kOmega * jnp.array([1.0, 1.0, 1.0 / gains.yaw_weight])
    Om = xi[3:]
    E = R.T @ Rc
    Om_sp = P * e + E @ Om_c
    J = quad.J
    M = (apply_inertia(J, gains.kOmega * (Om_sp - Om) + E @ Om_c_dot - jnp.cross(Om, E @ Om_c))
         + jnp.cross(Om, apply_inertia(J, Om)))
    return f, M


@dataclasses.dataclass(frozen=True)
class RateGains:
    """Gains of :func:`cascade_rates` and the modelled rate loop of :func:`rate_loop_torque`:
    position ``kx, kv`` as in :class:`CascadeGains`; the thrust direction's first-order loop
    ``k_tilt`` (1/s) and the yaw's ``k_yaw`` (1/s); the rate loop's gains ``k_rate`` per body axis
    (1/s), and whether it feeds the setpoint's derivative forward (``feedforward``).

    With the feedforward the linearisation at hover has the double tilt pole ``-k_tilt = -k_rate``
    (the defaults: -23.32, half Lee's ``kOmega``, beside Lee's -23.32 +- 0.42j) and the cascade's
    double yaw pole -10."""

    kx: tuple[float, float, float] = (6.5, 6.5, 15.0)
    kv: tuple[float, float, float] = (4.0, 4.0, 9.0)
    k_tilt: float = 23.32
    k_yaw: float = 10.0
    k_rate: tuple[float, float, float] = (23.32, 23.32, 10.0)
    feedforward: bool = True
    thrust_limit: tuple[float, float] | None = None


def _rate_setpoint(quad: Quadrotor, gains: RateGains, x, v, R, jets):
    """``(f, Omega_sp)``: the thrust, and body rates that move ``b3`` by Corollary 1's first-order
    (gradient) law on S^2 and yaw by ``phi_dot = -k_yaw sin(phi)``. A function of ``(x, v, R)``
    and the jets, not of ``Omega``, so its time derivative needs no angular acceleration."""
    g = (x, R)
    (F, F1, _), f, b3, _, _ = _outer_loop(quad, gains.kx, gains.kv, g, jnp.concatenate([v, jnp.zeros(3)]), jets,
                                         gains.thrust_limit)
    b3c, b3c1, _ = _unit_jets(F, F1, jnp.zeros(3))
    w_c = jnp.cross(b3c, b3c1)  # the horizontal lift's world angular velocity
    # e = R_d^T b3 obeys e_dot = k_tilt (e3 - (e . e3) e): the gradient flow of k_tilt (1 - e . e3)
    b3_dot = jnp.cross(w_c, b3) + gains.k_tilt * (b3c - (b3 @ b3c) * b3)
    w_perp = jnp.cross(b3, b3_dot)
    hj = _heading_jets(jets[1])
    (b1c, b2c), (b1c1, _), _ = _frame_jets((b3, b3_dot, jnp.zeros(3)), (hj[0], hj[1], jnp.zeros(3)))
    phi = jnp.arctan2(R[:, 0] @ b2c, R[:, 0] @ b1c)
    w = _smoothstep((jnp.sum(jnp.cross(b3, hj[0]) ** 2) - YAW_GATE[0]) / (YAW_GATE[1] - YAW_GATE[0]))
    w_par = w * (b1c1 @ b2c - gains.k_yaw * jnp.sin(phi))
    return f, R.T @ (w_perp + w_par * b3)


def cascade_rates(quad: Quadrotor, gains: RateGains, g, xi: Array, jets) -> tuple[Array, Array, Array]:
    """homtrack's cascade for an autopilot's rate loop: the thrust ``f`` (N), a body-rate setpoint
    ``Omega_sp (3,)`` (rad/s) and its time derivative ``Omega_sp_dot (3,)`` (rad/s^2) along the
    closed loop (the vehicle accelerating by ``f``, its attitude turning at ``Omega``; forward mode).

    The thrust direction follows Corollary 1's first-order law on S^2: with ``R_d`` the horizontal
    lift of the commanded direction ``b3_c``, ``e = R_d^T b3`` obeys ``e_dot = k_tilt (e3 - (e . e3)
    e)`` once the body rates are the setpoint, a gradient flow on S^2 whose only other equilibrium
    (``b3 = -b3_c``) is unstable. Yaw obeys ``phi_dot = -k_yaw sin(phi)`` where the heading is
    defined (the gate of :func:`cascade_wrench`)."""
    x, R = g
    v, Om = xi[:3], xi[3:]
    (xd, vd, ad, jd, sd), (psi, psi1, psi2) = jets
    f, Om_sp = _rate_setpoint(quad, gains, x, v, R, jets)
    acc = f / quad.mass * R[:, 2] - quad.gravity * jnp.asarray(E3)
    zero = jnp.zeros_like(psi)
    tangent = (v, acc, R @ hat(Om), ((vd, ad, jd, sd, jnp.zeros(3)), (psi1, psi2, zero)))
    _, Om_sp_dot = jax.jvp(lambda *a: _rate_setpoint(quad, gains, *a)[1], (x, v, R, jets), tangent)
    return f, Om_sp, Om_sp_dot


def rate_loop_torque(quad: Quadrotor, gains: RateGains, Om_sp: Array, Om_sp_dot: Array, Om: Array) -> Array:
    """The modelled autopilot rate loop: ``M = J (k_rate (Omega_sp - Omega) + Omega_sp_dot) + Omega
    x J Omega`` (N m), PX4's proportional rate loop with the gyroscopic term and, where
    ``gains.feedforward``, the setpoint's derivative (without it ``Omega_sp_dot`` is ignored and a
    moving setpoint is tracked with a lag). PX4's integral and derivative terms act on biases
    and noise that this model does not have."""
    ff = Om_sp_dot if gains.feedforward else jnp.zeros(3)
    return apply_inertia(quad.J, jnp.asarray(gains.k_rate) * (Om_sp - Om) + ff) + jnp.cross(Om, apply_inertia(quad.J, Om))


def rate_mode_wrench(quad: Quadrotor, gains: RateGains, g, xi: Array, jets) -> tuple[Array, Array]:
    """:func:`cascade_rates` through :func:`rate_loop_torque`: the wrench ``(f, M)`` the vehicle
    gets in rate mode (the controller ``"homtrack_rates"``)."""
    f, Om_sp, Om_sp_dot = cascade_rates(quad, gains, g, xi, jets)
    return f, rate_loop_torque(quad, gains, Om_sp, Om_sp_dot, xi[3:])


def check_gains(controller: str, gains):
    """``gains`` for ``controller`` (a key of :data:`CONTROLLERS`; ``None`` is the class's
    defaults), or a ``ValueError`` naming what is wrong: the public boundary's check."""
    if controller not in CONTROLLERS:
        raise ValueError(f"controller must be one of {sorted(CONTROLLERS)}, got {controller!r}")
    gains_cls = CONTROLLERS[controller][1]
    gains = gains_cls() if gains is None else gains
    if not isinstance(gains, gains_cls):
        raise ValueError(f"gains must be a {gains_cls.__name__} for controller {controller!r}, got {type(gains).__name__}")
    if isinstance(gains, CascadeGains) and not gains.flip_stiffness >= 0.0:
        raise ValueError(f"gains.flip_stiffness must be >= 0, got {gains.flip_stiffness}")
    return gains


CONTROLLERS = {"homtrack": (cascade_wrench, CascadeGains), "lee": (lee_wrench, LeeGains),
               "tilt": (tilt_prioritized_wrench, TiltGains), "homtrack_rates": (rate_mode_wrench, RateGains)}
