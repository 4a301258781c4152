"""Training speed of the baselines (DP, DP3, HYDRA): the shared trainer against a bare loop.

For each baseline's ``teach`` preset (or ``--preset``) it measures, on ``--threads`` torch threads
(default 1):

* ``bare``: forward + loss + backward + AdamW step of the same model on a few pre-made batches
  (the model's own cost);
* ``trainer``: the baseline's registered ``train`` (:func:`sphinx_lab.trainer.fit`: per-sample
  random shift and chunk gathering, collation, lr schedule, grad clipping, EMA update, logging),
  from its own per-step log timer, warm-up steps excluded;

and reports ``overhead = trainer s/step / bare s/step`` (goal: <= 1.3) from the median step time,
plus the preset's training time per task extrapolated as ``trainer s/step x the preset's steps``
(dataset loading excluded). Bare and trainer runs are interleaved (``--repeats``) because the CPU
may be shared; the load average before and after is recorded.

    .venv/bin/python benchmarks/bench_baselines.py                     # synthetic data with external images
    .venv/bin/python benchmarks/bench_baselines.py --only dp3 --steps 20

The synthetic dataset: 8 episodes of two 20-step waypoint segments and 40 dense steps, 96 px wrist
and 192 px external images (the tasks' camera size), 2048-point clouds. Results go to
``benchmarks/results/baselines_speed.json`` (atomically).
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np
import torch
import tyro

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _timing import bare_adamw_steps, host_block, sample_batches, trainer_steps  # noqa: E402

from sphinx_lab import io, registry
from sphinx_lab import train_baselines as tb
from sphinx_lab.config import to_dict
from sphinx_lab.data.baseline_datasets import write_synthetic_multiview_dataset
from sphinx_lab.data.dense_dataset import collate
from sphinx_lab.policies.dense import count_parameters


@dataclass
class BenchConfig:
    """Baseline training-speed benchmark."""

    data: Optional[str] = None
    """Hybrid dataset with external-camera images (None: a synthetic one, written to a temp dir)."""
    preset: str = "teach"
    """The training preset to time (of every baseline)."""
    only: Tuple[str, ...] = ("dp", "dp3", "hydra")
    """The baselines to time."""
    steps: int = 12
    """Timed steps per measurement."""
    warmup: int = 2
    """Untimed steps before each measurement."""
    repeats: int = 2
    """Interleaved bare/trainer measurement pairs (the median step is reported)."""
    threads: int = 1
    """torch threads."""
    out: str = "benchmarks/results/baselines_speed.json"
    """Result file."""


def bare_loop(name: str, cfg, stats: dict, batches: list, steps: int, warmup: int) -> list:
    """Seconds of each step of forward + loss + backward + AdamW on pre-made batches (warm-up excluded)."""
    torch.manual_seed(0)
    return bare_adamw_steps(tb.BASELINES[name].make_model(cfg.policy, stats), cfg.optim, batches, steps, warmup)


def trainer_loop(name: str, cfg, steps: int, warmup: int) -> list:
    """Seconds of each step of the registered ``train`` (its own log timer), warm-up excluded."""
    return trainer_steps(registry.get_policy(name).train, cfg, steps, warmup)


def bench_one(name: str, cfg: BenchConfig, data: str) -> dict:
    tcfg = tb.preset(name, cfg.preset, dataset=data, threads=cfg.threads, progress=False)
    t = time.perf_counter()
    ds = tb.make_dataset(name, tcfg)
    load_s = time.perf_counter() - t
    stats = ds.normalizer_stats()
    bs = tcfg.optim.batch_size
    batches, data_s = sample_batches(ds, collate, bs, 3)
    bare, full = [], []
    for _ in range(cfg.repeats):
        bare.append(bare_loop(name, tcfg, stats, batches, cfg.steps, cfg.warmup))
        full.append(trainer_loop(name, tcfg, cfg.steps, cfg.warmup))
        print(
            json.dumps({"baseline": name, "bare_s_per_step": np.mean(bare[-1]), "trainer_s_per_step": np.mean(full[-1])}),
            flush=True,
        )
    b, f = float(np.median(np.concatenate(bare))), float(np.median(np.concatenate(full)))
    steps = int(tcfg.optim.steps)
    return {
        "preset": cfg.preset,
        "batch_size": bs,
        "policy": {k: v for k, v in to_dict(tcfg.policy).items() if k not in ("kernel_size", "n_groups", "beta_schedule")},
        "parameters": count_parameters(tb.BASELINES[name].make_model(tcfg.policy, None)),
        "samples": len(ds),
        "dataset_load_s": load_s,
        "steps_timed": cfg.steps,
        "bare_s_per_step": b,
        "trainer_s_per_step": f,
        "overhead": f / b,
        "goal_overhead": 1.3,
        "statistic": "median step time over all repeats",
        "bare_mean_s_per_step": float(np.mean(np.concatenate(bare))),
        "trainer_mean_s_per_step": float(np.mean(np.concatenate(full))),
        "data_pipeline_s_per_batch": data_s,
        "preset_steps": steps,
        "teach_train_s_per_task": f * steps,
        "teach_train_min_per_task": f * steps / 60.0,
    }


def main(cfg: BenchConfig) -> dict:
    torch.set_num_threads(cfg.threads)
    tmp = None
    data = cfg.data
    if data is None:
        tmp = tempfile.TemporaryDirectory()
        data = write_synthetic_multiview_dataset(
            os.path.join(tmp.name, "syn.h5"), episodes=8, num_points=2048, seg_lens=(20, 20), dense_len=40, wrist=96, size=192
        )
    res = {
        "host": host_block(threads=cfg.threads),
        "data": cfg.data
        or "synthetic (8 episodes: two 20-step waypoint segments + 40 dense steps; 96 px wrist, 192 px external, 2048 points)",
        "parameters": {
            n: {p: count_parameters(b.make_model(c.policy, None)) for p, c in b.presets.items()} for n, b in tb.BASELINES.items()
        },
        "results": {},
    }
    for name in cfg.only:
        res["results"][name] = bench_one(name, cfg, data)
    res["host"]["load_avg_end"] = os.getloadavg()
    io.write_json(cfg.out, res)
    print(
        json.dumps(
            {n: {k: r[k] for k in ("bare_s_per_step", "trainer_s_per_step", "overhead")} for n, r in res["results"].items()}
        )
    )
    if tmp is not None:
        tmp.cleanup()
    return res


if __name__ == "__main__":
    main(tyro.cli(BenchConfig))
