"""Benchmark: ``python -m ablations.run temporal_aug --budget teach`` end to end, from an empty
dataset cache, and the wall time broken into generation / training / evaluation.

    .venv/bin/python benchmarks/bench_ablation_teach.py [--workers 2] [--resume]

Writes ``benchmarks/results/ablation_teach.json``: total wall time, the per-phase sums (seconds
of work summed over worker processes) and the phases' wall spans, every cell's numbers, the
ordering checks, and the machine. The target (issue 6) is <= 30 min on 2 CPU cores with >= 50
evaluation episodes per cell. ``--resume`` continues an interrupted benchmark instead of starting
from scratch (its wall time then covers all invocations).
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

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class BenchConfig:
    """The teach-budget benchmark of the temporal_aug ablation."""

    workers: int = 2
    """Parallel cell processes."""
    backend: str = "pybullet"
    """Simulator backend."""
    work: str = "runs/bench/ablation_teach"
    """Scratch folder (its own dataset cache, so generation is measured)."""
    result: str = "benchmarks/results/ablation_teach.json"
    """Where the measured numbers go."""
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

    work = ROOT / cfg.work
    out, data = work / "out", work / "datasets"
    if work.exists() and not cfg.resume and not cfg.collect_only:
        shutil.rmtree(work)
    work.mkdir(parents=True, exist_ok=True)
    cmd = [
        sys.executable,
        "-m",
        "ablations.run",
        "temporal_aug",
        "--budget",
        "teach",
        "--tasks",
        "can,square",
        "--workers",
        str(cfg.workers),
        "--backend",
        cfg.backend,
        "--out",
        str(out),
        "--datasets",
        str(data),
        "--no-progress",
    ]
    load_before = os.getloadavg()
    t0 = time.time()
    rc = None
    if not cfg.collect_only:
        with open(work / "run.log", "a") as log:
            rc = subprocess.call(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    wall_this = time.time() - t0
    abl = ablations.get("temporal_aug")
    sweep = ab.read_json(out / "sweep.json") if (out / "sweep.json").exists() else {"sessions": []}
    if cfg.collect_only:  # a run in progress has not written its session yet: time it from the log
        marks = [ab.read_json(p) for p in data.glob("*.done.json")]
        started = min((_ts(m["finished"]) - m["gen_s"] for m in marks), default=time.time())
        sweep["sessions"].append(
            {
                "started": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(started)),
                "wall_s": time.time() - started,
                "in_progress_or_killed": True,
            }
        )
    results = ab.collect(abl, out)
    gens = [ab.read_json(p) for p in data.glob("*.done.json")]
    cells = []
    for p in sorted(out.glob("cells/*/seed*/eval.json")):
        e = ab.read_json(p)
        cells.append(
            {
                "cell": p.parent.parent.name,
                "seed": int(p.parent.name[4:]),
                "success_rate": e["success_rate"],
                "episodes": e["num_episodes"],
                "train_s": e["timing"]["train_s"],
                "eval_s": e["timing"]["eval_s"],
                "finished": ab.read_json(p.parent / "done")["finished"],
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
            n: {"mean": r.mean, "std": r.std, "seeds": len(r.rates), "episodes": r.episodes, "paper": r.paper}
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
    dest = ROOT / cfg.result
    ab.write_json_atomic(dest, res)
    print(json.dumps({k: res[k] for k in ("rc", "wall_s", "meets_target", "work_s", "generation_wall_span_s")}, indent=2))
    print(f"report: {out / 'report.md'}; numbers: {dest}")
    return res


if __name__ == "__main__":
    main(tyro.cli(BenchConfig))
