"""Tuning under limits: the fastest bandwidth whose Monte-Carlo settles often enough without
saturating too long (``homtrack tune``).

The search scales the system's gains as one bandwidth ``s``: ``kp -> s^2 kp``, ``kd -> s kd``
(:meth:`~homtrack.study.systems.base.System.with_gains` factors). Every mode of the error
system's linearisation keeps its damping ratio and has its frequency multiplied by ``s``
(:mod:`homtrack.design`), so ``s`` is the bandwidth relative to the system's own gains. For
each ``s`` the study (:func:`~homtrack.study.engine.study`, its seeds and Clopper-Pearson
intervals) runs the paper's controller on ``num`` states under the torque limit, and the
request is met where the settled fraction is at least ``settled`` and the mean saturation duty
at most ``duty``. A faster loop saturates more, so the feasible bandwidths are taken to be an
interval from below; a bisection in ``log s`` finds its top. The chosen ``s`` is then checked
on a fresh set of states (``check_seed``, not used in the search).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from homtrack.study.metrics import Settings
from homtrack.study.perturbations import Perturbations

__all__ = ["tune", "holding_torque"]

def holding_torque(system_name: str, samples: int = 2001) -> float:
    """The largest actuator channel (N m, or N) that the system's reference needs with zero error
    (its feedforward), over ``samples`` times of the study's horizon: a torque limit at or below
    it cannot even hold the reference."""
    import jax
    import jax.numpy as jnp

    from homtrack.study.shards import system_for

    if system_name != "so3":
        raise ValueError(f"holding_torque knows so3, not {system_name!r}")
    system = system_for(system_name)
    ts = jnp.linspace(0.0, Settings().t_final, samples)
    J = jnp.asarray(system.J)

    def need(t):
        _, w, w_dot = system.reference(t)
        return J * w_dot + jnp.cross(w, J * w)  # Euler's equations along the reference

    return float(jnp.max(jnp.abs(jax.vmap(need)(ts))))


def _evaluate(system_name, s, saturation, speed, num, seed, settings):
    from homtrack.study.engine import study

    r = study(system_name, controllers=("homtrack",), speeds=(speed,), num=num, seed=seed, settings=settings,
              perturbations=Perturbations(saturation=saturation), progress=False, confirm=(), gains=(s * s, s))
    (cell,) = r["cells"].values()
    return {"bandwidth": s, "fraction_settled": cell["fraction_settled"], "ci95": cell["ci95"],
            "saturation_duty": cell["saturation_duty_mean"], "decay_rate_median": cell["decay_rate_median"],
            "predicted_decay_rate": r["predicted_decay_rate"],
            "time_to_settle_median_s": cell["time_to_settle_s"]["median"]}


def tune(system_name: str = "so3", *, torque_limit: float, settled: float = 0.99, duty: float = 0.2,
         speed: float = 1.0, num: int = 512, seed: int = 0, check_seed: int = 1, low: float = 0.25,
         high: float = 8.0, steps: int = 8, settings: Settings = Settings(), out: str | None = None,
         progress: bool = True) -> dict:
    """The fastest bandwidth ``s`` (a factor on the system's own gains' frequencies) in ``[low,
    high]`` whose study settles at least ``settled`` of ``num`` states (at velocity scale
    ``speed``) with a mean saturation duty at most ``duty``, under ``torque_limit`` per channel;
    then the same study at ``s`` on ``num`` fresh states (``check_seed``).

    Returns ``{"system", "request", "bandwidth", "points": [...], "check": {...}, "met"}``; each
    point holds the settled fraction (with its 95% interval), the duty, the measured and
    predicted decay rates and the median time to settle. With ``out``, writes ``tune.json`` and
    the figure ``tune_<system>.png``. A ``ValueError`` names a bad request: a limit at or below
    :func:`holding_torque`, fractions outside ``(0, 1]``, a bracket that is not ``0 < low < high``,
    or a request that even ``low`` does not meet."""
    if system_name != "so3":
        raise ValueError(f"system must be so3 for tune (the torque limit is per body axis), got {system_name!r}")
    if not (math.isfinite(torque_limit) and torque_limit > 0):
        raise ValueError(f"torque_limit must be a finite number > 0 (N m), got {torque_limit!r}")
    hold = holding_torque(system_name)
    if torque_limit <= hold:
        raise ValueError(f"torque_limit = {torque_limit:g} N m is at or below the {hold:.4g} N m that the reference "
                         "needs at rest on its own: no gains can track it")
    if not (0 < settled <= 1):
        raise ValueError(f"settled must be a fraction in (0, 1], got {settled!r}")
    if not (0 <= duty <= 1):
        raise ValueError(f"duty must be a fraction in [0, 1], got {duty!r}")
    if not (0 < low < high and math.isfinite(high)):
        raise ValueError(f"the bracket must be 0 < low < high < inf, got low = {low!r}, high = {high!r}")
    if steps < 1 or num < 1:
        raise ValueError(f"steps and num must be >= 1, got {steps}, {num}")
    points = []

    def run(s):
        p = _evaluate(system_name, s, torque_limit, speed, num, seed, settings)
        p["meets"] = bool(p["fraction_settled"] >= settled and p["saturation_duty"] <= duty)
        points.append(p)
        if progress:
            print(f"  bandwidth {s:7.4g}: settled {100 * p['fraction_settled']:6.2f}%, saturation duty "
                  f"{100 * p['saturation_duty']:5.2f}% -> {'meets' if p['meets'] else 'misses'} the request", flush=True)
        return p["meets"]

    if not run(low):
        raise ValueError(f"even bandwidth low = {low:g} does not meet the request (settled >= {settled:g}, duty <= "
                         f"{duty:g}) under torque_limit = {torque_limit:g}: lower low, or relax the request")
    lo, hi = low, high
    if run(high):
        lo = hi
    else:
        for _ in range(steps):
            mid = math.sqrt(lo * hi)
            lo, hi = (mid, hi) if run(mid) else (lo, mid)
    best = lo
    check = _evaluate(system_name, best, torque_limit, speed, num, check_seed, settings)
    check["meets"] = bool(check["fraction_settled"] >= settled and check["saturation_duty"] <= duty)
    result = {"system": system_name, "request": {"torque_limit": torque_limit, "settled": settled, "duty": duty,
                                                  "speed": speed, "num": num, "seed": seed, "check_seed": check_seed},
              "holding_torque": hold, "bandwidth": best, "gains": (best * best, best),
              "points": sorted(points, key=lambda p: p["bandwidth"]), "check": check, "met": check["meets"],
              "settings": dataclasses.asdict(settings)}
    if out is not None:
        outdir = Path(out)
        outdir.mkdir(parents=True, exist_ok=True)
        result["figure"] = str(tune_figure(result, outdir / f"tune_{system_name}.png"))
        (outdir / "tune.json").write_text(json.dumps(result, indent=2))
    return result


def tune_figure(result: dict, path) -> Path:
    """Settled fraction and saturation duty against the bandwidth (the request's bounds dotted,
    the chosen bandwidth and its fresh-state check marked), and the measured decay rate against
    the linearisation's prediction."""
    from matplotlib.figure import Figure

    pts = result["points"]
    s = np.array([p["bandwidth"] for p in pts])
    req = result["request"]
    ticks = [2.0**k for k in range(math.floor(math.log2(s.min())), math.ceil(math.log2(s.max())) + 1)]

    fig = Figure(figsize=(11, 3.4), dpi=120)
    panels = (("fraction_settled", "settled (%)", "settled", "requested", "tab:blue"),
              ("saturation_duty", "saturation duty (%)", "duty", "allowed", "tab:orange"))
    for k, (key, ylabel, bound, word, color) in enumerate(panels):
        ax = fig.add_subplot(1, 3, k + 1)
        ax.semilogx(s, [100 * p[key] for p in pts], "o-", color=color)
        ax.axhline(100 * req[bound], color="k", ls=":", lw=0.8, label=f"{word} {100 * req[bound]:g}%")
        ax.plot([result["bandwidth"]], [100 * result["check"][key]], "r*", ms=10, label="chosen, fresh states")
        ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
        ax.minorticks_off()  # the log axis's own minor labels (3x10^-1 ...) collide
        ax.set_xlabel("bandwidth (factor on the system's frequencies)")
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=7)
    ax = fig.add_subplot(1, 3, 3)
    pred = np.array([p["predicted_decay_rate"] for p in pts])
    meas = np.array([p["decay_rate_median"] for p in pts])
    ax.loglog(pred, meas, "o", label="measured (median over states)")
    lim = [min(pred.min(), np.nanmin(meas)) * 0.8, max(pred.max(), np.nanmax(meas)) * 1.2]
    ax.loglog(lim, lim, "k--", lw=0.8, label="predicted by the linearisation")
    ax.set_xlabel("predicted decay rate (1/s)")
    ax.set_ylabel("measured decay rate (1/s)")
    ax.legend(fontsize=7)
    fig.suptitle(f"homtrack tune --system {result['system']} --torque-limit {req['torque_limit']:g}: "
                 f"bandwidth {result['bandwidth']:.3g}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    return Path(path)
