"""Per-state metrics of a study and their exact reductions.

Nothing is saved along time (memory O(N)): each rollout carries its last time outside the
tolerance (its convergence time), its peak control effort, and the times its error fell through
:data:`RATE_BAND`, from which a decay rate is estimated and compared with the eigenvalues of the
linearised error system at ``0_TQ``. At the horizon each rollout is classified into
:data:`OUTCOMES`:

* ``converged``: configuration and velocity errors both below ``tol`` at ``t_final``;
* ``not_converged``: finite, but not within ``tol`` by the horizon;
* ``diverged``: a velocity error above ``diverge`` at the horizon or at any time before (the
  controller drove the state off; it may have overflowed since);
* ``nan``: the state became non-finite without running off first (a controller singularity,
  e.g. a chart's pole).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

OUTCOMES = ("converged", "not_converged", "diverged", "nan")


@dataclasses.dataclass(frozen=True)
class Settings:
    """Horizon ``t_final`` (s), RK4 step ``dt`` (s), tolerance ``tol`` on both errors, the
    divergence threshold ``diverge``, the number of states per compiled chunk, and the practical
    bound ``settle_tol`` (rad, or the length unit; rad/s) that a held, saturated or disturbed loop
    is asked to settle within, since it cannot reach ``tol``."""

    t_final: float = 15.0
    dt: float = 1e-2
    tol: float = 1e-6
    diverge: float = 1e4
    chunk: int = 1024
    settle_tol: float = 0.02

    def __post_init__(self) -> None:
        for name in ("t_final", "dt", "tol", "diverge", "settle_tol"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")
        steps = self.t_final / self.dt
        if abs(steps - round(steps)) > 1e-9 * steps:
            raise ValueError(f"t_final must be an integer multiple of dt, got t_final / dt = {steps}")
        if self.chunk < 1:
            raise ValueError(f"chunk must be >= 1, got {self.chunk}")

    @property
    def num_steps(self) -> int:
        return int(round(self.t_final / self.dt))


RATE_BAND = (1e-2, 1e-5)  # the decay rate is measured while the modal norm z falls through this band


def rate_form(eigenvalues: np.ndarray) -> tuple[float, float]:
    """``(a, b)`` of the modal norm ``z^2 = |e_dot|^2 + a e.e_dot + b |e|^2`` for a linearisation
    with these eigenvalues. If the slowest is a complex pair ``-s +- i w``, ``(2 s, s^2 + w^2)``: then
    ``z = |e_dot - conj(lambda) e|``, which on that mode is ``w |c| exp(-s t)`` exactly, with no
    oscillation (``hypot(|e|, |e_dot|)`` oscillates with the mode's phase, and the last time it
    crossed a level is late by up to half a period, which reads as a faster rate). Otherwise
    ``(0, 1)``: ``z = hypot(|e|, |e_dot|)``, whose slowest component is a plain exponential."""
    eig = np.asarray(eigenvalues)
    slow = eig[np.argmax(eig.real)]
    if abs(slow.imag) > 1e-9 * max(1.0, abs(slow.real)):
        return float(-2.0 * slow.real), float(abs(slow) ** 2)
    return 0.0, 1.0


def modal_norm(e: jax.Array, e_dot: jax.Array, form: tuple[float, float]) -> jax.Array:
    """``z`` of :func:`rate_form` for error vectors ``e, e_dot`` ``(..., d)``: ``(...)``."""
    a, b = form
    z2 = jnp.sum(e_dot * e_dot, -1) + a * jnp.sum(e * e_dot, -1) + b * jnp.sum(e * e, -1)
    return jnp.sqrt(jnp.maximum(z2, 0.0))


TAIL = 0.1  # the ultimate bound is the largest error over this last fraction of the horizon


def start_metrics(like: jax.Array, extremes: dict | None = None) -> tuple:
    """The metrics' carry: ten per-state arrays, and the running maxima of a system's
    ``extremes`` (``{name: (N,)}``, see :func:`track`), here their values at ``t = 0``."""
    zeros = jnp.zeros_like(like)
    return (zeros,) * 9 + (jnp.full_like(like, jnp.inf), dict(extremes or {}))


def track(carry_metrics, t, err, verr, z, effort, settings: Settings, saturated=False, extremes=None):
    """Update the per-state metrics with the errors at time ``t`` (``z``: :func:`modal_norm`),
    the effort applied over the step from ``t``, whether the actuators saturated there, and a
    system's ``extremes`` at ``t`` (``{name: value}``, e.g. the quadrotor's position error):
    their maxima over time are reported as ``max_<name>`` (a non-finite value as ``inf``)."""
    *carry_metrics, peaks = carry_metrics
    last_bad, peak, t_hi, t_lo, ult, ult_v, unsettled, sat_steps, effort_sum, t_div = carry_metrics
    # the first time the velocity error passed the divergence threshold: a state that runs off
    # and then overflows to NaN diverged, it did not hit a singularity
    t_div = jnp.where((verr > settings.diverge) & (t < t_div), t, t_div)
    bad = ~((err < settings.tol) & (verr < settings.tol))
    last_bad = jnp.where(bad, t, last_bad)
    effort = jnp.where(jnp.isfinite(effort), effort, jnp.inf)
    peak = jnp.maximum(peak, effort)
    z = jnp.where(jnp.isfinite(z), z, jnp.inf)
    t_hi = jnp.where(z > RATE_BAND[0], t, t_hi)
    t_lo = jnp.where(z > RATE_BAND[1], t, t_lo)
    # NaN errors are carried as NaN (max would drop them): the state counts as non-finite.
    tail = t >= (1.0 - TAIL) * settings.t_final - 1e-9 * settings.dt
    ult = jnp.where(tail, jnp.where(jnp.isnan(err) | jnp.isnan(ult), jnp.nan, jnp.maximum(ult, err)), ult)
    ult_v = jnp.where(tail, jnp.where(jnp.isnan(verr) | jnp.isnan(ult_v), jnp.nan, jnp.maximum(ult_v, verr)), ult_v)
    out = ~((err < settings.settle_tol) & (verr < settings.settle_tol))
    unsettled = jnp.where(out, t, unsettled)
    sat_steps = sat_steps + jnp.asarray(saturated, err.dtype)
    effort_sum = effort_sum + effort
    peaks = {k: jnp.maximum(v, jnp.where(jnp.isnan(extremes[k]), jnp.inf, extremes[k])) for k, v in peaks.items()}
    return last_bad, peak, t_hi, t_lo, ult, ult_v, unsettled, sat_steps, effort_sum, t_div, peaks


def scan_with_metrics(step, state, errors, settings: Settings, xs):
    """Run ``step((*state, metrics), x)`` over ``xs`` (one entry per step) from
    ``state = (.., config, velocity)``, the metrics starting from the errors at t = 0; return
    the per-state metrics at the horizon."""
    err0, verr0, z0, *extremes = errors(0.0, *state[-2:])
    extremes = extremes[0] if extremes else None
    zeros = jnp.zeros_like(err0)
    metrics = track(start_metrics(err0, extremes), 0.0, err0, verr0, z0, zeros, settings, extremes=extremes)
    final, _ = jax.lax.scan(step, (*state, metrics), xs)
    err, verr, *_ = errors(settings.num_steps * settings.dt, *final[-3:-1])
    return metrics_out(final[-1], err, verr, settings) | {"initial_error": err0}


def metrics_out(metrics, err, verr, settings: Settings):
    last_bad, peak, t_hi, t_lo, ult, ult_v, unsettled, sat_steps, effort_sum, t_div, peaks = metrics
    return {f"max_{k}": v for k, v in peaks.items()} | {"time_to_diverge": t_div, "final_error": err, "final_velocity_error": verr, "time_to_converge": last_bad,
            "peak_effort": peak, "t_band_enter": t_hi, "t_band_exit": t_lo, "ultimate_error": ult,
            "ultimate_velocity_error": ult_v, "time_to_settle": unsettled,
            "saturation_duty": sat_steps / settings.num_steps, "mean_effort": effort_sum / settings.num_steps}


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Exact two-sided binomial confidence interval for ``k`` successes in ``n`` trials."""
    from scipy.stats import beta

    if not 0 <= k <= n or n < 1:
        raise ValueError(f"need 0 <= k <= n and n >= 1, got k={k}, n={n}")
    a = 1.0 - confidence
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def classify(metrics: dict[str, np.ndarray], settings: Settings) -> np.ndarray:
    """Outcome index into :data:`OUTCOMES` for each state."""
    err, verr = metrics["final_error"], metrics["final_velocity_error"]
    finite = np.isfinite(err) & np.isfinite(verr) & np.isfinite(metrics["peak_effort"])
    conv = finite & (err < settings.tol) & (verr < settings.tol)
    div = ~conv & ((finite & (verr > settings.diverge)) | np.isfinite(metrics["time_to_diverge"]))
    return np.where(div, 2, np.where(~finite, 3, np.where(conv, 0, 1)))


def settled(metrics: dict[str, np.ndarray], settings: Settings) -> np.ndarray:
    """Per state: settled within ``settings.settle_tol`` (both ultimate errors below it, neither
    diverged nor non-finite): what a perturbed study judges its rollouts by."""
    finite = classify(metrics, settings) < 2
    return finite & (metrics["ultimate_error"] < settings.settle_tol) & \
        (metrics["ultimate_velocity_error"] < settings.settle_tol)


def decay_rate(metrics: dict[str, np.ndarray], settings: Settings) -> np.ndarray:
    """Per-state exponential decay rate of the modal norm ``z`` (:func:`rate_form`): ``log(hi / lo)
    / (t_lo - t_hi)`` with ``t_hi, t_lo`` the last times ``z`` exceeded :data:`RATE_BAND` ``(hi,
    lo)``; NaN where ``z`` did not fall through the band."""
    t_hi, t_lo = metrics["t_band_enter"], metrics["t_band_exit"]
    ok = (t_lo > t_hi) & (t_lo < settings.t_final - settings.dt / 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        rate = math.log(RATE_BAND[0] / RATE_BAND[1]) / (t_lo - t_hi)
    return np.where(ok, rate, np.nan)


def summarise(metrics: dict[str, np.ndarray], settings: Settings) -> dict:
    outcome = classify(metrics, settings)
    n = outcome.size
    k = int((outcome == 0).sum())
    lo, hi = clopper_pearson(k, n)
    conv_t = metrics["time_to_converge"][outcome == 0]
    rate = decay_rate(metrics, settings)
    q = lambda x, p: float(np.quantile(x, p)) if x.size else float("nan")  # noqa: E731
    return {
        "n": n,
        "counts": {name: int((outcome == i).sum()) for i, name in enumerate(OUTCOMES)},
        "fraction_converged": k / n,
        "ci95": [lo, hi],
        "time_to_converge_s": {"median": q(conv_t, 0.5), "p95": q(conv_t, 0.95), "max": q(conv_t, 1.0)},
        "peak_effort": {"median": q(metrics["peak_effort"][np.isfinite(metrics["peak_effort"])], 0.5),
                        "max": float(np.nanmax(np.where(np.isfinite(metrics["peak_effort"]), metrics["peak_effort"], np.nan)))
                        if np.isfinite(metrics["peak_effort"]).any() else float("nan")},
        "decay_rate_median": float(np.nanmedian(rate)) if np.isfinite(rate).any() else float("nan"),
        "decay_rate_states": int(np.isfinite(rate).sum()),
        "extremes": {k[len("max_"):]: _quantiles(np.where(np.isnan(v), np.inf, v)) for k, v in sorted(metrics.items())
                     if k.startswith("max_")},
    } | _practical(metrics, outcome, settings)


def _quantiles(x: np.ndarray) -> dict:
    """Median, p95 and max over every state (a diverged state's ``inf`` included)."""
    return {"median": float(np.quantile(x, 0.5)), "p95": float(np.quantile(x, 0.95)), "max": float(x.max())}


def _practical(metrics: dict[str, np.ndarray], outcome: np.ndarray, settings: Settings) -> dict:
    """What a held, saturated or disturbed loop is judged by: the ultimate bound (per state the
    largest error over the last :data:`TAIL` of the horizon; median, p95, max over the states that
    neither diverged nor became non-finite, which are counted apart), the fraction settled within
    ``settle_tol``, the time to settle, mean effort and saturation duty cycle."""
    finite = outcome < 2
    ult, ult_v = metrics["ultimate_error"][finite], metrics["ultimate_velocity_error"][finite]
    ok = settled(metrics, settings)
    t_settle = metrics["time_to_settle"][ok]

    def quantiles(x):
        if not x.size:
            return {"median": float("nan"), "p95": float("nan"), "max": float("nan")}
        return {"median": float(np.quantile(x, 0.5)), "p95": float(np.quantile(x, 0.95)), "max": float(x.max())}

    return {
        "ultimate_error": quantiles(ult),
        "ultimate_velocity_error": quantiles(ult_v),
        "fraction_settled": float(ok.mean()),
        "time_to_settle_s": quantiles(t_settle),
        "mean_effort_median": float(np.median(metrics["mean_effort"][finite])) if finite.any() else float("nan"),
        "saturation_duty_mean": float(np.mean(metrics["saturation_duty"][finite])) if finite.any() else float("nan"),
    }
