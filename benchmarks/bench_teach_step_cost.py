"""What one optimizer step of the ``teach`` waypoint model costs inside a real sweep, from the kept
cells (no training here): the cost model's ``TEACH_STEP_S`` (``sphinx_lab/ablation/grid.py``).

    .venv/bin/python benchmarks/bench_teach_step_cost.py [--results benchmarks/results]

Every kept sweep folder ``<results>/*teach*/cells.json`` holds, per finished cell and seed, its
training seconds (``timing.train_s``: the whole training, dataset loading included) and its steps
(``train.steps``). Seconds per step is their ratio, for each waypoint cell that trained its own model
(a shared or restored model's cell trained nothing). The cells ran two workers side by side on
2 cores, one torch thread each. Written to ``benchmarks/results/teach_step_cost.json``: the median
and quartiles over all of them, the same per folder, and the count.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Dict, List

import numpy as np

from sphinx_lab import io

ROOT = Path(__file__).resolve().parents[1]


def step_seconds(cells: Dict[str, dict]) -> List[float]:
    """Seconds per optimizer step of each waypoint cell in a kept ``cells.json`` that trained its model."""
    out = []
    for rec in cells.values():
        steps = (rec.get("train") or {}).get("steps")
        train_s = (rec.get("timing") or {}).get("train_s")
        if (rec.get("cell") or {}).get("policy") == "waypoint" and not rec.get("train_shared_from") and steps and train_s:
            out.append(float(train_s) / int(steps))
    return out


def summary(values: List[float]) -> Dict[str, float]:
    q1, med, q3 = np.percentile(values, [25, 50, 75])
    return {"cells": len(values), "median_s": round(float(med), 3), "q1_s": round(float(q1), 3), "q3_s": round(float(q3), 3)}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", default=str(ROOT / "benchmarks" / "results"), help="the kept results folder")
    ap.add_argument("--out", default=None, help="the results file (default <results>/teach_step_cost.json)")
    a = ap.parse_args(argv)
    results = Path(a.results)
    per_folder, every = {}, []
    for f in sorted(results.glob("*teach*/cells.json")):
        v = step_seconds(io.read_json(f)["cells"])
        if v:
            per_folder[f.parent.name] = summary(v)
            every += v
    if not every:
        raise SystemExit(f"error: no kept teach cells with training times under {results}; keep a sweep first")
    where = results.resolve()
    where = where.relative_to(ROOT) if where.is_relative_to(ROOT) else where
    res = {"all": summary(every), "folders": per_folder, "source": f"{where}/*teach*/cells.json"}
    out = Path(a.out) if a.out else results / "teach_step_cost.json"
    io.write_json(out, res)
    print(f"{res['all']['cells']} cells: median {res['all']['median_s']} s per step -> {out}")


if __name__ == "__main__":
    main()
