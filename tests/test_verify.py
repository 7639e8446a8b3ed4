"""The verification study: each baseline realises the closed loop its paper claims (checked by
autodiff along the closed-loop vector field), the Monte-Carlo engine's statistics, and the
comparison itself: the paper's controller converges from every sampled state (N = 10^4 on S^2,
SO(3) and the aerial robot) while the documented failures of the baselines are reproduced."""

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import binomtest

from homtrack import study as V
from homtrack.core.so import hat, vee
from homtrack.lie.references import TumblingAttitude
from homtrack.sphere.references import FigureEight
from homtrack.study import baselines as B
from conftest import fast_first

KP, KD, M = 8.0, 6.0, 1.3


def _sphere_state(rng):
    q = rng.standard_normal(3)
    q /= np.linalg.norm(q)
    return jnp.asarray(q), jnp.asarray(np.cross(q, rng.standard_normal(3)))


def _sphere_rate(controller, error, q, qdot, t):
    """d/dt of ``error(q, qdot, t)`` along the closed loop of ``controller`` on S^2."""
    ref = FigureEight()
    f = controller(q, qdot, ref(t), KP, KD, M)
    qddot = -(qdot @ qdot) * q + (f - (q @ f) * q) / M
    return jax.jvp(lambda a, b, s: error(a, b, s), (q, qdot, t), (qdot, qddot, jnp.ones(())))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bullo_lewis_velocity_error_obeys_its_pd_dynamics(seed):
    rng = np.random.default_rng(seed)
    q, qdot = _sphere_state(rng)
    ref = FigureEight()

    def v_e(a, b, s):
        q_d, qd_dot, _ = ref(s)
        return b - B.sphere_transport(a, q_d, qd_dot)

    t = jnp.asarray(rng.uniform(0, 5))
    ve, ve_dot = _sphere_rate(B.bullo_lewis_sphere, v_e, q, qdot, t)
    q_d = ref(t)[0]
    P = jnp.eye(3) - jnp.outer(q, q)
    # D v_e / dt = -(kp/m) grad Psi - (kd/m) v_e, with grad Psi = -(I - q q^T) q_d.
    np.testing.assert_allclose(P @ ve_dot, (KP * P @ q_d - KD * ve) / M, atol=1e-10)
    # The transport is an isometry T_{q_d} -> T_q (compatibility with Psi is what makes it a PD).
    np.testing.assert_allclose(jnp.linalg.norm(B.sphere_transport(q, q_d, ref(t)[1])), jnp.linalg.norm(ref(t)[1]), rtol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lee_sphere_angular_velocity_error_obeys_its_pd_dynamics(seed):
    rng = np.random.default_rng(seed)
    q, qdot = _sphere_state(rng)
    ref = FigureEight()

    def e_w(a, b, s):
        q_d, qd_dot, _ = ref(s)
        A = hat(a)
        return jnp.cross(a, b) + A @ A @ jnp.cross(q_d, qd_dot)

    t = jnp.asarray(rng.uniform(0, 5))
    ew, ew_dot = _sphere_rate(B.lee_sphere, e_w, q, qdot, t)
    e_q = jnp.cross(ref(t)[0], q)
    P = jnp.eye(3) - jnp.outer(q, q)
    np.testing.assert_allclose(P @ ew_dot, -(KP * e_q + KD * ew) / M, atol=1e-10)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_spherical_angles_is_a_linear_pd_in_its_chart(seed):
    rng = np.random.default_rng(seed)
    q, qdot = _sphere_state(rng)
    ref = FigureEight()
    t = jnp.asarray(rng.uniform(0, 5))

    def coords(a, b, s):
        (u, u_dot), (ud, ud_dot) = B._spherical_chart(a, b), B._spherical_chart(*ref(s)[:2])
        return jnp.concatenate([u - ud, u_dot - ud_dot])

    z, z_dot = _sphere_rate(B.spherical_angles, coords, q, qdot, t)
    du = z[:2].at[1].set(B._wrap(z[1]))
    np.testing.assert_allclose(z_dot[:2], z[2:], atol=1e-10)
    np.testing.assert_allclose(z_dot[2:], -(KP * du + KD * z[2:]) / M, atol=1e-8)


def _so3_rate(controller, error, R, W, t):
    ref = TumblingAttitude()
    J = jnp.asarray(np.diag([0.03, 0.05, 0.04]) + 0.004)
    tau = controller(R, W, ref(t), J)
    W_dot = jnp.linalg.solve(J, jnp.cross(J @ W, W) + tau)
    return J, ref, jax.jvp(error, (R, W, t), (R @ hat(W), W_dot, jnp.ones(())))


@pytest.mark.parametrize("seed", [0, 1])
def test_lee_so3_error_dynamics_are_the_papers_pd(seed):
    from scipy.spatial.transform import Rotation

    R = jnp.asarray(Rotation.random(random_state=seed).as_matrix())
    W = jnp.asarray(np.random.default_rng(seed).standard_normal(3))
    kR, kW = 1.7, 0.4

    def e_W(R_, W_, s):
        R_d, W_d, _ = TumblingAttitude()(s)
        return W_ - R_.T @ R_d @ W_d

    J, ref, (eW, eW_dot) = _so3_rate(lambda R_, W_, r, J: B.lee_so3(R_, W_, r, J, kR, kW), e_W, R, W, jnp.asarray(0.7))
    E = ref(0.7)[0].T @ R
    np.testing.assert_allclose(J @ eW_dot, -kR * 0.5 * vee(E - E.T) - kW * eW, atol=1e-10)


@pytest.mark.parametrize("seed", [0, 1])
def test_maithripala_right_error_dynamics_are_dissipative_pd(seed):
    from scipy.spatial.transform import Rotation

    R = jnp.asarray(Rotation.random(random_state=seed).as_matrix())
    W = jnp.asarray(np.random.default_rng(seed).standard_normal(3))
    K, D = jnp.diag(jnp.array([1.0, 1.5, 2.0])), jnp.diag(jnp.array([0.3, 0.4, 0.5]))

    def eta(R_, W_, s):
        R_d, W_d, _ = TumblingAttitude()(s)
        return R_ @ (W_d - W_)

    J, ref, (e, e_dot) = _so3_rate(lambda R_, W_, r, J: B.maithripala_so3(R_, W_, r, J, K, D), eta, R, W, jnp.asarray(1.1))
    E = ref(1.1)[0] @ R.T
    np.testing.assert_allclose(e_dot, -2.0 * vee(K @ E) - D @ e, atol=1e-10)


def test_clopper_pearson_is_the_exact_interval():
    for k, n in [(0, 10), (10, 10), (7, 20), (9990, 10000)]:
        ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
        np.testing.assert_allclose(V.clopper_pearson(k, n), (ci.low, ci.high), rtol=1e-10, atol=1e-14)
    # All n successes: the lower bound solves p^n = 0.025.
    np.testing.assert_allclose(V.clopper_pearson(10_000, 10_000)[0], 0.025 ** (1 / 10_000), rtol=1e-12)
    with pytest.raises(ValueError, match="k <= n"):
        V.clopper_pearson(11, 10)


def test_settings_and_study_refuse_bad_input():
    with pytest.raises(ValueError, match="t_final must be an integer multiple of dt"):
        V.Settings(t_final=1.0, dt=0.3)
    with pytest.raises(ValueError, match="dt must be finite and > 0"):
        V.Settings(dt=-1.0)
    with pytest.raises(ValueError, match="system must be one of"):
        V.study("torus", num=4)
    with pytest.raises(ValueError, match="controllers must be among"):
        V.study("sphere", controllers=("pid",), num=4)


def _cell(system, controller, state, settings):
    m = V.run_cell(system, controller, settings, state, progress=False)
    return m, V.classify(m, settings)


@pytest.mark.slow
def test_the_decay_rate_of_an_underdamped_linearisation_is_its_real_part():
    """kd x 0.75 on S^2: roots of s^2 + 4.5 s + 8 are -2.25 +- 1.71i. The modal norm falls as
    exp(-2.25 t) exactly on that mode; hypot(|e|, |e_dot|) oscillated and read 2.68."""
    system, settings = V.SphereSystem(kd=4.5), V.Settings(t_final=15.0, dt=1e-2)  # kd is traced: the 10^4-state test's program
    assert system.rate_form == pytest.approx((4.5, 8.0))
    m, outcome = _cell(system, "homtrack", system.sample(jax.random.key(4), 256, 1.0), settings)
    assert (outcome == 0).all()
    assert abs(np.nanmedian(V.decay_rate(m, settings)) - 2.25) < 0.05 * 2.25


@pytest.mark.slow
@pytest.mark.optimized
def test_s2_paper_converges_from_all_10k_states_and_the_baselines_failures_are_reproduced():
    system, settings = V.SphereSystem(), V.Settings(t_final=15.0, dt=1e-2)
    state = system.sample(jax.random.key(3), 10_000, 10.0)
    m, outcome = _cell(system, "homtrack", state, settings)
    assert (outcome == 0).all(), V.summarise(m, settings)["counts"]
    # The decay rate matches the linearised error system (roots of m s^2 + kd s + kp: -2, -4).
    assert abs(np.nanmedian(V.decay_rate(m, settings)) - 2.0) < 0.05
    # On the first 4000 of the same states: Bullo-Lewis blows up on passages near the moving
    # antipode, where its transport is singular (about 0.25% at this speed), spherical
    # coordinates near a pole (about a quarter).
    first = jax.tree_util.tree_map(lambda a: a[:4000], state)
    _, bl = _cell(system, "bullo_lewis", first, settings)
    assert (bl >= 2).sum() >= 3  # blown up: run off (diverged) or non-finite
    _, sph = _cell(system, "spherical_angles", first, settings)
    assert (sph >= 2).sum() >= 400


@pytest.mark.slow
@pytest.mark.optimized
def test_s2_antipodal_trajectory_is_invariant_for_every_smooth_controller_and_unstable():
    """The documented failure of Lee's S^2 controller (its certificate needs Psi(0) < 2): the
    antipode q = -q_d(t) is an invariant trajectory. It is an (unstable) equilibrium of the paper's
    error system too - no continuous controller on S^2 avoids one - and both leave it when perturbed."""
    system = V.SphereSystem()
    q_d, qd_dot, _ = system.reference(jnp.asarray(0.0))
    exact = (-q_d[None], -qd_dot[None])
    # Unstable (rate (-kd + sqrt(kd^2 + 4 m kp)) / 2m = 1.12 1/s): round-off grows, by 2e7 over
    # 15 s, while |q + q_d| = d leaves 2 - d^2 / 4 of the error (d = 2e-3 is still within 1e-6).
    # The horizon of the 10^4-state test for homtrack and Bullo-Lewis (their compiled rollouts),
    # 5 s for Lee's (at 15 s Lee's round-off had reached 5.3e-7 of the 1e-6).
    settings = V.Settings(t_final=15.0, dt=1e-2)
    for c, horizon in (("lee", V.Settings(t_final=5.0, dt=1e-2)), ("homtrack", settings)):
        m, _ = _cell(system, c, exact, horizon)
        np.testing.assert_allclose(m["final_error"], 2.0, atol=1e-6)  # still at the antipode
    _, bl = _cell(system, "bullo_lewis", exact, settings)
    assert (bl == 3).all()  # the transport is undefined there
    # Pushed off by 1e-2 (the error still 2 - 2.5e-5), both converge within that horizon: the
    # slowest of the 16 in 13.9 s, to 6e-8 (a push of 1e-4 needs about 30 s, whose rollouts and
    # tables would compile programs of their own).
    pert = jnp.asarray(np.random.default_rng(0).standard_normal((16, 3)))
    q0 = -q_d + 1e-2 * (pert - (pert @ q_d)[:, None] * q_d)
    q0 = q0 / jnp.linalg.norm(q0, axis=-1, keepdims=True)
    qd0 = -qd_dot - jnp.sum(-qd_dot * q0, -1, keepdims=True) * q0
    for c in ("lee", "homtrack"):
        assert (_cell(system, c, (q0, qd0), settings)[1] == 0).all()


# The 10^4-state runs are `optimized` (runtime-bound); the baselines' runs on a few hundred of the
# same states are compiled at the suite's low level in tests of their own, where compilation is
# most of the cost (measured: the three SO(3) baselines 14.6 s against 20.0 s at XLA's default).
@pytest.mark.slow
@pytest.mark.optimized
def test_so3_paper_converges_from_all_10k_states():
    system, settings = V.GroupSystem(), V.Settings(t_final=12.0, dt=1e-2)
    state = system.sample(jax.random.key(5), 10_000, 10.0)
    m, outcome = _cell(system, "homtrack", state, settings)
    assert (outcome == 0).all(), V.summarise(m, settings)["counts"]
    predicted = -np.max(system.linearised_eigenvalues().real)
    assert abs(np.nanmedian(V.decay_rate(m, settings)) - predicted) < 0.15 * predicted


@pytest.mark.slow
def test_so3_euler_angles_fail_at_gimbal_lock_where_the_geometric_baselines_converge():
    # On the first 512 of the 10^4-state test's states Euler angles blow up at gimbal lock;
    # Lee-Leok-McClamroch and the Maithripala-style design converge (no failure of theirs found
    # in 10^5 either).
    system, settings = V.GroupSystem(), V.Settings(t_final=12.0, dt=1e-2, chunk=512)
    small = jax.tree_util.tree_map(lambda a: a[:512], system.sample(jax.random.key(5), 10_000, 10.0))
    _, euler = _cell(system, "euler_angles", small, settings)
    assert (euler >= 2).sum() >= 50  # run off at gimbal lock, then overflowed
    for c in ("lee", "maithripala"):
        assert (_cell(system, c, small, settings)[1] == 0).all()


@pytest.mark.slow
@pytest.mark.optimized
def test_aerial_paper_converges_from_all_10k_states():
    system, settings = V.SYSTEMS["aerial"](), V.Settings(t_final=12.0, dt=1e-2)
    state = system.sample(jax.random.key(7), 10_000, 3.0)
    m, outcome = _cell(system, "homtrack", state, settings)
    assert (outcome == 0).all(), V.summarise(m, settings)["counts"]
    # Large position offsets and spins: not a local result.
    assert np.median(m["initial_error"]) > 2.0


@pytest.mark.slow
def test_aerial_baselines_converge_from_the_first_256_of_the_10k_states():
    system, settings = V.SYSTEMS["aerial"](), V.Settings(t_final=12.0, dt=1e-2, chunk=256)
    small = jax.tree_util.tree_map(lambda a: a[:256], system.sample(jax.random.key(7), 10_000, 3.0))
    for c in ("lee", "maithripala"):  # same position part, the baselines' attitude parts
        assert (_cell(system, c, small, settings)[1] == 0).all()


@pytest.mark.slow
@pytest.mark.optimized
def test_study_report_and_replay(tmp_path):
    from homtrack.cli import main

    # The settings of the 10^4-state S^2 test: with chunks padded to a fixed size, the study and its
    # replay reuse that test's compilations.
    settings = V.Settings(t_final=15.0, dt=1e-2)
    result = V.study("sphere", controllers=("homtrack", "spherical_angles"), speeds=(20.0,), num=64, seed=1,
                     settings=settings, out=str(tmp_path), progress=False)
    cell = result["cells"]["spherical_angles@20"]
    assert cell["counts"]["nan"] > 0 and result["cells"]["homtrack@20"]["fraction_converged"] == 1.0
    report = (tmp_path / "report.md").read_text()
    assert "| spherical_angles | 20 |" in report and "verify_sphere_basins.png" in report
    assert (tmp_path / "verify_sphere_outcomes.png").stat().st_size > 1000
    # The saved worst states replay to the same outcome; the paper's controller converges from them.
    again = V.replay(str(tmp_path / cell["replay"]))
    assert "converged" not in again["spherical_angles"]["outcomes"] and len(cell["worst_indices"]) > 0
    assert set(again["homtrack"]["outcomes"]) == {"converged"}
    assert main(["verify", "--replay", str(tmp_path / cell["replay"])]) == 0
    # ... and exits 1 where the paper's controller fails: the antipode of the reference is an
    # invariant (unstable) trajectory, which round-off leaves too slowly for the horizon.
    q_d, qd_dot, _ = V.SphereSystem().reference(jnp.asarray(0.0))
    antipode = {"system": "sphere", "controller": "homtrack", "settings": dataclasses.asdict(settings),
                "states": {"g": [(-np.asarray(q_d)).tolist()], "xi": [(-np.asarray(qd_dot)).tolist()]}}
    (tmp_path / "antipode.json").write_text(json.dumps(antipode))
    assert main(["verify", "--replay", str(tmp_path / "antipode.json")]) == 1


def _gyroscopic_eigenvalues(system):
    """The spinning satellite's bearing without the cancellation, linearised at rest by hand:
    J1 a'' = -kp a - kd a' + J3 s S a' with S the quarter turn of the tangent plane."""
    S = np.array([[0.0, -1.0], [1.0, 0.0]])
    A = np.block([[np.zeros((2, 2)), np.eye(2)],
                  [-system.kp / system.J1 * np.eye(2), (-system.kd * np.eye(2) + system.J3 * system.spin * S) / system.J1]])
    return np.linalg.eigvals(A)


@pytest.mark.parametrize("name", fast_first(["sphere", "so3", "aerial", "satellite", "satellite_spin", "general:spherical_pendulum"]))
def test_every_baseline_has_the_papers_linearisation_at_the_reference(name):
    """The fair comparison: each controller's closed loop, linearised at the reference at rest,
    has the eigenvalues of the paper's error system (analytic, from the gains), and the
    forward-mode Jacobian is the central finite difference of the closed loop. The one
    exception is by design: the spinning satellite without Remark 1's cancellation, whose
    gyroscopic coupling the hand linearisation gives."""
    system = V.SYSTEMS[name]()
    for c in system.controllers:
        analytic = np.asarray(_gyroscopic_eigenvalues(system) if (name, c) == ("satellite_spin", "homtrack_uncancelled")
                              else system.linearised_eigenvalues())
        if name == "general:spherical_pendulum":  # Remark 1 makes it the unit S^2: s^2 + kd s + kp
            # (linearised_eigenvalues differentiates the error system, the closed loop's below the
            # actual pendulum through Remark 1's transformation: both must give these roots)
            analytic = np.roots([1.0, 4.0, 6.0])
            by_imag = lambda e: e[np.argsort(e.imag, kind="stable")]  # noqa: E731  (the real parts tie)
            np.testing.assert_allclose(by_imag(system.linearised_eigenvalues()), by_imag(np.tile(analytic, 2)),
                                       atol=1e-9)
        field, d = system.closed_loop_field(c)
        A = system.closed_loop_matrix(c)
        h = 1e-6
        fd = np.stack([(field(h * e) - field(-h * e)) / (2 * h) for e in jnp.eye(2 * d)], -1)
        np.testing.assert_allclose(A, fd, atol=1e-6 * max(1.0, np.abs(A).max()))
        eig = system.controller_eigenvalues(c)
        want = np.tile(analytic, eig.size // analytic.size)  # S^2: each root once per tangent direction
        want = want[np.lexsort((want.imag, want.real))]
        np.testing.assert_allclose(eig, want, atol=1e-9 * np.abs(want).max(), err_msg=c)


def test_lee_with_the_weighted_error_is_corollary_2_but_the_gyroscopic_term():
    """With G = 2K, kR = 1, kW = D, Lee's torque is Corollary 2's minus (J xi_e) x xi_e, along a
    moving reference and far from it (uniform attitudes)."""
    from homtrack.lie.control import errors as group_errors
    from homtrack.lie.control import tracking_torque

    system = V.GroupSystem()
    group, nav = system.group, system.nav
    J = jnp.diag(jnp.asarray(system.J))
    K, D = jnp.diag(jnp.asarray(system.K)), jnp.diag(jnp.asarray(system.D))
    R = group.random(jax.random.key(11), (64,))
    W = 2.0 * jax.random.normal(jax.random.key(12), (64, 3))
    ts = jnp.linspace(0.0, 5.0, 64)
    refs = jax.vmap(system.reference)(ts)

    def both(R_, W_, ref):
        lee = B.lee_so3(R_, W_, ref, J, 1.0, D, G=2.0 * K)
        paper = tracking_torque(group, R_, W_, *ref, J, D, nav)
        _, xi_e = group_errors(group, R_, W_, ref[0], ref[1])
        return lee, paper - jnp.cross(J @ xi_e, xi_e)

    lee, expected = jax.vmap(both)(R, W, refs)
    np.testing.assert_allclose(lee, expected, atol=1e-12 * float(np.abs(expected).max()))


@pytest.mark.slow
def test_the_satellite_study_measures_the_full_bodys_bearing():
    """The study's satellite rollout is :func:`homtrack.satellite.simulate`'s (same full body, same
    RKMK4 steps): the bearing errors at the horizon agree; with spin, the uncancelled law does not
    converge and the paper's (with Remark 1) does."""
    import homtrack.satellite as sat

    system = V.SYSTEMS["satellite_spin"]()
    settings = V.Settings(t_final=6.0, dt=1e-2, chunk=16)
    R0, Om0 = system.sample(jax.random.key(13), 16, 1.0)
    for c, cancel in (("homtrack", True), ("homtrack_uncancelled", False)):
        m = V.run_cell(system, c, settings, (R0, Om0), progress=False)
        out = sat.simulate(system.reference, R0, Om0, J1=system.J1, J3=system.J3, kp=system.kp, kd=system.kd,
                           t_final=6.0, dt=1e-2, save_every=600, spin_compensation=cancel)
        np.testing.assert_allclose(m["final_error"], np.asarray(out.position_error[-1]), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(m["final_velocity_error"], np.asarray(out.velocity_error[-1]), rtol=1e-9, atol=1e-12)
    long = V.Settings(t_final=20.0, dt=1e-2, chunk=16)
    paper = V.summarise(V.run_cell(system, "homtrack", long, (R0, Om0), progress=False), long)
    bare = V.summarise(V.run_cell(system, "homtrack_uncancelled", long, (R0, Om0), progress=False), long)
    assert paper["counts"]["converged"] == 16 and bare["counts"]["converged"] == 0


@pytest.mark.slow
@pytest.mark.parametrize("problem", ["stiefel", "double_pendulum"])
def test_the_general_study_is_general_simulate(problem):
    """The study's rollout on a user-defined space (V_2(R^4); S^2 x S^2 under gravity through
    Remark 1) is :func:`homtrack.general.simulate`'s: the same errors at the horizon."""
    from homtrack.general import simulate

    system = V.SYSTEMS[f"general:{problem}"]()
    settings = V.Settings(t_final=2.0, dt=2e-2, chunk=8)
    q0, qd0 = system.sample(jax.random.key(14), 8, 1.0)
    m = V.run_cell(system, "homtrack", settings, (q0, qd0), progress=False)
    spec = system.spec
    out = simulate(spec.space, spec.design, spec.reference, q0, qd0, t_final=2.0, dt=2e-2, save_every=100,
                   actual=spec.actual)
    err = np.linalg.norm(np.asarray(out.q[-1]) - np.asarray(out.q_d[-1]), axis=-1)
    verr = np.linalg.norm(np.asarray(out.qdot[-1]) - np.asarray(out.qd_dot[-1]), axis=-1)
    np.testing.assert_allclose(m["final_error"], err, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(m["final_velocity_error"], verr, rtol=1e-9, atol=1e-12)
    assert m["initial_error"].max() > 0.5  # the states start far from the reference


def test_a_tiny_gain_sweep_writes_its_tables_and_figures_and_each_point_is_that_gains_study(tmp_path):
    """The grid, report and figure layers in the fast tier: a 1 x 2 sweep of 8 states over 12
    steps, and the study at one of its points, which must be the sweep's cell exactly."""
    settings = V.Settings(t_final=0.6, dt=0.05, chunk=8)
    sweep = V.sweep_gains("sphere", (8.0,), (2.0, 6.0), controllers=("homtrack",), num=8, seed=1, settings=settings,
                          progress=False, out=str(tmp_path / "sweep"))
    one = V.study("sphere", controllers=("homtrack",), speeds=(1.0,), num=8, seed=1, settings=settings,
                  progress=False, gains=(8.0, 6.0), out=str(tmp_path / "study"))
    cell, swept = one["cells"]["homtrack@1"], sweep["studies"][1]["cells"]["homtrack@1"]
    for key in ("ultimate_error", "ultimate_velocity_error", "peak_effort", "counts", "fraction_settled"):
        assert swept[key] == cell[key], key
    # the two damping gains give different rollouts
    assert sweep["studies"][0]["cells"]["homtrack@1"]["ultimate_error"] != cell["ultimate_error"]
    # report.json, report.md and metrics.npz say the same
    report = json.loads((tmp_path / "study" / "report.json").read_text())
    metrics = np.load(tmp_path / "study" / "metrics.npz")
    np.testing.assert_allclose(report["cells"]["homtrack@1"]["ultimate_error"]["max"],
                               metrics["homtrack@1/ultimate_error"].max(), rtol=1e-12)
    assert "| homtrack | 1 | 0/8 (0.000%)" in (tmp_path / "study" / "report.md").read_text()  # 0.6 s: none yet
    assert "| 8 | " in (tmp_path / "sweep" / "sweep.md").read_text()
    # report.json names its figures next to itself (the folder may be written elsewhere and moved)
    for png in [sweep["figure"], *(tmp_path / "study" / name for name in report["figures"].values())]:
        assert Path(png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_failure_only_at_the_coarse_step_is_the_integrators_not_the_controllers(tmp_path):
    """Bullo & Lewis on S^2 at speed 10, seed 0: state 512 diverges under RK4 at dt = 1e-2 and
    converges at dt / 4 (a fast transient, not the transport map's singularity). The study counts
    it at dt, reruns it, and does not count it as the controller's failure; the spherical-angles
    chart's NaN failures (its poles) persist at dt / 16 and stay counted."""
    settings = V.Settings(t_final=15.0, dt=1e-2, chunk=128)
    kwargs = dict(controllers=("bullo_lewis", "spherical_angles"), speeds=(10.0,), num=520, seed=0,
                  settings=settings, progress=False)
    coarse = V.study("sphere", confirm=(), **kwargs)
    confirmed = V.study("sphere", out=str(tmp_path), **kwargs)
    at_dt = coarse["cells"]["bullo_lewis@10"]
    assert at_dt["counts"]["diverged"] >= 1 and 512 in at_dt["worst_indices"]
    cell = confirmed["cells"]["bullo_lewis@10"]
    assert cell["counts_at_dt"] == at_dt["counts"]
    assert cell["counts"]["converged"] == 520 and cell["fraction_converged"] == 1.0
    assert cell["confirmed_at"] == [2.5e-3, 6.25e-4]
    refined = np.load(tmp_path / "metrics.npz")["bullo_lewis@10/refined"]
    # only the states that failed at dt were rerun, and state 512 needed no more than dt / 4
    assert refined[512] == 4 and (refined > 1).sum() == 520 - at_dt["counts"]["converged"]
    chart = confirmed["cells"]["spherical_angles@10"]
    assert chart["counts"]["nan"] > 0 and chart["counts"]["nan"] == coarse["cells"]["spherical_angles@10"]["counts"]["nan"]
    assert chart["counts_at_dt"] == coarse["cells"]["spherical_angles@10"]["counts"]
    report = (tmp_path / "report.md").read_text()
    assert "| bullo_lewis | 10 | 520/520 (100.000%)" in report and "failed at dt)" in report
    assert "dt = 0.0025 s, then 0.000625 s" in report
    with pytest.raises(ValueError, match="confirm must be increasing integers >= 2"):
        V.study("sphere", confirm=(4, 4), **kwargs)
