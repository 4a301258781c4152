"""DP3: 3D Diffusion Policy on point clouds (Ze et al., 2024).

A dense-only policy like :mod:`sphinx_lab.policies.dp` (it runs the whole episode in dense mode,
at the demonstrations' speed), but it sees the fused, cropped point cloud (the table cut away by
the task's crop box) instead of images: ``observation = "cloud"`` makes the executor call
``sim.capture()`` for every chunk.

Read this file top to bottom:

1. :class:`DP3PolicyConfig` — the diffusion head's knobs with DP3's choices (``sample``
   prediction: the network outputs the clean chunk x0; 100 training and 10 DDIM steps), the point
   count, xyz-only or xyz + rgb, the encoder widths.
2. :class:`DP3Encoder` — DP3's small point encoder: a per-point MLP
   ``Linear 3 -> 64 -> 128 -> 256``, each with LayerNorm + ReLU, a max-pool over the points (so
   the encoding does not depend on their order), then ``Linear -> 64`` + LayerNorm.
3. :class:`DP3Policy` — the cloud feature (64) and a state MLP of the proprio ``(64, 64)`` form the
   condition (B, 128) of the shared :class:`~sphinx_lab.policies.baseline_common.DiffusionHead`.
4. :meth:`DP3Policy.predict` — observation -> chunk dict.

The mode column is labelled dense everywhere and returned as 1.0 (see :mod:`sphinx_lab.policies.dp`).
Deviation: observation horizon 1 (DP3 uses 2; the executor renders only when it calls the policy).
The points are farthest-point sampled once per observation from a fixed start
(:func:`~sphinx_lab.policies.baseline_common.encode_cloud`), in the dataset and at inference alike.

Shapes: B batch, N points, C point channels (3 xyz, or 6 with rgb), P proprio (10), H horizon, A = 8.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Optional, Tuple

import numpy as np
import torch
import torch.nn as nn

from sphinx_lab.data.format import MODE_DENSE
from sphinx_lab.errors import ConfigError
from sphinx_lab.policies import processor
from sphinx_lab.policies.baseline_common import DiffusionHead, DiffusionHeadConfig, encode_cloud
from sphinx_lab.policies.dense import Normalizer

# ----------------------------------------------------------------------------------------------
# 1. Configuration
# ----------------------------------------------------------------------------------------------


@dataclass
class DP3PolicyConfig(DiffusionHeadConfig):
    """3D Diffusion Policy: the point encoder, the state MLP and DP3's diffusion choices."""

    down_dims: Tuple[int, ...] = (512, 1024, 2048)
    """Channels of the UNet's levels (DP3: 512, 1024, 2048; its 'simple' variant: 128, 256, 384)."""
    prediction_type: str = "sample"
    """DP3 predicts the clean chunk x0 ('sample'), not the noise."""
    num_points: int = 512
    """N: points per cloud after farthest-point sampling (DP3: 512-1024; the SPHINX authors: 1024)."""
    use_rgb: bool = False
    """Feed xyz + rgb (6 channels) instead of xyz only (DP3: xyz only; the SPHINX authors' variant: xyz + rgb)."""
    point_dims: Tuple[int, ...] = (64, 128, 256)
    """Widths of the per-point MLP (DP3: 64, 128, 256), each Linear + LayerNorm + ReLU."""
    point_features: int = 64
    """Width of the cloud feature after the max-pool's Linear + LayerNorm (DP3: 64)."""
    state_dims: Tuple[int, ...] = (64, 64)
    """The proprio MLP: Linear + ReLU between its layers, none after the last (DP3: 64, 64)."""

    def __post_init__(self):
        self.point_dims = tuple(int(d) for d in self.point_dims)
        self.state_dims = tuple(int(d) for d in self.state_dims)
        if self.num_points < 1 or not self.point_dims or not self.state_dims or self.point_features < 1:
            raise ConfigError("policy.num_points and policy.point_features >= 1, point_dims and state_dims non-empty")
        if min(self.point_dims + self.state_dims) < 1:
            raise ConfigError(f"every width of policy.point_dims {self.point_dims} and state_dims {self.state_dims} must be >= 1")
        super().__post_init__()


# ----------------------------------------------------------------------------------------------
# 2. DP3's point encoder
# ----------------------------------------------------------------------------------------------


class DP3Encoder(nn.Module):
    """Points (B, N, C) -> cloud feature (B, D): per-point MLP with LayerNorm + ReLU, max over the
    points, Linear + LayerNorm."""

    def __init__(self, in_dim: int, dims: Tuple[int, ...], out_dim: int):
        super().__init__()
        layers, cin = [], in_dim
        for d in dims:
            layers += [nn.Linear(cin, d), nn.LayerNorm(d), nn.ReLU()]
            cin = d
        self.mlp = nn.Sequential(*layers)
        self.proj = nn.Sequential(nn.Linear(cin, out_dim), nn.LayerNorm(out_dim))

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        h = self.mlp(points)  # (B, N, dims[-1]), each point on its own
        return self.proj(h.max(dim=1).values)  # max-pool over N -> (B, dims[-1]) -> (B, D)


def state_mlp(in_dim: int, dims: Tuple[int, ...]) -> nn.Sequential:
    """Proprio (B, P) -> (B, dims[-1]): Linear layers with ReLU between them (none after the last)."""
    layers, cin = [], in_dim
    for i, d in enumerate(dims):
        layers.append(nn.Linear(cin, d))
        if i < len(dims) - 1:
            layers.append(nn.ReLU())
        cin = d
    return nn.Sequential(*layers)


# ----------------------------------------------------------------------------------------------
# 3. The policy
# ----------------------------------------------------------------------------------------------


class DP3Policy(nn.Module):
    """Point cloud + proprio -> a chunk of H 8-D actions (see the module docstring)."""

    observation = "cloud"
    """The executor passes ``sim.capture()`` (the fused cropped cloud) for every chunk."""

    def __init__(self, cfg: DP3PolicyConfig, stats: Optional[Dict[str, np.ndarray]] = None):
        super().__init__()
        self.cfg = cfg
        s = stats or {}
        P = cfg.dense_config().proprio_dim
        self.proprio_norm = Normalizer(P, s.get("proprio_min"), s.get("proprio_max"))
        self.point_encoder = DP3Encoder(6 if cfg.use_rgb else 3, cfg.point_dims, cfg.point_features)
        self.state_encoder = state_mlp(P, cfg.state_dims)
        self.head = DiffusionHead(cfg, cfg.point_features + cfg.state_dims[-1], stats)  # G = 64 + 64

    def condition(self, points: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        """Points (B, N, C) and proprio (B, P) -> the condition (B, D + state width)."""
        return torch.cat([self.point_encoder(points), self.state_encoder(self.proprio_norm.normalize(proprio))], dim=-1)

    def loss(self, batch: Dict[str, torch.Tensor], noise: Optional[torch.Tensor] = None, steps: Optional[torch.Tensor] = None):
        """The head's masked x0-MSE for a batch: points (B, N, C), proprio (B, P), action (B, H, A), valid (B, H)."""
        cond = self.condition(batch["points"], batch["proprio"])  # (B, G)
        return self.head.loss(batch["action"], batch["valid"], cond, noise, steps)

    # -- inference -----------------------------------------------------------------------------

    def encode_observation(self, obs) -> Dict[str, torch.Tensor]:
        """One observation (points_xyz, points_rgb, points_count, ee_pos, ee_quat, gripper) ->
        ``points`` (1, N, C) and ``proprio`` (1, P)."""
        cfg, dev = self.cfg, next(self.parameters()).device
        get = (lambda k: obs[k]) if isinstance(obs, dict) else (lambda k: getattr(obs, k))
        pts = encode_cloud(get("points_xyz"), get("points_rgb"), int(get("points_count")), cfg.num_points, cfg.use_rgb)
        prop = processor.encode_dense_proprio(get("ee_pos"), get("ee_quat"), get("gripper"))
        return {"points": torch.from_numpy(pts)[None].to(dev), "proprio": torch.from_numpy(prop)[None].to(dev)}

    @torch.no_grad()
    def predict(self, obs, rng: Optional[np.random.Generator] = None) -> Dict[str, np.ndarray]:
        """One chunk of actions from one observation: ``actions`` (H, 8) float64 (mode column 1.0),
        ``mode`` (H,), ``actions_normalized`` (H, 8). The same ``rng`` state gives the same chunk."""
        was_training = self.training
        self.eval()
        x = self.encode_observation(obs)
        out = self.head.predict_chunk(self.condition(x["points"], x["proprio"]), rng)
        self.train(was_training)
        out["actions"][:, 7] = float(MODE_DENSE)  # no mode in a plain diffusion policy
        out["mode"] = out["actions"][:, 7].copy()
        return out
