"""The cascade in rate mode (``cascade_rates`` through the modelled rate loop): the setpoint's
derivative against finite differences along the closed loop, the first-order S^2 law it asks
for, the linearisation at hover, and recovery from random attitudes."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import homtrack.quadrotor as Q
from homtrack.core.so import so3_exp
from homtrack.quadrotor.flatness import _unit_jets

QUAD = Q.hummingbird()
GAINS = Q.RateGains()


def _state(rng):
    x = rng.normal(size=3)
    R = np.asarray(so3_exp(jnp.asarray(rng.normal(size=3) * 1.5)))
    return x, R, rng.normal(size=3), rng.normal(size=3)


@pytest.mark.parametrize("seed", range(4))
def test_the_setpoints_derivative_is_its_rate_along_the_closed_loop(seed):
    """``Omega_sp_dot`` (forward mode) against a fourth-order central difference of ``Omega_sp``
    along the flow: the vehicle accelerating by the commanded thrust, turning at ``Omega``, the
    reference moving."""
    rng = np.random.default_rng(seed)
    x, R, v, Om = _state(rng)
    ref, t = Q.Circle(radius=1.5, rate=1.2, yaw_rate=0.7), 0.8
    f, _, Om_sp_dot = Q.cascade_rates(QUAD, GAINS, (x, R), np.concatenate([v, Om]), ref(jnp.asarray(t)))
    acc = f / QUAD.mass * R[:, 2] - QUAD.gravity * np.array([0.0, 0.0, 1.0])

    def along(s):  # the flow's second-order Taylor path: its 1-jet is the flow's
        g = (x + s * v + 0.5 * s * s * acc, R @ np.asarray(so3_exp(jnp.asarray(s * Om))))
        return np.asarray(Q.cascade_rates(QUAD, GAINS, g, np.concatenate([v + s * acc, Om]), ref(jnp.asarray(t + s)))[1])

    h = 1e-3
    fd = (along(-2 * h) - 8 * along(-h) + 8 * along(h) - along(2 * h)) / (12 * h)
    np.testing.assert_allclose(np.asarray(Om_sp_dot), fd, rtol=1e-7, atol=1e-7 * np.abs(fd).max())


@pytest.mark.parametrize("seed", range(4))
def test_at_the_setpoint_the_thrust_direction_follows_the_first_order_law_on_s2(seed):
    """With ``Omega = Omega_sp``, ``b3_dot = w_c x b3 + k_tilt (b3_c - (b3 . b3_c) b3)``: in the
    horizontal lift's frame ``e_dot = k_tilt (e3 - (e . e3) e)``, the gradient flow on S^2."""
    rng = np.random.default_rng(10 + seed)
    x, R, v, Om = _state(rng)
    jets = Q.Circle()(jnp.asarray(0.3))
    _, Om_sp, _ = Q.cascade_rates(QUAD, GAINS, (x, R), np.concatenate([v, Om]), jets)
    xi = np.concatenate([v, np.asarray(Om_sp)])
    (F, F1, _), *_ = Q._outer_loop(QUAD, GAINS.kx, GAINS.kv, (x, R), xi, jets)
    b3c, b3c1, _ = (np.asarray(a) for a in _unit_jets(F, F1, jnp.zeros(3)))
    b3 = R[:, 2]
    b3_dot = np.cross(R @ np.asarray(Om_sp), b3)
    want = np.cross(np.cross(b3c, b3c1), b3) + GAINS.k_tilt * (b3c - (b3 @ b3c) * b3)
    np.testing.assert_allclose(b3_dot, want, atol=1e-12 * max(1.0, np.abs(want).max()))
    # and the rate loop at the setpoint gives J Omega_sp_dot + Omega x J Omega
    M = Q.rate_loop_torque(QUAD, GAINS, Om_sp, jnp.ones(3), Om_sp)
    J = np.asarray(QUAD.J)
    np.testing.assert_allclose(np.asarray(M), J + np.cross(np.asarray(Om_sp), J * np.asarray(Om_sp)), atol=1e-14)


def test_the_study_linearisation_has_the_designed_poles_and_lees_position_modes():
    from homtrack.study.systems import QuadrotorSystem

    system = QuadrotorSystem()
    key = lambda z: np.lexsort((z.imag.round(6), z.real.round(6)))  # noqa: E731
    eig = system.controller_eigenvalues("homtrack_rates")
    loops = [(4.0, 6.5)] * 2 + [(9.0, 15.0)]  # Lee's position loops x, y, z
    half = system.lee_gains.kOmega / 2
    expected = np.concatenate([np.concatenate([np.roots([1.0, c, k]) for c, k in loops]), [-half] * 4, [-10.0] * 2])
    np.testing.assert_allclose(eig[key(eig)], expected[key(expected)], atol=1e-5)


@pytest.mark.slow
@pytest.mark.optimized
def test_rate_mode_recovers_1000_random_attitudes_and_converges():
    """From 1000 uniform attitudes (upside down included) at the Hummingbird's rotor limits,
    tracking the study's circle: every state converges (both errors < 1e-6 after 15 s)."""
    x0, v0, R0, Om0 = Q.random_states(jax.random.key(0), 1000)
    out = Q.simulate(Q.Circle(), x0, v0, R0, Om0, controller="homtrack_rates", t_final=15.0, dt=5e-3, save_every=3000)
    pe, ae = np.asarray(out.position_error[-1]), np.asarray(out.attitude_error[-1])
    assert (np.asarray(R0)[:, 2, 2] < -0.9).sum() > 30
    assert np.all(pe < 1e-6) and np.all(ae < 1e-6), (np.sort(pe)[-3:], np.sort(ae)[-3:])


@pytest.mark.slow
def test_without_the_feedforward_the_rate_mode_settles_to_a_lag_on_the_circle():
    """The same 1000 states with ``feedforward=False`` (an autopilot that takes rates only):
    every state settles, but to the lag of tracking a moving setpoint, not to round-off."""
    x0, v0, R0, Om0 = Q.random_states(jax.random.key(0), 1000)
    out = Q.simulate(Q.Circle(), x0, v0, R0, Om0, controller="homtrack_rates", gains=Q.RateGains(feedforward=False),
                     t_final=15.0, dt=5e-3, save_every=3000)
    pe, ae = np.asarray(out.position_error[-1]), np.asarray(out.attitude_error[-1])
    assert pe.max() < 5e-4 and ae.max() < 1e-4, (pe.max(), ae.max())
    assert np.median(pe) > 1e-4  # the lag: with the feedforward the median is below 1e-10


def test_the_thrust_vector_limit_keeps_vertical_priority_and_the_margin(rng):
    F_max, margin = 10.0, 3.0
    for _ in range(200):
        F = rng.normal(size=3) * rng.choice([1.0, 5.0, 20.0])
        L = np.asarray(Q.limit_thrust_vector(jnp.asarray(F), F_max, margin))
        if np.linalg.norm(F) <= F_max:
            np.testing.assert_array_equal(L, F)  # feasible: untouched
            continue
        assert np.linalg.norm(L) <= F_max * (1 + 1e-12)
        assert np.dot(L[:2], F[:2]) >= 0 and abs(L[0] * F[1] - L[1] * F[0]) <= 1e-9 * max(1.0, np.abs(F).max() ** 2)
        assert abs(L[2]) <= abs(F[2]) + 1e-12
        # vertical priority: the vertical part is cut only to keep min(|F_xy|, margin) horizontal
        keep = min(np.linalg.norm(F[:2]), margin)
        assert abs(L[2]) == pytest.approx(min(abs(F[2]), np.sqrt(F_max**2 - keep**2)), rel=1e-12)
        assert np.linalg.norm(L[:2]) >= keep * (1 - 1e-12) or np.linalg.norm(L) < F_max * (1 - 1e-9)


def test_the_limited_outer_loops_derivatives_are_those_of_the_bounded_force_along_the_flow(rng):
    """With the limit active, ``F1, F2`` of :func:`_outer_loop` against central differences of the
    bounded force along the flow (the vehicle accelerating by the bounded thrust, turning at Omega)."""
    gains = Q.CascadeGains(thrust_limit=(0.3, 0.1))  # 30% of the collective: active on this state
    x, R = np.array([2.0, -1.0, 0.5]), np.asarray(so3_exp(jnp.asarray([0.4, -0.3, 0.2])))
    v, Om = np.array([1.0, 0.5, -2.0]), np.array([0.3, -0.5, 0.8])
    ref, t = Q.Circle(), 0.4
    out = Q._outer_loop(QUAD, gains.kx, gains.kv, (x, R), np.concatenate([v, Om]), ref(jnp.asarray(t)), gains.thrust_limit)
    (F, F1, F2), f = out[0], out[1]
    raw = Q._outer_loop(QUAD, gains.kx, gains.kv, (x, R), np.concatenate([v, Om]), ref(jnp.asarray(t)))[0][0]
    assert np.linalg.norm(np.asarray(raw)) > 0.3 * QUAD.max_thrust * 1.05  # the limit acts here
    b3, b3_dot = R[:, 2], np.cross(R @ Om, R[:, 2])
    acc = f / QUAD.mass * b3 - QUAD.gravity * np.array([0.0, 0.0, 1.0])
    jerk = ((np.asarray(F1) @ b3 + np.asarray(F) @ b3_dot) * b3 + f * b3_dot) / QUAD.mass

    def bounded(s):  # a path with the flow's 2-jet in (x, v) and its 1-jet in R
        g = (x + s * v + s * s / 2 * acc + s**3 / 6 * jerk, R @ np.asarray(so3_exp(jnp.asarray(s * Om))))
        return np.asarray(Q._outer_loop(QUAD, gains.kx, gains.kv, g, np.concatenate([v + s * acc + s * s / 2 * jerk, Om]),
                                        ref(jnp.asarray(t + s)), gains.thrust_limit)[0][0])

    h = 1e-3
    b = {k: bounded(k * h) for k in (-2, -1, 0, 1, 2)}
    d1 = (b[-2] - 8 * b[-1] + 8 * b[1] - b[2]) / (12 * h)
    d2 = (-b[2] + 16 * b[1] - 30 * b[0] + 16 * b[-1] - b[-2]) / (12 * h * h)
    np.testing.assert_allclose(np.asarray(F), b[0], rtol=1e-14)
    np.testing.assert_allclose(np.asarray(F1), d1, rtol=1e-6, atol=1e-6 * np.abs(d1).max())
    np.testing.assert_allclose(np.asarray(F2), d2, rtol=1e-4, atol=1e-4 * np.abs(d2).max())
