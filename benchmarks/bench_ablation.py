"""Benchmark: ``python -m ablations.run <ablation> --budget <budget>`` end to end, from an empty
dataset cache, and the wall time broken into generation / training / evaluation.

    .venv/bin/python benchmarks/bench_ablation.py --budget teach [--workers 2] [--resume]
    .venv/bin/python benchmarks/bench_ablation.py --budget demo --tasks can     # what `make demo` runs

Writes ``benchmarks/results/ablation_<ablation>_<budget>.json``: total wall time, the per-phase sums (seconds
of work summed over worker processes) and the phases' wall spans, every cell's numbers, the
ordering checks, and the machine; and copies the report (``report.md``, ``summary.csv``,
``results.csv``, plots) to ``benchmarks/results/<ablation>_<budget>/``. ``--resume`` continues an
interrupted benchmark instead of starting from scratch (its wall time then covers all invocations).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import tyro

from sphinx_lab import io
from sphinx_lab.ablation.sweep import read_sweep

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class BenchConfig:
    """An ablation run at one budget, measured."""

    ablation: str = "temporal_aug"
    """The ablation to run."""
    budget: str = "teach"
    """Its budget (smoke, demo, teach, teach_steps, paper)."""
    tasks: str = "can,square"
    """Comma-separated tasks (--tasks of ablations.run)."""
    workers: int = 2
    """Parallel cell processes."""
    backend: str = "pybullet"
    """Simulator backend."""
    work: str = ""
    """Scratch folder (its own dataset cache, so generation is measured; default runs/bench/<ablation>_<budget>)."""
    result: str = ""
    """Where the measured numbers go (default benchmarks/results/ablation_<ablation>_<budget>.json)."""
    resume: bool = False
    """Continue an interrupted run instead of starting from an empty folder."""
    target_s: float = 1800.0
    """The issue's target wall time (seconds)."""
    collect_only: bool = False
    """Run nothing: record what the (possibly still running or interrupted) benchmark has so far."""


def _ts(s: str) -> float:
    return datetime.strptime(s, "%Y-%m-%dT%H:%M:%S%z").timestamp()


def main(cfg: BenchConfig) -> dict:
    sys.path.insert(0, str(ROOT))
    import ablations
    from sphinx_lab import ablation as ab
    from sphinx_lab.ablation.kept import keep

    work = ROOT / (cfg.work or f"runs/bench/{cfg.ablation}_{cfg.budget}")
    out, data = work / "out", work / "datasets"
    if work.exists() and not cfg.resume and not cfg.collect_only:
        shutil.rmtree(work)
    work.mkdir(parents=True, exist_ok=True)
    cmd = [
        sys.executable,
        "-m",
        "ablations.run",
        cfg.ablation,
        "--budget",
        cfg.budget,
        "--tasks",
        cfg.tasks,
        "--workers",
        str(cfg.workers),
        "--backend",
        cfg.backend,
        "--out",
        str(io.path_inside(out, ROOT) or out),  # it runs in ROOT: the report names a path of any clone
        "--datasets",
        str(io.path_inside(data, ROOT) or data),
        "--no-progress",
    ]
    load_before = os.getloadavg()
    t0 = time.time()
    rc = None
    if not cfg.collect_only:
        with open(work / "run.log", "a") as log:
            rc = subprocess.call(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    wall_this = time.time() - t0
    abl = ablations.get(cfg.ablation)
    sweep = read_sweep(out)
    if cfg.collect_only:  # a run in progress has not written its session yet: time it from the log
        marks = [io.read_json(p) for p in data.glob("*.done.json")]
        started = min((_ts(m["finished"]) - m["gen_s"] for m in marks), default=time.time())
        sweep["sessions"].append(
            {
                "started": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(started)),
                "wall_s": time.time() - started,
                "in_progress_or_killed": True,
            }
        )
    results = ab.collect(abl, out)
    gens = [io.read_json(p) for p in data.glob("*.done.json")]
    cells = []
    for p in sorted(out.glob("cells/*/seed*/eval.json")):
        e = io.read_json(p)
        cells.append(
            {
                "cell": p.parent.parent.name,
                "seed": int(p.parent.name[4:]),
                "success_rate": e["success_rate"],
                "episodes": e["num_episodes"],
                "train_s": e["timing"]["train_s"],
                "eval_s": e["timing"]["eval_s"],
                "finished": io.read_json(p.parent / "done")["finished"],
                "train_steps": e.get("train_result", {}).get("steps"),
            }
        )
    sessions = sweep["sessions"]
    start = _ts(sessions[0]["started"])
    gen_end = max((_ts(g["finished"]) for g in gens), default=start)
    res = {
        "command": " ".join(cmd[1:]),
        "rc": rc,
        "complete": all(r.status == "done" for r in results.values()),
        "cells_done": sum(r.status == "done" for r in results.values()),
        "wall_s": sum(s["wall_s"] for s in sessions),
        "wall_s_this_invocation": wall_this,
        "target_s": cfg.target_s,
        "meets_target": (
            all(r.status == "done" for r in results.values()) and sum(s["wall_s"] for s in sessions) <= cfg.target_s
        ),
        "work_s": {
            "generation": sum(g["gen_s"] for g in gens),
            "training": sum(c["train_s"] for c in cells),
            "evaluation": sum(c["eval_s"] for c in cells),
        },
        "generation_wall_span_s": gen_end - start,
        "datasets": [{"path": Path(g["path"]).name, "demos": g["request"]["demos"], "gen_s": g["gen_s"]} for g in gens],
        "workers": cfg.workers,
        "budget": sweep.get("budget"),
        "table": {
            n: {
                "mean": r.mean if r.rates else None,
                "std": r.std if r.rates else None,
                "seeds": len(r.rates),
                "episodes": r.episodes,
                "paper": r.paper,
            }
            for n, r in results.items()
        },
        "checks": ab.check_results(abl, results),
        "cells": cells,
        "machine": ab.machine_info(),
        "load_average_1_5_15_before": load_before,
        "load_average_1_5_15_after": os.getloadavg(),
        "note": "the 2 cores are shared with other sessions' jobs; a load average above 2 means contention",
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    dest = ROOT / (cfg.result or f"benchmarks/results/ablation_{cfg.ablation}_{cfg.budget}.json")
    io.write_json(dest, res)
    if (out / "report.md").exists():  # the report, its CSVs and plots, and cells.json (restorable)
        keep(abl, out, ROOT / "benchmarks" / "results" / f"{cfg.ablation}_{cfg.budget}", root=ROOT)
    print(json.dumps({k: res[k] for k in ("rc", "wall_s", "meets_target", "work_s", "generation_wall_span_s")}, indent=2))
    print(f"report: {out / 'report.md'}; numbers: {dest}")
    return res


if __name__ == "__main__":
    main(tyro.cli(BenchConfig))
