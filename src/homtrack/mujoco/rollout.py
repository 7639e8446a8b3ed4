"""Closed-loop rollouts of a MuJoCo model under a homtrack controller, one state or thousands.

Two ways to apply the controller, both MuJoCo's own integration of the model:

* ``control_dt=None``: **continuous time**. The controller runs in MuJoCo's control callback
  (``mujoco.set_mjcb_control``), which MuJoCo calls at every stage of its integrator with
  ``data.time``, ``data.M`` and ``data.qfrc_bias`` current, so with the RK4 integrator the closed
  loop is the continuous-time system integrated by RK4. MuJoCo's callback is one global Python
  function, so the states run one after another.
* ``control_dt=h_c``: a **zero-order hold** (sampled data). Every ``h_c`` seconds (a whole number
  of plant steps) the controller is evaluated for all ``N`` states in one vectorised call and
  held while ``mujoco.batch.Batch`` steps them on a thread pool; after each period the batch
  computes the position and velocity stages at the new state, so the mass matrix and bias forces
  the next period uses are current.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any

import numpy as np

from homtrack.core import validation
from homtrack.core.driver import Progress

__all__ = ["MujocoRollout", "rollout"]


@dataclasses.dataclass(frozen=True)
class MujocoRollout:
    """Saved samples of MuJoCo rollouts; the first sample is the initial state.

    ``t (T,)``; ``qpos (T, N, nq)``, ``qvel (T, N, nv)``; ``position_error (T, N)`` and
    ``velocity_error (T, N)``: the controller's errors (``|log e|`` and ``|xi_e|`` for
    :class:`~homtrack.mujoco.TrackingController`, the bearing's ``|y - y_d|`` and
    ``|y_dot - y_d_dot|`` for :class:`~homtrack.mujoco.SatelliteController`, the centre of mass's
    ``|x - x_d|`` and ``|v - v_d|`` for :class:`~homtrack.mujoco.MultirotorController`);
    ``control_dt``: the hold period (s), ``None`` for the continuous-time callback;
    ``attitude_error (T, N)``: a multirotor's attitude error (rad), ``None`` for the others.
    """

    t: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    position_error: np.ndarray
    velocity_error: np.ndarray
    control_dt: float | None
    attitude_error: np.ndarray | None = None

    @property
    def finite(self) -> np.ndarray:
        """``(N,)``: True for the rollouts whose every saved state is finite."""
        return validation.finite_rollouts(self.qpos, self.qvel)

    def converged(self, tol: float) -> np.ndarray:
        """``(N,)``: final position and velocity errors (and attitude error, where there is one) below ``tol``."""
        ok = self.finite & (self.position_error[-1] < tol) & (self.velocity_error[-1] < tol)
        return ok if self.attitude_error is None else ok & (self.attitude_error[-1] < tol)


def _steps(name: str, duration: float, h: float) -> int:
    k = round(duration / h)
    if k < 1 or abs(k * h - duration) > 1e-9 * max(1.0, duration):
        raise ValueError(f"{name} = {duration:g} s must be a whole number (>= 1) of the model's timestep {h:g} s")
    return k


def rollout(model: Any, controller: Any, qpos0: Any, qvel0: Any, *, t_final: float, control_dt: float | None = None,
            save_every: int | None = None, t0: float = 0.0, nthread: int | None = None,
            progress: bool | None = None) -> MujocoRollout:
    """Roll ``N`` initial states of ``model`` out under ``controller`` with MuJoCo.

    Args:
        model: the ``mujoco.MjModel`` the controller was made for (its integrator and timestep
            are used; RK4 is the accurate choice for continuous time).
        controller: a :class:`~homtrack.mujoco.TrackingController`,
            :class:`~homtrack.mujoco.SatelliteController` (each writes ``qfrc_applied``) or
            :class:`~homtrack.mujoco.MultirotorController` (writes ``ctrl``).
        qpos0, qvel0: ``(nq,)``/``(nv,)`` or ``(N, nq)``/``(N, nv)``; quaternions unit to
            :data:`homtrack.core.validation.MANIFOLD_TOL` (then normalised).
        t_final: horizon (s), a whole number of timesteps.
        control_dt: ``None`` for the continuous-time callback; a hold period (s), a whole number
            of timesteps, for the sampled-data controller.
        save_every: plant steps between saved samples (a multiple of the hold period's steps);
            default about 200 samples.
        t0: the initial time (s); nthread: the batch's threads (default: the CPUs).
        progress: a progress bar on stderr (default: for runs of over 10^6 state-steps).

    Returns:
        :class:`MujocoRollout` with leading ``(T, N)`` (``N = 1`` for one state).
    """
    import mujoco

    lay = controller.layout
    if model.nq != lay.nq or model.nv != lay.nv:
        raise ValueError(f"model (nq = {model.nq}, nv = {model.nv}) is not the controller's model "
                         f"(nq = {lay.nq}, nv = {lay.nv})")
    from homtrack.mujoco.joints import check_qpos

    qpos = check_qpos(lay, "qpos0", qpos0, validation.MANIFOLD_TOL)
    qvel = validation.as_array("qvel0", qvel0, last=lay.nv)
    qpos, qvel = np.atleast_2d(qpos), np.atleast_2d(qvel)
    if qpos.ndim != 2 or qvel.ndim != 2 or qpos.shape[0] != qvel.shape[0]:
        raise ValueError(f"qpos0 and qvel0 must be (nq,), (nv,) or (N, nq), (N, nv) with the same N; got "
                         f"{np.shape(qpos0)} and {np.shape(qvel0)}")
    if qpos.shape[0] == 0:
        raise ValueError("qpos0 holds no states (N = 0)")
    h = float(model.opt.timestep)
    num_steps = _steps("t_final", validation.positive("t_final", t_final), h)
    per = 1 if control_dt is None else _steps("control_dt", validation.positive("control_dt", control_dt), h)
    if save_every is None:
        save_every = per * max(1, round(num_steps / per / 200))
    save_every = validation.positive_int("save_every", save_every)
    if save_every > num_steps:
        raise ValueError(f"save_every = {save_every} must not exceed the {num_steps} steps of the horizon")
    if save_every % per:
        raise ValueError(f"save_every = {save_every} must be a multiple of the {per} plant steps of a control period")
    n = qpos.shape[0]
    if progress is None:
        progress = n * num_steps > 10**6
    _check_actuation(mujoco, model, controller, control_dt)
    controller.check_reference(float(t0), float(t0) + num_steps * h)
    run = _continuous if control_dt is None else _held
    t, Q, V, touched = run(mujoco, model, controller, qpos, qvel, float(t0), h, num_steps, per, save_every, nthread,
                           progress)
    if touched.any():
        import warnings

        first = int(np.flatnonzero(touched)[0])
        warnings.warn(f"contacts acted in {int(touched.sum())} of {n} rollouts (rollout {first} first): the controller "
                      "does not model contact forces, so it tracks only while nothing touches; disable contacts "
                      "(<option><flag contact=\"disable\"/></option>) or keep the bodies apart", RuntimeWarning,
                      stacklevel=2)
    errors = [np.stack(x) for x in zip(*(controller.errors_batch(tk, qk, vk) for tk, qk, vk in zip(t, Q, V)))]
    return MujocoRollout(np.asarray(t), Q, V, errors[0], errors[1], None if control_dt is None else float(control_dt),
                         errors[2] if len(errors) > 2 else None)


def _check_actuation(mujoco, model, controller, control_dt) -> None:
    """Refuse what MuJoCo would silently ignore, and warn of actuators the controller does not own."""
    import warnings

    off = bool(model.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_ACTUATION))
    if off and control_dt is None:
        raise ValueError("the model disables actuation (mjDSBL_ACTUATION, <flag actuation=\"disable\"/>): MuJoCo then "
                         "skips the control callback, so the controller would never run; enable actuation")
    if off and controller.writes == "ctrl":
        raise ValueError("the model disables actuation (mjDSBL_ACTUATION): MuJoCo ignores ctrl, which this controller "
                         "writes; enable actuation")
    if model.nu and not off and control_dt is not None:
        _warn_stiff_servos(mujoco, model, control_dt)
    if controller.writes == "qfrc_applied" and model.nu and not off and control_dt is not None:
        dyn = [model.actuator(i).name or f"actuator {i}" for i in range(model.nu)
               if int(model.actuator_dyntype[i]) != int(mujoco.mjtDyn.mjDYN_NONE)]
        if dyn:
            warnings.warn(f"actuators {dyn} have activation dynamics: held over a control period, the controller "
                          "compensates their force at the period's start only", RuntimeWarning, stacklevel=3)


def _warn_stiff_servos(mujoco, model, control_dt: float) -> None:
    """A servo faster than the hold: within a period its own spring and damper move the joint
    while the controller's command stays as it was at the period's start, so neither a held
    ctrl nor a held compensation realises the design's force."""
    import warnings

    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    from homtrack.mujoco.joints import dense_mass_index

    diag = np.asarray(data.M)[np.diag(dense_mass_index(model))]
    fast = []
    for i in range(model.nu):
        if int(model.actuator_biastype[i]) != int(mujoco.mjtBias.mjBIAS_AFFINE):
            continue
        if int(model.actuator_trntype[i]) != int(mujoco.mjtTrn.mjTRN_JOINT):
            continue
        j = int(model.jnt_dofadr[model.actuator_trnid[i, 0]])
        g2 = float(model.actuator_gear[i, 0]) ** 2
        rate = max(abs(model.actuator_biasprm[i, 2]) * g2 / diag[j], np.sqrt(abs(model.actuator_biasprm[i, 1]) * g2 / diag[j]))
        if rate * control_dt > 0.1:
            fast.append(f"{model.actuator(i).name or f'actuator {i}'} ({rate:.0f} 1/s)")
    if fast:
        warnings.warn(f"servos {fast} are faster than the hold of {control_dt:g} s can follow (rate x period > 0.1): "
                      "within a period they move the joint on their own, so the held controller's force is not "
                      "realised; use the control callback (control_dt=None) or a shorter period", RuntimeWarning,
                      stacklevel=3)


def _continuous(mujoco, model, controller, qpos, qvel, t0, h, num_steps, per, save_every, nthread, progress):
    n = qpos.shape[0]
    num_saves = num_steps // save_every
    Q = np.empty((num_saves + 1, n, model.nq))
    V = np.empty((num_saves + 1, n, model.nv))
    touched = np.zeros(n, dtype=bool)
    bar = Progress(n * num_steps, "mujoco rollout") if progress else None

    def callback(m, d):
        getattr(d, controller.writes)[:] = controller.command(m, d)

    data = mujoco.MjData(model)
    previous = mujoco.get_mjcb_control()
    mujoco.set_mjcb_control(callback)
    try:
        for i in range(n):
            mujoco.mj_resetData(model, data)
            data.time, data.qpos[:], data.qvel[:] = t0, qpos[i], qvel[i]
            Q[0, i], V[0, i] = data.qpos, data.qvel
            for s in range(1, num_saves + 1):
                for _ in range(save_every):
                    mujoco.mj_step(model, data)
                    touched[i] |= data.ncon > 0
                Q[s, i], V[s, i] = data.qpos, data.qvel
                if bar and s % 20 == 0:
                    bar.update(i * num_steps + s * save_every)
            if bar:
                bar.update((i + 1) * num_steps)
    finally:
        mujoco.set_mjcb_control(previous)
    return t0 + h * save_every * np.arange(num_saves + 1), Q, V, touched


def _held(mujoco, model, controller, qpos, qvel, t0, h, num_steps, per, save_every, nthread, progress):
    from mujoco.batch import Batch

    n = qpos.shape[0]
    batch = Batch(model, nsim=n, nthread=nthread or min(n, os.cpu_count() or 1))
    bq, bv, bt = batch.bind("qpos"), batch.bind("qvel"), batch.bind("time")
    ncon = batch.bind("ncon")
    touched = np.zeros(n, dtype=bool)
    applied = batch.bind(controller.writes)
    M, bias, passive = batch.bind("M"), batch.bind("qfrc_bias"), batch.bind("qfrc_passive")
    # The model's own actuators act alongside qfrc_applied: their force at the period's start is
    # known from a full forward pass (the acceleration stage), with the ctrl that will be applied.
    actuated = controller.writes == "qfrc_applied" and model.nu > 0
    actuator = batch.bind("qfrc_actuator") if actuated else 0.0
    force = batch.bind("actuator_force") if actuated else None
    stage = int(mujoco.mjtStage.mjSTAGE_ACC if actuated else mujoco.mjtStage.mjSTAGE_VEL)
    bq[:], bv[:], bt[:] = qpos, qvel, t0
    batch.forward(stage=stage)
    num_periods = num_steps // per
    num_saves = num_steps // save_every
    Q = np.empty((num_saves + 1, n, model.nq))
    V = np.empty((num_saves + 1, n, model.nv))
    Q[0], V[0] = bq, bv
    bar = Progress(num_periods, "mujoco rollout") if progress else None
    every = save_every // per
    for k in range(1, num_periods + 1):
        t = t0 + (k - 1) * per * h
        applied[:] = np.asarray(controller.command_batch(t, bq, bv, M, bias - passive - actuator, force))
        batch.step(nstep=per, stage=stage)
        touched |= np.ravel(ncon) > 0  # at the period's end: a touch within a period can pass unseen
        if k % every == 0:
            Q[k // every], V[k // every] = bq, bv
        if bar and (k % max(1, num_periods // 100) == 0 or k == num_periods):
            bar.update(k)
    errors = [batch.error(i) for i in range(n) if batch.error(i)]
    if errors:
        import warnings

        warnings.warn(f"MuJoCo reported an error in {len(errors)} of {n} simulations, e.g. {errors[0]!r}",
                      RuntimeWarning, stacklevel=3)
    return t0 + h * save_every * np.arange(num_saves + 1), Q, V, touched
