"""``homtrack demo sphere``: the paper's S^2 result (Fig. 1) from random states in TS^2.

N initial states, q uniform on S^2 and qdot an isotropic tangent Gaussian, track a figure-eight
under Corollary 1. Prints the fraction converged, the worst final errors and the wall time;
writes the snapshot figure, the error-vs-time figure and a JSON summary.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import jax
import numpy as np

import homtrack.sphere as hs
from homtrack import plot
from homtrack.sphere.references import FigureEight


@dataclasses.dataclass(frozen=True)
class SphereDemoConfig:
    num: int = 1000
    seed: int = 0
    speed_std: float = 2.0
    kp: float = 4.0
    kd: float = 4.0
    mass: float = 1.0
    t_final: float = 20.0
    dt: float = 1e-3
    save_every: int = 20
    tol: float = 1e-6
    out: str = "out/sphere"


def _convergence_times(t: np.ndarray, err: np.ndarray, tol: float) -> np.ndarray:
    """Per rollout, the first saved time after which the error stays below ``tol`` (inf if never)."""
    above = err > tol
    last_above = np.where(above.any(axis=0), above.shape[0] - 1 - np.argmax(above[::-1], axis=0), -1)
    idx = last_above + 1
    return np.where(idx < t.size, t[np.minimum(idx, t.size - 1)], np.inf)


def run(cfg: SphereDemoConfig) -> dict:
    ref = FigureEight()
    q0, qdot0 = hs.random_states(jax.random.key(cfg.seed), cfg.num, 2, speed_std=cfg.speed_std)
    speeds = np.linalg.norm(np.asarray(qdot0), axis=-1)
    print(f"homtrack demo sphere: {cfg.num} random initial states in TS^2, reference {ref}")
    print(f"  initial speeds {speeds.min():.2f} .. {speeds.max():.2f} rad/s (median {np.median(speeds):.2f}); "
          f"kp = {cfg.kp}, kd = {cfg.kd}, m = {cfg.mass}; RK4, dt = {cfg.dt} s, horizon {cfg.t_final} s")
    start = time.perf_counter()
    out = hs.simulate(ref, q0, qdot0, kp=cfg.kp, kd=cfg.kd, mass=cfg.mass, t_final=cfg.t_final,
                      dt=cfg.dt, save_every=cfg.save_every, progress=True)
    jax.block_until_ready(out.q)
    wall = time.perf_counter() - start
    pos = np.asarray(out.position_error)
    vel = np.asarray(out.velocity_error)
    t = np.asarray(out.t)
    converged = (pos[-1] < cfg.tol) & (vel[-1] < cfg.tol)
    tconv = _convergence_times(t, np.maximum(pos, vel), cfg.tol)
    steps = cfg.num * round(cfg.t_final / cfg.dt)
    summary = {
        "num_states": cfg.num,
        "fraction_converged": float(converged.mean()),
        "tolerance": cfg.tol,
        "worst_final_position_error": float(pos[-1].max()),
        "worst_final_velocity_error": float(vel[-1].max()),
        "median_convergence_time_s": float(np.median(tconv)),
        "max_convergence_time_s": float(np.max(tconv)),
        "wall_time_s_including_compile": wall,
        "state_steps_per_s": steps / wall,
        "config": dataclasses.asdict(cfg),
    }
    print(f"  converged (|q - q_d| and |qdot - qd_dot| < {cfg.tol:g} at t = {cfg.t_final} s): "
          f"{int(converged.sum())}/{cfg.num} = {100 * converged.mean():.1f}%")
    print(f"  worst final error: |q - q_d| = {pos[-1].max():.2e}, |qdot - qd_dot| = {vel[-1].max():.2e} rad/s")
    print(f"  time to stay below {cfg.tol:g}: median {np.median(tconv):.2f} s, max {np.max(tconv):.2f} s")
    print(f"  wall time {wall:.2f} s including JIT compilation ({summary['state_steps_per_s']:.3g} state-steps/s)")
    outdir = Path(cfg.out)
    snap = plot.sphere_snapshots(out, outdir / "sphere_snapshots.png", reference_path=np.asarray(ref(np.linspace(0, 4 * np.pi / ref.omega, 800))[0]),
                                 title=f"Corollary 1 on S$^2$: {cfg.num} random initial states tracking a figure-eight")
    errfig = plot.error_vs_time(out, outdir / "sphere_error.png", tol=cfg.tol,
                                title=f"Tracking error of {cfg.num} rollouts (log scale)")
    from homtrack.sphere.closed_loop import force_at_samples

    F = np.linalg.norm(np.asarray(force_at_samples(ref, out, cfg.kp, cfg.kd, cfg.mass)), axis=-1)
    summary["max_force_N"] = float(F.max())
    summary["median_final_force_N"] = float(np.median(F[-1]))
    efffig = plot.effort(t, F, outdir / "sphere_effort.png", title=f"Control effort of {cfg.num} rollouts (Corollary 1)")
    (outdir / "sphere_summary.json").write_text(json.dumps(summary, indent=2))
    print(f"  wrote {snap}")
    print(f"  wrote {errfig}")
    print(f"  wrote {efffig}")
    print(f"  wrote {outdir / 'sphere_summary.json'}")
    return summary
