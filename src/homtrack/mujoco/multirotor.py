"""Multirotors in MuJoCo: a thrust-actuated free body flown by :mod:`homtrack.quadrotor`'s controllers.

A multirotor model is one free body (its child bodies welded to it) whose actuators are thrusters:
``motor`` (or fixed-gain ``general``) actuators on sites of the vehicle, each pushing along the
body's ``z`` axis with a yaw moment through ``gear[5]``, as MuJoCo Menagerie's Skydio X2 writes
them. :func:`multirotor` reads from the model what the cascade needs:

* the mass, the centre of mass ``c`` and the full inertia ``J (3, 3)`` about it in the body frame,
  composed over the vehicle's bodies;
* the allocation ``A (4, n)``: ``(f, M) = A T``, the thrust along ``b3`` (N) and the torque about
  the centre of mass (N m) of actuator forces ``T (n,)`` (N), from each actuator's site and gear;
* the thrust range of each actuator, from ``ctrlrange``, ``forcerange`` and the gain.

Actuators may instead be one body thrust and three pure body moments (MuJoCo Menagerie's
Crazyflie 2): each drives one wrench component (:attr:`Multirotor.channels`), and the mixer works
component by component.

With ``x`` the centre of mass, ``m x_ddot = f b3 - m g0 e3`` and ``J Omega_dot = M - Omega x J
Omega`` hold as in :mod:`homtrack.quadrotor`, so the cascade, Lee's controller and the
tilt-prioritised law run unchanged on the model (:class:`MultirotorController`).

**Rank 3.** Where every rotor's yaw moment is a multiple of its roll (or pitch) lever, as on
Menagerie's X2 (spin directions paired along ``y``), ``A`` has rank 3: yaw cannot be commanded on
its own. The mixer then gives yaw up entirely, and the cascade spends the angular acceleration
about ``b3`` (which its thrust-direction loop leaves free) on keeping its torque producible
(``yaw_constraint`` of :func:`~homtrack.quadrotor.cascade_wrench`), so the thrust direction still
obeys Corollary 1's error system exactly while the rotors are unsaturated; the heading drifts.
:class:`MultirotorController` flies the other controllers the same way by default: the vehicle's
own heading as their heading command, and their torque made producible by
:func:`producible_torque`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core.shapes import Array
from homtrack.mujoco.checks import _check_model, check_data
from homtrack.mujoco.joints import layout, to_group
from homtrack.quadrotor.control import CONTROLLERS, _outer_loop, _shortest_arc, check_gains
from homtrack.quadrotor.flatness import FlatReference, flat_state
from homtrack.quadrotor.plant import MIXERS, mix_thrusts

__all__ = ["Multirotor", "multirotor", "MultirotorController", "hover_states"]

_YAW_TOL = 1e-9  # relative residual of the yaw row on the others below which yaw is not independent


@dataclasses.dataclass(frozen=True)
class Multirotor:
    """A MuJoCo multirotor's parameters as :func:`multirotor` reads them (SI units, body frame).

    ``mass`` (kg); ``com (3,)``: the centre of mass from the body's origin (m); ``J (3, 3)``: the
    inertia about it (kg m^2); ``allocation (4, n)``, a column per actuator in MuJoCo's order; ``lower``,
    ``upper (n,)``: each actuator's force range (N); ``gain (n,)``: force per unit ``ctrl``;
    ``yaw``: whether the allocation commands yaw on its own (rank 4); ``mixer``: one of
    :data:`homtrack.quadrotor.MIXERS` (``"tilt_first"``, the saturation-aware one, by default).
    Hashable: it keys the compiled controller."""

    body: str
    mass: float
    com: tuple[float, float, float]
    J: tuple[tuple[float, float, float], ...]
    gravity: float
    allocation: tuple[tuple[float, ...], ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    gain: tuple[float, ...]
    yaw: bool
    mixer: str = "tilt_first"

    @property
    def max_thrust(self) -> float:
        """The collective thrust with every actuator at its upper limit (N)."""
        return float(np.asarray(self.allocation)[0] @ np.asarray(self.upper))

    @property
    def yaw_constraint(self) -> np.ndarray | None:
        """``c (3,)`` with ``c . M = 0`` for every torque the actuators produce (rank 3), else ``None``."""
        if self.yaw:
            return None
        A = np.asarray(self.allocation)
        alpha = np.linalg.lstsq(A[:3].T, A[3], rcond=None)[0]  # M_z = alpha . (f, M_x, M_y)
        return np.array([-alpha[1], -alpha[2], 1.0])

    def right_inverse(self) -> np.ndarray:
        """``(n, 4)``: ``A`` times it is the identity (rank 4), or on ``(f, M_x, M_y)`` with a zero
        yaw column (rank 3); the least-norm actuator forces of each wrench component."""
        A = np.asarray(self.allocation)
        if self.yaw:
            return np.linalg.pinv(A)
        return np.concatenate([np.linalg.pinv(A[:3]), np.zeros((A.shape[1], 1))], axis=1)

    def mix(self, f: Array, M: Array) -> Array:
        """Actuator forces ``(n,)`` (N) for the wrench ``(f, M (3,))``: exact whenever feasible (yaw
        aside at rank 3), else by :attr:`mixer` (:meth:`homtrack.quadrotor.Quadrotor.mix`).

        At rank 3 with four actuators the allocation has a null direction (on the X2, ``(1, -1, 1,
        -1)``: no force, no torque); a wrench whose least-norm forces leave the limits is
        realised along it where some shift fits. With more actuators than the wrench has rows,
        "feasible" means the least-norm forces are within the limits."""
        if self.channels is not None:
            return self._mix_channels(f, M)
        lo, hi = jnp.asarray(self.lower), jnp.asarray(self.upper)
        Ainv = self.right_inverse()
        T = mix_thrusts(Ainv, lo, hi, f, M, self.mixer)
        null = self._null_direction()
        if null is None:
            return T
        exact = jnp.asarray(Ainv) @ jnp.concatenate([jnp.reshape(f, (1,)), M])
        n = jnp.asarray(null)
        a, b = (lo - exact) / n, (hi - exact) / n  # the shifts lambda with exact + lambda n in range
        lam_lo, lam_hi = jnp.max(jnp.minimum(a, b)), jnp.min(jnp.maximum(a, b))
        shifted = exact + jnp.clip(0.0, lam_lo, lam_hi) * n
        return jnp.where(lam_lo <= lam_hi, shifted, T)

    @property
    def channels(self) -> tuple[int, ...] | None:
        """Where each actuator drives one wrench component alone and each component has one
        actuator (Menagerie's Crazyflie 2: a body thrust and three body moments at one site),
        the component of each actuator (0 thrust, 1-3 the torque about x, y, z); else ``None``."""
        A = np.asarray(self.allocation)
        nonzero = np.abs(A) > 0
        if A.shape[1] != 4 or not (nonzero.sum(axis=0) == 1).all() or not (nonzero.sum(axis=1) == 1).all():
            return None
        return tuple(int(np.flatnonzero(col)[0]) for col in nonzero.T)

    def _mix_channels(self, f: Array, M: Array) -> Array:
        """Actuator forces for independent channels: the torque about x and y scaled together into
        its box (its direction kept: the thrust direction's loop first), the thrust and the yaw
        torque each clipped into theirs. Exact whenever feasible."""
        A = np.asarray(self.allocation)
        rows = np.asarray(self.channels)
        a = A[rows, np.arange(4)]  # wrench component = a * actuator force
        lo_w = np.minimum(a * np.asarray(self.lower), a * np.asarray(self.upper))
        hi_w = np.maximum(a * np.asarray(self.lower), a * np.asarray(self.upper))
        lo_c, hi_c = np.empty(4), np.empty(4)  # the bounds per wrench component
        lo_c[rows], hi_c[rows] = lo_w, hi_w
        w = jnp.concatenate([jnp.reshape(f, (1,)), M])
        tilt = w[1:3]
        room = jnp.where(tilt > 0, hi_c[1:3] / jnp.where(tilt > 0, tilt, 1.0),
                         jnp.where(tilt < 0, lo_c[1:3] / jnp.where(tilt < 0, tilt, 1.0), jnp.inf))
        k = jnp.clip(jnp.min(room), 0.0, 1.0)
        wc = jnp.concatenate([jnp.clip(w[:1], lo_c[:1], hi_c[:1]), k * tilt, jnp.clip(w[3:], lo_c[3:], hi_c[3:])])
        return wc[jnp.asarray(rows)] / jnp.asarray(a)

    def _null_direction(self) -> np.ndarray | None:
        """The allocation's null direction at rank 3 with four actuators, every entry nonzero (else ``None``)."""
        A = np.asarray(self.allocation)
        if self.yaw or A.shape[1] != 4:
            return None
        n = np.linalg.svd(A[:3])[2][-1]
        return n if np.all(np.abs(n) > 1e-9) else None

    def to_ctrl(self, T: Array) -> Array:
        """MuJoCo's ``ctrl (n,)`` for actuator forces ``T (n,)``."""
        return T / jnp.asarray(self.gain)


def _subtree(model: Any, root: int) -> list[int]:
    out = []
    for b in range(model.nbody):
        a = b
        while a > 0 and a != root:
            a = int(model.body_parentid[a])
        if a == root:
            out.append(b)
    return out


def multirotor(model: Any, *, mixer: str = "tilt_first") -> Multirotor:
    """Read a multirotor from a ``mujoco.MjModel`` (the module notes say what it must be).

    A ``ValueError`` names what does not fit: a joint other than the one free joint, gravity off
    ``-z``, an actuator that is not a thruster on the vehicle (its transmission, gain, bias,
    dynamics or direction), thrusters that cannot tilt the vehicle, or cannot lift it."""
    import mujoco

    _check_model(model)
    if mixer not in MIXERS:
        raise ValueError(f"mixer must be one of {MIXERS}, got {mixer!r}")
    if model.njnt != 1 or int(model.jnt_type[0]) != int(mujoco.mjtJoint.mjJNT_FREE):
        kinds = [mujoco.mjtJoint(int(k)).name for k in model.jnt_type]
        raise ValueError(f"a multirotor model is one free body (one free joint); this model has joints {kinds}")
    g = np.asarray(model.opt.gravity, dtype=float)
    if not (abs(g[0]) < 1e-12 and abs(g[1]) < 1e-12 and g[2] < 0):
        raise ValueError(f"model.opt.gravity must point along -z (the cascade's convention), got {g}")
    body = int(model.jnt_bodyid[0])
    data = mujoco.MjData(model)
    data.qpos[:7] = (0, 0, 0, 1, 0, 0, 0)
    mujoco.mj_kinematics(model, data)
    Rb, xb = data.xmat[body].reshape(3, 3), data.xpos[body]
    bodies = _subtree(model, body)
    masses = model.body_mass[bodies]
    mass = float(masses.sum())
    if mass <= 0:
        raise ValueError("the vehicle's bodies have no mass")
    p = (data.xipos[bodies] - xb) @ Rb  # body-frame centres of mass
    com = masses @ p / mass
    J = np.zeros((3, 3))
    for k, b in enumerate(bodies):
        Ri = Rb.T @ data.ximat[b].reshape(3, 3)
        r = p[k] - com
        J += Ri @ np.diag(model.body_inertia[b]) @ Ri.T + masses[k] * (r @ r * np.eye(3) - np.outer(r, r))
    cols, lower, upper, gains = [], [], [], []
    for a in range(model.nu):
        name = model.actuator(a).name or f"actuator {a}"
        if int(model.actuator_trntype[a]) != int(mujoco.mjtTrn.mjTRN_SITE) or model.actuator_trnid[a, 1] != -1:
            raise ValueError(f"{name}: a thruster acts through a site (no refsite); this actuator's transmission is "
                             f"{mujoco.mjtTrn(int(model.actuator_trntype[a])).name}")
        site = int(model.actuator_trnid[a, 0])
        if int(model.site_bodyid[site]) not in bodies:
            raise ValueError(f"{name}: its site is not on the vehicle's body {model.body(body).name!r}")
        if int(model.actuator_gaintype[a]) != int(mujoco.mjtGain.mjGAIN_FIXED) or model.actuator_gainprm[a, 0] <= 0:
            raise ValueError(f"{name}: a thruster needs a fixed positive gain (a motor), got gaintype "
                             f"{int(model.actuator_gaintype[a])}, gainprm[0] = {model.actuator_gainprm[a, 0]}")
        if int(model.actuator_biastype[a]) != int(mujoco.mjtBias.mjBIAS_NONE):
            raise ValueError(f"{name}: a thruster has no bias force (biastype none)")
        if int(model.actuator_dyntype[a]) not in (int(mujoco.mjtDyn.mjDYN_NONE), int(mujoco.mjtDyn.mjDYN_FILTER),
                                                  int(mujoco.mjtDyn.mjDYN_FILTEREXACT)):
            raise ValueError(f"{name}: a thruster's dynamics are none or a first-order filter (motor lag), got "
                             f"{mujoco.mjtDyn(int(model.actuator_dyntype[a])).name}")
        Rs = Rb.T @ data.site_xmat[site].reshape(3, 3)
        gear = model.actuator_gear[a]
        force, moment = Rs @ gear[:3], Rs @ gear[3:]
        pure_moment = np.linalg.norm(force) == 0 and np.linalg.norm(moment) > 0  # a body moment (Menagerie's cf2)
        if not pure_moment and (force[2] <= 0 or np.linalg.norm(force[:2]) > 1e-9 * np.linalg.norm(force)):
            raise ValueError(f"{name}: a thruster pushes along the body's +z axis (or an actuator is a pure body "
                             f"moment); its force per unit is {force}, its moment {moment}")
        lever = (data.site_xpos[site] - xb) @ Rb - com
        cols.append(np.concatenate([[force[2]], np.cross(lever, force) + moment]))
        gain = float(model.actuator_gainprm[a, 0])
        lo, hi = -np.inf, np.inf
        if model.actuator_ctrllimited[a]:
            lo, hi = gain * model.actuator_ctrlrange[a]
        if model.actuator_forcelimited[a]:
            lo, hi = max(lo, model.actuator_forcerange[a, 0]), min(hi, model.actuator_forcerange[a, 1])
        lower.append(float(lo))
        upper.append(float(hi))
        gains.append(gain)
    if not cols:
        raise ValueError("the model has no actuators: a multirotor needs thrusters")
    A = np.stack(cols, axis=1)
    rows = A[:3] / np.linalg.norm(A[:3], axis=1, keepdims=True).clip(1e-300)
    if np.linalg.matrix_rank(rows, tol=1e-9) < 3:
        raise ValueError("the thrusters cannot produce a collective thrust with independent roll and pitch torques "
                         f"(the allocation's first three rows have rank < 3): the vehicle cannot tilt\nA =\n{A}")
    alpha = np.linalg.lstsq(A[:3].T, A[3], rcond=None)[0]
    yaw = bool(np.linalg.norm(A[:3].T @ alpha - A[3]) > _YAW_TOL * max(np.linalg.norm(A[3]), 1e-300))
    if not yaw and abs(alpha[0]) > _YAW_TOL * np.linalg.norm(alpha):
        raise ValueError("the thrusters' yaw torque is tied to the collective thrust; the cascade needs it tied "
                         "to roll and pitch at most")
    vehicle = Multirotor(model.body(body).name or f"body {body}", mass, tuple(com), tuple(map(tuple, J)),
                         float(-g[2]), tuple(map(tuple, A)), tuple(lower), tuple(upper),
                         tuple(gains), yaw, mixer)
    moments = np.abs(A[0]) == 0
    if moments.any() and vehicle.channels is None:
        raise ValueError("pure body-moment actuators fly only as one thrust and three moments (one actuator a "
                         f"wrench component, as Menagerie's Crazyflie 2); this allocation mixes them with thrusters"
                         f"\nA =\n{A}")
    d = vehicle.right_inverse()[:, 0]
    if vehicle.channels is None and np.any(d <= 0):
        raise ValueError("the centre of mass is outside the thrusters' support: hovering needs some actuator "
                         f"below zero thrust (per newton of collective thrust: {d})")
    if not np.all(np.isfinite(vehicle.upper)):
        raise ValueError("every thruster needs an upper limit (ctrlrange or forcerange): the mixer works within them")
    if vehicle.max_thrust <= mass * vehicle.gravity:
        raise ValueError(f"the thrusters' maximum collective thrust {vehicle.max_thrust:.4g} N cannot lift the weight "
                         f"{mass * vehicle.gravity:.4g} N")
    return vehicle


def _state(vehicle: Multirotor, lay, qpos: Array, qvel: Array):
    """``((x, R), (v, Omega))`` of the centre of mass, for one state."""
    xo, R = to_group(lay, qpos)
    c = jnp.asarray(vehicle.com)
    Om = qvel[3:]
    # MuJoCo's free joint: qvel = (world velocity of the body's origin, body angular velocity)
    return (xo + R @ c, R), jnp.concatenate([qvel[:3] + R @ jnp.cross(Om, c), Om])


def _own_heading(vehicle: Multirotor, gains: Any, g, xi: Array, jets) -> Array:
    """The heading angle ``psi`` (rad) whose command attitude is the vehicle's own attitude turned
    by the shortest arc from ``b3`` to the commanded ``b3_c``: then the controller sees no yaw
    error, only tilt. (``b1_c`` is the heading projected orthogonally to ``b3_c``; the horizontal
    ``h = u - (u_z / b3c_z) b3_c`` projects onto any ``u`` orthogonal to ``b3_c``.)"""
    (F, _, _), _, b3, _, _ = _outer_loop(vehicle, gains.kx, gains.kv, g, xi, jets, gains.thrust_limit)
    b3c = F / jnp.linalg.norm(F)
    u = _shortest_arc(b3, b3c) @ g[1][:, 0]
    z = jnp.where(jnp.abs(b3c[2]) > 1e-9, b3c[2], 1e-9)  # a horizontal thrust command: any heading
    h = u - (u[2] / z) * b3c
    return jnp.arctan2(h[1], h[0])


def producible_torque(J: Any, M: Array, c: Array) -> Array:
    """The torque ``M (3,)`` (N m, body) made producible at rank 3 (``c . M = 0``, ``c`` the
    :attr:`Multirotor.yaw_constraint`) by changing only the angular acceleration about ``b3``:
    ``M - (c . M) / (c . J e3) J e3``, with ``J (3, 3)`` about the centre of mass (kg m^2). The
    angular acceleration perpendicular to ``b3`` is the one ``M`` asked for, exactly: what the
    cascade's ``yaw_constraint`` does, for any controller's torque."""
    Je3 = jnp.asarray(J)[:, 2]
    c = jnp.asarray(c)
    return M - (c @ M) / (c @ Je3) * Je3


class MultirotorController:
    """One of :data:`homtrack.quadrotor.CONTROLLERS` flying a MuJoCo multirotor along a
    :class:`~homtrack.quadrotor.FlatReference` of its centre of mass, through the vehicle's mixer.

    Args:
        model: a ``mujoco.MjModel`` that :func:`multirotor` accepts.
        reference: a :class:`~homtrack.quadrotor.FlatReference` (hashable; it keys the program).
        controller: ``"homtrack"`` (the cascade, default), ``"lee"``, ``"tilt"`` or
            ``"homtrack_rates"``; ``gains``: its gains class (default: the class's defaults).
        vehicle: a :class:`Multirotor` (default ``multirotor(model)``).
        give_up_yaw: at rank 3, fly every controller as the cascade flies (``True``, default):
            its heading command is the vehicle's own (the command attitude is the vehicle's
            attitude turned by the shortest arc onto ``b3_c``, so there is no yaw error), and its
            torque is made producible by changing only its angular acceleration about ``b3``
            (:func:`producible_torque`), so its tilt loop runs as designed. ``False`` leaves the
            yaw to the mixer, which drops it (the cascade gives yaw up either way).

    ``data.ctrl[:] = controller.command(model, data)`` in ``mujoco.set_mjcb_control`` is the
    continuous-time loop; :func:`homtrack.mujoco.rollout` runs it continuously or held. Errors
    (:meth:`errors_batch`): the centre of mass's position and velocity errors (m, m/s) and the
    attitude error (rad) against the reference's flat attitude, or at rank 3 (no yaw) the angle
    between ``b3`` and the flat thrust direction.
    """

    writes: ClassVar[str] = "ctrl"

    def __init__(self, model: Any, reference: FlatReference, *, controller: str = "homtrack", gains: Any = None,
                 vehicle: Multirotor | None = None, give_up_yaw: bool = True) -> None:
        gains = check_gains(controller, gains)
        wrench = CONTROLLERS[controller][0]
        if not isinstance(reference, FlatReference):
            raise ValueError(f"reference must be a homtrack.quadrotor.FlatReference, got {type(reference).__name__}")
        self.vehicle = multirotor(model) if vehicle is None else vehicle
        if not isinstance(self.vehicle, Multirotor):
            raise ValueError(f"vehicle must be a Multirotor, got {type(self.vehicle).__name__}")
        self.model, self.layout, self.reference, self.controller, self.gains = model, layout(model), reference, \
            controller, gains
        vehicle, lay = self.vehicle, self.layout
        c = vehicle.yaw_constraint
        extra = {} if c is None or controller != "homtrack" else {"yaw_constraint": jnp.asarray(c)}
        yawless = c is not None and controller != "homtrack" and bool(give_up_yaw)

        def one(t, qpos, qvel):
            g, xi = _state(vehicle, lay, qpos, qvel)
            jets = reference(t)
            if yawless:
                jets = (jets[0], (_own_heading(vehicle, gains, g, xi, jets), 0.0 * jets[1][1], 0.0 * jets[1][2]))
            f, M = wrench(vehicle, gains, g, xi, jets, **extra)
            if yawless:
                M = producible_torque(vehicle.J, M, c)
            return vehicle.to_ctrl(vehicle.mix(f, M))

        def errors(t, qpos, qvel):
            (x, R), xi = _state(vehicle, lay, qpos, qvel)
            flat = flat_state(vehicle, reference(t))
            (_, v_d, *_), _ = reference(t)
            if vehicle.yaw:
                E = flat["R"].T @ R
                s = jnp.linalg.norm(jnp.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])) / 2
                angle = jnp.arctan2(s, (jnp.trace(E) - 1) / 2)
            else:
                b3, b3_d = R[:, 2], flat["b3"]
                angle = jnp.arctan2(jnp.linalg.norm(jnp.cross(b3, b3_d)), b3 @ b3_d)
            return jnp.linalg.norm(x - reference.position(t)), jnp.linalg.norm(xi[:3] - v_d), angle

        self._one = jax.jit(one)
        self._batch = jax.jit(jax.vmap(one, in_axes=(None, 0, 0)))
        self._errors = jax.jit(jax.vmap(errors, in_axes=(None, 0, 0)))

    @property
    def group(self):
        return self.layout.group

    def check_reference(self, t0: float, t1: float) -> None:
        """Nothing to check: a free body has no joint limits."""

    def command(self, model: Any, data: Any) -> np.ndarray:
        """``ctrl (nu,)`` for ``data``'s state at ``data.time``; a ``ValueError`` for a non-finite state."""
        check_data(model, data, mass=False)
        return np.asarray(self._one(data.time, jnp.asarray(data.qpos), jnp.asarray(data.qvel)))

    def command_batch(self, t: float, qpos: Array, qvel: Array, M_sparse: Array = None, bias: Array = None,
                      actuator_force: Array = None) -> Array:
        """``ctrl (N, nu)`` for states ``qpos (N, 7)``, ``qvel (N, 6)`` at ``t`` (s); the mass matrix
        and bias forces that :func:`~homtrack.mujoco.rollout` passes are not needed."""
        return self._batch(t, jnp.asarray(qpos), jnp.asarray(qvel))

    def errors_batch(self, t: float, qpos: Array, qvel: Array) -> tuple[Array, Array, Array]:
        """``(position error, velocity error, attitude error)``, each ``(N,)``, at ``t`` (s)."""
        return self._errors(t, jnp.asarray(qpos), jnp.asarray(qvel))


def hover_states(rng: np.random.Generator, n: int, point=(0.0, 0.0, 1.0), *, upside_down: int = 1,
                 flip_margin: float = 0.05, rate_std: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """``(qpos (n, 7), qvel (n, 6))`` with the body's origin at ``point`` (m) and uniform random
    attitudes, the first ``upside_down`` of them ``flip_margin`` (rad) short of upside down about a
    random horizontal axis, at rest but for body rates ``N(0, rate_std^2)`` (rad/s).

    Exactly upside down at rest is the equilibrium that the almost-global guarantee leaves out
    (the thrust direction's antipode, unstable: Corollary 1): a symmetric vehicle started there
    stays there, so the near-flipped starts keep a margin, as any sensor noise would."""
    q = rng.standard_normal((n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    k = min(upside_down, n)
    phi = rng.uniform(0.0, 2 * np.pi, k)
    half = (np.pi - flip_margin) / 2
    q[:k] = np.stack([np.full(k, np.cos(half)), np.sin(half) * np.cos(phi), np.sin(half) * np.sin(phi),
                      np.zeros(k)], axis=1)
    qpos = np.concatenate([np.broadcast_to(np.asarray(point, dtype=float), (n, 3)), q], axis=1)
    qvel = np.concatenate([np.zeros((n, 3)), rate_std * rng.standard_normal((n, 3))], axis=1)
    return qpos, qvel
