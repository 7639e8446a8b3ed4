"""homtrack.design: gains from specifications. The predicted eigenvalues against the numerical
linearisation of each family's closed loop (automatic differentiation of the controller and the
plant at rest), the predicted settling time against the nonlinear closed loop from a small
error, LQR against scipy's Riccati solution, and bad specifications refused."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.linalg import solve_continuous_are

from homtrack import design
from homtrack.design import Spec
from homtrack.lie.groups import SO3, Product, Rn


def _close_eigs(a, b, tol=1e-8):
    """Equal as multisets to ``tol`` relative: each of ``a`` matched to its nearest unmatched ``b``."""
    a, rest = list(np.asarray(a, complex)), list(np.asarray(b, complex))
    assert len(a) == len(rest), (a, rest)
    scale = max(1.0, float(np.abs(rest).max()))
    for x in a:
        k = int(np.argmin(np.abs(np.asarray(rest) - x)))
        assert abs(rest[k] - x) <= tol * scale, (x, rest)
        rest.pop(k)


def _settling(t, err, tol=design.SETTLING_TOL):
    """The last time ``err`` is at least ``tol`` of its first value (sampled)."""
    above = np.flatnonzero(np.asarray(err) >= tol * float(err[0]))
    return float(t[above[-1]])


# --- specifications ------------------------------------------------------------------------

@pytest.mark.parametrize("z", [0.3, 0.7, 1.0, 1.6])
def test_the_settling_time_is_the_free_responses_and_the_specification_round_trips(z):
    w = 3.0
    t = np.linspace(0.0, 20.0, 400_001)
    s1, s2 = Spec(w, z).poles
    # the free response from an offset at rest, by its poles (a double pole at z = 1)
    if z == 1.0:
        e = (1 + w * t) * np.exp(-w * t)
    else:
        e = ((s2 * np.exp(s1 * t) - s1 * np.exp(s2 * t)) / (s2 - s1)).real
    assert Spec(w, z).settling_time == pytest.approx(_settling(t, np.abs(e)), abs=1e-4)
    if z <= 1.0:  # an overdamped mode has no overshoot to specify it by
        back = Spec.from_settling(Spec(w, z).settling_time, Spec(w, z).overshoot)
        assert back.frequency == pytest.approx(w, rel=1e-9) and back.damping == pytest.approx(z, rel=1e-9)


@pytest.mark.parametrize("bad, match", [
    (lambda: Spec(-1.0), "frequency"), (lambda: Spec(2.0, 0.0), "damping"), (lambda: Spec(float("nan")), "frequency"),
    (lambda: Spec.from_settling(-1.0), "settling_time"), (lambda: Spec.from_settling(1.0, 1.2), "overshoot"),
    (lambda: design.lie(SO3(), -np.eye(3), Spec(1.0)), "inertia"),
    (lambda: design.quadrotor(Spec(5.0), Spec(3.0), Spec(2.0)), "tilt.frequency"),
    (lambda: design.quadrotor(Spec(2.0), Spec(9.0), Spec(4.0), flip_stiffness=-1.0), "flip_stiffness"),
    (lambda: design.sphere(2.0), "spec"),
])
def test_bad_specifications_are_refused_naming_the_argument(bad, match):
    with pytest.raises(ValueError, match=match):
        bad()


# --- S^n -----------------------------------------------------------------------------------

def _sphere_linearisation(kp, kd, mass, n=2):
    """The closed loop of Corollary 1 on S^n at a constant reference, linearised at rest in the
    tangent chart at q_d = e_n: ``x_ddot = E^T f(q(x), E x_dot) / m`` (the curvature term is
    quadratic)."""
    from homtrack.sphere import control

    qd = jnp.eye(n + 1)[-1]
    E = jnp.eye(n + 1)[:, :n]
    eye, zero = jnp.eye(n + 1), jnp.zeros((n + 1, n + 1))

    def acc(x, v):
        r = jnp.sqrt(x @ x + 1e-300)
        q = jnp.cos(r) * qd + jnp.sin(r) / r * (E @ x)
        return E.T @ control.tracking_force(q, E @ v, eye, zero, zero, kp, kd, mass) / mass

    z = jnp.zeros(n)
    Ax, Av = jax.jacfwd(acc, 0)(z, z), jax.jacfwd(acc, 1)(z, z)
    return np.block([[np.zeros((n, n)), np.eye(n)], [np.asarray(Ax), np.asarray(Av)]])


def _north(t):
    return jnp.array([0.0, 0.0, 1.0]) + 0.0 * t


def test_sphere_designs_have_the_predicted_eigenvalues_and_settle_as_specified():
    import homtrack.sphere as hs
    from homtrack.references import CurveFromPosition

    spec = Spec.from_settling(2.0, 0.05)
    d = design.sphere(spec, mass=1.5)
    _close_eigs(np.linalg.eigvals(_sphere_linearisation(d.gains["kp"], d.gains["kd"], 1.5)),
                np.concatenate([spec.poles, spec.poles]))
    q_d = np.array([0.0, 0.0, 1.0])
    q0 = np.array([np.sin(1e-3), 0.0, np.cos(1e-3)])
    out = hs.simulate(CurveFromPosition(_north, 2), q0[None], np.zeros((1, 3)), kp=d.gains["kp"], kd=d.gains["kd"], mass=1.5,
                      t_final=4.0, dt=1e-3)
    err = np.linalg.norm(np.asarray(out.q).reshape(-1, 3) - q_d, axis=-1)
    assert _settling(np.asarray(out.t), err) == pytest.approx(2.0, rel=0.1)
    assert d.settling_times == pytest.approx([2.0], rel=1e-9)  # one mode per tangent direction


# --- Lie groups ----------------------------------------------------------------------------

def _lie_linearisation(group, nav, inertia, damping):
    from homtrack.lie.control import tracking_torque
    from homtrack.lie.plant import acceleration

    I = jnp.asarray(inertia)
    Iinv = jnp.linalg.inv(I)
    n = group.dim
    ident = group.identity()

    def acc(x, v):
        tau = tracking_torque(group, group.exp(x), v, ident, jnp.zeros(n), jnp.zeros(n), I, jnp.asarray(damping), nav)
        return acceleration(group, v, tau, I, Iinv)

    z = jnp.zeros(n)
    Ax, Av = jax.jacfwd(acc, 0)(z, z), jax.jacfwd(acc, 1)(z, z)
    return np.block([[np.zeros((n, n)), np.eye(n)], [np.asarray(Ax), np.asarray(Av)]])


FULL_J = np.array([[0.031, 0.002, -0.001], [0.002, 0.044, 0.003], [-0.001, 0.003, 0.052]])


@pytest.mark.parametrize("case", ["so3_full", "so3_isotropic", "r3_so3"])
def test_lie_designs_have_the_predicted_eigenvalues(case):
    group, I = {"so3_full": (SO3(), FULL_J), "so3_isotropic": (SO3(), 0.04 * np.eye(3)),
                "r3_so3": (Product(Rn(3), SO3()), np.diag([1.5, 1.5, 1.5, 0.03, 0.04, 0.05]))}[case]
    spec = Spec(4.0, 0.8)
    d = design.lie(group, I, spec)
    A = _lie_linearisation(group, d.gains["nav"], I, d.gains["damping"])
    _close_eigs(np.linalg.eigvals(A), d.eigenvalues)
    if case == "so3_isotropic":
        assert any("Morse" in n for n in d.notes)  # split, and said so
    else:
        assert not d.notes
        _close_eigs(d.eigenvalues, np.concatenate([spec.poles] * group.dim))


def _identity(t):
    return jnp.eye(3) + 0.0 * t


def test_an_so3_design_settles_as_specified_in_the_nonlinear_closed_loop():
    import homtrack.lie as hl
    from homtrack.lie.references import GroupCurveFromPosition

    spec = Spec.from_settling(1.5, 0.0)
    d = design.lie(SO3(), FULL_J, spec)
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    g0 = np.asarray(SO3().exp(jnp.asarray(1e-3 * axis)))
    ref = GroupCurveFromPosition(_identity, SO3())
    out = hl.simulate(SO3(), ref, g0[None], np.zeros((1, 3)), inertia=FULL_J, damping=d.gains["damping"], nav=d.gains["nav"],
                      t_final=3.0, dt=1e-3)
    err = np.linalg.norm(np.asarray(SO3().log(jnp.asarray(out.g))), axis=-1).reshape(-1)
    assert _settling(np.asarray(out.t), err) == pytest.approx(1.5, rel=0.1)


# --- the quadrotor -------------------------------------------------------------------------

@pytest.mark.parametrize("flip_stiffness", [0.0, 3.0])
def test_the_quadrotor_cascade_linearises_to_its_three_loops(flip_stiffness):
    """The 12-state closed loop (cascade, Hummingbird, rotors unsaturated) linearised at hover
    by automatic differentiation of the plant and controller: its eigenvalues are the position,
    tilt and yaw loops' poles, stiffened beyond a quarter turn or not."""
    from homtrack.quadrotor import Hover, cascade_wrench, hummingbird

    pos, tilt, yaw = Spec(2.0, 0.9), Spec(12.0, 0.8), Spec(5.0, 1.0)
    d = design.quadrotor(pos, tilt, yaw, flip_stiffness=flip_stiffness)
    assert d.gains["gains"].flip_stiffness == flip_stiffness
    quad, gains, ref = hummingbird(), d.gains["gains"], Hover((0.0, 0.0, 1.0))
    jets = ref(jnp.asarray(0.0))
    x_d = jnp.asarray((0.0, 0.0, 1.0))

    def field(y):
        x, r, v, om = y[:3], y[3:6], y[6:9], y[9:]
        g = (x_d + x, SO3().exp(r))
        xi = jnp.concatenate([v, om])
        acc = quad.acceleration(g, xi, quad.mix(*cascade_wrench(quad, gains, g, xi, jets)))
        # body exponential coordinates of R: r_dot = Omega to first order
        return jnp.concatenate([v, om, acc])

    A = np.asarray(jax.jacfwd(field)(jnp.zeros(12)))
    _close_eigs(np.linalg.eigvals(A), d.eigenvalues, tol=1e-8)


# --- LQR -----------------------------------------------------------------------------------

def test_lqr_equals_scipys_riccati_solution_and_gives_the_papers_controller():
    from homtrack.lie.control import tracking_torque
    from homtrack.lie.navigation import SO3Trace

    I = np.diag([0.03, 0.04, 0.05])
    Q = np.diag([4.0, 6.0, 9.0, 0.1, 0.2, 0.3])
    R = np.diag([0.5, 0.7, 0.9])
    d = design.lie_lqr(SO3(), I, Q, R)
    A = np.block([[np.zeros((3, 3)), np.eye(3)], [np.zeros((3, 3)), np.zeros((3, 3))]])
    B = np.vstack([np.zeros((3, 3)), np.linalg.inv(I)])
    P = solve_continuous_are(A, B, Q, R)
    K = np.linalg.solve(R, B.T @ P)
    np.testing.assert_allclose(d.gains["K"], K, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(d.gains["nav"].stiffness()), K[:, :3], rtol=1e-10, atol=1e-12)
    # the closed loop is the paper's controller: the same torque as with the gains written by hand
    Kp = K[:, :3]
    by_hand = SO3Trace(0.5 * np.trace(Kp) * np.eye(3) - Kp)
    rng = np.random.default_rng(0)
    g = np.asarray(SO3().random(jax.random.key(1), ()))
    xi = rng.normal(size=3)
    args = (jnp.eye(3), jnp.asarray(rng.normal(size=3)), jnp.asarray(rng.normal(size=3)), jnp.asarray(I))
    a = tracking_torque(SO3(), jnp.asarray(g), jnp.asarray(xi), *args[:3], args[3], jnp.asarray(d.gains["damping"]),
                        d.gains["nav"])
    b = tracking_torque(SO3(), jnp.asarray(g), jnp.asarray(xi), *args[:3], args[3], jnp.asarray(K[:, 3:]), by_hand)
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-14)
    # and its eigenvalues are the Riccati closed loop's
    _close_eigs(d.eigenvalues, np.linalg.eigvals(A - B @ K))
    with pytest.raises(ValueError, match="Q must be"):
        design.lie_lqr(SO3(), I, -Q, R)


def _origin_pose(t):
    return (jnp.zeros(3) + 0.0 * t, jnp.eye(3) + 0.0 * t)


def test_a_product_design_settles_as_specified_in_the_nonlinear_closed_loop():
    """R^3 x SO(3) with a block-diagonal metric, from a 1e-3 error in position and attitude."""
    import homtrack.lie as hl
    from homtrack.lie.references import GroupCurveFromPosition

    group, I = Product(Rn(3), SO3()), np.diag([1.5, 1.5, 1.5, 0.03, 0.04, 0.05])
    spec = Spec.from_settling(2.0, 0.02)
    d = design.lie(group, I, spec)
    g0 = (np.array([[1e-3, 0.0, 0.0]]), np.asarray(SO3().exp(jnp.asarray([0.0, 1e-3, 0.0])))[None])
    out = hl.simulate(group, GroupCurveFromPosition(_origin_pose, group), g0, np.zeros((1, 6)), inertia=I,
                      damping=d.gains["damping"], nav=d.gains["nav"], t_final=4.0, dt=1e-3)
    err = np.linalg.norm(np.asarray(group.log(jax.tree_util.tree_map(jnp.asarray, out.g))), axis=-1).reshape(-1)
    assert _settling(np.asarray(out.t), err) == pytest.approx(2.0, rel=0.1)


def test_a_quadrotor_design_settles_its_position_as_specified():
    """From a 1 mm offset at hover, the cascade's position settles in the position loop's
    specified time within 10% (the tilt loop, 4.7x faster, lags it slightly: 3.13 s for 3 s)."""
    from homtrack.quadrotor import Hover, simulate

    pos = Spec.from_settling(3.0, 0.0)
    d = design.quadrotor(pos, Spec(14.0, 0.9), Spec(6.0, 1.0))
    out = simulate(Hover((0.0, 0.0, 1.0)), np.array([[1e-3, 0.0, 1.0]]), np.zeros((1, 3)), np.eye(3)[None],
                   np.zeros((1, 3)), gains=d.gains["gains"], t_final=6.0, dt=1e-3)
    assert _settling(np.asarray(out.t), np.asarray(out.position_error)[:, 0]) == pytest.approx(3.0, rel=0.1)


def test_a_mujoco_model_designed_by_lie_settles_as_specified():
    """The double pendulum's joint group (SO(3) x SO(3)) with a block-diagonal design metric (the
    diagonal blocks of M at rest): Remark 1 makes MuJoCo's model the design system, so from a
    1e-3 error it settles in the specified time (MuJoCo's RK4, the control callback)."""
    mujoco = pytest.importorskip("mujoco")
    import homtrack.mujoco as hm
    from homtrack.lie.references import GroupCurveFromPosition

    model = hm.load("double_pendulum")
    group = hm.layout(model).group
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    M = hm.mass_matrix(model, data)
    I = np.zeros_like(M)
    I[:3, :3], I[3:, 3:] = M[:3, :3], M[3:, 3:]
    d = design.lie(group, I, Spec.from_settling(1.0, 0.0))
    ref = GroupCurveFromPosition(_two_identities, group)
    ctrl = hm.TrackingController(model, ref, nav=d.gains["nav"], damping=d.gains["damping"], inertia=I)
    qpos0 = np.concatenate([np.asarray(SO3().exp(jnp.asarray(a))) for a in ([1e-3, 0, 0], [0, -1e-3, 0])])
    from homtrack.mujoco.joints import from_group

    q0 = np.asarray(from_group(hm.layout(model), (jnp.asarray(qpos0[:3]), jnp.asarray(qpos0[3:]))))
    out = hm.rollout(model, ctrl, q0, np.zeros(model.nv), t_final=2.0, save_every=1)
    assert _settling(out.t, out.position_error[:, 0]) == pytest.approx(1.0, rel=0.1)


def _two_identities(t):
    return (jnp.eye(3) + 0.0 * t, jnp.eye(3) + 0.0 * t)


@pytest.mark.parametrize("spin", [0.0, 2.0])
def test_a_satellite_design_settles_its_bearing_as_specified(spin):
    """The full rigid body (RKMK4 on SO(3)), torque only about the transverse axes, a 1e-3 rad
    bearing error at rest (spinning at ``spin`` rad/s about the antenna, cancelled by Remark 1)."""
    from homtrack import satellite
    from homtrack.references import CurveFromPosition

    J1, J3 = 0.02, 0.03
    d = design.satellite(Spec.from_settling(2.0, 0.0), J1)
    R0 = np.asarray(SO3().exp(jnp.asarray([1e-3, 0.0, 0.0])))[None]
    out = satellite.simulate(CurveFromPosition(_north, 2), R0, np.array([[0.0, 0.0, spin]]), J1=J1, J3=J3,
                             kp=d.gains["kp"], kd=d.gains["kd"], t_final=4.0, dt=1e-3)
    assert _settling(np.asarray(out.t), np.asarray(out.position_error)[:, 0]) == pytest.approx(2.0, rel=0.1)


@pytest.mark.parametrize("problem", ["stiefel_problem", "sphere_pair_problem"])
def test_a_general_space_design_has_the_predicted_eigenvalues(problem):
    """Theorem 1 on a user's space (V_2(R^4), S^2 x S^2): the error system of
    :func:`homtrack.general.control.error_dynamics` with the designed potential and dissipation,
    linearised at the origin in the chart ``x -> retract(o + U x)`` by automatic differentiation,
    has the design's eigenvalues; its slowest mode is the spec."""
    from homtrack.general import problems
    from homtrack.general.control import error_dynamics

    prob = getattr(problems, problem)()
    space = prob.space
    spec = Spec(3.0, 0.9)
    d = design.general(space, prob.design.potential, spec)
    U = jnp.asarray(design._tangent_basis(space))
    o = jnp.asarray(space.origin)
    n = U.shape[1]

    def acc(x, v):
        e = space.retract(o + U @ x)
        return U.T @ error_dynamics(space, d.gains["design"], e, space.project(e, U @ v))

    z = jnp.zeros(n)
    A = np.block([[np.zeros((n, n)), np.eye(n)],
                  [np.asarray(jax.jacfwd(acc, 0)(z, z)), np.asarray(jax.jacfwd(acc, 1)(z, z))]])
    _close_eigs(np.linalg.eigvals(A), d.eigenvalues, tol=1e-8)
    assert np.max(d.eigenvalues.real) == pytest.approx(max(spec.poles.real), rel=1e-9)


def _origin_of(space):
    o = jnp.asarray(space.origin)
    return lambda t: (o + 0.0 * t, jnp.zeros_like(o), jnp.zeros_like(o))


def test_a_general_space_design_settles_as_specified():
    """S^2 x S^2 through Theorem 1 by autodiff, its slowest mode designed for 2 s critically
    damped: from a 1e-3 error at rest along that mode's direction, the nonlinear closed loop
    settles in 2 s within 10%."""
    from homtrack.general import problems
    from homtrack.general.closed_loop import simulate

    prob = problems.sphere_pair_problem()
    space = prob.space
    spec = Spec.from_settling(2.0, 0.0)
    d = design.general(space, prob.design.potential, spec)
    U, G, H = design.general_linearisation(space, d.gains["design"].potential)
    lam, V = np.linalg.eig(np.linalg.solve(G, H))
    slow = np.real(V[:, np.argmin(lam.real)])
    q0 = np.asarray(space.retract(jnp.asarray(space.origin) + jnp.asarray(U @ (1e-3 * slow / np.linalg.norm(slow)))))
    ref = _origin_of(space)
    out = simulate(space, d.gains["design"], ref, q0[None], np.zeros((1, q0.size)), t_final=4.0, dt=1e-3)
    err = np.linalg.norm(np.asarray(out.q).reshape(-1, q0.size) - np.asarray(space.origin), axis=-1)
    assert _settling(np.asarray(out.t), err) == pytest.approx(2.0, rel=0.1)


def test_the_satellites_closed_loop_linearises_to_the_bearing_design():
    """The full body (R = exp(hat r), Omega; transverse torque only) under the designed bearing
    controller, linearised at rest pointing at the reference by automatic differentiation: its six
    eigenvalues are the bearing's two modes in both transverse directions, and a double zero (the
    rotation about the antenna and its rate, which nothing controls)."""
    from homtrack import satellite

    J1, J3 = 0.02, 0.03
    spec = Spec(4.0, 0.7)
    d = design.satellite(spec, J1)
    eye, zero = jnp.eye(3), jnp.zeros((3, 3))

    def field(y):
        r, om = y[:3], y[3:]
        tau = satellite.transverse_torque(SO3().exp(r), om, eye, zero, zero, J1, J3, d.gains["kp"], d.gains["kd"])
        return jnp.concatenate([om, satellite.acceleration(om, tau, J1, J3)])  # r_dot = Omega to first order

    A = np.asarray(jax.jacfwd(field)(jnp.zeros(6)))
    _close_eigs(np.linalg.eigvals(A), np.concatenate([spec.poles, spec.poles, [0.0, 0.0]]), tol=1e-8)


def test_a_mujoco_closed_loop_linearises_to_the_design():
    """The double pendulum in MuJoCo under the designed controller: MuJoCo's own ``qacc`` (the
    controller's qfrc applied, ``mj_forward``), differentiated by central differences in the joint
    group's exponential coordinates at rest on the reference, has the design's eigenvalues."""
    mujoco = pytest.importorskip("mujoco")
    import homtrack.mujoco as hm
    from homtrack.lie.references import GroupCurveFromPosition
    from homtrack.mujoco.joints import from_group

    model = hm.load("double_pendulum")
    lay = hm.layout(model)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    M = hm.mass_matrix(model, data)
    I = np.zeros_like(M)
    I[:3, :3], I[3:, 3:] = M[:3, :3], M[3:, 3:]
    d = design.lie(lay.group, I, Spec(3.0, 0.8))
    ctrl = hm.TrackingController(model, GroupCurveFromPosition(_two_identities, lay.group), nav=d.gains["nav"],
                                 damping=d.gains["damping"], inertia=I)

    def qacc(y):
        g = (SO3().exp(jnp.asarray(y[:3])), SO3().exp(jnp.asarray(y[3:6])))
        data.qpos[:], data.qvel[:], data.time = np.asarray(from_group(lay, g)), y[6:], 0.0
        mujoco.mj_forward(model, data)
        data.qfrc_applied[:] = ctrl.qfrc(model, data)
        mujoco.mj_forward(model, data)
        return data.qacc.copy()

    h = 1e-6
    J = np.stack([(qacc(h * e) - qacc(-h * e)) / (2 * h) for e in np.eye(12)], axis=1)
    A = np.block([[np.zeros((6, 6)), np.eye(6)], [J]])
    _close_eigs(np.linalg.eigvals(A), d.eigenvalues, tol=1e-8)
