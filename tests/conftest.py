"""Shared test set-up: float64 everywhere, seeded randomness, hypothesis profile."""

import gc
import os

# Most tests compile far longer than they run. At XLA's lowest optimisation
# (jax_disable_most_optimizations: backend level 0, LLVM's expensive passes off) homtrack's
# rollouts compile 2 to 2.5 times faster and run 2.5 to 7 times slower, so the tests, and the
# processes they start, compile that way. A test whose runtime dominates (a 10^4-state study, the
# 500-state heavy top, the Dask and checkpoint studies) is marked `optimized`: it runs, with its
# subprocesses, at XLA's default optimisation, the build users get (see "optimisation level per
# test" below).
# `JAX_DISABLE_MOST_OPTIMIZATIONS=0 make test` compiles every test at the default.
os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")

# The suite's processes (the CLI's included) write no compilation cache into the user's home;
# tests/test_cache.py turns it on in folders of its own.
os.environ["HOMTRACK_COMPILATION_CACHE"] = "0"
# Nor the generated C's shared libraries (homtrack.codegen): a folder per test process.
if "HOMTRACK_CACHE_DIR" not in os.environ:
    import tempfile

    os.environ["HOMTRACK_CACHE_DIR"] = tempfile.mkdtemp(prefix="homtrack-test-c-")

# Every MLIR operation's location carries the Python traceback, up to 100 frames, when it is
# lowered: debugging metadata no test reads. Off here (and in the suite's subprocesses).
os.environ.setdefault("JAX_INCLUDE_FULL_TRACEBACKS_IN_LOCATIONS", "0")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

_LISTENERS = []  # JAX monitoring listeners of the logs below, registered by _set_up_test_process
_LOW_OPTIMISATION = True  # jax_disable_most_optimizations, read by _set_up_test_process


def pytest_configure(config):
    # The process that only schedules xdist's workers runs no test and imports no JAX: the
    # workers start a second or two sooner (several on a fresh clone, where the first process
    # to import a module compiles its bytecode).
    if getattr(config.option, "numprocesses", None) and not hasattr(config, "workerinput"):
        return
    _set_up_test_process()


def _set_up_test_process():
    global _LOW_OPTIMISATION
    import jax
    from jax import monitoring

    jax.config.update("jax_enable_x64", True)
    # Synchronous CPU dispatch, as the docs tell users with a control loop (MuJoCo's callback
    # calls a compiled controller at every integrator stage); read when the backend starts.
    jax.config.update("jax_cpu_enable_async_dispatch", False)

    from hypothesis import settings

    # Derandomised so CI is reproducible; a failure still shrinks to a minimal example.
    settings.register_profile("ci", max_examples=60, deadline=None, derandomize=True)
    settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

    import homtrack  # noqa: F401  (also enables x64; imported here to fail fast)

    # Tracing allocates many short-lived Python objects, and the cyclic collector's young
    # generation runs every 700 allocations by default: the imports' objects are frozen out of it
    # and it runs every 100 000 (tracing about a sixth shorter on tests/test_general.py).
    gc.freeze()
    gc.set_threshold(100_000, 50, 1000)

    # Every lowering creates an MLIR context with JAX's dialects loaded (milliseconds each, thousands
    # of lowerings a run): a thread reuses one for MLIR_CONTEXT_USES lowerings, then replaces it,
    # which bounds what its interned types and attributes hold. Per thread, so no two threads build
    # IR in one context; a lowering nested in another on the same thread gets a fresh context,
    # since MLIR's bindings would insert its operations at the outer one's insertion point. Nothing
    # in the context reaches the compiled program. HOMTRACK_TEST_FRESH_MLIR=1 turns this off; a JAX
    # release without the private names it patches gets a warning and JAX's own behaviour.
    MLIR_CONTEXT_USES = 256
    if os.environ.get("HOMTRACK_TEST_FRESH_MLIR") != "1":
        _patch_mlir_contexts(MLIR_CONTEXT_USES)

    for listener in _LISTENERS:
        monitoring.register_event_duration_secs_listener(listener)
    _LOW_OPTIMISATION = jax.config.read("jax_disable_most_optimizations")


def _patch_mlir_contexts(uses_per_context: int) -> None:
    """Make each thread reuse an MLIR context for ``uses_per_context`` lowerings (see above)."""
    import threading
    import warnings

    import jax

    try:
        from jax._src.interpreters import mlir as _mlir
        from jax._src.lib.mlir import ir as _ir

        _new_ir_context = _mlir.make_ir_context
        _ir.Context.current  # noqa: B018  (the patch reads it: absent, it would fail in every lowering)
    except (ImportError, AttributeError) as err:
        warnings.warn(f"tests/conftest.py: MLIR contexts are not reused, since this JAX {jax.__version__} "
                      f"lacks what the reuse patches ({err}); the tests lower their programs more slowly",
                      stacklevel=1)
        return
    _thread_context = threading.local()

    def _reused_ir_context():
        if _ir.Context.current is not None:  # nested in a lowering on this thread
            return _new_ir_context()
        uses = getattr(_thread_context, "uses", 0)
        if uses % uses_per_context == 0:
            _thread_context.context = _new_ir_context()
        _thread_context.uses = uses + 1
        return _thread_context.context

    _mlir.make_ir_context = _reused_ir_context


# HOMTRACK_COMPILE_LOG=FILE: each test's seconds of tracing, lowering and XLA compilation are
# appended to FILE as JSON lines (one per test and worker), to find what the suite's time is.
_COMPILE_LOG = os.environ.get("HOMTRACK_COMPILE_LOG")
_COMPILE_EVENTS = {"/jax/core/compile/jaxpr_trace_duration": "trace",
                   "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
                   "/jax/core/compile/backend_compile_duration": "compile"}
_compile_seconds: dict[str, float] = {}
if _COMPILE_LOG:
    def _record(event: str, duration: float, fun_name: str = "?", **_) -> None:
        if event in _COMPILE_EVENTS:
            key = _COMPILE_EVENTS[event]
            _compile_seconds[key] = _compile_seconds.get(key, 0.0) + duration
            _compile_seconds[key + "_count"] = _compile_seconds.get(key + "_count", 0) + 1
            if key == "compile":
                count, seconds = _compile_seconds.setdefault("programs", {}).get(fun_name, (0, 0.0))
                _compile_seconds["programs"][fun_name] = (count + 1, seconds + duration)

    _LISTENERS.append(_record)

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):
        import json
        import time

        _compile_seconds.clear()
        _compile_seconds["programs"] = {}
        start = time.perf_counter()
        yield
        row = {"test": item.nodeid, "wall": time.perf_counter() - start, **_compile_seconds,
               "worker": os.environ.get("PYTEST_XDIST_WORKER", "main")}
        with open(_COMPILE_LOG, "a") as fh:
            fh.write(json.dumps(row) + "\n")


# HOMTRACK_COMPILE_SITES=FILE: seconds of tracing, lowering and compilation per compiled program
# and the line that called it (the innermost frame in src/homtrack, else in tests/), appended to
# FILE as one JSON object per test that compiled (sum the objects for the session): which eager
# calls compile. Written per test, so a worker that crashes loses only its last test.
_COMPILE_SITES = os.environ.get("HOMTRACK_COMPILE_SITES")
if _COMPILE_SITES:
    import sys

    _sites: dict[str, list] = {}

    def _record_site(event: str, duration: float, fun_name: str = "?", **_) -> None:
        if event not in _COMPILE_EVENTS:
            return
        # The innermost homtrack frame, else the innermost test frame: walked by hand, since
        # traceback.extract_stack reads every frame's source line (a full run with it had reached
        # 82 of 667 tests after about 8 minutes; with this walk the run took 11m54s).
        src = test = None
        frame = sys._getframe(1)
        while frame is not None and src is None:
            path = frame.f_code.co_filename
            if f"{os.sep}src{os.sep}homtrack{os.sep}" in path:
                src = f"{path.rsplit(f'{os.sep}homtrack{os.sep}', 1)[-1]}:{frame.f_lineno}"
            elif test is None and f"{os.sep}tests{os.sep}" in path and path != __file__:
                test = f"{os.path.basename(path)}:{frame.f_lineno}"
            frame = frame.f_back
        where = src or test or "?"
        entry = _sites.setdefault(f"{fun_name} @ {where}", [0, 0.0])
        entry[0] += _COMPILE_EVENTS[event] == "compile"
        entry[1] += duration

    _LISTENERS.append(_record_site)

    def pytest_runtest_logfinish(nodeid, location):
        import json

        if _sites:
            with open(_COMPILE_SITES, "a") as fh:
                fh.write(json.dumps({"worker": os.environ.get("PYTEST_XDIST_WORKER", "main"), "test": nodeid,
                                     "sites": _sites}) + "\n")
            _sites.clear()


# HOMTRACK_MODULE_LOG=FILE: the homtrack functions that ran (entered at least once) are appended
# to FILE, one "module:function" per line and worker: which modules a tier of tests exercises.
_MODULE_LOG = os.environ.get("HOMTRACK_MODULE_LOG")
if _MODULE_LOG:
    import sys
    import threading

    _SRC = os.sep + os.path.join("src", "homtrack") + os.sep
    _entered: set = set()

    def _profile(frame, event, arg, _src=_SRC):
        if event == "call":
            code = frame.f_code
            if _src in code.co_filename and code.co_name != "<module>":
                _entered.add((code.co_filename.split(_src, 1)[1], code.co_name))

    sys.setprofile(_profile)
    threading.setprofile(_profile)

    def pytest_sessionfinish(session, exitstatus):
        sys.setprofile(None)
        threading.setprofile(None)
        with open(_MODULE_LOG, "a") as fh:
            fh.writelines(f"{path}:{name}\n" for path, name in sorted(_entered))


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20240601)


def random_rotation(rng: np.random.Generator, d: int, size: tuple[int, ...] = ()) -> np.ndarray:
    """Haar-random rotations of R^d (QR of a Gaussian with the sign fix), shape size+(d, d)."""
    A = rng.standard_normal(size + (d, d))
    Q, R = np.linalg.qr(A)
    Q = Q * np.sign(np.diagonal(R, axis1=-2, axis2=-1))[..., None, :]
    det = np.linalg.det(Q)
    Q[..., :, 0] *= np.sign(det)[..., None]
    return Q


def fast_first(cases, ids=None, *, several: bool = False):
    """Parametrisation ``cases`` of which only the first runs in ``make test-fast``: the others
    are marked ``slow`` (``make test`` runs them all). With ``several``, each case is a tuple of
    the arguments; a case that is already a ``pytest.param`` keeps its own id and marks."""
    cases = list(cases)
    ids = list(ids) if ids is not None else [None] * len(cases)

    def param(case, id_, slow):
        marks = (pytest.mark.slow,) if slow else ()
        if isinstance(case, type(pytest.param(None))):
            return pytest.param(*case.values, id=case.id if id_ is None else id_, marks=(*case.marks, *marks))
        return pytest.param(*(case if several else (case,)), id=id_, marks=marks)

    return [param(c, i, k > 0) for k, (c, i) in enumerate(zip(cases, ids))]


# --- scheduling: one worker per test file, the longest files first ---------------------------
# With `--dist loadfile` (the Makefile's) every test of a file runs on one worker, so a file's
# tests share their compiled programs. Files go out longest first (seconds of one full run; a file
# not listed counts 2 s) so the two workers finish together, after the files holding `optimized`
# tests (pytest_collection_modifyitems); within a file the `optimized` tests go first.
_FILE_SECONDS = {
    "test_verify.py": 141, "test_general.py": 85, "test_shards.py": 76, "test_quadrotor.py": 75,
    "test_cli_and_examples.py": 68, "test_docs.py": 65, "test_simulate.py": 48,
    "test_general_montecarlo.py": 47, "test_robustness.py": 42, "test_splines.py": 41, "test_lift.py": 33,
    "test_mujoco.py": 30, "test_bench.py": 25, "test_lie_simulate.py": 24, "test_satellite.py": 22,
    "test_quadrotor_rotorpy.py": 20, "test_trust.py": 19, "test_lie_groups.py": 15, "test_compile_levels.py": 9,
    "test_cache.py": 50, "test_tracker.py": 7, "test_controller.py": 6, "test_so.py": 6, "test_lie_control.py": 4, "test_navigation.py": 4,
}


def _is_optimized(item) -> bool:
    return item.get_closest_marker("optimized") is not None


def pytest_collection_modifyitems(config, items):
    # `optimized` tests first within a file, so a program they share with a sibling is compiled at
    # the default optimisation and reused; files holding them first, since each drops the worker's
    # cached programs, which costs more the more it has compiled.
    optimized_files = {item.path for item in items if _is_optimized(item)}
    items.sort(key=lambda item: (item.path not in optimized_files, -_FILE_SECONDS.get(item.path.name, 2),
                                 str(item.path), not _is_optimized(item)))


# --- optimisation level per test (see the top of this file) ----------------------------------
# The level is read when a program compiles, and jit's cache does not key on it: a program
# compiled at the low level would be reused by an `optimized` test. So before an `optimized` test
# every cached program is dropped if a low-level test ran since the last drop (once per file that
# has `optimized` tests, since they run first in their file); set before the test's fixtures.
_low_level_programs_cached = True  # collection may have compiled


_current_file = None


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    global _low_level_programs_cached, _current_file
    # Each compiled program holds about three memory mappings; a worker that kept every program of
    # half the suite neared the kernel's limit (vm.max_map_count, 65530), and XLA then failed to
    # compile ("Cannot allocate memory") or aborted. A worker keeps one file's programs at a time.
    if item.path != _current_file:
        if _current_file is not None:
            import jax

            jax.clear_caches()
        _current_file = item.path
    if not _LOW_OPTIMISATION:
        return
    if not _is_optimized(item):
        _low_level_programs_cached = True
        return
    import jax

    if _low_level_programs_cached:
        jax.clear_caches()
        _low_level_programs_cached = False
    jax.config.update("jax_disable_most_optimizations", False)
    os.environ["JAX_DISABLE_MOST_OPTIMIZATIONS"] = "0"


@pytest.hookimpl(trylast=True)
def pytest_runtest_teardown(item, nextitem):
    if _LOW_OPTIMISATION and _is_optimized(item):
        import jax

        jax.config.update("jax_disable_most_optimizations", True)
        os.environ["JAX_DISABLE_MOST_OPTIMIZATIONS"] = "1"
