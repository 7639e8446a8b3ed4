"""The spline on the space its control points live in: the interface of the two spaces, the
value ``X(t)`` and its closed-form jet, and the compiled evaluation.

Evaluation and fitting are module-level functions of the space and the spline's data, so that
splines of one shape share compiled code."""

from __future__ import annotations

import abc
import functools
from typing import Any

import jax
import jax.numpy as jnp

from homtrack.core.shapes import Array
from homtrack.splines.basis import _span

_TREE = jax.tree_util.tree_map


class _Space(abc.ABC):
    """Where the control points live and how a point is compared with a target."""

    dim: int

    @abc.abstractmethod
    def compose(self, a: Any, b: Any) -> Any: ...

    @abc.abstractmethod
    def exp(self, d: Array) -> Any: ...

    @abc.abstractmethod
    def mismatch(self, target: Any, X: Any) -> Array:
        """``(*b, dim)``, zero where ``X`` meets ``target``."""

    @abc.abstractmethod
    def point(self, X: Any) -> Any:
        """What the spline's value is: the element itself, or ``X e_n`` on the sphere."""

    @abc.abstractmethod
    def identity(self) -> Any: ...

    @abc.abstractmethod
    def transport(self, S: Any, v: Array) -> Any:
        """``Ad_{S^-1} v`` for ``v`` in the differences' coordinates, as a Lie algebra element."""

    @abc.abstractmethod
    def bracket(self, a: Any, b: Any) -> Any:
        """``[a, b]`` of two Lie algebra elements as :meth:`transport` returns them."""

    @abc.abstractmethod
    def jet(self, X: Any, xi: Any, xi_dot: Any) -> list:
        """``[value, velocity, its derivative]`` from ``X``, its body velocity ``xi`` and ``xi_dot``:
        ``[X, xi, xi_dot]`` on a group, ``[q, q_dot, q_ddot]`` on the sphere."""

    @abc.abstractmethod
    def end_rates(self, points: Any, diffs: Array, rates: Array, frames: Any) -> Array:
        """``(4, dim)``: velocity and acceleration at the first time, then at the last, in the
        coordinates of the boundary conditions, in closed form (:func:`_end_basis_rates`)."""


def _position(space: _Space, p: int, times: Array, coeffs: Array, points: Any, diffs: Array, t: Array) -> Any:
    """``X(t) = P_s prod_{r=1}^{p} Exp(Btilde_{s+r}(t) d_{s+r})`` on the span ``s`` of ``t``."""
    s, d, (lam,) = _span(p, times, coeffs, diffs, t)
    g = _TREE(lambda x: x[s], points)
    for r in range(p):
        g = space.compose(g, space.exp(lam[r] * d[r]))
    return g


def _jet(space: _Space, p: int, times: Array, coeffs: Array, points: Any, diffs: Array, t: Array) -> list:
    """``[value, velocity, its derivative]`` at one ``t``, in closed form. Each factor ``E_r =
    Exp(lam_r d_r)`` moves along its own one-parameter subgroup, so its body velocity is
    ``lam_r' d_r``; with ``S_r = E_{r+1} ... E_p``, ``w_r = Ad_{S_r^-1}(lam_r' d_r)`` and
    ``eta_r = w_{r+1} + ... + w_p`` (the body velocity of ``S_r``),

        xi = sum_r w_r,     xi_dot = sum_r Ad_{S_r^-1}(lam_r'' d_r) - [eta_r, w_r],

    from ``d/dt Ad_{S^-1} v = -[eta_S, Ad_{S^-1} v]``. No differentiation is traced, so the program
    is a few times smaller than nested forward mode's."""
    s, d, (lam, lam1, lam2) = _span(p, times, coeffs, diffs, t, rates=2)
    S, xi, xi_dot = space.identity(), None, None
    for r in reversed(range(p)):
        w, a = space.transport(S, lam1[r] * d[r]), space.transport(S, lam2[r] * d[r])
        xi, xi_dot = (w, a) if xi is None else (xi + w, xi_dot + a - space.bracket(xi, w))
        S = space.compose(space.exp(lam[r] * d[r]), S)
    return space.jet(space.compose(_TREE(lambda x: x[s], points), S), xi, xi_dot)


@functools.partial(jax.jit, static_argnums=(0, 1, 4))
def _evaluate(space: _Space, p: int, data: tuple, t: Array, order: int = 2) -> list:
    """``[value, velocity, ..., (order - 1)-th derivative of the velocity]`` at ``t`` (any
    shape; outputs gain its leading axes): up to the velocity's first derivative in closed form
    (:func:`_jet`), each further one by forward-mode differentiation of the one before. The
    spline's data are arguments, so splines of one shape share one compiled program."""

    def one_more(f):  # [x, ..., x^(k)] -> [x, ..., x^(k), x^(k+1)], from one jvp of f
        def g(s):
            out, tangent = jax.jvp(f, (s,), (jnp.ones_like(s),))
            return out + [tangent[-1]]
        return g

    def at(s):
        f = functools.partial(_jet, space, p, *data)
        for _ in range(order - 2):
            f = one_more(f)
        return f(s)[: order + 1]

    if t.ndim == 0:
        return at(t)
    return _TREE(lambda x: x.reshape(t.shape + x.shape[1:]), jax.vmap(at)(t.reshape(-1)))


def _chain(space: _Space, p0: Any, diffs: Array) -> Any:
    """Control points ``P_j = P_0 Exp(d_1) ... Exp(d_j)``, stacked."""
    def step(g, d):
        g = space.compose(g, space.exp(d))
        return g, g

    # a scan, not an unrolled loop: the fit's program then does not grow with the waypoints
    _, rest = jax.lax.scan(step, p0, diffs)
    return _TREE(lambda a, b: jnp.concatenate([a[None], b]), p0, rest)


_chain_jit = jax.jit(_chain, static_argnums=0)
