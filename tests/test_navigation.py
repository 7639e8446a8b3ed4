"""Navigation functions: zeta_P against autodiff, stiffness, critical points, refusals."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from homtrack.lie import SO3
from homtrack.lie.navigation import (
    ProductSum,
    QuadraticRn,
    SE3Navigation,
    SO2Cosine,
    SO3Trace,
)
from conftest import fast_first

NAVS = {
    "SO3": SO3Trace((0.5, 1.0, 2.0)),
    "SO3_full": SO3Trace([[1.0, 0.2, 0.0], [0.2, 1.5, 0.1], [0.0, 0.1, 2.2]]),
    "R3": QuadraticRn((1.0, 2.0, 3.0)),
    "SO2": SO2Cosine(1.7),
    "SE3": SE3Navigation((0.5, 1.0, 2.0), (1.0, 2.0, 0.5)),
    "R3xSO3": ProductSum(QuadraticRn((1.0, 2.0, 3.0)), SO3Trace((0.5, 1.0, 2.0))),
    "SO3xSO2xR2": ProductSum(SO3Trace((0.3, 0.6, 0.9)), SO2Cosine(2.0), QuadraticRn((1.0, 4.0))),
}


@pytest.mark.parametrize("name", fast_first(NAVS))
def test_zeta_is_the_left_trivialised_differential(name):
    nav = NAVS[name]
    G = nav.group
    key = jax.random.key(7)
    for i in range(10):
        k1, k2, key = jax.random.split(key, 3)
        g = G.random(k1, (), scale=2.0)
        xi = jax.random.normal(k2, (G.dim,))
        dP = jax.jvp(lambda s: nav.value(G.retract(g, s * xi)), (0.0,), (1.0,))[1]
        np.testing.assert_allclose(nav.zeta(g) @ xi, dP, atol=1e-12)
    # zeta vanishes at the identity, where P = 0 is its minimum.
    np.testing.assert_allclose(nav.zeta(G.identity()), 0.0, atol=1e-15)
    assert abs(float(nav.value(G.identity()))) < 1e-15
    # Its linearisation there is the (positive-definite) stiffness.
    S = jax.jacfwd(lambda x: nav.zeta(G.exp(x)))(jnp.zeros(G.dim))
    np.testing.assert_allclose(S, nav.stiffness(), atol=1e-12)
    assert np.linalg.eigvalsh(np.asarray(nav.stiffness())).min() > 0


def test_so3_trace_has_exactly_four_critical_points_and_one_minimum():
    nav = SO3Trace((0.5, 1.0, 2.0))
    G = SO3()
    hess = jax.jacfwd(lambda x, R: nav.zeta(G.retract(R, x)))

    @jax.jit
    def newton(R):
        def body(R, _):
            H = hess(jnp.zeros(3), R)
            return G.retract(R, -jnp.linalg.lstsq(H, nav.zeta(R))[0]), None

        return jax.lax.scan(body, R, None, length=60)[0]

    starts = G.random(jax.random.key(1), (400,))
    ends = jax.vmap(newton)(starts)
    grad = np.linalg.norm(np.asarray(jax.vmap(nav.zeta)(ends)), axis=-1)
    found = np.asarray(ends)[grad < 1e-10]
    assert found.shape[0] > 300
    unique = []
    for R in found:
        if all(np.abs(R - U).max() > 1e-6 for U in unique):
            unique.append(R)
    assert len(unique) == 4
    expected = np.asarray(nav.critical_points())
    for U in unique:
        assert min(np.abs(U - E).max() for E in expected) < 1e-8
    # Only the identity is a minimum: every other critical point has a negative Hessian eigenvalue.
    for E in expected:
        eig = np.linalg.eigvalsh(np.asarray(hess(jnp.zeros(3), jnp.asarray(E))) + np.asarray(hess(jnp.zeros(3), jnp.asarray(E))).T)
        assert (eig.min() > 0) == np.allclose(E, np.eye(3))


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: SO3Trace((1.0, 1.0, 2.0)), "distinct eigenvalues"),
        (lambda: SO3Trace((1.0, -1.0, 2.0)), "positive definite"),
        (lambda: SO3Trace([[1.0, 0.5, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 3.0]]), "symmetric"),
        (lambda: SO3Trace((1.0, 2.0)), r"3x3 matrix"),
        (lambda: QuadraticRn((1.0, 0.0)), "positive definite"),
        (lambda: SO2Cosine(-1.0), "k must be finite and > 0"),
        (lambda: SE3Navigation((1.0, 2.0, 3.0), (1.0, float("nan"), 1.0)), "K_x must be finite"),
        (lambda: ProductSum(), "one or more"),
    ],
)
def test_bad_gains_are_refused_with_the_reason(make, match):
    with pytest.raises(ValueError, match=match):
        make()
