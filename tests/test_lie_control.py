"""Corollary 2: the closed-loop error identity, derived independently by autodiff along curves."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from homtrack import lie
from homtrack.lie import SE3, SO2, SO3, Product, Rn
from homtrack.lie.aerial import AerialRobot
from homtrack.lie.control import errors, tracking_torque
from homtrack.lie.navigation import (
    ProductSum,
    QuadraticRn,
    SE3Navigation,
    SO2Cosine,
    SO3Trace,
)
from homtrack.lie.plant import acceleration
from conftest import fast_first

CASES = {
    "SO3": (SO3(), SO3Trace((0.5, 1.0, 2.0))),
    "SE3": (SE3(), SE3Navigation((0.5, 1.0, 2.0), (1.0, 2.0, 0.5))),
    "R3xSO3": (Product(Rn(3), SO3()), ProductSum(QuadraticRn((1.0, 2.0, 3.0)), SO3Trace((0.5, 1.0, 2.0)))),
    "SO2": (SO2(), SO2Cosine(1.3)),
    "R2": (Rn(2), QuadraticRn((1.0, 3.0))),
    "SO3xSO2": (Product(SO3(), SO2()), ProductSum(SO3Trace((0.3, 0.6, 0.9)), SO2Cosine(2.0))),
}


def _spd(rng, d):
    A = rng.standard_normal((d, d))
    return A @ A.T + d * np.eye(d)  # non-isotropic, with off-diagonal coupling


@pytest.mark.parametrize("name", fast_first(CASES))
def test_error_obeys_the_autonomous_error_system(rng, name):
    G, nav = CASES[name]
    d = G.dim
    I, D = jnp.asarray(_spd(rng, d)), jnp.asarray(_spd(rng, d))
    for trial in range(5):
        keys = jax.random.split(jax.random.key(trial), 2)
        g0, gd0 = G.random(keys[0], (), scale=2.0), G.random(keys[1], (), scale=2.0)
        xi, xid, xidd = (jnp.asarray(rng.standard_normal(d)) for _ in range(3))
        tau = tracking_torque(G, g0, xi, gd0, xid, xidd, I, D, nav)
        xidot = acceleration(G, xi, tau, I)

        # Curves with the given jets at s = 0: g(s) = g0 exp(s xi + s^2 xi_dot / 2), likewise g_d.
        def g_of(s):
            return G.retract(g0, s * xi + 0.5 * s * s * xidot)

        def gd_of(s):
            return G.retract(gd0, s * xid + 0.5 * s * s * xidd)

        def xi_e_of(s):
            g, gdot = jax.jvp(g_of, (s,), (1.0,))
            gd, gddot = jax.jvp(gd_of, (s,), (1.0,))
            return errors(G, g, G.body_velocity(g, gdot), gd, G.body_velocity(gd, gddot))[1]

        def e_of(s):
            return G.between(gd_of(s), g_of(s))

        e, edot = jax.jvp(e_of, (0.0,), (1.0,))
        xi_e, xi_e_dot = jax.jvp(xi_e_of, (0.0,), (1.0,))
        # e_dot = e xi_e, and I xi_e_dot = ad*_{xi_e}(I xi_e) - zeta_P(e) - D xi_e.
        np.testing.assert_allclose(G.body_velocity(e, edot), xi_e, atol=1e-11)
        rhs = G.ad_star(xi_e, I @ xi_e) - nav.zeta(e) - D @ xi_e
        np.testing.assert_allclose(I @ xi_e_dot, rhs, atol=1e-10)


def test_torque_vanishes_on_the_reference(rng):
    G, nav = CASES["SE3"]
    I = np.diag([2.0, 2.0, 2.0, 0.1, 0.2, 0.3])
    D = np.eye(6)
    g = G.random(jax.random.key(0), (), scale=2.0)
    xi, xidd = rng.standard_normal(6), rng.standard_normal(6)
    # On the reference the controller supplies exactly the Euler-Poincare feedforward.
    tau = lie.tracking_torque(G, g, xi, g, xi, xidd, inertia=I, damping=D, nav=nav)
    expected = I @ xidd - np.asarray(G.ad_star(xi, I @ xi))
    np.testing.assert_allclose(tau, expected, atol=1e-12)


def test_batched_torque_matches_single_calls(rng):
    G, nav = CASES["R3xSO3"]
    I = np.diag([1.5, 1.5, 1.5, 0.03, 0.04, 0.05])
    D = np.diag([3.0, 3.0, 3.0, 0.3, 0.3, 0.3])
    g = G.random(jax.random.key(1), (4,), scale=2.0)
    gd = G.random(jax.random.key(2), (4,), scale=2.0)
    xi, xid, xidd = (rng.standard_normal((4, 6)) for _ in range(3))
    batched = np.asarray(lie.tracking_torque(G, g, xi, gd, xid, xidd, inertia=I, damping=D, nav=nav))
    for i in range(4):
        one = lie.tracking_torque(G, tuple(x[i] for x in g), xi[i], tuple(x[i] for x in gd), xid[i], xidd[i],
                                  inertia=I, damping=D, nav=nav)
        np.testing.assert_allclose(batched[i], one, atol=1e-13)


def test_gravity_compensation_makes_the_robot_the_abstract_system(rng):
    robot = AerialRobot(mass=1.3, J=(0.02, 0.03, 0.04))
    G = robot.group
    g = G.random(jax.random.key(3), (8,), scale=3.0)
    xi, tau = rng.standard_normal((8, 6)), rng.standard_normal((8, 6))
    abstract = acceleration(G, jnp.asarray(xi), jnp.asarray(tau), jnp.asarray(robot.inertia))
    np.testing.assert_allclose(robot.acceleration(g, jnp.asarray(xi), jnp.asarray(tau)), abstract, atol=1e-12)
    # Without compensation (f_b = R^T u) the robot falls at g0.
    f_b = np.einsum("nji,nj->ni", np.asarray(g[1]), tau[:, :3])
    raw = np.asarray(robot.physical_acceleration(g, jnp.asarray(xi), f_b, tau[:, 3:]))
    np.testing.assert_allclose(raw[:, :3] - np.asarray(abstract)[:, :3], np.tile([0, 0, -robot.gravity], (8, 1)), atol=1e-12)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(inertia=np.diag([1.0, -1.0, 1.0])), "inertia must be positive definite"),
        (dict(damping=np.ones((3, 3))), "damping must be positive definite"),
        (dict(inertia=np.eye(4)), r"inertia must be a 3x3 matrix"),
        (dict(g=1.01 * np.eye(3)), "g must be orthogonal"),
        (dict(g_d=np.diag([1.0, 1.0, -1.0])), r"g_d must have determinant \+1"),
        (dict(xi=np.zeros(4)), "xi must have last axis of length 3"),
        (dict(xi_d=np.array([np.nan, 0, 0])), "xi_d must be finite"),
        (dict(nav=QuadraticRn((1.0, 1.0, 1.0))), "nav is a navigation function on"),
    ],
)
def test_tracking_torque_refuses_bad_input(kw, match):
    args = dict(g=np.eye(3), xi=np.zeros(3), g_d=np.eye(3), xi_d=np.zeros(3), xi_d_dot=np.zeros(3),
                inertia=np.eye(3), damping=np.eye(3), nav=SO3Trace())
    args.update(kw)
    with pytest.raises(ValueError, match=match):
        lie.tracking_torque(SO3(), args.pop("g"), args.pop("xi"), args.pop("g_d"), args.pop("xi_d"),
                            args.pop("xi_d_dot"), **args)
