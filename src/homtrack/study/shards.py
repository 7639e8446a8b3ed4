"""Sharded studies: the same report in one process, on a Dask cluster or on several devices.

A study (:class:`Plan`) is cut into *shards* of ``shard_size`` states per speed scale. Shard
``s`` of speed ``si`` draws its states from ``fold_in(fold_in(key(seed), si), s)`` and its
perturbations from ``fold_in(fold_in(key(seed), 10_000 + si), s)``, always ``shard_size`` of
them (the last shard keeps its first ones), so state ``i`` of a study depends on ``(seed, si, i)``
and the recorded shard size only: not on how many workers or devices ran it, nor in which order.
A shard's result (:func:`compute_shard`) is the compact per-state metrics of every controller
and its draws; the report is reduced from them exactly (counts, intervals, quantiles).

Where the shards run (:func:`run_plans`):

* in-process: a thread per CPU over shards, each controller compiled once and one compilation
  at a time (XLA runs a call on its calling thread);
* ``devices``: one thread per device, each running whole shards with its inputs committed to
  that device (the compiled shapes, and so the results, do not change);
* ``dask``: ``"local:K"`` (a ``distributed.LocalCluster`` of K single-threaded worker processes,
  XLA's Eigen kernels on one thread each), ``"tcp://HOST:PORT"`` (an existing scheduler) or a
  ``distributed.Client``.
  Workers receive the plain :class:`Plan` and build and cache the compiled rollouts themselves
  (a pickled jitted function does not carry its compiled code). A worker lost mid-study has its
  shards rescheduled by Dask.

With a :class:`Checkpoint` folder, each finished shard is written atomically (a temporary file,
then ``os.replace``) beside a fingerprint of the plan; a rerun skips finished shards and refuses
a folder whose fingerprint differs, naming what changed. A study killed outright loses at most
the shards in flight; on Ctrl-C (KeyboardInterrupt) the in-process run starts no further shard
and keeps those in flight as they finish, then re-raises.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import functools
import json
import math
import os
import queue
import tempfile
import threading
from pathlib import Path
from typing import Any, Iterator

import jax
import numpy as np

from homtrack import __version__
from homtrack.core.driver import Progress
from homtrack.core.xla import accepted_flags
from homtrack.study.cells import run_cell
from homtrack.study.metrics import Settings
from homtrack.study.perturbations import Perturbations
from homtrack.study.systems import SYSTEMS, System

SHARD_SIZE = 4096
"""Default states per shard: large enough that a shard's run dwarfs its scheduling, small enough
that a killed study loses little."""

# Every XLA_FLAGS token must start with "--": XLA's parser stops at the first that does not and
# drops it and every flag after it without a word (homtrack.core.xla.accepted_flags refuses one).
_WORKER_THREADS = {
    "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false",
    "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
}


def worker_env() -> dict[str, str]:
    """The environment of a Dask worker process (set before it imports JAX).

    XLA's Eigen kernels on one thread per worker (``--xla_cpu_multi_thread_eigen=false``): the
    cluster's parallelism is its processes, and XLA's own pools would oversubscribe the cores.
    The thread flag is checked against this jaxlib (:func:`homtrack.core.xla.accepted_flags`), so a
    release that drops it costs a warning, not the workers. The worker's ``XLA_FLAGS`` start with
    this process's (which this process's XLA accepted when it started): a flag that changes XLA's code
    generation (``--xla_cpu_use_fusion_emitters=false``, say) changes the last bits of the
    results, and a study's report is the same wherever its shards ran only when every process
    compiles alike. For the same reason the worker compiles at this process's optimisation level
    (``jax_disable_most_optimizations``, which moves the last bits too). The threading flags
    change no result.
    """
    own = " ".join(accepted_flags(tuple(_WORKER_THREADS["XLA_FLAGS"].split())))
    flags = f"{os.environ.get('XLA_FLAGS', '')} {own}".strip()
    low = jax.config.read("jax_disable_most_optimizations")
    return {**_WORKER_THREADS, "XLA_FLAGS": flags, "JAX_DISABLE_MOST_OPTIMIZATIONS": "1" if low else "0"}


@dataclasses.dataclass(frozen=True)
class Plan:
    """Everything a worker needs to compute any shard of a study: plain data, picklable.

    ``gains`` is ``None`` (the system's own) or ``(kp, kd)`` for :meth:`System.with_gains`. A
    ``shard_size`` below ``settings.chunk`` becomes the chunk (one compiled chunk per shard)."""

    system: str
    controllers: tuple[str, ...]
    speeds: tuple[float, ...]
    num: int
    seed: int = 0
    settings: Settings = Settings()
    perturbations: Perturbations = Perturbations()
    shard_size: int = SHARD_SIZE
    gains: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if self.system not in SYSTEMS:
            raise ValueError(f"system must be one of {sorted(SYSTEMS)}, got {self.system!r}")
        if self.num < 1:
            raise ValueError(f"num must be >= 1, got {self.num}")
        if not (isinstance(self.shard_size, int) and self.shard_size >= 1):
            raise ValueError(f"shard_size must be an integer >= 1, got {self.shard_size!r}")
        # A shard is run in compiled chunks of settings.chunk states: a smaller shard is one chunk
        # of its own size (not padded to a larger one), a larger one whole chunks.
        if self.shard_size < self.settings.chunk:
            object.__setattr__(self, "settings", dataclasses.replace(self.settings, chunk=self.shard_size))
        elif self.shard_size % self.settings.chunk:
            raise ValueError(f"shard_size must be a multiple of settings.chunk ({self.settings.chunk}) or smaller than "
                             f"it, got {self.shard_size}")
        if not self.speeds or any(not (math.isfinite(s) and s >= 0) for s in self.speeds):
            raise ValueError(f"speeds must be finite and >= 0, got {self.speeds}")
        known = self.system_object().controllers
        unknown = [c for c in self.controllers if c not in known]
        if not self.controllers or unknown:
            raise ValueError(f"controllers must be among {sorted(known)} for {self.system}, got {list(self.controllers)}")

    def system_object(self) -> System:
        return system_for(self.system, self.gains)

    @property
    def shards_per_speed(self) -> int:
        return -(-self.num // self.shard_size)

    def tasks(self) -> list[tuple[int, int]]:
        """Every ``(speed index, shard)`` of the study, in report order."""
        return [(si, s) for si in range(len(self.speeds)) for s in range(self.shards_per_speed)]

    def shard_len(self, s: int) -> int:
        return min(self.shard_size, self.num - s * self.shard_size)

    def shard_inputs(self, si: int, s: int) -> tuple[tuple[Any, Any], dict[str, Any]]:
        """The initial states and perturbation draws of shard ``s`` at speed index ``si``."""
        system, m = self.system_object(), self.shard_len(s)
        root = jax.random.key(self.seed)
        state = system.sample(jax.random.fold_in(jax.random.fold_in(root, si), s), self.shard_size, self.speeds[si])
        draws = self.perturbations.draws(jax.random.fold_in(jax.random.fold_in(root, 10_000 + si), s),
                                         self.shard_size, system)
        return jax.tree_util.tree_map(lambda a: a[:m], (state, draws))

    def describe(self) -> dict:
        """The fingerprint a checkpoint is written under (JSON, with the package version)."""
        return {"system": self.system, "controllers": list(self.controllers), "speeds": list(self.speeds),
                "num": self.num, "seed": self.seed, "settings": dataclasses.asdict(self.settings),
                "perturbations": dataclasses.asdict(self.perturbations), "shard_size": self.shard_size,
                "gains": None if self.gains is None else list(self.gains), "version": __version__}


@functools.lru_cache(maxsize=64)
def system_for(name: str, gains: tuple[float, float] | None = None) -> System:
    """The system ``name`` of :data:`SYSTEMS` with ``gains`` (``None``: its own), built once per
    process (a worker reuses it, and with it the compiled rollouts, across shards)."""
    system = SYSTEMS[name]()
    return system if gains is None else system.with_gains(*gains)


def compute_shard(plan: Plan, si: int, s: int, *, device=None, guard=None) -> dict[str, np.ndarray]:
    """Shard ``s`` at speed index ``si``: ``{"<controller>/<metric>": (m,), "draws/<name>": (m, ...)}``.

    Controllers run in an order rotated by the shard index, so threads that start on different
    shards want different programs first; ``guard(plan, controller, device)`` (a context
    manager) may serialise each program's first, compiling, run."""
    system = plan.system_object()
    state, draws = plan.shard_inputs(si, s)
    out = {f"draws/{k}": np.asarray(v) for k, v in draws.items()}
    cs = plan.controllers
    for j in range(len(cs)):
        c = cs[(s + j) % len(cs)]
        with guard(plan, c, device) if guard is not None else contextlib.nullcontext():
            metrics = run_cell(system, c, plan.settings, state, progress=False, perturbations=plan.perturbations,
                               draws=draws, threads=1, device=device)
        out.update({f"{c}/{k}": v for k, v in metrics.items()})
    return out


class Checkpoint:
    """A folder of finished shards of one plan (``plan.json`` and ``shard_<si>_<s>.npz``)."""

    def __init__(self, path: str | os.PathLike, plan: Plan) -> None:
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        meta, want = self.path / "plan.json", plan.describe()
        if meta.exists():
            have = json.loads(meta.read_text())
            if have != want:
                changed = [f"{k}: {have.get(k)!r} -> {want.get(k)!r}" for k in sorted(set(have) | set(want))
                           if have.get(k) != want.get(k)]
                raise ValueError(f"checkpoint {str(self.path)!r} holds shards of a different study ({'; '.join(changed)}); "
                                 "use another checkpoint folder, or delete this one to start afresh")
        else:
            _atomic_write(meta, json.dumps(want, indent=2).encode())

    def file(self, si: int, s: int) -> Path:
        return self.path / f"shard_{si}_{s}.npz"

    def finished(self) -> set[tuple[int, int]]:
        out = set()
        for f in self.path.glob("shard_*_*.npz"):
            si, s = f.stem.split("_")[1:]
            out.add((int(si), int(s)))
        return out

    def load(self, si: int, s: int) -> dict[str, np.ndarray]:
        with np.load(self.file(si, s)) as z:
            return {k: z[k] for k in z.files}

    def save(self, si: int, s: int, result: dict[str, np.ndarray]) -> None:
        import io

        buf = io.BytesIO()
        np.savez(buf, **result)
        _atomic_write(self.file(si, s), buf.getvalue())


def _atomic_write(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


class _CompileOnce:
    """``guard(plan, controller, device)``: the first run of each program (system, gains,
    settings, perturbations, controller, device), which compiles,
    holds one lock shared by all of them, so two threads never compile the same program twice
    and at most one thread compiles at a time (a compilation already uses every core)."""

    def __init__(self) -> None:
        self.done: set = set()
        self.lock = threading.Lock()

    @contextlib.contextmanager
    def __call__(self, plan: Plan, controller: str, device) -> Iterator[None]:
        key = (plan.system, plan.gains, plan.settings, plan.perturbations, controller, device)
        if key in self.done:
            yield
            return
        with self.lock:
            yield
            self.done.add(key)


def resolve_devices(devices) -> list | None:
    """``None`` (the default device), ``"all"`` (``jax.devices()``), a count, or a list of devices."""
    if devices is None:
        return None
    have = jax.devices()
    if devices == "all":
        return list(have)
    if isinstance(devices, int) or (isinstance(devices, str) and devices.isdigit()):
        k = int(devices)
        if not 1 <= k <= len(have):
            raise ValueError(f"devices must be between 1 and the {len(have)} devices JAX sees, got {k}")
        return list(have[:k])
    if isinstance(devices, (list, tuple)) and devices:
        return list(devices)
    raise ValueError(f"devices must be None, 'all', a count or a list of jax devices, got {devices!r}")


def dask_client(spec):
    """``(client, owned)`` for ``"local:K"``, ``"tcp://HOST:PORT"`` or a ``distributed.Client``."""
    try:
        import distributed
    except ImportError:
        raise ValueError("dask needs the dask extra: pip install 'homtrack[dask]'") from None
    if isinstance(spec, distributed.Client):
        return spec, False
    if isinstance(spec, str) and spec.startswith("local:"):
        k = spec.split(":", 1)[1]
        if not k.isdigit() or int(k) < 1:
            raise ValueError(f"dask must be 'local:K' with K >= 1 worker processes, got {spec!r}")
        cluster = distributed.LocalCluster(n_workers=int(k), threads_per_worker=1, processes=True,
                                           dashboard_address=None, env=worker_env(), silence_logs=40)
        return distributed.Client(cluster), True
    if isinstance(spec, str) and spec.startswith(("tcp://", "tls://")):
        return distributed.Client(spec), True
    raise ValueError(f"dask must be 'local:K', 'tcp://HOST:PORT' or a distributed.Client, got {spec!r}")


@dataclasses.dataclass
class Tally:
    """How many shards a run computed and how many it read back from a checkpoint."""

    total: int = 0
    computed: int = 0
    from_checkpoint: int = 0
    placement: dict[str, int] = dataclasses.field(default_factory=dict)
    """Shards computed per device (``"cpu:0"``, ...), when the shards ran on ``devices``."""


def run_plans(plans: list[Plan], *, checkpoints: list[Checkpoint | None] | None = None, dask=None, devices=None,
              progress: bool = True, label: str = "") -> tuple[list[dict[tuple[int, int], dict]], Tally]:
    """Every shard of every plan, wherever they run; ``([{(si, s): shard result}], tally)``."""
    checkpoints = checkpoints or [None] * len(plans)
    if dask is not None and devices is not None:
        raise ValueError("give dask or devices, not both (a Dask worker uses the devices its process sees)")
    devs = resolve_devices(devices)
    results: list[dict] = [{} for _ in plans]
    todo: list[tuple[int, int, int]] = []
    tally = Tally()
    for p, (plan, ck) in enumerate(zip(plans, checkpoints)):
        done = ck.finished() if ck is not None else set()
        for si, s in plan.tasks():
            tally.total += 1
            if (si, s) in done:
                results[p][(si, s)] = ck.load(si, s)
                tally.from_checkpoint += 1
            else:
                todo.append((p, si, s))
    if not todo:
        return results, tally
    client, owned = dask_client(dask) if dask is not None else (None, False)  # a bad spec fails here
    states = sum(plans[p].shard_len(s) * len(plans[p].controllers) for p, _, s in todo)
    bar = Progress(states, label or plans[0].system) if progress else None
    finished = 0

    def store(p, si, s, result):
        nonlocal finished
        results[p][(si, s)] = result
        if checkpoints[p] is not None:
            checkpoints[p].save(si, s, result)
        tally.computed += 1
        finished += plans[p].shard_len(s) * len(plans[p].controllers)
        if bar is not None:
            bar.update(finished)

    if client is not None:
        import distributed

        try:
            futures = {client.submit(compute_shard, plans[p], si, s, pure=False): (p, si, s) for p, si, s in todo}
            for fut in distributed.as_completed(futures):
                store(*futures[fut], fut.result())
        finally:
            if owned:
                cluster = client.cluster
                client.close()
                if cluster is not None:
                    cluster.close()
        return results, tally
    guard, lock = _CompileOnce(), threading.Lock()
    pool_devices: queue.Queue = queue.Queue()
    for d in devs or [None] * (os.cpu_count() or 1):
        pool_devices.put(d)

    def work(task):
        p, si, s = task
        device = pool_devices.get()
        try:
            out = compute_shard(plans[p], si, s, device=device, guard=guard)
            if device is not None:
                with lock:
                    name = f"{device.platform}:{device.id}"
                    tally.placement[name] = tally.placement.get(name, 0) + 1
            return out
        finally:
            pool_devices.put(device)

    with concurrent.futures.ThreadPoolExecutor(pool_devices.qsize()) as pool:
        futures = {pool.submit(work, t): t for t in todo}
        pending = set(futures)
        try:
            for fut in concurrent.futures.as_completed(futures):
                pending.discard(fut)
                store(*futures[fut], fut.result())
        except KeyboardInterrupt:
            _finish_in_flight(pool, futures, pending, store)
            raise
    return results, tally


def _finish_in_flight(pool, futures: dict, pending: set, store) -> None:
    """After a Ctrl-C: start no other shard, and keep (checkpoint) those already running, which
    cannot be stopped mid-call and which the pool would wait for anyway; a second Ctrl-C stops
    the keeping."""
    pool.shutdown(wait=False, cancel_futures=True)
    # a future cancelled in the queue is never marked done, so as_completed must not wait on it
    running = [fut for fut in pending if not fut.cancelled()]
    with contextlib.suppress(KeyboardInterrupt):
        for fut in concurrent.futures.as_completed(running):
            if fut.exception() is None:
                store(*futures[fut], fut.result())


def gather(plan: Plan, shards: dict[tuple[int, int], dict], si: int, prefix: str) -> dict[str, np.ndarray]:
    """The per-state arrays ``prefix/<name>`` of speed index ``si``, shards in order: ``(num, ...)``."""
    parts = [shards[(si, s)] for s in range(plan.shards_per_speed)]
    names = [k.split("/", 1)[1] for k in parts[0] if k.startswith(prefix + "/")]
    return {n: np.concatenate([part[f"{prefix}/{n}"] for part in parts]) for n in names}


def states_at(plan: Plan, si: int, indices: np.ndarray):
    """The initial states of the study's global indices ``indices`` at speed index ``si``
    (regenerated from their shards)."""
    indices = np.asarray(indices, dtype=int)
    pieces = {}
    for s in sorted(set((indices // plan.shard_size).tolist())):
        pieces[s] = plan.shard_inputs(si, s)[0]
    picked = [jax.tree_util.tree_map(lambda a, i=i: np.asarray(a)[i % plan.shard_size], pieces[i // plan.shard_size])
              for i in indices.tolist()]
    if not picked:
        example = plan.shard_inputs(si, 0)[0]
        return jax.tree_util.tree_map(lambda a: np.asarray(a)[:0], example)
    return jax.tree_util.tree_map(lambda *xs: np.stack(xs), *picked)
