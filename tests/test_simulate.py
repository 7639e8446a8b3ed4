"""Batch closed-loop simulation: the strongest test (error dynamics), invariants, convergence,
integrator order, decimation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import homtrack.sphere as hs
from homtrack.core.integrators import EULER, MIDPOINT, RK4, rk_step
from homtrack.sphere.references import FigureEight, Loxodrome, PoleToPole, SphereSweep
from conftest import fast_first


def _error_system(kp, kd, m):
    """m e'' = -m |e'|^2 e + kP (e_n - (e.e_n) e) - kD e', written out again in numpy."""

    def rhs(_, z):
        d = z.size // 2
        e, v = z[:d], z[d:]
        en = np.zeros(d)
        en[-1] = 1.0
        acc = -(v @ v) * e + (kp * (en - e[-1] * e) - kd * v) / m
        return np.concatenate([v, acc])

    return rhs


CASES = [
    (1, SphereSweep(n=1, omega=1.3)),
    (2, PoleToPole(omega=1.1)),
    (2, Loxodrome()),
    (3, SphereSweep(n=3)),
    (5, SphereSweep(n=5)),
]


@pytest.mark.parametrize("n, ref", fast_first(CASES, ids=[f"S{n}-{type(r).__name__}" for n, r in CASES], several=True))
def test_simulated_error_matches_independent_integration_of_error_system(n, ref):
    kp, kd, m = 3.0, 1.5, 0.8
    q0, qd0 = hs.random_states(jax.random.key(n), 6, n, speed_std=2.0)
    out = hs.simulate(ref, q0, qd0, kp=kp, kd=kd, mass=m, t_final=5.0, dt=1e-3, save_every=50)
    e, edot, t = np.asarray(out.error), np.asarray(out.error_velocity), np.asarray(out.t)
    for i in range(q0.shape[0]):
        sol = solve_ivp(
            _error_system(kp, kd, m), (0.0, 5.0), np.concatenate([e[0, i], edot[0, i]]),
            method="DOP853", rtol=1e-12, atol=1e-12, t_eval=t,
        )
        # Measured: ~5e-11 (dt = 1e-3); the issue asks for 1e-6, asserted tighter.
        np.testing.assert_allclose(e[:, i], sol.y[: n + 1].T, atol=1e-9)
        np.testing.assert_allclose(edot[:, i], sol.y[n + 1 :].T, atol=1e-9)


@pytest.mark.slow
@pytest.mark.optimized
def test_invariants_hold_to_round_off_over_1e5_steps():
    # The reference, chunk and sampling of the error-system test above, which reuses this run's
    # compiled blocks (1000 steps, a sample every 50). `optimized`: 10^5 steps are runtime-bound.
    ref = PoleToPole(omega=1.1)
    q0, qd0 = hs.random_states(jax.random.key(11), 6, 2, speed_std=4.0)
    out = hs.simulate(ref, q0, qd0, kp=2.0, kd=0.5, t_final=100.0, dt=1e-3, save_every=50)
    q, qd, Rd = np.asarray(out.q), np.asarray(out.qdot), np.asarray(out.Rd)
    assert out.t.shape == (2001,)
    assert np.abs(np.linalg.norm(q, axis=-1) - 1.0).max() <= 1e-12
    assert (np.abs(np.sum(q * qd, -1)) / (1 + np.linalg.norm(qd, axis=-1))).max() <= 1e-12
    assert np.abs(np.swapaxes(Rd, -1, -2) @ Rd - np.eye(3)).max() <= 1e-12
    assert np.abs(Rd[..., :, -1] - np.asarray(out.q_d)).max() <= 1e-12


@pytest.mark.slow
def test_1000_random_initial_states_converge_on_s3():
    # On S^2 the same claim is made by test_verify's 10^4-state study (the same Corollary 1 and
    # plant cores; this loop's layout is checked against the plain loop below).
    n, ref = 3, SphereSweep(n=3, omega=0.6)
    q0, qd0 = hs.random_states(jax.random.key(100 + n), 1000, n, speed_std=2.0)
    out = hs.simulate(ref, q0, qd0, kp=4.0, kd=4.0, t_final=20.0, dt=2e-3, save_every=500)
    assert np.asarray(out.position_error[-1]).max() < 1e-6
    assert np.asarray(out.velocity_error[-1]).max() < 1e-5
    assert np.all(np.isfinite(np.asarray(out.q)))


def _order(errors):
    return np.log2(np.asarray(errors[:-1]) / np.asarray(errors[1:]))


@pytest.mark.parametrize("tableau", [EULER, MIDPOINT, RK4], ids=["euler", "midpoint", "rk4"])
def test_rk_tableaux_converge_at_their_order(tableau):
    # y' = A(t) y with a time-dependent, non-commuting A: nothing special about the test ODE.
    def f(t, y):
        A = jnp.array([[0.0, 1.0 + 0.5 * jnp.sin(t)], [-1.0, -0.2 * t]])
        return A @ y

    @jax.jit  # the step and the number of steps traced: one program for every resolution
    def solve(h, steps):
        def body(k, y):
            return rk_step(tableau, f, lambda c: k * h + c * h, y, h)

        return jax.lax.fori_loop(0, steps, body, jnp.array([1.0, 0.0]))

    ref = solve_ivp(lambda t, y: np.asarray(f(t, y)), (0, 2.0), [1.0, 0.0], rtol=1e-13, atol=1e-13).y[:, -1]
    errs = [np.abs(np.asarray(solve(2.0 / s, s)) - ref).max() for s in (40, 80, 160)]
    assert np.all(np.abs(_order(errs) - tableau.order) < 0.25), _order(errs)


@pytest.mark.slow
def test_closed_loop_converges_at_order_four():
    ref = PoleToPole(omega=1.4)
    q0, qd0 = hs.random_states(jax.random.key(5), 4, 2, speed_std=3.0)
    runs = {dt: hs.simulate(ref, q0, qd0, kp=5.0, kd=1.0, t_final=2.0, dt=dt, save_every=int(round(2.0 / dt)))
            for dt in (0.04, 0.02, 0.01, 0.000625)}
    exact = np.asarray(runs[0.000625].q[-1])
    errs = [np.abs(np.asarray(runs[dt].q[-1]) - exact).max() for dt in (0.04, 0.02, 0.01)]
    assert np.all(_order(errs) > 3.6), (errs, _order(errs))


@pytest.mark.slow
def test_decimation_and_progress_chunks_do_not_change_the_result():
    ref = FigureEight()
    q0, qd0 = hs.random_states(jax.random.key(2), 5, 2, speed_std=2.0)
    full = hs.simulate(ref, q0, qd0, kp=2.0, kd=2.0, t_final=1.0, dt=1e-2)
    deci = hs.simulate(ref, q0, qd0, kp=2.0, kd=2.0, t_final=1.0, dt=1e-2, save_every=10, progress=True)
    assert full.q.shape == (101, 5, 3) and deci.q.shape == (11, 5, 3)
    np.testing.assert_allclose(deci.t, full.t[::10], atol=1e-14)
    for name in ("q", "qdot", "q_d", "qd_dot", "Rd", "Rd_dot"):
        np.testing.assert_allclose(getattr(deci, name), getattr(full, name)[::10], atol=1e-13)
    # The first sample is the initial state at t = 0.
    np.testing.assert_allclose(full.q[0], q0, atol=1e-15)
    np.testing.assert_allclose(full.qdot[0], qd0, atol=1e-15)
    assert float(full.t[0]) == 0.0


@pytest.mark.slow
def test_the_lift_advanced_alongside_matches_the_standalone_lift():
    ref = Loxodrome()
    q0, qd0 = hs.random_states(jax.random.key(8), 6, 2)  # the error-system test's chunk and blocks
    out = hs.simulate(ref, q0, qd0, kp=1.0, kd=1.0, t_final=10.0, dt=1e-3, save_every=50)
    lift = hs.horizontal_lift(ref, (0.0, 10.0), dt=1e-3)
    Rd, Rd_dot, _ = lift(np.asarray(out.t))
    np.testing.assert_allclose(out.Rd, Rd, atol=1e-10)
    np.testing.assert_allclose(out.Rd_dot, Rd_dot, atol=1e-9)


def _direct_rollout(ref, q0, qd0, R0, *, kp, kd, mass, dt, num_steps, save_every):
    """The closed loop written the plain way: all states as one (N, n+1) batch, the lift advanced
    per step by lift_stage_context, one jitted RK4 step called from a Python loop."""
    from homtrack.sphere import closed_loop as S
    from homtrack.sphere.space import project_state

    @jax.jit
    def step(t, Rd, q, qd):
        ctx = S.lift_stage_context(ref, Rd, t, dt)
        field = jax.vmap(lambda c, y: S._closed_loop_field(c, y, kp, kd, mass), in_axes=(None, 0))
        q, qd = project_state(*rk_step(RK4, field, ctx, (q, qd), dt))
        return ctx(1.0)[0], q, qd

    Rd, q, qd, saved = R0, q0, qd0, [q0]
    for k in range(num_steps):
        Rd, q, qd = step(k * dt, Rd, q, qd)
        if (k + 1) % save_every == 0:
            saved.append(q)
    return jnp.stack(saved), Rd


LAYOUT_KW = dict(kp=4.0, kd=3.0, mass=1.3, dt=1e-2, num_steps=40, save_every=4)


@pytest.fixture(scope="module")
def plain_loop():
    """37 states on S^2 and the plain loop's rollout of them (shared by every layout case)."""
    from homtrack.sphere.lift import default_initial

    ref = FigureEight()
    q0, qd0 = hs.random_states(jax.random.key(3), 37, n=2, speed_std=3.0)
    R0 = default_initial(ref(jnp.asarray(0.0))[0])
    return ref, q0, qd0, R0, _direct_rollout(ref, q0, qd0, R0, **LAYOUT_KW)


@pytest.mark.slow
@pytest.mark.parametrize("chunk, workers, block", fast_first([(1024, 1, 1024), (16, 1, 7), (16, 2, 7), (5, 2, 1024), (16, 3, 12)], several=True))
def test_chunks_threads_and_time_blocks_change_nothing_but_the_layout(monkeypatch, plain_loop, chunk, workers, block):
    # 37 states: the last chunk is padded; block 7 with save_every 4 gives one sample per block,
    # block 12 three samples per block: 10 samples run as four equal blocks, two samples dropped.
    from homtrack.core import driver
    from homtrack.sphere import closed_loop as S

    monkeypatch.setattr(driver, "BLOCK_STEPS", block)
    ref, q0, qd0, R0, (q_direct, Rd_end) = plain_loop
    out = S.rollout(ref, q0, qd0, R0, t0=0.0, chunk=chunk, workers=workers, **LAYOUT_KW)
    assert out.q.shape == (11, 37, 3) and out.t.shape == (11,)
    # the loop consumes (donates) its own chunks, never the caller's states
    assert not (q0.is_deleted() or qd0.is_deleted())
    np.testing.assert_array_equal(out.q[0], q0)
    np.testing.assert_array_equal(out.qdot[0], qd0)
    np.testing.assert_allclose(out.q, q_direct, atol=1e-13)
    np.testing.assert_allclose(out.Rd[-1], Rd_end, atol=1e-14)
    np.testing.assert_allclose(out.t, 0.04 * np.arange(11), atol=1e-14)
    np.testing.assert_allclose(out.q_d, ref(out.t)[0], atol=1e-14)


@pytest.mark.slow
def test_lift_table_holds_the_stage_contexts_of_the_stepwise_lift():
    from homtrack.sphere import closed_loop as S
    from homtrack.sphere.lift import default_initial

    ref = PoleToPole(omega=1.1)  # crosses both chart singularities' hemispheres
    R0 = default_initial(ref(jnp.asarray(0.0))[0])
    dt, steps = 0.05, 40
    table, R_end = S.lift_table(ref, R0, jnp.asarray(0.0), jnp.asarray(dt), steps)

    @jax.jit
    def stepwise(Rd, t):
        ctx = S.lift_stage_context(ref, Rd, t, jnp.asarray(dt))
        return [ctx(c) for c in (0.0, 0.5, 1.0)]

    Rd = R0
    for k in range(steps):
        ctxs = stepwise(Rd, jnp.asarray(k * dt))
        for i, ctx in enumerate(ctxs):
            for got, want in zip(table, ctx):
                np.testing.assert_allclose(got[k, i], want, atol=1e-13)
        Rd = ctxs[2][0]
    np.testing.assert_allclose(R_end, Rd, atol=1e-13)


@pytest.mark.slow
def test_float32_states_run_the_loop_in_float32_at_float32_accuracy():
    # The arithmetic follows the states' dtype; the lift is computed in float64 and rounded once.
    ref = FigureEight()
    q0, qd0 = hs.random_states(jax.random.key(4), 300, n=2, speed_std=2.0)
    kw = dict(kp=4.0, kd=4.0, t_final=10.0, dt=1e-2, save_every=100)
    f64 = hs.simulate(ref, q0, qd0, **kw)
    f32 = hs.simulate(ref, q0, qd0, dtype="float32", **kw)
    assert f32.q.dtype == f32.qdot.dtype == jnp.float32 and f64.q.dtype == jnp.float64
    q32 = np.asarray(f32.q, dtype=np.float64)
    assert np.abs(np.linalg.norm(q32, axis=-1) - 1).max() < 1e-6
    assert np.abs(np.sum(q32 * np.asarray(f32.qdot, dtype=np.float64), axis=-1)).max() < 1e-5
    gap = np.abs(q32 - np.asarray(f64.q)).max()
    assert 1e-8 < gap < 1e-5  # float32 rounding, visibly (measured 1.3e-6 over 10 s), but no more
    # The tracking error decays the same way in both (float64 reaches 1.1e-4 at 10 s here).
    e32, e64 = (np.asarray(r.position_error) for r in (f32, f64))
    assert np.abs(e32 - e64).max() < 1e-5
    assert e64[0].max() > 1.0 and e32[-1].max() < 2e-4


@pytest.mark.parametrize("num_samples, save_every", [(1, 1), (1024, 1), (1025, 1), (2500, 1), (10, 4), (7, 2000), (3000, 3)])
def test_blocks_are_equal_cover_the_horizon_and_waste_less_than_one_sample_each(num_samples, save_every):
    from homtrack.core.driver import BLOCK_STEPS, block_sizes

    num_blocks, m = block_sizes(num_samples, save_every)
    assert num_blocks * m >= num_samples > (num_blocks - 1) * m
    assert num_blocks * m - num_samples < num_blocks
    assert m * save_every <= max(BLOCK_STEPS, save_every)


@pytest.mark.slow
def test_a_horizon_that_is_not_a_multiple_of_the_block_compiles_one_block():
    # 2500 steps = three equal blocks of 834 (two steps past the horizon, dropped): one chunk
    # program and one table program, where unequal blocks (1024, 1024, 452) would compile two each.
    from homtrack.sphere import closed_loop as S
    from homtrack.sphere.lift import default_initial

    ref = FigureEight()
    q0, qd0 = hs.random_states(jax.random.key(5), 8, n=2)
    R0 = default_initial(ref(jnp.asarray(0.0))[0])
    S._run_chunk.clear_cache()
    S._table_block.clear_cache()
    out = S.rollout(ref, q0, qd0, R0, kp=4.0, kd=4.0, mass=1.0, t0=0.0, dt=1e-3, num_steps=2500, save_every=1)
    assert out.q.shape == (2501, 8, 3) and out.Rd.shape == (2501, 3, 3)
    np.testing.assert_allclose(out.t[-1], 2.5, atol=1e-12)
    np.testing.assert_allclose(out.q_d, ref(out.t)[0], atol=1e-12)
    assert S._run_chunk._cache_size() == 1 and S._table_block._cache_size() == 1


@pytest.mark.slow
def test_force_at_samples_is_the_checked_force_with_the_horizontal_lift():
    # The effort the demo plots: recomputed from saved states, equal to Corollary 1's force with
    # the independently integrated horizontal lift (the force does not depend on the fibre point).
    from homtrack.sphere.closed_loop import force_at_samples

    ref = PoleToPole(omega=1.2)
    q0, qd0 = hs.random_states(jax.random.key(8), 5, n=2, speed_std=1.0)
    out = hs.simulate(ref, q0, qd0, kp=4.0, kd=3.0, mass=1.5, t_final=2.0, dt=1e-2, save_every=20)
    F = np.asarray(force_at_samples(ref, out, 4.0, 3.0, 1.5))
    lift = hs.horizontal_lift(ref, (0.0, 2.0), dt=1e-2)
    for k in range(out.t.size):
        lifted = [np.broadcast_to(np.asarray(x), (5, 3, 3)) for x in lift(float(out.t[k]))]
        f = hs.tracking_force(np.asarray(out.q[k]), np.asarray(out.qdot[k]), *lifted, kp=4.0, kd=3.0, mass=1.5)
        np.testing.assert_allclose(F[k], f, atol=1e-10)


@pytest.mark.slow
def test_equal_references_reuse_the_compiled_loop_and_new_functions_do_not():
    from homtrack.sphere import closed_loop as S
    from homtrack.sphere.references import CurveFromPosition

    def position(t):
        return jnp.stack([jnp.cos(t), jnp.sin(t), 0.0 * t])

    q0, qd0 = hs.random_states(jax.random.key(9), 4, n=2)
    run = lambda ref: hs.simulate(ref, q0, qd0, kp=4.0, kd=4.0, t_final=0.1, dt=1e-2)  # noqa: E731
    run(FigureEight(omega=0.8))
    before = S._run_chunk._cache_size(), S._table_block._cache_size()
    run(FigureEight(omega=0.8))  # an equal frozen dataclass: the same compiled programs
    run(CurveFromPosition(position, n=2))
    mid = S._table_block._cache_size()
    run(CurveFromPosition(position, n=2))  # the same function wrapped again: equal, reused
    assert S._run_chunk._cache_size() == before[0]  # the chunk program does not see the reference
    assert S._table_block._cache_size() == mid == before[1] + 1
    run(CurveFromPosition(lambda t: position(t), n=2))  # a new function: a new reference
    assert S._table_block._cache_size() == mid + 1
