"""Benchmark: does the Square task's crop and camera change explain why this kit needs ~200 epochs?

    .venv/bin/python benchmarks/bench_square_earlier_crop.py

Issue 11's script reached 44/50 on a Robomimic-faithful Square at 136 epochs; this kit's `teach`
cell (`benchmarks/results/temporal_aug_teach/`, `square-sphinx-ta/seed0`) scores 23/50 at 140. That
script ran before "points where they matter" gave `square` its tight crop box and 192 px cameras
(docs/tasks.md). This benchmark trains that teach cell again, with its own training and evaluation
config read from the kept `cells.json`, on demos whose clouds come from the earlier crop box and
128 px cameras (what `square_wide` still uses), everything else unchanged: Robomimic's
distribution and geometry, the same demonstrator, the same 50 demo seeds and evaluation states.

It patches the registered `square` task's ``crop`` and ``cameras`` in this process, so it
generates, trains and evaluates in one process (no workers; the patch would not reach them), and it
writes its dataset under ``--work`` only. Writes ``benchmarks/results/square_earlier_crop.json``:
the successes, how episodes ended, the training length and loss, the reference cell's numbers and a
two-proportion test between the two.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from _cli import run_cli

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class EarlierCropConfig:
    """The teach Square SPHINX cell, trained and evaluated again on the earlier crop and cameras."""

    cells: str = "benchmarks/results/temporal_aug_teach/cells.json"
    """Kept cells file that holds the reference cell (its config and its result)."""
    cell: str = "square-sphinx-ta/seed0"
    """The reference cell-seed, ``<cell>/seed<k>``."""
    threads: int = 2
    """torch threads for training and evaluation."""
    work: str = "runs/bench/square_earlier_crop"
    """Scratch folder (dataset, model, evaluation); resumes where it stopped."""
    result: str = "benchmarks/results/square_earlier_crop.json"
    """Output file."""


def patch_square_to_earlier_crop() -> tuple:
    """Give the registered ``square`` task the earlier crop box and cameras (``square_wide``'s);
    returns the box."""
    import sphinx_lab.tasks._common as C
    from sphinx_lab import tasks

    cls = type(tasks.get("square"))
    cls.crop = lambda self: (C.CROP_MIN, C.CROP_MAX)
    cls.cameras = lambda self: C.cameras()
    return C.CROP_MIN, C.CROP_MAX


def main(cfg: EarlierCropConfig) -> dict:
    from sphinx_lab import evaluate, generate, io, train
    from sphinx_lab.ablation.cell import CellConfig
    from sphinx_lab.ablation.executors import set_threads
    from sphinx_lab.errors import ConfigError
    from sphinx_lab.stats import two_proportion_test, wilson

    kept = io.read_json(ROOT / cfg.cells)["cells"]
    if cfg.cell not in kept:
        raise ConfigError(f"{cfg.cells} has no cell-seed '{cfg.cell}'; pass --cell as one of: {', '.join(sorted(kept))}")
    ref = kept[cfg.cell]
    cell = CellConfig.from_dict(ref["cell"])
    if cell.task != "square" or cell.policy != "waypoint":
        raise ConfigError(f"--cell must be a Square waypoint cell (got {cell.task}/{cell.policy})")
    set_threads(cfg.threads)
    lo, hi = patch_square_to_earlier_crop()
    work = ROOT / cfg.work
    work.mkdir(parents=True, exist_ok=True)
    data = str(work / f"square_{cell.demos}demos_earlier_crop.h5")
    t0 = time.time()
    gen = generate.run(
        generate.GenerateConfig(
            task="square", backend=cell.backend, episodes=cell.demos, seed=cell.data_seed, out=data, workers=1, progress=False
        )
    )
    gen_s = time.time() - t0
    tcfg = dataclasses.replace(cell.train, dataset=data, out=str(work / "train"), progress=False, threads=cfg.threads)
    t1 = time.time()
    tr = train.run(tcfg)
    train_s = time.time() - t1
    ecfg = dataclasses.replace(cell.eval, ckpt=str(work / "train"), out=str(work / "eval"), progress=False, threads=cfg.threads)
    t2 = time.time()
    ev = evaluate.run(ecfg)
    eval_s = time.time() - t2
    k, n = int(ev["successes"]), int(ev["episodes"])
    k0, n0 = int(ref["successes"]), int(ref["num_episodes"])
    z, p = two_proportion_test(k, n, k0, n0)
    res = {
        "what": "the reference teach cell trained and evaluated again with the earlier Square crop box and 128 px cameras",
        "crop_min": list(lo),
        "crop_max": list(hi),
        "reference": {"cells": cfg.cells, "cell": cfg.cell, "successes": k0, "episodes": n0, "reasons": ref.get("reasons")},
        "earlier_crop": {
            "successes": k,
            "episodes": n,
            "wilson_95": list(wilson(k, n)),
            "reasons": ev.get("reasons"),
            "steps": tr["steps"],
            "steps_per_epoch": tr.get("steps_per_epoch"),
            "final": tr.get("final"),
        },
        "two_proportion": {"z": z, "p": p},
        "timing": {"gen_s": gen_s, "train_s": train_s, "eval_s": eval_s},
        "generation": gen,
        "threads": cfg.threads,
        "argv": sys.argv,
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    dest = ROOT / cfg.result
    io.write_json(dest, res)
    print(f"earlier crop: {k}/{n}; reference {cfg.cell}: {k0}/{n0} (p = {p:.2g}); wrote {dest}")
    return res


if __name__ == "__main__":
    run_cli(main, EarlierCropConfig)
