"""A MuJoCo model's joints as a Lie group, and its state as the group's state.

MuJoCo's joints are the paper's configuration groups with left-trivialised velocities:

=========  ================  ==============================  ======================================
joint      ``qpos``          ``qvel``                        factor(s) of the configuration group
=========  ================  ==============================  ======================================
free       ``(x, quat)`` 7   ``(v_world, w_body)`` 6          ``Rn(3), SO3()``
ball       ``quat`` 4        ``w_body`` 3                     ``SO3()``
hinge      angle 1           angular rate 1                   ``SO2()`` (the angle as a 2x2 rotation);
                                                             ``Rn(1)`` (the angle itself) if limited
slide      position 1        rate 1                           ``Rn(1)``
=========  ================  ==============================  ======================================

A limited hinge's configuration is an interval, not the circle: on ``SO2()`` the controller would
take the short way round through +-pi, outside the range, and stick at the limit. So a limited
hinge is ``Rn(1)`` by default, an unlimited one ``SO2()``; ``layout(model, factors={"joint":
"SO2"})`` (or ``"Rn"``) chooses per hinge.

Quaternions are ``(w, x, y, z)``; a ball joint's rotation is the child body's relative to its
parent. The factors in joint order form a :class:`~homtrack.lie.groups.Product` (one factor is
that group itself), whose algebra coordinates are *exactly* ``qvel`` in MuJoCo's order: a free
joint's ``(v, w)`` is ``Product(Rn(3), SO3())``'s velocity (the R^3 factor additive, world
linear velocity; body angular velocity), so ``xi = qvel`` and ``xi_dot = qacc``.

Hinge and slide coordinates are taken as ``qpos`` itself (MuJoCo measures them from the joint's
``ref``, zero by default).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax.numpy as jnp
import numpy as np

from homtrack.core.shapes import Array
from homtrack.core.so import matrix_to_quat, quat_to_matrix
from homtrack.lie.groups import SO2, SO3, LieGroup, Product, Rn

__all__ = ["JointLayout", "layout", "to_group", "from_group", "to_velocity"]

# mjtJoint: mjJNT_FREE = 0, mjJNT_BALL = 1, mjJNT_SLIDE = 2, mjJNT_HINGE = 3.
_KIND = {0: "free", 1: "ball", 2: "slide", 3: "hinge"}
_NQ = {"free": 7, "ball": 4, "slide": 1, "hinge": 1}
_NV = {"free": 6, "ball": 3, "slide": 1, "hinge": 1}


@dataclasses.dataclass(frozen=True)
class JointLayout:
    """Which joint sits where in ``qpos``/``qvel`` (hashable: it is static in compiled calls)."""

    kinds: tuple[str, ...]
    names: tuple[str, ...]
    qposadr: tuple[int, ...]
    dofadr: tuple[int, ...]
    nq: int
    nv: int
    intervals: tuple[bool, ...] = ()
    """Per joint: a hinge taken as ``Rn(1)`` (its angle as a number) rather than ``SO2()``."""

    def interval(self, j: int) -> bool:
        return bool(self.intervals) and self.intervals[j]

    @property
    def group(self) -> LieGroup:
        """The configuration group: the joints' factors in joint order (see the module table)."""
        factors: list[LieGroup] = []
        for j, kind in enumerate(self.kinds):
            if kind == "hinge" and self.interval(j):
                kind = "slide"
            factors += {"free": [Rn(3), SO3()], "ball": [SO3()], "hinge": [SO2()], "slide": [Rn(1)]}[kind]
        return factors[0] if len(factors) == 1 else Product(*factors)

    def dof_names(self) -> list[str]:
        """A name per degree of freedom, e.g. ``shoulder[wx]``, ``pose[vz]``, ``yaw``."""
        out = []
        for kind, name in zip(self.kinds, self.names):
            comps = {"free": ["vx", "vy", "vz", "wx", "wy", "wz"], "ball": ["wx", "wy", "wz"]}.get(kind)
            out += [name] if comps is None else [f"{name}[{c}]" for c in comps]
        return out


FACTORS = {"SO2": False, "Rn": True}
"""The factors a hinge can be (``layout``'s ``factors``): ``"SO2"``, or ``"Rn"`` for ``Rn(1)``."""


def layout(model: Any, factors: dict[str, str] | None = None) -> JointLayout:
    """The joint layout of a ``mujoco.MjModel``; a ``ValueError`` for a model with no joints.

    ``factors``: per hinge by name, ``"SO2"`` or ``"Rn"`` (default: ``"Rn"`` for a limited hinge,
    ``"SO2"`` for an unlimited one; the module notes say why)."""
    if model.njnt == 0:
        raise ValueError("model has no joints: there is no configuration to control")
    kinds = tuple(_KIND[int(t)] for t in model.jnt_type)
    # an unnamed joint is named by its body (``x2.free``), which is what a user can find in the MJCF
    names = [model.joint(i).name or f"{model.body(int(model.jnt_bodyid[i])).name or f'body{int(model.jnt_bodyid[i])}'}"
             f".{kinds[i]}" for i in range(model.njnt)]
    names = tuple(n if names.count(n) == 1 or model.joint(i).name else f"{n}{i}" for i, n in enumerate(names))
    intervals = [kinds[j] == "hinge" and bool(model.jnt_limited[j]) for j in range(model.njnt)]
    for name, factor in (factors or {}).items():
        if name not in names:
            raise ValueError(f"factors: the model has no joint {name!r}; its joints are {list(names)}")
        j = names.index(name)
        if kinds[j] != "hinge":
            raise ValueError(f"factors: joint {name!r} is a {kinds[j]} joint; only hinges have a choice of factor")
        if factor not in FACTORS:
            raise ValueError(f"factors[{name!r}] must be one of {sorted(FACTORS)}, got {factor!r}")
        intervals[j] = FACTORS[factor]
    return JointLayout(kinds, names, tuple(int(a) for a in model.jnt_qposadr), tuple(int(a) for a in model.jnt_dofadr),
                       int(model.nq), int(model.nv), tuple(intervals))


def _wxyz_to_matrix(quat: Array) -> Array:
    return quat_to_matrix(jnp.concatenate([quat[..., 1:], quat[..., :1]], -1))


def to_group(lay: JointLayout, qpos: Array) -> Any:
    """``qpos (*b, nq)`` -> the configuration as an element of ``lay.group`` (batched).

    Quaternions are normalised first (MuJoCo keeps them unit to round-off)."""
    qpos = jnp.asarray(qpos)
    parts: list[Any] = []
    for j, (kind, a) in enumerate(zip(lay.kinds, lay.qposadr)):
        if kind == "free":
            parts += [qpos[..., a : a + 3], _wxyz_to_matrix(qpos[..., a + 3 : a + 7])]
        elif kind == "ball":
            parts.append(_wxyz_to_matrix(qpos[..., a : a + 4]))
        elif kind == "hinge" and not lay.interval(j):
            parts.append(SO2().exp(qpos[..., a : a + 1]))
        else:
            parts.append(qpos[..., a : a + 1])
    return parts[0] if len(parts) == 1 else tuple(parts)


def from_group(lay: JointLayout, g: Any) -> Array:
    """The inverse of :func:`to_group`: an element of ``lay.group`` -> ``qpos (*b, nq)`` (hinge
    angles in ``(-pi, pi]``, quaternions with ``w >= 0``)."""
    parts = list(g) if isinstance(lay.group, Product) else [g]
    out: list[Array] = []
    it = iter(parts)
    for j, kind in enumerate(lay.kinds):
        if kind in ("free", "ball"):
            if kind == "free":
                out.append(jnp.asarray(next(it)))
            xyzw = matrix_to_quat(jnp.asarray(next(it)))
            wxyz = jnp.concatenate([xyzw[..., 3:], xyzw[..., :3]], -1)
            out.append(jnp.where(wxyz[..., :1] < 0, -wxyz, wxyz))
        elif kind == "hinge" and not lay.interval(j):
            out.append(SO2().log(next(it)))
        else:
            out.append(jnp.asarray(next(it)))
    return jnp.concatenate(out, -1)


def to_velocity(lay: JointLayout, qvel: Array) -> Array:
    """``qvel (*b, nv)`` -> the algebra velocity ``xi (*b, dim)``: the same numbers (module notes)."""
    qvel = jnp.asarray(qvel)
    if qvel.shape[-1:] != (lay.nv,):
        raise ValueError(f"qvel must have shape (*batch, {lay.nv}), got {qvel.shape}")
    return qvel


def dense_mass_index(model: Any) -> np.ndarray:
    """For each entry of the dense ``(nv, nv)`` mass matrix, its index in MuJoCo's sparse
    ``data.M`` (``(nC,)``, the lower triangle by rows: ``M_rownnz``, ``M_rowadr``, ``M_colind``);
    structurally zero entries point one past the end, at an appended zero. A whole batch of
    ``M`` rows is then expanded by one gather, ``concat([M, 0])[:, index]``."""
    nv = int(model.nv)
    index = np.full((nv, nv), int(model.nC), dtype=np.int64)
    for i in range(nv):
        for k in range(int(model.M_rowadr[i]), int(model.M_rowadr[i] + model.M_rownnz[i])):
            j = int(model.M_colind[k])
            index[i, j] = index[j, i] = k
    return index


def check_qpos(lay: JointLayout, name: str, qpos: Any, tol: float) -> np.ndarray:
    """``qpos (*b, nq)`` as floats with its quaternions unit to ``tol`` (then normalised)."""
    from homtrack.core import validation

    q = validation.as_array(name, qpos, last=lay.nq).copy()
    for kind, a in zip(lay.kinds, lay.qposadr):
        if kind in ("free", "ball"):
            s = a + 3 if kind == "free" else a
            joint = lay.names[lay.qposadr.index(a)]
            norm = np.linalg.norm(q[..., s : s + 4], axis=-1)
            worst = float(np.max(np.abs(norm - 1.0))) if norm.size else 0.0
            if worst > tol:
                raise ValueError(f"{name}: the quaternion of joint {joint!r} must be unit "
                                 f"to {tol:g}; |quat| - 1 reaches {worst:.3g}")
            q[..., s : s + 4] /= norm[..., None]
            validation.quaternion_order(f"{name} (joint {joint!r}, MuJoCo's (w, x, y, z))", q[..., s : s + 4], "wxyz")
    return q
