"""HYDRA (Belkhale et al., 2023) as the SPHINX authors ran it: one model, three heads, the hybrid executor.

HYDRA is SPHINX's closest relative: it also switches between waypoints and dense actions by a
predicted mode, with the same executor (:mod:`sphinx_lab.hybrid`). The difference is what it
sees and how it picks a waypoint: images of all three cameras through one shared encoder, and a
waypoint *regressed* by a linear head, where SPHINX classifies a salient point in a point cloud.

Read this file top to bottom:

1. :class:`HydraPolicyConfig` — the diffusion head's knobs, the cameras, the shared image
   encoder, the three losses' weights.
2. :class:`HydraPolicy` — one :class:`~sphinx_lab.policies.dense.WristEncoder` (ResNet-18 with
   GroupNorm, or the small conv net) shared by the V views; their features and the normalised
   proprio form the trunk feature z (B, V·F + P), read by three heads:

   * the dense head: the shared :class:`~sphinx_lab.policies.baseline_common.DiffusionHead`
     (ε prediction; the authors replaced HYDRA's MLP with a diffusion head for fairness), trained on
     every step's chunk exactly like SPHINX's dense policy (its 8th column the next-step mode);
   * the waypoint head: ``Linear(z -> 7)``: the segment's target position (3) and tool-Euler
     rotation (3), both min/max-normalised to [-1, 1] with the dataset's statistics, MSE, and a
     gripper logit (1), BCE; trained on the waypoint steps the temporal augmentation keeps (the
     waypoint dataset's labels, :mod:`sphinx_lab.data.waypoint_dataset`);
   * the mode head: ``Linear(z -> 3)``, cross-entropy on every step's mode label (the next step's
     mode, the last steps terminate: :func:`sphinx_lab.data.dense_dataset.mode_labels`).

3. :meth:`HydraPolicy.predict` — one call answers both of the executor's questions. The executor
   is given the *same* object as its waypoint policy and its dense policy (``POLICY_LOADERS`` role
   ``hybrid``), and calls ``predict(obs, rng)`` in either mode; so ``predict`` returns one dict with
   the waypoint keys (``mode``, ``pos``, ``quat``, ``euler``, ``gripper``, ``mode_probs``) *and* the
   dense chunk (``actions`` (H, 8)). The chunk's mode column is the mode head's class, repeated
   over the chunk: the mode head alone decides when to leave dense mode (the ModeBuffer sees its
   answer on each executed step), as in HYDRA. ``observation = "cameras"`` and
   ``needs_external_rgb = True`` make the executor render the external cameras in both modes.

Shapes: B batch, V views, S image side, F features per view, P proprio (10), G = V·F + P, H, A = 8.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Optional, Tuple

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from sphinx_lab import geometry
from sphinx_lab.errors import ConfigError
from sphinx_lab.policies.baseline_common import DEFAULT_CAMERAS, DiffusionHead, DiffusionHeadConfig, camera_inputs
from sphinx_lab.policies.dense import Normalizer, WristEncoder

POSE_DIM = 6
"""Waypoint pose: position (3) + tool-Euler xyz (3) (the waypoint dataset's ``target_pos`` / ``target_euler``)."""

# ----------------------------------------------------------------------------------------------
# 1. Configuration
# ----------------------------------------------------------------------------------------------


@dataclass
class HydraPolicyConfig(DiffusionHeadConfig):
    """HYDRA: a shared image encoder over every camera and dense, waypoint and mode heads."""

    cameras: Tuple[str, ...] = DEFAULT_CAMERAS
    """The views, in the order their features are concatenated ('wrist' or an external camera's name)."""
    image_size: int = 96
    """Side S every view is resized to (pixels)."""
    encoder: str = "resnet18"
    """The shared backbone: 'resnet18' (ResNet-18 with GroupNorm) or 'conv' (the CPU presets' small net)."""
    encoder_width: int = 64
    """Channels of the backbone's first stage (ResNet-18: 64)."""
    encoder_features: int = 512
    """F: features per view (Linear + LayerNorm + ReLU after the flattened feature map)."""
    waypoint_weight: float = 1.0
    """Weight of the waypoint pose MSE (normalised units) in the total loss."""
    gripper_weight: float = 1.0
    """Weight of the waypoint gripper BCE."""
    mode_weight: float = 1.0
    """Weight of the mode cross-entropy."""

    def __post_init__(self):
        self.cameras = tuple(str(c) for c in self.cameras)
        if not self.cameras or len(set(self.cameras)) != len(self.cameras):
            raise ConfigError(f"policy.cameras must name distinct cameras, got {self.cameras}")
        if min(self.waypoint_weight, self.gripper_weight, self.mode_weight) < 0:
            raise ConfigError("policy.waypoint_weight, gripper_weight and mode_weight must be >= 0")
        super().__post_init__()


# ----------------------------------------------------------------------------------------------
# 2. The model
# ----------------------------------------------------------------------------------------------


class HydraPolicy(nn.Module):
    """Images of V cameras + proprio -> dense chunk, waypoint and mode (see the module docstring).

    ``stats``: the dataset's ``normalizer_stats()``: action_min/max (8,), proprio_min/max (10,)
    and waypoint_min/max (6,) (position and tool-Euler of the waypoint targets)."""

    observation = "cameras"
    """In dense mode the executor renders every camera for this policy."""
    needs_external_rgb = True
    """In waypoint mode the executor's ``sim.capture()`` must carry the external cameras' images."""

    def __init__(self, cfg: HydraPolicyConfig, stats: Optional[Dict[str, np.ndarray]] = None):
        super().__init__()
        self.cfg = cfg
        s = stats or {}
        dcfg = cfg.dense_config()
        self.proprio_norm = Normalizer(dcfg.proprio_dim, s.get("proprio_min"), s.get("proprio_max"))
        self.waypoint_norm = Normalizer(POSE_DIM, s.get("waypoint_min"), s.get("waypoint_max"))
        self.encoder = WristEncoder(dcfg)  # one encoder, shared by every view
        G = len(cfg.cameras) * cfg.encoder_features + dcfg.proprio_dim
        self.dense_head = DiffusionHead(cfg, G, stats)
        self.waypoint_head = nn.Linear(G, POSE_DIM + 1)  # pose (6, normalised) + gripper logit (1)
        self.mode_head = nn.Linear(G, 3)  # waypoint / dense / terminate logits

    def trunk(self, images: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        """Images (B, V, 3, S, S) in 0..1 and proprio (B, P) -> z (B, V·F + P)."""
        B, V = images.shape[:2]
        feats = self.encoder(images.flatten(0, 1))  # (B·V, F): the same weights for every view
        return torch.cat([feats.reshape(B, V * feats.shape[1]), self.proprio_norm.normalize(proprio)], dim=-1)

    def heads(self, z: torch.Tensor) -> Dict[str, torch.Tensor]:
        """z (B, G) -> ``pose`` (B, 6) normalised, ``gripper_logit`` (B,), ``mode_logit`` (B, 3)."""
        wp = self.waypoint_head(z)  # (B, 7)
        return {"pose": wp[:, :POSE_DIM], "gripper_logit": wp[:, POSE_DIM], "mode_logit": self.mode_head(z)}

    def loss(self, batch: Dict[str, torch.Tensor], noise: Optional[torch.Tensor] = None, steps: Optional[torch.Tensor] = None):
        """Total loss and its terms for a batch.

        ``batch``: images (B, V, 3, S, S), proprio (B, P), action (B, H, A), valid (B, H) (the dense
        head), mode (B,) (the mode head), wp_pose (B, 6) physical, wp_gripper (B,) 0/1 and wp_valid
        (B,) 0/1 (the waypoint head: only where wp_valid is 1)."""
        z = self.trunk(batch["images"], batch["proprio"])  # (B, G)
        dense, terms = self.dense_head.loss(batch["action"], batch["valid"], z, noise, steps)
        out = self.heads(z)
        w = batch["wp_valid"].float()  # (B,)
        n_wp = w.sum().clamp_min(1.0)
        target = self.waypoint_norm.normalize(batch["wp_pose"])  # (B, 6) in [-1, 1]
        pose = (((out["pose"] - target) ** 2).mean(dim=1) * w).sum() / n_wp
        bce = F.binary_cross_entropy_with_logits(out["gripper_logit"], batch["wp_gripper"].float(), reduction="none")
        grip = (bce * w).sum() / n_wp
        mode = F.cross_entropy(out["mode_logit"], batch["mode"].long())
        c = self.cfg
        loss = dense + c.waypoint_weight * pose + c.gripper_weight * grip + c.mode_weight * mode
        return loss, {**terms, "dense": dense, "waypoint_pose": pose, "waypoint_gripper": grip, "mode": mode}

    # -- inference -----------------------------------------------------------------------------

    def encode_observation(self, obs) -> Dict[str, torch.Tensor]:
        """One observation -> ``images`` (1, V, 3, S, S) float in 0..1 and ``proprio`` (1, P) (as DP's)."""
        return camera_inputs(obs, self.cfg.cameras, self.cfg.image_size, next(self.parameters()).device)

    @torch.no_grad()
    def predict(self, obs, rng: Optional[np.random.Generator] = None) -> Dict[str, object]:
        """Both of the executor's answers from one observation (every camera's image, ee pose, gripper).

        Waypoint keys: ``mode`` (int: 0 waypoint, 1 dense, 2 terminate), ``mode_probs`` (3,),
        ``pos`` (3,), ``euler`` (3,) tool-Euler, ``quat`` (4,) wxyz, ``gripper`` (1.0 / 0.0),
        ``gripper_prob``. Dense keys: ``actions`` (H, 8) float64 whose mode column is ``mode``,
        ``actions_normalized`` (H, 8), ``chunk_mode`` (H,) the diffusion head's own mode column
        (for inspection). The same ``rng`` state gives the same answer."""
        was_training = self.training
        self.eval()
        x = self.encode_observation(obs)
        z = self.trunk(x["images"], x["proprio"])  # (1, G)
        h = self.heads(z)
        out: Dict[str, object] = self.dense_head.predict_chunk(z, rng)
        self.train(was_training)
        pose = self.waypoint_norm.unnormalize(h["pose"][0]).double().cpu().numpy()  # (6,)
        probs = torch.softmax(h["mode_logit"][0].double(), dim=-1).cpu().numpy()  # (3,)
        mode = int(np.argmax(probs))
        gp = float(torch.sigmoid(h["gripper_logit"][0].double()))
        quat = geometry.tool_euler_to_quat(pose[3:])
        actions = out["actions"]
        out["chunk_mode"] = actions[:, 7].copy()
        actions[:, 7] = float(mode)  # the mode head decides in dense mode too
        out.update(
            mode=mode,
            mode_probs=probs,
            pos=pose[:3].copy(),
            quat=quat,
            euler=geometry.tool_euler(quat),
            gripper=1.0 if gp >= 0.5 else 0.0,
            gripper_prob=gp,
        )
        return out
