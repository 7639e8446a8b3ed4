"""First and second runs of homtrack's commands with the compilation cache (homtrack.core.cache).

Each repeat empties a cache folder of its own, runs the command twice (the first compiles and
writes the cache, the second loads it), and once more with the cache off
(``HOMTRACK_COMPILATION_CACHE=0``); wall times of whole processes, medians over the repeats,
alternated so the machine's drift falls on all three alike.

Run: ``python bench/compile_cache.py [--repeats 3] [--json PATH]``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

COMMANDS = {
    "homtrack demo sphere": ["demo", "sphere"],
    "homtrack verify (sphere, 1000 states, 3 controllers)": [
        "verify", "--system", "sphere", "--n", "1000", "--speeds", "1", "--t-final", "15",
        "--controllers", "homtrack,bullo_lewis,lee"],
}


def _wall(args: list[str], env: dict, out: str) -> float:
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "homtrack.cli", *args, "--out", out], env=env,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - start
    if proc.returncode not in (0, 1):
        raise RuntimeError(f"{args} failed: {proc.stderr[-2000:]}")
    return wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path, default=None)
    opts = parser.parse_args()
    results = {}
    for name, args in COMMANDS.items():
        times = {"first (empty cache)": [], "second (cache warm)": [], "cache off": []}
        for _ in range(opts.repeats):
            folder = tempfile.mkdtemp(prefix="homtrack-cache-")
            out = tempfile.mkdtemp(prefix="homtrack-out-")
            env = {**os.environ, "HOMTRACK_CACHE_DIR": folder}
            env.pop("HOMTRACK_COMPILATION_CACHE", None)
            times["first (empty cache)"].append(_wall(args, env, out))
            times["second (cache warm)"].append(_wall(args, env, out))
            times["cache off"].append(_wall(args, {**env, "HOMTRACK_COMPILATION_CACHE": "0"}, out))
            entries = list(Path(folder).rglob("*-cache"))
            shutil.rmtree(folder, ignore_errors=True)
            shutil.rmtree(out, ignore_errors=True)
        results[name] = {k: {"median_s": statistics.median(v), "runs_s": v} for k, v in times.items()}
        results[name]["entries"] = len(entries)
        first, second = results[name]["first (empty cache)"]["median_s"], results[name]["second (cache warm)"]["median_s"]
        off = results[name]["cache off"]["median_s"]
        print(f"{name}: first {first:.2f} s, second {second:.2f} s ({first / second:.2f}x), cache off {off:.2f} s; "
              f"{len(entries)} programs cached")
    if opts.json:
        opts.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
