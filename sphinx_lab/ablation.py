"""Ablation sweeps: a grid of *named config modifiers* over tasks x methods x settings x seeds.

The idea follows robomimic's paper-config generator: an ablation is a list of axes, each axis a
list of small functions that edit a cell's config; one function is picked per axis and the
picked functions' names, joined by ``-``, become the cell's name::

    TASKS = Axis("task", [setter("can", task="can", demos=20, label="Can (20 demos)"), ...])
    METHODS = Axis("method", [setter("vanilla", method="vanilla"), setter("sphinx", method="sphinx")])
    TA = Axis("ta", [setter("no_ta", alpha=0.0), setter("ta", alpha=0.2)])
    ablation = Ablation("temporal_aug", "...", axes=[TASKS, METHODS, TA], ...)
    # -> cells can-vanilla-no_ta, can-vanilla-ta, can-sphinx-no_ta, ... each run for every seed

A cell (one grid point and one seed) runs: dataset (generated once, cached under
``<datasets>/<task>_<n>demos_<backend>_<hash>.h5`` and shared by every cell that needs the same
data) -> train -> evaluate. Its folder ``<out>/cells/<cell>/seed<k>/`` holds ``config.json``
(written first), the training run (``train/``, with its log), ``eval.json`` and finally the
``done`` marker, written last and atomically. A re-run skips every cell with a ``done`` marker,
so a killed sweep resumes and loses nothing; an unfinished cell resumes from its training
checkpoint. Cells run in parallel in a local process pool.

Everything in the report (``report.md``, ``results.csv``, ``summary.csv``, PNG plots) is rebuilt
offline from the saved cell folders by :func:`write_report`.

The configs are *key-locked*: assigning a field that does not exist (a typo in a modifier) raises
:class:`ConfigKeyError` naming the close matches, instead of silently creating a new attribute.
"""
from __future__ import annotations

import contextlib
import dataclasses
import difflib
import hashlib
import itertools
import json
import math
import os
import platform
import sys
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Callable, Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np

# ------------------------------------------------------------------------------------------------
# Errors
# ------------------------------------------------------------------------------------------------


class AblationError(Exception):
    """A user-facing problem with an ablation definition, its options or an output folder."""


class ConfigKeyError(AttributeError, AblationError):
    """A modifier set a config field that does not exist."""


# ------------------------------------------------------------------------------------------------
# Key-locked configs
# ------------------------------------------------------------------------------------------------


def _suggest(name: str, known: Iterable[str]) -> str:
    close = difflib.get_close_matches(name, list(known), n=3, cutoff=0.5)
    return f"; did you mean {', '.join(repr(c) for c in close)}?" if close else ""


class KeyLocked:
    """Mixin for dataclasses: only declared fields can be assigned (typos fail loudly)."""

    def __setattr__(self, name: str, value: Any) -> None:
        known = [f.name for f in fields(self)]
        if name not in known:
            raise ConfigKeyError(f"{type(self).__name__} has no field '{name}'{_suggest(name, known)} "
                                 f"(known fields: {', '.join(known)})")
        object.__setattr__(self, name, value)


@dataclass
class CellConfig(KeyLocked):
    """Everything that defines one cell of an ablation (one grid point and one training seed)."""

    task: str = ""
    """Task name (see ``tasks.names()``)."""
    demos: int = 0
    """Demonstrations actually generated and trained on (after the budget's cap)."""
    paper_demos: int = 0
    """Demonstrations the paper used for this task (what the table header shows)."""
    backend: str = "pybullet"
    """Simulator backend used for generation and evaluation (``pybullet`` or ``maniskill``)."""
    method: str = "sphinx"
    """Waypoint method: ``sphinx``, ``vanilla`` or ``vanilla_auxsp`` (others when they exist)."""
    alpha: float = 0.2
    """Temporal augmentation alpha (0 = waypoint steps only)."""
    preset: str = "smoke"
    """Training preset (``smoke``, ``teach``, ``paper``)."""
    seed: int = 0
    """Training seed; also selects this seed's block of evaluation initial states."""
    eval_episodes: int = 2
    """Evaluation episodes for this seed."""
    eval_seed: int = 100_000
    """First evaluation initial-state seed (far from the demo seeds, so evaluation never replays
    a training scene). Seed ``k`` evaluates seeds ``eval_seed + 1000 k ...``; every cell with the
    same training seed sees the same initial states (a paired comparison)."""
    data_seed: int = 0
    """First demo seed of the generated dataset."""
    gen: Dict[str, Any] = field(default_factory=dict)
    """Extra ``GenerateConfig`` fields (must exist there)."""
    train: Dict[str, Any] = field(default_factory=dict)
    """Extra ``TrainConfig`` fields (must exist there)."""
    eval: Dict[str, Any] = field(default_factory=dict)
    """Extra ``EvalConfig`` fields (must exist there)."""
    runnable: bool = True
    """False for a column that cannot run yet (e.g. a baseline not implemented): shown as 'not run'."""
    not_run_reason: str = ""
    """Why the cell is not runnable (shown in the report)."""

    def to_dict(self) -> Dict[str, Any]:
        return asdict(self)

    def copy(self) -> "CellConfig":
        return CellConfig(**json.loads(json.dumps(self.to_dict())))

    def dataset_request(self) -> Dict[str, Any]:
        """The part of the config that decides the dataset content (the cache key's input)."""
        return {"task": self.task, "demos": int(self.demos), "backend": self.backend,
                "data_seed": int(self.data_seed), "gen": dict(sorted(self.gen.items()))}


# ------------------------------------------------------------------------------------------------
# Named modifiers, axes, ablations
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
    """Decorator: turn ``def sphinx(cfg): cfg.method = "sphinx"`` into a :class:`Modifier`
    named after the function (``sphinx``)."""

    def wrap(f):
        return Modifier(f, f.__name__, label or f.__name__)

    return wrap(fn) if fn is not None else wrap


def setter(name: str, label: Optional[str] = None, **values: Any) -> Modifier:
    """A modifier called ``name`` that sets the given fields, e.g. ``setter("ta", alpha=0.2)``.

    The field names are checked right away against :class:`CellConfig` (key lock)."""
    known = [f.name for f in fields(CellConfig)]
    for k in values:
        if k not in known:
            raise ConfigKeyError(f"modifier '{name}': CellConfig has no field '{k}'{_suggest(k, known)}")

    def fn(cfg: CellConfig) -> None:
        for k, v in values.items():
            setattr(cfg, k, json.loads(json.dumps(v)))  # a copy, so cells never share a dict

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
    """How much compute one run of an ablation spends. The grid stays the same; the budget caps
    demos, picks the training preset and sets seeds and evaluation episodes."""

    name: str
    """Budget name (``smoke``, ``teach``, ``paper``)."""
    preset: str
    """Training preset passed to ``TrainConfig.preset``."""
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
    train: Dict[str, Any] = field(default_factory=dict)
    """Extra ``TrainConfig`` fields for every cell."""
    eval: Dict[str, Any] = field(default_factory=dict)
    """Extra ``EvalConfig`` fields for every cell."""
    gen: Dict[str, Any] = field(default_factory=dict)
    """Extra ``GenerateConfig`` fields for every dataset."""
    est_gen_s_per_demo: float = 10.0
    """Cost model: seconds to generate one demo (used until this output folder has measurements)."""
    est_train_s: float = 60.0
    """Cost model: seconds to train one cell."""
    est_eval_s_per_episode: float = 5.0
    """Cost model: seconds per evaluation episode."""

    def apply(self, cfg: CellConfig) -> None:
        cfg.preset = self.preset
        cfg.eval_episodes = int(self.eval_episodes)
        if cfg.task in self.demos:
            cfg.demos = int(self.demos[cfg.task])
        if self.max_demos is not None:
            cfg.demos = min(int(cfg.demos), int(self.max_demos))
        cfg.train = {**self.train, **cfg.train}
        cfg.eval = {**self.eval, **cfg.eval}
        cfg.gen = {**self.gen, **cfg.gen}


@dataclass
class Table:
    """The report table: rows and columns are products of axis values (by axis name)."""

    rows: List[str]
    cols: List[str]
    title: str = ""


@dataclass
class Check:
    """A statement about the results the paper makes, checked in the report.

    ``larger`` >= ``smaller`` for each pair of cell names (mean success over seeds)."""

    text: str
    pairs: List[Tuple[str, str]]


@dataclass
class Ablation:
    """An ablation: grid axes, the base config, the table layout and the paper's numbers."""

    name: str
    description: str
    axes: List[Axis]
    table: Table
    base: Dict[str, Any] = field(default_factory=dict)
    """CellConfig fields set before the modifiers."""
    task_axis: str = "task"
    """Name of the axis whose modifiers pick the task (``--tasks`` filters it)."""
    paper: Dict[Tuple[str, ...], float] = field(default_factory=dict)
    """Paper's success % by modifier names (one per axis, in axis order)."""
    paper_source: str = ""
    """Where the paper numbers come from."""
    budgets: Dict[str, Budget] = field(default_factory=dict)
    """Budgets of this ablation (default: :data:`DEFAULT_BUDGETS`)."""
    bars: Optional[Tuple[Optional[str], str, str]] = None
    """Bar plot (panel axis or None for one panel, x axis, hue axis)."""
    curve: Optional[Tuple[str, str, str]] = None
    """Curve plot (x axis, CellConfig field giving the numeric x, line axis)."""
    checks: List[Check] = field(default_factory=list)
    """The paper's orderings to check in the report."""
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
                    self._check_key(tuple(cell.split("-")), f"check '{c.text}'")

    def _check_key(self, key: Tuple[str, ...], what: str) -> None:
        if len(key) != len(self.axes):
            raise AblationError(f"ablation '{self.name}': {what} key {key} needs one modifier per axis")
        for ax, n in zip(self.axes, key):
            try:
                ax.get(n)
            except KeyError:
                raise AblationError(f"ablation '{self.name}': {what} key {key}: axis '{ax.name}' has no "
                                    f"modifier '{n}' ({[m.name for m in ax.modifiers]})") from None

    def axis(self, name: str) -> Axis:
        for a in self.axes:
            if a.name == name:
                return a
        raise KeyError(name)

    def budget(self, name: str) -> Budget:
        b = self.budgets or DEFAULT_BUDGETS
        if name not in b:
            raise AblationError(f"unknown budget '{name}'; known budgets: {', '.join(b)}")
        return b[name]


# ------------------------------------------------------------------------------------------------
# Budgets
# ------------------------------------------------------------------------------------------------

DEFAULT_BUDGETS: Dict[str, Budget] = {
    "smoke": Budget("smoke", preset="smoke", seeds=1, eval_episodes=2, max_demos=3, max_tasks=1,
                    est_gen_s_per_demo=8.0, est_train_s=15.0, est_eval_s_per_episode=5.0),
    # teach: the paper's demo counts, one seed x 50 episodes, and the `teach` training preset as it
    # is (1000 steps; the one that reaches 90 % on Can with SPHINX), at most 15 waypoint decisions per
    # episode (the demos need 5-7). Measured: benchmarks/results/ablation_teach.json.
    "teach": Budget("teach", preset="teach", seeds=1, eval_episodes=50,
                    eval={"max_decisions": 15},
                    est_gen_s_per_demo=2.5, est_train_s=550.0, est_eval_s_per_episode=1.0),
    "paper": Budget("paper", preset="paper", seeds=3, eval_episodes=100,
                    est_gen_s_per_demo=8.0, est_train_s=4 * 3600.0, est_eval_s_per_episode=3.0),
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

    def dir(self, out: os.PathLike) -> Path:
        return Path(out) / "cells" / self.name / f"seed{self.seed}"


def expand(ablation: Ablation, budget: Budget, seeds: Optional[int] = None, tasks: Optional[Sequence[str]] = None,
           base: Optional[Dict[str, Any]] = None) -> List[Cell]:
    """All cells of ``ablation`` under ``budget``: axes product x seeds, in a stable order.

    ``tasks`` filters the task axis by task name (``--tasks can,square``); without it the budget's
    ``max_tasks`` keeps the first N. ``base`` adds CellConfig fields (e.g. the backend)."""
    n_seeds = budget.seeds if seeds is None else int(seeds)
    if n_seeds < 1:
        raise AblationError(f"--seeds must be >= 1 (got {n_seeds})")
    axes = ablation.axes
    task_names_seen: List[str] = []
    cells: List[Cell] = []
    for combo in itertools.product(*[a.modifiers for a in axes]):
        cfg = CellConfig()
        for k, v in {**ablation.base, **(base or {})}.items():
            setattr(cfg, k, v)
        for m in combo:
            m(cfg)
        if not cfg.task:
            raise AblationError(f"ablation '{ablation.name}': no modifier set the task of cell "
                                f"{CELL_JOIN.join(m.name for m in combo)}")
        if cfg.paper_demos == 0:
            cfg.paper_demos = cfg.demos
        budget.apply(cfg)
        if cfg.demos < 1:
            raise AblationError(f"cell {CELL_JOIN.join(m.name for m in combo)}: demos must be >= 1 (got {cfg.demos})")
        if cfg.task not in task_names_seen:
            task_names_seen.append(cfg.task)
        for s in range(n_seeds):
            c = cfg.copy()
            c.seed = s
            cells.append(Cell(CELL_JOIN.join(m.name for m in combo), tuple(m.name for m in combo), s, c))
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


# ------------------------------------------------------------------------------------------------
# Small file utilities
# ------------------------------------------------------------------------------------------------


def write_json_atomic(path: os.PathLike, obj: Any) -> None:
    """Write JSON to ``path`` via a temp file + fsync + ``os.replace`` (never a half file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=2, sort_keys=True, default=_json_default)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_text_atomic(path: os.PathLike, text: str) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    if dataclasses.is_dataclass(o):
        return asdict(o)
    return str(o)


def read_json(path: os.PathLike) -> Any:
    with open(path) as f:
        return json.load(f)


@contextlib.contextmanager
def file_lock(path: os.PathLike, what: str, blocking: bool = False):
    """An exclusive advisory lock (``fcntl.flock``) on ``path``; released when the holder exits or dies."""
    import fcntl

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
        except BlockingIOError:
            raise AblationError(f"{what} is in use by another process (lock {path}); wait for it to finish "
                                f"or stop it first") from None
        yield
    finally:
        os.close(fd)


# ------------------------------------------------------------------------------------------------
# Datasets (cached, shared by content key)
# ------------------------------------------------------------------------------------------------


def task_fingerprint(task: str) -> str:
    """A hash of what shapes a task's data: its spec hash, the source of its module and the
    generator's defaults, so editing a task (randomization ranges, demonstrator) or the generator's
    defaults invalidates the cached datasets built from them."""
    import importlib
    import inspect

    from sphinx_lab import tasks as task_registry

    spec = task_registry.get(task)
    src = inspect.getsource(importlib.import_module(type(spec).__module__))
    gen_defaults = ""
    try:  # the generator's defaults (controller, points per cloud ...) shape the data too
        from sphinx_lab import generate

        gen_defaults = json.dumps(asdict(generate.GenerateConfig()), sort_keys=True, default=str)
    except ImportError:
        pass
    return hashlib.sha256((spec.spec_hash() + src + gen_defaults).encode()).hexdigest()[:16]


def dataset_path(datasets_dir: os.PathLike, request: Dict[str, Any], fingerprint: str) -> Path:
    """``<datasets>/<task>_<n>demos_<backend>_<hash>.h5``; the hash covers the request + task fingerprint."""
    blob = json.dumps({"request": request, "task": fingerprint}, sort_keys=True).encode()
    h = hashlib.sha256(blob).hexdigest()[:10]
    return Path(datasets_dir) / f"{request['task']}_{request['demos']}demos_{request['backend']}_{h}.h5"


def dataset_done_path(path: os.PathLike) -> Path:
    path = Path(path)
    return path.with_name(path.name + ".done.json")


def check_fields(cls, overrides: Dict[str, Any], what: str) -> None:
    """Fail with a clear message if ``overrides`` names fields that ``cls`` (a dataclass) lacks."""
    known = [f.name for f in fields(cls)]
    for k in overrides:
        if k not in known:
            raise ConfigKeyError(f"{what}: {cls.__name__} has no field '{k}'{_suggest(k, known)}")


def generate_dataset(request: Dict[str, Any], path: str, workers: int = 1) -> Dict[str, Any]:
    """Real dataset step: ``sphinx_lab.generate.run`` into ``path`` (resumable)."""
    from sphinx_lab import generate

    check_fields(generate.GenerateConfig, request["gen"], "dataset overrides (gen)")
    cfg = generate.GenerateConfig(task=request["task"], backend=request["backend"], episodes=request["demos"],
                                  seed=request["data_seed"], out=str(path), workers=workers, **request["gen"])
    return generate.run(cfg) or {}


def _dataset_job(request: Dict[str, Any], path: str, dataset_fn: Callable, workers: int) -> Dict[str, Any]:
    """Generate one dataset unless its done marker exists; returns the marker's content."""
    done = dataset_done_path(path)
    if done.exists():
        return read_json(done)
    with file_lock(str(path) + ".lock", f"dataset {path}", blocking=True):
        if done.exists():  # another sweep made it while we waited
            return read_json(done)
        t0 = time.time()
        summary = dataset_fn(request, str(path), workers)
        marker = {"request": request, "path": str(path), "gen_s": time.time() - t0,
                  "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "summary": summary}
        write_json_atomic(done, marker)
        return marker


# ------------------------------------------------------------------------------------------------
# One cell: train -> evaluate
# ------------------------------------------------------------------------------------------------


def eval_seed_start(cfg: CellConfig) -> int:
    """First evaluation initial-state seed of this cell (see ``CellConfig.eval_seed``)."""
    return int(cfg.eval_seed + 1000 * cfg.seed)


def run_cell(cfg: CellConfig, cell_dir: str, dataset: str) -> Dict[str, Any]:
    """Real cell: ``sphinx_lab.train.run`` then ``sphinx_lab.evaluate.run``. Returns ``eval.json``'s
    content: at least ``success_rate``, ``episodes``, ``successes`` and ``timing``."""
    from sphinx_lab import evaluate, train

    cell_dir = Path(cell_dir)
    check_fields(train.TrainConfig, cfg.train, "training overrides")
    check_fields(evaluate.EvalConfig, cfg.eval, "evaluation overrides")
    tkw: Dict[str, Any] = {}
    tfields = {f.name for f in fields(train.TrainConfig)}
    if "progress" in tfields:
        tkw["progress"] = False  # parallel cells: the sweep shows one progress bar
    if "threads" in tfields:
        import torch

        tkw["threads"] = torch.get_num_threads()  # this worker's share of the cores
    tkw.update(cfg.train)
    t0 = time.time()
    tcfg = train.TrainConfig(data=str(dataset), method=cfg.method, alpha=float(cfg.alpha), preset=cfg.preset,
                             seed=int(cfg.seed), out=str(cell_dir / "train"), **tkw)
    tres = train.run(tcfg) or {}
    t1 = time.time()
    ckpt = tres.get("ckpt") or tres.get("checkpoint") or str(cell_dir / "train")
    ekw = dict(ckpt=str(ckpt), episodes=int(cfg.eval_episodes), backend=cfg.backend)
    efields = {f.name for f in fields(evaluate.EvalConfig)}
    if "seed_offset" in efields:  # episode i uses initial-state seed seed_offset + i
        ekw["seed_offset"] = eval_seed_start(cfg)
    elif "seed" in efields:
        ekw["seed"] = eval_seed_start(cfg)
    if "progress" in efields:
        ekw["progress"] = False
    if "out" in efields:
        ekw["out"] = str(cell_dir / "eval")
    if "task" in efields:
        ekw["task"] = cfg.task
    ekw.update(cfg.eval)
    eres = evaluate.run(evaluate.EvalConfig(**ekw)) or {}
    t2 = time.time()
    return normalise_eval(eres, train_result=tres, train_s=t1 - t0, eval_s=t2 - t1)


def normalise_eval(eres: Dict[str, Any], train_result: Optional[Dict[str, Any]] = None, train_s: float = 0.0,
                   eval_s: float = 0.0) -> Dict[str, Any]:
    """Bring an evaluation result into the ``eval.json`` shape used by the report."""
    out = dict(eres)
    eps = eres.get("episodes")
    if isinstance(eps, list):  # per-episode records
        n = len(eps)
        k = int(sum(bool(e.get("success")) for e in eps))
    else:
        n = int(eps if eps is not None else eres.get("num_episodes", 0))
        k = int(eres.get("successes", round(float(eres.get("success_rate", 0.0)) * n)))
    out["num_episodes"] = n
    out["successes"] = k
    out["success_rate"] = float(eres.get("success_rate", k / n if n else float("nan")))
    out["timing"] = {"train_s": float(train_s), "eval_s": float(eval_s)}
    if train_result is not None:
        out["train_result"] = {k2: v for k2, v in train_result.items() if _small(v)}
    return out


def _small(v) -> bool:
    try:
        return len(json.dumps(v, default=_json_default)) < 20000
    except Exception:
        return False


def _cell_job(cfg_dict: Dict[str, Any], cell_dir: str, dataset: str, cell_fn: Callable) -> Dict[str, Any]:
    """Run one cell in its folder: config.json, cell_fn, eval.json, timing, then ``done`` (last).

    Holds an exclusive lock on the cell folder while running."""
    cfg = CellConfig(**cfg_dict)
    d = Path(cell_dir)
    d.mkdir(parents=True, exist_ok=True)
    with file_lock(d / ".lock", f"cell {d}"):
        if (d / "done").exists():
            return read_json(d / "eval.json")
        attempts = read_json(d / "attempts.json")["attempts"] + 1 if (d / "attempts.json").exists() else 1
        write_json_atomic(d / "attempts.json", {"attempts": attempts})
        write_json_atomic(d / "config.json", {"cell": cfg.to_dict(), "dataset": dataset})
        t0 = time.time()
        res = cell_fn(cfg, str(d), dataset)
        res = dict(res)
        res.setdefault("timing", {})
        res["timing"]["cell_s"] = time.time() - t0
        res["timing"]["attempts"] = attempts
        write_json_atomic(d / "eval.json", res)
        write_json_atomic(d / "done", {"finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
        return res


def _worker_init(threads: int) -> None:
    """Pool worker set-up: die with the parent (Linux), and share the cores fairly."""
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except Exception:
        pass
    os.environ["OMP_NUM_THREADS"] = str(threads)
    _set_threads(threads)


# ------------------------------------------------------------------------------------------------
# Cost estimate and the grid printout
# ------------------------------------------------------------------------------------------------


@dataclass
class Plan:
    """What a run will do: every cell, its dataset, and which parts are already done."""

    ablation: Ablation
    budget: Budget
    cells: List[Cell]
    out: Path
    datasets: Dict[str, Dict[str, Any]]  # dataset path -> request
    cell_dataset: Dict[str, str]  # cell key -> dataset path

    def done(self, cell: Cell) -> bool:
        return (cell.dir(self.out) / "done").exists()

    def dataset_done(self, path: str) -> bool:
        return dataset_done_path(path).exists()


def measured_costs(out: Path, budget: Budget) -> Dict[str, float]:
    """Per-unit costs measured by finished cells in ``out`` (falls back to the budget's model)."""
    train, ev = [], []
    for p in Path(out).glob("cells/*/seed*/eval.json"):
        try:
            r = read_json(p)
            t = r.get("timing", {})
            train.append(float(t["train_s"]))
            if r.get("num_episodes"):
                ev.append(float(t["eval_s"]) / r["num_episodes"])
        except Exception:
            continue
    return {"train_s": float(np.mean(train)) if train else budget.est_train_s,
            "eval_s_per_episode": float(np.mean(ev)) if ev else budget.est_eval_s_per_episode,
            "gen_s_per_demo": budget.est_gen_s_per_demo, "measured": bool(train)}


def estimate(plan: Plan, workers: int) -> Dict[str, float]:
    """Estimated seconds of the pending work: generation, training, evaluation, and wall time."""
    c = measured_costs(plan.out, plan.budget)
    gen = sum(r["demos"] * c["gen_s_per_demo"] for p, r in plan.datasets.items() if not plan.dataset_done(p))
    pending = [cl for cl in plan.cells if cl.cfg.runnable and not plan.done(cl)]
    train = len(pending) * c["train_s"]
    ev = sum(cl.cfg.eval_episodes for cl in pending) * c["eval_s_per_episode"]
    ndata = max(1, sum(1 for p in plan.datasets if not plan.dataset_done(p)))
    wall = gen / min(workers, ndata) + (train + ev) / max(1, min(workers, max(1, len(pending))))
    return {"gen_s": gen, "train_s": train, "eval_s": ev, "cpu_s": gen + train + ev, "wall_s": wall,
            "measured": c["measured"]}


def _fmt_s(s: float) -> str:
    s = float(s)
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.1f} h"


def describe_plan(plan: Plan, workers: int) -> str:
    """The grid as text (cells x seeds with status) and the estimated cost."""
    ab, b = plan.ablation, plan.budget
    lines = [f"ablation '{ab.name}' — budget '{b.name}' (preset {b.preset}, "
             f"{len({c.seed for c in plan.cells})} seed(s), {b.eval_episodes} eval episodes per seed) -> {plan.out}"]
    lines.append("axes: " + " x ".join(f"{a.name}{{{', '.join(m.name for m in a.modifiers)}}}" for a in ab.axes))
    lines.append("datasets:")
    for p, r in plan.datasets.items():
        lines.append(f"  {'cached ' if plan.dataset_done(p) else 'to make'}  {p}  ({r['task']}, {r['demos']} demos, {r['backend']})")
    lines.append(f"{'cell':40s} {'task':8s} {'demos':>5s} {'method':14s} {'alpha':>5s}  seeds")
    by_name: Dict[str, List[Cell]] = {}
    for c in plan.cells:
        by_name.setdefault(c.name, []).append(c)
    for name, cs in by_name.items():
        cfg = cs[0].cfg
        if not cfg.runnable:
            st = f"not run ({cfg.not_run_reason or 'not runnable'})"
        else:
            st = " ".join(f"{c.seed}:{'done' if plan.done(c) else 'todo'}" for c in cs)
        lines.append(f"{name:40s} {cfg.task:8s} {cfg.demos:5d} {cfg.method:14s} {cfg.alpha:5.2f}  {st}")
    e = estimate(plan, workers)
    runnable = [c for c in plan.cells if c.cfg.runnable]
    todo = [c for c in runnable if not plan.done(c)]
    lines.append(f"{len(runnable)} runnable cells x seeds, {len(runnable) - len(todo)} done, {len(todo)} to run; "
                 f"estimated cost ({'from this folder’s measurements' if e['measured'] else 'budget cost model'}): "
                 f"generation {_fmt_s(e['gen_s'])}, training {_fmt_s(e['train_s'])}, evaluation {_fmt_s(e['eval_s'])}"
                 f" = {_fmt_s(e['cpu_s'])} of work, ~{_fmt_s(e['wall_s'])} wall with {workers} worker(s)")
    return "\n".join(lines)


def make_plan(ablation: Ablation, budget: Budget, out: os.PathLike, datasets_dir: os.PathLike,
              seeds: Optional[int] = None, tasks: Optional[Sequence[str]] = None, base: Optional[Dict[str, Any]] = None,
              fingerprint: Callable[[str], str] = task_fingerprint) -> Plan:
    cells = expand(ablation, budget, seeds=seeds, tasks=tasks, base=base)
    datasets: Dict[str, Dict[str, Any]] = {}
    cell_dataset: Dict[str, str] = {}
    prints: Dict[str, str] = {}
    for c in cells:
        if not c.cfg.runnable:
            continue
        t = c.cfg.task
        if t not in prints:
            prints[t] = fingerprint(t)
        req = c.cfg.dataset_request()
        p = str(dataset_path(datasets_dir, req, prints[t]))
        datasets[p] = req
        cell_dataset[c.key] = p
    return Plan(ablation, budget, cells, Path(out), datasets, cell_dataset)


# ------------------------------------------------------------------------------------------------
# The sweep
# ------------------------------------------------------------------------------------------------


def machine_info() -> Dict[str, Any]:
    """The machine a sweep ran on (for the report's protocol paragraph)."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    info = {"host": platform.node(), "os": platform.platform(), "python": platform.python_version(),
            "cpu": cpu, "cores": os.cpu_count()}
    try:
        import torch

        info["torch"] = torch.__version__
        info["gpu"] = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none"
    except Exception:
        info["gpu"] = "unknown"
    return info


def run_sweep(plan: Plan, workers: int = 1, cell_fn: Callable = run_cell, dataset_fn: Callable = generate_dataset,
              progress: bool = True, log: Callable[[str], None] = print) -> Dict[str, Any]:
    """Run every pending cell of ``plan``: first the missing datasets (each once, in this process,
    the generator using ``workers`` processes), then the cells in a pool of ``workers`` processes
    (1 = in this process). Finished cells are skipped.

    ``cell_fn(cfg, cell_dir, dataset) -> dict`` and ``dataset_fn(request, path, workers) -> dict``
    default to the real generate/train/evaluate pieces; tests may pass small real functions
    (they must be importable top-level functions when ``workers > 1``).
    Returns a summary: cells run, failed, skipped, wall time."""
    from tqdm import tqdm

    out = plan.out
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.time()
    failed: Dict[str, str] = {}
    ran: List[str] = []
    with file_lock(out / ".sweep.lock", f"output folder {out}"):
        todo = [c for c in plan.cells if c.cfg.runnable and not plan.done(c)]
        # 1. datasets, each once, in this process; the generator parallelises over episodes itself
        bad_data: Dict[str, str] = {}
        for p in sorted({plan.cell_dataset[c.key] for c in todo}):
            if plan.dataset_done(p):
                continue
            log(f"[ablation] generating dataset {p} ({plan.datasets[p]['demos']} demos, {workers} worker(s))")
            try:
                m = _dataset_job(plan.datasets[p], p, dataset_fn, workers)
                log(f"[ablation] dataset ready in {m['gen_s']:.0f} s: {p}")
            except Exception as e:  # noqa: BLE001 - its cells fail, the others go on
                bad_data[p] = f"dataset {p} failed: {type(e).__name__}: {e}"
                log(f"[ablation] {bad_data[p]}\n{traceback.format_exc()}")
        for c in todo:
            if plan.cell_dataset[c.key] in bad_data:
                failed[c.key] = bad_data[plan.cell_dataset[c.key]]
        # 2. cells, in a process pool (or here when workers == 1)
        jobs = [c for c in todo if c.key not in failed]
        bar = tqdm(total=len(jobs), desc=f"{plan.ablation.name} cells", unit="cell", disable=not progress)
        threads = max(1, (os.cpu_count() or 1) // max(1, min(workers, max(1, len(jobs)))))

        def finished(cell: Cell, result=None, error: Optional[BaseException] = None, tb: str = ""):
            bar.update(1)
            if error is not None:
                failed[cell.key] = f"{type(error).__name__}: {error}"
                write_text_atomic(cell.dir(out) / "error.txt", tb or str(error))
                log(f"[ablation] cell {cell.key} FAILED: {type(error).__name__}: {error}")
            else:
                ran.append(cell.key)
                bar.set_postfix_str(f"{cell.key}: {100 * float(result.get('success_rate', float('nan'))):.0f}%")

        def args(c: Cell):
            return (c.cfg.to_dict(), str(c.dir(out)), plan.cell_dataset[c.key], cell_fn)

        try:
            if workers <= 1 or len(jobs) <= 1:
                _set_threads(threads)
                for c in jobs:
                    try:
                        finished(c, _cell_job(*args(c)))
                    except Exception as e:  # noqa: BLE001 - one bad cell must not stop the sweep
                        finished(c, error=e, tb=traceback.format_exc())
            elif jobs:
                import multiprocessing as mp

                with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=mp.get_context("spawn"),
                                         initializer=_worker_init, initargs=(threads,)) as pool:
                    futures = {pool.submit(_cell_job, *args(c)): c for c in jobs}
                    pending = set(futures)
                    while pending:
                        done_set, pending = wait(pending, return_when=FIRST_COMPLETED)
                        for fut in done_set:
                            try:
                                finished(futures[fut], fut.result())
                            except Exception as e:  # noqa: BLE001
                                finished(futures[fut], error=e,
                                         tb="".join(traceback.format_exception(type(e), e, e.__traceback__)))
        finally:
            bar.close()
        wall = time.time() - t_start
        _record_session(plan, workers, wall, ran, failed)
    return {"ran": ran, "failed": failed, "skipped": len(plan.cells) - len(todo), "wall_s": wall}


def _set_threads(threads: int) -> None:
    try:
        import torch

        torch.set_num_threads(threads)
    except Exception:
        pass


def _record_session(plan: Plan, workers: int, wall: float, ran: List[str], failed: Dict[str, str]) -> None:
    """Append this invocation to ``<out>/sweep.json`` (sessions: budget, workers, wall time, machine)."""
    p = plan.out / "sweep.json"
    data = read_json(p) if p.exists() else {"ablation": plan.ablation.name, "sessions": []}
    data["sessions"].append({"started": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(time.time() - wall)),
                             "wall_s": wall, "budget": plan.budget.name, "workers": workers,
                             "ran": ran, "failed": failed, "machine": machine_info(), "argv": sys.argv})
    data["budget"] = asdict(plan.budget)
    data["datasets"] = {p2: r for p2, r in plan.datasets.items()}
    write_json_atomic(p, data)


# ------------------------------------------------------------------------------------------------
# Report (offline, from the saved cell folders only)
# ------------------------------------------------------------------------------------------------


def wilson(k: int, n: int, z: float = 1.96) -> Tuple[float, float]:
    """Wilson score interval of a success rate k/n (as fractions)."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    den = 1 + z * z / n
    c = (p + z * z / (2 * n)) / den
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, c - h), min(1.0, c + h))


@dataclass
class CellResult:
    """Aggregated results of one grid point over its finished seeds."""

    name: str
    mods: Tuple[str, ...]
    cfg: Optional[CellConfig]
    rates: List[float]  # per finished seed, in [0, 1]
    episodes: int
    successes: int
    status: str  # "done", "partial", "missing", "not run", "failed"
    paper: Optional[float]
    train_s: float = 0.0
    eval_s: float = 0.0

    @property
    def mean(self) -> float:
        return float(np.mean(self.rates)) * 100 if self.rates else float("nan")

    @property
    def std(self) -> float:
        """Sample standard deviation over seeds (0 with one seed), in %."""
        return float(np.std(self.rates, ddof=1)) * 100 if len(self.rates) > 1 else 0.0

    def text(self, with_paper: bool = True) -> str:
        if self.status == "not run":
            ours = "not run"
        elif not self.rates:
            ours = "failed" if self.status == "failed" else "—"
        elif len(self.rates) == 1:  # no spread over seeds to show: the Wilson 95 % interval instead
            lo, hi = wilson(self.successes, self.episodes)
            ours = f"{self.mean:.1f} [{100 * lo:.0f}–{100 * hi:.0f}]"
        else:
            ours = f"{self.mean:.1f} ± {self.std:.1f}"
            if self.status == "partial":
                ours += f" ({len(self.rates)} seeds)"
        if not with_paper:
            return ours
        pap = "n/a" if self.paper is None else f"{self.paper:g}"
        return f"{ours} (paper {pap})"


def collect(ablation: Ablation, out: os.PathLike) -> Dict[str, CellResult]:
    """Read every cell folder under ``out`` and aggregate per grid point (all grid points of the
    ablation are returned; the ones without results say 'missing' / 'not run')."""
    out = Path(out)
    results: Dict[str, CellResult] = {}
    for combo in itertools.product(*[a.modifiers for a in ablation.axes]):
        mods = tuple(m.name for m in combo)
        name = CELL_JOIN.join(mods)
        cdir = out / "cells" / name
        rates, eps, succ, tr, ev, cfg, status = [], 0, 0, 0.0, 0.0, None, "missing"
        any_failed = False
        seeds_dirs = sorted(cdir.glob("seed*")) if cdir.exists() else []
        for sd in seeds_dirs:
            if (sd / "config.json").exists() and cfg is None:
                cfg = CellConfig(**read_json(sd / "config.json")["cell"])
            if (sd / "done").exists():
                r = read_json(sd / "eval.json")
                n = int(r.get("num_episodes", 0))
                rates.append(float(r["success_rate"]))
                eps += n
                succ += int(r.get("successes", 0))
                tr += float(r.get("timing", {}).get("train_s", 0.0))
                ev += float(r.get("timing", {}).get("eval_s", 0.0))
            elif (sd / "error.txt").exists():
                any_failed = True
        if cfg is None:
            probe = CellConfig()
            for k, v in ablation.base.items():
                setattr(probe, k, v)
            for m in combo:
                m(probe)
            if not probe.runnable:
                status, cfg = "not run", probe
        if status != "not run":
            expected = len(seeds_dirs)
            if rates:
                status = "done" if len(rates) == expected else "partial"
            elif any_failed:
                status = "failed"
        results[name] = CellResult(name, mods, cfg, rates, eps, succ, status, ablation.paper.get(mods), tr, ev)
    return results


def _axis_label(ablation: Ablation, axis: str, mod: str, results: Dict[str, CellResult]) -> str:
    m = ablation.axis(axis).get(mod)
    label = m.label
    if axis == ablation.task_axis:
        # the paper's demo count is in the label; add ours when the budget used fewer
        ours = {r.cfg.demos for r in results.values() if r.cfg is not None and r.status != "not run"
                and r.mods[[a.name for a in ablation.axes].index(axis)] == mod}
        paper = {r.cfg.paper_demos for r in results.values() if r.cfg is not None
                 and r.mods[[a.name for a in ablation.axes].index(axis)] == mod}
        if ours and paper and ours != paper:
            label += f" [here {', '.join(str(x) for x in sorted(ours))} demos]"
    return label


def table_markdown(ablation: Ablation, results: Dict[str, CellResult]) -> str:
    """The results table in the paper's layout: ``ours mean ± std (paper X)`` per cell."""
    names = [a.name for a in ablation.axes]
    t = ablation.table
    row_combos = list(itertools.product(*[[m.name for m in ablation.axis(a).modifiers] for a in t.rows]))
    col_combos = list(itertools.product(*[[m.name for m in ablation.axis(a).modifiers] for a in t.cols]))

    def key(rc, cc):
        d = dict(zip(t.rows, rc))
        d.update(zip(t.cols, cc))
        return CELL_JOIN.join(d[n] for n in names)

    head = [" / ".join(ablation.axis(a).name for a in t.rows)]
    for cc in col_combos:
        head.append(" · ".join(_axis_label(ablation, a, m, results) for a, m in zip(t.cols, cc)))
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for rc in row_combos:
        row = [" · ".join(_axis_label(ablation, a, m, results) for a, m in zip(t.rows, rc))]
        for cc in col_combos:
            row.append(results[key(rc, cc)].text())
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def check_results(ablation: Ablation, results: Dict[str, CellResult]) -> List[Tuple[str, str]]:
    """Evaluate each :class:`Check`: 'holds', 'does not hold (...)' or 'not enough data'."""
    out = []
    for c in ablation.checks:
        verdicts = []
        ok, missing = True, False
        for big, small in c.pairs:
            a, b = results[big], results[small]
            if not a.rates or not b.rates:
                missing = True
                continue
            verdicts.append(f"{big} {a.mean:.1f} {'≥' if a.mean >= b.mean else '<'} {small} {b.mean:.1f}")
            ok &= a.mean >= b.mean
        status = "not enough data" if missing and not verdicts else ("holds" if ok else "does not hold")
        if missing and verdicts:
            status += " (some cells missing)"
        out.append((c.text, f"{status}: " + "; ".join(verdicts) if verdicts else status))
    return out


def write_csv(ablation: Ablation, out: Path, results: Dict[str, CellResult]) -> None:
    """``results.csv``: one row per finished (cell, seed); ``summary.csv``: one row per grid point."""
    import csv
    import io

    axes = [a.name for a in ablation.axes]
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["ablation", "cell", *axes, "task", "demos", "paper_demos", "method", "alpha", "preset", "backend",
                "seed", "episodes", "successes", "success_rate", "train_s", "eval_s", "paper"])
    for name, r in results.items():
        for sd in sorted((out / "cells" / name).glob("seed*")) if (out / "cells" / name).exists() else []:
            if not (sd / "done").exists():
                continue
            cfg = CellConfig(**read_json(sd / "config.json")["cell"])
            e = read_json(sd / "eval.json")
            w.writerow([ablation.name, name, *r.mods, cfg.task, cfg.demos, cfg.paper_demos, cfg.method, cfg.alpha,
                        cfg.preset, cfg.backend, cfg.seed, e.get("num_episodes"), e.get("successes"),
                        f"{float(e['success_rate']):.4f}", f"{e.get('timing', {}).get('train_s', 0):.1f}",
                        f"{e.get('timing', {}).get('eval_s', 0):.1f}", "" if r.paper is None else r.paper])
    write_text_atomic(out / "results.csv", buf.getvalue())
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["ablation", "cell", *axes, "status", "seeds", "episodes", "successes", "mean_pct", "std_pct",
                "wilson_lo_pct", "wilson_hi_pct", "paper_pct"])
    for name, r in results.items():
        lo, hi = wilson(r.successes, r.episodes)
        w.writerow([ablation.name, name, *r.mods, r.status, len(r.rates), r.episodes, r.successes,
                    "" if not r.rates else f"{r.mean:.2f}", "" if not r.rates else f"{r.std:.2f}",
                    "" if not r.episodes else f"{100 * lo:.1f}", "" if not r.episodes else f"{100 * hi:.1f}",
                    "" if r.paper is None else r.paper])
    write_text_atomic(out / "summary.csv", buf.getvalue())


def _save_fig(fig, path: Path) -> None:
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}.png")
    fig.savefig(tmp, dpi=120, bbox_inches="tight")
    os.replace(tmp, path)


def plot_bars(ablation: Ablation, out: Path, results: Dict[str, CellResult]) -> Optional[Path]:
    """Grouped bars (mean ± std over seeds) per panel, paper numbers as black diamonds."""
    if ablation.bars is None:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [a.name for a in ablation.axes]
    pax, xax, hax = ablation.bars
    others = [a for a in names if a not in (pax, xax, hax)]
    pmods = ablation.axis(pax).modifiers if pax is not None else [None]
    xmods = ablation.axis(xax).modifiers
    hmods = ablation.axis(hax).modifiers
    fixed = {a: ablation.axis(a).modifiers[-1].name for a in others}  # other axes: last value
    fig, axs = plt.subplots(1, len(pmods), figsize=(4.2 * len(pmods), 3.6), squeeze=False, sharey=True)
    width = 0.8 / len(hmods)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for pi, pm in enumerate(pmods):
        ax = axs[0, pi]
        for hi, hm in enumerate(hmods):
            for xi, xm in enumerate(xmods):
                d = {xax: xm.name, hax: hm.name, **fixed}
                if pm is not None:
                    d[pax] = pm.name
                r = results[CELL_JOIN.join(d[n] for n in names)]
                x = xi + (hi - (len(hmods) - 1) / 2) * width
                if r.rates:
                    ax.bar(x, r.mean, width * 0.95, yerr=r.std if len(r.rates) > 1 else None, capsize=3,
                           color=colors[hi % len(colors)], label=hm.label if xi == 0 else None)
                else:
                    ax.text(x, 2, "not run" if r.status == "not run" else "no data", rotation=90, ha="center",
                            va="bottom", fontsize=7, color="gray")
                    if xi == 0:
                        ax.bar(x, 0, width, color=colors[hi % len(colors)], label=hm.label)
                if r.paper is not None:
                    ax.plot([x], [r.paper], marker="D", color="black", markersize=4,
                            label="paper" if (pi == 0 and hi == 0 and xi == 0) else None, linestyle="none")
        ax.set_xticks(range(len(xmods)))
        ax.set_xticklabels([m.label for m in xmods], rotation=15, fontsize=8)
        if pm is not None:
            ax.set_title(_axis_label(ablation, pax, pm.name, results), fontsize=9)
        ax.set_ylim(0, 105)
        ax.grid(axis="y", alpha=0.3)
        if pi == 0:
            ax.set_ylabel("success rate (%)")
    handles, labels = [], []
    for ax in axs[0]:
        for h, l in zip(*ax.get_legend_handles_labels()):
            if l not in labels:
                handles.append(h)
                labels.append(l)
    fig.legend(handles, labels, loc="upper center", ncol=len(labels), fontsize=8, bbox_to_anchor=(0.5, 1.08))
    extra = (" (" + ", ".join(f"{a}={ablation.axis(a).get(v).label}" for a, v in fixed.items()) + ")") if fixed else ""
    fig.suptitle(f"{ablation.name}: mean ± std over seeds{extra}", y=1.14, fontsize=10)
    path = out / "bars.png"
    _save_fig(fig, path)
    plt.close(fig)
    return path


def plot_curve(ablation: Ablation, out: Path, results: Dict[str, CellResult]) -> Optional[Path]:
    """Success vs a numeric config field (the α curve), one line per value of the line axis."""
    if ablation.curve is None:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [a.name for a in ablation.axes]
    xax, xfield, lax = ablation.curve
    others = [a for a in names if a not in (xax, lax)]
    fig, ax = plt.subplots(figsize=(5.2, 3.6))
    for other_combo in itertools.product(*[ablation.axis(a).modifiers for a in others]) if others else [()]:
        for lm in ablation.axis(lax).modifiers:
            xs, ys, es = [], [], []
            for xm in ablation.axis(xax).modifiers:
                d = {xax: xm.name, lax: lm.name, **{a: m.name for a, m in zip(others, other_combo)}}
                r = results[CELL_JOIN.join(d[n] for n in names)]
                probe = CellConfig()
                xm(probe)
                if r.rates:
                    xs.append(float(getattr(probe, xfield)))
                    ys.append(r.mean)
                    es.append(r.std)
            if xs:
                lab = " · ".join([_axis_label(ablation, lax, lm.name, results)] + [m.label for m in other_combo])
                ax.errorbar(xs, ys, yerr=es, marker="o", capsize=3, label=lab)
    ax.axvline(0.2, color="gray", linestyle=":", linewidth=1)
    ax.set_xlabel(xfield)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 105)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"{ablation.name}: success vs {xfield} (mean ± std over seeds)", fontsize=10)
    path = out / f"{xfield}_curve.png"
    _save_fig(fig, path)
    plt.close(fig)
    return path


def protocol_text(ablation: Ablation, out: Path, results: Dict[str, CellResult]) -> str:
    """The protocol paragraph: demos, seeds, evaluation episodes, budget, wall time, machine."""
    sweep = read_json(out / "sweep.json") if (out / "sweep.json").exists() else {"sessions": []}
    cfgs = [r.cfg for r in results.values() if r.cfg is not None and r.status != "not run"]
    demos: Dict[str, Tuple[int, int]] = {}
    for c in cfgs:
        demos[c.task] = (c.demos, c.paper_demos)
    seeds = sorted({int(p.name[4:]) for p in out.glob("cells/*/seed*") if (p / "done").exists()})
    eps = sorted({r.episodes // max(1, len(r.rates)) for r in results.values() if r.rates})
    tot = sorted({r.episodes for r in results.values() if r.rates})
    budget = sweep.get("budget", {})
    sessions = sweep.get("sessions", [])
    wall = sum(s["wall_s"] for s in sessions)
    gen_s = 0.0
    for p in sweep.get("datasets", {}):
        d = dataset_done_path(p)
        if d.exists():
            gen_s += float(read_json(d).get("gen_s", 0.0))
    train_s = sum(r.train_s for r in results.values())
    eval_s = sum(r.eval_s for r in results.values())
    mach = sessions[-1]["machine"] if sessions else machine_info()
    backends = sorted({c.backend for c in cfgs})
    presets = sorted({c.preset for c in cfgs})
    demo_txt = ", ".join(f"{t} {d} demos (paper {pd})" for t, (d, pd) in demos.items()) or "—"
    return (
        f"**Protocol.** Budget `{budget.get('name', '?')}` (training preset {', '.join(presets) or '?'}), "
        f"backend {', '.join(backends) or '?'}. Scripted demonstrations: {demo_txt}. "
        f"Seeds: {len(seeds)} ({', '.join(map(str, seeds)) or '—'}), one model trained per seed. "
        f"Evaluation: {', '.join(map(str, eps)) or '—'} episodes per seed, {', '.join(map(str, tot)) or '—'} per cell "
        f"in total; the evaluation initial states never overlap the demo seeds, and every cell with the same seed sees the same ones. "
        f"Numbers are success rate %, mean ± sample std over seeds; the paper's number (its protocol: "
        f"human waypoint-mode demos, 100 evaluation episodes per evaluation in the authors' code, the 6-layer "
        f"512-wide model trained 2000 epochs on a GPU; the paper states no seed count) is in parentheses. "
        f"Wall time: {_fmt_s(wall)} over {len(sessions)} invocation(s) "
        f"(work: generation {_fmt_s(gen_s)}, training {_fmt_s(train_s)}, evaluation {_fmt_s(eval_s)}, summed over "
        f"processes). Machine: {mach.get('cpu', '?')}, {mach.get('cores', '?')} cores, GPU {mach.get('gpu', '?')}, "
        f"{mach.get('os', '?')}, Python {mach.get('python', '?')}, torch {mach.get('torch', '?')}."
    )


def write_report(ablation: Ablation, out: os.PathLike) -> Dict[str, Any]:
    """Rebuild ``report.md``, ``results.csv``, ``summary.csv`` and the plots from ``out``'s cell folders."""
    out = Path(out)
    if not (out / "cells").exists():
        raise AblationError(f"{out} has no cell results; run `python -m ablations.run {ablation.name}` first "
                            f"(or pass the --out it used)")
    results = collect(ablation, out)
    write_csv(ablation, out, results)
    bars = plot_bars(ablation, out, results)
    curve = plot_curve(ablation, out, results)
    md = [f"# Ablation `{ablation.name}`", "", ablation.description, ""]
    if ablation.table.title:
        md += [f"**{ablation.table.title}** — success rate %, ours mean ± std over seeds (paper's number).", ""]
    md += [table_markdown(ablation, results), ""]
    if any(len(r.rates) == 1 for r in results.values()):
        md += ["A cell with one seed shows its success rate and, in brackets, the 95 % Wilson interval "
               "over its evaluation episodes (there is no spread over seeds to show).", ""]
    if ablation.paper_source:
        md += [f"Paper numbers: {ablation.paper_source}", ""]
    md += [protocol_text(ablation, out, results), ""]
    checks = check_results(ablation, results)
    if checks:
        md += ["## The paper's orderings", ""]
        md += [f"- {t}: **{v}**" for t, v in checks] + [""]
    if ablation.notes:
        md += ["## Notes", "", ablation.notes, ""]
    plots = [p for p in (bars, curve) if p is not None]
    if plots:
        md += ["## Plots", ""] + [f"![{p.stem}]({p.name})" for p in plots] + [""]
    md += ["Files: `results.csv` (one row per cell and seed), `summary.csv` (one row per cell), "
           "`cells/<cell>/seed<k>/` (config.json, train/, eval.json, done). Rebuild this report with "
           f"`python -m ablations.run {ablation.name} --report-only --out {out}`.", ""]
    write_text_atomic(out / "report.md", "\n".join(md))
    return {"report": str(out / "report.md"), "results": results, "checks": checks,
            "plots": [str(p) for p in plots]}
