"""Shared test set-up: float64 everywhere, seeded randomness, hypothesis profile."""

import os

# No on-disk XLA cache: with jaxlib 0.10.2 it crashed three full runs here over two sessions,
# each in a different test and none reproducible in isolation (two crashes while writing an
# entry, in compilation_cache.put_executable_and_time; one segmentation fault while reading one,
# in get_executable_and_time). A run that saves minutes and fails at random is worse than a
# slower one that does not.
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
