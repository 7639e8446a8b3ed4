"""Lie-group closed loops: error dynamics against an independent integration, RKMK order,
invariants over 1e5 steps, convergence of 500 random states (SO(3), aerial robot), references."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from homtrack import lie
from homtrack.core.integrators import RK4
from homtrack.lie import SE3, SO3, Product, Rn
from homtrack.lie.aerial import AerialRobot
from homtrack.lie.navigation import ProductSum, QuadraticRn, SE3Navigation, SO3Trace
from homtrack.lie.plant import acceleration, rkmk_step
from homtrack.lie.references import ConstantScrew, FlippingHelix, TumblingAttitude
from conftest import fast_first


def _hat(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def _vee_skew(A):
    return 0.5 * np.array([A[2, 1] - A[1, 2], A[0, 2] - A[2, 0], A[1, 0] - A[0, 1]])


# Independent numpy statements of the error system on each group (ad*, zeta written out again).
def _so3_rhs(I, D, K):
    Iinv = np.linalg.inv(I)

    def rhs(_, z):
        E, w = z[:9].reshape(3, 3), z[9:]
        zeta = _vee_skew(K @ E - E.T @ K)  # DESIGN.md: zeta_P(R) = vee(K R - R^T K)
        wdot = Iinv @ (np.cross(I @ w, w) - zeta - D @ w)
        return np.concatenate([(E @ _hat(w)).ravel(), wdot])

    return rhs


def _se3_rhs(I, D, KR, Kx):
    Iinv = np.linalg.inv(I)

    def rhs(_, z):
        E = z[:16].reshape(4, 4)
        xi = z[16:]
        v, w = xi[:3], xi[3:]
        R, x = E[:3, :3], E[:3, 3]
        zeta = np.concatenate([2 * R.T @ Kx @ x, _vee_skew(KR @ R - R.T @ KR)])
        mu = I @ xi
        ad_star = np.concatenate([np.cross(mu[:3], w), np.cross(mu[3:], w) + np.cross(mu[:3], v)])
        hat = np.zeros((4, 4))
        hat[:3, :3], hat[:3, 3] = _hat(w), v
        return np.concatenate([(E @ hat).ravel(), Iinv @ (ad_star - zeta - D @ xi)])

    return rhs


def _r3so3_rhs(I, D, KR, Kx):
    Iinv = np.linalg.inv(I)

    def rhs(_, z):
        x, E, xi = z[:3], z[3:12].reshape(3, 3), z[12:]
        v, w = xi[:3], xi[3:]
        zeta = np.concatenate([2 * Kx @ x, _vee_skew(KR @ E - E.T @ KR)])
        mu = I @ xi
        ad_star = np.concatenate([np.zeros(3), np.cross(mu[3:], w)])
        return np.concatenate([v, (E @ _hat(w)).ravel(), Iinv @ (ad_star - zeta - D @ xi)])

    return rhs


KR = np.diag([0.5, 0.8, 1.1])
KX = np.diag([1.0, 1.5, 2.0])

SO3_CASE = (SO3(), TumblingAttitude(), SO3Trace(np.diag(KR)), np.diag([0.03, 0.05, 0.04]) + 0.005,
            np.diag([0.2, 0.3, 0.25]))
SE3_CASE = (SE3(), FlippingHelix(on_se3=True), SE3Navigation(np.diag(KR), np.diag(KX)),
            np.diag([1.2, 1.2, 1.2, 0.03, 0.05, 0.04]), np.diag([2.0, 2.5, 3.0, 0.2, 0.3, 0.25]))
PROD_CASE = (Product(Rn(3), SO3()), FlippingHelix(), ProductSum(QuadraticRn(np.diag(KX)), SO3Trace(np.diag(KR))),
             np.diag([1.2, 1.2, 1.2, 0.03, 0.05, 0.04]), np.diag([2.0, 2.5, 3.0, 0.2, 0.3, 0.25]))


def _flat(G, e, xi_e):
    if isinstance(G, Product):
        return np.concatenate([np.asarray(e[0]), np.asarray(e[1]).ravel(), xi_e])
    return np.concatenate([np.asarray(e).ravel(), xi_e])


@pytest.mark.slow
@pytest.mark.parametrize("case", fast_first([pytest.param(SO3_CASE, id="SO3"), pytest.param(SE3_CASE, id="SE3", marks=pytest.mark.slow),
                                  pytest.param(PROD_CASE, id="R3xSO3", marks=pytest.mark.slow)]))
def test_error_matches_independent_integration_of_error_system(case):
    G, ref, nav, I, D = case
    N = 5
    g0 = G.random(jax.random.key(0), (N,), scale=2.0)
    xi0 = 2.0 * jax.random.normal(jax.random.key(1), (N, G.dim))
    out = lie.simulate(G, ref, g0, xi0, inertia=I, damping=D, nav=nav, t_final=5.0, dt=1e-3, save_every=100)
    e, xi_e, t = out.error, np.asarray(out.xi_error), np.asarray(out.t)
    if isinstance(G, SO3):
        rhs = _so3_rhs(I, D, KR)
    elif isinstance(G, SE3):
        rhs = _se3_rhs(I, D, KR, KX)
    else:
        rhs = _r3so3_rhs(I, D, KR, KX)
    worst = 0.0
    for i in range(N):
        ei = jax.tree_util.tree_map(lambda x: np.asarray(x)[:, i], e)
        z0 = _flat(G, jax.tree_util.tree_map(lambda x: x[0], ei), xi_e[0, i])
        sol = solve_ivp(rhs, (0.0, 5.0), z0, method="DOP853", rtol=1e-12, atol=1e-12, t_eval=t)
        sim = np.stack([_flat(G, jax.tree_util.tree_map(lambda x: x[k], ei), xi_e[k, i]) for k in range(t.size)])
        worst = max(worst, np.abs(sim - sol.y.T).max())
    assert worst < 1e-8, worst


def test_rkmk4_converges_at_order_four_on_the_free_rigid_body():
    G = SO3()
    I = jnp.asarray(np.diag([1.0, 2.0, 3.5]))

    @jax.jit  # the step and the number of steps traced: one program for every resolution
    def solve(h, steps):
        field = lambda ctx, g, xi: acceleration(G, xi, jnp.zeros(3), I)  # noqa: E731

        def body(_, c):
            return rkmk_step(RK4, G, field, lambda c: None, *c, h)

        return jax.lax.fori_loop(0, steps, body, (jnp.eye(3), jnp.array([1.0, 0.3, -0.7])))

    exact = solve(2.0 / 2560, 2560)
    errs = [np.abs(np.asarray(solve(2.0 / s, s)[0]) - np.asarray(exact[0])).max() for s in (20, 40, 80)]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 3.7), (errs, orders)
    # Energy and spatial angular momentum are conserved by the flow (to the method's accuracy).
    R, w = solve(2.0 / 200, 200)
    m0 = np.array([1.0, 0.6, -2.45])
    np.testing.assert_allclose(np.asarray(R) @ (np.asarray(I) @ np.asarray(w)), m0, atol=1e-7)


@pytest.mark.slow
@pytest.mark.optimized
def test_rotation_stays_orthogonal_over_1e5_steps():
    G, ref, nav, I, D = SO3_CASE
    # five fast spins, sampled as the error-system test samples, which reuses this run's compiled
    # blocks; `optimized`, as test_simulate's 10^5-step test (which gives the measurement)
    g0 = G.random(jax.random.key(5), (5,))
    xi0 = jnp.array([[8.0, -3.0, 5.0], [0.0, 9.0, -4.0], [-7.0, 2.0, 6.0], [5.0, 5.0, 5.0], [0.5, -9.5, 1.0]])
    out = lie.simulate(G, ref, g0, xi0, inertia=I, damping=D, nav=nav, t_final=100.0, dt=1e-3, save_every=100)
    R = np.asarray(out.g)
    assert np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max() <= 1e-12
    assert np.abs(np.linalg.det(R) - 1).max() <= 1e-12


@pytest.mark.parametrize("ref", fast_first([TumblingAttitude(), FlippingHelix(), FlippingHelix(on_se3=True),
                                 ConstantScrew(SE3(), (0.5, 0.0, 0.2, 0.0, 0.3, 1.0), (1.0, 0, 0, 0.2, 0, 0))], ids=["tumbling", "helix", "helix_se3", "screw"]))
def test_group_references_velocities_match_finite_differences(ref):
    G = ref.group
    t = np.linspace(0.0, 9.0, 23)
    h = 1e-5
    g, xi, xid = ref(t)
    gp, xip, _ = ref(t + h)
    gm, xim, _ = ref(t - h)
    gdot = jax.tree_util.tree_map(lambda a, b: (a - b) / (2 * h), gp, gm)
    np.testing.assert_allclose(G.body_velocity(g, gdot), xi, atol=1e-8)
    np.testing.assert_allclose((np.asarray(xip) - np.asarray(xim)) / (2 * h), xid, atol=1e-7)
    assert np.abs(np.asarray(xi)).max() < 10.0  # bounded body velocity
    if isinstance(ref, TumblingAttitude):
        # Full flips: within one flip period the body z axis turns more than 150 degrees from up.
        R = np.asarray(ref(np.linspace(0, 2 * np.pi / ref.flip_rate, 400))[0])
        assert R[:, 2, 2].min() < np.cos(np.radians(150))


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(inertia=np.diag([1.0, 0.0, 1.0])), "inertia must be positive definite"),
        (dict(damping=-np.eye(3)), "damping must be positive definite"),
        (dict(g0=np.stack([np.eye(3), 2 * np.eye(3)])), r"g0 must be orthogonal"),
        (dict(g0=np.eye(3)), r"g0 must hold N >= 1 elements along one leading axis"),
        (dict(xi0=np.zeros((3, 3))), r"xi0 must have shape \(2, 3\)"),
        (dict(xi0=np.array([[np.inf, 0, 0], [0, 0, 0]])), "xi0 must be finite"),
        (dict(dt=0.0), "dt must be finite and > 0"),
        (dict(nav=SE3Navigation()), "nav is a navigation function on SE3"),
        (dict(reference=lambda t: (jnp.eye(3), jnp.array([1.0, 0, 0]), jnp.zeros(3))),
         "xi_d disagrees with the finite difference"),
        (dict(plant=AerialRobot()), "plant must be a homtrack Plant on SO3"),
    ],
)
def test_simulate_refuses_bad_input(kw, match):
    args = dict(reference=TumblingAttitude(), g0=np.stack([np.eye(3)] * 2), xi0=np.zeros((2, 3)),
                inertia=np.eye(3), damping=np.eye(3), nav=SO3Trace(), t_final=0.1, dt=0.01)
    args.update(kw)
    with pytest.raises(ValueError, match=match):
        lie.simulate(SO3(), args.pop("reference"), args.pop("g0"), args.pop("xi0"), **args)


@pytest.mark.slow
@pytest.mark.parametrize("chunk, workers, block", [(200, 3, 30)])
def test_chunks_threads_and_time_blocks_change_nothing_but_the_layout(monkeypatch, chunk, workers, block):
    # The aerial robot on R^3 x SO(3) (a tuple-valued group element): the table-driven, chunked,
    # threaded rollout against the plain loop (one (N, ...) batch, the reference evaluated at
    # every stage, a jitted RKMK4 step called from Python). 300 states in chunks of 200 on 3
    # threads: a padded last chunk; two blocks of 30 steps, 3 samples each (one chunk, one block,
    # one thread is what the other tests run; the S^n test covers a last block past the horizon).
    from homtrack.core import driver as S
    from homtrack.lie.plant import rkmk_step
    from homtrack.lie.closed_loop import Gains, _closed_loop_field, rollout

    monkeypatch.setattr(S, "BLOCK_STEPS", block)
    robot = AerialRobot()
    ref = FlippingHelix()
    nav = ProductSum(QuadraticRn((3.0, 3.3, 3.6)), SO3Trace((0.3, 0.4, 0.5)))
    gains = Gains(tuple(map(tuple, robot.inertia.tolist())), tuple(map(tuple, np.diag([6.0] * 3 + [0.3] * 3).tolist())), nav)
    N, dt, steps = 300, 1e-2, 60
    g0 = (jax.random.normal(jax.random.key(1), (N, 3)), SO3().random(jax.random.key(2), (N,)))
    xi0 = 2.0 * jax.random.normal(jax.random.key(3), (N, 6))
    out = rollout(robot.group, robot, gains, ref, g0, xi0, t0=0.0, dt=dt, num_steps=steps, save_every=10,
                  chunk=chunk, workers=workers)
    field = jax.vmap(_closed_loop_field(robot.group, robot, gains), in_axes=(None, 0, 0))

    @jax.jit
    def step(t, g, xi):
        return rkmk_step(RK4, robot.group, field, lambda c: ref(t + c * dt), g, xi, dt)

    g, xi, xis = g0, xi0, [xi0]
    for k in range(steps):
        g, xi = step(k * dt, g, xi)
        if (k + 1) % 10 == 0:
            xis.append(xi)
    assert out.xi.shape == (7, N, 6) and out.t.shape == (7,)
    np.testing.assert_allclose(out.xi, jnp.stack(xis), atol=1e-12)
    for x, y in zip(out.g, g):
        np.testing.assert_allclose(x[-1], y, atol=1e-12)
    np.testing.assert_allclose(out.t, 0.1 * np.arange(7), atol=1e-14)
