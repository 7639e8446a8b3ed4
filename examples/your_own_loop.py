"""Drop the controller into your own loop: a user-defined reference on S^3, a hand-written
semi-implicit Euler plant, and `homtrack.sphere.Tracker` called once per control period
(compiled once; the lift advances call by call, so no time span is needed in advance). The
same loop then runs with the reference streamed sample by sample, as a planner would send it.

Run: python examples/your_own_loop.py
"""

import time

import jax

# A control program makes JAX's CPU dispatch synchronous before any computation: each tracker
# call then runs inline instead of waiting on a worker thread (SO(3): ~19 us instead of ~110).
jax.config.update("jax_cpu_enable_async_dispatch", False)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import homtrack.sphere as hs  # noqa: E402
from homtrack.sphere.references import CurveFromPosition  # noqa: E402


def position(t):
    """Any smooth unit-vector curve in jax.numpy; its derivatives come from autodiff."""
    x = jnp.stack([jnp.cos(t), jnp.sin(0.7 * t), 0.5 * jnp.sin(0.3 * t), 1.0 + 0.0 * t])
    return x / jnp.linalg.norm(x)


reference = CurveFromPosition(position, n=3)
dt, t_final, kp, kd, m = 2e-3, 12.0, 6.0, 5.0, 1.0
steps = round(t_final / dt)


def run(tracker, streamed):
    q = np.array([0.0, 0.0, -1.0, 0.0])  # far from the reference: near its antipode
    qdot = np.array([2.0, -1.0, 0.0, 0.5])  # tangent at q (q . qdot = 0)
    periods = []
    for k in range(steps):
        t = k * dt
        sample = tuple(np.asarray(x) for x in reference(t)) if streamed else None  # your planner's output
        start = time.perf_counter()
        f = tracker(t, q, qdot, sample=sample)
        periods.append(time.perf_counter() - start)
        qddot = -(qdot @ qdot) * q + f / m  # your plant model
        qdot = qdot + dt * qddot
        q = q + dt * qdot
        q /= np.linalg.norm(q)
        qdot -= (q @ qdot) * q
    return q, 1e6 * np.median(periods)  # the state at t_final, the median tracker call (us)


q_d = np.asarray(reference(t_final)[0])  # the state after `steps` steps is at t_final
q_stream, us_stream = run(hs.Tracker(None, kp=kp, kd=kd, mass=m, n=3).warmup(), streamed=True)
q, us = run(hs.Tracker(reference, kp=kp, kd=kd, mass=m).warmup(), streamed=False)
print(f"streamed samples: |q - q_d| = {np.linalg.norm(q_stream - q_d):.2e}, median tracker call {us_stream:.0f} us")
print(f"median tracker call {us:.0f} us; same trajectory as streamed: {np.abs(q - q_stream).max():.1e}")
print(f"|q - q_d| after {t_final:.0f} s with a first-order plant integrator: {np.linalg.norm(q - q_d):.2e}")
