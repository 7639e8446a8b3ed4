"""Corollary 2 on a MuJoCo model's joint group, mapped through Remark 1 with MuJoCo's own M(q).

The model's dynamics (no contacts, no equality constraints) are ``M(q) qacc + c(q, qvel) =
qfrc_passive + qfrc_applied`` with ``c = qfrc_bias`` (Coriolis, centrifugal, gravity). Its kinetic
energy is *not* left-invariant on the joint group (``M`` changes with ``q``), and gravity and
passive forces act: exactly Remark 1's case. With a chosen invariant design metric ``I`` (a
constant SPD ``(nv, nv)`` matrix in the algebra coordinates ``xi = qvel``) the design system is
Euler-Poincare, ``I xi_dot = ad*_xi(I xi) + tau``, and Corollary 2 gives ``tau``. The feedback
transformation (eq. ``feedback_transformation``) makes MuJoCo's body move as the design system:

    qfrc_applied = M(q) a + qfrc_bias - qfrc_passive,   a = I^-1 (ad*_xi(I xi) + tau),

so the closed loop obeys the autonomous error system of Theorem 1 (eq.
``mechanical_error_dynamics``, Corollary 2 with metric ``I``) exactly, to MuJoCo's integration
accuracy, when it is evaluated at every integrator stage (MuJoCo's control callback), and is a
sampled-data controller when it is held over a control period.

:class:`SatelliteController` is Example ``axisymmetric_satellite_example`` on a model of the
satellite: a ball joint with two transverse torque actuators, driven by
:func:`homtrack.satellite.transverse_torque` on the bearing ``y = R e3``.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core import validation
from homtrack.core.shapes import Array
from homtrack.lie.control import errors as group_errors
from homtrack.lie.groups import LieGroup
from homtrack.lie.navigation import NavigationFunction
from homtrack.mujoco.checks import _check_model, check_data
from homtrack.mujoco.force import generalized_force
from homtrack.mujoco.joints import JointLayout, dense_mass_index, layout, to_group

__all__ = ["TrackingController", "SatelliteController", "generalized_force", "error_norms", "design_gains"]


def error_norms(lay: JointLayout, reference: Callable, t: Array, qpos: Array, qvel: Array) -> tuple[Array, Array]:
    """``(|log e|, |xi_e|)`` with ``e = g_d^-1 g`` and ``xi_e = xi - Ad_{e^-1} xi_d`` (eq.
    ``lie_group_error_map``) for one state."""
    g_d, xi_d, _ = reference(t)
    e, xi_e = group_errors(lay.group, to_group(lay, qpos), qvel, g_d, xi_d)
    return jnp.linalg.norm(lay.group.log(e)), jnp.linalg.norm(xi_e)


def _compile(lay, nav, reference, inertia, inertia_inv, damping, index, shift):
    """The controller's compiled calls, with its design data closed over: a call then passes
    only the state (no hashing of static arguments at kHz rates). ``shift``: what the
    integrator's implicit damping adds to the mass matrix in one step (:func:`implicit_damping`)."""

    def dense(M_sparse):
        return jnp.concatenate([M_sparse, jnp.zeros(M_sparse.shape[:-1] + (1,))], -1)[..., index] + shift

    def one(t, qpos, qvel, M_sparse, bias):
        return generalized_force(lay, nav, reference, t, qpos, qvel, dense(M_sparse), bias, inertia, inertia_inv,
                                 damping)

    nq, nv = lay.nq, lay.nv

    def packed(x):
        # One argument (t, qpos, qvel, M, bias) for the per-stage call: converting one array
        # costs microseconds, five of them a third of the call.
        return one(x[0], x[1 : 1 + nq], x[1 + nq : 1 + nq + nv], x[1 + nq + nv : -nv], x[-nv:])

    batch = jax.vmap(one, in_axes=(None, 0, 0, 0, 0))
    errs = jax.vmap(lambda t, q, v: error_norms(lay, reference, t, q, v), in_axes=(None, 0, 0))
    return jax.jit(packed), jax.jit(batch), jax.jit(errs)


@dataclasses.dataclass(frozen=True)
class ImplicitTerms:
    """What MuJoCo's integrator adds to the mass matrix in its step (:func:`implicit_damping`):
    ``shift (nv, nv)``, the constant part ``-h D`` (joint damping), and per position servo on a
    one-dof joint its diagonal entry ``-h kv gear^2`` at ``dofs``, which MuJoCo drops while the
    servo's force is clamped at its ``forcerange`` (``lower``, ``upper``)."""

    shift: np.ndarray
    actuators: np.ndarray
    dofs: np.ndarray
    values: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    def servo_diagonal(self, actuator_force: np.ndarray | None, nv: int) -> np.ndarray:
        """``(*b, nv)``: the servos' diagonal entries at ``actuator_force (*b, nu)`` (all of them
        where it is ``None``: the force ``ctrl`` is about to set, within its range)."""
        if actuator_force is None:
            on = np.ones(self.actuators.shape)
        else:
            f = np.asarray(actuator_force)[..., self.actuators]
            on = ((f > self.lower) & (f < self.upper)).astype(float)
        out = np.zeros(on.shape[:-1] + (nv,))
        for k, j in enumerate(self.dofs):  # a servo a joint: a handful
            out[..., j] += on[..., k] * self.values[k]
        return out

    def full(self, nv: int) -> np.ndarray:
        """``(nv, nv)``: the shift with every servo unclamped."""
        return self.shift + np.diag(self.servo_diagonal(None, nv))


def implicit_damping(model: Any) -> ImplicitTerms:
    """What MuJoCo's integrator adds to the mass matrix in its step, where it integrates the
    velocity derivative ``D`` of the passive and actuator forces implicitly (``v+ = v + h (M - h
    D)^-1 f``). The controller's force is then ``(M - h D) a + ...``, so the step realises the
    design's acceleration ``a`` exactly (explicit Euler of the closed loop).

    ``D`` holds what each integrator treats implicitly: joint damping (``Euler``, unless
    ``mjDSBL_EULERDAMP``; ``implicitfast`` and ``implicit``) and the velocity terms of affine
    actuator biases on one-dof joint transmissions (a position servo's ``kv``; ``implicitfast``
    and ``implicit``), the latter only while the servo's force is not clamped. RK4 treats
    nothing implicitly. A ``RuntimeWarning`` names what ``D`` holds that is left out here
    (tendon damping, fluid forces, velocity-dependent actuators on other transmissions,
    ``implicit``'s Coriolis terms): those keep a first-order error in ``h``."""
    import warnings

    import mujoco

    nv, h, integ = model.nv, float(model.opt.timestep), int(model.opt.integrator)
    D = np.zeros((nv, nv))
    servos: list[tuple[int, int, float, float, float]] = []

    def terms() -> ImplicitTerms:
        a = np.array(servos, dtype=float).reshape(-1, 5)
        return ImplicitTerms(-h * D, a[:, 0].astype(int), a[:, 1].astype(int), -h * a[:, 2], a[:, 3], a[:, 4])

    I = mujoco.mjtIntegrator
    if integ == int(I.mjINT_RK4):
        return terms()
    flags = int(model.opt.disableflags)
    damper = not flags & int(mujoco.mjtDisableBit.mjDSBL_DAMPER)
    if integ == int(I.mjINT_EULER):
        if damper and not flags & int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP):
            D -= np.diag(model.dof_damping)
        return terms()
    if integ not in (int(I.mjINT_IMPLICIT), int(I.mjINT_IMPLICITFAST)):
        warnings.warn(f"integrator {mujoco.mjtIntegrator(integ).name}: its implicit terms are not known to the "
                      "controller, whose force is then realised to first order in the timestep", RuntimeWarning,
                      stacklevel=3)
        return terms()
    if damper:
        D -= np.diag(model.dof_damping)
    left = []
    if damper and model.ntendon and np.any(model.tendon_damping > 0):
        left.append("tendon damping")
    if model.opt.density > 0 or model.opt.viscosity > 0:
        left.append("fluid forces")
    if integ == int(I.mjINT_IMPLICIT):
        left.append("the Coriolis terms of integrator implicit")
    one_dof = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    if model.nu and not flags & int(mujoco.mjtDisableBit.mjDSBL_ACTUATION):
        for i in range(model.nu):
            affine = int(model.actuator_biastype[i]) == int(mujoco.mjtBias.mjBIAS_AFFINE)
            kv = model.actuator_biasprm[i, 2] if affine else 0.0
            gain_v = model.actuator_gainprm[i, 2] if int(model.actuator_gaintype[i]) == int(mujoco.mjtGain.mjGAIN_AFFINE) \
                else 0.0
            if kv == 0 and gain_v == 0:
                continue
            joint = int(model.actuator_trnid[i, 0])
            simple = (int(model.actuator_trntype[i]) == int(mujoco.mjtTrn.mjTRN_JOINT) and gain_v == 0
                      and int(model.jnt_type[joint]) in one_dof
                      and int(model.actuator_dyntype[i]) == int(mujoco.mjtDyn.mjDYN_NONE))
            if simple:
                lo, hi = model.actuator_forcerange[i] if model.actuator_forcelimited[i] else (-np.inf, np.inf)
                gear = float(model.actuator_gear[i, 0])
                servos.append((i, int(model.jnt_dofadr[joint]), kv * gear * gear, lo, hi))
            else:
                left.append(f"actuator {model.actuator(i).name or i}'s velocity terms")
    if left:
        warnings.warn(f"integrator {mujoco.mjtIntegrator(integ).name} treats " + ", ".join(left) + " implicitly; the "
                      "controller does not include them, so its force is realised to first order in the timestep",
                      RuntimeWarning, stacklevel=3)
    return terms()


def design_gains(group: LieGroup, inertia: Any, rate: float) -> tuple[NavigationFunction, np.ndarray]:
    """A navigation function and damping for ``group`` whose linearised error system near the
    reference has every mode near ``rate`` (1/s), critically damped: ``D = 2 rate I`` and per
    factor a navigation function whose stiffness (Hessian at the identity) is ``rate^2`` times
    the diagonal of ``I``'s block (``QuadraticRn``, ``SO3Trace`` with its moments made distinct
    by at most 2%, ``SO2Cosine``). A starting point for tuning, not an optimum.

    Returns ``(nav, damping (dim, dim))``.
    """
    from homtrack.lie.groups import SO2, SO3, Product, Rn
    from homtrack.lie.navigation import ProductSum, QuadraticRn, SO2Cosine, SO3Trace

    rate = validation.positive("rate", rate)
    I = validation.spd("inertia", inertia, group.dim)
    factors = group.factors if isinstance(group, Product) else (group,)
    parts, i = [], 0
    for f in factors:
        s = rate**2 * np.diag(I)[i : i + f.dim]
        i += f.dim
        if isinstance(f, Rn):
            parts.append(QuadraticRn(tuple(s / 2)))
        elif isinstance(f, SO2):
            parts.append(SO2Cosine(float(s[0])))
        elif isinstance(f, SO3):
            s = s * (1.0 + 0.01 * np.argsort(np.argsort(s)))  # distinct moments, order kept
            k = np.maximum(s.sum() / 2 - s, 1e-3 * s.max())  # stiffness tr(K) - k_i = s_i
            parts.append(SO3Trace(tuple(k)))
        else:
            raise ValueError(f"design_gains knows Rn, SO2 and SO3 factors, not {f}")
    nav = parts[0] if len(parts) == 1 else ProductSum(*parts)
    return nav, 2.0 * rate * I


def _check_frictionloss(model: Any, lay: JointLayout, policy: str) -> None:
    if policy not in ("refuse", "ignore"):
        raise ValueError(f"frictionloss must be 'refuse' or 'ignore', got {policy!r}")
    loss = np.asarray(model.dof_frictionloss)
    if policy == "refuse" and np.any(loss > 0):
        names = lay.dof_names()
        dofs = ", ".join(f"{names[i]} ({loss[i]:g})" for i in np.flatnonzero(loss > 0))
        raise ValueError(f"the model has dry friction (frictionloss, N m or N) on {dofs}: MuJoCo's constraint solver "
                         "applies it, the controller cannot cancel it, and the joints stall short of the reference. "
                         "Set model.dof_frictionloss[:] = 0 (or remove frictionloss from the MJCF) to track, or "
                         "pass frictionloss='ignore' to accept the error")


def _warn_wide_hinges(model: Any, lay: JointLayout) -> None:
    """A hinge limited to a range wider than a turn is still one SO(2) factor, which cannot tell
    angles a turn apart: the controller may settle a whole turn from the reference (and read that
    as converged)."""
    import warnings

    wide = [lay.names[j] for j in range(model.njnt) if lay.kinds[j] == "hinge" and not lay.interval(j)
            and model.jnt_limited[j] and model.jnt_range[j, 1] - model.jnt_range[j, 0] > 2 * np.pi + 1e-9]
    if wide:
        warnings.warn(f"hinges {wide} have ranges wider than a full turn; the controller's SO(2) factor identifies "
                      "angles 2 pi apart, so it may settle a whole turn from the reference, within the range "
                      "(factors={name: 'Rn'} takes the angle as a number)", RuntimeWarning, stacklevel=3)


def mass_matrix(model: Any, data: Any) -> np.ndarray:
    """The dense mass matrix ``(nv, nv)`` of ``data`` (current after ``mj_forward`` or inside the
    control callback)."""
    import mujoco

    M = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, M)
    return M


class _JointController:
    """Shared by the controllers: the model's layout, the actuator map, the call checks."""

    model: Any
    layout: JointLayout
    _actuation: tuple[np.ndarray, np.ndarray] | None = None  # ctrl's (moment matrix, its pseudo-inverse)
    _structure: tuple[Any, tuple] | None = None  # ctrl's (model, actuation_structure(model))
    _held_actuation: tuple | None = None  # a held rollout's ctrl: the joint actuators' constant structure
    writes: ClassVar[str] = "qfrc_applied"
    """The ``MjData`` field that :meth:`command` fills (:func:`~homtrack.mujoco.rollout` writes it)."""

    def qfrc(self, model: Any, data: Any) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def qfrc_batch(self, t: float, qpos: Array, qvel: Array, M_sparse: Array, bias: Array,
                   actuator_force: Array | None = None) -> Array:
        raise NotImplementedError  # pragma: no cover - abstract

    def _force(self, model: Any, data: Any, actuated: bool) -> np.ndarray:
        """The whole generalised force, for :meth:`ctrl` to realise through the actuators (a
        subclass whose :meth:`qfrc` subtracts the actuators' own share says how, without it)."""
        return self.qfrc(model, data)

    def check_reference(self, t0: float, t1: float) -> None:
        """A ``ValueError`` if the reference leaves a limited joint's range on ``[t0, t1]`` (s)
        (a subclass with a joint-space reference checks; the default has none to check)."""

    def command(self, model: Any, data: Any) -> np.ndarray:
        """:meth:`qfrc`: what the control callback writes into :attr:`writes`."""
        return self.qfrc(model, data)

    def command_batch(self, t: float, qpos: Array, qvel: Array, M_sparse: Array, bias: Array,
                      actuator_force: Array | None = None) -> Array:
        """:meth:`qfrc_batch`: what a held rollout writes into :attr:`writes` for every state."""
        return self.qfrc_batch(t, qpos, qvel, M_sparse, bias, actuator_force)

    def _check_data(self, model: Any, data: Any) -> None:
        if model.nq != self.layout.nq or model.nv != self.layout.nv:
            raise ValueError(f"model (nq = {model.nq}, nv = {model.nv}) is not the model this controller was made "
                             f"for (nq = {self.layout.nq}, nv = {self.layout.nv})")

    def _forced_dofs(self) -> range | tuple[int, ...]:
        """The degrees of freedom the controller's force can act on (all, unless a subclass says)."""
        return range(self.layout.nv)

    def errors(self, data: Any) -> tuple[float, float]:
        """The controller's ``(position error, velocity error)`` of ``data``'s state at
        ``data.time``: ``(|log e|, |xi_e|)`` for Corollary 2, ``(|y - y_d|, |y_dot - y_d_dot|)``
        for the satellite's bearing."""
        a, b = self.errors_batch(data.time, data.qpos[None], data.qvel[None])
        return float(a[0]), float(b[0])

    def errors_batch(self, t: float, qpos: Array, qvel: Array) -> tuple[Array, Array]:
        """:meth:`errors` ``(N,), (N,)`` for states ``qpos (N, nq)``, ``qvel (N, nv)`` at ``t`` (s)."""
        return self._errors(t, jnp.asarray(qpos), jnp.asarray(qvel))

    def ctrl(self, model: Any, data: Any) -> np.ndarray:
        """Actuator controls ``(nu,)`` realising :meth:`qfrc` through the actuator moment matrix.

        Needs actuators with a fixed gain and no activation dynamics (``motor``, or ``general``
        with ``gaintype="fixed"``, ``biastype`` none or affine, ``dyntype`` none) that span every
        degree of freedom; a ``ValueError`` names the unactuated degrees of freedom otherwise.
        Control limits are MuJoCo's to apply (a clamped control no longer realises the force).
        """
        qfrc = self._force(model, data, actuated=False)  # all of it, through the actuators
        if self._structure is None or self._structure[0] is not model:
            self._structure = (model, actuation_structure(model))
        B, gain, bias = actuation(model, data, self._structure[1])
        # The rank test and the pseudo-inverse change only with the moment matrix, which is
        # constant for joint transmissions: computed again only when it differs.
        cached = self._actuation
        if cached is None or cached[0].shape != B.shape or not np.array_equal(cached[0], B):
            unactuated = [i for i in unactuated_dofs(B) if i in self._forced_dofs()]
            if unactuated:
                raise ValueError(underactuated_message(model, self.layout, B))
            cached = self._actuation = (B.copy(), np.linalg.pinv(B))
        return (cached[1] @ qfrc - bias) / gain


def actuation_structure(model: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What of :func:`actuation` the model alone fixes: ``(gain (nu,), affine (nu,) bool, biasprm
    (nu, 3))``; a ``ValueError`` for actuators the affine map does not describe."""
    import mujoco

    if model.nu == 0:
        raise ValueError("model has no actuators: use qfrc (data.qfrc_applied) instead of ctrl")
    if np.any(model.actuator_dyntype != mujoco.mjtDyn.mjDYN_NONE):
        raise ValueError("actuators with activation dynamics (dyntype != none) are not supported by ctrl")
    if np.any(model.actuator_gaintype != mujoco.mjtGain.mjGAIN_FIXED):
        raise ValueError("actuators need gaintype fixed (e.g. motor) for ctrl")
    gain = model.actuator_gainprm[:, 0].copy()
    if np.any(gain == 0):
        raise ValueError("an actuator has zero gain (gainprm[0] = 0)")
    affine = model.actuator_biastype == mujoco.mjtBias.mjBIAS_AFFINE
    return gain, affine, model.actuator_biasprm[:, :3].copy()


def actuation(model: Any, data: Any, structure: tuple | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(B (nv, nu), gain (nu,), bias (nu,))`` with ``qfrc_actuator = B (gain * ctrl + bias)`` at
    the current state; a ``ValueError`` for actuators this affine map does not describe.
    ``structure``: :func:`actuation_structure` of ``model``, when the caller keeps it."""
    import mujoco

    gain, affine, prm = actuation_structure(model) if structure is None else structure
    B = np.zeros((model.nu, model.nv))
    mujoco.mju_sparse2dense(B, data.actuator_moment, data.moment_rownnz, data.moment_rowadr, data.moment_colind)
    bias = np.where(affine, prm[:, 0] + prm[:, 1] * data.actuator_length + prm[:, 2] * data.actuator_velocity, 0.0)
    return B.T, gain, bias


def underactuated_message(model: Any, lay: JointLayout, B: np.ndarray, tol: float = 1e-9) -> str:
    """Why ``ctrl`` cannot realise an arbitrary generalised force: the directions of ``qfrc`` that
    the actuators (``B (nv, nu)``) cannot produce, by degree of freedom, and what fits instead."""
    names = lay.dof_names()
    U, s, _ = np.linalg.svd(B, full_matrices=True)
    rank = int(np.sum(s > tol * max(1.0, float(s.max(initial=0.0)))))
    null = U[:, rank:]
    reach = 1.0 - np.sum(null * null, axis=1)  # |projection of e_i onto the actuators' range|^2
    none = [names[i] for i in range(lay.nv) if reach[i] < 1e-9]
    text = (f"the model is not fully actuated: its {model.nu} actuator(s) reach {rank} of the {lay.nv} directions of "
            "the generalised force")
    if none:
        text += "; no actuator moves " + ", ".join(none)
    mixed = [u for u in null.T if np.sum(np.abs(u) > 1e-6) > 1]
    if mixed and len(none) < null.shape[1]:
        combos = []
        for u in mixed[:3]:
            big = np.flatnonzero(np.abs(u) > 1e-6)
            combos.append(" + ".join(f"{u[i]:.3g} {names[i]}" for i in big[np.argsort(-np.abs(u[big]))][:4]))
        text += "; and they cannot produce " + "; ".join(combos) + (" (and more)" if len(mixed) > 3 else "")
    try:
        from homtrack.mujoco.multirotor import multirotor

        multirotor(model)
    except ValueError:
        return text + (". homtrack's joint controllers need every direction; a force through qfrc_applied would be one "
                       "the robot cannot produce")
    return text + (". Its actuators are thrusters on one free body: fly it with homtrack.mujoco.MultirotorController "
                   "(the quadrotor's cascade)")


def unactuated_dofs(B: np.ndarray, tol: float = 1e-9) -> list[int]:
    """Degrees of freedom ``i`` whose unit force ``e_i`` is not in the range of ``B (nv, nu)``."""
    nv = B.shape[0]
    if B.shape[1] == 0:
        return list(range(nv))
    U, s, _ = np.linalg.svd(B, full_matrices=False)
    U = U[:, s > tol * max(1.0, float(s.max(initial=0.0)))]
    residual = 1.0 - np.sum(U * U, axis=1)  # |e_i - U U^T e_i|^2
    bad = [i for i in range(nv) if residual[i] > 1e-9]
    if not bad and U.shape[1] < nv:  # rank-deficient with every axis partly reachable
        bad = list(range(nv))
    return bad


class TrackingController(_JointController):
    """Corollary 2 for a MuJoCo model: ``qfrc(model, data)`` makes its joints track ``reference``.

    Args:
        model: a ``mujoco.MjModel`` with joints (free, ball, hinge, slide) and no equality
            constraints; contacts must not act (disable them or keep bodies apart).
        reference: ``reference(t) -> (g_d, xi_d, xi_d_dot)`` on :attr:`group` in ``jax.numpy``
            (a :class:`homtrack.lie.references.GroupCurve`, or any hashable JAX callable).
        nav: a navigation function on :attr:`group` (e.g. a
            :class:`~homtrack.lie.navigation.ProductSum` of per-joint ones).
        damping: ``D``, SPD ``(nv, nv)`` (``nv`` entries: a diagonal).
        inertia: the invariant design metric ``I``, SPD ``(nv, nv)``; default the model's mass
            matrix at ``model.qpos0``.
        actuate: ``"qfrc"`` (default): :func:`~homtrack.mujoco.rollout` writes :meth:`qfrc` into
            ``qfrc_applied``, the model's own actuators compensated; ``"ctrl"``: it writes
            :meth:`ctrl` into ``ctrl``, the force realised through the model's actuators
            (servos included; held, through one-dof joint transmissions).
        factors: per hinge by name, ``"SO2"`` or ``"Rn"`` (:func:`~homtrack.mujoco.layout`;
            default ``"Rn"`` for a limited hinge, whose configuration is an interval).
        frictionloss: ``"refuse"`` (default): a ``ValueError`` for a model with dry friction
            (``frictionloss`` on a joint), which MuJoCo's constraint solver applies and the
            controller cannot cancel; ``"ignore"`` accepts it, and a tracking error of about
            the friction over the controller's stiffness.
        backend: ``"jax"`` (default) or ``"c"``: :meth:`qfrc` calls the same force as generated
            C (:mod:`homtrack.mujoco.native`), compiled at the first call (needs a C compiler:
            the ``RuntimeError`` of :func:`homtrack.codegen.build.compiler` otherwise). The C call
            is guarded: a non-finite or off-manifold state returns the last good force and sets
            :attr:`status` (codes in :mod:`homtrack.codegen.exports`).

    ``controller.group`` is the configuration group (:mod:`homtrack.mujoco.joints`). Set
    ``data.qfrc_applied[:] = controller.qfrc(model, data)`` inside ``mujoco.set_mjcb_control`` for
    the continuous-time controller, or once per control period for a sampled one; or use
    :func:`homtrack.mujoco.rollout`.
    """

    def __init__(self, model: Any, reference: Callable, *, nav: NavigationFunction, damping: Any,
                 inertia: Any = None, backend: str = "jax", factors: dict[str, str] | None = None,
                 frictionloss: str = "refuse", actuate: str = "qfrc") -> None:
        import mujoco

        from homtrack.lie.api import _check_nav

        if actuate not in ("qfrc", "ctrl"):
            raise ValueError(f"actuate must be 'qfrc' or 'ctrl', got {actuate!r}")
        self.actuate = actuate
        self.writes = "qfrc_applied" if actuate == "qfrc" else "ctrl"

        _check_model(model)
        if backend not in ("jax", "c"):
            raise ValueError(f"backend must be 'jax' or 'c', got {backend!r}")
        self.backend = backend
        self._c = None  # the compiled C call, made at the first qfrc with backend="c"
        self.status = 0
        if not callable(reference):
            raise ValueError(f"reference must be callable as reference(t) -> (g_d, xi_d, xi_d_dot), "
                             f"got {type(reference).__name__}")
        self.model = model
        self.layout = layout(model, factors)
        self.group = self.layout.group
        _warn_wide_hinges(model, self.layout)
        _check_frictionloss(model, self.layout, frictionloss)
        _check_nav(self.group, nav)
        self.reference, self.nav = reference, nav
        nv = model.nv
        if inertia is None:
            data = mujoco.MjData(model)
            data.qpos[:] = model.qpos0
            mujoco.mj_forward(model, data)
            inertia = mass_matrix(model, data)
        I = validation.spd("inertia", inertia, nv)
        self.inertia = jnp.asarray(I)
        self.inertia_inv = jnp.asarray(np.linalg.inv(I))
        self.damping = jnp.asarray(validation.spd("damping", damping, nv))
        self.mass_index = jnp.asarray(dense_mass_index(model))
        self.implicit = implicit_damping(model)
        # the servos' diagonal entries go into the sparse M per call (MuJoCo drops a clamped servo's)
        self._diagonal = np.diag(np.asarray(self.mass_index))
        self._one, self._batch, self._errors = _compile(self.layout, nav, reference, self.inertia, self.inertia_inv,
                                                        self.damping, self.mass_index, jnp.asarray(self.implicit.shift))

    def check_reference(self, t0: float, t1: float, samples: int = 401) -> None:
        """A ``ValueError`` naming the joint, the time and the range if the reference leaves a
        limited hinge (taken as ``Rn(1)``) or slide's range anywhere on ``samples`` times over
        ``[t0, t1]`` (s): the controller would drive the joint into its limit."""
        from homtrack.mujoco.joints import from_group

        lay, model = self.layout, self.model
        limited = [j for j in range(model.njnt) if model.jnt_limited[j]
                   and (lay.kinds[j] == "slide" or (lay.kinds[j] == "hinge" and lay.interval(j)))]
        if not limited:
            return
        ts = np.linspace(t0, t1, samples)
        q = np.asarray(jax.vmap(lambda t: from_group(lay, self.reference(t)[0]))(jnp.asarray(ts)))
        for j in limited:
            lo, hi = model.jnt_range[j]
            a = q[:, lay.qposadr[j]]
            out = np.flatnonzero((a < lo) | (a > hi))
            if out.size:
                k = int(out[0])
                raise ValueError(f"the reference leaves joint {lay.names[j]!r}'s range [{lo:g}, {hi:g}] at t = {ts[k]:.3g} s "
                                 f"(it reaches {a[k]:.4g}); keep the reference inside the joint's range")

    def qfrc(self, model: Any, data: Any) -> np.ndarray:
        """The force for ``data.qfrc_applied`` ``(nv,)`` (N m, N) at ``data.time`` for ``data``'s
        state: the design's generalised force, with the mass matrix, bias and passive forces
        ``data`` holds (current inside the control callback; call ``mj_forward`` first
        elsewhere), less what the model's own actuators apply at the current ``ctrl``
        (``qfrc_actuator`` by ``mj_fwdActuation``: position servos, say, pulling towards their
        setpoints). With ``backend="c"``, :attr:`status` is the call's status (0 ok; otherwise
        the last good force was returned)."""
        return self._force(model, data, actuated=model.nu > 0)

    def _force(self, model: Any, data: Any, actuated: bool) -> np.ndarray:
        import mujoco

        self._check_data(model, data)
        if actuated:
            mujoco.mj_fwdActuation(model, data)  # current; MuJoCo recomputes the same after the callback
        if self.backend == "c":  # the generated C guards its inputs itself: a status, and the last good force
            if self._c is None:
                from homtrack.mujoco.cbackend import CBackend

                self._c = CBackend(self)
            qfrc = self._c.from_data(model, data, actuated)
            self.status = self._c.status
            return qfrc
        check_data(model, data)
        known = data.qfrc_bias - data.qfrc_passive
        if actuated:
            known = known - data.qfrc_actuator
        x = np.concatenate([(data.time,), data.qpos, data.qvel, self._step_mass(data.M, data.actuator_force, actuated),
                            known])
        return np.asarray(self._one(x))

    def _step_mass(self, M_sparse: np.ndarray, actuator_force: np.ndarray, actuated: bool) -> np.ndarray:
        """MuJoCo's sparse ``M (*b, nC)`` with the servos' implicit diagonal entries added, as
        clamped at ``actuator_force (*b, nu)`` (``actuated``) or all of them (for ``ctrl``)."""
        if not self.implicit.dofs.size:
            return M_sparse
        extra = self.implicit.servo_diagonal(actuator_force if actuated else None, self.layout.nv)
        out = np.array(M_sparse, dtype=float, copy=True)
        out[..., self._diagonal] += extra
        return out

    def qfrc_batch(self, t: float, qpos: Array, qvel: Array, M_sparse: Array, bias: Array,
                   actuator_force: Array | None = None) -> Array:
        """:meth:`qfrc` for ``N`` states at once from arrays: ``qpos (N, nq)``, ``qvel (N, nv)``,
        MuJoCo's sparse mass matrices ``M_sparse (N, nC)`` (``data.M``), the known forces ``bias =
        qfrc_bias - qfrc_passive - qfrc_actuator (N, nv)`` and the actuators' forces
        ``actuator_force (N, nu)`` (which servos are clamped; :func:`~homtrack.mujoco.rollout`
        passes both)."""
        M = self._step_mass(np.asarray(M_sparse), actuator_force, actuator_force is not None)
        return self._batch(t, qpos, qvel, M, bias)

    def command(self, model: Any, data: Any) -> np.ndarray:
        """:meth:`qfrc` or, with ``actuate="ctrl"``, :meth:`ctrl`."""
        return self.qfrc(model, data) if self.actuate == "qfrc" else self.ctrl(model, data)

    def command_batch(self, t: float, qpos: Array, qvel: Array, M_sparse: Array, bias: Array,
                      actuator_force: Array | None = None) -> Array:
        """:meth:`qfrc_batch`, or with ``actuate="ctrl"`` the controls ``(N, nu)`` that realise the
        whole force through actuators on one-dof joints (their length and velocity are then
        ``gear`` times the joint's)."""
        if self.actuate == "qfrc":
            return self.qfrc_batch(t, qpos, qvel, M_sparse, bias, actuator_force)
        force = np.asarray(self.qfrc_batch(t, qpos, qvel, M_sparse, bias))
        gain, affine, prm, pinv, qadr, dadr, gear = self._joint_actuation()
        length, velocity = gear * np.asarray(qpos)[:, qadr], gear * np.asarray(qvel)[:, dadr]
        servo = np.where(affine, prm[:, 0] + prm[:, 1] * length + prm[:, 2] * velocity, 0.0)
        return (force @ pinv.T - servo) / gain

    def _joint_actuation(self):
        """For held ``ctrl``: the actuation structure with every actuator on a one-dof joint."""
        import mujoco

        model = self.model
        if self._held_actuation is None:
            one_dof = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
            joints = model.actuator_trnid[:, 0]
            bad = [model.actuator(i).name or f"actuator {i}" for i in range(model.nu)
                   if int(model.actuator_trntype[i]) != int(mujoco.mjtTrn.mjTRN_JOINT)
                   or int(model.jnt_type[joints[i]]) not in one_dof]
            if bad:
                raise ValueError(f"a held rollout with actuate='ctrl' needs actuators on hinge or slide joints; {bad} "
                                 "are not: use the control callback (control_dt=None) or actuate='qfrc'")
            gain, affine, prm = actuation_structure(model)
            data = mujoco.MjData(model)
            mujoco.mj_forward(model, data)
            B, _, _ = actuation(model, data, (gain, affine, prm))
            if unactuated_dofs(B):
                raise ValueError(underactuated_message(model, self.layout, B))
            self._held_actuation = (gain, affine, prm, np.linalg.pinv(B), model.jnt_qposadr[joints],
                                    model.jnt_dofadr[joints], model.actuator_gear[:, 0].copy())
        return self._held_actuation

    def to_group(self, qpos: Array) -> Any:
        """``qpos (*b, nq)`` -> an element of :attr:`group`."""
        return to_group(self.layout, qpos)

    def to_velocity(self, qvel: Array) -> Array:
        """``qvel (*b, nv)`` -> the algebra velocity (the same numbers)."""
        from homtrack.mujoco.joints import to_velocity

        return to_velocity(self.layout, qvel)


def satellite_force(lay: JointLayout, reference: Callable, t: Array, qpos: Array, qvel: Array, J1: Array, J3: Array,
                    kp: Array, kd: Array, spin_compensation: bool) -> Array:
    """Body torque ``(tau_1, tau_2, 0)`` for one state of a ball-joint satellite: Corollary 1 with
    ``m = J1`` on the bearing ``y = R e3`` (eq. ``sphere_mechanical_tracking_controller``), the
    Remark 1 spin cancellation, and the torque map of Example ``axisymmetric_satellite_example``.

    The lift is the section of the nearer chart at ``q_d(t)``: Corollary 1's force does not depend
    on where in the fibre the lift sits (:mod:`homtrack.sphere.tracker`), so no lift state is kept.
    """
    from homtrack.satellite import transverse_torque
    from homtrack.sphere import lift as lifts

    R = to_group(lay, qpos)
    q_d, qd_dot, qd_ddot = reference(t)
    Rd = lifts.default_initial(q_d)
    Rd_dot, Rd_ddot = lifts.derivatives(Rd, qd_dot, qd_ddot)
    tau12 = transverse_torque(R, qvel, Rd, Rd_dot, Rd_ddot, J1, J3, kp, kd, spin_compensation)
    return jnp.concatenate([tau12, jnp.zeros(1)])


def satellite_errors(lay: JointLayout, reference: Callable, t: Array, qpos: Array, qvel: Array) -> tuple[Array, Array]:
    """``(|y - y_d|, |y_dot - y_d_dot|)`` of the bearing ``y = R e3`` for one state."""
    from homtrack.satellite import bearing

    y, ydot = bearing(to_group(lay, qpos), qvel)
    q_d, qd_dot, _ = reference(t)
    return jnp.linalg.norm(y - q_d), jnp.linalg.norm(ydot - qd_dot)


def _compile_satellite(lay, reference, J1, J3, kp, kd, spin_compensation):
    def one(t, qpos, qvel):
        return satellite_force(lay, reference, t, qpos, qvel, J1, J3, kp, kd, spin_compensation)

    errs = jax.vmap(lambda t, q, v: satellite_errors(lay, reference, t, q, v), in_axes=(None, 0, 0))
    packed = lambda x: one(x[0], x[1:5], x[5:8])  # noqa: E731  (one argument: see _compile)
    return jax.jit(packed), jax.jit(jax.vmap(one, in_axes=(None, 0, 0))), jax.jit(errs)


class SatelliteController(_JointController):
    """Example ``axisymmetric_satellite_example`` on a MuJoCo satellite: the antenna bearing
    ``y = R e3`` tracks ``reference`` on S^2 with torques about the transverse axes only.

    Args:
        model: a ``mujoco.MjModel`` whose only joint is a ball joint of a body with inertia
            ``diag(J1, J1, J3)`` about its principal axes aligned with the joint frame (read from
            the model), e.g. :func:`homtrack.mujoco.load` ``("satellite")``.
        reference: ``reference(t) -> (q_d, q_d_dot, q_d_ddot)`` on S^2 (``homtrack.references``).
        kp, kd: gains of Corollary 1 with ``m = J1``.
        spin_compensation: cancel the gyroscopic force ``J3 Omega_3 (y x y_dot)`` (Remark 1).

    :meth:`qfrc` is the body torque ``(tau_1, tau_2, 0)`` (the ball joint's generalised force);
    :meth:`ctrl` maps it onto the two transverse actuators.
    """

    def __init__(self, model: Any, reference: Callable, *, kp: float, kd: float, spin_compensation: bool = True) -> None:
        _check_model(model)
        lay = layout(model)
        if lay.kinds != ("ball",):
            raise ValueError(f"a satellite model has one ball joint; this model has joints {list(lay.kinds)}")
        if not callable(reference):
            raise ValueError("reference must be callable as reference(t) -> (q_d, q_d_dot, q_d_ddot) on S^2")
        body = int(model.jnt_bodyid[0])
        J = np.asarray(model.body_inertia[body], dtype=float)
        iquat = np.asarray(model.body_iquat[body], dtype=float)
        if not np.allclose(np.abs(iquat), [1, 0, 0, 0], atol=1e-9) or abs(J[0] - J[1]) > 1e-9 * J.max():
            raise ValueError(f"the satellite body must be axisymmetric about its e3 axis with principal axes along the "
                             f"body frame (J1 = J2); got principal moments {J.tolist()} with axes quaternion "
                             f"{iquat.tolist()}")
        if np.linalg.norm(model.opt.gravity) > 0:
            raise ValueError("the satellite model must have no gravity (Example 1 is torque-free)")
        from homtrack.satellite import _check_inertia

        self.J1, self.J3 = _check_inertia(float(J[0]), float(J[2]))
        self.kp, self.kd = validation.positive("kp", kp), validation.positive("kd", kd)
        self.model, self.layout, self.reference = model, lay, reference
        self.group = lay.group
        self.spin_compensation = bool(spin_compensation)
        self._one, self._batch, self._errors = _compile_satellite(lay, reference, self.J1, self.J3, self.kp, self.kd,
                                                                  self.spin_compensation)

    def _forced_dofs(self) -> tuple[int, ...]:
        return (0, 1)  # the transverse torques; the e3 component is exactly zero

    def qfrc(self, model: Any, data: Any) -> np.ndarray:
        """The body torque ``(3,)`` (N m) at ``data.time``; its third component is exactly 0."""
        self._check_data(model, data)
        check_data(model, data, mass=False)
        return np.asarray(self._one(np.concatenate([(data.time,), data.qpos, data.qvel])))

    def qfrc_batch(self, t: float, qpos: Array, qvel: Array, M_sparse: Array, bias: Array,
                   actuator_force: Array | None = None) -> Array:
        """:meth:`qfrc` for ``N`` states (``M_sparse`` and ``bias`` are not needed: the model is the
        torque-free rigid body the controller was derived for)."""
        return self._batch(t, qpos, qvel)
