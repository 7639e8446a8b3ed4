"""Generated C (homtrack.codegen): the translator against JAX primitive by primitive, every
export against its JAX function on 10^4 random inputs, the guard's status codes from C, the
trackers' C backend against the JAX one, and the refusals (unsupported primitive, no compiler)."""

from __future__ import annotations

import functools
import shutil
import subprocess
import textwrap

import casadi as ca
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import homtrack.lie as hl
import homtrack.quadrotor as hq
import homtrack.sphere as hs
from homtrack.codegen import build, exports, native, translate
from homtrack.codegen.guard import OK
from homtrack.lie import navigation as nv
from homtrack.lie import references as lr
from homtrack.sphere import references as sr

# Relative error of the C against JAX, each output as a vector: |c - j|_inf <= TOL max(|j|_inf, 1).
TOL = 1e-12


def _casadi_eval(fn, *args):
    cols, outs = translate.translate(fn, [np.asarray(a, dtype=float) for a in args], [f"x{i}" for i in range(len(args))])
    f = ca.Function("f", cols, [translate.column(o) for o in outs])
    got = f(*[np.asarray(a, dtype=float).reshape(-1) for a in args])
    got = got if isinstance(got, (list, tuple)) else [got]
    return [np.asarray(g).reshape(np.shape(o)) for g, o in zip(got, outs)]


def _unit(v):
    return v / np.linalg.norm(v)


PRIMITIVES = {
    "matvec": (lambda A, b: A @ b, ((3, 3), (3,))),
    "batched dot_general": (lambda A, B: jnp.einsum("bij,bjk->bik", A, B), ((2, 3, 3), (2, 3, 3))),
    "cross": (lambda a, b: jnp.cross(a, b), ((3,), (3,))),
    "scatter": (lambda A: jnp.asarray(A).at[1].set(A[0] * 2), ((3, 3),)),
    "scatter-add": (lambda A: jnp.asarray(A).at[jnp.array([0, 0, 2])].add(A[1]), ((3, 3),)),
    "where/select": (lambda a, b: jnp.where(a > b, a * b, -a), ((4,), (4,))),
    "symbolic index": (lambda a, T: T[jnp.clip(jnp.floor(a[0] * 3 + 2).astype(int), 0, 4)], ((1,), (5, 3))),
    "argmax row gather": (lambda A: A[jnp.argsort(jnp.array([2, 0, 1]))][jnp.argmax(A[:, 0])], ((3, 3),)),
    "fori_loop": (lambda x: jax.lax.fori_loop(0, 4, lambda i, c: c * jnp.sin(c) + i, x), ((3,),)),
    "scan": (lambda x: jax.lax.scan(lambda c, y: (c + y * c, c * y), x[0], x)[1], ((4,),)),
    "cond": (lambda x: jax.lax.cond(x[0] > 0, lambda v: v * 2, lambda v: jnp.cos(v), x), ((3,),)),
    "reductions": (lambda x: jnp.stack([x.sum(), x.max(), x.min(), x.prod(), jnp.linalg.norm(x)]), ((5,),)),
    "cumsum": (lambda x: jnp.cumsum(x) + jnp.cumprod(x[::-1]), ((4,),)),
    "unary": (lambda x: jnp.concatenate([jnp.arctan2(x, 1 + x ** 2), jnp.tanh(x), jnp.expm1(x), jnp.log1p(x ** 2),
                                         jnp.sign(x), jnp.abs(x), jnp.floor(x), jnp.round(x), x ** 3,
                                         jax.lax.rsqrt(1 + x ** 2), jnp.clip(x, -0.5, 0.5)]), ((6,),)),
    "integer division": (lambda x: (jnp.floor(x * 10).astype(int) // 3 + jnp.floor(x * 10).astype(int) % 3
                                    ).astype(float), ((6,),)),
    "triangular_solve": (lambda A, b: jax.scipy.linalg.solve_triangular(jnp.tril(A) + 4 * jnp.eye(3), b, lower=True),
                         ((3, 3), (3,))),
    "pivoted solve": (lambda A, b: __import__("homtrack.core.linalg", fromlist=["solve"]).solve(A, b),
                      ((4, 4), (4,))),
}


@pytest.mark.parametrize("name", sorted(PRIMITIVES))
def test_translation_equals_jax(name, rng):
    fn, shapes = PRIMITIVES[name]
    for _ in range(3):
        args = [rng.normal(size=s) for s in shapes]
        want = jax.tree_util.tree_leaves(fn(*args))
        got = _casadi_eval(fn, *args)
        for w, g in zip(want, got):
            np.testing.assert_allclose(g, np.asarray(w), rtol=1e-13, atol=1e-13)


def test_unsupported_primitive_names_it_and_the_source_line(tmp_path):
    def user_step(x):
        return jnp.sort(x)  # the line the error must name

    export = exports.Export("user", "user", lambda x: (user_step(x) * 2, jnp.zeros(())),
                            (exports.Port("x", (3,), "x"),), (exports.Port("y", (3,), "y"),), "test", (np.ones(3),))
    with pytest.raises(translate.UnsupportedPrimitive, match=r"'sort'.*test_codegen.py:\d+") as info:
        build.write([export], tmp_path / "out")
    assert "sort" in str(info.value)
    assert not (tmp_path / "out").exists()  # nothing written
    with pytest.raises(translate.UnsupportedPrimitive, match="trip count depends on the inputs"):
        _casadi_eval(lambda x: jax.lax.while_loop(lambda c: c[0] < 10.0, lambda c: c * 2, x), np.ones(2))


# --- every export against its JAX function -------------------------------------------------

N_RANDOM = 10_000


def _rotations(rng, num, near_pi: int = 0):
    q = rng.normal(size=(num, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    R = np.array(hl.quat_to_matrix(jnp.asarray(q)))
    if near_pi:
        # rotations within 1e-6 of a half-turn about a random axis
        axes = rng.normal(size=(near_pi, 3))
        axes /= np.linalg.norm(axes, axis=1, keepdims=True)
        angle = np.pi - rng.uniform(0, 1e-6, near_pi)
        w = axes * angle[:, None]
        R[:near_pi] = np.asarray(hl.SO3().exp(jnp.asarray(w)))
    return R


def _compare(export, inputs: list[np.ndarray], cfun) -> float:
    """The worst relative error of the C against ``export.fn`` (vmapped) over the batch, every
    status equal."""
    want = jax.jit(jax.vmap(export.fn))(*[jnp.asarray(x) for x in inputs])
    want = [np.asarray(w).reshape(len(inputs[0]), -1) for w in want]
    worst = 0.0
    for i in range(len(inputs[0])):
        got = cfun(*[x[i] for x in inputs])
        assert got[-1] == int(want[-1][i, 0]), (i, got[-1], want[-1][i])
        for g, w in zip(got[:-1], want[:-1]):
            err = np.abs(g - w[i]).max() / max(np.abs(w[i]).max(), 1.0)
            worst = max(worst, err)
    return worst


def test_sphere_export_equals_jax_through_the_chart_switch(rng):
    step, init = exports.sphere(2)
    cstep, cinit = native.load([step, init])
    n = N_RANDOM
    q_prev = rng.normal(size=(n, 3))
    # a quarter of the lifts start near the equator, where the default section switches chart
    q_prev[: n // 4, 2] = rng.uniform(-1e-3, 1e-3, n // 4)
    q_prev /= np.linalg.norm(q_prev, axis=1, keepdims=True)
    states = np.stack([cinit(q)[0].copy() for q in q_prev])
    np.testing.assert_allclose(states, np.asarray(jax.vmap(init.fn)(q_prev)[0]), atol=1e-15)
    q_d = q_prev + 0.05 * rng.normal(size=(n, 3))
    q_d /= np.linalg.norm(q_d, axis=1, keepdims=True)
    vd = np.cross(q_d, rng.normal(size=(n, 3)))
    q = rng.normal(size=(n, 3))
    q[: n // 8] = -q_d[: n // 8] + 1e-7 * rng.normal(size=(n // 8, 3))  # near the antipode
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    v = np.cross(q, 2 * rng.normal(size=(n, 3)))
    samples = np.stack([q_d, vd, rng.normal(size=(n, 3))], axis=1)
    gains = np.stack([rng.uniform(0.5, 20, n), rng.uniform(0.5, 10, n), rng.uniform(0.2, 3, n)], axis=1)
    worst = _compare(step, [states, samples, np.stack([q, v], axis=1), gains], cstep)
    assert worst <= TOL


@pytest.mark.parametrize("group, nav", [
    (hl.SO3(), nv.SO3Trace((1.0, 2.0, 3.0))),
    (hl.SE3(), nv.SE3Navigation((2.0, 3.0, 4.0), (1.0, 2.0, 3.0))),
    (hl.Product(hl.Rn(3), hl.SO3()), nv.ProductSum(nv.QuadraticRn((1.0, 2.0, 3.0)), nv.SO3Trace())),
], ids=["SO3", "SE3", "R3xSO3"])
def test_lie_export_equals_jax_near_half_turns(group, nav, rng):
    export = exports.lie_group(group, nav)
    (cfun,) = native.load([export])
    n, dim = N_RANDOM, group.dim
    key_g, key_d = jax.random.split(jax.random.PRNGKey(int(rng.integers(1 << 30))))
    g = group.random(key_g, (n,))
    g_d = group.random(key_d, (n,))
    # the error e = g_d^-1 g within 1e-6 of a half-turn for a tenth of the states
    so3_d = g_d if isinstance(group, hl.SO3) else (g_d[1] if isinstance(group, hl.Product) else g_d[..., :3, :3])
    turn = jnp.asarray(_rotations(rng, n // 10, near_pi=n // 10))
    near = jnp.einsum("nij,njk->nik", so3_d[: n // 10], turn)
    if isinstance(group, hl.SO3):
        g = g.at[: n // 10].set(near)
    elif isinstance(group, hl.Product):
        g = (g[0], g[1].at[: n // 10].set(near))
    else:
        g = g.at[: n // 10, :3, :3].set(near)
    flat = lambda x: np.concatenate([np.asarray(p).reshape(n, -1) for p in (x if isinstance(x, tuple) else (x,))], 1)  # noqa: E731
    xi, xi_d, xi_dd = (rng.normal(size=(n, dim)) * s for s in (2.0, 1.0, 1.0))
    inertia = np.diag(rng.uniform(0.5, 3.0, dim))
    gains = np.broadcast_to(exports.lie_gains(group, nav, inertia, 2.0 * np.eye(dim)), (n, len(export.example[3])))
    inputs = [np.zeros((n, dim)), np.concatenate([flat(g_d), xi_d, xi_dd], 1), np.concatenate([flat(g), xi], 1),
              np.ascontiguousarray(gains)]
    assert _compare(export, inputs, cfun) <= TOL


def test_satellite_and_quadrotor_exports_equal_jax_upside_down(rng):
    sat, sat_init = exports.satellite()
    quad = exports.quadrotor()
    csat, cinit, cquad = native.load([sat, sat_init, quad])
    n = N_RANDOM
    R = _rotations(rng, n)
    R[: n // 4] = R[: n // 4] @ np.diag([1.0, -1.0, -1.0])  # flipped
    y_d = rng.normal(size=(n, 3))
    y_d /= np.linalg.norm(y_d, axis=1, keepdims=True)
    states = np.stack([cinit(y)[0].copy() for y in y_d])
    y_d2 = y_d + 0.02 * rng.normal(size=(n, 3))
    y_d2 /= np.linalg.norm(y_d2, axis=1, keepdims=True)
    samples = np.stack([y_d2, np.cross(y_d2, rng.normal(size=(n, 3))), rng.normal(size=(n, 3))], axis=1)
    meas = np.concatenate([R.reshape(n, 9), rng.normal(size=(n, 3))], 1)
    gains = np.tile([4.0, 3.0, 1.0, 1.6], (n, 1))
    assert _compare(sat, [states, samples, meas, gains], csat) <= TOL
    # the quadrotor: every attitude, a quarter upside down (b3 pointing down)
    Rq = _rotations(rng, n)
    Rq[: n // 4] = np.diag([1.0, -1.0, -1.0]) @ _small(rng, n // 4)  # within ~20 degrees of upside down
    meas = np.concatenate([rng.normal(size=(n, 3)), Rq.reshape(n, 9), rng.normal(size=(n, 6))], 1)
    sample = rng.normal(size=(n, 18))
    gains = np.tile(exports.quadrotor_gains(), (n, 1))
    with pytest.raises(ValueError, match="flip_stiffness must be >= 0"):
        exports.quadrotor_gains(gains=hq.CascadeGains(flip_stiffness=-1.0))
    with pytest.raises(ValueError, match="gains must be a CascadeGains"):
        exports.quadrotor_gains(gains=hq.LeeGains())
    # every other row with the navigation function stiffened beyond a quarter turn
    gains[::2] = exports.quadrotor_gains(gains=hq.CascadeGains(flip_stiffness=3.0))
    assert _compare(quad, [np.zeros((n, 8)), sample, meas, gains], cquad) <= TOL
    # a zero flip_stiffness is a valid gain; a nonzero one changes the command upside down
    run = jax.jit(jax.vmap(quad.fn))
    flipped = np.tile(exports.quadrotor_gains(gains=hq.CascadeGains(flip_stiffness=3.0)), (n, 1))
    flat = np.tile(exports.quadrotor_gains(), (n, 1))
    cmd, _, status = run(np.zeros((n, 8)), sample, meas, flipped)
    cmd0, _, status0 = run(np.zeros((n, 8)), sample, meas, flat)
    assert (np.asarray(status) == OK).all() and (np.asarray(status0) == OK).all()
    changed = np.abs(np.asarray(cmd) - np.asarray(cmd0)).max(axis=1) > 1e-9
    g0 = hq.CascadeGains()
    F = -np.asarray(g0.kx) * (meas[:, :3] - sample[:, :3]) - np.asarray(g0.kv) * (meas[:, 12:15] - sample[:, 3:6])
    F += sample[:, 6:9] + [0.0, 0.0, hq.Quadrotor().gravity]
    c = np.einsum("ni,ni->n", F / np.linalg.norm(F, axis=1, keepdims=True), Rq[:, :, 2])  # b3 . b3_c
    assert changed[c < -1e-3].all() and not changed[c >= 0].any()
    assert (c[: n // 4] < -1e-3).mean() > 0.5  # the upside-down quarter is mostly beyond a quarter turn


def _small(rng, n):
    w = 0.3 * rng.normal(size=(n, 3))
    return np.asarray(hl.SO3().exp(jnp.asarray(w)))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["stiefel", "heavy_top"])
def test_general_export_equals_jax(name, rng):
    from homtrack.general import problems

    pr = problems.PROBLEMS[name]()
    step, init = exports.general(pr.space, pr.design, pr.actual, prefix=f"homtrack_{name}")
    cstep, cinit = native.load([step, init])
    n = N_RANDOM
    qs, vs = problems.random_states(pr.space, jax.random.PRNGKey(int(rng.integers(1 << 30))), n, 1.5)
    h = 0.01
    t = rng.uniform(0, 5, n)
    nodes = jnp.asarray(t[:, None] + np.array([-h, -h / 2, 0.0]))
    jets = np.stack([np.asarray(x) for x in jax.vmap(jax.vmap(pr.reference))(nodes)], axis=2)  # (n, node, jet, N)
    states = np.stack([cinit(q0)[0].copy() for q0 in jets[:, 0, 0]])
    samples = np.concatenate([np.full((n, 1), h), jets.reshape(n, -1)], 1)
    inputs = [states, samples, np.concatenate([np.asarray(qs), np.asarray(vs)], 1), np.full((n, 1), 4.0)]
    assert _compare(step, inputs, cstep) <= TOL


# --- the guard, from C ---------------------------------------------------------------------

HARNESS = r"""
#include <math.h>
#include <stdio.h>
#include "homtrack_so3.h"
int main(void) {
  homtrack_so3_real state[3] = {0.5, -0.25, 0.125}, sample[15] = {1,0,0, 0,1,0, 0,0,1, 0.1,0.2,0.3, 0,0,0};
  homtrack_so3_real meas[12] = {1,0,0, 0,1,0, 0,0,1, 0,0,0};
  homtrack_so3_real gains[HOMTRACK_SO3_GAINS_SIZE] = {1,0,0, 0,1,0, 0,0,1, 2,0,0, 0,2,0, 0,0,2, 1,0,0, 0,2,0, 0,0,3};
  homtrack_so3_real tau[3], next[3], work[HOMTRACK_SO3_WORK_SIZE];
  const double c = cos(0.3), s = sin(0.3);
  int k, status;
  /* a good call, 0.3 rad about z */
  meas[0] = c; meas[1] = -s; meas[3] = s; meas[4] = c;
  status = homtrack_so3(state, sample, meas, gains, tau, next, work);
  printf("ok %d %.17g %.17g %.17g\n", status, tau[0], tau[1], tau[2]);
  /* a NaN in the body rate */
  meas[9] = NAN;
  status = homtrack_so3(state, sample, meas, gains, tau, next, work);
  printf("nan %d %.17g %.17g %.17g\n", status, tau[0], tau[1], tau[2]);
  meas[9] = 0.0;
  /* the attitude off SO(3) by 1e-2 */
  meas[0] += 1e-2;
  status = homtrack_so3(state, sample, meas, gains, tau, next, work);
  printf("off %d %.17g %.17g %.17g\n", status, tau[0], tau[1], tau[2]);
  /* off by 1e-6 (within the tolerance): projected and used */
  meas[0] += -1e-2 + 1e-6;
  status = homtrack_so3(state, sample, meas, gains, tau, next, work);
  printf("near %d %.17g %.17g %.17g\n", status, tau[0], tau[1], tau[2]);
  for (k = 0; k < 3; ++k) if (!isfinite(tau[k])) return 1;
  return 0;
}
"""


@pytest.mark.parametrize("compiler", [c for c in ("gcc", "clang") if shutil.which(c)])
def test_guard_from_c_status_codes_and_held_output(compiler, tmp_path):
    export = exports.lie_group(hl.SO3(), nv.SO3Trace((1.0, 2.0, 3.0)), prefix="homtrack_so3")
    build.write([export], tmp_path)
    (tmp_path / "main.c").write_text(HARNESS)
    exe = tmp_path / "main"
    subprocess.run([compiler, *build.CFLAGS, "-I", str(tmp_path), str(tmp_path / "main.c"),
                    str(tmp_path / "homtrack_so3.c"), "-o", str(exe), "-lm"], check=True, capture_output=True)
    lines = {ln.split()[0]: ln.split()[1:] for ln in subprocess.run([str(exe)], check=True, capture_output=True,
                                                                    text=True).stdout.splitlines()}
    held = [0.5, -0.25, 0.125]
    assert int(lines["ok"][0]) == exports.OK
    R = np.array([[np.cos(0.3), -np.sin(0.3), 0], [np.sin(0.3), np.cos(0.3), 0], [0, 0, 1]])
    want = hl.tracker.step(hl.SO3(), nv.SO3Trace((1.0, 2.0, 3.0)), R, np.zeros(3),
                           (np.eye(3), np.array([0.1, 0.2, 0.3]), np.zeros(3)), np.eye(3), 2 * np.eye(3))
    np.testing.assert_allclose([float(x) for x in lines["ok"][1:]], np.asarray(want), rtol=1e-13, atol=1e-15)
    assert int(lines["nan"][0]) == exports.NONFINITE_INPUT
    assert [float(x) for x in lines["nan"][1:]] == held
    assert int(lines["off"][0]) == exports.OFF_MANIFOLD
    assert [float(x) for x in lines["off"][1:]] == held
    assert int(lines["near"][0]) == exports.OK
    R_near = R.copy()
    R_near[0, 0] += 1e-6
    U, _, Vt = np.linalg.svd(R_near)
    want = hl.tracker.step(hl.SO3(), nv.SO3Trace((1.0, 2.0, 3.0)), U @ Vt, np.zeros(3),
                           (np.eye(3), np.array([0.1, 0.2, 0.3]), np.zeros(3)), np.eye(3), 2 * np.eye(3))
    np.testing.assert_allclose([float(x) for x in lines["near"][1:]], np.asarray(want), rtol=1e-12, atol=1e-14)


def test_generated_c_is_firmware_c(tmp_path):
    """No allocation, no globals that change, only <math.h>; the float build compiles too."""
    export = exports.sphere(2)[0]
    build.write([export], tmp_path)
    src = (tmp_path / "homtrack_s2.c").read_text()
    includes = {ln.split()[1] for ln in src.splitlines() if ln.startswith("#include")}
    assert includes == {'"homtrack_s2.h"', "<math.h>"}
    for word in ("malloc", "calloc", "free(", "static double", "static float", "static homtrack"):
        assert word not in src
    for flags in ((), ("-DHOMTRACK_S2_FLOAT",)):
        subprocess.run(["cc", *build.CFLAGS, *flags, "-c", str(tmp_path / "homtrack_s2.c"), "-o",
                        str(tmp_path / "x.o")], check=True, capture_output=True)


# --- the trackers' C backend ---------------------------------------------------------------

@pytest.mark.parametrize("stream", [False, True], ids=["reference", "streamed"])
def test_sphere_tracker_c_backend_equals_jax(stream, rng):
    ref = sr.FigureEight()
    kw = dict(kp=4.0, kd=3.0, mass=1.5, n=2)
    a = hs.Tracker(None if stream else ref, **kw)
    b = hs.Tracker(None if stream else ref, backend="c", **kw)
    for k in range(100):
        t = 0.02 * k
        q = _unit(rng.normal(size=3))
        v = np.cross(q, rng.normal(size=3))
        smp = tuple(np.asarray(x) for x in ref(t)) if stream else None
        fa, fb = a(t, q, v, sample=smp), b(t, q, v, sample=smp)
        assert np.abs(fa - fb).max() <= TOL * max(1.0, np.abs(fa).max())
    # a refused call raises and leaves the tracker as it was
    with pytest.raises(ValueError, match="off the manifold"):
        b(2.0, 1.1 * q, v, sample=smp)
    fa, fb = a(2.0, q, v, sample=smp), b(2.0, q, v, sample=smp)
    assert np.abs(fa - fb).max() <= TOL * max(1.0, np.abs(fa).max())


@pytest.mark.parametrize("stream", [False, True], ids=["reference", "streamed"])
def test_lie_tracker_c_backend_equals_jax(stream, rng):
    group, nav, ref = hl.SO3(), nv.SO3Trace((1.0, 2.0, 3.0)), lr.TumblingAttitude()
    kw = dict(inertia=np.diag([1.0, 2.0, 3.0]), damping=2.0 * np.eye(3), nav=nav)
    a = hl.Tracker(group, None if stream else ref, **kw)
    b = hl.Tracker(group, None if stream else ref, backend="c", **kw)
    R = _rotations(rng, 50)
    for k in range(50):
        t = 0.05 * k
        xi = rng.normal(size=3)
        smp = tuple(np.asarray(x) for x in ref(t)) if stream else None
        ta, tb = a(t, R[k], xi, sample=smp), b(t, R[k], xi, sample=smp)
        assert np.abs(ta - tb).max() <= TOL * max(1.0, np.abs(ta).max())
    bad = R[0].copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite input"):
        b(10.0, bad, xi, sample=smp)


def _fast_pair(monkeypatch):
    """The S^2 tracker's fast call through the extension and through ctypes, on one memory block."""
    step = hs.Tracker(sr.FigureEight(), kp=4.0, kd=3.0, n=2, backend="c").warmup()._native
    ext = step.fast
    monkeypatch.setattr(native, "_EXTENSION", [None])
    slow = native.fast_call(step._step._fn, step._step._address, [step._q, step._qdot], step._time_or_sample,
                            step._force)
    return step, ext, slow


def test_fast_call_extension_is_the_ctypes_call(monkeypatch, rng):
    step, ext, slow = _fast_pair(monkeypatch)
    assert isinstance(ext, functools.partial)  # the extension, not the ctypes closure
    step.started = True
    step._state_in[:] = np.concatenate([np.eye(3).ravel(), np.zeros(3)])
    for k in range(200):
        q = _unit(rng.normal(size=3))
        v = np.cross(q, rng.normal(size=3))
        saved = step._state_in.copy()
        fa = ext(0.01 * k, 0.0, q, v)
        state_a = step._state_in.copy()
        step._state_in[:] = saved
        fb = slow(0.01 * k, 0.0, q, v)
        assert np.array_equal(fa, fb) and np.array_equal(state_a, step._state_in)
        assert not np.shares_memory(fa, step._step.memory)
    q = _unit(rng.normal(size=3))
    v = np.cross(q, rng.normal(size=3))
    # whatever the full path must decide, the extension hands back (None), touching nothing
    declined = [(1.0, 2.0, q, v), (np.nan, 0.0, q, v), (1.0, 0.0, q.astype(np.float32), v), (1.0, 0.0, list(q), v),
                (1.0, 0.0, q[:2], v), (1.0, 0.0, np.tile(q, (2, 1))[:, 0], v), (1.0, 0.0, q.reshape(3, 1), v),
                (1.0, 0.0, q.astype(">f8"), v), (1.0, 0.0, q), ("one", 0.0, q, v), (1.0, 0.0, 1.1 * q, v)]
    state = step._state_in.copy()
    for args in declined:
        assert ext(*args) is None, args
        assert np.array_equal(step._state_in, state)


def test_fast_call_falls_back_to_ctypes_with_a_warning(monkeypatch):
    monkeypatch.setattr(native, "_EXTENSION", [])
    monkeypatch.setattr(native.sysconfig, "get_paths", lambda: {"include": "/nonexistent"})
    with pytest.warns(RuntimeWarning, match="Python.h is not in /nonexistent"):
        assert native.extension() is None
    a = hs.Tracker(sr.FigureEight(), kp=4.0, kd=3.0, n=2, backend="c")
    b = hs.Tracker(sr.FigureEight(), kp=4.0, kd=3.0, n=2)
    q, v = np.array([0.0, 0.6, 0.8]), np.array([0.3, 0.0, 0.0])
    for t in (0.0, 0.1, 0.2):
        fa, fb = a(t, q, v), b(t, q, v)
        assert np.abs(fa - fb).max() <= TOL * max(1.0, np.abs(fb).max())
    assert not isinstance(a._native.fast, functools.partial)


def test_no_compiler_is_a_clear_error(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", "/nonexistent/cc")
    monkeypatch.setenv("HOMTRACK_CACHE_DIR", str(tmp_path))
    with pytest.raises(RuntimeError, match="no C compiler"):
        hs.Tracker(None, kp=1.0, kd=1.0, n=3, backend="c").warmup()
    with pytest.raises(ValueError, match="backend must be"):
        hs.Tracker(None, kp=1.0, kd=1.0, n=2, backend="cuda")


def test_export_command_writes_a_harness_that_builds_and_runs(tmp_path, capsys):
    from homtrack.cli import main

    assert main(["export", "--system", "so3", "--out", str(tmp_path / "so3")]) == 0
    written = sorted(p.name for p in (tmp_path / "so3").iterdir())
    assert written == ["Makefile", "homtrack_so3.c", "homtrack_so3.h", "test_homtrack_so3.c"]
    for extra in ([], ["FLOAT=1"]):
        run = subprocess.run(["make", "-s", "-C", str(tmp_path / "so3"), "check", *extra], capture_output=True, text=True)
        assert run.returncode == 0, run.stderr
        assert "status 0" in run.stdout
        subprocess.run(["make", "-s", "-C", str(tmp_path / "so3"), "clean"], check=True)
    # a spline through a waypoints file, exported beside the controller
    waypoints = tmp_path / "waypoints.json"
    waypoints.write_text('{"times": [0, 1, 2.5, 4], "points": [[0, 0, 1], [1, 0, 0], [0, 1, 0], [0, 0, -1]]}')
    assert main(["export", "--system", "sphere", "--waypoints", str(waypoints), "--out", str(tmp_path / "s2")]) == 0
    run = subprocess.run(["make", "-s", "-C", str(tmp_path / "s2"), "check"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    from homtrack.splines import SphereSpline

    sample = [ln.split()[1:] for ln in run.stdout.splitlines() if ln.startswith("sample")][0]
    want = np.concatenate([np.asarray(x) for x in SphereSpline([0, 1, 2.5, 4], [[0, 0, 1], [1, 0, 0], [0, 1, 0],
                                                                                [0, 0, -1]])(0.0)])
    np.testing.assert_allclose(np.array(sample, dtype=float), want, rtol=1e-12, atol=1e-12)
    assert main(["export", "--system", "so4", "--out", str(tmp_path / "x")]) == 2
    assert "--system must be one of" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
