"""Step timers shared by the training-speed benchmarks: a bare loop of a model, and the real trainer;
and the ``host`` block that names the machine in their results files.

The bare loop is the model's own cost (forward + loss + backward + AdamW on pre-made batches);
the trainer's per-step times come from its own log timer (``log.jsonl``'s cumulative
``elapsed_s``, dataset loading excluded). Their ratio is the trainer's overhead (goal <= 1.3).
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from dataclasses import replace
from typing import Any, Callable, Dict, List, Optional, Tuple

import numpy as np
import torch


def host_block(threads: Optional[int] = None, load_avg_start: Optional[tuple] = None, **extra: Any) -> Dict[str, Any]:
    """What measured a benchmark, for its results file: the CPU's model name, cores, torch version,
    torch threads (when the benchmark sets them), ``extra`` fields, and the load average at the start
    (``load_avg_start``, else now). The caller adds ``load_avg_end`` when the measurement ends, so a
    reader can tell a busy machine's numbers."""
    from sphinx_lab.ablation import machine_info

    host: Dict[str, Any] = {"cpu": machine_info()["cpu"], "cores": os.cpu_count(), "torch": torch.__version__}
    if threads is not None:
        host["threads"] = threads
    host.update(extra)
    host["load_avg_start"] = tuple(load_avg_start) if load_avg_start is not None else os.getloadavg()
    return host


def bare_adamw_steps(model: torch.nn.Module, optim, batches: list, steps: int, warmup: int) -> List[float]:
    """Seconds of each step of forward + loss + backward + AdamW (``optim``'s lr and weight decay) on
    ``batches`` in turn, warm-up excluded."""
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=optim.lr, weight_decay=optim.weight_decay)
    ts = []
    for i in range(warmup + steps):
        t = time.perf_counter()
        loss, _ = model.loss(batches[i % len(batches)])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if i >= warmup:
            ts.append(time.perf_counter() - t)
    return ts


def trainer_steps(train: Callable, cfg, steps: int, warmup: int) -> List[float]:
    """Seconds of each step of ``train(cfg)`` for ``warmup + steps`` steps in a temporary run folder
    (its own log timer), warm-up excluded."""
    with tempfile.TemporaryDirectory() as d:
        c = replace(cfg, out=d, progress=False, log_every=1, ckpt_every=10**9, optim=replace(cfg.optim, steps=warmup + steps))
        train(c)
        el = [json.loads(x)["elapsed_s"] for x in open(os.path.join(d, "log.jsonl"))]  # cumulative wall time per step
    return np.diff(el)[max(warmup - 1, 0) :].tolist()


def sample_batches(ds, collate: Callable, batch_size: int, n: int, seed: int = 0) -> Tuple[list, float]:
    """``n`` random batches of ``ds`` for a bare loop, and the seconds one more batch takes to build
    and collate (the data pipeline's cost per step, averaged over 3)."""
    g = np.random.default_rng(seed)
    batches = [collate([ds[int(i)] for i in g.integers(0, len(ds), batch_size)]) for _ in range(n)]
    t = time.perf_counter()
    for _ in range(3):
        collate([ds[int(i)] for i in g.integers(0, len(ds), batch_size)])
    return batches, (time.perf_counter() - t) / 3
