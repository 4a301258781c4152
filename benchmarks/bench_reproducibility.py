"""Does the same recipe give the same bits? The data and the training, each made again in a fresh
process (issue 11: one Square recipe, trained in two sessions, scored 46 % and 30 %).

    .venv/bin/python benchmarks/bench_reproducibility.py [--task square] [--demos 2] [--steps 60]

1. **Data.** ``--demos`` scripted demos of ``--task`` on each backend, generated twice, each time in
   a fresh process, once with 1 generator worker and once with 2. Recorded: each file's content
   digest (``HybridDataset.content_digest``: every array of every episode, not the file's bytes,
   which hold its creation time) and its per-episode digests. Then the PyBullet demos once more,
   with numpy limited to x86-64-v2 (``NPY_DISABLE_CPU_FEATURES``: no AVX2, no AVX-512 kernels), as
   a machine without those extensions would run them: numpy picks its float kernels at run time,
   so the same code on two CPUs can store different last bits.
2. **Training.** The ``teach`` preset's waypoint model (SPHINX), trained ``--steps`` steps on the
   first PyBullet file, in fresh processes: twice with 1 torch thread, twice with 2, and, on a CPU
   with AVX-512, once more with 1 thread and torch held to its AVX2 kernels
   (``ATEN_CPU_CAPABILITY=avx2``), as a machine without AVX-512 would train. Recorded per
   run: the loss every 10 steps, the final loss, the sha256 of the EMA weights, and the largest
   absolute difference of any EMA weight from the first 1-thread run.

Written to ``benchmarks/results/reproducibility.json`` (atomically), with the machine and the wall
time. The conclusion is printed at the end.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Dict, List, Optional

ROOT = Path(__file__).resolve().parents[1]

_GEN = """
import json, sys
from sphinx_lab import generate
from sphinx_lab.data.reader import HybridDataset
out, task, backend, demos, workers = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5])
generate.run(generate.GenerateConfig(task=task, backend=backend, episodes=demos, out=out, workers=workers, progress=False))
hd = HybridDataset(out)
print(json.dumps({"content_digest": hd.content_digest(), "episodes": [hd.episode_digest(i) for i in range(len(hd))],
                  "seeds": [m["seed"] for m in hd.meta], "created": hd.attrs["created"]}))
"""

_TRAIN = """
import json, sys
import torch
from sphinx_lab.eval_results import checkpoint_hash
from sphinx_lab.train import load_checkpoint, preset, run
data, out, threads, steps = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
res = run(preset("teach", dataset=data, out=out, progress=False, threads=threads, log_every=10,
                 **{"optim.steps": steps, "optim.epochs": None, "optim.min_steps": None}))
ema = load_checkpoint(out)["ema"]
torch.save(ema, out + "/ema.pt")
losses = [json.loads(x)["loss"] for x in open(out + "/log.jsonl")]
print(json.dumps({"threads": res["threads"], "final_loss": res["final"]["loss"], "losses_every_10": losses,
                  "ema_sha256": checkpoint_hash({"ema": ema})[:16], "data_digest": res["data_digest"], "wall_s": res["wall_s"]}))
"""


def _py(code: str, *args: Any, env: Optional[Dict[str, str]] = None) -> Dict[str, Any]:
    """Run ``code`` in a fresh interpreter (repo on the path, ``env`` added); its last stdout line is JSON."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), **(env or {})}
    p = subprocess.run(
        [sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True, env=env, cwd=ROOT, check=False
    )
    if p.returncode != 0:
        raise SystemExit(f"bench_reproducibility: a child process failed:\n{p.stderr[-2000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def _max_abs_diff(a_path: str, b_path: str) -> float:
    import torch

    a, b = torch.load(a_path), torch.load(b_path)
    return max(float((a[k].double() - b[k].double()).abs().max()) for k in a if a[k].is_floating_point())


def _numpy_features() -> Dict[str, bool]:
    try:
        from numpy._core._multiarray_umath import __cpu_features__  # numpy's run-time dispatch table

        return dict(__cpu_features__)
    except ImportError:  # another numpy layout: report no extensions rather than fail the benchmark
        return {}


def _numpy_above_v2() -> List[str]:
    """The CPU features this machine gives numpy above x86-64-v2 (the AVX2 and AVX-512 groups)."""
    return sorted(k for k, on in _numpy_features().items() if on and k.startswith(("AVX2", "AVX512", "X86_V3", "X86_V4")))


def _numerics() -> Dict[str, Any]:
    """What can change float results between machines that run the same code and packages: the
    kernel, the CPU's vector extensions (numpy and the simulators pick kernels by them at run time),
    and the numeric packages' versions."""
    import platform
    from importlib.metadata import version

    import torch

    feats = _numpy_features()
    return {
        "kernel": platform.release(),
        "torch_kernels": torch.backends.cpu.get_cpu_capability(),
        "cpu_avx": sorted(k for k, on in feats.items() if on and k.startswith(("AVX", "FMA"))),
        "versions": {p: version(p) for p in ("numpy", "pybullet", "mani_skill", "sapien")},
    }


def main(argv: List[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="square")
    ap.add_argument("--demos", type=int, default=2)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "reproducibility.json"))
    a = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from benchmarks._timing import host_block
    from sphinx_lab import io

    t0, load0 = time.time(), os.getloadavg()
    data: Dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for backend in ("pybullet", "maniskill"):
            runs = [_py(_GEN, f"{tmp}/{backend}_w{w}.h5", a.task, backend, a.demos, w) | {"workers": w} for w in (1, 2)]
            data[backend] = {"runs": runs, "same_content": runs[0]["content_digest"] == runs[1]["content_digest"]}
            print(f"[data] {backend}: digests {[r['content_digest'] for r in runs]}", flush=True)
        # numpy picks its float kernels by the CPU at run time: limit it to x86-64-v2 (no AVX2, no AVX-512)
        # and make the PyBullet demos again, as a machine without those extensions would
        above_v2 = _numpy_above_v2()
        if above_v2:
            r = _py(
                _GEN,
                f"{tmp}/pybullet_v2.h5",
                a.task,
                "pybullet",
                a.demos,
                1,
                env={"NPY_DISABLE_CPU_FEATURES": " ".join(above_v2)},
            )
            data["pybullet"]["numpy_x86_64_v2"] = r | {"disabled": above_v2}
            print(f"[data] pybullet, numpy limited to x86-64-v2: digest {r['content_digest']}", flush=True)
        ds = f"{tmp}/pybullet_w1.h5"

        def train_run(name: str, threads: int, env: Optional[Dict[str, str]] = None) -> Dict[str, Any]:
            r = _py(_TRAIN, ds, f"{tmp}/{name}", threads, a.steps, env=env)
            r["max_abs_weight_diff_vs_run0"] = _max_abs_diff(f"{tmp}/run0/ema.pt", f"{tmp}/{name}/ema.pt")
            print(f"[train] {name}, threads {threads}: loss {r['final_loss']:.6f}, weights {r['ema_sha256']}", flush=True)
            return r

        train = [train_run(f"run{i}", th) for i, th in enumerate((1, 1, 2, 2))]
        # torch, too, picks its CPU kernels at run time (AVX-512 where the CPU has it): run 0 again on AVX2's
        train_avx2 = train_run("run_avx2", 1, {"ATEN_CPU_CAPABILITY": "avx2"}) if "AVX512F" in above_v2 else None
    same_threads = train[0]["ema_sha256"] == train[1]["ema_sha256"] and train[2]["ema_sha256"] == train[3]["ema_sha256"]
    across = train[0]["ema_sha256"] == train[2]["ema_sha256"]
    result = {
        "config": {"task": a.task, "demos": a.demos, "steps": a.steps, "preset": "teach", "policy": "waypoint (sphinx)"},
        "data": data,
        "train": train,
        "train_torch_avx2": train_avx2,
        "conclusion": {
            "data_reproducible": all(v["same_content"] for v in data.values()),
            "pybullet_same_with_numpy_x86_64_v2": (
                data["pybullet"]["numpy_x86_64_v2"]["content_digest"] == data["pybullet"]["runs"][0]["content_digest"]
                if "numpy_x86_64_v2" in data["pybullet"]
                else None
            ),
            "training_reproducible_at_same_threads": same_threads,
            "training_same_across_thread_counts": across,
            "training_same_with_torch_avx2_kernels": (train_avx2["ema_sha256"] == train[0]["ema_sha256"] if train_avx2 else None),
            "loss_diff_1_vs_2_threads_every_10": [
                abs(x - y) for x, y in zip(train[0]["losses_every_10"], train[2]["losses_every_10"])
            ],
        },
        "machine": host_block(load_avg_start=load0, **_numerics()) | {"load_avg_end": os.getloadavg()},
        "wall_s": time.time() - t0,
    }
    io.write_json(a.out, result)
    c = result["conclusion"]
    print(
        "data made again with 1 and 2 workers: "
        + ", ".join(f"{b} {'same' if v['same_content'] else 'DIFFERENT'} content" for b, v in data.items())
        + (
            f" (PyBullet with numpy at x86-64-v2: {'same' if c['pybullet_same_with_numpy_x86_64_v2'] else 'DIFFERENT'})"
            if c["pybullet_same_with_numpy_x86_64_v2"] is not None
            else ""
        )
        + "; "
        f"training at the same thread count: {'same' if same_threads else 'DIFFERENT'} weights; "
        f"1 against 2 threads: {'same' if across else 'different'} weights "
        f"(largest weight difference {train[2]['max_abs_weight_diff_vs_run0']:.3g} after {a.steps} steps) -> {a.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
