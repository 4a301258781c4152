"""How to spend a small CPU on ablation cells: one cell on every core, or one cell per core.

    .venv/bin/python benchmarks/bench_core_layouts.py --data runs/datasets/square_50demos_pybullet_5a770a97b1.h5

``ablations.run --workers W --threads T`` trains W cells at once with T torch threads each. This
benchmark times the `teach` waypoint model's step (forward + loss + backward + AdamW on pre-made
batches, ``_timing.bare_adamw_steps``) under each layout of processes x threads, e.g. ``1x1``,
``1x2`` and ``2x1`` on 2 cores. Every process of a layout starts its timed steps together (a
barrier), so their steps overlap as two cells' do. A layout's throughput is its processes divided
by their seconds per step: optimizer steps per second over the whole machine, which is what
decides a sweep's wall time. The layouts are interleaved ``--repeats`` times and the median kept.
Results go to ``benchmarks/results/core_layouts.json``.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
import tempfile
from dataclasses import dataclass, field
from typing import List

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _cli import run_cli  # noqa: E402
from _timing import bare_adamw_steps, host_block, sample_batches  # noqa: E402

from sphinx_lab import io  # noqa: E402
from sphinx_lab.data.waypoint_dataset import WaypointDataset, collate  # noqa: E402
from sphinx_lab.errors import ConfigError  # noqa: E402
from sphinx_lab.policies.waypoint import WaypointPolicy  # noqa: E402
from sphinx_lab.train import preset  # noqa: E402


@dataclass
class LayoutConfig:
    """Options of the core-layout benchmark."""

    data: str = "runs/datasets/square_50demos_pybullet_5a770a97b1.h5"
    """A hybrid dataset (any task; `sphinx-lab generate` or an ablation's dataset cache)."""
    layouts: List[str] = field(default_factory=lambda: ["1x1", "1x2", "2x1"])
    """Layouts as PROCESSESxTHREADS."""
    steps: int = 20
    """Timed steps per process and measurement."""
    warmup: int = 3
    """Untimed steps before them."""
    repeats: int = 3
    """Interleaved rounds over the layouts (the median is reported)."""
    out: str = "benchmarks/results/core_layouts.json"
    """Result file."""


def parse_layout(text: str) -> tuple:
    """``"2x1"`` -> (2 processes, 1 thread each)."""
    try:
        procs, threads = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"layout {text!r} is not PROCESSESxTHREADS, e.g. 2x1") from None
    if procs < 1 or threads < 1:
        raise ConfigError(f"layout {text!r} needs at least 1 process and 1 thread")
    return procs, threads


def _worker(batches_path: str, tcfg, threads: int, steps: int, warmup: int, barrier, queue) -> None:
    torch.set_num_threads(threads)
    batches = torch.load(batches_path, weights_only=False)
    torch.manual_seed(0)
    model = WaypointPolicy(tcfg.policy)
    barrier.wait()  # every process of the layout starts its steps together
    queue.put(float(np.mean(bare_adamw_steps(model, tcfg.optim, batches, steps, warmup))))


def run_layout(batches_path: str, tcfg, cfg: LayoutConfig, procs: int, threads: int) -> List[float]:
    """Seconds per step of each of ``procs`` processes of ``threads`` threads, run at once."""
    ctx = mp.get_context("spawn")
    barrier, queue = ctx.Barrier(procs), ctx.Queue()
    ps = [
        ctx.Process(target=_worker, args=(batches_path, tcfg, threads, cfg.steps, cfg.warmup, barrier, queue))
        for _ in range(procs)
    ]
    for p in ps:
        p.start()
    out = [queue.get() for _ in ps]
    for p in ps:
        p.join()
    return out


def main(cfg: LayoutConfig) -> dict:
    layouts = {name: parse_layout(name) for name in cfg.layouts}
    load0 = os.getloadavg()
    tcfg = preset("teach", dataset=cfg.data, progress=False)
    ds = WaypointDataset(cfg.data, tcfg.data, num_points=tcfg.policy.num_points)  # a missing file: DatasetError
    batches, _ = sample_batches(ds, collate, tcfg.optim.batch_size, 4)
    runs = {name: [] for name in layouts}  # per repeat: each process's seconds per step
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "batches.pt")
        torch.save(batches, path)
        for _ in range(cfg.repeats):
            for name, (procs, threads) in layouts.items():
                runs[name].append(run_layout(path, tcfg, cfg, procs, threads))
                print(name, [round(x, 3) for x in runs[name][-1]], flush=True)
    s_per_step = {k: float(np.median([np.mean(r) for r in v])) for k, v in runs.items()}
    throughput = {k: layouts[k][0] / s for k, s in s_per_step.items()}  # steps per second, machine-wide
    base = cfg.layouts[0]
    res = {
        "host": host_block(load_avg_start=load0),
        "data": cfg.data,
        "model": {"preset": "teach", "batch_size": tcfg.optim.batch_size, "num_points": tcfg.policy.num_points},
        "layouts": {k: {"processes": p, "threads": t} for k, (p, t) in layouts.items()},
        "s_per_step": s_per_step,  # each process's, while the layout's processes run together
        "steps_per_s": throughput,
        f"throughput_vs_{base}": {k: v / throughput[base] for k, v in throughput.items()},
        "runs": runs,
        "steps": cfg.steps,
        "warmup": cfg.warmup,
    }
    res["host"]["load_avg_end"] = os.getloadavg()
    io.write_json(cfg.out, res)
    print(io.dumps({k: res[k] for k in ("s_per_step", "steps_per_s", f"throughput_vs_{base}")}))
    return res


if __name__ == "__main__":
    run_cli(main, LayoutConfig)
