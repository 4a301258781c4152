"""Keep an ablation run's results in the repository: copy its report (``report.md``, the CSVs, the
plots) from ``runs/ablations/<name>/<budget>/`` to ``benchmarks/results/<name>_<budget>/`` and
write ``cells.json`` there, one record per finished cell and seed, with the parts of its
``eval.json`` the docs quote (successes, failure reasons, steps per mode, time to success,
training steps and time per phase, whether the model was shared) and its perturbation.

    .venv/bin/python scripts/save_ablation_results.py hybrid teach
    .venv/bin/python scripts/save_ablation_results.py ood teach --src runs/ablations/ood/teach
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import tyro

from sphinx_lab import io

KEEP = ("successes", "num_episodes", "success_rate", "reasons", "mode_steps", "mean_steps", "mean_steps_success")
KEEP += ("perturb", "speed", "backend", "timing", "train_shared_from")


@dataclass
class SaveConfig:
    """Which ablation run to keep."""

    name: tyro.conf.Positional[str]
    """The ablation (its report folder is runs/ablations/<name>/<budget>)."""
    budget: tyro.conf.Positional[str] = "teach"
    """The budget it ran with."""
    src: Optional[str] = None
    """The run's --out folder (default runs/ablations/<name>/<budget>)."""
    dst: str = "benchmarks/results"
    """Where the results folder <name>_<budget>/ goes."""


def main(cfg: SaveConfig) -> Path:
    src = Path(cfg.src or f"runs/ablations/{cfg.name}/{cfg.budget}")
    dst = Path(cfg.dst) / f"{cfg.name}_{cfg.budget}"
    if not (src / "report.md").exists():
        raise SystemExit(f"error: {src} has no report.md; run `python -m ablations.run {cfg.name} --budget {cfg.budget}` first")
    dst.mkdir(parents=True, exist_ok=True)
    for p in sorted(src.glob("*")):
        if p.suffix in (".md", ".csv", ".png") and p.is_file():
            with io.atomic_path(str(dst / p.name)) as tmp:
                shutil.copyfile(p, tmp)
    cells = {}
    for d in sorted(src.glob("cells/*/seed*")):
        if not (d / "done").exists():
            continue
        e = io.read_json(d / "eval.json")
        rec = {k: e[k] for k in KEEP if k in e}
        tr = e.get("train_result", {})
        rec["train"] = {k: tr[k] for k in ("steps", "phase_s", "wall_s", "policy") if k in tr}
        cells[f"{d.parent.name}/{d.name}"] = rec
    io.write_json(dst / "cells.json", {"source": str(src), "cells": cells})
    print(f"kept {len(cells)} finished cell-seed(s) of {src} in {dst}")
    return dst


if __name__ == "__main__":
    main(tyro.cli(SaveConfig))
