"""A user's own control loop at 1 kHz: per-call latency and per-period overruns (issue 13).

Two measurements, both numpy in and numpy out, one state, on this machine as it is:

* **per-call latency** (medians, p99): the checked trackers (``homtrack.sphere.Tracker``,
  ``homtrack.lie.Tracker``), the same with ``check=False``, the unchecked pure step inside one
  ``jax.jit`` with device-resident inputs, the plain numpy Corollary 1 formula, and the floor of
  any jitted call from numpy (``x + 1``, one array in and out), all side by side;
* **a real-time loop**: ``periods`` periods of ``1 / rate`` s, each the tracker call plus one
  plant step (RK4 of the plant in numpy), paced by busy-waiting to the next deadline; reported
  as p50 / p99 / max of the work per period and the fraction of periods whose work overran.

JAX on CPU dispatches each call to a worker thread by default; for calls of tens of
microseconds the hand-off dominates (SO(3): ~110 us a call asynchronous, ~19 us synchronous,
measured here). ``jax_cpu_enable_async_dispatch`` is read when the CPU backend starts, so a
control program sets it first thing; this script does so unless ``--async`` is given, and
``bench/bench.py`` runs it in fresh processes both ways.

Run alone: ``python bench/own_loop.py [--quick] [--async] [--json PATH]``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
# Before any computation starts the CPU backend (see the module notes).
jax.config.update("jax_cpu_enable_async_dispatch", "--async" in sys.argv)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import homtrack.lie as hl  # noqa: E402
import homtrack.sphere as hs  # noqa: E402
from homtrack.lie.navigation import SO3Trace  # noqa: E402
from homtrack.lie.references import TumblingAttitude  # noqa: E402
from homtrack.sphere import lift as lifts  # noqa: E402
from homtrack.sphere import tracker as sphere_tracker  # noqa: E402
from homtrack.sphere.references import FigureEight  # noqa: E402

KP, KD, MASS = 4.0, 4.0, 1.0
SO3_DESIGN = dict(inertia=np.diag([0.03, 0.05, 0.04]), damping=np.diag([0.2, 0.3, 0.25]), nav=SO3Trace((0.5, 0.8, 1.1)))


def _stats_us(ts: np.ndarray) -> dict:
    us = 1e6 * ts
    return dict(p50_us=float(np.median(us)), p99_us=float(np.percentile(us, 99)), max_us=float(us.max()),
                calls=int(us.size))


def _time_calls(fn, calls: int) -> dict:
    for _ in range(20):
        fn()
    ts = np.empty(calls)
    for i in range(calls):
        start = time.perf_counter()
        fn()
        ts[i] = time.perf_counter() - start
    return _stats_us(ts)


def force_numpy(q, qdot, Rd, Rd_dot, Rd_ddot, kp=KP, kd=KD, m=MASS):
    """Corollary 1 (eq. ``sphere_mechanical_tracking_controller``) written out in numpy."""
    P = np.outer(q, q) - np.eye(q.size)
    return (-kp * Rd[:, -1] @ P - kd * (qdot + q @ Rd_dot @ Rd.T)
            + m * (q @ Rd_ddot + 2 * qdot @ Rd_dot) @ Rd.T @ P)


def latency(calls: int) -> dict:
    """Per-call latency of each way to get one force (us), side by side in one process."""
    ref = FigureEight()
    q, qdot = np.array([0.0, 0.6, 0.8]), np.array([0.5, 0.4, -0.3])
    tracker = hs.Tracker(ref, kp=KP, kd=KD).warmup()
    unchecked = hs.Tracker(ref, kp=KP, kd=KD, check=False).warmup()
    clock = [0.0]

    def tick(tr):
        clock[0] += 1e-3
        return tr(clock[0], q, qdot)

    gains = sphere_tracker.Gains(*(jnp.asarray(x) for x in (KP, KD, MASS)))
    core = jax.jit(lambda state, t, q, v: sphere_tracker.step_reference(ref, state, t, q, v, gains))
    state = sphere_tracker.init(0.0, ref(0.0)[0])
    qj, vj, tj = jnp.asarray(q), jnp.asarray(qdot), jnp.asarray(0.5)
    Rd = np.asarray(lifts.default_initial(jnp.asarray(ref(0.5)[0])))
    Rd_dot, Rd_ddot = (np.asarray(x) for x in lifts.derivatives(jnp.asarray(Rd), *ref(0.5)[1:]))
    trivial = jax.jit(lambda x: x + 1.0)
    z = np.concatenate([[0.5], q, qdot])

    so3 = hl.Tracker(hl.SO3(), TumblingAttitude(), **SO3_DESIGN).warmup()
    so3_unchecked = hl.Tracker(hl.SO3(), TumblingAttitude(), check=False, **SO3_DESIGN).warmup()
    R, w = np.asarray(hl.SO3().random(jax.random.key(0))), np.array([0.3, -0.2, 0.1])

    def tick_so3(tr):
        clock[0] += 1e-3
        return tr(clock[0], R, w)

    rows = {
        "S^2 Tracker (reference + lift + Corollary 1, checks on)": lambda: tick(tracker),
        "S^2 Tracker, check=False": lambda: tick(unchecked),
        "S^2 pure step inside one jax.jit (device inputs)": lambda: jax.block_until_ready(core(state, tj, qj, vj)),
        "S^2 numpy formula (Corollary 1 only, lift given)": lambda: force_numpy(q, qdot, Rd, Rd_dot, Rd_ddot),
        "SO(3) Tracker (reference + Corollary 2, checks on)": lambda: tick_so3(so3),
        "SO(3) Tracker, check=False": lambda: tick_so3(so3_unchecked),
        "jax.jit floor: x + 1, one numpy array in and out": lambda: np.asarray(trivial(z)),
    }
    out = {name: _time_calls(fn, calls) for name, fn in rows.items()}
    floor = out["jax.jit floor: x + 1, one numpy array in and out"]["p50_us"]
    out["ratio_s2_tracker_over_floor"] = out["S^2 Tracker (reference + lift + Corollary 1, checks on)"]["p50_us"] / floor
    out["ratio_so3_tracker_over_floor"] = out["SO(3) Tracker (reference + Corollary 2, checks on)"]["p50_us"] / floor
    return out


def _sphere_plant_step(q, v, f, h):
    def acc(q, v):
        return -(v @ v) * q + f / MASS

    k1v, k1a = v, acc(q, v)
    k2v, k2a = v + 0.5 * h * k1a, acc(q + 0.5 * h * k1v, v + 0.5 * h * k1a)
    k3v, k3a = v + 0.5 * h * k2a, acc(q + 0.5 * h * k2v, v + 0.5 * h * k2a)
    k4v, k4a = v + h * k3a, acc(q + h * k3v, v + h * k3a)
    q = q + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
    v = v + h / 6 * (k1a + 2 * k2a + 2 * k3a + k4a)
    q = q / np.linalg.norm(q)
    return q, v - (q @ v) * q


def _so3_plant_step(R, w, tau, h, J):
    """Euler's equations by RK4 on the rate and a Rodrigues step on R (the torque held)."""
    Jinv = np.linalg.inv(J)

    def cross(a, b):  # np.cross costs ~20 us on 3-vectors; this is a few
        return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])

    def wdot(w):
        return Jinv @ (tau - cross(w, J @ w))

    k1 = wdot(w)
    k2 = wdot(w + 0.5 * h * k1)
    k3 = wdot(w + 0.5 * h * k2)
    k4 = wdot(w + h * k3)
    w_new = w + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    phi = 0.5 * h * (w + w_new)
    a = math.sqrt(float(phi @ phi))
    K = np.array([[0, -phi[2], phi[1]], [phi[2], 0, -phi[0]], [-phi[1], phi[0], 0]])
    s1, s2 = (math.sin(a) / a, (1 - math.cos(a)) / a**2) if a > 1e-6 else (1.0 - a * a / 6, 0.5 - a * a / 24)
    return R @ (np.eye(3) + s1 * K + s2 * (K @ K)), w_new


def realtime(periods: int, rate: float = 1000.0) -> dict:
    """``periods`` control periods at ``rate`` Hz on S^2 and SO(3): tracker call + one plant step."""
    h = 1.0 / rate
    out = {}
    ref = FigureEight()
    tracker = hs.Tracker(ref, kp=KP, kd=KD).warmup()
    so3 = hl.Tracker(hl.SO3(), TumblingAttitude(), **SO3_DESIGN).warmup()
    J = SO3_DESIGN["inertia"]

    def run(name, start_state, period):
        state = start_state
        work = np.empty(periods)
        deadline = time.perf_counter()
        for k in range(periods):
            deadline += h
            begin = time.perf_counter()
            state = period(k * h, state)
            work[k] = time.perf_counter() - begin
            while time.perf_counter() < deadline:  # busy-wait: sleep() would add its own jitter
                pass
        out[name] = dict(**_stats_us(work), overrun_fraction=float(np.mean(work > h)), rate_hz=rate, periods=periods)
        return state

    def sphere_period(t, s):
        q, v = s
        f = tracker(t, q, v)
        return _sphere_plant_step(q, v, f, h)

    def so3_period(t, s):
        R, w = s
        tau = so3(t, R, w)
        return _so3_plant_step(R, w, tau, h, J)

    q, v = run("S^2", (np.array([0.0, 0.6, 0.8]), np.array([0.5, 0.4, -0.3])), sphere_period)
    out["S^2"]["final_error"] = float(np.linalg.norm(q - np.asarray(ref(periods * h)[0])))
    R, _ = run("SO(3)", (np.eye(3), np.array([0.3, -0.2, 0.1])), so3_period)
    R_d = np.asarray(TumblingAttitude()(periods * h)[0])
    out["SO(3)"]["final_error"] = float(np.linalg.norm(R_d.T @ R - np.eye(3)))
    return out


def report(res: dict) -> list[str]:
    lat, rt = res["latency"], res["realtime"]
    mode = "asynchronous" if res.get("async_dispatch") else "synchronous"
    L = [f"Your own loop ({mode} CPU dispatch): one state, numpy in / out (us; p50, p99, max over the calls):"]
    for k, v in lat.items():
        if isinstance(v, dict):
            L.append(f"  {k:<58} p50 {v['p50_us']:8.1f}  p99 {v['p99_us']:8.1f}  max {v['max_us']:8.1f}")
    L.append(f"  S^2 Tracker / jit floor = {lat['ratio_s2_tracker_over_floor']:.1f}x, "
             f"SO(3) Tracker / jit floor = {lat['ratio_so3_tracker_over_floor']:.1f}x")
    for name, r in rt.items():
        L.append(f"  {name} loop at {r['rate_hz']:.0f} Hz, {r['periods']} periods (tracker + one RK4 plant step): work "
                 f"p50 {r['p50_us']:.1f} us, p99 {r['p99_us']:.1f} us, max {r['max_us']:.1f} us; "
                 f"{100 * r['overrun_fraction']:.2f}% of periods overran; final error {r['final_error']:.1e}")
    return L


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="50 calls, 200 periods")
    parser.add_argument("--async", dest="async_dispatch", action="store_true",
                        help="keep JAX's asynchronous CPU dispatch (the default of JAX)")
    parser.add_argument("--json", default=None, help="also write the results here")
    args = parser.parse_args(argv)
    res = run(quick=args.quick)
    res["async_dispatch"] = args.async_dispatch
    print("\n".join(report(res)))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=1)
    return res


def run(quick: bool) -> dict:
    return dict(latency=latency(50 if quick else 3000), realtime=realtime(200 if quick else 3000))


if __name__ == "__main__":
    main()
