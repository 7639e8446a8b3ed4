"""Explicit Runge-Kutta methods as Butcher tableaux.

A method is its tableau; :func:`rk_step` is the whole algorithm. The vector field takes a
*stage context* rather than a time, so a caller can attach data shared by all states at a
stage (the lifted reference) and compute it once per distinct stage node ``c_i``.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp

PyTree = Any


@dataclasses.dataclass(frozen=True)
class ButcherTableau:
    """``a`` (strictly lower triangular rows), weights ``b``, nodes ``c``; ``order`` as stated."""

    a: tuple[tuple[float, ...], ...]
    b: tuple[float, ...]
    c: tuple[float, ...]
    order: int

    def __post_init__(self) -> None:
        s = len(self.b)
        if len(self.c) != s or len(self.a) != s or any(len(r) != i for i, r in enumerate(self.a)):
            raise ValueError("tableau: a must have rows of length 0..s-1 and len(b) == len(c) == s")


EULER = ButcherTableau(a=((),), b=(1.0,), c=(0.0,), order=1)
MIDPOINT = ButcherTableau(a=((), (0.5,)), b=(0.0, 1.0), c=(0.0, 0.5), order=2)
RK4 = ButcherTableau(
    a=((), (0.5,), (0.0, 0.5), (0.0, 0.0, 1.0)),
    b=(1 / 6, 1 / 3, 1 / 3, 1 / 6),
    c=(0.0, 0.5, 0.5, 1.0),
    order=4,
)


def rk_step(
    tableau: ButcherTableau,
    vector_field: Callable[[Any, PyTree], PyTree],
    stage_context: Callable[[float], Any],
    y: PyTree,
    h: float | jax.Array,
    *,
    unroll: bool = True,
) -> PyTree:
    """One explicit RK step ``y -> y + h sum_i b_i k_i``, ``k_i = f(ctx(c_i), y + h sum_j a_ij k_j)``.

    ``stage_context(c)`` is called once per distinct node ``c`` (at trace time), e.g.
    ``lambda c: t + c * h`` for an ordinary ODE ``f(t, y)``.

    ``unroll=False`` traces ``vector_field`` once and loops over the stages with ``lax.scan``
    (same arithmetic): for an expensive field, such as Theorem 1 by autodiff, compilation is
    then about s times cheaper. The field's output must have the structure of ``y``.
    """
    if not unroll:
        return _rk_step_rolled(tableau, vector_field, stage_context, y, h)
    contexts: dict[float, Any] = {}
    ks: list[PyTree] = []
    for row, ci in zip(tableau.a, tableau.c):
        if ci not in contexts:
            contexts[ci] = stage_context(ci)
        yi = y
        for aij, kj in zip(row, ks):
            if aij != 0.0:
                yi = jax.tree_util.tree_map(lambda u, k, a=aij: u + (h * a) * k, yi, kj)
        ks.append(vector_field(contexts[ci], yi))
    incr = jax.tree_util.tree_map(lambda *k: sum(bi * ki for bi, ki in zip(tableau.b, k)), *ks)
    return jax.tree_util.tree_map(lambda u, d: u + h * d, y, incr)


def _rk_step_rolled(tableau, vector_field, stage_context, y, h):
    s = len(tableau.b)
    contexts: dict[float, Any] = {}
    for ci in tableau.c:
        if ci not in contexts:
            contexts[ci] = stage_context(ci)
    stage_ctx = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *(contexts[ci] for ci in tableau.c))
    A = jnp.asarray([list(row) + [0.0] * (s - len(row)) for row in tableau.a])
    ks0 = jax.tree_util.tree_map(lambda u: jnp.zeros((s, *jnp.shape(u)), jnp.result_type(u)), y)

    def stage(ks, xs):
        i, a_row, ctx = xs
        yi = jax.tree_util.tree_map(lambda u, k: u + h * jnp.tensordot(a_row, k, axes=1), y, ks)
        k = vector_field(ctx, yi)
        return jax.tree_util.tree_map(lambda K, ki: K.at[i].set(ki), ks, k), None

    ks, _ = jax.lax.scan(stage, ks0, (jnp.arange(s), A, stage_ctx))
    b = jnp.asarray(tableau.b)
    return jax.tree_util.tree_map(lambda u, K: u + h * jnp.tensordot(b, K, axes=1), y, ks)
