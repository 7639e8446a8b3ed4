"""``homtrack demo satellite``: the axisymmetric satellite of Example 3 (the paper's Fig. 1).

N random attitudes and transverse rates; the antenna bearing ``y = R e3`` tracks a loxodrome that
sweeps the sphere from latitude -83 to +83 degrees through every longitude. The plant is the full
SO(3) rigid body with torque about e1, e2 only. Runs the paper's case (spin 0), then a spinning
satellite (spin ``--spin`` rad/s) with and without the Remark 1 cancellation of the gyroscopic
force.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import jax
import numpy as np
from matplotlib.figure import Figure

import homtrack.satellite as sat
from homtrack import plot
from homtrack.sphere.references import Loxodrome


@dataclasses.dataclass(frozen=True)
class SatelliteDemoConfig:
    num: int = 100
    seed: int = 0
    rate_std: float = 1.0
    spin: float = 2.0
    J1: float = 1.0
    J3: float = 0.6
    kp: float = 4.0
    kd: float = 4.0
    t_final: float = 20.0
    dt: float = 1e-3
    save_every: int = 20
    tol: float = 1e-6
    out: str = "out/satellite"
    gif_frames: int = 90


REFERENCE = Loxodrome(max_latitude=1.45, bearing=1.35, omega=0.25)


def _spin_figure(runs: dict, path: Path) -> None:
    fig = Figure(figsize=(6.5, 3.8), dpi=150)
    ax = fig.add_subplot(1, 1, 1)
    # With the cancellation the bearing obeys the spin-free error system, so from the same
    # transverse states its curve lies exactly on the spin-0 one: drawn dashed on top.
    styles = (("tab:blue", "-", 2.5), ("tab:green", "--", 1.5), ("tab:red", "-", 1.5))
    for (label, out), (color, ls, lw) in zip(runs.items(), styles):
        t = np.asarray(out.t)
        E = np.maximum(np.asarray(out.position_error), 1e-16)
        ax.fill_between(t, E.min(1), E.max(1), color=color, alpha=0.12, lw=0)
        ax.semilogy(t, np.median(E, 1), color=color, ls=ls, lw=lw, label=label)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(r"bearing error $|y - y_d|$ (median, band = min..max)")
    ax.set_xlim(t[0], t[-1])
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.suptitle("Spin and the Remark 1 cancellation of the gyroscopic force", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)


def run(cfg: SatelliteDemoConfig) -> dict:
    key = jax.random.key(cfg.seed)
    print(f"homtrack demo satellite: {cfg.num} random attitudes, J = diag({cfg.J1}, {cfg.J1}, {cfg.J3}), "
          f"torque about e1, e2 only; bearing tracks {REFERENCE}")
    common = dict(J1=cfg.J1, J3=cfg.J3, kp=cfg.kp, kd=cfg.kd, t_final=cfg.t_final, dt=cfg.dt, save_every=cfg.save_every)
    cases = {
        "spin 0 (the paper's case)": (0.0, True),
        f"spin {cfg.spin:g} rad/s, with Remark 1 cancellation": (cfg.spin, True),
        f"spin {cfg.spin:g} rad/s, without cancellation": (cfg.spin, False),
    }
    runs, summary = {}, {"num_states": cfg.num, "tolerance": cfg.tol, "cases": {}, "config": dataclasses.asdict(cfg)}
    for label, (spin, comp) in cases.items():
        R0, Om0 = sat.random_states(key, cfg.num, rate_std=cfg.rate_std, spin=spin)
        start = time.perf_counter()
        out = sat.simulate(REFERENCE, R0, Om0, spin_compensation=comp, progress=True, **common)
        jax.block_until_ready(out.R)
        wall = time.perf_counter() - start
        pos, vel = np.asarray(out.position_error), np.asarray(out.velocity_error)
        converged = (pos[-1] < cfg.tol) & (vel[-1] < cfg.tol)
        spin_drift = float(np.abs(np.asarray(out.Omega)[..., 2] - spin).max())
        runs[label] = out
        summary["cases"][label] = {
            "fraction_converged": float(converged.mean()),
            "worst_final_bearing_error": float(pos[-1].max()),
            "worst_final_bearing_rate_error": float(vel[-1].max()),
            "max_spin_drift_rad_s": spin_drift,
            "wall_time_s_including_compile": wall,
        }
        print(f"  {label}: converged {int(converged.sum())}/{cfg.num} = {100 * converged.mean():.1f}%, "
              f"worst final |y - y_d| = {pos[-1].max():.2e}, |Omega_3 - s| <= {spin_drift:.1e}, wall {wall:.1f} s")
    outdir = Path(cfg.out)
    outdir.mkdir(parents=True, exist_ok=True)
    paper = runs["spin 0 (the paper's case)"]
    ref_path = np.asarray(REFERENCE(np.linspace(0.0, 2 * np.pi / REFERENCE.omega, 1200))[0])
    paths = [
        plot.sphere_animation(paper, outdir / "satellite.gif", reference_path=ref_path, frames=cfg.gif_frames, t_max=9.0,
                              title=f"{cfg.num} satellites, bearing y = R e3"),
        plot.sphere_snapshots(paper, outdir / "satellite_snapshots.png", reference_path=ref_path,
                              fractions=(0.0, 0.04, 0.12, 1.0), view=(1.0, -0.4, 0.25),
                              title=f"Axisymmetric satellite, spin 0: {cfg.num} random attitudes, bearings converge"),
        plot.error_vs_time(paper, outdir / "satellite_error.png", tol=cfg.tol,
                           title="Bearing error of the full-body rollouts (spin 0)",
                           labels=(r"bearing error $|y - y_d|$", r"$|\dot y - \dot y_d|$ (rad/s)")),
        outdir / "satellite_spin.png",
    ]
    _spin_figure(runs, paths[-1])
    (outdir / "satellite_summary.json").write_text(json.dumps(summary, indent=2))
    for p in paths + [outdir / "satellite_summary.json"]:
        print(f"  wrote {p}")
    summary["fraction_converged"] = min(
        c["fraction_converged"] for label, c in summary["cases"].items() if "without" not in label
    )
    return summary
