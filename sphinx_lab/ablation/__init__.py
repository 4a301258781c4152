"""Ablation sweeps: a grid of *named config modifiers* over tasks x methods x settings x seeds.

The package is split along its seams (each module imports only the ones above it in this list):

=========================  ====================================================================
``cell``                   :class:`CellConfig`: one cell's knobs and real configs, its dataset / model keys
``grid``                   :class:`Modifier` / :func:`setter` / :func:`modifier`,
                           :class:`Axis`, :class:`Budget`, :class:`Table`, :class:`Check`,
                           :class:`Bars`, :class:`Curve`, :class:`Ablation`, :func:`expand`
``datasets``               the dataset cache: content key, fingerprint, generate-once
``costs``                  what finished cells cost, per cell and per step; a cell's planned length
``sweep``                  one cell (train -> evaluate), the plan and its cost estimate, ``run_sweep``
``executors``              where the cells run: a local process pool, or Ray core tasks
``results``                :class:`CellResult`, :func:`collect` (read back from the cell folders)
``plots``                  bar and curve plots
``report``                 the table, the paper's orderings, the CSVs, the protocol, ``report.md``
``kept``                   results kept in the repository (``cells.json``) and restored into a sweep
=========================  ====================================================================

An ablation file in ``ablations/`` imports what it needs from here; see docs/extending.md for
how a new ablation plugs in.
"""

from sphinx_lab.ablation.cell import CellConfig
from sphinx_lab.ablation.costs import measured_costs, planned_steps
from sphinx_lab.ablation.datasets import dataset_done_path, dataset_path, generate_dataset, task_fingerprint
from sphinx_lab.ablation.grid import (
    CELL_JOIN,
    DEFAULT_BUDGETS,
    Ablation,
    AblationError,
    Axis,
    Bars,
    Budget,
    Cell,
    Check,
    Curve,
    Modifier,
    Table,
    Times,
    expand,
    modifier,
    setter,
)
from sphinx_lab.ablation.report import NO_DATA, check_results, protocol_text, table_markdown, write_csv, write_report
from sphinx_lab.ablation.results import CellResult, collect
from sphinx_lab.ablation.sweep import (
    Plan,
    adopt_models,
    describe_plan,
    estimate,
    machine_info,
    make_plan,
    normalise_eval,
    run_cell,
    run_sweep,
)
from sphinx_lab.errors import ConfigKeyError
from sphinx_lab.stats import wilson

__all__ = [
    "adopt_models",
    "CELL_JOIN",
    "DEFAULT_BUDGETS",
    "Ablation",
    "AblationError",
    "Axis",
    "Bars",
    "Budget",
    "Cell",
    "CellConfig",
    "CellResult",
    "Check",
    "ConfigKeyError",
    "Curve",
    "Modifier",
    "Plan",
    "Table",
    "Times",
    "NO_DATA",
    "check_results",
    "collect",
    "dataset_done_path",
    "dataset_path",
    "describe_plan",
    "estimate",
    "expand",
    "generate_dataset",
    "machine_info",
    "make_plan",
    "measured_costs",
    "planned_steps",
    "modifier",
    "normalise_eval",
    "protocol_text",
    "run_cell",
    "run_sweep",
    "setter",
    "table_markdown",
    "task_fingerprint",
    "wilson",
    "write_csv",
    "write_report",
]
