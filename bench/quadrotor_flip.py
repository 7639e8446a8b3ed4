"""The cascade's ``flip_stiffness`` swept on the saturated study: converged fraction and the
largest position error over the flight, against Lee 2010 and the tilt-prioritised law.

``python bench/quadrotor_flip.py [--n 1024] [--stiffness 0,3,10,30,100] [--caps 2.5,1.8]
[--speeds 1,10] [--json out.json]``: the study's states (``homtrack verify --system
quadrotor_tilt_first``, seed 0, 15 s at dt = 5e-3, the rotors capped at each cap), every
stiffness as ``homtrack_flip``, and the baselines once per cell. Prints a markdown table:
converged (both errors below 1e-6 at 15 s, counted at dt) and the largest position error's
median / p95 (m), over all states and over those that start nearly upside down (``b3 . e3 <
-0.9``). docs/quadrotor.md has its table.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import numpy as np

from homtrack.study.cells import run_cell
from homtrack.study.metrics import Settings, classify
from homtrack.study.perturbations import Perturbations
from homtrack.study.systems import SYSTEMS


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",")]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1024)
    parser.add_argument("--stiffness", type=_floats, default=[0.0, 3.0, 10.0, 30.0, 100.0])
    parser.add_argument("--caps", type=_floats, default=[2.5, 1.8])
    parser.add_argument("--speeds", type=_floats, default=[1.0, 10.0])
    parser.add_argument("--baselines", default="lee,tilt")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    jax.config.update("jax_enable_x64", True)
    base = SYSTEMS["quadrotor_tilt_first"]()
    settings = Settings(t_final=15.0, dt=5e-3)
    rows, start = [], time.perf_counter()
    print("| rotor cap | speed | controller | converged | largest position error, median / p95 (m) "
          "| the same from nearly upside down |")
    print("|---|---|---|---|---|---|")
    for cap in args.caps:
        pert = Perturbations(saturation=cap)
        for speed in args.speeds:
            state = base.sample(jax.random.PRNGKey(0), args.n, speed)
            flipped = np.asarray(state[0][1][:, 2, 2]) < -0.9
            runs = [(c, base, c) for c in args.baselines.split(",") if c]
            runs += [(f"homtrack_flip {a:g}", dataclasses.replace(base, flip_stiffness=a), "homtrack_flip")
                     for a in args.stiffness]
            for label, system, controller in runs:
                m = run_cell(system, controller, settings, state, progress=False, perturbations=pert)
                pe = m["max_position_error"]
                row = dict(cap=cap, speed=speed, controller=label,
                           converged=float(np.mean(classify(m, settings) == 0)),
                           median=float(np.median(pe)), p95=float(np.quantile(pe, 0.95)),
                           flipped=int(flipped.sum()), flipped_median=float(np.median(pe[flipped])),
                           flipped_p95=float(np.quantile(pe[flipped], 0.95)))
                rows.append(row)
                print(f"| {cap:g} N | {speed:g} | {label} | {100 * row['converged']:.2f}% | "
                      f"{row['median']:.3g} / {row['p95']:.3g} | {row['flipped_median']:.3g} / "
                      f"{row['flipped_p95']:.3g} |", flush=True)
    print(f"\n{args.n} states per cell ({rows[0]['flipped']} of them nearly upside down at the first speed), "
          f"{time.perf_counter() - start:.0f} s")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(dict(n=args.n, rows=rows), fh, indent=1)


if __name__ == "__main__":
    main()
