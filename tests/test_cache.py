"""The persistent compilation cache (homtrack.core.cache): a second process loads what the first
compiled; parallel writers, a killed writer and corrupt entries never crash a run or change a
result; the off switch and an unwritable folder leave the cache off."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from homtrack.core import cache

# One process's work: a few homtrack programs at fixed shapes, the cache on (or off), the result
# and JAX's count of cache hits printed as JSON. Compiled at XLA's default optimisation, as a
# user's run is, so that each program's compilation passes the cache's threshold.
_CHILD = textwrap.dedent("""
    import json, sys, time, warnings
    import homtrack
    folder = homtrack.enable_compilation_cache()
    import jax, numpy as np
    from jax import monitoring
    hits = []
    monitoring.register_event_listener(
        lambda name, **kw: hits.append(1) if name == "/jax/compilation_cache/cache_hits" else None)
    import homtrack.sphere as hs
    from homtrack.sphere.references import FigureEight
    loops = int(sys.argv[1]) if len(sys.argv) > 1 else 1
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for k in range(loops):
            q0, v0 = hs.random_states(jax.random.key(k % 2), 16, n=2, speed_std=1.0)
            out = hs.simulate(FigureEight(), q0, v0, kp=4.0, kd=4.0, t_final=0.5, dt=1e-2, progress=False)
    print(json.dumps({"folder": None if folder is None else str(folder), "hits": len(hits),
                      "final": np.asarray(out.q[-1]).tolist(),
                      "cache_warnings": [str(w.message) for w in caught if "cache" in str(w.message)]}))
""")


def _run(tmp_path, *args, extra_env=None, folder=None):
    env = {k: v for k, v in os.environ.items() if k != cache.OFF_SWITCH}
    env.update({"JAX_DISABLE_MOST_OPTIMIZATIONS": "0", cache.FOLDER: str(folder or tmp_path / "cache"),
                **(extra_env or {})})
    return subprocess.Popen([sys.executable, "-c", _CHILD, *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _result(proc):
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]
    return json.loads(out.strip().splitlines()[-1])


def _entries(folder):
    return sorted(p for p in folder.rglob("*-cache"))


@pytest.mark.slow
def test_a_second_process_loads_the_first_ones_programs_and_computes_the_same(tmp_path):
    first = _result(_run(tmp_path))
    folder = tmp_path / "cache" / f"jax-{cache.jax.__version__}-jaxlib-{cache.jaxlib.__version__}"
    assert first["folder"] == str(folder) and first["hits"] == 0
    written = _entries(folder)
    assert written, "nothing was cached"
    second = _result(_run(tmp_path))
    assert second["hits"] >= len(written) and second["final"] == first["final"]
    assert not second["cache_warnings"]


@pytest.mark.slow
def test_parallel_writers_a_killed_writer_and_corrupt_entries_never_crash_or_change_a_result(tmp_path):
    reference = _result(_run(tmp_path, extra_env={cache.OFF_SWITCH: "0"}))
    assert reference["folder"] is None and reference["hits"] == 0
    # Four processes compile the same programs into one empty folder at once.
    writers = [_run(tmp_path) for _ in range(4)]
    for w in writers:
        assert _result(w)["final"] == reference["final"]
    folder = tmp_path / "cache" / f"jax-{cache.jax.__version__}-jaxlib-{cache.jaxlib.__version__}"
    n_entries = len(_entries(folder))
    # A writer killed mid-run (SIGKILL: no clean-up) into a second folder, then a reader there.
    other = tmp_path / "killed"
    victim = _run(tmp_path, "50", folder=other)
    deadline = time.monotonic() + 120
    while not _entries(other) and time.monotonic() < deadline and victim.poll() is None:
        time.sleep(0.05)
    victim.send_signal(signal.SIGKILL)
    victim.communicate()
    assert _result(_run(tmp_path, folder=other))["final"] == reference["final"]
    # Every entry truncated to half, as a writer killed inside its write leaves it, and one
    # replaced by bytes that are no entry at all: each is a warning and a fresh compilation.
    entries = _entries(folder)
    for path in entries[1:]:
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    entries[0].write_bytes(b"not a compiled program")
    again = _result(_run(tmp_path))
    assert again["final"] == reference["final"] and again["hits"] == 0
    assert len(again["cache_warnings"]) == n_entries
    assert all("Error reading persistent compilation cache entry" in w for w in again["cache_warnings"])


def test_the_off_switch_and_an_unwritable_folder_leave_the_cache_off(tmp_path, monkeypatch):
    monkeypatch.setenv(cache.OFF_SWITCH, "0")
    assert cache.enable_compilation_cache(tmp_path / "c") is None and not (tmp_path / "c").exists()
    monkeypatch.delenv(cache.OFF_SWITCH)
    blocker = tmp_path / "file"
    blocker.write_text("a file, not a folder")
    with pytest.warns(UserWarning, match=r"compilation cache is off: its folder .* is not writable"):
        assert cache.enable_compilation_cache(blocker / "c") is None
    # The folder follows HOMTRACK_CACHE_DIR, else XDG_CACHE_HOME, and names the JAX release.
    monkeypatch.setenv(cache.FOLDER, str(tmp_path / "mine"))
    assert cache.cache_dir().parent == tmp_path / "mine"
    assert cache.cache_dir().name == f"jax-{cache.jax.__version__}-jaxlib-{cache.jaxlib.__version__}"
    monkeypatch.delenv(cache.FOLDER)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache.cache_dir().parent == tmp_path / "xdg" / "homtrack"


def test_the_cache_command_reports_and_clears_the_folder(tmp_path, monkeypatch, capsys):
    from homtrack.cli import main

    monkeypatch.setenv(cache.FOLDER, str(tmp_path))
    folder = cache.cache_dir()
    folder.mkdir(parents=True)
    (folder / "abc-cache").write_bytes(b"x" * 2000)
    assert main(["cache"]) == 0
    assert f"{folder}, 1 programs, 0.0 MB" in capsys.readouterr().out
    assert main(["cache", "--clear"]) == 0
    assert not folder.exists()
