"""Benchmark: where does success saturate against training length? A learning curve per method.

    .venv/bin/python benchmarks/bench_learning_curve.py --task square --demos 50 --steps 3000 \\
        --snapshots 500 1000 2000 3000 --episodes 30
    .venv/bin/python benchmarks/bench_learning_curve.py --task square --methods dp --steps 9000 \\
        --snapshots 3000 6000 9000 --episodes 50 --result benchmarks/results/learning_curve_square_dp.json

Generates the dataset (scripted demos, PyBullet; with the external cameras' images when a method
is DP, which trains on them), then trains each method once with its `teach` preset (the waypoint
policy's for ``sphinx`` / ``vanilla`` / ``vanilla_auxsp``, the baseline's for ``dp`` / ``dp3``)
for ``--steps`` optimizer steps (one cosine schedule over the whole run), in parallel processes of
one torch thread each. The run is cut into slices at the snapshot steps (a resumed
run is bit-identical to an uninterrupted one), and the EMA checkpoint of each slice is evaluated
in closed loop on the same evaluation seeds. Writes ``benchmarks/results/learning_curve_<task>.json``:
per method and snapshot, the step, the epoch, the successes and the Wilson interval, the time.
The budgets of ``sphinx_lab/ablation/grid.py`` are sized from these curves (docs/ablations.md).

A snapshot before the end is a model mid-schedule (its learning rate has not decayed to 0), so the
curve is a lower bound on what a run of that length alone would reach.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import List

import tyro

from sphinx_lab import io
from sphinx_lab.stats import wilson

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class CurveConfig:
    """A learning curve of the waypoint methods on one task."""

    task: str = "square"
    """Task (its scripted demonstrator makes the data)."""
    demos: int = 50
    """Demonstrations (the paper: Can 20, Square 50)."""
    methods: List[str] = field(default_factory=lambda: ["sphinx", "vanilla"])
    """Methods to train (one process each): waypoint methods (``sphinx``, ``vanilla``,
    ``vanilla_auxsp``) or dense baselines (``dp``, ``dp3``)."""
    alpha: float = 0.2
    """Temporal augmentation alpha."""
    steps: int = 3000
    """Optimizer steps of the whole run (the cosine schedule's length)."""
    snapshots: List[int] = field(default_factory=lambda: [500, 1000, 2000, 3000])
    """Steps at which the EMA model is evaluated."""
    episodes: int = 30
    """Evaluation episodes per snapshot."""
    backend: str = "pybullet"
    """Simulator backend for generation and evaluation."""
    seed: int = 0
    """Training seed."""
    work: str = "runs/bench/learning_curve"
    """Scratch folder (dataset, runs, evaluations)."""
    result: str = ""
    """Output file (default benchmarks/results/learning_curve_<task>.json)."""


def _needs_external_rgb(method: str) -> bool:
    """Whether ``method``'s teach preset reads the external cameras' images (DP; the waypoint
    methods and DP3 read the stored cloud and the wrist image)."""
    from sphinx_lab import train_baselines
    from sphinx_lab.policies.baseline_common import WRIST

    if method not in train_baselines.BASELINES:
        return False
    return any(c != WRIST for c in getattr(train_baselines.preset(method, "teach").policy, "cameras", ()))


def _train_slice(cfg: CurveConfig, method: str, data: str, out: str, stop_after: int) -> dict:
    """Train ``method`` on ``data`` into ``out`` (resuming) for ``stop_after`` more steps of the
    ``cfg.steps`` schedule; returns the trainer's summary."""
    from sphinx_lab import train, train_baselines

    run = dict(dataset=data, out=out, seed=cfg.seed, progress=False, threads=1, stop_after=stop_after)
    if method in train_baselines.BASELINES:  # DP / DP3: their own presets, no temporal augmentation
        tcfg = train_baselines.preset(method, "teach", **run, **{"optim.steps": cfg.steps})
        return train_baselines.run_baseline(method, tcfg)
    tcfg = train.preset("teach", **run, **{"policy.method": method, "data.alpha": cfg.alpha, "optim.steps": cfg.steps})
    return train.run(tcfg)


def _train_and_eval(cfg: CurveConfig, method: str, data: str, out: str) -> dict:
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)
    from sphinx_lab import evaluate

    points = []
    done = 0
    train_s = 0.0  # training time alone, summed over the slices (the evaluations excluded)
    t0 = time.time()
    for snap in sorted(cfg.snapshots):
        t_slice = time.time()
        res = _train_slice(cfg, method, data, os.path.join(out, "train"), snap - done)
        train_s += time.time() - t_slice
        done = res["steps"]
        snap_dir = os.path.join(out, f"step{done}")
        os.makedirs(snap_dir, exist_ok=True)
        shutil.copy(os.path.join(out, "train", "ckpt.pt"), os.path.join(snap_dir, "ckpt.pt"))
        t_train = time.time() - t0
        t_eval = time.time()
        ev = evaluate.run(
            evaluate.EvalConfig(
                ckpt=snap_dir,
                episodes=cfg.episodes,
                backend=cfg.backend,
                task=cfg.task,
                out=os.path.join(snap_dir, "eval"),
                progress=False,
                threads=1,
                max_decisions=15,
            )
        )
        k, n = int(ev["successes"]), int(ev["episodes"])
        lo, hi = wilson(k, n)
        points.append(
            {
                "step": done,
                "epoch": done / res["steps_per_epoch"],
                "successes": k,
                "episodes": n,
                "success_rate": k / n,
                "wilson_95": [lo, hi],
                "train_s_so_far": t_train,  # wall time since the start: earlier evaluations included
                "train_s": train_s,  # training alone, up to this snapshot
                "eval_s": time.time() - t_eval,  # this snapshot's evaluation
                "final_loss": res["final"].get("loss"),
                "reasons": ev.get("reasons"),  # how each episode ended: success, terminate, decision_cap, step_cap
            }
        )
        print(f"[curve] {method} step {done} ({done / res['steps_per_epoch']:.0f} epochs): {k}/{n}", flush=True)
    return {"method": method, "steps_per_epoch": res["steps_per_epoch"], "points": points, "wall_s": time.time() - t0}


def main(cfg: CurveConfig) -> dict:
    from sphinx_lab import generate

    work = ROOT / cfg.work / cfg.task
    work.mkdir(parents=True, exist_ok=True)
    rgb = any(_needs_external_rgb(m) for m in cfg.methods)
    data = str(work / f"{cfg.task}_{cfg.demos}{'_rgb' if rgb else ''}.h5")
    t0 = time.time()
    gen = generate.run(
        generate.GenerateConfig(
            task=cfg.task,
            backend=cfg.backend,
            episodes=cfg.demos,
            seed=0,
            out=data,
            workers=2,
            progress=False,
            store_external_rgb=rgb,
        )
    )
    gen_s = time.time() - t0
    ctx = mp.get_context("spawn")
    with ctx.Pool(len(cfg.methods)) as pool:
        jobs = [pool.apply_async(_train_and_eval, (cfg, m, data, str(work / m))) for m in cfg.methods]
        curves = [j.get() for j in jobs]
    res = {
        "task": cfg.task,
        "demos": cfg.demos,
        "alpha": cfg.alpha,
        "preset": "teach",
        "schedule_steps": cfg.steps,
        "backend": cfg.backend,
        "eval_episodes": cfg.episodes,
        "generation": {"wall_s": gen_s, "summary": gen},
        "curves": curves,
        "wall_s": time.time() - t0,
        "argv": sys.argv,
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "load_average_1_5_15_after": os.getloadavg(),
    }
    dest = ROOT / (cfg.result or f"benchmarks/results/learning_curve_{cfg.task}.json")
    io.write_json(dest, res)
    print(f"wrote {dest}")
    return res


if __name__ == "__main__":
    main(tyro.cli(CurveConfig))
