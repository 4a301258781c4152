"""Results of an ablation, read back from the saved cell folders (shared by the report and the plots).

:func:`read_finished` reads each finished ``<out>/cells/<cell>/seed<k>/{config.json, eval.json,
done}`` once; :func:`collect` aggregates each grid point over its finished seeds into a :class:`CellResult`.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from sphinx_lab import io
from sphinx_lab.ablation.cell import CellConfig
from sphinx_lab.ablation.grid import CELL_JOIN, Ablation
from sphinx_lab.stats import wilson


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

    @property
    def error_bar(self) -> Tuple[float, float]:
        """How far the plotted bar reaches below and above :attr:`mean`, in %: the std over seeds
        each way, or with one seed the Wilson 95 % interval over its episodes, as the table shows."""
        if len(self.rates) == 1:
            lo, hi = wilson(self.successes, self.episodes)
            return self.mean - 100 * lo, 100 * hi - self.mean
        return self.std, self.std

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


@dataclass
class Finished:
    """One finished cell-seed folder's files, read once: its ``config.json`` ({} if absent),
    ``eval.json`` and ``done``."""

    dir: Path
    config: Dict[str, Any]
    eval: Dict[str, Any]
    done: Dict[str, Any]

    @property
    def seed(self) -> int:
        """The training seed, from the folder's name ``seed<k>`` (see ``CellConfig.dir``)."""
        return int(self.dir.name[len("seed") :])


def read_finished(out: Path) -> List[Finished]:
    """Every finished cell-seed folder under ``out``, its files read: the report's one pass over
    them (:func:`collect` and the report's tables take this list)."""
    dirs = sorted(p for p in out.glob("cells/*/seed*") if (p / "done").exists())
    conf = lambda d: io.read_json(d / "config.json") if (d / "config.json").exists() else {}  # noqa: E731
    return [Finished(d, conf(d), io.read_json(d / "eval.json"), io.read_json(d / "done")) for d in dirs]


def finished_of(out: Path, finished: Optional[List[Finished]] = None) -> List[Finished]:
    """``finished`` if the caller has read it (:func:`read_finished`), else ``out``'s, read now."""
    return read_finished(Path(out)) if finished is None else finished


def finished_by_cell(out: Path, finished: Optional[List[Finished]] = None) -> Dict[str, List[Finished]]:
    """:func:`finished_of` grouped by cell name (the folder above ``seed<k>``), seeds in order."""
    by_cell: Dict[str, List[Finished]] = {}
    for f in finished_of(out, finished):
        by_cell.setdefault(f.dir.parent.name, []).append(f)
    return by_cell


def collect(ablation: Ablation, out, finished: Optional[List[Finished]] = None) -> Dict[str, CellResult]:
    """Read every cell folder under ``out`` and aggregate per grid point (all grid points of the
    ablation are returned; the ones without results say 'missing' / 'not run'). ``finished``: the
    finished folders' files, if the caller has read them (:func:`read_finished`)."""
    out = Path(out)
    done = {f.dir: f for f in finished_of(out, finished)}
    results: Dict[str, CellResult] = {}
    for combo in itertools.product(*[a.modifiers for a in ablation.axes]):
        mods = tuple(m.name for m in combo)
        name = CELL_JOIN.join(mods)
        cdir = out / "cells" / name
        rates, eps, succ, tr, ev, cfg, status = [], 0, 0, 0.0, 0.0, None, "missing"
        any_failed = False
        seeds_dirs = sorted(cdir.glob("seed*")) if cdir.exists() else []
        for sd in seeds_dirs:
            f = done.get(sd)
            if cfg is None:  # the first seed folder with a config (a running or failed one too)
                c = f.config if f is not None else io.read_json(sd / "config.json") if (sd / "config.json").exists() else {}
                cfg = CellConfig.from_dict(c["cell"]) if c else None
            if f is not None:
                r = f.eval
                n = int(r.get("num_episodes", 0))
                rates.append(float(r["success_rate"]))
                eps += n
                succ += int(r.get("successes", 0))
                tr += float(r.get("timing", {}).get("train_s", 0.0))
                ev += float(r.get("timing", {}).get("eval_s", 0.0))
            elif (sd / "error.txt").exists():
                any_failed = True
        if cfg is None:
            probe = ablation.probe(combo)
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


def axis_label(ablation: Ablation, axis: str, mod: str, results: Dict[str, CellResult]) -> str:
    m = ablation.axis(axis).get(mod)
    label = m.label
    if axis == ablation.task_axis:
        # the paper's demo count is in the label; add ours when the budget used fewer
        ours = {
            r.cfg.demos
            for r in results.values()
            if r.cfg is not None and r.status != "not run" and r.mods[[a.name for a in ablation.axes].index(axis)] == mod
        }
        paper = {  # a cell that is not run has no paper count of its own (0): it says nothing
            r.cfg.paper_demos
            for r in results.values()
            if r.cfg is not None and r.cfg.paper_demos and r.mods[[a.name for a in ablation.axes].index(axis)] == mod
        }
        if ours and paper and ours != paper:
            label += f" [here {', '.join(str(x) for x in sorted(ours))} demos]"
    return label
