"""What a sweep's pending cells will cost: the costs its finished cells measured, and each
waypoint cell's training length known before it runs.

:func:`measured_costs` reads a sweep folder's finished cells into :class:`Costs` (training seconds
per cell and per optimizer step, evaluation seconds per episode, grouped by what a cell is);
:func:`planned_steps` is a pending cell's length from its epochs and its dataset's samples.
:func:`sphinx_lab.ablation.sweep.estimate` combines the two for the plan printed before a run.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Set, Tuple

import numpy as np

from sphinx_lab import io
from sphinx_lab.ablation.cell import CellConfig
from sphinx_lab.ablation.datasets import dataset_done_path
from sphinx_lab.ablation.grid import Budget
from sphinx_lab.errors import SphinxLabError


def _train_groups(cfg: CellConfig) -> Tuple[str, ...]:
    """What a cell's training cost is looked up by, the most alike first: the same training but
    for its seed, then the same task and policy (e.g. another α or method of the same task)."""
    return (json.dumps(_seedless(cfg.model_request()), sort_keys=True, default=str), f"{cfg.task}/{cfg.policy}")


def _seedless(req):
    """``req`` without its training seeds: the cell's own and, for a hybrid cell, each phase's
    (flattened as ``train["waypoint.seed"]``, ``train["dense.seed"]``); the dataset's
    ``data_seed`` stays."""
    if isinstance(req, dict):
        return {k: _seedless(v) for k, v in req.items() if str(k).rsplit(".", 1)[-1] != "seed"}
    return req


def _eval_groups(cfg: CellConfig) -> Tuple[str, ...]:
    """What a cell's evaluation cost per episode is looked up by: the same task, policy,
    perturbation and speed, then the same task and policy (a Cup Stack episode of diffusion costs
    several times a Can one, so one folder-wide mean misleads)."""
    return (f"{cfg.task}/{cfg.policy}/{cfg.eval.perturb.describe()}/{cfg.eval.speed}", f"{cfg.task}/{cfg.policy}")


@dataclass
class Costs:
    """Per-unit costs measured by the finished cells of a folder, grouped (:func:`_train_groups`,
    :func:`_eval_groups`); a pending cell takes the mean of its most alike group that has a
    measurement, else the folder's mean, else the budget's model. Training is costed per optimizer
    step where a cell's length is known beforehand (:func:`planned_steps`), since one budget's
    cells differ several-fold in length (e.g. alpha = 1 trains 4x the steps of alpha = 0.2).

    Given the torch threads a pending cell will run, its training is costed first from the
    trainings that ran at that thread count (on 2 cores a one-thread step takes about 1.5x a
    two-thread one, ``benchmarks/results/core_layouts.json``), and only then from the others;
    :attr:`across_threads` then says the estimate mixed thread counts."""

    budget: Budget
    train: Dict[str, List[float]] = field(default_factory=dict)
    step: Dict[str, List[float]] = field(default_factory=dict)  # seconds per waypoint training step
    eval: Dict[str, List[float]] = field(default_factory=dict)
    threads_seen: Set[int] = field(default_factory=set)
    """torch threads of the measured trainings (from each ``train_result.threads``)."""
    across_threads: bool = False
    """Set by :meth:`train_s` when it costed a cell from trainings at other thread counts only."""

    @property
    def measured(self) -> bool:
        return bool(self.train.get("*"))

    def _look(self, table: Dict[str, List[float]], groups: Tuple[str, ...], fallback: Optional[float]) -> Optional[float]:
        for g in groups:
            if table.get(g):
                return float(np.mean(table[g]))
        return fallback

    def _measured(self, table: Dict[str, List[float]], cfg: CellConfig, threads: Optional[int]) -> Optional[float]:
        """The mean of ``table``'s most alike group: at ``threads`` torch threads first, then at any."""
        groups = _train_groups(cfg) + ("*",)
        if threads:
            got = self._look(table, _tagged(groups, threads), None)
            if got is not None:
                return got
        got = self._look(table, groups, None)
        if got is not None and threads and self.threads_seen - {threads}:
            self.across_threads = True
        return got

    def train_s(self, cfg: CellConfig, steps: Optional[int] = None, threads: Optional[int] = None) -> float:
        """Seconds to train ``cfg`` (``steps``: its length where known; ``threads``: its torch threads)."""
        if steps:  # a known length: measured seconds per step, else the budget's model per step
            per_step = self._measured(self.step, cfg, threads)
            per_step = self.budget.est_step_s if per_step is None else per_step
            if per_step is not None:
                return per_step * steps
        got = self._measured(self.train, cfg, threads)
        return self.budget.est_train_s if got is None else got

    def eval_s_per_episode(self, cfg: CellConfig) -> float:
        return self._look(self.eval, _eval_groups(cfg) + ("*",), self.budget.est_eval_s_per_episode)


def _tagged(groups: Tuple[str, ...], threads: int) -> Tuple[str, ...]:
    """``groups`` narrowed to the trainings that ran at ``threads`` torch threads."""
    return tuple(f"{g}@{threads}t" for g in groups)


def planned_steps(cfg: CellConfig, dataset: str, counts: Optional[Dict[Tuple[str, str], int]] = None) -> Optional[int]:
    """A waypoint cell's training length in optimizer steps, known before it runs: ``optim.steps``,
    else its epochs over the samples its dataset gives at its alpha (the trainer's
    :func:`~sphinx_lab.trainer.total_steps`); None for other policies, or while the dataset is not made.
    ``counts``: sample counts by (dataset, data config) already read, shared by one plan's calls."""
    from sphinx_lab.data.waypoint_dataset import count_samples
    from sphinx_lab.trainer import batch_order, total_steps

    if cfg.policy != "waypoint":
        return None
    optim = cfg.train.optim
    if optim.steps is not None:
        return int(optim.steps)
    if not dataset or not dataset_done_path(dataset).exists():
        return None
    key = (str(dataset), json.dumps(dataclasses.asdict(cfg.train.data), sort_keys=True, default=str))
    counts = {} if counts is None else counts
    if key not in counts:  # the plan's table and its estimate ask for every cell: one read per dataset and config
        try:
            counts[key] = count_samples(dataset, cfg.train.data)
        except (OSError, SphinxLabError):  # unreadable here: the training reports it; the estimate falls back
            return None
    return total_steps(optim, len(batch_order(counts[key], optim.batch_size, 0, 0)))


def _tail(model: str) -> Tuple[str, ...]:
    """A model folder's ``(<cell>, seed<k>)``, from its ``.../cells/<cell>/seed<k>/train`` path."""
    parts = Path(model).parts
    return tuple(parts[-3:-1]) if len(parts) >= 4 and parts[-4] == "cells" else ()


def _trained_here(model: str, out: Path, here: set) -> bool:
    """Whether the shared ``model`` is one that a cell of ``out`` trained (``here``: their
    ``(<cell>, seed<k>)``). A folder that exists answers by where it is, so another sweep's model
    with the same cell name is not taken for ours; a folder that is gone (the sweep was moved or
    restored elsewhere) answers by its ``(<cell>, seed<k>)`` alone."""
    path = Path(model)
    if path.exists() and io.path_inside(path.resolve(), out) is None:  # outside out: another sweep's
        return False
    return _tail(model) in here


def measured_costs(out: Path, budget: Budget) -> Costs:
    """The costs measured by finished cells in ``out`` (see :class:`Costs`).

    Each trained model counts once: where a cell of ``out`` trained it, its ``train_s``; where it
    was trained elsewhere (a model shared from another sweep, or a restored kept cell), the
    training's own ``wall_s`` as recorded in its ``train_result``. Without the second, a folder
    whose slow cells were all restored would cost their seeds at its fast cells' mean."""
    costs = Costs(budget)
    records = []
    for p in sorted(Path(out).glob("cells/*/seed*/eval.json")):
        try:
            records.append((p, io.read_json(p)))
        except (OSError, ValueError):  # a torn file: the estimate goes without it
            continue
    here = {(p.parent.parent.name, p.parent.name) for p, r in records if not r.get("train_shared_from")}  # trained in out
    elsewhere = set()  # models trained outside out, already counted
    for p, r in records:
        try:
            t = r.get("timing", {})
            conf = p.parent / "config.json"
            groups: Tuple[Tuple[str, ...], Tuple[str, ...]] = ((), ())
            policy = None
            if conf.exists():
                cfg = CellConfig.from_dict(io.read_json(conf)["cell"])
                groups, policy = (_train_groups(cfg), _eval_groups(cfg)), cfg.policy
            if r.get("num_episodes") and not r.get("reused_episodes"):  # copied episodes cost nothing
                for g in groups[1] + ("*",):
                    costs.eval.setdefault(g, []).append(float(t["eval_s"]) / r["num_episodes"])
            tr = r.get("train_result", {})
            model = r.get("train_shared_from")
            if not model:
                secs = float(t["train_s"])
            elif model not in elsewhere and tr.get("wall_s") and not _trained_here(model, out, here):
                elsewhere.add(model)
                secs = float(tr["wall_s"])
            else:  # evaluated a model whose training is counted where it ran in this folder, or already
                continue
            ran = tr.get("steps")
            per_step = policy == "waypoint" and isinstance(ran, int) and ran > 0
            keys = groups[0] + ("*",)
            threads = tr.get("threads")
            if isinstance(threads, int) and threads > 0:
                costs.threads_seen.add(threads)
                keys = keys + _tagged(keys, threads)
            for g in keys:
                costs.train.setdefault(g, []).append(secs)
                if per_step:
                    costs.step.setdefault(g, []).append(secs / ran)
        except (OSError, ValueError, KeyError, TypeError, SphinxLabError):  # a torn or older file: the estimate goes without it
            continue
    return costs


def fmt_s(s: float) -> str:
    s = float(s)
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.1f} h"
