"""Batch throughput: state-steps per second of the batch simulators, compile time excluded.

``homtrack.sphere.simulate`` on S^2 (FigureEight, kp = kd = 4, m = 1, RK4) and
``homtrack.lie.simulate`` on SO(3) and on R^3 x SO(3) (RKMK4), float64, dt = 1e-3, saving only
the first and last sample; medians of the repeats after one warm-up call with the same shapes.
N = 1e6 on a group runs in a fresh process that also reports its peak RSS (``memory.py``), when
its estimated run time fits the budget.

Called by ``bench/bench.py`` (keys ``sphere``, ``so3``, ``r3xso3``); run alone:
``python bench/batch.py [--quick] [--json PATH] [--merge bench/results.json]``.
"""

from __future__ import annotations

import jax
import numpy as np

from common import (MAX_SECONDS_PER_RUN, MEMORY_LIMIT_MIB, _timed, config, group_problem, group_run, progress,
                    section_main, sphere_run, sphere_states)
from memory import run_child


def bench_sphere(cfg: dict, cache: dict, up_to: int | None = None) -> list[dict]:
    """S^2 closed loop (Corollary 1 + plant, RK4): state-steps/s of ``homtrack.sphere.simulate``
    per N, the median of ``repeats`` timed calls after one warm-up call with the same shapes.
    The final states are kept in ``cache`` for the baselines' accuracy checks. ``up_to``: the
    sizes up to that N only (what a question run alone needs of the table)."""
    rows = []
    for N, steps in cfg["sphere"].items():
        if up_to is not None and N > up_to:
            continue
        q0, qdot0 = sphere_states(N)
        jax.block_until_ready((q0, qdot0))
        r = _timed(lambda: sphere_run(q0, qdot0, steps), cfg["repeats"])
        cache[("sphere", N, steps)] = (np.asarray(q0), np.asarray(qdot0), np.asarray(r.pop("result").q[-1]))
        rows.append(dict(N=N, steps=steps, **r, throughput=N * steps / r["median_s"]))
        progress(f"S^2 N={N:>8} steps={steps:>6}: {rows[-1]['throughput']:.3g} state-steps/s")
    return rows


def bench_group(name: str, cfg: dict) -> list[dict]:
    """Lie-group closed loop (Corollary 2 + Euler-Poincare plant, RKMK4): state-steps/s of
    ``homtrack.lie.simulate`` per N, median of ``repeats`` after one warm-up call."""
    rows = []
    sizes = cfg["so3"] if name == "so3" else cfg["product"]
    for N, steps in sizes.items():
        group, ref, g0, xi0, kw = group_problem(name, N)
        r = _timed(lambda: group_run(group, ref, g0, xi0, kw, steps), cfg["repeats"])
        r.pop("result")
        rows.append(dict(N=N, steps=steps, **r, throughput=N * steps / r["median_s"]))
        progress(f"{name} N={N:>8} steps={steps:>6}: {rows[-1]['throughput']:.3g} state-steps/s")
    return rows


def group_million(name: str, rows: list[dict], cfg: dict) -> dict:
    """N = 1e6 on a Lie group, only if one step is estimated (from the largest measured N) to fit
    in ``MAX_SECONDS_PER_RUN``; run in a subprocess that also reports its peak RSS."""
    steps = cfg.get("so3_million_steps") if name == "so3" else None
    largest = rows[-1]
    est = 1e6 / largest["throughput"]
    if steps is None or not cfg["memory"]:
        if not cfg["memory"]:
            return dict(N=1_000_000, skipped="quick mode")
        return dict(N=1_000_000, skipped=(
            f"estimated {est:.1f} s per step at N = 1e6 (from {largest['throughput']:.3g} state-steps/s "
            f"at N = {largest['N']}), over the {MAX_SECONDS_PER_RUN:g} s budget per run"))
    if est * steps > MAX_SECONDS_PER_RUN:
        return dict(N=1_000_000, skipped=f"estimated {est * steps:.1f} s per run > {MAX_SECONDS_PER_RUN:g} s")
    child = run_child(name, 1_000_000, steps, cfg["repeats"])
    if "error" in child:
        return dict(N=1_000_000, skipped=f"subprocess failed: {child['error']}")
    child["fits_2GB"] = child["peak_rss_mib"] <= MEMORY_LIMIT_MIB
    if not child["fits_2GB"]:
        child["note"] = f"peak RSS {child['peak_rss_mib']:.0f} MiB exceeds {MEMORY_LIMIT_MIB:.0f} MiB"
    return child


def run(cfg: dict, cache: dict) -> dict:
    """The three tables; the groups' end with their N = 1e6 row, run in a subprocess (S^2's
    N = 1e6 row runs in this process like its other sizes)."""
    out = dict(sphere=bench_sphere(cfg, cache), so3=bench_group("so3", cfg), r3xso3=bench_group("r3xso3", cfg))
    out["so3"].append(group_million("so3", out["so3"], cfg))
    out["r3xso3"].append(group_million("r3xso3", out["r3xso3"], cfg))
    return out


def _fmt_rows(title: str, rows: list[dict]) -> list[str]:
    lines = [title, f"  {'N':>9} {'steps':>7} {'median s':>9} {'state-steps/s':>14} {'ns/state-step':>14} {'1st call s':>11}"]
    for r in rows:
        if "skipped" in r:
            lines.append(f"  {r['N']:>9} skipped: {r['skipped']}")
            continue
        lines.append(f"  {r['N']:>9} {r['steps']:>7} {r['median_s']:>9.3f} {r['throughput']:>14.3e} "
                     f"{1e9 / r['throughput']:>14.1f} {r['first_call_s']:>11.2f}")
        if "peak_rss_mib" in r:
            lines.append(f"  {'':>9} (subprocess, peak RSS {r['peak_rss_mib']:.0f} MiB)")
    return lines


def report(res: dict) -> list[str]:
    return (_fmt_rows("homtrack.sphere.simulate (S^2):", res["sphere"])
            + _fmt_rows("homtrack.lie.simulate (SO(3), RKMK4):", res["so3"])
            + _fmt_rows("homtrack.lie.simulate (R^3 x SO(3), RKMK4):", res["r3xso3"]))


if __name__ == "__main__":
    section_main(__doc__, lambda quick: run(config(quick), {}), report)
