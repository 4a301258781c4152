"""Train the dense diffusion policy (SPHINX's dense mode) on a hybrid dataset.

    sphinx-lab train dense teach --dataset data/can.h5 --seed 0 --out runs/can_dense

The first argument picks a preset of :data:`PRESETS` (``smoke``, ``teach`` — the default —, or
``paper``); every field of :class:`DenseTrainConfig` and its nested parts (``data``, ``policy``,
``optim``) can then be overridden, e.g. ``--policy.down-dims 64 128 256 --optim.steps 2000``.

Recipe (paper appendix B and the authors' code, after Chi et al.'s diffusion policy): AdamW,
lr 1e-4, weight decay 1e-6, 500 linear warm-up steps then cosine decay to 0, gradient clipping at
norm 5, batch 64, an EMA of the weights (decay ``min(1 − (1 + step)^−0.75, 0.9999)``), ~250k
steps; evaluation uses the EMA model. The loop, checkpoints and resume are
:func:`sphinx_lab.trainer.fit`'s, shared with the waypoint policy.

Outputs in ``--out``: ``ckpt.pt`` (model and EMA with the normalisation statistics as buffers,
optimizer, step, configs), ``log.jsonl``, ``config.json`` and ``dataset.json``
(:meth:`DenseDataset.describe`, with the normalisation statistics). A run that finds ``ckpt.pt``
in ``--out`` resumes from it (same config required); a finished run returns at once.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional

from sphinx_lab import io
from sphinx_lab.config import from_dict, pick_preset, preset_cli, to_dict
from sphinx_lab.data.dense_dataset import DenseDataset, DenseDatasetConfig, collate
from sphinx_lab.policies.dense import DensePolicy, DensePolicyConfig
from sphinx_lab.trainer import OptimConfig, RunFields, fit


def _dense_optim(**kw) -> OptimConfig:
    """The dense policy's optimizer recipe (paper appendix B), with ``kw`` overriding it."""
    base = dict(
        lr=1e-4, batch_size=64, grad_clip=5.0, epochs=None, steps=250_000, optimizer="adamw", weight_decay=1e-6, warmup_steps=500
    )
    return OptimConfig(**{**base, **kw})


@dataclass
class DenseTrainConfig(RunFields):
    """Training run of the dense diffusion policy: the dataset, the policy, the optimizer, the run."""

    dataset: str = "data/can.h5"
    """Hybrid HDF5 dataset (from `sphinx-lab generate`); its wrist images are the policy's input."""
    out: str = "runs/dense"
    """Run directory: checkpoint, logs, config. An existing checkpoint here is resumed."""
    seed: int = 0
    """Seed of the weights init, batch order, noise draws and augmentations."""
    data: DenseDatasetConfig = field(default_factory=DenseDatasetConfig)
    """How the dataset becomes samples: which steps, the terminate tail, random shift, normalisation."""
    policy: DensePolicyConfig = field(default_factory=DensePolicyConfig)
    """The model: image size, encoder, UNet, horizon, diffusion steps."""
    optim: OptimConfig = field(default_factory=_dense_optim)
    """Optimizer, schedule, EMA and run length."""


PRESETS: Dict[str, DenseTrainConfig] = {
    # the paper's (appendix B): ResNet-18-GN at 96 px, UNet 256/512/1024, 84 M parameters, batch 64,
    # 250k steps: a GPU preset (one CPU training step of this model takes ~5 s).
    "paper": DenseTrainConfig(),
    # ~10 minutes on a 2-core CPU. 64 px images (shift pad 4, the paper's 6 scaled), the small conv
    # encoder of width 32, UNet 64/128/256: 8.8 M parameters. Measured on a 2-core machine, one
    # thread: 0.16 s per batch-32 step of forward + backward + AdamW when idle;
    # benchmarks/results/dense_speed.json (load average ~4.7 from other jobs): 0.26 s bare, 0.30 s
    # through the trainer (1.17x). lr 1e-3, not the paper's 1e-4, for the ~80x shorter schedule:
    # after 400 steps on synthetic data the loss was 0.10 at 1e-3 and 0.17 at 3e-4; 200 warm-up steps.
    "teach": DenseTrainConfig(
        data=DenseDatasetConfig(shift_pad=4),
        policy=DensePolicyConfig(image_size=64, encoder="conv", encoder_width=32, down_dims=(64, 128, 256)),
        optim=_dense_optim(lr=1e-3, batch_size=32, steps=3000, warmup_steps=200),
    ),
    # seconds, for tests and `make demo`: 32 px, a width-8 conv encoder, UNet 32/64 (0.3 M parameters), 10 steps
    "smoke": DenseTrainConfig(
        data=DenseDatasetConfig(shift_pad=2),
        policy=DensePolicyConfig(
            image_size=32, encoder="conv", encoder_width=8, encoder_features=32, down_dims=(32, 64), step_embed_dim=32
        ),
        optim=_dense_optim(lr=1e-3, batch_size=16, steps=10, warmup_steps=0),
        log_every=1,
    ),
}
"""The training presets, as config instances. Pick one and override fields:
``preset("teach", dataset="data/can.h5", **{"optim.steps": 500})`` in code, or
``sphinx-lab train dense teach --dataset data/can.h5 --optim.steps 500``."""

PRESET_DESCRIPTIONS: Dict[str, str] = {
    "paper": "the paper's model and schedule (ResNet-18-GN, 96 px, UNet 256/512/1024, 250k steps): a GPU preset",
    "teach": "a 9 M-parameter model (64 px, small conv encoder) trained 3000 steps: ~10 minutes on a CPU",
    "smoke": "a tiny model trained 10 steps: seconds, for tests",
}


def preset(name: str, **overrides) -> DenseTrainConfig:
    """A fresh copy of preset ``name`` with dotted ``overrides`` set (``dataset=..., **{"optim.steps": 5}``)."""
    return pick_preset(PRESETS, name, overrides)


def policy_from_checkpoint(ckpt: dict, ema: bool = True, device="cpu") -> DensePolicy:
    """Rebuild the (EMA) dense policy stored in a checkpoint dict, in eval mode (the normalisation
    statistics come back with the weights: they are buffers of the model)."""
    model = DensePolicy(from_dict(DensePolicyConfig, ckpt["policy_config"], strict=False))
    model.load_state_dict(ckpt["ema" if ema else "model"])
    return model.to(device).eval()


def make_dataset(cfg: DenseTrainConfig) -> DenseDataset:
    """The run's dataset (horizon and image size from the policy config, their one home)."""
    return DenseDataset(cfg.dataset, cfg.data, seed=cfg.seed, horizon=cfg.policy.horizon, image_size=cfg.policy.image_size)


def run(cfg: DenseTrainConfig) -> dict:
    """Train (or resume) one run; returns a summary dict (steps, final losses, wall time, paths)."""
    pcfg = cfg.policy
    ds = make_dataset(cfg)
    stats = ds.normalizer_stats()
    return fit(cfg, lambda: DensePolicy(pcfg, stats), ds, collate, kind="dense", policy_config=to_dict(pcfg), desc="train dense")


def cli_config(argv: Optional[List[str]] = None, prog: str = "sphinx-lab train dense") -> DenseTrainConfig:
    """Parse ``[PRESET] [--field value ...]`` into a :class:`DenseTrainConfig` (see :func:`sphinx_lab.config.preset_cli`)."""
    return preset_cli(PRESETS, PRESET_DESCRIPTIONS, argv, prog, __doc__.split("\n\n")[0])


def main(argv: Optional[List[str]] = None) -> None:
    print(io.dumps(run(cli_config(argv))))


if __name__ == "__main__":
    main()
