"""homtrack's SO(3) splines against scipy's ``RotationSpline`` on the same waypoints.

    .venv/bin/python bench/splines_vs_scipy.py [--seed 0] [--waypoints 7]

Prints a markdown table: the miss at the waypoints, the peak body rate and angular
acceleration, the largest and RMS angle from the piecewise geodesic (``scipy``'s ``Slerp``), the
largest jump of the angular acceleration across a waypoint (both are C^2, so round-off), the end
rates, and the evaluation cost per sample (median of 5 runs of 10^4 samples, after a warm-up).
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial.transform import Rotation, RotationSpline, Slerp

jax.config.update("jax_enable_x64", True)

from homtrack.lie.groups import SO3  # noqa: E402
from homtrack.splines import GroupSpline  # noqa: E402


def _angle(a: Rotation, b: Rotation) -> np.ndarray:
    return (a.inv() * b).magnitude()


def _median_time(fn, repeats: int = 5) -> float:
    fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return float(np.median(out))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--waypoints", type=int, default=7)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    K = args.waypoints
    # A planner's slew: steps of about 1 rad between attitudes, 1-3 s apart
    times = np.concatenate([[0.0], np.cumsum(rng.uniform(1.0, 3.0, K - 1))])
    steps = Rotation.from_rotvec(rng.standard_normal((K - 1, 3)) / np.sqrt(3.0))
    rots = [Rotation.identity()]
    for s in steps:
        rots.append(rots[-1] * s)
    W = Rotation.concatenate(rots)

    sc = RotationSpline(times, W)
    end_rates = sc(times[[0, -1]], 1)
    methods = {
        "scipy RotationSpline": None,
        "homtrack degree 3, rest to rest": GroupSpline(SO3(), times, W.as_quat()),
        "homtrack degree 3, scipy's end rates": GroupSpline(SO3(), times, W.as_quat(), velocities=tuple(end_rates)),
        "homtrack degree 5, rest to rest": GroupSpline(SO3(), times, W.as_quat(), degree=5),
    }
    t = np.linspace(times[0], times[-1], 10_001)
    geodesic = Slerp(times, W)(t)
    eps = 1e-9
    sides = np.concatenate([times[1:-1] - eps, times[1:-1] + eps])
    rows = []
    for name, sp in methods.items():
        if sp is None:
            R, w, w_dot = sc(t), sc(t, 1), sc(t, 2)
            miss = _angle(sc(times), W).max()
            jump = np.abs(np.diff(sc(sides, 2).reshape(2, K - 2, 3), axis=0)).max()
            ends = sc(times[[0, -1]], 1)
            samples = jnp.asarray(t)
            cost = _median_time(lambda: (sc(t), sc(t, 1), sc(t, 2)))
        else:
            g, w, w_dot = (np.asarray(x) for x in sp(jnp.asarray(t)))
            R = Rotation.from_matrix(g)
            miss = _angle(Rotation.from_matrix(np.asarray(sp(jnp.asarray(times))[0])), W).max()
            jump = np.abs(np.diff(np.asarray(sp(jnp.asarray(sides))[2]).reshape(2, K - 2, 3), axis=0)).max()
            ends = np.asarray(sp(jnp.asarray(times[[0, -1]]))[1])
            samples = jnp.asarray(t)
            cost = _median_time(lambda: jax.block_until_ready(sp(samples)))
        dev = _angle(R, geodesic)
        rows.append((name, miss, np.linalg.norm(w, axis=1).max(), np.linalg.norm(w_dot, axis=1).max(), dev.max(),
                     np.sqrt(np.mean(dev**2)), jump, np.linalg.norm(ends, axis=1).max(), cost / t.size * 1e9))
    print(f"{K} waypoints over {times[-1]:.1f} s (seed {args.seed}); 10,001 samples")
    print()
    print("| method | miss at waypoints (rad) | peak rate (rad/s) | peak acceleration (rad/s^2) | max from geodesic "
          "(rad) | RMS from geodesic (rad) | acceleration jump at waypoints | largest end rate (rad/s) | "
          "ns per sample |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, *vals in rows:
        print(f"| {name} | " + " | ".join(f"{v:.3g}" for v in vals) + " |")


if __name__ == "__main__":
    main()
