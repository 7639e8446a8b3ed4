"""The study engine: sample seeded states, run every controller on them in chunks, reduce.

A *study* (:func:`study`) samples N initial states on TQ (configurations uniform for the
invariant measure, velocities Gaussian with a chosen speed scale), rolls every controller of a
system (:mod:`homtrack.study.systems`) out on the same states, classifies each rollout
(:mod:`homtrack.study.metrics`) and writes the report (:mod:`homtrack.study.report`) and the
replay files of the worst states (:func:`replay`). States are processed in cache-sized chunks,
on one thread per CPU, with a progress bar (:func:`~homtrack.study.cells.run_cell`).
"""

from __future__ import annotations

import dataclasses
import functools
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.study.cells import run_cell
from homtrack.study.metrics import OUTCOMES, Settings, classify, settled, summarise
from homtrack.study.perturbations import Perturbations, fingerprint
from homtrack.study.report import markdown_report
from homtrack.study.shards import SHARD_SIZE, Checkpoint, Plan, Tally, gather, run_plans, states_at, system_for
from homtrack.study.systems import SYSTEMS, System


CONFIRM = (4, 16)  # the finer steps a failure is confirmed at: dt / 4, then dt / 16


class _LazyStates:
    """The initial states of one speed scale, regenerated from their shards when a figure needs
    them (the S^2 basins): the shards return metrics, not states."""

    def __init__(self, plan: Plan, si: int) -> None:
        self.plan, self.si = plan, si

    @functools.cached_property
    def value(self):
        parts = [self.plan.shard_inputs(self.si, s)[0] for s in range(self.plan.shards_per_speed)]
        return jax.tree_util.tree_map(lambda *xs: np.concatenate([np.asarray(x) for x in xs]), *parts)

    def __getitem__(self, i):
        return self.value[i]


def _state_to_json(state, idx) -> dict:
    g, xi = state
    return {"g": jax.tree_util.tree_map(lambda a: np.asarray(a)[idx].tolist(), g), "xi": np.asarray(xi)[idx].tolist()}


def _state_from_json(d: dict, system: System):
    return system.config_from_lists(d["g"]), jnp.asarray(d["xi"])


def study(system_name: str, *, controllers: tuple[str, ...] | None = None, speeds: tuple[float, ...] = (1.0, 10.0),
          num: int = 10_000, seed: int = 0, settings: Settings = Settings(), out: str | None = None,
          progress: bool = True, keep_worst: int = 8, perturbations: Perturbations = Perturbations(),
          shard_size: int = SHARD_SIZE, dask=None, devices=None, checkpoint: str | None = None,
          gains: tuple[float, float] | None = None, confirm: tuple[int, ...] = CONFIRM) -> dict:
    """Run every controller at every speed scale on the same seeded states, under the same
    ``perturbations`` (the same draws for every controller); return the summary.

    A state a controller fails on (any outcome but converged, in a study without perturbations)
    is run again at ``dt / confirm[0]``, those still failing at ``dt / confirm[1]``, and so on
    (:func:`confirm_failures`); it counts as the controller's failure only if it fails at the
    finest step. Each cell reports both counts (``counts`` confirmed, ``counts_at_dt`` at the
    study's step); ``confirm=()`` counts the failures at ``dt``.

    The states are drawn and run in shards of ``shard_size`` (:mod:`homtrack.study.shards`): the
    report does not depend on where they run, in-process (default), on ``devices`` (``"all"``
    or a count) or on a Dask cluster (``dask="local:K"``, ``"tcp://HOST:PORT"`` or a
    ``distributed.Client``). With ``checkpoint`` (a folder), finished shards are kept there and a
    rerun of the same study computes only the others. ``gains=(kp, kd)`` replaces the system's
    gains (:meth:`System.with_gains`).

    With ``out``, writes ``report.json`` (every number), ``report.md`` (the table and figures),
    figures, and ``replay_<controller>_v<speed>.json`` holding the worst initial states (those that
    failed, else the slowest to converge) for :func:`replay`.
    """
    if system_name not in SYSTEMS:
        raise ValueError(f"system must be one of {sorted(SYSTEMS)}, got {system_name!r}")
    perturbations.hold_steps(settings.dt)  # dt must divide the control period
    confirm = check_confirm(confirm)
    plan = Plan(system_name, tuple(controllers or system_for(system_name, gains).controllers), tuple(speeds), num, seed,
                settings, perturbations, shard_size, None if gains is None else tuple(map(float, gains)))
    ck = None if checkpoint is None else Checkpoint(checkpoint, plan)
    (shards,), tally = run_plans([plan], checkpoints=[ck], dask=dask, devices=devices, progress=progress,
                                 label=f"{system_name} ({len(plan.controllers)} controllers x {len(speeds)} speeds)")
    return reduce_plan(plan, shards, tally, out=out, keep_worst=keep_worst, confirm=confirm, progress=progress)


def check_confirm(confirm) -> tuple[int, ...]:
    """``confirm`` as a tuple of ints, or a ValueError: increasing step divisors, each >= 2."""
    confirm = tuple(confirm)
    if any(not isinstance(f, (int, np.integer)) or isinstance(f, bool) or f < 2 for f in confirm) or \
            any(b <= a for a, b in zip(confirm, confirm[1:])):
        raise ValueError(f"confirm must be increasing integers >= 2 (step divisors), got {confirm!r}")
    return tuple(int(f) for f in confirm)


def confirm_failures(plan: Plan, si: int, controller: str, metrics: dict[str, np.ndarray],
                     confirm: tuple[int, ...] = CONFIRM, progress: bool = False) -> tuple[dict, np.ndarray]:
    """Rerun the states ``controller`` fails on at finer steps before they count as its failures.

    ``metrics`` are the cell's per-state metrics at the study's ``dt`` ``(num,)`` each. The
    failing states (outcome not converged) run again, same states and horizon, at ``dt / f`` for
    each ``f`` of ``confirm`` in turn, each time only those still failing. Returns the metrics
    with each rerun state's replaced by those of the finest step it ran at, and ``refined (num,)``:
    that step's divisor (1 where the state was not rerun). A failure that goes away at a finer
    step is the integrator's, not the controller's (a fast transient under a fixed-step RK4)."""
    settings = plan.settings
    metrics = {k: np.array(v, copy=True) for k, v in metrics.items()}
    refined = np.ones(plan.num, dtype=np.int64)
    failing = np.flatnonzero(classify(metrics, settings) != 0)
    system = plan.system_object()
    for f in confirm:
        if not failing.size:
            break
        # Chunks no larger than the failures need (a power of two, so few shapes compile): a few
        # hundred failures padded to the study's chunk would cost several times their own run.
        chunk = min(settings.chunk, 1 << max(3, int(failing.size - 1).bit_length()))
        fine = dataclasses.replace(settings, dt=settings.dt / f, chunk=chunk)
        m = run_cell(system, controller, fine, _states(plan, si, failing), progress=progress,
                     label=f"{controller}: {failing.size} failures at dt/{f}")
        for k, v in m.items():
            metrics[k][failing] = v
        refined[failing] = f
        failing = failing[classify(m, fine) != 0]
    return metrics, refined


def _states(plan: Plan, si: int, indices: np.ndarray):
    """The initial states at global ``indices`` (sorted), gathered shard by shard."""
    parts = []
    for s in np.unique(indices // plan.shard_size):
        local = indices[indices // plan.shard_size == s] % plan.shard_size
        state = plan.shard_inputs(si, int(s))[0]
        parts.append(jax.tree_util.tree_map(lambda a: np.asarray(a)[local], state))
    return jax.tree_util.tree_map(lambda *xs: jnp.asarray(np.concatenate(xs)), *parts)


def reduce_plan(plan: Plan, shards: dict, tally: Tally | None = None, *, out: str | None = None,
                keep_worst: int = 8, confirm: tuple[int, ...] = CONFIRM, progress: bool = False) -> dict:
    """The study's report from its shards' results (:func:`homtrack.study.shards.run_plans`);
    with ``out``, the files :func:`study` writes, and ``metrics.npz`` holding every state's metrics
    (``"<controller>@<speed>/<metric>"``, ``(num,)`` each; ``refined``: the step divisor of
    :func:`confirm_failures` a state's metrics come from). Failures are confirmed at finer steps
    in a study without perturbations (a perturbed loop is judged by settling, and its held
    control and draws are tied to its step)."""
    confirm = check_confirm(confirm) if not plan.perturbations.active else ()
    system, controllers, settings, perturbations = plan.system_object(), plan.controllers, plan.settings, plan.perturbations
    eig = system.linearised_eigenvalues()
    result = {
        "system": plan.system, "num": plan.num, "seed": plan.seed, "speeds": list(plan.speeds),
        "controllers": list(controllers), "descriptions": {c: system.controllers[c] for c in controllers},
        "settings": dataclasses.asdict(settings), "outcomes": list(OUTCOMES),
        "linearised_eigenvalues": [[float(z.real), float(z.imag)] for z in eig],
        "predicted_decay_rate": float(-np.max(eig.real)), "perturbations": dataclasses.asdict(perturbations),
        "shard_size": plan.shard_size, "gains": None if plan.gains is None else list(plan.gains),
        "controller_eigenvalues": {}, "linearised_rate": {}, "linearisation_gap": {}, "cells": {},
    }
    if tally is not None:
        result["shards"] = dataclasses.asdict(tally)
    # each controller's own linearisation at the reference at rest, beside the paper's
    eigs = {c: system.controller_eigenvalues(c) for c in dict.fromkeys((*controllers, "homtrack"))}
    paper = eigs["homtrack"]
    for c in controllers:
        eig_c = eigs[c]
        result["controller_eigenvalues"][c] = [[float(z.real), float(z.imag)] for z in eig_c]
        result["linearised_rate"][c] = float(-np.max(eig_c.real))
        result["linearisation_gap"][c] = float(np.max(np.abs(eig_c - paper)))
    raw = {}
    outdir = None
    if out is not None:
        outdir = Path(out)
        outdir.mkdir(parents=True, exist_ok=True)
    for si, speed in enumerate(plan.speeds):
        draws = gather(plan, shards, si, "draws")
        for c in controllers:
            coarse = gather(plan, shards, si, c)
            metrics, refined = confirm_failures(plan, si, c, coarse, confirm, progress=progress)
            cell = summarise(metrics, settings)
            cell["counts_at_dt"] = {name: int((classify(coarse, settings) == i).sum()) for i, name in enumerate(OUTCOMES)}
            cell["confirmed_at"] = [settings.dt / f for f in confirm]
            metrics["refined"] = refined
            # a fingerprint of the draws this cell ran under: equal across its controllers
            cell["draws_fingerprint"] = fingerprint(draws)
            outcome = classify(metrics, settings)
            failed = np.flatnonzero(outcome != 0)
            order = failed if failed.size else np.argsort(-metrics["time_to_converge"], kind="stable")
            worst = np.asarray(order[:keep_worst])
            cell["worst_indices"] = worst.tolist()
            key = f"{c}@{speed:g}"
            result["cells"][key] = cell
            raw[key] = (_LazyStates(plan, si), metrics, outcome)
            if outdir is not None:
                replay_file = outdir / f"replay_{c}_v{speed:g}.json"
                replay_file.write_text(json.dumps({
                    "system": plan.system, "controller": c, "speed": speed, "seed": plan.seed, "indices": worst.tolist(),
                    "gains": result["gains"], "settings": dataclasses.asdict(settings),
                    "states": _state_to_json(states_at(plan, si, worst), slice(None)),
                    "perturbations": dataclasses.asdict(perturbations),
                    "draws": {k: np.asarray(v)[worst].tolist() for k, v in draws.items()},
                }))
                cell["replay"] = replay_file.name  # next to report.json
    if outdir is not None:
        from homtrack import plot

        figures = plot.verify_figures(result, raw, outdir)
        result["figures"] = figures
        # every state's metrics, compact, for analyses of one's own (and exact comparisons)
        np.savez_compressed(outdir / "metrics.npz", **{f"{key}/{k}": v for key, (_, m, _) in raw.items() for k, v in m.items()})
        result["metrics"] = "metrics.npz"
        # figures by name, next to report.json (as the replay files and metrics.npz): a report
        # folder written in staging and moved into place must not record where it was written
        named = {k: Path(v).name for k, v in figures.items()}
        (outdir / "report.json").write_text(json.dumps({**result, "figures": named}, indent=2))
        (outdir / "report.md").write_text(markdown_report(result))
    return result


def replay(path: str, controllers: tuple[str, ...] | None = None, progress: bool = False) -> dict:
    """Re-run the states saved by :func:`study` under ``controllers`` (default: the one that
    produced the file, and the paper's); return ``{controller: {"outcomes": [...], "settled":
    [...], "passed": [...], ...}}``. ``passed`` is the study's own criterion for each state:
    converged to ``tol`` for a nominal study, settled within ``settle_tol`` for a perturbed one
    (a held, delayed or mismatched loop does not converge)."""
    try:
        with open(path) as fh:
            d = json.load(fh)
    except FileNotFoundError:
        raise ValueError(f"replay file {path!r} does not exist (homtrack verify writes replay_*.json in its --out folder)") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"replay file {path!r} is not JSON: {err}") from None
    if not isinstance(d, dict) or not {"system", "settings", "states", "controller"} <= set(d):
        raise ValueError(f"replay file {path!r} is not a homtrack replay file (needs system, settings, states, controller)")
    if d["system"] not in SYSTEMS:
        raise ValueError(f"replay file {path!r} names an unknown system {d['system']!r}")
    system = system_for(d["system"], None if d.get("gains") is None else tuple(d["gains"]))
    settings = Settings(**d["settings"])
    state = _state_from_json(d["states"], system)
    # the perturbations and the states' own draws, so a replay reproduces the study's rollouts
    perturbations = Perturbations(**d.get("perturbations", {}))
    draws = {k: jnp.asarray(v, dtype=jnp.uint32 if k == "noise" else float) for k, v in d.get("draws", {}).items()}
    out = {}
    for c in controllers or tuple(dict.fromkeys((d["controller"], "homtrack"))):
        m = run_cell(system, c, settings, state, progress=progress, perturbations=perturbations, draws=draws)
        outcome = classify(m, settings)
        ok = settled(m, settings)
        out[c] = {"outcomes": [OUTCOMES[i] for i in outcome], "settled": ok.tolist(),
                  "passed": (ok if perturbations.active else outcome == 0).tolist(),
                  "criterion": f"settled within settle_tol = {settings.settle_tol:g}" if perturbations.active
                  else f"converged to tol = {settings.tol:g}",
                  "final_error": m["final_error"].tolist(), "time_to_converge": m["time_to_converge"].tolist()}
    return out


def sweep(system_name: str, parameter: str, values: tuple[float, ...], *, base: Perturbations = Perturbations(),
          settings_for=None, out: str | None = None, **study_kwargs) -> dict:
    """One :func:`study` per value of the perturbation ``parameter`` (a field of
    :class:`Perturbations`, e.g. ``"control_rate"``), on the same states; returns
    ``{"parameter", "values", "studies", "ultimate_error": {cell: [median, ...]}, "order":
    {cell: fitted slope of log(max ultimate error) against log(value)}}`` (against log(1 / value)
    for a control rate, so a first-order hold reads 1; the values > 0 whose bound is finite).

    ``settings_for(value) -> Settings`` gives each study its settings (default: the study's own,
    with ``dt`` a tenth of the control period when sweeping ``control_rate``). With ``out``,
    each study writes into ``out/<parameter>_<value>/`` and the sweep's figure into ``out``; with a
    ``checkpoint`` folder, each study keeps its shards in ``checkpoint/<parameter>_<value>/``."""
    if parameter not in {f.name for f in dataclasses.fields(Perturbations)}:
        raise ValueError(f"parameter must be a field of Perturbations, got {parameter!r}")
    if len(values) < 2:
        raise ValueError(f"values must hold at least two settings to sweep, got {values!r}")
    # Every value's perturbations and settings are checked before the first study runs, so a bad
    # later value is refused before the earlier studies spend their time and write their output.
    runs = []
    for v in values:
        kwargs = dict(study_kwargs)
        try:
            if settings_for is not None:
                kwargs["settings"] = settings_for(v)
            elif parameter == "control_rate" and v > 0:
                kwargs["settings"] = dataclasses.replace(study_kwargs.get("settings", Settings()), dt=0.1 / v)
            perturbations = dataclasses.replace(base, **{parameter: v})
            perturbations.hold_steps(kwargs.get("settings", Settings()).dt)
        except ValueError as err:
            raise ValueError(f"{parameter} = {v:g} (value {len(runs) + 1} of the sweep): {err}") from None
        runs.append((v, perturbations, kwargs))
    studies = []
    for v, perturbations, kwargs in runs:
        sub = None if out is None else str(Path(out) / f"{parameter}_{v:g}")
        if study_kwargs.get("checkpoint") is not None:  # one folder per study, as for the outputs
            kwargs["checkpoint"] = str(Path(study_kwargs["checkpoint"]) / f"{parameter}_{v:g}")
        studies.append(study(system_name, out=sub, perturbations=perturbations, **kwargs))
    cells = list(studies[0]["cells"])
    result = {"system": system_name, "parameter": parameter, "values": list(values), "studies": studies,
              "ultimate_error": {c: [s["cells"][c]["ultimate_error"] for s in studies] for c in cells},
              "fraction_settled": {c: [s["cells"][c]["fraction_settled"] for s in studies] for c in cells}}
    vals = np.asarray(values, dtype=float)
    logs = np.log(np.where(vals > 0, vals, 1.0))
    result["order"] = {}
    # a power law is what a rate, delay, mismatch, noise or disturbance is expected to give; a
    # saturation level is judged by the settled fraction instead
    for c in cells:
        if parameter == "saturation":
            result["order"][c] = float("nan")
            continue
        worst = np.array([u["max"] for u in result["ultimate_error"][c]])
        ok = np.isfinite(worst) & (worst > 0) & (vals > 0)
        slope = np.polyfit(logs[ok], np.log(worst[ok]), 1)[0] if ok.sum() >= 2 else float("nan")
        result["order"][c] = float(-slope) if parameter == "control_rate" else float(slope)
    if out is not None:
        from homtrack import plot

        Path(out).mkdir(parents=True, exist_ok=True)
        result["figure"] = str(plot.sweep_figure(result, Path(out) / f"sweep_{system_name.replace(':', '_')}_{parameter}.png"))
        (Path(out) / f"sweep_{parameter}.json").write_text(json.dumps(
            {k: v for k, v in result.items() if k != "studies"} | {"figure": Path(result["figure"]).name}, indent=2))
    return result
