"""The Monte-Carlo verification study: the paper's controllers and the literature's side by side.

* :mod:`~homtrack.study.systems`: the plants, references and controllers a study runs;
* :mod:`~homtrack.study.baselines`: the controllers compared against (Bullo & Lewis, Lee,
  Lee-Leok-McClamroch, Maithripala, local coordinates);
* :mod:`~homtrack.study.metrics`: per-state metrics, outcomes, decay rates, confidence intervals;
* :mod:`~homtrack.study.engine`: :func:`study` and :func:`replay`;
* :mod:`~homtrack.study.cells`: :func:`run_cell`, one controller on N states in chunks;
* :mod:`~homtrack.study.shards`: shards, checkpoints, and where they run (threads, devices, Dask);
* :mod:`~homtrack.study.grid`: gain sweeps (``homtrack sweep``);
* :mod:`~homtrack.study.report`: the Markdown report.

``homtrack verify`` on the command line calls :func:`study`; ``homtrack sweep`` calls :func:`sweep_gains`.
"""

from homtrack.study.cells import run_cell
from homtrack.study.engine import reduce_plan, replay, study, sweep
from homtrack.study.grid import markdown_sweep, sweep_gains
from homtrack.study.metrics import OUTCOMES, Settings, classify, clopper_pearson, decay_rate, settled, summarise
from homtrack.study.perturbations import Perturbations
from homtrack.study.report import extremes_table, markdown_report, markdown_table, practical_table
from homtrack.study.shards import SHARD_SIZE, Checkpoint, Plan, run_plans
from homtrack.study.systems import SYSTEMS, GroupSystem, SphereSystem, System

__all__ = [
    "study", "sweep", "sweep_gains", "markdown_sweep", "replay", "run_cell", "reduce_plan", "Plan", "Checkpoint",
    "run_plans", "SHARD_SIZE", "Settings", "Perturbations", "OUTCOMES", "classify", "settled", "clopper_pearson", "decay_rate",
    "summarise", "markdown_table", "markdown_report", "practical_table", "extremes_table", "SYSTEMS", "System", "SphereSystem", "GroupSystem",
]
