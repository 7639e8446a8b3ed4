"""Reference curves: on the sphere, derivatives against finite differences, poles visited."""

import jax.numpy as jnp
import numpy as np
import pytest

from homtrack.core import validation
from homtrack.sphere.references import (
    CurveFromPosition,
    FigureEight,
    GreatCircle,
    Loxodrome,
    PoleToPole,
    SphereSweep,
)

REFERENCES = {
    "great_circle_S2": GreatCircle(),
    "great_circle_S4": GreatCircle(a=(1, 0, 0, 0, 1), b=(0, 1, 1, 0, 0), omega=0.7),
    "figure_eight": FigureEight(),
    "pole_to_pole": PoleToPole(),
    "loxodrome": Loxodrome(),
    "sweep_S1": SphereSweep(n=1),
    "sweep_S3": SphereSweep(n=3),
    "sweep_S5": SphereSweep(n=5),
    "user_small_circle": CurveFromPosition(
        lambda t: jnp.stack([0.6 * jnp.cos(t), 0.6 * jnp.sin(t), 0.8 * jnp.ones_like(t)]), n=2
    ),
}


@pytest.mark.parametrize("name", REFERENCES)
def test_derivatives_match_finite_differences(name):
    ref = REFERENCES[name]
    t = np.linspace(-3.0, 11.0, 57)
    h = 1e-4
    q, qd, qdd = (np.asarray(x) for x in ref(t))
    qp, qdp, _ = (np.asarray(x) for x in ref(t + h))
    qm, qdm, _ = (np.asarray(x) for x in ref(t - h))
    assert q.shape == (t.size, ref.n + 1)
    scale = 1.0 + np.abs(qdd).max()
    # Central differences: truncation error h^2 |q'''| / 6, round-off eps / h.
    np.testing.assert_allclose((qp - qm) / (2 * h), qd, atol=1e-7 * scale)
    np.testing.assert_allclose((qdp - qdm) / (2 * h), qdd, atol=1e-6 * scale**2)
    np.testing.assert_allclose((qp - 2 * q + qm) / h**2, qdd, atol=1e-5 * scale**2)


@pytest.mark.parametrize("name", REFERENCES)
def test_curves_lie_on_the_sphere_and_pass_validation(name):
    ref = REFERENCES[name]
    q, qd, qdd = (np.asarray(x) for x in ref(np.linspace(0, 20, 201)))
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-14)
    np.testing.assert_allclose(np.sum(q * qd, -1), 0.0, atol=1e-13)
    np.testing.assert_allclose(np.sum(q * qdd, -1) + np.sum(qd * qd, -1), 0.0, atol=1e-12)
    assert validation.sphere_reference(ref, (0.0, 20.0)) == ref.n


@pytest.mark.parametrize("ref", [PoleToPole(omega=1.3), SphereSweep(n=2), SphereSweep(n=3), SphereSweep(n=5, omega=1.3)])
def test_pole_curves_visit_both_poles_repeatedly(ref):
    e = np.zeros(ref.n + 1)
    e[-1] = 1.0
    for k in range(4):
        t = k * np.pi / ref.omega
        np.testing.assert_allclose(np.asarray(ref(t)[0]), e * (-1) ** k, atol=1e-14)


def test_loxodrome_has_constant_bearing():
    ref = Loxodrome(max_latitude=1.2, bearing=1.1)
    q, qd, _ = (np.asarray(x) for x in ref(np.linspace(0.1, 4.0, 50)))
    north = np.array([0.0, 0.0, 1.0]) - q[:, 2:3] * q
    north /= np.linalg.norm(north, axis=-1, keepdims=True)
    cos_bearing = np.abs(np.sum(north * qd, -1)) / np.linalg.norm(qd, axis=-1)
    np.testing.assert_allclose(cos_bearing, abs(np.cos(1.1)), atol=1e-12)


def test_bad_curve_parameters_are_refused():
    with pytest.raises(ValueError, match="not parallel"):
        GreatCircle(a=(1, 0, 0), b=(2, 0, 0))
    with pytest.raises(ValueError, match="max_latitude"):
        Loxodrome(max_latitude=2.0)
    with pytest.raises(ValueError, match="n must be"):
        SphereSweep(n=0)
