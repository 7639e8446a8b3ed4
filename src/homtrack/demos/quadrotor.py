"""``homtrack demo quadrotor``: recovery from upside down, and flips, under the S^2 cascade.

N quadrotors (the Hummingbird, rotor limits on) start from attitudes uniform on SO(3) (about half
with the thrust pointing down), 0.5 m off, with random velocities and body rates, and fly

* a hover, and
* a vertical loop (``homtrack.quadrotor.Loop``: upside down at the top, 4 rad/s),

under homtrack's cascade (Corollary 1 on the sphere of thrust directions, yaw on S^1) and under
Lee 2010 on the same outer loop and mixer. Prints the recovered fractions (position error below
``--tol`` m and attitude error below ``--tol`` rad at the end) and writes figures: the flights in
3D, the thrust-direction error on S^2 against time, and the thrust directions' paths on S^2.
The exit status is 1 if a hover under the cascade does not recover; the loop is reported.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import jax
import numpy as np
from matplotlib.figure import Figure

import homtrack.quadrotor as Q
from homtrack import plot


@dataclasses.dataclass(frozen=True)
class QuadrotorDemoConfig:
    num: int = 200
    seed: int = 0
    t_final: float = 12.0
    dt: float = 4e-3
    save_every: int = 5
    tol: float = 0.02
    out: str = "out/quadrotor"


REFERENCES = {"hover": Q.Hover(point=(0.0, 0.0, 2.0)), "loop": Q.Loop(radius=1.0, rate=4.0, height=2.0)}


def _error_figure(runs: dict, path: Path, tol: float) -> None:
    fig = Figure(figsize=(10, 3.6), dpi=150)
    for k, (ref_name, per_controller) in enumerate(runs.items()):
        ax = fig.add_subplot(1, len(runs), k + 1)
        for (controller, out), color in zip(per_controller.items(), ("tab:blue", "tab:red")):
            t = np.asarray(out.t)
            E = np.maximum(np.asarray(out.thrust_direction_error), 1e-12)
            ax.fill_between(t, np.percentile(E, 5, 1), E.max(1), color=color, alpha=0.15, lw=0)
            ax.semilogy(t, np.median(E, 1), color=color, lw=2, label=f"{controller} (median; band 5%..max)")
        ax.axhline(tol, color="k", ls=":", lw=1)
        ax.set_xlabel("t (s)")
        ax.set_ylabel(r"thrust-direction error $\angle(b_3, b_{3,d})$ (rad)")
        ax.set_title(ref_name)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)


def _flights_figure(out, path: Path, count: int = 24, shown: int = 6) -> None:
    """Left: ``count`` flights in 3D, ``shown`` of them in colour. Right: those ``shown`` flights'
    thrust directions seen from the reference's body frame, ``R_d^T b_3`` on S^2, drawn about the
    pole ``e_3`` (radius = angle from it): tracking is the path reaching the centre. (In the world
    frame ``b_3`` follows the reference round its great circle at 4 rad/s and the paths cover the
    sphere.)"""
    fig = Figure(figsize=(11, 5), dpi=150)
    x = np.asarray(out.x)[:, :count]
    rel = np.einsum("tji,tnj->tni", np.asarray(out.R_d), np.asarray(out.R)[:, :shown, :, 2])
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    for i in range(x.shape[1]):
        style = dict(lw=1.2, color=f"C{i}") if i < shown else dict(lw=0.6, color="0.6", alpha=0.7)
        ax.plot(x[:, i, 0], x[:, i, 1], x[:, i, 2], **style)
        ax.scatter(*x[0, i], s=8, color=style["color"])
    xd = np.asarray(out.x_d)
    ax.plot(xd[:, 0], xd[:, 1], xd[:, 2], color="k", lw=2.5, label="reference")
    plot.position_axes_3d(ax, f"{x.shape[1]} flights onto the loop (homtrack cascade; {shown} in colour)")
    # Azimuthal equidistant about e_3: the radius is the thrust-direction error, the angle where
    # it points; a path reaching the centre is a flight on the reference.
    ax = fig.add_subplot(1, 2, 2, projection="polar")
    r = np.arctan2(np.hypot(rel[..., 0], rel[..., 1]), rel[..., 2])  # accurate at every angle, unlike arccos
    theta = np.arctan2(rel[..., 1], rel[..., 0])
    for i in range(rel.shape[1]):
        ax.plot(theta[:, i], r[:, i], lw=1.1, color=f"C{i}")
        ax.scatter(theta[0, i], r[0, i], s=18, color=f"C{i}", zorder=3)
    ax.set_ylim(0, np.pi)
    ax.set_yticks([np.pi / 4, np.pi / 2, 3 * np.pi / 4, np.pi], ["45°", "90°", "135°", "180°"], fontsize=7)
    ax.set_xticks([])
    ax.set_title("thrust direction in the reference's frame, $R_d^T b_3$ on $S^2$, seen from $e_3$\n"
                 "(radius: angle from the reference's; dots: starts; tracking ends at the centre)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)


def run(cfg: QuadrotorDemoConfig) -> dict:
    print(f"homtrack demo quadrotor: {cfg.num} Hummingbirds, attitudes uniform on SO(3), rotor limits on")
    x0, v0, R0, Om0 = Q.random_states(jax.random.key(cfg.seed), cfg.num, around=(0.0, 0.0, 2.0))
    down = np.asarray(R0)[:, 2, 2] < 0
    print(f"  {int(down.sum())} of them start with the thrust pointing down")
    runs: dict = {}
    summary: dict = {"num_states": cfg.num, "upside_down": int(down.sum()), "tolerance": cfg.tol, "cases": {},
                     "config": dataclasses.asdict(cfg)}
    for ref_name, ref in REFERENCES.items():
        runs[ref_name] = {}
        for controller in ("homtrack", "lee"):
            start = time.perf_counter()
            out = Q.simulate(ref, x0, v0, R0, Om0, controller=controller, t_final=cfg.t_final, dt=cfg.dt,
                             save_every=cfg.save_every, progress=True)
            wall = time.perf_counter() - start
            pe, ae = np.asarray(out.position_error), np.asarray(out.attitude_error)
            ok = (pe[-1] < cfg.tol) & (ae[-1] < cfg.tol)
            runs[ref_name][controller] = out
            summary["cases"][f"{ref_name}/{controller}"] = dict(
                fraction_recovered=float(ok.mean()), fraction_recovered_upside_down=float(ok[down].mean()),
                worst_final_position_error_m=float(pe[-1].max()), worst_final_attitude_error_rad=float(ae[-1].max()),
                min_b3_z_along_the_flights=float(np.asarray(out.R)[..., 2, 2].min()),
                wall_time_s_including_compile=wall)
            print(f"  {ref_name:>5}, {controller:>8}: recovered {int(ok.sum())}/{cfg.num} "
                  f"({int(ok[down].sum())}/{int(down.sum())} of the upside-down starts), worst final "
                  f"|x - x_d| = {pe[-1].max():.1e} m, attitude {ae[-1].max():.1e} rad, wall {wall:.1f} s")
    outdir = Path(cfg.out)
    outdir.mkdir(parents=True, exist_ok=True)
    paths = [outdir / "quadrotor_flights.png", outdir / "quadrotor_thrust_direction_error.png",
             outdir / "quadrotor_summary.json"]
    _flights_figure(runs["loop"]["homtrack"], paths[0])
    _error_figure(runs, paths[1], cfg.tol)
    paths[2].write_text(json.dumps(summary, indent=2))
    for p in paths:
        print(f"  wrote {p}")
    # The exit status reads the hover under the cascade; the loop (rotors saturating through every
    # flip) is measured and reported, not required.
    summary["fraction_converged"] = summary["cases"]["hover/homtrack"]["fraction_recovered"]
    return summary
