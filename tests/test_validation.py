"""Bad input is refused at the API boundary with a ValueError naming the argument."""

import dataclasses
import warnings

import jax.numpy as jnp
import numpy as np
import pytest

import homtrack.sphere as hs
from homtrack.sphere.references import CurveFromPosition, FigureEight

REF = FigureEight()
Q0 = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
QD0 = np.array([[0.0, 1.0, 0.0], [0.5, 0.0, 0.0]])
GOOD = dict(kp=1.0, kd=1.0, t_final=0.1, dt=0.01)


def _sim(**kw):
    args = dict(reference=REF, q0=Q0, qdot0=QD0, **GOOD)
    args.update(kw)
    ref, q0, qd0 = args.pop("reference"), args.pop("q0"), args.pop("qdot0")
    return hs.simulate(ref, q0, qd0, **args)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(q0=Q0 * 1.01), r"q0 must have unit norm"),
        (dict(qdot0=QD0 + np.array([[0.3, 0, 0], [0, 0, 0]])), r"qdot0 must be tangent"),
        (dict(kp=0.0), r"kp must be finite and > 0"),
        (dict(kd=-1.0), r"kd must be finite and > 0"),
        (dict(mass=-2.0), r"mass must be finite and > 0"),
        (dict(kp=float("nan")), r"kp must be finite"),
        (dict(q0=np.where(Q0 == 0, np.nan, Q0)), r"q0 must be finite"),
        (dict(qdot0=np.array([[0.0, np.inf, 0.0], [0.5, 0, 0]])), r"qdot0 must be finite"),
        (dict(q0=Q0[0], qdot0=QD0[0]), r"q0 must have 2 dimensions"),
        (dict(qdot0=QD0[:1]), r"qdot0 must have the shape of q0"),
        (dict(q0=np.array([[0, 0, 0, 1.0]]), qdot0=np.zeros((1, 4))), r"R\^3, but the state lives in R\^4"),
        (dict(dt=0.0), r"dt must be finite and > 0"),
        (dict(dt=-0.1), r"dt must be finite and > 0"),
        (dict(t_final=0.105), r"t_final must be a positive integer multiple of dt"),
        (dict(save_every=3), r"save_every must divide"),
        (dict(save_every=0), r"save_every must be an integer >= 1"),
        (dict(reference="not a curve"), r"reference must be callable"),
        (dict(reference=CurveFromPosition(lambda t: 1.5 * jnp.stack([jnp.cos(t), jnp.sin(t), 0 * t]), n=2)),
         r"reference\(t\) must lie on the unit sphere"),
        (dict(reference=lambda t: (jnp.array([1.0, 0, 0]), jnp.array([0, 1.0, 0]), jnp.zeros(3))),
         r"q_d_ddot is not the second derivative"),
        (dict(reference=lambda t: (jnp.stack([jnp.cos(t), jnp.sin(t), 0 * t]),
                                   2.0 * jnp.stack([-jnp.sin(t), jnp.cos(t), 0 * t]),
                                   -4.0 * jnp.stack([jnp.cos(t), jnp.sin(t), 0 * t]))),
         r"q_d_dot disagrees with the finite difference"),
        (dict(reference=lambda t: (np.cos(float(t)),)), r"must be written with jax.numpy"),
        (dict(R0=np.eye(3)), r"R0 must lift the reference's start"),
        (dict(R0=2 * np.eye(3)), r"R0 must be orthogonal"),
        (dict(dtype="float16"), r"dtype must be 'float32' or 'float64'"),
        (dict(dtype="int"), r"dtype must be 'float32' or 'float64'"),
    ],
)
def test_simulate_refuses_bad_input(kw, match):
    with pytest.raises(ValueError, match=match):
        _sim(**kw)


def _jet():
    Rd = np.eye(3)
    return Rd, np.zeros((3, 3)), np.zeros((3, 3))


@pytest.mark.parametrize(
    "args, kw, match",
    [
        ((np.array([2.0, 0, 0]), np.zeros(3)), {}, r"q must have unit norm"),
        ((np.array([1.0, 0, 0]), np.array([1.0, 1, 0])), {}, r"qdot must be tangent"),
        ((np.array([1.0, 0, 0]), np.zeros(2)), {}, r"qdot must have last axis 3"),
        ((np.array([1.0, 0, 0]), np.zeros(3)), dict(kp=-1.0), r"kp must be finite and > 0"),
        ((np.array([1.0, 0, 0]), np.zeros(3)), dict(mass=0.0), r"mass must be finite and > 0"),
        ((np.array([np.nan, 0, 0]), np.zeros(3)), {}, r"q must be finite"),
    ],
)
def test_tracking_force_refuses_bad_input(args, kw, match):
    gains = dict(kp=1.0, kd=1.0)
    gains.update(kw)
    with pytest.raises(ValueError, match=match):
        hs.tracking_force(*args, *_jet(), **gains)


def test_tracking_force_refuses_a_non_rotation_or_mismatched_lift():
    q, qd = np.array([1.0, 0, 0]), np.zeros(3)
    Rd, Z, _ = _jet()
    with pytest.raises(ValueError, match=r"Rd must be orthogonal"):
        hs.tracking_force(q, qd, 1.1 * Rd, Z, Z, kp=1.0, kd=1.0)
    with pytest.raises(ValueError, match=r"Rd must have determinant \+1"):
        hs.tracking_force(q, qd, np.diag([1.0, 1.0, -1.0]), Z, Z, kp=1.0, kd=1.0)
    with pytest.raises(ValueError, match=r"Rd_dot must have shape \(\*batch, 3, 3\)"):
        hs.tracking_force(q, qd, Rd, np.zeros((4, 4)), Z, kp=1.0, kd=1.0)


def test_horizontal_lift_refuses_bad_input():
    with pytest.raises(ValueError, match=r"t_span must satisfy t1 > t0"):
        hs.horizontal_lift(REF, (1.0, 0.0))
    with pytest.raises(ValueError, match=r"t_span must have last axis of length 2"):
        hs.horizontal_lift(REF, (0.0, 1.0, 2.0))
    with pytest.raises(ValueError, match=r"dt must be finite and > 0"):
        hs.horizontal_lift(REF, (0.0, 1.0), dt=0.0)
    with pytest.raises(ValueError, match=r"R0 must have determinant \+1"):
        hs.horizontal_lift(REF, (0.0, 1.0), R0=np.diag([1.0, -1.0, 1.0]))
    lift = hs.horizontal_lift(REF, (0.0, 1.0), dt=0.1)
    with pytest.raises(ValueError, match=r"t must be finite and within the lift's t_span"):
        lift(1.5)
    with pytest.raises(ValueError, match=r"t must be finite"):
        lift(np.nan)


@pytest.mark.parametrize("plant", ["aerial", "quadrotor"])
@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(mass=0.0), r"mass must be finite and > 0"),
        (dict(mass=float("nan")), r"mass must be finite and > 0"),
        (dict(J=(0.03, 0.04)), r"J must be three positive principal moments"),
        (dict(J=(0.03, -0.04, 0.05)), r"J must be three positive principal moments"),
        (dict(J=(0.03, np.inf, 0.05)), r"J must be three positive principal moments"),
        # J_1 + J_2 - J_3 = 2 * integral of z^2 dm >= 0 for every rigid body, so J_3 cannot exceed J_1 + J_2.
        (dict(J=(3.65e-3, 3.68e-3, 1.1 * (3.65e-3 + 3.68e-3))), r"J must satisfy the triangle inequality"),
    ],
)
def test_rigid_body_plants_refuse_a_mass_or_inertia_no_rigid_body_has(plant, kw, match):
    from homtrack.lie.aerial import AerialRobot
    from homtrack.quadrotor import Quadrotor

    make = {"aerial": AerialRobot, "quadrotor": Quadrotor}[plant]
    with pytest.raises(ValueError, match=match):
        make(**kw)
    body = make(J=[3.65e-3, 3.68e-3, 7.03e-3])  # a list is kept as the tuple of floats it names
    assert body.J == (3.65e-3, 3.68e-3, 7.03e-3) and all(type(x) is float for x in body.J)


def test_a_nonfinite_input_is_refused_naming_its_first_entries():
    q0 = Q0.copy()
    q0[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"q0 must be finite, but 1 entry is NaN or infinite: q0\[1, 2\] = nan"):
        _sim(q0=q0)
    many = np.full((4, 3), np.inf)
    with pytest.raises(ValueError, match=r"12 entries are NaN or infinite: qdot0\[0, 0\] = inf, .* \(and 7 more\)"):
        _sim(q0=np.tile(Q0[:1], (4, 1)), qdot0=many)


@pytest.mark.parametrize("call", ["simulate", "tracking_torque"])
@pytest.mark.parametrize(
    "group, inertia, match",
    [
        ("SO3", [0.01, 0.01, 0.05], r"inertia must satisfy the triangle inequality"),
        ("SE3", [1.0, 1.0, 1.0, 0.01, 0.01, 0.05], r"inertia\[3:6, 3:6\] \(the rotational block of the SE3 factor\) must satisfy"),
        ("R3xSO3", [1.0, 1.0, 1.0, 0.01, 0.01, 0.05], r"inertia\[3:6, 3:6\] \(the rotational block of the SO3 factor\) must satisfy"),
    ],
)
def test_lie_entry_points_refuse_an_inertia_no_rigid_body_has(call, group, inertia, match):
    import jax

    import homtrack.lie as hl
    from homtrack.lie.navigation import ProductSum, QuadraticRn, SE3Navigation, SO3Trace
    from homtrack.lie.references import TumblingAttitude

    K = (0.5, 0.8, 1.1)
    G, nav = {"SO3": (hl.SO3(), SO3Trace(K)), "SE3": (hl.SE3(), SE3Navigation(K, K)),
              "R3xSO3": (hl.Product(hl.Rn(3), hl.SO3()), ProductSum(QuadraticRn(K), SO3Trace(K)))}[group]
    g = G.random(jax.random.key(0), (2,))
    xi = np.zeros((2, G.dim))
    with pytest.raises(ValueError, match=match):
        if call == "simulate":
            hl.simulate(G, TumblingAttitude(), g, xi, inertia=inertia, damping=np.ones(G.dim), nav=nav, t_final=0.1, dt=0.01)
        else:
            hl.tracking_torque(G, g, xi, g, xi, xi, inertia=inertia, damping=np.ones(G.dim), nav=nav)
    # A planar body (J_3 = J_1 + J_2, a thin plate) is a rigid body: accepted.
    ok = inertia[:-1] + [inertia[-3] + inertia[-2]]
    hl.tracking_torque(G, g, xi, g, xi, xi, inertia=ok, damping=np.ones(G.dim), nav=nav)


@pytest.mark.parametrize(
    "sample, match",
    [
        (lambda: hs.random_states(_key(), 3, 2, speed_std=-1.0), r"speed_std must be finite and >= 0, got -1.0"),
        (lambda: hs.random_states(_key(), 3, 2, speed_std=np.nan), r"speed_std must be finite and >= 0"),
        (lambda: _quadrotor().random_states(_key(), 3, speed_std=-0.5), r"speed_std must be finite and >= 0"),
        (lambda: _quadrotor().random_states(_key(), 3, rate_std=-1.0), r"rate_std must be finite and >= 0"),
        (lambda: _quadrotor().random_states(_key(), 3, position_std=-1.0), r"position_std must be finite and >= 0"),
        (lambda: _satellite().random_states(_key(), 3, rate_std=-1.0), r"rate_std must be finite and >= 0"),
        (lambda: _general_states(speed=-1.0), r"speed must be finite and >= 0"),
        (lambda: _general_states(spread=-1.0), r"spread must be finite and >= 0"),
    ],
)
def test_samplers_refuse_a_negative_speed(sample, match):
    with pytest.raises(ValueError, match=match):
        sample()


def test_samplers_accept_a_zero_speed():
    assert float(np.abs(hs.random_states(_key(), 3, 2, speed_std=0.0)[1]).max()) == 0.0
    assert float(np.abs(_satellite().random_states(_key(), 3, rate_std=0.0)[1]).max()) == 0.0


def _key():
    import jax

    return jax.random.key(0)


def _quadrotor():
    import homtrack.quadrotor as Q

    return Q


def _satellite():
    import homtrack.satellite as sat

    return sat


def _general_states(speed=1.0, spread=1.0):
    from homtrack.general.problems import PROBLEMS, random_states

    return random_states(PROBLEMS["hyperbolic"]().space, _key(), 2, speed, spread)


# --- references: checked across the whole span, in their own dtype; steps fit to them ------------
@dataclasses.dataclass(frozen=True)
class FlippedOnAnInterval:
    """FigureEight (or TumblingAttitude's body rate) with the velocity's sign flipped on (6, 7.5) s only."""

    group: bool = False

    def __call__(self, t):
        from homtrack.lie.references import TumblingAttitude

        x, v, a = (TumblingAttitude() if self.group else FigureEight())(t)
        return x, jnp.where((t > 6.0) & (t < 7.5), -v, v), a


def test_a_velocity_wrong_on_part_of_the_span_is_refused_naming_when():
    import homtrack.lie as hl
    from homtrack.lie.navigation import SO3Trace

    with pytest.raises(ValueError, match=r"q_d_dot disagrees with the finite difference of q_d by .* at t = 6\.00\d* s "
                                         r"\(\d+ of 1024 probes across \[0, 10\] disagree, the last at t = 7\.49\d* s\)"):
        _sim(reference=FlippedOnAnInterval(), t_final=10.0)
    g = hl.SO3().random(__import__("jax").random.key(0), (2,))
    with pytest.raises(ValueError, match=r"xi_d disagrees with the finite difference of the configuration by .* at "
                                         r"t = 6\.00\d* s"):
        hl.simulate(hl.SO3(), FlippedOnAnInterval(group=True), g, np.zeros((2, 3)), inertia=[1.0, 1.2, 0.8],
                    damping=[1.0] * 3, nav=SO3Trace((0.5, 0.8, 1.1)), t_final=10.0, dt=0.01)


def test_the_probes_cover_the_span_one_per_step_within_limits():
    from homtrack.core import validation as check

    t = check.probe_times(0.0, 10.0, 1e-5, 10_000)
    assert t.size == check.MAX_REFERENCE_PROBES
    assert 1e-5 <= t.min() and t.max() <= 10.0 - 1e-5 and np.all(np.diff(t) > 0)
    assert np.diff(t).max() < 2 * 10.0 / t.size  # one in each stratum
    assert check.probe_times(0.0, 1.0, 1e-5, 10).size == check.REFERENCE_PROBES
    assert np.array_equal(check.probe_times(0.0, 10.0, 1e-5, 2000), check.probe_times(0.0, 10.0, 1e-5, 2000))


@dataclasses.dataclass(frozen=True)
class InDtype:
    """FigureEight's outputs rounded to ``dtype``, and ``q_d`` scaled by ``1 + stretch``."""

    dtype: str = "float32"
    stretch: float = 0.0

    def __call__(self, t):
        q, v, a = FigureEight()(t)
        return ((1.0 + self.stretch) * q).astype(self.dtype), v.astype(self.dtype), a.astype(self.dtype)


def test_a_float32_reference_is_projected_and_used_in_float64():
    out = _sim(reference=InDtype("float32"), t_final=0.5, dt=0.01)
    q_d = np.asarray(out.q_d)
    assert q_d.dtype == np.float64 and np.abs(np.linalg.norm(q_d, axis=-1) - 1.0).max() < 1e-15
    exact = _sim(t_final=0.5, dt=0.01)
    assert np.abs(q_d - np.asarray(exact.q_d)).max() < 1e-6  # float32 round-off, nothing more
    assert np.abs(np.asarray(out.q) - np.asarray(exact.q)).max() < 1e-5
    lift = hs.horizontal_lift(InDtype("float32"), (0.0, 1.0), dt=0.1)
    assert np.asarray(lift(0.5)[0]).dtype == np.float64


@pytest.mark.parametrize(
    "ref, match",
    [
        (InDtype("float32", 1e-3), r"must lie on the unit sphere \(float32 output is held to 0\.0001; within it, it is "
                                   r"cast to float64 and projected\); \|q_d\| = 1\.001"),
        (InDtype("float64", 1e-6), r"must lie on the unit sphere \(float64 output is held to 1e-08"),
        (InDtype("float16"), r"reference\(t\) must return float64 \(or float32\) arrays, got float16"),
    ],
)
def test_a_reference_off_the_sphere_is_refused_naming_its_dtype(ref, match):
    with pytest.raises(ValueError, match=match):
        _sim(reference=ref)


def test_a_step_too_coarse_for_the_reference_or_the_gains_warns():
    from homtrack.sphere.references import GreatCircle

    fast = GreatCircle(omega=30.0)  # a rate in degrees passed as rad/s
    with pytest.warns(UserWarning, match=r"dt = 0\.01 s is too coarse for this loop: dt \* the reference's peak speed "
                                         r"\|q_d_dot\| = 0\.3 > 0\.1 \(.*= 30 rad/s, sqrt\(kp / mass\) = 1 rad/s, "
                                         r"kd / mass = 1 1/s\).*try dt = 0\.002 s or smaller"):
        _sim(reference=fast)
    with pytest.warns(UserWarning, match=r"dt \* kd / mass = 0\.2 > 0\.1 .* try dt = 0\.005 s"):
        _sim(kd=40.0, mass=2.0)
    with pytest.warns(UserWarning, match=r"dt \* sqrt\(kp / mass\) = 0\.3 > 0\.1"):
        _sim(kp=900.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _sim(reference=fast, dt=2e-3)
        _sim(kp=100.0, kd=10.0)


def test_t_final_is_the_duration_from_t0_and_an_end_time_before_the_start_is_refused():
    import jax

    import homtrack.lie as hl
    from homtrack.lie.navigation import SO3Trace
    from homtrack.lie.references import TumblingAttitude

    out = _sim(t0=5.0, t_final=5.5, dt=0.1)  # a duration: 5 .. 10.5 s
    assert float(out.t[0]) == 5.0 and float(out.t[-1]) == 10.5
    assert float(_sim(t0=-1.0, t_final=0.5, dt=0.1).t[-1]) == pytest.approx(-0.5, abs=1e-12)
    match = (r"t_final is the duration of the run from t0, not its end time: t0 = 5 s with t_final = 3 s would run "
             r"from 5 s to 8 s.*to end at T, pass t_final = T - t0")
    with pytest.raises(ValueError, match=match):
        _sim(t0=5.0, t_final=3.0)
    g = hl.SO3().random(jax.random.key(0), (2,))
    with pytest.raises(ValueError, match=match):
        hl.simulate(hl.SO3(), TumblingAttitude(), g, np.zeros((2, 3)), inertia=[1.0, 1.2, 0.8], damping=[1.0] * 3,
                    nav=SO3Trace((0.5, 0.8, 1.1)), t0=5.0, t_final=3.0, dt=0.01)


def test_a_float32_reference_is_used_in_float64_by_the_satellite_and_refused_by_name_on_a_group():
    import jax

    import homtrack.lie as hl
    import homtrack.satellite as sat
    from homtrack.lie.navigation import SO3Trace
    from homtrack.lie.references import TumblingAttitude

    R0, Om0 = sat.random_states(jax.random.key(0), 2)
    out = sat.simulate(InDtype("float32"), R0, Om0, J1=1.0, J3=0.6, kp=1.0, kd=1.0, t_final=0.1, dt=0.01)
    y_d = np.asarray(out.y_d)
    assert y_d.dtype == np.float64 and np.abs(np.linalg.norm(y_d, axis=-1) - 1.0).max() < 1e-15

    @dataclasses.dataclass(frozen=True)
    class Tumbling32:
        def __call__(self, t):
            return tuple(x.astype("float32") for x in TumblingAttitude()(t))

    g = hl.SO3().random(jax.random.key(0), (2,))
    with pytest.raises(ValueError, match=r"reference\(t\) must return float64 arrays, got float32"):
        hl.simulate(hl.SO3(), Tumbling32(), g, np.zeros((2, 3)), inertia=[1.0, 1.2, 0.8], damping=[1.0] * 3,
                    nav=SO3Trace((0.5, 0.8, 1.1)), t_final=0.1, dt=0.01)
