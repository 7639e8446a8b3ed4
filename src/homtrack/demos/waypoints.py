"""``homtrack demo waypoints``: references from a planner's waypoints, tracked from random states.

Two planners' outputs become references through :mod:`homtrack.splines`, and the paper's
controllers track them:

* a satellite's antenna slews through six pointing directions on S^2, through both poles: a
  ``SphereSpline`` (degree 5, rest to rest), tracked by the bearing controller of Example 3 on
  the full SO(3) rigid body (:func:`homtrack.satellite.simulate`) from random attitudes and rates;
* the omnidirectional aerial robot flies through pose waypoints that include a full flip about
  its x axis, with no times given: :func:`~homtrack.splines.retime` picks them from speed and
  acceleration limits for a ``GroupSpline`` on ``Product(Rn(3), SO3())`` (degree 5), tracked by
  Corollary 2 with gravity (:func:`homtrack.lie.simulate` with the ``AerialRobot`` plant) from
  random poses.

Figures: the waypoints, the spline and the converging rollouts on the sphere and in space, and
the error curves of every rollout.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.figure import Figure
from scipy.spatial.transform import Rotation

import homtrack.satellite as sat
from homtrack import lie, plot
from homtrack.demos import aerial
from homtrack.lie.groups import SO3, Product, Rn
from homtrack.lie.references import FlippingHelix
from homtrack.splines import GroupSpline, SphereSpline, retime


@dataclasses.dataclass(frozen=True)
class WaypointsDemoConfig:
    num: int = 200
    seed: int = 0
    t_final: float = 40.0
    dt: float = 2e-3
    save_every: int = 50
    tol: float = 1e-6
    out: str = "out/waypoints"


# Six planner directions for the antenna (through the north and the south pole), and when
ANTENNA_TIMES = np.array([0.0, 6.0, 11.0, 18.0, 24.0, 32.0])
ANTENNA_POINTS = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.4], [0.2, 1.0, -0.3], [0.0, 0.0, -1.0],
                           [-1.0, -0.4, 0.2], [0.3, -1.0, 0.6]])

# Pose waypoints of the aerial robot: a climb, a full flip about body x in 90 degree steps, a turn
POSITIONS = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 1.5], [3.0, 0.5, 2.5], [4.0, 1.0, 3.0], [5.0, 1.5, 2.5],
                      [6.0, 2.0, 1.5], [7.0, 4.0, 1.0], [6.0, 7.0, 1.0]])
ROLL_YAW_DEG = np.array([[0, 0], [0, 20], [90, 20], [180, 20], [270, 20], [360, 20], [360, 60], [360, 120]])


def antenna_spline() -> SphereSpline:
    return SphereSpline(ANTENNA_TIMES, ANTENNA_POINTS / np.linalg.norm(ANTENNA_POINTS, axis=1, keepdims=True),
                        degree=5)


# The planner gives the poses only; retime picks the times from these limits
MAX_SPEED = np.array([1.5, 1.5, 1.5, 2.0, 2.0, 2.0])  # m/s per axis of the velocity, rad/s per axis of the rate
MAX_ACCELERATION = 3.0  # bound on |xi_dot| (mixed m/s^2 and rad/s^2)


def pose_spline() -> GroupSpline:
    rot = Rotation.from_euler("zx", ROLL_YAW_DEG[:, ::-1], degrees=True)  # yaw then roll about the new x
    return retime((POSITIONS, rot.as_quat()), group=Product(Rn(3), SO3()), max_speed=MAX_SPEED,
                  max_acceleration=MAX_ACCELERATION, degree=5)


def _sphere_figure(spline, out, path: Path, num: int = 8) -> None:
    fig = Figure(figsize=(6.5, 6.0), dpi=150)
    ax = fig.add_subplot(projection="3d")
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 40), np.linspace(0, np.pi, 20))
    ax.plot_wireframe(np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v), color="0.85", lw=0.4)
    t = np.linspace(ANTENNA_TIMES[0], ANTENNA_TIMES[-1], 600)
    ax.plot(*np.asarray(spline(jnp.asarray(t))[0]).T, color="k", lw=1.8, label="spline through the waypoints")
    y = np.asarray(out.y)
    for i in range(min(num, y.shape[1])):
        ax.plot(*y[:, i].T, lw=0.8, alpha=0.8)
    ax.scatter(*spline.points_on_sphere.T, color="tab:red", s=40, depthshade=False, label="planner's directions",
               zorder=5)
    ax.set_box_aspect((1, 1, 1))
    ax.set_title("Antenna bearing y = R e3: rollouts (colours) join the spline", fontsize=10)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)


def _pose_figure(spline, out, path: Path, num: int = 6) -> None:
    fig = Figure(figsize=(7.0, 6.0), dpi=150)
    ax = fig.add_subplot(projection="3d")
    t = np.linspace(spline.times[0], spline.times[-1], 600)
    ax.plot(*np.asarray(spline(jnp.asarray(t))[0][0]).T, color="k", lw=1.8, label="spline through the poses")
    x = np.asarray(out.g[0])
    for i in range(min(num, x.shape[1])):
        ax.plot(*x[:, i].T, lw=0.8, alpha=0.8)
    R = Rotation.from_euler("zx", ROLL_YAW_DEG[:, ::-1], degrees=True).as_matrix()
    for p, Rk in zip(POSITIONS, R):
        for a, c in zip(range(3), ("r", "g", "b")):
            ax.quiver(*p, *(0.6 * Rk[:, a]), color=c, lw=1.2, arrow_length_ratio=0.0)
    ax.scatter(*POSITIONS.T, color="k", s=20)
    plot.position_axes_3d(ax, "Pose waypoints (body axes: red x, green y, blue z), a flip about x")
    fig.tight_layout()
    fig.savefig(path)


def run(cfg: WaypointsDemoConfig) -> dict:
    outdir = Path(cfg.out)
    outdir.mkdir(parents=True, exist_ok=True)
    key = jax.random.key(cfg.seed)
    k_sat, k_air = jax.random.split(key)

    start = time.perf_counter()
    antenna = antenna_spline()
    print(f"homtrack demo waypoints: the antenna slews through {len(ANTENNA_TIMES)} directions (both poles) in "
          f"{ANTENNA_TIMES[-1]:g} s, a degree-5 SphereSpline (fitted in {time.perf_counter() - start:.1f} s)")
    R0, Om0 = sat.random_states(k_sat, cfg.num, rate_std=1.0)
    s_out = sat.simulate(antenna, R0, Om0, J1=1.0, J3=0.6, kp=4.0, kd=4.0, t_final=cfg.t_final, dt=cfg.dt,
                         save_every=cfg.save_every, progress=True)
    bearing = np.asarray(s_out.position_error)
    sat_ok = bearing[-1] < cfg.tol
    print(f"  satellites (full SO(3) bodies, random attitudes and rates): bearing error < {cfg.tol:g} at "
          f"t = {cfg.t_final:g} s for {int(sat_ok.sum())}/{cfg.num} = {100 * sat_ok.mean():.1f}%, worst "
          f"{bearing[-1].max():.2e}")

    start = time.perf_counter()
    poses = pose_spline()
    print(f"  the aerial robot flies {len(POSITIONS)} pose waypoints with a full flip, a degree-5 GroupSpline on "
          f"R^3 x SO(3) retimed to {MAX_SPEED[0]:g} m/s, {MAX_SPEED[3]:g} rad/s per axis and |xi_dot| <= "
          f"{MAX_ACCELERATION:g}: {poses.times[-1]:.1f} s (fitted in {time.perf_counter() - start:.1f} s)")
    robot, _, nav, D = aerial.design(aerial.AerialDemoConfig())
    g0, xi0 = aerial.initial_states(aerial.AerialDemoConfig(num=cfg.num, seed=cfg.seed + 1))
    g0 = (g0[0] - np.asarray(FlippingHelix()(0.0)[0][0]) + POSITIONS[0], g0[1])  # around the first waypoint
    a_out = lie.simulate(robot.group, poses, g0, xi0, inertia=robot.inertia, damping=D, nav=nav,
                         t_final=cfg.t_final, dt=cfg.dt, save_every=cfg.save_every, plant=robot, progress=True)
    loge, xie = np.asarray(a_out.log_error_norm), np.asarray(a_out.xi_error_norm)
    air_ok = (loge[-1] < cfg.tol) & (xie[-1] < cfg.tol)
    pos = np.linalg.norm(np.asarray(a_out.error[0]), axis=-1)
    att = np.linalg.norm(np.asarray(SO3().log(a_out.error[1])), axis=-1)
    print(f"  aerial robots (random poses within 5 m, spins up to 10 rad/s, gravity): |log e| and |xi_e| < "
          f"{cfg.tol:g} for {int(air_ok.sum())}/{cfg.num} = {100 * air_ok.mean():.1f}%, worst {loge[-1].max():.2e}")

    t_sat, t_air = np.asarray(s_out.t), np.asarray(a_out.t)
    plot.error_panels(t_sat, [(bearing, r"bearing error $|y - y_d|$")], outdir / "waypoints_antenna_errors.png",
                      tol=cfg.tol, title=f"Antenna slew through 6 directions: {cfg.num} satellites")
    plot.error_panels(t_air, [(pos, r"position error (m)"), (att, r"attitude error (rad)")],
                      outdir / "waypoints_aerial_errors.png", tol=cfg.tol,
                      title=f"Pose waypoints with a flip: {cfg.num} aerial robots")
    _sphere_figure(antenna, s_out, outdir / "waypoints_antenna.png")
    _pose_figure(poses, a_out, outdir / "waypoints_aerial.png")
    converged = np.concatenate([sat_ok, air_ok])
    summary = {
        "num_states": cfg.num,
        "fraction_converged": float(converged.mean()),
        "antenna_fraction_converged": float(sat_ok.mean()),
        "aerial_fraction_converged": float(air_ok.mean()),
        "worst_final_bearing_error": float(bearing[-1].max()),
        "worst_final_aerial_log_error": float(loge[-1].max()),
        "worst_final_aerial_xi_error": float(xie[-1].max()),
        "tolerance": cfg.tol,
        "config": dataclasses.asdict(cfg),
    }
    (outdir / "waypoints_summary.json").write_text(json.dumps(summary, indent=2))
    for name in ("waypoints_antenna.png", "waypoints_antenna_errors.png", "waypoints_aerial.png",
                 "waypoints_aerial_errors.png", "waypoints_summary.json"):
        print(f"  wrote {outdir / name}")
    return summary
