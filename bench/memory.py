"""Memory and compile time: the peak RSS of an N = 1e6 S^2 run, and the S^2 first call.

Peak RSS of fresh processes that run the N = 1e6 S^2 simulation (two samples saved) over 20 and
200 steps, above their baseline after import and compilation, against 3x the state arrays plus
the saved samples (issue 18); ``batch.py``'s N = 1e6 group rows run in the same subprocess
(:func:`run_child`). The compile time is the S^2 throughput table's first call at N = 1e4 less
its median run.

Called by ``bench/bench.py`` (keys ``memory``, ``compile``); run alone:
``python bench/memory.py [--quick] [--json PATH] [--merge bench/results.json]`` (``--quick``
skips the subprocesses).
"""

from __future__ import annotations

import dataclasses
import json
import resource
import subprocess
import sys
import time

import jax

from common import (HERE, MEMORY_TARGET_RATIO, _timed, config, group_problem, group_run, progress, section_main,
                    sphere_run, sphere_states)


def _rss_mib(field: str = "VmRSS:") -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(field):
                return int(line.split()[1]) / 1024.0
    raise OSError(f"{field} not in /proc/self/status")


def _peak_rss_mib() -> float:
    """Peak resident set size of this process (VmHWM), MiB."""
    try:
        return _rss_mib("VmHWM:")
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _reset_peak_rss() -> bool:
    """Reset VmHWM to the current RSS (Linux >= 4.0, ``clear_refs`` 5); False if not possible."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def _child_main(kind: str, N: int, steps: int, repeats: int) -> None:
    """Entry point of the memory subprocess: one problem at size N, prints a JSON line.

    The baseline is the RSS after import and after compiling every program of the run (a
    warm-up at 4096 states: the chunk and table programs do not depend on N). The peak is then
    measured over making the N states and one run (VmHWM, reset at the baseline), and compared
    with the state arrays plus the saved samples (issue 18's target: at most 3x)."""
    rss_import = _peak_rss_mib()

    def problem(n):
        if kind == "sphere":
            q0, qd0 = sphere_states(n)
            return (q0, qd0), lambda: sphere_run(q0, qd0, steps)
        group, ref, g0, xi0, kw = group_problem(kind, n)
        return (g0, xi0), lambda: group_run(group, ref, g0, xi0, kw, steps)

    _, warm = problem(4096)
    t = time.perf_counter()
    warm()
    warm_s = time.perf_counter() - t
    del warm
    baseline = _rss_mib()
    reset = _reset_peak_rss()
    states, fn = problem(N)
    jax.block_until_ready(states)
    rss_states = _rss_mib()
    t = time.perf_counter()
    result = fn()
    first = time.perf_counter() - t
    peak = _rss_mib("VmHWM:")
    state_mib = sum(x.nbytes for x in jax.tree_util.tree_leaves(states)) / 2**20
    sample_mib = sum(x.nbytes for x in jax.tree_util.tree_leaves([getattr(result, f.name) for f in dataclasses.fields(result)])
                     if hasattr(x, "nbytes") and x.ndim >= 2 and N in x.shape) / 2**20
    del result
    r = _timed(fn, repeats - 1) if repeats > 1 else dict(median_s=first, runs_s=[first])
    r.pop("result", None)
    r.pop("first_call_s", None)  # the first call at this N is ``first`` above
    print(json.dumps(dict(kind=kind, N=N, steps=steps, first_call_s=first, warmup_compile_s=warm_s, **r,
                          throughput=N * steps / r["median_s"], rss_after_import_mib=rss_import,
                          baseline_rss_mib=baseline, peak_reset=reset, rss_after_states_mib=rss_states,
                          peak_rss_mib=peak, peak_above_baseline_mib=peak - baseline,
                          state_arrays_mib=state_mib, saved_samples_mib=sample_mib,
                          ratio_to_states_and_samples=(peak - baseline) / (state_mib + sample_mib))))


def run_child(kind: str, N: int, steps: int, repeats: int) -> dict:
    """Run :func:`_child_main` in a fresh interpreter; add its peak RSS as seen by the parent."""
    cmd = [sys.executable, str(HERE / "memory.py"), "--child", kind, str(N), str(steps), str(repeats)]
    t = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    wall = time.perf_counter() - t
    if proc.returncode != 0:
        return dict(error=proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else f"rc {proc.returncode}")
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    # ru_maxrss of children is the max over all waited-for children so far (kB on Linux). On Linux
    # it also counts the parent's pages the child held between (v)fork and exec, so it reads at
    # least the parent's peak RSS: the child's own VmHWM (peak_rss_mib) is the number to use.
    res["ru_maxrss_children_mib"] = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    res["parent_peak_rss_mib"] = _peak_rss_mib()
    res["subprocess_wall_s"] = wall
    return res


def bench_memory(cfg: dict) -> dict:
    """Peak RSS of fresh processes that run the N = 1e6 S^2 simulation (two samples saved) over
    20 and 200 steps, above their baseline after import and compilation, against 3x the state
    arrays plus the saved samples (issue 18)."""
    if not cfg["memory"]:
        return dict(skipped="quick mode")
    N = 1_000_000
    res = run_child("sphere", N, cfg["sphere"].get(N, 2), 1)
    res["target_ratio"] = MEMORY_TARGET_RATIO
    # O(N), not O(N T): the same N over 10x the horizon (two samples saved either way), also
    # the per-state cost once dispatch and assembly are amortised over more steps.
    longer = run_child("sphere", N, 10 * res["steps"], 1) if "error" not in res else dict(error="skipped")
    if "error" not in longer:
        res["longer_horizon"] = dict(steps=longer["steps"], peak_rss_mib=longer["peak_rss_mib"],
                                     peak_above_baseline_mib=longer["peak_above_baseline_mib"],
                                     ratio_to_states_and_samples=longer["ratio_to_states_and_samples"],
                                     median_s=longer["median_s"], ns_per_state_step=1e9 / longer["throughput"])
    progress(f"memory: peak RSS {res.get('peak_above_baseline_mib', float('nan')):.0f} MiB above the compiled baseline")
    return res


def compile_row(cfg: dict, sphere_rows: list[dict]) -> dict:
    """Tracing + compilation of the S^2 loop: the throughput table's first call at N = 1e4 less
    its median run."""
    n_c = 10_000 if 10_000 in cfg["sphere"] else min(cfg["sphere"])
    row = next(r for r in sphere_rows if r["N"] == n_c)
    return dict(N=n_c, first_call_s=row["first_call_s"], compile_s=row["first_call_s"] - row["median_s"])


def run(cfg: dict, cache: dict, sphere_rows: list[dict] | None = None) -> dict:
    """``memory`` and ``compile``; alone, the throughput table's sizes up to N = 1e4 run first,
    as in ``bench/bench.py``, so that the first call there compiles what it compiles there."""
    if sphere_rows is None:
        from batch import bench_sphere  # here, not at the top: batch imports this module

        sphere_rows = bench_sphere(cfg, cache, up_to=10_000)
    return dict(memory=bench_memory(cfg), compile=compile_row(cfg, sphere_rows))


def report(res: dict) -> list[str]:
    L = ["Memory and compile:"]
    mem = res["memory"]
    if "skipped" in mem:
        L.append(f"  memory: skipped ({mem['skipped']})")
    elif "error" in mem:
        L.append(f"  memory: subprocess failed: {mem['error']}")
    else:
        def line(r, steps):
            ok = "met" if r["ratio_to_states_and_samples"] <= mem["target_ratio"] else "not met"
            return (f"  S^2 N = {mem['N']}, {steps} steps, fresh process: peak RSS {r['peak_above_baseline_mib']:.0f} MiB "
                    f"above the compiled baseline = {r['ratio_to_states_and_samples']:.2f}x the states + samples "
                    f"(target <= {mem['target_ratio']:g}x, {ok})")
        L.append(line(mem, mem["steps"]))
        L.append(f"    baseline after import + compile {mem['baseline_rss_mib']:.0f} MiB (import alone "
                 f"{mem['rss_after_import_mib']:.0f}); states {mem['state_arrays_mib']:.0f} MiB, saved samples "
                 f"{mem['saved_samples_mib']:.0f} MiB; absolute peak {mem['peak_rss_mib']:.0f} MiB")
        if "longer_horizon" in mem:
            lh = mem["longer_horizon"]
            L.append(line(lh, lh["steps"]) + f"; {lh['ns_per_state_step']:.1f} ns per state-step there")
    c = res["compile"]
    L.append(f"  S^2 first call at N = {c['N']}: {c['first_call_s']:.2f} s, i.e. about {c['compile_s']:.2f} s "
             "of tracing + compilation beyond one run")
    return L


if __name__ == "__main__":
    if sys.argv[1:2] == ["--child"]:
        # What bench.py's child imported before the split, so that the absolute RSS figures
        # (after import, baseline, peak) stay comparable with earlier results files.
        import scipy.integrate  # noqa: F401

        try:
            import numba  # noqa: F401
        except ImportError:  # pragma: no cover - depends on the environment
            pass
        kind, N, steps, repeats = sys.argv[2:6]
        _child_main(kind, int(N), int(steps), int(repeats))
    else:
        section_main(__doc__, lambda quick: run(config(quick), {}), report)
