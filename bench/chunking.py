"""The simulation layer's layout choices, side by side in one process (S^2, RK4, dt = 1e-3,
medians of 3 runs after a warm-up): chunk size (states per compiled call, structure-of-arrays)
and worker threads. Run: .venv/bin/python bench/chunking.py"""
import statistics
import time

import jax
import jax.numpy as jnp

import homtrack.sphere as hs
from homtrack.sphere import closed_loop as S
from homtrack.sphere.lift import default_initial
from homtrack.sphere.references import FigureEight

ref = FigureEight()
R0 = default_initial(ref(jnp.asarray(0.0))[0])
for N in (10_000, 100_000):
    q0, qd0 = hs.random_states(jax.random.key(1), N, n=2, speed_std=2.0)
    steps = max(20, 5_000_000 // N)
    row = []
    for chunk, workers in ((1024, None), (1024, 1), (256, None), (4096, None), (N, 1)):
        def run():
            out = S.rollout(ref, q0, qd0, R0, kp=4.0, kd=4.0, mass=1.0, t0=0.0, dt=1e-3, num_steps=steps,
                            save_every=steps, chunk=chunk, workers=workers)
            return jax.block_until_ready(out.q)
        run()
        ts = []
        for _ in range(3):
            t = time.perf_counter()
            run()
            ts.append(time.perf_counter() - t)
        label = f"chunk {'N' if chunk == N else chunk}, {'1 thread' if workers == 1 else 'all CPUs'}"
        row.append(f"{label}: {statistics.median(ts) / N / steps * 1e9:.0f}")
    print(f"N = {N}, ns per state-step: " + "; ".join(row), flush=True)
