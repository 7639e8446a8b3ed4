"""Gain sweeps: one study per point of a ``kp`` x ``kd`` grid, on the same states, on the same
sharded machinery as :func:`homtrack.study.study` (in-process, on devices or on Dask).

``homtrack sweep`` on the command line calls :func:`sweep_gains`. Every grid point draws the
same initial states and perturbations (the sampling does not depend on the gains), so the
grid compares gains, not samples. The gains are traced arguments of the compiled rollouts, so
the whole grid compiles each controller's rollout once (and once more per shape of the failure
confirmations at finer steps, ``confirm``).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from homtrack.study.metrics import Settings
from homtrack.study.perturbations import Perturbations
from homtrack.study.shards import SHARD_SIZE, Checkpoint, Plan, run_plans, system_for
from homtrack.study.systems import SYSTEMS


def sweep_gains(system_name: str, kp: tuple[float, ...], kd: tuple[float, ...], *,
                controllers: tuple[str, ...] | None = None, speeds: tuple[float, ...] = (1.0,), num: int = 1024,
                seed: int = 0, settings: Settings = Settings(), perturbations: Perturbations = Perturbations(),
                shard_size: int = SHARD_SIZE, dask=None, devices=None, checkpoint: str | None = None,
                out: str | None = None, progress: bool = True, confirm: tuple[int, ...] | None = None) -> dict:
    """Run the study of ``system_name`` at every ``(kp, kd)`` of the grid (for S^2 and the
    satellite the gains themselves; for SO(3) and the aerial robot factors on the default
    diagonal gains, :meth:`System.with_gains`).

    Returns ``{"system", "kp", "kd", "speeds", "controllers", "num", "measure", "cells": {cell:
    {"fraction_converged", "fraction_settled", "median_time_to_converge", "decay_rate_median",
    "not_converged", "diverged", "nan"}}, "studies"}`` where each cell's entries are ``(len(kp), len(kd))`` nested
    lists and ``measure`` is the fraction a cell is judged by (settled under perturbations,
    converged otherwise); failures are confirmed at ``dt / confirm`` (default ``(4, 16)``) as in :func:`~homtrack.study.engine.study`. With ``checkpoint``, each grid point keeps its shards in
    ``checkpoint/kp<kp>_kd<kd>``; with ``out``, writes ``sweep.json``, ``sweep.md`` and the
    heatmaps ``sweep_<system>.png``."""
    from homtrack.study.engine import CONFIRM, check_confirm, reduce_plan

    confirm = check_confirm(CONFIRM if confirm is None else confirm)
    kp, kd = tuple(map(float, kp)), tuple(map(float, kd))
    if not kp or not kd:
        raise ValueError(f"kp and kd must each hold at least one gain, got kp={kp}, kd={kd}")
    if system_name not in SYSTEMS:
        raise ValueError(f"system must be one of {sorted(SYSTEMS)}, got {system_name!r}")
    controllers = tuple(controllers or system_for(system_name, None).controllers)
    plans = [Plan(system_name, controllers, tuple(speeds), num, seed, settings, perturbations, shard_size, (a, b))
             for a in kp for b in kd]
    checkpoints = [None if checkpoint is None else Checkpoint(Path(checkpoint) / f"kp{a:g}_kd{b:g}", plan)
                   for (a, b), plan in zip(((a, b) for a in kp for b in kd), plans)]
    shards, tally = run_plans(plans, checkpoints=checkpoints, dask=dask, devices=devices, progress=progress,
                              label=f"{system_name} sweep ({len(kp)} x {len(kd)} gains)")
    studies = [reduce_plan(plan, res, confirm=confirm) for plan, res in zip(plans, shards)]
    measure = "fraction_settled" if perturbations.active else "fraction_converged"
    cells = {}
    for key in studies[0]["cells"]:
        grid = lambda f: np.array([f(st["cells"][key]) for st in studies]).reshape(len(kp), len(kd)).tolist()  # noqa: E731
        cells[key] = {
            "fraction_converged": grid(lambda c: c["fraction_converged"]),
            "fraction_settled": grid(lambda c: c["fraction_settled"]),
            "median_time_to_converge": grid(lambda c: c["time_to_converge_s"]["median"]),
            "decay_rate_median": grid(lambda c: c["decay_rate_median"]),
            **{k: grid(lambda c, k=k: c["counts"][k]) for k in ("not_converged", "diverged", "nan")},
        }
    result = {"system": system_name, "kp": list(kp), "kd": list(kd), "speeds": list(speeds),
              "controllers": list(controllers), "num": num, "seed": seed, "measure": measure,
              "gain_meaning": "factors on the default K, Kx and D, Dx" if system_name in ("so3", "aerial") else "gains",
              "shards": dataclasses.asdict(tally), "cells": cells, "studies": studies}
    if out is not None:
        from homtrack import plot

        outdir = Path(out)
        outdir.mkdir(parents=True, exist_ok=True)
        stem = system_name.replace(":", "_")
        result["figure"] = str(plot.gain_sweep_figure(result, outdir / f"sweep_{stem}.png"))
        (outdir / "sweep.md").write_text(markdown_sweep(result) + "\n")
        # the figure by name, next to sweep.json: the folder may be written in staging and moved
        (outdir / "sweep.json").write_text(json.dumps({k: v for k, v in result.items() if k != "studies"}
                                                      | {"figure": Path(result["figure"]).name}, indent=2))
    return result


def markdown_sweep(result: dict) -> str:
    """One table per cell (controller @ speed): rows ``kp``, columns ``kd``, each entry the
    judged fraction (in %) and the median convergence time (s)."""
    what = "settled" if result["measure"] == "fraction_settled" else "converged"
    parts = [f"# Gain sweep: {result['system']} ({result['num']} states per point, seed {result['seed']}; "
             f"kp, kd are {result['gain_meaning']})", ""]
    for key, cell in result["cells"].items():
        parts += [f"## {key}: % {what} / median time to converge (s)", "",
                  "| kp \\ kd | " + " | ".join(f"{b:g}" for b in result["kd"]) + " |",
                  "|---|" + "---|" * len(result["kd"])]
        for i, a in enumerate(result["kp"]):
            row = [f"{100 * cell[result['measure']][i][j]:.1f}% / " + _seconds(cell["median_time_to_converge"][i][j])
                   for j in range(len(result["kd"]))]
            parts.append(f"| {a:g} | " + " | ".join(row) + " |")
        parts.append("")
    return "\n".join(parts)


def _seconds(t: float) -> str:
    return f"{t:.2f}" if np.isfinite(t) else "-"  # no state converged: no median time
