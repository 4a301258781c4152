"""Training throughput of the waypoint policy, and the cost of the data pipeline.

For each preset it measures

* ``bare``: a bare PyTorch loop of the same model on one fixed, pre-built batch
  (forward + loss + backward + Adam step), i.e. the model's own cost;
* ``full``: :func:`sphinx_lab.train.run` for a few steps (per-sample FPS, labels, augmentation,
  collation, grad-clip, EMA update, logging), from its own per-step log timer;

and reports samples/s and ``overhead = full step time / bare step time`` (goal: <= 1.3).
Bare and full runs are interleaved (``--repeats``) because the CPU may be shared.

The paper preset (1024 points, D=512, 6 layers, batch 64) is timed for a few steps in a child
process with an address-space cap (``--paper-mem-gb``), so that running out of memory is reported
instead of taking the machine down; it is then retried with smaller batches.

    .venv/bin/python benchmarks/bench_train.py                    # synthetic data
    .venv/bin/python benchmarks/bench_train.py --data data/can.h5  # a real dataset

Results go to ``benchmarks/results/train.json`` (atomically).
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from typing import Optional

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _timing import host_block  # noqa: E402

from sphinx_lab import io  # noqa: E402
from sphinx_lab.data.synthetic import write_synthetic_dataset  # noqa: E402
from sphinx_lab.data.waypoint_dataset import WaypointDataset, collate  # noqa: E402
from sphinx_lab.policies.waypoint import WaypointPolicy, count_parameters  # noqa: E402
from sphinx_lab.train import TrainConfig, preset, run  # noqa: E402


@dataclass
class BenchConfig:
    """Training-throughput benchmark."""

    data: Optional[str] = None
    """Hybrid dataset to train on (None: a synthetic one, written to a temp dir)."""
    steps: int = 12
    """Timed steps per measurement (teach)."""
    warmup: int = 2
    """Untimed steps before each bare measurement."""
    repeats: int = 2
    """Interleaved bare/full measurement pairs (the median is reported)."""
    paper_steps: int = 2
    """Timed steps for the paper preset."""
    paper_mem_gb: float = 8.0
    """Address-space cap of the paper-preset child process (GiB)."""
    threads: Optional[int] = None
    """torch threads (None: torch's default)."""
    out: str = "benchmarks/results/train.json"
    """Result file."""


def _fixed_batch(ds: WaypointDataset, batch_size: int):
    return collate([ds[i % len(ds)] for i in range(batch_size)])


def bare_loop(tcfg: TrainConfig, batch, steps: int, warmup: int) -> float:
    """Seconds per step of forward + loss + backward + Adam on one fixed batch."""
    torch.manual_seed(0)
    model = WaypointPolicy(tcfg.policy).train()
    opt = torch.optim.Adam(model.parameters(), lr=tcfg.optim.lr)
    ts = []
    for i in range(warmup + steps):
        t = time.perf_counter()
        with torch.autocast(device_type="cpu", dtype=torch.bfloat16, enabled=tcfg.bf16):
            loss, _ = model.loss(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if i >= warmup:
            ts.append(time.perf_counter() - t)
    return float(np.mean(ts))


def full_loop(tcfg: TrainConfig, steps: int, warmup: int) -> float:
    """Seconds per step of ``train.run`` (its own timer, excluding dataset loading), warm-up steps excluded."""
    with tempfile.TemporaryDirectory() as d:
        run(replace(tcfg, out=d, progress=False, log_every=1, ckpt_every=10**9, optim=replace(tcfg.optim, steps=warmup + steps)))
        lines = [json.loads(x) for x in open(os.path.join(d, "log.jsonl"))]
    el = [x["elapsed_s"] for x in lines]  # cumulative wall time after each step
    return float((el[-1] - el[warmup - 1]) / steps) if warmup > 0 else float(el[-1] / steps)


def measure_preset(
    name: str, data: str, steps: int, warmup: int, repeats: int, batch_size: int = 64, threads: Optional[int] = None
) -> dict:
    tcfg = preset(name, dataset=data, threads=threads, progress=False, **{"optim.batch_size": batch_size})
    if threads:
        torch.set_num_threads(threads)
    ds = WaypointDataset(data, tcfg.data, num_points=tcfg.policy.num_points)
    batch = _fixed_batch(ds, batch_size)
    bare, full = [], []
    for _ in range(repeats):
        bare.append(bare_loop(tcfg, batch, steps, warmup))
        full.append(full_loop(tcfg, steps, warmup))
    b, f = float(np.median(bare)), float(np.median(full))
    # the data pipeline alone: one batch of samples + collation
    t = time.perf_counter()
    for _ in range(3):
        collate([ds[i % len(ds)] for i in range(batch_size)])
    data_s = (time.perf_counter() - t) / 3
    pc = tcfg.policy
    return {
        "preset": name,
        "batch_size": batch_size,
        "n_layer": pc.n_layer,
        "n_embd": pc.n_embd,
        "n_head": pc.n_head,
        "num_points": pc.num_points,
        "attn_dropout": pc.attn_dropout,
        "parameters": count_parameters(WaypointPolicy(pc)),
        "bare_s_per_step": b,
        "full_s_per_step": f,
        "bare_samples_per_s": batch_size / b,
        "full_samples_per_s": batch_size / f,
        "overhead": f / b,
        "data_pipeline_s_per_batch": data_s,
        "bare_runs": bare,
        "full_runs": full,
        "status": "ok",
    }


def _paper_child(q, data, steps, batch_size, mem_gb, threads):
    try:
        import resource

        cap = int(mem_gb * 2**30)
        resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
        q.put(measure_preset("paper", data, steps, 1, 1, batch_size, threads))
    except (RuntimeError, MemoryError) as e:
        q.put({"preset": "paper", "batch_size": batch_size, "status": "oom", "error": f"{type(e).__name__}: {str(e)[:200]}"})


def measure_paper(data: str, cfg: BenchConfig) -> list:
    out = []
    for bs in (64, 16, 8, 4):
        ctx = mp.get_context("spawn")
        q = ctx.Queue()
        p = ctx.Process(target=_paper_child, args=(q, data, cfg.paper_steps, bs, cfg.paper_mem_gb, cfg.threads))
        p.start()
        p.join(timeout=1800)
        if p.is_alive():
            p.terminate()
            res = {"preset": "paper", "batch_size": bs, "status": "timeout"}
        else:
            res = (
                q.get()
                if not q.empty()
                else {"preset": "paper", "batch_size": bs, "status": f"died (exit code {p.exitcode}, likely out of memory)"}
            )
        res["mem_cap_gb"] = cfg.paper_mem_gb
        print(json.dumps(res), flush=True)
        out.append(res)
        if res["status"] == "ok":
            break
    return out


def main(cfg: BenchConfig) -> dict:
    tmp = None
    data = cfg.data
    if data is None:
        tmp = tempfile.TemporaryDirectory()
        data = write_synthetic_dataset(os.path.join(tmp.name, "syn.h5"), episodes=8, num_points=2048)
    res = {
        "host": host_block(threads=cfg.threads or torch.get_num_threads()),
        "data": cfg.data or "synthetic (8 episodes, 2048 points)",
        "results": [],
    }
    r = measure_preset("teach", data, cfg.steps, cfg.warmup, cfg.repeats, threads=cfg.threads)
    print(json.dumps(r), flush=True)
    res["results"].append(r)
    res["results"] += measure_paper(data, cfg)
    res["host"]["load_avg_end"] = os.getloadavg()
    io.write_json(cfg.out, res)
    if tmp is not None:
        tmp.cleanup()
    return res


if __name__ == "__main__":
    import tyro

    main(tyro.cli(BenchConfig))
