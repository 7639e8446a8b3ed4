"""The Lie-group loop: homtrack's SO(3) closed loop against a hand-fused numba kernel of the same
loop, and a profile of the SO(3) and R^3 x SO(3) loops.

Called by ``bench/bench.py`` (section 9); ``python bench/lie_loop.py [--quick] [--json PATH] [--merge
bench/results.json]`` runs it alone (``--quick``: N = 100, a serial kernel, no profile). Needs numba (the ``bench`` extra); without it the kernel is
recorded as skipped.

1. the same problem both ways, side by side in one process (alternating runs, medians after a
   warm-up): ``homtrack.lie.simulate`` on SO(3) (Corollary 2, Euler-Poincare plant, RKMK4,
   TumblingAttitude reference, ``SO3Trace`` navigation) and a numba ``prange`` kernel that runs
   the same formulas on the same reference table (``homtrack.lie.closed_loop._reference_table``),
   one state's 12 numbers in registers; the final states are compared (round-off);
2. a profile of homtrack's chunk program for SO(3) and R^3 x SO(3): XLA's FLOP count per
   state-step, the number of fused kernels in the loop body, and the cost of one RKMK4 step's
   pieces (the exponential map, the field) timed alone on the same layout.

Target (issue 18): homtrack SO(3) within 2x of the numba kernel per state-step.
"""

from __future__ import annotations

import functools
import math
import re
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import homtrack.lie as lie
import homtrack.navigation as navigation
from homtrack.core.driver import chunk_size, stage_row
from homtrack.core.integrators import RK4
from homtrack.lie import closed_loop as L
from homtrack.lie.plant import rkmk_step
from homtrack.lie.references import FlippingHelix, TumblingAttitude

from common import progress, section_main  # noqa: E402 (bench/ is on the path)
from general_spaces import _side_by_side  # noqa: E402

try:  # optional baseline
    import numba
except ImportError:  # pragma: no cover - depends on the environment
    numba = None

DT = 1e-3
INERTIA = np.diag([0.03, 0.05, 0.04])
DAMPING = np.diag([0.2, 0.3, 0.25])
K = (0.5, 0.8, 1.1)
TARGET_RATIO = 2.0


def make_so3_kernel(block: int = 64, parallel: bool = True):
    """The SO(3) loop of ``homtrack.lie.simulate`` hand-fused in numba (requires numba).

    Per state: ``R`` (3 x 3) and ``w`` (3,), body angular velocity in rad/s. The field is
    Corollary 2, eq. ``lie_group_tracking_control``, on SO(3) with ``P(e) = tr(K (I - e))``
    (``zeta = vee(K e - e^T K)``) driving ``I w_dot = (I w) x w + tau``, integrated by RKMK4 in the
    chart ``u -> R exp(u)`` with ``dexp^-1_{-u}(v) = v + u x v / 2 + u x (u x v) / 12``, exactly as
    ``homtrack.lie.plant.rkmk_step``. ``R exp(u) = R + a R hat(u) + b (R u) u^T - b |u|^2 R`` with
    Rodrigues' coefficients (Taylor below 1e-3 rad). The reference ``Rd, wd, wd_dot`` is read
    from the table at the nodes ``t, t + dt/2, t + dt`` of each step. Blocks of ``block``
    states run in parallel (``parallel=False``, used by ``--quick``, compiles in a fraction of
    the time and runs on one thread); within a block, steps outer, states inner.
    """
    njit = numba.njit

    @njit(inline="always")
    def field(R, w0, w1, w2, Rd, wd, ad, I, Ii, D, Kn):
        # e = Rd^T R, entry (i, j) = sum_k Rd[k, i] R[k, j]; R and Rd are row-major 9-vectors.
        # Scalars, not a scratch array: no allocation in the inner loop.
        e00 = Rd[0] * R[0] + Rd[3] * R[3] + Rd[6] * R[6]
        e01 = Rd[0] * R[1] + Rd[3] * R[4] + Rd[6] * R[7]
        e02 = Rd[0] * R[2] + Rd[3] * R[5] + Rd[6] * R[8]
        e10 = Rd[1] * R[0] + Rd[4] * R[3] + Rd[7] * R[6]
        e11 = Rd[1] * R[1] + Rd[4] * R[4] + Rd[7] * R[7]
        e12 = Rd[1] * R[2] + Rd[4] * R[5] + Rd[7] * R[8]
        e20 = Rd[2] * R[0] + Rd[5] * R[3] + Rd[8] * R[6]
        e21 = Rd[2] * R[1] + Rd[5] * R[4] + Rd[8] * R[7]
        e22 = Rd[2] * R[2] + Rd[5] * R[5] + Rd[8] * R[8]
        # xe = w - e^T wd ; ff = e^T ad + w x xe
        x0 = w0 - (e00 * wd[0] + e10 * wd[1] + e20 * wd[2])
        x1 = w1 - (e01 * wd[0] + e11 * wd[1] + e21 * wd[2])
        x2 = w2 - (e02 * wd[0] + e12 * wd[1] + e22 * wd[2])
        f0 = e00 * ad[0] + e10 * ad[1] + e20 * ad[2] + (w1 * x2 - w2 * x1)
        f1 = e01 * ad[0] + e11 * ad[1] + e21 * ad[2] + (w2 * x0 - w0 * x2)
        f2 = e02 * ad[0] + e12 * ad[1] + e22 * ad[2] + (w0 * x1 - w1 * x0)
        # zeta = vee(K e - e^T K) = (KE_21 - KE_12, KE_02 - KE_20, KE_10 - KE_01) with KE = K e
        ke01 = Kn[0] * e01 + Kn[1] * e11 + Kn[2] * e21
        ke02 = Kn[0] * e02 + Kn[1] * e12 + Kn[2] * e22
        ke10 = Kn[3] * e00 + Kn[4] * e10 + Kn[5] * e20
        ke12 = Kn[3] * e02 + Kn[4] * e12 + Kn[5] * e22
        ke20 = Kn[6] * e00 + Kn[7] * e10 + Kn[8] * e20
        ke21 = Kn[6] * e01 + Kn[7] * e11 + Kn[8] * e21
        z0, z1, z2 = ke21 - ke12, ke02 - ke20, ke10 - ke01
        # I xe, I w, I ff, D xe
        ix0 = I[0] * x0 + I[1] * x1 + I[2] * x2
        ix1 = I[3] * x0 + I[4] * x1 + I[5] * x2
        ix2 = I[6] * x0 + I[7] * x1 + I[8] * x2
        iw0 = I[0] * w0 + I[1] * w1 + I[2] * w2
        iw1 = I[3] * w0 + I[4] * w1 + I[5] * w2
        iw2 = I[6] * w0 + I[7] * w1 + I[8] * w2
        # tau = -zeta - D xe + I ff + (I xe) x xe - (I w) x w ; rhs = (I w) x w + tau
        t0 = (-z0 - (D[0] * x0 + D[1] * x1 + D[2] * x2) + (I[0] * f0 + I[1] * f1 + I[2] * f2)
              + (ix1 * x2 - ix2 * x1) - (iw1 * w2 - iw2 * w1))
        t1 = (-z1 - (D[3] * x0 + D[4] * x1 + D[5] * x2) + (I[3] * f0 + I[4] * f1 + I[5] * f2)
              + (ix2 * x0 - ix0 * x2) - (iw2 * w0 - iw0 * w2))
        t2 = (-z2 - (D[6] * x0 + D[7] * x1 + D[8] * x2) + (I[6] * f0 + I[7] * f1 + I[8] * f2)
              + (ix0 * x1 - ix1 * x0) - (iw0 * w1 - iw1 * w0))
        r0 = (iw1 * w2 - iw2 * w1) + t0
        r1 = (iw2 * w0 - iw0 * w2) + t1
        r2 = (iw0 * w1 - iw1 * w0) + t2
        return (Ii[0] * r0 + Ii[1] * r1 + Ii[2] * r2, Ii[3] * r0 + Ii[4] * r1 + Ii[5] * r2,
                Ii[6] * r0 + Ii[7] * r1 + Ii[8] * r2)

    @njit(inline="always")
    def retract(R, u0, u1, u2, out):
        t2 = u0 * u0 + u1 * u1 + u2 * u2
        if t2 < 1e-6:
            a = 1.0 - t2 / 6.0 + t2 * t2 / 120.0
            b = 0.5 - t2 / 24.0 + t2 * t2 / 720.0
        else:
            t = math.sqrt(t2)
            a = math.sin(t) / t
            b = (1.0 - math.cos(t)) / t2
        c = 1.0 - b * t2
        for i in range(3):
            r0, r1, r2 = R[3 * i], R[3 * i + 1], R[3 * i + 2]
            ru = r0 * u0 + r1 * u1 + r2 * u2
            # row i of R hat(u): (r1 u2 - r2 u1, r2 u0 - r0 u2, r0 u1 - r1 u0)
            out[3 * i] = c * r0 + a * (r1 * u2 - r2 * u1) + b * ru * u0
            out[3 * i + 1] = c * r1 + a * (r2 * u0 - r0 * u2) + b * ru * u1
            out[3 * i + 2] = c * r2 + a * (r0 * u1 - r1 * u0) + b * ru * u2

    @njit(inline="always")
    def dexpinv(u0, u1, u2, v0, v1, v2):
        a0, a1, a2 = u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0
        b0, b1, b2 = u1 * a2 - u2 * a1, u2 * a0 - u0 * a2, u0 * a1 - u1 * a0
        return v0 + 0.5 * a0 + b0 / 12.0, v1 + 0.5 * a1 + b1 / 12.0, v2 + 0.5 * a2 + b2 / 12.0

    @njit(parallel=parallel)
    def kernel(R, w, Rd, wd, ad, steps, dt, I, Ii, D, Kn):
        N, S = R.shape[0], Rd.shape[0]
        Rf, Wf, Af = Rd.reshape(S, 3, 9), wd, ad
        Ro, wo = np.empty_like(R), np.empty_like(w)
        Rflat = R.reshape(N, 9)
        Roflat = Ro.reshape(N, 9)
        h2, h6 = 0.5 * dt, dt / 6.0
        for blk in numba.prange((N + block - 1) // block):
            lo = blk * block
            n = min(N, lo + block) - lo
            G = np.empty((n, 9))
            V = np.empty((n, 3))
            for i in range(n):
                G[i] = Rflat[lo + i]
                V[i] = w[lo + i]
            gi = np.empty(9)
            for k in range(steps):
                R0, Rh, R1 = Rf[k, 0], Rf[k, 1], Rf[k, 2]
                W0, Wh, W1 = Wf[k, 0], Wf[k, 1], Wf[k, 2]
                A0, Ah, A1 = Af[k, 0], Af[k, 1], Af[k, 2]
                for i in range(n):
                    g = G[i]
                    v0, v1, v2 = V[i, 0], V[i, 1], V[i, 2]
                    # stage 1: u = 0
                    p0, p1, p2 = field(g, v0, v1, v2, R0, W0, A0, I, Ii, D, Kn)
                    d10, d11, d12 = v0, v1, v2
                    # stage 2: u = h/2 d1, v + h/2 p
                    u0, u1, u2 = h2 * d10, h2 * d11, h2 * d12
                    s0, s1, s2 = v0 + h2 * p0, v1 + h2 * p1, v2 + h2 * p2
                    retract(g, u0, u1, u2, gi)
                    d20, d21, d22 = dexpinv(u0, u1, u2, s0, s1, s2)
                    q0, q1, q2 = field(gi, s0, s1, s2, Rh, Wh, Ah, I, Ii, D, Kn)
                    # stage 3
                    u0, u1, u2 = h2 * d20, h2 * d21, h2 * d22
                    s0, s1, s2 = v0 + h2 * q0, v1 + h2 * q1, v2 + h2 * q2
                    retract(g, u0, u1, u2, gi)
                    d30, d31, d32 = dexpinv(u0, u1, u2, s0, s1, s2)
                    r0, r1, r2 = field(gi, s0, s1, s2, Rh, Wh, Ah, I, Ii, D, Kn)
                    # stage 4
                    u0, u1, u2 = dt * d30, dt * d31, dt * d32
                    s0, s1, s2 = v0 + dt * r0, v1 + dt * r1, v2 + dt * r2
                    retract(g, u0, u1, u2, gi)
                    d40, d41, d42 = dexpinv(u0, u1, u2, s0, s1, s2)
                    t0, t1, t2 = field(gi, s0, s1, s2, R1, W1, A1, I, Ii, D, Kn)
                    retract(g, h6 * (d10 + 2 * d20 + 2 * d30 + d40), h6 * (d11 + 2 * d21 + 2 * d31 + d41),
                            h6 * (d12 + 2 * d22 + 2 * d32 + d42), gi)
                    G[i] = gi
                    V[i, 0] = v0 + h6 * (p0 + 2 * q0 + 2 * r0 + t0)
                    V[i, 1] = v1 + h6 * (p1 + 2 * q1 + 2 * r1 + t1)
                    V[i, 2] = v2 + h6 * (p2 + 2 * q2 + 2 * r2 + t2)
            for i in range(n):
                Roflat[lo + i] = G[i]
                wo[lo + i] = V[i]
        return Ro, wo

    return kernel


def so3_problem(N: int):
    """The benchmark's SO(3) problem: uniform random attitudes, Gaussian rates (rad/s)."""
    G = lie.SO3()
    g0 = G.random(jax.random.key(0), (N,))
    xi0 = jax.random.normal(jax.random.key(1), (N, 3))
    return G, g0, xi0


def homtrack_so3(g0, xi0, steps: int):
    out = lie.simulate(lie.SO3(), TumblingAttitude(), g0, xi0, inertia=INERTIA, damping=DAMPING,
                       nav=navigation.SO3Trace(K), t_final=steps * DT, dt=DT, save_every=steps)
    return out.g[-1], out.xi[-1]


def reference_table(steps: int):
    """``(Rd, wd, wd_dot)`` at the stage nodes of every step: ``(steps, 3, 3, 3)``, ``(steps, 3, 3)`` x 2
    (numpy), from the same jitted table homtrack's loop reads."""
    (Rd, wd, ad), _ = L._reference_table(TumblingAttitude(), jnp.asarray(0.0), jnp.asarray(DT),
                                         num_steps=steps, save_every=steps)
    return tuple(np.ascontiguousarray(np.asarray(x)) for x in (Rd, wd, ad))


def so3_vs_numba(N: int, steps: int, repeats: int, kernel) -> dict:
    _, g0, xi0 = so3_problem(N)
    table = reference_table(steps)
    mats = tuple(np.ascontiguousarray(np.asarray(m, dtype=np.float64).reshape(9))
                 for m in (INERTIA, np.linalg.inv(INERTIA), DAMPING, np.diag(K)))
    R0, w0 = np.asarray(g0), np.asarray(xi0)
    timing, out = _side_by_side({
        "homtrack": lambda: homtrack_so3(g0, xi0, steps),
        "numba": lambda: kernel(R0, w0, *table, steps, DT, *mats),
    }, repeats)
    ns = {k: 1e9 * v["median_s"] / (N * steps) for k, v in timing.items()}
    (Rh, wh), (Rn, wn) = (tuple(np.asarray(x) for x in out[k]) for k in ("homtrack", "numba"))
    return dict(N=N, steps=steps, homtrack_ns=ns["homtrack"], numba_ns=ns["numba"],
                ratio=ns["homtrack"] / ns["numba"], first_call_s={k: v["first_call_s"] for k, v in timing.items()},
                max_R_diff=float(np.abs(Rh - Rn).max()), max_w_diff=float(np.abs(wh - wn).max()),
                max_orthogonality_error=float(np.abs(np.einsum("nji,njk->nik", Rn, Rn) - np.eye(3)).max()))


def _loop_profile(group, reference, g0, xi0, gains) -> dict:
    """XLA's view of one chunk of the loop: FLOPs per state-step (one step, no loop, since XLA
    counts a loop body once), and the fused kernels in the compiled while body."""
    plant = L.EulerPoincare(group, gains.inertia)
    C = g0.shape[0] if not isinstance(g0, tuple) else g0[0].shape[0]
    table, _ = L._reference_table(reference, jnp.asarray(0.0), jnp.asarray(DT), num_steps=1, save_every=1)
    ctx = jax.tree_util.tree_map(lambda x: x[0], table)
    field = L._closed_loop_field(group, plant, gains)

    def one(ctx, y):
        return rkmk_step(RK4, group, field, functools.partial(stage_row, ctx), *y, jnp.asarray(DT))

    soa = lambda x: jnp.moveaxis(jnp.asarray(x), 0, -1)  # noqa: E731
    y = (jax.tree_util.tree_map(soa, g0), soa(xi0))
    step = jax.jit(jax.vmap(one, in_axes=(None, -1), out_axes=-1))
    cost = step.lower(ctx, y).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    table_m, _ = L._reference_table(reference, jnp.asarray(0.0), jnp.asarray(DT), num_steps=8, save_every=8)
    hlo = L._run_chunk.lower(group, plant, gains, table_m, jnp.asarray(DT), *y, save_every=8).compile().as_text()
    fusions = len(re.findall(r"^\s*\S+ = \S+ fusion\(", hlo, flags=re.M))
    loops = len(re.findall(r" while\(", hlo))
    return dict(flops_per_state_step_xla=float(cost.get("flops", float("nan"))) / C,
                fusions_in_program=fusions, while_loops=loops)


def profile(N: int, steps: int, repeats: int) -> dict:
    """Per-piece cost on SO(3) at ``N`` states, ns per state and call: the whole step, and the
    retraction ``R exp(u)`` and the closed-loop field each timed alone (a scan of ``steps``
    vmapped calls; an RKMK4 step makes 4 field calls and 4 retractions), plus the XLA profile of
    SO(3) and R^3 x SO(3)."""
    G, g0, xi0 = so3_problem(N)
    gains = L.Gains(tuple(map(tuple, INERTIA.tolist())), tuple(map(tuple, DAMPING.tolist())), navigation.SO3Trace(K))
    plant = L.EulerPoincare(G, gains.inertia)
    table, _ = L._reference_table(TumblingAttitude(), jnp.asarray(0.0), jnp.asarray(DT), num_steps=1, save_every=1)
    ctx = jax.tree_util.tree_map(lambda x: x[0, 0], table)
    field = L._closed_loop_field(G, plant, gains)
    u = 1e-3 * xi0

    def many(f):
        # ``steps`` applications in a scan, like the loop; the output feeds the next input
        return jax.jit(lambda *a: jax.lax.scan(lambda c, _: (f(*c), None), a, None, length=steps)[0])

    retract = many(lambda g, u: (jax.vmap(G.retract)(g, u), u))
    closed_loop = many(lambda g, w: (g, jax.vmap(field, in_axes=(None, 0, 0))(ctx, g, w)))
    t, _ = _side_by_side({
        "R exp(u), one call": lambda: retract(g0, u),
        "field (Corollary 2 + plant), one call": lambda: closed_loop(g0, xi0),
        "whole RKMK4 step (simulate)": lambda: homtrack_so3(g0, xi0, steps),
    }, repeats)
    rows = {k: 1e9 * v["median_s"] / (N * steps) for k, v in t.items()}
    C = chunk_size(N, 1024)
    so3 = _loop_profile(G, TumblingAttitude(), g0[:C], xi0[:C], gains)
    P = lie.Product(lie.Rn(3), lie.SO3())
    pg = P.random(jax.random.key(0), (C,), scale=3.0)
    pxi = jax.random.normal(jax.random.key(1), (C, 6))
    pgains = L.Gains(tuple(map(tuple, np.diag([1.5, 1.5, 1.5, 0.03, 0.04, 0.05]).tolist())),
                     tuple(map(tuple, np.diag([6.0, 6.3, 6.6, 0.3, 0.32, 0.34]).tolist())),
                     navigation.ProductSum(navigation.QuadraticRn((3.0, 3.3, 3.6)), navigation.SO3Trace((0.3, 0.4, 0.5))))
    product = _loop_profile(P, FlippingHelix(), pg, pxi, pgains)
    return dict(N=N, steps=steps, ns_per_state_step=rows, so3=so3, r3xso3=product)


def bench_lie_loop(quick: bool, progress=lambda msg: None) -> dict:
    repeats = 1 if quick else 5
    out: dict = dict(target_ratio=TARGET_RATIO, so3_vs_numba=[], profile=None)
    if numba is None:
        out["skipped"] = "numba not installed"
    else:
        t = time.perf_counter()
        kernel = make_so3_kernel(parallel=not quick)
        _, g0, xi0 = so3_problem(2)
        kernel(np.asarray(g0), np.asarray(xi0), *reference_table(1), 1, DT,
               *(np.ascontiguousarray(np.asarray(m, dtype=np.float64).reshape(9)) for m in
                 (INERTIA, np.linalg.inv(INERTIA), DAMPING, np.diag(K))))
        out["numba_compile_s"] = time.perf_counter() - t
        out["numba_threads"] = int(numba.get_num_threads())
        sizes = {100: 20} if quick else {1_000: 1_000, 10_000: 200}
        for N, steps in sizes.items():
            out["so3_vs_numba"].append(so3_vs_numba(N, steps, repeats, kernel))
            r = out["so3_vs_numba"][-1]
            progress(f"SO(3) N = {N}: homtrack {r['homtrack_ns']:.0f} ns, numba {r['numba_ns']:.0f} ns per "
                     f"state-step ({r['ratio']:.2f}x)")
    if not quick:  # the profile compiles several programs: full runs only
        out["profile"] = profile(10_000, 200, repeats)
        progress("Lie-group loop profiled")
    return out


def report(res: dict) -> list[str]:
    L_ = [f"SO(3) loop: homtrack.lie.simulate vs a hand-fused numba RKMK4 kernel, side by side "
          f"(target <= {res['target_ratio']:g}x):"]
    if "skipped" in res:
        L_.append(f"  skipped: {res['skipped']}")
    else:
        L_.append(f"  numba compile {res['numba_compile_s']:.1f} s, {res['numba_threads']} threads")
        L_.append(f"  {'N':>7} {'steps':>6} {'homtrack ns':>12} {'numba ns':>9} {'ratio':>7}  final R diff, w diff")
        for r in res["so3_vs_numba"]:
            L_.append(f"  {r['N']:>7} {r['steps']:>6} {r['homtrack_ns']:>12.1f} {r['numba_ns']:>9.1f} "
                      f"{r['ratio']:>6.2f}x  {r['max_R_diff']:.1e}, {r['max_w_diff']:.1e}"
                      + ("  met" if r["ratio"] <= res["target_ratio"] else "  not met"))
    p = res["profile"]
    if p:
        L_.append(f"  profile at N = {p['N']} (ns per state-step):")
        for k, v in p["ns_per_state_step"].items():
            L_.append(f"    {k:<30} {v:8.1f}")
        for key, label in (("so3", "SO(3)"), ("r3xso3", "R^3 x SO(3)")):
            q = p[key]
            L_.append(f"    {label:<12} XLA FLOPs per state-step {q['flops_per_state_step_xla']:.0f}, "
                      f"{q['fusions_in_program']} fused kernels in the chunk program, {q['while_loops']} loops")
    return L_


if __name__ == "__main__":
    section_main("the Lie-group loop against a numba kernel; its profile",
                 lambda quick: bench_lie_loop(quick, progress=progress), report, key="lie_loop")
