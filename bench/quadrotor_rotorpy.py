"""homtrack's quadrotor controllers on rotorpy's Multirotor, next to rotorpy's SE3Control.

``python bench/quadrotor_rotorpy.py [--n 10]``: the first ``n`` states of
``homtrack.quadrotor.random_states(key(0), ...)`` (attitudes uniform on SO(3)) around a hover at
(0, 0, 2) m fly 6 s in rotorpy's ``Environment`` at 500 Hz (motor dynamics, drag and motor noise
on; numpy seeded). Prints, per controller, how many end within 0.02 m and 0.02 rad of the hover
(and stayed within 0.02 m over the last second), and how rotorpy's runs ended.
"""

from __future__ import annotations

import argparse
import collections

import jax
import numpy as np
from rotorpy.controllers.quadrotor_control import SE3Control
from rotorpy.vehicles.hummingbird_params import quad_params

import homtrack.quadrotor as Q
from homtrack.quadrotor.rotorpy import RotorpyController, hover_flight


def fly(controller, R0, Omega0, x0):
    out = hover_flight(controller, R0, Omega0, x0)
    pe, tilt = out["position_error"], out["tilt"]
    return len(pe) > 500 and pe[-1] < 0.02 and tilt[-1] < 0.02 and bool(np.all(pe[-500:] < 0.02)), out["exit"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=10)
    args = parser.parse_args()
    x0, _, R0, Om0 = (np.asarray(a) for a in Q.random_states(jax.random.key(0), args.n, around=(0.0, 0.0, 2.0)))
    down = R0[:, 2, 2] < 0
    print(f"{args.n} states ({int(down.sum())} with b3 pointing down), 6 s at 500 Hz on rotorpy's Multirotor\n")
    print("| controller | recovered | of those starting upside down | rotorpy exit statuses |")
    print("|---|---|---|---|")
    for name, make in (("homtrack cascade", lambda: RotorpyController(quad_params)),
                       ("homtrack Lee 2010 (torque-first mixer)", lambda: RotorpyController(quad_params, "lee")),
                       ("rotorpy SE3Control", lambda: SE3Control(quad_params))):
        runs = [fly(make(), R0[i], Om0[i], x0[i]) for i in range(args.n)]
        ok = np.array([r[0] for r in runs])
        exits = collections.Counter(r[1] for r in runs)
        print(f"| {name} | {ok.sum()}/{args.n} | {ok[down].sum()}/{down.sum()} | "
              f"{', '.join(f'{k} {v}' for k, v in sorted(exits.items()))} |")


if __name__ == "__main__":
    main()
