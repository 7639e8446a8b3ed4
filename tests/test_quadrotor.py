"""The quadrotor cascade: the flatness map, flying the flat outputs (hover, a flip), the inner
loop's exact S^2 error system, and recovery from uniformly random attitudes with rotor limits."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import homtrack.quadrotor as Q
from homtrack.core.so import hat
from homtrack.sphere import control as sphere_control
from homtrack.sphere.lift import default_initial, derivatives
from conftest import fast_first

QUAD = Q.hummingbird()
REFS = [Q.Hover(), Q.Circle(radius=1.5, rate=1.2, yaw_rate=0.7), Q.Loop()]


def _flat(ref, t):
    return Q.flat_state(QUAD, ref(jnp.asarray(t)))


def _fd(ref, key, t, h=1e-3):
    """Fourth-order central difference of the flat state's ``key`` at ``t`` (error O(h^4))."""
    f = lambda s: np.asarray(_flat(ref, s)[key])  # noqa: E731
    return (f(t - 2 * h) - 8 * f(t - h) + 8 * f(t + h) - f(t + 2 * h)) / (12 * h)


@pytest.mark.slow
@pytest.mark.parametrize("ref", fast_first(REFS[1:], ids=["circle", "loop"]))
def test_flatness_map_against_finite_differences_of_the_reference(ref):
    for t in (0.13, 0.9, 1.7):
        fs = _flat(ref, t)
        (x, v, a, j, s), psi = ref(jnp.asarray(t))
        # Newton: m (a + g e3) = f b3, and R e3 = b3 with R on SO(3)
        np.testing.assert_allclose(QUAD.mass * (a + QUAD.gravity * np.array([0, 0, 1.0])), fs["thrust"] * fs["b3"],
                                   atol=1e-12)
        np.testing.assert_allclose(fs["R"].T @ fs["R"], np.eye(3), atol=1e-13)
        np.testing.assert_allclose(fs["R"][:, 2], fs["b3"], atol=1e-14)
        # the heading: b1 in the plane of (cos psi, sin psi, 0) and b3
        heading = np.array([np.cos(psi[0]), np.sin(psi[0]), 0.0])
        assert abs(np.cross(fs["b3"], heading) @ fs["R"][:, 0]) < 1e-12
        # every derivative against finite differences of the map itself
        np.testing.assert_allclose(fs["b3_dot"], _fd(ref, "b3", t), atol=1e-8)
        np.testing.assert_allclose(fs["b3_ddot"], _fd(ref, "b3_dot", t), atol=1e-7)
        np.testing.assert_allclose(fs["R"] @ hat(fs["Omega"]), _fd(ref, "R", t), atol=1e-8)
        np.testing.assert_allclose(fs["Omega_dot"], _fd(ref, "Omega", t), atol=1e-7)
        J = np.asarray(QUAD.J)
        np.testing.assert_allclose(fs["torque"], J * fs["Omega_dot"] + np.cross(fs["Omega"], J * fs["Omega"]),
                                   atol=1e-12)


def test_the_flatness_map_of_hover_and_of_the_top_of_a_loop():
    fs = _flat(Q.Hover(heading=0.4), 0.0)
    np.testing.assert_allclose(fs["thrust"], QUAD.mass * QUAD.gravity, rtol=1e-14)
    np.testing.assert_allclose(fs["R"], np.asarray(jax.scipy.linalg.expm(hat(np.array([0, 0, 0.4])))), atol=1e-14)
    np.testing.assert_allclose(fs["Omega"], 0.0, atol=1e-14)
    loop = Q.Loop(radius=1.0, rate=4.0)
    top = _flat(loop, np.pi / 4.0)  # half a revolution: the top, centripetal 16 m/s^2 > g down
    np.testing.assert_allclose(top["b3"], [0, 0, -1.0], atol=1e-12)
    np.testing.assert_allclose(top["thrust"], QUAD.mass * (16.0 - QUAD.gravity), rtol=1e-12)
    # b3 = R_x(theta) e3 with theta = atan2(A sin(w t), A cos(w t) + g), A = r w^2: at the top
    # theta_dot = w A / (A - g), faster than the loop itself
    A = 16.0
    np.testing.assert_allclose(top["Omega"], [4.0 * A / (A - QUAD.gravity), 0, 0], atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("controller", fast_first(["homtrack", "lee"]))
@pytest.mark.parametrize("ref", fast_first(REFS, ids=["hover", "circle", "loop"]))
def test_both_controllers_fly_the_flat_outputs_exactly_including_a_flip(ref, controller):
    fs = _flat(ref, 0.0)
    (x, v, *_), _ = ref(jnp.asarray(0.0))
    out = Q.simulate(ref, x[None], v[None], fs["R"][None], fs["Omega"][None], controller=controller, t_final=2.0,
                     dt=2e-3, save_every=10)
    assert float(out.position_error.max()) < 1e-8
    assert float(out.attitude_error.max()) < 1e-6
    np.testing.assert_allclose(np.einsum("tnji,tnjk->tnik", out.R, out.R), np.broadcast_to(np.eye(3), out.R.shape),
                               atol=1e-12)
    if isinstance(ref, Q.Loop):  # upside down at the top, twice in 2 s
        assert float(out.R[:, 0, 2, 2].min()) < -0.98


def test_thrust_direction_force_is_corollary_1_with_the_horizontal_lift(rng):
    # The lift-free formula against homtrack.sphere's Corollary 1 with a lift through any R_d
    # over q_d (the formula reads only R_d e3, R_d R_d_dot^T and R_d R_d_ddot^T).
    for _ in range(20):
        qd = rng.standard_normal(3)
        qd /= np.linalg.norm(qd)
        qd_dot = np.cross(rng.standard_normal(3), qd)
        qd_ddot = rng.standard_normal(3)
        qd_ddot -= (qd_ddot @ qd + qd_dot @ qd_dot) * qd  # d^2/dt^2 |q_d|^2 = 0
        q = rng.standard_normal(3)
        q /= np.linalg.norm(q)
        qdot = np.cross(rng.standard_normal(3), q)
        Rd = np.asarray(default_initial(jnp.asarray(qd)))
        Rd_dot, Rd_ddot = derivatives(jnp.asarray(Rd), jnp.asarray(qd_dot), jnp.asarray(qd_ddot))
        ref_force = sphere_control.tracking_force(q, qdot, Rd, Rd_dot, Rd_ddot, 7.0, 3.0)
        force = Q.thrust_direction_force(q, qdot, qd, np.cross(qd, qd_dot), np.cross(qd, qd_ddot), 7.0, 3.0)
        np.testing.assert_allclose(force, ref_force, atol=1e-12)


def _flip_potential(c, kp, a):
    """The stiffened navigation function of thrust_direction_force, as a function of c = b3 . b3_c."""
    return kp * (1.0 - c + 0.25 * a * np.maximum(-c, 0.0) ** 4)


def test_flip_stiffness_is_minus_the_gradient_of_a_navigation_function_equal_to_corollary_1s_ahead(rng):
    # With no damping and no feedforward (b3_dot = w_c = w_c_dot = 0) the force is the potential's
    # alone: minus its gradient on S^2, checked by central differences along tangent directions.
    # It is Corollary 1's exactly wherever b3 . b3_c >= 0, and stiffer beyond.
    kp, a, h = 7.0, 3.0, 1e-5
    zero = np.zeros(3)
    cs = []
    for _ in range(40):
        q, qd = (v / np.linalg.norm(v) for v in rng.standard_normal((2, 3)))
        force = np.asarray(Q.thrust_direction_force(q, zero, qd, zero, zero, kp, 0.0, a))
        v = np.cross(q, rng.standard_normal(3))
        v /= np.linalg.norm(v)
        P = [_flip_potential((np.cos(t) * q + np.sin(t) * v) @ qd, kp, a) for t in (h, -h)]
        np.testing.assert_allclose(force @ v, -(P[0] - P[1]) / (2 * h), rtol=1e-7, atol=1e-8)
        assert abs(force @ q) < 1e-12
        qdot, w, w1 = (np.cross(q, rng.standard_normal(3)), *rng.standard_normal((2, 3)))
        full = np.asarray(Q.thrust_direction_force(q, qdot, qd, w, w1, kp, 2.0, a))
        plain = np.asarray(Q.thrust_direction_force(q, qdot, qd, w, w1, kp, 2.0))
        c = q @ qd
        cs.append(c)
        if c >= 0:
            np.testing.assert_array_equal(full, plain)
        else:  # only the potential's part differs: (1 + a |c|^3) times Corollary 1's
            np.testing.assert_allclose(full - plain, -kp * a * (-c) ** 3 * (c * q - qd), atol=1e-12)
    assert min(cs) < -0.5 and max(cs) > 0.5
    with pytest.raises(ValueError, match="flip_stiffness must be >= 0"):
        Q.check_gains("homtrack", Q.CascadeGains(flip_stiffness=-1.0))


@pytest.mark.slow
@pytest.mark.parametrize("flip_stiffness", [0.0, 3.0])
def test_the_thrust_direction_obeys_corollary_1s_error_system_when_the_outer_loop_is_frozen(flip_stiffness):
    # kx = kv = 0: F_d = m (a_d + g e3), so b3_c(t) is the reference's own thrust direction, a
    # curve fixed in advance. The inner loop (kp, kd) makes b3 the S^2 mechanical system under
    # Corollary 1: e = R_d^T b3 (R_d the horizontal lift of b3_c) obeys the autonomous error
    # system, integrated here on its own by solve_ivp together with the lift. With a
    # flip_stiffness it is Theorem 1's with the stiffened potential, from beyond a quarter turn.
    kp, kd = 60.0, 12.0
    gains = Q.CascadeGains(kx=(0.0, 0.0, 0.0), kv=(0.0, 0.0, 0.0), kp=kp, kd=kd, flip_stiffness=flip_stiffness)
    ref = Q.Circle(radius=1.0, rate=1.5, yaw_rate=0.0)
    fs0 = _flat(ref, 0.0)
    start = [0.5, -0.3, 0.2] if flip_stiffness == 0 else [2.6, -0.4, 0.2]
    tilt = np.asarray(jax.scipy.linalg.expm(hat(np.array(start))))
    R0 = fs0["R"] @ tilt
    Om0 = np.array([0.6, -0.8, 0.1])
    (x, v, *_), _ = ref(jnp.asarray(0.0))
    T, every = 3.0, 25
    out = Q.simulate(ref, x[None], v[None], R0[None], Om0[None], controller="homtrack", gains=gains, t_final=T,
                     dt=1e-3, save_every=every)
    b3 = np.asarray(out.R[:, 0, :, 2])

    flat = jax.jit(lambda t: Q.flat_state(QUAD, ref(t)))

    def lift_rhs(t):
        f = flat(t)
        return np.asarray(f["b3"]), np.asarray(f["b3_dot"]), np.asarray(f["b3_ddot"])

    def rhs(t, z):
        # the lift R_d_dot = hat(b3_c x b3_c_dot) R_d, and the error system written out in numpy:
        # e_ddot = -|e_dot|^2 e + kp (1 + a max(-e_3, 0)^3) (e3 - e_3 e) - kd e_dot
        Rd, e, edot = z[:9].reshape(3, 3), z[9:12], z[12:]
        qd, qd1, _ = lift_rhs(t)
        w = np.cross(qd, qd1)
        stiff = kp * (1.0 + flip_stiffness * max(-e[2], 0.0) ** 3)
        eddot = -(edot @ edot) * e + stiff * (np.array([0, 0, 1.0]) - e[2] * e) - kd * edot
        return np.concatenate([(np.cross(w, Rd.T).T).ravel(), edot, eddot])

    qd, qd1, _ = lift_rhs(0.0)
    Rd0 = np.asarray(default_initial(jnp.asarray(qd)))
    b30, b3dot0 = R0[:, 2], np.cross(R0 @ Om0, R0[:, 2])
    e0, edot0 = Rd0.T @ b30, Rd0.T @ (b3dot0 - np.cross(np.cross(qd, qd1), b30))
    sol = solve_ivp(rhs, (0.0, T), np.concatenate([Rd0.ravel(), e0, edot0]), t_eval=np.asarray(out.t),
                    rtol=1e-11, atol=1e-12, method="DOP853")
    predicted = np.einsum("ijt,jt->ti", sol.y[:9].reshape(3, 3, -1), sol.y[9:12])
    assert np.abs(predicted - b3).max() < 1e-7
    assert (sol.y[11].min() < -0.5) == (flip_stiffness > 0)  # the stiffened start is beyond a quarter turn
    # and the error decays: the inner loop converges to b3_c
    assert np.linalg.norm(sol.y[9:12, -1] - [0, 0, 1]) < 1e-3


@pytest.mark.slow
@pytest.mark.optimized
def test_1000_random_attitudes_recover_with_rotor_limits_on():
    # Attitudes uniform on SO(3) (upside down included), 0.5 m / 0.5 m/s / 1 rad/s spreads, the
    # Hummingbird's rotor limits (0-1500 rad/s) on. "Recover": position error < 0.02 m and
    # attitude error < 0.02 rad from t = 10 s to the end (12 s). Lee 2010 runs the same states.
    # dt = 1e-2, the study's step: the worst final errors stay far inside the 0.02 of "recovered"
    # (within 1e-4 for both controllers, as at dt = 4e-3).
    x0, v0, R0, Om0 = Q.random_states(jax.random.key(0), 1000)
    recovered = {}
    for controller in ("homtrack", "lee"):
        out = Q.simulate(Q.Hover(), x0, v0, R0, Om0, controller=controller, t_final=12.0, dt=1e-2, save_every=10)
        late = np.asarray(out.t) >= 10.0 - 1e-9
        pe, ae = np.asarray(out.position_error)[late], np.asarray(out.attitude_error)[late]
        recovered[controller] = (pe < 0.02).all(0) & (ae < 0.02).all(0)
        assert np.isfinite(pe).all() and np.isfinite(ae).all()
    failed = np.where(~recovered["homtrack"])[0]
    assert failed.size == 0, (failed, np.asarray(R0)[failed][:, :, 2])
    assert (np.asarray(R0)[:, 2, 2] < -0.9).sum() > 30  # the draw does include upside-down starts
    assert recovered["lee"].mean() > 0.9


def test_bad_input_names_the_argument():
    x0, v0, R0, Om0 = (np.asarray(a) for a in Q.random_states(jax.random.key(1), 2))
    for kwargs, message in [(dict(controller="pid"), "controller must be one of"),
                            (dict(controller="lee", gains=Q.CascadeGains()), "gains must be a LeeGains"),
                            (dict(dt=-1.0), "dt must be finite and > 0")]:
        with pytest.raises(ValueError, match=message):
            Q.simulate(Q.Hover(), x0, v0, R0, Om0, t_final=1.0, **kwargs)
    with pytest.raises(ValueError, match="R0 must have shape"):
        Q.simulate(Q.Hover(), x0, v0, R0[:1], Om0, t_final=1.0)
    with pytest.raises(ValueError, match="Omega0 must have shape"):
        Q.simulate(Q.Hover(), x0, v0, R0, Om0[:1], t_final=1.0)
    with pytest.raises(ValueError, match="R0"):  # not a rotation, beyond the projection's tolerance
        Q.simulate(Q.Hover(), x0, v0, 1.1 * R0, Om0, t_final=1.0)
    with pytest.raises(ValueError, match="reference must be"):
        Q.simulate(lambda t: t, x0, v0, R0, Om0, t_final=1.0)
    with pytest.raises(ValueError, match="mass must be"):
        Q.Quadrotor(mass=-0.5)
    with pytest.raises(ValueError, match="cannot lift the weight"):
        Q.Quadrotor(mass=10.0)
    # A top speed too low names speed_limits and the speed that would hover.
    hover = np.sqrt(Q.Quadrotor().mass * Q.Quadrotor().gravity / (4 * Q.Quadrotor().k_eta))
    with pytest.raises(ValueError, match=rf"speed_limits\[1\] = 400 rad/s.*hover speed {hover:.4g} rad/s"):
        Q.Quadrotor(speed_limits=(0, 400))
    Q.Quadrotor(speed_limits=(0, 1.01 * hover))


# --------------------------------------------------------------------------------------------
# the study: homtrack verify --system quadrotor


def _study_system():
    from homtrack.study.systems import QuadrotorSystem

    return QuadrotorSystem()


@pytest.mark.slow
def test_the_study_matches_lees_position_and_tilt_modes_at_hover_and_keeps_its_own_yaw():
    system = _study_system()
    field, d = system.closed_loop_field("homtrack")
    A = system.closed_loop_matrix("homtrack")
    jitted, h = jax.jit(field), 1e-6
    fd = np.stack([(np.asarray(jitted(jnp.zeros(2 * d).at[i].set(h))) - np.asarray(jitted(jnp.zeros(2 * d).at[i].set(-h))))
                   / (2 * h) for i in range(2 * d)], 1)
    np.testing.assert_allclose(A, fd, atol=1e-6)
    lee, lee_yaw = system.closed_loop_matrix("lee"), system.closed_loop_matrix("homtrack_lee_yaw")
    np.testing.assert_allclose(lee_yaw, lee, atol=1e-9)  # with Lee's gains on yaw: Lee's linearisation
    # stiffened beyond a quarter turn only: the cascade's linearisation
    np.testing.assert_array_equal(system.closed_loop_matrix("homtrack_flip"), A)
    # at hover the body z axis is the world's, so yaw is row 11 (Omega_z_dot) alone: everything
    # else is Lee's, and the yaw row is the S^1 pendulum's -k_psi phi - k_psi_d phi_dot
    rows = np.arange(12) != 11
    np.testing.assert_allclose(A[rows], lee[rows], atol=1e-9)
    yaw_row = np.zeros(12)
    yaw_row[5], yaw_row[11] = -100.0, -20.0
    np.testing.assert_allclose(A[11], yaw_row, atol=1e-9)
    lee_row = np.zeros(12)
    lee_row[5], lee_row[11] = -544.0, -46.64
    np.testing.assert_allclose(lee[11], lee_row, atol=1e-9)
    # the cascade is triangular at first order: its modes are those of its loops, each a PD
    loops = [(4.0, 6.5)] * 2 + [(9.0, 15.0)] + [(46.64, 544.0)] * 2 + [(20.0, 100.0)]  # x, y, z, tilt x2, yaw
    expected = np.concatenate([np.roots([1.0, c, k]) for c, k in loops])
    key = lambda z: np.lexsort((z.imag.round(6), z.real.round(6)))  # noqa: E731
    eig = system.linearised_eigenvalues()
    np.testing.assert_allclose(eig[key(eig)], expected[key(expected)], atol=1e-6)


@pytest.mark.slow
def test_the_quadrotor_study_recovers_from_upside_down_and_high_rates_and_is_the_plant_of_simulate(tmp_path):
    import json

    from homtrack import study as V

    # tol 1e-5: at dt = 1e-2 RK4 leaves a floor of 2.5e-6 on the velocity error (5e-3: 1.4e-7)
    settings = V.Settings(t_final=15.0, dt=1e-2, tol=1e-5, chunk=256)
    # homtrack's cascade alone: Lee's cells would double the run and assert nothing here (Lee
    # flies from random attitudes in test_1000_random_attitudes_recover_with_rotor_limits_on)
    result = V.study("quadrotor", controllers=("homtrack",), speeds=(1.0, 10.0), num=256, seed=2,
                     settings=settings, progress=False, out=str(tmp_path), keep_worst=4)
    cells = result["cells"]
    for speed in ("1", "10"):
        assert cells[f"homtrack@{speed}"]["fraction_converged"] == 1.0, cells[f"homtrack@{speed}"]["counts"]
    (x, R), xi = V.Plan("quadrotor", ("homtrack",), (1.0, 10.0), 256, 2, settings).shard_inputs(1, 0)[0]
    assert (np.asarray(R)[:, 2, 2] < 0).sum() > 100  # half the attitudes start upside down
    assert np.median(np.abs(np.asarray(xi)[:, 3:])) > 5.0  # and the rates are high (rad/s)
    # the study's plant is homtrack.quadrotor.simulate's: the same errors (after 3 s, where they
    # are still large enough to compare relatively)
    # (the rotor-limit test's unperturbed settings: only final_error is compared, so tol does not
    # matter, and the two share one compiled rollout)
    early = V.Settings(t_final=3.0, dt=1e-2, chunk=64)
    metrics = V.run_cell(_study_system(), "homtrack", early, ((x[:4], R[:4]), xi[:4]), progress=False)
    out = Q.simulate(Q.Circle(), x[:4], xi[:4, :3], R[:4], xi[:4, 3:], gains=_study_system().gains["homtrack"],
                     t_final=3.0, dt=1e-2, save_every=300)
    np.testing.assert_allclose(metrics["final_error"], np.hypot(out.position_error[-1], out.attitude_error[-1]),
                               rtol=1e-9)
    # how far each flight strayed, drawn beside the outcomes
    assert "verify_quadrotor_excursion.png" in (tmp_path / "report.md").read_text()
    assert (tmp_path / "verify_quadrotor_excursion.png").stat().st_size > 10_000
    # a replay file of the tuple configuration (x, R) reproduces the study
    saved = json.loads((tmp_path / "replay_homtrack_v10.json").read_text())
    again = V.replay(str(tmp_path / "replay_homtrack_v10.json"), ("homtrack",))["homtrack"]
    assert set(again["outcomes"]) == {"converged"} and len(again["outcomes"]) == len(saved["indices"]) == 4


@pytest.mark.slow
def test_a_rotor_limit_holds_every_rotor_within_it_and_saturates():
    from homtrack import study as V

    system = _study_system()
    settings = V.Settings(t_final=3.0, dt=1e-2, chunk=64)
    state = system.sample(jax.random.key(5), 64, 1.0)
    limit = 1.8  # N per rotor: thrust-to-weight 1.47 instead of the Hummingbird's 10.2
    capped = system.run("homtrack", settings, state, perturbations=V.Perturbations(saturation=limit))
    free = system.run("homtrack", settings, state)
    # the effort is |T| over the four rotors: within 2 * limit, which the free vehicle exceeds
    assert capped["peak_effort"].max() <= 2 * limit * (1 + 1e-12) < free["peak_effort"].max()
    # some rotor sits at a limit (0 N included: a recovery turns over on one side's rotors) most
    # of the capped recovery, against a sixth of the free one's
    assert capped["saturation_duty"].mean() > 0.5 > 0.3 > free["saturation_duty"].mean() > 0.0
    with pytest.raises(ValueError, match="saturation .* must exceed a quarter of the weight"):
        system.run("homtrack", settings, state, perturbations=V.Perturbations(saturation=1.0))
    with pytest.raises(ValueError, match="saturation_norm does not apply to quadrotor"):
        system.run("homtrack", settings, state, perturbations=V.Perturbations(saturation=2.0, saturation_norm=True))
    with pytest.raises(ValueError, match="gains of quadrotor are not swept"):
        system.with_gains(1.0, 1.0)


def _yaw_jets(gains, ref, t, g, xi):
    """``(phi, phi_dot, phi_ddot, |b3 x heading|^2)`` along the unsaturated closed loop of the
    cascade at ``(t, g, xi)``: phi is the yaw angle from the heading frame's ``b1_c`` to ``b1``,
    differentiated along the flow by forward mode (the rigid body, no mixer)."""
    J = jnp.asarray(QUAD.J)

    def field(s, y):
        x, v, R, Om = y
        f, M = Q.cascade_wrench(QUAD, gains, (x, R), jnp.concatenate([v, Om]), ref(s))
        return (v, f / QUAD.mass * R[:, 2] - QUAD.gravity * jnp.array([0.0, 0.0, 1.0]), R @ hat(Om),
                (M - jnp.cross(Om, J * Om)) / J)

    def phi(s, y):
        R = y[2]
        b1c, b2c = Q._frame(R[:, 2], Q._heading_jets(ref(s)[1])[0])
        return jnp.arctan2(R[:, 0] @ b2c, R[:, 0] @ b1c)

    def along(fun):
        return lambda s, y: jax.jvp(fun, (s, y), (jnp.ones_like(s), field(s, y)))[1]

    @jax.jit
    def jets(t, y):
        b3, h = y[2][:, 2], Q._heading_jets(ref(t)[1])[0]
        return phi(t, y), along(phi)(t, y), along(along(phi))(t, y), jnp.sum(jnp.cross(b3, h) ** 2)

    return [float(v) for v in jets(jnp.asarray(t), (g[0], xi[:3], g[1], xi[3:]))]


def test_the_yaw_error_obeys_the_damped_pendulum_where_the_yaw_gate_is_open_and_only_there():
    # docs/quadrotor.md's claim, held to the gate: with |b3 x heading|^2 >= YAW_GATE[1] the yaw
    # angle phi obeys phi_ddot = -k_psi sin(phi) - k_psi_d phi_dot exactly; at 30 degrees between
    # b3 and the heading (|b3 x h|^2 = 0.25, a frame that is defined) it does not.
    gains = Q.CascadeGains()
    ref = Q.Circle(radius=1.5, rate=1.2, yaw_rate=0.7)
    t = 0.4
    (xd, vd, *_), (psi, *_) = ref(jnp.asarray(t))
    h = np.array([np.cos(psi), np.sin(psi), 0.0])
    side = np.cross([0.0, 0.0, 1.0], h)
    xi = jnp.array([0.2, -0.1, 0.3, 0.4, -0.3, 0.8]) + jnp.concatenate([vd, jnp.zeros(3)])
    for tilt_from_heading, gate_open in ((np.deg2rad(80.0), True), (np.deg2rad(40.0), True),
                                         (np.deg2rad(30.0), False)):
        b3 = np.cos(tilt_from_heading) * h + np.sin(tilt_from_heading) * np.array([0.0, 0.0, 1.0])
        b2 = side / np.linalg.norm(side)
        b1 = np.cross(b2, b3)
        R = np.stack([b1, b2, b3], axis=1) @ np.asarray(jax.scipy.linalg.expm(hat(np.array([0.0, 0.0, 0.7]))))
        g = (xd + jnp.array([0.1, 0.2, -0.1]), jnp.asarray(R))
        phi, phi_dot, phi_ddot, gate = _yaw_jets(gains, ref, t, g, xi)
        pendulum = -gains.k_psi * np.sin(phi) - gains.k_psi_d * phi_dot
        assert (gate >= Q.YAW_GATE[1]) == gate_open
        if gate_open:
            np.testing.assert_allclose(phi_ddot, pendulum, rtol=1e-9, atol=1e-9)
        else:
            assert abs(phi_ddot - pendulum) > 1.0
    # and the page says so: the pendulum is claimed where the gate is open, not wherever the
    # heading frame is defined
    page = (Path(__file__).resolve().parents[1] / "docs" / "quadrotor.md").read_text()
    assert "wherever the heading frame is defined" not in page
    assert f"|b_3 \\times h|^2 \\ge {Q.YAW_GATE[1]}" in page


def test_the_package_keeps_its_names_and_leaves_the_rotorpy_bridge_unloaded():
    """Every name of the family is importable from ``homtrack.quadrotor`` as the object its
    submodule defines; the rotorpy bridge (an optional extra) loads only when asked for, at its
    address ``homtrack.quadrotor.rotorpy`` or its old one ``homtrack.quadrotor_rotorpy``."""
    import subprocess
    import sys

    from homtrack.quadrotor import closed_loop, control, flatness, plant

    for module in (plant, flatness, control, closed_loop):
        for name, obj in vars(module).items():
            if getattr(obj, "__module__", None) == module.__name__:
                assert getattr(Q, name) is obj, name
    assert Q.GROUP is plant.GROUP and Q.E3 is plant.E3 and Q.YAW_GATE is control.YAW_GATE
    assert Q.CONTROLLERS is control.CONTROLLERS
    code = ("import sys, homtrack.quadrotor\n"
            "assert 'homtrack.quadrotor.rotorpy' not in sys.modules, 'the package loaded the rotorpy bridge'\n"
            "import homtrack.quadrotor.rotorpy as new, homtrack.quadrotor_rotorpy as old\n"
            "assert all(getattr(old, n) is getattr(new, n) for n in "
            "('RotorpyController', 'vehicle_from_params', 'hover_flight'))\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]


def test_the_thrust_direction_error_is_accurate_at_tiny_and_large_angles():
    # arccos of the dot product reads every angle below ~1.5e-8 rad as 0; the figure's medians
    # fell to its clamp as if the loop had converged further.
    angles = np.array([1e-12, 1e-9, 1e-6, 0.5, 3.1])
    Rd = np.asarray(jax.scipy.linalg.expm(hat(np.array([0.3, -0.2, 0.9]))))
    R = np.stack([Rd @ np.asarray(jax.scipy.linalg.expm(hat(np.array([a, 0.0, 0.0])))) for a in angles])
    z = np.zeros((1, len(angles), 3))
    out = Q.QuadrotorRollout(t=np.zeros(1), x=z, v=z, R=R[None], Omega=z, x_d=np.zeros((1, 3)), R_d=Rd[None])
    np.testing.assert_allclose(np.asarray(out.thrust_direction_error)[0], angles, rtol=1e-9, atol=1e-15)


@pytest.mark.slow
def test_a_motor_lag_tends_to_instant_rotors_at_first_order_and_applies_to_rotors_only():
    from homtrack import study as V

    system = _study_system()
    # a short horizon: a recovery from upside down amplifies any difference over seconds
    settings = V.Settings(t_final=0.25, dt=5e-4, chunk=64)
    state = system.sample(jax.random.key(7), 8, 1.0)
    instant = system.run("homtrack", settings, state)["final_error"]
    gaps = [np.abs(system.run("homtrack", settings, state, perturbations=V.Perturbations(motor_lag=tau))["final_error"]
                   - instant).max() for tau in (2e-3, 1e-3, 5e-4)]
    # the lagged thrust differs from the command by O(tau), and so does the flight
    ratios = np.array(gaps[:-1]) / np.array(gaps[1:])
    assert gaps[-1] > 0 and np.all((ratios > 1.7) & (ratios < 2.3)), (gaps, ratios)
    with pytest.raises(ValueError, match="motor_lag must be finite and >= 0"):
        V.Perturbations(motor_lag=-0.01)
    from homtrack.study.systems import SYSTEMS

    other = SYSTEMS["so3"]()
    with pytest.raises(ValueError, match="motor_lag applies to a system with rotors"):
        other.run("homtrack", settings, other.sample(jax.random.key(0), 2, 1.0),
                  perturbations=V.Perturbations(motor_lag=0.03))


@pytest.mark.slow
def test_the_studys_position_extremes_are_the_maxima_over_simulates_samples():
    from homtrack import study as V

    system = _study_system()
    settings = V.Settings(t_final=3.0, dt=1e-2, chunk=64)
    (x, R), xi = system.sample(jax.random.key(3), 4, 1.0)
    metrics = V.run_cell(system, "homtrack", settings, ((x, R), xi), progress=False)
    out = Q.simulate(Q.Circle(), x, xi[:, :3], R, xi[:, 3:], gains=system.gains["homtrack"], t_final=3.0, dt=1e-2)
    np.testing.assert_allclose(metrics["max_position_error"], np.max(np.asarray(out.position_error), axis=0), rtol=1e-9)
    below = np.maximum(np.asarray(out.x_d)[:, None, 2] - np.asarray(out.x)[..., 2], 0.0).max(axis=0)
    np.testing.assert_allclose(metrics["max_height_below_reference"], below, rtol=1e-9, atol=1e-12)
    assert np.all(metrics["max_position_error"] >= np.asarray(out.position_error)[0])
    cell = V.summarise(metrics, settings)["extremes"]
    assert cell["position_error"]["max"] == pytest.approx(float(np.max(metrics["max_position_error"])))
