"""``homtrack demo aerial``: the omnidirectional aerial robot (the paper's Fig. 2).

N random initial poses (attitudes uniform on SO(3), upside-down included; angular velocities
up to 10 rad/s; positions within 5 m of the reference's start) track a flipping helix under
Corollary 2 on R^3 x SO(3). The simulated plant is the physical robot with gravity, driven by
the gravity-compensated body wrench.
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

from homtrack import lie, plot
from homtrack.lie.aerial import AerialRobot
from homtrack.lie.navigation import ProductSum, QuadraticRn, SO3Trace
from homtrack.lie.references import FlippingHelix


@dataclasses.dataclass(frozen=True)
class AerialDemoConfig:
    num: int = 500
    seed: int = 0
    max_spin: float = 10.0
    max_offset: float = 5.0
    speed_std: float = 1.0
    t_final: float = 15.0
    dt: float = 1e-3
    save_every: int = 20
    tol: float = 1e-6
    out: str = "out/aerial"


def design(cfg: AerialDemoConfig):
    """The robot, the reference and the gains used by the demo (and its tests)."""
    robot = AerialRobot(mass=1.5, J=(0.03, 0.04, 0.05))
    nav = ProductSum(QuadraticRn((3.0, 3.3, 3.6)), SO3Trace((0.3, 0.4, 0.5)))
    D = np.diag([6.0, 6.3, 6.6, 0.30, 0.32, 0.34])
    return robot, FlippingHelix(), nav, D


def initial_states(cfg: AerialDemoConfig):
    """Positions uniform in the ball of radius ``max_offset`` around the reference's start, linear
    velocities Gaussian (``speed_std`` m/s per axis), attitudes Haar-uniform, angular velocities
    uniform in the ball of radius ``max_spin`` rad/s."""
    k = jax.random.split(jax.random.key(cfg.seed), 6)
    N = cfg.num

    def ball(key_dir, key_r, radius):
        d = jax.random.normal(key_dir, (N, 3))
        d = d / jnp.linalg.norm(d, axis=-1, keepdims=True)
        return radius * jax.random.uniform(key_r, (N, 1)) ** (1 / 3) * d

    x_start = FlippingHelix()(0.0)[0][0]
    x0 = x_start + ball(k[0], k[1], cfg.max_offset)
    R0 = lie.SO3().random(k[2], (N,))
    v0 = cfg.speed_std * jax.random.normal(k[3], (N, 3))
    w0 = ball(k[4], k[5], cfg.max_spin)
    return (x0, R0), jnp.concatenate([v0, w0], -1)


def _trajectory_figure(t, x, R, x_d, path, num=6):
    fig = Figure(figsize=(7, 6), dpi=150)
    ax = fig.add_subplot(projection="3d")
    colors = ["tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink"]
    for i in range(num):
        ax.plot(*x[:, i].T, color=colors[i % 6], lw=0.9)
        for k in np.linspace(0, min(len(t) - 1, len(t) // 3), 7).astype(int):
            for a, c in zip(range(3), ("r", "g", "b")):
                ax.quiver(*x[k, i], *(0.45 * R[k, i][:, a]), color=c, lw=0.8, arrow_length_ratio=0.0)
    # Drawn last so that the converged rollouts, which lie on it, do not hide it.
    ax.plot(*x_d.T, color="k", lw=1.6, ls="--", label="reference helix")
    plot.position_axes_3d(ax, "A few rollouts with body axes (red x, green y, blue z)")
    fig.tight_layout()
    fig.savefig(path)


def run(cfg: AerialDemoConfig) -> dict:
    robot, ref, nav, D = design(cfg)
    g0, xi0 = initial_states(cfg)
    print(f"homtrack demo aerial: {cfg.num} random initial poses of {robot}, tracking {ref}")
    print(f"  positions within {cfg.max_offset} m of the start, attitudes uniform on SO(3), "
          f"|Omega| up to {cfg.max_spin} rad/s; RKMK4, dt = {cfg.dt} s, horizon {cfg.t_final} s")
    start = time.perf_counter()
    out = lie.simulate(robot.group, ref, g0, xi0, inertia=robot.inertia, damping=D, nav=nav,
                       t_final=cfg.t_final, dt=cfg.dt, save_every=cfg.save_every, plant=robot, progress=True)
    jax.block_until_ready(out.xi)
    wall = time.perf_counter() - start
    t = np.asarray(out.t)
    e = out.error
    pos = np.linalg.norm(np.asarray(e[0]), axis=-1)
    att = np.linalg.norm(np.asarray(lie.SO3().log(e[1])), axis=-1)
    loge, xie = np.asarray(out.log_error_norm), np.asarray(out.xi_error_norm)
    converged = (loge[-1] < cfg.tol) & (xie[-1] < cfg.tol)
    upside_down = int(np.sum(np.asarray(g0[1])[:, 2, 2] < 0))
    summary = {
        "num_states": cfg.num,
        "initially_upside_down": upside_down,
        "fraction_converged": float(converged.mean()),
        "tolerance": cfg.tol,
        "worst_final_log_error": float(loge[-1].max()),
        "worst_final_xi_error": float(xie[-1].max()),
        "worst_final_position_error_m": float(pos[-1].max()),
        "worst_final_attitude_error_rad": float(att[-1].max()),
        "wall_time_s_including_compile": wall,
        "config": dataclasses.asdict(cfg),
    }
    print(f"  {upside_down} of {cfg.num} start upside down (body z below the horizon)")
    print(f"  converged (|log e| and |xi_e| < {cfg.tol:g} at t = {cfg.t_final} s): "
          f"{int(converged.sum())}/{cfg.num} = {100 * converged.mean():.1f}%")
    print(f"  worst final error: |log e| = {loge[-1].max():.2e}, |xi_e| = {xie[-1].max():.2e}, "
          f"position {pos[-1].max():.2e} m, attitude {att[-1].max():.2e} rad")
    print(f"  wall time {wall:.2f} s including JIT compilation")
    outdir = Path(cfg.out)
    outdir.mkdir(parents=True, exist_ok=True)
    plot.error_panels(t, [(pos, r"position error $|x - x_d|$ (m)"), (att, r"attitude error $|\log(R_d^T R)|$ (rad)")],
                      outdir / "aerial_errors.png", tol=cfg.tol,
                      title=f"Corollary 2 on R$^3\\times$SO(3), aerial robot with gravity: {cfg.num} rollouts")
    _trajectory_figure(t, np.asarray(out.g[0]), np.asarray(out.g[1]), np.asarray(out.g_d[0]), outdir / "aerial_trajectories.png")
    (outdir / "aerial_summary.json").write_text(json.dumps(summary, indent=2))
    for name in ("aerial_errors.png", "aerial_trajectories.png", "aerial_summary.json"):
        print(f"  wrote {outdir / name}")
    return summary
