"""``homtrack demo mujoco``: homtrack's controllers on the shipped MuJoCo models.

For each model (the satellite of Example 1, the omnidirectional aerial robot under gravity, a
spherical double pendulum under gravity, a three-axis gimbal) N random initial states (uniform
attitudes and hinge angles, speeds of a few rad/s) track a reference: with MuJoCo's control
callback (continuous time, MuJoCo's RK4), and as a sampled-data controller held at
``--control-rate`` Hz for a larger batch stepped by ``mujoco.batch``. Prints the converged
fraction and the worst error per model; writes error figures, the hold residual against the
control rate, and frames of the MuJoCo scene (rendered by MuJoCo where headless OpenGL works,
``MUJOCO_GL=egl``; otherwise the body frames drawn by matplotlib).

Then the 7-joint arm on its position servos (``--arm``; implicitfast, as Menagerie ships its arms)
tracks a joint sinusoid through ``ctrl`` from ``--n`` postures. Then the shipped quadrotors
(``--quadrotors``: the X2-like vehicle, whose allocation has rank 3,
and the Crazyflie-like one) fly home with the cascade (:class:`homtrack.mujoco.MultirotorController`)
from ``--batch`` random attitudes, a tenth of them 0.05 rad short of upside down, at their own
thrust limits, held at ``--control-rate`` Hz; a strip of frames shows the most nearly flipped one.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; read when mujoco is imported

import jax.numpy as jnp
import numpy as np
from matplotlib.figure import Figure

from homtrack.lie.groups import SO2, SO3
from homtrack.lie.references import FlippingHelix, GroupCurveFromPosition
from homtrack.references import Loxodrome

MODELS = ("satellite", "aerial_robot", "double_pendulum", "gimbal")


@dataclasses.dataclass(frozen=True)
class MujocoDemoConfig:
    num: int = 3
    batch: int = 64
    seed: int = 0
    t_final: float = 10.0
    control_rate: float = 500.0
    speed: float = 3.0
    tol: float = 1e-7
    models: tuple[str, ...] = MODELS
    arm: bool = True
    quadrotors: tuple[str, ...] = ("x2", "crazyflie")
    quadrotor_tol: float = 0.02
    out: str = "out/mujoco"


def pendulum_position(t):
    """The double pendulum's reference: both links swinging, the upper one also turning."""
    e = jnp.eye(3)
    return (SO3().exp(0.6 * jnp.sin(0.8 * t) * e[0]) @ SO3().exp(0.4 * t * e[2]),
            SO3().exp(0.5 * jnp.sin(1.1 * t) * e[1]))


def gimbal_position(t):
    """The gimbal's reference: a steady yaw sweep with pitch and roll oscillations."""
    return (SO2().exp(jnp.array([0.8 * t])), SO2().exp(jnp.array([0.5 * jnp.sin(t)])),
            SO2().exp(jnp.array([0.3 * jnp.cos(1.3 * t)])))


ARM_AMPLITUDE = (0.4, 0.3, 0.4, 0.3, 0.4, 0.3, 0.4)
ARM_FREQUENCY = (0.9, 1.1, 0.7, 1.3, 1.0, 0.8, 1.2)


def arm_reference(model):
    """The 7-joint arm's reference: every joint swinging about the model's ``home`` keyframe
    (amplitudes :data:`ARM_AMPLITUDE` rad, frequencies :data:`ARM_FREQUENCY` rad/s), inside
    the joints' ranges; on the arm's group (limited hinges: ``Rn(1)`` each)."""
    import homtrack.mujoco as hm

    home = np.asarray(model.key_qpos[0], dtype=float)
    amp, w = np.asarray(ARM_AMPLITUDE), np.asarray(ARM_FREQUENCY)

    def position(t):
        return tuple(jnp.reshape(home[i] + amp[i] * jnp.sin(w[i] * t), (1,)) for i in range(7))

    return GroupCurveFromPosition(position, hm.layout(model).group)


def arm_controller(model, rate: float = 8.0, actuate: str = "ctrl"):
    """The arm on its servos: :func:`arm_reference`, the diagonal of M at ``home`` as the design
    metric and :func:`homtrack.mujoco.design_gains` at ``rate`` (1/s)."""
    import mujoco

    import homtrack.mujoco as hm

    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_forward(model, data)
    inertia = np.diag(np.diag(hm.mass_matrix(model, data)))
    nav, damping = hm.design_gains(hm.layout(model).group, inertia, rate=rate)
    return hm.TrackingController(model, arm_reference(model), nav=nav, damping=damping, inertia=inertia,
                                 actuate=actuate)


def design(name: str, rate: float = 4.0):
    """``(model, controller)`` for a shipped model: its reference, a diagonal design metric (the
    diagonal of M at ``qpos0``) and :func:`homtrack.mujoco.design_gains` at ``rate`` (1/s)."""
    import mujoco

    import homtrack.mujoco as hm

    model = hm.load(name)
    if name == "satellite":
        return model, hm.SatelliteController(model, Loxodrome(), kp=rate**2, kd=2 * rate)
    group = hm.layout(model).group
    ref = {"aerial_robot": FlippingHelix(), "double_pendulum": GroupCurveFromPosition(pendulum_position, group),
           "gimbal": GroupCurveFromPosition(gimbal_position, group)}[name]
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    inertia = np.diag(np.diag(hm.mass_matrix(model, data)))
    nav, damping = hm.design_gains(group, inertia, rate=rate)
    return model, hm.TrackingController(model, ref, nav=nav, damping=damping, inertia=inertia)


def random_states(model, rng: np.random.Generator, n: int, speed: float) -> tuple[np.ndarray, np.ndarray]:
    """``(qpos (n, nq), qvel (n, nv))``: Haar-uniform quaternions, hinge angles uniform on the
    circle, free-joint positions N(0, 1) m, slides N(0, 0.1^2) m, velocities N(0, speed^2)."""
    import homtrack.mujoco as hm

    lay = hm.layout(model)
    q = np.zeros((n, model.nq))
    for kind, a in zip(lay.kinds, lay.qposadr):
        if kind in ("free", "ball"):
            s = a + 3 if kind == "free" else a
            u = rng.standard_normal((n, 4))
            q[:, s : s + 4] = u / np.linalg.norm(u, axis=1, keepdims=True)
            if kind == "free":
                q[:, a : a + 3] = rng.standard_normal((n, 3))
        elif kind == "hinge":
            q[:, a] = rng.uniform(-np.pi, np.pi, n)
        else:
            q[:, a] = 0.1 * rng.standard_normal(n)
    return q, speed * rng.standard_normal((n, model.nv))


RENDERED = "MuJoCo renderer"


def _frames(model, qpos: np.ndarray, path: Path, times: np.ndarray, render: bool = True, lookat=None) -> str:
    """A strip of frames of one rollout: MuJoCo's renderer if it starts (and ``render``), else
    body frames. Once a renderer has failed to start, the caller passes ``render=False``: a second
    attempt in the same process can abort it (GLFW without a display)."""
    import mujoco

    data = mujoco.MjData(model)
    try:
        if not render:
            raise RuntimeError("rendering unavailable in this process")
        renderer = mujoco.Renderer(model, 240, 320)
        cam = mujoco.MjvCamera()
        mujoco.mjv_defaultFreeCamera(model, cam)
        cam.distance, cam.elevation = 1.6 * model.stat.extent, -20.0
        images = []
        for q in qpos:
            data.qpos[:] = q
            mujoco.mj_forward(model, data)
            cam.lookat[:] = data.xpos[1] if lookat is None else lookat  # the root body: the pivot, or the flyer
            renderer.update_scene(data, camera=cam)
            images.append(renderer.render().copy())
        renderer.close()
        how = RENDERED
    except Exception:  # no headless OpenGL here: draw the body frames instead
        images, how = None, "matplotlib body frames (MuJoCo rendering unavailable)"
    fig = Figure(figsize=(2.2 * len(qpos), 2.4), dpi=120)
    for k, q in enumerate(qpos):
        if images is not None:
            ax = fig.add_subplot(1, len(qpos), k + 1)
            ax.imshow(images[k])
            ax.set_axis_off()
        else:
            ax = fig.add_subplot(1, len(qpos), k + 1, projection="3d")
            data.qpos[:] = q
            mujoco.mj_kinematics(model, data)
            for b in range(1, model.nbody):
                for a, c in zip(range(3), ("r", "g", "b")):
                    ax.quiver(*data.xpos[b], *(0.2 * data.xmat[b].reshape(3, 3)[:, a]), color=c,
                              arrow_length_ratio=0.0)
            ax.set_axis_off()
        ax.set_title(f"t = {times[k]:.1f} s", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    return how


def _quadrotor_figure(runs: dict, path: Path, tol: float, rate: float) -> None:
    fig = Figure(figsize=(10, 2.6 * len(runs)), dpi=120)
    for r, (name, out) in enumerate(runs.items()):
        for c, (err, label) in enumerate(((out.position_error, "|x - x_d| (m)"), (out.attitude_error, "attitude (rad)"))):
            ax = fig.add_subplot(len(runs), 2, 2 * r + c + 1)
            ax.semilogy(out.t, np.maximum(err, 1e-12), lw=0.7, color="tab:blue", alpha=0.5)
            ax.axhline(tol, color="k", ls=":", lw=0.8, label=f"tolerance {tol:g}")
            ax.set_title(f"{name}: cascade held at {rate:g} Hz, {err.shape[1]} states", fontsize=9)
            ax.set_xlabel("t (s)")
            ax.set_ylabel(label)
            ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path)


def drive_arm(cfg: MujocoDemoConfig, outdir: Path, summary: dict, render: bool = True) -> bool:
    """The 7-joint arm on its position servos (``ctrl``), implicitfast as shipped, from ``cfg.num``
    postures near ``home``: the worst error over the last 2 s of a 6 s sinusoid; fills ``summary``.
    Returns whether MuJoCo's renderer is still worth trying."""
    import homtrack.mujoco as hm

    model = hm.load("arm7")
    ctrl = arm_controller(model)
    rng = np.random.default_rng(cfg.seed)
    qpos = np.asarray(model.key_qpos[0]) + 0.1 * rng.standard_normal((cfg.num, model.nq))
    start = time.perf_counter()
    out = hm.rollout(model, ctrl, qpos, 0.1 * rng.standard_normal((cfg.num, model.nv)), t_final=6.0)
    wall = time.perf_counter() - start
    worst = float(out.position_error[out.t > 4.0].max())
    summary["arm"] = {"states": cfg.num, "integrator": "implicitfast", "timestep_s": float(model.opt.timestep),
                      "worst_error_last_2s_rad": worst, "wall_s": wall}
    print(f"  arm7 (7 hinges on position servos, implicitfast at {model.opt.timestep * 1e3:g} ms): {cfg.num} postures "
          f"track a joint sinusoid through ctrl, worst |q - q_d| over the last 2 s {worst:.1e} rad (first order in "
          f"the step) in {wall:.1f} s")
    stride = max(1, (out.t.size - 1) // 5)
    how = _frames(model, out.qpos[::stride, 0], outdir / "mujoco_arm7_frames.png", out.t[::stride], render,
                  lookat=(0.2, 0.0, 0.5))
    summary["arm"]["frames"] = how
    return how == RENDERED


def fly_quadrotors(cfg: MujocoDemoConfig, outdir: Path, summary: dict, render: bool = True) -> bool:
    """The shipped quadrotors from random attitudes (the module notes); fills ``summary``.
    Returns whether MuJoCo's renderer is still worth trying (``render`` as :func:`_frames`)."""
    import homtrack.mujoco as hm
    from homtrack.quadrotor import Hover

    runs = {}
    for name in cfg.quadrotors:
        model = hm.load(name)
        ctrl = hm.MultirotorController(model, Hover((0.0, 0.0, 1.0)))
        qpos, qvel = hm.hover_states(np.random.default_rng(cfg.seed), cfg.batch, upside_down=max(1, cfg.batch // 10))
        h = 1.0 / cfg.control_rate
        per = round(h / model.opt.timestep)
        start = time.perf_counter()
        out = hm.rollout(model, ctrl, qpos, qvel, t_final=cfg.t_final, control_dt=h,
                         save_every=per * max(1, round(0.05 / h)))
        wall = time.perf_counter() - start
        ok = out.converged(cfg.quadrotor_tol)
        v = ctrl.vehicle
        summary["quadrotors"][name] = {
            "mass_kg": v.mass, "yaw_commandable": v.yaw, "max_thrust_N": v.max_thrust, "states": cfg.batch,
            "converged": int(ok.sum()), "worst_final_position_error_m": float(out.position_error[-1].max()),
            "worst_final_attitude_error_rad": float(out.attitude_error[-1].max()),
            "largest_excursion_m": float(out.position_error.max()), "wall_s": wall}
        print(f"  {name:16s} {v.mass:.3g} kg, yaw {'commanded' if v.yaw else 'given up (allocation of rank 3)'}: "
              f"{int(ok.sum())}/{cfg.batch} within {cfg.quadrotor_tol:g} m and rad at {cfg.t_final:g} s (worst "
              f"{out.position_error[-1].max():.1e} m, {out.attitude_error[-1].max():.1e} rad; largest excursion "
              f"{out.position_error.max():.2f} m) in {wall:.1f} s")
        flipped = int(np.argmax(out.attitude_error[0]))
        picks = [int(np.argmin(np.abs(out.t - t))) for t in (0.0, 0.3, 0.6, 0.9, 1.2, 1.8, 3.0, cfg.t_final)]
        how = _frames(model, out.qpos[picks, flipped], outdir / f"mujoco_{name}_frames.png", out.t[picks], render)
        summary["quadrotors"][name]["frames"] = how
        render = how == RENDERED
        runs[name] = out
    if runs:
        _quadrotor_figure(runs, outdir / "mujoco_quadrotors.png", cfg.quadrotor_tol, cfg.control_rate)
    return render


def _errors_figure(runs: dict, path: Path, tol: float, rate: float) -> None:
    fig = Figure(figsize=(10, 2.6 * len(runs)), dpi=120)
    for r, (name, (cont, held)) in enumerate(runs.items()):
        for c, (out, label) in enumerate(((cont, "control callback (continuous)"), (held, f"held at {rate:g} Hz"))):
            ax = fig.add_subplot(len(runs), 2, 2 * r + c + 1)
            pe = np.maximum(out.position_error, 1e-16)
            ax.semilogy(out.t, pe, lw=0.7, color="tab:blue", alpha=0.6)
            ax.axhline(tol, color="k", ls=":", lw=0.8, label=f"tolerance {tol:g}")
            ax.set_title(f"{name}: {label}, {pe.shape[1]} states", fontsize=9)
            ax.set_xlabel("t (s)")
            ax.set_ylabel("|y - y_d|" if name == "satellite" else "|log e|")
            ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path)


def _hold_figure(rates, residual, path: Path) -> None:
    fig = Figure(figsize=(4.5, 3.4), dpi=120)
    ax = fig.add_subplot()
    ax.loglog(rates, residual, "o-", label="measured (worst over the batch, last 2 s)")
    ax.loglog(rates, residual[0] * rates[0] / np.asarray(rates), "k--", lw=0.8, label="first order, ∝ 1/rate")
    ax.set_xticks(rates, [f"{r:g}" for r in rates])
    ax.set_yticks(residual, [f"{r:.2g}" for r in residual])
    ax.minorticks_off()  # the log axes' default minor labels (3x10^2 ...) collide
    ax.set_xlabel("control rate (Hz)")
    ax.set_ylabel("residual |log e|")
    ax.set_title("Zero-order hold residual, double pendulum", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)


def run(cfg: MujocoDemoConfig) -> dict:
    import mujoco

    import homtrack.mujoco as hm

    unknown = [m for m in cfg.models if m not in MODELS]
    if unknown:
        raise ValueError(f"models must be among {MODELS}, got {unknown}")
    unknown = [m for m in cfg.quadrotors if m not in hm.QUADROTORS]
    if unknown:
        raise ValueError(f"quadrotors must be among {hm.QUADROTORS}, got {unknown}")
    rng = np.random.default_rng(cfg.seed)
    outdir = Path(cfg.out)
    outdir.mkdir(parents=True, exist_ok=True)
    print(f"homtrack demo mujoco (MuJoCo {mujoco.__version__}): {cfg.num} random states per model with the control "
          f"callback, {cfg.batch} held at {cfg.control_rate:g} Hz, horizon {cfg.t_final} s")
    summary: dict = {"tolerance": cfg.tol, "models": {}, "quadrotors": {}, "config": dataclasses.asdict(cfg)}
    runs, converged_all, render = {}, [], True
    for name in cfg.models:
        model, ctrl = design(name)
        qpos, qvel = random_states(model, rng, max(cfg.num, cfg.batch), cfg.speed)
        if name == "satellite":
            qvel[:, 2] = 0.0  # no initial spin about the antenna axis (Example 1)
        start = time.perf_counter()
        cont = hm.rollout(model, ctrl, qpos[: cfg.num], qvel[: cfg.num], t_final=cfg.t_final)
        wall_cont = time.perf_counter() - start
        start = time.perf_counter()
        held = hm.rollout(model, ctrl, qpos[: cfg.batch], qvel[: cfg.batch], t_final=cfg.t_final,
                          control_dt=1.0 / cfg.control_rate)
        wall_held = time.perf_counter() - start
        ok = cont.converged(cfg.tol)
        converged_all.append(ok)
        late = held.t >= cfg.t_final - 2.0
        summary["models"][name] = {
            "group": str(ctrl.group), "nv": int(model.nv),
            "callback_converged": int(ok.sum()), "callback_states": cfg.num,
            "callback_worst_final_position_error": float(cont.position_error[-1].max()),
            "callback_worst_final_velocity_error": float(cont.velocity_error[-1].max()),
            "held_rate_hz": cfg.control_rate, "held_states": cfg.batch,
            "held_worst_residual_last_2s": float(held.position_error[late].max()),
            "held_finite": int(held.finite.sum()),
            "wall_s_callback": wall_cont, "wall_s_held_batch": wall_held,
        }
        print(f"  {name:16s} {str(ctrl.group):28s} callback: {int(ok.sum())}/{cfg.num} below {cfg.tol:g} "
              f"(worst {cont.position_error[-1].max():.1e}) in {wall_cont:.1f} s; held {cfg.control_rate:g} Hz: "
              f"residual {held.position_error[late].max():.1e} over {cfg.batch} states in {wall_held:.1f} s")
        runs[name] = (cont, held)
        if name == "double_pendulum":
            pendulum = (model, ctrl, qpos[: cfg.batch], qvel[: cfg.batch])
        stride = max(1, (cont.t.size - 1) // 5)
        how = _frames(model, cont.qpos[::stride, 0], outdir / f"mujoco_{name}_frames.png", cont.t[::stride], render)
        summary["models"][name]["frames"] = how
        render = how == RENDERED
    if runs:
        _errors_figure(runs, outdir / "mujoco_errors.png", cfg.tol, cfg.control_rate)
    if "double_pendulum" in cfg.models:
        # The held batch above at the control rate, and the same states at half and twice it.
        model, ctrl, qpos, qvel = pendulum
        rates = [cfg.control_rate / 2, cfg.control_rate, 2 * cfg.control_rate]
        rates = [r for r in rates if round(1.0 / (r * model.opt.timestep)) >= 1]
        residual = []
        for r in rates:
            out = runs["double_pendulum"][1] if r == cfg.control_rate else hm.rollout(
                model, ctrl, qpos, qvel, t_final=cfg.t_final, control_dt=1.0 / r)
            residual.append(float(out.position_error[out.t >= cfg.t_final - 2.0].max()))
        _hold_figure(rates, residual, outdir / "mujoco_hold_residual.png")
        summary["hold_residual"] = dict(zip((f"{r:g} Hz" for r in rates), residual))
        print("  zero-order hold residual (double pendulum): "
              + ", ".join(f"{r:g} Hz {e:.2e}" for r, e in zip(rates, residual)))
    if cfg.arm:
        render = drive_arm(cfg, outdir, summary, render)
    fly_quadrotors(cfg, outdir, summary, render)
    converged = np.concatenate(converged_all) if converged_all else np.zeros(0, bool)
    summary["fraction_converged"] = float(converged.mean()) if converged.size else None
    (outdir / "mujoco_summary.json").write_text(json.dumps(summary, indent=2))
    if converged.size:
        print(f"  converged with the callback: {int(converged.sum())}/{converged.size}")
    print(f"  wrote {outdir}/mujoco_*.png and mujoco_summary.json")
    return summary
