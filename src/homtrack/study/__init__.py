"""The Monte-Carlo verification study: the paper's controllers and the literature's side by side.

* :mod:`~homtrack.study.systems`: the plants, references and controllers a study runs;
* :mod:`~homtrack.study.baselines`: the controllers compared against (Bullo & Lewis, Lee,
  Lee-Leok-McClamroch, Maithripala, local coordinates);
* :mod:`~homtrack.study.metrics`: per-state metrics, outcomes, decay rates, confidence intervals;
* :mod:`~homtrack.study.engine`: :func:`study` and :func:`replay`;
* :mod:`~homtrack.study.report`: the Markdown report.

``homtrack verify`` on the command line calls :func:`study`.
"""

from homtrack.study.engine import replay, run_cell, study, sweep
from homtrack.study.metrics import OUTCOMES, Settings, classify, clopper_pearson, decay_rate, summarise
from homtrack.study.perturbations import Perturbations
from homtrack.study.report import markdown_report, markdown_table, practical_table
from homtrack.study.systems import SYSTEMS, GroupSystem, SphereSystem, System

__all__ = [
    "study", "sweep", "replay", "run_cell", "Settings", "Perturbations", "OUTCOMES", "classify", "clopper_pearson", "decay_rate",
    "summarise", "markdown_table", "markdown_report", "practical_table", "SYSTEMS", "System", "SphereSystem", "GroupSystem",
]
