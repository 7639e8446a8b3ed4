"""One cell of a study: a controller run on N states of a system, in chunks, under perturbations.

:func:`run_cell` is what :func:`homtrack.study.engine.study` and :func:`~homtrack.study.engine.replay`
run per controller, and what each shard (:func:`homtrack.study.shards.compute_shard`) runs; it
lives below both so that the engine and the shards import it without importing each other.
"""

from __future__ import annotations

import concurrent.futures
import os

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core.driver import Progress
from homtrack.study.metrics import Settings
from homtrack.study.perturbations import Perturbations
from homtrack.study.systems import System


def run_cell(system: System, controller: str, settings: Settings, state, *, progress: bool = True,
             label: str = "", perturbations: Perturbations = Perturbations(),
             draws: dict | None = None, threads: int | None = None, device=None) -> dict[str, np.ndarray]:
    """All metrics for ``state`` (N states) under ``controller``, in chunks of ``settings.chunk``,
    with ``perturbations`` and their per-state ``draws`` (:meth:`Perturbations.draws`; any
    missing entry is the nominal one: no disturbance, the model's plant).

    Every chunk has ``settings.chunk`` states (a short one is padded by repeating its first
    state), so a (system, controller, settings) compiles once whatever N: a replay of a few
    saved states reuses the study's compilation. The chunks after the first run on ``threads``
    threads (default one per CPU); with ``device``, on that device."""
    g, xi = state
    n = xi.shape[0]
    draws = {**system.nominal_draws(n), **(draws or {})}
    bar = Progress(n, label or controller) if progress and n > settings.chunk else None
    chunks = []
    for start in range(0, n, settings.chunk):
        sl = slice(start, min(n, start + settings.chunk))
        chunk = (jax.tree_util.tree_map(lambda a: a[sl], g), xi[sl], {k: jnp.asarray(v)[sl] for k, v in draws.items()})
        m = sl.stop - sl.start
        if m < settings.chunk:
            pad = lambda a: jnp.concatenate([a, jnp.repeat(a[:1], settings.chunk - m, 0)])  # noqa: E731
            chunk = jax.tree_util.tree_map(pad, chunk)
        chunks.append((chunk, m))

    def run(chunk):
        if device is not None:
            chunk = jax.device_put(chunk, device)
        return system.run(controller, settings, chunk[:2], perturbations=perturbations, draws=chunk[2])

    # The first chunk compiles; the rest run on one thread per CPU (XLA runs each call on its
    # calling thread), in order.
    pieces = [run(chunks[0][0])]
    if bar is not None:
        bar.update(chunks[0][1])
    if (threads or os.cpu_count() or 1) == 1:
        pieces += [run(c) for c, _ in chunks[1:]]
        return {k: np.concatenate([p[k][:m] for p, (_, m) in zip(pieces, chunks)]) for k in pieces[0]}
    with concurrent.futures.ThreadPoolExecutor(threads or os.cpu_count() or 1) as pool:
        done = chunks[0][1]
        for out, (_, m) in zip(pool.map(lambda c: run(c[0]), chunks[1:]), chunks[1:]):
            pieces.append(out)
            done += m
            if bar is not None:
                bar.update(done)
    return {k: np.concatenate([p[k][:m] for p, (_, m) in zip(pieces, chunks)]) for k in pieces[0]}
