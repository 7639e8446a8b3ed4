"""Smoke test of the benchmark script: ``bench/bench.py --quick`` runs, writes its JSON, and every
baseline agrees with homtrack (about 45 s on 2 cores, almost all of it JIT compilation)."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench" / "bench.py"

# Final |q - q_homtrack| after the quick horizon (40 steps of 1e-3 s). The fixed-step baselines
# run the same RK4 at the same dt, so they agree to round-off; solve_ivp is adaptive RK45 at
# rtol 1e-8 (measured ~6e-11).
TOL = {"numpy_rk4": 1e-12, "numba_rk4": 1e-12, "solve_ivp": 1e-7}


def _positive_finite(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


@pytest.mark.slow
def test_bench_quick(tmp_path):
    out = tmp_path / "results.json"
    proc = subprocess.run([sys.executable, str(BENCH), "--quick", "--out", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "state-steps/s" in proc.stdout
    res = json.loads(out.read_text())

    for key in ("mode", "machine", "sphere", "so3", "r3xso3", "baselines", "latency", "own_loop", "mujoco", "memory",
                "compile", "float32", "general", "lie_loop", "c_batch", "total_wall_s"):
        assert key in res, key
    assert res["mode"] == "quick"
    assert res["machine"]["cpu_count"] >= 1

    for problem in ("sphere", "so3", "r3xso3"):
        measured = [r for r in res[problem] if "skipped" not in r]
        assert measured, problem
        for r in measured:
            assert r["N"] <= 100
            assert _positive_finite(r["throughput"]), (problem, r)
            assert _positive_finite(r["median_s"])

    b = res["baselines"]
    for name, tol in TOL.items():
        if "skipped" in b[name]:
            assert name == "numba_rk4" and b[name]["skipped"] == "numba not installed"
            continue
        assert _positive_finite(b[name]["throughput"]), name
        assert _positive_finite(b[name]["speedup_homtrack"]), name
        assert b[name]["max_q_diff"] <= tol, (name, b[name]["max_q_diff"])
    assert _positive_finite(b["solve_ivp"]["ns_per_state_step"])

    # Theorem 1 through sphere_space(2) is Corollary 1: the same RK4 trajectories to round-off.
    (g,) = res["general"]["sphere"]
    assert g["max_q_diff"] < 1e-10 and _positive_finite(g["ratio"]), g
    assert "Theorem 1 on user-defined spaces" in proc.stdout
    (row,) = res["general"]["problems"]  # the full run's per-problem row, on one small problem
    assert row["problem"] == "spherical_pendulum" and _positive_finite(row["compile_s"])
    assert _positive_finite(row["ns_per_state_step"])

    # The numba RKMK4 kernel on SO(3) runs homtrack's loop: the same final states to round-off.
    lo = res["lie_loop"]
    if "skipped" in lo:
        assert lo["skipped"] == "numba not installed"
    else:
        (r,) = lo["so3_vs_numba"]
        assert r["max_R_diff"] < 1e-12 and r["max_w_diff"] < 1e-12 and r["max_orthogonality_error"] < 1e-12, r
        assert _positive_finite(r["ratio"])

    # The generated-C batch runs simulate's step on simulate's lift table: XLA's states to round-off.
    cb = res["c_batch"]
    if "skipped" not in cb:
        for key in ("c", "c_native"):
            assert cb[key]["max_q_diff_vs_xla"] < 1e-12 and _positive_finite(cb[key]["ns_per_state_step"]), cb[key]
        assert _positive_finite(cb["xla"]["ns_per_state_step"])

    lat = res["latency"]
    for name in ("homtrack.sphere.tracking_force", "numpy formula", "homtrack.lie.tracking_torque (SO3)"):
        assert _positive_finite(lat[name]["median_us"]), name
    assert lat["force_max_abs_diff"] <= 1e-12

    f32 = res["float32"]
    assert f32["float32"]["output_dtype"] == "float32"
    assert 0 < f32["float32"]["max_q_diff_vs_float64"] < 1e-4
    assert abs(f32["float32_15s"]["max_final_error_float32"] - f32["float32_15s"]["max_final_error_float64"]) < 1e-4
    assert _positive_finite(res["flops"]["flops_per_state_step_xla"])
    assert _positive_finite(res["flops"]["floor_ns_per_state_step"])

    # The own-loop table in its own process (quick: the synchronous mode; the full bench adds the
    # asynchronous one, which is the same script with --async).
    assert list(res["own_loop"]) == ["synchronous"]
    for mode in ("synchronous",):
        r = res["own_loop"][mode]
        assert "error" not in r, r
        assert r["async_dispatch"] == (mode == "asynchronous")
        for row in r["latency"].values():
            if isinstance(row, dict):
                assert _positive_finite(row["p50_us"]) and row["p99_us"] >= row["p50_us"]
        for loop in ("S^2", "SO(3)"):
            assert 0.0 <= r["realtime"][loop]["overrun_fraction"] <= 1.0
            assert r["realtime"][loop]["periods"] == 200
    assert "Your own loop (synchronous CPU dispatch)" in proc.stdout
    mj = res["mujoco"]
    assert "error" not in mj, mj
    for key in ("qfrc", "compiled_core", "mj_step", "mj_step_with_callback"):
        assert _positive_finite(mj[key]["p50_us"]) and mj[key]["p99_us"] >= mj[key]["p50_us"]
    assert mj["compiled_core"]["p50_us"] <= mj["qfrc"]["p50_us"]  # the floor of the same call
    assert _positive_finite(mj["held_batch"]["ns_per_state_period"])
    assert "MuJoCo loop (homtrack.mujoco on the double_pendulum" in proc.stdout
