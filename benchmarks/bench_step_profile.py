"""Where one training step of the `teach` waypoint model spends its time, on one CPU thread.

    .venv/bin/python benchmarks/bench_step_profile.py --data runs/datasets/drawer_20demos_pybullet_b991790e3f.h5

It answers the question behind `make demo`'s miss (docs/ablations.md): is the step slow because of
overhead that engineering could remove, or because the CPU is doing the model's arithmetic?

1. The bare step (forward + loss + backward + AdamW on real batches of 64 from ``--data``; the
   benchmarks' shared ``bare_adamw_steps``) is timed, then profiled with ``torch.profiler``; the
   operators' self time is grouped into attention, matrix products, dropout masks, GELU, layer
   norm and the rest.
2. The step's arithmetic is counted from the model's shapes (multiply-adds of the linear layers
   and of the two attention products, backward = 2x forward; the linear part is checked against
   torch's own FlopCounterMode), which gives the GFLOP/s reached.
3. The attention kernel alone (forward + backward of ``F.scaled_dot_product_attention`` at the
   teach shapes) is timed at the preset's 4 heads of 16 and, for comparison, at 2 x 32 and 1 x 64
   (the same arithmetic, fewer and wider heads: a different model, so a lever only for a new preset).

The load average is recorded, since other processes may share the CPU. Results go to
``benchmarks/results/step_profile.json`` (atomically).
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _timing import bare_adamw_steps, host_block, sample_batches  # noqa: E402

from sphinx_lab import io  # noqa: E402
from sphinx_lab.data.waypoint_dataset import WaypointDataset, collate  # noqa: E402
from sphinx_lab.policies.waypoint import WaypointPolicy  # noqa: E402
from sphinx_lab.train import preset  # noqa: E402


@dataclass
class ProfileConfig:
    """Options of the step-profile benchmark."""

    data: str = "runs/datasets/drawer_20demos_pybullet_b991790e3f.h5"
    """A hybrid dataset (any task; an ablation's dataset cache or `sphinx-lab generate`)."""
    steps: int = 10
    """Timed steps."""
    warmup: int = 3
    """Untimed steps first."""
    profiled_steps: int = 3
    """Steps under the profiler."""
    method: str = "sphinx"
    """The waypoint variant to profile."""
    out: str = "benchmarks/results/step_profile.json"
    """Result file."""


CATEGORIES = (
    ("attention (SDPA)", ("scaled_dot_product",)),
    ("matrix products (linear layers)", ("aten::mm", "aten::addmm", "aten::bmm")),
    ("dropout masks", ("bernoulli",)),
    ("GELU", ("gelu",)),
    ("layer norm", ("layer_norm",)),
)
"""Operator-name fragments of each category (the first match wins; the rest is 'other')."""


def category(op: str) -> str:
    for name, keys in CATEGORIES:
        if any(k in op for k in keys):
            return name
    return "other"


def linear_flops(B: int, N: int, D: int, L: int) -> float:
    """Floating-point operations of the transformer's linear layers in one training step: qkv,
    proj and the two MLP layers are 12 D^2 multiply-adds per token and layer; forward + backward
    = 3x forward. (Embeddings and heads are < 1 % and left out.)"""
    T = N + WaypointPolicy.N_EXTRA
    return 3 * 2 * float(12 * D * D * B * T * L)


def attention_flops(B: int, N: int, D: int, L: int) -> float:
    """Floating-point operations of the two attention products (Q K^T and P V: 2 T^2 D
    multiply-adds per sample and layer, whatever the head count) in one training step."""
    T = N + WaypointPolicy.N_EXTRA
    return 3 * 2 * float(2 * T * T * D * B * L)


def counted_matmul_flops(model: WaypointPolicy, batch: dict) -> float:
    """The matrix-product FLOPs of one forward + backward as torch's FlopCounterMode counts them
    (it does not count the CPU's fused attention kernel, so this checks :func:`linear_flops`)."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as fc:
        loss, _ = model.loss(batch)
        loss.backward()
    model.zero_grad(set_to_none=True)
    return float(fc.get_total_flops())


def time_attention(B: int, heads: int, T: int, head_dim: int, repeats: int = 5) -> float:
    """Seconds of forward + backward of one SDPA call at these shapes."""
    q, k, v = (torch.randn(B, heads, T, head_dim, requires_grad=True) for _ in range(3))
    ts = []
    for i in range(2 + repeats):  # 2 warm-up calls
        t = time.perf_counter()
        F.scaled_dot_product_attention(q, k, v).sum().backward()
        if i >= 2:
            ts.append(time.perf_counter() - t)
    return float(np.mean(ts))


def main(cfg: ProfileConfig) -> dict:
    torch.set_num_threads(1)
    load0 = os.getloadavg()
    tcfg = preset("teach", dataset=cfg.data, **{"policy.method": cfg.method})
    pc, B = tcfg.policy, tcfg.optim.batch_size
    ds = WaypointDataset(cfg.data, tcfg.data, num_points=pc.num_points)
    batches, data_s = sample_batches(ds, collate, B, n=4)
    torch.manual_seed(0)
    model = WaypointPolicy(pc)
    ts = bare_adamw_steps(model, tcfg.optim, batches, cfg.steps, cfg.warmup)
    s_step = float(np.median(ts))

    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        bare_adamw_steps(model, tcfg.optim, batches, cfg.profiled_steps, 0)
    by_cat: dict = {}
    for ev in prof.key_averages():
        c = category(ev.key)
        by_cat[c] = by_cat.get(c, 0.0) + ev.self_cpu_time_total / 1e6  # seconds
    total = sum(by_cat.values())
    share = {c: v / total for c, v in sorted(by_cat.items(), key=lambda kv: -kv[1])}

    lin = linear_flops(B, pc.num_points, pc.n_embd, pc.n_layer)
    flops = lin + attention_flops(B, pc.num_points, pc.n_embd, pc.n_layer)
    counted = counted_matmul_flops(model, batches[0])
    T = pc.num_points + WaypointPolicy.N_EXTRA
    attn = {}
    for h in (pc.n_head, 2, 1):
        key = f"{h}x{pc.n_embd // h}"
        if key not in attn:
            attn[key] = time_attention(B, h, T, pc.n_embd // h)
    res = {
        "data": cfg.data,
        "model": {
            "method": cfg.method,
            "n_layer": pc.n_layer,
            "n_embd": pc.n_embd,
            "n_head": pc.n_head,
            "num_points": pc.num_points,
            "batch_size": B,
        },
        "threads": 1,
        "s_per_step": s_step,
        "step_runs": ts,
        "data_pipeline_s_per_batch": data_s,
        "self_time_share": share,
        "flops_per_step": flops,
        "linear_flops_per_step": lin,
        "matmul_flops_counted_by_torch": counted,
        "gflops_per_s": flops / s_step / 1e9,
        "attention_fwd_bwd_s_per_layer": attn,
        "attention_speedup_fewer_heads": {k: attn[f"{pc.n_head}x{pc.n_embd // pc.n_head}"] / v for k, v in attn.items()},
        "host": {**host_block(load_avg_start=load0), "load_avg_end": os.getloadavg()},
    }
    io.write_json(cfg.out, res)
    print(
        f"{s_step:.3f} s per step, {res['gflops_per_s']:.1f} GFLOP/s; shares: "
        + ", ".join(f"{k} {v:.0%}" for k, v in share.items())
    )
    print("attention fwd+bwd per layer: " + ", ".join(f"{k} heads: {v * 1000:.0f} ms" for k, v in attn.items()))
    print(f"-> {cfg.out}")
    return res


if __name__ == "__main__":
    import tyro

    main(tyro.cli(ProfileConfig))
