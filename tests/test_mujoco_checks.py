"""What MuJoCo would let pass silently is refused or warned of: non-finite and stale MjData,
disabled actuation, contacts during a rollout, servos the controller does not own, hinges whose
range spans more than a turn, and underactuated models (with a message that says what fits)."""

from __future__ import annotations

import warnings

import jax.numpy as jnp
import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

import homtrack.mujoco as hm  # noqa: E402
from homtrack.lie.groups import SO2, Rn  # noqa: E402
from homtrack.lie.navigation import SO2Cosine  # noqa: E402
from homtrack.lie.references import GroupCurveFromPosition  # noqa: E402
from homtrack.quadrotor import Hover  # noqa: E402

HINGE = """<mujoco><compiler angle="radian"/><option timestep="0.002" integrator="RK4" gravity="0 0 0">{flags}</option>
<worldbody>{floor}<body pos="0 0 {height}"><joint name="h" type="hinge" axis="0 0 1" {joint}/>
<geom type="capsule" fromto="0 0 0 0.3 0 0" size=".05" mass="1"/></body></worldbody>
<actuator>{actuators}</actuator></mujoco>"""


def _hinge(flags="", floor="", height=1.0, joint="", actuators='<motor joint="h"/>'):
    return mujoco.MjModel.from_xml_string(HINGE.format(flags=flags, floor=floor, height=height, joint=joint,
                                                       actuators=actuators))


def _controller(model, factors=None, **kw):
    ref = GroupCurveFromPosition(lambda t: SO2().exp(0.5 * jnp.sin(t) * jnp.ones(1)), SO2())
    return hm.TrackingController(model, ref, nav=SO2Cosine(4.0), damping=np.eye(1) * 4.0, factors=factors, **kw)


def test_non_finite_and_stale_data_are_refused_naming_the_field():
    model = _hinge()
    ctrl = _controller(model)
    data = mujoco.MjData(model)
    with pytest.raises(ValueError, match="mj_forward"):
        ctrl.qfrc(model, data)  # no mj_forward yet: the mass matrix is zeros
    mujoco.mj_forward(model, data)
    assert np.all(np.isfinite(ctrl.qfrc(model, data)))
    data.qpos[0] = np.nan
    with pytest.raises(ValueError, match=r"data.qpos is not finite at indices \[0\]"):
        ctrl.qfrc(model, data)
    data.qpos[0], data.time = 0.0, np.inf
    with pytest.raises(ValueError, match="data.time is not finite"):
        ctrl.qfrc(model, data)
    quad = hm.load("crazyflie")
    flyer = hm.MultirotorController(quad, Hover())
    qdata = mujoco.MjData(quad)
    qdata.qvel[4] = np.nan
    with pytest.raises(ValueError, match=r"data.qvel is not finite at indices \[4\]"):
        flyer.command(quad, qdata)


def test_disabled_actuation_is_refused_where_mujoco_would_skip_the_controller():
    model = _hinge(flags='<flag actuation="disable"/>')
    ctrl = _controller(model)
    with pytest.raises(ValueError, match="skips the control callback"):
        hm.rollout(model, ctrl, [0.0], [0.0], t_final=0.1)
    out = hm.rollout(model, ctrl, [0.0], [0.0], t_final=0.1, control_dt=0.002)  # qfrc_applied still acts
    assert out.finite.all()
    quad = hm.load("crazyflie")
    quad.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_ACTUATION)
    qpos, qvel = hm.hover_states(np.random.default_rng(0), 2)
    with pytest.raises(ValueError, match="ignores ctrl"):
        hm.rollout(quad, hm.MultirotorController(quad, Hover()), qpos, qvel, t_final=0.1, control_dt=0.002)


@pytest.mark.parametrize("control_dt", [None, 0.002])
def test_contacts_during_a_rollout_are_warned_of(control_dt):
    floor = '<body name="ground"><geom type="plane" size="2 2 .1"/></body>'
    model = _hinge(floor=floor, height=0.02)  # the link lies in the floor
    with pytest.warns(RuntimeWarning, match="contacts acted in 1 of 1 rollouts"):
        hm.rollout(model, _controller(model), [0.0], [0.0], t_final=0.1, control_dt=control_dt)
    model = _hinge(floor=floor, height=1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        hm.rollout(model, _controller(model), [0.0], [0.0], t_final=0.1, control_dt=control_dt)


def test_qfrc_compensates_the_models_own_servos():
    """A position servo (kp 100, kv 10) left at ctrl = 0 pulls the hinge home; ``qfrc`` subtracts
    what it applies (``qfrc_actuator`` at the current state), so in continuous time the arm moves
    as it does without the servo, to round-off. Held, the servo's force is compensated at each
    period's start only: the gap is first order in the period (halves with it)."""
    bare, servo = _hinge(), _hinge(actuators='<position joint="h" kp="100" kv="10" ctrlrange="-1 1"/>')
    runs = [hm.rollout(m, _controller(m), [0.3], [0.0], t_final=8.0) for m in (bare, servo)]
    assert runs[0].position_error[-1, 0] < 1e-3
    assert np.abs(runs[1].qpos - runs[0].qpos).max() < 1e-10
    gaps = []
    for h in (0.004, 0.002):
        with pytest.warns(RuntimeWarning, match="faster than the hold"):  # the servo is, and the gap is what is asserted
            held = [hm.rollout(m, _controller(m), [0.3], [0.0], t_final=8.0, control_dt=h) for m in (bare, servo)]
        gaps.append(np.abs(held[1].qpos - held[0].qpos).max())
    assert gaps[0] / gaps[1] == pytest.approx(2.0, rel=0.15), gaps


def test_a_hinge_whose_range_spans_more_than_a_turn_is_warned_of_as_so2():
    wide = 'limited="true" range="-6.5 6.5"'
    with pytest.warns(RuntimeWarning, match="wider than a full turn"):
        _controller(_hinge(joint=wide), factors={"h": "SO2"})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _controller(_hinge(joint='limited="true" range="-2.9 2.9"'), factors={"h": "SO2"})
        _interval_controller(_hinge(joint=wide), 0.0)  # the default, Rn(1): no turn to confuse


def _interval_controller(model, target, factors=None):
    lay = hm.layout(model, factors)
    if lay.group == SO2():
        ref = GroupCurveFromPosition(lambda t: SO2().exp(jnp.array([target]) + 0.0 * t), SO2())
    else:
        ref = GroupCurveFromPosition(lambda t: jnp.array([target]) + 0.0 * t, Rn(1))
    nav, damping = hm.design_gains(lay.group, np.eye(1) * 0.03, rate=3.0)
    return hm.TrackingController(model, ref, nav=nav, damping=damping, factors=factors)


def test_a_limited_hinge_goes_the_long_way_inside_its_range():
    """A hinge limited to +-2.9 rad, from -2.7 to +2.7: as Rn(1) (the default for a limited
    hinge) it crosses 0 and reaches the target without touching the limit; as SO2 it takes the
    short way through pi and sticks at the limit."""
    model = _hinge(joint='limited="true" range="-2.9 2.9"')
    assert hm.layout(model).group == Rn(1) and hm.layout(model, {"h": "SO2"}).group == SO2()
    out = hm.rollout(model, _interval_controller(model, 2.7), [-2.7], [0.0], t_final=8.0, save_every=1)
    assert out.position_error[-1, 0] < 1e-6
    assert np.abs(out.qpos).max() < 2.9 - 1e-3
    stuck = hm.rollout(model, _interval_controller(model, 2.7, {"h": "SO2"}), [-2.7], [0.0], t_final=8.0)
    assert stuck.position_error[-1, 0] > 0.5 and stuck.qpos[-1, 0, 0] < -2.85


def test_a_reference_outside_a_joints_range_and_bad_factors_are_refused():
    model = _hinge(joint='limited="true" range="-2.9 2.9"')
    ref = GroupCurveFromPosition(lambda t: 3.2 * jnp.sin(t) * jnp.ones(1), Rn(1))
    nav, damping = hm.design_gains(Rn(1), np.eye(1) * 0.03, rate=3.0)
    ctrl = hm.TrackingController(model, ref, nav=nav, damping=damping)
    with pytest.raises(ValueError, match=r"leaves joint 'h'\'s range \[-2.9, 2.9\] at t = 1.1"):
        hm.rollout(model, ctrl, [0.0], [0.0], t_final=2.0)
    hm.rollout(model, ctrl, [0.0], [0.0], t_final=1.0)  # inside the range until then
    for factors, match in (({"elbow": "Rn"}, "no joint 'elbow'"), ({"h": "R1"}, "must be one of")):
        with pytest.raises(ValueError, match=match):
            hm.layout(model, factors)
    slide = mujoco.MjModel.from_xml_string(HINGE.replace('type="hinge"', 'type="slide"').format(
        flags="", floor="", height=1.0, joint="", actuators=""))
    with pytest.raises(ValueError, match="only hinges"):
        hm.layout(slide, {"h": "SO2"})


def test_an_underactuated_model_is_told_what_it_cannot_produce_and_what_fits():
    """The X2-like model through the joint controller's ctrl: the message counts the reachable
    directions, names the free joint's degrees of freedom, and points to the multirotor
    controller; an unnamed free joint is named by its body."""
    from homtrack.lie.references import GroupCurveFromPosition as Curve
    from homtrack.lie.groups import SO3, Product, Rn

    text = open(hm.model_path("x2")).read().replace('<freejoint name="pose"/>', "<freejoint/>")
    model = mujoco.MjModel.from_xml_string(text)
    assert hm.layout(model).names == ("x2.free",)
    group = Product(Rn(3), SO3())
    ref = Curve(lambda t: (jnp.zeros(3) + 0.0 * t, jnp.eye(3)), group)
    nav, damping = hm.design_gains(group, np.eye(6), rate=2.0)
    ctrl = hm.TrackingController(model, ref, nav=nav, damping=damping)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    with pytest.raises(ValueError, match=r"reach 3 of the 6 directions.*x2\.free\[v.*MultirotorController") as info:
        ctrl.ctrl(model, data)
    assert "qfrc_applied" not in str(info.value)
    arm = _hinge(actuators="")
    arm_ctrl, arm_data = _controller(arm), mujoco.MjData(arm)
    mujoco.mj_forward(arm, arm_data)
    with pytest.raises(ValueError, match="no actuators"):
        arm_ctrl.ctrl(arm, arm_data)


def test_dry_friction_is_refused_naming_the_joint_unless_accepted():
    """MuJoCo applies frictionloss through its constraint solver; the controller cannot cancel
    it, so it is refused (naming the joint, the value and the remedy) or, if accepted, measured:
    0.2 N m on the hinge leaves an error, and with it removed the hinge tracks."""
    model = _hinge(joint='frictionloss="0.2"')
    with pytest.raises(ValueError, match=r"dry friction.*h \(0.2\).*dof_frictionloss\[:\] = 0"):
        _controller(model)
    with pytest.raises(ValueError, match="'refuse' or 'ignore'"):
        _controller(model, frictionloss="cancel")
    stalled = hm.rollout(model, _controller(model, frictionloss="ignore"), [0.3], [0.0], t_final=8.0)
    model.dof_frictionloss[:] = 0.0
    tracked = hm.rollout(model, _controller(model), [0.3], [0.0], t_final=8.0)
    assert stalled.position_error[-1, 0] > 1e-3 > 10 * tracked.position_error[-1, 0]


def test_quaternion_order_is_explicit_and_the_identity_in_the_other_order_is_warned_of():
    """MuJoCo's qpos is (w, x, y, z); splines take quat_order (scipy's (x, y, z, w) by default).
    The same waypoints in either order give the same spline, and the identity written in the
    other order (an exact half-turn as read) is warned of in both places."""
    from homtrack.lie.groups import SO3
    from homtrack.splines import GroupSpline

    rng = np.random.default_rng(3)
    xyzw = rng.normal(size=(4, 4))
    xyzw /= np.linalg.norm(xyzw, axis=1, keepdims=True)
    times = np.arange(4.0)
    a = GroupSpline(SO3(), times, xyzw)
    b = GroupSpline(SO3(), times, np.concatenate([xyzw[:, 3:], xyzw[:, :3]], 1), quat_order="wxyz")
    np.testing.assert_allclose(np.asarray(a(jnp.asarray(1.3))[0]), np.asarray(b(jnp.asarray(1.3))[0]), atol=1e-12)
    with pytest.raises(ValueError, match="quat_order"):
        GroupSpline(SO3(), times, xyzw, quat_order="zyxw")
    flipped = xyzw.copy()
    flipped[0] = (1.0, 0.0, 0.0, 0.0)  # MuJoCo's identity, read as scipy's: a half-turn about x
    with pytest.warns(RuntimeWarning, match=r"\(1, 0, 0, 0\).*half-turn"):
        GroupSpline(SO3(), times, flipped)
    quad = hm.load("crazyflie")
    with pytest.warns(RuntimeWarning, match=r"joint 'pose'.*\(0, 0, 0, 1\).*half-turn"):
        hm.rollout(quad, hm.MultirotorController(quad, Hover()), [0, 0, 1, 0, 0, 0, 1], np.zeros(6), t_final=0.01)


ARM = """<mujoco><compiler angle="radian"/><option timestep="{h}" integrator="{integ}" gravity="0 0 -9.81"/>
<worldbody><body pos="0 0 1"><joint name="h" type="hinge" axis="0 1 0" damping="0.5" armature="0.01"/>
<geom type="capsule" fromto="0 0 0 0.3 0 0" size=".05" mass="1"/></body></worldbody>
<actuator><position joint="h" kp="100" kv="10"/></actuator></mujoco>"""


def _track_sinusoid(h, integ, use_ctrl, compensate=True):
    """The worst error over t in [4, 6] s of a damped hinge on a position servo tracking a
    sinusoid, the controller in the callback writing qfrc_applied or ctrl. ``compensate=False``
    builds the controller for RK4 (no implicit terms) and then switches the integrator."""
    model = mujoco.MjModel.from_xml_string(ARM.format(h=h, integ=integ if compensate else "RK4"))
    ref = GroupCurveFromPosition(lambda t: SO2().exp(0.5 * jnp.sin(t) * jnp.ones(1)), SO2())
    nav, damping = hm.design_gains(SO2(), np.eye(1) * 0.04, rate=6.0)
    ctrl = hm.TrackingController(model, ref, nav=nav, damping=damping)
    model.opt.integrator = getattr(mujoco.mjtIntegrator, "mjINT_" + integ.upper())
    data = mujoco.MjData(model)
    data.qpos[0] = 0.3

    def callback(m, d):
        if use_ctrl:
            d.ctrl[:] = ctrl.ctrl(m, d)
        else:
            d.qfrc_applied[:] = ctrl.qfrc(m, d)

    mujoco.set_mjcb_control(callback)
    try:
        worst = 0.0
        for _ in range(int(round(6.0 / h))):
            mujoco.mj_step(model, data)
            if data.time > 4.0:
                worst = max(worst, ctrl.errors(data)[0])
    finally:
        mujoco.set_mjcb_control(None)
    return worst


@pytest.mark.parametrize("use_ctrl", [False, True])
def test_implicit_integrators_realise_the_design_acceleration_in_their_step(use_ctrl):
    """With the integrator's implicit damping in the force (``(M - h D) a``: joint damping, the
    servo's kv), implicitfast's step and Euler's both become explicit Euler of the design closed
    loop: the same errors to round-off, first order in h, against 43x more under implicitfast
    without it (its kv eaten by MuJoCo's implicit step). RK4 needs nothing: 3e-10."""
    fast = [_track_sinusoid(h, "implicitfast", use_ctrl) for h in (0.004, 0.002)]
    euler = [_track_sinusoid(h, "Euler", use_ctrl) for h in (0.004, 0.002)]
    np.testing.assert_allclose(fast, euler, rtol=1e-9)
    assert fast[0] / fast[1] == pytest.approx(2.0, rel=0.02) and fast[1] < 2e-4
    assert _track_sinusoid(0.002, "implicitfast", use_ctrl, compensate=False) > 20 * fast[1]
    assert _track_sinusoid(0.002, "RK4", use_ctrl) < 1e-9


def test_implicit_terms_the_controller_leaves_out_are_warned_of():
    text = ARM.format(h=0.002, integ="implicit")
    model = mujoco.MjModel.from_xml_string(text)
    with pytest.warns(RuntimeWarning, match="Coriolis terms of integrator implicit"):
        hm.TrackingController(model, GroupCurveFromPosition(lambda t: SO2().exp(0.0 * t * jnp.ones(1)), SO2()),
                              nav=SO2Cosine(1.0), damping=np.eye(1))
