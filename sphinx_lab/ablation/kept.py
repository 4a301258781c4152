"""Kept results: an ablation run's measurements saved in the repository, and read back into a sweep.

A sweep's folder (``runs/ablations/<name>/<budget>``) holds trained models and is not committed.
:func:`keep` writes what the docs quote into ``benchmarks/results/<name>_<budget>/``: the report,
its CSVs and plots (rendered from the sweep's cells), and ``cells.json`` (one record per finished
cell and seed: its cell config, successes, failure reasons, steps, time to success, training
steps, time and final losses, its perturbation), and the budget and machine of the run that
measured them.

:func:`restore` is the way back. It writes each kept record into a sweep folder as a finished
cell (``config.json``, ``eval.json``, ``done``), so a later sweep can add the cells that are
missing, e.g. Diffusion Policy's columns beside SPHINX's kept ones, and its report and its
ordering checks cover both. A record is restored only into the cell that today's grid builds for
it, and only when the record agrees with that cell (its whole config where the record kept it;
otherwise its policy, evaluation backend, speed and perturbation), so a kept number never lands
in a cell that would now measure something else.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any, Dict, List

from sphinx_lab import io
from sphinx_lab.ablation.cell import CellConfig
from sphinx_lab.ablation.grid import Ablation, AblationError, Budget
from sphinx_lab.ablation.report import write_report
from sphinx_lab.ablation.sweep import make_plan, measured_machines, read_sweep
from sphinx_lab.config import config_diff

KEEP = ("successes", "num_episodes", "success_rate", "reasons", "mode_steps", "mean_steps", "mean_steps_success")
KEEP += ("perturb", "speed", "backend", "timing", "train_shared_from", "reused_episodes")
"""The ``eval.json`` fields a kept record holds (per-episode lists and large blobs stay behind)."""
TRAIN_KEEP = ("steps", "phase_s", "wall_s", "policy", "final", "data_digest", "threads", "torch")
"""The training-result fields it holds: length, time, final losses, and what reproducing the model
needs besides its config (the data's content digest, torch's thread count and version)."""


PATHS = ("train_shared_from", "restored_from")
"""The kept fields that name a folder (and the keys of ``reused_episodes``): written relative to
``keep``'s ``root`` when inside it."""


def keep(ablation: Ablation, src, dst, root=None) -> int:
    """Write the report of ``ablation``'s sweep folder ``src`` (``report.md``, the CSVs, the plots)
    into ``dst``, and ``dst/cells.json``.

    The kept report is rendered from ``src``'s cells, as ``--report-only`` would, except for its
    closing sentence: the sweep folder holds trained models and is not in the repository, so it
    names the command that restores the kept cells instead (:func:`kept_rebuild_sentence`).
    ``root`` (the script passes its working directory, the repository): paths inside it are kept
    relative to it, so the files name the same folders in any clone; other paths (scratch folders)
    are kept as they are. Returns the number of finished cell-seeds kept."""
    src, dst = Path(src), Path(dst)

    def portable(path: str) -> str:
        inside = io.path_inside(path, root) if root is not None else None
        return str(inside) if inside is not None else str(path)

    if not (src / "cells").is_dir():
        raise AblationError(f"{src} has no cell results; run `python -m ablations.run {ablation.name}` into it first")
    sweep = read_sweep(src)
    old = dst / "cells.json"
    before = io.read_json(old) if old.exists() else {}
    budget = sweep.get("budget", {}).get("name") or before.get("budget")
    rebuild = kept_rebuild_sentence(ablation.name, budget, portable(str(dst))) if budget else None
    write_report(ablation, src, root=root, dest=dst, rebuild=rebuild)
    cells: Dict[str, Any] = {}
    for d in sorted(src.glob("cells/*/seed*")):
        if not (d / "done").exists():
            continue
        e = io.read_json(d / "eval.json")
        rec = {k: e[k] for k in KEEP if k in e}
        tr = e.get("train_result", {})
        rec["train"] = {k: tr[k] for k in TRAIN_KEEP if k in tr}
        rec["cell"] = io.read_json(d / "config.json")["cell"]
        for k in ("restored_from", "restored_cell"):
            if e.get(k):
                rec[k] = e[k]
        cells[f"{d.parent.name}/{d.name}"] = rec
    for k, v in before.get("cells", {}).items():  # records kept earlier whose cell folders are gone stay kept
        cells.setdefault(k, v)
    # what measured them, for a report rebuilt from these records alone: the one machine src names;
    # none when it names several, or one beside restored cells that name none (a single machine
    # would be claimed for cells it did not measure); what was kept before when src names none
    machines, unnamed = measured_machines(sweep)
    if len(machines) == 1 and not unnamed:
        machine = machines[0]
    else:
        machine = None if machines else before.get("machine")
    for rec in cells.values():
        rec.update({k: portable(rec[k]) for k in PATHS if rec.get(k)})
        if rec.get("reused_episodes"):  # {the evaluation folder the episodes were copied from: count}
            rec["reused_episodes"] = {portable(k): n for k, n in rec["reused_episodes"].items()}
    head = {"source": portable(str(src)), "budget": budget, "machine": machine}
    io.write_json(old, {**{k: v for k, v in head.items() if v is not None}, "cells": dict(sorted(cells.items()))})
    return len(cells)


def kept_rebuild_sentence(name: str, budget: str, kept_dir: str) -> str:
    """A kept report's closing sentence: ``--restore-from kept_dir`` works in any clone (into a
    scratch folder of its own, ``runs/kept/<name>_<budget>``, so no sweep folder is touched)."""
    return (
        f"Rebuild this report's tables from the kept cells with `python -m ablations.run {name} --budget {budget} "
        f"--restore-from {kept_dir} --report-only --out runs/kept/{name}_{budget}`."
    )


def _as_json(cfg: CellConfig) -> Dict[str, Any]:
    return json.loads(io.dumps(cfg.to_dict()))  # tuples as JSON lists, as a kept record has them


def _disagreement(rec: Dict[str, Any], cfg: CellConfig, default: Dict[str, Any]) -> str:
    """Why kept record ``rec`` does not describe today's cell ``cfg`` ('' when it does);
    ``default`` is the default cell config as JSON (fields a record lacks are compared with it)."""
    if "cell" in rec:
        diff = config_diff(_inert_floor(rec, cfg), _as_json(cfg), default)
        return f"its config differs at `{diff[0]}`" if diff else ""
    checks = [
        ("perturb", rec.get("perturb"), cfg.eval.perturb.describe()),
        ("speed", rec.get("speed"), float(cfg.eval.speed)),
        ("backend", rec.get("backend"), cfg.eval_backend or cfg.backend),
        ("policy", rec.get("train", {}).get("policy"), cfg.policy),
    ]
    for name, then, now in checks:
        if then is not None and then != now:
            return f"its {name} was {then!r}, today's cell has {now!r}"
    return ""


def _inert_floor(rec: Dict[str, Any], cfg: CellConfig) -> Dict[str, Any]:
    """``rec``'s cell config, with today's step floor (``train.optim.min_steps``) filled in when the
    record was kept without one and either trained at least that many steps or was steps-defined:
    the floor would not have changed its run (``max(epochs x steps per epoch, floor)`` is its own
    length; a steps-defined run ignores the floor)."""
    floor = cfg.train.optim.min_steps
    then = rec["cell"]
    optim = then.get("train", {}).get("optim", {})
    ran = rec.get("train", {}).get("steps")
    ran = ran.get("waypoint") if isinstance(ran, dict) else ran
    if floor is None or optim.get("min_steps") is not None:
        return then
    inert = optim.get("steps") is not None or (isinstance(ran, int) and ran >= floor)
    if not inert:
        return then
    return {**then, "train": {**then["train"], "optim": {**optim, "min_steps": floor}}}


def restore(kept_dir, ablation: Ablation, budget: Budget, out, datasets_dir, base=None, by: str = "name") -> List[str]:
    """Write the records of ``kept_dir/cells.json`` into the sweep folder ``out`` as finished cells.

    ``by="name"``: each record goes into the cell that today's grid of ``ablation`` at ``budget``
    builds for its key (every task, as many seeds as the records have), and nothing is written
    unless every record matches its cell. ``by="config"``: each record goes into every cell of
    today's grid, with its seed, whose whole config it agrees with, whatever either cell is named;
    e.g. ``temporal_aug``'s SPHINX cells are ``alpha_sweep``'s alpha = 0 and 0.2 cells. Records
    that measure no cell of the grid are left out (an error when that is all of them). A cell
    already finished in ``out`` is left alone. Returns the restored keys (today's names)."""
    if by not in ("name", "config"):
        raise AblationError(f"restore by 'name' or 'config', not {by!r}")
    f = Path(kept_dir) / "cells.json"
    if not f.exists():
        raise AblationError(f"{kept_dir} has no cells.json; keep a run first (scripts/save_ablation_results.py)")
    kept = io.read_json(f)
    records = kept.get("cells", {})
    seeds = max([budget.seeds] + [int(k.rsplit("/seed", 1)[1]) + 1 for k in records])
    plan = make_plan(ablation, dataclasses.replace(budget, max_tasks=None), out, datasets_dir, seeds=seeds, base=base)
    default = _as_json(CellConfig())
    targets = _by_name(f, kept, records, plan, default) if by == "name" else _by_config(f, records, plan, default)
    restored: List[str] = []
    with io.file_lock(plan.out / ".sweep.lock", f"output folder {plan.out}"):  # not into a running sweep
        for cell, (key, rec) in targets:
            d = cell.dir(plan.out)
            d.mkdir(parents=True, exist_ok=True)
            with io.file_lock(d / ".lock", f"cell {d}"):
                if (d / "done").exists():
                    continue
                ev = {k: v for k, v in rec.items() if k not in ("train", "cell")}
                ev["train_result"] = dict(rec.get("train", {}))
                ev["restored_from"] = str(f)
                if key != cell.key:  # measured under another ablation's name for the same config
                    ev["restored_cell"] = key
                io.write_json(d / "config.json", {"cell": cell.cfg.to_dict(), "dataset": plan.cell_dataset.get(cell.key, "")})
                io.write_json(d / "eval.json", ev)
                io.write_json(d / "done", {"restored_from": str(f), "restored": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
                restored.append(cell.key)
        _record_restore(plan.out / "sweep.json", plan, str(f), kept)
    return restored


def _by_name(f: Path, kept, records, plan, default) -> List[tuple]:
    """(today's cell, (kept key, record)) for every record, each into its own key's cell; an
    error before anything is written when a record names no cell or no longer matches it."""
    cells = {c.key: c for c in plan.cells}
    for key, rec in sorted(records.items()):  # check every record before writing any
        cell = cells.get(key)
        if cell is None or not cell.cfg.runnable:
            raise AblationError(
                f"{f}: cell {key} is not in ablation '{plan.ablation.name}' at budget '{plan.budget.name}' "
                f"today; restore it into the sweep it came from ({kept.get('source', '?')}), or with "
                "--restore-by config into the cells whose config it measures"
            )
        why = _disagreement(rec, cell.cfg, default)
        if why:
            raise AblationError(f"{f}: cell {key} no longer measures what was kept ({why}); re-run it instead")
    return [(cells[k], (k, r)) for k, r in sorted(records.items())]


def _by_config(f: Path, records, plan, default) -> List[tuple]:
    """(today's cell, (kept key, record)) for every runnable cell that a kept record with the same
    seed agrees with on its whole config; the first such record (by key) wins a cell. Records kept
    without their config cannot be matched and are left out."""
    pairs, taken = [], set()
    for key, rec in sorted(records.items()):
        if "cell" not in rec:
            continue
        seed = key.rsplit("/seed", 1)[1]
        for cell in plan.cells:
            if cell.key in taken or not cell.cfg.runnable or cell.key.rsplit("/seed", 1)[1] != seed:
                continue
            if not _disagreement(rec, cell.cfg, default):
                pairs.append((cell, (key, rec)))
                taken.add(cell.key)
    if not pairs:
        raise AblationError(
            f"{f}: none of its {len(records)} record(s) measures a cell of ablation '{plan.ablation.name}' at "
            f"budget '{plan.budget.name}' (no config agrees); run the ablation instead"
        )
    return pairs


def _record_restore(path: Path, plan, source: str, kept: Dict[str, Any]) -> None:
    """Note in the sweep's ``sweep.json`` which kept file was restored, with the machine that
    measured it, and the budget when no invocation has named one yet, so that a report rebuilt
    from restored cells alone names its budget and never today's machine as theirs."""
    data = io.read_json(path) if path.exists() else {"ablation": plan.ablation.name, "sessions": []}
    data.setdefault("budget", dataclasses.asdict(plan.budget))
    entry = {"from": source, "budget": kept.get("budget"), "machine": kept.get("machine")}
    data["restored"] = [r for r in data.get("restored", []) if r.get("from") != source] + [entry]
    io.write_json(path, data)
