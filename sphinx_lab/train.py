"""Train a waypoint policy (SPHINX / Vanilla / Vanilla+AuxSP) on a hybrid dataset.

    sphinx-lab train waypoint teach --dataset data/can.h5 --policy.method sphinx --data.alpha 0.2 \\
        --seed 0 --out runs/can_sphinx

The first argument picks a preset of :data:`PRESETS` (``smoke``, ``teach`` — the default —, or
``paper``); every field of :class:`TrainConfig` and its nested parts (``data``, ``policy``,
``optim``) can then be overridden, e.g. ``--policy.n-layer 4 --optim.steps 2000``.

Recipe (paper appendix B and the authors' code): Adam, lr 1e-4, cosine decay to 0 over the whole
run, gradient clipping at norm 1, batch 64, an EMA of the weights whose decay anneals as
``min(1 − (1 + step)^−0.75, 0.9999)``; evaluation uses the EMA model.

Outputs in ``--out``:

* ``ckpt.pt`` — model, EMA, optimizer, step, the full config, the code version, the task name, the
  dataset's controller settings. Written atomically every ``ckpt_every`` steps and at the end.
* ``log.jsonl`` — one JSON line per ``log_every`` steps with the per-term losses.
* ``config.json`` and ``dataset.json`` (the sample counts of :meth:`WaypointDataset.describe`).

A run that finds ``ckpt.pt`` in ``--out`` resumes from it (same config required); a finished run
returns at once.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional

from sphinx_lab import io
from sphinx_lab.config import from_dict, pick_preset, preset_cli, to_dict
from sphinx_lab.data.waypoint_dataset import WaypointDataset, WaypointDatasetConfig, collate
from sphinx_lab.policies.waypoint import WaypointPolicy, WaypointPolicyConfig
from sphinx_lab.trainer import (  # noqa: F401 (re-exported: the loop's helpers were born here)
    OptimConfig,
    RunFields,
    code_version,
    cosine_lr,
    dataset_fingerprint,
    ema_decay,
    ema_update,
    fit,
    load_checkpoint,
    resolve_device,
    total_steps,
)


@dataclass
class TrainConfig(RunFields):
    """Training run of a waypoint policy: the dataset, the policy, the optimizer, the run."""

    dataset: str = "data/can.h5"
    """Hybrid HDF5 dataset (from `sphinx-lab generate`)."""
    out: str = "runs/waypoint"
    """Run directory: checkpoint, logs, config. An existing checkpoint here is resumed."""
    seed: int = 0
    """Seed of the weights init, batch order and augmentations."""
    data: WaypointDatasetConfig = field(default_factory=WaypointDatasetConfig)
    """How the dataset becomes samples: temporal augmentation alpha, augmentations, labels."""
    policy: WaypointPolicyConfig = field(default_factory=WaypointPolicyConfig)
    """The model: variant (method), size, points per cloud, loss weights, inference read-out."""
    optim: OptimConfig = field(default_factory=OptimConfig)
    """Optimizer, schedule, EMA and run length."""
    ckpt_every: int = 200
    """Write the checkpoint every N steps."""


PRESETS: Dict[str, TrainConfig] = {
    # the paper's (appendix B): 6 layers, 512 wide, 8 heads, 1024 points, lr 1e-4, 2000 epochs (a GPU preset)
    "paper": TrainConfig(),
    # a few minutes on 2 CPU cores (docs/presets.md, measured throughput: ~0.3 s per batch-64 step).
    # Attention-probability dropout off (on a CPU it makes attention ~4x slower); a 10x higher
    # learning rate because the model is small and the schedule ~15x shorter than the paper's;
    # position terms x1000 (metres^2 are ~1000x smaller than the salient cross-entropy's excess: at
    # x100 the teach model on Can reached 40 % after 1000 steps, at x1000 90 %; docs/presets.md).
    "teach": TrainConfig(
        policy=WaypointPolicyConfig(
            n_layer=3, n_embd=64, n_head=4, num_points=256, attn_dropout=0.0, position_loss_weight=1000.0
        ),
        optim=OptimConfig(lr=1e-3, epochs=None, steps=1000),
    ),
    # seconds, for tests and `make demo`
    "smoke": TrainConfig(
        policy=WaypointPolicyConfig(n_layer=1, n_embd=32, n_head=2, num_points=64, attn_dropout=0.0, position_loss_weight=100.0),
        optim=OptimConfig(lr=1e-3, epochs=None, steps=20),
    ),
}
"""The training presets, as config instances (see docs/presets.md). Pick one and override fields:
``preset("teach", dataset="data/can.h5", **{"policy.method": "vanilla"})`` in code, or
``sphinx-lab train waypoint teach --dataset data/can.h5 --policy.method vanilla``."""

PRESET_DESCRIPTIONS: Dict[str, str] = {
    "paper": "the paper's model and schedule (6 layers x 512, 1024 points, 2000 epochs): a GPU preset",
    "teach": "a small model trained 1000 steps: minutes on a CPU (Can SPHINX ~90 %)",
    "smoke": "a tiny model trained 20 steps: seconds, for tests",
}


def preset(name: str, **overrides) -> TrainConfig:
    """A fresh copy of preset ``name`` with dotted ``overrides`` set (``dataset=..., **{"optim.steps": 5}``)."""
    return pick_preset(PRESETS, name, overrides)


def policy_from_checkpoint(ckpt: dict, ema: bool = True, device="cpu") -> WaypointPolicy:
    """Rebuild the (EMA) policy stored in a checkpoint dict, in eval mode."""
    model = WaypointPolicy(from_dict(WaypointPolicyConfig, ckpt["policy_config"], strict=False))
    model.load_state_dict(ckpt["ema" if ema else "model"])
    return model.to(device).eval()


LATER_POLICY_FIELDS = {"point_features": "xyzrgb"}
"""Policy-config fields added after checkpoints existed, with the value every older checkpoint
means: :func:`checkpoint_policy_config` leaves a field out at that value, so a default model's
checkpoint (and its hash in the evaluation keys) is what it was before the field existed."""


def checkpoint_policy_config(pcfg: WaypointPolicyConfig) -> dict:
    """The policy config a checkpoint stores: every field, less :data:`LATER_POLICY_FIELDS` at
    their old value (:func:`policy_from_checkpoint` fills a missing field with its default)."""
    d = to_dict(pcfg)
    for k, v in LATER_POLICY_FIELDS.items():
        if d.get(k) == v:
            d.pop(k)
    return d


def run(cfg: TrainConfig) -> dict:
    """Train (or resume) one run; returns a summary dict (steps, final losses, wall time, paths).
    The loop, checkpoints and resume are :func:`sphinx_lab.trainer.fit`'s."""
    pcfg = cfg.policy
    ds = WaypointDataset(cfg.dataset, cfg.data, seed=cfg.seed, num_points=pcfg.num_points)
    return fit(
        cfg,
        lambda: WaypointPolicy(pcfg),
        ds,
        collate,
        kind="waypoint",
        policy_config=checkpoint_policy_config(pcfg),
        desc=f"train {pcfg.method}",
    )


def cli_config(argv: Optional[List[str]] = None, prog: str = "sphinx-lab train waypoint") -> TrainConfig:
    """Parse ``[PRESET] [--field value ...]`` into a :class:`TrainConfig` (see :func:`sphinx_lab.config.preset_cli`)."""
    return preset_cli(PRESETS, PRESET_DESCRIPTIONS, argv, prog, __doc__.split("\n\n")[0])


def main(argv: Optional[List[str]] = None) -> None:
    print(io.dumps(run(cli_config(argv))))


if __name__ == "__main__":
    main()
