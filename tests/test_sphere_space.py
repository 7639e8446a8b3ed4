"""The homogeneous space (S^n, SO(n+1), m rho): sections, reductive split, invariance."""

import jax
import numpy as np
import pytest
from conftest import fast_first, random_rotation

from homtrack.core.so import skew
from homtrack.sphere import space as sphere

DIMS = [1, 2, 3, 5]


def _points(rng, n, num=200):
    q = rng.standard_normal((num, n + 1))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    e = np.zeros(n + 1)
    e[n] = 1.0
    # Include the poles and points 1e-8 away from them: each is regular for one chart.
    near = e + 1e-8 * rng.standard_normal(n + 1)
    near /= np.linalg.norm(near)
    return np.concatenate([q, [e, -e, near, -near]])


@pytest.mark.parametrize("n", fast_first(DIMS))
def test_sections_lift_points_to_rotations(rng, n):
    q = _points(rng, n)
    for chart in (0, 1):
        good = q[:, -1] > -0.5 if chart == 0 else q[:, -1] < 0.5
        S = np.asarray(sphere.section(q[good], chart))
        np.testing.assert_allclose(S[..., :, -1], q[good], atol=1e-15)
        np.testing.assert_allclose(np.swapaxes(S, -1, -2) @ S, np.broadcast_to(np.eye(n + 1), S.shape), atol=1e-14)
        np.testing.assert_allclose(np.linalg.det(S), 1.0, atol=1e-13)


@pytest.mark.parametrize("n", DIMS)
def test_reductive_split_is_a_direct_sum_and_ad_F_invariant(rng, n):
    d = n + 1
    X = np.asarray(skew(rng.standard_normal(d * (d - 1) // 2), d))
    Xf, Xq = (np.asarray(a) for a in sphere.split(X))
    np.testing.assert_allclose(Xf + Xq, X, atol=0)
    # f stabilises e_n; q is spanned by [[0, u], [-u^T, 0]].
    np.testing.assert_allclose(Xf[:, -1], 0.0, atol=0)
    np.testing.assert_allclose(Xq, np.asarray(sphere.horizontal(Xq[:n, n])), atol=0)
    F = np.asarray(sphere.embed_fiber(random_rotation(rng, n) if n > 1 else np.ones((1, 1))))
    np.testing.assert_allclose(F @ sphere.origin(n), sphere.origin(n), atol=1e-15)
    for part in (Xf, Xq):
        moved = F @ part @ F.T
        mf, mq = sphere.split(moved)
        # Ad_F keeps each summand in place (the definition of a reductive decomposition).
        np.testing.assert_allclose(mf if part is Xq else mq, 0.0, atol=1e-14)


@pytest.mark.parametrize("n", DIMS)
def test_metric_is_invariant_and_projection_is_orthogonal(rng, n):
    q = _points(rng, n, 50)
    v = np.asarray(sphere.project_tangent(q, rng.standard_normal(q.shape)))
    w = np.asarray(sphere.project_tangent(q, rng.standard_normal(q.shape)))
    np.testing.assert_allclose(np.sum(q * v, -1), 0.0, atol=1e-14)
    np.testing.assert_allclose(sphere.project_tangent(q, v), v, atol=1e-14)
    R = random_rotation(rng, n + 1)
    Rv, Rw = v @ R.T, w @ R.T
    np.testing.assert_allclose(sphere.metric(Rv, Rw, 2.5), sphere.metric(v, w, 2.5), atol=1e-13)
    # The differential of the action maps T_q S^n onto T_{Rq} S^n.
    np.testing.assert_allclose(np.sum(sphere.action(R, q) * Rv, -1), 0.0, atol=1e-13)


def test_random_states_lie_on_TSn():
    q, qd = sphere.random_states(jax.random.key(3), 1000, 4, speed_std=3.0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-15)
    np.testing.assert_allclose(np.sum(q * qd, -1), 0.0, atol=1e-13)
    # Uniform on the sphere: the mean of q is near 0 (std of the mean is ~ 1/sqrt(5 * 1000)).
    assert np.abs(np.mean(q, axis=0)).max() < 0.06
