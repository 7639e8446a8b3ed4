"""Checks of user input at the public API boundary, raising ``ValueError`` that names the
argument and the condition it broke. These run once per call, in numpy, never inside jitted
loops."""

from __future__ import annotations

import dataclasses
import functools
import math
import os
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core.compile import setup_jit
from homtrack.core.driver import NODES

# The tolerance policy. A state, a lift or a group element given by a user is accepted when it
# is within MANIFOLD_TOL of the manifold (|q| - 1, q . qdot / max(1, |qdot|), max |R^T R - I|):
# that covers float32 data (eps 1.2e-7) with a wide margin, and what other integrators give
# (solve_ivp on a flattened R drifts ~3e-5 off SO(3) in 30 s). Accepted input is projected to
# the nearest point (q / |q|, the tangent part of qdot, the polar factor of R) and used, so the
# formulas always see exact manifold data; beyond the tolerance a ValueError states the defect.
# References are functions the library differentiates, so they are held to REFERENCE_TOL.
MANIFOLD_TOL = 1e-4
UNIT_TOL = MANIFOLD_TOL
TANGENT_TOL = MANIFOLD_TOL
ROTATION_TOL = MANIFOLD_TOL
REFERENCE_TOL = 1e-8
# A tracker (homtrack.sphere.Tracker, homtrack.lie.Tracker) has no horizon: it checks a reference
# callable once, over this window (s) from the time it starts, with the checks simulate uses.
TRACKER_WINDOW = 1.0


def as_array(name: str, x: Any, *, ndim: int | None = None, last: int | None = None) -> np.ndarray:
    """``x`` as a finite float64 numpy array, with optional rank and last-axis checks."""
    if np.iscomplexobj(x):
        raise ValueError(f"{name} must be real, got a complex array (its imaginary part would be dropped)")
    try:
        arr = np.asarray(x, dtype=float)
    except jax.errors.TracerArrayConversionError as err:
        raise ValueError(f"{name} is a JAX tracer: the checked functions run outside jax.jit/vmap; inside, "
                         "call the unchecked cores (homtrack.sphere.control, homtrack.lie.control)") from err
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be a numeric array, got {type(x).__name__}") from err
    if ndim is not None and arr.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {arr.shape}")
    if last is not None and (arr.ndim == 0 or arr.shape[-1] != last):
        raise ValueError(f"{name} must have last axis of length {last}, got shape {arr.shape}")
    if not np.isfinite(arr).all():  # ndarray methods: a single-state call checks 3-vectors,
        raise ValueError(f"{name} must be finite, but {_nonfinite_entries(name, arr)}")
    return arr


def _nonfinite_entries(name: str, arr: np.ndarray, first: int = 5) -> str:
    """How many entries of ``arr`` are NaN or infinite, naming the first ``first`` by index (the
    row of a batch to look at), e.g. ``"3 entries are NaN or infinite: q0[0, 1] = nan, ..."``."""
    where = np.argwhere(~np.isfinite(arr))
    shown = ", ".join(f"{name}{list(map(int, i)) if arr.ndim else ''} = {arr[tuple(i)]}".replace("'", "")
                      for i in where[:first])
    more = f" (and {len(where) - first} more)" if len(where) > first else ""
    return f"{len(where)} {'entry is' if len(where) == 1 else 'entries are'} NaN or infinite: {shown}{more}"


def positive(name: str, value: Any) -> float:
    """``value`` as a float that is finite and > 0 (a real number: not a string, bool or complex)."""
    if isinstance(value, (str, bytes, bool, np.bool_)) or np.iscomplexobj(value):
        raise ValueError(f"{name} must be a positive real number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be a positive number, got {value!r}") from err
    if not np.isfinite(v) or v <= 0.0:
        raise ValueError(f"{name} must be finite and > 0, got {v}")
    return v


def nonnegative(name: str, value: Any) -> Any:
    """``value`` as a float that is finite and >= 0 (a standard deviation, a spread). A JAX tracer
    passes unchecked: a sampler called inside ``jax.jit`` is checked by its caller."""
    if isinstance(value, jax.core.Tracer):
        return value
    if isinstance(value, (str, bytes, bool, np.bool_)) or np.iscomplexobj(value):
        raise ValueError(f"{name} must be a real number >= 0, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be a real number >= 0, got {value!r}") from err
    if not np.isfinite(v) or v < 0.0:
        raise ValueError(f"{name} must be finite and >= 0, got {v}")
    return v


def principal_moments(name: str, J: Any) -> tuple[float, float, float]:
    """``J`` as a rigid body's three principal moments of inertia (kg m^2): finite, > 0, and none
    more than the sum of the other two (the triangle inequality every rigid body satisfies)."""
    arr = np.asarray(J, dtype=float)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(f"{name} must be three positive principal moments of inertia (kg m^2), got {J}")
    # J_j + J_k - J_i = 2 * integral of x_i^2 dm >= 0; equality is a planar body (a thin plate,
    # e.g. diag(1, 2, 3)), allowed to round-off.
    if np.any(arr.sum() - 2 * arr < -1e-12 * arr.sum()):
        raise ValueError(f"{name} must satisfy the triangle inequality J_i <= J_j + J_k of a rigid body, got {J}")
    return tuple(float(x) for x in arr)


def positive_int(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


def float_dtype(name: str, value: Any) -> np.dtype:
    """``float32`` or ``float64`` from a name or dtype-like; anything else is a ValueError."""
    try:
        dt = np.dtype(value)
    except TypeError:
        dt = None
    if dt not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise ValueError(f"{name} must be 'float32' or 'float64', got {value!r}")
    return dt


def duration(t0: float, t_final: float) -> None:
    """``t_final`` is a run's duration (s) from ``t0``, not its end time; with a start ``t0 > 0``
    a ``t_final <= t0`` reads as an end time at or before the start, so it is refused."""
    if t0 > 0.0 and t_final <= t0:
        raise ValueError(
            f"t_final is the duration of the run from t0, not its end time: t0 = {t0:g} s with t_final = "
            f"{t_final:g} s would run from {t0:g} s to {t0 + t_final:g} s. A t_final <= t0 reads as an end time "
            f"at or before the start, so it is refused: to end at T, pass t_final = T - t0"
        )


def num_steps(t_final: float, dt: float, save_every: int) -> int:
    """``t_final / dt`` as an integer that ``save_every`` divides, or a ValueError."""
    ratio = t_final / dt
    num = int(round(ratio))
    if num < 1 or abs(num - ratio) > 1e-6 * max(1.0, ratio):
        raise ValueError(f"t_final must be a positive integer multiple of dt, got t_final / dt = {ratio}")
    if num % save_every:
        raise ValueError(
            f"save_every must divide the number of steps t_final / dt = {num}, got save_every = {save_every}"
        )
    return num


SAVED_MEMORY_FRACTION = 0.5
"""The share of the memory (a GPU's own, else the machine's) the saved samples of a simulate
call may take: the run also holds the states, each chunk's samples and the reference's, and a
caller's ``np.asarray`` of the result copies it once more."""

SAVED_MEMORY_ENV = "HOMTRACK_SAVED_MEMORY_GIB"
"""An environment variable that replaces that limit by a number of GiB (more for a machine
with swap, less to share it)."""


def memory_bytes() -> tuple[int, str]:
    """``(bytes, what)``: the memory the saved samples go to: the default device's own where it
    reports a limit (a GPU), else the machine's physical memory."""
    stats = getattr(jax.devices()[0], "memory_stats", lambda: None)()
    if stats and stats.get("bytes_limit"):
        return int(stats["bytes_limit"]), f"{jax.devices()[0].platform} device memory"
    return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"), "physical memory"


def saved_samples_fit(where: str, num_states: int, num_samples: int, floats_per_state: int, itemsize: int = 8) -> int:
    """The bytes of ``num_samples`` saved samples of ``num_states`` states of
    ``floats_per_state`` floats of ``itemsize`` bytes each, or a ValueError naming the size, the
    limit and what to change, when they exceed :data:`SAVED_MEMORY_FRACTION` of
    :func:`memory_bytes` (or :data:`SAVED_MEMORY_ENV` GiB): an allocation that large fails
    inside XLA, after the checks, with no hint of why."""
    need = num_states * num_samples * floats_per_state * itemsize
    override = os.environ.get(SAVED_MEMORY_ENV)
    if override:
        try:
            limit, what = float(override) * 2**30, f"${SAVED_MEMORY_ENV}"
        except ValueError:
            raise ValueError(f"{SAVED_MEMORY_ENV} must be a number of GiB, got {override!r}") from None
    else:
        total, what = memory_bytes()
        limit, what = SAVED_MEMORY_FRACTION * total, f"{SAVED_MEMORY_FRACTION:g} of the {total / 2**30:.1f} GiB of {what}"
    if need > limit:
        raise ValueError(
            f"{where}: the saved samples would take {need / 2**30:.1f} GiB ({num_states} states x {num_samples} saved "
            f"steps x {floats_per_state} floats x {itemsize} bytes), more than {limit / 2**30:.1f} GiB ({what}); "
            "raise save_every, simulate fewer states per call, or run a study (homtrack.study, homtrack verify), "
            f"which keeps per-state metrics, not states (or set {SAVED_MEMORY_ENV})")
    return need


def spd(name: str, A: Any, dim: int, *, distinct: bool = False) -> np.ndarray:
    """``A`` as a symmetric positive-definite ``dim x dim`` matrix (``dim`` entries: a diagonal);
    with ``distinct``, also with distinct eigenvalues."""
    M = as_array(name, A)
    if M.ndim == 1 and M.size == dim:
        M = np.diag(M)
    if M.shape != (dim, dim):
        raise ValueError(f"{name} must be a {dim}x{dim} matrix (or {dim} diagonal entries), got shape {M.shape}")
    if np.abs(M - M.T).max() > 1e-12 * max(1.0, np.abs(M).max()):
        raise ValueError(f"{name} must be symmetric")
    eig = np.linalg.eigvalsh(M)
    if eig.min() <= 0:
        raise ValueError(f"{name} must be positive definite; its smallest eigenvalue is {eig.min():.3g}")
    if distinct and np.min(np.diff(eig)) <= 1e-9 * eig.max():
        raise ValueError(
            f"{name} must have distinct eigenvalues (got {np.round(eig, 12).tolist()}): with a repeated "
            "eigenvalue tr(K (I - R)) has a continuum of critical points, so it is not a Morse function "
            "and not a navigation function"
        )
    return M


def unit_vectors(name: str, q: np.ndarray, tol: float = UNIT_TOL) -> None:
    # Plain ndarray arithmetic rather than np.linalg.norm: the checks of one state dominate
    # the latency of a single controller call (see bench/latency.py).
    dev = np.abs(np.sqrt((q * q).sum(axis=-1)) - 1.0)
    if dev.size and dev.max() > tol:
        i = np.unravel_index(int(np.argmax(dev)), dev.shape)
        raise ValueError(
            f"{name} must have unit norm (lie on the sphere): |{name}[{', '.join(map(str, i))}]| "
            f"differs from 1 by {dev.max():.3g} > {tol:g}"
        )


def tangent_vectors(name: str, q: np.ndarray, v: np.ndarray, qname: str, tol: float = TANGENT_TOL) -> None:
    dots = np.abs((q * v).sum(axis=-1)) / np.maximum(1.0, np.sqrt((v * v).sum(axis=-1)))
    if dots.size and dots.max() > tol:
        raise ValueError(
            f"{name} must be tangent to the sphere at {qname} ({qname} . {name} = 0), but "
            f"|{qname} . {name}| / max(1, |{name}|) reaches {dots.max():.3g} > {tol:g}"
        )


def project_sphere_state(qname: str, q: np.ndarray, vname: str, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Check ``q`` unit and ``v`` tangent at ``q`` to :data:`MANIFOLD_TOL`, then return them
    projected: ``q / |q|`` and the tangent part of ``v`` (shapes ``(*batch, n+1)``)."""
    unit_vectors(qname, q)
    tangent_vectors(vname, q, v, qname)
    q = q / np.sqrt((q * q).sum(axis=-1, keepdims=True))
    return q, v - (q * v).sum(axis=-1, keepdims=True) * q


QUATERNION_ORDERS = ("xyzw", "wxyz")
"""Quaternion orders: scipy's and ROS's ``(x, y, z, w)``, MuJoCo's and Eigen's ``(w, x, y, z)``."""


def quaternion_order(name: str, q: np.ndarray, order: str) -> np.ndarray:
    """Unit quaternions ``q (..., 4)`` in ``order`` as ``(x, y, z, w)``; a ``ValueError`` for an
    unknown order, and a ``RuntimeWarning`` for the one mistake that can be seen: the identity
    written in the other order, which reads as an exact half-turn (``(0, 0, 0, 1)`` in MuJoCo's
    order is a half-turn about z; ``(1, 0, 0, 0)`` in scipy's a half-turn about x)."""
    if order not in QUATERNION_ORDERS:
        raise ValueError(f"the quaternion order of {name} must be one of {QUATERNION_ORDERS}, got {order!r}")
    q = np.asarray(q, dtype=float)
    other_identity = q[..., 3] if order == "wxyz" else q[..., 0]
    if q.size and np.any(np.abs(np.abs(other_identity) - 1.0) < 1e-12):
        shown = "(0, 0, 0, 1)" if order == "wxyz" else "(1, 0, 0, 0)"
        other = "xyzw" if order == "wxyz" else "wxyz"
        import warnings

        warnings.warn(f"{name} holds the quaternion {shown}: read in the order {order!r} it is a half-turn, while in "
                      f"the order {other!r} it would be the identity; check the order it was written in",
                      RuntimeWarning, stacklevel=3)
    return np.concatenate([q[..., 1:], q[..., :1]], -1) if order == "wxyz" else q


def project_rotation(name: str, R: np.ndarray) -> np.ndarray:
    """Check ``R (*batch, d, d)`` is a rotation to :data:`MANIFOLD_TOL` and return its nearest
    rotation (the polar factor, by SVD); exact input comes back unchanged to round-off."""
    if rotation(name, R) <= 1e-14:
        return R
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt


@functools.lru_cache(maxsize=16)
def _eye(d: int) -> np.ndarray:
    eye = np.eye(d)
    eye.flags.writeable = False
    return eye


def rotation(name: str, R: np.ndarray, tol: float = ROTATION_TOL) -> float:
    """Check ``R (*batch, d, d)`` is a rotation to ``tol``; return ``max |R^T R - I|``."""
    d = R.shape[-1]
    if R.ndim < 2 or R.shape[-2] != d:
        raise ValueError(f"{name} must be a square matrix (or a batch of them), got shape {R.shape}")
    err = np.abs(np.swapaxes(R, -1, -2) @ R - _eye(d)).max(initial=0.0)
    if err > tol:
        raise ValueError(f"{name} must be orthogonal: max |{name}^T {name} - I| = {err:.3g} > {tol:g}")
    det = np.linalg.det(R)
    if (det < 0).any():
        raise ValueError(f"{name} must have determinant +1 (a rotation), got det = {det.min(initial=1.0):.3g}")
    return float(err)


def decreasing_time(t: float, t_last: float, caller: int | None) -> str:
    """A tracker's message for a call at ``t`` after one at ``t_last`` (``caller``: the thread that
    made it, which is named when it is another one)."""
    import threading

    msg = f"t must not decrease between calls: got t = {t} after t = {t_last} (call reset() to start again)"
    if caller is not None and caller != threading.get_ident():
        msg += ("; the last call came from another thread: threads sharing a tracker must call it in time order "
                "(read the clock and call under one lock of yours), or each use a tracker of its own")
    return msg


def hashable(name: str, f: Any) -> None:
    """``f`` (a reference, a static argument of the compiled calls) must be hashable; say why not."""
    try:
        hash(f)
    except TypeError as err:
        kind = type(f).__name__
        if dataclasses.is_dataclass(f) and not type(f).__dataclass_params__.frozen:
            why = (f"{kind} is a dataclass that is not frozen, and a mutable dataclass has no hash: declare it "
                   "@dataclasses.dataclass(frozen=True)")
        else:
            why = f"hashing the {kind} failed ({err}): hold arrays as tuples, or define __hash__ and __eq__"
        raise ValueError(f"{name} must be hashable (it is a compile-time constant of the compiled calls): {why}") from None


# The derivative checks of a reference probe it at seeded instants across the whole span, one in
# each of PROBES equal strata (at least REFERENCE_PROBES, one per step up to MAX_REFERENCE_PROBES),
# evaluated PROBE_CHUNK at a time so the vmapped evaluation compiles once per reference: an
# error confined to a few strata (a sign flip on part of the span) is caught and its time named.
REFERENCE_PROBES = 1024
MAX_REFERENCE_PROBES = 4096
PROBE_CHUNK = 1024


def probe_times(lo: float, hi: float, h: float, num_steps: int | None = None) -> np.ndarray:
    """``(P,)`` seeded instants in ``[lo + h, hi - h]``, one uniform in each of ``P`` equal strata,
    ``P`` a multiple of :data:`PROBE_CHUNK` covering ``num_steps`` (one per step) within
    ``[REFERENCE_PROBES, MAX_REFERENCE_PROBES]``. The same span gives the same instants."""
    want = min(max(num_steps or 0, REFERENCE_PROBES), MAX_REFERENCE_PROBES)
    P = -(-want // PROBE_CHUNK) * PROBE_CHUNK
    u = np.random.default_rng(0).random(P)
    return lo + h + (hi - lo - 2 * h) * (np.arange(P) + u) / P


def difference_step(lo: float, hi: float, eps: float) -> float:
    """The central-difference step (s) of the derivative checks for output of machine epsilon
    ``eps``: ~``eps^(1/3)``, which balances truncation (~h^2) against round-off (~eps / h): 1e-5 s
    for float64, 8e-3 s for float32; never more than a quarter of the span."""
    return min(0.25 * (hi - lo), 1.65 * eps ** (1 / 3))


def output_dtype(out: Any) -> np.dtype:
    """The least precise floating dtype among ``out``'s leaves (ShapeDtypeStructs or arrays);
    float64 when none is floating (integer zeros are exact)."""
    floats = [np.dtype(x.dtype) for x in jax.tree_util.tree_leaves(out) if jnp.issubdtype(x.dtype, jnp.floating)]
    return max(floats, key=lambda d: float(np.finfo(d).eps), default=np.dtype(np.float64))


def reference_dtype(out: Any) -> np.dtype:
    """``reference(t)``'s output dtype: float64 or float32, else a ValueError naming it."""
    dt = output_dtype(out)
    if dt not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise ValueError(f"reference(t) must return float64 (or float32) arrays, got {dt}: its round-off (eps "
                         f"{float(np.finfo(dt).eps):.2g}) is more than the derivative checks can tell from an error")
    return dt


class SphereReferenceCheck(NamedTuple):
    """What :func:`check_sphere_reference` learnt: ``n`` (the reference lives on S^n), the
    reference to use (a float32 one wrapped to float64 by :class:`Float64SphereReference`), its
    output ``dtype`` and ``peak_speed``, the largest ``|q_d_dot|`` probed (rad/s)."""

    n: int
    reference: Callable
    dtype: np.dtype
    peak_speed: float


@dataclasses.dataclass(frozen=True)
class Float64SphereReference:
    """A float32 reference on S^n (within :data:`MANIFOLD_TOL` of it) in float64, projected:
    ``q_d / |q_d|``, the tangent part of ``q_d_dot``, and ``q_d_ddot`` with the normal component
    of a curve on the sphere (``q_d . q_d_ddot = -|q_d_dot|^2``); shapes as the wrapped one's.
    Frozen, so equal wraps share compiled simulations."""

    reference: Callable

    def __call__(self, t):
        q, qd, qdd = (jnp.asarray(x, jnp.float64) for x in self.reference(t))
        q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
        qd = qd - jnp.sum(q * qd, -1, keepdims=True) * q
        qdd = qdd - (jnp.sum(q * qdd, -1, keepdims=True) + jnp.sum(qd * qd, -1, keepdims=True)) * q
        return q, qd, qdd


def sphere_reference(reference: Callable, t_span: tuple[float, float], n: int | None = None) -> int:
    """:func:`check_sphere_reference`, returning only ``n``; a caller that goes on to use the
    reference takes :attr:`SphereReferenceCheck.reference` from that function instead (a float32
    reference is used through its float64 projection)."""
    return check_sphere_reference(reference, t_span, n).n


def check_sphere_reference(reference: Callable, t_span: tuple[float, float], n: int | None = None, *,
                           num_steps: int | None = None) -> SphereReferenceCheck:
    """Check that ``reference(t) -> (q_d, q_d_dot, q_d_ddot)`` is a smooth curve on S^n over
    ``t_span = (t0, t1)`` (s) whose outputs are its derivatives, at the ends and at
    :func:`probe_times` (one per step of ``num_steps`` steps, within limits), all in a few
    vectorised evaluations. float64 output is held to :data:`REFERENCE_TOL`; float32 output to
    :data:`MANIFOLD_TOL` and then used through :class:`Float64SphereReference`."""
    if not callable(reference):
        raise ValueError(f"reference must be callable as reference(t) -> (q_d, q_d_dot, q_d_ddot), got {reference!r}")
    hashable("reference", reference)
    lo, hi = (float(x) for x in t_span)
    spec = returns_arrays(reference, ("q_d", "q_d_dot", "q_d_ddot"), range(3))
    dtype = reference_dtype(spec) if spec is not None else np.dtype(np.float64)
    f32 = dtype == np.dtype(np.float32)
    tol, tol2 = (MANIFOLD_TOL, MANIFOLD_TOL) if f32 else (REFERENCE_TOL, 1e-6)
    # float32 round-off divided by the step is ~1e-5 of the derivative: 1e-3 leaves a margin.
    fd_tol = 1e-3 if f32 else 1e-4
    about = (f" ({dtype} output is held to {tol:g}" + ("; within it, it is cast to float64 and projected)" if f32
             else "; float32 output to the float32 tolerance MANIFOLD_TOL)"))
    h = difference_step(lo, hi, float(np.finfo(dtype).eps))
    centres = probe_times(lo, hi, h, num_steps)
    times, q, qd, qdd = [], [], [], []
    for c in centres.reshape(-1, PROBE_CHUNK):
        # Stencils c -+ h of every probe, and the span's ends: one shape per reference.
        ts = np.concatenate([[lo, hi], c - h, c + h])
        try:
            out = _evaluate_reference(reference, jnp.asarray(ts))
        except Exception as err:  # any failure to trace is the user's reference, reported as such
            raise ValueError(
                "reference(t) must be a jax.numpy function of a scalar time returning three arrays "
                f"(q_d, q_d_dot, q_d_ddot); evaluating it under jax.jit/vmap failed: {type(err).__name__}: {err}"
            ) from err
        shapes = [np.shape(x)[1:] for x in out]
        if len(set(shapes)) != 1 or len(shapes[0]) != 1 or shapes[0][0] < 2:
            raise ValueError(f"reference(t) must return three vectors of one length n+1 >= 2, got shapes "
                             f"{', '.join(map(str, shapes))} at t = {lo}")
        times.append(ts)
        for acc, x in zip((q, qd, qdd), out):
            acc.append(np.asarray(x, dtype=float))
    ts, q, qd, qdd = (np.concatenate(x) for x in (times, q, qd, qdd))
    if n is None:
        n = q.shape[1] - 1
    if q.shape[1] != n + 1:
        raise ValueError(f"reference(t) returns points of R^{q.shape[1]}, but the state lives in R^{n + 1}")

    def first(bad: np.ndarray) -> int | None:
        """The index of the earliest time where ``bad``, or None."""
        return int(np.flatnonzero(bad)[np.argmin(ts[bad])]) if bad.any() else None

    ok = np.isfinite(q).all(1) & np.isfinite(qd).all(1) & np.isfinite(qdd).all(1)
    if (i := first(~ok)) is not None:
        raise ValueError(f"reference(t) returned NaN or infinite values at t = {ts[i]:.9g}")
    norm = np.sqrt((q * q).sum(1))
    if (i := first(np.abs(norm - 1.0) > tol)) is not None:
        raise ValueError(f"reference(t) must lie on the unit sphere{about}; |q_d| = {norm[i]:.12g} at t = {ts[i]:.9g}")
    speed2 = (qd * qd).sum(1)
    scale = np.maximum(np.maximum(1.0, speed2), np.sqrt((qdd * qdd).sum(1)))
    dot = (q * qd).sum(1)
    if (i := first(np.abs(dot) > tol * scale)) is not None:
        raise ValueError(f"reference(t): q_d_dot must be tangent (q_d . q_d_dot = 0){about}; it is {dot[i]:.3g} "
                         f"at t = {ts[i]:.9g}")
    curv = (q * qdd).sum(1) + speed2
    if (i := first(np.abs(curv) > tol2 * scale)) is not None:
        raise ValueError("reference(t): q_d_ddot is not the second derivative of a curve on the sphere with velocity "
                         f"q_d_dot (q_d . q_d_ddot + |q_d_dot|^2 = {curv[i]:.3g} at t = {ts[i]:.9g}){about}")
    # The derivatives must be those of the curve: at every probe c, the central difference of f
    # over c -+ h against the mean of f' at c -+ h (both f'(c) + O(h^2): two evaluations, not three).
    K = PROBE_CHUNK
    blocks = lambda x: x.reshape(-1, 2 * K + 2, *x.shape[1:])[:, 2:].reshape(-1, 2, K, *x.shape[1:])  # noqa: E731
    qs, qds, qdds = blocks(q), blocks(qd), blocks(qdd)
    g = 1.0 + np.abs(qdd).max()
    for name, prev, f, df in (("q_d_dot", "q_d", qs, qds), ("q_d_ddot", "q_d_dot", qds, qdds)):
        gap = np.abs((f[:, 1] - f[:, 0]) / (2 * h) - 0.5 * (df[:, 0] + df[:, 1])).max(-1).reshape(-1)
        bad = gap > fd_tol * g * max(1.0, np.abs(df).max())
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(
                f"reference(t): {name} disagrees with the finite difference of {prev} by {gap[i]:.3g} at "
                f"t = {centres[i]:.6g} s ({int(bad.sum())} of {bad.size} probes across [{lo:g}, {hi:g}] disagree, "
                f"the last at t = {centres[np.flatnonzero(bad)[-1]]:.6g} s); the derivatives must be those of the curve"
            )
    return SphereReferenceCheck(n, Float64SphereReference(reference) if f32 else reference, dtype,
                                float(np.sqrt(speed2.max())))


# A fixed step dt resolves the closed loop when dt * rate <= STEP_RATE_LIMIT, rate = max(the
# reference's peak speed, sqrt(kp/m), kd/m), its fastest rates: RK4's error per step is
# ~(dt rate)^5 / 120, 1e-7 at 0.1, and it grows 32-fold per doubling (its stability limit, ~2.8, is
# far beyond where the answer is already wrong).
STEP_RATE_LIMIT = 0.1


def warn_coarse_step(where: str, dt: float, peak_speed: float, kp: float, kd: float, mass: float = 1.0) -> None:
    """One ``UserWarning`` when ``dt`` (s) is too coarse for a loop tracking a reference of
    ``peak_speed`` (rad/s) with gains ``kp``, ``kd`` and mass ``mass``: ``dt * rate`` beyond
    :data:`STEP_RATE_LIMIT`, naming the rates and a ``dt`` that resolves them."""
    import warnings

    rates = {"the reference's peak speed |q_d_dot|": (peak_speed, "rad/s"),
             "sqrt(kp / mass)": (math.sqrt(kp / mass), "rad/s"), "kd / mass": (kd / mass, "1/s")}
    name, (rate, unit) = max(rates.items(), key=lambda kv: kv[1][0])
    if dt * rate <= STEP_RATE_LIMIT:
        return
    ideal = STEP_RATE_LIMIT / rate
    exp = math.floor(math.log10(ideal))
    suggest = max(m * 10.0**exp for m in (1, 2, 5) if m * 10.0**exp <= ideal)
    listed = ", ".join(f"{k} = {v:.3g} {u}" for k, (v, u) in rates.items())
    warnings.warn(
        f"{where}: dt = {dt:g} s is too coarse for this loop: dt * {name} = {dt * rate:.3g} > {STEP_RATE_LIMIT:g} "
        f"({listed}), where RK4's error per step, ~(dt * rate)^5 / 120, is no longer negligible; "
        f"try dt = {suggest:.3g} s or smaller",
        UserWarning, stacklevel=3,
    )


def returns_arrays(reference: Callable, names: tuple[str, ...], positions) -> Any:
    """``reference(t)`` must return ``len(names)`` outputs, those at ``positions`` JAX arrays (not
    Python lists, which would be stacked silently here and fail later in the loop). Returns the
    outputs' ``jax.ShapeDtypeStruct``s, or None when tracing failed (reported by the caller)."""
    try:
        out = jax.eval_shape(reference, jax.ShapeDtypeStruct((), jnp.float64))
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError,
            jax.errors.TracerBoolConversionError) as err:
        raise ValueError(f"reference(t) must be written with jax.numpy (jnp), not numpy or Python branching on t: "
                         f"{type(err).__name__}: {str(err)[:300]}") from err
    except Exception:  # other failures are reported with context by the evaluation that follows
        return None
    spec = ", ".join(names)
    if not isinstance(out, (tuple, list)) or len(out) != len(names):
        raise ValueError(f"reference(t) must return a tuple ({spec}), got {type(out).__name__}"
                         + (f" of length {len(out)}" if isinstance(out, (tuple, list)) else ""))
    for i in positions:
        if not isinstance(out[i], jax.ShapeDtypeStruct):
            raise ValueError(f"reference(t) must return {names[i]} as a jax array, got a {type(out[i]).__name__}: "
                             "build it with jnp.array / jnp.stack")
    return out


@functools.partial(setup_jit, static_argnums=0)
def _evaluate_reference(reference: Callable, times: jax.Array):
    return jax.vmap(lambda t: tuple(jnp.asarray(x) for x in reference(t)))(times)


@functools.partial(setup_jit, static_argnums=0)
def reference_at(reference: Callable, t: jax.Array):
    """``reference(t)``, compiled: evaluated eagerly, a reference costs one dispatch (and, the
    first time, one compilation) per operation."""
    return reference(t)


# --- results: no silent NaN -------------------------------------------------------------------
def _nonfinite_samples(arrays: Any) -> np.ndarray:
    """``(T, N)``: True where a saved sample of a rollout has a NaN or infinite entry. Each array
    (or pytree of arrays) has leading ``(T, N)``."""
    leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(arrays)]
    T, N = leaves[0].shape[:2]
    return np.logical_or.reduce([~np.isfinite(x.reshape(T, N, -1)).all(axis=2) for x in leaves])


def finite_rollouts(*arrays: Any) -> np.ndarray:
    """``(N,)``: True where every saved sample of a rollout is finite (leading ``(T, N)``)."""
    return ~_nonfinite_samples(arrays).any(axis=0)


def warn_nonfinite(where: str, t: Any, states: Any, *, reference: Callable | None = None,
                   steps: tuple[float, float, int] | None = None) -> np.ndarray:
    """Return the ``finite (N,)`` mask of ``states`` (leading ``(T, N)``) and, if any rollout became
    non-finite, emit one ``RuntimeWarning`` saying how many and from when; with ``reference`` and
    ``steps = (t0, dt, num_steps)``, also whether and where the reference itself was not finite at
    the RK stage times the loop used (the usual cause). All of this runs only on failure."""
    import warnings

    bad = _nonfinite_samples(states)
    N = bad.shape[1]
    finite = ~bad.any(axis=0)
    if finite.all():
        return finite
    t = np.asarray(t)
    first = t[np.argmax(bad, axis=0)[~finite]]
    msg = (f"{where}: {int((~finite).sum())} of {N} rollouts became NaN or infinite (the first by t = "
           f"{first.min():.6g} s, the last by t = {first.max():.6g} s); result.finite marks the finite ones")
    if reference is not None and steps is not None:
        t_start, h, num = steps
        stage_times = np.unique(t_start + h * (np.arange(num)[:, None] + np.asarray(NODES)))
        upto = stage_times[stage_times <= first.max() + 1e-12]
        t_bad = _first_nonfinite_time(reference, upto)
        if t_bad is not None:
            msg += f". The reference itself is NaN or infinite at the stage time t = {t_bad:.9g} s"
        else:
            msg += (". The reference is finite at every stage time used: the states diverged (initial speeds or "
                    "gains too large for dt? try a smaller dt)")
    warnings.warn(msg, RuntimeWarning, stacklevel=3)
    return finite


def _first_nonfinite_time(reference: Callable, times: np.ndarray, chunk: int = 1 << 16) -> float | None:
    for start in range(0, times.size, chunk):
        ts = times[start : start + chunk]
        ok = np.asarray(_reference_finite(reference, jnp.asarray(np.pad(ts, (0, chunk - ts.size), mode="edge"))))
        ok = ok[: ts.size]
        if not ok.all():
            return float(ts[np.argmin(ok)])
    return None


@functools.partial(jax.jit, static_argnums=0)
def _reference_finite(reference: Callable, times: jax.Array) -> jax.Array:
    def one(t):
        return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(reference(t))]))

    return jax.vmap(one)(times)
