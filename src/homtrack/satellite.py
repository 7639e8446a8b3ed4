"""The axisymmetric satellite (Example ``axisymmetric_satellite_example``): output tracking for an
underactuated rigid body through reduction to S^2, with and without spin.

The body has inertia ``J = diag(J1, J1, J3)`` and torques only about its transverse axes e1, e2;
its antenna bearing is ``y = R e3``. Euler's equations give ``Omega_3 = s`` constant and

    J1 Omega_1_dot = (J1 - J3) s Omega_2 + tau_1,     J1 Omega_2_dot = (J3 - J1) s Omega_1 + tau_2.

**Reduction** (derived here; checked in the tests). ``y_dot = R (Omega x e3)`` and
``y x y_dot = R Omega_perp`` with ``Omega_perp = (Omega_1, Omega_2, 0)``. Differentiating again,

    R^T y_ddot = Omega x (Omega x e3) + Omega_dot x e3
               = -|Omega_perp|^2 e3 + (J3 / J1) s Omega_perp + (tau x e3) / J1,

so in the world frame

    J1 y_ddot = -J1 |y_dot|^2 y + R (tau x e3) + J3 s (y x y_dot).

**Torque map.** For a force f on S^2 at y, ``tau = e3 x (R^T f)`` has no e3 component, and
``tau x e3 = R^T f - (y . f) e3``, so ``R (tau x e3) = (I - y y^T) f``: the tangential part of f
is realised exactly. Hence with ``s = 0`` the bearing is the sphere system with metric
``J1 rho`` (the paper's case) and Corollary 1 with ``m = J1`` applies.

**Spin** ``s != 0`` adds the gyroscopic force ``F = J3 s (y x y_dot)``, linear in ``y_dot`` and
workless (``y_dot . F = 0``). The feedback transformation of Remark 1 (eq.
``feedback_transformation``; same metric, so the difference tensor vanishes) is ``f = f' - F``:
with it the same almost-global tracking holds for any constant spin.

The horizontal lift of ``y_d`` for the split ``f = span{hat(e3)}``, ``q = span{hat(e1), hat(e2)}``
is :func:`homtrack.sphere.horizontal_lift` with n = 2 (origin ``e3``): its body velocity has no
e3 component, so it is exactly the attitude a spin-free satellite pointing along ``y_d`` follows.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core import validation as check
from homtrack.core.driver import run_blocks, scan_table, stage_row
from homtrack.core.integrators import RK4
from homtrack.core.shapes import Array, ArrayLike
from homtrack.lie.groups import SO3
from homtrack.lie.plant import rkmk_step
from homtrack.sphere import lift as lifts
from homtrack.sphere.control import tracking_force
from homtrack.sphere.closed_loop import _reference_sample, _table_block

Reference = Callable[[Array], tuple[Array, Array, Array]]

__all__ = ["torque", "transverse_torque", "acceleration", "bearing", "simulate", "SatelliteRollout"]


def bearing(R: Array, Omega: Array) -> tuple[Array, Array]:
    """``y = R e3`` and ``y_dot = R (Omega x e3)``: ``(*b, 3)`` each."""
    e3 = jnp.array([0.0, 0.0, 1.0])
    return R[..., :, 2], jnp.einsum("...ij,...j->...i", R, jnp.cross(Omega, e3))


def transverse_torque(R, Omega, Rd, Rd_dot, Rd_ddot, J1, J3, kp, kd, spin_compensation: bool = True) -> Array:
    """The actuated torque components ``(tau_1, tau_2)``, ``(*b, 2)`` (unchecked core).

    ``f`` = Corollary 1 with ``m = J1`` (eq. ``sphere_mechanical_tracking_controller``), minus the
    gyroscopic force ``J3 s (y x y_dot)`` when ``spin_compensation`` (Remark 1); then
    ``tau = e3 x (R^T f)``, whose first two components are ``(-(R^T f)_2, (R^T f)_1)``.
    """
    y, ydot = bearing(R, Omega)
    f = tracking_force(y, ydot, Rd, Rd_dot, Rd_ddot, kp, kd, J1)
    if spin_compensation:
        f = f - J3 * Omega[..., 2:3] * jnp.cross(y, ydot)
    fb = jnp.einsum("...ji,...j->...i", R, f)
    return jnp.stack([-fb[..., 1], fb[..., 0]], -1)


def acceleration(Omega: Array, tau12: Array, J1: float, J3: float) -> Array:
    """Euler's equations for ``diag(J1, J1, J3)`` with torque ``(tau_1, tau_2, 0)``: ``Omega_dot``.

    The input is the 2-vector of transverse torques: a torque about e3 cannot be expressed.
    """
    s = Omega[..., 2]
    d1 = ((J1 - J3) * s * Omega[..., 1] + tau12[..., 0]) / J1
    d2 = ((J3 - J1) * s * Omega[..., 0] + tau12[..., 1]) / J1
    return jnp.stack([d1, d2, jnp.zeros_like(d1)], -1)


def _check_inertia(J1: float, J3: float) -> tuple[float, float]:
    J1 = check.positive("J1", J1)
    J3 = check.positive("J3", J3)
    if J3 > 2.0 * J1:
        raise ValueError(f"J3 must not exceed J1 + J2 = 2 J1 for a rigid body (triangle inequality), got J1 = {J1}, J3 = {J3}")
    return J1, J3


def torque(R, Omega, Rd, Rd_dot, Rd_ddot, *, J1: float, J3: float, kp: float, kd: float,
           spin_compensation: bool = True) -> Array:
    """Body torque ``(tau_1, tau_2, 0)`` making ``y = R e3`` track the lifted reference.

    Args:
        R, Omega: attitude ``(*b, 3, 3)`` and body angular velocity ``(*b, 3)`` (rad/s).
        Rd, Rd_dot, Rd_ddot: the S^2 lift of the pointing reference now, ``(*b, 3, 3)``.
        J1, J3: transverse and axial moments of inertia (kg m^2), ``0 < J3 <= 2 J1``.
        kp, kd: gains (> 0) of Corollary 1 with ``m = J1``.
        spin_compensation: cancel the gyroscopic force ``J3 Omega_3 (y x y_dot)`` (Remark 1).

    Returns:
        ``(*b, 3)`` with third component exactly 0.
    """
    J1, J3 = _check_inertia(J1, J3)
    kp, kd = check.positive("kp", kp), check.positive("kd", kd)
    R_ = check.as_array("R", R)
    SO3().check("R", R_)
    Om = check.as_array("Omega", Omega, last=3)
    mats = [check.as_array(n, M) for n, M in (("Rd", Rd), ("Rd_dot", Rd_dot), ("Rd_ddot", Rd_ddot))]
    for n, M in zip(("Rd", "Rd_dot", "Rd_ddot"), mats):
        if M.shape[-2:] != (3, 3):
            raise ValueError(f"{n} must have shape (*batch, 3, 3), got {M.shape}")
    SO3().check("Rd", mats[0])
    t12 = _jit_torque(R_, Om, *mats, J1, J3, kp, kd, bool(spin_compensation))
    return jnp.concatenate([t12, jnp.zeros(t12.shape[:-1] + (1,))], -1)


_jit_torque = jax.jit(transverse_torque, static_argnums=9)


@dataclasses.dataclass(frozen=True)
class SatelliteRollout:
    """Saved samples of N full-body rollouts; the first sample is the initial state.

    ``t (T,)``; ``R (T, N, 3, 3)``; ``Omega (T, N, 3)``; ``y, y_dot (T, N, 3)``; ``y_d, yd_dot
    (T, 3)``; ``Rd, Rd_dot (T, 3, 3)``.
    """

    t: Array
    R: Array
    Omega: Array
    y_d: Array
    yd_dot: Array
    Rd: Array
    Rd_dot: Array

    @property
    def finite(self) -> np.ndarray:
        """``(N,)``: True for the rollouts whose every saved state is finite."""
        return check.finite_rollouts(self.R, self.Omega)

    @property
    def y(self) -> Array:
        return self.R[..., :, 2]

    @property
    def y_dot(self) -> Array:
        return bearing(self.R, self.Omega)[1]

    @property
    def error(self) -> Array:
        """Bearing error ``e = Rd^T y`` (eq. ``sphere_error_map``): ``(T, N, 3)``."""
        return jnp.einsum("tji,tnj->tni", self.Rd, self.y)

    @property
    def error_velocity(self) -> Array:
        return jnp.einsum("tji,tnj->tni", self.Rd_dot, self.y) + jnp.einsum("tji,tnj->tni", self.Rd, self.y_dot)

    @property
    def position_error(self) -> Array:
        """``|y - y_d|``: ``(T, N)``."""
        return jnp.linalg.norm(self.y - self.y_d[:, None], axis=-1)

    @property
    def velocity_error(self) -> Array:
        """``|y_dot - yd_dot|``: ``(T, N)``."""
        return jnp.linalg.norm(self.y_dot - self.yd_dot[:, None], axis=-1)

    # The sphere plots read these names.
    @property
    def q(self) -> Array:
        return self.y

    @property
    def q_d(self) -> Array:
        return self.y_d


# The chunk's states are donated: the driver replaces them by the result, which reuses their buffers.
@functools.partial(jax.jit, static_argnames=("save_every", "spin_compensation"), donate_argnames=("R", "Om"))
def _run_chunk(params, table, R, Om, *, save_every: int, spin_compensation: bool):
    """One chunk of satellites, structure-of-arrays (``R (3, 3, C)``, ``Om (3, C)``), through a
    block of the lift table; returns the final states and the samples every ``save_every`` steps."""
    J1, J3, kp, kd, dt = params
    G = SO3()

    def field(ctx, R, Om):
        t12 = transverse_torque(R, Om, *ctx, J1, J3, kp, kd, spin_compensation)
        return acceleration(Om, t12, J1, J3)

    def one(ctx, y):
        return rkmk_step(RK4, G, field, functools.partial(stage_row, ctx), *y, dt)

    step = jax.vmap(one, in_axes=(None, -1), out_axes=-1)
    return scan_table(step, (R, Om), table, save_every)


def simulate(
    reference: Reference,
    R0: ArrayLike,
    Omega0: ArrayLike,
    *,
    J1: float,
    J3: float,
    kp: float,
    kd: float,
    t_final: float,
    dt: float,
    save_every: int = 1,
    spin_compensation: bool = True,
    t0: float = 0.0,
    progress: bool = False,
) -> SatelliteRollout:
    """Full SO(3) rigid-body rollouts of N satellites whose bearing tracks ``reference`` on S^2.

    The plant is the whole body (RKMK4 on SO(3), Euler's equations with transverse torque only),
    not the reduced model. Args as :func:`torque`, plus ``R0 (N, 3, 3)``, ``Omega0 (N, 3)`` (its
    third component is the conserved spin), horizon ``t_final`` (an integer multiple of ``dt``),
    ``save_every`` and ``progress`` as in :func:`homtrack.sphere.simulate`.
    """
    J1, J3 = _check_inertia(J1, J3)
    kp, kd = check.positive("kp", kp), check.positive("kd", kd)
    dt = check.positive("dt", dt)
    t_final = check.positive("t_final", t_final)
    save_every = check.positive_int("save_every", save_every)
    t0 = float(check.as_array("t0", t0, ndim=0))
    R_ = check.as_array("R0", R0, ndim=3)
    SO3().check("R0", R_)
    Om = check.as_array("Omega0", Omega0, ndim=2, last=3)
    if Om.shape[0] != R_.shape[0]:
        raise ValueError(f"Omega0 must have shape ({R_.shape[0]}, 3) like R0, got {Om.shape}")
    num_steps = check.num_steps(t_final, dt, save_every)
    # A float32 reference comes back wrapped: cast to float64 and projected onto TS^2.
    reference = check.check_sphere_reference(reference, (t0, t0 + t_final), 2, num_steps=num_steps).reference
    R_start = lifts.default_initial(check.reference_at(reference, jnp.asarray(t0))[0])
    params = tuple(jnp.asarray(x) for x in (J1, J3, kp, kd, dt))
    out = _rollout(reference, jnp.asarray(R_), jnp.asarray(Om), R_start, params, t0=t0, dt=dt, num_steps=num_steps,
                   save_every=save_every, spin_compensation=bool(spin_compensation), progress=progress)
    check.warn_nonfinite("homtrack.satellite.simulate", out.t, (out.R, out.Omega), reference=reference,
                         steps=(t0, dt, num_steps))
    return out


def _rollout(reference, R0, Omega0, Rd0, params, *, t0, dt, num_steps, save_every, spin_compensation, progress,
             chunk: int = 1024, workers: int | None = None) -> SatelliteRollout:
    """Unchecked core of :func:`simulate`: the lift tabulated per time block and shared by every
    satellite, the satellites in chunks on threads (:func:`homtrack.core.driver.run_blocks`)."""
    t_start, h = jnp.asarray(t0, dtype=jnp.float64), jnp.asarray(dt, dtype=jnp.float64)
    Rd = Rd0
    first = _reference_sample(reference, Rd0, t_start)

    def block(done: int, m: int):
        nonlocal Rd
        table, Rd, ref_samples = _table_block(reference, Rd, t_start + h * (done * save_every), h,
                                              num_steps=m * save_every, save_every=save_every)
        advance = lambda y: _run_chunk(params, table, *y, save_every=save_every,  # noqa: E731
                                       spin_compensation=spin_compensation)
        return advance, ref_samples

    (R, Omega), ref = run_blocks(block, (R0, Omega0), num_samples=num_steps // save_every, save_every=save_every,
                                 chunk=chunk, workers=workers, progress=progress)
    t, yd, yd_dot, Rd_s, Rd_dot = (jnp.concatenate([f[None], x]) for f, x in zip(first, ref))
    return SatelliteRollout(t=t, R=R, Omega=Omega, y_d=yd, yd_dot=yd_dot, Rd=Rd_s, Rd_dot=Rd_dot)


def random_states(key: Array, num: int, *, rate_std: float = 1.0, spin: float = 0.0) -> tuple[Array, Array]:
    """``num`` Haar-uniform attitudes ``(num, 3, 3)`` and body rates ``(num, 3)``: transverse
    components Gaussian with std ``rate_std`` (rad/s, >= 0, else a ValueError), axial component
    ``spin`` (rad/s, either sign)."""
    rate_std = check.nonnegative("rate_std", rate_std)
    k1, k2 = jax.random.split(key)
    R = SO3().random(k1, (num,))
    w = rate_std * jax.random.normal(k2, (num, 2))
    return R, jnp.concatenate([w, jnp.full((num, 1), float(spin))], -1)

