"""JAX's persistent compilation cache, for the ``homtrack`` command line and for scripts.

XLA's compilation is most of a short run's time: a fresh ``homtrack demo sphere`` spends seconds
compiling programs whose shapes have not changed since the last run. JAX can keep compiled
programs on disk and load them in a later process (its *persistent compilation cache*);
:func:`enable_compilation_cache` turns it on in a folder of homtrack's. The command line does so
by default; a script or notebook calls it once, before anything compiles::

    import homtrack
    homtrack.enable_compilation_cache()

The folder is ``$HOMTRACK_CACHE_DIR``, else ``$XDG_CACHE_HOME/homtrack``, else
``~/.cache/homtrack``, with one sub-folder per JAX and jaxlib version (``jax-0.12.1-jaxlib-0.12.1``),
so an upgrade starts a fresh cache and never reads another release's entries.
``HOMTRACK_COMPILATION_CACHE=0`` turns it off. Entries are keyed by the program, its shapes, the
compiler options and XLA's flags, so a cached program is the program a fresh compilation would
give. An entry that cannot be read (a file truncated by a killed writer, say) costs a warning
from JAX and a fresh compilation, never a wrong result; ``homtrack cache --clear`` removes them all.
"""

from __future__ import annotations

import os
import shutil
import warnings
from pathlib import Path

import jax
import jaxlib

OFF_SWITCH = "HOMTRACK_COMPILATION_CACHE"
"""Environment variable: ``0``, ``off``, ``false`` or ``no`` turns the cache off."""

FOLDER = "HOMTRACK_CACHE_DIR"
"""Environment variable: the folder that holds the per-release cache folders."""

MIN_COMPILE_SECONDS = 0.2
"""Programs that compiled faster than this are not written (reading an entry back costs
milliseconds; JAX's default threshold, 1 s, leaves out most of homtrack's set-up programs)."""


def cache_dir() -> Path:
    """The folder of this JAX release's entries (it may not exist yet)."""
    root = os.environ.get(FOLDER)
    if not root:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        root = os.path.join(base, "homtrack")
    return Path(root) / f"jax-{jax.__version__}-jaxlib-{jaxlib.__version__}"


def disabled_by_environment() -> bool:
    return os.environ.get(OFF_SWITCH, "").strip().lower() in ("0", "off", "false", "no")


def enable_compilation_cache(path: str | os.PathLike | None = None) -> Path | None:
    """Turn on JAX's persistent compilation cache in ``path`` (default :func:`cache_dir`).

    Call before the first compilation of the process (JAX reads the setting once). Returns the
    folder, or ``None`` where the cache stays off: ``HOMTRACK_COMPILATION_CACHE=0``, or a folder
    that cannot be created or written (then with a warning; the run goes on uncached)."""
    if disabled_by_environment():
        return None
    folder = Path(path) if path is not None else cache_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".write-probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        warnings.warn(f"homtrack: the compilation cache is off: its folder {str(folder)!r} is not writable ({err}); "
                      f"set {FOLDER} to another folder, or {OFF_SWITCH}=0 to silence this", stacklevel=2)
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)  # every size
    # A bad entry is a warning and a recompilation, not an exception.
    jax.config.update("jax_raise_persistent_cache_errors", False)
    return folder


def cache_info(path: str | os.PathLike | None = None) -> dict:
    """``{"folder", "entries", "bytes", "enabled"}`` of the cache folder (default :func:`cache_dir`)."""
    folder = Path(path) if path is not None else cache_dir()
    files = [f for f in folder.glob("*-cache")] if folder.is_dir() else []
    return {"folder": str(folder), "entries": len(files), "bytes": sum(f.stat().st_size for f in files),
            "enabled": not disabled_by_environment()}


def clear_cache(path: str | os.PathLike | None = None) -> int:
    """Remove the cache folder of this release (default :func:`cache_dir`); returns the bytes freed."""
    info = cache_info(path)
    shutil.rmtree(info["folder"], ignore_errors=True)
    return info["bytes"]
