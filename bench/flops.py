"""The FLOP floor: XLA's FLOP count per S^2 state-step and the machine's float64 dgemm rate.

XLA's own count (``cost_analysis``) of one RK4 step of 1024 states as the chunk loop runs it,
per state-step, and numpy's matrix-multiply rate on all cores (median of 3): their ratio is the
time per state-step at dgemm peak. The dgemm rate is also the yardstick of the machine's speed
during a run.

Called by ``bench/bench.py`` (key ``flops``); run alone:
``python bench/flops.py [--quick] [--json PATH] [--merge bench/results.json]``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from common import DT, KD, KP, MASS, _timed, config, section_main
from homtrack.sphere.references import FigureEight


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


def report(res: dict) -> list[str]:
    """The floor, and the share of it homtrack reaches at N = 1e4 when the S^2 table is in ``res``."""
    fl = res["flops"]
    line = (f"FLOP floor: XLA counts {fl['flops_per_state_step_xla']:.0f} FLOPs per S^2 state-step; numpy dgemm "
            f"runs at {fl['dgemm_gflops']:.1f} GFLOP/s here, so the floor is {fl['floor_ns_per_state_step']:.1f} ns per "
            "state-step")
    if "sphere" in res:
        s_ns = 1e9 / next(r for r in res["sphere"] if r["N"] == max(x["N"] for x in res["sphere"] if x["N"] <= 10_000))["throughput"]
        line += f"; homtrack at N = 1e4 reaches {100 * fl['floor_ns_per_state_step'] / s_ns:.0f}% of it"
    return [line]


if __name__ == "__main__":
    section_main(__doc__, lambda quick: dict(flops=bench_flops(config(quick))), report)
