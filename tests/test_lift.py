"""The horizontal lift (Proposition 2, Remark 3): exact, horizontal, consistent derivatives."""

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import fast_first, random_rotation

import homtrack.sphere as hs
from homtrack.sphere import space as sphere
from homtrack.sphere.references import (
    CurveFromPosition,
    FigureEight,
    Loxodrome,
    PoleToPole,
    SphereSweep,
)

CASES = {
    "S1": SphereSweep(n=1, omega=1.1),
    "S2_poles": PoleToPole(omega=1.2),
    "S2_loxodrome": Loxodrome(),
    "S3": SphereSweep(n=3),
    "S5": SphereSweep(n=5),
}


def _fblock(X):
    n = X.shape[-1] - 1
    return X[..., :n, :n]


@pytest.mark.parametrize("name", fast_first(CASES))
@pytest.mark.parametrize("dt", fast_first([1e-3, 0.1, 0.7]))
def test_lift_is_exact_whatever_the_step(name, dt, rng):
    ref = CASES[name]
    lift = hs.horizontal_lift(ref, (0.0, 30.0), dt=dt)
    t = np.sort(rng.uniform(0.0, 30.0, 1500))
    Rd, Rd_dot, Rd_ddot = (np.asarray(x) for x in lift(t))
    q, _, _ = (np.asarray(x) for x in ref(t))
    assert np.abs(Rd[..., :, -1] - q).max() <= 1e-12
    eye = np.eye(ref.n + 1)
    assert np.abs(np.swapaxes(Rd, -1, -2) @ Rd - eye).max() <= 1e-12
    assert np.abs(np.linalg.det(Rd) - 1.0).max() <= 1e-12
    # Rd_dot = Rd xi_d with xi_d in q: the body velocity is horizontal by construction.
    xi = np.swapaxes(Rd, -1, -2) @ Rd_dot
    np.testing.assert_allclose(_fblock(xi), 0.0, atol=1e-14)


@pytest.mark.parametrize("name", fast_first(CASES))
def test_lift_derivatives_and_horizontality_by_finite_differences(name):
    ref = CASES[name]
    # the span of the test above at its fine step: the same grid size, one compiled lift program
    lift = hs.horizontal_lift(ref, (0.0, 30.0), dt=1e-3)
    t = np.linspace(0.5, 11.5, 41)
    h = 1e-4
    Rd, Rd_dot, Rd_ddot = (np.asarray(x) for x in lift(t))
    Rp, Rdp, _ = (np.asarray(x) for x in lift(t + h))
    Rm, Rdm, _ = (np.asarray(x) for x in lift(t - h))
    fd = (Rp - Rm) / (2 * h)
    np.testing.assert_allclose(fd, Rd_dot, atol=1e-7)
    np.testing.assert_allclose((Rdp - Rdm) / (2 * h), Rd_ddot, atol=1e-6)
    # The actual motion of the numerical lift is horizontal to integration accuracy.
    np.testing.assert_allclose(_fblock(np.swapaxes(Rd, -1, -2) @ fd), 0.0, atol=1e-7)


@pytest.mark.parametrize("name", fast_first(["S2_poles", "S3", "S5"]))
def test_fiber_integration_converges_at_order_four(name):
    ref = CASES[name]
    t_end = 6.0
    exact = np.asarray(hs.horizontal_lift(ref, (0.0, t_end), dt=2e-3)(t_end)[0])
    errs = []
    steps = [0.4, 0.2, 0.1]
    for dt in steps:
        errs.append(np.abs(np.asarray(hs.horizontal_lift(ref, (0.0, t_end), dt=dt)(t_end)[0]) - exact).max())
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 3.6), (errs, orders)


def test_lift_through_poles_is_continuous_and_uses_both_charts():
    ref = PoleToPole(omega=1.0)
    lift = hs.horizontal_lift(ref, (0.0, 40.0), dt=0.05)
    t = np.linspace(0.0, 40.0, 20001)
    Rd = np.asarray(lift(t)[0])
    q = np.asarray(ref(t)[0])
    charts = np.asarray(sphere.chart_for(q))
    assert charts.min() == 0 and charts.max() == 1 and np.count_nonzero(np.diff(charts)) >= 12
    # Speed of the lift is |q_d_dot| (<= 1.6 rad/s here): no jump at the chart switches.
    jumps = np.linalg.norm(np.diff(Rd, axis=0), axis=(-2, -1))
    assert jumps.max() < 2.0 * np.sqrt(2.0) * (t[1] - t[0])


@pytest.mark.slow
def test_just_in_time_agrees_with_grid_nodes():
    ref = FigureEight()
    lift = hs.horizontal_lift(ref, (0.0, 5.0), dt=0.01)
    np.testing.assert_allclose(lift(lift.t_nodes)[0], lift.Rd_nodes, atol=1e-14)
    fine = hs.horizontal_lift(ref, (0.0, 5.0), dt=1e-3)
    t = np.linspace(0.0, 5.0, 333)
    np.testing.assert_allclose(lift(t)[0], fine(t)[0], atol=1e-10)
    # Scalar and array evaluation agree.
    np.testing.assert_allclose(lift(2.345)[0], lift(np.array([2.345]))[0][0], atol=0)


@pytest.mark.slow
def test_right_translation_by_the_stabilizer_maps_lifts_to_lifts(rng):
    # q is Ad_F-invariant, so the horizontal lift through R0 F is the lift through R0, times F.
    ref = SphereSweep(n=3)
    base = hs.horizontal_lift(ref, (0.0, 8.0), dt=0.01)
    F = np.asarray(sphere.embed_fiber(random_rotation(rng, 3)))
    moved = hs.horizontal_lift(ref, (0.0, 8.0), dt=0.01, R0=np.asarray(base(0.0)[0]) @ F)
    t = np.linspace(0, 8, 50)
    np.testing.assert_allclose(moved(t)[0], np.asarray(base(t)[0]) @ F, atol=1e-12)


def test_holonomy_of_a_small_circle_is_its_enclosed_area():
    # Horizontal transport for this split is Levi-Civita parallel transport of the frame, so
    # going once around the circle of colatitude a rotates the fiber by 2 pi (1 - cos a).
    a = 0.9
    circle = CurveFromPosition(
        lambda t: jnp.stack([np.sin(a) * jnp.cos(t), np.sin(a) * jnp.sin(t), np.cos(a) * jnp.ones_like(t)]),
        n=2,
    )
    lift = hs.horizontal_lift(circle, (0.0, 2 * np.pi), dt=1e-3)
    R0, R1 = (np.asarray(lift(t)[0]) for t in (0.0, 2 * np.pi))
    F = (R0.T @ R1)[:2, :2]
    angle = np.arctan2(F[1, 0], F[0, 0])
    area = 2 * np.pi * (1 - np.cos(a))
    assert min(abs(np.angle(np.exp(1j * (angle - s * area)))) for s in (1, -1)) < 1e-9
