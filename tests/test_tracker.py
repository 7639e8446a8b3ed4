"""The trackers for a user's own loop: the same force as the checked functions with the
simulation's lift, a 1 kHz zero-order-hold loop that converges, the pure step inside a user's jit."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import homtrack.lie as hl
import homtrack.sphere as hs
from homtrack.core.so import hat
from homtrack.lie.navigation import SO3Trace
from homtrack.lie.references import TumblingAttitude
from homtrack.sphere import tracker as T
from homtrack.sphere.references import FigureEight, PoleToPole
from conftest import fast_first


def _states(k, n=2):
    q, qd = hs.random_states(jax.random.key(k), 1, n=n, speed_std=1.5)
    return np.asarray(q[0]), np.asarray(qd[0])


@pytest.mark.slow
@pytest.mark.parametrize("ref", fast_first([FigureEight(), PoleToPole(omega=1.3)], ids=["figure_eight", "pole_to_pole"]))
@pytest.mark.parametrize("streamed", fast_first([False, True]))
def test_force_equals_the_checked_force_with_the_simulations_lift(ref, streamed):
    # Where the lift sits in the fibre does not change the force, so one rotation per call gives
    # the force of the Magnus-integrated horizontal lift to round-off (through both poles too).
    dt, steps = 1e-2, 300
    lift = hs.horizontal_lift(ref, (0.0, dt * steps), dt=dt)
    tracker = hs.Tracker(None if streamed else ref, kp=4.0, kd=3.0, mass=1.7, n=2)
    worst = 0.0
    for k in range(steps + 1):
        t = k * dt
        q, qd = _states(k)
        sample = tuple(np.asarray(x) for x in ref(t)) if streamed else None
        f = tracker(t, q, qd, sample=sample)
        expected = hs.tracking_force(q, qd, *lift(t), kp=4.0, kd=3.0, mass=1.7)
        worst = max(worst, float(np.abs(f - np.asarray(expected)).max()))
        assert abs(float(q @ f)) < 1e-12  # tangent at q
    assert worst < 1e-9, worst
    Rd = np.asarray(tracker.state.Rd)
    np.testing.assert_allclose(Rd.T @ Rd, np.eye(3), atol=1e-13)
    np.testing.assert_allclose(Rd[:, -1], np.asarray(ref(dt * steps)[0]), atol=1e-13)


def _plant_rk4(q, v, f, h):
    def acc(q, v):
        return -(v @ v) * q + f  # unit mass; f held over the step (zero-order hold)

    k1 = (v, acc(q, v))
    k2 = (v + 0.5 * h * k1[1], acc(q + 0.5 * h * k1[0], v + 0.5 * h * k1[1]))
    k3 = (v + 0.5 * h * k2[1], acc(q + 0.5 * h * k2[0], v + 0.5 * h * k2[1]))
    k4 = (v + h * k3[1], acc(q + h * k3[0], v + h * k3[1]))
    q = q + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
    v = v + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    q = q / jnp.linalg.norm(q)
    return q, v - (q @ v) * q


def test_the_pure_step_in_a_users_jitted_1khz_loop_converges_and_matches_the_wrapper():
    ref = FigureEight()
    h, steps = 1e-3, 12_000
    q0, v0 = _states(7)
    gains = T.Gains(jnp.asarray(4.0), jnp.asarray(4.0), jnp.asarray(1.0))

    @jax.jit
    def loop(q, v):
        def body(c, k):
            state, q, v = c
            t = k * h
            f, state = T.step_reference(ref, state, t, q, v, gains)
            q, v = _plant_rk4(q, v, f, h)
            return (state, q, v), (jnp.linalg.norm(q - ref(t + h)[0]), f)

        state = T.init(0.0, ref(0.0)[0])
        return jax.lax.scan(body, (state, q, v), jnp.arange(steps, dtype=float))[1]

    err, forces = loop(jnp.asarray(q0), jnp.asarray(v0))
    assert float(err[0]) > 0.1
    # Zero-order hold at 1 kHz leaves a residual of the order of the period, not zero.
    assert float(err[-1000:].max()) < 1e-3, float(err[-1000:].max())
    # The stateful wrapper gives the same forces along the same states.
    tracker = hs.Tracker(ref, kp=4.0, kd=4.0)
    q, v = jnp.asarray(q0), jnp.asarray(v0)
    for k in range(50):
        f = tracker(k * h, np.asarray(q), np.asarray(v))
        np.testing.assert_allclose(f, forces[k], atol=1e-11)
        q, v = _plant_rk4(q, v, jnp.asarray(f), h)


def test_lie_tracker_equals_the_checked_torque_and_streams():
    ref = TumblingAttitude()
    I, D, nav = np.diag([1.0, 2.0, 3.0]), np.diag([2.0, 2.5, 3.0]), SO3Trace((1.0, 2.0, 3.0))
    tracker = hl.Tracker(hl.SO3(), ref, inertia=I, damping=D, nav=nav)
    streamed = hl.Tracker(hl.SO3(), None, inertia=I, damping=D, nav=nav)
    Rs = np.asarray(hl.SO3().random(jax.random.key(3), (20,)))
    ws = np.random.default_rng(0).normal(size=(20, 3))
    for k in range(20):
        t = 0.05 * k
        sample = tuple(np.asarray(x) for x in ref(t))
        expected = np.asarray(hl.tracking_torque(hl.SO3(), Rs[k], ws[k], *sample, inertia=I, damping=D, nav=nav))
        np.testing.assert_allclose(tracker(t, Rs[k], ws[k]), expected, atol=1e-12)
        np.testing.assert_allclose(streamed(t, Rs[k], ws[k], sample=sample), expected, atol=1e-12)


def test_input_within_the_tolerance_is_projected_and_used():
    ref = FigureEight()
    q, qd = _states(1)
    off = 1.0 + 3e-5
    exact = hs.Tracker(ref, kp=4.0, kd=4.0)(0.3, q, qd)
    np.testing.assert_allclose(hs.Tracker(ref, kp=4.0, kd=4.0)(0.3, off * q, qd + 2e-5 * q), exact, atol=1e-12)
    # float32 data: off by its rounding only.
    f32 = hs.Tracker(ref, kp=4.0, kd=4.0)(0.3, q.astype(np.float32), qd.astype(np.float32))
    np.testing.assert_allclose(f32, exact, atol=1e-5)
    # A rotation 3e-5 off SO(3), as solve_ivp on a flattened R leaves it after 30 s.
    R = np.asarray(hl.SO3().random(jax.random.key(2)))
    Rn = R + 3e-5 * np.asarray(hat(np.array([0.3, -0.2, 0.5])) @ R) + 1e-5 * np.eye(3)
    lt = hl.Tracker(hl.SO3(), TumblingAttitude(), inertia=np.eye(3), damping=np.eye(3), nav=SO3Trace((1.0, 2.0, 3.0)))
    tau = lt(0.1, Rn, np.zeros(3))
    U, _, Vt = np.linalg.svd(Rn)
    lt.reset()
    np.testing.assert_allclose(tau, lt(0.1, U @ Vt, np.zeros(3)), atol=1e-12)


@pytest.mark.parametrize(
    "make, call, match",
    [
        (lambda: hs.Tracker(FigureEight(), kp="4", kd=4.0), None, r"kp must be a positive real number"),
        (lambda: hs.Tracker(FigureEight(), kp=4.0, kd=-1.0), None, r"kd must be finite and > 0"),
        (lambda: hs.Tracker("curve", kp=4.0, kd=4.0), None, r"reference must be callable"),
        (lambda: hs.Tracker(None, kp=4.0, kd=4.0), lambda tr: tr(0.0, [0, 0, 1.0], [0, 0, 0.0]),
         r"pass sample=\(q_d, q_d_dot, q_d_ddot\)"),
        (lambda: hs.Tracker(FigureEight(), kp=4.0, kd=4.0), lambda tr: tr(0.0, [0, 0, 1.0], [0, 0, 0.0],
                                                                          sample=FigureEight()(0.0)),
         r"do not pass sample"),
        (lambda: hs.Tracker(FigureEight(), kp=4.0, kd=4.0), lambda tr: (tr(1.0, [0, 0, 1.0], [0, 0, 0.0]),
                                                                       tr(0.5, [0, 0, 1.0], [0, 0, 0.0])),
         r"t must not decrease between calls"),
        (lambda: hs.Tracker(FigureEight(), kp=4.0, kd=4.0), lambda tr: tr(0.0, [0, 0, 1.1], [0, 0, 0.0]),
         r"q must have unit norm"),
        (lambda: hs.Tracker(FigureEight(), kp=4.0, kd=4.0), lambda tr: tr(0.0, [0, 0, 1.0], [0, 0, 0.3]),
         r"qdot must be tangent"),
        (lambda: hs.Tracker(FigureEight(), kp=4.0, kd=4.0), lambda tr: tr(0.0, [0, 0, np.nan], [0, 0, 0.0]),
         r"must be finite"),
        (lambda: hs.Tracker(FigureEight(), kp=4.0, kd=4.0), lambda tr: tr(0.0, [0, 1.0], [0, 0.0, 0.0]),
         r"must both have shape"),
        (lambda: hs.Tracker(None, kp=4.0, kd=4.0, n=2), lambda tr: tr(0.0, [0, 0, 1.0], [0, 0, 0.0],
                                                                      sample=([0, 0, 1.0], [0, 0.0], [0, 0, 0.0])),
         r"sample must hold three vectors of shape \(3,\)"),
        (lambda: hs.Tracker(None, kp=4.0, kd=4.0), lambda tr: tr.warmup(), r"warmup needs n"),
        (lambda: hl.Tracker(hl.SO3(), TumblingAttitude(), inertia=np.eye(3), damping=np.eye(3),
                            nav=SO3Trace((1.0, 2.0, 3.0))), lambda tr: tr(0.0, 1.01 * np.eye(3), np.zeros(3)),
         r"g must be orthogonal"),
        (lambda: hl.Tracker(hl.SO3(), TumblingAttitude(), inertia=-np.eye(3), damping=np.eye(3),
                            nav=SO3Trace((1.0, 2.0, 3.0))), None, r"inertia must be positive definite"),
        (lambda: hl.Tracker(hl.SO3(), None, inertia=np.eye(3), damping=np.eye(3), nav=SO3Trace((1.0, 2.0, 3.0))),
         lambda tr: tr(0.0, np.eye(3), np.zeros(3)), r"pass sample=\(g_d, xi_d, xi_d_dot\)"),
        (lambda: hl.Tracker(hl.SO3(), TumblingAttitude(), inertia=np.eye(3), damping=np.eye(3),
                            nav=SO3Trace((1.0, 2.0, 3.0))), lambda tr: tr(0.0, np.stack([np.eye(3)] * 2), np.zeros(3)),
         r"g must be one element"),
    ],
)
def test_trackers_refuse_bad_input_clearly(make, call, match):
    with pytest.raises(ValueError, match=match):
        tr = make()
        call(tr)


def test_warmup_compiles_without_moving_the_tracker():
    tr = hs.Tracker(FigureEight(), kp=4.0, kd=4.0).warmup(t0=5.0)
    assert tr.state is None
    q, qd = _states(2)
    tr(0.0, q, qd)  # time 0 after a warm-up at 5 s is allowed: the warm-up left no trace
    streamed = hs.Tracker(None, kp=4.0, kd=4.0, n=2).warmup()
    assert streamed.state is None


# --- trust: the reference checked once, refused calls leave no trace, threads, dimensions ---------
def _lie_tracker(ref=None, streamed=False):
    ref = None if streamed else TumblingAttitude() if ref is None else ref
    return hl.Tracker(hl.SO3(), ref, inertia=np.diag([1.0, 2.0, 3.0]), damping=np.eye(3), nav=SO3Trace((1.0, 2.0, 3.0)))


def _spatial_tumbling(t):
    R, w, a = TumblingAttitude()(t)
    return R, R @ w, R @ a  # the spatial angular velocity, not the body one


_BAD_REFERENCES = [
    (lambda: hs.Tracker(lambda t: tuple(2 * x for x in FigureEight()(t)), kp=4.0, kd=4.0),
     r"reference\(t\) must lie on the unit sphere \(float64 .*\); \|q_d\| = 2 at t = 0"),
    (lambda: hs.Tracker(lambda t: (FigureEight()(t)[0], 2 * FigureEight()(t)[1], FigureEight()(t)[2]), kp=4.0, kd=4.0),
     r"q_d_ddot is not the second derivative of a curve on the sphere with velocity q_d_dot"),
    (lambda: _lie_tracker(_spatial_tumbling), r"xi_d disagrees with the finite difference of the configuration"),
    (lambda: _lie_tracker(lambda t: (2 * jnp.eye(3), jnp.zeros(3), jnp.zeros(3))),
     r"reference\(t\)\[0\] must be orthogonal: max \|reference\(t\)\[0\]\^T reference\(t\)\[0\] - I\| = 3 > 0.0001"),
]


@pytest.mark.parametrize("make, match", _BAD_REFERENCES, ids=["off_sphere", "qd_dot_doubled", "spatial_xi", "g_d_2I"])
@pytest.mark.parametrize("at", ["warmup", "first_call"])
def test_trackers_check_a_reference_callable_with_simulates_checks(make, match, at):
    # The same checks as simulate: the off-sphere reference gave a force of ~1e16 N, the others a
    # wrong force or torque silently. Refused whether or not the per-call checks are on.
    tr = make()
    x0, v0 = (np.array([0.0, 0.0, 1.0]), np.zeros(3)) if isinstance(tr, hs.Tracker) else (np.eye(3), np.zeros(3))
    with pytest.raises(ValueError, match=match):
        tr.warmup() if at == "warmup" else tr(0.0, x0, v0)


def test_a_reference_callable_is_checked_once(monkeypatch):
    from homtrack.core import validation

    calls = []
    real = validation.sphere_reference
    monkeypatch.setattr(validation, "sphere_reference", lambda *a: calls.append(a[1]) or real(*a))
    tr = hs.Tracker(FigureEight(), kp=4.0, kd=4.0).warmup(t0=2.0)
    q, qd = _states(3)
    for k in range(3):
        tr(2.0 + 0.01 * k, q, qd)
    tr.reset()
    tr(0.0, q, qd)
    assert calls == [(2.0, 2.0 + validation.TRACKER_WINDOW)]


@pytest.mark.parametrize("bad_t", [float("nan"), float("inf"), -float("inf")])
@pytest.mark.parametrize("kind", ["sphere", "sphere_streamed", "lie", "lie_streamed"])
def test_a_non_finite_time_is_refused_and_the_tracker_goes_on_unchanged(kind, bad_t):
    # A NaN time passed the monotone test (t < nan is False): it poisoned the S^2 lift (every later
    # force NaN) and switched the monotone test off for good.
    q, qd = _states(4)
    R = np.asarray(hl.SO3().random(jax.random.key(4)))
    w = np.random.default_rng(4).normal(size=3)
    sphere_sample = lambda t: tuple(np.asarray(x) for x in FigureEight()(t))  # noqa: E731
    lie_sample = lambda t: tuple(np.asarray(x) for x in TumblingAttitude()(t))  # noqa: E731
    make, call = {
        "sphere": (lambda: hs.Tracker(FigureEight(), kp=4.0, kd=4.0), lambda tr, t: tr(t, q, qd)),
        "sphere_streamed": (lambda: hs.Tracker(None, kp=4.0, kd=4.0),
                            lambda tr, t: tr(t, q, qd, sample=sphere_sample(0.0 if not np.isfinite(t) else t))),
        "lie": (_lie_tracker, lambda tr, t: tr(t, R, w)),
        "lie_streamed": (lambda: _lie_tracker(streamed=True),
                         lambda tr, t: tr(t, R, w, sample=lie_sample(0.0 if not np.isfinite(t) else t))),
    }[kind]
    tr = make()
    call(tr, 0.1)
    with pytest.raises(ValueError, match=r"t must be finite, got -?(nan|inf)"):
        call(tr, bad_t)
    fresh = make()
    call(fresh, 0.1)
    np.testing.assert_array_equal(call(tr, 0.2), call(fresh, 0.2))
    with pytest.raises(ValueError, match=r"t must not decrease between calls: got t = 0.15 after t = 0.2"):
        call(tr, 0.15)


def test_a_refused_call_leaves_the_tracker_as_it_was():
    q, qd = _states(5)
    tr = hs.Tracker(FigureEight(), kp=4.0, kd=4.0)
    tr(0.1, q, qd)
    before = tr.state
    for bad in ([np.nan, 0.0, 1.0], [0.0, 0.0, 2.0]):
        with pytest.raises(ValueError, match=r"q and qdot must be finite|q must have unit norm"):
            tr(0.5, bad, np.zeros(3))
    assert tr.state is before
    # A streamed SO(3) sample refused at t = 1 does not move the last time: t = 0.5 is next.
    streamed = hl.Tracker(hl.SO3(), None, inertia=np.eye(3), damping=np.eye(3), nav=SO3Trace((1.0, 2.0, 3.0)))
    with pytest.raises(ValueError, match=r"sample g_d must be orthogonal"):
        streamed(1.0, np.eye(3), np.zeros(3), sample=(2 * np.eye(3), np.zeros(3), np.zeros(3)))
    streamed(0.5, np.eye(3), np.zeros(3), sample=(np.eye(3), np.zeros(3), np.zeros(3)))


@dataclasses.dataclass(frozen=True)
class _HoleyFigureEight:
    """FigureEight, but NaN within 1e-9 s of t = 0.105 only: narrower than the spacing of the
    tracker's seeded probes (about 1 ms over its 1 s window), so the check passes and the call at
    0.105 meets the hole."""

    def __call__(self, t):
        q, v, a = FigureEight()(t)
        return jnp.where(jnp.abs(t - 0.105) < 1e-9, jnp.nan, q), v, a


def test_a_non_finite_force_is_refused_and_the_tracker_goes_on():
    q, qd = _states(6)
    tr = hs.Tracker(_HoleyFigureEight(), kp=4.0, kd=4.0)
    tr(0.1, q, qd)
    with pytest.raises(ValueError, match=r"force at t = 0.105 is NaN or infinite because the reference is"):
        tr(0.105, q, qd)
    good = hs.Tracker(FigureEight(), kp=4.0, kd=4.0)
    good(0.1, q, qd)
    np.testing.assert_allclose(tr(0.11, q, qd), good(0.11, q, qd), atol=1e-14)


def test_a_state_of_the_wrong_sphere_names_the_dimensions():
    q3, v3 = np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(4)
    with pytest.raises(ValueError, match=r"q has n\+1 = 4 entries \(a point of S\^3\), but the reference's sphere is "
                                         r"S\^2, with 3 entries"):
        hs.Tracker(FigureEight(), kp=4.0, kd=4.0)(0.0, q3, v3)
    with pytest.raises(ValueError, match=r"q has n\+1 = 4 entries \(a point of S\^3\), but the tracker's sphere \(its "
                                         r"n\) is S\^2"):
        hs.Tracker(None, kp=4.0, kd=4.0, n=2)(0.0, q3, v3, sample=FigureEight()(0.0))
    with pytest.raises(ValueError, match=r"returns points of R\^3, but the state lives in R\^4"):
        hs.Tracker(FigureEight(), kp=4.0, kd=4.0, n=3).warmup()


@pytest.mark.parametrize("kind", ["sphere", "lie"])
def test_calls_from_two_threads_are_atomic(kind, monkeypatch):
    # Thread A's call is held inside its compiled step while thread B calls at a later time. With
    # the lock B waits; without it B's state was overwritten by A's older one (time went back).
    import threading
    import time

    from homtrack.lie import tracker as L

    module, name = (T, "_call_reference") if kind == "sphere" else (L, "_jit_step_reference")
    inside = threading.Event()
    real = getattr(module, name)

    def slow(*args):
        if threading.current_thread().name == "A":
            inside.set()
            time.sleep(0.3)
        return real(*args)

    q, qd = _states(8)
    tr = (hs.Tracker(FigureEight(), kp=4.0, kd=4.0) if kind == "sphere" else _lie_tracker()).warmup()
    x, v = (q, qd) if kind == "sphere" else (np.eye(3), np.zeros(3))
    monkeypatch.setattr(module, name, slow)
    out = {}
    a = threading.Thread(target=lambda: out.update(a=tr(1.0, x, v)), name="A")
    b = threading.Thread(target=lambda: out.update(b=tr(2.0, x, v)), name="B")
    a.start()
    assert inside.wait(10)
    b.start()
    a.join(), b.join()
    assert set(out) == {"a", "b"}
    assert (tr._t_last if kind == "sphere" else tr.t_last) == 2.0
    if kind == "sphere":
        assert float(tr.state.t) == 2.0
    # The calls in the other order, from another thread than the last: refused, saying so.
    with pytest.raises(ValueError, match=r"got t = 1.5 after t = 2.0.*the last call came from another thread"):
        tr(1.5, x, v)


def test_a_spline_held_at_its_end_passes_the_trackers_check_across_the_end():
    # The tracker's window runs past a spline's last waypoint, where it holds the end point and
    # its acceleration jumps to zero; a probe on that kink is judged by the one-sided quotient.
    from homtrack.splines import GroupSpline, SphereSpline

    slew = GroupSpline(hl.SO3(), [0.0, 2.0, 4.0, 8.0], np.asarray(hl.SO3().random(jax.random.key(9), (4,))))
    antenna = SphereSpline([0.0, 3.0, 6.0, 12.0], np.array([[0, 0, 1.0], [1, 0, 0], [0, 0, -1.0], [0, 1, 0]]))
    _lie_tracker(slew).warmup(t0=7.5)  # a probe at 8.0 s, the last waypoint
    hs.Tracker(antenna, kp=4.0, kd=4.0).warmup(t0=11.5)  # a probe at 12.0 s
    # and still refused where no side agrees: the spatial angular velocity of the same slew
    with pytest.raises(ValueError, match=r"xi_d disagrees with the finite difference of the configuration"):
        _lie_tracker(lambda t: (slew(t)[0], slew(t)[0] @ slew(t)[1], slew(t)[2])).warmup(t0=1.0)
