"""Generated C called from Python through ctypes: the exports as native functions.

:func:`load` translates the exports, compiles them with the system's C compiler into one
shared library (cached by content under ``~/.cache/homtrack/c``, or ``$HOMTRACK_CACHE_DIR``)
and returns a :class:`NativeFunction` per export. A call copies its inputs into buffers
allocated once and passes their addresses, so it costs a few microseconds.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import importlib.machinery
import importlib.util
import os
import pathlib
import subprocess
import sys
import sysconfig
import tempfile
import threading
import warnings

import numpy as np

from homtrack.codegen import build
from homtrack.codegen import guard
from homtrack.codegen.guard import Export

_LOADED: dict = {}
_LOCK = threading.Lock()


class NativeFunction:
    """One export's C function: ``f(*inputs) -> (*outputs, status)`` on float64 numpy arrays.

    The output arrays are reused by the next call (copy them to keep them). Not reentrant: one
    caller at a time (the trackers hold a lock)."""

    def __init__(self, lib: ctypes.CDLL, export: Export, work_size: int) -> None:
        self.export = export
        self._fn = getattr(lib, export.prefix + "_packed")
        self._fn.argtypes = [ctypes.c_void_p]
        self._fn.restype = ctypes.c_int
        sizes = [p.size for p in export.inputs + export.outputs]
        self.memory = np.zeros(sum(sizes) + max(work_size, 1))
        cuts = np.cumsum([0, *sizes])
        views = [self.memory[a:b] for a, b in zip(cuts[:-1], cuts[1:])]
        self._in, self._out = views[: len(export.inputs)], views[len(export.inputs) :]
        self._address = self.memory.ctypes.data

    def __call__(self, *inputs) -> tuple:
        if len(inputs) != len(self._in):
            raise ValueError(f"{self.export.prefix} takes {len(self._in)} inputs "
                             f"({', '.join(p.name for p in self.export.inputs)}), got {len(inputs)}")
        for buf, x in zip(self._in, inputs):
            np.copyto(buf, np.ravel(x))
        return (*self._out, self._fn(self._address))

    def call_in_place(self) -> int:
        """Call on whatever the input views (:attr:`inputs`) hold; the status."""
        return self._fn(self._address)

    @property
    def inputs(self) -> list[np.ndarray]:
        """Views of the memory block the inputs are read from (write into them in place)."""
        return self._in

    @property
    def outputs(self) -> list[np.ndarray]:
        return self._out


def load(exports: list[Export]) -> list[NativeFunction]:
    """The exports compiled into one shared library (cached) and loaded."""
    texts = {}
    work = {}
    for e in exports:
        f = build.casadi_function(e)
        header, source = build.c_source(e, f)
        texts[f"{e.prefix}.h"], texts[f"{e.prefix}.c"] = header, source
        work[e.prefix] = max(int(f.sz_w()), 1)
    path = build.shared_library(texts)
    with _LOCK:
        lib = _LOADED.get(path)
        if lib is None:
            lib = _LOADED[path] = ctypes.CDLL(str(path))
    return [NativeFunction(lib, e, work[e.prefix]) for e in exports]


def refuse(status: int, t: float, what: str) -> None:
    """Raise the ``ValueError`` a tracker's C backend gives for a nonzero ``status`` at ``t``;
    ``what`` names the call's input."""
    reason = guard.STATUS_NAMES.get(status, f"status {status}")
    hints = {guard.NONFINITE_INPUT: f"{what} or the gains hold NaN or infinite values",
             guard.OFF_MANIFOLD: f"{what} is off the manifold beyond the tolerance "
                                   f"(homtrack.core.validation.MANIFOLD_TOL)",
             guard.BAD_GAINS: "the gains are not positive (definite)",
             guard.NONFINITE_OUTPUT: "the output is NaN or infinite for finite input (is the velocity or the "
                                       "reference's speed too large?)"}
    raise ValueError(f"the C tracker refused the call at t = {t} ({reason}): {hints.get(status, '')}; "
                     "the tracker is unchanged")


def fast_call(fn, address: int, views: list[np.ndarray], t_view: np.ndarray | None, output: np.ndarray):
    """The C backend's common call as one short function: ``(t, t_last, *arrays) -> output``, or
    ``None`` where the arrays are not float64 of the views' shapes, or time went back or is
    not finite; the caller then takes its full path, which raises the right error. Microseconds
    count here: a control loop at kHz spends its budget on Python lines, so the call goes through
    a small CPython extension (``fastcall.c``, built once with the C compiler) and through
    ctypes only where that cannot be built."""
    ext = extension()
    if ext is not None:
        memory = _base(output)
        spec = [ctypes.cast(fn, ctypes.c_void_p).value, -1 if t_view is None else _offset(memory, t_view),
                _offset(memory, output), output.size, len(views)]
        for v in views:
            spec += [_offset(memory, v), v.size, v.ndim, *v.shape]
        spec = np.array(spec, dtype=np.int64)
        return functools.partial(ext.call, spec, memory)
    shapes = [v.shape for v in views]
    f64 = np.dtype(np.float64)

    def call(t, t_last, *arrays):
        if not t >= t_last:  # also NaN
            return None
        for a, shape, view in zip(arrays, shapes, views):
            if type(a) is not np.ndarray or a.shape != shape or a.dtype != f64:
                return None
            view[...] = a
        if t_view is not None:
            t_view[0] = t
        if fn(address):
            return None
        return output.copy()

    return call


def _base(view: np.ndarray) -> np.ndarray:
    while view.base is not None:
        view = view.base
    return view


def _offset(memory: np.ndarray, view: np.ndarray) -> int:
    if view.dtype != np.float64 or not view.flags.c_contiguous or _base(view) is not memory:
        raise ValueError("fast_call's views must be contiguous float64 views of one export's memory block")
    return (view.ctypes.data - memory.ctypes.data) // 8


_EXTENSION: list = []  # [module or None] once built or found unbuildable


def extension():
    """The ``homtrack_fastcall`` CPython extension (built into the cache at first use), or
    ``None``, with a warning saying why, where there are no Python headers or the build fails."""
    with _LOCK:
        if not _EXTENSION:
            module, why = _build_extension()
            if module is None:
                warnings.warn(f"the C trackers' calls go through ctypes, a few microseconds slower: {why}",
                              RuntimeWarning, stacklevel=3)
            _EXTENSION.append(module)
        return _EXTENSION[0]


def _build_extension():
    source = (pathlib.Path(__file__).parent / "fastcall.c").read_text()
    include = sysconfig.get_paths()["include"]
    if not os.path.exists(os.path.join(include, "Python.h")):
        return None, f"Python.h is not in {include} (install the Python development headers)"
    try:
        cc = build.compiler()
    except RuntimeError as e:
        return None, str(e)
    key = hashlib.sha256(repr((source, sys.version, np.__version__, cc)).encode()).hexdigest()[:24]
    path = build.cache_dir() / f"fastcall_{key}{sysconfig.get_config_var('EXT_SUFFIX')}"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=path.parent) as tmp:
            (pathlib.Path(tmp) / "fastcall.c").write_text(source)
            out = pathlib.Path(tmp) / path.name
            cmd = [cc, "-O2", "-Wall", "-fPIC", "-shared", "-I", include, "-I", np.get_include(),
                   str(pathlib.Path(tmp) / "fastcall.c"), "-o", str(out)]
            run = subprocess.run(cmd, capture_output=True, text=True)
            if run.returncode != 0:
                return None, f"the C compiler failed on fastcall.c ({' '.join(cmd)}):\n{run.stderr}"
            os.replace(out, path)
    loader = importlib.machinery.ExtensionFileLoader("homtrack_fastcall", str(path))
    spec = importlib.util.spec_from_file_location("homtrack_fastcall", str(path), loader=loader)
    module = importlib.util.module_from_spec(spec)
    loader.exec_module(module)
    return module, None
