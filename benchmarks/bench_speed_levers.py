"""What each CPU speed lever buys the `teach` waypoint model: bf16 autocast, torch.compile,
threads, and precomputed farthest-point sampling.

    .venv/bin/python benchmarks/bench_speed_levers.py --data runs/datasets/can_20demos_pybullet_f0ff3c10b4.h5

Every lever is timed on the same bare loop (``bench_train.bare_loop``: forward + loss + backward
+ Adam on one fixed batch of 64) so that only the lever differs; the variants are interleaved
``--repeats`` times and the median is kept, because other processes share the CPU (the load
average is recorded). The data side is timed apart: one batch of samples as the trainer builds
them, and the farthest-point sampling inside it, which is what a precomputed FPS subset would
save at most. bf16 changes the arithmetic, so its loss after the same steps is recorded beside
fp32's. Results go to ``benchmarks/results/speed_levers.json``.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, replace
from typing import Optional

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _timing import host_block  # noqa: E402
from bench_train import _fixed_batch, bare_loop  # noqa: E402

from sphinx_lab import geometry, io  # noqa: E402
from sphinx_lab.data.waypoint_dataset import WaypointDataset, collate  # noqa: E402
from sphinx_lab.policies.waypoint import WaypointPolicy  # noqa: E402
from sphinx_lab.train import preset  # noqa: E402


@dataclass
class LeverConfig:
    """Options of the speed-lever benchmark."""

    data: str = "runs/datasets/can_20demos_pybullet_f0ff3c10b4.h5"
    """A hybrid dataset (any task; `sphinx-lab generate` or an ablation's dataset cache)."""
    steps: int = 10
    """Timed steps per measurement."""
    warmup: int = 3
    """Untimed steps before each measurement (torch.compile compiles during them)."""
    repeats: int = 3
    """Interleaved rounds over the variants (the median is reported)."""
    out: str = "benchmarks/results/speed_levers.json"
    """Result file."""


def compiled_loop(tcfg, batch, steps: int, warmup: int) -> Optional[float]:
    """Seconds per step with ``torch.compile`` on the model's loss (None when it cannot compile here)."""
    torch.manual_seed(0)
    model = WaypointPolicy(tcfg.policy).train()
    opt = torch.optim.Adam(model.parameters(), lr=tcfg.optim.lr)
    loss_fn = torch.compile(model.loss)
    ts = []
    for i in range(warmup + steps):
        t = time.perf_counter()
        loss, _ = loss_fn(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if i >= warmup:
            ts.append(time.perf_counter() - t)
    return float(np.mean(ts))


def bf16_flags() -> list:
    """The CPU's bf16 instruction flags from /proc/cpuinfo (none: autocast emulates bf16, slowly)."""
    if not os.path.exists("/proc/cpuinfo"):
        return []
    with open("/proc/cpuinfo") as f:
        return sorted({flag for flag in f.read().split() if "bf16" in flag})


def loss_after(tcfg, batch, steps: int, bf16: bool) -> float:
    """The loss after ``steps`` Adam steps on one batch, fp32 or bf16 autocast (same seed)."""
    torch.manual_seed(0)
    model = WaypointPolicy(tcfg.policy).train()
    opt = torch.optim.Adam(model.parameters(), lr=tcfg.optim.lr)
    for _ in range(steps):
        with torch.autocast(device_type="cpu", dtype=torch.bfloat16, enabled=bf16):
            loss, _ = model.loss(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return float(loss.detach())


def data_costs(ds: WaypointDataset, n: int) -> dict:
    """Seconds per batch of ``n`` samples, and the FPS share of it."""
    t = time.perf_counter()
    for _ in range(3):
        collate([ds[i % len(ds)] for i in range(n)])
    batch_s = (time.perf_counter() - t) / 3
    rng = np.random.default_rng(0)
    t = time.perf_counter()
    for _ in range(3):
        for i in range(n):
            geometry.fps(ds._xyz[i % len(ds)], ds.num_points, rng=rng)
    fps_s = (time.perf_counter() - t) / 3
    return {"batch_s": batch_s, "fps_s": fps_s, "fps_share": fps_s / batch_s}


def main(cfg: LeverConfig) -> dict:
    load0 = os.getloadavg()
    tcfg = preset("teach", dataset=cfg.data, progress=False)
    ds = WaypointDataset(cfg.data, tcfg.data, num_points=tcfg.policy.num_points)
    batch = _fixed_batch(ds, tcfg.optim.batch_size)
    variants = {
        "fp32_1thread": (1, False, False),
        "bf16_1thread": (1, True, False),
        "compile_1thread": (1, False, True),
        "fp32_2threads": (2, False, False),
    }
    runs = {k: [] for k in variants}
    errors = {}
    for _ in range(cfg.repeats):
        for name, (threads, bf16, comp) in variants.items():
            if name in errors:
                continue
            torch.set_num_threads(threads)
            try:
                if comp:
                    runs[name].append(compiled_loop(tcfg, batch, cfg.steps, cfg.warmup))
                else:
                    runs[name].append(bare_loop(replace(tcfg, bf16=bf16), batch, cfg.steps, cfg.warmup))
            except Exception as e:  # torch.compile needs a working C++ toolchain
                errors[name] = f"{type(e).__name__}: {str(e)[:300]}"
            print(name, runs[name][-1:] or errors.get(name), flush=True)
    torch.set_num_threads(1)
    base = float(np.median(runs["fp32_1thread"]))
    res = {
        "host": host_block(load_avg_start=load0, bf16_flags=bf16_flags()),
        "data": cfg.data,
        "model": {"preset": "teach", "batch_size": tcfg.optim.batch_size, "num_points": tcfg.policy.num_points},
        "s_per_step": {k: (float(np.median(v)) if v else None) for k, v in runs.items()},
        "runs": runs,
        "speedup_vs_fp32_1thread": {k: (base / float(np.median(v)) if v else None) for k, v in runs.items()},
        "errors": errors,
        "loss_after_30_steps": {"fp32": loss_after(tcfg, batch, 30, False), "bf16": loss_after(tcfg, batch, 30, True)},
        "data_pipeline": data_costs(ds, tcfg.optim.batch_size),
    }
    res["host"]["load_avg_end"] = os.getloadavg()
    io.write_json(cfg.out, res)
    print(io.dumps(res))
    return res


if __name__ == "__main__":
    import tyro

    main(tyro.cli(LeverConfig))
