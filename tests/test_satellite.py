"""The axisymmetric satellite: reduction to S^2, torque map, spin and its cancellation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import homtrack.satellite as sat
import homtrack.sphere as hs
from homtrack.core.so import hat
from homtrack.sphere.references import FigureEight, Loxodrome, PoleToPole
from conftest import fast_first

J1, J3 = 1.3, 0.7


def _error_system(kp, kd, m):
    def rhs(_, z):
        e, v = z[:3], z[3:]
        acc = -(v @ v) * e + (kp * (np.array([0, 0, 1.0]) - e[2] * e) - kd * v) / m
        return np.concatenate([v, acc])

    return rhs


@pytest.mark.parametrize("spin", [0.0, 1.5, -3.0])
def test_reduced_dynamics_of_the_bearing(rng, spin):
    # J1 y_ddot = -J1 |y_dot|^2 y + R (tau x e3) + J3 s (y x y_dot), from the full body by autodiff.
    for _ in range(10):
        R = np.asarray(sat.random_states(jax.random.key(int(rng.integers(1 << 30))), 1)[0][0])
        Om = np.array([*rng.standard_normal(2), spin])
        t12 = rng.standard_normal(2)
        Om_dot = np.asarray(sat.acceleration(jnp.asarray(Om), jnp.asarray(t12), J1, J3))
        (y, ydot), (_, yddot) = jax.jvp(sat.bearing, (R, Om), (R @ hat(Om), Om_dot))
        tau = np.array([*t12, 0.0])
        rhs = -J1 * (ydot @ ydot) * y + R @ np.cross(tau, [0, 0, 1.0]) + J3 * spin * np.cross(y, ydot)
        np.testing.assert_allclose(J1 * np.asarray(yddot), rhs, atol=1e-12)


@pytest.mark.slow
def test_torque_map_realises_the_tangential_force_and_has_no_e3_part(rng):
    R, Om = sat.random_states(jax.random.key(3), 50, spin=0.0)
    lift = hs.horizontal_lift(FigureEight(), (0.0, 5.0), dt=0.01)
    Rd, Rd_dot, Rd_ddot = lift(np.linspace(0, 5, 50))
    tau = np.asarray(sat.torque(R, Om, Rd, Rd_dot, Rd_ddot, J1=J1, J3=J3, kp=2.0, kd=1.0))
    assert tau.shape == (50, 3)
    assert np.all(tau[:, 2] == 0.0)
    # R (tau x e3) is the sphere controller's force at y (m = J1), tangent at y.
    y, ydot = sat.bearing(R, Om)
    f = np.asarray(hs.tracking_force(y, ydot, Rd, Rd_dot, Rd_ddot, kp=2.0, kd=1.0, mass=J1))
    realised = np.einsum("nij,nj->ni", np.asarray(R), np.cross(tau, [0, 0, 1.0]))
    np.testing.assert_allclose(realised, f, atol=1e-12)


@pytest.mark.parametrize("spin", fast_first([0.0, 2.5], ids=["spin0", "spin2.5_cancelled"]))
def test_full_body_bearing_error_matches_the_autonomous_sphere_error_system(spin):
    kp, kd = 3.0, 1.8
    R0, Om0 = sat.random_states(jax.random.key(7), 6, rate_std=1.5, spin=spin)
    out = sat.simulate(PoleToPole(omega=0.9), R0, Om0, J1=J1, J3=J3, kp=kp, kd=kd, t_final=5.0, dt=1e-3, save_every=50)
    e, edot, t = np.asarray(out.error), np.asarray(out.error_velocity), np.asarray(out.t)
    worst = 0.0
    for i in range(6):
        sol = solve_ivp(_error_system(kp, kd, J1), (0, 5.0), np.concatenate([e[0, i], edot[0, i]]),
                        method="DOP853", rtol=1e-12, atol=1e-12, t_eval=t)
        worst = max(worst, np.abs(e[:, i] - sol.y[:3].T).max(), np.abs(edot[:, i] - sol.y[3:].T).max())
    assert worst < 1e-8, worst
    # Spin is conserved exactly: the axial torque is structurally zero.
    np.testing.assert_array_equal(np.asarray(out.Omega)[..., 2], spin)
    R = np.asarray(out.R)
    assert np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max() < 1e-12


@pytest.mark.slow
def test_without_cancellation_spin_breaks_the_error_system():
    kp, kd = 3.0, 1.8
    R0, Om0 = sat.random_states(jax.random.key(7), 20, spin=2.5)
    out = sat.simulate(Loxodrome(), R0, Om0, J1=J1, J3=J3, kp=kp, kd=kd, t_final=20.0, dt=2e-3, save_every=500,
                       spin_compensation=False)
    # The uncancelled gyroscopic force acts as a persistent disturbance along a moving reference.
    assert np.asarray(out.position_error[-1]).min() > 1e-3


@pytest.mark.slow
def test_the_lift_is_the_attitude_of_a_spin_free_satellite_on_the_reference():
    ref = Loxodrome()
    lift = hs.horizontal_lift(ref, (0.0, 6.0), dt=1e-3)
    Rd, Rd_dot, _ = (np.asarray(x) for x in lift(0.0))
    W = Rd.T @ Rd_dot  # the lift's body angular velocity, hat(Omega0)
    Omega0 = np.array([W[2, 1], W[0, 2], W[1, 0]])
    assert abs(Omega0[2]) < 1e-14  # horizontal: no spin
    out = sat.simulate(ref, Rd[None], Omega0[None], J1=J1, J3=J3, kp=3.0, kd=2.0, t_final=6.0, dt=1e-3, save_every=100)
    np.testing.assert_allclose(out.R[:, 0], lift(np.asarray(out.t))[0], atol=1e-9)


@pytest.mark.slow
@pytest.mark.optimized
@pytest.mark.parametrize("spin", [0.0, 2.0])
def test_500_random_satellites_converge(spin):
    R0, Om0 = sat.random_states(jax.random.key(11), 500, rate_std=1.0, spin=spin)
    out = sat.simulate(Loxodrome(max_latitude=1.45, bearing=1.35, omega=0.25), R0, Om0, J1=1.0, J3=0.6,
                       kp=4.0, kd=4.0, t_final=20.0, dt=2e-3, save_every=1000)
    assert np.asarray(out.position_error[-1]).max() < 1e-6
    assert np.asarray(out.velocity_error[-1]).max() < 1e-6


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(J3=3.0), "J3 must not exceed J1 \\+ J2"),
        (dict(J1=0.0), "J1 must be finite and > 0"),
        (dict(kp=-1.0), "kp must be finite and > 0"),
        (dict(R0=np.stack([2 * np.eye(3)])), "R0 must be orthogonal"),
        (dict(Omega0=np.zeros((2, 3))), r"Omega0 must have shape \(1, 3\)"),
        (dict(Omega0=np.full((1, 3), np.nan)), "Omega0 must be finite"),
        (dict(dt=-1.0), "dt must be finite and > 0"),
    ],
)
def test_satellite_simulate_refuses_bad_input(kw, match):
    args = dict(R0=np.eye(3)[None], Omega0=np.zeros((1, 3)), J1=1.0, J3=0.5, kp=1.0, kd=1.0, t_final=0.1, dt=0.01)
    args.update(kw)
    with pytest.raises(ValueError, match=match):
        sat.simulate(FigureEight(), args.pop("R0"), args.pop("Omega0"), **args)
