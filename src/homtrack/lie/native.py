"""Corollary 2 on a Lie group as generated C: the element's flat layout, the navigation
function's gains as run-time inputs, the export of :func:`homtrack.lie.stepping.step`, and the C
backend of :class:`homtrack.lie.Tracker` (``backend="c"``)."""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.codegen import native
from homtrack.codegen.emit import Port
from homtrack.codegen.guard import (OK, Export, _all_finite, _guarded, _rotation, _safe, _spd_ok, _status,
                                    with_reference)
from homtrack.core import validation

__all__ = ["export", "element_layout", "element_size", "flatten", "unflatten", "lie_gains", "lie_sample", "LieStep"]


def _factors(group) -> list:
    from homtrack.lie.groups import Product

    return list(group.factors) if isinstance(group, Product) else [group]


def _element_shape(factor) -> tuple[int, ...]:
    from homtrack.lie.groups import SE2, SE3, SO2, SO3, Rn

    if isinstance(factor, SO3):
        return (3, 3)
    if isinstance(factor, SO2):
        return (2, 2)
    if isinstance(factor, SE3):
        return (4, 4)
    if isinstance(factor, SE2):
        return (3, 3)
    if isinstance(factor, Rn):
        return (factor.dim,)
    raise ValueError(f"no C layout for the group {factor!r}: export supports SO2, SO3, SE2, SE3, Rn and their "
                     "products (a user-defined space goes through homtrack.general)")


def element_layout(group) -> str:
    """The element's flat layout, for the header: factors in order, matrices row-major."""
    parts = []
    for f in _factors(group):
        shape = _element_shape(f)
        parts.append(f"{f!r} {'x'.join(map(str, shape))}" + (" row-major" if len(shape) == 2 else ""))
    return ", ".join(parts)


def element_size(group) -> int:
    return sum(int(np.prod(_element_shape(f))) for f in _factors(group))


def unflatten(group, flat: jax.Array):
    """A group element from its flat layout (:func:`element_layout`)."""
    from homtrack.lie.groups import Product

    out, at = [], 0
    for f in _factors(group):
        shape = _element_shape(f)
        size = int(np.prod(shape))
        out.append(flat[at : at + size].reshape(shape))
        at += size
    return tuple(out) if isinstance(group, Product) else out[0]


def flatten(group, g) -> np.ndarray:
    from homtrack.lie.groups import Product

    parts = g if isinstance(group, Product) else (g,)
    return np.concatenate([np.asarray(p, dtype=float).reshape(-1) for p in parts])


def _project_factor(factor, x: jax.Array):
    """``x`` projected onto ``factor`` and its distance in units of the tolerance (> 1 refuses)."""
    from homtrack.lie.groups import SE2, SE3, SO2, SO3

    if isinstance(factor, (SO3, SO2)):
        return _rotation(x)
    if isinstance(factor, (SE3, SE2)):
        k = x.shape[0] - 1
        R, off = _rotation(x[:k, :k])
        bottom = jnp.zeros(k + 1, dtype=x.dtype).at[k].set(1.0)
        off_b = jnp.max(jnp.abs(x[k] - bottom)) / validation.ROTATION_TOL
        top = jnp.concatenate([R, x[:k, k:]], axis=1)
        return jnp.concatenate([top, bottom[None]], axis=0), jnp.maximum(off, off_b)
    return x, jnp.zeros((), dtype=x.dtype)


def _project_element(group, flat: jax.Array):
    g = unflatten(group, flat)
    parts = g if isinstance(g, tuple) else (g,)
    projected, offs = zip(*(_project_factor(f, x) for f, x in zip(_factors(group), parts)))
    off = jnp.max(jnp.stack(offs))
    return (tuple(projected) if isinstance(g, tuple) else projected[0]), off


def _identity_flat(group) -> np.ndarray:
    return flatten(group, jax.tree_util.tree_map(np.asarray, group.identity()))


def _nav_leaves(nav) -> list[tuple[str, np.ndarray]]:
    """The navigation function's gains as named arrays (a product's parts in order)."""
    from homtrack.lie.navigation import ProductSum

    if isinstance(nav, ProductSum):
        return [(f"parts[{i}].{n}", a) for i, p in enumerate(nav.parts) for n, a in _nav_leaves(p)]
    return [(f.name, np.asarray(getattr(nav, f.name), dtype=float)) for f in dataclasses.fields(nav)
            if f.name != "group"]


def _nav_rebuild(nav, flat: jax.Array):
    """``nav`` with its gains replaced by entries of ``flat`` (traced: the C takes them at run
    time), in :func:`_nav_leaves`'s order; returns the navigation function and the rest of ``flat``."""
    from homtrack.lie.navigation import ProductSum

    if isinstance(nav, ProductSum):
        parts = []
        for p in nav.parts:
            q, flat = _nav_rebuild(p, flat)
            parts.append(q)
        out = object.__new__(ProductSum)
        object.__setattr__(out, "parts", tuple(parts))
        return out, flat
    out = object.__new__(type(nav))
    for f in dataclasses.fields(nav):
        value = getattr(nav, f.name)
        if f.name != "group":
            shape = np.shape(np.asarray(value, dtype=float))
            size = int(np.prod(shape, dtype=int))
            value, flat = flat[:size].reshape(shape), flat[size:]
        object.__setattr__(out, f.name, value)
    return out, flat


def _nav_gains_ok(nav, leaves) -> jax.Array:
    oks = [jnp.all(a > 0) if a.ndim < 2 else _spd_ok(a) for a in leaves]
    return jnp.all(jnp.stack(oks)) if oks else jnp.array(True)


def export(group, nav, prefix: str | None = None) -> Export:
    """Corollary 2, eq. ``lie_group_tracking_control``, as :func:`homtrack.lie.tracker.step`.

    State ``[last torque (dim)]``; sample ``[g_d, xi_d, xi_d_dot]``; measurement ``[g, xi]``;
    gains ``[inertia (dim x dim), damping (dim x dim), the navigation function's gains]``."""
    import homtrack.lie.stepping as tracker
    from homtrack.lie.api import _check_nav

    _check_nav(group, nav)
    dim, size = group.dim, element_size(group)
    leaves = _nav_leaves(nav)
    nav_size = sum(a.size for _, a in leaves)
    identity = _identity_flat(group)
    name = "".join(ch for ch in repr(group).lower() if ch.isalnum())
    prefix = prefix or f"homtrack_{name}"

    def step(state, sample, measurement, gains):
        g_d, xi_d, xi_d_dot = sample[:size], sample[size : size + dim], sample[size + dim :]
        g, xi = measurement[:size], measurement[size:]
        inertia = gains[: dim * dim].reshape(dim, dim)
        damping = gains[dim * dim : 2 * dim * dim].reshape(dim, dim)
        nav_t, _ = _nav_rebuild(nav, gains[2 * dim * dim :])
        nav_arrays = [a for a in _flat_leaves(nav_t)]
        finite = _all_finite(state, sample, measurement, gains)
        g_s, off_g = _project_element(group, _safe(finite, g, identity))
        gd_s, off_d = _project_element(group, _safe(finite, g_d, identity))
        gains_ok = _spd_ok(_safe(finite, inertia, jnp.eye(dim))) & _spd_ok(_safe(finite, damping, jnp.eye(dim))) \
            & _nav_gains_ok(nav_t, [_safe(finite, a, jnp.ones_like(a)) for a in nav_arrays])
        status = _status(finite, jnp.maximum(off_g, off_d), gains_ok)
        ok = status == OK
        zero = jnp.zeros(dim)

        def compute():
            tau = tracker.step(group, nav_t, g_s, _safe(ok, xi, zero), (gd_s, _safe(ok, xi_d, zero),
                                                                     _safe(ok, xi_d_dot, zero)),
                               _safe(ok, inertia, jnp.eye(dim)), _safe(ok, damping, jnp.eye(dim)))
            return [tau, tau]

        (tau, new_state), code = _guarded(status, compute, [state, state])
        return tau, new_state, code

    layout = element_layout(group)
    nav_doc = ", ".join(f"{n} ({'x'.join(map(str, a.shape)) or 'scalar'})" for n, a in leaves)
    inputs = (
        Port("state", (dim,), "[last torque]: the last good output, returned on a refused call; start with zeros"),
        Port("sample", (size + 2 * dim,), f"[g_d ({layout}), xi_d ({dim}), xi_d_dot ({dim})]: the reference and "
                                          "its body velocity and acceleration"),
        Port("measurement", (size + dim,), f"[g ({layout}), xi ({dim})]: the configuration and body velocity"),
        Port("gains", (2 * dim * dim + nav_size,), f"[inertia ({dim}x{dim}), damping ({dim}x{dim}), {nav_doc}]: "
                                                   f"SPD I and D, and {type(nav).__name__}'s gains"),
    )
    outputs = (Port("torque", (dim,), "the body torque/force tau = dL_g^* f (N m, N)"),
               Port("new_state", (dim,), "the state after this call (a different array from state)"))
    example = (np.zeros(dim), np.concatenate([identity, np.zeros(2 * dim)]), np.concatenate([identity, np.zeros(dim)]),
               lie_gains(group, nav, np.eye(dim), np.eye(dim)))
    return Export(prefix, f"Corollary 2 on {group!r}: the tracking torque, eq. (lie_group_tracking_control), "
                          f"with {type(nav).__name__}", step, inputs, outputs, "homtrack.lie.tracker.step", example)


def _flat_leaves(nav) -> list:
    from homtrack.lie.navigation import ProductSum

    if isinstance(nav, ProductSum):
        return [a for p in nav.parts for a in _flat_leaves(p)]
    return [jnp.asarray(getattr(nav, f.name)) for f in dataclasses.fields(nav) if f.name != "group"]


def lie_gains(group, nav, inertia, damping) -> np.ndarray:
    """The ``gains`` input of :func:`lie_group`'s export: ``[I, D, nav's gains]`` flat."""
    return np.concatenate([np.asarray(inertia, float).reshape(-1), np.asarray(damping, float).reshape(-1),
                           *[a.reshape(-1) for _, a in _nav_leaves(nav)]])



def lie_sample(sample) -> jax.Array:
    """``(g_d, xi_d, xi_d_dot)`` as :func:`lie_group`'s flat sample (a product's factors in order)."""
    g_d, xi_d, xi_d_dot = sample
    parts = g_d if isinstance(g_d, tuple) else (g_d,)
    return jnp.concatenate([jnp.ravel(x) for x in (*parts, xi_d, xi_d_dot)])


class LieStep:
    """Corollary 2 in C: ``(t, g, xi, sample) -> torque``."""

    def __init__(self, group: Any, nav: Any, reference: Callable | None, inertia: np.ndarray,
                 damping: np.ndarray) -> None:
        step = export(group, nav)
        if reference is not None:
            step = with_reference(step, reference, lie_sample)
        (self._step,) = native.load([step])
        self.group, self.reference = group, reference
        self._state_in, self._time_or_sample, self._meas, gains = self._step.inputs
        self._torque, self._new_state = self._step.outputs
        gains[:] = lie_gains(group, nav, inertia, damping)
        self._size = size = element_size(group)
        # views of the element's place in the measurement and the sample, one per factor
        self._g_views = self._views(self._meas)
        self._gd_views = self._views(self._time_or_sample) if reference is None else None
        self.fast = (native.fast_call(self._step._fn, self._step._address, [self._g_views[0], self._meas[size:]],
                               self._time_or_sample, self._torque)
                     if reference is not None and len(self._g_views) == 1 else None)

    def _views(self, block: np.ndarray) -> list[np.ndarray]:
        views, at = [], 0
        for factor in _factors(self.group):
            shape = _element_shape(factor)
            size = int(np.prod(shape))
            views.append(block[at : at + size].reshape(shape))
            at += size
        return views

    def _write(self, views: list[np.ndarray], g: Any) -> None:
        parts = g if isinstance(g, (tuple, list)) else (g,)
        if len(parts) != len(views):
            raise ValueError(f"{len(parts)} factors for {len(views)}")
        for view, part in zip(views, parts):
            view[...] = part

    def reset(self) -> None:
        self._state_in[:] = 0.0

    def __call__(self, t: float, g: Any, xi: np.ndarray, sample) -> np.ndarray:
        size, dim = self._size, self.group.dim
        try:  # numpy's broadcasting refuses any shape but the element's
            self._write(self._g_views, g)
            self._meas[size:] = xi
            if self.reference is None:
                g_d, xi_d, xi_d_dot = sample
                self._write(self._gd_views, g_d)
                self._time_or_sample[size : size + dim] = xi_d
                self._time_or_sample[size + dim :] = xi_d_dot
            else:
                self._time_or_sample[0] = t
        except (TypeError, ValueError) as err:
            raise ValueError(f"g (and a sample's g_d) must be one element of {self.group} and xi (xi_d, xi_d_dot) "
                             f"have shape ({dim},): {err}") from None
        status = self._step.call_in_place()  # the C also moves new_state into state
        if status:
            native.refuse(status, t, "g, xi" + (" or the sample" if self.reference is None else " or reference(t)"))
        return self._torque.copy()
