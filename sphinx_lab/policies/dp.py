"""DP: Diffusion Policy on images (Chi et al., 2023), the baseline as the SPHINX authors ran it.

A dense-only policy: it runs the whole episode in dense mode (the executor's
``HybridConfig.start_mode = 'dense'``), one chunk of H = 16 actions per call, the first 8 open-loop,
at the demonstrations' recorded speed (its actions are the recorded per-step deltas). It sees
every camera: the two external ones and the wrist camera (``observation = "cameras"``).

Read this file top to bottom:

1. :class:`DPPolicyConfig` — the diffusion head's knobs (:class:`DiffusionHeadConfig`, the same as
   SPHINX's dense policy) plus the cameras and the image encoder.
2. :class:`DPPolicy` — one image encoder *per view* (:class:`~sphinx_lab.policies.dense.WristEncoder`:
   ResNet-18 with GroupNorm, or the small GroupNorm conv net of the CPU presets), the views'
   features concatenated with the normalised proprio into the condition (B, V·F + P) of the shared
   :class:`~sphinx_lab.policies.baseline_common.DiffusionHead` (ε prediction, DDPM training with 100
   steps, DDIM inference with 10).
3. :meth:`DPPolicy.predict` — observation -> chunk dict ``{"actions": (H, 8), ...}``.

The mode dimension: a plain diffusion policy has none. The action stays 8-D (the executor's
format), its mode column is labelled dense everywhere (:class:`sphinx_lab.data.baseline_datasets.MultiViewDataset`
with ``dense_only``) and :meth:`DPPolicy.predict` returns it as exactly 1.0 (dense), so the episode
ends on success or at the task's step cap, never by a mode switch.

Deviation: observation horizon 1 (Chi et al. use 2): the executor renders only when it calls the
policy, every 8 steps, so the step before is not there to stack.

Shapes: B batch, V views, S image side, F features per view, P proprio (10), H horizon, A = 8.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Optional, Tuple

import numpy as np
import torch
import torch.nn as nn

from sphinx_lab.data.format import MODE_DENSE
from sphinx_lab.errors import ConfigError
from sphinx_lab.policies.baseline_common import DEFAULT_CAMERAS, DiffusionHead, DiffusionHeadConfig, camera_inputs
from sphinx_lab.policies.dense import Normalizer, WristEncoder

# ----------------------------------------------------------------------------------------------
# 1. Configuration
# ----------------------------------------------------------------------------------------------


@dataclass
class DPPolicyConfig(DiffusionHeadConfig):
    """Diffusion Policy on the images of several cameras (the diffusion fields are the dense policy's)."""

    cameras: Tuple[str, ...] = DEFAULT_CAMERAS
    """The views, in the order their features are concatenated: external camera names (their
    images are the dataset's ``rgb_<camera>`` fields) and 'wrist' (the SPHINX authors: both
    external cameras and the wrist camera)."""
    image_size: int = 96
    """Side S every view is resized to (pixels; SPHINX's dense policy: 96)."""
    encoder: str = "resnet18"
    """Per-view backbone: 'resnet18' (ResNet-18 with GroupNorm, Chi et al.) or 'conv' (the small
    GroupNorm conv net of the CPU presets)."""
    encoder_width: int = 64
    """Channels of the backbone's first stage (ResNet-18: 64)."""
    encoder_features: int = 512
    """F: features per view after the flattened feature map's Linear + LayerNorm + ReLU (512)."""

    def __post_init__(self):
        self.cameras = tuple(str(c) for c in self.cameras)
        if not self.cameras or len(set(self.cameras)) != len(self.cameras):
            raise ConfigError(f"policy.cameras must name distinct cameras, got {self.cameras}")
        super().__post_init__()


# ----------------------------------------------------------------------------------------------
# 2. The model
# ----------------------------------------------------------------------------------------------


class DPPolicy(nn.Module):
    """Images of V cameras + proprio -> a chunk of H 8-D actions (see the module docstring).

    ``stats``: the dataset's ``normalizer_stats()`` (action_min/max (8,), proprio_min/max (10,));
    None gives identity normalizers (``load_state_dict`` restores the saved ones)."""

    observation = "cameras"
    """The executor renders every camera for this policy (``sphinx_lab.hybrid.dense_observation``)."""

    def __init__(self, cfg: DPPolicyConfig, stats: Optional[Dict[str, np.ndarray]] = None):
        super().__init__()
        self.cfg = cfg
        s = stats or {}
        dcfg = cfg.dense_config()
        self.proprio_norm = Normalizer(dcfg.proprio_dim, s.get("proprio_min"), s.get("proprio_max"))
        self.encoders = nn.ModuleDict({c: WristEncoder(dcfg) for c in cfg.cameras})  # one encoder per view
        cond_dim = len(cfg.cameras) * cfg.encoder_features + dcfg.proprio_dim  # G = V·F + P
        self.head = DiffusionHead(cfg, cond_dim, stats)

    def condition(self, images: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        """Images (B, V, 3, S, S) in 0..1 and proprio (B, P) -> the condition (B, V·F + P)."""
        feats = [enc(images[:, v]) for v, enc in enumerate(self.encoders.values())]  # V x (B, F)
        return torch.cat([*feats, self.proprio_norm.normalize(proprio)], dim=-1)

    def loss(self, batch: Dict[str, torch.Tensor], noise: Optional[torch.Tensor] = None, steps: Optional[torch.Tensor] = None):
        """The head's masked ε-MSE for a batch: images (B, V, 3, S, S), proprio (B, P), action (B, H, A), valid (B, H)."""
        cond = self.condition(batch["images"], batch["proprio"])  # (B, G)
        return self.head.loss(batch["action"], batch["valid"], cond, noise, steps)

    # -- inference -----------------------------------------------------------------------------

    def encode_observation(self, obs) -> Dict[str, torch.Tensor]:
        """One observation -> ``images`` (1, V, 3, S, S) float in 0..1 and ``proprio`` (1, P)."""
        return camera_inputs(obs, self.cfg.cameras, self.cfg.image_size, next(self.parameters()).device)

    @torch.no_grad()
    def predict(self, obs, rng: Optional[np.random.Generator] = None) -> Dict[str, np.ndarray]:
        """One chunk of actions from one observation (an ``Observation`` with ``external_rgb`` and
        ``wrist_rgb``, or a dict with those keys and ee_pos, ee_quat, gripper).

        Returns ``actions`` (H, 8) float64 (Δpos, Δeuler, gripper, mode = 1.0: always dense),
        ``mode`` (H,) and ``actions_normalized`` (H, 8). The same ``rng`` state gives the same chunk."""
        was_training = self.training
        self.eval()
        x = self.encode_observation(obs)
        out = self.head.predict_chunk(self.condition(x["images"], x["proprio"]), rng)
        self.train(was_training)
        out["actions"][:, 7] = float(MODE_DENSE)  # no mode in a plain diffusion policy
        out["mode"] = out["actions"][:, 7].copy()
        return out
