"""Trust at the boundary: no silent NaN, no wrong input accepted, right input not refused."""

import dataclasses
import json
import os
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


@dataclasses.dataclass
class _MutableFigureEight:
    def __call__(self, t):
        return FigureEight()(t)


@dataclasses.dataclass(frozen=True)
class _ArrayTumbling:
    axis: np.ndarray  # frozen, but an array field has no hash

    def __call__(self, t):
        return TumblingAttitude()(t)


@pytest.mark.parametrize("where", ["simulate", "tracker"])
def test_an_unhashable_reference_is_refused_saying_why(where):
    # It was "reference(t) must be a jax.numpy function ... Non-hashable static arguments".
    q0, qd0 = _sphere_states(2)
    lie = dict(inertia=np.eye(3), damping=np.eye(3), nav=SO3Trace((1.0, 2.0, 3.0)))
    if where == "simulate":
        sphere = lambda r: hs.simulate(r, q0, qd0, kp=4.0, kd=4.0, t_final=0.1, dt=1e-2)  # noqa: E731
        group = lambda r: hl.simulate(hl.SO3(), r, np.eye(3)[None], np.zeros((1, 3)), t_final=0.1, dt=1e-2, **lie)  # noqa: E731
    else:
        sphere = lambda r: hs.Tracker(r, kp=4.0, kd=4.0)  # noqa: E731
        group = lambda r: hl.Tracker(hl.SO3(), r, **lie)  # noqa: E731
    with pytest.raises(ValueError, match=r"reference must be hashable \(it is a compile-time constant of the compiled "
                                         r"calls\): _MutableFigureEight is a dataclass that is not frozen.*"
                                         r"@dataclasses.dataclass\(frozen=True\)"):
        sphere(_MutableFigureEight())
    with pytest.raises(ValueError, match=r"reference must be hashable.*hashing the _ArrayTumbling failed "
                                         r"\(unhashable type: 'numpy.ndarray'\): hold arrays as tuples"):
        group(_ArrayTumbling(np.ones(3)))


# --- memory: a saved trajectory too large is refused with its size, before XLA runs out --------
def test_simulate_refuses_saved_samples_beyond_the_memory_naming_the_gib_and_what_to_change(monkeypatch):
    # 10^3 states x 10^7 saved steps: hundreds of GiB of samples, from inputs of kilobytes; the
    # check runs on the shapes, so nothing of that size is ever allocated.
    from homtrack.core import validation

    q0, qd0 = _sphere_states(1000)
    with pytest.raises(ValueError, match=r"homtrack.sphere.simulate: the saved samples would take 447.0 GiB \(1000 "
                       r"states x 10000001 saved steps x 6 floats x 8 bytes\), more than .* GiB .*raise save_every, "
                       r"simulate fewer states per call, or run a study"):
        hs.simulate(FigureEight(), q0, qd0, kp=4.0, kd=4.0, t_final=1e3, dt=1e-4)
    g0, xi0 = hl.SO3().random(jax.random.key(2), (1000,)), jnp.zeros((1000, 3))
    lie = dict(inertia=np.diag([1.0, 2.0, 3.0]), damping=np.eye(3), nav=SO3Trace((1.0, 2.0, 3.0)), t_final=1e3, dt=1e-4)
    # R (9 floats) and Omega (3) per state
    with pytest.raises(ValueError, match=r"homtrack.lie.simulate: the saved samples would take 894.1 GiB .*x 12 floats"):
        hl.simulate(hl.SO3(), TumblingAttitude(), g0, xi0, **lie)
    # the limit is the environment's where it is set: 1 GiB refuses 1.1 GiB, not 0.9
    monkeypatch.setenv(validation.SAVED_MEMORY_ENV, "1")
    with pytest.raises(ValueError, match=r"more than 1.0 GiB \(\$HOMTRACK_SAVED_MEMORY_GIB\)"):
        validation.saved_samples_fit("here", 1000, 25_000, 6)
    assert validation.saved_samples_fit("here", 1000, 20_000, 6) == 1000 * 20_000 * 6 * 8
    monkeypatch.setenv(validation.SAVED_MEMORY_ENV, "lots")
    with pytest.raises(ValueError, match="HOMTRACK_SAVED_MEMORY_GIB must be a number of GiB, got 'lots'"):
        validation.saved_samples_fit("here", 1, 1, 1)


# --- the study commands: --out, --controllers, the horizon, Ctrl-C -------------------------------
_TINY = ["--system", "sphere", "--controllers", "homtrack", "--n", "8", "--shard-size", "8", "--speeds", "1",
         "--t-final", "0.2", "--dt", "0.05"]


def test_verify_and_sweep_refuse_an_empty_controllers_list_naming_the_known_ones(tmp_path, capsys):
    from homtrack.cli import main

    for command in (["verify"], ["sweep", "--kp", "4", "--kd", "4"]):
        assert main([*command, "--system", "sphere", "--controllers", "", "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err
        assert "--controllers must name one or more controllers, comma-separated, got ''" in err
        assert "known for sphere: homtrack, bullo_lewis, lee, spherical_angles" in err
    assert main(["verify", "--system", "sphere", "--controllers", "homtrack,", "--out", str(tmp_path / "o")]) == 2
    assert "got 'homtrack,'" in capsys.readouterr().err
    assert not (tmp_path / "o").exists() and not list(tmp_path.iterdir())  # nothing ran, nothing left


def test_verify_and_sweep_refuse_an_unusable_out_before_running_in_one_line(tmp_path, capsys):
    from homtrack.cli import main

    (tmp_path / "a_file").write_text("x")
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("not a report")
    cases = [(tmp_path / "a_file", "is a file, not a folder"),
             (tmp_path / "a_file" / "out", "is a file, not a folder"),  # the parent is a file
             (tmp_path / "mine", "holds files that are not a homtrack report")]
    for out, why in cases:
        for command in (["verify"], ["sweep", "--kp", "4", "--kd", "4"]):
            # refused before the study runs: no progress bar, no horizon warning, one line
            assert main([*command, *_TINY, "--out", str(out)]) == 2
            err = capsys.readouterr().err
            assert f"homtrack: error: --out '{out}'" in err and why in err and err.count("\n") == 1, err
    assert (tmp_path / "mine" / "notes.txt").read_text() == "not a report"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "mine"]  # no staging folder left
    assert main(["verify", "--checkpoint", str(tmp_path / "r" / "ck"), "--out", str(tmp_path / "r")]) == 2
    assert "--checkpoint" in capsys.readouterr().err


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_verify_refuses_a_read_only_out_or_parent(tmp_path, capsys):
    from homtrack.cli import main

    (tmp_path / "ro").mkdir()
    (tmp_path / "ro").chmod(0o500)
    try:
        for out in (tmp_path / "ro", tmp_path / "ro" / "out"):
            assert main(["verify", "--system", "sphere", "--out", str(out)]) == 2
            err = capsys.readouterr().err
            assert "cannot write" in err or "cannot be written" in err, err
    finally:
        (tmp_path / "ro").chmod(0o700)


@pytest.mark.slow
def test_a_second_report_replaces_the_first_as_a_whole_and_warns_of_a_short_horizon(tmp_path, capsys):
    from homtrack.cli import main

    out = tmp_path / "out"
    out.mkdir()
    # an earlier, larger study's files: a report and a replay file of a controller not run now
    (out / "report.json").write_text("{}")
    (out / "replay_lee_v1.json").write_text("{}")
    assert main(["verify", *_TINY, "--out", str(out)]) == 1  # 0.2 s: nothing converges
    err = capsys.readouterr().err
    assert ("homtrack: warning: --t-final 0.2 s is shorter than ln(1/tol)/rate = ln(1/1e-06)/2 = 6.91 s" in err
            and "predicted decay rate 2 1/s" in err), err
    names = sorted(p.name for p in out.iterdir())
    assert "replay_lee_v1.json" not in names and "replay_homtrack_v1.json" in names
    report = json.loads((out / "report.json").read_text())
    assert report["num"] == 8 and all((out / name).is_file() for name in report["figures"].values())
    # no staging folder, no checkpoint of its own left beside it
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_the_horizon_warning_is_silent_when_the_horizon_suffices(capsys):
    import argparse

    from homtrack import cli
    from homtrack import study as V

    args = argparse.Namespace(system="sphere")
    cli._warn_horizon(args, V.Settings(t_final=7.0, dt=1e-2), V.Perturbations(), [None])
    assert capsys.readouterr().err == ""
    # a perturbed study is judged by settle_tol: ln(1/0.02)/2 = 1.96 s
    cli._warn_horizon(args, V.Settings(t_final=1.5, dt=1e-2), V.Perturbations(noise=1e-3), [None])
    assert "ln(1/settle_tol)/rate = ln(1/0.02)/2 = 1.96 s" in capsys.readouterr().err
    # a sweep is warned by its slowest grid point: kp = 1, kd = 8 has the root -0.127
    cli._warn_horizon(args, V.Settings(t_final=20.0, dt=1e-2), V.Perturbations(), [(8.0, 8.0), (1.0, 8.0)])
    assert "/0.127 = 109 s" in capsys.readouterr().err


@pytest.mark.slow
def test_ctrl_c_in_verify_says_what_was_kept_and_how_to_resume_and_the_resume_completes(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    args = ["verify", "--system", "sphere", "--controllers", "homtrack", "--n", "1024", "--shard-size", "64",
            "--speeds", "1", "--t-final", "20", "--dt", "1e-3", "--out", str(tmp_path / "out")]
    # 16 shards of about a second each: the interrupt lands mid-run even on a loaded machine
    ck = tmp_path / ".out.checkpoint"  # where verify keeps its shards without --checkpoint
    # A shell's background job (nohup make test &) ignores SIGINT, and a child inherits that: give
    # the child the default disposition, as a terminal's foreground command has.
    proc = subprocess.Popen([sys.executable, "-m", "homtrack.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 300
    while not list(ck.glob("shard_*_*.npz")) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    kept = len(list(ck.glob("shard_*_*.npz")))
    assert 1 <= kept < 16, f"not interrupted mid-way: {kept} of 16 shards"
    line = err.strip().splitlines()[-1]
    resume = "homtrack " + " ".join(args)
    assert line == (f"homtrack: interrupted: kept {kept} of 16 shards in {ck} (--out {tmp_path / 'out'} is as it "
                    f"was); resume with: {resume}"), line
    assert not (tmp_path / "out").exists()
    # the command it names, run again, computes only the rest and leaves no checkpoint behind
    from homtrack.cli import main

    assert main(resume.split()[1:]) == 0
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["shards"] == {"total": 16, "computed": 16 - kept, "from_checkpoint": kept, "placement": {}}
    assert report["cells"]["homtrack@1"]["counts"]["converged"] == 1024
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
