"""XLA compilation seconds of four representative first calls, in this (fresh) process.

    python bench/compile_probe.py            # at the test suite's level (XLA's lowest optimisation)
    XLA_FLAGS="--xla_cpu_parallel_codegen_split_count=1" \\
        python bench/compile_probe.py        # with an XLA flag to compare

The README's S^2 example (64 states), its SO(3) example (64 states), its H^2 example (two
states, ``homtrack.general``) and one 256-state SO(3) study cell: each is called twice, and the
line printed is, per call, the first call's wall time, the XLA compilation inside it (JAX's
``backend_compile_duration`` events) and the second call's wall time, then the total compilation.
Compare XLA flags by alternating runs of this script in fresh processes: one run's total moves by
about 10% on a shared machine.
"""

import json
import os
import time

os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_cpu_enable_async_dispatch", False)

import numpy as np  # noqa: E402
from jax import monitoring  # noqa: E402

import homtrack.sphere as hs  # noqa: E402
from homtrack import lie  # noqa: E402
from homtrack import study as V  # noqa: E402
from homtrack.general import TrackingDesign, simulate, spaces  # noqa: E402
from homtrack.lie.references import TumblingAttitude  # noqa: E402
from homtrack.navigation import SO3Trace  # noqa: E402
from homtrack.references import FigureEight  # noqa: E402

_compiled = {"seconds": 0.0, "programs": 0}


def _record(event: str, duration: float, **_) -> None:
    if event == "/jax/core/compile/backend_compile_duration":
        _compiled["seconds"] += duration
        _compiled["programs"] += 1


def _timed(fn) -> dict:
    before, start = _compiled["seconds"], time.perf_counter()
    fn()
    first = time.perf_counter() - start
    compiled = _compiled["seconds"] - before
    start = time.perf_counter()
    fn()
    return dict(first_s=round(first, 3), compile_s=round(compiled, 3), second_s=round(time.perf_counter() - start, 3))


def main() -> dict:
    monitoring.register_event_duration_secs_listener(_record)
    q0, qdot0 = hs.random_states(jax.random.key(0), 64, n=2, speed_std=2.0)
    G, ref, nav = lie.SO3(), TumblingAttitude(), SO3Trace((0.5, 0.8, 1.1))
    g0, xi0 = G.random(jax.random.key(0), (64,)), 5.0 * jax.random.normal(jax.random.key(1), (64, 3))
    space, design = spaces.hyperbolic_plane(), TrackingDesign(potential=spaces.hyperbolic_navigation(4.0), kd=4.0)
    target_q = np.array([np.sinh(0.5), 0.0, np.cosh(0.5)])
    target = lambda t: (jax.numpy.asarray(target_q), jax.numpy.zeros(3), jax.numpy.zeros(3))  # noqa: E731
    h2 = np.array([[np.sinh(2.0), 0.0, np.cosh(2.0)], [0.0, -np.sinh(1.0), np.cosh(1.0)]])
    system = V.GroupSystem()
    cell = system.sample(jax.random.key(5), 256, 10.0)
    runs = {
        "sphere": lambda: np.asarray(hs.simulate(FigureEight(), q0, qdot0, kp=4.0, kd=4.0, t_final=20.0, dt=1e-2,
                                                 save_every=100).position_error),
        "so3": lambda: np.asarray(lie.simulate(G, ref, g0, xi0, inertia=[0.03, 0.05, 0.04], damping=[0.2, 0.3, 0.25],
                                               nav=nav, t_final=16.0, dt=1e-2).log_error_norm),
        "h2": lambda: np.asarray(simulate(space, design, target, h2, np.zeros_like(h2), t_final=10.0, dt=1e-2,
                                          save_every=100).q),
        "study_so3": lambda: V.run_cell(system, "homtrack", V.Settings(t_final=12.0, dt=1e-2), cell, progress=False),
    }
    out = {name: _timed(fn) for name, fn in runs.items()}
    out["total_compile_s"] = round(_compiled["seconds"], 3)
    out["programs"] = _compiled["programs"]
    out["xla_flags"] = os.environ.get("XLA_FLAGS", "")
    return out


if __name__ == "__main__":
    print(json.dumps(main()))
