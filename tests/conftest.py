"""Shared test set-up: float64 everywhere, seeded randomness, hypothesis profile."""

import os
from pathlib import Path

# One on-disk XLA cache for the whole run: the two xdist workers and every subprocess the tests
# start (demos, examples, doc snippets, the benchmark smoke) compile many of the same programs,
# eager primitives included; the second to need a program loads it instead of compiling it. The
# cache is keyed by the program, compiler options, JAX version and device, so it cannot serve
# a stale result; set JAX_COMPILATION_CACHE_DIR="" to measure without it. Only programs that
# take a second or more to compile are written: jaxlib 0.10.2's CPU executable serialisation
# aborted the process twice in full runs here (Fatal Python error: Aborted in
# compilation_cache.put_executable_and_time, not reproducible in isolation), and writing every
# eager primitive (about 3700 entries a run) multiplied the chances for little gain.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(Path(__file__).resolve().parents[1] / ".cache" / "jax"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1.0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
# Synchronous CPU dispatch, as the docs tell users with a control loop (MuJoCo's callback calls a
# compiled controller at every integrator stage); it is read when the backend starts, so here.
jax.config.update("jax_cpu_enable_async_dispatch", False)

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

# Derandomised so CI is reproducible; a failure still shrinks to a minimal example.
settings.register_profile("ci", max_examples=60, deadline=None, derandomize=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

import homtrack  # noqa: E402,F401  (also enables x64; imported here to fail fast)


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
