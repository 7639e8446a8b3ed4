"""Theorem 1 on user-defined spaces (``homtrack.general``) against the specialised corollaries.

Called by ``bench/bench.py`` (section 8); ``python bench/general_spaces.py [--quick] [--json PATH] [--merge
bench/results.json]`` runs it alone.

1. the same problem both ways, timed side by side in one process (the runs alternate, medians of
   the repeats after a warm-up): S^2 through ``sphere_space(2)`` against Corollary 1
   (``homtrack.sphere.simulate``), and SO(3) in R^9 through ``so3_space(I)`` against Corollary 2
   (``homtrack.lie.simulate``), with the final states compared (S^2: the same RK4, so round-off;
   SO(3): RK4 in R^9 with projection against RKMK4 on the group, so O(dt^4));
2. every shipped general problem (``homtrack.general.problems``): tracing + compilation of the
   chunk program and of the lift table, and ns per state-step at N = 1000.

Targets (issue 18): general / specialised <= 3x per state-step at N = 1e3 and 1e4; compilation
of every shipped space < 10 s; the heavy top < 5 us per state-step.
"""

from __future__ import annotations

import dataclasses
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

import homtrack.general as hg
import homtrack.lie as lie
import homtrack.navigation as navigation
import homtrack.sphere as hs
from homtrack.core.driver import chunk_size
from homtrack.general import closed_loop as cl
from homtrack.general import spaces
from homtrack.general.problems import PROBLEMS, random_states
from homtrack.lie.references import TumblingAttitude
from homtrack.sphere.references import FigureEight

from common import progress, section_main  # bench/ is on the path

KP, KD, DT = 4.0, 4.0, 1e-3
SO3_INERTIA = np.diag([0.03, 0.05, 0.04])
SO3_DAMPING = np.diag([0.2, 0.3, 0.25])
SO3_K = (0.5, 0.8, 1.1)
TARGETS = dict(ratio=3.0, compile_s=10.0, heavy_top_ns=5000.0)


@dataclasses.dataclass(frozen=True)
class VecAttitude:
    """An SO(3) reference as the general path sees it: ``vec R_d(t)`` in R^9 and two derivatives."""

    curve: TumblingAttitude = TumblingAttitude()

    def __call__(self, t):
        pos = lambda s: self.curve.position(s).reshape(9)  # noqa: E731
        (q, v), (_, a) = jax.jvp(lambda s: jax.jvp(pos, (s,), (jnp.ones_like(s),)), (t,), (jnp.ones_like(t),))
        return q, v, a


def _side_by_side(runs: dict, repeats: int) -> dict:
    """Warm each run up once, then time them alternately ``repeats`` times; medians in s."""
    first, times, results = {}, {k: [] for k in runs}, {}
    for k, f in runs.items():
        t = time.perf_counter()
        results[k] = jax.block_until_ready(f())
        first[k] = time.perf_counter() - t
    for _ in range(repeats):
        for k, f in runs.items():
            t = time.perf_counter()
            jax.block_until_ready(f())
            times[k].append(time.perf_counter() - t)
    return {k: dict(first_call_s=first[k], median_s=statistics.median(times[k]), runs_s=times[k]) for k in runs}, results


def sphere_pair(N: int, steps: int, repeats: int) -> dict:
    q0, qdot0 = hs.random_states(jax.random.key(0), N, n=2, speed_std=2.0)
    ref, space = FigureEight(), spaces.sphere_space(2)
    design = hg.TrackingDesign(potential=spaces.sphere_navigation(2, KP), kd=KD)
    kw = dict(t_final=steps * DT, dt=DT, save_every=steps)
    timing, out = _side_by_side({
        "corollary": lambda: hs.simulate(ref, q0, qdot0, kp=KP, kd=KD, **kw).q[-1],
        "general": lambda: hg.simulate(space, design, ref, q0, qdot0, **kw).q[-1],
    }, repeats)
    return dict(N=N, steps=steps, **_ratio(timing, N * steps),
                max_q_diff=float(jnp.abs(out["general"] - out["corollary"]).max()))


def so3_pair(N: int, steps: int, repeats: int) -> dict:
    G = lie.SO3()
    g0 = G.random(jax.random.key(0), (N,))
    xi0 = jax.random.normal(jax.random.key(1), (N, 3))
    space = spaces.so3_space(SO3_INERTIA)
    K = jnp.asarray(np.diag(SO3_K))
    design = hg.TrackingDesign(lambda q: jnp.trace(K @ (jnp.eye(3) - q.reshape(3, 3))),
                               dissipation=spaces.so3_metric(SO3_DAMPING))
    q0 = g0.reshape(N, 9)
    qdot0 = jnp.einsum("nij,njk->nik", g0, jax.vmap(G.ad)(xi0)).reshape(N, 9)  # R hat(xi)
    kw = dict(t_final=steps * DT, dt=DT, save_every=steps)
    timing, out = _side_by_side({
        "corollary": lambda: lie.simulate(G, TumblingAttitude(), g0, xi0, inertia=SO3_INERTIA, damping=SO3_DAMPING,
                                          nav=navigation.SO3Trace(SO3_K), **kw).g[-1],
        "general": lambda: hg.simulate(space, design, VecAttitude(), q0, qdot0, **kw).q[-1].reshape(N, 3, 3),
    }, repeats)
    return dict(N=N, steps=steps, **_ratio(timing, N * steps),
                max_R_diff=float(jnp.abs(out["general"] - out["corollary"]).max()))


def _ratio(timing: dict, state_steps: int) -> dict:
    ns = {k: 1e9 * v["median_s"] / state_steps for k, v in timing.items()}
    return dict(corollary_ns=ns["corollary"], general_ns=ns["general"], ratio=ns["general"] / ns["corollary"],
                first_call_s={k: v["first_call_s"] for k, v in timing.items()})


def problem_row(name: str, N: int, steps: int, repeats: int) -> dict:
    """Compile times of the chunk program and the lift table, and ns per state-step at ``N``."""
    t = time.perf_counter()
    p = PROBLEMS[name]()
    build = time.perf_counter() - t
    sp, dt = p.space, jnp.asarray(DT)
    q0, qdot0 = random_states(sp, jax.random.key(0), N, 1.0, p.spread)
    g0 = cl._default_lift(sp, p.reference, jnp.asarray(0.0))
    t = time.perf_counter()
    table_exe = cl._table_block.lower(sp, p.reference, g0, jnp.asarray(0.0), dt, num_steps=steps,
                                      save_every=steps).compile()
    table_s = time.perf_counter() - t
    table, _, _ = table_exe(g0, jnp.asarray(0.0), dt)
    C = chunk_size(N, cl.CHUNK)
    t = time.perf_counter()
    cl._run_chunk.lower(sp, p.design, p.actual, dt, table, q0[:C].T, qdot0[:C].T, save_every=steps).compile()
    chunk_s = time.perf_counter() - t
    kw = dict(t_final=steps * DT, dt=DT, save_every=steps, actual=p.actual)
    timing, _ = _side_by_side({"general": lambda: hg.simulate(sp, p.design, p.reference, q0, qdot0, **kw).q[-1]},
                              repeats)
    return dict(problem=name, label=p.label, ambient=sp.ambient_dim, dim=sp.dim, N=N, steps=steps,
                build_and_validate_s=build, table_compile_s=table_s, chunk_compile_s=chunk_s,
                compile_s=table_s + chunk_s, ns_per_state_step=1e9 * timing["general"]["median_s"] / (N * steps))


def bench_general(quick: bool, progress=lambda msg: None) -> dict:
    repeats = 1 if quick else 3
    sizes = {100: 20} if quick else {1_000: 1_000, 10_000: 200}
    out: dict = dict(targets=TARGETS, sphere=[], so3=[], problems=[])
    for N, steps in sizes.items():
        out["sphere"].append(sphere_pair(N, steps, repeats))
        progress(f"general S^2 N = {N}: {out['sphere'][-1]['ratio']:.2f}x Corollary 1")
    if quick:  # one small problem row, so the full run's code path is exercised by the smoke test
        out["problems"].append(problem_row("spherical_pendulum", 16, 5, 1))
        return out
    for N, steps in {1_000: 300, 10_000: 50}.items():
        out["so3"].append(so3_pair(N, steps, repeats))
        progress(f"general SO(3) N = {N}: {out['so3'][-1]['ratio']:.2f}x Corollary 2")
    for name in PROBLEMS:
        # 100 steps each (the heavy top had 20 while it took ~500 us per state-step: at 20, the
        # run's fixed cost, ~15 ms a call, was a quarter of its figure)
        out["problems"].append(problem_row(name, 1_000, 100, repeats))
        r = out["problems"][-1]
        progress(f"general {name}: compile {r['compile_s']:.1f} s, {r['ns_per_state_step']:.0f} ns/state-step")
    return out


def report(res: dict) -> list[str]:
    t = res["targets"]
    L = [f"Theorem 1 on user-defined spaces (homtrack.general) vs the corollaries, side by side (target <= {t['ratio']:g}x):",
         f"  {'space':<8} {'N':>7} {'steps':>6} {'corollary ns':>13} {'general ns':>11} {'ratio':>7}  final-state diff"]
    for key, label, diff in (("sphere", "S^2", "max_q_diff"), ("so3", "SO(3)", "max_R_diff")):
        for r in res[key]:
            L.append(f"  {label:<8} {r['N']:>7} {r['steps']:>6} {r['corollary_ns']:>13.1f} {r['general_ns']:>11.1f} "
                     f"{r['ratio']:>6.2f}x  {r[diff]:.1e}" + ("  met" if r["ratio"] <= t["ratio"] else "  not met"))
    if any(r["ratio"] > t["ratio"] for r in res["so3"]):
        L.append("  SO(3) why not: per RK4 step the plant's four constrained accelerations in R^9 (a 6 x 9 Jacobian and "
                 "6 x 6 Gram solve each), the force by autodiff and the step's projection; measured piece by piece "
                 "in docs/performance.md")
    if res["problems"]:
        L += [f"  every shipped problem, N = 1000 (compile target < {t['compile_s']:g} s; heavy top < "
              f"{t['heavy_top_ns'] / 1000:g} us per state-step):",
              f"  {'problem':<20} {'R^N':>4} {'dim':>4} {'build+validate s':>17} {'table s':>8} {'chunk s':>8} "
              f"{'compile s':>10} {'ns/state-step':>14}"]
        for r in res["problems"]:
            L.append(f"  {r['problem']:<20} {r['ambient']:>4} {r['dim']:>4} {r['build_and_validate_s']:>17.2f} "
                     f"{r['table_compile_s']:>8.2f} {r['chunk_compile_s']:>8.2f} {r['compile_s']:>10.2f} "
                     f"{r['ns_per_state_step']:>14.0f}")
    return L


if __name__ == "__main__":
    section_main("Theorem 1 on user-defined spaces against the corollaries",
                 lambda quick: bench_general(quick, progress=progress), report, key="general")
