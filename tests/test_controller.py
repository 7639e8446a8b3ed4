"""Corollary 1: the closed-loop error identity pointwise, and agreement with Theorem 1 computed
from its definitions by automatic differentiation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import fast_first, random_rotation

import homtrack.sphere as hs
from homtrack.core.so import expm_skew, skew
from homtrack.sphere.control import error_dynamics, tracking_force
from homtrack.sphere.plant import acceleration

DIMS = [1, 2, 3, 5]
BATCHES = [(), (7,), (2, 3)]


def _random_case(rng, n, batch, speed=3.0):
    """A random state and a random lift *jet* (Rd, Rd xi, Rd (xi^2 + xi_dot)): any lift, not
    only horizontal ones, so xi is a general element of so(n+1)."""
    d = n + 1
    q = rng.standard_normal(batch + (d,))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    qdot = speed * rng.standard_normal(batch + (d,))
    qdot -= np.sum(q * qdot, -1, keepdims=True) * q
    Rd = random_rotation(rng, d, batch)
    k = d * (d - 1) // 2
    xi = np.asarray(skew(rng.standard_normal(batch + (k,)), d))
    xi_dot = np.asarray(skew(rng.standard_normal(batch + (k,)), d))
    return q, qdot, Rd, Rd @ xi, Rd @ (xi @ xi + xi_dot), xi, xi_dot


@pytest.mark.parametrize("n", fast_first(DIMS))
@pytest.mark.parametrize("batch", fast_first(BATCHES))
@pytest.mark.parametrize("mass", fast_first([1.0, 0.37]))
def test_closed_loop_error_obeys_the_autonomous_error_system(rng, n, batch, mass):
    kp, kd = 2.3, 1.7
    q, qdot, Rd, Rd_dot, Rd_ddot, _, _ = _random_case(rng, n, batch)
    f = np.asarray(hs.tracking_force(q, qdot, Rd, Rd_dot, Rd_ddot, kp=kp, kd=kd, mass=mass))
    assert f.shape == batch + (n + 1,)
    np.testing.assert_allclose(np.sum(f * q, -1), 0.0, atol=1e-12)
    qddot = np.asarray(acceleration(q, qdot, f, mass))
    T = lambda A: np.swapaxes(A, -1, -2)  # noqa: E731
    mv = lambda A, x: np.einsum("...ij,...j->...i", A, x)  # noqa: E731
    e = mv(T(Rd), q)
    edot = mv(T(Rd_dot), q) + mv(T(Rd), qdot)
    eddot = mv(T(Rd_ddot), q) + 2 * mv(T(Rd_dot), qdot) + mv(T(Rd), qddot)
    np.testing.assert_allclose(eddot, error_dynamics(e, edot, kp, kd, mass), atol=1e-11)


def _theorem1_force(q, qdot, Rd, xi, xi_dot, kp, kd, mass):
    """Eq. (mechanical_tracking_control) evaluated literally for (S^n, Psi, m rho), P = -kP e_n.e,
    nu = kD rho: f = -dPsi*_{Rd^-1}(dP(e) + nu^flat(e_dot) + kappa^flat(nabla_{e^q'}(e^q' + 2 X))).

    The lift is the curve Rd(r) = Rd exp((r - t) xi + (r - t)^2 xi_dot / 2), whose jet at r = t
    is (Rd, Rd xi, Rd (xi^2 + xi_dot)); covariant derivatives are tangential projections of
    ordinary derivatives (Levi-Civita connection of the embedded sphere)."""
    d = q.shape[-1]
    en = jnp.zeros(d).at[-1].set(1.0)

    def Rd_of(s):
        return Rd @ expm_skew(s * xi + 0.5 * s * s * xi_dot)

    def e_q(s):  # the curve r -> Phi(g_d(r)^{-1}, q) with q held fixed
        return Rd_of(s).T @ q

    def X(s):  # the vector field r -> dPhi_{g_d(r)^{-1}}(qdot) along e_q
        return Rd_of(s).T @ qdot

    def Y(s):
        return jax.jvp(e_q, (s,), (1.0,))[1] + 2.0 * X(s)

    s0 = jnp.asarray(0.0)
    e = e_q(s0)
    Pm = jnp.eye(d) - jnp.outer(e, e)
    grad_P = jax.grad(lambda x: -kp * en @ x)(e)
    dP = Pm @ grad_P  # the differential restricted to T_e S^n
    edot = jax.jvp(e_q, (s0,), (1.0,))[1] + X(s0)  # d/dt (Rd(t)^T q(t))
    cov = Pm @ jax.jvp(Y, (s0,), (1.0,))[1]
    covector_at_e = dP + kd * edot + mass * cov
    # dPsi*_{Rd^{-1}} maps a covector omega at e to omega Rd^T at q; as a column, Rd omega.
    return -(Rd @ covector_at_e)


@pytest.mark.parametrize("n", fast_first(DIMS))
def test_corollary_1_equals_theorem_1_from_its_definitions(rng, n):
    kp, kd, mass = 3.1, 0.9, 1.7
    for _ in range(10):
        q, qdot, Rd, Rd_dot, Rd_ddot, xi, xi_dot = _random_case(rng, n, ())
        general = _theorem1_force(q, qdot, Rd, xi, xi_dot, kp, kd, mass)
        special = tracking_force(q, qdot, Rd, Rd_dot, Rd_ddot, kp, kd, mass)
        np.testing.assert_allclose(special, general, atol=1e-11)


def test_force_vanishes_on_the_reference_for_a_static_reference(rng):
    # With Rd constant and q = q_d, qdot = 0 the error sits at the origin: no force is needed.
    Rd = random_rotation(rng, 4)
    zero = np.zeros((4, 4))
    f = hs.tracking_force(Rd[:, -1], np.zeros(4), Rd, zero, zero, kp=5.0, kd=2.0)
    np.testing.assert_allclose(f, 0.0, atol=1e-15)


def test_linearised_error_system_has_the_expected_eigenvalues():
    # Near 0_TQ the error system is m e'' = -kP e - kD e' on T_{e_n} S^n: check by autodiff.
    kp, kd, m = 4.0, 1.0, 2.0
    n = 2

    def field(z):
        u, v = z[:n], z[n:]
        e = jnp.concatenate([u, jnp.sqrt(1.0 - u @ u)[None]])
        edot = jnp.concatenate([v, (-(u @ v) / e[-1])[None]])
        return jnp.concatenate([v, error_dynamics(e, edot, kp, kd, m)[:n]])

    J = np.asarray(jax.jacfwd(field)(jnp.zeros(2 * n)))
    eig = np.sort_complex(np.linalg.eigvals(J))
    expected = np.roots([m, kd, kp])
    np.testing.assert_allclose(eig, np.sort_complex(np.concatenate([expected, expected])), atol=1e-12)
