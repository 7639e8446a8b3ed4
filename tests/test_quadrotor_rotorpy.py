"""rotorpy 3.0 as a real client: its vehicle parameters and plant against homtrack's, and
homtrack's controllers flying rotorpy's Multirotor through rotorpy's own simulation loop."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

pytest.importorskip("rotorpy", reason="the rotorpy extra: make test installs it")

from rotorpy.vehicles.hummingbird_params import quad_params  # noqa: E402
from rotorpy.vehicles.multirotor import Multirotor  # noqa: E402

import homtrack.quadrotor as Q  # noqa: E402
from homtrack.quadrotor_rotorpy import RotorpyController, hover_flight, vehicle_from_params  # noqa: E402


def test_rotorpys_hummingbird_is_homtracks_default_vehicle():
    quad, default = vehicle_from_params(quad_params), Q.hummingbird()
    # rotorpy writes the arms' 45 degrees as 0.70710678118: equal to 1e-11
    np.testing.assert_allclose(quad.rotors, default.rotors, atol=1e-11)
    assert quad == dataclasses.replace(default, rotors=quad.rotors)
    np.testing.assert_allclose(quad.allocation(), Multirotor(quad_params).f_to_TM, atol=1e-15)


def test_the_plant_agrees_with_rotorpys_under_the_same_rotor_speeds(rng):
    # rotorpy's state derivative without aerodynamics, its motors held at the commanded speeds
    # (so its first-order motor model is at rest), against homtrack's plant on the same thrusts.
    vehicle = Multirotor(quad_params, aero=False)
    quad = vehicle_from_params(quad_params)
    plant = jax.jit(quad.acceleration)
    for _ in range(25):
        R = Rotation.random(random_state=rng)
        x, v, w = rng.standard_normal(3), rng.standard_normal(3), 3.0 * rng.standard_normal(3)
        speeds = rng.uniform(100.0, 1500.0, 4)
        state = dict(x=x, v=v, q=R.as_quat(), w=w, wind=np.zeros(3), rotor_speeds=speeds)
        s_dot = vehicle._s_dot_fn(0.0, Multirotor._pack_state(state), speeds)
        acc = np.asarray(plant((jnp.asarray(x), jnp.asarray(R.as_matrix())), jnp.concatenate([v, w]),
                               quad.k_eta * speeds**2))
        np.testing.assert_allclose(acc[:3], s_dot[3:6], rtol=1e-12, atol=1e-12)   # v_dot
        np.testing.assert_allclose(acc[3:], s_dot[10:13], rtol=1e-12, atol=1e-10)  # Omega_dot
        np.testing.assert_allclose(s_dot[16:], 0.0)


def _fly(controller, R0, Omega0, x0):
    # 5 s: every flight below is inside 2 cm and 0.02 rad for good by 3.1 s (measured: 2.3-3.1 s),
    # so the last second's check has 0.9 s to spare; rotorpy's loop is most of this file's time.
    out = hover_flight(controller, R0, Omega0, x0, t_final=5.0)
    return out["position_error"], out["tilt"]


@pytest.mark.slow
def test_homtrack_flies_rotorpys_multirotor_from_random_attitudes_including_upside_down():
    # Two of the attitudes of homtrack's own 1000-state test (which establishes recovery from
    # random attitudes on homtrack's plant, itself rotorpy's by the test above), on rotorpy's plant
    # and loop: state 0 of the draw and the most upside-down of its first 50 (rotorpy's own loop
    # takes about 1.5 s per simulated second, so two flights, not more).
    x0, _, R0, Om0 = (np.asarray(a) for a in Q.random_states(jax.random.key(0), 50, around=(0.0, 0.0, 2.0)))
    picks = [0, int(np.argmin(R0[:, 2, 2]))]
    assert R0[picks[-1], 2, 2] < -0.95
    for i in picks:
        pe, tilt = _fly(RotorpyController(quad_params), R0[i], Om0[i], x0[i])
        assert pe[-1] < 0.02 and tilt[-1] < 0.02, (i, pe[-1], tilt[-1])
        assert np.all(pe[-500:] < 0.02)  # and staying there over the last second
    # Lee 2010 through the same client and mixer recovers the upside-down one too
    pe, tilt = _fly(RotorpyController(quad_params, "lee"), R0[picks[-1]], Om0[picks[-1]], x0[picks[-1]])
    assert pe[-1] < 0.02 and tilt[-1] < 0.02


def test_rotorpys_crazyflie_is_homtracks_crazyflie():
    from rotorpy.vehicles.crazyflie_params import quad_params

    # rotorpy's Izz breaks the triangle inequality by 1%: homtrack takes the flat plate's Ixx + Iyy
    with pytest.raises(ValueError, match="triangle inequality"):
        vehicle_from_params(quad_params)
    cf = dict(quad_params, Izz=quad_params["Ixx"] + quad_params["Iyy"])
    assert abs(cf["Izz"] / quad_params["Izz"] - 1) < 0.011
    quad, ours = vehicle_from_params(cf), Q.crazyflie(mixer="torque_first")
    np.testing.assert_allclose(quad.rotors, ours.rotors, atol=1e-15)
    assert quad == dataclasses.replace(ours, rotors=quad.rotors)
    np.testing.assert_allclose(quad.allocation(), Multirotor(cf).f_to_TM, atol=1e-15)
    assert quad_params["tau_m"] == Q.CRAZYFLIE_MOTOR_LAG
    assert 1.9 < ours.max_thrust / (ours.mass * ours.gravity) < 2.0
