"""The pieces every export shares: the :class:`Export` record, the status codes, and the guard.

Every export is ``step(state, sample, measurement, gains) -> (output, new_state, status)``
written in ``jax.numpy`` around the same functions the Python trackers call, plus the guard a
firmware needs (the Python API's tolerance policy, :mod:`homtrack.core.validation`):

* every input finite, else :data:`NONFINITE_INPUT`;
* the measurement and the sample on the manifold to ``validation.MANIFOLD_TOL`` and then
  projected (the unit sphere and its tangent space; the nearest rotation, by two Newton-Schulz
  steps, which reach the polar factor to round-off from within the tolerance), else
  :data:`OFF_MANIFOLD`;
* positive scalar gains, else :data:`BAD_GAINS`; a finite output, else :data:`NONFINITE_OUTPUT`.

A refused step returns the last good output (kept in the state) and leaves the state as it was.
The same function runs in JAX (:attr:`Export.fn`), in CasADi and in C: the tests compare them.

This module knows no family: the families' exports (:mod:`homtrack.sphere.native`,
:mod:`homtrack.lie.native`, :mod:`homtrack.codegen.exports`) build on it, so a family's tracker can
reach its C backend without the code generator reaching back into the family.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.codegen.emit import Port
from homtrack.core import validation


OK = 0
NONFINITE_INPUT = 1
OFF_MANIFOLD = 2
BAD_GAINS = 3
NONFINITE_OUTPUT = 4
STATUS_DOC = ("0 ok (input within the tolerance was projected and used); 1 a non-finite input; 2 a "
              "measurement or sample off the manifold beyond the tolerance; 3 gains not positive; "
              "4 a non-finite output for finite input. On any nonzero status the outputs are the last "
              "good output and the state unchanged.")
STATUS_NAMES = {OK: "ok", NONFINITE_INPUT: "non-finite input", OFF_MANIFOLD: "off the manifold",
                BAD_GAINS: "gains not positive", NONFINITE_OUTPUT: "non-finite output"}


@dataclasses.dataclass(frozen=True)
class Export:
    """One generated C function ``int <prefix>(inputs..., outputs..., work)``.

    ``fn`` takes the inputs' flat arrays (in order) and returns the outputs' flat arrays and the
    status (a scalar); ``inputs``/``outputs`` document the layout. ``example`` gives inputs of
    the right shapes (a valid point: the translation traces there)."""

    prefix: str
    title: str
    fn: Callable
    inputs: tuple[Port, ...]
    outputs: tuple[Port, ...]
    provenance: str
    example: tuple[np.ndarray, ...]

    def __call__(self, *args):
        return self.fn(*args)


# --- guards -------------------------------------------------------------------------------

def _all_finite(*xs) -> jax.Array:
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in xs]))


def _sphere_point(q: jax.Array, v: jax.Array):
    """``(q, v)`` projected to TS^n and the distance that decides refusal, as
    ``homtrack.sphere.tracker._checked_state`` measures it."""
    qq, vv, qv = q @ q, v @ v, q @ v
    norm = jnp.sqrt(qq)
    off = jnp.maximum(jnp.abs(norm - 1.0) / validation.UNIT_TOL,
                      jnp.abs(qv) / norm / (validation.TANGENT_TOL * jnp.maximum(1.0, jnp.sqrt(vv))))
    return q / norm, v - (qv / qq) * q, off


def _rotation(R: jax.Array):
    """The nearest rotation to ``R`` (two Newton-Schulz steps) and ``max|R^T R - I| / tol``
    (infinite for a reflection)."""
    eye = jnp.eye(R.shape[-1], dtype=R.dtype)
    err = jnp.max(jnp.abs(R.T @ R - eye))
    det = _det(R)
    off = jnp.where(det > 0, err / validation.ROTATION_TOL, jnp.inf)
    for _ in range(2):
        R = 0.5 * R @ (3.0 * eye - R.T @ R)
    return R, off


def _det(R: jax.Array) -> jax.Array:
    if R.shape == (2, 2):
        return R[0, 0] * R[1, 1] - R[0, 1] * R[1, 0]
    return jnp.dot(R[0], jnp.cross(R[1], R[2]))


def _guarded(status_in: jax.Array, compute: Callable, held: Sequence[jax.Array]):
    """``compute()`` where ``status_in`` is OK and its outputs finite, else ``held``; and the status."""
    outs = compute()
    finite_out = _all_finite(*outs)
    status = jnp.where(status_in != OK, status_in, jnp.where(finite_out, OK, NONFINITE_OUTPUT))
    good = status == OK
    return [jnp.where(good, o, h) for o, h in zip(outs, held)], status.astype(float)


def _status(finite: jax.Array, off: jax.Array, gains_ok: jax.Array) -> jax.Array:
    return jnp.where(~finite, NONFINITE_INPUT,
                     jnp.where(off > 1.0, OFF_MANIFOLD, jnp.where(gains_ok, OK, BAD_GAINS)))


def _safe(ok: jax.Array, x: jax.Array, fallback: jax.Array) -> jax.Array:
    """``x`` where ``ok``, else a harmless value: the computation on refused input stays finite
    (both branches of a ``where`` are computed, in C as in XLA)."""
    return jnp.where(ok, x, fallback)


def _spd_ok(M: jax.Array) -> jax.Array:
    """Symmetric (to 1e-9 of its size) with every pivot of its unpivoted elimination positive:
    positive definite, by Sylvester's criterion."""
    sym = jnp.max(jnp.abs(M - M.T)) <= 1e-9 * jnp.maximum(1.0, jnp.max(jnp.abs(M)))
    ok = sym
    A = M
    for k in range(M.shape[0]):
        piv = A[k, k]
        ok = ok & (piv > 0)
        safe = jnp.where(piv > 0, piv, 1.0)
        A = A - jnp.outer(A[:, k], A[k]) / safe
    return ok


# --- a reference evaluated inside the step ------------------------------------------------

def with_reference(step: Export, reference: Callable, flatten_sample: Callable, prefix: str | None = None) -> Export:
    """``step`` with its ``sample`` input replaced by the time ``t`` (s): the sample is
    ``flatten_sample(reference(t))``, traced into the same C function (a whole mission: the
    reference's coefficients are baked in, its time is a run-time input)."""
    names = [p.name for p in step.inputs]
    k = names.index("sample")

    def fn(*args):
        t = args[k][0]
        sample = flatten_sample(reference(t))
        finite_t = jnp.isfinite(t)
        sample = jnp.where(finite_t, sample, jnp.full(sample.shape, jnp.nan))
        return step.fn(*args[:k], sample.reshape(np.shape(step.example[k])), *args[k + 1 :])

    inputs = list(step.inputs)
    inputs[k] = Port("t", (1,), "the time (s) at which the baked-in reference is evaluated")
    example = list(step.example)
    example[k] = np.zeros(1)
    ref_name = getattr(reference, "__name__", type(reference).__name__)
    return Export(prefix or step.prefix + "_mission", step.title + f", following the reference {ref_name}", fn,
                  tuple(inputs), step.outputs, step.provenance + " with the reference traced in", tuple(example))
