"""Multirotors in MuJoCo (homtrack.mujoco.multirotor): the vehicle read from the model against
MuJoCo's own mass matrix and actuator forces, the mixer, the rank-3 cascade's exact thrust
direction, agreement with homtrack.quadrotor, and recovery from random attitudes."""

from __future__ import annotations

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

import jax.numpy as jnp  # noqa: E402

import homtrack.mujoco as hm  # noqa: E402
from homtrack.core.so import hat  # noqa: E402
from homtrack.quadrotor import CascadeGains, Hover, cascade_wrench, crazyflie  # noqa: E402

# A vehicle with a welded child body (a battery off-centre) and a thruster on a tilted site whose
# gear turns its force back onto the body's z axis: the reading must compose bodies and frames.
COMPOSITE = """
<mujoco><option timestep="0.002" integrator="RK4"><flag contact="disable"/></option>
<worldbody><body name="frame" pos="0 0 1"><freejoint/>
  <inertial pos="0.01 -0.02 0.03" mass="0.8" fullinertia="0.011 0.013 0.02 0.001 -0.0005 0.0007"/>
  <body name="battery" pos="0.03 0.01 -0.02" euler="0 0 30">
    <inertial pos="0 0.01 0" mass="0.3" diaginertia="0.001 0.002 0.0025"/></body>
  <site name="r1" pos=".15 .15 0"/><site name="r2" pos=".15 -.15 0"/>
  <site name="r3" pos="-.15 -.15 0"/><site name="r4" pos="-.15 .15 0" euler="90 0 0"/>
</body></worldbody>
<actuator>
  <motor site="r1" gear="0 0 1 0 0 .02" ctrlrange="0 8"/>
  <motor site="r2" gear="0 0 1 0 0 -.02" ctrlrange="0 8"/>
  <motor site="r3" gear="0 0 2 0 0 .04" ctrlrange="0 4"/>
  <motor site="r4" gear="0 1 0 0 -.02 0" ctrlrange="0 8" forcerange="0 7"/>
</actuator></mujoco>"""


# MuJoCo Menagerie's Crazyflie 2 (bitcraze_crazyflie_2/cf2.xml) as written there, its meshes left
# out: a body thrust and three pure body moments, all at one site at the centre of mass
CF2_WRENCH = """<mujoco model="cf2">
  <option integrator="RK4" density="1.225" viscosity="1.8e-5"/>
  <compiler inertiafromgeom="false" autolimits="true"/>
  <worldbody>
    <body name="cf2" pos="0 0 0.1">
      <freejoint/>
      <inertial pos="0 0 0" mass="0.027" diaginertia="2.3951e-5 2.3951e-5 3.2347e-5"/>
      <geom type="box" size="0.03 0.03 0.01" contype="0" conaffinity="0"/>
      <site name="actuation" size="0.001"/>
    </body>
  </worldbody>
  <actuator>
    <motor ctrlrange="0 0.35" gear="0 0 1 0 0 0" site="actuation" name="body_thrust"/>
    <motor ctrlrange="-0.00001 0.00001" gear="0 0 0 -1 0 0" site="actuation" name="x_moment"/>
    <motor ctrlrange="-0.00001 0.00001" gear="0 0 0 0 -1 0" site="actuation" name="y_moment"/>
    <motor ctrlrange="-0.00001 0.00001" gear="0 0 0 0 0 -1" site="actuation" name="z_moment"/>
  </actuator>
</mujoco>"""


def _models():
    return {"x2": hm.load("x2"), "crazyflie": hm.load("crazyflie"),
            "composite": mujoco.MjModel.from_xml_string(COMPOSITE), "cf2": mujoco.MjModel.from_xml_string(CF2_WRENCH)}


@pytest.mark.parametrize("name", ["x2", "crazyflie", "composite", "cf2"])
def test_the_vehicle_read_from_the_model_is_mujocos_mass_matrix_and_actuator_forces(name, rng):
    """Mass, centre of mass and full inertia against MuJoCo's mass matrix of the free joint
    (``M_vv = m I``, ``M_vw = -m hat(c)``, ``M_ww = J_c + m hat(c)^T hat(c)`` at the identity), and
    the allocation against ``qfrc_actuator`` (world force, body torque about the origin) at
    random attitudes and controls."""
    model = _models()[name]
    v = hm.multirotor(model)
    data = mujoco.MjData(model)
    data.qpos[:] = (0, 0, 0, 1, 0, 0, 0)
    mujoco.mj_forward(model, data)
    M = hm.mass_matrix(model, data)
    m, c, J = v.mass, np.asarray(v.com), np.asarray(v.J)
    np.testing.assert_allclose(M[:3, :3], m * np.eye(3), atol=1e-12)
    np.testing.assert_allclose(M[:3, 3:], -m * hat(jnp.asarray(c)), atol=1e-12)
    np.testing.assert_allclose(M[3:, 3:], J + m * np.asarray(hat(jnp.asarray(c)).T @ hat(jnp.asarray(c))), atol=1e-12)
    A = np.asarray(v.allocation)
    lo, hi = np.asarray(v.lower), np.asarray(v.upper)
    for _ in range(20):
        q = rng.normal(size=4)
        data.qpos[:] = np.concatenate([rng.normal(size=3), q / np.linalg.norm(q)])
        T = lo + (hi - lo) * rng.uniform(size=model.nu)
        data.ctrl[:] = np.asarray(v.to_ctrl(jnp.asarray(T)))
        mujoco.mj_forward(model, data)
        R = data.xmat[1].reshape(3, 3)
        F, tau_origin = data.qfrc_actuator[:3], data.qfrc_actuator[3:]
        wrench = A @ T
        np.testing.assert_allclose(F, wrench[0] * R[:, 2], atol=1e-12)
        np.testing.assert_allclose(tau_origin - np.cross(c, R.T @ F), wrench[1:], atol=1e-12)


def test_the_ranges_and_ranks_read_from_the_models():
    x2, cf, comp, cf2 = (hm.multirotor(m) for m in _models().values())
    assert cf2.max_thrust == pytest.approx(0.35) and cf2.upper[1:] == (1e-5,) * 3
    assert not x2.yaw and cf.yaw and comp.yaw
    np.testing.assert_allclose(x2.yaw_constraint, [-0.0201 / 0.18, 0.0, 1.0], atol=1e-12)
    assert x2.max_thrust == pytest.approx(52.0) and cf.max_thrust == pytest.approx(4 * 0.14375)
    # ctrlrange times the gear's force, then forcerange: (0, 4) at gear 2 is (0, 8) N; (0, 8) cut to (0, 7)
    np.testing.assert_allclose(comp.upper, [8.0, 8.0, 4.0, 7.0])
    np.testing.assert_allclose(np.asarray(comp.allocation)[0], [1.0, 1.0, 2.0, 1.0])


@pytest.mark.parametrize("name", ["x2", "crazyflie", "composite", "cf2"])
def test_the_mixer_realises_every_feasible_wrench(name, rng):
    """Feasible actuator forces' wrench ``A T`` is realised exactly by the mixer (at rank 3 its
    thrust and roll and pitch torques; yaw follows the allocation)."""
    v = hm.multirotor(_models()[name])
    A = np.asarray(v.allocation)
    lo, hi = np.asarray(v.lower), np.asarray(v.upper)
    rows = slice(0, 4) if v.yaw else slice(0, 3)
    for _ in range(200):
        w = A @ (lo + (hi - lo) * rng.uniform(0.01, 0.99, size=A.shape[1]))
        T = np.asarray(v.mix(jnp.asarray(w[0]), jnp.asarray(w[1:])))
        assert np.all(T >= lo - 1e-12) and np.all(T <= hi + 1e-12)
        np.testing.assert_allclose((A @ T)[rows], w[rows], rtol=1e-10, atol=1e-12)


def test_a_thrust_and_three_body_moments_mix_channel_by_channel_tilt_first(rng):
    """Menagerie's Crazyflie 2 (a body thrust and three body moments): each actuator one
    wrench component. Beyond the moment limits the roll and pitch torque keeps its direction
    (scaled into its box), and thrust and yaw torque are clipped, each on its own."""
    v = hm.multirotor(_models()["cf2"])
    assert v.channels == (0, 1, 2, 3) and v.yaw
    np.testing.assert_array_equal(np.asarray(v.allocation), np.diag([1.0, -1.0, -1.0, -1.0]))
    A = np.asarray(v.allocation)
    for _ in range(200):
        f = rng.uniform(-0.2, 0.6)
        M = rng.normal(size=3) * 3e-5
        T = np.asarray(v.mix(jnp.asarray(f), jnp.asarray(M)))
        assert np.all(T >= np.asarray(v.lower) - 1e-15) and np.all(T <= np.asarray(v.upper) + 1e-15)
        got = A @ T
        assert got[0] == pytest.approx(np.clip(f, 0.0, 0.35), abs=1e-15)
        assert got[3] == pytest.approx(np.clip(M[2], -1e-5, 1e-5), abs=1e-18)
        k = min(1.0, 1e-5 / np.abs(M[:2]).max())
        np.testing.assert_allclose(got[1:3], k * M[:2], rtol=1e-12, atol=1e-20)


def test_pure_moment_actuators_beside_thrusters_are_refused():
    xml = CF2_WRENCH.replace('<motor ctrlrange="0 0.35" gear="0 0 1 0 0 0" site="actuation" name="body_thrust"/>',
                             '<motor ctrlrange="0 0.2" gear="0 0 1 0 0 0" site="actuation" name="a"/>'
                             '<motor ctrlrange="0 0.2" gear="0 0 1 0 0 0" site="actuation" name="b"/>')
    with pytest.raises(ValueError, match="pure body-moment actuators"):
        hm.multirotor(mujoco.MjModel.from_xml_string(xml))


@pytest.mark.slow
def test_menageries_crazyflie_flies_on_gains_designed_for_its_moment_limits():
    """Its moments are limited to 1e-5 N m (0.42 rad/s^2 of roll): with the Hummingbird's gains no
    controller keeps it in the air even from a 0.1 rad tilt, and gains designed for its authority
    (``design.quadrotor``: position 0.5 rad/s, tilt 2 rad/s) bring 20 such starts to hover."""
    from homtrack import design
    from homtrack.design import Spec

    model = _models()["cf2"]
    rng = np.random.default_rng(1)
    n = 20
    qpos = np.zeros((n, 7))
    qpos[:, :3] = [0.0, 0.0, 1.0] + 0.1 * rng.normal(size=(n, 3))
    ang = 0.1 * rng.normal(size=(n, 3))
    th = np.linalg.norm(ang, axis=1, keepdims=True)
    qpos[:, 3:4], qpos[:, 4:] = np.cos(th / 2), np.sin(th / 2) * ang / th
    qvel = np.zeros((n, 6))
    fast = hm.rollout(model, hm.MultirotorController(model, Hover((0.0, 0.0, 1.0))), qpos, qvel, t_final=10.0,
                      control_dt=0.002)
    assert fast.position_error[-1].min() > 10.0  # fallen
    gains = design.quadrotor(Spec(0.5, 1.0), Spec(2.0, 0.9), Spec(1.0, 1.0)).gains["gains"]
    slow = hm.rollout(model, hm.MultirotorController(model, Hover((0.0, 0.0, 1.0)), gains=gains), qpos, qvel,
                      t_final=20.0, control_dt=0.002)
    assert slow.converged(0.02).all() and slow.position_error.max() < 2.0, slow.position_error[-1].max()


def test_the_crazyflie_model_is_homtrack_quadrotors_crazyflie(rng):
    """Special and general agree: the Crazyflie model read by :func:`multirotor` mixes as
    :func:`homtrack.quadrotor.crazyflie` does (saturated wrenches included), and
    :class:`MultirotorController` commands what the cascade and that mixer command."""
    model = hm.load("crazyflie")
    v, quad = hm.multirotor(model), crazyflie()
    np.testing.assert_allclose(np.asarray(v.allocation), quad.allocation(), atol=1e-15)
    np.testing.assert_allclose(np.diag(np.asarray(v.J)), quad.J, rtol=1e-12)
    for _ in range(200):
        f, M = rng.uniform(-0.2, 0.8), rng.normal(size=3) * np.array([3e-3, 3e-3, 1e-3])
        np.testing.assert_allclose(np.asarray(v.mix(jnp.asarray(f), jnp.asarray(M))),
                                   np.asarray(quad.mix(jnp.asarray(f), jnp.asarray(M))), rtol=1e-9, atol=1e-15)
    ref = Hover((0.2, -0.1, 1.3), heading=0.4)
    ctrl = hm.MultirotorController(model, ref)
    qpos, qvel = hm.hover_states(rng, 64, upside_down=8, rate_std=2.0)
    qvel[:, :3] = rng.normal(size=(64, 3))
    got = np.asarray(ctrl.command_batch(0.0, qpos, qvel))
    for i in range(64):
        g = hm.to_group(ctrl.layout, jnp.asarray(qpos[i]))
        f, M = cascade_wrench(quad, CascadeGains(), g, jnp.asarray(qvel[i]), ref(jnp.asarray(0.0)))
        np.testing.assert_allclose(got[i], np.asarray(quad.mix(f, M)), rtol=1e-9, atol=1e-14)


def test_at_rank_3_the_cascade_gives_up_yaw_and_keeps_its_thrust_direction_loop_exact(rng):
    """On the X2-like model (yaw tied to roll), MuJoCo's own angular acceleration under the
    command has the perpendicular part ``omega_dot - (omega_dot . b3) b3`` that the cascade's
    thrust-direction loop asks for (the unconstrained cascade's), with the commanded thrust:
    only the acceleration about ``b3`` (yaw) differs. Unsaturated states, air drag off."""
    model = hm.load("x2")
    model.opt.density, model.opt.viscosity = 0.0, 0.0
    v = hm.multirotor(model)
    ref = Hover((0.0, 0.0, 1.0))
    ctrl = hm.MultirotorController(model, ref, vehicle=v)
    data = mujoco.MjData(model)
    J = np.asarray(v.J)
    A = np.asarray(v.allocation)
    checked = 0
    for _ in range(200):
        axis = rng.normal(size=3)
        axis[2] = 0
        angle = rng.uniform(0, 0.05)
        q = np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis / np.linalg.norm(axis)])
        data.qpos[:] = np.concatenate([[0, 0, 1] + 0.02 * rng.normal(size=3), q])
        data.qvel[:] = np.concatenate([0.05 * rng.normal(size=3), 0.05 * rng.normal(size=3)])
        mujoco.mj_forward(model, data)
        g = hm.to_group(ctrl.layout, jnp.asarray(data.qpos))
        from homtrack.mujoco.multirotor import _state

        gc, xi = _state(v, ctrl.layout, jnp.asarray(data.qpos), jnp.asarray(data.qvel))
        f, M_free = cascade_wrench(v, CascadeGains(), gc, xi, ref(jnp.asarray(0.0)))
        T = np.asarray(v.mix(f, M_free))
        if np.any(T <= 1e-9) or np.any(T >= 13 - 1e-9):
            continue  # saturated: the loop is not exact there
        data.ctrl[:] = ctrl.command(model, data)
        if np.any(data.ctrl <= 0) or np.any(data.ctrl >= 13):
            continue
        mujoco.mj_forward(model, data)
        R = np.asarray(g[1])
        b3 = R[:, 2]
        Om = data.qvel[3:]
        want = R @ np.linalg.solve(J, np.asarray(M_free) - np.cross(Om, J @ Om))
        got = R @ data.qacc[3:]
        perp = lambda w: w - (w @ b3) * b3  # noqa: E731
        np.testing.assert_allclose(perp(got), perp(want), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(A[0] @ (data.ctrl * np.asarray(v.gain)), float(f), rtol=1e-12)
        checked += 1
    assert checked >= 100



@pytest.mark.parametrize("controller", ["lee", "tilt", "homtrack_rates"])
def test_at_rank_3_every_controller_gives_up_yaw_as_the_cascade_does(controller, rng):
    """With ``give_up_yaw`` (the default) a baseline on the X2-like model commands the vehicle's
    own attitude turned by the shortest arc onto ``b3_c`` (no yaw error), and MuJoCo's angular
    acceleration perpendicular to ``b3`` is the one its torque asks for: only yaw is given up.
    Without it the mixer drops the yaw of the torque, and the perpendicular part is not kept."""
    from homtrack.mujoco.multirotor import _own_heading, _state
    from homtrack.quadrotor import CONTROLLERS
    from homtrack.quadrotor.control import _outer_loop, _shortest_arc
    from homtrack.quadrotor.flatness import _attitude_jets, _heading_jets, _unit_jets

    model = hm.load("x2")
    model.opt.density, model.opt.viscosity = 0.0, 0.0
    v = hm.multirotor(model)
    ref = Hover((0.0, 0.0, 1.0), heading=0.7)
    wrench, gains_cls = CONTROLLERS[controller]
    gains = gains_cls()
    fair = hm.MultirotorController(model, ref, controller=controller, vehicle=v)
    naive = hm.MultirotorController(model, ref, controller=controller, vehicle=v, give_up_yaw=False)
    data = mujoco.MjData(model)
    J = np.asarray(v.J)
    checked, naive_off = 0, 0.0
    for _ in range(100):
        axis = np.array([*rng.normal(size=2), 0.0])
        angle = rng.uniform(0, 0.05)
        q = np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis / np.linalg.norm(axis)])
        data.qpos[:] = np.concatenate([[0, 0, 1] + 0.02 * rng.normal(size=3), q])
        data.qvel[:] = np.concatenate([0.05 * rng.normal(size=3), 0.05 * rng.normal(size=3)])
        mujoco.mj_forward(model, data)
        g, xi = _state(v, fair.layout, jnp.asarray(data.qpos), jnp.asarray(data.qvel))
        jets = ref(jnp.asarray(0.0))
        psi = _own_heading(v, gains, g, xi, jets)
        own = (jets[0], (psi, 0.0, 0.0))
        (F, F1, F2), *_ = _outer_loop(v, gains.kx, gains.kv, g, xi, own, gains.thrust_limit)
        Rc = np.asarray(_attitude_jets(_unit_jets(F, F1, F2), _heading_jets(own[1]))[0])
        R = np.asarray(g[1])
        np.testing.assert_allclose(Rc, np.asarray(_shortest_arc(R[:, 2], Rc[:, 2])) @ R, atol=1e-9)  # no yaw error
        f, M = wrench(v, gains, g, xi, own)
        T = np.asarray(v.mix(f, M))
        if np.any(T <= 1e-9) or np.any(T >= 13 - 1e-9):
            continue
        Om = data.qvel[3:]
        b3 = R[:, 2]
        perp = lambda w: w - (w @ b3) * b3  # noqa: E731
        want = perp(R @ np.linalg.solve(J, np.asarray(M) - np.cross(Om, J @ Om)))
        for ctrl, kept in ((fair, True), (naive, False)):
            data.ctrl[:] = ctrl.command(model, data)
            mujoco.mj_forward(model, data)
            got = perp(R @ data.qacc[3:])
            if kept:
                np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
            else:
                naive_off = max(naive_off, float(np.abs(got - want).max()))
        checked += 1
    assert checked >= 50
    assert naive_off > 1e-3  # the mixer's dropped yaw moves the tilt too (the heading 0.7 rad off)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["x2", "crazyflie"])
def test_both_models_recover_from_100_random_attitudes_at_their_own_limits(name, rng):
    """100 random attitudes (10 within 0.05 rad of upside down), at rest at the hover point,
    the cascade held at 500 Hz through the tilt-first mixer at the rotors' own limits: every one
    within 0.02 m, 0.02 m/s and 0.02 rad of the reference at 10 s (at rank 3 the attitude error
    is the thrust direction's: yaw is given up). The excursion on the way is bounded."""
    model = hm.load(name)
    ctrl = hm.MultirotorController(model, Hover((0.0, 0.0, 1.0)))
    qpos, qvel = hm.hover_states(np.random.default_rng(7), 100, upside_down=10)
    out = hm.rollout(model, ctrl, qpos, qvel, t_final=10.0, control_dt=0.002)
    assert out.converged(0.02).all(), (out.position_error[-1].max(), out.attitude_error[-1].max())
    assert np.all(out.position_error[0, 10:] < 0.06) and out.attitude_error[0, :10].min() > np.pi - 0.06
    assert out.position_error.max() < 10.0


def test_exactly_upside_down_at_rest_is_the_excluded_equilibrium():
    """The almost-global guarantee leaves out the thrust direction's antipode: the symmetric
    Crazyflie started exactly upside down at rest keeps its attitude and falls, while 0.05 rad
    away it recovers."""
    model = hm.load("crazyflie")
    ctrl = hm.MultirotorController(model, Hover((0.0, 0.0, 1.0)))
    qpos, qvel = hm.hover_states(np.random.default_rng(0), 2, upside_down=2)
    qpos[0, 3:] = (0.0, 1.0, 0.0, 0.0)
    out = hm.rollout(model, ctrl, qpos, qvel, t_final=10.0, control_dt=0.002)
    assert out.attitude_error[-1, 0] == pytest.approx(np.pi, abs=1e-9)
    assert out.converged(0.02).tolist() == [False, True]


@pytest.mark.parametrize("xml, match", [
    ("<mujoco><worldbody><body><joint type='hinge'/><geom size='.1'/></body></worldbody></mujoco>", "one free body"),
    ("<mujoco><option gravity='0 -9.81 0'/><worldbody><body><freejoint/><geom size='.1'/><site name='s'/>"
     "</body></worldbody><actuator><motor site='s' gear='0 0 1 0 0 0' ctrlrange='0 10'/></actuator></mujoco>", "-z"),
    ("<mujoco><worldbody><body><freejoint/><geom size='.1'/><site name='s'/></body></worldbody>"
     "<actuator><motor site='s' gear='1 0 0 0 0 0' ctrlrange='0 10'/></actuator></mujoco>", r"\+z axis"),
    ("<mujoco><worldbody><body><freejoint/><geom size='.1' mass='1'/><site name='a' pos='.1 0 0'/>"
     "<site name='b' pos='-.1 0 0'/></body></worldbody><actuator><motor site='a' gear='0 0 1 0 0 0' ctrlrange='0 10'/>"
     "<motor site='b' gear='0 0 1 0 0 0' ctrlrange='0 10'/></actuator></mujoco>", "cannot tilt"),
])
def test_models_that_are_not_multirotors_are_refused_saying_why(xml, match):
    with pytest.raises(ValueError, match=match):
        hm.multirotor(mujoco.MjModel.from_xml_string(xml))


def test_a_vehicle_that_cannot_lift_itself_or_hover_is_refused():
    four = ("<mujoco><worldbody><body><freejoint/><geom size='.1' mass='{m}' pos='{c} 0 0'/>"
            + "".join(f"<site name='s{i}' pos='{x} {y} 0'/>" for i, (x, y) in enumerate([(.1, .1), (.1, -.1), (-.1, -.1),
                                                                                      (-.1, .1)]))
            + "</body></worldbody><actuator>"
            + "".join(f"<motor site='s{i}' gear='0 0 1 0 0 {d}' ctrlrange='0 5'/>" for i, d in enumerate([.02, -.02, .02,
                                                                                                     -.02]))
            + "</actuator></mujoco>")
    hm.multirotor(mujoco.MjModel.from_xml_string(four.format(m=1.0, c=0.0)))
    with pytest.raises(ValueError, match="cannot lift"):
        hm.multirotor(mujoco.MjModel.from_xml_string(four.format(m=3.0, c=0.0)))
    with pytest.raises(ValueError, match="outside the thrusters' support"):
        hm.multirotor(mujoco.MjModel.from_xml_string(four.format(m=1.0, c=0.3)))
    with pytest.raises(ValueError, match="mixer"):
        hm.multirotor(hm.load("x2"), mixer="fastest")
