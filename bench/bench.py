"""Benchmarks of homtrack's closed loops against plain numpy / scipy / numba baselines.

Run ``python bench/bench.py`` (full size, a few minutes on 2 cores) or
``python bench/bench.py --quick`` (tiny sizes, a smoke test). Results are printed as a table and
written as JSON (``--out``, default ``bench/results.json``).

Each question is a script of its own in ``bench/``, run here in this order and alone with
``python bench/<question>.py [--quick] [--json PATH] [--merge bench/results.json]`` (all float64,
RK4 with fixed dt = 1e-3 unless stated; sizes and problems in ``common.py``):

1. ``batch.py``: throughput of ``homtrack.sphere.simulate`` on S^2 and ``homtrack.lie.simulate``
   on SO(3) and R^3 x SO(3), compile time excluded (the groups' N = 1e6 rows in a subprocess);
2. ``baselines.py``: scipy ``solve_ivp``, numpy RK4 and numba RK4 on the same S^2 problem, each
   checked against homtrack's final ``q``;
3. ``latency.py``: single-call latency of ``homtrack.sphere.tracking_force`` and
   ``homtrack.lie.tracking_torque`` with numpy inputs, against the plain numpy formula;
4. ``own_loop.py`` (both CPU dispatch modes) and ``mujoco_loop.py``, each in a fresh process;
5. ``memory.py``: peak RSS of an N = 1e6 S^2 run in a subprocess, and compile time;
6. ``float32.py``: the float32 mode against float64 (speed and accuracy);
7. ``flops.py``: XLA's FLOP count per state-step and the machine's dgemm rate (the FLOP floor);
8. ``general_spaces.py``: Theorem 1 on user-defined spaces against the corollaries, and the
   compile time and cost of every shipped general problem;
9. ``lie_loop.py``: the SO(3) loop against a hand-fused numba RKMK4 kernel, and a profile of the
   Lie-group loops;
10. ``c_batch.py``: the generated-C batch backend (``homtrack.codegen.batch``) on the S^2 problem
    at N = 1e4, beside XLA and the numba kernel.

numba is optional: without it the numba baselines are recorded as skipped.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np
import scipy

import homtrack

# The questions' scripts, beside this one (bench/ is on the path when it runs).
import baselines
import batch
import c_batch
import flops
import float32
import general_spaces
import latency
import lie_loop
import memory
from common import DT, HERE, KP, MASS, _clean, config, progress

numba = baselines.numba


def bench_own_loop(cfg: dict) -> dict:
    """``bench/own_loop.py`` in fresh processes, with synchronous and with asynchronous CPU dispatch
    (the setting is read when JAX's CPU backend starts, so it needs a process of its own)."""
    out = {}
    # The quick smoke runs the synchronous mode only: the asynchronous one is the same script
    # with one flag, and a process of its own costs the suite a JAX start and its compilations.
    modes = (("synchronous", []),) if cfg["quick"] else (("synchronous", []), ("asynchronous", ["--async"]))
    for mode, flags in modes:
        path = Path(tempfile.mkdtemp()) / "own_loop.json"
        cmd = [sys.executable, str(HERE / "own_loop.py"), "--json", str(path)] + flags + (["--quick"] if cfg["quick"] else [])
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
        out[mode] = json.loads(path.read_text()) if proc.returncode == 0 else dict(error=proc.stderr[-2000:])
    progress("own loop done")
    return out


def bench_mujoco(cfg: dict) -> dict:
    """``bench/mujoco_loop.py`` in a fresh process (synchronous dispatch): the controller's call
    from a live MjData beside ``mj_step``, and the held batch's cost per state-period."""
    path = Path(tempfile.mkdtemp()) / "mujoco_loop.json"
    cmd = [sys.executable, str(HERE / "mujoco_loop.py"), "--json", str(path)] + (["--quick"] if cfg["quick"] else [])
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    progress("mujoco loop done")
    return json.loads(path.read_text()) if proc.returncode == 0 else dict(error=proc.stderr[-2000:])



def _mujoco_lines(mj: dict) -> list[str]:
    if "error" in mj:
        return ["", f"MuJoCo loop: failed: {mj['error']}"]
    if not mj:
        return []
    L = ["", f"MuJoCo loop (homtrack.mujoco on the {mj['model']}, nv = {mj['nv']}, MuJoCo {mj['mujoco_version']}, "
             "synchronous dispatch), p50 / p99:"]
    for key, text in (("qfrc", "controller.qfrc(model, data) from a live MjData"),
                      ("compiled_core", "the compiled call alone (state already packed)"),
                      ("mj_step", "mj_step, no controller (RK4)"),
                      ("mj_step_with_callback", "mj_step with the controller in the control callback")):
        L.append(f"  {text:<56} {mj[key]['p50_us']:8.1f} / {mj[key]['p99_us']:8.1f} us")
    hb = mj["held_batch"]
    L.append(f"  held batch, {hb['states']} states at {hb['control_rate_hz']:g} Hz (mujoco.batch): "
             f"{hb['ns_per_state_period']:.0f} ns per state-period")
    return L


def report(res: dict) -> str:
    """The results as a readable text table."""
    m = res["machine"]
    L = [f"homtrack {m['homtrack']} benchmark ({res['mode']}), os.cpu_count() = {m['cpu_count']}, "
         f"jax {m['jax']} on {m['jax_backend']}, numpy {m['numpy']}, scipy {m['scipy']}, numba {m['numba']}",
         f"S^2 FigureEight, kp = kd = {KP}, m = {MASS}, RK4 dt = {DT}; medians of {res['repeats']} timed runs after a warm-up", ""]
    L += batch.report(res)
    L += [""] + baselines.report(res)
    L += [""] + latency.report(res)
    # Imported only now: importing own_loop sets JAX's CPU dispatch mode, which the measurements
    # above must have run under as they found it.
    import own_loop

    for mode, r in res["own_loop"].items():
        L += [""] + (own_loop.report(r) if "error" not in r else [f"Your own loop ({mode}): failed: {r['error']}"])
    L += _mujoco_lines(res.get("mujoco", {}))
    for section in (memory, float32, flops):
        L += [""] + section.report(res)
    L += [""] + general_spaces.report(res["general"])
    L += [""] + lie_loop.report(res["lie_loop"])
    L += [""] + c_batch.report(res)
    L += ["", f"total wall time {res['total_wall_s']:.1f} s"]
    return "\n".join(L)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny sizes, one repeat, no subprocess (smoke test)")
    parser.add_argument("--out", type=Path, default=HERE / "results.json", help="JSON output path")
    args = parser.parse_args(argv)

    cfg = config(args.quick)
    t_start = time.perf_counter()
    # What one question leaves for the next: the S^2 runs' states and final q, the lift table.
    cache: dict = {}
    res: dict = dict(
        mode="quick" if args.quick else "full",
        repeats=cfg["repeats"],
        machine=dict(cpu_count=os.cpu_count(), platform=platform.platform(), python=platform.python_version(),
                     homtrack=homtrack.__version__, jax=jax.__version__, jax_backend=jax.default_backend(),
                     numpy=np.__version__, scipy=scipy.__version__,
                     numba=numba.__version__ if numba is not None else "not installed",
                     x64=bool(jax.config.jax_enable_x64)),
    )
    res.update(batch.run(cfg, cache))  # sphere, so3, r3xso3
    res.update(baselines.run(cfg, cache, res["sphere"]))
    res["latency"] = latency.bench_latency(cfg, cache)
    res["own_loop"] = bench_own_loop(cfg)
    res["mujoco"] = bench_mujoco(cfg)
    res.update(memory.run(cfg, cache, res["sphere"]))  # memory, compile
    res["float32"] = float32.bench_float32(cfg, cache)
    res["flops"] = flops.bench_flops(cfg)
    res["general"] = general_spaces.bench_general(cfg["quick"], progress=progress)
    res["lie_loop"] = lie_loop.bench_lie_loop(cfg["quick"], progress=progress)
    res.update(c_batch.run(cfg, cache))
    res["total_wall_s"] = time.perf_counter() - t_start
    print(report(res))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(_clean(res), indent=2))
    print(f"wrote {args.out}")
    return res


if __name__ == "__main__":
    main()
