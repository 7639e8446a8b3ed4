"""float32 against float64 on S^2: the speed and the accuracy cost of ``dtype="float32"``.

The S^2 run of ``batch.py``'s table at N = 1e4 in float32 (``simulate(..., dtype="float32")``)
from the same float64 states, timed side by side with float64; the final states compared; a
longer horizon at dt = 1e-2 (does the float32 loop still converge?); and what the checked API
says to float32 *inputs*.

Called by ``bench/bench.py`` (key ``float32``); run alone:
``python bench/float32.py [--quick] [--json PATH] [--merge bench/results.json]``.
"""

from __future__ import annotations

import jax
import numpy as np

import homtrack.sphere as hs
from common import DT, KD, KP, _timed, config, progress, section_main, sphere_final, sphere_run
from homtrack.sphere.references import FigureEight


def bench_float32(cfg: dict, cache: dict) -> dict:
    """The S^2 run in float32 (``simulate(..., dtype="float32")``) from the same float64 states,
    side by side with float64: throughput ratio and the accuracy cost (max |q32 - q64| at the
    end, max ||q| - 1|, and the final tracking error of both); and what the checked API says to
    float32 *inputs* (their rounding, ~6e-8, is above its 1e-8 unit-norm tolerance)."""
    N = cfg["float32_source"]
    steps = cfg["sphere"][N]
    q0, qd0, q64_final = sphere_final(cache, N, steps)
    out: dict = dict(N=N, steps=steps)

    def run32():
        res = hs.simulate(FigureEight(), q0, qd0, kp=KP, kd=KD, t_final=steps * DT, dt=DT, save_every=steps,
                          dtype="float32")
        jax.block_until_ready(res.q)
        return res

    r32 = _timed(run32, cfg["repeats"])
    r64 = _timed(lambda: sphere_run(q0, qd0, steps), cfg["repeats"])
    res = r32.pop("result")
    q_end = np.asarray(res.q[-1], dtype=np.float64)
    out["float32"] = dict(
        output_dtype=str(res.q.dtype), first_call_s=r32["first_call_s"], median_s=r32["median_s"],
        throughput=N * steps / r32["median_s"], float64_median_s=r64["median_s"],
        speedup_vs_float64=r64["median_s"] / r32["median_s"],
        max_q_diff_vs_float64=float(np.abs(q_end - q64_final).max()),
        max_unit_norm_error=float(np.abs(np.linalg.norm(q_end, axis=1) - 1).max()),
    )
    # A longer horizon at dt = 1e-2 (1000 states, 15 s; 3 s in --quick): does the float32 loop
    # still converge, and how far does it end from float64?
    qa, qda = q0[:1000], qd0[:1000]
    t_long = 3.0 if cfg["quick"] else 15.0
    long = {dt_: hs.simulate(FigureEight(), qa, qda, kp=KP, kd=KD, t_final=t_long, dt=1e-2,
                             save_every=int(round(t_long / 1e-2)), dtype=dt_)
            for dt_ in ("float32", "float64")}
    e32, e64 = (np.asarray(long[k].position_error[-1]) for k in ("float32", "float64"))
    out["float32_15s"] = dict(states=int(qa.shape[0]), dt=1e-2, t_final=t_long,
                              max_final_error_float32=float(e32.max()), max_final_error_float64=float(e64.max()),
                              max_q_diff=float(np.abs(np.asarray(long["float32"].q[-1], dtype=np.float64)
                                                      - np.asarray(long["float64"].q[-1])).max()))
    try:
        sphere_run(q0.astype(np.float32), qd0.astype(np.float32), steps)
        out["float32_inputs"] = dict(ok=True)
    except ValueError as err:
        out["float32_inputs"] = dict(ok=False, error=str(err))
    progress("float32 done")
    return out


def report(res: dict) -> list[str]:
    f = res["float32"]
    a = f["float32"]
    L = [f"float32 (S^2, N = {f['N']}, {f['steps']} steps, simulate(..., dtype='float32') from the float64 states):",
         f"  output {a['output_dtype']}, {a['throughput']:.3e} state-steps/s = {a['speedup_vs_float64']:.2f}x float64 "
         f"(side by side); max |q32 - q64| = {a['max_q_diff_vs_float64']:.1e}, max ||q| - 1| = {a['max_unit_norm_error']:.1e}"]
    g = f["float32_15s"]
    L.append(f"  {g['states']} states, {g['t_final']:g} s at dt = 1e-2: final max |q - q_d| float32 {g['max_final_error_float32']:.1e}, "
             f"float64 {g['max_final_error_float64']:.1e}; max |q32 - q64| {g['max_q_diff']:.1e}")
    L.append("  float32 inputs to the checked API: " + ("accepted" if f["float32_inputs"]["ok"] else f["float32_inputs"]["error"]))
    return L


if __name__ == "__main__":
    section_main(__doc__, lambda quick: dict(float32=bench_float32(config(quick), {})), report)
