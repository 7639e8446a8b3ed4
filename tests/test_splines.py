"""Interpolating splines from waypoints: through every waypoint, on the manifold, exact
derivatives, C^2 / C^4 across knots, the end conditions, retiming, clear errors, and the closed
loops track them."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.interpolate import BSpline
from scipy.spatial.transform import Rotation

from homtrack.lie.groups import SE3, SO2, SO3, Product, Rn
from homtrack.splines import GroupSpline, SphereSpline, clamped_knots, cumulative_coefficients, retime
from conftest import fast_first

TIMES = np.array([0.0, 0.7, 1.9, 2.4, 3.8])  # non-uniform


def _rotations(k, seed, scale=0.8):
    return Rotation.from_rotvec(scale * np.random.default_rng(seed).standard_normal((k, 3)))


def _sphere_points(n, seed=5):
    if n == 2:  # through both poles
        pts = np.array([[0, 0, 1.0], [1, 0, 0.2], [0, 1, -0.5], [0, 0, -1.0], [-1, 0.3, 0.1]])
    else:
        pts = np.random.default_rng(seed).standard_normal((TIMES.size, n + 1))
    return pts / np.linalg.norm(pts, axis=1, keepdims=True)


def _waypoints(name):
    """(group, planner-form waypoints, the same as group elements)."""
    rng = np.random.default_rng(7)
    rot = _rotations(TIMES.size, 3)
    R, quat = rot.as_matrix(), rot.as_quat()  # quat in scipy's (x, y, z, w)
    if name == "SO3":
        return SO3(), quat, R
    if name == "SE3":  # a flip: a full turn about x in quarter turns, with some yaw, as 4x4 poses
        flip = Rotation.from_euler("zx", np.stack([np.linspace(0, 60, TIMES.size), np.linspace(0, 360, TIMES.size)],
                                                  -1), degrees=True)
        poses = np.tile(np.eye(4), (TIMES.size, 1, 1))
        poses[:, :3, :3], poses[:, :3, 3] = flip.as_matrix(), rng.standard_normal((TIMES.size, 3))
        return SE3(), poses, poses
    if name == "R3xSO3":
        x = rng.standard_normal((TIMES.size, 3))
        return Product(Rn(3), SO3()), (x, quat), (x, R)
    if name == "R2":
        x = rng.standard_normal((TIMES.size, 2))
        return Rn(2), x, x
    angles = np.array([0.0, 2.0, -1.0, 2.5, 0.3])
    c, s = np.cos(angles), np.sin(angles)
    return SO2(), angles, np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


@functools.cache
def _spline(name, degree):
    if name[0] == "S" and name[1:].isdigit():
        return SphereSpline(TIMES, _sphere_points(int(name[1:])), degree=degree)
    group, planner, _ = _waypoints(name)
    return GroupSpline(group, TIMES, planner, degree=degree)


def _factors(group, g):
    return zip(group.factors, g) if isinstance(group, Product) else [(group, g)]


GROUP_CASES = [("SO2", 3), ("SO3", 3), ("SO3", 5), ("SE3", 3), ("R3xSO3", 3), ("R2", 5)]
SPHERE_CASES = [("S1", 3), ("S2", 3), ("S3", 5)]


def test_the_cumulative_coefficients_are_scipys_b_spline_basis_summed():
    """An independent evaluation: scipy's BSpline of the cumulative control values at random
    times against the power-basis polynomials of each span."""
    rng = np.random.default_rng(0)
    for p in (3, 5):
        C = cumulative_coefficients(TIMES, p)
        knots, M = clamped_knots(TIMES, p), TIMES.size + p - 1
        for t in rng.uniform(TIMES[0], TIMES[-1], 25):
            s = min(int(np.searchsorted(TIMES, t, side="right")) - 1, TIMES.size - 2)
            ours = C[s] @ (t - TIMES[s]) ** np.arange(p + 1)
            ref = [BSpline(knots, (np.arange(M) >= s + r).astype(float), p)(t) for r in range(1, p + 1)]
            np.testing.assert_allclose(ours, ref, atol=1e-12)


def _pass_through_times(sp):
    """The times at which the two pass-through tests evaluate a spline of this kind (the
    waypoints' times first, then held times and a grid): a test that evaluates there shares
    their compiled program."""
    if isinstance(sp, SphereSpline):
        return np.concatenate([TIMES, np.linspace(-0.5, TIMES[-1] + 0.5, 201)])
    return np.concatenate([TIMES, [-1.0, TIMES[-1] + 1.0], np.linspace(0.0, TIMES[-1], 97)])


@pytest.mark.parametrize("name,degree", fast_first(GROUP_CASES, several=True))
def test_a_group_spline_passes_through_every_waypoint_on_the_group_and_rests_at_the_ends(name, degree):
    sp = _spline(name, degree)
    group, _, W = _waypoints(name)
    K = TIMES.size
    # one evaluation (one compiled program): the waypoint times, held times, a grid
    t = _pass_through_times(sp)
    g, xi, xi_dot = sp(jnp.asarray(t))
    for a, b in zip(jax.tree_util.tree_leaves(g), jax.tree_util.tree_leaves(W)):
        np.testing.assert_allclose(np.asarray(a)[:K], b, atol=1e-10)
        np.testing.assert_allclose(np.asarray(a)[K : K + 2], np.asarray(b)[np.array([0, -1])], atol=1e-10)  # held
    np.testing.assert_allclose(xi[np.array([0, K - 1, K, K + 1])], 0.0, atol=1e-10)  # rest to rest, and held
    if degree == 5:
        np.testing.assert_allclose(xi_dot[np.array([0, K - 1])], 0.0, atol=1e-9)
    # on the group to round-off between the waypoints
    for f, x in _factors(group, g):
        R = np.asarray(x)[..., :3, :3] if isinstance(f, SE3) else np.asarray(x)
        if isinstance(f, (SO3, SO2, SE3)):
            np.testing.assert_allclose(np.swapaxes(R, -1, -2) @ R, np.broadcast_to(np.eye(R.shape[-1]), R.shape),
                                       atol=1e-12)
            np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("name,degree", fast_first(SPHERE_CASES, several=True))
def test_a_sphere_spline_passes_through_its_points_on_the_sphere_for_any_n(name, degree):
    sp = _spline(name, degree)
    pts = _sphere_points(int(name[1:]))
    K = TIMES.size
    qs, qds, qdds = sp(jnp.asarray(_pass_through_times(sp)))
    np.testing.assert_allclose(qs[:K], pts, atol=1e-10)
    np.testing.assert_allclose(qds[np.array([0, K - 1])], 0.0, atol=1e-10)
    if degree == 5:
        np.testing.assert_allclose(qdds[np.array([0, K - 1])], 0.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(qs, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.sum(qs * qds, -1), 0.0, atol=1e-10)  # tangent
    # the second derivative of a curve on the sphere: q . q'' = -|q'|^2
    np.testing.assert_allclose(np.sum(qs * qdds, -1), -np.sum(qds * qds, -1), atol=1e-9)


def _fd_velocity(sp, t, h):
    if isinstance(sp, SphereSpline):
        return (sp(t + h)[0] - sp(t - h)[0]) / (2 * h)
    G = sp.group
    g_m, g_p = sp(t - h)[0], sp(t + h)[0]
    fd = G.log(G.between(g_m, g_p)) / (2 * h)
    if isinstance(G, Product):  # the R^3 factor's velocity is in world coordinates already
        fd = jnp.concatenate([(g_p[0] - g_m[0]) / (2 * h), fd[..., 3:]], -1)
    return fd


# (spline, number of derivatives): up to the 4th derivative of the position for degree 5 (its
# C^4), the 3rd for a cubic. Continuity and finite differences share the shapes, so one program.
JET_CASES = [("R2", 5, 5), ("SO3", 5, 4), ("S3", 5, 4), ("R3xSO3", 3, 3)]


@pytest.mark.parametrize("name,degree,order", fast_first(JET_CASES, several=True))
def test_the_velocity_and_its_derivatives_are_those_of_the_curve(name, degree, order):
    """The velocity against central differences of the position, each further derivative
    against central differences of the one before it, inside spans; the call's own
    (value, velocity, acceleration) agree with ``derivatives``."""
    sp = _spline(name, degree)
    h = 1e-5
    t = jnp.asarray([0.31, 1.23, 3.1])
    jets, lo, hi = (sp.derivatives(s, order) for s in (t, t - h, t + h))
    # (all three times in one call: the shape of the evaluation below, so one compiled program)
    np.testing.assert_allclose(jets[0], _fd_velocity(sp, t, h), rtol=1e-6, atol=1e-6)
    for k in range(1, order):
        np.testing.assert_allclose(jets[k], (hi[k - 1] - lo[k - 1]) / (2 * h), rtol=1e-5, atol=1e-5 * 10**k)
    _, v, a = sp(t)
    np.testing.assert_allclose(v, jets[0], atol=1e-12)
    np.testing.assert_allclose(a, jets[1], atol=1e-12)


@pytest.mark.parametrize("name,degree", fast_first([("SO3", 3), ("S3", 5), ("SE3", 3), ("R3xSO3", 3), ("S2", 3)],
                                                   several=True))
def test_the_closed_form_jet_is_nested_forward_mode_of_the_position(name, degree):
    """The velocity and its derivative in closed form (products of one-parameter subgroups)
    against two nested ``jax.jvp`` of the position formula itself, to round-off, inside the
    spans and where the spline is held before and after its waypoints."""
    from homtrack import splines as S

    sp = _spline(name, degree)
    space, data = sp._space, sp._data
    value = lambda s: space.point(S._position(space, degree, *data, s))  # noqa: E731
    if isinstance(sp, SphereSpline):
        def velocity(s):
            return jax.jvp(value, (s,), (1.0,))[1]
    else:
        def velocity(s):
            g, g_dot = jax.jvp(value, (s,), (1.0,))
            return sp.group.body_velocity(g, g_dot)
    # The times of the pass-through test above (its compiled evaluation serves): six inside the
    # spans, away from the knots, and two where the spline is held.
    K, grid = TIMES.size, _pass_through_times(sp)
    held = [K, grid.size - 1] if isinstance(sp, SphereSpline) else [K, K + 1]
    inside = [i for i in range(K, grid.size) if TIMES[0] < grid[i] < TIMES[-1] and np.abs(grid[i] - TIMES).min() > 0.05]
    picks = np.array(inside[3::len(inside) // 6][:6] + held)
    assert picks.size == 8
    ts = grid[picks]
    closed = [jax.tree_util.tree_map(lambda a: np.asarray(a)[picks], x) for x in S._evaluate(space, degree, data, jnp.asarray(grid))]
    for i, t in enumerate(map(jnp.asarray, ts)):
        v, v_dot = jax.jvp(velocity, (t,), (1.0,))
        np.testing.assert_allclose(closed[1][i], v, atol=1e-12)
        np.testing.assert_allclose(closed[2][i], v_dot, atol=1e-11 * (1 + float(jnp.abs(v_dot).max())))
    assert float(jnp.abs(closed[1][:6]).max()) > 0.1 and float(jnp.abs(closed[1][6:]).max()) == 0.0  # it moves, then holds


@pytest.mark.parametrize("name,degree,order", fast_first([("R2", 5, 5), ("SO3", 3, 3), ("SO3", 5, 4), ("S3", 5, 4)], several=True))
def test_derivatives_up_to_degree_minus_one_are_continuous_across_every_knot(name, degree, order):
    """One-sided limits at each interior knot: the position's first p - 1 derivatives agree
    (velocity and acceleration for a cubic, up to the 4th for degree 5); where ``order`` reaches
    the p-th, it jumps (the check has teeth)."""
    sp = _spline(name, degree)
    eps = 1e-9
    knots = jnp.asarray(TIMES[1:-1])
    left, right = sp.derivatives(knots - eps, order), sp.derivatives(knots + eps, order)
    for k in range(min(order, degree - 1)):
        scale = 1.0 + float(jnp.abs(left[k]).max())
        np.testing.assert_allclose(left[k], right[k], atol=1e-6 * scale)
    if order == degree:
        assert float(jnp.abs(left[degree - 1] - right[degree - 1]).max()) > 1e-3


@pytest.mark.slow
def test_given_end_velocities_and_accelerations_are_met():
    rng = np.random.default_rng(4)
    v, a = rng.standard_normal((2, 3)), rng.standard_normal((2, 3))
    group, planner, _ = _waypoints("SO3")
    ends = np.array([0, TIMES.size - 1])  # read from the pass-through tests' times (their programs)
    sp = GroupSpline(group, TIMES, planner, degree=5, velocities=tuple(v), accelerations=tuple(a))
    _, xi, xi_dot = (np.asarray(x)[ends] for x in sp(jnp.asarray(_pass_through_times(sp))))
    np.testing.assert_allclose(xi, v, atol=1e-10)
    np.testing.assert_allclose(xi_dot, a, atol=1e-9)
    cubic = GroupSpline(group, TIMES, planner, velocities=tuple(v))
    np.testing.assert_allclose(np.asarray(cubic(jnp.asarray(_pass_through_times(cubic)))[1])[ends], v, atol=1e-10)

    pts = _sphere_points(3)
    tangent = [x - (x @ q) * q for x, q in zip(rng.standard_normal((2, 4)), pts[np.array([0, -1])])]
    acc = [x - (x @ q) * q - (vt @ vt) * q for x, q, vt in zip(rng.standard_normal((2, 4)), pts[[0, -1]], tangent)]
    ss = SphereSpline(TIMES, pts, degree=5, velocities=tangent, accelerations=acc)
    _, qd, qdd = (np.asarray(x)[ends] for x in ss(jnp.asarray(_pass_through_times(ss))))
    np.testing.assert_allclose(qd, np.stack(tangent), atol=1e-10)
    np.testing.assert_allclose(qdd, np.stack(acc), atol=1e-9)  # tangential part given, normal -|v|^2 q


@pytest.mark.slow
def test_retime_meets_the_binding_limit_and_keeps_the_other():
    pts = _sphere_points(2)
    sp = retime(pts, max_speed=0.5, max_acceleration=0.2)
    t = jnp.linspace(sp.times[0], sp.times[-1], 4001)
    q, qd, qdd = sp(t)
    speed = np.linalg.norm(qd, axis=-1)
    acc = np.linalg.norm(qdd - np.sum(qdd * q, -1, keepdims=True) * q, axis=-1)
    ratios = speed.max() / 0.5, acc.max() / 0.2
    assert max(ratios) == pytest.approx(1.0, abs=2e-3) and min(ratios) < 1.0 + 2e-3
    np.testing.assert_allclose(sp(jnp.asarray(sp.times))[0], pts, atol=1e-10)

    group, planner, _ = _waypoints("R3xSO3")
    limits = np.array([1.0, 1.0, 1.0, 0.5, 0.5, 0.5])
    gs = retime(planner, group=group, max_speed=limits, max_acceleration=2.0, degree=5)
    t = jnp.linspace(gs.times[0], gs.times[-1], 4001)
    _, xi, xi_dot = gs(t)
    ratios = np.max(np.abs(xi) / limits), np.linalg.norm(xi_dot, axis=-1).max() / 2.0
    assert max(ratios) == pytest.approx(1.0, abs=2e-3) and min(ratios) < 1.0 + 2e-3


@pytest.mark.slow
def test_bad_waypoints_are_refused_naming_the_argument():
    quat = _rotations(3, 1).as_quat()
    with pytest.raises(ValueError, match="at least 2 waypoints"):
        GroupSpline(SO3(), [0.0], quat[:1])
    with pytest.raises(ValueError, match="strictly increasing"):
        GroupSpline(SO3(), [0.0, 1.0, 1.0], quat)
    with pytest.raises(ValueError, match="one entry per waypoint"):
        GroupSpline(SO3(), [0.0, 1.0], quat)
    with pytest.raises(ValueError, match="times"):
        GroupSpline(SO3(), [0.0, np.nan, 2.0], quat)
    with pytest.raises(ValueError, match="times"):
        GroupSpline(SO3(), [0.0, 1.0, np.inf], quat)
    with pytest.raises(ValueError, match="waypoints"):
        GroupSpline(SO3(), [0.0, 1.0, 2.0], np.where(np.arange(4) == 0, np.nan, quat))
    with pytest.raises(ValueError, match="quaternions must be unit"):
        GroupSpline(SO3(), [0.0, 1.0, 2.0], 1.1 * quat)
    with pytest.raises(ValueError, match="waypoints"):
        GroupSpline(SO3(), [0.0, 1.0, 2.0], 1.1 * Rotation.from_quat(quat).as_matrix())  # off SO(3)
    with pytest.raises(ValueError, match="degree must be 3"):
        GroupSpline(SO3(), [0.0, 1.0, 2.0], quat, degree=4)
    with pytest.raises(ValueError, match="accelerations are boundary conditions of degree 5"):
        GroupSpline(SO3(), [0.0, 1.0, 2.0], quat, accelerations=(np.zeros(3), np.zeros(3)))
    with pytest.raises(ValueError, match=r"velocities\[1\]"):
        GroupSpline(SO3(), [0.0, 1.0, 2.0], quat, velocities=(np.zeros(3), np.zeros(2)))
    with pytest.raises(ValueError, match="group must be a homtrack LieGroup"):
        GroupSpline("SO3", [0.0, 1.0, 2.0], quat)
    with pytest.raises(ValueError, match="tuple of 2 stacks"):
        GroupSpline(Product(Rn(3), SO3()), [0.0, 1.0, 2.0], quat)
    half_turn = np.stack([np.eye(3), np.diag([1.0, -1.0, -1.0])])
    with pytest.raises(ValueError, match="half-turn apart"):
        GroupSpline(SO3(), [0.0, 1.0], half_turn)
    with pytest.raises(ValueError, match="antipodal"):
        SphereSpline([0.0, 1.0], [[0, 0, 1.0], [0, 0, -1.0]])
    with pytest.raises(ValueError, match="unit vectors on S"):
        SphereSpline([0.0, 1.0], [[0, 0, 1.0], [0, 0, 2.0]])
    with pytest.raises(ValueError, match=r"velocities\[0\] must be tangent"):
        SphereSpline([0.0, 1.0], [[0, 0, 1.0], [0, 1.0, 0]], velocities=([0, 0, 1.0], [0, 0, 0.0]))
    with pytest.raises(ValueError, match="max_speed must be positive"):
        retime(_sphere_points(2), max_speed=-1.0, max_acceleration=1.0)
    with pytest.raises(ValueError, match="at least 2 distinct waypoints"):
        retime(np.array([[0, 0, 1.0], [0, 0, 1.0]]), max_speed=1.0, max_acceleration=1.0)
    # float32-level error is projected and used
    sp = GroupSpline(SO3(), [0.0, 1.0, 2.0], (quat * (1 + 2e-7)).astype(np.float32))
    np.testing.assert_allclose(np.asarray(sp(1.0)[0]), _rotations(3, 1).as_matrix()[1], atol=1e-6)


@pytest.mark.slow
def test_the_closed_loops_track_a_spline_from_1000_random_states():
    import homtrack.lie as hl
    import homtrack.sphere as hs
    from homtrack.lie.navigation import SO3Trace

    # The group loop starts exactly at the first waypoint, where a cubic's held end joins it only
    # C^1 (the reference check probes inside the horizon); the sphere loop starts inside.
    times = np.array([-1.0, 4.0, 9.0, 14.0, 20.0])
    rot = _rotations(times.size, 11, scale=1.0)
    ref = GroupSpline(SO3(), times, rot.as_quat())
    N = 1000
    g0 = SO3().random(jax.random.key(0), (N,))
    xi0 = 2.0 * jax.random.normal(jax.random.key(1), (N, 3))
    out = hl.simulate(SO3(), ref, g0, xi0, inertia=np.diag([1.0, 1.2, 0.8]), damping=4.0 * np.eye(3),
                      nav=SO3Trace((4.0, 5.0, 6.0)), t_final=18.0, dt=1e-2, save_every=100, t0=-1.0)
    assert float(out.log_error_norm[-1].max()) < 1e-6 and float(out.xi_error_norm[-1].max()) < 1e-6
    assert float(jnp.abs(out.xi_d[-1]).max()) > 1e-2  # still moving at 17 s: tracking, not regulation

    pts = np.stack([rot.as_matrix()[k][:, 2] for k in range(times.size)])
    sref = SphereSpline(times, pts)
    q0 = jax.random.normal(jax.random.key(2), (N, 3))
    q0 = q0 / jnp.linalg.norm(q0, axis=-1, keepdims=True)
    qd0 = jax.random.normal(jax.random.key(3), (N, 3))
    qd0 = qd0 - jnp.sum(qd0 * q0, -1, keepdims=True) * q0
    sout = hs.simulate(sref, q0, qd0, kp=4.0, kd=4.0, t_final=18.0, dt=1e-2, save_every=100)
    assert float(jnp.abs(sout.q[-1] - sout.q_d[-1]).max()) < 1e-6
    assert float(jnp.abs(sout.qd_dot[-1]).max()) > 1e-2


def test_the_package_keeps_its_names():
    """Every function and class of the family is importable from ``homtrack.splines`` as the
    object its submodule defines."""
    import homtrack.splines as S
    from homtrack.splines import basis, curve, fit, group, sphere, timing

    for module in (basis, curve, fit, group, sphere, timing):
        for name, obj in vars(module).items():
            if getattr(obj, "__module__", None) == module.__name__:
                assert getattr(S, name) is obj, name
    assert S.retime is timing.retime and S.GroupSpline is group.GroupSpline
