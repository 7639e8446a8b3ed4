"""Closed loops around the generated C: reference exports (analytic curves and splines), the
plants' RK4 steps, the plain-C example of ``examples/c``, the C batch backend and the float build.

Every comparison is against homtrack's own JAX: the reference's values, ``homtrack.sphere.simulate``
and ``homtrack.lie.simulate``, the exports' float64 functions; the plants are also checked
against closed-form motions (a geodesic of S^2, the torque-free rigid body's invariants)."""

from __future__ import annotations

import ctypes
import importlib.util
import os
import pathlib
import re
import shutil
import subprocess

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import homtrack.lie as lie
import homtrack.sphere as hs
from homtrack.codegen import batch, build, closed_loop, exports, native, references
from homtrack.lie import SO3
from homtrack.lie import navigation as nv
from homtrack.sphere import lift as lifts
from homtrack.sphere.references import FigureEight, GreatCircle
from homtrack.splines import GroupSpline, SphereSpline

ROOT = pathlib.Path(__file__).resolve().parents[1]
CC = shutil.which(os.environ.get("CC", "cc"))
pytestmark = pytest.mark.skipif(CC is None, reason="no C compiler on PATH")
C_FLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic"]
TIMES = np.linspace(0.0, 4.0, 5)


def _sphere_spline():
    rng = np.random.default_rng(3)
    P = rng.normal(size=(TIMES.size, 3))
    return SphereSpline(TIMES, P / np.linalg.norm(P, axis=1, keepdims=True))


def _so3_spline():
    return GroupSpline(SO3(), TIMES, Rotation.random(TIMES.size, random_state=4).as_matrix())


@pytest.mark.parametrize("make, kind", [(GreatCircle, "sphere"), (_sphere_spline, "sphere"), (_so3_spline, "lie")],
                         ids=["great_circle", "sphere_spline", "so3_spline"])
def test_reference_export_is_the_reference_in_c(make, kind):
    """The C sample at any time (inside and outside a spline's knot range, at the knots, where its
    segment changes) is the reference's own value, in the tracker exports' layout; NaN time is
    refused with the sample at t_example."""
    ref = make()
    ex = references.reference(ref, kind)
    (c,) = native.load([ex])
    rng = np.random.default_rng(0)
    ts = np.concatenate([rng.uniform(-1.0, 5.0, 10_000), TIMES, TIMES + 1e-9])
    wants = jax.tree_util.tree_map(np.asarray, jax.jit(jax.vmap(ref))(jnp.asarray(ts)))
    for i, t in enumerate(ts):
        sample, status = c(np.array([t]))
        assert status == exports.OK
        a, b, d = jax.tree_util.tree_map(lambda x: x[i], wants)
        if kind == "sphere":
            want = np.concatenate([a, b, d])
            assert abs(np.linalg.norm(sample[:3]) - 1) < 1e-13 and abs(sample[:3] @ sample[3:6]) < 1e-12
        else:
            want = np.concatenate([exports.flatten(SO3(), a), b, d])
            R = sample[:9].reshape(3, 3)
            assert np.abs(R.T @ R - np.eye(3)).max() < 1e-13
        np.testing.assert_allclose(sample, want, rtol=0, atol=1e-13 * max(1.0, np.abs(want).max()))
    held, status = c(np.array([np.nan]))
    assert status == exports.NONFINITE_INPUT
    np.testing.assert_allclose(held, np.asarray(ex.fn(np.array([0.0]))[0]), atol=1e-15)


def test_plant_steps_follow_closed_form_motions():
    """Force-free, the S^2 plant's RK4 follows the geodesic ``q(t) = cos(|v| t) q0 + sin(|v| t)
    v0/|v|`` to O(dt^4); torque-free, the SO(3) plant's RKMK4 keeps the kinetic energy
    ``xi . I xi / 2`` and the spatial momentum ``R I xi`` to O(dt^4) (RK4's local error over 1 s)."""
    sp, lp = closed_loop.sphere_plant(2), closed_loop.lie_plant(SO3(), np.diag([1.0, 1.5, 2.0]))
    c_sp, c_lp = native.load([sp, lp])
    q0, v0 = np.array([0.0, 0.6, 0.8]), np.array([1.5, 0.0, 0.0])
    y = np.stack([q0, v0])
    dt, steps = 0.01, 100
    for _ in range(steps):
        out, status = c_sp(y, np.zeros(3), np.array([2.0, dt]))
        assert status == exports.OK
        y = out.reshape(2, 3).copy()
    w, T = 1.5, dt * steps
    assert np.abs(y[0] - (np.cos(w * T) * q0 + np.sin(w * T) * v0 / w)).max() < 1e-9
    I = np.diag([1.0, 1.5, 2.0])
    R = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    xi = np.array([0.4, 2.0, -0.7])  # near the unstable middle axis: a tumbling motion
    st = np.concatenate([R.reshape(-1), xi])
    energy, momentum = xi @ I @ xi / 2, R @ I @ xi
    for _ in range(steps):
        out, status = c_lp(st, np.zeros(3), np.array([dt]))
        assert status == exports.OK
        st = out.copy()
    R1, xi1 = st[:9].reshape(3, 3), st[9:]
    assert abs(xi1 @ I @ xi1 / 2 - energy) < 1e-9 and np.abs(R1 @ I @ xi1 - momentum).max() < 1e-9
    assert np.abs(R1.T @ R1 - np.eye(3)).max() < 1e-13
    bad, status = c_sp(np.stack([q0 * np.nan, v0]), np.zeros(3), np.array([2.0, dt]))
    assert status == exports.NONFINITE_INPUT and np.isnan(bad[0])  # the state back as it was


def _load_generate():
    path = ROOT / "examples" / "c" / "generate.py"
    spec = importlib.util.spec_from_file_location("homtrack_c_example_generate", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _compile_and_run(cc: str, directory: pathlib.Path) -> str:
    exe = directory / f"closed_loop_{pathlib.Path(cc).name}"
    sources = sorted(str(p) for p in directory.glob("*.c"))
    run = subprocess.run([cc, *C_FLAGS, "-o", str(exe), *sources, "-lm"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    res = subprocess.run([str(exe)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr
    return res.stdout


@pytest.mark.slow
def test_c_example_converges_and_follows_simulate(tmp_path):
    """``examples/c``: 100 seeded starts on S^2 and on SO(3) (a tenth near the unstable
    equilibria) all reach the reference to 1e-9 in plain C, and the C trajectories are
    ``homtrack.sphere.simulate``'s and ``homtrack.lie.simulate``'s (same reference, gains, dt,
    RK4/RKMK4) to 1e-9 at every saved time. Built with -Wall -Wextra -Werror -pedantic by cc,
    and by clang when it is installed."""
    gen = _load_generate()
    states = gen.generate(tmp_path)
    compilers = [CC] + ([shutil.which("clang")] if shutil.which("clang") else [])
    outputs = [_compile_and_run(cc, tmp_path) for cc in compilers]
    out = outputs[0]
    for other in outputs[1:]:  # another compiler, the same arithmetic (no contraction in C99 mode)
        assert other.splitlines()[-2:] == out.splitlines()[-2:]
    for name in ("s2", "so3"):
        finals = [line.split() for line in out.splitlines() if line.startswith(f"final {name} ")]
        assert len(finals) == 100
        worst = max(max(float(a), float(b)) for *_, a, b in finals)
        assert worst < gen.TOL, (name, worst)
        assert f"{name}: converged 100/100" in out
    steps = int(round(gen.T_FINAL / gen.DT))
    traj = {}
    for line in out.splitlines():
        if line.startswith("traj "):
            _, name, i, k, *vals = line.split()
            traj[(name, int(i), int(k))] = np.array(vals, dtype=float)
    n = gen.TRACE
    s2 = hs.simulate(gen.S2_REFERENCE, states["q0"][:n], states["qdot0"][:n], t_final=gen.T_FINAL, dt=gen.DT,
                     save_every=gen.SAVE_EVERY, **gen.S2_GAINS)
    so3 = lie.simulate(SO3(), gen.SO3_REFERENCE, jnp.asarray(states["R0"][:n]), jnp.asarray(states["xi0"][:n]),
                       inertia=gen.SO3_INERTIA, damping=gen.SO3_DAMPING, nav=gen.SO3_NAV, t_final=gen.T_FINAL,
                       dt=gen.DT, save_every=gen.SAVE_EVERY)
    worst = 0.0
    for j, k in enumerate(range(gen.SAVE_EVERY, steps + 1, gen.SAVE_EVERY), start=1):
        for i in range(n):
            want = np.concatenate([s2.q[j, i], s2.qdot[j, i]])
            worst = max(worst, np.abs(traj[("s2", i, k)] - want).max())
            want = np.concatenate([np.asarray(so3.g[j, i]).reshape(-1), so3.xi[j, i]])
            worst = max(worst, np.abs(traj[("so3", i, k)] - want).max())
    assert worst < 1e-9, worst
    # The sampled-data loop (controller once per period, held force) settles at O(dt): the great
    # circle needs no tangential force, so on S^2 it too reaches round-off; SO(3)'s tumbling
    # reference leaves an O(dt) error (docs/flight_computer.md has the figure).
    pattern = r"(\w+): converged .* sampled-data loop worst (\S+)"
    summary = {m.group(1): float(m.group(2)) for m in re.finditer(pattern, out)}
    assert summary["s2"] < 1e-6 and summary["so3"] < 5e-3


@pytest.fixture(scope="module")
def batch_problem():
    ref, N, steps, dt = FigureEight(), 64, 100, 1e-3
    q0, qdot0 = (np.asarray(x) for x in hs.random_states(jax.random.key(0), N, n=2, speed_std=2.0))
    R0 = np.asarray(lifts.default_initial(jnp.asarray(ref(0.0)[0])))
    table, _ = batch.lift_table(ref, R0, 0.0, dt, steps)
    return ref, q0, qdot0, table, dt, steps


def test_c_batch_is_the_single_state_loop_and_simulate(batch_problem):
    """The batch (SoA blocks, OpenMP) gives the single-state C loop's states and
    ``homtrack.sphere.simulate``'s (XLA) to 1e-9; a state with a NaN is refused alone."""
    ref, q0, qdot0, table, dt, steps = batch_problem
    kp, kd, mass = 4.0, 4.0, 1.0
    backend = batch.sphere_batch(2)
    states = np.concatenate([q0, qdot0], axis=1)
    states[5, 0] = np.nan
    final, status = backend.run(states, table, [kp, kd, mass, dt])
    assert status[5] == exports.NONFINITE_INPUT and np.count_nonzero(status) == 1
    (single,) = native.load([closed_loop.sphere_closed_loop_lifted(2)])
    for i in (0, 1, 63):
        y = states[i].reshape(2, 3).copy()
        for k in range(steps):
            out, s = single(y, table[k], np.array([kp, kd, mass, dt]))
            assert s == exports.OK
            y = out.reshape(2, 3).copy()
        assert np.abs(final[i] - y.reshape(-1)).max() < 1e-13
    ok = np.arange(q0.shape[0]) != 5
    sim = hs.simulate(ref, q0[ok], qdot0[ok], kp=kp, kd=kd, mass=mass, t_final=steps * dt, dt=dt, save_every=steps)
    assert np.abs(final[ok, :3] - np.asarray(sim.q[-1])).max() < 1e-9
    assert np.abs(final[ok, 3:] - np.asarray(sim.qdot[-1])).max() < 1e-9


def _float_build(export):
    """The export compiled with ``-D<PREFIX>_FLOAT``, called on float32 memory: ``f(*inputs)``
    -> (outputs as float64, status)."""
    f = build.casadi_function(export)
    header, source = build.c_source(export, f)
    path = build.shared_library({f"{export.prefix}.h": header, f"{export.prefix}.c": source},
                                (f"-D{export.prefix.upper()}_FLOAT",))
    fn = getattr(ctypes.CDLL(str(path)), export.prefix + "_packed")
    fn.argtypes, fn.restype = [ctypes.c_void_p], ctypes.c_int
    sizes = [p.size for p in export.inputs + export.outputs]
    cuts = np.cumsum([0, *sizes])
    memory = np.zeros(cuts[-1] + max(int(f.sz_w()), 1), dtype=np.float32)
    n_in = len(export.inputs)

    def call(*inputs):
        for k, x in enumerate(inputs):
            memory[cuts[k] : cuts[k + 1]] = np.ravel(x)
        status = fn(memory.ctypes.data)
        return [memory[cuts[n_in + j] : cuts[n_in + j + 1]].astype(float) for j in range(len(export.outputs))], status

    return call


# Float builds against float64 on the same (float32-rounded) inputs, 1e4 random calls each; the
# errors are on docs/flight_computer.md. The inputs keep the lift near the new q_d, as a control
# loop does: from an unrelated lift rotation_between is ill-conditioned in float.
FLOAT_BOUND = 1e-4


def _sphere_inputs(rng, M):
    def unit(x):
        return x / np.linalg.norm(x, axis=-1, keepdims=True)
    q, qd = unit(rng.normal(size=(M, 3))), unit(rng.normal(size=(M, 3)))
    v, vd = np.cross(q, rng.normal(size=(M, 3))), np.cross(qd, rng.normal(size=(M, 3)))
    # the lift kept from the previous call, a control period (10 ms) earlier on the reference
    _, init = exports.sphere(2)
    Rd = np.asarray(jax.jit(jax.vmap(lambda x: init.fn(x)[0]))(unit(qd - 0.01 * vd)))
    gains = np.stack([rng.uniform(1, 5, M), rng.uniform(1, 5, M), rng.uniform(0.5, 2, M)], axis=1)
    return [Rd, np.stack([qd, vd, rng.normal(size=(M, 3))], 1), np.stack([q, v], 1), gains]


def _so3_inputs(rng, M, nav):
    R = Rotation.random(M, random_state=rng.integers(1 << 31)).as_matrix().reshape(M, 9)
    Rd = Rotation.random(M, random_state=rng.integers(1 << 31)).as_matrix().reshape(M, 9)
    xi, xid, xidd = rng.normal(size=(3, M, 3))
    g = exports.lie_gains(SO3(), nav, np.diag([1.0, 1.5, 2.0]), 3.0 * np.eye(3))
    return [np.zeros((M, 3)), np.concatenate([Rd, xid, xidd], 1), np.concatenate([R, xi], 1), np.tile(g, (M, 1))]


@pytest.mark.parametrize("space", ["s2", "so3"])
def test_float_build_error_against_float64(space):
    """The S^2 and SO(3) tracker exports built in float: on 1e4 random inputs the output's
    relative error (max norm) against the float64 JAX function stays below FLOAT_BOUND."""
    rng = np.random.default_rng(7)
    M = 10_000
    if space == "s2":
        export, _ = exports.sphere(2)
        inputs = _sphere_inputs(rng, M)
    else:
        nav = nv.SO3Trace((4.0, 5.0, 6.0))
        export = exports.lie_group(SO3(), nav)
        inputs = _so3_inputs(rng, M, nav)
    inputs = [x.astype(np.float32).astype(float) for x in inputs]  # both see the same numbers
    want = np.asarray(jax.jit(jax.vmap(export.fn))(*inputs)[0])
    call = _float_build(export)
    err = np.empty(M)
    for i in range(M):
        (out, _), status = call(*[x[i] for x in inputs])
        assert status == exports.OK
        err[i] = np.abs(out - want[i]).max() / np.abs(want[i]).max()
    assert err.max() < FLOAT_BOUND, err.max()
    assert np.median(err) < 1e-6
