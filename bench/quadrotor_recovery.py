"""Recovery of the quadrotor from uniformly random attitudes: homtrack's cascade against Lee 2010.

``python bench/quadrotor_recovery.py [--n 1000] [--seed 0]``: the same random initial states
(``homtrack.quadrotor.random_states``: attitudes uniform on SO(3), upside down included;
0.5 m / 0.5 m/s / 1 rad/s spreads) fly each reference for 12 s (RKMK4, dt = 4e-3) on the
Hummingbird with its rotor limits on, under both controllers. "Recovered": position error below
0.02 m and attitude error below 0.02 rad from some time on to the end; the recovery time is the
first such saved time (every 0.1 s). Prints a markdown table (the one in docs/quadrotor.md).
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

import homtrack.quadrotor as Q

POS_TOL, ATT_TOL, T_FINAL, DT, EVERY = 0.02, 0.02, 12.0, 4e-3, 25


def recovery(out) -> tuple[np.ndarray, np.ndarray]:
    """``(recovered (N,), recovery time (N,) in s, NaN where not recovered)``: inside the tolerance
    from a saved time on, and recovered only if that time is at most 10 s."""
    t = np.asarray(out.t)
    inside = (np.asarray(out.position_error) < POS_TOL) & (np.asarray(out.attitude_error) < ATT_TOL)
    # the first index from which every later sample is inside
    stays = np.flip(np.cumprod(np.flip(inside, 0), 0), 0).astype(bool)
    first = np.where(stays.any(0), np.argmax(stays, 0), -1)
    t_rec = np.where(first >= 0, t[np.maximum(first, 0)], np.nan)
    return (first >= 0) & (t_rec <= 10.0 + 1e-9), t_rec


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    states = Q.random_states(jax.random.key(args.seed), args.n)
    upside_down = np.asarray(states[2])[:, 2, 2] < 0
    print(f"{args.n} states, {int(upside_down.sum())} of them with b3 pointing down; {T_FINAL:g} s, dt = {DT:g}\n")
    print("| reference | controller | recovered | of those starting upside down | median / 95th pct / max recovery time (s) | wall (s) |")
    print("|---|---|---|---|---|---|")
    for name, ref in (("hover", Q.Hover()), ("circle (1 m, 1 rad/s)", Q.Circle())):
        for controller in ("homtrack", "lee"):
            t = time.perf_counter()
            out = Q.simulate(ref, *states, controller=controller, t_final=T_FINAL, dt=DT, save_every=EVERY)
            ok, t_rec = recovery(out)
            wall = time.perf_counter() - t
            r = t_rec[ok]
            times = f"{np.median(r):.2f} / {np.percentile(r, 95):.2f} / {r.max():.2f}" if r.size else "-"
            print(f"| {name} | {controller} | {ok.mean():.1%} | {ok[upside_down].mean():.1%} | {times} | {wall:.1f} |")
            bad = np.where(~ok)[0]
            if bad.size:
                print(f"|  | not recovered: states {bad[:10].tolist()}{' ...' if bad.size > 10 else ''} | | | | |")


if __name__ == "__main__":
    main()
