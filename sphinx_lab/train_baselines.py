"""Train the baselines: DP (images), DP3 (point clouds) and HYDRA (images, hybrid), one harness.

    sphinx-lab train dp teach --dataset data/can_rgb.h5 --out runs/can_dp        # needs --store-external-rgb data
    sphinx-lab train dp3 teach --dataset data/can.h5 --out runs/can_dp3
    sphinx-lab train hydra teach --dataset data/cup_stack_rgb.h5 --out runs/cup_stack_hydra
    sphinx-lab eval --ckpt runs/can_dp --backend pybullet                        # dense-only for DP / DP3, hybrid for HYDRA

All three share SPHINX's dense machinery (the diffusion head over ``ConditionalUnet1D``, the
dense dataset's chunks and normalisation), the same optimizer recipe as the dense policy (AdamW,
lr 1e-4, weight decay 1e-6, 500 warm-up steps then cosine decay, gradient clipping at 5, batch 64,
an EMA of the weights: ``sphinx_lab.train_dense``) and the same loop, checkpoints and resume
(:func:`sphinx_lab.trainer.fit`); evaluation uses the EMA model. So the table's gaps come from the
method. docs/baselines.md has the presets' measured speed.

The first argument picks a preset (``smoke``, ``teach`` — the default —, ``paper``); every field
can be overridden, e.g. ``--policy.down-dims 64 128 256 --optim.steps 2000``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List, Optional

from sphinx_lab import io
from sphinx_lab.config import from_dict, pick_preset, preset_cli, to_dict
from sphinx_lab.data.baseline_datasets import CloudDataset, MultiViewDataset
from sphinx_lab.data.dense_dataset import DenseDatasetConfig, collate
from sphinx_lab.errors import ConfigError
from sphinx_lab.policies.dp import DPPolicy, DPPolicyConfig
from sphinx_lab.policies.dp3 import DP3Policy, DP3PolicyConfig
from sphinx_lab.policies.hydra import HydraPolicy, HydraPolicyConfig
from sphinx_lab.train_dense import _dense_optim
from sphinx_lab.trainer import OptimConfig, RunFields, fit

# ----------------------------------------------------------------------------------------------
# Configs: the run fields every baseline shares, then one config per baseline
# ----------------------------------------------------------------------------------------------


@dataclass
class BaselineRunConfig(RunFields):
    """The run fields of every baseline (those :func:`sphinx_lab.trainer.fit` reads)."""

    dataset: str = "data/can.h5"
    """Hybrid HDF5 dataset (from `sphinx-lab generate`; DP and HYDRA need --store-external-rgb)."""
    out: str = "runs/baseline"
    """Run directory: checkpoint, logs, config. An existing checkpoint here is resumed."""
    seed: int = 0
    """Seed of the weights init, batch order, noise draws and augmentations."""
    optim: OptimConfig = field(default_factory=_dense_optim)
    """Optimizer, schedule, EMA and run length (the dense policy's recipe)."""


@dataclass
class DPTrainConfig(BaselineRunConfig):
    """Training run of DP (Diffusion Policy on the images of every camera)."""

    out: str = "runs/dp"
    """Run directory: checkpoint, logs, config. An existing checkpoint here is resumed."""
    data: DenseDatasetConfig = field(default_factory=DenseDatasetConfig)
    """The dense dataset's sampling (every step by default), random shift (applied to each view), normalisation."""
    policy: DPPolicyConfig = field(default_factory=DPPolicyConfig)
    """The model: cameras, per-view encoder, UNet, horizon, diffusion steps."""


@dataclass
class DP3TrainConfig(BaselineRunConfig):
    """Training run of DP3 (3D Diffusion Policy on the point cloud)."""

    out: str = "runs/dp3"
    """Run directory: checkpoint, logs, config. An existing checkpoint here is resumed."""
    data: DenseDatasetConfig = field(default_factory=lambda: DenseDatasetConfig(shift_pad=0))
    """The dense dataset's sampling and normalisation (no image: shift_pad must stay 0)."""
    policy: DP3PolicyConfig = field(default_factory=DP3PolicyConfig)
    """The model: points, xyz / rgb, point encoder, state MLP, UNet, sample prediction."""


@dataclass
class HydraDataConfig(DenseDatasetConfig):
    """HYDRA's samples: the dense dataset's (every step) plus the waypoint head's labels."""

    waypoint_alpha: float = 0.2
    """The waypoint head learns from the waypoint steps with (t − t')/k <= alpha (temporal
    augmentation, as every waypoint policy in the tables: 0.2)."""


@dataclass
class HydraTrainConfig(BaselineRunConfig):
    """Training run of HYDRA (shared image encoder; dense, waypoint and mode heads)."""

    out: str = "runs/hydra"
    """Run directory: checkpoint, logs, config. An existing checkpoint here is resumed."""
    data: HydraDataConfig = field(default_factory=HydraDataConfig)
    """The dense dataset's sampling, random shift and normalisation, and the waypoint labels' alpha."""
    policy: HydraPolicyConfig = field(default_factory=HydraPolicyConfig)
    """The model: cameras, shared encoder, UNet, loss weights."""


# ----------------------------------------------------------------------------------------------
# Presets. Parameter counts and s/step: benchmarks/results/baselines_speed.json, docs/baselines.md
# ----------------------------------------------------------------------------------------------

_TEACH_OPTIM = dict(lr=1e-3, batch_size=32, steps=3000, warmup_steps=200)
"""The dense teach preset's schedule (3000 steps of batch 32, lr 1e-3 for the ~80x shorter schedule, 200 warm-up
steps): the same steps as SPHINX's dense policy gets. ~0.3 s a step on one core for each teach model
(benchmarks/results/baselines_speed.json), so ~15-20 minutes per task."""
_SMOKE_OPTIM = dict(lr=1e-3, batch_size=16, steps=10, warmup_steps=0)
_SMALL_IMAGES = dict(image_size=64, encoder="conv", encoder_width=32, encoder_features=256, down_dims=(64, 128, 256))
"""teach: 64 px, the small GroupNorm conv net of width 32 per view, 256 features per view, UNet 64/128/256."""
_TINY_IMAGES = dict(image_size=32, encoder="conv", encoder_width=8, encoder_features=32, down_dims=(32, 64), step_embed_dim=32)

DP_PRESETS: Dict[str, DPTrainConfig] = {
    # Chi et al. / the SPHINX authors: three cameras, ResNet-18-GN per view at 96 px, UNet 256/512/1024: a GPU preset
    "paper": DPTrainConfig(),
    "teach": DPTrainConfig(
        data=DenseDatasetConfig(shift_pad=4), policy=DPPolicyConfig(**_SMALL_IMAGES), optim=_dense_optim(**_TEACH_OPTIM)
    ),
    "smoke": DPTrainConfig(
        data=DenseDatasetConfig(shift_pad=2),
        policy=DPPolicyConfig(**_TINY_IMAGES),
        optim=_dense_optim(**_SMOKE_OPTIM),
        log_every=1,
    ),
}
DP3_PRESETS: Dict[str, DP3TrainConfig] = {
    # the SPHINX authors' variant: xyz + rgb, 1024 points; DP3's UNet 512/1024/2048: a GPU preset
    "paper": DP3TrainConfig(policy=DP3PolicyConfig(num_points=1024, use_rgb=True)),
    # DP3's 'simple' UNet 128/256/384, xyz only, 512 points
    "teach": DP3TrainConfig(policy=DP3PolicyConfig(down_dims=(128, 256, 384)), optim=_dense_optim(**_TEACH_OPTIM)),
    "smoke": DP3TrainConfig(
        policy=DP3PolicyConfig(num_points=64, down_dims=(32, 64), step_embed_dim=32, point_dims=(16, 32), point_features=16),
        optim=_dense_optim(**_SMOKE_OPTIM),
        log_every=1,
    ),
}
HYDRA_PRESETS: Dict[str, HydraTrainConfig] = {
    # one ResNet-18-GN shared by the three views at 96 px, UNet 256/512/1024: a GPU preset
    "paper": HydraTrainConfig(),
    "teach": HydraTrainConfig(
        data=HydraDataConfig(shift_pad=4), policy=HydraPolicyConfig(**_SMALL_IMAGES), optim=_dense_optim(**_TEACH_OPTIM)
    ),
    "smoke": HydraTrainConfig(
        data=HydraDataConfig(shift_pad=2),
        policy=HydraPolicyConfig(**_TINY_IMAGES),
        optim=_dense_optim(**_SMOKE_OPTIM),
        log_every=1,
    ),
}

DESCRIPTIONS: Dict[str, Dict[str, str]] = {
    "dp": {
        "paper": "three cameras, ResNet-18-GN per view at 96 px, UNet 256/512/1024, 250k steps: a GPU preset",
        "teach": "three cameras at 64 px, a small conv encoder per view, UNet 64/128/256, 3000 steps: a CPU preset",
        "smoke": "a tiny model trained 10 steps: seconds, for tests",
    },
    "dp3": {
        "paper": "1024 points xyz + rgb (the SPHINX authors' variant), UNet 512/1024/2048, 250k steps: a GPU preset",
        "teach": "512 points xyz, DP3's simple UNet 128/256/384, 3000 steps: a CPU preset",
        "smoke": "a tiny model trained 10 steps: seconds, for tests",
    },
    "hydra": {
        "paper": "one ResNet-18-GN shared by three cameras at 96 px, UNet 256/512/1024, 250k steps: a GPU preset",
        "teach": "three cameras at 64 px, one shared small conv encoder, UNet 64/128/256, 3000 steps: a CPU preset",
        "smoke": "a tiny model trained 10 steps: seconds, for tests",
    },
}


# ----------------------------------------------------------------------------------------------
# One description per baseline: presets, dataset, model, loader
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Baseline:
    """Everything the harness needs to know about one baseline."""

    name: str
    config_class: type
    policy_config_class: type
    presets: Dict[str, Any]
    make_dataset: Callable[[Any], Any]
    make_model: Callable[[Any, Optional[dict]], Any]


def _multiview(cfg, dense_only: bool, alpha: Optional[float]) -> MultiViewDataset:
    p = cfg.policy
    return MultiViewDataset(
        cfg.dataset, cfg.data, cfg.seed, p.horizon, p.image_size, p.cameras, dense_only=dense_only, waypoint_alpha=alpha
    )


BASELINES: Dict[str, Baseline] = {
    "dp": Baseline("dp", DPTrainConfig, DPPolicyConfig, DP_PRESETS, lambda c: _multiview(c, True, None), DPPolicy),
    "dp3": Baseline(
        "dp3",
        DP3TrainConfig,
        DP3PolicyConfig,
        DP3_PRESETS,
        lambda c: CloudDataset(c.dataset, c.data, c.seed, c.policy.horizon, c.policy.num_points, c.policy.use_rgb),
        DP3Policy,
    ),
    "hydra": Baseline(
        "hydra",
        HydraTrainConfig,
        HydraPolicyConfig,
        HYDRA_PRESETS,
        lambda c: _multiview(c, False, c.data.waypoint_alpha),
        HydraPolicy,
    ),
}


def _baseline(name: str) -> Baseline:
    if name not in BASELINES:
        raise ConfigError(f"unknown baseline {name!r}; choose one of {', '.join(BASELINES)}")
    return BASELINES[name]


def preset(name: str, preset_name: str = "teach", **overrides):
    """A fresh copy of baseline ``name``'s preset ``preset_name`` with dotted ``overrides`` set,
    e.g. ``preset("dp", "smoke", dataset="data/can_rgb.h5", **{"optim.steps": 5})``."""
    return pick_preset(_baseline(name).presets, preset_name, overrides)


def make_dataset(name: str, cfg):
    """The run's dataset (horizon, image size, cameras or points from the policy config, their one home)."""
    return _baseline(name).make_dataset(cfg)


def run_baseline(name: str, cfg) -> dict:
    """Train (or resume) one run of baseline ``name``; returns :func:`sphinx_lab.trainer.fit`'s summary."""
    b = _baseline(name)
    ds = b.make_dataset(cfg)
    stats = ds.normalizer_stats()
    pcfg = cfg.policy
    return fit(cfg, lambda: b.make_model(pcfg, stats), ds, collate, kind=name, policy_config=to_dict(pcfg), desc=f"train {name}")


def load_policy(name: str, ckpt: dict, ema: bool = True, device="cpu"):
    """Rebuild the (EMA) policy of baseline ``name`` stored in a checkpoint dict, in eval mode
    (the normalisation statistics come back with the weights: they are buffers)."""
    b = _baseline(name)
    model = b.make_model(from_dict(b.policy_config_class, ckpt["policy_config"], strict=False), None)
    model.load_state_dict(ckpt["ema" if ema else "model"])
    return model.to(device).eval()


def from_cell(name: str) -> Callable[[Any], Any]:
    """``cell -> config`` for an ablation cell: the baseline's preset named like the cell's
    (``cell.preset``; ``teach`` when the baseline has no such preset) with the cell's seed. The
    ablation runner then sets dataset, out, progress and threads."""

    def build(cell):
        presets = _baseline(name).presets
        return preset(name, cell.preset if cell.preset in presets else "teach", seed=int(cell.seed))

    return build


# ----------------------------------------------------------------------------------------------
# The entry points the registry, evaluate.POLICY_LOADERS and the CLI name
# ----------------------------------------------------------------------------------------------


def run_dp(cfg: DPTrainConfig) -> dict:
    return run_baseline("dp", cfg)


def run_dp3(cfg: DP3TrainConfig) -> dict:
    return run_baseline("dp3", cfg)


def run_hydra(cfg: HydraTrainConfig) -> dict:
    return run_baseline("hydra", cfg)


def dp_policy_from_checkpoint(ckpt: dict, ema: bool = True, device="cpu") -> DPPolicy:
    return load_policy("dp", ckpt, ema, device)


def dp3_policy_from_checkpoint(ckpt: dict, ema: bool = True, device="cpu") -> DP3Policy:
    return load_policy("dp3", ckpt, ema, device)


def hydra_policy_from_checkpoint(ckpt: dict, ema: bool = True, device="cpu") -> HydraPolicy:
    return load_policy("hydra", ckpt, ema, device)


def _cli(name: str) -> Callable[[Optional[List[str]]], Any]:
    def cli(argv: Optional[List[str]] = None, prog: str = f"sphinx-lab train {name}"):
        """Parse ``[PRESET] [--field value ...]`` (see :func:`sphinx_lab.config.preset_cli`)."""
        return preset_cli(_baseline(name).presets, DESCRIPTIONS[name], argv, prog, __doc__.split("\n\n")[0])

    return cli


dp_cli_config, dp3_cli_config, hydra_cli_config = _cli("dp"), _cli("dp3"), _cli("hydra")


def main(argv: Optional[List[str]] = None) -> None:
    """``python -m sphinx_lab.train_baselines dp|dp3|hydra [PRESET] ...``."""
    import sys

    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in BASELINES:
        raise SystemExit(f"usage: python -m sphinx_lab.train_baselines {{{'|'.join(BASELINES)}}} [PRESET] [--field value ...]")
    name = argv.pop(0)
    print(io.dumps(run_baseline(name, _cli(name)(argv))))


if __name__ == "__main__":
    main()
