"""homtrack's controller in MuJoCo's loop: per-call latency beside ``mj_step`` (issue 14).

On the spherical double pendulum (two ball joints under gravity, nv = 6), one process with
synchronous CPU dispatch (as a control program sets it), all side by side:

* ``qfrc``: ``TrackingController.qfrc(model, data)`` from a live ``MjData`` (what the control
  callback calls): packing the state, the compiled Corollary 2 + Remark 1 call, the result back;
* ``ctrl``: ``TrackingController.ctrl(model, data)``, the same force realised through the
  model's motors (the ratio ``ctrl / qfrc`` beside it);
* ``compiled core``: the same compiled call on an already packed device array (its floor);
* ``mj_step`` without a controller, and with the controller in the control callback (RK4: four
  calls a step);
* the held batch: ``homtrack.mujoco.rollout(..., control_dt=...)`` of N states stepped by
  ``mujoco.batch``, ns per state-period;
* the generated C (:mod:`homtrack.mujoco.native`): ``qfrc`` with ``backend="c"``, ``mj_step``
  with the C function installed as ``mjcb_control`` (no Python in the loop), and
  ``native.rollout`` of N states on 1 and on every CPU's thread, ns per state-step.

Run alone: ``python bench/mujoco_loop.py [--quick] [--json PATH]``.
"""

from __future__ import annotations

import argparse
import json
import time

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_cpu_enable_async_dispatch", False)  # before any computation

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import homtrack.mujoco as hm  # noqa: E402
from homtrack.demos.mujoco import design, random_states  # noqa: E402
from own_loop import _time_calls as _stats_us  # noqa: E402  (p50 / p99 of calls, after a warm-up)


def run(quick: bool) -> dict:
    calls = 500 if quick else 3000
    model, ctrl = design("double_pendulum")
    data = mujoco.MjData(model)
    qpos, qvel = random_states(model, np.random.default_rng(0), 256, 1.0)
    data.qpos[:], data.qvel[:] = qpos[0], qvel[0]
    mujoco.mj_forward(model, data)
    packed = jax.device_put(np.concatenate([(data.time,), data.qpos, data.qvel, data.M,
                                            data.qfrc_bias - data.qfrc_passive]))
    out = {"model": "double_pendulum", "nv": int(model.nv), "integrator": "RK4",
           "mujoco_version": mujoco.__version__}
    out["qfrc"] = _stats_us(lambda: ctrl.qfrc(model, data), calls)
    out["ctrl"] = _stats_us(lambda: ctrl.ctrl(model, data), calls)
    out["compiled_core"] = _stats_us(lambda: ctrl._one(packed).block_until_ready(), calls)
    plain = mujoco.MjData(model)
    plain.qpos[:], plain.qvel[:] = qpos[0], qvel[0]
    out["mj_step"] = _stats_us(lambda: mujoco.mj_step(model, plain), calls)

    def callback(m, d):
        d.qfrc_applied[:] = ctrl.qfrc(m, d)

    previous = mujoco.get_mjcb_control()
    mujoco.set_mjcb_control(callback)
    try:
        out["mj_step_with_callback"] = _stats_us(lambda: mujoco.mj_step(model, data), calls // 4)
    finally:
        mujoco.set_mjcb_control(previous)
    n, t_final = (64, 0.5) if quick else (256, 2.0)
    hm.rollout(model, ctrl, qpos[:n], qvel[:n], t_final=0.01, control_dt=0.002)  # compile
    walls = []
    for _ in range(3):
        start = time.perf_counter()
        hm.rollout(model, ctrl, qpos[:n], qvel[:n], t_final=t_final, control_dt=0.002)
        walls.append(time.perf_counter() - start)
    periods = round(t_final / 0.002)
    out["held_batch"] = dict(states=n, periods=periods, control_rate_hz=500.0, median_s=float(np.median(walls)),
                             ns_per_state_period=float(np.median(walls) / (n * periods) * 1e9))
    _native(out, model, ctrl, qpos, qvel, calls, quick)
    return out


def _native(out: dict, model, ctrl, qpos, qvel, calls: int, quick: bool) -> None:
    import os

    from homtrack.mujoco import native

    c = hm.TrackingController(model, ctrl.reference, nav=ctrl.nav, damping=ctrl.damping, inertia=ctrl.inertia,
                              backend="c")
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = qpos[0], qvel[0]
    mujoco.mj_forward(model, data)
    out["qfrc_c"] = _stats_us(lambda: c.qfrc(model, data), calls)
    cb = native.NativeCallback(ctrl)
    with cb.installed():
        out["mj_step_with_native_callback"] = _stats_us(lambda: mujoco.mj_step(model, data), calls)
    n, t_final = (16, 0.5) if quick else (64, 2.0)
    steps = round(t_final / model.opt.timestep)
    for nthread in sorted({1, os.cpu_count() or 1}):
        walls, cpus = [], []
        for _ in range(3):
            start, cpu = time.perf_counter(), time.process_time()
            native.rollout(model, ctrl, qpos[:n], qvel[:n], t_final=t_final, save_every=steps, nthread=nthread,
                           callback=cb)
            walls.append(time.perf_counter() - start)
            cpus.append(time.process_time() - cpu)
        k = int(np.argmin(walls))
        out[f"native_rollout_{nthread}_threads"] = dict(
            states=n, steps=steps, wall_s=walls[k], cpu_s=cpus[k],
            ns_per_state_step=walls[k] / (n * steps) * 1e9)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    res = run(args.quick)
    for key in ("qfrc", "ctrl", "compiled_core", "mj_step", "mj_step_with_callback", "qfrc_c",
                "mj_step_with_native_callback"):
        print(f"{key:28s} p50 {res[key]['p50_us']:8.1f} us   p99 {res[key]['p99_us']:8.1f} us")
    print(f"ctrl / qfrc (p50)            {res['ctrl']['p50_us'] / res['qfrc']['p50_us']:.2f}")
    hb = res["held_batch"]
    print(f"held batch ({hb['states']} states, 500 Hz)  {hb['ns_per_state_period']:.0f} ns per state-period")
    for key in [k for k in res if k.startswith("native_rollout_")]:
        r = res[key]
        print(f"{key:28s} {r['states']} states x {r['steps']} steps: {r['ns_per_state_step']:.0f} ns per state-step "
              f"(wall {r['wall_s']:.3f} s, process CPU {r['cpu_s']:.3f} s)")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=2)


if __name__ == "__main__":
    main()
