"""The literature's tracking controllers, on the same plants as the paper's, for comparison.

Each controller is written for one state (``vmap`` batches it) with the same signature as the
paper's in :mod:`homtrack.study`, and each says which result it follows. They share the plant,
the gains' meaning (potential ``kp``, damping ``kd``; the same ``P`` and ``D`` on groups where the
method allows) and the reference; they differ in the configuration error and the feedforward.

On S^2 (unit sphere, point mass ``m``: ``m q_ddot = -m |q_dot|^2 q + (I - q q^T) f``):

* :func:`bullo_lewis_sphere`: PD + feedforward with a tracking-error function and a transport map
  (Bullo & Lewis 2004, Thm. 11.29): ``Psi = 1 - q . q_d``, the transport ``T(q, q_d)`` the
  minimal rotation taking ``q_d`` to ``q`` (compatible with Psi; undefined at ``q = -q_d``).
* :func:`lee_sphere`: the S^2 tracking controller in the style of Bullo & Murray 1999 / Lee 2016
  Sec. III (also Wu & Lee's cable-load controllers): ``e_q = q_d x q``, ``e_w = w + q^2 w_d``.
* :func:`spherical_angles`: a PD + feedforward in spherical coordinates ``(theta, phi)`` by computed
  torque, the naive local-coordinates design (singular at the poles).

On SO(3) (``J Omega_dot = J Omega x Omega + tau``) and, for the attitude, the aerial robot:

* :func:`lee_so3`: Lee, Leok & McClamroch 2010's geometric tracking controller.
* :func:`maithripala_so3`: the right error ``E = R_d R^T`` of Maithripala, Berg & Dayawansa 2006
  with a dissipative PD + feedforward in its (spatial) velocity error.
* :func:`euler_angles_so3`: ZYX Euler angles PD + feedforward by computed torque (singular at
  pitch = +-pi/2, gimbal lock).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from homtrack.core.shapes import Array
from homtrack.core.so import hat, vee

# --- S^2 ----------------------------------------------------------------------------------------


def _wrap(a: Array) -> Array:
    """Angles to ``(-pi, pi]``."""
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def _tangent(q: Array, v: Array) -> Array:
    return v - (q @ v) * q


def sphere_transport(q: Array, q_d: Array, v: Array) -> Array:
    """The minimal rotation taking ``q_d`` to ``q``, applied to ``v in T_{q_d} S^2``:
    ``T v = v - (q . v) / (1 + q . q_d) (q + q_d)`` (an isometry onto ``T_q S^2``)."""
    return v - (q @ v) / (1.0 + q @ q_d) * (q + q_d)


def bullo_lewis_sphere(q, qdot, ref, kp, kd, mass):
    """PD + feedforward, Bullo & Lewis 2004 Thm. 11.29 on S^2 with ``Psi = 1 - q . q_d`` and the
    minimal-rotation transport ``T`` (:func:`sphere_transport`):

    ``f = kp (I - q q^T) q_d - kd (qdot - T qdot_d) + m (I - q q^T) d/dt(T qdot_d)``,

    so the velocity error ``v_e = qdot - T qdot_d`` obeys ``D v_e/dt = -(kp/m) grad Psi - (kd/m) v_e``.
    ``T`` is singular at ``q = -q_d``: the guarantee holds where the total error energy stays
    below ``2 kp`` (the level of the antipode), not from almost every state of TS^2."""
    q_d, qd_dot, qd_ddot = ref
    w, w_dot = jax.jvp(sphere_transport, (q, q_d, qd_dot), (qdot, qd_dot, qd_ddot))
    return kp * _tangent(q, q_d) - kd * (qdot - w) + mass * _tangent(q, w_dot)


def lee_sphere(q, qdot, ref, kp, kd, mass):
    """The S^2 tracking controller of Bullo & Murray 1999 / Lee 2016 Sec. III form:

    ``e_q = q_d x q``, ``e_w = w + q^2 w_d`` (``w = q x qdot``, ``w_d = q_d x qd_dot``, ``q^2 = hat(q)^2``),
    angular acceleration ``a = -(kp e_q + kd e_w)/m - (q . w_d) qdot - q^2 w_d_dot``, force ``f = m a x q``.

    Exponential convergence is certified for ``Psi(0) < 2`` and a bounded initial velocity error."""
    q_d, qd_dot, qd_ddot = ref
    w = jnp.cross(q, qdot)
    w_d = jnp.cross(q_d, qd_dot)
    w_d_dot = jnp.cross(q_d, qd_ddot)
    Q = hat(q)
    e_q = jnp.cross(q_d, q)
    e_w = w + Q @ Q @ w_d
    a = -(kp * e_q + kd * e_w) / mass - (q @ w_d) * qdot - Q @ Q @ w_d_dot
    return mass * jnp.cross(a, q)


def _spherical(u: Array) -> Array:
    th, ph = u[0], u[1]
    return jnp.stack([jnp.sin(th) * jnp.cos(ph), jnp.sin(th) * jnp.sin(ph), jnp.cos(th)])


def _spherical_chart(q: Array, qdot: Array) -> tuple[Array, Array]:
    """``(theta, phi)`` (polar angle from +z, azimuth) and their rates; ``phi_dot = .../sin(theta)``."""
    th = jnp.arccos(jnp.clip(q[2], -1.0, 1.0))
    ph = jnp.arctan2(q[1], q[0])
    e_th = jnp.stack([jnp.cos(th) * jnp.cos(ph), jnp.cos(th) * jnp.sin(ph), -jnp.sin(th)])
    e_ph = jnp.stack([-jnp.sin(ph), jnp.cos(ph), jnp.zeros_like(ph)])
    return jnp.stack([th, ph]), jnp.stack([qdot @ e_th, (qdot @ e_ph) / jnp.sin(th)])


def spherical_angles(q, qdot, ref, kp, kd, mass):
    """Local-coordinates PD + feedforward by computed torque in ``(theta, phi)``:

    ``u_ddot = u_d_ddot - (kp/m)(u - u_d) - (kd/m)(u_dot - u_d_dot)`` (``phi`` error wrapped to
    ``(-pi, pi]``), realised exactly as ``f = m (I - q q^T) d^2/dt^2 q(u(t))``. Singular at the
    poles (``sin theta = 0``), where ``phi_dot`` and the force are unbounded."""
    q_d, qd_dot, qd_ddot = ref
    u, u_dot = _spherical_chart(q, qdot)
    # The reference's coordinate acceleration: differentiate its chart rates along the reference.
    (ud, ud_dot), (_, ud_ddot) = jax.jvp(_spherical_chart, (q_d, qd_dot), (qd_dot, qd_ddot))
    du = (u - ud).at[1].set(_wrap(u[1] - ud[1]))
    u_ddot = ud_ddot - (kp * du + kd * (u_dot - ud_dot)) / mass

    def velocity(uu):
        return jax.jvp(_spherical, (uu,), (u_dot,))[1]

    q_ddot = jax.jvp(velocity, (u,), (u_dot,))[1] + jax.jvp(_spherical, (u,), (u_ddot,))[1]
    return mass * _tangent(q, q_ddot)


# --- SO(3) ---------------------------------------------------------------------------------------


def lee_so3(R, Omega, ref, J, kR, kOmega, G=None):
    """Lee, Leok & McClamroch 2010 (eq. (20) there, attitude part), with the weighted error
    function ``Psi = tr(G (I - R_d^T R)) / 2`` of Lee's later papers (``G = I`` is the 2010 one):

    ``e_R = vee(G R_d^T R - R^T R_d G)/2``, ``e_W = W - R^T R_d W_d``,
    ``tau = -kR e_R - kW e_W + W x J W - J (hat(W) R^T R_d W_d - R^T R_d W_d_dot)``.

    Almost-global exponential attractiveness is shown for ``Psi(0) < 2`` with a bounded velocity
    error; ``J (3, 3)``; ``kR`` a scalar, ``kOmega`` a scalar or ``(3, 3)``, ``G (3, 3)`` SPD.
    With ``G = 2 K``, ``kR = 1``, ``kOmega = D`` the torque is Corollary 2's for ``P = tr(K (I - E))``
    and damping ``D`` minus ``(J xi_e) x xi_e`` (tested): the same linearisation at the reference."""
    R_d, W_d, W_d_dot = ref
    E = R_d.T @ R
    GE = E if G is None else G @ E
    e_R = 0.5 * vee(GE - GE.T)
    Wd_b = E.T @ W_d
    e_W = Omega - Wd_b
    damping = kOmega @ e_W if jnp.ndim(kOmega) == 2 else kOmega * e_W
    return -kR * e_R - damping + jnp.cross(Omega, J @ Omega) - J @ (jnp.cross(Omega, Wd_b) - E.T @ W_d_dot)


def maithripala_so3(R, Omega, ref, J, K, D):
    """Right error ``E = R_d R^T`` (Maithripala, Berg & Dayawansa 2006). ``E_dot = E hat(eta)`` with
    ``eta = R (W_d - W)``; the computed torque makes ``eta_dot = -zeta_K(E) - D eta`` for
    ``P(E) = tr(K (I - E))``, ``zeta_K(E) = 2 vee(K E)`` (so ``|eta|^2/2 + P`` is non-increasing):

    ``W_dot = W_d_dot + W x W_d - R^T eta_dot``, ``tau = J W_dot + W x J W``."""
    R_d, W_d, W_d_dot = ref
    E = R_d @ R.T
    eta = R @ (W_d - Omega)
    eta_dot = -2.0 * vee(K @ E) - D @ eta
    W_dot = W_d_dot + jnp.cross(Omega, W_d) - R.T @ eta_dot
    return J @ W_dot + jnp.cross(Omega, J @ Omega)


def _zyx(R: Array) -> Array:
    """ZYX Euler angles ``(roll, pitch, yaw)`` with ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    return jnp.stack([jnp.arctan2(R[2, 1], R[2, 2]), -jnp.arcsin(jnp.clip(R[2, 0], -1.0, 1.0)),
                      jnp.arctan2(R[1, 0], R[0, 0])])


def _zyx_rate_matrix(u: Array) -> Array:
    """``W = B(u) u_dot`` (body rates from ZYX Euler rates); singular at pitch = +-pi/2."""
    r, p = u[0], u[1]
    sr, cr, sp, cp = jnp.sin(r), jnp.cos(r), jnp.sin(p), jnp.cos(p)
    z = jnp.zeros_like(r)
    return jnp.stack([jnp.stack([1.0 + z, z, -sp]), jnp.stack([z, cr, sr * cp]), jnp.stack([z, -sr, cr * cp])])


def _euler_state(R, Omega):
    u = _zyx(R)
    return u, jnp.linalg.solve(_zyx_rate_matrix(u), Omega)


def euler_angles_so3(R, Omega, ref, J, Kp, Kd):
    """ZYX Euler-angle PD + feedforward by computed torque:
    ``u_ddot = u_d_ddot - Kp (u - u_d) - Kd (u_dot - u_d_dot)`` (angle errors wrapped),
    ``W_dot = B(u) u_ddot + B_dot u_dot``, ``tau = J W_dot + W x J W``. Singular at gimbal lock."""
    R_d, W_d, W_d_dot = ref
    u, u_dot = _euler_state(R, Omega)
    (ud, ud_dot), (_, ud_ddot) = jax.jvp(_euler_state, (R_d, W_d), (R_d @ hat(W_d), W_d_dot))
    du = _wrap(u - ud)
    u_ddot = ud_ddot - Kp @ du - Kd @ (u_dot - ud_dot)
    B, B_dot = jax.jvp(_zyx_rate_matrix, (u,), (u_dot,))
    W_dot = B @ u_ddot + B_dot @ u_dot
    return J @ W_dot + jnp.cross(Omega, J @ Omega)
