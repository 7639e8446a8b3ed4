"""The headline figures of several ``bench/bench.py`` result files side by side, as a markdown table.

Runs are grouped by their JAX version (``machine.jax``); each cell is the median over a group's
runs (the runs themselves in brackets when there are several), so alternated runs of two releases
on one machine read directly::

    python bench/compare.py old_1.json new_1.json old_2.json new_2.json
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path


def _row(rows, N):
    return next((r for r in rows if r.get("N") == N and "median_s" in r), None)


def _ns(rows, N):
    r = _row(rows, N)
    return None if r is None else 1e9 * r["median_s"] / (r["N"] * r["steps"])


def _first(rows, N):
    r = _row(rows, N)
    return None if r is None else r["first_call_s"]


def _own(res, mode, label):
    try:
        return res["own_loop"][mode]["latency"][label]["p50_us"]
    except (KeyError, TypeError):
        return None


def _general(res, key, N):
    return next((r["general_ns"] for r in res["general"][key] if r["N"] == N), None)


def _problems_compile(res):
    rows = res["general"].get("problems", [])
    return sum(r["compile_s"] for r in rows) if rows else None


FIGURES = [
    ("S^2 batch, ns per state-step, N = 1e4", lambda r: _ns(r["sphere"], 10_000)),
    ("S^2 batch, ns per state-step, N = 1e6", lambda r: _ns(r["sphere"], 1_000_000)),
    ("SO(3) batch, ns per state-step, N = 1e4", lambda r: _ns(r["so3"], 10_000)),
    ("R^3 x SO(3) batch, ns per state-step, N = 1e4", lambda r: _ns(r["r3xso3"], 10_000)),
    ("general S^2 (Theorem 1), ns per state-step, N = 1e4", lambda r: _general(r, "sphere", 10_000)),
    ("general SO(3) in R^9, ns per state-step, N = 1e4", lambda r: _general(r, "so3", 10_000)),
    ("SO(3) homtrack / numba RKMK4, N = 1e4", lambda r: r["lie_loop"]["so3_vs_numba"][-1]["ratio"]),
    ("numba S^2 RK4 kernel, ns per state-step, N = 1e4", lambda r: 1e9 / r["baselines"]["numba_rk4"]["throughput"]),
    ("S^2 homtrack / numba kernel, same run, N = 1e4", lambda r: 1 / r["baselines"]["numba_rk4"]["speedup_homtrack"]),
    ("S^2 speed-up over numpy RK4, N = 1e4", lambda r: r["baselines"]["numpy_rk4"]["speedup_homtrack"]),
    ("S^2 speed-up over solve_ivp (homtrack at N = 1e3)", lambda r: r["baselines"]["solve_ivp"]["speedup_homtrack"]),
    ("general S^2 / Corollary 1, same run, N = 1e4",
     lambda r: next(x["ratio"] for x in r["general"]["sphere"] if x["N"] == 10_000)),
    ("general SO(3) / Corollary 2, same run, N = 1e4",
     lambda r: next(x["ratio"] for x in r["general"]["so3"] if x["N"] == 10_000)),
    ("S^2 first call at N = 1e4 (trace + compile + run), s", lambda r: r["compile"]["first_call_s"]),
    ("SO(3) first call at N = 1e4, s", lambda r: _first(r["so3"], 10_000)),
    ("seven general problems, compile s (sum)", _problems_compile),
    ("S^2 Tracker call, synchronous dispatch, p50 us",
     lambda r: _own(r, "synchronous", "S^2 Tracker (reference + lift + Corollary 1, checks on)")),
    ("SO(3) Tracker call, synchronous dispatch, p50 us",
     lambda r: _own(r, "synchronous", "SO(3) Tracker (reference + Corollary 2, checks on)")),
    ("jit floor (x + 1), synchronous dispatch, p50 us",
     lambda r: _own(r, "synchronous", "jax.jit floor: x + 1, one numpy array in and out")),
    ("sphere.tracking_force (checked), median us", lambda r: r["latency"]["homtrack.sphere.tracking_force"]["median_us"]),
    ("S^2 N = 1e6 peak RSS above baseline, MiB", lambda r: r["memory"]["peak_above_baseline_mib"]),
    ("numpy dgemm, GFLOP/s (the machine's speed that run)", lambda r: r["flops"]["dgemm_gflops"]),
    ("whole benchmark, wall s", lambda r: r["total_wall_s"]),
]


def _value(fn, res):
    try:
        v = fn(res)
    except (KeyError, IndexError, TypeError, ZeroDivisionError):
        return None
    return None if v is None else float(v)


def table(paths: list[Path]) -> str:
    runs = [json.loads(p.read_text()) for p in paths]
    groups: dict[str, list[dict]] = {}
    for res in runs:
        m = res["machine"]
        groups.setdefault(f"jax {m['jax']}, Python {m['python']}", []).append(res)
    names = list(groups)
    lines = ["| figure | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for label, fn in FIGURES:
        cells = []
        for name in names:
            vals = [v for v in (_value(fn, r) for r in groups[name]) if v is not None]
            if not vals:
                cells.append("-")
                continue
            med = statistics.median(vals)
            each = f" ({', '.join(f'{v:.3g}' for v in vals)})" if len(vals) > 1 else ""
            cells.append(f"{med:.3g}{each}")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", nargs="+", type=Path)
    print(table(parser.parse_args().results))


if __name__ == "__main__":
    main()
