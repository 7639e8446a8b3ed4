"""The suite compiles most tests at XLA's lowest optimisation and the `optimized` ones at the
default (tests/conftest.py). These check that the level changes round-off only, on the S^2
rollout, and that each test gets the level it is marked for, its subprocesses included."""

import subprocess
import sys

import jax
import numpy as np
import pytest
from conftest import _LOW_OPTIMISATION

import homtrack.sphere as hs
from homtrack.references import FigureEight

LEVEL = "jax_disable_most_optimizations"


def _rollouts():
    q0, qdot0 = hs.random_states(jax.random.key(0), 8, n=2, speed_std=2.0)
    s2 = hs.simulate(FigureEight(), q0, qdot0, kp=4.0, kd=4.0, t_final=4.0, dt=1e-2, save_every=50)
    return np.asarray(s2.q), np.asarray(s2.qdot)


def test_the_low_optimisation_changes_the_rollouts_by_round_off_only():
    before = jax.config.read(LEVEL)
    runs = {}
    try:
        for low in (True, False):
            jax.clear_caches()  # jit's cache does not key on the level: compile afresh at each
            jax.config.update(LEVEL, low)
            runs[low] = _rollouts()
    finally:
        jax.config.update(LEVEL, before)
        jax.clear_caches()
    for low_run, default_run in zip(runs[True], runs[False]):
        assert np.isfinite(default_run).all()
        # Not bitwise: the two builds round differently (measured 9e-16 on S^2 over 20 s).
        assert np.abs(low_run - default_run).max() < 1e-12
    assert runs[False][0][0].std() > 0.1  # the states are spread, so the comparison is not trivial


def _level_in_a_subprocess() -> bool:
    out = subprocess.run([sys.executable, "-c", f"import jax; print(jax.config.read('{LEVEL}'))"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return {"True": True, "False": False}[out.stdout.strip()]


@pytest.mark.optimized
def test_an_optimized_test_and_its_subprocesses_compile_at_the_default_level():
    assert jax.config.read(LEVEL) is False
    assert _level_in_a_subprocess() is False


def test_other_tests_and_their_subprocesses_compile_at_the_suites_level():
    assert jax.config.read(LEVEL) is _LOW_OPTIMISATION
    assert _level_in_a_subprocess() is _LOW_OPTIMISATION
