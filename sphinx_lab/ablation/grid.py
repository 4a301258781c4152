"""The grid of an ablation: named modifiers, axes, budgets, tables and expansion into cells
(each cell's config is a :class:`~sphinx_lab.ablation.cell.CellConfig`).

An ablation is a list of axes; each axis is a list of *named modifiers*, small functions that
edit a cell's config. One modifier is picked per axis; the picked modifiers' names, joined by
``-``, name the cell (robomimic's paper-config generator works the same way)::

    TASKS = Axis("task", [setter("can", {"task": "can", "demos": 20}, label="Can (20 demos)"), ...])
    METHODS = Axis("method", [setter("vanilla", {"train.policy.method": "vanilla"}), ...])
    TA = Axis("ta", [setter("no_ta", {"train.data.alpha": 0.0}), setter("ta", {"train.data.alpha": 0.2})])
    Ablation("temporal_aug", "...", axes=[TASKS, METHODS, TA], table=Table(rows=["ta"], cols=["task", "method"]))
    # -> cells can-vanilla-no_ta, can-vanilla-ta, ... each run for every seed

A cell's config (:class:`CellConfig`) holds the real ``GenerateConfig``, ``TrainConfig`` and
``EvalConfig`` it runs with. Modifiers address their fields by dotted path
(``train.policy.method``); :func:`setter` checks each path when the modifier is *defined*, and an
:class:`Ablation` probes every modifier when it is defined, so a typo fails at import time.
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Set, Tuple

from sphinx_lab.ablation.cell import CellConfig, check_fields
from sphinx_lab.config import check_path, set_field
from sphinx_lab.errors import ConfigError, ConfigKeyError
from sphinx_lab.train import preset as train_preset
from sphinx_lab.train_dense import PRESETS as DENSE_PRESETS
from sphinx_lab.train_dense import preset as dense_preset


class AblationError(ConfigError):
    """A problem with an ablation definition, its options or an output folder."""


# ------------------------------------------------------------------------------------------------
# Named modifiers, axes, budgets, tables, ablations
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Modifier:
    """A named config edit. ``name`` becomes part of the cell name, ``label`` is the table text."""

    fn: Callable[[CellConfig], None]
    name: str
    label: str

    def __call__(self, cfg: CellConfig) -> None:
        self.fn(cfg)


def modifier(fn: Optional[Callable] = None, *, label: Optional[str] = None):
    """Decorator: turn ``def big_batch(cfg): cfg.train.optim.batch_size = 128`` into a
    :class:`Modifier` named after the function (``big_batch``)."""

    def wrap(f):
        return Modifier(f, f.__name__, label or f.__name__)

    return wrap(fn) if fn is not None else wrap


def setter(name: str, values: Optional[Mapping[str, Any]] = None, label: Optional[str] = None, **fields_: Any) -> Modifier:
    """A modifier called ``name`` that sets dotted fields of :class:`CellConfig`, e.g.
    ``setter("ta", {"train.data.alpha": 0.2})`` or ``setter("can", task="can", demos=20)``.

    Every path is checked right away, so a typo fails where the modifier is defined."""
    values = {**(values or {}), **fields_}
    for k in values:
        try:
            check_path(CellConfig, k)
        except ConfigKeyError as e:
            raise ConfigKeyError(f"modifier '{name}': {e}") from None

    def fn(cfg: CellConfig) -> None:
        for k, v in values.items():
            set_field(cfg, k, v)

    fn.__name__ = name
    return Modifier(fn, name, label or name)


@dataclass
class Axis:
    """One dimension of the grid: a name (used by tables/plots) and its modifiers."""

    name: str
    modifiers: List[Modifier]

    def __post_init__(self):
        names = [m.name for m in self.modifiers]
        if len(set(names)) != len(names):
            raise AblationError(f"axis '{self.name}' has duplicate modifier names {names}")
        for n in names:
            if not n or "-" in n or "/" in n or n.startswith("."):
                raise AblationError(f"modifier name {n!r} on axis '{self.name}': use letters, digits, '_' or '.'")

    def get(self, name: str) -> Modifier:
        for m in self.modifiers:
            if m.name == name:
                return m
        raise KeyError(name)


@dataclass
class Budget:
    """How much compute one run of an ablation spends. The grid stays the same; the budget picks
    the training preset, caps demos and sets seeds and evaluation episodes."""

    name: str
    """Budget name (``smoke``, ``teach``, ``paper``)."""
    preset: str
    """Training preset (a key of ``sphinx_lab.train.PRESETS``) every cell's ``train`` starts from."""
    seeds: int
    """Training seeds per grid point."""
    eval_episodes: int
    """Evaluation episodes per seed."""
    max_demos: Optional[int] = None
    """Cap on each task's demos (None = the paper's count)."""
    demos: Dict[str, int] = field(default_factory=dict)
    """Per-task demo counts that replace the paper's (applied before ``max_demos``)."""
    max_tasks: Optional[int] = None
    """Run only the first N tasks of the task axis (unless ``--tasks`` names them)."""
    select: Dict[str, List[str]] = field(default_factory=dict)
    """Run only these modifiers of these axes (axis name -> modifier names), e.g. a short demo of
    two columns of a table; the other cells show as outside this budget in its report."""
    only: Dict[str, List[str]] = field(default_factory=dict)
    """This run's ``--only`` narrowing (axis name -> modifier names), which replaces ``select`` on
    the axes it names. Kept apart from ``select`` (and so in ``sweep.json``) so that the report tells
    a cell the user left out (not run) from one the budget never runs (outside the budget)."""
    overrides: Dict[str, Any] = field(default_factory=dict)
    """Dotted :class:`CellConfig` fields set for every cell before the modifiers (which win),
    e.g. ``{"eval.max_decisions": 15}``."""
    dense_preset: Optional[str] = None
    """Dense-policy preset (a key of ``sphinx_lab.train_dense.PRESETS``) every cell's ``dense``
    starts from; None: the one named like ``preset``."""
    est_gen_s_per_demo: float = 10.0
    """Cost model: seconds to generate one demo (used until this output folder has measurements)."""
    est_train_s: float = 60.0
    """Cost model: seconds to train one cell (a waypoint cell whose length is known beforehand
    costs ``est_step_s`` per optimizer step instead, where that is set)."""
    est_step_s: Optional[float] = None
    """Cost model: seconds per optimizer step of a waypoint cell, times its planned steps (its
    epochs over its dataset's samples at its alpha); None: ``est_train_s`` per cell."""
    est_eval_s_per_episode: float = 5.0
    """Cost model: seconds per evaluation episode."""

    def __post_init__(self):
        for k in self.overrides:
            try:
                check_path(CellConfig, k)
            except ConfigKeyError as e:
                raise ConfigKeyError(f"budget '{self.name}': {e}") from None

    def chosen(self) -> Dict[str, List[str]]:
        """The modifiers this run keeps per axis: ``select``, with ``only`` replacing it where it names an axis."""
        return {**self.select, **self.only}

    def start(self) -> CellConfig:
        """A fresh cell config with this budget's preset, episodes and overrides."""
        dense = self.dense_preset or (self.preset if self.preset in DENSE_PRESETS else "teach")
        cfg = CellConfig(preset=self.preset, train=train_preset(self.preset), dense=dense_preset(dense))
        cfg.eval.episodes = int(self.eval_episodes)
        for k, v in self.overrides.items():
            set_field(cfg, k, v)
        return cfg

    def cap(self, cfg: CellConfig) -> None:
        """Apply the demo counts and caps (after the modifiers set the task)."""
        if cfg.task in self.demos:
            cfg.demos = int(self.demos[cfg.task])
        if self.max_demos is not None:
            cfg.demos = min(int(cfg.demos), int(self.max_demos))


@dataclass
class Table:
    """The report table: rows and columns are products of axis values (by axis name)."""

    rows: List[str]
    cols: List[str]
    title: str = ""


@dataclass
class Bars:
    """A grouped bar plot: one panel per value of ``panel`` (None: one panel), groups along ``x``,
    one bar per value of ``hue``."""

    panel: Optional[str]
    x: str
    hue: str


@dataclass
class Curve:
    """A curve plot of success against the numeric config field ``field`` (dotted path), which the
    modifiers of axis ``x`` set; one line per value of axis ``lines``."""

    x: str
    field: str
    lines: str
    label: str = ""
    """The x-axis label (default: ``field``)."""
    mark: Optional[float] = None
    """An x value to mark with a dotted line (e.g. the paper's choice), or None."""
    only: Optional[List[str]] = None
    """Plot only these modifiers of axis ``x`` (None: all), e.g. the viewpoint columns of a table
    whose other columns are distractors."""


@dataclass
class Times:
    """A report table of the time to success: mean control steps of the successful episodes (and
    seconds at the paper's 10 Hz), with the speed-up over the cell that has modifier ``ref`` on
    axis ``axis`` and the same modifiers elsewhere (e.g. DP at its recorded speed)."""

    axis: str
    ref: str
    hz: float = 10.0
    """Control rate for the seconds column (the paper's data: 10 Hz)."""


@dataclass
class Check:
    """A statement about the results the paper makes, checked in the report.

    ``larger`` >= ``smaller`` for each pair of cell names (mean success over seeds), tested for
    significance. With a ``ratio`` or a ``margin`` it is a goal instead: ``larger`` >= ``ratio`` x
    ``smaller`` - ``margin`` (percentage points), judged on the point estimates and said so, e.g.
    "SPHINX keeps 80 % of its in-distribution success" (``ratio=0.8``) or "cross-backend within
    15 points of same-backend" (``margin=15``)."""

    text: str
    pairs: List[Tuple[str, str]]
    ratio: float = 1.0
    margin: float = 0.0

    @property
    def is_goal(self) -> bool:
        return self.ratio != 1.0 or self.margin != 0.0


@dataclass
class Ablation:
    """An ablation: grid axes, the base config, the table layout and the paper's numbers."""

    name: str
    description: str
    axes: List[Axis]
    table: Table
    base: Dict[str, Any] = field(default_factory=dict)
    """Dotted :class:`CellConfig` fields set before the modifiers."""
    task_axis: str = "task"
    """Name of the axis whose modifiers pick the task (``--tasks`` filters it)."""
    paper: Dict[Tuple[str, ...], float] = field(default_factory=dict)
    """Paper's success % by modifier names (one per axis, in axis order)."""
    paper_source: str = ""
    """Where the paper numbers come from."""
    budgets: Dict[str, Budget] = field(default_factory=dict)
    """Budgets of this ablation, beside (or replacing by name) :data:`DEFAULT_BUDGETS`."""
    bars: Optional[Bars] = None
    """The bar plot, or None."""
    curve: Optional[Curve] = None
    """The curve plot, or None."""
    checks: List[Check] = field(default_factory=list)
    """The paper's orderings to check in the report."""
    times: Optional[Times] = None
    """The time-to-success table, or None."""
    notes: str = ""
    """Extra text for the report (what the table means, what the paper says)."""

    def __post_init__(self):
        names = [a.name for a in self.axes]
        if len(set(names)) != len(names):
            raise AblationError(f"ablation '{self.name}': duplicate axis names {names}")
        for ax in self.table.rows + self.table.cols:
            if ax not in names:
                raise AblationError(f"ablation '{self.name}': table axis '{ax}' is not one of {names}")
        if sorted(self.table.rows + self.table.cols) != sorted(names):
            raise AblationError(f"ablation '{self.name}': the table must use every axis once ({names})")
        for key in self.paper:
            self._check_key(key, "paper number")
        for c in self.checks:
            for pair in c.pairs:
                for cell in pair:
                    self._check_key(tuple(cell.split(CELL_JOIN)), f"check '{c.text}'")
        for plot_axes in ([self.bars.panel, self.bars.x, self.bars.hue] if self.bars else []) + (
            [self.curve.x, self.curve.lines] if self.curve else []
        ):
            if plot_axes is not None and plot_axes not in names:
                raise AblationError(f"ablation '{self.name}': plot axis '{plot_axes}' is not one of {names}")
        if self.times is not None:
            if self.times.axis not in names:
                raise AblationError(f"ablation '{self.name}': times axis '{self.times.axis}' is not one of {names}")
            try:
                self.axis(self.times.axis).get(self.times.ref)
            except KeyError:
                raise AblationError(
                    f"ablation '{self.name}': times reference '{self.times.ref}' is not on axis '{self.times.axis}'"
                ) from None
        if self.curve is not None:
            check_path(CellConfig, self.curve.field)
            for n in self.curve.only or []:
                try:
                    self.axis(self.curve.x).get(n)
                except KeyError:
                    raise AblationError(f"ablation '{self.name}': curve plots '{n}', which axis '{self.curve.x}' lacks") from None
        for k in self.base:
            check_path(CellConfig, k)
        for ax in self.axes:  # every modifier on a fresh config: typos fail at definition time
            for m in ax.modifiers:
                probe = CellConfig()
                m(probe)
                try:
                    check_fields(probe)
                except ConfigKeyError as e:
                    raise ConfigKeyError(f"ablation '{self.name}', modifier '{m.name}': {e}") from None

    def _check_key(self, key: Tuple[str, ...], what: str) -> None:
        if len(key) != len(self.axes):
            raise AblationError(f"ablation '{self.name}': {what} key {key} needs one modifier per axis")
        for ax, n in zip(self.axes, key):
            try:
                ax.get(n)
            except KeyError:
                raise AblationError(
                    f"ablation '{self.name}': {what} key {key}: axis '{ax.name}' has no "
                    f"modifier '{n}' ({[m.name for m in ax.modifiers]})"
                ) from None

    def axis(self, name: str) -> Axis:
        for a in self.axes:
            if a.name == name:
                return a
        raise KeyError(name)

    def budget(self, name: str) -> Budget:
        b = {**DEFAULT_BUDGETS, **self.budgets}
        if name not in b:
            raise AblationError(f"unknown budget '{name}'; known budgets: {', '.join(b)}")
        return b[name]

    def probe(self, combo: Sequence[Modifier]) -> CellConfig:
        """The cell config of one grid point with no budget applied (for labels, plots, not-run cells)."""
        cfg = CellConfig()
        for k, v in self.base.items():
            set_field(cfg, k, v)
        for m in combo:
            m(cfg)
        return cfg


TEACH_STEP_S = 0.96
"""Cost model: seconds per optimizer step of the ``teach`` waypoint model, two workers side by side
on 2 cores: the median over the 97 waypoint cells of the kept teach sweeps, training seconds over
steps (``benchmarks/results/teach_step_cost.json``, by ``benchmarks/bench_teach_step_cost.py``). The
AVX-512 machine of the latest sweeps is about twice as fast (0.47 in
``benchmarks/results/learning_curve_square_7200.json``); a folder's own measurements replace this
as soon as one of its cells finishes."""

DEFAULT_BUDGETS: Dict[str, Budget] = {
    "smoke": Budget(
        "smoke",
        preset="smoke",
        seeds=1,
        eval_episodes=2,
        max_demos=3,
        max_tasks=1,
        est_gen_s_per_demo=8.0,
        est_train_s=15.0,
        est_eval_s_per_episode=5.0,
    ),
    # teach: the paper's demo counts, one seed x 50 episodes, the `teach` model trained a fixed 140
    # epochs as the paper trains fixed epochs (so an alpha = 0.2 cell gets more steps than an alpha = 0
    # one); 140 epochs is the `teach` preset's 1000 steps on Can (143 epochs, 90 % with SPHINX,
    # benchmarks/results/ablation_teach.json) and ~3000 steps on Square. (An alpha = 0 cell has a
    # 1000-step floor of its own: ablations.NO_TA.) At most 15 waypoint decisions per episode (the
    # demos need 5-7).
    "teach": Budget(
        "teach",
        preset="teach",
        seeds=1,
        eval_episodes=50,
        overrides={"eval.max_decisions": 15, "train.optim.steps": None, "train.optim.epochs": 140},
        est_gen_s_per_demo=2.5,
        est_train_s=1000.0,
        est_step_s=TEACH_STEP_S,
        est_eval_s_per_episode=1.0,
    ),
    # teach_steps: the same, steps-matched (every cell 1000 steps, whatever its sample count): the
    # protocol of the teach table measured before (docs/ablations.md)
    "teach_steps": Budget(
        "teach_steps",
        preset="teach",
        seeds=1,
        eval_episodes=50,
        overrides={"eval.max_decisions": 15},
        est_gen_s_per_demo=2.5,
        est_train_s=550.0,
        est_step_s=TEACH_STEP_S,
        est_eval_s_per_episode=1.0,
    ),
    # cpu: the whole table at >= 100 evaluation episodes per cell (2 seeds x 50), the `teach` model
    # trained 300 epochs (7200 steps on Square with alpha = 0.2). Sized from the Square learning
    # curves (benchmarks/results/learning_curve_square_7200*.json, docs/ablations.md): SPHINX
    # gains nothing from 200 to 300 epochs (seed 0: 88 -> 88 %, seed 1: 76 -> 70 %) while Vanilla
    # still climbs (24 -> 34 %, 44 -> 52 %), so 300 is fair to both. A few hours on 2 cores: overnight.
    "cpu": Budget(
        "cpu",
        preset="teach",
        seeds=2,
        eval_episodes=50,
        overrides={"eval.max_decisions": 15, "train.optim.steps": None, "train.optim.epochs": 300},
        est_gen_s_per_demo=2.5,
        est_train_s=2400.0,
        est_step_s=TEACH_STEP_S,
        est_eval_s_per_episode=1.0,
    ),
    "paper": Budget(
        "paper",
        preset="paper",
        seeds=3,
        eval_episodes=100,
        est_gen_s_per_demo=8.0,
        est_train_s=4 * 3600.0,
        est_eval_s_per_episode=3.0,
    ),
}
"""Budgets shared by the ablations (an ablation can define its own in ``Ablation.budgets``)."""


# ------------------------------------------------------------------------------------------------
# Grid expansion
# ------------------------------------------------------------------------------------------------

CELL_JOIN = "-"


@dataclass
class Cell:
    """One grid point and one seed, ready to run."""

    name: str  # "can-sphinx-ta"
    mods: Tuple[str, ...]  # modifier names, one per axis
    seed: int
    cfg: CellConfig

    @property
    def key(self) -> str:
        return f"{self.name}/seed{self.seed}"

    def dir(self, out) -> Path:
        return Path(out) / "cells" / self.name / f"seed{self.seed}"


def selected(select: Dict[str, List[str]], ablation: Ablation, mods: Sequence[str]) -> bool:
    """Whether the grid point with modifier names ``mods`` (one per axis of ``ablation``) is in a
    budget's ``select`` (an axis it does not name keeps every modifier)."""
    return all(m in select.get(a.name, [m]) for a, m in zip(ablation.axes, mods))


def expand(
    ablation: Ablation,
    budget: Budget,
    seeds: Optional[int] = None,
    tasks: Optional[Sequence[str]] = None,
    base: Optional[Dict[str, Any]] = None,
) -> List[Cell]:
    """All cells of ``ablation`` under ``budget``: axes product x seeds, in a stable order.

    Each cell config is built as: the budget's preset and overrides, the ablation's ``base``, the
    caller's ``base`` (e.g. the backend), the modifiers, the budget's demo caps, then
    :meth:`CellConfig.finalize`. ``tasks`` filters the task axis by task name
    (``--tasks can,square``); without it the budget's ``max_tasks`` keeps the first N."""
    n_seeds = budget.seeds if seeds is None else int(seeds)
    if n_seeds < 1:
        raise AblationError(f"--seeds must be >= 1 (got {n_seeds})")
    chosen = budget.chosen()
    for ax, keep_mods in chosen.items():
        try:
            axis = ablation.axis(ax)
        except KeyError:
            raise AblationError(
                f"budget '{budget.name}' selects axis '{ax}', which ablation '{ablation.name}' does not "
                f"have ({[a.name for a in ablation.axes]})"
            ) from None
        bad = [m for m in keep_mods if m not in [x.name for x in axis.modifiers]]
        if bad:
            raise AblationError(
                f"budget '{budget.name}' selects {bad} on axis '{ax}', which has {[x.name for x in axis.modifiers]}"
            )
    task_names_seen: List[str] = []
    cells: List[Cell] = []
    for combo in itertools.product(*[a.modifiers for a in ablation.axes]):
        name = CELL_JOIN.join(m.name for m in combo)
        if not selected(chosen, ablation, [m.name for m in combo]):
            continue
        cfg = budget.start()
        for k, v in {**ablation.base, **(base or {})}.items():
            set_field(cfg, k, v)
        for m in combo:
            m(cfg)
        check_fields(cfg)
        if not cfg.task:
            raise AblationError(f"ablation '{ablation.name}': no modifier set the task of cell {name}")
        if cfg.paper_demos == 0:
            cfg.paper_demos = cfg.demos
        budget.cap(cfg)
        if cfg.demos < 1:
            raise AblationError(f"cell {name}: demos must be >= 1 (got {cfg.demos})")
        if cfg.task not in task_names_seen:
            task_names_seen.append(cfg.task)
        for s in range(n_seeds):
            c = cfg.copy()
            c.seed = s
            cells.append(Cell(name, tuple(m.name for m in combo), s, c.finalize()))
    if tasks:
        unknown = [t for t in tasks if t not in task_names_seen]
        if unknown:
            raise AblationError(f"ablation '{ablation.name}' has no task(s) {unknown}; its tasks: {', '.join(task_names_seen)}")
        keep = set(tasks)
    elif budget.max_tasks is not None:
        keep = set(task_names_seen[: budget.max_tasks])
    else:
        keep = set(task_names_seen)
    return [c for c in cells if c.cfg.task in keep]


def budget_cells(ablation: Ablation, budget: Mapping[str, Any]) -> Optional[Set[str]]:
    """Names of the cells that ``budget`` runs by itself, without ``--tasks`` or ``--only``: its
    ``select`` and ``max_tasks``, not the run's ``only``. ``budget`` is a :class:`Budget` as
    ``sweep.json`` stores it (``dataclasses.asdict``); None where it cannot be rebuilt (an older
    file's fields)."""
    known = {f.name for f in dataclasses.fields(Budget)} - {"only"}
    try:
        b = Budget(**{k: v for k, v in budget.items() if k in known})
        return {c.name for c in expand(ablation, b, seeds=1)}
    except (TypeError, ValueError, ConfigError):
        return None
