"""The study's report: the Markdown table and page (the figures are :func:`homtrack.plot.verify_figures`)."""

from __future__ import annotations

from pathlib import Path


def markdown_table(result: dict) -> str:
    """One row per controller and speed, seven columns (fits a page at 1300 px): converged count,
    share and Clopper-Pearson 95% interval; the failures by kind, confirmed at the finest step of
    :func:`~homtrack.study.engine.confirm_failures`, with the number that failed at ``dt`` in
    brackets where it differs; convergence time (s); peak effort ``|u|`` (the plant's force /
    torque units); measured median and linearised decay rates (1/s)."""
    lines = ["| controller | speed std | converged (95% CI) | not conv. / diverged / NaN (at dt) | t_conv median / max (s) "
             "| peak ‖u‖ median / max | decay rate measured / linearised (1/s) |",
             "|---|---|---|---|---|---|---|"]
    for c in result["controllers"]:
        for s in result["speeds"]:
            cell = result["cells"][f"{c}@{s:g}"]
            k = cell["counts"]
            lo, hi = cell["ci95"]
            t = cell["time_to_converge_s"]
            e = cell["peak_effort"]
            failed = cell["n"] - k["converged"]
            at_dt = cell["n"] - cell.get("counts_at_dt", k)["converged"]
            lines.append(
                f"| {c} | {s:g} | {k['converged']}/{cell['n']} ({100 * cell['fraction_converged']:.3f}%) "
                f"[{100 * lo:.3f}, {100 * hi:.3f}] | {k['not_converged']} / {k['diverged']} / {k['nan']}"
                f"{f' ({at_dt} failed at dt)' if at_dt != failed else ''} | "
                f"{t['median']:.2f} / {t['max']:.2f} | {e['median']:.3g} / {e['max']:.3g} | "
                f"{cell['decay_rate_median']:.3f} / {result['linearised_rate'][c]:.3f} |"
            )
    return "\n".join(lines)


def practical_table(result: dict) -> str:
    """What a held, saturated or disturbed loop is judged by (see ``homtrack.study.metrics``):
    settled fraction, the ultimate bound of both errors (median / p95 / max over states), time
    to settle, mean effort and saturation duty cycle."""
    tol = result["settings"]["settle_tol"]
    lines = [f"| controller | speed std | settled within {tol:g} | ultimate error median / p95 / max | ultimate "
             "velocity error median / p95 / max | median / p95 t_settle (s) | mean effort | saturated |",
             "|---|---|---|---|---|---|---|---|"]
    for c in result["controllers"]:
        for s in result["speeds"]:
            cell = result["cells"][f"{c}@{s:g}"]
            u, uv, ts = cell["ultimate_error"], cell["ultimate_velocity_error"], cell["time_to_settle_s"]
            lines.append(
                f"| {c} | {s:g} | {100 * cell['fraction_settled']:.2f}% | {u['median']:.3g} / {u['p95']:.3g} / "
                f"{u['max']:.3g} | {uv['median']:.3g} / {uv['p95']:.3g} / {uv['max']:.3g} | {ts['median']:.2f} / "
                f"{ts['p95']:.2f} | {cell['mean_effort_median']:.3g} | {100 * cell['saturation_duty_mean']:.1f}% |")
    return "\n".join(lines)


def extremes_table(result: dict) -> str:
    """The systems' extremes over each flight (the quadrotor's largest position error and
    height below the reference), median / p95 / max over every state; empty where there are none."""
    names = sorted({n for cell in result["cells"].values() for n in cell.get("extremes", {})})
    if not names:
        return ""
    lines = ["| controller | speed std | " + " | ".join(f"max {n.replace('_', ' ')} median / p95 / max" for n in names)
             + " |", "|---|---|" + "---|" * len(names)]
    for c in result["controllers"]:
        for s in result["speeds"]:
            ex = result["cells"][f"{c}@{s:g}"]["extremes"]
            lines.append(f"| {c} | {s:g} | " + " | ".join(f"{ex[n]['median']:.3g} / {ex[n]['p95']:.3g} / "
                                                           f"{ex[n]['max']:.3g}" for n in names) + " |")
    return "\n".join(lines)


def _confirmation_sentence(result: dict) -> str:
    steps = next((cell.get("confirmed_at") for cell in result["cells"].values()), None)
    if not steps:
        return " Failures are counted at dt."
    return (" A failure counts only if it persists when the state is run again at dt = "
            + ", then ".join(f"{h:g} s" for h in steps)
            + " (a failure that goes away at a finer step is the integrator's); the tables give the confirmed "
            "counts, and in brackets how many failed at the study's step where that differs.")


def markdown_report(result: dict) -> str:
    s = result["settings"]
    eig = ", ".join(f"{re:.3f}{im:+.3f}j" for re, im in result["linearised_eigenvalues"])
    parts = [
        f"# Verification study: {result['system']}",
        "",
        f"{result['num']} initial states per cell (seed {result['seed']}; configurations uniform, velocity "
        f"components N(0, speed^2)); RK4, dt = {s['dt']} s, horizon {s['t_final']} s; converged = both errors "
        f"< {s['tol']:g} at the horizon; diverged = velocity error > {s['diverge']:g}; NaN = the state became non-finite."
        + _confirmation_sentence(result),
        "",
        "Controllers:",
        "",
        *[f"- `{c}`: {d}" for c, d in result["descriptions"].items()],
        "",
        markdown_table(result),
        "",
        *([f"Perturbations: {result['perturbations']}.", "", practical_table(result), ""]
          if any(v not in (None, False, 0.0) for v in result["perturbations"].values()) else []),
        *([extremes_table(result), ""] if extremes_table(result) else []),
        "Each controller's closed loop linearised at the reference at rest (forward-mode derivatives, in the paper's "
        "error coordinates): the table's linearised rate is its slowest mode; the largest distance of its eigenvalues "
        "from the paper's controller's: " + ", ".join(f"{c} {g:.1e}" for c, g in result["linearisation_gap"].items())
        + ".",
        "",
        f"Linearised error system of the paper's controller at 0_TQ: eigenvalues {eig}; predicted decay rate "
        f"{result['predicted_decay_rate']:.3f} 1/s (the slowest mode), against the measured median rate in the table "
        f"(the modal norm of the errors falling from 1e-2 to 1e-5, exact on an oscillating slowest mode).",
        "",
        "Worst initial states of each cell are saved for replay: `homtrack verify --replay <file>`.",
        "",
    ]
    for title, path in result.get("figures", {}).items():
        parts += [f"![{title}]({Path(path).name})", ""]
    return "\n".join(parts)
