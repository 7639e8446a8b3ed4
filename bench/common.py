"""What the ``make bench`` questions share: sizes, the problems, timing, progress and the command line.

``bench/bench.py`` runs every question in order and writes ``bench/results.json``; each question's
script (``batch.py``, ``baselines.py``, ``latency.py``, ``memory.py``, ``float32.py``, ``flops.py``,
``general_spaces.py``, ``lie_loop.py``) also runs alone through :func:`section_main`.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import jax
import numpy as np

import homtrack.lie as lie
import homtrack.navigation as navigation
import homtrack.sphere as hs
from homtrack.lie.references import FlippingHelix, TumblingAttitude
from homtrack.sphere.references import FigureEight

HERE = Path(__file__).resolve().parent
KP, KD, MASS, DT = 4.0, 4.0, 1.0, 1e-3


# Sizes: {N: number of RK steps per timed run}. Steps are chosen so that one timed run takes
# roughly 0.5-3 s on the 2-core development machine.
FULL = dict(
    quick=False,
    sphere={100: 4_000, 1_000: 4_000, 10_000: 500, 100_000: 100, 1_000_000: 20},
    so3={100: 3_000, 1_000: 1_000, 10_000: 200, 100_000: 20},
    so3_million_steps=2,  # N = 1e6 on SO(3) runs in a subprocess (memory measured there)
    product={100: 1_000, 1_000: 500, 10_000: 50, 100_000: 5},
    repeats=3,
    ivp=(5, 1_000),  # solve_ivp: (number of states, steps of dt); homtrack runs the same states
    ivp_batch_N=1_000,  # solve_ivp is also compared with homtrack's batch throughput at this N
    rk4_source=10_000,  # numpy / numba RK4 use all states and the horizon of this S^2 run
    latency_calls=2_000,
    float32_source=10_000,
    memory=True,
)
QUICK = dict(
    quick=True,
    sphere={100: 40},
    so3={100: 20},
    so3_million_steps=None,
    product={100: 20},
    repeats=1,
    ivp=(100, 40),  # = the S^2 run above, so no extra compilation
    ivp_batch_N=100,
    rk4_source=100,
    latency_calls=50,
    float32_source=100,
    memory=False,
)
MAX_SECONDS_PER_RUN = 3.0  # a size whose estimated run time exceeds this is skipped
MEMORY_LIMIT_MIB = 2048.0
MEMORY_TARGET_RATIO = 3.0  # peak above the compiled baseline / (state arrays + saved samples)

SO3_KW = dict(
    inertia=np.diag([0.03, 0.05, 0.04]),
    damping=np.diag([0.2, 0.3, 0.25]),
    nav=navigation.SO3Trace((0.5, 0.8, 1.1)),
)
PRODUCT_KW = dict(
    inertia=np.diag([1.5, 1.5, 1.5, 0.03, 0.04, 0.05]),
    damping=np.diag([6.0, 6.3, 6.6, 0.3, 0.32, 0.34]),
    nav=navigation.ProductSum(navigation.QuadraticRn((3.0, 3.3, 3.6)), navigation.SO3Trace((0.3, 0.4, 0.5))),
)


def config(quick: bool) -> dict:
    return QUICK if quick else FULL


def _timed(fn, repeats: int) -> dict:
    """Call ``fn`` once (warm-up: compilation), then ``repeats`` times; wall times in s."""
    t = time.perf_counter()
    result = fn()
    first = time.perf_counter() - t
    runs = []
    for _ in range(repeats):
        t = time.perf_counter()
        result = fn()
        runs.append(time.perf_counter() - t)
    return dict(first_call_s=first, runs_s=runs, median_s=statistics.median(runs), result=result)


_T0 = time.perf_counter()


def progress(msg: str) -> None:
    print(f"[{time.perf_counter() - _T0:6.1f} s] {msg}", file=sys.stderr, flush=True)


def _clean(x):
    """JSON-safe copy (numpy scalars to Python)."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x


def sphere_states(N: int):
    """The benchmark's S^2 initial states: ``random_states(key(0), N, n=2, speed_std=2)``."""
    return hs.random_states(jax.random.key(0), N, n=2, speed_std=2.0)


def sphere_run(q0, qdot0, steps: int):
    """One checked homtrack S^2 run over ``steps`` steps saving two samples; blocks on the result."""
    out = hs.simulate(FigureEight(), q0, qdot0, kp=KP, kd=KD, t_final=steps * DT, dt=DT, save_every=steps)
    jax.block_until_ready(out.q)
    return out


def group_problem(name: str, N: int):
    """``(group, reference, g0, xi0, kwargs)`` for ``name`` in {"so3", "r3xso3"}."""
    if name == "so3":
        group, ref, kw = lie.SO3(), TumblingAttitude(), SO3_KW
        g0 = group.random(jax.random.key(0), (N,))
    else:
        group, ref, kw = lie.Product(lie.Rn(3), lie.SO3()), FlippingHelix(), PRODUCT_KW
        g0 = group.random(jax.random.key(0), (N,), scale=3.0)
    xi0 = jax.random.normal(jax.random.key(1), (N, group.dim))
    return group, ref, g0, xi0, kw


def group_run(group, ref, g0, xi0, kw, steps: int):
    """One checked homtrack Lie-group run over ``steps`` steps saving two samples; blocks."""
    out = lie.simulate(group, ref, g0, xi0, t_final=steps * DT, dt=DT, save_every=steps, **kw)
    jax.block_until_ready((out.g, out.xi))
    return out


def sphere_final(cache: dict, N: int, steps: int):
    """``(q0, qdot0, q_final)`` (numpy) of the S^2 run at ``N`` over ``steps``: the throughput
    table's if it ran (``cache``), else one untimed run, so a question run alone has it too."""
    key = ("sphere", N, steps)
    if key not in cache:
        q0, qdot0 = sphere_states(N)
        cache[key] = (np.asarray(q0), np.asarray(qdot0), np.asarray(sphere_run(q0, qdot0, steps).q[-1]))
    return cache[key]


def lift_table(t_final: float) -> dict:
    """The lift ``Rd, Rd_dot, Rd_ddot`` at every RK stage time ``k dt/2`` on ``[0, t_final]``,
    from ``homtrack.sphere.horizontal_lift(FigureEight(), (0, t_final), dt=dt/2)`` (not timed)."""
    lift = hs.horizontal_lift(FigureEight(), (0.0, t_final), dt=DT / 2)
    K = 2 * int(round(t_final / DT)) + 1
    times = np.arange(K) * (DT / 2)
    Rd, Rd_dot, Rd_ddot = (np.ascontiguousarray(np.asarray(x, dtype=np.float64)) for x in lift(times))
    return dict(times=times, Rd=Rd, Rd_dot=Rd_dot, Rd_ddot=Rd_ddot)


def force_numpy(q, qdot, Rd, Rd_dot, Rd_ddot, kp=KP, kd=KD, m=MASS):
    """Corollary 1 for one state (3-vectors) in plain numpy."""
    qd = Rd[:, 2]
    z = Rd @ (Rd_ddot.T @ q + 2.0 * (Rd_dot.T @ qdot))
    return -kp * ((qd @ q) * q - qd) - kd * (qdot + Rd @ (Rd_dot.T @ q)) + m * ((z @ q) * q - z)


def baseline_table(cfg: dict, cache: dict) -> dict:
    """The one lift table the baselines and the latency rows read, over the longer of the
    solve_ivp and RK4 horizons; made once per process and kept in ``cache``."""
    if "lift_table" not in cache:
        steps = max(cfg["ivp"][1], cfg["sphere"][cfg["rk4_source"]])
        cache["lift_table"] = lift_table(steps * DT)
    return cache["lift_table"]


def section_main(doc: str, run, report, key: str | None = None, argv: list[str] | None = None) -> dict:
    """The command line of one question run alone: ``[--quick] [--json PATH] [--merge PATH]``.

    ``run(quick)`` returns the question's results and ``report(results)`` its text lines. The
    question's part of ``results.json`` is ``{key: results}``, or the results themselves (a dict
    of top-level keys) when ``key`` is None: ``--json`` writes that part, ``--merge`` replaces
    those keys of an existing results file."""
    parser = argparse.ArgumentParser(description=doc.strip().splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny sizes (a smoke test)")
    parser.add_argument("--json", type=Path, help="write this question's part of results.json here")
    parser.add_argument("--merge", type=Path, help="replace this question's keys of this results.json")
    args = parser.parse_args(argv)
    res = run(args.quick)
    print("\n".join(report(res)))
    part = _clean({key: res} if key else res)
    if args.json:
        args.json.write_text(json.dumps(part, indent=2))
        print(f"wrote {args.json}")
    if args.merge:
        full = json.loads(args.merge.read_text())
        full.update(part)
        args.merge.write_text(json.dumps(full, indent=2))
        print(f"updated {', '.join(part)} in {args.merge}")
    return res
