"""homtrack controllers on MuJoCo models: the joint group, Remark 1 through MuJoCo's own M(q),
convergence with the control callback, the error system, the zero-order hold's order, actuators."""

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import homtrack.mujoco as hm
from homtrack.lie.control import error_dynamics
from homtrack.lie.groups import SO2, SO3, Product, Rn
from homtrack.lie.navigation import SO3Trace
from homtrack.lie.plant import acceleration, rkmk_step
from homtrack.core.integrators import RK4
from homtrack.demos.mujoco import design, random_states
from homtrack.lie.references import GroupCurveFromPosition
from homtrack.references import FigureEight
from conftest import fast_first

# A model the tests write: free, ball, hinge and slide joints in one chain under gravity, centres
# of mass off the joint axes, so M(q) couples everything and changes with q.
MIXED = """
<mujoco>
  <option timestep="0.002" integrator="RK4" gravity="0 0 -9.81"><flag contact="disable"/></option>
  <worldbody>
    <body name="base">
      <freejoint name="root"/>
      <inertial pos="0.05 -0.02 0.03" mass="2.0" diaginertia="0.05 0.06 0.07"/>
      <body name="arm" pos="0.2 0 0">
        <joint name="ball" type="ball"/>
        <inertial pos="0.1 0.02 0" mass="0.5" diaginertia="0.004 0.01 0.012"/>
        <body name="wrist" pos="0.25 0 0">
          <joint name="hinge" type="hinge" axis="0 1 0"/>
          <inertial pos="0.03 0 0.01" mass="0.3" diaginertia="0.002 0.003 0.0025"/>
          <body name="finger" pos="0.05 0 0">
            <joint name="slide" type="slide" axis="1 0 0"/>
            <inertial pos="0.02 0.01 0" mass="0.1" diaginertia="0.0005 0.0006 0.0007"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def _mixed_position(t):
    e = jnp.eye(3)
    x = jnp.stack([0.5 * jnp.sin(0.7 * t), 0.3 * t, 0.2 * jnp.cos(t)])
    R = SO3().exp(0.5 * t * e[2]) @ SO3().exp(0.4 * jnp.sin(t) * e[0])
    return (x, R, SO3().exp(0.6 * jnp.sin(0.9 * t) * e[1]), SO2().exp(jnp.array([0.5 * t])),
            jnp.array([0.05 * jnp.sin(1.2 * t)]))


@functools.cache
def _mixed_model():
    return mujoco.MjModel.from_xml_string(MIXED)


def _random_qpos(model, rng, n):
    return random_states(model, rng, n, 0.0)[0]


RATE = 5.0  # design_gains' closed-loop rate (1/s) in these tests


@functools.cache
def _case(name):
    """(model, controller): the demo's design for a shipped model; for the tests' own model the
    same recipe (a diagonal design metric from M at qpos0, design_gains at RATE)."""
    if name != "mixed":
        model, ctrl = design(name, rate=RATE)
        model.opt.timestep = 2e-3  # MuJoCo's RK4 at 2 ms: the callback runs converge to 1e-12 all the same
        return model, ctrl
    model = _mixed_model()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    inertia = np.diag(np.diag(hm.mass_matrix(model, data)))
    nav, damping = hm.design_gains(hm.layout(model).group, inertia, rate=RATE)
    ref = GroupCurveFromPosition(_mixed_position, hm.layout(model).group)
    return model, hm.TrackingController(model, ref, nav=nav, damping=damping, inertia=inertia)


def _forward(model, qpos, qvel, t=0.0, qfrc=None):
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:], data.time = qpos, qvel, t
    if qfrc is not None:
        data.qfrc_applied[:] = qfrc
    mujoco.mj_forward(model, data)
    return data


def test_the_joint_group_and_its_velocity_are_mujocos_qpos_and_qvel(rng):
    model = _mixed_model()
    lay = hm.layout(model)
    assert lay.group == Product(Rn(3), SO3(), SO3(), SO2(), Rn(1))
    assert hm.layout(hm.load("satellite")).group == SO3()
    qpos = _random_qpos(model, rng, 5)
    qvel = rng.standard_normal((5, model.nv))
    # qpos -> group -> qpos (quaternion sign fixed, hinge angle wrapped)
    back = np.asarray(hm.from_group(lay, hm.to_group(lay, qpos)))
    np.testing.assert_allclose(hm.to_group(lay, back)[1], hm.to_group(lay, qpos)[1], atol=1e-14)
    a = lay.qposadr[2]  # the hinge
    np.testing.assert_allclose(np.cos(back[:, a]), np.cos(qpos[:, a]), atol=1e-14)
    np.testing.assert_allclose(back[:, lay.qposadr[3]], qpos[:, lay.qposadr[3]], atol=0)
    # MuJoCo's position integration by qvel is the group's g exp(h xi) with xi = qvel: body angular
    # velocity on the right for free and ball joints, world linear velocity added.
    h = 0.37
    for i in range(5):
        moved = qpos[i].copy()
        mujoco.mj_integratePos(model, moved, qvel[i], h)
        g = jax.tree_util.tree_map(lambda x: x[i], hm.to_group(lay, qpos))
        expect = lay.group.retract(g, h * jnp.asarray(hm.to_velocity(lay, qvel[i])))
        got = hm.to_group(lay, moved)
        for a, b in zip(got, expect):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-13)


def test_the_dense_mass_matrix_from_one_gather_is_mj_fullM(rng):
    for model in (_mixed_model(), hm.load("double_pendulum"), hm.load("gimbal")):
        data = _forward(model, _random_qpos(model, rng, 1)[0], rng.standard_normal(model.nv))
        index = hm.joints.dense_mass_index(model)
        dense = np.append(data.M, 0.0)[index]
        np.testing.assert_array_equal(dense, hm.mass_matrix(model, data))


@pytest.mark.parametrize("name", fast_first(["mixed", "double_pendulum", "gimbal", "aerial_robot"]))
def test_mujoco_under_the_controller_moves_as_the_design_system(name, rng):
    """Remark 1 at random states: with qfrc_applied = qfrc(model, data), MuJoCo's own qacc is the
    design system's Euler-Poincare acceleration I^-1 (ad*_xi(I xi) + tau) of Corollary 2's tau."""
    from homtrack.lie.control import tracking_torque

    model, ctrl = _case(name)
    group = ctrl.group
    for t in (0.0, 1.3):
        qpos, qvel = _random_qpos(model, rng, 1)[0], 3.0 * rng.standard_normal(model.nv)
        data = _forward(model, qpos, qvel, t)
        data = _forward(model, qpos, qvel, t, qfrc=ctrl.qfrc(model, data))
        g_d, xi_d, xi_d_dot = ctrl.reference(t)
        tau = tracking_torque(group, hm.to_group(ctrl.layout, qpos), qvel, g_d, xi_d, xi_d_dot, ctrl.inertia,
                              ctrl.damping, ctrl.nav)
        expect = acceleration(group, jnp.asarray(qvel), tau, ctrl.inertia)
        np.testing.assert_allclose(data.qacc, expect, rtol=1e-9, atol=1e-9 * np.abs(expect).max())


@pytest.mark.slow
@pytest.mark.parametrize("name", ["mixed", "double_pendulum", "gimbal", "aerial_robot", "satellite"])
def test_random_states_converge_with_mujocos_control_callback(name, rng):
    """Uniform attitudes and angles, speeds of several rad/s, MuJoCo's RK4 with the controller at
    every stage: every error below 1e-7 (the satellite: the bearing error and its rate)."""
    model, ctrl = _case(name)
    n = 2
    qpos = _random_qpos(model, rng, n)
    qvel = 3.0 * rng.standard_normal((n, model.nv))
    if name == "satellite":
        qvel[:, 2] = 0.0  # Example 1's case Omega_3(0) = 0; spin is cancelled in the next test
    out = hm.rollout(model, ctrl, qpos, qvel, t_final=8.0)
    assert out.qpos.shape == (out.t.size, n, model.nq)
    assert out.position_error[0].min() > 1e-2  # they start away from the reference
    assert out.converged(1e-7).all(), (out.position_error[-1], out.velocity_error[-1])


def test_a_spinning_satellite_converges_with_the_spin_cancellation(rng):
    model = hm.load("satellite")
    ctrl = hm.SatelliteController(model, FigureEight(), kp=16.0, kd=8.0, spin_compensation=True)
    qvel = np.array([[1.0, -2.0, 2.5]])
    out = hm.rollout(model, ctrl, _random_qpos(model, rng, 1), qvel, t_final=8.0)
    assert out.converged(1e-7).all(), (out.position_error[-1], out.velocity_error[-1])
    np.testing.assert_allclose(out.qvel[:, 0, 2], 2.5, atol=1e-12)  # torque-free about e3: spin stays


@pytest.mark.slow
def test_the_error_trajectory_is_the_autonomous_error_system_on_two_ball_joints_under_gravity(rng):
    """Corollary 2 with the design metric: MuJoCo's (e, xi_e) follows an independent RKMK
    integration of I xi_e_dot = ad*_xi_e(I xi_e) - zeta(e) - D xi_e, e_dot = e xi_e."""
    model, ctrl = _case("double_pendulum")
    group, lay = ctrl.group, ctrl.layout
    qpos, qvel = _random_qpos(model, rng, 1)[0], 2.0 * rng.standard_normal(model.nv)
    out = hm.rollout(model, ctrl, qpos, qvel, t_final=3.0, save_every=round(0.1 / model.opt.timestep))
    g_d, xi_d, _ = ctrl.reference(jnp.asarray(out.t))
    from homtrack.lie.control import errors

    e, xi_e = errors(group, hm.to_group(lay, out.qpos[:, 0]), jnp.asarray(out.qvel[:, 0]), g_d, xi_d)
    field = lambda ctx, e_, x_: error_dynamics(group, e_, x_, ctrl.inertia, ctrl.damping, ctrl.nav)  # noqa: E731

    @jax.jit
    def integrate(e0, x0):
        def body(c, _):
            c = jax.lax.fori_loop(0, 1000, lambda i, c: rkmk_step(RK4, group, field, lambda s: None, *c, 1e-4), c)
            return c, c
        return jax.lax.scan(body, (e0, x0), None, length=out.t.size - 1)[1]

    e0 = jax.tree_util.tree_map(lambda x: x[0], e)
    e_ind, x_ind = integrate(e0, xi_e[0])
    # The independent integration is at h = 1e-4, MuJoCo's RK4 at 2e-3 (saved every 0.1 s); they
    # agree to 3.7e-9 (2.3e-10 at MuJoCo's 1e-3: fourth order), measured.
    for a, b in zip(e_ind, e):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b)[1:], atol=1e-7)
    np.testing.assert_allclose(np.asarray(x_ind), np.asarray(xi_e)[1:], atol=1e-7)
    assert float(jnp.linalg.norm(xi_e[0])) > 1.0  # a real transient


# The zero-order hold's first order in the period (250, 500, 1000 Hz on the double pendulum,
# batched by mujoco.batch) is asserted by tests/test_cli_and_examples.py's MuJoCo demo run.


def test_the_held_batch_is_a_plain_mujoco_loop_state_by_state(rng):
    """The batch path (one vectorised controller call per period, mujoco.batch stepping) equals a
    loop over one MjData holding the controller's force for each period."""
    model, ctrl = _case("gimbal")
    qpos, qvel = _random_qpos(model, rng, 3), rng.standard_normal((3, model.nv))
    out = hm.rollout(model, ctrl, qpos, qvel, t_final=0.2, control_dt=0.004, save_every=round(0.2 / model.opt.timestep))
    for i in range(3):
        data = _forward(model, qpos[i], qvel[i])
        for _ in range(50):
            data.qfrc_applied[:] = ctrl.qfrc(model, data)
            for _ in range(round(0.004 / model.opt.timestep)):
                mujoco.mj_step(model, data)
            mujoco.mj_forward(model, data)
        np.testing.assert_allclose(out.qpos[-1, i], data.qpos, atol=1e-12)


@pytest.mark.parametrize("name", ["aerial_robot", "double_pendulum", "satellite"])
def test_ctrl_realises_the_generalised_force_through_the_actuators(name, rng):
    model, ctrl = _case(name)
    data = _forward(model, _random_qpos(model, rng, 1)[0], rng.standard_normal(model.nv))
    want = ctrl.qfrc(model, data)
    data.ctrl[:] = ctrl.ctrl(model, data)
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(data.qfrc_actuator, want, atol=1e-10 * max(1.0, np.abs(want).max()))


def test_an_underactuated_model_is_refused_by_ctrl_naming_the_free_dofs(rng):
    xml = MIXED.replace("</mujoco>", '<actuator><motor joint="hinge"/><motor joint="slide"/></actuator></mujoco>')
    model = mujoco.MjModel.from_xml_string(xml)
    nav, D = hm.design_gains(hm.layout(model).group, np.eye(model.nv), 2.0)
    ctrl = hm.TrackingController(model, GroupCurveFromPosition(_mixed_position, hm.layout(model).group), nav=nav,
                                 damping=D)
    data = _forward(model, _random_qpos(model, rng, 1)[0], np.zeros(model.nv))
    with pytest.raises(ValueError, match=r"root\[vx\].*ball\[wz\]"):
        ctrl.ctrl(model, data)
    with pytest.raises(ValueError, match="no actuators"):
        _case("mixed")[1].ctrl(_mixed_model(), data)


def test_bad_models_and_states_are_refused_at_the_boundary():
    model, ctrl = _case("double_pendulum")
    nav, D = hm.design_gains(ctrl.group, np.eye(6), 2.0)
    with pytest.raises(ValueError, match="model must be a mujoco.MjModel"):
        hm.TrackingController("model.xml", ctrl.reference, nav=nav, damping=D)
    with pytest.raises(ValueError, match="nav"):
        hm.TrackingController(model, ctrl.reference, nav=SO3Trace(), damping=D)
    with pytest.raises(ValueError, match="damping"):
        hm.TrackingController(model, ctrl.reference, nav=nav, damping=-np.eye(6))
    eq = mujoco.MjModel.from_xml_string(MIXED.replace("</worldbody>", "</worldbody><equality><weld body1='finger'/></equality>"))
    with pytest.raises(ValueError, match="equality constraint"):
        hm.TrackingController(eq, ctrl.reference, nav=nav, damping=D)
    with pytest.raises(ValueError, match="one ball joint"):
        hm.SatelliteController(model, FigureEight(), kp=1.0, kd=1.0)
    qpos, qvel = np.tile([1.0, 0, 0, 0], 2), np.zeros(6)
    with pytest.raises(ValueError, match="quaternion of joint 'shoulder' must be unit"):
        hm.rollout(model, ctrl, 1.1 * qpos, qvel, t_final=0.01)
    with pytest.raises(ValueError, match="control_dt"):
        hm.rollout(model, ctrl, qpos, qvel, t_final=0.01, control_dt=0.0015)
    with pytest.raises(ValueError, match="save_every = 50 must not exceed"):
        hm.rollout(model, ctrl, qpos, qvel, t_final=0.01, save_every=50)
    with pytest.raises(ValueError, match="qvel0"):
        hm.rollout(model, ctrl, qpos, np.zeros(5), t_final=0.01)
    with pytest.raises(ValueError, match="not the controller's model"):
        hm.rollout(hm.load("gimbal"), ctrl, qpos, qvel, t_final=0.01)
    # float32-level quaternion error is projected and used, not refused
    out = hm.rollout(model, ctrl, qpos * (1 + 3e-7), qvel, t_final=0.01)
    assert out.finite.all()
    with pytest.raises(ValueError, match="name must be one of"):
        hm.load("quadrotor")


def test_homtracks_plants_and_mujoco_agree_under_the_same_open_loop_torques(rng):
    """The aerial robot (gravity, body wrench), the Euler-Poincare rigid body (ball joint) and the
    satellite's Euler equations: MuJoCo's qacc equals homtrack's plant acceleration pointwise, and
    a 2 s open-loop run under a time-varying torque (held per step) agrees to round-off."""
    from homtrack import satellite
    from homtrack.lie.aerial import AerialRobot

    robot = AerialRobot()
    model = hm.load("aerial_robot")
    for _ in range(3):
        qpos, qvel = _random_qpos(model, rng, 1)[0], 2.0 * rng.standard_normal(6)
        wrench = rng.standard_normal(6)
        data = _forward(model, qpos, qvel)
        data.ctrl[:] = wrench  # unit-gear motors at the hub site: the body-frame wrench
        mujoco.mj_forward(model, data)
        g = hm.to_group(hm.layout(model), qpos)
        expect = robot.physical_acceleration(g, jnp.asarray(qvel), jnp.asarray(wrench[:3]), jnp.asarray(wrench[3:]))
        np.testing.assert_allclose(data.qacc, expect, atol=1e-12)
    sat = hm.load("satellite")
    J1, J3 = 1.0, 0.6
    for _ in range(3):
        qpos, qvel = _random_qpos(sat, rng, 1)[0], 2.0 * rng.standard_normal(3)
        tau = rng.standard_normal(2)
        data = _forward(sat, qpos, qvel)
        data.ctrl[:] = tau
        mujoco.mj_forward(sat, data)
        np.testing.assert_allclose(data.qacc, satellite.acceleration(jnp.asarray(qvel), jnp.asarray(tau), J1, J3),
                                   atol=1e-12)
        np.testing.assert_allclose(data.qacc, acceleration(SO3(), jnp.asarray(qvel), jnp.append(tau, 0.0),
                                                           jnp.diag(jnp.array([J1, J1, J3]))), atol=1e-12)
    # Trajectories: a free rigid body under tau(t) = (sin t, cos 2t, 0), MuJoCo RK4 vs RKMK4.
    h, steps = 1e-3, 2000
    qpos, qvel = _random_qpos(sat, rng, 1)[0], np.array([0.5, -1.0, 0.8])
    data = _forward(sat, qpos, qvel)
    for k in range(steps):
        mujoco.mj_forward(sat, data)
        data.ctrl[:] = [np.sin(data.time), np.cos(2 * data.time)]
        mujoco.mj_step(sat, data)
    I = jnp.diag(jnp.array([J1, J1, J3]))
    field = lambda t, R, w: acceleration(SO3(), w, jnp.stack([jnp.sin(t), jnp.cos(2 * t), 0.0]), I)  # noqa: E731

    def body(c, k):
        # the same zero-order hold per step as the MuJoCo loop above
        t = k * h
        R, w = rkmk_step(RK4, SO3(), lambda ctx, R_, w_: field(t, R_, w_), lambda s: None, *c, h)
        return (R, w), None

    R, w = jax.lax.scan(body, (hm.to_group(hm.layout(sat), qpos), jnp.asarray(qvel)), jnp.arange(steps))[0]
    # MuJoCo's RK4 of a ball joint and homtrack's RKMK4 agree to round-off here (6e-15, 2e-14 measured).
    np.testing.assert_allclose(np.asarray(hm.to_group(hm.layout(sat), data.qpos)), np.asarray(R), atol=1e-12)
    np.testing.assert_allclose(data.qvel, np.asarray(w), atol=1e-12)
