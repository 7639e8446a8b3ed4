"""XLA flags that homtrack sets, checked against the running XLA.

XLA parses ``XLA_FLAGS`` once, when JAX starts its backend, and aborts the process on a flag it
does not know (``Unknown flag in XLA_FLAGS``): flags come and go between releases, so a flag
written for one jaxlib can kill every process of the next. Each flag homtrack passes to another
process (a Dask worker, :func:`homtrack.study.shards.worker_env`) goes through
:func:`accepted_flags` first, which asks this jaxlib in a throw-away process and drops, with a
warning, what it refuses.
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys
import warnings

_PROBE = "import jax; jax.devices('cpu')"


def _starts(flags: tuple[str, ...]) -> bool:
    env = {**os.environ, "XLA_FLAGS": " ".join(flags), "JAX_PLATFORMS": "cpu"}
    try:
        return subprocess.run([sys.executable, "-c", _PROBE], env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, timeout=300).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


@functools.lru_cache(maxsize=None)
def accepted_flags(flags: tuple[str, ...]) -> tuple[str, ...]:
    """The flags of ``flags`` (each ``--name=value``) that this process's XLA accepts, in order.

    One probe process (about a second) when all are accepted, one more per flag otherwise; the
    answer is kept for the process. A refused flag is dropped with a warning naming it."""
    for flag in flags:
        if not flag.startswith("--"):
            # XLA stops parsing at such a token and silently ignores every flag after it.
            raise ValueError(f"XLA flags must each be written --name=value, got {flag!r}")
    if not flags or _starts(flags):
        return flags
    kept = tuple(f for f in flags if _starts((f,)))
    for f in flags:
        if f not in kept:
            warnings.warn(f"homtrack: XLA (jaxlib) refuses the flag {f}; it is left out", stacklevel=2)
    return kept
