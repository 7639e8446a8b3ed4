"""The simulation layer's driver, shared by every family's batch simulator.

The formulas of the paper are written for one state; this module decides only the layout
(:func:`run_blocks`): time runs in blocks of about :data:`BLOCK_STEPS` steps; for each block the
reference (a lift on S^n, a group curve on a Lie group) is tabulated once at the RK stage times
(:data:`NODES`, :func:`stage_times`) and shared by every state; states advance through the table
(:func:`scan_table`, :func:`stage_row`) in chunks stored structure-of-arrays, on one thread per
CPU (XLA runs each call on its calling thread). Saving every ``save_every`` steps is an outer
scan, so memory is O(N) plus the saved samples.
"""

from __future__ import annotations

import concurrent.futures
import functools
import os
import sys
import time

import jax
import jax.numpy as jnp

from homtrack.core.integrators import RK4
from homtrack.core.shapes import Array

NODES: tuple[float, ...] = tuple(sorted(set(RK4.c)))
"""The distinct RK4 stage nodes ``c``: a table row holds the reference data at ``t + c dt``."""


def stage_times(t0: Array, dt: Array, num_steps: int) -> Array:
    """``(num_steps, len(NODES))`` RK stage times ``t0 + (k + c) dt``."""
    k = jnp.arange(num_steps, dtype=dt.dtype)[:, None]
    return t0 + dt * (k + jnp.asarray(NODES, dtype=dt.dtype))


def stage_row(ctx, c: float):
    """The entry for node ``c`` of one step's table row ``ctx`` (leaves ``(len(NODES), ...)``):
    the stage context that :func:`homtrack.core.integrators.rk_step` asks for."""
    i = NODES.index(c)
    return jax.tree_util.tree_map(lambda x: x[i], ctx)


def scan_table(step, y, table, save_every: int):
    """Advance ``y`` through a table block with ``step(ctx, y) -> y`` (``ctx`` one step's row);
    the block's leaves are ``(m save_every, len(NODES), ...)``. Returns the final ``y`` and
    ``m`` samples of it, one every ``save_every`` steps."""
    blocks = jax.tree_util.tree_map(lambda x: x.reshape((-1, save_every) + x.shape[1:]), table)

    def inner(y, ctx):
        return step(ctx, y), None

    def outer(y, ctx_block):
        y, _ = jax.lax.scan(inner, y, ctx_block)
        return y, y

    return jax.lax.scan(outer, y, blocks)


# Steps per time block: the lift table of a block (3 stage nodes x 27 numbers per step) is
# shared by all chunks and stays small (~0.7 MB), while each chunk call does enough work
# (block x chunk state-steps) to hide its dispatch.
BLOCK_STEPS = 1024


def block_sizes(num_samples: int, save_every: int) -> tuple[int, int]:
    """``(num_blocks, m)``: the fewest blocks of at most about :data:`BLOCK_STEPS` steps that
    cover ``num_samples`` samples, all of ``m`` samples. Equal blocks compile once; a remainder
    block would compile a second program (seconds) to save at most ``num_blocks - 1`` samples'
    work (for 2500 steps: three blocks of 834 steps instead of 1024, 1024 and 452)."""
    per_block = max(1, BLOCK_STEPS // save_every)
    num_blocks = max(1, -(-num_samples // per_block))
    return num_blocks, -(-num_samples // num_blocks)


class Progress:
    """A minimal stderr progress bar (no dependency).

    It prints a line at once (``compiling ...``: the first update includes the compilation, which
    can take seconds), and estimates the remaining time only from the work measured after the
    first update, so compilation does not inflate the estimate."""

    def __init__(self, total: int, label: str) -> None:
        self.total, self.label, self.start = total, label, time.perf_counter()
        self.first: tuple[float, int] | None = None
        sys.stderr.write(f"{label}: compiling and starting ...")
        sys.stderr.flush()

    def update(self, done: int) -> None:
        now = time.perf_counter()
        frac = done / self.total
        el = now - self.start
        if self.first is None:
            self.first = (now, done)
            eta = "  --- s" if done < self.total else "    0 s"
        else:
            t1, d1 = self.first
            rate = (done - d1) / max(now - t1, 1e-9)
            eta = f"{(self.total - done) / rate:5.1f} s" if rate > 0 else "  --- s"
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\r{self.label} {100 * frac:5.1f}% |{bar:<30}| {el:6.1f} s, eta {eta}      ")
        if done >= self.total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def chunk_size(N: int, chunk: int, workers: int | None = None) -> int:
    """The chunk :func:`run_blocks` uses for ``N`` states: at most ``chunk``, and small enough to
    keep every worker busy, but not so small that dispatch dominates (at least 128)."""
    workers = workers or os.cpu_count() or 1
    return min(chunk, N, max(128, -(-N // workers)))


@functools.partial(jax.jit, static_argnames=("chunk",))
def _take_chunk(x: Array, lo: Array, *, chunk: int) -> Array:
    """States ``lo .. lo + chunk`` of ``x (N, *s)``, structure-of-arrays: ``(*s, chunk)``."""
    return jnp.moveaxis(jax.lax.dynamic_slice_in_dim(x, lo, chunk, 0), 0, -1)


@functools.partial(jax.jit, static_argnames=("num_samples",))
def _sample_buffer(x0: Array, *, num_samples: int) -> Array:
    """``(num_samples + 1, N, *s)`` with the initial states ``x0 (N, *s)`` as sample 0."""
    return jnp.zeros((num_samples + 1,) + x0.shape, x0.dtype).at[0].set(x0)


@functools.partial(jax.jit, static_argnames=("keep", "n"), donate_argnums=(0,))
def _write_samples(out: Array, samples: Array, row: Array, lo: Array, *, keep: int, n: int) -> Array:
    """Write a chunk's first ``keep`` samples of its first ``n`` states (``samples (m, *s,
    chunk)``) into rows ``row ..`` and states ``lo ..`` of ``out (T, N, *s)``, in place (the
    buffer is donated, so no copy of ``out`` is made)."""
    part = jnp.moveaxis(samples[:keep, ..., :n], -1, 1)
    start = (row, lo) + (0,) * (out.ndim - 2)
    return jax.lax.dynamic_update_slice(out, part, start)


def run_blocks(block, states, *, num_samples: int, save_every: int, chunk: int, workers: int | None,
               progress: bool):
    """The simulation layer's driver: time in blocks, states in chunks on threads.

    ``states``: a pytree whose leaves have a leading state axis ``N``. They are cut into chunks
    of at most ``chunk`` states (the last padded with copies of state 0, so that one compilation
    serves all), stored structure-of-arrays (the state axis moved last). Time is cut the same
    way: into blocks of equal length ``m`` samples (:func:`block_sizes`; at most about
    :data:`BLOCK_STEPS` steps), the last one running a few samples past the horizon that are
    then dropped, so that any horizon compiles one block. For each block, ``block(done, m)`` returns
    ``(advance, shared)``: ``advance(chunk_states) -> (chunk_states, samples)`` with samples'
    leaves ``(m, ..., chunk)``, and ``shared``, the block's reference samples (leaves ``(m, ...)``).
    ``advance`` may donate (consume) the chunk states it is given. The chunks of a block run
    ``workers`` at a time on threads (default: one per CPU).

    Memory: the chunks hold one copy of the states; each chunk's samples are written into the
    preallocated result in place as soon as the chunk is done, so the peak is about the states,
    the result and ``workers`` chunks' samples (measured in ``make bench``).

    Returns the samples with leaves ``(T, N, ...)`` (the initial states first) and the shared
    samples concatenated over blocks (``(T - 1, ...)``).
    """
    leaves, treedef = jax.tree_util.tree_flatten(states)
    N = leaves[0].shape[0]
    workers = workers or os.cpu_count() or 1
    chunk = chunk_size(N, chunk, workers)
    num_chunks = -(-N // chunk)
    starts = [i * chunk for i in range(num_chunks)]
    sizes = [min(chunk, N - lo) for lo in starts]

    def cut(x, lo, n):  # the last chunk is padded with copies of state 0
        if n == chunk:
            return _take_chunk(x, lo, chunk=chunk)
        return jnp.moveaxis(jnp.concatenate([x[lo:], jnp.repeat(x[:1], chunk - n, 0)]), 0, -1)

    chunks = [jax.tree_util.tree_unflatten(treedef, [cut(x, lo, n) for x in leaves]) for lo, n in zip(starts, sizes)]
    out = [_sample_buffer(x, num_samples=num_samples) for x in leaves]
    num_blocks, m = block_sizes(num_samples, save_every)
    bar = Progress(num_samples, "simulating") if progress else None
    pool = concurrent.futures.ThreadPoolExecutor(min(workers, num_chunks)) if workers > 1 and num_chunks > 1 else None
    shared, done = [], 0

    def write(i, samples):
        keep = min(m, num_samples - done)
        for k, s in enumerate(jax.tree_util.tree_leaves(samples)):
            out[k] = _write_samples(out[k], s, 1 + done, starts[i], keep=keep, n=sizes[i])

    try:
        for _ in range(num_blocks):
            advance, ref_samples = block(done, m)
            if pool is None:
                for i in range(num_chunks):
                    chunks[i], samples = advance(chunks[i])
                    write(i, samples)
            else:
                futures = {pool.submit(lambda y: jax.block_until_ready(advance(y)), chunks[i]): i
                           for i in range(num_chunks)}
                for f in concurrent.futures.as_completed(futures):
                    i = futures.pop(f)
                    chunks[i], samples = f.result()
                    write(i, samples)
                    del f, samples
            shared.append(ref_samples)
            done += m
            if bar is not None:
                jax.block_until_ready(out)
                bar.update(min(done, num_samples))
    finally:
        if pool is not None:
            pool.shutdown()

    shared = jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs)[:num_samples], *shared)
    return jax.tree_util.tree_unflatten(treedef, out), shared
