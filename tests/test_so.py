"""SO(n): skew <-> vector maps, exp, log, against scipy and their own identities."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from conftest import fast_first, random_rotation
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from homtrack.core.so import expm_skew, hat, skew, so3_exp, so3_log, unskew, vee

# XLA on CPU flushes subnormals to zero, so they are excluded from the strategies.
finite = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False, allow_subnormal=False)
vec3 = arrays(np.float64, 3, elements=finite)
BATCHES = [(), (4,), (2, 3)]


@given(vec3, vec3)
def test_hat_is_cross_product(a, b):
    np.testing.assert_allclose(hat(a) @ b, np.cross(a, b), atol=1e-12)


@given(vec3)
def test_vee_inverts_hat(w):
    np.testing.assert_array_equal(vee(hat(w)), w)
    np.testing.assert_array_equal(hat(w), -np.swapaxes(hat(w), -1, -2))


@pytest.mark.slow
@given(st.integers(2, 7), st.data())
def test_skew_unskew_roundtrip(n, data):
    v = data.draw(arrays(np.float64, n * (n - 1) // 2, elements=finite))
    W = skew(v, n)
    np.testing.assert_array_equal(W, -W.T)
    np.testing.assert_array_equal(unskew(W), v)


def test_skew_for_n3_is_hat_up_to_a_fixed_signed_permutation():
    # skew's lexicographic ordering is (W01, W02, W12) = (-w3, w2, -w1) in hat's convention.
    w = np.array([0.3, -1.2, 2.5])
    np.testing.assert_array_equal(skew(np.array([-w[2], w[1], -w[0]])), hat(w))


def _regime_vectors(rng, regime, size):
    u = rng.standard_normal(size + (3,))
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    if regime == "identity":
        return np.zeros(size + (3,))
    if regime == "near_identity":
        return 1e-8 * u
    if regime == "near_pi":
        return (np.pi - 1e-9) * u
    return rng.uniform(0, np.pi - 1e-3, size)[..., None] * u


REGIMES = ["identity", "near_identity", "uniform", "near_pi"]


@pytest.mark.parametrize("regime", REGIMES)
@pytest.mark.parametrize("batch", BATCHES)
def test_so3_exp_matches_matrix_exponential_and_is_a_rotation(rng, regime, batch):
    w = _regime_vectors(rng, regime, batch)
    R = np.asarray(so3_exp(w))
    assert R.shape == batch + (3, 3)
    ref = np.vectorize(scipy.linalg.expm, signature="(n,n)->(n,n)")(np.asarray(hat(w)))
    np.testing.assert_allclose(R, ref, atol=1e-13)
    np.testing.assert_allclose(np.swapaxes(R, -1, -2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-14)


@pytest.mark.parametrize("regime", REGIMES)
@pytest.mark.parametrize("batch", BATCHES)
def test_so3_log_inverts_exp(rng, regime, batch):
    w = _regime_vectors(rng, regime, batch)
    w_back = np.asarray(so3_log(so3_exp(w)))
    if regime == "near_pi":
        # At angle pi - 1e-9 the axis is determined only to ~1e-9 / sin(angle): compare rotations.
        np.testing.assert_allclose(so3_exp(w_back), so3_exp(w), atol=1e-12)
    else:
        np.testing.assert_allclose(w_back, w, atol=1e-12, rtol=1e-10)


def test_so3_log_of_haar_random_rotations_and_exact_half_turns(rng):
    R = random_rotation(rng, 3, (500,))
    np.testing.assert_allclose(so3_exp(so3_log(R)), R, atol=1e-12)
    assert np.all(np.linalg.norm(so3_log(R), axis=-1) <= np.pi + 1e-12)
    for axis in np.eye(3):
        half_turn = 2.0 * np.outer(axis, axis) - np.eye(3)
        w = np.asarray(so3_log(half_turn))
        np.testing.assert_allclose(np.abs(w), np.pi * axis, atol=1e-12)


def test_exp_jacobian_matches_finite_differences(rng):
    for _ in range(5):
        w = rng.uniform(-2, 2, 3)
        J = np.asarray(jax.jacfwd(so3_exp)(w))
        h = 1e-6
        fd = np.stack([(so3_exp(w + h * e) - so3_exp(w - h * e)) / (2 * h) for e in np.eye(3)], -1)
        np.testing.assert_allclose(J, fd, atol=1e-9)


@pytest.mark.parametrize("angle", fast_first([0.0, 1e-8, np.pi]))
def test_gradients_are_finite_at_zero_and_pi(angle):
    w = angle * np.array([0.0, 0.0, 1.0])
    J_exp = np.asarray(jax.jacfwd(so3_exp)(w))
    assert np.all(np.isfinite(J_exp))
    J_rev = np.asarray(jax.jacrev(lambda x: jnp.sum(so3_exp(x) ** 3))(w))
    assert np.all(np.isfinite(J_rev))
    J_log = np.asarray(jax.jacfwd(so3_log)(so3_exp(w)))
    assert np.all(np.isfinite(J_log))
    if angle < 1e-6:
        # d exp at 0 is hat, and log o exp is the identity near 0.
        np.testing.assert_allclose(J_exp, np.stack([hat(e) for e in np.eye(3)], -1), atol=1e-8)
        np.testing.assert_allclose(jax.jacfwd(lambda x: so3_log(so3_exp(x)))(w), np.eye(3), atol=1e-8)


@pytest.mark.parametrize("n", fast_first([1, 2, 3, 4, 5]))
@pytest.mark.parametrize("batch", fast_first(BATCHES))
def test_expm_skew_matches_scipy(rng, n, batch):
    k = n * (n - 1) // 2
    W = np.asarray(skew(rng.uniform(-2, 2, batch + (k,)), n))
    E = np.asarray(expm_skew(W))
    ref = np.vectorize(scipy.linalg.expm, signature="(n,n)->(n,n)")(W)
    np.testing.assert_allclose(E, ref, atol=1e-12)


def _primitives(jaxpr, out=None):
    out = set() if out is None else out
    for eqn in jaxpr.eqns:
        out.add(eqn.primitive.name)
        for v in eqn.params.values():
            inner = getattr(v, "jaxpr", None)
            if inner is not None:
                _primitives(getattr(inner, "jaxpr", inner), out)
    return out


@pytest.mark.parametrize("n", [4, 6, 11])
def test_expm_skew_uses_no_lapack_lu(rng, n):
    # Regression for the S^10 hang: jaxlib's batched LU (in jax.scipy.linalg.expm's Pade solve)
    # deadlocks when two run at once on a 2-thread intra-op pool. Also accurate for large angles.
    k = n * (n - 1) // 2
    W = np.asarray(skew(rng.uniform(-3, 3, (5, k)), n))
    prims = _primitives(jax.make_jaxpr(expm_skew)(W).jaxpr)
    assert "lu" not in prims and "custom_linear_solve" not in prims, prims
    E = np.asarray(expm_skew(W))
    np.testing.assert_allclose(E, np.vectorize(scipy.linalg.expm, signature="(n,n)->(n,n)")(W), atol=1e-12)
    np.testing.assert_allclose(np.swapaxes(E, -1, -2) @ E, np.broadcast_to(np.eye(n), E.shape), atol=1e-13)
