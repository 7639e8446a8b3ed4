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
asks for, including from upside down. ``CascadeGains(flip_stiffness=a)`` replaces eq.
``sphere_navigation`` by another navigation function, stiffer only beyond a quarter turn (where
the commanded thrust is negative and no rotor gives it); the thrust-direction error then obeys
Theorem 1's error system with that potential, with the same guarantee. The yaw error obeys
the damped pendulum on S^1 where ``|b3 x heading|^2 >= 0.4`` (not wherever the heading frame
is defined: nearer the heading the loop is blended with spin damping). The position loop and the cascade as a whole carry **no** proof here: their convergence (and what
rotor saturation does to it) is measured, not claimed. The heading is undefined where ``b3`` is
parallel to ``(cos psi, sin psi, 0)`` (the thrust axis horizontal along the heading), as in
Lee 2010; near there the yaw loop is handed over to damping.

:func:`lee_wrench` is the geometric SE(3) controller of Lee, Leok & McClamroch (2010) on the same
outer loop, with the command attitude's rates and accelerations in closed form.

The package holds, from the vehicle up:

* :mod:`~homtrack.quadrotor.plant`: the vehicle (:class:`Quadrotor`: allocation, mixer, rigid-body
  dynamics), :func:`hummingbird`, and the configuration group ``GROUP = R^3 x SO(3)``;
* :mod:`~homtrack.quadrotor.flatness`: flat references (:class:`Hover`, :class:`Circle`,
  :class:`Loop`) and the flatness map :func:`flat_state`;
* :mod:`~homtrack.quadrotor.control`: the cascade (:func:`cascade_wrench`), its S^2 loop
  (:func:`thrust_direction_force`) and Lee 2010 (:func:`lee_wrench`);
* :mod:`~homtrack.quadrotor.closed_loop`: batch rollouts (:func:`simulate`, :func:`random_states`);
* :mod:`~homtrack.quadrotor.rotorpy`: rotorpy's client (extra ``homtrack[rotorpy]``; not imported here).
"""

from homtrack.quadrotor.plant import (
    CRAZYFLIE_MOTOR_LAG,
    E3,
    GROUP,
    MIXERS,
    Quadrotor,
    apply_inertia,
    crazyflie,
    hummingbird,
    mix_thrusts,
)
from homtrack.quadrotor.flatness import (
    _EPS,
    Circle,
    FlatReference,
    Hover,
    Loop,
    _attitude_jets,
    _frame,
    _frame_jets,
    _heading_jets,
    _jets,
    _unit_jets,
    flat_state,
)
from homtrack.quadrotor.control import (
    CONTROLLERS,
    YAW_GATE,
    CascadeGains,
    LeeGains,
    RateGains,
    TiltGains,
    _outer_loop,
    _rate_setpoint,
    _shortest_arc,
    _smoothstep,
    cascade_rates,
    cascade_wrench,
    check_gains,
    lee_wrench,
    limit_thrust_vector,
    rate_loop_torque,
    rate_mode_wrench,
    thrust_direction_force,
    tilt_prioritized_wrench,
)
from homtrack.quadrotor.closed_loop import QuadrotorRollout, _field, _run_chunk, _table_block, random_states, simulate

__all__ = ["Quadrotor", "hummingbird", "FlatReference", "Hover", "Circle", "Loop", "flat_state", "CascadeGains",
           "LeeGains", "TiltGains", "thrust_direction_force", "cascade_wrench", "lee_wrench", "tilt_prioritized_wrench",
           "simulate", "random_states", "QuadrotorRollout", "GROUP", "MIXERS", "RateGains", "cascade_rates",
           "rate_loop_torque", "rate_mode_wrench", "crazyflie", "CRAZYFLIE_MOTOR_LAG", "limit_thrust_vector",
           "mix_thrusts", "apply_inertia", "check_gains"]
