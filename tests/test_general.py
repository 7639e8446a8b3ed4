"""Theorem 1 on user-defined spaces: agreement with Corollaries 1 and 2, the error-dynamics
identity on every shipped space, the general lift, Remark 1, and refusals of bad definitions."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import fast_first, random_rotation

from homtrack.core.compile import setup_jit
from homtrack.core.so import hat, skew, vee
from homtrack.general import control as gc
from homtrack.general import spaces as S
from homtrack.general.space import HomogeneousSpace, expm
from homtrack.lie import SO3
from homtrack.lie.control import tracking_torque as corollary2
from homtrack.lie.navigation import SO3Trace
from homtrack.sphere.control import tracking_force as corollary1


@functools.lru_cache(maxsize=None)
def space(name):
    return {
        "S1": lambda: S.sphere_space(1, mass=0.7),
        "S2": lambda: S.sphere_space(2, mass=0.7),
        "S3": lambda: S.sphere_space(3, mass=0.7),
        "V2R4": lambda: S.stiefel_space(4, 2),
        "H2": lambda: S.hyperbolic_plane(mass=1.3),
        "S2xS2": lambda: S.sphere_product_space(1.0, 0.5),
        "R3xS2": lambda: S.position_pointing_space(2.0, 0.5),
        # built once for the tests that use them (each construction checks and derives the space)
        "S2_unit": lambda: S.sphere_space(2),
        "SO3": lambda: S.so3_space(np.eye(3)),
        "SO3_123": lambda: S.so3_space(np.diag([1.0, 2.0, 3.0])),
        "SO3_coupled": lambda: S.so3_space(SO3_COUPLED),
    }[name]()


SO3_COUPLED = np.array([[1.0, 0.1, 0.0], [0.1, 2.0, 0.2], [0.0, 0.2, 3.0]])  # a non-diagonal inertia


NAV = {
    "S1": S.sphere_navigation(1, 2.0),
    "S2": S.sphere_navigation(2, 2.0),
    "S3": S.sphere_navigation(3, 2.0),
    "V2R4": S.stiefel_navigation(4, 2, (2.0, 1.0)),
    "H2": S.hyperbolic_navigation(1.5),
    "S2xS2": S.sphere_product_navigation(2.0, 1.0),
    "R3xS2": S.position_pointing_navigation((1.0, 2.0, 3.0), 1.5),
}


def _random_jet(sp, rng):
    # Moderate group elements: on H^2 a boost of rapidity a scales coordinates by cosh(a), and
    # round-off with them; 0.6 keeps every check at the 1e-9 level on every space.
    m = sp.basis.shape[0]
    g = np.asarray(expm(sp.algebra(jnp.asarray(0.6 * rng.standard_normal(m)))))
    Xi = np.asarray(sp.algebra(jnp.asarray(rng.standard_normal(m))))
    Xi_dot = np.asarray(sp.algebra(jnp.asarray(rng.standard_normal(m))))
    return g, Xi, Xi_dot


def _random_state(sp, rng):
    q = np.asarray(sp.action(jnp.asarray(_random_jet(sp, rng)[0]), jnp.asarray(sp.origin)))
    qdot = np.asarray(sp.project(jnp.asarray(q), jnp.asarray(rng.standard_normal(q.size))))
    return q, qdot


BLOCKS = {"S2": ((0, 3, True),), "V2R4": ((0, 4, True),), "H2": ((0, 3, False),),
          "S2xS2": ((0, 3, True), (3, 6, True)), "R3xS2": ((0, 4, False), (4, 7, True)), "SO3": ((0, 3, True),)}


@pytest.mark.parametrize("name", list(BLOCKS))
def test_group_inverse_by_blocks_is_the_inverse(rng, name):
    sp = space(name)
    assert sp.inverse_blocks == BLOCKS[name]
    for scale in (0.0, 1e-8, 0.6, 3.0):
        m = sp.basis.shape[0]
        g = expm(sp.algebra(jnp.asarray(scale * rng.standard_normal(m))))
        g, g_inv = np.asarray(g), np.asarray(sp.group_inverse(g))
        cond = np.linalg.cond(g)  # large for boosts on H^2; expm is orthogonal to ~1e-13, no better
        assert np.abs(g_inv @ g - np.eye(len(g))).max() <= 1e-12 * cond
        assert np.abs(g_inv - np.linalg.inv(g)).max() <= 1e-12 * cond * np.abs(g_inv).max()


def test_inverse_blocks_merge_what_the_basis_couples():
    B = np.zeros((2, 4, 4))
    B[0, 0, 2], B[0, 2, 0] = 1.0, -1.0  # couples 0 and 2 across 1: one block [0, 3)
    B[1, 3, 3] = 1.0  # a scaling: not skew
    from homtrack.general.space import _inverse_blocks

    assert _inverse_blocks(B) == ((0, 3, True), (3, 4, False))
    B[1, 3, 3], B[1, 1, 3] = 0.0, 1.0  # now 1 and 3 couple too, not skew: one block
    assert _inverse_blocks(B) == ((0, 4, False),)


@pytest.mark.parametrize("n", fast_first([1, 2, 3]))
def test_theorem1_reduces_to_corollary1_on_spheres(rng, n):
    sp = space(f"S{n}")
    design = gc.TrackingDesign(S.sphere_navigation(n, 2.0), kd=1.3 / 0.7)  # nu = kD rho = (kD/m) kappa
    force = setup_jit(functools.partial(gc.tracking_force, sp, design))
    for _ in range(5):
        q, qdot = _random_state(sp, rng)
        Rd = random_rotation(rng, n + 1)
        k = (n + 1) * n // 2
        xi, xi_dot = (np.asarray(skew(rng.standard_normal(k), n + 1)) for _ in range(2))
        general = np.asarray(force(q, qdot, Rd, xi, xi_dot))
        special = np.asarray(corollary1(q, qdot, Rd, Rd @ xi, Rd @ (xi @ xi + xi_dot), 2.0, 1.3, 0.7))
        # Covectors agree on T_q S^n (the general one is defined modulo the normal direction).
        P = np.eye(n + 1) - np.outer(q, q)
        np.testing.assert_allclose(P @ general, special, atol=1e-9)


@pytest.mark.slow
def test_theorem1_reduces_to_corollary2_on_so3(rng):
    I = SO3_COUPLED
    D = np.diag([0.5, 0.7, 0.9])
    sp = space("SO3_coupled")
    K = np.diag([0.5, 1.0, 2.0])
    design = gc.TrackingDesign(lambda q: jnp.trace(K @ (jnp.eye(3) - q.reshape(3, 3))),
                               dissipation=S.so3_metric(D))
    G = SO3()
    force = setup_jit(functools.partial(gc.tracking_force, sp, design))
    for _ in range(5):
        R, Rd = random_rotation(rng, 3), random_rotation(rng, 3)
        w, wd, wdd = (rng.standard_normal(3) for _ in range(3))
        Xi, Xi_dot = (np.asarray(G.ad(x)) for x in (wd, wdd))  # hat
        qdot = (R @ np.asarray(G.ad(w))).reshape(9)
        f = np.asarray(force(R.reshape(9), qdot, Rd, Xi, Xi_dot))
        # tau_i = <f, R hat(e_i)>: the left-trivialised force.
        tau = np.array([f @ (R @ np.asarray(G.ad(e))).reshape(9) for e in np.eye(3)])
        expected = np.asarray(corollary2(G, R, w, Rd, wd, wdd, jnp.asarray(I), jnp.asarray(D), SO3Trace(np.diag(K))))
        np.testing.assert_allclose(tau, expected, atol=1e-9)


def _identity_gap(sp, design, q, qdot, qddot, g, Xi, Xi_dot):
    """``nabla_{e_dot} e_dot`` of the error curve of a state with acceleration ``qddot`` under the
    lift jet ``(g, Xi, Xi_dot)``, minus the invariant error dynamics: zero under Theorem 1."""

    def e_curve(r):
        gd = g @ expm(r * Xi + 0.5 * r * r * Xi_dot)
        return sp.action(jnp.linalg.inv(gd), q + r * qdot + 0.5 * r * r * qddot)

    def e_dot_curve(r):
        return jax.jvp(e_curve, (r,), (jnp.ones_like(r),))[1]

    r0 = jnp.zeros(())
    return sp.covariant_derivative(e_curve, e_dot_curve, r0) - gc.error_dynamics(sp, design, e_curve(r0), e_dot_curve(r0))


@pytest.mark.parametrize("name", fast_first(["S2", "V2R4", "H2", "S2xS2", "R3xS2"]))
def test_error_dynamics_identity_on_every_space(rng, name):
    sp = space(name)
    design = gc.TrackingDesign(NAV[name], kd=0.8)

    @setup_jit
    def gap(q, qdot, g, Xi, Xi_dot, v):
        f = gc.tracking_force(sp, design, q, qdot, g, Xi, Xi_dot)
        # The closed loop's form: the force without the covariant derivative's normal part, into
        # the plant's constrained acceleration. It may differ from f only in the annihilator of T_q Q.
        f_loop = gc.tracking_force_from_jet(sp, design, q, qdot, gc.inverse_lift_jet(g, Xi, Xi_dot), tangent=False)
        return (_identity_gap(sp, design, q, qdot, sp.acceleration(q, qdot, sp.sharp(q, f)), g, Xi, Xi_dot),
                _identity_gap(sp, design, q, qdot, sp.force_acceleration(q, qdot, f_loop), g, Xi, Xi_dot),
                (f_loop - f) @ sp.project(q, v), jnp.abs(f_loop - f).max())

    differ = 0.0
    for _ in range(4):
        q, qdot = _random_state(sp, rng)
        g, Xi, Xi_dot = _random_jet(sp, rng)
        gap_f, gap_loop, on_tangent, size = gap(q, qdot, g, Xi, Xi_dot, jnp.asarray(rng.standard_normal(q.shape)))
        np.testing.assert_allclose(gap_f, 0.0, atol=1e-9)
        np.testing.assert_allclose(gap_loop, 0.0, atol=1e-9)
        np.testing.assert_allclose(on_tangent, 0.0, atol=1e-9 * max(1.0, float(size)))
        differ = max(differ, float(size))
    if sp.codim:  # the normal part is not zero, so the second identity checks the loop's own force
        assert differ > 1e-6


@pytest.mark.parametrize("name", fast_first(["S2", "V2R4", "H2"]))
def test_general_lift_is_exact_and_horizontal(rng, name):
    sp = space(name)
    # A reference: the orbit of the origin under a fixed one-parameter subgroup, reparametrised.
    A = sp.algebra(jnp.asarray(rng.standard_normal(sp.basis.shape[0])))

    def pos(t):
        return sp.action(expm((jnp.sin(t) + 0.3 * t) * A), jnp.asarray(sp.origin))

    def ref(t):
        (q, v), (_, a) = jax.jvp(lambda s: jax.jvp(pos, (s,), (1.0,)), (t,), (1.0,))
        return q, v, a

    g = gc.correct_fiber(sp, jnp.eye(sp.group_size), ref(0.0)[0], iterations=8)
    step = setup_jit(lambda g, t: gc.lift_step(sp, ref, g, t, 0.05))
    velocity = setup_jit(lambda g, t: gc.lift_velocity(sp, g, *ref(t))[0])
    position = setup_jit(lambda g, t: (sp.action(g, jnp.asarray(sp.origin)), ref(t)[0]))
    stab = jnp.asarray(sp._stabilizer_basis(np.asarray(sp.infinitesimal_action(jnp.asarray(sp.origin)))))
    for k in range(40):
        t = 0.05 * k
        # Body velocity in q: orthogonal (Frobenius) to the stabilizer algebra.
        assert float(jnp.abs(jnp.einsum("ijk,jk->i", stab, velocity(g, t))).max(initial=0.0)) < 1e-10
        g = step(g, t)
        lifted, target = position(g, t + 0.05)
        np.testing.assert_allclose(lifted, target, atol=1e-12)


@pytest.mark.slow
def test_feedback_transformation_makes_the_double_pendulum_the_invariant_system(rng):
    sp = space("S2xS2")
    m1, m2, l1, l2, grav = 1.0, 0.5, 1.0, 0.8, 9.81
    actual = gc.ActualSystem(
        metric=S.spherical_double_pendulum_metric(m1, m2, l1, l2),
        force=lambda q, qd: -grav * jnp.concatenate([(m1 + m2) * l1 * jnp.array([0, 0, 1.0]), m2 * l2 * jnp.array([0, 0, 1.0])]),
    )
    inv = HomogeneousSpace(name="S2xS2-inv", constraint=sp.constraint, basis=sp.basis, action=sp.action,
                           origin=sp.origin, metric=lambda q: jnp.diag(jnp.array([(m1 + m2) * l1**2] * 3 + [m2 * l2**2] * 3)),
                           complement=sp.complement)
    @setup_jit
    def both(q, qdot, f_virtual):
        u = gc.feedback_transformation(inv, actual, q, qdot, f_virtual)
        return gc.actual_acceleration(inv, actual, q, qdot, u), inv.acceleration(q, qdot, inv.sharp(q, f_virtual))

    for _ in range(5):
        q, qdot = _random_state(inv, rng)
        qddot_actual, qddot_target = both(q, qdot, jnp.asarray(rng.standard_normal(6)))
        np.testing.assert_allclose(qddot_actual, qddot_target, atol=1e-10)
    # The difference tensor is genuinely nonzero: the coupled metric is not the product one.
    D = gc.difference_tensor(inv, actual, jnp.asarray(q), jnp.asarray(qdot))
    assert float(jnp.abs(D).max()) > 1e-3


def test_bad_definitions_are_refused_naming_the_property():
    base = dict(constraint=lambda q: jnp.atleast_1d(q @ q - 1.0), basis=S.so_basis(3), origin=np.array([0, 0, 1.0]))
    with pytest.raises(ValueError, match="metric is not invariant"):
        HomogeneousSpace(name="bad-metric", action=lambda g, q: g @ q,
                         metric=lambda q: jnp.diag(jnp.array([1.0, 2.0, 3.0])), **base).validate()
    with pytest.raises(ValueError, match="not transitive"):
        HomogeneousSpace(name="bad-action", action=lambda g, q: q, metric=lambda q: jnp.eye(3), **base).validate()
    with pytest.raises(ValueError, match="origin does not satisfy"):
        HomogeneousSpace(name="bad-origin", constraint=base["constraint"], basis=base["basis"],
                         origin=np.array([0, 0, 2.0]), action=lambda g, q: g @ q, metric=lambda q: jnp.eye(3)).validate()


@pytest.mark.slow
@pytest.mark.parametrize("case", fast_first(["stiefel", *(pytest.param(c, marks=pytest.mark.slow) for c in
                                               ("hyperbolic", "pointing", "sphere_pair", "double_pendulum",
                                                "spherical_pendulum", "heavy_top"))]))
def test_closed_loop_error_matches_an_independent_integration_of_the_error_system(case):
    """The strongest test (DESIGN.md): e(t) = Phi(g_d(t)^-1, q(t)) from the simulated closed loop
    (with Remark 1's transformation where the plant is not invariant) against solve_ivp of the
    error system alone, which knows nothing of the reference, the lift or the plant."""
    from scipy.integrate import solve_ivp

    from homtrack.general.problems import PROBLEMS, random_states
    from homtrack.general.closed_loop import simulate

    p = PROBLEMS[case]()
    sp, design, ref = p.space, p.design, p.reference
    q0, qd0 = random_states(sp, jax.random.key(4), 2, 1.0, p.spread)
    out = simulate(sp, design, ref, q0, qd0, t_final=2.0, dt=5e-3, save_every=40, actual=p.actual)
    N = sp.ambient_dim

    @setup_jit
    def error(q, qdot, g, t):
        Xi, Xi_dot = gc.lift_velocity(sp, g, *ref(t))
        return gc.error_state(sp, q, qdot, g, Xi, Xi_dot)

    @setup_jit
    def rhs(z):
        e, v = z[:N], z[N:]
        return jnp.concatenate([v, sp.acceleration(e, v, gc.error_dynamics(sp, design, e, v))])

    t = np.asarray(out.t)
    for i in range(2):
        e, edot = zip(*(error(out.q[k, i], out.qdot[k, i], out.g_d[k], out.t[k]) for k in range(t.size)))
        e, edot = np.asarray(e), np.asarray(edot)
        sol = solve_ivp(lambda _, z: np.asarray(rhs(jnp.asarray(z))), (0.0, 2.0), np.concatenate([e[0], edot[0]]),
                        method="DOP853", rtol=1e-11, atol=1e-11, t_eval=t)
        np.testing.assert_allclose(e, sol.y[:N].T, atol=1e-7)
        np.testing.assert_allclose(edot, sol.y[N:].T, atol=1e-7)
    # The lift stays exact and the states on Q.
    np.testing.assert_allclose(jax.vmap(lambda g: sp.action(g, jnp.asarray(sp.origin)))(out.g_d), out.q_d, atol=1e-12)
    np.testing.assert_allclose(jax.vmap(jax.vmap(sp.constraint))(out.q), 0.0, atol=1e-12)


def test_the_general_loops_chunk_width_changes_nothing_but_the_layout(monkeypatch):
    """37 states through Remark 1's spherical pendulum in chunks of 16 (the last padded, two
    threads) and in one chunk: the same trajectories, and the caller's states are not consumed."""
    from homtrack.general import closed_loop as cl
    from homtrack.general.problems import PROBLEMS, random_states

    p = PROBLEMS["spherical_pendulum"]()
    q0, qd0 = random_states(p.space, jax.random.key(7), 37, 1.0, p.spread)
    runs = {}
    for chunk in (16, cl.CHUNK):
        monkeypatch.setattr(cl, "CHUNK", chunk)
        runs[chunk] = cl.simulate(p.space, p.design, p.reference, q0, qd0, t_final=0.4, dt=1e-2, save_every=10,
                                  actual=p.actual)
    small, wide = runs[16], runs[cl.CHUNK]
    assert small.q.shape == wide.q.shape == (5, 37, 3)
    assert not (q0.is_deleted() or qd0.is_deleted())
    np.testing.assert_allclose(small.q[0], q0, rtol=0, atol=1e-12)  # projected onto Q, to round-off
    np.testing.assert_allclose(small.q, wide.q, rtol=0, atol=1e-14)
    np.testing.assert_allclose(small.qdot, wide.qdot, rtol=0, atol=1e-13)
    assert float(jnp.abs(small.q[-1] - small.q[0]).max()) > 1e-2  # the states moved


@pytest.mark.parametrize("case", fast_first(["spherical_pendulum", "double_pendulum", pytest.param("heavy_top", marks=pytest.mark.slow)]))
def test_error_dynamics_identity_through_remark_1(rng, case):
    """The actual (non-invariant, forced) plant driven by feedback_transformation(Theorem 1's
    force) obeys the invariant error dynamics pointwise, at random states and lift jets."""
    from homtrack.general.problems import PROBLEMS

    p = PROBLEMS[case]()
    sp, design, actual = p.space, p.design, p.actual

    @setup_jit
    def gap(q, qdot, g, Xi, Xi_dot, v):
        f = gc.tracking_force(sp, design, q, qdot, g, Xi, Xi_dot)
        u = gc.feedback_transformation(sp, actual, q, qdot, f)
        qddot = gc.actual_acceleration(sp, actual, q, qdot, u)
        # The closed loop's form (closed_loop._closed_loop_field): the force and the actual input
        # without their normal parts, which the actual plant's multiplier absorbs.
        f_loop = gc.tracking_force_from_jet(sp, design, q, qdot, gc.inverse_lift_jet(g, Xi, Xi_dot), tangent=False)
        u_loop = gc.feedback_transformation(sp, actual, q, qdot, f_loop, tangent=False)
        qddot_loop = gc.actual_acceleration(sp, actual, q, qdot, u_loop)
        # The shared elimination against the two separate computations it replaces.
        a0, s = sp.geodesic_acceleration_and_sharp(q, qdot, f)
        shared = jnp.abs(a0 - sp.acceleration(q, qdot, jnp.zeros_like(q))).max() + jnp.abs(s - sp.sharp(q, f)).max()
        return (_identity_gap(sp, design, q, qdot, qddot, g, Xi, Xi_dot),
                _identity_gap(sp, design, q, qdot, qddot_loop, g, Xi, Xi_dot),
                (u_loop - u) @ sp.project(q, v), jnp.abs(u_loop - u).max(), shared)

    differ = 0.0
    for _ in range(3):
        q, qdot = _random_state(sp, rng)
        gap_u, gap_loop, on_tangent, size, shared = gap(q, qdot, *_random_jet(sp, rng), jnp.asarray(rng.standard_normal(q.shape)))
        np.testing.assert_allclose(gap_u, 0.0, atol=1e-9)
        np.testing.assert_allclose(gap_loop, 0.0, atol=1e-9)
        np.testing.assert_allclose(on_tangent, 0.0, atol=1e-9 * max(1.0, float(size)))
        np.testing.assert_allclose(shared, 0.0, atol=1e-12)
        differ = max(differ, float(size))
    assert differ > 1e-6  # the loop's input is not the public one: the identity above is its own check


@pytest.mark.slow
def test_heavy_top_plant_is_euler_equations_with_gravity(rng):
    """The general plant of Remark 1's actual system (autodiff Levi-Civita connection of the
    left-invariant metric J in R^9) against the classical heavy top:
    J w_dot = J w x w + tau + m g (R^T e3) x c, with tau_i = f . vec(R e_i^)."""
    J = np.diag([0.3, 0.5, 0.7]) + 0.05 * np.ones((3, 3))
    m, grav, c = 1.3, 9.81, np.array([0.05, -0.02, 0.2])
    sp = space("SO3")
    top = S.heavy_top(J, m, c, grav)
    acc = setup_jit(lambda q, qdot, f: gc.actual_acceleration(sp, top, q, qdot, f))
    for _ in range(3):
        R = random_rotation(rng, 3)
        w = rng.standard_normal(3)
        f = rng.standard_normal(9)
        Rddot = np.asarray(acc(R.reshape(9), (R @ hat(w)).reshape(9), f)).reshape(3, 3)
        w_dot = np.asarray(vee(R.T @ Rddot - hat(w) @ hat(w)))
        tau = np.array([f @ (R @ hat(e)).reshape(9) for e in np.eye(3)])
        expected = np.linalg.solve(J, np.cross(J @ w, w) + tau + m * grav * np.cross(R.T @ np.array([0, 0, 1.0]), c))
        np.testing.assert_allclose(w_dot, expected, atol=1e-9)
    # Against the bi-invariant design metric the connections differ: a genuine difference tensor.
    D = gc.difference_tensor(sp, top, jnp.asarray(R.reshape(9)), jnp.asarray((R @ hat(w)).reshape(9)))
    assert float(jnp.abs(D).max()) > 1e-2


def test_spherical_pendulum_plant_is_the_textbook_pendulum(rng):
    sp = space("S2_unit")
    m, l, grav = 0.8, 1.2, 9.81
    pend = S.spherical_pendulum(m, l, grav)
    for _ in range(3):
        q = rng.standard_normal(3)
        q /= np.linalg.norm(q)
        qdot = np.cross(q, rng.standard_normal(3))
        f = rng.standard_normal(3)
        a = np.asarray(gc.actual_acceleration(sp, pend, jnp.asarray(q), jnp.asarray(qdot), jnp.asarray(f)))
        P = np.eye(3) - np.outer(q, q)
        expected = -(qdot @ qdot) * q + P @ (f / (m * l * l) - grav / l * np.array([0, 0, 1.0]))
        np.testing.assert_allclose(a, expected, atol=1e-10)


@pytest.mark.slow
def test_double_pendulum_under_gravity_converges_through_remark_1():
    from homtrack.demos.general import GeneralDemoConfig, run

    summary = run(GeneralDemoConfig(num=6, t_final=12.0, cases=("double_pendulum",),
                                    out=str(__import__("tempfile").mkdtemp())))
    assert summary["cases"]["double_pendulum"]["fraction_converged"] == 1.0
    assert summary["cases"]["double_pendulum"]["worst_final_error"] < 1e-6


@pytest.mark.slow
def test_stiefel_navigation_has_the_origin_as_its_only_minimum():
    # Gradient flow from random frames ends at the origin, or at saddles/maxima that a
    # perturbation leaves; no second local minimum.
    sp = space("V2R4")
    P = S.stiefel_navigation(4, 2, (8.0, 4.0))

    @setup_jit
    def descend(q):
        def body(q, _):
            g = sp.project(q, jax.grad(P)(q))
            return sp.retract(q - 0.05 * g), None

        return jax.lax.scan(body, q, None, length=3000)[0]

    q0 = jax.vmap(lambda k: sp.random_point(k, 3.0))(jax.random.split(jax.random.key(9), 64))
    ends = jax.vmap(descend)(q0)
    np.testing.assert_allclose(np.asarray(ends), np.broadcast_to(sp.origin, ends.shape), atol=1e-6)


def test_a_potential_with_a_second_local_minimum_is_refused():
    sp = space("S2")
    gc.check_navigation(sp, S.sphere_navigation(2, 1.0), num=16)  # a navigation function passes
    with pytest.raises(ValueError, match="not a navigation function.*another local minimum"):
        # 1 - (e_n . q)^2 has minima at both poles.
        gc.check_navigation(sp, lambda q: 1.0 - q[2] ** 2, num=16)



@pytest.mark.slow
@pytest.mark.parametrize("case", fast_first(["stiefel", "heavy_top"]))
def test_the_general_closed_loop_calls_no_lapack(case):
    # Batched LAPACK LU can deadlock on a 2-thread pool (homtrack.core.linalg); the general loop,
    # whose metric solves are batched over the states, uses the elimination in core.linalg instead.
    from homtrack.core.linalg import solve
    from homtrack.general.problems import PROBLEMS
    from homtrack.general import closed_loop as cl

    p = PROBLEMS[case]()
    sp = p.space
    q0 = jnp.stack([jnp.asarray(sp.origin)] * 3, axis=-1)  # structure-of-arrays, as the driver stores a chunk
    g0 = jnp.eye(sp.group_size)
    dt = jnp.asarray(0.01)
    # only the table's shapes are needed to trace the chunk: nothing is compiled for them
    table = jax.eval_shape(lambda g: cl.lift_table(sp, p.reference, g, jnp.asarray(0.0), dt, 1)[0], g0)
    chunk = jax.make_jaxpr(lambda tb, q: cl._run_chunk.__wrapped__(sp, p.design, p.actual, dt, tb, q, jnp.zeros_like(q),
                                                                   save_every=1))(table, q0)
    lift = jax.make_jaxpr(lambda g: cl._table_block.__wrapped__(sp, p.reference, g, jnp.asarray(0.0), dt, num_steps=2,
                                                                save_every=1))(g0)
    prims = set()

    def walk(j):
        for e in j.eqns:
            prims.add(e.primitive.name)
            for v in e.params.values():
                inner = getattr(v, "jaxpr", None)
                if inner is not None:
                    walk(getattr(inner, "jaxpr", inner))

    walk(chunk.jaxpr)
    walk(lift.jaxpr)
    assert "dot_general" in prims and "scan" in prims  # the walk reached the loop body
    assert not prims & {"lu", "lu_pivots_to_permutation", "custom_linear_solve", "svd", "eigh"}, prims
    A = np.array([[0.0, 2.0, 1.0], [1.0, 0.0, 3.0], [4.0, 1.0, 0.0]])  # zero diagonal: needs pivoting
    np.testing.assert_allclose(solve(A, np.eye(3)), np.linalg.inv(A), atol=1e-14)
    AA, b = np.stack([A, A.T]), np.ones((2, 3))
    np.testing.assert_allclose(solve(AA, b), np.linalg.solve(AA, b[..., None])[..., 0], atol=1e-14)


@pytest.mark.slow
def test_a_constant_metric_is_detected_and_solves_as_the_elimination_does(rng):
    from homtrack.core.linalg import solve

    sp, so3 = space("S2xS2"), space("SO3_123")
    assert sp.metric_inverse is not None and so3.metric_inverse is None
    q, B = jnp.asarray(sp.origin), jnp.asarray(rng.standard_normal((6, 2)))
    np.testing.assert_allclose(sp.metric_solve(q, B), solve(sp.metric(q), B), atol=1e-14)


@pytest.mark.slow
def test_positive_definite_solves_skip_pivoting_and_agree_with_lapack(rng):
    from homtrack.core.linalg import solve

    for n in (1, 2, 5, 9):
        A = rng.standard_normal((4, n, n))
        spd = A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(n)
        B = rng.standard_normal((4, n, 3))
        np.testing.assert_allclose(solve(spd, B, pivot=False), np.linalg.solve(spd, B), rtol=1e-9, atol=1e-12)
    # A codimension-1 Gram "matrix" of an indefinite metric (H^2) is negative: a division either way.
    np.testing.assert_allclose(solve(np.array([[-4.0]]), np.array([2.0]), pivot=False), [-0.5])
    # What each shipped space was found to have: SPD ambient metrics are solved without pivoting.
    h2, so3 = space("H2"), space("SO3_123")
    assert not h2.metric_spd and h2.metric_constant
    assert so3.metric_spd and not so3.metric_constant
    assert space("S2_unit").metric_spd and space("S2_unit").metric_constant


@pytest.mark.parametrize("case", ["pointing", "heavy_top"])
def test_orbit_references_closed_form_jet_is_the_autodiff_jet_of_its_position(case):
    # OrbitReference differentiates through the group in closed form (g' = s' A g) and through
    # the action along a curve with g's 2-jet; autodiff of its position twice must agree.
    from homtrack.general.problems import PROBLEMS

    ref = PROBLEMS[case]().reference

    @setup_jit
    def both(t):
        (q, v), (_, a) = jax.jvp(lambda s: jax.jvp(ref.position, (s,), (jnp.ones_like(s),)), (t,), (jnp.ones_like(t),))
        return jnp.stack(ref(t)), jnp.stack([q, v, a])

    for t in (0.0, 0.37, 5.2, 15.9):
        closed, autodiff = both(jnp.asarray(t))
        np.testing.assert_allclose(closed, autodiff, rtol=1e-11, atol=1e-11)
        assert float(jnp.abs(autodiff[2]).max()) > 1e-2  # a genuine acceleration


@pytest.mark.parametrize("inertia", fast_first([np.diag([0.3, 0.5, 0.7]),
                                                 np.array([[2.0, 0.1, 0.0], [0.1, 2.5, 0.2], [0.0, 0.2, 3.0]])]))
def test_so3s_constant_and_varying_metric_extensions_are_one_mechanics_on_so3(rng, inertia):
    """Gauss formula: only a metric's restriction to T SO(3) enters the connection on Q, so the
    constant ``I_3 (x) J_d`` (no Christoffel symbols) and the varying extension (Christoffel
    symbols by autodiff) give the same accelerations, forces and Remark 1 terms on SO(3)."""
    const, varying = S.so3_metric(inertia), S.so3_metric(inertia, constant=False)
    sp_c = gc._with_metric(space("SO3"), const)
    sp_v = gc._with_metric(space("SO3"), varying)
    assert sp_c.metric_constant and not sp_v.metric_constant
    design = gc.TrackingDesign(S.stiefel_navigation(3, 3, (6.0, 5.0, 4.0)), kd=4.0)
    top_c, top_v = gc.ActualSystem(metric=const), gc.ActualSystem(metric=varying)

    @setup_jit
    def mechanics(q, qdot, a, f, g, Xi, Xi_dot):
        out = []
        for sp, top in ((sp_c, top_c), (sp_v, top_v)):
            out.append((sp.acceleration(q, qdot, a), sp.force_acceleration(q, qdot, f),
                        gc.tracking_force(sp, design, q, qdot, g, Xi, Xi_dot),
                        gc.difference_tensor(space("SO3"), top, q, qdot)))
        return out

    for _ in range(4):
        q, qdot = _random_state(sp_c, rng)
        a = np.asarray(sp_c.project(jnp.asarray(q), jnp.asarray(rng.standard_normal(9))))
        g, Xi, Xi_dot = _random_jet(sp_c, rng)
        (acc_c, facc_c, f_c, d_c), (acc_v, facc_v, f_v, d_v) = mechanics(q, qdot, a, rng.standard_normal(9), g, Xi, Xi_dot)
        np.testing.assert_allclose(acc_c, acc_v, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(facc_c, facc_v, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(d_c, d_v, rtol=1e-10, atol=1e-10)
        # covectors: equal on T_q SO(3) (they may differ on its normal space)
        R = q.reshape(3, 3)
        tangent = np.stack([(R @ hat(e)).reshape(9) for e in np.eye(3)])
        np.testing.assert_allclose(tangent @ f_c, tangent @ f_v, rtol=1e-10, atol=1e-10)
        # and the constant form is the inertia's on body velocities: kappa(R w^, R w^) = w . I w
        w = rng.standard_normal(3)
        v = (R @ hat(w)).reshape(9)
        np.testing.assert_allclose(v @ np.asarray(const(q)) @ v, w @ inertia @ w, rtol=1e-12)


def test_so3_metric_takes_the_constant_extension_only_where_it_is_positive_definite():
    # diag(1, 2, 3): J_d = diag(2, 1, 0), singular (a planar lamina's moments): the varying extension
    flat = S.so3_metric(np.diag([1.0, 2.0, 3.0]))
    R = random_rotation(np.random.default_rng(0), 3)
    assert not np.array_equal(np.asarray(flat(jnp.eye(3).reshape(9))), np.asarray(flat(jnp.asarray(R).reshape(9))))
    with pytest.raises(ValueError, match="constant=True needs"):
        S.so3_metric(np.diag([1.0, 2.0, 3.0]), constant=True)
    with pytest.raises(ValueError, match="inertia must be a symmetric positive-definite"):
        S.so3_metric(np.diag([1.0, -2.0, 3.0]))
    K = np.asarray(S.so3_metric(np.eye(3))(jnp.zeros(9)))
    np.testing.assert_allclose(K, 0.5 * np.eye(9))  # J_d = I/2 for the isotropic body


@pytest.mark.parametrize("name", fast_first(["S2", "V2R4", "H2", "S2xS2", "R3xS2", "SO3", "heavy_top"]))
def test_force_acceleration_is_the_acceleration_of_the_sharp_force(rng, name):
    # force_acceleration solves M q_ddot = f - M Gamma(qdot, qdot) + C^T lam in one elimination;
    # it must equal the two-step form acceleration(q, qdot, sharp(q, f)) on every kind of metric:
    # constant, indefinite (H^2), varying (SO(3) in R^9) and an actual system's (Remark 1).
    if name == "SO3":
        sp = space("SO3_coupled")
    elif name == "heavy_top":
        sp = gc._with_metric(space("SO3"), S.so3_metric(np.diag([0.3, 0.5, 0.7])))
    else:
        sp = space(name)
    one = setup_jit(lambda q, v, f: (sp.force_acceleration(q, v, f), sp.acceleration(q, v, sp.sharp(q, f))))
    for _ in range(3):
        q, qdot = _random_state(sp, rng)
        fast, slow = one(q, qdot, rng.standard_normal(q.size))
        np.testing.assert_allclose(fast, slow, rtol=1e-10, atol=1e-10)
        # and the constraint's second derivative holds: C q_ddot + dC[qdot] qdot = 0
        c2 = jax.jvp(lambda s: jax.jvp(sp.constraint, (q + s * qdot + 0.5 * s * s * fast,), (qdot + s * fast,))[1],
                     (0.0,), (1.0,))[1]
        np.testing.assert_allclose(c2, 0.0, atol=1e-9)


@pytest.mark.parametrize("name", fast_first(["SO3", "S2", "V2R4", "H2", "S2xS2", "R3xS2"]))
def test_the_loops_step_projection_converges_quadratically_onto_tq(rng, name):
    # project_step: one Gauss-Newton step and the velocity's projection along C^T, one elimination.
    # From a state pushed off TQ by eps (the integrator's local error), the constraint residual
    # must fall as eps^2 (Gauss-Newton's order), the velocity must be tangent at the input point,
    # and both must agree with project_state (3 steps, kappa-orthogonal) to O(eps^2) and O(eps).
    sp = space(name)
    q, qdot = _random_state(sp, rng)
    C = np.asarray(jax.jacrev(sp.constraint)(jnp.asarray(q))).reshape(-1, q.size)
    normal_q, normal_v = C.T @ rng.standard_normal(C.shape[0]), C.T @ rng.standard_normal(C.shape[0])
    normal_q, normal_v = normal_q / np.linalg.norm(normal_q), normal_v / np.linalg.norm(normal_v)
    step = setup_jit(lambda q, v: (sp.project_step(q, v), sp.project_state(q, v),
                                   jnp.abs(jnp.atleast_1d(sp.constraint(q))).max(), sp.constraint_jacobian(q) @ v))
    residuals = []
    for eps in (1e-3, 1e-4):
        q_off = q + eps * normal_q + 0.1 * eps * rng.standard_normal(q.size)
        v_off = qdot + eps * normal_v
        (q1, v1), (q3, v3), _, _ = step(q_off, v_off)
        residual = float(step(q1, v1)[2])
        residuals.append(residual)
        assert residual < 30 * eps**2, (eps, residual)
        C_off = np.asarray(jax.jacrev(sp.constraint)(jnp.asarray(q_off))).reshape(-1, q.size)
        np.testing.assert_allclose(C_off @ np.asarray(v1), 0.0, atol=1e-14 * max(1.0, np.linalg.norm(qdot)))
        np.testing.assert_allclose(q1, q3, atol=30 * eps**2)
        np.testing.assert_allclose(v1, v3, atol=30 * eps * max(1.0, np.linalg.norm(qdot)))
    order = np.log10(residuals[0] / residuals[1])
    assert 1.7 < order < 2.3, (residuals, order)
