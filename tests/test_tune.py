"""homtrack tune: the fastest bandwidth under a torque limit, by bisection over the study, checked
on fresh states; bad requests refused naming the argument."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from homtrack.study.tune import holding_torque, tune


@pytest.mark.slow
def test_tune_finds_the_top_of_the_feasible_bandwidths_and_the_fresh_states_meet_the_request(tmp_path):
    r = tune("so3", torque_limit=0.3, settled=0.99, duty=0.2, num=128, steps=4, out=str(tmp_path))
    pts = r["points"]
    s = np.array([p["bandwidth"] for p in pts])
    meets = np.array([p["meets"] for p in pts])
    best = r["bandwidth"]
    # every bandwidth at or below the chosen one meets the request, the next one above misses
    assert meets[s <= best].all() and not meets[s > best][0]
    # the request is what "meets" says, from each point's own numbers
    for p in pts:
        assert p["meets"] == (p["fraction_settled"] >= 0.99 and p["saturation_duty"] <= 0.2)
    # checked on states the search did not use: they meet it too
    assert r["request"]["check_seed"] != r["request"]["seed"] and r["met"]
    assert r["check"]["saturation_duty"] <= 0.2 and r["check"]["fraction_settled"] >= 0.99
    # a faster loop saturates more (the search's premise), and the linear regime's decay rate is predicted
    duty = np.array([p["saturation_duty"] for p in pts])
    assert np.all(np.diff(duty) > 0)
    assert r["check"]["decay_rate_median"] == pytest.approx(r["check"]["predicted_decay_rate"], rel=0.1)
    assert (tmp_path / "tune_so3.png").stat().st_size > 10_000
    assert json.loads((tmp_path / "tune.json").read_text())["bandwidth"] == best


@pytest.mark.parametrize("kwargs, match", [
    (dict(torque_limit=0.01), "torque_limit = 0.01 N m is at or below"),
    (dict(torque_limit=0.3, settled=1.5), "settled"),
    (dict(torque_limit=0.3, duty=-0.1), "duty"),
    (dict(torque_limit=0.3, low=2.0, high=1.0), "bracket"),
    (dict(torque_limit=float("nan")), "torque_limit"),
])
def test_bad_requests_are_refused_naming_the_argument(kwargs, match):
    with pytest.raises(ValueError, match=match):
        tune("so3", num=8, **kwargs)
    with pytest.raises(ValueError, match="system must be so3"):
        tune("sphere", torque_limit=1.0)


def test_the_holding_torque_is_the_references_own_need():
    """The reference's feedforward torque, from Euler's equations along it: below it nothing
    tracks, so the CLI refuses it (exit status 2, the reason on stderr)."""
    hold = holding_torque("so3")
    assert 0.01 < hold < 0.3
    proc = subprocess.run([sys.executable, "-m", "homtrack.cli", "tune", "--torque-limit", f"{hold / 2:g}", "--n", "8"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "at or below" in proc.stderr


@pytest.mark.slow
def test_a_gain_sweep_compiles_each_controllers_rollout_once():
    """The gains are traced arguments of the study's rollouts, so a 4 x 4 sweep of two controllers
    adds at most one compiled rollout per controller, not one per grid point."""
    from homtrack.study.grid import sweep_gains
    from homtrack.study.systems import sphere as S

    before = S._sphere_run._cache_size()
    r = sweep_gains("sphere", kp=(1.0, 2.0, 4.0, 8.0), kd=(1.0, 2.0, 3.0, 4.0), controllers=("homtrack", "lee"),
                    num=16, progress=False, confirm=())
    assert S._sphere_run._cache_size() - before <= 2
    assert np.asarray(r["cells"]["homtrack@1"]["fraction_converged"]).shape == (4, 4)
