"""``homtrack demo general``: Theorem 1 on spaces defined with :class:`HomogeneousSpace`.

1. The Stiefel manifold V_2(R^4) (orthonormal 2-frames in R^4; not a Lie group), tracking a
   frame that tumbles along a one-parameter subgroup with varying speed.
2. A fully-actuated spherical double pendulum on S^2 x S^2 under gravity, whose kinetic energy
   couples the two links (not product-invariant), tracked through Remark 1's feedback
   transformation onto the invariant product metric.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import jax
import numpy as np

from homtrack import plot
from homtrack.general.closed_loop import simulate
from homtrack.general.problems import PROBLEMS, Problem, random_states  # noqa: F401 (the demo's cases)


@dataclasses.dataclass(frozen=True)
class GeneralDemoConfig:
    num: int = 64
    seed: int = 0
    t_final: float = 16.0
    dt: float = 5e-3
    save_every: int = 20
    tol: float = 1e-6
    out: str = "out/general"
    cases: tuple[str, ...] = ("stiefel", "double_pendulum")


def monte_carlo(problem: Problem, num: int, *, seed: int = 0, t_final: float, dt: float, save_every: int,
                tol: float, speed: float = 1.0, progress: bool = False):
    """Roll out ``num`` random initial states of ``problem``; return ``(t, err, verr, converged)``
    with ``err, verr (T, num)`` the ambient distances to the reference and ``converged (num,)``
    meaning both are below ``tol`` at ``t_final``."""
    q0, qd0 = random_states(problem.space, jax.random.key(seed), num, speed, problem.spread)
    out = simulate(problem.space, problem.design, problem.reference, q0, qd0, t_final=t_final, dt=dt,
                   save_every=save_every, actual=problem.actual, progress=progress)
    err = np.linalg.norm(np.asarray(out.q) - np.asarray(out.q_d)[:, None], axis=-1)
    verr = np.linalg.norm(np.asarray(out.qdot) - np.asarray(out.qd_dot)[:, None], axis=-1)
    return np.asarray(out.t), err, verr, (err[-1] < tol) & (verr[-1] < tol)


def run(cfg: GeneralDemoConfig) -> dict:
    outdir = Path(cfg.out)
    outdir.mkdir(parents=True, exist_ok=True)
    summary = {"num_states": cfg.num, "tolerance": cfg.tol, "cases": {}, "config": dataclasses.asdict(cfg)}
    unknown = set(cfg.cases) - set(PROBLEMS)
    if unknown:
        raise ValueError(f"cases must be among {sorted(PROBLEMS)}, got {sorted(unknown)}")
    print(f"homtrack demo general: {cfg.num} random initial states per space, RK4 dt = {cfg.dt} s, horizon {cfg.t_final} s")
    for name in cfg.cases:
        problem = PROBLEMS[name]()
        start = time.perf_counter()
        t, err, verr, converged = monte_carlo(problem, cfg.num, seed=cfg.seed, t_final=cfg.t_final, dt=cfg.dt,
                                              save_every=cfg.save_every, tol=cfg.tol, progress=True)
        wall = time.perf_counter() - start
        path = outdir / f"general_{name}.png"
        plot.error_panels(t, [(err, r"$|q - q_d|$ (embedding)")], path, tol=cfg.tol,
                          title=f"{problem.label}: {cfg.num} rollouts")
        summary["cases"][name] = {
            "space": problem.space.name,
            "label": problem.label,
            "fraction_converged": float(converged.mean()),
            "worst_final_error": float(err[-1].max()),
            "worst_final_velocity_error": float(verr[-1].max()),
            "wall_time_s_including_compile": wall,
        }
        print(f"  {problem.space.name} ({problem.label}): converged {int(converged.sum())}/{cfg.num} = "
              f"{100 * converged.mean():.1f}%, worst final |q - q_d| = {err[-1].max():.2e}, wall {wall:.1f} s")
        print(f"  wrote {path}")
    (outdir / "general_summary.json").write_text(json.dumps(summary, indent=2))
    print(f"  wrote {outdir / 'general_summary.json'}")
    summary["fraction_converged"] = min(c["fraction_converged"] for c in summary["cases"].values())
    return summary
