"""The command line and the example scripts run, and produce what they claim.

The demos and examples run in this process (``homtrack.cli.main``, ``runpy``), so that they share
its imports and whatever it has compiled (about half the file's time with a process each). The
installed entry point and an argument error run in a process of their own."""

import json
import os
import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "MPLBACKEND": "Agg"}


def _run(*args, cwd=ROOT):
    return subprocess.run([sys.executable, *args], cwd=cwd, env=ENV, capture_output=True, text=True, timeout=600)


@pytest.fixture(autouse=True, scope="module")
def _headless_figures():
    import matplotlib

    matplotlib.use("Agg")


@pytest.fixture
def demo(capsys):
    """``homtrack demo ...`` in this process: ``demo(*argv) -> (exit code, stdout)``."""
    from homtrack.cli import main

    def run(*argv):
        code = main(list(argv))
        return code, capsys.readouterr().out

    return run


def test_the_console_command_runs():
    # The installed entry point, in a process of its own; the parser's pages are checked in-process.
    res = subprocess.run([str(Path(sys.executable).with_name("homtrack")), "--version"], env=ENV,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("homtrack ")


@pytest.mark.parametrize("argv", [["--help"], ["demo", "--help"], ["demo", "sphere", "--help"], ["demo", "aerial", "--help"],
                                  ["demo", "satellite", "--help"], ["demo", "quadrotor", "--help"], ["demo", "general", "--help"],
                                  ["demo", "waypoints", "--help"], ["verify", "--help"], ["sweep", "--help"], ["--version"]])
def test_every_subcommand_has_help(argv, capsys):
    from homtrack.cli import main

    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 0
    assert "homtrack" in capsys.readouterr().out


@pytest.mark.slow
def test_sphere_demo_small_run_writes_figures_and_summary(tmp_path, demo):
    code, out = demo("demo", "sphere", "--n", "24", "--t-final", "16", "--save-every", "100",
                     "--out", str(tmp_path))
    assert code == 0, out
    assert "converged" in out and "24/24 = 100.0%" in out
    for name in ("sphere_snapshots.png", "sphere_error.png", "sphere_effort.png"):
        png = tmp_path / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    summary = json.loads((tmp_path / "sphere_summary.json").read_text())
    assert summary["fraction_converged"] == 1.0
    assert summary["worst_final_position_error"] < 1e-6


@pytest.mark.slow
def test_aerial_demo_small_run_writes_figures_and_summary(tmp_path, demo):
    code, out = demo("demo", "aerial", "--n", "12", "--t-final", "14", "--dt", "2e-3",
                     "--save-every", "50", "--out", str(tmp_path))
    assert code == 0, out
    assert "12/12 = 100.0%" in out
    for name in ("aerial_errors.png", "aerial_trajectories.png"):
        assert (tmp_path / name).stat().st_size > 20_000
    summary = json.loads((tmp_path / "aerial_summary.json").read_text())
    assert summary["worst_final_log_error"] < 1e-6 and summary["worst_final_xi_error"] < 1e-6


@pytest.mark.slow
# Headless, MuJoCo's GLFW probe warns (no DISPLAY) before the demo picks a renderer it can use.
@pytest.mark.filterwarnings("ignore::glfw.GLFWError")
def test_mujoco_demo_small_run_writes_figures_and_summary(tmp_path, demo):
    # One model: tests/test_mujoco.py covers convergence on each; here the demo's own work.
    code, out = demo("demo", "mujoco", "--n", "1", "--batch", "8", "--t-final", "8",
                     "--models", "double_pendulum", "--out", str(tmp_path))
    assert code == 0, out
    assert "converged with the callback: 1/1" in out
    for name in ("mujoco_errors.png", "mujoco_hold_residual.png", "mujoco_double_pendulum_frames.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    summary = json.loads((tmp_path / "mujoco_summary.json").read_text())
    # The held controller's residual (the worst |log e| over the last 2 s of 8 held double
    # pendulums, mujoco.batch) at 250, 500 and 1000 Hz: first order in the period.
    residual = list(summary["hold_residual"].values())
    assert np.allclose(np.array(residual[:-1]) / np.array(residual[1:]), 2.0, rtol=0.1), residual
    assert summary["models"]["double_pendulum"]["frames"] in ("MuJoCo renderer",
                                                     "matplotlib body frames (MuJoCo rendering unavailable)")
    # the arm on its servos, implicitfast: first order in the step
    assert summary["arm"]["worst_error_last_2s_rad"] < 5e-4
    assert (tmp_path / "mujoco_arm7_frames.png").stat().st_size > 10_000
    # then both shipped quadrotors, flown home from 8 random attitudes (one near upside down)
    for name in ("x2", "crazyflie"):
        q = summary["quadrotors"][name]
        assert q["converged"] == 8 and q["worst_final_position_error_m"] < 0.02, q
        assert (tmp_path / f"mujoco_{name}_frames.png").stat().st_size > 10_000
    assert summary["quadrotors"]["x2"]["yaw_commandable"] is False
    assert (tmp_path / "mujoco_quadrotors.png").stat().st_size > 10_000


@pytest.mark.slow
def test_waypoints_demo_tracks_both_splines_and_writes_figures(tmp_path, demo):
    code, out = demo("demo", "waypoints", "--n", "8", "--t-final", "40", "--save-every", "100",
                     "--out", str(tmp_path))
    assert code == 0, out
    assert "8/8 = 100.0%" in out
    for name in ("waypoints_antenna.png", "waypoints_antenna_errors.png", "waypoints_aerial.png",
                 "waypoints_aerial_errors.png"):
        assert (tmp_path / name).stat().st_size > 20_000
    summary = json.loads((tmp_path / "waypoints_summary.json").read_text())
    assert summary["worst_final_bearing_error"] < 1e-6 and summary["worst_final_aerial_log_error"] < 1e-6


@pytest.mark.slow
def test_quadrotor_demo_small_run_recovers_from_upside_down_and_writes_figures(tmp_path, demo):
    code, out = demo("demo", "quadrotor", "--n", "8", "--t-final", "8", "--save-every", "10",
                     "--out", str(tmp_path))
    assert code == 0, out
    summary = json.loads((tmp_path / "quadrotor_summary.json").read_text())
    assert summary["upside_down"] >= 1
    hover = summary["cases"]["hover/homtrack"]
    assert hover["fraction_recovered"] == 1.0 and hover["fraction_recovered_upside_down"] == 1.0
    assert summary["cases"]["loop/homtrack"]["min_b3_z_along_the_flights"] < -0.9  # the loop does flip them
    for name in ("quadrotor_flights.png", "quadrotor_thrust_direction_error.png"):
        assert (tmp_path / name).stat().st_size > 20_000


@pytest.mark.slow
def test_satellite_demo_small_run_writes_gif_and_figures(tmp_path, demo):
    code, out = demo("demo", "satellite", "--n", "8", "--t-final", "16", "--dt", "2e-3",
                     "--save-every", "40", "--gif-frames", "8", "--out", str(tmp_path))
    assert code == 0, out
    assert "spin 0 (the paper's case): converged 8/8 = 100.0%" in out
    assert "with Remark 1 cancellation: converged 8/8 = 100.0%" in out
    gif = (tmp_path / "satellite.gif").read_bytes()
    assert gif[:6] == b"GIF89a" and len(gif) > 20_000
    for name in ("satellite_snapshots.png", "satellite_error.png", "satellite_spin.png"):
        assert (tmp_path / name).stat().st_size > 20_000
    summary = json.loads((tmp_path / "satellite_summary.json").read_text())
    without = [c for label, c in summary["cases"].items() if "without" in label][0]
    assert without["worst_final_bearing_error"] > 1e-3


def test_cli_reports_bad_arguments_without_a_traceback(tmp_path):
    res = _run("-m", "homtrack.cli", "demo", "sphere", "--n", "4", "--dt", "-1", "--out", str(tmp_path))
    assert res.returncode == 2
    assert "dt must be finite and > 0" in res.stderr and "Traceback" not in res.stderr


@pytest.mark.slow
@pytest.mark.parametrize("script, expect", [
    ("quickstart.py", "100% of 200 rollouts within 1e-6"),
    ("your_own_loop.py", "|q - q_d| after 12 s"),
    ("define_a_space.py", "|q - q_d| at t = 10 s"),
])
def test_examples_run(script, expect, capsys, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)  # a script's own working directory, as a user's
    runpy.run_path(str(ROOT / "examples" / script), run_name="__main__")
    out = capsys.readouterr().out
    assert expect in out
    if script == "your_own_loop.py":
        # First-order plant integration at dt = 2e-3 leaves an O(dt) error (measured 2.1e-4, at
        # t_final against q_d(t_final)); streamed samples give the same trajectory.
        assert float(out.strip().split()[-1]) < 1e-3
        same = out.split("same trajectory as streamed: ")[1].split()[0]
        assert float(same) < 1e-12
    if script == "define_a_space.py":
        assert float(out.strip().split()[-1]) < 1e-6
