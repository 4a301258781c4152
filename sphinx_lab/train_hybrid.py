"""Train a hybrid SPHINX bundle: the waypoint policy and the dense policy on the same dataset.

    sphinx-lab train hybrid teach --dataset data/cup_stack.h5 --out runs/cup_stack_hybrid
    sphinx-lab eval --ckpt runs/cup_stack_hybrid --backend pybullet     # the bundle: both policies

A bundle is a folder with two ordinary runs, ``waypoint/`` (``sphinx-lab train waypoint``) and
``dense/`` (``sphinx-lab train dense``), trained one after the other with the same seed;
``sphinx-lab eval --ckpt <bundle>`` finds both and runs the hybrid executor
(:mod:`sphinx_lab.hybrid`). Each part resumes on its own, so an interrupted bundle continues
where it stopped. Every field of both parts can be overridden: ``--waypoint.optim.steps 2000
--dense.policy.image-size 64``.
"""

from __future__ import annotations

import dataclasses
import os
import time
from dataclasses import dataclass, field
from typing import Dict, List, Optional

from sphinx_lab import io, train_dense
from sphinx_lab import train as train_waypoint
from sphinx_lab.config import pick_preset, preset_cli
from sphinx_lab.train import TrainConfig
from sphinx_lab.train_dense import DenseTrainConfig


@dataclass
class HybridTrainConfig:
    """A hybrid bundle: the waypoint and the dense policy, trained on one dataset."""

    dataset: str = "data/cup_stack.h5"
    """Hybrid HDF5 dataset (from `sphinx-lab generate`) with dense segments."""
    out: str = "runs/hybrid"
    """Bundle folder: ``<out>/waypoint`` and ``<out>/dense`` (each resumes on its own)."""
    seed: int = 0
    """Seed of both parts."""
    waypoint: TrainConfig = field(default_factory=TrainConfig)
    """The waypoint policy's training (its dataset, out and seed are set from the fields above)."""
    dense: DenseTrainConfig = field(default_factory=DenseTrainConfig)
    """The dense policy's training (its dataset, out and seed are set from the fields above)."""
    threads: Optional[int] = None
    """torch intra-op threads for both parts (None: torch's default)."""
    progress: bool = True
    """Show progress bars."""


PRESETS: Dict[str, HybridTrainConfig] = {
    name: HybridTrainConfig(waypoint=train_waypoint.PRESETS[name], dense=train_dense.PRESETS[name])
    for name in ("paper", "teach", "smoke")
}
"""The bundle presets: each part's preset of the same name."""

PRESET_DESCRIPTIONS: Dict[str, str] = {
    name: f"waypoint: {train_waypoint.PRESET_DESCRIPTIONS[name]}; dense: {train_dense.PRESET_DESCRIPTIONS[name]}"
    for name in PRESETS
}


def preset(name: str, **overrides) -> HybridTrainConfig:
    """A fresh copy of preset ``name`` with dotted ``overrides`` set."""
    return pick_preset(PRESETS, name, overrides)


def parts(cfg: HybridTrainConfig):
    """The two part configs with the bundle's dataset, folders, seed, threads and progress."""
    common = dict(dataset=cfg.dataset, seed=cfg.seed, threads=cfg.threads, progress=cfg.progress)
    wp = dataclasses.replace(cfg.waypoint, out=os.path.join(cfg.out, "waypoint"), **common)
    dn = dataclasses.replace(cfg.dense, out=os.path.join(cfg.out, "dense"), **common)
    return wp, dn


def run(cfg: HybridTrainConfig) -> dict:
    """Train (or resume) both parts; returns both summaries, with ``ckpt`` = the bundle folder."""
    wp, dn = parts(cfg)
    t0 = time.time()
    w = train_waypoint.run(wp)
    t1 = time.time()
    d = train_dense.run(dn)
    t2 = time.time()
    summary = {
        "out": cfg.out,
        "ckpt": cfg.out,
        "policy": "hybrid",
        "waypoint": w,
        "dense": d,
        "steps": {"waypoint": w["steps"], "dense": d["steps"]},
        "wall_s": t2 - t0,
        "phase_s": {"waypoint": t1 - t0, "dense": t2 - t1},
        # one digest when both parts read the same episodes (they do unless their max_episodes differ)
        "data_digest": w["data_digest"]
        if w["data_digest"] == d["data_digest"]
        else {"waypoint": w["data_digest"], "dense": d["data_digest"]},
        "threads": w["threads"],
        "torch": w["torch"],
    }
    io.write_json(os.path.join(cfg.out, "bundle.json"), {k: v for k, v in summary.items() if k not in ("waypoint", "dense")})
    return summary


def cli_config(argv: Optional[List[str]] = None, prog: str = "sphinx-lab train hybrid") -> HybridTrainConfig:
    """Parse ``[PRESET] [--field value ...]`` into a :class:`HybridTrainConfig`."""
    return preset_cli(PRESETS, PRESET_DESCRIPTIONS, argv, prog, __doc__.split("\n\n")[0])
