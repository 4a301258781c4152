"""Keep an ablation run's results in the repository: render its report (``report.md``, the CSVs, the
plots) from the cells of ``runs/ablations/<name>/<budget>/`` into ``benchmarks/results/<name>_<budget>/``,
with a closing command that rebuilds it from the kept cells, and write ``cells.json`` there, one
record per finished cell and seed, with the parts of its
``eval.json`` the docs quote (successes, failure reasons, steps per mode, time to success,
training steps and time per phase, whether the model was shared), its perturbation and its
cell config (:mod:`sphinx_lab.ablation.kept`). ``ablations.run --restore-from`` reads it back.

    .venv/bin/python scripts/save_ablation_results.py hybrid teach
    .venv/bin/python scripts/save_ablation_results.py ood teach --src runs/ablations/ood/teach
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import tyro

from sphinx_lab.ablation.kept import keep
from sphinx_lab.errors import SphinxLabError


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


ROOT = Path(__file__).resolve().parents[1]


def main(cfg: SaveConfig) -> Path:
    sys.path.insert(0, str(ROOT))  # the ablations package lives at the repository root, beside scripts/
    import ablations

    src = Path(cfg.src or f"runs/ablations/{cfg.name}/{cfg.budget}")
    dst = Path(cfg.dst) / f"{cfg.name}_{cfg.budget}"
    try:
        n = keep(ablations.get(cfg.name), src, dst, root=Path.cwd())
    except SphinxLabError as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    print(f"kept {n} finished cell-seed(s) of {src} in {dst}")
    return dst


if __name__ == "__main__":
    main(tyro.cli(SaveConfig))
