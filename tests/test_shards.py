"""Sharded studies: the report does not depend on where the shards ran (in-process, a Dask
cluster of two worker processes reached by its address, two CPU devices; ``local:K`` starts a
cluster of its own), survives a killed worker and a killed study (resumed from its checkpoint,
recomputing only the unfinished shards), refuses a checkpoint of another study, and the gain
sweep applies the gains it reports."""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import distributed
import jax
import numpy as np
import pytest

from homtrack import study as V
from homtrack.cli import main
from homtrack.study.shards import Checkpoint, Plan

# Small shards with long horizons, so that a study is still running when a test kills part of it.
SETTINGS = V.Settings(t_final=20.0, dt=2e-3)


def _metrics(folder) -> dict[str, np.ndarray]:
    with np.load(Path(folder) / "metrics.npz") as z:
        return {k: z[k] for k in z.files}


def _assert_same_study(a, b):
    """Reports equal but for where they ran and were written, and every state's metrics bitwise equal."""
    ra, rb = (json.loads((Path(f) / "report.json").read_text()) for f in (a, b))
    for r in (ra, rb):
        r.pop("shards", None)
        r["figures"] = {k: Path(v).name for k, v in r["figures"].items()}
    assert ra == rb
    ma, mb = _metrics(a), _metrics(b)
    assert ma.keys() == mb.keys() and ma
    for k in ma:
        np.testing.assert_array_equal(ma[k], mb[k], err_msg=k)


def test_a_workers_environment_carries_this_processs_optimisation_level():
    # The Dask test's workers inherit the level from this process's environment anyway; this
    # checks worker_env itself, which a remote worker gets: the level set by jax.config, not env.
    level = "jax_disable_most_optimizations"
    before = jax.config.read(level)
    try:
        for low in (True, False):
            jax.config.update(level, low)
            assert V.shards.worker_env()["JAX_DISABLE_MOST_OPTIMIZATIONS"] == ("1" if low else "0")
    finally:
        jax.config.update(level, before)


def test_a_workers_xla_flags_are_all_flags_that_xla_reads():
    # XLA stops parsing XLA_FLAGS at the first token without "--" and ignores the rest silently.
    tokens = V.shards.worker_env()["XLA_FLAGS"].split()
    assert tokens and all(t.startswith("--") and "=" in t for t in tokens), tokens


def test_a_flag_this_xla_refuses_is_dropped_with_a_warning_not_fatal():
    # --xla_cpu_use_fusion_emitters was removed from XLA: jaxlib 0.12 aborts a process that sets it.
    from homtrack.core.xla import accepted_flags

    good, gone = "--xla_cpu_multi_thread_eigen=false", "--xla_cpu_use_fusion_emitters=false"
    with pytest.warns(UserWarning, match=r"refuses the flag --xla_cpu_use_fusion_emitters=false"):
        assert accepted_flags((gone, good)) == (good,)
    assert accepted_flags((good,)) == (good,)
    with pytest.raises(ValueError, match=r"--name=value"):
        accepted_flags(("xla_cpu_multi_thread_eigen=false",))
    # what the probe saw: the refused flag does abort a process
    env = {**os.environ, "XLA_FLAGS": gone}
    proc = subprocess.run([sys.executable, "-c", "import jax; jax.devices()"], env=env, capture_output=True, text=True)
    assert proc.returncode != 0 and "Unknown flag in XLA_FLAGS" in proc.stderr


def test_a_states_draws_depend_on_seed_speed_and_index_only():
    small = Plan("so3", ("homtrack",), (1.0, 3.0), 100, seed=5, shard_size=64)
    large = Plan("so3", ("homtrack",), (1.0, 3.0), 300, seed=5, shard_size=64)
    for si in (0, 1):
        for s in (0, 1):
            a, b = small.shard_inputs(si, s), large.shard_inputs(si, s)
            m = small.shard_len(s)
            for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
                np.testing.assert_array_equal(np.asarray(x), np.asarray(y)[:m])
    # different shards, speeds and seeds draw different states; the attitudes are rotations
    R = [np.asarray(large.shard_inputs(si, s)[0][0]) for si, s in ((0, 0), (0, 1), (1, 0))]
    R.append(np.asarray(Plan("so3", ("homtrack",), (1.0,), 64, seed=6, shard_size=64).shard_inputs(0, 0)[0][0]))
    assert all(np.abs(R[i] - R[j]).max() > 0.1 for i in range(4) for j in range(i))
    np.testing.assert_allclose(np.einsum("nji,njk->nik", R[0], R[0]), np.broadcast_to(np.eye(3), R[0].shape), atol=1e-12)
    # the last shard keeps the first states of its full draw; the plan validates what it is given
    assert small.shard_len(1) == 36 and large.shards_per_speed == 5
    with pytest.raises(ValueError, match="shard_size must be a multiple of settings.chunk"):
        Plan("sphere", ("homtrack",), (1.0,), 100, shard_size=1500)
    with pytest.raises(ValueError, match="controllers must be among"):
        Plan("sphere", ("pid",), (1.0,), 100)
    assert Plan("sphere", ("homtrack",), (1.0,), 100, shard_size=64).settings.chunk == 64


def test_a_checkpoint_of_another_study_is_refused_naming_what_changed(tmp_path):
    plan = Plan("sphere", ("homtrack",), (1.0,), 128, seed=0, settings=SETTINGS, shard_size=64)
    Checkpoint(tmp_path, plan)
    Checkpoint(tmp_path, plan)  # the same study: accepted
    other = Plan("sphere", ("homtrack",), (1.0,), 128, seed=1, settings=SETTINGS, shard_size=32)
    with pytest.raises(ValueError, match=r"different study.*seed: 0 -> 1.*shard_size: 64 -> 32"):
        Checkpoint(tmp_path, other)
    rc = main(["verify", "--system", "sphere", "--controllers", "homtrack", "--n", "128", "--shard-size", "64",
               "--t-final", "20", "--dt", "2e-3", "--speeds", "1", "--seed", "3", "--checkpoint", str(tmp_path),
               "--out", str(tmp_path / "out")])
    assert rc == 2  # refused before anything ran
    assert not (tmp_path / "out" / "report.json").exists()


def _shard_files(folder: Path) -> int:
    return len(list(folder.glob("shard_*_*.npz")))


@pytest.mark.slow
@pytest.mark.optimized
def test_a_study_killed_outright_resumes_from_its_checkpoint_recomputing_only_the_rest(tmp_path):
    args = ["verify", "--system", "sphere", "--controllers", "homtrack", "--n", "1024", "--shard-size", "64",
            "--speeds", "1", "--t-final", "20", "--dt", "2e-3", "--seed", "7"]
    ck = tmp_path / "ck"
    proc = subprocess.Popen([sys.executable, "-m", "homtrack.cli", *args, "--checkpoint", str(ck), "--out",
                             str(tmp_path / "killed")], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while _shard_files(ck) < 2 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = _shard_files(ck)
    assert 2 <= done < 16, f"the study was not killed mid-way: {done} of 16 shards finished"
    assert main([*args, "--checkpoint", str(ck), "--out", str(tmp_path / "resumed")]) == 0
    report = json.loads((tmp_path / "resumed" / "report.json").read_text())
    assert report["shards"] == {"total": 16, "computed": 16 - done, "from_checkpoint": done, "placement": {}}
    assert main([*args, "--out", str(tmp_path / "whole")]) == 0
    _assert_same_study(tmp_path / "resumed", tmp_path / "whole")
    # a third run finds every shard in the checkpoint and computes nothing
    assert main([*args, "--checkpoint", str(ck), "--out", str(tmp_path / "again")]) == 0
    assert json.loads((tmp_path / "again" / "report.json").read_text())["shards"]["computed"] == 0


def test_dask_local_k_starts_its_own_cluster_of_k_single_threaded_workers_at_this_processs_flags():
    # What `--dask local:K` adds to a running scheduler's path (the next test runs the study on
    # one by its address): the cluster it starts, marked owned, so that the run closes it after
    # its shards, as it closes the client of an address.
    with pytest.raises(ValueError, match="K >= 1 worker processes"):
        V.shards.dask_client("local:0")
    client, owned = V.shards.dask_client("local:2")
    try:
        assert owned
        workers = client.scheduler_info()["workers"].values()
        assert len(workers) == 2 and {w["nthreads"] for w in workers} == {1}
        env = V.shards.worker_env()
        for name in ("XLA_FLAGS", "JAX_DISABLE_MOST_OPTIMIZATIONS"):
            assert set(client.run(lambda k=name: os.environ[k]).values()) == {env[name]}, name
    finally:
        cluster = client.cluster
        client.close()
        cluster.close()
    assert cluster.status.name == "closed"


@pytest.mark.slow
@pytest.mark.optimized
def test_the_report_is_the_same_on_a_dask_cluster_even_when_a_worker_is_killed(tmp_path):
    # One controller (the killed study's: its program serves the run here), two speeds: 12 shards.
    # Every program a worker compiles, and the nanny's new worker compiles again, costs the suite
    # more than the shards' arithmetic does.
    args = ["verify", "--system", "sphere", "--controllers", "homtrack", "--n", "384", "--shard-size", "64",
            "--speeds", "1,4", "--t-final", "20", "--dt", "2e-3", "--seed", "2"]
    assert main([*args, "--out", str(tmp_path / "here")]) == 0

    # A running scheduler, reached by its address (--dask tcp://...): the study there is this
    # process's; then again, with one of its worker processes killed while the study runs, and
    # Dask reschedules that worker's shards.
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                       env=V.shards.worker_env(), silence_logs=40)
    client = distributed.Client(cluster)
    try:
        # XLA's Eigen kernels on one thread per worker, set before the worker imported JAX, after
        # this process's flags
        flags = V.shards.worker_env()["XLA_FLAGS"]
        assert flags.endswith("--xla_cpu_multi_thread_eigen=false")
        assert flags.startswith(os.environ.get("XLA_FLAGS", "").strip())
        assert set(client.run(lambda: os.environ["XLA_FLAGS"]).values()) == {flags}
        # and at this process's optimisation level (an `optimized` test: XLA's default)
        level = jax.config.read("jax_disable_most_optimizations")
        assert set(client.run(lambda: jax.config.read("jax_disable_most_optimizations")).values()) == {level}
        assert main([*args, "--dask", cluster.scheduler_address, "--out", str(tmp_path / "there")]) == 0
        _assert_same_study(tmp_path / "here", tmp_path / "there")

        victim = sorted(client.run(os.getpid).values())[0]
        ck = tmp_path / "ck"
        seen = {}

        def kill_when_running():
            while _shard_files(ck) < 1:
                time.sleep(0.005)
            seen["done_at_kill"] = _shard_files(ck)
            os.kill(victim, signal.SIGKILL)

        killer = threading.Thread(target=kill_when_running, daemon=True)
        killer.start()
        assert main([*args, "--dask", cluster.scheduler_address, "--checkpoint", str(ck),
                     "--out", str(tmp_path / "killed")]) == 0
        killer.join(5)
        assert 1 <= seen["done_at_kill"] < 12, seen
        assert victim not in client.run(os.getpid).values()  # the nanny started a new worker process
        _assert_same_study(tmp_path / "here", tmp_path / "killed")
    finally:
        client.close()
        cluster.close()


@pytest.mark.slow
def test_the_report_is_the_same_on_two_cpu_devices(tmp_path):
    args = ["verify", "--system", "so3", "--controllers", "homtrack", "--n", "256", "--shard-size", "64",
            "--speeds", "1", "--t-final", "12", "--seed", "4"]
    # Bit-identical reports need both processes to compile alike, at one optimisation level: the
    # `optimized` tests before this one left programs compiled at XLA's default level (conftest).
    jax.clear_caches()
    assert main([*args, "--out", str(tmp_path / "here")]) == 0
    # This process's XLA flags as well: the report is bit-identical only where both compile alike.
    env = {**os.environ, "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2"}
    code = ("import jax, sys; assert len(jax.devices()) == 2, jax.devices(); from homtrack.cli import main; "
            f"sys.exit(main({[*args, '--devices', 'all', '--out', str(tmp_path / 'two')]!r}))")
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    _assert_same_study(tmp_path / "here", tmp_path / "two")
    placed = json.loads((tmp_path / "two" / "report.json").read_text())["shards"]["placement"]
    assert sorted(placed) == ["cpu:0", "cpu:1"] and all(n > 0 for n in placed.values()), placed


@pytest.mark.slow
@pytest.mark.optimized
def test_homtrack_sweep_writes_its_table_and_heatmaps_and_applies_the_gains(tmp_path):
    from homtrack.study import systems as S

    kp, kd = (8.0, 32.0), (4.0, 8.0)
    before = S._sphere_run._cache_size()
    rc = main(["sweep", "--system", "sphere", "--kp", "8,32", "--kd", "4,8", "--controllers", "homtrack,lee",
               "--n", "64", "--t-final", "20", "--dt", "2e-3", "--shard-size", "64", "--out", str(tmp_path)])
    assert rc == 0
    # the gains are traced: one compiled rollout per controller serves the four grid points (the
    # settings and shard size are the killed study's: where it ran first, its program serves)
    assert S._sphere_run._cache_size() <= before + 2
    result = json.loads((tmp_path / "sweep.json").read_text())
    assert (tmp_path / "sweep_sphere.png").stat().st_size > 20_000
    table = (tmp_path / "sweep.md").read_text()
    assert "## homtrack@1: % converged / median time to converge (s)" in table and "| 32 | 100.0% / " in table
    for key in ("homtrack@1", "lee@1"):
        assert np.shape(result["cells"][key]["fraction_converged"]) == (2, 2)
        assert np.all(np.asarray(result["cells"][key]["fraction_converged"]) == 1.0)
    # Each grid point runs its own gains: the measured decay rate is the slowest root of
    # m s^2 + kd s + kp (m = 1) there, and the fastest point converges before the slowest.
    rate = np.asarray(result["cells"]["homtrack@1"]["decay_rate_median"])
    for i, a in enumerate(kp):
        for j, b in enumerate(kd):
            predicted = -np.max(np.roots([1.0, b, a]).real)
            assert abs(rate[i, j] - predicted) < 0.15 * predicted, (a, b, rate[i, j], predicted)
    t = np.asarray(result["cells"]["homtrack@1"]["median_time_to_converge"])
    assert t[1, 1] < t[0, 1]  # kp 32, kd 8 (rate 4) before kp 8, kd 8 (rate 1.17)


@pytest.mark.parametrize("name", ["so3", "aerial"])
def test_a_group_systems_gains_are_traced_factors_and_a_gain_sweep_compiles_once(name):
    """Every controller's torque is linear in ``K, Kx`` and in ``D, Dx``, which is what lets the
    rollouts trace the gains as two factors: the unit-gain system's torque times the factors is
    the system's own, at random states and references; two grid points then share one program,
    and their rollouts differ."""
    from homtrack.study import systems as S

    system = V.SYSTEMS[name]().with_gains(3.0, 2.5)
    unit, kp, kd = system.unit_gains()
    assert abs(kp - 1.0) > 0.1 and abs(kd - 1.0) > 0.1  # factors that are not 1, so each one is tested
    assert V.SYSTEMS[name]().with_gains(0.5, 3.0).unit_gains()[0] == unit
    (g, xi), (g_d, xi_d) = system.sample(jax.random.key(5), 4, 2.0), system.sample(jax.random.key(6), 4, 1.0)
    xi_d_dot = jax.random.normal(jax.random.key(7), xi.shape)
    for c in system.controllers:
        own, scaled = system._torque(c), unit._torque(c, kp, kd)
        for i in range(4):
            at = lambda tree: jax.tree_util.tree_map(lambda a: a[i], tree)  # noqa: E731
            ref = (at(g_d), xi_d[i], xi_d_dot[i])
            np.testing.assert_allclose(scaled(at(g), xi[i], ref), own(at(g), xi[i], ref), rtol=1e-10, atol=1e-10)
    settings = V.Settings(t_final=0.3, dt=1e-2, chunk=4)
    before = S._group_run._cache_size()
    a = system.run("homtrack", settings, (g, xi))
    b = V.SYSTEMS[name]().with_gains(0.5, 3.0).run("homtrack", settings, (g, xi))
    assert S._group_run._cache_size() == before + 1
    assert np.all(np.abs(a["final_error"] - b["final_error"]) > 1e-6)


def test_gain_factors_keep_every_so3_baseline_on_the_papers_linearisation():
    system = V.SYSTEMS["so3"]().with_gains(2.0, 1.5)
    np.testing.assert_allclose(system.K, 2.0 * np.asarray(V.SYSTEMS["so3"]().K))
    paper = system.controller_eigenvalues("homtrack")
    J, K, D = np.diag(system.J), np.diag(system.K), np.diag(system.D)
    H = np.trace(K) * np.eye(3) - K
    A = np.block([[np.zeros((3, 3)), np.eye(3)], [-np.linalg.solve(J, H), -np.linalg.solve(J, D)]])
    expected = np.linalg.eigvals(A)
    np.testing.assert_allclose(np.sort_complex(paper), np.sort_complex(expected), atol=1e-9)
    for c in ("lee", "maithripala", "euler_angles"):
        np.testing.assert_allclose(np.sort_complex(system.controller_eigenvalues(c)), np.sort_complex(paper), atol=1e-9)
    # Another grid point: each controller's compiled linearisation serves it, with its own gains.
    from homtrack.study import systems as S

    before = S._closed_loop_jacobian._cache_size()
    other = V.SYSTEMS["so3"]().with_gains(0.7, 2.2)
    K2, D2 = np.diag(other.K), np.diag(other.D)
    A2 = np.block([[np.zeros((3, 3)), np.eye(3)],
                   [-np.linalg.solve(J, np.trace(K2) * np.eye(3) - K2), -np.linalg.solve(J, D2)]])
    for c in ("homtrack", "lee", "maithripala", "euler_angles"):
        np.testing.assert_allclose(np.sort_complex(other.controller_eigenvalues(c)),
                                   np.sort_complex(np.linalg.eigvals(A2)), atol=1e-9)
    assert S._closed_loop_jacobian._cache_size() == before
    with pytest.raises(ValueError, match="kp must be finite and > 0"):
        V.SYSTEMS["sphere"]().with_gains(-1.0, 2.0)
    with pytest.raises(ValueError, match="not swept here"):
        V.SYSTEMS["general:stiefel"]().with_gains(1.0, 1.0)
