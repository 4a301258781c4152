"""Training speed of the dense diffusion policy: the shared trainer against a bare loop.

For the ``teach`` preset (or ``--preset``) it measures, on ``--threads`` torch threads (default 1):

* ``bare``: forward + loss + backward + AdamW step of the same model on a few pre-made batches
  (the model's own cost);
* ``trainer``: :func:`sphinx_lab.train_dense.run` (per-sample random shift and chunk gathering,
  collation, lr schedule, grad clipping, EMA update, logging), from its own per-step log timer,
  warm-up steps excluded;

and reports ``overhead = trainer s/step / bare s/step`` (goal: <= 1.3), from the median step
time over all repeats. Bare and trainer runs are interleaved (``--repeats``) because the CPU may
be shared; the load average before and after is recorded. Parameter counts of every preset are recorded too.

    .venv/bin/python benchmarks/bench_dense.py                     # synthetic data, 96 px wrist images
    .venv/bin/python benchmarks/bench_dense.py --data data/can.h5  # a real dataset

Results go to ``benchmarks/results/dense_speed.json`` (atomically).
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from dataclasses import dataclass
from typing import Optional

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _timing import bare_adamw_steps, host_block, sample_batches, trainer_steps  # noqa: E402

from sphinx_lab import io
from sphinx_lab.data.dense_dataset import collate
from sphinx_lab.data.synthetic import write_synthetic_dataset
from sphinx_lab.policies.dense import DensePolicy, count_parameters
from sphinx_lab.train_dense import PRESETS, DenseTrainConfig, make_dataset, preset, run


@dataclass
class BenchConfig:
    """Dense-policy training-speed benchmark."""

    data: Optional[str] = None
    """Hybrid dataset to train on (None: a synthetic one with dense segments, written to a temp dir)."""
    preset: str = "teach"
    """The training preset to time."""
    steps: int = 30
    """Timed steps per measurement."""
    warmup: int = 3
    """Untimed steps before each measurement."""
    repeats: int = 2
    """Interleaved bare/trainer measurement pairs (the median is reported)."""
    threads: int = 1
    """torch threads."""
    out: str = "benchmarks/results/dense_speed.json"
    """Result file."""


def bare_loop(tcfg: DenseTrainConfig, stats: dict, batches: list, steps: int, warmup: int) -> list:
    """Seconds of each step of forward + loss + backward + AdamW on pre-made batches (warm-up excluded)."""
    torch.manual_seed(0)
    return bare_adamw_steps(DensePolicy(tcfg.policy, stats), tcfg.optim, batches, steps, warmup)


def trainer_loop(tcfg: DenseTrainConfig, steps: int, warmup: int) -> list:
    """Seconds of each step of ``train_dense.run`` (its own log timer, dataset loading excluded), warm-up excluded."""
    return trainer_steps(run, tcfg, steps, warmup)


def main(cfg: BenchConfig) -> dict:
    torch.set_num_threads(cfg.threads)
    tmp = None
    data = cfg.data
    if data is None:
        tmp = tempfile.TemporaryDirectory()
        data = write_synthetic_dataset(os.path.join(tmp.name, "syn.h5"), episodes=8, num_points=64, dense_len=40, wrist=96)
    res = {
        "host": host_block(threads=cfg.threads),
        "data": cfg.data or "synthetic (8 episodes, 40 dense steps each, 96 px wrist images)",
        "parameters": {name: count_parameters(DensePolicy(p.policy)) for name, p in PRESETS.items()},
    }
    tcfg = preset(cfg.preset, dataset=data, threads=cfg.threads, progress=False)
    ds = make_dataset(tcfg)
    stats = ds.normalizer_stats()
    bs = tcfg.optim.batch_size
    batches, data_s = sample_batches(ds, collate, bs, 4)
    bare, full = [], []
    for _ in range(cfg.repeats):
        bare.append(bare_loop(tcfg, stats, batches, cfg.steps, cfg.warmup))
        full.append(trainer_loop(tcfg, cfg.steps, cfg.warmup))
        print(json.dumps({"bare_s_per_step": np.mean(bare[-1]), "trainer_s_per_step": np.mean(full[-1])}), flush=True)
    # the median step over all repeats: robust to the spikes of a shared CPU; the means are kept too
    b, f = float(np.median(np.concatenate(bare))), float(np.median(np.concatenate(full)))
    pc = tcfg.policy
    res["result"] = {
        "preset": cfg.preset,
        "batch_size": bs,
        "image_size": pc.image_size,
        "encoder": f"{pc.encoder} width {pc.encoder_width}",
        "down_dims": list(pc.down_dims),
        "parameters": res["parameters"][cfg.preset],
        "samples": len(ds),
        "steps_timed": cfg.steps,
        "bare_s_per_step": b,
        "trainer_s_per_step": f,
        "overhead": f / b,
        "statistic": "median step time over all repeats",
        "bare_mean_s_per_step": float(np.mean(np.concatenate(bare))),
        "trainer_mean_s_per_step": float(np.mean(np.concatenate(full))),
        "goal_overhead": 1.3,
        "data_pipeline_s_per_batch": data_s,
        "bare_runs_mean_s": [float(np.mean(x)) for x in bare],
        "trainer_runs_mean_s": [float(np.mean(x)) for x in full],
    }
    res["host"]["load_avg_end"] = os.getloadavg()
    io.write_json(cfg.out, res)
    print(json.dumps(res["result"], indent=2))
    if tmp is not None:
        tmp.cleanup()
    return res


if __name__ == "__main__":
    import tyro

    main(tyro.cli(BenchConfig))
