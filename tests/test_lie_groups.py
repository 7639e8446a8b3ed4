"""Lie groups: exp/log, Ad, ad, ad*, quaternions; parametrised over groups x batch x regime."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from homtrack.core.so import hat, vee
from homtrack.lie import SE2, SE3, SO2, SO3, Product, Rn, matrix_to_quat, quat_to_matrix
from conftest import fast_first

MATRIX_GROUPS = {"SO2": SO2(), "SO3": SO3(), "SE2": SE2(), "SE3": SE3()}
GROUPS = {**MATRIX_GROUPS, "R3": Rn(3), "R3xSO3": Product(Rn(3), SO3()), "SE2xSO2": Product(SE2(), SO2())}
BATCHES = [(), (5,), (2, 3)]


def _hat(group, xi):
    xi = jnp.asarray(xi)
    if isinstance(group, SO2):
        return xi[..., 0, None, None] * jnp.array([[0.0, -1.0], [1.0, 0.0]])
    if isinstance(group, SO3):
        return hat(xi)
    return type(group).hat(xi)


def _vee(group, X):
    X = np.asarray(X)
    if isinstance(group, SO2):
        return 0.5 * (X[..., 1, 0] - X[..., 0, 1])[..., None]
    if isinstance(group, SO3):
        return np.asarray(vee(X))
    return np.asarray(type(group).vee(X))


def _xi(rng, group, batch, regime):
    x = rng.standard_normal(batch + (group.dim,))
    if regime == "identity":
        return np.zeros_like(x)
    if regime == "near_identity":
        return 1e-8 * x
    # Stay inside the injectivity radius of every rotation factor.
    return 0.8 * x / max(1.0, np.abs(x).max() / 2.5)


@pytest.mark.parametrize("name", fast_first(GROUPS))
@pytest.mark.parametrize("batch", fast_first(BATCHES))
@pytest.mark.parametrize("regime", fast_first(["identity", "near_identity", "uniform"]))
def test_exp_log_round_trip(rng, name, batch, regime):
    G = GROUPS[name]
    xi = _xi(rng, G, batch, regime)
    np.testing.assert_allclose(G.log(G.exp(xi)), xi, atol=1e-12, rtol=1e-9)
    g = G.random(jax.random.key(rng.integers(1 << 30)), batch, scale=2.0)
    back = G.exp(G.log(g))
    for a, b in zip(jax.tree_util.tree_leaves(back), jax.tree_util.tree_leaves(g)):
        np.testing.assert_allclose(a, b, atol=1e-10)


@pytest.mark.parametrize("name", MATRIX_GROUPS)
def test_matrix_group_exp_is_the_matrix_exponential_of_hat(rng, name):
    G = MATRIX_GROUPS[name]
    xi = _xi(rng, G, (6,), "uniform")
    ref = np.stack([scipy.linalg.expm(np.asarray(_hat(G, x))) for x in xi])
    np.testing.assert_allclose(G.exp(xi), ref, atol=1e-12)


@pytest.mark.parametrize("name", MATRIX_GROUPS)
def test_Ad_and_ad_match_their_matrix_definitions(rng, name):
    G = MATRIX_GROUPS[name]
    g = np.asarray(G.random(jax.random.key(1), (4,), scale=2.0))
    x, y = _xi(rng, G, (4,), "uniform"), _xi(rng, G, (4,), "uniform")
    conj = g @ np.asarray(_hat(G, x)) @ np.linalg.inv(g)
    np.testing.assert_allclose(np.einsum("...ij,...j->...i", G.Ad(g), x), _vee(G, conj), atol=1e-12)
    Xh, Yh = np.asarray(_hat(G, x)), np.asarray(_hat(G, y))
    np.testing.assert_allclose(G.bracket(x, y), _vee(G, Xh @ Yh - Yh @ Xh), atol=1e-12)
    # d/ds Ad_{exp(s x)} at 0 = ad_x
    h = 1e-6
    dAd = (np.asarray(G.Ad(G.exp(h * x))) - np.asarray(G.Ad(G.exp(-h * x)))) / (2 * h)
    np.testing.assert_allclose(dAd, G.ad(x), atol=1e-8)


vecs = arrays(np.float64, 6, elements=st.floats(-2, 2, allow_nan=False, allow_subnormal=False))


@functools.cache
def _identity_terms(name):
    """The group maps each identity below needs, compiled once per group. Run operation by
    operation, a group's 60 examples took up to 6.4 s in the suite (SE(2) x SO(2): one dispatch
    per small operation); compiled, 0.3-0.7 s, the compilation included."""
    G = GROUPS[name]

    def terms(a, b, c, mu, small):
        ga, gb = G.exp(a), G.exp(b)
        return dict(Ad_ab=G.Ad(G.compose(ga, gb)), Ad_a=G.Ad(ga), Ad_b=G.Ad(gb), ad_star=G.ad_star(a, mu),
                    ab=G.bracket(a, b), ba=G.bracket(b, a),
                    jacobi=(G.bracket(a, G.bracket(b, c)) + G.bracket(b, G.bracket(c, a))
                            + G.bracket(c, G.bracket(a, b))),
                    log_exp=G.log(G.exp(small)), g_ginv=G.compose(ga, G.inverse(ga)))

    return jax.jit(terms)


@pytest.mark.parametrize("name", fast_first(GROUPS))
@given(a=vecs, b=vecs, c=vecs, mu=vecs)
def test_algebraic_identities(name, a, b, c, mu):
    G = GROUPS[name]
    d = G.dim
    a, b, c, mu = a[:d], b[:d], c[:d], mu[:d]
    # exp/log round trip inside the injectivity radius (|rotation angle| < pi): scale a down.
    small = a * min(1.0, 2.5 / max(np.linalg.norm(a), 1e-300))
    t = jax.tree_util.tree_map(np.asarray, _identity_terms(name)(a, b, c, mu, small))
    # Ad is a homomorphism: Ad_{g h} = Ad_g Ad_h.
    np.testing.assert_allclose(t["Ad_ab"], t["Ad_a"] @ t["Ad_b"], atol=1e-10)
    # ad* is the dual of ad for the standard pairing.
    np.testing.assert_allclose(t["ad_star"] @ b, mu @ t["ab"], atol=1e-10)
    # Jacobi identity and antisymmetry.
    np.testing.assert_allclose(t["jacobi"], 0.0, atol=1e-10)
    np.testing.assert_allclose(t["ab"], -t["ba"], atol=1e-12)
    np.testing.assert_allclose(t["log_exp"], small, atol=1e-10)
    # Inverse and identity.
    for x, y in zip(jax.tree_util.tree_leaves(t["g_ginv"]), jax.tree_util.tree_leaves(G.identity())):
        np.testing.assert_allclose(x, y, atol=1e-12)


@pytest.mark.parametrize("name", GROUPS)
def test_body_velocity_of_one_parameter_subgroups(rng, name):
    G = GROUPS[name]
    g0 = G.random(jax.random.key(4), (), scale=1.0)
    xi = _xi(rng, G, (), "uniform")
    curve = lambda t: G.compose(g0, G.exp(t * xi))  # noqa: E731
    g, gdot = jax.jvp(curve, (0.3,), (1.0,))
    np.testing.assert_allclose(G.body_velocity(g, gdot), xi, atol=1e-12)


def test_quaternions_match_scipy_scalar_last(rng):
    q = rng.standard_normal((200, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    np.testing.assert_allclose(quat_to_matrix(q), Rotation.from_quat(q).as_matrix(), atol=1e-14)
    R = Rotation.random(200, random_state=3).as_matrix()
    mine = np.asarray(matrix_to_quat(R))
    ref = Rotation.from_matrix(R).as_quat()
    ref = np.where(ref[:, 3:4] < 0, -ref, ref)
    np.testing.assert_allclose(mine, ref, atol=1e-13)
    # Half turns (w = 0) and the identity.
    for axis in np.eye(3):
        Rh = 2 * np.outer(axis, axis) - np.eye(3)
        np.testing.assert_allclose(quat_to_matrix(matrix_to_quat(Rh)), Rh, atol=1e-14)
    np.testing.assert_allclose(matrix_to_quat(np.eye(3)), [0, 0, 0, 1.0], atol=0)


def test_random_rotations_are_haar_distributed():
    R = np.asarray(SO3().random(jax.random.key(0), (20000,)))
    # Under Haar measure E[R] = 0 and E[tr R] = 0 (std of the mean ~ 1/sqrt(3 * 20000)).
    assert np.abs(R.mean(axis=0)).max() < 0.02
    assert abs(np.trace(R, axis1=-2, axis2=-1).mean()) < 0.03


def test_group_checks_refuse_bad_elements():
    with pytest.raises(ValueError, match=r"g must be orthogonal"):
        SO3().check("g", 1.01 * np.eye(3))
    with pytest.raises(ValueError, match=r"g must have determinant \+1"):
        SO3().check("g", np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match=r"g must have shape \(\*batch, 4, 4\)"):
        SE3().check("g", np.eye(3))
    with pytest.raises(ValueError, match=r"last row \(0, 0, 0, 1\)"):
        SE3().check("g", np.eye(4) + np.diag([0, 0, 0, 1.0]))
    with pytest.raises(ValueError, match=r"g must be a tuple of 2"):
        Product(Rn(3), SO3()).check("g", np.eye(3))
    with pytest.raises(ValueError, match=r"g\[0\] must be finite"):
        Product(Rn(3), SO3()).check("g", (np.array([np.nan, 0, 0]), np.eye(3)))


@pytest.mark.parametrize("name", fast_first(GROUPS))
@pytest.mark.parametrize("batch", fast_first(BATCHES))
def test_matrix_free_operations_equal_their_matrix_definitions(rng, name, batch):
    # bracket, ad_star and Ad_inv_apply are overridden factor by factor (no dim x dim matrices):
    # they must equal ad(x) y, ad(x)^T mu and Ad(g^-1) xi.
    G = GROUPS[name]
    x, y, mu = (_xi(rng, G, batch, "uniform") for _ in range(3))
    g = G.exp(_xi(rng, G, batch, "uniform"))
    mv = lambda A, v: np.einsum("...ij,...j->...i", A, v)  # noqa: E731
    np.testing.assert_allclose(G.bracket(x, y), mv(G.ad(x), y), atol=1e-12)
    np.testing.assert_allclose(G.ad_star(x, mu), mv(np.swapaxes(G.ad(x), -1, -2), mu), atol=1e-12)
    np.testing.assert_allclose(G.Ad_inv_apply(g, y), mv(G.Ad(G.inverse(g)), y), atol=1e-12)
