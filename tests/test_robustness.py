"""The study under the perturbations of a real loop: a zero-order hold, a delay, a model mismatch,
saturation, measurement noise, a constant disturbance; what each does is a property of the
closed loop that the tests check."""

import jax
import numpy as np
import pytest

from homtrack import study as V
from conftest import fast_first


def _ultimate(system, perturbations, settings, state, draws=None, controller="homtrack"):
    m = V.run_cell(system, controller, settings, state, progress=False, perturbations=perturbations, draws=draws)
    return m, V.summarise(m, settings)


@pytest.mark.slow
@pytest.mark.parametrize("name", fast_first(["sphere", "so3"]))
def test_the_zero_order_hold_bound_is_first_order_in_the_period(name):
    """The held controller's ultimate bound halves with the period (first order), no NaN."""
    system = V.SYSTEMS[name]()
    settings = V.Settings(t_final=10.0, dt=1e-3, chunk=64)
    state = system.sample(jax.random.key(0), 64, 1.0)
    bounds = []
    for rate in (100.0, 200.0):
        m, s = _ultimate(system, V.Perturbations(control_rate=rate), settings, state)
        assert s["counts"]["nan"] == 0 and s["fraction_settled"] == 1.0
        bounds.append(s["ultimate_error"]["max"])
    order = np.log2(bounds[0] / bounds[1])
    assert 0.9 < order < 1.1, (bounds, order)
    assert bounds[1] > 1e-6  # a real residual, not convergence


@pytest.mark.slow
def test_a_constant_disturbance_leaves_the_offset_of_the_error_systems_equilibrium():
    """Corollary 2's error system is autonomous, so a constant body torque d moves its
    equilibrium to grad P(e*) = d: |log e*| = |H^-1 d| to second order in |d| (H the stiffness),
    whatever the reference does."""
    system = V.GroupSystem()
    settings = V.Settings(t_final=15.0, dt=1e-2, chunk=64)
    state = system.sample(jax.random.key(1), 64, 1.0)
    pert = V.Perturbations(disturbance=0.01)
    d = pert.disturbances(jax.random.key(2), 64, 3)
    m, s = _ultimate(system, pert, settings, state, {"disturbance": d})
    H = np.asarray(system.nav.stiffness())
    offset = np.linalg.norm(np.linalg.solve(H, np.asarray(d).T).T, axis=-1)
    np.testing.assert_allclose(m["ultimate_error"], offset, rtol=2e-3)
    assert s["fraction_settled"] == 1.0 and s["counts"]["converged"] == 0


@pytest.mark.slow
def test_saturation_below_gravity_makes_the_aerial_robot_fall_and_above_it_does_not():
    system = V.SYSTEMS["aerial"]()
    settings = V.Settings(t_final=8.0, dt=1e-2, chunk=32)
    state = system.sample(jax.random.key(3), 32, 1.0)
    weight = system.mass * 9.81  # 14.7 N: per-channel clips at 4 N allow at most 6.9 N
    _, weak = _ultimate(system, V.Perturbations(saturation=4.0), settings, state)
    _, strong = _ultimate(system, V.Perturbations(saturation=10 * weight), settings, state)
    assert weak["fraction_settled"] == 0.0 and weak["saturation_duty_mean"] > 0.9
    assert strong["fraction_settled"] == 1.0 and strong["saturation_duty_mean"] < 0.05


def _paired_z(worse, better):
    """How many standard errors the mean per-state difference is from zero."""
    d = np.asarray(worse) - np.asarray(better)
    return d.mean() / (d.std(ddof=1) / np.sqrt(d.size) + 1e-300)


@pytest.mark.slow
def test_a_delay_and_a_mismatch_leave_a_larger_bound_and_a_long_delay_diverges():
    """Against the same held loop with no delay and the exact model, on the same states: the
    bound grows by many standard errors; a delay of 6 periods of 20 Hz (0.3 s) destabilises the
    loop, and the runaway states count as diverged, not as NaN, though they overflow."""
    system = V.GroupSystem()
    settings = V.Settings(t_final=10.0, dt=1e-2, chunk=64)
    state = system.sample(jax.random.key(5), 64, 1.0)

    def run(p):
        m, s = _ultimate(system, p, settings, state, p.draws(jax.random.key(6), 64, system))
        return m["ultimate_error"], s

    base, sb = run(V.Perturbations(control_rate=100.0))
    # six samples of delay, as the unstable loop below has: one compiled delay line for both
    delayed, sd = run(V.Perturbations(control_rate=100.0, delay=0.06))
    mismatched, sm = run(V.Perturbations(control_rate=100.0, mismatch=0.3))
    assert _paired_z(delayed, base) > 20 and sd["fraction_settled"] < sb["fraction_settled"], (sd, sb)
    assert _paired_z(mismatched, base) > 10, (sm["ultimate_error"], sb["ultimate_error"])
    _, unstable = run(V.Perturbations(control_rate=20.0, delay=0.3))
    assert unstable["counts"]["diverged"] > 32 and unstable["counts"]["nan"] == 0, unstable["counts"]


@pytest.mark.parametrize("name", fast_first(["sphere", "so3", "aerial"]))
def test_noisy_measurements_lie_on_the_manifold_with_the_stated_spread(name):
    system = V.SYSTEMS[name]()
    n, sigma = 20_000, 0.01
    g, xi = system.sample(jax.random.key(7), 1, 1.0)
    one = (jax.tree_util.tree_map(lambda a: a[0], g), xi[0])
    keys = jax.random.split(jax.random.key(8), n)
    g_seen, xi_seen = jax.vmap(lambda k: system.measure(one, k, sigma))(keys)
    if name == "sphere":
        q, qdot = one
        np.testing.assert_allclose(np.linalg.norm(g_seen, axis=-1), 1.0, atol=1e-14)
        np.testing.assert_allclose(np.einsum("ni,ni->n", g_seen, xi_seen), 0.0, atol=1e-14)
        step = np.asarray(g_seen - q)
        assert abs(np.abs(step @ q).max()) < 1e-3  # a tangent step, to second order
        spread = np.sqrt(np.mean(np.sum(step**2, -1)) / 2)  # two tangent coordinates
    else:
        group = system.group
        R = g_seen[1] if name == "aerial" else g_seen
        np.testing.assert_allclose(np.swapaxes(R, -1, -2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-14)
        steps = np.asarray(group.log(group.between(jax.tree_util.tree_map(lambda a: a[None], one[0]), g_seen)))
        spread = np.sqrt(np.mean(steps**2))
        np.testing.assert_allclose(steps.mean(0), 0.0, atol=5 * sigma / np.sqrt(n))
    np.testing.assert_allclose(spread, sigma, rtol=0.03)
    v_spread = np.std(np.asarray(xi_seen) - np.asarray(one[1]))
    np.testing.assert_allclose(v_spread, sigma, rtol=0.05)


def test_cells_that_differ_only_in_their_sizes_share_one_compiled_rollout():
    """The hold period and the noise and saturation levels are traced, and a mismatch or a
    disturbance lives in the draws: one compilation serves these cells, and the sizes still act
    (each cell's errors differ; the tighter clip clips every sample)."""
    from homtrack.study import systems as S

    system = V.GroupSystem()
    settings = V.Settings(t_final=0.4, dt=1e-2, chunk=8)
    state = system.sample(jax.random.key(11), 8, 3.0)
    cells = [V.Perturbations(control_rate=50.0, noise=0.01, saturation=0.5),
             V.Perturbations(control_rate=25.0, noise=0.03, saturation=0.05),
             V.Perturbations(control_rate=25.0, noise=0.03, saturation=0.05, mismatch=0.3, disturbance=0.1)]
    before = S._group_run._cache_size()
    runs = [system.run("homtrack", settings, state, perturbations=p, draws=p.draws(jax.random.key(12), 8, system))
            for p in cells]
    assert S._group_run._cache_size() == before + 1
    for a, b in zip(runs, runs[1:]):
        assert np.all(np.abs(a["final_error"] - b["final_error"]) > 1e-9)
    # the fraction of samples clipped (a held step does not count): all at 0.05, not all at 0.5
    clipped = [r["saturation_duty"] * hold for r, hold in zip(runs, (2, 4))]
    assert np.all(clipped[1] == 1.0) and clipped[0].min() < 0.5
    # a delay line of another length, or noise switched off, is another program
    system.run("homtrack", settings, state, perturbations=V.Perturbations(control_rate=25.0, delay=0.04))
    assert S._group_run._cache_size() == before + 2


def test_mismatch_draws_are_rigid_bodies_in_the_stated_range():
    system = V.GroupSystem(aerial=True)
    p = V.Perturbations(mismatch=0.5)
    raw = np.asarray(jax.random.uniform(jax.random.key(9), (4000, 4), minval=0.5, maxval=1.5))
    assert (~system.valid_model(raw)).mean() > 0.01  # the range holds invalid bodies: redrawing matters
    scales = p.model_scales(jax.random.key(9), 4000, 4, system.valid_model)
    assert scales.min() >= 0.5 and scales.max() <= 1.5 and system.valid_model(scales).all()
    J = np.asarray(system.J) * scales[:, 1:]
    assert (J.sum(-1, keepdims=True) - 2 * J > 0).all()
    # uniform conditioned on a rigid body: valid first draws are kept, only the others redrawn
    ok = system.valid_model(raw)
    np.testing.assert_array_equal(scales[ok], raw[ok])
    assert not np.any(np.all(scales[~ok] == raw[~ok], axis=-1))
    np.testing.assert_allclose(scales[:, 0].mean(), 1.0, atol=0.02)  # the mass is unconstrained: still uniform
    assert p.draws(jax.random.key(9), 4000, system)["model"].shape == (4000, 4)


@pytest.mark.slow
def test_a_replay_reruns_the_studys_perturbed_rollouts(tmp_path):
    """The replay file carries the perturbations and the saved states' own draws (noise keys,
    the mismatched plant), so it reproduces the study's rollouts exactly."""
    p = V.Perturbations(control_rate=50.0, mismatch=0.2, noise=0.01)
    settings = V.Settings(t_final=2.0, dt=1e-2, chunk=16)
    V.study("so3", controllers=("homtrack",), speeds=(1.0,), num=16, seed=3, settings=settings, progress=False,
            perturbations=p, out=str(tmp_path), keep_worst=4)
    system = V.GroupSystem()
    # the study's states and draws: shard 0 of its plan
    state, draws = V.Plan("so3", ("homtrack",), (1.0,), 16, 3, settings, p).shard_inputs(0, 0)
    full = V.run_cell(system, "homtrack", settings, state, progress=False, perturbations=p, draws=draws)
    plain = V.run_cell(system, "homtrack", settings, state, progress=False, perturbations=p)  # nominal draws
    import json
    saved = json.loads((tmp_path / "replay_homtrack_v1.json").read_text())
    again = V.replay(str(tmp_path / "replay_homtrack_v1.json"))["homtrack"]
    idx = saved["indices"]
    np.testing.assert_allclose(again["final_error"], full["final_error"][idx], rtol=1e-12)
    assert np.all(np.abs(full["final_error"][idx] - plain["final_error"][idx]) > 1e-6)


@pytest.mark.slow
def test_every_controller_of_a_cell_runs_under_the_same_draws():
    """Each controller's cell is what that controller does under the plan's draws for the cell's
    speed (the same draws for every controller), and not what it does under other draws."""
    p = V.Perturbations(disturbance=0.05, control_rate=50.0, mismatch=0.1, noise=0.01)
    settings = V.Settings(t_final=2.0, dt=1e-2, chunk=16)
    result = V.study("so3", controllers=("homtrack", "lee"), speeds=(1.0, 2.0), num=16, seed=4,
                     settings=settings, progress=False, perturbations=p)
    cells = result["cells"]
    system = V.GroupSystem()
    state, draws = V.Plan("so3", ("homtrack", "lee"), (1.0, 2.0), 16, 4, settings, p).shard_inputs(1, 0)
    for c in ("homtrack", "lee"):
        mine = V.summarise(V.run_cell(system, c, settings, state, progress=False, perturbations=p, draws=draws), settings)
        other = V.summarise(V.run_cell(system, c, settings, state, progress=False, perturbations=p), settings)
        assert mine["ultimate_error"] == cells[f"{c}@2"]["ultimate_error"] != other["ultimate_error"], c
    assert cells["homtrack@1"]["draws_fingerprint"] != cells["homtrack@2"]["draws_fingerprint"]
    assert result["perturbations"]["control_rate"] == 50.0


def test_bad_perturbations_are_refused_naming_the_argument():
    with pytest.raises(ValueError, match="control_rate must be finite and > 0"):
        V.Perturbations(control_rate=-1.0)
    with pytest.raises(ValueError, match="saturation must be finite"):
        V.Perturbations(saturation=float("nan"))
    with pytest.raises(ValueError, match="disturbance must be finite and >= 0"):
        V.Perturbations(disturbance=-0.1)
    with pytest.raises(ValueError, match="dt must divide the control period"):
        V.study("sphere", num=4, settings=V.Settings(t_final=1.0, dt=4e-3), progress=False,
                perturbations=V.Perturbations(control_rate=100.0))
    with pytest.raises(ValueError, match="delay must be a whole number of the control period"):
        V.study("so3", num=4, settings=V.Settings(t_final=1.0, dt=1e-3), progress=False,
                perturbations=V.Perturbations(control_rate=100.0, delay=0.015))
    with pytest.raises(ValueError, match="mismatch must be in"):
        V.Perturbations(mismatch=1.0)
    with pytest.raises(ValueError, match="noise must be finite and >= 0"):
        V.Perturbations(noise=-0.01)
    with pytest.raises(ValueError, match=r"draws\['model'\] must have shape"):
        system = V.GroupSystem()
        system.run("homtrack", V.Settings(t_final=1.0), system.sample(jax.random.key(0), 4, 1.0),
                   draws={"model": np.ones((4, 2))})
    with pytest.raises(ValueError, match="settle_tol must be finite and > 0"):
        V.Settings(settle_tol=0.0)


@pytest.mark.slow
def test_verify_runs_a_user_defined_space_and_sweeps_a_perturbation(tmp_path):
    import json

    from homtrack.cli import main

    out = tmp_path / "pendulum"
    assert main(["verify", "--system", "general:spherical_pendulum", "--n", "8", "--speeds", "1", "--t-final", "12",
                 "--dt", "0.02", "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["cells"]["homtrack@1"]["counts"]["converged"] == 8 and report["system"] == "general:spherical_pendulum"
    swept = tmp_path / "noise"
    rc = main(["verify", "--system", "so3", "--n", "8", "--speeds", "1", "--t-final", "4", "--controllers", "homtrack",
               "--control-rate", "50", "--noise", "0.001,0.01", "--out", str(swept)])
    sweep = json.loads((swept / "sweep_noise.json").read_text())
    medians = [u["median"] for u in sweep["ultimate_error"]["homtrack@1"]]
    assert rc in (0, 1) and medians[1] > 3 * medians[0], medians  # the bound grows with the noise
    assert (swept / "sweep_so3_noise.png").stat().st_size > 1000
    assert main(["verify", "--system", "so3", "--delay", "0.1,0.2", "--noise", "0.1,0.2", "--out", str(swept)]) == 2


@pytest.mark.parametrize("flags", [["--delay", "0.01,-0.01"], ["--control-rate", "100,300", "--dt", "1e-3"],
                                   ["--mismatch", "0.1,1.5"]], ids=["delay", "control_rate", "mismatch"])
def test_a_sweeps_bad_later_value_is_refused_before_any_study_runs(tmp_path, capsys, flags):
    from homtrack.cli import main

    out = tmp_path / "sweep"
    assert main(["verify", "--system", "so3", "--n", "4", "--speeds", "1", "--t-final", "1",
                 "--controllers", "homtrack", "--out", str(out), *flags]) == 2
    err = capsys.readouterr().err
    assert "(value 2 of the sweep)" in err, err
    assert not out.exists()  # the first value's study did not run, so nothing was written


@pytest.mark.slow
@pytest.mark.parametrize("flags", [["--control-rate", "100"], ["--mismatch", "0.1"]], ids=["held", "mismatched"])
def test_a_replay_of_a_perturbed_study_is_judged_by_the_studys_own_criterion(tmp_path, capsys, flags):
    # A held or mismatched loop settles but never converges to --tol: the study passes on its
    # settled fraction, and the replay of its worst states must pass on the same criterion.
    import json

    from homtrack.cli import main

    out = tmp_path / "study"
    common = ["--system", "so3", "--speeds", "1", "--t-final", "6", "--controllers", "homtrack"]
    assert main(["verify", *common, "--n", "8", "--out", str(out), *flags]) == 0
    report = json.loads((out / "report.json").read_text())
    cell = report["cells"]["homtrack@1"]
    assert cell["fraction_settled"] == 1.0 and cell["fraction_converged"] < 1.0
    capsys.readouterr()
    assert main(["verify", "--replay", str(out / "replay_homtrack_v1.json")]) == 0
    printed = capsys.readouterr().out
    assert "judged settled within settle_tol = 0.02" in printed and "not_converged" in printed
