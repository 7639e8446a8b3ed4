"""State chunking of the S^2 simulator: chunks of 1024 states against one batch of N, side by side
(RK4, dt = 1e-3, medians of 3 runs after a warm-up). Run: .venv/bin/python bench/chunking.py"""
import statistics
import time

import jax
import jax.numpy as jnp

import homtrack.sphere as hs
from homtrack.references import FigureEight
from homtrack import simulate as S
from homtrack.lifts import default_initial
ref = FigureEight(); R0 = default_initial(ref(jnp.asarray(0.0))[0])
for N in (1000, 10000, 100000):
    q0, qd0 = hs.random_states(jax.random.key(1), N, n=2, speed_std=2.0)
    steps = max(20, 2_000_000 // N)
    res = {}
    for ch in (1024, 10**9):
        f = lambda: jax.block_until_ready(S.rollout(ref, q0, qd0, R0, kp=4., kd=4., mass=1., t0=0., dt=1e-3, num_steps=steps, save_every=steps, chunk=ch).q)
        f(); ts = []
        for _ in range(3):
            t = time.perf_counter(); f(); ts.append(time.perf_counter() - t)
        res[ch] = statistics.median(ts) / N / steps * 1e9
    print(f"N={N}: chunk 1024 {res[1024]:.0f} ns/state-step, one batch {res[10**9]:.0f} ns/state-step, ratio {res[10**9]/res[1024]:.2f}", flush=True)
