"""The C batch backend on S^2: generated C over N states beside XLA and the numba kernel.

``homtrack.codegen.batch.SphereBatch`` runs the exported closed-loop step (Corollary 1 at every
RK4 stage, the plant, the projection: ``simulate``'s chunk step, translated to C and compiled
-O3 with OpenMP when available) over N states, on the lift table ``simulate`` builds (computed
once in JAX, shared by every state; its time is reported apart, as it does not grow with N). The
problem is ``batch.py``'s S^2 one (FigureEight, kp = kd = 4, m = 1, dt = 1e-3, float64) at
N = 1e4; beside it, ``homtrack.sphere.simulate`` (XLA) and ``baselines.py``'s numba RK4 kernel
on the same states, each timed here (medians after a warm-up), and the C's final ``q`` checked
against XLA's.

Called by ``bench/bench.py`` (key ``c_batch``); run alone:
``python bench/c_batch.py [--quick] [--json PATH] [--merge bench/results.json]``.
"""

from __future__ import annotations

import time

import jax.numpy as jnp
import numpy as np

from baselines import _make_numba_kernel, numba
from common import DT, KD, KP, MASS, _timed, baseline_table, config, progress, section_main, sphere_run, sphere_states
from homtrack.sphere import lift as lifts
from homtrack.sphere.references import FigureEight


def bench_c_batch(cfg: dict, cache: dict) -> dict:
    """ns per state-step of the C batch, XLA and numba at N = ``cfg["rk4_source"]``."""
    from homtrack.codegen import batch, build

    try:
        build.compiler()
    except RuntimeError as e:
        return dict(skipped=str(e))
    N = cfg["rk4_source"]
    steps = cfg["sphere"][N]
    q0, qdot0 = (np.asarray(x) for x in sphere_states(N))
    out: dict = dict(N=N, steps=steps)

    ref = FigureEight()
    R0 = np.asarray(lifts.default_initial(jnp.asarray(ref(0.0)[0])))
    tab = _timed(lambda: batch.lift_table(ref, R0, 0.0, DT, steps), cfg["repeats"])
    table = tab.pop("result")[0]
    out["table_s"], out["table_ns_per_step"] = tab["median_s"], tab["median_s"] / steps * 1e9
    states = np.concatenate([q0, qdot0], axis=1)
    finals = {}
    # The portable build (baseline x86-64 vectors) and the machine's own (-march=native).
    for key, flags in (("c", ()), ("c_native", ("-march=native",))):
        t = time.perf_counter()
        backend = batch.SphereBatch(2, flags=flags)
        build_s = time.perf_counter() - t  # translation + compilation (the compile is cached after the first)
        rc = _timed(lambda b=backend: b.run(states, table, [KP, KD, MASS, DT]), max(3, cfg["repeats"]))
        finals[key], status = rc.pop("result")
        out[key] = dict(ns_per_state_step=rc["median_s"] / (N * steps) * 1e9, runs_s=rc["runs_s"],
                        flags=list(backend.flags), openmp=backend.openmp, threads=backend.threads,
                        refused=int(np.count_nonzero(status)), build_s=build_s)
        progress(f"C batch {' '.join(backend.flags)}: {out[key]['ns_per_state_step']:.1f} ns per state-step "
                 f"({backend.threads} threads)")

    rx = _timed(lambda: sphere_run(jnp.asarray(q0), jnp.asarray(qdot0), steps), cfg["repeats"])
    sim = rx.pop("result")
    out["xla"] = dict(ns_per_state_step=rx["median_s"] / (N * steps) * 1e9, runs_s=rx["runs_s"])
    for key, final in finals.items():
        out[key]["max_q_diff_vs_xla"] = float(np.abs(final[:, :3] - np.asarray(sim.q[-1])).max())
        out[key]["max_qdot_diff_vs_xla"] = float(np.abs(final[:, 3:] - np.asarray(sim.qdot[-1])).max())
    progress(f"XLA: {out['xla']['ns_per_state_step']:.1f} ns per state-step")

    if numba is None:
        out["numba"] = dict(skipped="numba not installed")
    else:
        kernel = _make_numba_kernel(inline=not cfg["quick"])
        lt = baseline_table(cfg, cache)
        args = (lt["Rd"], lt["Rd_dot"], lt["Rd_ddot"])
        kernel(q0[:2], qdot0[:2], *args, 1, DT, KP, KD, MASS)  # compile
        rn = _timed(lambda: kernel(q0, qdot0, *args, steps, DT, KP, KD, MASS), max(3, cfg["repeats"]))
        qn = rn.pop("result")[0]
        out["numba"] = dict(ns_per_state_step=rn["median_s"] / (N * steps) * 1e9, runs_s=rn["runs_s"],
                            threads=int(numba.get_num_threads()),
                            max_q_diff_vs_xla=float(np.abs(qn - np.asarray(sim.q[-1])).max()))
        progress(f"numba: {out['numba']['ns_per_state_step']:.1f} ns per state-step")
    return out


def run(cfg: dict, cache: dict) -> dict:
    return dict(c_batch=bench_c_batch(cfg, cache))


def report(res: dict) -> list[str]:
    r = res["c_batch"]
    if "skipped" in r:
        return [f"C batch backend on S^2: skipped: {r['skipped']}"]
    L = [f"C batch backend on S^2 (homtrack.codegen.batch), N={r['N']}, {r['steps']} steps, same problem as above:",
         f"  {'backend':<52} {'ns/state-step':>14} {'max|dq| vs XLA':>15}"]
    for key, label in (("c", "generated C, -O3"), ("c_native", "generated C, -O3 -march=native")):
        c = r[key]
        label += f", {c['threads']} thread(s)" + (" (OpenMP)" if c["openmp"] else "")
        L.append(f"  {label:<52} {c['ns_per_state_step']:>14.1f} {c['max_q_diff_vs_xla']:>15.2e}")
    L.append(f"  {'homtrack.sphere.simulate (XLA)':<52} {r['xla']['ns_per_state_step']:>14.1f} {'':>15}")
    n = r["numba"]
    if "skipped" in n:
        L.append(f"  {'numba RK4 (prange)':<52} skipped: {n['skipped']}")
    else:
        L.append(f"  {'numba RK4 (prange), ' + str(n['threads']) + ' threads':<52} {n['ns_per_state_step']:>14.1f} "
                 f"{n['max_q_diff_vs_xla']:>15.2e}")
    L.append(f"  (the C reads a lift table built once in JAX: {r['table_s']:.3f} s for the run, "
             f"{r['table_ns_per_step']:.0f} ns per step for all states)")
    return L


if __name__ == "__main__":
    section_main(__doc__, lambda quick: run(config(quick), {}), report)
