"""The study under the perturbations of a real loop: a zero-order hold, saturation, a constant
disturbance; what each does is a property of the closed loop that the tests check."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from homtrack import study as V


def _ultimate(system, perturbations, settings, state, disturbance=None, controller="homtrack"):
    m = V.run_cell(system, controller, settings, state, progress=False, perturbations=perturbations,
                   disturbance=disturbance)
    return m, V.summarise(m, settings)


@pytest.mark.parametrize("name", ["sphere", "so3"])
def test_the_zero_order_hold_bound_is_first_order_in_the_period(name):
    """The held controller's ultimate bound halves with the period (first order), no NaN."""
    system = V.SYSTEMS[name]()
    settings = V.Settings(t_final=10.0, dt=1e-3, chunk=64)
    state = system.sample(jax.random.key(0), 64, 1.0)
    bounds = []
    for rate in (100.0, 200.0):
        m, s = _ultimate(system, V.Perturbations(control_rate=rate), settings, state)
        assert s["counts"]["nan"] == 0 and s["fraction_settled"] == 1.0
        bounds.append(s["ultimate_error"]["max"])
    order = np.log2(bounds[0] / bounds[1])
    assert 0.9 < order < 1.1, (bounds, order)
    assert bounds[1] > 1e-6  # a real residual, not convergence


def test_a_constant_disturbance_leaves_the_offset_of_the_error_systems_equilibrium():
    """Corollary 2's error system is autonomous, so a constant body torque d moves its
    equilibrium to grad P(e*) = d: |log e*| = |H^-1 d| to second order in |d| (H the stiffness),
    whatever the reference does."""
    system = V.GroupSystem()
    settings = V.Settings(t_final=15.0, dt=1e-2, chunk=64)
    state = system.sample(jax.random.key(1), 64, 1.0)
    pert = V.Perturbations(disturbance=0.01)
    d = pert.disturbances(jax.random.key(2), 64, 3)
    m, s = _ultimate(system, pert, settings, state, d)
    H = np.asarray(system.nav.stiffness())
    offset = np.linalg.norm(np.linalg.solve(H, np.asarray(d).T).T, axis=-1)
    np.testing.assert_allclose(m["ultimate_error"], offset, rtol=2e-3)
    assert s["fraction_settled"] == 1.0 and s["counts"]["converged"] == 0


def test_saturation_below_gravity_makes_the_aerial_robot_fall_and_above_it_does_not():
    system = V.SYSTEMS["aerial"]()
    settings = V.Settings(t_final=8.0, dt=1e-2, chunk=32)
    state = system.sample(jax.random.key(3), 32, 1.0)
    weight = system.mass * 9.81  # 14.7 N: per-channel clips at 4 N allow at most 6.9 N
    _, weak = _ultimate(system, V.Perturbations(saturation=4.0), settings, state)
    _, strong = _ultimate(system, V.Perturbations(saturation=10 * weight), settings, state)
    assert weak["fraction_settled"] == 0.0 and weak["saturation_duty_mean"] > 0.9
    assert strong["fraction_settled"] == 1.0 and strong["saturation_duty_mean"] < 0.05


def test_every_controller_of_a_cell_runs_under_the_same_draws():
    result = V.study("so3", controllers=("homtrack", "lee"), speeds=(1.0, 2.0), num=16, seed=4,
                     settings=V.Settings(t_final=2.0, dt=1e-2, chunk=16), progress=False,
                     perturbations=V.Perturbations(disturbance=0.05, control_rate=50.0))
    cells = result["cells"]
    assert cells["homtrack@1"]["disturbance_fingerprint"] == cells["lee@1"]["disturbance_fingerprint"]
    assert cells["homtrack@2"]["disturbance_fingerprint"] == cells["lee@2"]["disturbance_fingerprint"]
    assert cells["homtrack@1"]["disturbance_fingerprint"] != cells["homtrack@2"]["disturbance_fingerprint"]
    assert result["perturbations"]["control_rate"] == 50.0


def test_bad_perturbations_are_refused_naming_the_argument():
    with pytest.raises(ValueError, match="control_rate must be finite and > 0"):
        V.Perturbations(control_rate=-1.0)
    with pytest.raises(ValueError, match="saturation must be finite"):
        V.Perturbations(saturation=float("nan"))
    with pytest.raises(ValueError, match="disturbance must be finite and >= 0"):
        V.Perturbations(disturbance=-0.1)
    with pytest.raises(ValueError, match="dt must divide the control period"):
        V.study("sphere", num=4, settings=V.Settings(t_final=1.0, dt=4e-3), progress=False,
                perturbations=V.Perturbations(control_rate=100.0))
    with pytest.raises(ValueError, match="settle_tol must be finite and > 0"):
        V.Settings(settle_tol=0.0)
