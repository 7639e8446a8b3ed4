"""Horizontal lifts of reference curves on S^n to SO(n+1) (Proposition 2, Remark 3).

The lift is written ``R_d(t) = sigma_j(q_d(t)) blockdiag(F(t), 1)`` in the local trivialisation of
chart ``j`` (:func:`homtrack.sphere.space.section`). With ``Omega = sigma_j^T d/dt sigma_j`` and
``Omega_f`` its f-block (top-left n x n), horizontality ``R_d^T R_d_dot in q`` is the fiber IVP
(eq. ``fiber_IVP``) ``F_dot = -Omega_f F`` on SO(n). Only this ODE is integrated, by the
fourth-order Magnus method (two Gauss points, one matrix exponential per step), so
``R_d e_n = sigma_j(q_d) e_n = q_d`` holds to round-off however coarse the step (eq.
``lift_reconstruction``): integration error only moves ``R_d`` along the fiber. Each step uses
the chart whose singularity is farther from the reference at both ends of the step, and the
fiber coordinate is re-expressed when the chart changes, ``F_k = sigma_k^T sigma_j F_j``.

Given ``R_d``, the derivatives are algebraic (``DESIGN.md``): ``v = R_d^T q_d_dot = (u, 0)``,
``xi_d = [[0, u], [-u^T, 0]]``, ``R_d_dot = R_d xi_d``; ``d/dt v = -xi_d v + R_d^T q_d_ddot`` gives
``xi_d_dot`` and ``R_d_ddot = R_d (xi_d^2 + xi_d_dot)``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core.shapes import Array, ArrayLike
from homtrack.core.so import expm_skew
from homtrack.sphere import space as sphere

Reference = Callable[[Array], tuple[Array, Array, Array]]

_GAUSS = (0.5 - math.sqrt(3.0) / 6.0, 0.5 + math.sqrt(3.0) / 6.0)


def _fiber_generator(q: Array, qdot: Array, chart: Array) -> Array:
    """``-Omega_f`` in so(n) at a reference point ``(q, qdot)``: the fiber ODE's right-hand side
    is ``this @ F``."""
    sigma, sigma_dot = jax.jvp(lambda x: sphere.section(x, chart), (q,), (qdot,))
    n = q.shape[-1] - 1
    return -(sigma.T @ sigma_dot)[:n, :n]


def magnus_times(t0: Array, h: Array) -> tuple[Array, Array, Array, Array]:
    """The times at which a Magnus step from ``t0`` of size ``h`` reads the reference: ``t0``,
    the two Gauss nodes and ``t0 + h``."""
    return t0, t0 + _GAUSS[0] * h, t0 + _GAUSS[1] * h, t0 + h


def advance(reference: Reference, Rd0: Array, t0: Array, h: Array) -> Array:
    """Advance a lift from ``(t0, Rd0)`` to ``t0 + h`` by one Magnus-4 step of the fiber IVP.

    ``Rd0``: ``(n+1, n+1)`` with ``Rd0 e_n = q_d(t0)``; ``h`` (s) may be any real, including 0
    (which returns ``Rd0`` up to round-off). Returns ``R_d(t0 + h)`` with
    ``R_d e_n = q_d(t0 + h)`` to round-off. Remark 3, eqs. ``fiber_IVP``, ``lift_reconstruction``.
    """
    return apply_step(Rd0, magnus_step(reference, t0, h))


def magnus_step(reference: Reference, t0: Array, h: Array) -> tuple[Array, Array, Array]:
    """The part of :func:`advance` that depends on the reference only, not on ``Rd0``:
    ``(sigma_j(q_d(t0)), exp(Omega), sigma_j(q_d(t0 + h)))`` for the step's chart ``j``, shapes
    ``(n+1, n+1), (n, n), (n+1, n+1)``. It can be evaluated for many steps at once (``vmap``),
    leaving only :func:`apply_step` sequential."""
    q, qdot, _ = jax.vmap(reference)(jnp.stack(magnus_times(t0, h)))
    return magnus_step_from(q, qdot, h)


def magnus_step_from(q: Array, qdot: Array, h: Array) -> tuple[Array, Array, Array]:
    """:func:`magnus_step` from the reference at :func:`magnus_times`: ``q``, ``qdot`` are
    ``(4, n+1)``. A caller that needs the reference at many times evaluates it once for all of
    them (one copy of its program in a compiled block, not one per use)."""
    q0, q1 = q[0], q[3]
    n = q0.shape[-1] - 1
    # The step's chart: the hemisphere of the reference at both ends.
    chart = jnp.where(q0[-1] + q1[-1] >= 0.0, 0, 1)
    if n == 1:
        E = jnp.eye(1, dtype=q0.dtype)
    else:
        A1 = _fiber_generator(q[1], qdot[1], chart)
        A2 = _fiber_generator(q[2], qdot[2], chart)
        Om = 0.5 * h * (A1 + A2) + (math.sqrt(3.0) / 12.0) * h * h * (A2 @ A1 - A1 @ A2)
        E = expm_skew(Om)
    return sphere.section(q0, chart), E, sphere.section(q1, chart)


def apply_step(Rd0: Array, step: tuple[Array, Array, Array]) -> Array:
    """``R_d(t0 + h)`` from ``R_d(t0)`` and a :func:`magnus_step` (the sequential part)."""
    sigma0, E, sigma1 = step
    n = Rd0.shape[-1] - 1
    # Re-embedding drops the O(eps) off-block part, so R_d e_n never drifts from q_d.
    F0 = (sigma0.T @ Rd0)[:n, :n]
    if n == 1:
        F = F0
    else:
        F = E @ F0
        # One Newton-Schulz polar step: removes the O(eps) loss of orthogonality of this step, so
        # that it does not accumulate over 1e5 steps (cost: two n x n products).
        F = 0.5 * F @ (3.0 * jnp.eye(n, dtype=F.dtype) - F.T @ F)
    return sigma1 @ sphere.embed_fiber(F)


def derivatives(Rd: Array, qd_dot: Array, qd_ddot: Array) -> tuple[Array, Array]:
    """``(R_d_dot, R_d_ddot)`` of the horizontal lift through ``Rd`` (algebraic, ``DESIGN.md``).

    ``Rd``: ``(*b, n+1, n+1)``; ``qd_dot``, ``qd_ddot``: ``(*b, n+1)``.
    """
    n = Rd.shape[-1] - 1
    v = jnp.einsum("...ji,...j->...i", Rd, qd_dot)
    xi = sphere.horizontal(v[..., :n])
    a = -jnp.einsum("...ij,...j->...i", xi, v) + jnp.einsum("...ji,...j->...i", Rd, qd_ddot)
    xi_dot = sphere.horizontal(a[..., :n])
    return Rd @ xi, Rd @ (xi @ xi + xi_dot)


def default_initial(q0: Array) -> Array:
    """A lift's default starting point ``sigma_j(q_d(t0))`` in the better chart for ``q_d(t0)``."""
    return sphere.section(q0, sphere.chart_for(q0))


@dataclasses.dataclass(frozen=True)
class SphereLift:
    """A horizontal lift ``t -> (R_d, R_d_dot, R_d_ddot)`` on a stored grid, evaluated just in time.

    Build it with :func:`homtrack.sphere.horizontal_lift`. ``lift(t)`` for a scalar ``t`` returns
    three ``(n+1, n+1)`` arrays; for an array of times of shape ``S``, three ``S + (n+1, n+1)``
    arrays. Between grid nodes the value comes from one Magnus step from the node below, so any
    time in ``t_span`` can be evaluated and ``R_d e_n = q_d`` holds to round-off everywhere.
    The grid is stored padded to a power-of-two length (``num_nodes`` entries are real) so that
    lifts of similar length share one compiled evaluator.
    """

    reference: Reference
    t_grid: Array
    Rd_grid: Array
    num_nodes: int

    @property
    def t_nodes(self) -> Array:
        """Grid times, ``(num_nodes,)``."""
        return self.t_grid[: self.num_nodes]

    @property
    def Rd_nodes(self) -> Array:
        """The lift at the grid times, ``(num_nodes, n+1, n+1)``."""
        return self.Rd_grid[: self.num_nodes]

    @property
    def t_span(self) -> tuple[float, float]:
        return float(self.t_grid[0]), float(self.t_grid[self.num_nodes - 1])

    def __call__(self, t: ArrayLike) -> tuple[Array, Array, Array]:
        t_arr = jnp.asarray(t, dtype=float)
        try:
            tn = np.asarray(t_arr)
        except jax.errors.TracerArrayConversionError:
            tn = None  # traced inside a user's jit: checked by the caller, not here
        if tn is not None:
            lo, hi = self.t_span
            slack = 1e-12 * max(1.0, abs(lo), abs(hi))
            if not np.all(np.isfinite(tn)) or tn.min() < lo - slack or tn.max() > hi + slack:
                raise ValueError(
                    f"t must be finite and within the lift's t_span [{lo}, {hi}], "
                    f"got values in [{tn.min()}, {tn.max()}]"
                )
        flat = t_arr.reshape(-1)
        size = flat.shape[0]
        # Pad to a power of two so that a lift compiles once per size bucket, not per call.
        padded = jnp.pad(flat, (0, _bucket(size) - size), mode="edge")
        out = _evaluate(self.reference, self.t_grid, self.Rd_grid, jnp.asarray(self.num_nodes), padded)
        return tuple(x[:size].reshape(t_arr.shape + x.shape[-2:]) for x in out)  # type: ignore[return-value]


@functools.partial(jax.jit, static_argnums=0)
def _evaluate(reference: Reference, t_grid: Array, Rd_grid: Array, num_nodes: Array, t: Array):
    def one(ti: Array) -> tuple[Array, Array, Array]:
        k = jnp.clip(jnp.searchsorted(t_grid, ti, side="right") - 1, 0, num_nodes - 2)
        h = ti - t_grid[k]
        # One call of the reference for the Magnus step and the derivatives at ti: one copy of
        # its program in this one's.
        q, qdot, qddot = jax.vmap(reference)(jnp.stack([*magnus_times(t_grid[k], h), ti]))
        Rd = apply_step(Rd_grid[k], magnus_step_from(q[:4], qdot[:4], h))
        Rd_dot, Rd_ddot = derivatives(Rd, qdot[4], qddot[4])
        return Rd, Rd_dot, Rd_ddot

    return jax.vmap(one)(t)


def _bucket(size: int, smallest: int = 16) -> int:
    return max(smallest, 1 << max(0, (size - 1).bit_length()))


def build_lift(reference: Reference, t0: float, h: float, num_steps: int, R0: Array) -> SphereLift:
    """The lift through ``R0`` on the grid ``t0 + k h``, ``k = 0..num_steps`` (unchecked core of
    :func:`homtrack.sphere.horizontal_lift`)."""
    size = _bucket(num_steps + 1, smallest=64)
    Rd = _lift_nodes(reference, jnp.asarray(t0), jnp.asarray(h), jnp.asarray(num_steps), R0, size)
    k = jnp.minimum(jnp.arange(size), num_steps)
    t = t0 + h * k
    # Padding repeats the last node, so searchsorted never selects a padded interval.
    Rd = jnp.where((jnp.arange(size) <= num_steps)[:, None, None], Rd, Rd[num_steps])
    return SphereLift(reference=reference, t_grid=t, Rd_grid=Rd, num_nodes=num_steps + 1)


@functools.partial(jax.jit, static_argnums=(0, 5))
def _lift_nodes(reference: Reference, t0: Array, h: Array, num_steps: Array, R0: Array, size: int) -> Array:
    buf = jnp.zeros((size,) + R0.shape, dtype=R0.dtype).at[0].set(R0)

    def body(k, carry):
        Rd, buf = carry
        Rd = advance(reference, Rd, t0 + k * h, h)
        return Rd, buf.at[k + 1].set(Rd)

    # The trip count is traced, so one compilation serves every grid length in the bucket.
    return jax.lax.fori_loop(0, num_steps, body, (R0, buf))[1]
