"""Generated C against JAX: ns per controller step called from C, per tracker call from Python
(backend="c" and "jax"), and each export's code size and stack use.

    python bench/codegen.py [--json bench/codegen.json]

Medians of repeated timings, all measured in this one run (the machine is shared)."""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import subprocess
import tempfile
import timeit

import jax

jax.config.update("jax_cpu_enable_async_dispatch", False)

import numpy as np  # noqa: E402
import scipy.linalg  # noqa: E402

import homtrack.lie as hl  # noqa: E402
import homtrack.sphere as hs  # noqa: E402
from homtrack.codegen import build, command, exports, native  # noqa: E402
from homtrack.lie import navigation as nv  # noqa: E402
from homtrack.lie import references as lr  # noqa: E402
from homtrack.sphere import references as sr  # noqa: E402

TIMING_MAIN = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <time.h>
#include "{prefix}.h"
{arrays}
int main(void) {{
  {real} work[{P}_WORK_SIZE];
  struct timespec a, b;
  double best[7];
  int r, k, n = {reps};
  volatile int sink = 0;
  for (r = 0; r < 7; ++r) {{
    clock_gettime(CLOCK_MONOTONIC, &a);
    for (k = 0; k < n; ++k) {{
      {perturb}
      sink += {prefix}({args}, work);
    }}
    clock_gettime(CLOCK_MONOTONIC, &b);
    best[r] = ((b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec)) / n;
  }}
  for (r = 0; r < 7; ++r) printf("%.2f\n", best[r]);
  return sink == -1;
}}
"""


def c_timing(export: exports.Export, folder: pathlib.Path, reps: int = 200_000) -> dict:
    build.write([export], folder)
    real, P = f"{export.prefix}_real", export.prefix.upper()
    arrays = []
    for port, value in zip(export.inputs, export.example):
        body = ", ".join(repr(float(v)) for v in np.ravel(value))
        arrays.append(f"static {real} {port.name}[{port.size}] = {{{body}}};")
    for port in export.outputs:
        arrays.append(f"static {real} {port.name}[{port.size}];")
    meas = export.inputs[2].name
    # a changing measurement, so the compiler cannot hoist the call out of the loop
    perturb = f"{meas}[{export.inputs[2].size - 1}] = 1e-9 * k;"
    src = TIMING_MAIN.format(prefix=export.prefix, P=P, real=real, reps=reps, perturb=perturb, arrays="\n".join(arrays),
                             args=", ".join(p.name for p in export.inputs + export.outputs))
    (folder / "time.c").write_text(src)
    exe = folder / "time"
    subprocess.run(["cc", *build.CFLAGS, "-fstack-usage", "-I", str(folder), str(folder / "time.c"),
                    str(folder / f"{export.prefix}.c"), "-o", str(exe), "-lm"], check=True, cwd=folder)
    runs = [float(x) for x in subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.split()]
    obj = folder / "obj.o"
    subprocess.run(["cc", *build.CFLAGS, "-fstack-usage", "-c", str(folder / f"{export.prefix}.c"), "-o", str(obj)],
                   check=True, cwd=folder)
    text = int(subprocess.run(["size", str(obj)], capture_output=True, text=True, check=True).stdout.split("\n")[1].split()[0])
    stack = max(int(line.split()[-2]) for line in (folder / "obj.su").read_text().splitlines())
    work = int([ln for ln in (folder / f"{export.prefix}.h").read_text().splitlines() if "_WORK_SIZE " in ln][0].split()[-1])
    return dict(ns_per_step_c=statistics.median(runs), text_bytes=text, max_stack_bytes=stack, work_entries=work)


def so3_torque_numpy(R, xi, R_d, xi_d, xi_d_dot, I, D, K):
    """Corollary 2 on SO(3) with P = tr(K (I - R)) in plain numpy (the baseline formula)."""
    e = R_d.T @ R
    xi_e = xi - e.T @ xi_d
    W = K @ e
    zeta = np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]])
    ff = e.T @ xi_d_dot + _cross(xi, xi_e)
    return -zeta - D @ xi_e + I @ ff + _cross(I @ xi_e, xi_e) - _cross(I @ xi, xi)


def sphere_force_numpy(q, qdot, Rd, Rd_dot, Rd_ddot, kp, kd, m):
    """Corollary 1 for one state in plain numpy, the lift's jet given (as ``bench/common.py``)."""
    qd = Rd[:, 2]
    z = Rd @ (Rd_ddot.T @ q + 2.0 * (Rd_dot.T @ qdot))
    return -kp * ((qd @ q) * q - qd) - kd * (qdot + Rd @ (Rd_dot.T @ q)) + m * ((z @ q) * q - z)


def sphere_pair_numpy(q, qdot, g, Xi, Xi_dot, k, m, kd):
    """Theorem 1 on S^2 x S^2 (``homtrack.general``'s ``sphere_pair`` problem) in plain numpy, the
    lift's jet given: with the product metric and ``P = sum k_i (1 - q_i . e_3)`` it is Corollary 1
    on each factor, with ``kp = k_i``, ``kd = kd m_i`` and ``m = m_i``."""
    g_dot, g_ddot = g @ Xi, g @ (Xi @ Xi + Xi_dot)
    return np.concatenate([sphere_force_numpy(q[i : i + 3], qdot[i : i + 3], g[i : i + 3, i : i + 3],
                                              g_dot[i : i + 3, i : i + 3], g_ddot[i : i + 3, i : i + 3],
                                              k[j], kd * m[j], m[j]) for j, i in enumerate((0, 3))])


def _hat(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def sphere_pair_numpy_timing(rng) -> float:
    """ns per call of :func:`sphere_pair_numpy`, checked against Theorem 1 by autodiff first (on
    the tangent space, where the ambient covector is defined)."""
    import homtrack.general.control as gc
    from homtrack.general import problems

    pr = problems.PROBLEMS["sphere_pair"]()
    q = np.concatenate([v / np.linalg.norm(v) for v in rng.normal(size=(2, 3))])
    qdot = np.concatenate([np.cross(q[i : i + 3], rng.normal(size=3)) for i in (0, 3)])
    g = scipy.linalg.block_diag(*(np.asarray(hl.SO3().exp(rng.normal(size=3))) for _ in range(2)))
    Xi = scipy.linalg.block_diag(*(_hat(rng.normal(size=3)) for _ in range(2)))
    Xi_dot = scipy.linalg.block_diag(*(_hat(rng.normal(size=3)) for _ in range(2)))
    args = (q, qdot, g, Xi, Xi_dot, (6.0, 3.0), (1.0, 0.5), pr.design.kd)
    want = np.asarray(gc.tracking_force(pr.space, pr.design, q, qdot, g, Xi, Xi_dot))
    got = sphere_pair_numpy(*args)
    P = scipy.linalg.block_diag(*(np.eye(3) - np.outer(q[i : i + 3], q[i : i + 3]) for i in (0, 3)))
    assert np.allclose(P @ got, P @ want, rtol=1e-10, atol=1e-10), (P @ got, P @ want)
    number = 5000
    return statistics.median(timeit.repeat(lambda: sphere_pair_numpy(*args), number=number, repeat=7)) / number * 1e9


def _cross(a, b):
    # np.cross costs ~10 us a call on 3-vectors; the formula written out is the fair baseline
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _unit_jets(F, F1, F2):
    f = np.sqrt(F @ F)
    b = F / f
    f1 = b @ F1
    b1 = (F1 - f1 * b) / f
    f2 = b1 @ F1 + b @ F2
    return b, b1, (F2 - 2.0 * f1 * b1 - f2 * b) / f


def cascade_numpy(m, J, g0, gains, x, R, v, Om, jets, Ainv, lo, hi):
    """homtrack's cascade and the torque-first mixer in plain numpy, every derivative in closed
    form (the baseline formula; ``homtrack.quadrotor.control.cascade_wrench`` and ``Quadrotor.mix``
    are the library's). Returns the rotor thrusts ``(4,)``."""
    (xd, vd, ad, jd, sd), (psi, psi1, psi2) = jets
    kx, kv, kp, kd, k_psi, k_psi_d = gains
    e3 = np.array([0.0, 0.0, 1.0])
    b3 = R[:, 2]
    omega = R @ Om
    b3_dot = _cross(omega, b3)
    ex, ev = x - xd, v - vd
    F = m * (-kx * ex - kv * ev + ad + g0 * e3)
    f = F @ b3
    ev1 = f / m * b3 - g0 * e3 - ad
    F1 = m * (-kx * ev - kv * ev1 + jd)
    f1 = F1 @ b3 + F @ b3_dot
    ev2 = (f1 * b3 + f * b3_dot) / m - jd
    F2 = m * (-kx * ev1 - kv * ev2 + sd)
    b3c, b3c1, b3c2 = _unit_jets(F, F1, F2)
    w_c, w_c_dot = _cross(b3c, b3c1), _cross(b3c, b3c2)
    z = -_cross(w_c_dot, b3) + _cross(w_c, _cross(w_c, b3)) - 2.0 * _cross(w_c, b3_dot)
    u = -kp * ((b3 @ b3c) * b3 - b3c) - kd * (b3_dot + _cross(b3, w_c)) + ((z @ b3) * b3 - z)
    w_par = omega @ b3
    wdot_perp = _cross(b3, u - w_par * (omega - w_par * b3))
    b3_ddot = -(b3_dot @ b3_dot) * b3 + u
    c, sn = np.cos(psi), np.sin(psi)
    h, h1 = np.array([c, sn, 0.0]), psi1 * np.array([-sn, c, 0.0])
    h2 = psi2 * np.array([-sn, c, 0.0]) - psi1 ** 2 * h
    # the frame (b1c, b2c): b2c = unit(b3 x h), b1c = b2c x b3, and their derivatives
    q0 = _cross(b3, h)
    q1 = _cross(b3_dot, h) + _cross(b3, h1)
    q2 = _cross(b3_ddot, h) + 2.0 * _cross(b3_dot, h1) + _cross(b3, h2)
    b2c, b2c1, b2c2 = _unit_jets(q0, q1, q2)
    b1c = _cross(b2c, b3)
    b1c1 = _cross(b2c1, b3) + _cross(b2c, b3_dot)
    b1c2 = _cross(b2c2, b3) + 2.0 * _cross(b2c1, b3_dot) + _cross(b2c, b3_ddot)
    b1 = R[:, 0]
    phi = np.arctan2(b1 @ b2c, b1 @ b1c)
    phi_dot = w_par - b1c1 @ b2c
    r = min(max((q0 @ q0 - 0.1) / 0.3, 0.0), 1.0)
    w = r * r * (3.0 - 2.0 * r)
    yaw = -k_psi * np.sin(phi) - k_psi_d * phi_dot + b1c2 @ b2c + b1c1 @ b2c1
    wdot_par = (w * yaw if w > 0 else 0.0) - (1.0 - w) * k_psi_d * w_par
    Om_dot = R.T @ (wdot_perp + wdot_par * b3)
    M = J * Om_dot + _cross(Om, J * Om)
    d = Ainv[:, 0]
    a = (Ainv[:, 1:] @ M) / d
    spread, width = a.max() - a.min(), np.min((hi - lo) / d)
    s = width / spread if spread > width else 1.0
    c_lo, c_hi = np.max(lo / d - s * a), np.min(hi / d - s * a)
    return d * (min(max(f, c_lo), max(c_lo, c_hi)) + s * a)


def quadrotor_numpy_timing(rng) -> float:
    """ns per call of :func:`cascade_numpy`, checked against the export's JAX function first."""
    from homtrack.quadrotor.control import CascadeGains
    from homtrack.quadrotor.plant import Quadrotor

    quad, gains = Quadrotor(), CascadeGains()
    export = exports.quadrotor()
    x, v, Om = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
    R = np.asarray(hl.SO3().exp(rng.normal(size=3)))
    sample = rng.normal(size=18)
    jets = (tuple(sample[3 * k : 3 * k + 3] for k in range(5)), (sample[15], sample[16], sample[17]))
    args = (quad.mass, np.asarray(quad.J), quad.gravity,
            (np.asarray(gains.kx), np.asarray(gains.kv), gains.kp, gains.kd, gains.k_psi, gains.k_psi_d),
            x, R, v, Om, jets, np.linalg.inv(quad.allocation()), *quad.thrust_limits)
    want = np.asarray(export.fn(np.zeros(8), sample, np.concatenate([x, R.reshape(-1), v, Om]),
                                exports.quadrotor_gains())[0])[4:]
    assert np.allclose(cascade_numpy(*args), want, rtol=1e-10, atol=1e-10), (cascade_numpy(*args), want)
    number = 2000
    return statistics.median(timeit.repeat(lambda: cascade_numpy(*args), number=number, repeat=7)) / number * 1e9


def from_python(export: exports.Export) -> dict:
    """ns per call of the export's C through ctypes, and of its JAX function jitted, from Python."""
    import jax.numpy as jnp

    (cfun,) = native.load([export])
    args = [np.asarray(x, dtype=float) for x in export.example]
    jitted = jax.jit(export.fn)
    jitted(*args)
    number = 2000
    c = statistics.median(timeit.repeat(lambda: cfun(*args), number=number, repeat=7)) / number * 1e9
    j = statistics.median(timeit.repeat(lambda: [np.asarray(o) for o in jitted(*args)], number=number // 4,
                                        repeat=7)) / (number // 4) * 1e9
    del jnp
    return dict(ns_per_call_c_from_python=c, ns_per_call_jax_from_python=j)


def tracker_timing(make, call, number: int = 2000) -> float:
    tracker = make()
    call(tracker)  # compile, check the reference
    return statistics.median(timeit.repeat(lambda: call(tracker), number=number, repeat=7)) / number * 1e9


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for system in ("sphere", "so3", "satellite", "quadrotor", "general:sphere_pair", "general:heavy_top"):
            export = command.select(system)[0]
            folder = pathlib.Path(tmp) / system.replace(":", "_")
            folder.mkdir()
            results[system] = c_timing(export, folder, reps=20_000 if system.startswith("general") else 200_000)
            print(system, results[system], flush=True)
    for system in ("quadrotor", "general:sphere_pair", "general:heavy_top"):
        results[system].update(from_python(command.select(system)[0]))
    q = rng.normal(size=3)
    q /= np.linalg.norm(q)
    v = np.cross(q, rng.normal(size=3))
    ref_s = sr.FigureEight()
    for backend in ("c", "jax"):
        results["sphere"][f"ns_per_tracker_call_{backend}"] = tracker_timing(
            lambda b=backend: hs.Tracker(ref_s, kp=4.0, kd=3.0, n=2, backend=b), lambda t: t(1.0, q, v))
    R = np.asarray(hl.SO3().exp(np.array([0.3, -0.2, 0.5])))
    xi = rng.normal(size=3)
    for backend in ("c", "jax"):
        results["so3"][f"ns_per_tracker_call_{backend}"] = tracker_timing(
            lambda b=backend: hl.Tracker(hl.SO3(), lr.TumblingAttitude(), inertia=np.diag([1.0, 2.0, 3.0]),
                                         damping=2 * np.eye(3), nav=nv.SO3Trace(), backend=b), lambda t: t(1.0, R, xi))
    # the plain numpy formulas, one state (S^2 with the lift's jet given; SO(3) Corollary 2)
    from homtrack.sphere import lift as lifts

    Rd = np.asarray(lifts.default_initial(np.array([0.0, 0.6, 0.8])))
    Rd_dot, Rd_ddot = (np.asarray(x) for x in lifts.derivatives(Rd, np.array([0.0, 0.8, -0.6]) * 0.3, np.zeros(3)))
    number = 5000
    results["sphere"]["ns_per_call_numpy_formula"] = statistics.median(timeit.repeat(
        lambda: sphere_force_numpy(q, v, Rd, Rd_dot, Rd_ddot, 4.0, 3.0, 1.0), number=number, repeat=7)) / number * 1e9
    I, D, K = np.diag([1.0, 2.0, 3.0]), 2 * np.eye(3), np.diag([1.0, 1.5, 2.0])
    want = np.asarray(hl.tracker.step(hl.SO3(), nv.SO3Trace(), R, xi, (np.eye(3), xi, xi), I, D))
    assert np.allclose(so3_torque_numpy(R, xi, np.eye(3), xi, xi, I, D, K), want, rtol=1e-12, atol=1e-12)
    results["quadrotor"]["ns_per_call_numpy_formula"] = quadrotor_numpy_timing(rng)
    results["general:sphere_pair"]["ns_per_call_numpy_formula"] = sphere_pair_numpy_timing(rng)
    results["so3"]["ns_per_call_numpy_formula"] = statistics.median(timeit.repeat(
        lambda: so3_torque_numpy(R, xi, np.eye(3), xi, xi, I, D, K), number=number, repeat=7)) / number * 1e9
    for name, row in results.items():
        print(name, {k: round(v, 1) if isinstance(v, float) else v for k, v in row.items()})
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
