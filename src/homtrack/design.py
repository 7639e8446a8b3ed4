"""Gains from specifications, through the linearisation of the paper's error system at rest.

Near the reference the error system of Theorem 1 (eq. ``mechanical_error_dynamics``) is linear:
on a group with invariant metric ``I``, in exponential coordinates ``e = Log(g_d^-1 g)``,

    I e_ddot + D e_dot + H e = 0,        H = Hess P(identity) (the navigation function's stiffness),

and on S^n (Corollary 1, metric ``m rho``) ``m e_ddot + kd e_dot + kp e = 0`` in every tangent
direction. So a specification per mode, a natural frequency ``w`` and a damping ratio ``z``
(:class:`Spec`, or a settling time and an overshoot), is met by ``H = w^2 I`` and ``D = 2 z w I``:
every mode of the linearisation is ``s^2 + 2 z w s + w^2``. This module turns specifications into
the gains each family takes:

* :func:`sphere`: ``kp, kd`` for S^n; :func:`satellite`: the same for the satellite's bearing;
* :func:`lie`: a navigation function and damping for ``Rn``, ``SO2``, ``SO3`` and their products
  (SO(3)'s Morse condition, distinct eigenvalues of ``K``, enforced by a stated split);
* :func:`general`: Theorem 1's design on a user's space (the navigation function's shape scaled,
  the dissipation a multiple of the metric);
* :func:`quadrotor`: :class:`~homtrack.quadrotor.CascadeGains` from the position, thrust-direction
  and yaw loops' specifications (the cascade's linearisation at hover is block-triangular, so its
  eigenvalues are the three loops');
* :func:`lqr` and :func:`lie_lqr`: LQR on the linearisation (``scipy.linalg.solve_continuous_are``).

Each returns a :class:`Design`: the gains, the predicted eigenvalues, settling times and
overshoots, and notes of what was changed. The linearisation promises these near rest only; far
from it the controller is the paper's, with its almost-global guarantee, and its transients are
measured, not predicted.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from homtrack.core import validation

__all__ = ["Spec", "Design", "sphere", "satellite", "lie", "general", "general_linearisation", "quadrotor", "lqr",
           "lie_lqr", "mode_settling_time"]

SETTLING_TOL = 0.02
"""Settling is entering, for good, ``SETTLING_TOL`` of the initial error (the 2% criterion)."""


def _free_response(t: np.ndarray, z: float) -> np.ndarray:
    """``e(t)`` of ``e'' + 2 z e' + e = 0`` from ``e(0) = 1, e'(0) = 0`` (unit natural frequency)."""
    if z < 1.0:
        wd = math.sqrt(1.0 - z * z)
        return np.exp(-z * t) * (np.cos(wd * t) + z / wd * np.sin(wd * t))
    if z == 1.0:
        return (1.0 + t) * np.exp(-t)
    r = math.sqrt(z * z - 1.0)
    s1, s2 = -z + r, -z - r  # s1 the slow root
    return (s2 * np.exp(s1 * t) - s1 * np.exp(s2 * t)) / (s2 - s1)


def mode_settling_time(frequency: float, damping: float, tol: float = SETTLING_TOL) -> float:
    """The exact settling time (s) of one mode ``s^2 + 2 z w s + w^2`` from an offset at rest:
    the last time ``|e(t)| = tol |e(0)|``. It scales as ``1 / w``; computed at ``w = 1`` by a
    dense scan and bisection on the last crossing."""
    z = float(damping)
    slow = z - math.sqrt(z * z - 1.0) if z > 1.0 else z  # the slowest decay rate at w = 1
    horizon = (math.log(1.0 / tol) + 5.0) / slow
    t = np.linspace(0.0, horizon, 200_001)
    above = np.abs(_free_response(t, z)) >= tol
    k = int(np.flatnonzero(above)[-1])
    lo, hi = t[k], t[min(k + 1, t.size - 1)]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if abs(float(_free_response(np.array([mid]), z)[0])) >= tol else (lo, mid)
    return 0.5 * (lo + hi) / float(frequency)


@dataclasses.dataclass(frozen=True)
class Spec:
    """One mode's specification: natural ``frequency`` (rad/s, > 0) and ``damping`` ratio (> 0;
    1 is critical, no overshoot). :meth:`from_settling` takes a settling time and overshoot."""

    frequency: float
    damping: float = 1.0

    def __post_init__(self) -> None:
        for name in ("frequency", "damping"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float, np.floating)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        object.__setattr__(self, "frequency", float(self.frequency))
        object.__setattr__(self, "damping", float(self.damping))

    @classmethod
    def from_settling(cls, settling_time: float, overshoot: float = 0.0) -> "Spec":
        """The mode that settles to 2% in ``settling_time`` (s, > 0) with ``overshoot`` (the
        fraction of the initial error it swings past zero by, in ``[0, 1)``; 0: critical damping)."""
        if not (math.isfinite(settling_time) and settling_time > 0):
            raise ValueError(f"settling_time must be a finite number > 0 (s), got {settling_time!r}")
        if not (0.0 <= overshoot < 1.0):
            raise ValueError(f"overshoot must be in [0, 1) (a fraction of the initial error), got {overshoot!r}")
        z = 1.0 if overshoot == 0.0 else -math.log(overshoot) / math.sqrt(math.pi**2 + math.log(overshoot) ** 2)
        return cls(mode_settling_time(1.0, z) / settling_time, z)

    @property
    def poles(self) -> np.ndarray:
        """The mode's two poles (1/s), complex."""
        return np.roots([1.0, 2.0 * self.damping * self.frequency, self.frequency**2]).astype(complex)

    @property
    def settling_time(self) -> float:
        return mode_settling_time(self.frequency, self.damping)

    @property
    def overshoot(self) -> float:
        z = self.damping
        return math.exp(-z * math.pi / math.sqrt(1.0 - z * z)) if z < 1.0 else 0.0


@dataclasses.dataclass(frozen=True)
class Design:
    """A design: ``gains`` (what the family's controller takes, as a dict), the linearisation's
    ``eigenvalues (2 dim,)`` (1/s), each mode's predicted ``settling_times`` (s) and
    ``overshoots``, and ``notes`` of anything changed from the request."""

    gains: dict
    eigenvalues: np.ndarray
    settling_times: np.ndarray
    overshoots: np.ndarray
    notes: tuple[str, ...] = ()

    def __str__(self) -> str:
        rows = [f"{k:>10s} = {np.array2string(np.asarray(v), precision=5)}" for k, v in self.gains.items()
                if isinstance(v, (float, np.ndarray))]  # the numbers; a navigation function or gains object prints apart
        modes = sorted(zip(self.settling_times, self.overshoots))
        rows.append("modes: " + ", ".join(f"settling {t:.4g} s / overshoot {100 * o:.3g}%" for t, o in modes[:6])
                    + (" ..." if len(modes) > 6 else ""))
        rows.append("eigenvalues: " + np.array2string(np.sort_complex(self.eigenvalues), precision=5))
        return "\n".join(rows + [f"note: {n}" for n in self.notes])


def _modes(M: np.ndarray, D: np.ndarray, H: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eigenvalues of ``M e'' + D e' + H e = 0`` and, per conjugate pair (or pair of real roots),
    the mode's settling time and overshoot where the modes decouple (``D`` and ``H`` multiples of
    ``M`` along common eigenvectors); else from each pole's rate."""
    n = M.shape[0]
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ H, -Minv @ D]])
    eig = np.linalg.eigvals(A)
    w2, V = np.linalg.eig(Minv @ H)
    Vinv = np.linalg.inv(V)
    DV = Vinv @ Minv @ D @ V  # the damping in the stiffness's modal coordinates
    d = np.diag(DV).real
    offdiag = np.abs(DV - np.diag(np.diag(DV))).max()
    if offdiag <= 1e-9 * max(1.0, np.abs(d).max()):
        w = np.sqrt(w2.real)
        z = d / (2.0 * w)
        return eig, np.array([mode_settling_time(a, b) for a, b in zip(w, z)]), \
            np.array([Spec(a, b).overshoot for a, b in zip(w, z)])
    rate = -eig.real
    return eig, math.log(1.0 / SETTLING_TOL) / rate, np.full(eig.shape, np.nan)


def sphere(spec: Spec, mass: float = 1.0) -> Design:
    """``kp, kd`` for Corollary 1 on S^n with metric ``mass rho``: ``kp = m w^2``, ``kd = 2 m z w``,
    so every tangent mode is ``spec`` (:func:`homtrack.sphere.simulate`'s ``kp``, ``kd``)."""
    if not isinstance(spec, Spec):
        raise ValueError(f"spec must be a homtrack.design.Spec, got {type(spec).__name__}")
    m = validation.positive("mass", mass)
    kp, kd = m * spec.frequency**2, 2.0 * m * spec.damping * spec.frequency
    eig, ts, os = _modes(np.eye(1) * m, np.eye(1) * kd, np.eye(1) * kp)
    return Design({"kp": kp, "kd": kd}, eig, ts, os)


def satellite(spec: Spec, J1: float) -> Design:
    """``kp, kd`` for the axisymmetric satellite's bearing (Example
    ``axisymmetric_satellite_example``): the bearing is the sphere system with metric ``J1 rho``
    (with Remark 1's spin cancellation, for any spin), so :func:`sphere` with ``mass = J1``
    (:func:`homtrack.satellite.simulate`'s ``kp``, ``kd``)."""
    return sphere(spec, mass=validation.positive("J1", J1))


def _tangent_basis(space: Any) -> np.ndarray:
    """``U (N, d)``: an orthonormal basis of ``T_o Q`` in the embedding (the constraint's null space)."""
    import jax.numpy as jnp

    o = jnp.asarray(space.origin)
    C = np.asarray(space.constraint_jacobian(o)).reshape(-1, o.size)
    if C.size == 0:
        return np.eye(o.size)
    _, sv, Vt = np.linalg.svd(C)
    rank = int(np.sum(sv > 1e-10 * max(1.0, sv.max())))
    return Vt[rank:].T


def general_linearisation(space: Any, potential: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(U, G, H)`` at the origin of a user's space (:mod:`homtrack.general`): a tangent basis
    ``U (N, d)``, the metric ``G = U^T kappa(o) U`` and the potential's Riemannian Hessian ``H`` in
    the chart ``x -> retract(o + U x)`` (automatic differentiation; at a critical point the
    Hessian does not depend on the chart), both ``(d, d)``."""
    import jax
    import jax.numpy as jnp

    U = _tangent_basis(space)
    o = jnp.asarray(space.origin)
    G = U.T @ np.asarray(space.metric(o)) @ U
    H = np.asarray(jax.hessian(lambda x: potential(space.retract(o + jnp.asarray(U) @ x)))(jnp.zeros(U.shape[1])))
    return U, G, 0.5 * (H + H.T)


def general(space: Any, potential: Any, spec: Spec) -> Design:
    """Theorem 1's design on a user's homogeneous space (:mod:`homtrack.general`) from the shape of
    its navigation function ``potential`` (which it scales) and ``spec``: the potential ``c P``
    with ``c`` putting the slowest mode of ``G e'' + kd G e' + c H e = 0`` (the linearisation at
    the origin, :func:`general_linearisation`) at ``spec.frequency``, and ``kd = 2 z w`` (the
    dissipation ``kd`` times the space's metric). The faster modes keep ``kd``, so their damping
    ratios are lower: the notes give the spread. Returns ``gains = {"design": TrackingDesign}``."""
    from homtrack.general.control import TrackingDesign

    if not isinstance(spec, Spec):
        raise ValueError(f"spec must be a homtrack.design.Spec, got {type(spec).__name__}")
    if not callable(potential):
        raise ValueError(f"potential must be callable as P(q) -> (), got {type(potential).__name__}")
    _, G, H = general_linearisation(space, potential)
    lam = np.linalg.eigvals(np.linalg.solve(G, H)).real
    if lam.min() <= 0:
        raise ValueError(f"potential: its Hessian at the origin is not positive definite (eigenvalues relative to the "
                         f"metric {np.sort(lam)}): the origin must be its strict minimum")
    w, z = spec.frequency, spec.damping
    c, kd = w**2 / lam.min(), 2.0 * z * w
    notes = []
    if lam.max() > lam.min() * (1 + 1e-9):
        w_max = w * math.sqrt(lam.max() / lam.min())
        notes.append(f"the potential's Hessian is not a multiple of the metric: the modes' frequencies span {w:.4g} to "
                     f"{w_max:.4g} rad/s, and their damping ratios {z:.3g} to {z * w / w_max:.3g}")

    def scaled(q, P=potential, c=c):
        return c * P(q)

    eig, ts, os = _modes(G, kd * G, c * H)
    return Design({"design": TrackingDesign(scaled, kd=kd), "scale": c, "kd": kd}, eig, ts, os, tuple(notes))


def _so3_stiffness(H: np.ndarray, split: float, notes: list) -> tuple[np.ndarray, np.ndarray]:
    """``K`` with ``Hess tr(K (I - R)) = tr(K) I - K = H``, its eigenvalues made distinct (Morse)."""
    lam, V = np.linalg.eigh(H)
    gaps = np.diff(lam) / lam.max()
    if np.any(gaps < split):
        lam = lam * (1.0 + split * np.arange(3))
        notes.append(f"SO(3): the stiffness's eigenvalues were made distinct (Morse condition) by scaling them by "
                     f"1, {1 + split:g}, {1 + 2 * split:g}: those modes' frequencies differ from the spec by up to "
                     f"{100 * (math.sqrt(1 + 2 * split) - 1):.2g}%")
        H = V @ np.diag(lam) @ V.T
    K = 0.5 * np.trace(H) * np.eye(3) - H
    if np.linalg.eigvalsh(K).min() <= 0:
        raise ValueError("inertia: an SO(3) block whose moments break the triangle inequality has no SO3Trace "
                         "stiffness proportional to it (tr(H)/2 must exceed every eigenvalue of H)")
    return K, H


def lie(group: Any, inertia: Any, spec: Spec, *, split: float = 0.01) -> Design:
    """A navigation function and damping for Corollary 2 on ``group`` (``Rn``, ``SO2``, ``SO3`` or
    a ``Product`` of them) with design metric ``inertia`` (SPD ``(dim, dim)``): stiffness ``H =
    w^2 I`` per factor block and ``D = 2 z w I``, so every mode is ``spec`` where ``I`` is
    block-diagonal over the factors (else the eigenvalues are reported as they are).

    On SO(3) the Morse condition needs ``K`` with distinct eigenvalues; a block whose moments are
    within ``split`` of each other is split by that fraction, and the notes say so. Returns a
    :class:`Design` with ``gains = {"nav": ..., "damping": ...}``."""
    from homtrack.lie.groups import SO2, SO3, LieGroup, Product, Rn
    from homtrack.lie.navigation import ProductSum, QuadraticRn, SO2Cosine, SO3Trace

    if not isinstance(group, LieGroup):
        raise ValueError(f"group must be a homtrack LieGroup, got {type(group).__name__}")
    if not isinstance(spec, Spec):
        raise ValueError(f"spec must be a homtrack.design.Spec, got {type(spec).__name__}")
    if not (0 < split < 0.2):
        raise ValueError(f"split must be in (0, 0.2), got {split!r}")
    I = validation.spd("inertia", inertia, group.dim)
    w, z = spec.frequency, spec.damping
    factors = group.factors if isinstance(group, Product) else (group,)
    parts, notes, i = [], [], 0
    H = np.zeros_like(I)
    within = np.zeros(I.shape, dtype=bool)  # the factors' diagonal blocks
    for f in factors:
        block = slice(i, i + f.dim)
        within[block, block] = True
        Hb = w**2 * I[block, block]
        if isinstance(f, Rn):
            parts.append(QuadraticRn(Hb / 2.0))
        elif isinstance(f, SO2):
            parts.append(SO2Cosine(float(Hb[0, 0])))
        elif isinstance(f, SO3):
            K, Hb = _so3_stiffness(Hb, split, notes)
            parts.append(SO3Trace(K))
        else:
            raise ValueError(f"lie designs for Rn, SO2 and SO3 factors and their products, not {f}")
        H[block, block] = Hb
        i += f.dim
    if np.abs(I[~within]).max(initial=0.0) > 0:
        notes.append("inertia couples the factors: the stiffness is per factor block, so the modes differ from the "
                     "spec (the eigenvalues are as reported)")
    nav = parts[0] if len(parts) == 1 else ProductSum(*parts)
    D = 2.0 * z * w * I
    eig, ts, os = _modes(I, D, np.asarray(nav.stiffness()))
    return Design({"nav": nav, "damping": D}, eig, ts, os, tuple(notes))


def quadrotor(position: Spec | tuple[Spec, Spec, Spec], tilt: Spec, yaw: Spec, *,
              thrust_limit: tuple[float, float] | None = None, flip_stiffness: float = 0.0) -> Design:
    """:class:`~homtrack.quadrotor.CascadeGains` from three loops' specifications: ``position``
    (one per axis, or the same for all: ``kx = w^2``, ``kv = 2 z w``), the thrust direction's S^2
    loop ``tilt`` (Corollary 1 with unit mass: ``kp = w^2``, ``kd = 2 z w``) and ``yaw``. The
    cascade's linearisation at hover is block-triangular (the thrust-direction and yaw errors
    obey their own autonomous systems; the position error is driven by them), so its 12
    eigenvalues are the loops': position (3 modes), tilt (2), yaw (1). ``flip_stiffness`` (>= 0)
    stiffens the thrust direction's potential beyond a quarter turn only
    (:class:`~homtrack.quadrotor.CascadeGains`), which leaves the linearisation as designed."""
    from homtrack.quadrotor import CascadeGains

    pos = (position,) * 3 if isinstance(position, Spec) else tuple(position)
    for name, s in (("position", pos), ("tilt", (tilt,)), ("yaw", (yaw,))):
        if len(s) != (3 if name == "position" else 1) or not all(isinstance(x, Spec) for x in s):
            raise ValueError(f"{name} must be a homtrack.design.Spec" + (" or three of them" if name == "position"
                                                                        else "") + f", got {s!r}")
    if not flip_stiffness >= 0.0:
        raise ValueError(f"flip_stiffness must be >= 0, got {flip_stiffness}")
    if tilt.frequency <= max(p.frequency for p in pos):
        raise ValueError("tilt.frequency must exceed every position frequency: the thrust direction's loop is the "
                         "cascade's inner loop")
    gains = CascadeGains(kx=tuple(p.frequency**2 for p in pos), kv=tuple(2 * p.damping * p.frequency for p in pos),
                         kp=tilt.frequency**2, kd=2 * tilt.damping * tilt.frequency, k_psi=yaw.frequency**2,
                         k_psi_d=2 * yaw.damping * yaw.frequency, thrust_limit=thrust_limit,
                         flip_stiffness=float(flip_stiffness))
    specs = list(pos) + [tilt, tilt, yaw]
    eig = np.concatenate([s.poles for s in specs])
    return Design({"gains": gains}, eig, np.array([s.settling_time for s in specs]),
                  np.array([s.overshoot for s in specs]))


def lqr(A: Any, B: Any, Q: Any, R: Any) -> np.ndarray:
    """The LQR gain ``K = R^-1 B^T P`` (``u = -K x``) with ``P`` from
    ``scipy.linalg.solve_continuous_are(A, B, Q, R)``; ``Q`` symmetric PSD, ``R`` SPD."""
    from scipy.linalg import solve_continuous_are

    A, B = np.atleast_2d(np.asarray(A, float)), np.atleast_2d(np.asarray(B, float))
    n, m = B.shape
    if A.shape != (n, n):
        raise ValueError(f"A must be ({n}, {n}) for B of shape {B.shape}, got {A.shape}")
    Q = np.atleast_2d(np.asarray(Q, float))
    if Q.shape != (n, n) or not np.allclose(Q, Q.T) or np.linalg.eigvalsh(Q).min() < -1e-12:
        raise ValueError(f"Q must be a symmetric positive semidefinite ({n}, {n}) matrix")
    R = validation.spd("R", R, m)
    P = solve_continuous_are(A, B, Q, R)
    return np.linalg.solve(R, B.T @ P)


def lie_lqr(group: Any, inertia: Any, Q: Any, R: Any) -> Design:
    """LQR on the linearised error system ``I e'' = u`` (``A = [[0, 1], [0, 0]]``, ``B = [[0],
    [I^-1]]`` blockwise), ``u = -Kp e - Kd e_dot``: the stiffness ``H = Kp`` and damping ``D = Kd``
    of the paper's controller (through the navigation function whose Hessian is ``Kp``). ``Q``
    ``(2 dim, 2 dim)`` weighs ``(e, e_dot)``, ``R`` ``(dim, dim)`` the torque. ``Kp`` must be
    symmetric per factor (a navigation function's Hessian) and ``Kd`` SPD; a ``ValueError`` says
    which weights break that."""
    from homtrack.lie.groups import SO2, SO3, LieGroup, Product, Rn
    from homtrack.lie.navigation import ProductSum, QuadraticRn, SO2Cosine, SO3Trace

    if not isinstance(group, LieGroup):
        raise ValueError(f"group must be a homtrack LieGroup, got {type(group).__name__}")
    n = group.dim
    I = validation.spd("inertia", inertia, n)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [np.zeros((n, n)), np.zeros((n, n))]])
    B = np.vstack([np.zeros((n, n)), np.linalg.inv(I)])
    K = lqr(A, B, Q, R)
    Kp, Kd = K[:, :n], K[:, n:]
    if np.abs(Kp - Kp.T).max() > 1e-9 * np.abs(Kp).max():
        raise ValueError("Q, R: the LQR stiffness Kp is not symmetric, so no navigation function has it as Hessian; "
                         "weigh the factors' coordinates independently (diagonal Q and R with a diagonal inertia)")
    Kp, Kd = 0.5 * (Kp + Kp.T), 0.5 * (Kd + Kd.T)
    factors = group.factors if isinstance(group, Product) else (group,)
    parts, notes, i = [], [], 0
    for f in factors:
        block = slice(i, i + f.dim)
        if np.abs(np.delete(Kp[block], np.arange(i, i + f.dim), axis=1)).max(initial=0.0) > 1e-9 * np.abs(Kp).max():
            raise ValueError("Q, R: the LQR stiffness couples the factors, which a sum of per-factor navigation "
                             "functions cannot give")
        Hb = Kp[block, block]
        if isinstance(f, Rn):
            parts.append(QuadraticRn(Hb / 2.0))
        elif isinstance(f, SO2):
            parts.append(SO2Cosine(float(Hb[0, 0])))
        elif isinstance(f, SO3):
            Kso3 = 0.5 * np.trace(Hb) * np.eye(3) - Hb
            lam = np.linalg.eigvalsh(Kso3)
            if lam.min() <= 0 or np.diff(lam).min() <= 1e-9 * lam.max():
                raise ValueError("Q, R: the LQR stiffness on SO(3) gives a K that is not SPD with distinct eigenvalues "
                                 "(the Morse condition); weigh the three axes differently")
            parts.append(SO3Trace(Kso3))
        else:
            raise ValueError(f"lie_lqr designs for Rn, SO2 and SO3 factors and their products, not {f}")
        i += f.dim
    nav = parts[0] if len(parts) == 1 else ProductSum(*parts)
    eig, ts, os = _modes(I, Kd, Kp)
    return Design({"nav": nav, "damping": Kd, "K": K}, eig, ts, os, tuple(notes))
