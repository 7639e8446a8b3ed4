"""Trust at the boundary: no silent NaN, no wrong input accepted, right input not refused."""

import dataclasses
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import homtrack.lie as hl
import homtrack.sphere as hs
from homtrack import satellite
from homtrack.core.so import hat
from homtrack.lie.navigation import SO3Trace
from homtrack.lie.references import TumblingAttitude
from homtrack.sphere.references import FigureEight, Loxodrome


@dataclasses.dataclass(frozen=True)
class HoleyFigureEight:
    """FigureEight, but NaN within 1e-9 s of t = 0.1045 only: the midpoint stage of the step from
    0.104 at dt = 1e-3, which the loop reads, between the probes of the reference check (seeded, one
    in each 2e-4 s of a 0.2 s span, so 1e-5 of a chance to land in the hole)."""

    def __call__(self, t):
        q, v, a = FigureEight()(t)
        return jnp.where(_hole(t), jnp.nan, q), v, a


def _hole(t):
    return jnp.abs(t - 0.1045) < 1e-9


@dataclasses.dataclass(frozen=True)
class HoleyTumbling:
    def __call__(self, t):
        R, w, a = TumblingAttitude()(t)
        return R, jnp.where(_hole(t), jnp.nan, w), a


def _sphere_states(n=8, speed=1.0):
    return hs.random_states(jax.random.key(0), n, n=2, speed_std=speed)


@pytest.mark.slow
def test_a_reference_nan_between_the_probes_is_reported_with_its_stage_time():
    q0, qd0 = _sphere_states()
    with pytest.warns(RuntimeWarning, match=r"8 of 8 rollouts became NaN.*reference itself is NaN or infinite at "
                                            r"the stage time t = 0\.10[45]"):
        out = hs.simulate(HoleyFigureEight(), q0, qd0, kp=4.0, kd=4.0, t_final=0.2, dt=1e-3, save_every=10)
    assert out.finite.shape == (8,) and not out.finite.any()


@pytest.mark.slow
def test_huge_initial_speeds_are_reported_as_diverged_states():
    q0, qd0 = _sphere_states(speed=1e6)
    with pytest.warns(RuntimeWarning, match=r"rollouts became NaN or infinite.*finite at every stage time"):
        out = hs.simulate(FigureEight(), q0, qd0, kp=4.0, kd=4.0, t_final=0.2, dt=1e-3, save_every=10)
    assert not out.finite.all()
    # The mask is the rollouts' own: finite ones are finite everywhere, the others are not.
    q = np.asarray(out.q)
    assert np.isfinite(q[:, out.finite]).all() and not np.isfinite(q[:, ~out.finite]).all(axis=(0, 2)).any()


def test_a_finite_run_warns_nothing_and_marks_every_rollout_finite():
    q0, qd0 = _sphere_states()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = hs.simulate(FigureEight(), q0, qd0, kp=4.0, kd=4.0, t_final=0.2, dt=1e-3, save_every=10)
    assert out.finite.all()


@pytest.mark.slow
def test_a_satellite_spinning_at_1e6_rad_s_is_reported():
    R0 = hl.SO3().random(jax.random.key(1), (4,))
    Om = jnp.asarray([[0.0, 0.0, 1e6]] * 4)
    with pytest.warns(RuntimeWarning, match=r"homtrack.satellite.simulate: 4 of 4 rollouts became NaN"):
        out = satellite.simulate(Loxodrome(), R0, Om, J1=1.0, J3=0.5, kp=4.0, kd=4.0, t_final=0.2, dt=1e-2)
    assert not out.finite.any()


@pytest.mark.slow
def test_a_group_reference_nan_between_the_probes_is_reported():
    g0 = hl.SO3().random(jax.random.key(2), (3,))
    xi0 = jnp.zeros((3, 3))
    with pytest.warns(RuntimeWarning, match=r"homtrack.lie.simulate: 3 of 3 .*reference itself is NaN"):
        out = hl.simulate(hl.SO3(), HoleyTumbling(), g0, xi0, inertia=np.diag([1.0, 2.0, 3.0]), damping=np.eye(3),
                          nav=SO3Trace((1.0, 2.0, 3.0)), t_final=0.2, dt=1e-3, save_every=10)
    assert not out.finite.any()


# --- homtrack.general as safe as the rest -------------------------------------------------------
def _general_problem():
    from homtrack.general import TrackingDesign
    from homtrack.general import spaces as S

    sp = S.sphere_space(2)
    return sp, TrackingDesign(S.sphere_navigation(2, 4.0), kd=4.0), FigureEight()


def _general_states():
    q0 = np.array([[0.0, 0.6, 0.8], [1.0, 0.0, 0.0]])
    return q0, np.zeros_like(q0)


def _sphere_like(**kw):
    from homtrack.general import HomogeneousSpace
    from homtrack.general.spaces import so_basis

    base = dict(name="S^2?", constraint=lambda q: jnp.atleast_1d(q @ q - 1.0), basis=so_basis(3),
                action=lambda g, q: g @ q, origin=np.array([0.0, 0.0, 1.0]), metric=lambda q: jnp.eye(3))
    base.update(kw)
    return HomogeneousSpace(**base)


def _simulate(sp=None, design=None, ref=None, q0=None, qd0=None):
    from homtrack.general.closed_loop import simulate

    sp0, design0, ref0 = _general_problem()
    q, qd = _general_states()
    return simulate(sp or sp0, design or design0, ref or ref0, q if q0 is None else q0, qd if qd0 is None else qd0,
                    t_final=0.02, dt=1e-2)


def test_general_simulate_validates_an_unvalidated_space():
    bad = _sphere_like(metric=lambda q: jnp.diag(jnp.array([1.0, 2.0, 3.0])))
    assert not bad.validated
    with pytest.raises(ValueError, match=r"the metric is not invariant under the action"):
        _simulate(sp=bad)


def test_validate_refuses_a_negative_definite_metric():
    with pytest.raises(ValueError, match=r"the metric is not positive definite on T_q Q"):
        _sphere_like(metric=lambda q: -jnp.eye(3)).validate()


def test_hyperbolic_plane_indefinite_ambient_metric_is_accepted():
    from homtrack.general.spaces import hyperbolic_plane

    assert hyperbolic_plane().validated  # Minkowski on R^3, Riemannian on H^2


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"q0": np.array([[0.0, 0.0, 2.0], [1.0, 0.0, 0.0]])}, r"q0 must lie on S\^2: \|constraint\(q0\[0\]\)\| = 3"),
        ({"qd0": np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])}, r"qdot0 must be tangent to S\^2"),
        ({"q0": np.zeros((0, 3)), "qd0": np.zeros((0, 3))}, r"at least one state"),
        ({"ref": lambda t: (2.0 * FigureEight()(t)[0], *FigureEight()(t)[1:])}, r"reference\(t\) must lie on S\^2"),
    ],
)
def test_general_simulate_refuses_states_and_references_off_the_space(kw, match):
    with pytest.raises(ValueError, match=match):
        _simulate(**kw)


def test_general_simulate_refuses_negative_damping():
    from homtrack.general import TrackingDesign
    from homtrack.general.spaces import sphere_navigation

    with pytest.raises(ValueError, match=r"design.kd must be finite and > 0"):
        _simulate(design=TrackingDesign(sphere_navigation(2, 4.0), kd=-4.0))


def test_a_dissipation_is_checked_on_tq_only_and_refused_naming_it():
    from homtrack.general import TrackingDesign
    from homtrack.general.spaces import sphere_navigation

    nav = sphere_navigation(2, 4.0)
    bad = TrackingDesign(nav, dissipation=lambda q: jnp.diag(jnp.array([1.0, -1.0, 5.0])))
    for _ in range(2):  # refused again: only a pair that passed is remembered
        with pytest.raises(ValueError, match=r"design.dissipation must be positive definite on T Q: .*restriction is -1"):
            _simulate(design=bad)
    # negative only along the normal of S^2 at its origin: positive on T_0 Q, accepted
    out = _simulate(design=TrackingDesign(nav, dissipation=lambda q: jnp.diag(jnp.array([1.0, 2.0, -5.0]))))
    assert np.isfinite(np.asarray(out.q)).all()


def test_a_numpy_written_space_gets_the_jax_numpy_hint():
    # Refused when the space is defined (its complement is computed by tracing the action).
    with pytest.raises(ValueError, match=r"S\^2\?: the action must be written with jax.numpy"):
        _sphere_like(action=lambda g, q: np.asarray(g) @ np.asarray(q))
    # So is a numpy metric: construction evaluates it (traced, vmapped over sample points) to find
    # out whether it is constant and positive definite.
    with pytest.raises(ValueError, match=r"S\^2\?: the metric must be written with jax.numpy"):
        _sphere_like(metric=lambda q: np.eye(3) * float(q @ q))


# --- complete boundary checks ---------------------------------------------------------------------
def test_a_reference_returning_lists_is_refused_clearly():
    def listy(t):
        q, v, a = FigureEight()(t)
        return [q[0], q[1], q[2]], v, a

    q0, qd0 = _sphere_states()
    with pytest.raises(ValueError, match=r"must return q_d as a jax array, got a list"):
        hs.simulate(listy, q0, qd0, kp=4.0, kd=4.0, t_final=0.1, dt=1e-2)


def test_a_numpy_reference_gets_the_jax_numpy_hint():
    q0, qd0 = _sphere_states()
    with pytest.raises(ValueError, match=r"written with jax.numpy"):
        hs.simulate(lambda t: tuple(np.asarray(x) for x in FigureEight()(float(t))), q0, qd0, kp=4.0, kd=4.0,
                    t_final=0.1, dt=1e-2)


def test_rd_dot_that_is_not_rd_times_a_skew_matrix_is_refused():
    R = np.asarray(hl.SO3().random(jax.random.key(4)))
    w = np.array([0.3, -0.2, 0.5])
    q = R[:, -1]
    with pytest.raises(ValueError, match=r"Rd_dot must be Rd times a skew matrix"):
        hs.tracking_force(q, np.zeros(3), R, np.asarray(hat(w)), np.zeros((3, 3)), kp=1.0, kd=1.0)
    # The right one passes.
    hs.tracking_force(q, np.zeros(3), R, R @ np.asarray(hat(w)), np.zeros((3, 3)), kp=1.0, kd=1.0)


def test_mismatched_batch_shapes_are_a_value_error_naming_the_arguments():
    q, qd = np.asarray(_sphere_states(4)[0]), np.zeros((4, 3))
    R = np.broadcast_to(np.eye(3), (3, 3, 3))
    with pytest.raises(ValueError, match=r"batch shapes of q \(4,\).*Rd \(3,\).*do not broadcast"):
        hs.tracking_force(np.tile([0, 0, 1.0], (4, 1)), qd, R, np.zeros((3, 3, 3)), np.zeros((3, 3, 3)), kp=1.0, kd=1.0)
    # q and qdot alone, before any projection combines them: 4 states against 5 velocities.
    with pytest.raises(ValueError, match=r"batch shapes of q \(4,\), qdot \(5,\).*do not broadcast"):
        hs.tracking_force(np.tile([0, 0, 1.0], (4, 1)), np.zeros((5, 3)), np.eye(3), np.zeros((3, 3)),
                          np.zeros((3, 3)), kp=1.0, kd=1.0)


@pytest.mark.parametrize("gain", ["4", True, 4 + 1j, None])
def test_non_numeric_gains_are_refused(gain):
    q0, qd0 = _sphere_states()
    with pytest.raises(ValueError, match=r"kp must be a positive (real )?number"):
        hs.simulate(FigureEight(), q0, qd0, kp=gain, kd=4.0, t_final=0.1, dt=1e-2)


def test_complex_states_are_refused_not_truncated():
    q0, qd0 = _sphere_states()
    with pytest.raises(ValueError, match=r"q0 must be real"):
        hs.simulate(FigureEight(), np.asarray(q0) + 0j, qd0, kp=4.0, kd=4.0, t_final=0.1, dt=1e-2)


def test_empty_batches_are_refused():
    with pytest.raises(ValueError, match=r"N >= 1"):
        hs.simulate(FigureEight(), np.zeros((0, 3)), np.zeros((0, 3)), kp=4.0, kd=4.0, t_final=0.1, dt=1e-2)
    with pytest.raises(ValueError, match=r"g0 must hold N >= 1 elements"):
        hl.simulate(hl.SO3(), TumblingAttitude(), np.zeros((0, 3, 3)), np.zeros((0, 3)), inertia=np.eye(3),
                    damping=np.eye(3), nav=SO3Trace((1.0, 2.0, 3.0)), t_final=0.1, dt=1e-2)


@pytest.mark.slow
def test_float32_states_and_slightly_off_rotations_are_projected_and_used():
    q0, qd0 = _sphere_states()
    out = hs.simulate(FigureEight(), np.asarray(q0, np.float32), np.asarray(qd0, np.float32), kp=4.0, kd=4.0,
                      t_final=0.1, dt=1e-2)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(out.q[0]), axis=-1), 1.0, atol=1e-14)
    R = np.asarray(hl.SO3().random(jax.random.key(5), (2,)))
    R_off = R + 3e-5 * np.array([[0.1, -0.3, 0.2], [0.4, 0.0, -0.1], [0.2, 0.3, 0.1]])
    out = hl.simulate(hl.SO3(), TumblingAttitude(), R_off, np.zeros((2, 3)), inertia=np.eye(3), damping=np.eye(3),
                      nav=SO3Trace((1.0, 2.0, 3.0)), t_final=0.1, dt=1e-2)
    R0 = np.asarray(out.g[0])
    np.testing.assert_allclose(np.swapaxes(R0, -1, -2) @ R0, np.broadcast_to(np.eye(3), (2, 3, 3)), atol=1e-14)
    assert np.abs(R0 - R).max() < 1e-4


def test_cli_refuses_empty_runs_and_missing_replay_files(capsys):
    from homtrack.cli import main

    assert main(["demo", "sphere", "--n", "0"]) == 2
    assert "--n must be >= 1" in capsys.readouterr().err
    assert main(["verify", "--replay", "missing.json"]) == 2
    assert "replay file 'missing.json' does not exist" in capsys.readouterr().err


def test_progress_says_compiling_at_once_and_estimates_from_measured_steps_only(monkeypatch, capsys):
    from homtrack.core import driver

    clock = iter([0.0, 10.0, 11.0, 12.0])  # start; first block (with 10 s of compilation); two more
    monkeypatch.setattr(driver.time, "perf_counter", lambda: next(clock))
    bar = driver.Progress(4, "simulating")
    assert "compiling" in capsys.readouterr().err
    bar.update(1)
    assert "eta   --- s" in capsys.readouterr().err  # nothing measured yet but the compilation
    bar.update(2)
    # One block per second since the first update: 2 blocks left -> 2 s (from the start: 10 s).
    assert "eta   2.0 s" in capsys.readouterr().err
    bar.update(4)
    assert capsys.readouterr().err.endswith("\n")


@pytest.mark.slow
def test_general_simulate_in_blocks_equals_one_block(monkeypatch):
    from homtrack.core import driver
    from homtrack.general.closed_loop import simulate

    sp, design, ref = _general_problem()
    q0, qd0 = _general_states()
    qd0 = qd0 + np.array([[0.3, 0.0, 0.0], [0.0, 0.2, -0.1]])
    one = simulate(sp, design, ref, q0, qd0, t_final=0.3, dt=1e-2, save_every=3)
    monkeypatch.setattr(driver, "BLOCK_STEPS", 6)  # 10 samples in five blocks of two
    many = simulate(sp, design, ref, q0, qd0, t_final=0.3, dt=1e-2, save_every=3, progress=True)
    assert many.q.shape == one.q.shape == (11, 2, 3)
    np.testing.assert_allclose(many.q, one.q, atol=1e-13)
    np.testing.assert_allclose(many.g_d, one.g_d, atol=1e-13)
    np.testing.assert_allclose(many.t, 0.03 * np.arange(11), atol=1e-14)


def test_lie_torque_batch_shape_mismatch_is_a_value_error_naming_the_arguments():
    with pytest.raises(ValueError, match=r"batch shapes of g \(4,\), xi \(3,\).*do not broadcast"):
        hl.tracking_torque(hl.SO3(), np.stack([np.eye(3)] * 4), np.zeros((3, 3)), np.eye(3), np.zeros(3), np.zeros(3),
                           inertia=np.eye(3), damping=np.eye(3), nav=SO3Trace((1.0, 2.0, 3.0)))
