"""Reference trajectories as exports: a JAX reference ``t -> sample`` as a C function of ``t``.

The sample comes out in exactly the layout the tracker exports of :mod:`homtrack.codegen.exports`
take as their ``sample`` input, so firmware feeds one into the other without rearranging:

* S^n, ``reference(t) -> (q_d, q_d_dot, q_d_ddot)``: ``[q_d, q_d_dot, q_d_ddot]``, ``(3, n+1)``;
* a Lie group, ``reference(t) -> (g_d, xi_d, xi_d_dot)``: ``[g_d (exports.element_layout),
  xi_d (dim), xi_d_dot (dim)]``.

Whatever the reference is made of is baked in as constants: an analytic curve's parameters, a
spline's knots, coefficients and control points. A spline's segment search (``searchsorted``
over its knots) becomes a selection over the segments in the generated code (the translator's
symbolic-index rule), so the C is branch-free and its cost grows with the number of knots.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.codegen import exports
from homtrack.codegen.emit import Port
from homtrack.codegen.exports import NONFINITE_INPUT, NONFINITE_OUTPUT, OK, Export

KINDS = ("sphere", "lie")


def _flat_sample(kind: str, group, sample) -> jax.Array:
    if kind == "sphere":
        q, v, a = sample
        return jnp.concatenate([jnp.ravel(q), jnp.ravel(v), jnp.ravel(a)])
    g, xi, xi_dot = sample
    parts = g if isinstance(g, tuple) else (g,)
    return jnp.concatenate([*(jnp.ravel(p) for p in parts), jnp.ravel(xi), jnp.ravel(xi_dot)])


def reference(fn: Callable, kind: str, *, n: int | None = None, group=None, prefix: str | None = None,
              t_example: float = 0.0, name: str | None = None) -> Export:
    """The reference ``fn`` as an export ``int <prefix>(const real t[1], real sample[.], real work[.])``.

    Args:
        fn: ``fn(t)`` in ``jax.numpy`` for a scalar time ``t`` (s): ``(q_d, q_d_dot, q_d_ddot)``
            each ``(n+1,)`` (``kind="sphere"``; 1/s, 1/s^2 for the rates) or ``(g_d, xi_d,
            xi_d_dot)`` (``kind="lie"``; ``g_d`` a group element, a tuple for a product, the
            body velocity ``(dim,)`` and its derivative). The shipped analytic curves,
            :class:`~homtrack.splines.SphereSpline` and :class:`~homtrack.splines.GroupSpline`
            all qualify.
        kind: ``"sphere"`` or ``"lie"``.
        n: the sphere's dimension (default ``fn.n``); group: the group (default ``fn.group``).
        prefix: the C function's name (default ``homtrack_ref_<name>``, ``name`` default the
            class name of ``fn``, lower case).
        t_example: a time at which ``fn`` is finite; its sample is the output of a refused call.

    Returns:
        The export; its ``fn(t (1,)) -> (sample, status)``. Status 0 ok, 1 a non-finite ``t``,
        4 a non-finite sample (then the output is the sample at ``t_example``, so a caller that
        ignores the status still gets a point on the manifold).
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    if kind == "sphere":
        n = int(getattr(fn, "n")) if n is None else int(n)
        d = n + 1
        size = 3 * d
        layout = f"[q_d ({d}), q_d_dot ({d}), q_d_ddot ({d})]: unit q_d, its rates (1/s, 1/s^2)"
        shape: tuple[int, ...] = (3, d)
    else:
        group = getattr(fn, "group") if group is None else group
        size = exports.element_size(group) + 2 * group.dim
        layout = (f"[g_d ({exports.element_layout(group)}), xi_d ({group.dim}), xi_d_dot ({group.dim})]: the "
                  "element, its body velocity and acceleration")
        shape = (size,)
    t0 = float(t_example)
    # The refused call's output: computed once here, a constant in the generated code.
    held = np.asarray(_flat_sample(kind, group, jax.jit(fn)(jnp.asarray(t0))), dtype=float)
    if held.shape != (size,) or not np.all(np.isfinite(held)):
        raise ValueError(f"the reference at t_example={t0} must be finite with {size} entries in all, got "
                         f"{held.shape} entries" + ("" if held.shape != (size,) else " (non-finite)"))

    def step(t):
        finite_t = jnp.isfinite(t[0])
        s = _flat_sample(kind, group, fn(jnp.where(finite_t, t[0], t0)))
        finite_s = jnp.all(jnp.isfinite(s))
        status = jnp.where(~finite_t, NONFINITE_INPUT, jnp.where(finite_s, OK, NONFINITE_OUTPUT))
        return jnp.where(status == OK, s, held), status.astype(float)

    label = name or type(fn).__name__.lower()
    label = "".join(ch for ch in label if ch.isalnum() or ch == "_") or "curve"
    prefix = prefix or f"homtrack_ref_{label}"
    title = f"The reference {type(fn).__name__} as a function of time: its sample in the tracker exports' layout"
    return Export(prefix, title, step, (Port("t", (1,), "time (s)"),), (Port("sample", shape, layout),),
                  f"{type(fn).__module__}.{type(fn).__qualname__}", (np.array([t0]),))
