"""Exports to CasADi functions, C text on disk, and shared libraries built with the system's C
compiler."""

from __future__ import annotations

import hashlib
import os
import pathlib
import shutil
import subprocess
import tempfile

import casadi as ca
import numpy as np

from homtrack.codegen import emit, translate
from homtrack.codegen.guard import STATUS_DOC, Export

CFLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic")


def casadi_function(export: Export) -> ca.Function:
    """The export as a CasADi SX function: the inputs' columns to the outputs' columns and the
    status (the translation of :attr:`Export.fn`'s jaxpr)."""
    names = [p.name for p in export.inputs]
    cols, outs = translate.translate(export.fn, [np.asarray(x, dtype=float) for x in export.example], names)
    if len(outs) != len(export.outputs) + 1:
        raise ValueError(f"{export.prefix}: fn returns {len(outs)} arrays, expected {len(export.outputs)} outputs "
                         "and a status")
    for port, out in zip(export.outputs, outs):
        if int(np.size(out)) != port.size:
            raise ValueError(f"{export.prefix}: output {port.name} has {np.size(out)} entries, its port {port.size}")
    return ca.Function(export.prefix, cols, [translate.column(o) for o in outs],
                       names, [p.name for p in export.outputs] + ["status"])


def c_source(export: Export, function: ca.Function | None = None) -> tuple[str, str]:
    """The ``(header, source)`` text of the export."""
    f = casadi_function(export) if function is None else function
    return emit.source(export.prefix, export.title, f, list(export.inputs), list(export.outputs), STATUS_DOC,
                       export.provenance)


def write(exports: list[Export], directory: str | os.PathLike) -> list[pathlib.Path]:
    """``<prefix>.h`` and ``<prefix>.c`` for each export in ``directory``; the paths written.
    Everything is translated before anything is written, so a failed translation writes nothing."""
    texts = [(e.prefix, *c_source(e)) for e in exports]
    out = pathlib.Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for prefix, header, source in texts:
        (out / f"{prefix}.h").write_text(header)
        (out / f"{prefix}.c").write_text(source)
        paths += [out / f"{prefix}.h", out / f"{prefix}.c"]
    return paths


def compiler() -> str:
    """The system's C compiler (``$CC``, else ``cc``), or a ``RuntimeError`` saying there is none."""
    cc = os.environ.get("CC", "cc")
    path = shutil.which(cc)
    if path is None:
        raise RuntimeError(f"no C compiler: '{cc}' is not on PATH (set CC to one, or install gcc or clang); "
                           "the C backend and homtrack export's test harness need it")
    return path


def cache_dir() -> pathlib.Path:
    root = os.environ.get("HOMTRACK_CACHE_DIR") or os.path.join(os.environ.get("XDG_CACHE_HOME")
                                                                 or os.path.expanduser("~/.cache"), "homtrack")
    return pathlib.Path(root) / "c"


def shared_library(sources: dict[str, str], flags: tuple[str, ...] = ()) -> pathlib.Path:
    """Compile ``{file name: text}`` into one shared library in the cache (keyed by the text, the
    flags and the compiler), reusing a cached build; returns its path."""
    cc = compiler()
    key = hashlib.sha256(repr((sorted(sources.items()), flags, cc)).encode()).hexdigest()[:24]
    lib = cache_dir() / f"lib{key}.so"
    if lib.exists():
        return lib
    lib.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=lib.parent) as tmp:
        tmp = pathlib.Path(tmp)
        for name, text in sources.items():
            (tmp / name).write_text(text)
        c_files = [str(tmp / n) for n in sources if n.endswith(".c")]
        out = tmp / lib.name
        cmd = [cc, *CFLAGS, "-fPIC", "-shared", *flags, *c_files, "-o", str(out), "-lm"]
        run = subprocess.run(cmd, capture_output=True, text=True)
        if run.returncode != 0:
            raise RuntimeError(f"the C compiler failed on homtrack's generated code ({' '.join(cmd)}):\n{run.stderr}")
        os.replace(out, lib)  # atomic: a concurrent build of the same key lands the same bytes
    return lib
