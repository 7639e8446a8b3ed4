"""Benchmarks of homtrack's closed loops against plain numpy / scipy / numba baselines.

Run ``python bench/bench.py`` (full size, a few minutes on 2 cores) or
``python bench/bench.py --quick`` (tiny sizes, a smoke test). Results are printed as a table and
written as JSON (``--out``, default ``bench/results.json``).

What is measured (all float64, RK4 with fixed dt = 1e-3 unless stated):

1. throughput (state-steps per second, compile time excluded, median of repeats) of the batch
   simulators: ``homtrack.sphere.simulate`` on S^2, ``homtrack.lie.simulate`` on SO(3) and on
   R^3 x SO(3), saving only the first and last sample;
2. baselines on the same S^2 problem (FigureEight reference, kp = kd = 4, m = 1, the same
   Corollary 1 formula), all reading one precomputed table of the lift ``Rd, Rd_dot, Rd_ddot``
   on the grid of RK stage times: scipy ``solve_ivp`` (RK45) one state at a time, vectorised
   numpy RK4, and a numba ``prange`` RK4 kernel (only if numba imports); each is checked
   against homtrack's final ``q`` from the same initial states;
3. single-call latency of ``homtrack.sphere.tracking_force`` and ``homtrack.lie.tracking_torque``
   with numpy inputs, against the plain numpy formula;
4. peak RSS of an N = 1e6 S^2 run in a subprocess (and of SO(3) at N = 1e6), compile time;
5. the float32 mode against float64 (speed and accuracy);
6. XLA's FLOP count per state-step and the machine's dgemm rate (the FLOP floor);
7. Theorem 1 on user-defined spaces against the corollaries on the same problems, and the compile
   time and cost of every shipped general problem (``bench/general_spaces.py``);
8. the SO(3) loop against a hand-fused numba RKMK4 kernel, and a profile of the Lie-group loops
   (``bench/lie_loop.py``).

numba is optional: without it the numba baseline is recorded as skipped.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import scipy
from scipy.integrate import solve_ivp

import homtrack
import homtrack.lie as lie
import homtrack.navigation as navigation
import homtrack.sphere as hs
from homtrack.lie.references import FlippingHelix, TumblingAttitude
from homtrack.sphere.references import FigureEight

try:  # optional baseline
    import numba
except ImportError:  # pragma: no cover - depends on the environment
    numba = None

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


# --------------------------------------------------------------------------------------------
# helpers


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


# --------------------------------------------------------------------------------------------
# 1. homtrack throughput


def bench_sphere(cfg: dict, cache: dict) -> list[dict]:
    """S^2 closed loop (Corollary 1 + plant, RK4): state-steps/s of ``homtrack.sphere.simulate``
    per N, the median of ``repeats`` timed calls after one warm-up call with the same shapes.
    The final states are kept in ``cache`` for the baselines' accuracy checks."""
    rows = []
    for N, steps in cfg["sphere"].items():
        q0, qdot0 = sphere_states(N)
        jax.block_until_ready((q0, qdot0))
        r = _timed(lambda: sphere_run(q0, qdot0, steps), cfg["repeats"])
        cache[("sphere", N, steps)] = (np.asarray(q0), np.asarray(qdot0), np.asarray(r.pop("result").q[-1]))
        rows.append(dict(N=N, steps=steps, **r, throughput=N * steps / r["median_s"]))
        _progress(f"S^2 N={N:>8} steps={steps:>6}: {rows[-1]['throughput']:.3g} state-steps/s")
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
        _progress(f"{name} N={N:>8} steps={steps:>6}: {rows[-1]['throughput']:.3g} state-steps/s")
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
    child = _child(name, 1_000_000, steps, cfg["repeats"])
    if "error" in child:
        return dict(N=1_000_000, skipped=f"subprocess failed: {child['error']}")
    child["fits_2GB"] = child["peak_rss_mib"] <= MEMORY_LIMIT_MIB
    if not child["fits_2GB"]:
        child["note"] = f"peak RSS {child['peak_rss_mib']:.0f} MiB exceeds {MEMORY_LIMIT_MIB:.0f} MiB"
    return child


# --------------------------------------------------------------------------------------------
# 2. baselines (plain numpy / scipy / numba) on the same S^2 problem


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


def accel_numpy(q, qdot, f, m=MASS):
    """The plant on S^2: ``qddot = -|qdot|^2 q + (f - (f.q) q) / m`` (one state or (N, 3))."""
    ft = f - np.sum(f * q, axis=-1, keepdims=True) * q
    return -np.sum(qdot * qdot, axis=-1, keepdims=True) * q + ft / m


def force_numpy_batch(q, qdot, Rd, Rd_dot, Rd_ddot, kp=KP, kd=KD, m=MASS):
    """Corollary 1 for ``(N, 3)`` states and one lift jet (``x @ A`` is ``A^T x`` row-wise)."""
    qd = Rd[:, 2]
    z = (q @ Rd_ddot + 2.0 * (qdot @ Rd_dot)) @ Rd.T
    pot = (q @ qd)[:, None] * q - qd
    return -kp * pot - kd * (qdot + (q @ Rd_dot) @ Rd.T) + m * (np.sum(z * q, 1, keepdims=True) * q - z)


def _hermite_coefficients(table: dict) -> np.ndarray:
    """Quintic Hermite coefficients ``(K-1, 6, 9)`` of ``Rd`` on each interval of the stage grid,
    in the local variable ``s in [0, 1]``, from the tabulated ``Rd, Rd_dot, Rd_ddot``."""
    h = DT / 2
    P, D1, D2 = (table[k].reshape(-1, 9) for k in ("Rd", "Rd_dot", "Rd_ddot"))
    p0, p1, d0, d1, a0, a1 = P[:-1], P[1:], h * D1[:-1], h * D1[1:], h * h * D2[:-1], h * h * D2[1:]
    c0, c1, c2 = p0, d0, 0.5 * a0
    c3 = 10 * (p1 - p0) - 6 * d0 - 4 * d1 - 1.5 * a0 + 0.5 * a1
    c4 = -15 * (p1 - p0) + 8 * d0 + 7 * d1 + 1.5 * a0 - a1
    c5 = 6 * (p1 - p0) - 3 * d0 - 3 * d1 - 0.5 * a0 + 0.5 * a1
    return np.stack([c0, c1, c2, c3, c4, c5], axis=1)


def baseline_solve_ivp(q0, qdot0, t_final: float, table: dict) -> dict:
    """scipy ``solve_ivp`` (RK45, rtol 1e-8, atol 1e-10), one call per initial state, with the
    numpy controller. The adaptive solver needs the lift between the tabulated stage times: it is
    read from the table by quintic Hermite interpolation (exact to ~1e-13, coefficients
    precomputed and not timed). Returns wall time and final q of each state."""
    coef = _hermite_coefficients(table)
    h, K = DT / 2, coef.shape[0]
    powers = np.arange(6)

    def jet(t):
        k = min(max(int(t / h), 0), K - 1)
        s = t / h - k
        sp = s ** np.maximum(powers - 2, 0)
        B = np.array([
            s ** powers,
            powers * s ** np.maximum(powers - 1, 0) / h,
            powers * (powers - 1) * sp / (h * h),
        ])
        M = B @ coef[k]
        return M[0].reshape(3, 3), M[1].reshape(3, 3), M[2].reshape(3, 3)

    def rhs(t, y):
        q, qdot = y[:3], y[3:]
        f = force_numpy(q, qdot, *jet(t))
        return np.concatenate([qdot, accel_numpy(q, qdot, f)])

    finals, nfev = [], 0
    t = time.perf_counter()
    for i in range(q0.shape[0]):
        sol = solve_ivp(rhs, (0.0, t_final), np.concatenate([q0[i], qdot0[i]]), method="RK45",
                        rtol=1e-8, atol=1e-10)
        finals.append(sol.y[:3, -1])
        nfev += sol.nfev
    wall = time.perf_counter() - t
    return dict(wall_s=wall, q_final=np.array(finals), nfev=nfev)


def rk4_numpy(q, qdot, table: dict, steps: int):
    """Vectorised numpy RK4 over ``(N, 3)`` arrays with projection onto TS^2 after each step."""
    Rd, R1, R2 = table["Rd"], table["Rd_dot"], table["Rd_ddot"]
    q, qdot = q.copy(), qdot.copy()

    def field(j, q, v):
        return v, accel_numpy(q, v, force_numpy_batch(q, v, Rd[j], R1[j], R2[j]))

    for k in range(steps):
        j = 2 * k
        k1q, k1v = field(j, q, qdot)
        k2q, k2v = field(j + 1, q + 0.5 * DT * k1q, qdot + 0.5 * DT * k1v)
        k3q, k3v = field(j + 1, q + 0.5 * DT * k2q, qdot + 0.5 * DT * k2v)
        k4q, k4v = field(j + 2, q + DT * k3q, qdot + DT * k3v)
        q = q + (DT / 6) * (k1q + 2 * k2q + 2 * k3q + k4q)
        qdot = qdot + (DT / 6) * (k1v + 2 * k2v + 2 * k3v + k4v)
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
        qdot = qdot - np.sum(q * qdot, axis=1, keepdims=True) * q
    return q, qdot


def _make_numba_kernel(block: int = 64, inline: bool = True):
    """The same RK4 loop hand-fused in numba. States are split into blocks of ``block``; the
    blocks run in parallel (``prange``); within a block the loop is steps outer, states inner, so
    each step's three lift jets are loaded once per block and independent states overlap in the
    CPU pipeline. The lift is read from the table (flattened to ``(K, 9)``, row-major).
    ``inline=False`` (used by ``--quick``) compiles in about half the time but runs ~3x slower."""
    njit = numba.njit

    @njit(inline="always" if inline else "never")
    def accel(q0, q1, q2, v0, v1, v2, R, A, B, kp, kd, m):
        # R = Rd, A = Rd_dot, B = Rd_ddot, each a row-major 3x3 as 9 entries
        a0 = A[0] * q0 + A[3] * q1 + A[6] * q2  # a = Rd_dot^T q
        a1 = A[1] * q0 + A[4] * q1 + A[7] * q2
        a2 = A[2] * q0 + A[5] * q1 + A[8] * q2
        w0 = B[0] * q0 + B[3] * q1 + B[6] * q2 + 2.0 * (A[0] * v0 + A[3] * v1 + A[6] * v2)  # w = Rd_ddot^T q + 2 Rd_dot^T qdot
        w1 = B[1] * q0 + B[4] * q1 + B[7] * q2 + 2.0 * (A[1] * v0 + A[4] * v1 + A[7] * v2)
        w2 = B[2] * q0 + B[5] * q1 + B[8] * q2 + 2.0 * (A[2] * v0 + A[5] * v1 + A[8] * v2)
        d0 = R[0] * a0 + R[1] * a1 + R[2] * a2  # d = Rd a
        d1 = R[3] * a0 + R[4] * a1 + R[5] * a2
        d2 = R[6] * a0 + R[7] * a1 + R[8] * a2
        z0 = R[0] * w0 + R[1] * w1 + R[2] * w2  # z = Rd w
        z1 = R[3] * w0 + R[4] * w1 + R[5] * w2
        z2 = R[6] * w0 + R[7] * w1 + R[8] * w2
        qd0, qd1, qd2 = R[2], R[5], R[8]  # q_d = Rd e_3
        pq = qd0 * q0 + qd1 * q1 + qd2 * q2
        zq = z0 * q0 + z1 * q1 + z2 * q2
        f0 = -kp * (pq * q0 - qd0) - kd * (v0 + d0) + m * (zq * q0 - z0)
        f1 = -kp * (pq * q1 - qd1) - kd * (v1 + d1) + m * (zq * q1 - z1)
        f2 = -kp * (pq * q2 - qd2) - kd * (v2 + d2) + m * (zq * q2 - z2)
        fq = f0 * q0 + f1 * q1 + f2 * q2
        vv = v0 * v0 + v1 * v1 + v2 * v2
        return (-vv * q0 + (f0 - fq * q0) / m, -vv * q1 + (f1 - fq * q1) / m, -vv * q2 + (f2 - fq * q2) / m)

    @njit(parallel=True)
    def kernel(q, v, Rd, R1, R2, steps, dt, kp, kd, m):
        N, K = q.shape[0], Rd.shape[0]
        Rf, Af, Bf = Rd.reshape(K, 9), R1.reshape(K, 9), R2.reshape(K, 9)
        qo, vo = np.empty_like(q), np.empty_like(v)
        hh, s6 = 0.5 * dt, dt / 6.0
        for blk in numba.prange((N + block - 1) // block):
            lo = blk * block
            n = min(N, lo + block) - lo
            X = np.empty((6, block))  # structure of arrays: q0 q1 q2 v0 v1 v2
            for i in range(n):
                for c in range(3):
                    X[c, i], X[3 + c, i] = q[lo + i, c], v[lo + i, c]
            for k in range(steps):
                j = 2 * k
                R0, A0, B0 = Rf[j], Af[j], Bf[j]  # stage times t, t + dt/2, t + dt
                Rh, Ah, Bh = Rf[j + 1], Af[j + 1], Bf[j + 1]
                R1_, A1, B1 = Rf[j + 2], Af[j + 2], Bf[j + 2]
                for i in range(n):
                    x0, x1, x2, y0, y1, y2 = X[0, i], X[1, i], X[2, i], X[3, i], X[4, i], X[5, i]
                    # stage slopes: k1 = (y, a), k2 = (y + hh a, b), k3 = (y + hh b, c), k4 = (y + dt c, d)
                    a0, a1, a2 = accel(x0, x1, x2, y0, y1, y2, R0, A0, B0, kp, kd, m)
                    b0, b1, b2 = accel(x0 + hh * y0, x1 + hh * y1, x2 + hh * y2,
                                       y0 + hh * a0, y1 + hh * a1, y2 + hh * a2, Rh, Ah, Bh, kp, kd, m)
                    c0, c1, c2 = accel(x0 + hh * (y0 + hh * a0), x1 + hh * (y1 + hh * a1), x2 + hh * (y2 + hh * a2),
                                       y0 + hh * b0, y1 + hh * b1, y2 + hh * b2, Rh, Ah, Bh, kp, kd, m)
                    d0, d1, d2 = accel(x0 + dt * (y0 + hh * b0), x1 + dt * (y1 + hh * b1), x2 + dt * (y2 + hh * b2),
                                       y0 + dt * c0, y1 + dt * c1, y2 + dt * c2, R1_, A1, B1, kp, kd, m)
                    x0 = x0 + s6 * (y0 + 2 * (y0 + hh * a0) + 2 * (y0 + hh * b0) + (y0 + dt * c0))
                    x1 = x1 + s6 * (y1 + 2 * (y1 + hh * a1) + 2 * (y1 + hh * b1) + (y1 + dt * c1))
                    x2 = x2 + s6 * (y2 + 2 * (y2 + hh * a2) + 2 * (y2 + hh * b2) + (y2 + dt * c2))
                    y0 = y0 + s6 * (a0 + 2 * b0 + 2 * c0 + d0)
                    y1 = y1 + s6 * (a1 + 2 * b1 + 2 * c1 + d1)
                    y2 = y2 + s6 * (a2 + 2 * b2 + 2 * c2 + d2)
                    nrm = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)  # project onto TS^2
                    x0, x1, x2 = x0 / nrm, x1 / nrm, x2 / nrm
                    p = x0 * y0 + x1 * y1 + x2 * y2
                    X[0, i], X[1, i], X[2, i] = x0, x1, x2
                    X[3, i], X[4, i], X[5, i] = y0 - p * x0, y1 - p * x1, y2 - p * x2
            for i in range(n):
                for c in range(3):
                    qo[lo + i, c], vo[lo + i, c] = X[c, i], X[3 + c, i]
        return qo, vo

    return kernel


def bench_baselines(cfg: dict, cache: dict, sphere_rows: list[dict]) -> dict:
    """All S^2 baselines, side by side with homtrack runs from the same initial states; each
    reports its speed, the homtrack/baseline speed ratio and ``max |q - q_homtrack|`` at the end."""
    by_n = {r["N"]: r for r in sphere_rows}
    m, steps_ivp = cfg["ivp"]
    n_rk4 = cfg["rk4_source"]
    steps_rk4 = cfg["sphere"][n_rk4]
    table = cache["lift_table"] = lift_table(max(steps_ivp, steps_rk4) * DT)
    out = dict(lift_table_nodes=int(table["Rd"].shape[0]))

    # a. solve_ivp, one state at a time; homtrack on the same m states (a separate run unless
    # the throughput benchmark already made it)
    if ("sphere", m, steps_ivp) not in cache:
        q0, qd0 = sphere_states(m)
        rh = _timed(lambda: sphere_run(q0, qd0, steps_ivp), cfg["repeats"])
        cache[("sphere", m, steps_ivp)] = (np.asarray(q0), np.asarray(qd0), np.asarray(rh.pop("result").q[-1]))
        same_ns = rh["median_s"] / (m * steps_ivp) * 1e9
    else:
        same_ns = 1e9 / by_n[m]["throughput"]
    q0, qd0, qh = cache[("sphere", m, steps_ivp)]
    r = baseline_solve_ivp(q0, qd0, steps_ivp * DT, table)
    ns = r["wall_s"] / (m * steps_ivp) * 1e9
    ht_ns = 1e9 / by_n[cfg["ivp_batch_N"]]["throughput"]
    out["solve_ivp"] = dict(
        method="RK45 (adaptive), rtol=1e-8, atol=1e-10, one solve_ivp call per state; lift by quintic "
               "Hermite interpolation of the stage-time table",
        states=m, t_final=steps_ivp * DT, wall_s=r["wall_s"], nfev=r["nfev"],
        ns_per_state_step=ns, throughput=1e9 / ns,
        homtrack_same_states_ns_per_state_step=same_ns,
        speedup_homtrack_same_states=ns / same_ns,
        homtrack_ns_per_state_step=ht_ns, homtrack_N=cfg["ivp_batch_N"],
        speedup_homtrack=ns / ht_ns,
        max_q_diff=float(np.abs(r["q_final"] - qh).max()),
        max_unit_norm_drift=float(np.abs(np.linalg.norm(r["q_final"], axis=1) - 1).max()),
    )
    _progress(f"solve_ivp: {ns:.0f} ns per state-step")

    # b. vectorised numpy RK4
    q0, qd0, qh = cache[("sphere", n_rk4, steps_rk4)]
    rr = _timed(lambda: rk4_numpy(q0, qd0, table, steps_rk4), max(1, cfg["repeats"]))
    thr = n_rk4 * steps_rk4 / rr["median_s"]
    out["numpy_rk4"] = dict(
        N=n_rk4, steps=steps_rk4, median_s=rr["median_s"], runs_s=rr["runs_s"], throughput=thr,
        speedup_homtrack=by_n[n_rk4]["throughput"] / thr,
        max_q_diff=float(np.abs(rr["result"][0] - qh).max()),
    )
    _progress(f"numpy RK4: {thr:.3g} state-steps/s")

    # c. numba
    if numba is None:
        out["numba_rk4"] = dict(skipped="numba not installed")
    else:
        kernel = _make_numba_kernel(inline=not cfg["quick"])
        args = (table["Rd"], table["Rd_dot"], table["Rd_ddot"])
        t = time.perf_counter()
        kernel(q0[:2], qd0[:2], *args, 1, DT, KP, KD, MASS)
        compile_s = time.perf_counter() - t
        rr = _timed(lambda: kernel(q0, qd0, *args, steps_rk4, DT, KP, KD, MASS), max(5, cfg["repeats"]))
        thr = n_rk4 * steps_rk4 / rr["median_s"]
        out["numba_rk4"] = dict(
            N=n_rk4, steps=steps_rk4, median_s=rr["median_s"], runs_s=rr["runs_s"], throughput=thr,
            compile_s=compile_s, inlined=not cfg["quick"], threads=int(numba.get_num_threads()), numba_version=numba.__version__,
            speedup_homtrack=by_n[n_rk4]["throughput"] / thr,
            max_q_diff=float(np.abs(rr["result"][0] - qh).max()),
        )
        _progress(f"numba RK4: {thr:.3g} state-steps/s")
    return out


# --------------------------------------------------------------------------------------------
# 3. single-call latency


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
    table = cache["lift_table"]  # arrays already made, so nothing new is compiled here but the controllers
    Rd, R1, R2 = table["Rd"][7], table["Rd_dot"][7], table["Rd_ddot"][7]
    n0 = min(cfg["sphere"])
    q0, qd0, _ = cache[("sphere", n0, cfg["sphere"][n0])]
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
    _progress("latency done")
    return out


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
    _progress("own loop done")
    return out


def bench_mujoco(cfg: dict) -> dict:
    """``bench/mujoco_loop.py`` in a fresh process (synchronous dispatch): the controller's call
    from a live MjData beside ``mj_step``, and the held batch's cost per state-period."""
    path = Path(tempfile.mkdtemp()) / "mujoco_loop.json"
    cmd = [sys.executable, str(HERE / "mujoco_loop.py"), "--json", str(path)] + (["--quick"] if cfg["quick"] else [])
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    _progress("mujoco loop done")
    return json.loads(path.read_text()) if proc.returncode == 0 else dict(error=proc.stderr[-2000:])


# --------------------------------------------------------------------------------------------
# 4. memory and compile time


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


def _child(kind: str, N: int, steps: int, repeats: int) -> dict:
    """Run :func:`_child_main` in a fresh interpreter; add its peak RSS as seen by the parent."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", kind, str(N), str(steps), str(repeats)]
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
    res = _child("sphere", N, cfg["sphere"].get(N, 2), 1)
    res["target_ratio"] = MEMORY_TARGET_RATIO
    # O(N), not O(N T): the same N over 10x the horizon (two samples saved either way), also
    # the per-state cost once dispatch and assembly are amortised over more steps.
    longer = _child("sphere", N, 10 * res["steps"], 1) if "error" not in res else dict(error="skipped")
    if "error" not in longer:
        res["longer_horizon"] = dict(steps=longer["steps"], peak_rss_mib=longer["peak_rss_mib"],
                                     peak_above_baseline_mib=longer["peak_above_baseline_mib"],
                                     ratio_to_states_and_samples=longer["ratio_to_states_and_samples"],
                                     median_s=longer["median_s"], ns_per_state_step=1e9 / longer["throughput"])
    _progress(f"memory: peak RSS {res.get('peak_above_baseline_mib', float('nan')):.0f} MiB above the compiled baseline")
    return res


# --------------------------------------------------------------------------------------------
# 5. float32


def bench_float32(cfg: dict, cache: dict) -> dict:
    """The S^2 run in float32 (``simulate(..., dtype="float32")``) from the same float64 states,
    side by side with float64: throughput ratio and the accuracy cost (max |q32 - q64| at the
    end, max ||q| - 1|, and the final tracking error of both); and what the checked API says to
    float32 *inputs* (their rounding, ~6e-8, is above its 1e-8 unit-norm tolerance)."""
    N = cfg["float32_source"]
    steps = cfg["sphere"][N]
    q0, qd0, q64_final = cache[("sphere", N, steps)]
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
    _progress("float32 done")
    return out


# --------------------------------------------------------------------------------------------
# 6. FLOPs per state-step and the machine's FLOP floor


def bench_flops(cfg: dict) -> dict:
    """XLA's own FLOP count of one chunk of the S^2 loop (``cost_analysis`` of the compiled
    chunk, per state-step), and the machine's float64 matrix-multiply rate (numpy dgemm on all
    cores, median of 3): their ratio is the time per state-step at dgemm peak."""
    from homtrack.sphere import lift as lifts
    from homtrack.sphere import closed_loop as S

    C = 1024
    ref = FigureEight()
    R0 = lifts.default_initial(ref(jnp.asarray(0.0))[0])
    table, _, _ = S._table_block(ref, R0, jnp.asarray(0.0), jnp.asarray(DT), num_steps=1, save_every=1)
    ctx = tuple(x[0] for x in table)
    params = tuple(jnp.asarray(x) for x in (KP, KD, MASS, DT))
    # One RK4 step of C states exactly as the chunk loop runs it (no loop: XLA counts a while
    # body once, not per trip).
    step = jax.jit(jax.vmap(lambda c, y: S._state_step(params, c, y), in_axes=(None, -1), out_axes=-1))
    q = jnp.zeros((3, C)).at[2].set(1.0)
    cost = step.lower(ctx, (q, q)).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    flops = float(cost.get("flops", float("nan"))) / C
    n = 1024 if cfg["quick"] else 2048
    a = np.random.default_rng(0).standard_normal((n, n))
    r = _timed(lambda: a @ a, 3)
    gflops = 2 * n**3 / r["median_s"] / 1e9
    return dict(flops_per_state_step_xla=flops, dgemm_n=n, dgemm_gflops=gflops,
                floor_ns_per_state_step=flops / gflops)


# --------------------------------------------------------------------------------------------
# reporting

_ROWS: dict = {}
_T0 = time.perf_counter()


def _progress(msg: str) -> None:
    print(f"[{time.perf_counter() - _T0:6.1f} s] {msg}", file=sys.stderr, flush=True)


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


def report(res: dict) -> str:
    """The results as a readable text table."""
    m = res["machine"]
    L = [f"homtrack {m['homtrack']} benchmark ({res['mode']}), os.cpu_count() = {m['cpu_count']}, "
         f"jax {m['jax']} on {m['jax_backend']}, numpy {m['numpy']}, scipy {m['scipy']}, numba {m['numba']}",
         f"S^2 FigureEight, kp = kd = {KP}, m = {MASS}, RK4 dt = {DT}; medians of {res['repeats']} timed runs after a warm-up", ""]
    L += _fmt_rows("homtrack.sphere.simulate (S^2):", res["sphere"])
    L += _fmt_rows("homtrack.lie.simulate (SO(3), RKMK4):", res["so3"])
    L += _fmt_rows("homtrack.lie.simulate (R^3 x SO(3), RKMK4):", res["r3xso3"])
    b = res["baselines"]
    L += ["", "Baselines on S^2 (same reference, gains, formula; lift read from a stage-time table):",
          f"  {'baseline':<34} {'ns/state-step':>14} {'homtrack ns':>12} {'homtrack speedup':>17} {'max|dq| vs homtrack':>20}"]
    s = b["solve_ivp"]
    L.append(f"  {'solve_ivp RK45 x' + str(s['states']) + ' states, ' + format(s['t_final'], 'g') + ' s':<34} "
             f"{s['ns_per_state_step']:>14.1f} {s['homtrack_same_states_ns_per_state_step']:>12.1f} "
             f"{s['speedup_homtrack_same_states']:>16.2f}x {s['max_q_diff']:>20.2e}")
    L.append(f"  {'  same, vs homtrack batch N=' + str(s['homtrack_N']):<34} {'':>14} "
             f"{s['homtrack_ns_per_state_step']:>12.1f} {s['speedup_homtrack']:>16.2f}x")
    for key, label in (("numpy_rk4", "numpy RK4"), ("numba_rk4", "numba RK4 (prange)")):
        x = b[key]
        if "skipped" in x:
            L.append(f"  {label:<34} skipped: {x['skipped']}")
            continue
        ht = 1e9 / (x["throughput"] * x["speedup_homtrack"])
        L.append(f"  {label + ', N=' + str(x['N']) + ', ' + str(x['steps']) + ' steps':<34} "
                 f"{1e9 / x['throughput']:>14.1f} {ht:>12.1f} {x['speedup_homtrack']:>16.2f}x {x['max_q_diff']:>20.2e}")
    L.append("  (homtrack speedup = baseline time / homtrack time per state-step; > 1: homtrack faster)")
    lat = res["latency"]
    L += ["", "Single-call latency (one state, numpy in / out):"]
    for k, v in lat.items():
        if isinstance(v, dict):
            L.append(f"  {k:<62} median {v['median_us']:9.1f} us  (p10 {v['p10_us']:.1f}, p90 {v['p90_us']:.1f})")
    L.append(f"  homtrack.sphere.tracking_force / numpy = {lat['ratio_homtrack_over_numpy']:.1f}x; "
             f"max |f difference| = {lat['force_max_abs_diff']:.1e}")
    import own_loop

    for mode, r in res["own_loop"].items():
        L += [""] + (own_loop.report(r) if "error" not in r else [f"Your own loop ({mode}): failed: {r['error']}"])
    mj = res.get("mujoco", {})
    if "error" in mj:
        L += ["", f"MuJoCo loop: failed: {mj['error']}"]
    elif mj:
        L += ["", f"MuJoCo loop (homtrack.mujoco on the {mj['model']}, nv = {mj['nv']}, MuJoCo {mj['mujoco_version']}, "
                  "synchronous dispatch), p50 / p99:"]
        for key, text in (("qfrc", "controller.qfrc(model, data) from a live MjData"),
                          ("compiled_core", "the compiled call alone (state already packed)"),
                          ("mj_step", "mj_step, no controller (RK4)"),
                          ("mj_step_with_callback", "mj_step with the controller in the control callback")):
            L.append(f"  {text:<56} {mj[key]['p50_us']:8.1f} / {mj[key]['p99_us']:8.1f} us")
        hb = mj["held_batch"]
        L.append(f"  held batch, {hb['states']} states at {hb['control_rate_hz']:g} Hz (mujoco.batch): "
                 f"{hb['ns_per_state_period']:.0f} ns per state-period")
    L += ["", "Memory and compile:"]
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
    f = res["float32"]
    a = f["float32"]
    L += ["", f"float32 (S^2, N = {f['N']}, {f['steps']} steps, simulate(..., dtype='float32') from the float64 states):",
          f"  output {a['output_dtype']}, {a['throughput']:.3e} state-steps/s = {a['speedup_vs_float64']:.2f}x float64 "
          f"(side by side); max |q32 - q64| = {a['max_q_diff_vs_float64']:.1e}, max ||q| - 1| = {a['max_unit_norm_error']:.1e}"]
    g = f["float32_15s"]
    L.append(f"  {g['states']} states, {g['t_final']:g} s at dt = 1e-2: final max |q - q_d| float32 {g['max_final_error_float32']:.1e}, "
             f"float64 {g['max_final_error_float64']:.1e}; max |q32 - q64| {g['max_q_diff']:.1e}")
    L.append("  float32 inputs to the checked API: " + ("accepted" if f["float32_inputs"]["ok"] else f["float32_inputs"]["error"]))
    fl = res["flops"]
    s_ns = 1e9 / next(r for r in res["sphere"] if r["N"] == max(x["N"] for x in res["sphere"] if x["N"] <= 10_000))["throughput"]
    L += ["", f"FLOP floor: XLA counts {fl['flops_per_state_step_xla']:.0f} FLOPs per S^2 state-step; numpy dgemm "
              f"runs at {fl['dgemm_gflops']:.1f} GFLOP/s here, so the floor is {fl['floor_ns_per_state_step']:.1f} ns per "
              f"state-step; homtrack at N = 1e4 reaches {100 * fl['floor_ns_per_state_step'] / s_ns:.0f}% of it"]
    import general_spaces

    L += [""] + general_spaces.report(res["general"])
    import lie_loop

    L += [""] + lie_loop.report(res["lie_loop"])
    L += ["", f"total wall time {res['total_wall_s']:.1f} s"]
    return "\n".join(L)


def _clean(x):
    """JSON-safe copy (numpy scalars to Python)."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny sizes, one repeat, no subprocess (smoke test)")
    parser.add_argument("--out", type=Path, default=HERE / "results.json", help="JSON output path")
    parser.add_argument("--child", nargs=4, metavar=("KIND", "N", "STEPS", "REPEATS"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        kind, N, steps, repeats = args.child
        _child_main(kind, int(N), int(steps), int(repeats))
        return {}

    cfg = QUICK if args.quick else FULL
    t_start = time.perf_counter()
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
    res["sphere"] = _ROWS["sphere"] = bench_sphere(cfg, cache)
    res["so3"] = bench_group("so3", cfg)
    res["r3xso3"] = bench_group("r3xso3", cfg)
    res["so3"].append(group_million("so3", res["so3"], cfg))
    res["r3xso3"].append(group_million("r3xso3", res["r3xso3"], cfg))
    res["baselines"] = bench_baselines(cfg, cache, res["sphere"])
    res["latency"] = bench_latency(cfg, cache)
    res["own_loop"] = bench_own_loop(cfg)
    res["mujoco"] = bench_mujoco(cfg)
    res["memory"] = bench_memory(cfg)
    n_c = 10_000 if 10_000 in cfg["sphere"] else min(cfg["sphere"])
    row = next(r for r in res["sphere"] if r["N"] == n_c)
    res["compile"] = dict(N=n_c, first_call_s=row["first_call_s"], compile_s=row["first_call_s"] - row["median_s"])
    res["float32"] = bench_float32(cfg, cache)
    res["flops"] = bench_flops(cfg)
    import general_spaces

    res["general"] = general_spaces.bench_general(cfg["quick"], progress=_progress)
    import lie_loop

    res["lie_loop"] = lie_loop.bench_lie_loop(cfg["quick"], progress=_progress)
    res["total_wall_s"] = time.perf_counter() - t_start
    print(report(res))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(_clean(res), indent=2))
    print(f"wrote {args.out}")
    return res


if __name__ == "__main__":
    main()
