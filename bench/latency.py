"""Single-call latency: one state from Python, numpy in and out, of the checked functions.

``homtrack.sphere.tracking_force`` against the plain numpy Corollary 1 formula and the unchecked
jitted core (the cost of the checks), the floor of any jitted call from numpy (``x + 1``), and
``homtrack.lie.tracking_torque`` on SO(3); median, 10th and 90th percentile after a warm-up.
The trackers in a user's own loop are ``own_loop.py``'s.

Called by ``bench/bench.py`` (key ``latency``); run alone:
``python bench/latency.py [--quick] [--json PATH] [--merge bench/results.json]``.
"""

from __future__ import annotations

import time

import jax
import numpy as np

import homtrack.lie as lie
import homtrack.sphere as hs
from common import (KD, KP, MASS, SO3_KW, baseline_table, config, force_numpy, group_problem, progress, section_main,
                    sphere_states)


def _latency(fn, calls: int) -> dict:
    """Median / 10th / 90th percentile of ``calls`` single calls of ``fn`` after 20 warm-up calls (us)."""
    for _ in range(20):
        fn()
    ts = np.empty(calls)
    for i in range(calls):
        t = time.perf_counter_ns()
        fn()
        ts[i] = time.perf_counter_ns() - t
    return dict(median_us=float(np.median(ts)) / 1e3, p10_us=float(np.percentile(ts, 10)) / 1e3,
                p90_us=float(np.percentile(ts, 90)) / 1e3, calls=calls)


def bench_latency(cfg: dict, cache: dict) -> dict:
    """One state from Python, numpy in and out: the checked ``homtrack.sphere.tracking_force``
    versus the plain numpy formula (and the unchecked jitted core, to show the cost of the checks),
    and ``homtrack.lie.tracking_torque`` on SO(3)."""
    from homtrack.sphere import control as core

    calls = cfg["latency_calls"]
    # In bench/bench.py the baselines made the table and the throughput table the states, so
    # nothing new is compiled here but the controllers.
    table = baseline_table(cfg, cache)
    Rd, R1, R2 = table["Rd"][7], table["Rd_dot"][7], table["Rd_ddot"][7]
    n0 = min(cfg["sphere"])
    key = ("sphere", n0, cfg["sphere"][n0])
    q0, qd0 = cache[key][:2] if key in cache else (np.asarray(x) for x in sphere_states(n0))
    q, qdot = q0[0].copy(), qd0[0].copy()
    core_jit = jax.jit(core.tracking_force)
    fns = {
        "homtrack.sphere.tracking_force": lambda: np.asarray(hs.tracking_force(q, qdot, Rd, R1, R2, kp=KP, kd=KD)),
        "homtrack core jit (control.sphere.tracking_force, no checks)": lambda: np.asarray(
            core_jit(q, qdot, Rd, R1, R2, KP, KD, MASS)),
        "numpy formula": lambda: force_numpy(q, qdot, Rd, R1, R2),
    }
    # The floor of any jitted call from numpy: one array in, x + 1, one array out.
    z = np.concatenate([q, qdot, Rd.ravel(), R1.ravel(), R2.ravel()])
    trivial = jax.jit(lambda x: x + 1.0)
    fns["jax.jit round trip floor (x + 1, one numpy array in and out)"] = lambda: np.asarray(trivial(z))
    out = {name: _latency(fn, calls) for name, fn in fns.items()}
    out["force_max_abs_diff"] = float(np.abs(fns["homtrack.sphere.tracking_force"]() - fns["numpy formula"]()).max())
    out["ratio_homtrack_over_numpy"] = (out["homtrack.sphere.tracking_force"]["median_us"]
                                        / out["numpy formula"]["median_us"])

    G, ref, g0, xi0, _ = group_problem("so3", min(cfg["so3"]))
    g, xi = np.asarray(g0[0]), np.asarray(xi0[0])
    gd, xid, xidd = (np.asarray(x) for x in ref(0.3))
    torque = lambda: np.asarray(lie.tracking_torque(G, g, xi, gd, xid, xidd, **SO3_KW))  # noqa: E731
    out["homtrack.lie.tracking_torque (SO3)"] = _latency(torque, calls)
    progress("latency done")
    return out


def report(res: dict) -> list[str]:
    lat = res["latency"]
    L = ["Single-call latency (one state, numpy in / out):"]
    for k, v in lat.items():
        if isinstance(v, dict):
            L.append(f"  {k:<62} median {v['median_us']:9.1f} us  (p10 {v['p10_us']:.1f}, p90 {v['p90_us']:.1f})")
    L.append(f"  homtrack.sphere.tracking_force / numpy = {lat['ratio_homtrack_over_numpy']:.1f}x; "
             f"max |f difference| = {lat['force_max_abs_diff']:.1e}")
    return L


if __name__ == "__main__":
    section_main(__doc__, lambda quick: dict(latency=bench_latency(config(quick), {})), report)
