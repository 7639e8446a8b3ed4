"""Two (or more) Python environments side by side, alternated: which of a JAX release's and an
interpreter's effects is which.

Each round runs, in a fresh process of each environment in turn: the S^2 batch loop
(``homtrack.sphere.simulate``, N = 1e4, 500 steps of 1e-3 s, median of 5 after the first call),
the SO(3) loop (``homtrack.lie.simulate``, N = 1e4, 200 steps), the first call of each (tracing
and compilation included), and a pure-Python yardstick that uses no JAX (10^6 iterations of a
small loop), which separates an interpreter's speed from JAX's. Medians over the rounds::

    python bench/jax_release.py --python .venv/bin/python --python /path/to/other/venv/bin/python --rounds 3
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time

_CHILD = r"""
import json, platform, statistics, time
t0 = time.perf_counter()
acc = 0
for i in range(1_000_000):
    acc += i % 7
python_s = time.perf_counter() - t0
import jax, numpy as np
import homtrack, homtrack.sphere as hs, homtrack.lie as hl
from homtrack.sphere.references import FigureEight
from homtrack.lie.references import TumblingAttitude
from homtrack.navigation import SO3Trace


def timed(fn, repeats=5):
    t = time.perf_counter(); fn(); first = time.perf_counter() - t
    runs = []
    for _ in range(repeats):
        t = time.perf_counter(); fn(); runs.append(time.perf_counter() - t)
    return first, statistics.median(runs)


q0, v0 = hs.random_states(jax.random.key(0), 10_000, n=2, speed_std=2.0)
sphere = lambda: np.asarray(hs.simulate(FigureEight(), q0, v0, kp=4.0, kd=4.0, t_final=0.5, dt=1e-3,
                                        save_every=500).q[-1])
s_first, s_med = timed(sphere)
G = hl.SO3()
g0 = G.random(jax.random.key(1), (10_000,))
xi0 = 0.5 * jax.random.normal(jax.random.key(2), (10_000, 3))
so3 = lambda: np.asarray(hl.simulate(G, TumblingAttitude(), g0, xi0, inertia=np.diag([1.0, 2.0, 3.0]),
                                     damping=np.eye(3) * 4.0, nav=SO3Trace((1.0, 2.0, 3.0)), t_final=0.2,
                                     dt=1e-3, save_every=200).g[-1])
g_first, g_med = timed(so3)
print(json.dumps(dict(python=platform.python_version(), jax=jax.__version__, python_loop_s=python_s,
                      sphere_first_s=s_first, sphere_ns=1e9 * s_med / (10_000 * 500),
                      so3_first_s=g_first, so3_ns=1e9 * g_med / (10_000 * 200))))
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--python", action="append", required=True, help="an environment's interpreter (repeat)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--json", default=None)
    opts = parser.parse_args()
    runs: dict[str, list[dict]] = {p: [] for p in opts.python}
    for _ in range(opts.rounds):
        for exe in opts.python:
            out = subprocess.run([exe, "-c", _CHILD], capture_output=True, text=True, check=True).stdout
            runs[exe].append(json.loads(out.strip().splitlines()[-1]))
            print(exe, runs[exe][-1], file=sys.stderr)
    keys = ["python_loop_s", "sphere_ns", "sphere_first_s", "so3_ns", "so3_first_s"]
    print("| environment | " + " | ".join(keys) + " |")
    print("|---|" + "---|" * len(keys))
    for exe, rs in runs.items():
        label = f"Python {rs[0]['python']}, jax {rs[0]['jax']}"
        print(f"| {label} | " + " | ".join(f"{statistics.median(r[k] for r in rs):.3g}" for k in keys) + " |")
    if opts.json:
        with open(opts.json, "w") as fh:
            json.dump(runs, fh, indent=2)


if __name__ == "__main__":
    main()
