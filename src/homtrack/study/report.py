"""The study's report: the Markdown table and page (the figures are :func:`homtrack.plot.verify_figures`)."""

from __future__ import annotations

from pathlib import Path


def markdown_table(result: dict) -> str:
    lines = ["| controller | speed std | converged | 95% CI (Clopper-Pearson) | not conv. | diverged | NaN | "
             "median / max t_conv (s) | median / max effort | decay rate |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for c in result["controllers"]:
        for s in result["speeds"]:
            cell = result["cells"][f"{c}@{s:g}"]
            k = cell["counts"]
            lo, hi = cell["ci95"]
            t = cell["time_to_converge_s"]
            e = cell["peak_effort"]
            lines.append(
                f"| {c} | {s:g} | {k['converged']}/{cell['n']} ({100 * cell['fraction_converged']:.3f}%) | "
                f"[{100 * lo:.3f}%, {100 * hi:.3f}%] | {k['not_converged']} | {k['diverged']} | {k['nan']} | "
                f"{t['median']:.2f} / {t['max']:.2f} | {e['median']:.3g} / {e['max']:.3g} | {cell['decay_rate_median']:.3f} |"
            )
    return "\n".join(lines)


def markdown_report(result: dict) -> str:
    s = result["settings"]
    eig = ", ".join(f"{re:.3f}{im:+.3f}j" for re, im in result["linearised_eigenvalues"])
    parts = [
        f"# Verification study: {result['system']}",
        "",
        f"{result['num']} initial states per cell (seed {result['seed']}; configurations uniform, velocity "
        f"components N(0, speed^2)); RK4, dt = {s['dt']} s, horizon {s['t_final']} s; converged = both errors "
        f"< {s['tol']:g} at the horizon; diverged = velocity error > {s['diverge']:g}; NaN = the state became non-finite.",
        "",
        "Controllers:",
        *[f"- `{c}`: {d}" for c, d in result["descriptions"].items()],
        "",
        markdown_table(result),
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
