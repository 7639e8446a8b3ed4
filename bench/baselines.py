"""Baselines on the S^2 problem: scipy ``solve_ivp``, vectorised numpy RK4 and a numba RK4 kernel.

The same problem as ``batch.py``'s S^2 table (FigureEight reference, kp = kd = 4, m = 1, the
same Corollary 1 formula, float64), all baselines reading one precomputed table of the lift
``Rd, Rd_dot, Rd_ddot`` on the grid of RK stage times: scipy ``solve_ivp`` (RK45) one state at a
time, vectorised numpy RK4 at dt = 1e-3, and a numba ``prange`` RK4 kernel (only if numba
imports; without it the row is recorded as skipped). Each is timed beside homtrack's runs from
the same initial states and checked against homtrack's final ``q``.

Called by ``bench/bench.py`` (key ``baselines``), which hands it the S^2 throughput table; run
alone (it first runs that table's sizes up to the ones it compares with):
``python bench/baselines.py [--quick] [--json PATH] [--merge bench/results.json]``.
"""

from __future__ import annotations

import math
import time

import numpy as np
from scipy.integrate import solve_ivp

from batch import bench_sphere
from common import (DT, KD, KP, MASS, _timed, baseline_table, config, force_numpy, progress, section_main,
                    sphere_run, sphere_states)

try:  # optional baseline
    import numba
except ImportError:  # pragma: no cover - depends on the environment
    numba = None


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
    table = baseline_table(cfg, cache)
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
    progress(f"solve_ivp: {ns:.0f} ns per state-step")

    # b. vectorised numpy RK4
    q0, qd0, qh = cache[("sphere", n_rk4, steps_rk4)]
    rr = _timed(lambda: rk4_numpy(q0, qd0, table, steps_rk4), max(1, cfg["repeats"]))
    thr = n_rk4 * steps_rk4 / rr["median_s"]
    out["numpy_rk4"] = dict(
        N=n_rk4, steps=steps_rk4, median_s=rr["median_s"], runs_s=rr["runs_s"], throughput=thr,
        speedup_homtrack=by_n[n_rk4]["throughput"] / thr,
        max_q_diff=float(np.abs(rr["result"][0] - qh).max()),
    )
    progress(f"numpy RK4: {thr:.3g} state-steps/s")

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
        progress(f"numba RK4: {thr:.3g} state-steps/s")
    return out


def run(cfg: dict, cache: dict, sphere_rows: list[dict] | None = None) -> dict:
    if sphere_rows is None:
        sphere_rows = bench_sphere(cfg, cache, up_to=max(cfg["ivp_batch_N"], cfg["rk4_source"]))
    return dict(baselines=bench_baselines(cfg, cache, sphere_rows))


def report(res: dict) -> list[str]:
    b = res["baselines"]
    L = ["Baselines on S^2 (same reference, gains, formula; lift read from a stage-time table):",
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
    return L


if __name__ == "__main__":
    section_main(__doc__, lambda quick: run(config(quick), {}), report)
