"""Checks of user input at the public API boundary, raising ``ValueError`` that names the
argument and the condition it broke. These run once per call, in numpy, never inside jitted
loops."""

from __future__ import annotations

import functools
from typing import Any, Callable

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


def sphere_reference(reference: Callable, t_span: tuple[float, float], n: int | None = None) -> int:
    """Evaluate ``reference`` at a few times in ``t_span`` and check that it is a smooth curve on
    S^n with consistent derivatives; return n."""
    if not callable(reference):
        raise ValueError(f"reference must be callable as reference(t) -> (q_d, q_d_dot, q_d_ddot), got {reference!r}")
    lo, hi = t_span
    returns_arrays(reference, ("q_d", "q_d_dot", "q_d_ddot"), range(3))
    times = np.unique(np.concatenate([[lo, hi], np.linspace(lo, hi, 17)]))
    try:
        qs, qds, qdds = (np.asarray(x, dtype=float) for x in _evaluate_reference(reference, jnp.asarray(times)))
    except Exception as err:  # any failure to trace is the user's reference, reported as such
        raise ValueError(
            "reference(t) must be a jax.numpy function of a scalar time returning three arrays "
            f"(q_d, q_d_dot, q_d_ddot); evaluating it under jax.jit/vmap failed: {type(err).__name__}: {err}"
        ) from err
    for t, q, qd, qdd in zip(times, qs, qds, qdds):
        if q.ndim != 1 or q.shape != qd.shape or q.shape != qdd.shape or q.size < 2:
            raise ValueError(
                f"reference(t) must return three vectors of one length n+1 >= 2, got shapes "
                f"{q.shape}, {qd.shape}, {qdd.shape} at t = {t}"
            )
        if n is None:
            n = q.size - 1
        if q.size != n + 1:
            raise ValueError(f"reference(t) returns points of R^{q.size}, but the state lives in R^{n + 1}")
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd)) and np.all(np.isfinite(qdd))):
            raise ValueError(f"reference(t) returned NaN or infinite values at t = {t}")
        if abs(np.linalg.norm(q) - 1.0) > REFERENCE_TOL:
            raise ValueError(f"reference(t) must lie on the unit sphere; |q_d| = {np.linalg.norm(q):.12g} at t = {t}")
        scale = max(1.0, float(qd @ qd), float(np.linalg.norm(qdd)))
        if abs(q @ qd) > REFERENCE_TOL * scale:
            raise ValueError(f"reference(t): q_d_dot must be tangent (q_d . q_d_dot = 0); it is {q @ qd:.3g} at t = {t}")
        if abs(q @ qdd + qd @ qd) > 1e-6 * scale:
            raise ValueError(
                "reference(t): q_d_ddot is not the second derivative of a curve on the sphere "
                f"(q_d . q_d_ddot + |q_d_dot|^2 = {q @ qdd + qd @ qd:.3g} at t = {t})"
            )
    assert n is not None
    # The derivatives must be those of the curve: central differences at three times.
    h = 1e-5 * max(1.0, hi - lo)
    probe = lo + (hi - lo) * np.array([0.21, 0.5, 0.83])
    stencil = np.concatenate([probe - h, probe, probe + h])
    q, qd, qdd = (np.asarray(x, dtype=float) for x in _evaluate_reference(reference, jnp.asarray(stencil)))
    k = probe.size
    scale = 1.0 + np.abs(qdd).max()
    for name, f, df in (("q_d_dot", q, qd), ("q_d_ddot", qd, qdd)):
        fd = (f[2 * k :] - f[:k]) / (2 * h)
        gap = np.abs(fd - df[k : 2 * k]).max()
        if gap > 1e-4 * scale * max(1.0, np.abs(df).max()):
            raise ValueError(
                f"reference(t): {name} disagrees with the finite difference of the previous output by "
                f"{gap:.3g}; the derivatives must be those of the curve"
            )
    return n


def returns_arrays(reference: Callable, names: tuple[str, ...], positions) -> None:
    """``reference(t)`` must return ``len(names)`` outputs, those at ``positions`` JAX arrays (not
    Python lists, which would be stacked silently here and fail later in the loop)."""
    try:
        out = jax.eval_shape(reference, jax.ShapeDtypeStruct((), jnp.float64))
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError,
            jax.errors.TracerBoolConversionError) as err:
        raise ValueError(f"reference(t) must be written with jax.numpy (jnp), not numpy or Python branching on t: "
                         f"{type(err).__name__}: {str(err)[:300]}") from err
    except Exception:  # other failures are reported with context by the evaluation that follows
        return
    spec = ", ".join(names)
    if not isinstance(out, (tuple, list)) or len(out) != len(names):
        raise ValueError(f"reference(t) must return a tuple ({spec}), got {type(out).__name__}"
                         + (f" of length {len(out)}" if isinstance(out, (tuple, list)) else ""))
    for i in positions:
        if not isinstance(out[i], jax.ShapeDtypeStruct):
            raise ValueError(f"reference(t) must return {names[i]} as a jax array, got a {type(out[i]).__name__}: "
                             "build it with jnp.array / jnp.stack")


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
