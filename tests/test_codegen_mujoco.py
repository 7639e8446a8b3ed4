"""The MuJoCo tracking force as generated C: equal to the JAX path, guarded, and as MuJoCo's
control callback in C the same closed loop as the Python callback's."""

import functools

import mujoco
import numpy as np
import pytest

import homtrack.mujoco as hm
from homtrack.codegen import exports
from homtrack.demos.mujoco import design, random_states
from homtrack.mujoco import native as mn

RATE = 5.0


@functools.cache
def _pair(name):
    """(model, JAX controller, C controller) for a shipped model: the demo's design."""
    model, ctrl = design(name, rate=RATE)
    model.opt.timestep = 2e-3
    c = hm.TrackingController(model, ctrl.reference, nav=ctrl.nav, damping=ctrl.damping, inertia=ctrl.inertia,
                              backend="c")
    return model, ctrl, c


@functools.cache
def _callback(name):
    return mn.NativeCallback(_pair(name)[1])


def _data(model, qpos, qvel, t):
    d = mujoco.MjData(model)
    d.qpos[:], d.qvel[:], d.time = qpos, qvel, t
    mujoco.mj_forward(model, d)
    return d


@pytest.mark.parametrize("name", ["double_pendulum", "aerial_robot"])
def test_the_c_force_is_the_jax_force_on_random_states(name, rng):
    """Two ball joints under gravity (M(q) coupled), and a free body: Corollary 2 through Remark 1
    in C equals the JAX path to 1e-12 relative at random states, speeds and times."""
    model, ctrl, c = _pair(name)
    n = 10_000
    qpos, qvel = random_states(model, rng, n, 3.0)
    for q, v, t in zip(qpos, qvel, rng.uniform(0.0, 10.0, n)):
        d = _data(model, q, v, t)
        expect = ctrl.qfrc(model, d)
        got = c.qfrc(model, d)
        assert c.status == exports.OK
        assert np.abs(got - expect).max() <= 1e-12 * np.abs(expect).max()


def test_a_refused_state_returns_the_held_force_and_its_status(rng):
    """A NaN in qpos: status 1 and the last good force; a quaternion of norm 1.01: status 2;
    gains that are not SPD: status 3; and the next good state is served again."""
    model, ctrl, c = _pair("double_pendulum")
    qpos, qvel = random_states(model, rng, 2, 1.0)
    d = _data(model, qpos[0], qvel[0], 0.5)
    good = c.qfrc(model, d)
    bad = _data(model, qpos[1], qvel[1], 0.7)
    bad.qpos[2] = np.nan
    np.testing.assert_array_equal(c.qfrc(model, bad), good)
    assert c.status == exports.NONFINITE_INPUT
    bad.qpos[:] = qpos[1]
    bad.qpos[:4] *= 1.01
    np.testing.assert_array_equal(c.qfrc(model, bad), good)
    assert c.status == exports.OFF_MANIFOLD
    f = c._c.function
    gains = mn.tracking_gains(ctrl).copy()
    gains[0] = -1.0  # I[0, 0] < 0
    out = f(good, (0.5,), np.concatenate([d.qpos, d.qvel]), hm.mass_matrix(model, d),
            d.qfrc_bias - d.qfrc_passive, gains)
    assert out[-1] == exports.BAD_GAINS
    np.testing.assert_array_equal(out[0], good)
    d2 = _data(model, qpos[1], qvel[1], 0.7)
    np.testing.assert_allclose(c.qfrc(model, d2), ctrl.qfrc(model, d2), rtol=0, atol=1e-12 * np.abs(good).max())
    assert c.status == exports.OK


def test_without_a_compiler_the_c_backend_says_so(monkeypatch, tmp_path):
    model, ctrl, _ = _pair("double_pendulum")
    monkeypatch.setenv("CC", "/nonexistent")
    monkeypatch.setenv("HOMTRACK_CACHE_DIR", str(tmp_path))
    c = hm.TrackingController(model, ctrl.reference, nav=ctrl.nav, damping=ctrl.damping, inertia=ctrl.inertia,
                              backend="c")
    with pytest.raises(RuntimeError, match="no C compiler"):
        c.qfrc(model, _data(model, model.qpos0, np.zeros(model.nv), 0.0))


def test_an_unknown_backend_is_refused_by_name():
    model, ctrl, _ = _pair("double_pendulum")
    with pytest.raises(ValueError, match="backend"):
        hm.TrackingController(model, ctrl.reference, nav=ctrl.nav, damping=ctrl.damping, backend="cuda")
    with pytest.raises(ValueError, match="controller"):
        mn.NativeCallback(object())


def test_the_native_callback_closes_the_same_loop_as_the_python_callback(rng):
    """MuJoCo's RK4 with the force at every stage, 2 s from two random states: the C callback
    (no Python in the loop) on one thread and on two matches hm.rollout's Python callback to
    1e-9, and mjcb_control is restored."""
    model, ctrl, _ = _pair("double_pendulum")
    qpos, qvel = random_states(model, rng, 2, 3.0)
    expect = hm.rollout(model, ctrl, qpos, qvel, t_final=2.0, save_every=100)
    cb = _callback("double_pendulum")
    for nthread in (1, 2):
        got = mn.rollout(model, ctrl, qpos, qvel, t_final=2.0, save_every=100, nthread=nthread, callback=cb)
        np.testing.assert_array_equal(got.t, expect.t)
        np.testing.assert_allclose(got.qpos, expect.qpos, rtol=0, atol=1e-9)
        np.testing.assert_allclose(got.qvel, expect.qvel, rtol=0, atol=1e-9 * max(1.0, np.abs(expect.qvel).max()))
        assert cb.refused == (0, 0)
    assert expect.position_error[-1].max() < 0.5 * expect.position_error[0].min()  # it is tracking
    assert mujoco.get_mjcb_control() is None


def test_the_callback_is_restored_after_an_error_and_refuses_another_model():
    """installed() restores the previous callback however the block ends; stepping a model of
    other sizes under it leaves qfrc_applied alone and counts a refusal (status -1)."""
    cb = _callback("double_pendulum")
    other = hm.load("gimbal")  # before a Python callback is set: the model compiler runs it on raw data
    previous = lambda m, d: None  # noqa: E731
    mujoco.set_mjcb_control(previous)
    try:
        with pytest.raises(KeyError):
            with cb.installed():
                assert mujoco.get_mjcb_control() is cb.function
                raise KeyError("inside")
        assert mujoco.get_mjcb_control() is previous
        d = mujoco.MjData(other)
        d.qfrc_applied[:] = 0.25
        with cb.installed():
            mujoco.mj_step(other, d)
            refused, status = cb.refused
        assert refused >= 1 and status == -1
        np.testing.assert_array_equal(d.qfrc_applied, 0.25)
    finally:
        mujoco.set_mjcb_control(None)


def test_the_callback_holds_the_last_force_on_a_nan_state(rng):
    """Inside MuJoCo (mj_forward runs the control callback): a good state writes the force, a NaN
    in qpos leaves qfrc_applied at that force and counts one refusal with status 1."""
    model, ctrl, _ = _pair("double_pendulum")
    cb = _callback("double_pendulum")
    qpos, qvel = random_states(model, rng, 1, 1.0)
    d = mujoco.MjData(model)
    d.qpos[:], d.qvel[:], d.time = qpos[0], qvel[0], 0.3
    try:
        with cb.installed():
            mujoco.mj_forward(model, d)
            good = d.qfrc_applied.copy()
            assert cb.refused == (0, 0)
            d.qpos[5] = np.nan
            mujoco.mj_forward(model, d)
            assert cb.refused == (1, exports.NONFINITE_INPUT)
        np.testing.assert_array_equal(d.qfrc_applied, good)
        d.qpos[:] = qpos[0]
        mujoco.mj_forward(model, d)  # no callback now: the JAX force at the same state
        np.testing.assert_allclose(good, ctrl.qfrc(model, d), rtol=0, atol=1e-12 * np.abs(good).max())
    finally:
        mujoco.set_mjcb_control(None)
