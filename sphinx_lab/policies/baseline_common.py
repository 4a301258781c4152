"""What the DP, DP3 and HYDRA baselines share: observation processing and one diffusion head.

The three baselines (:mod:`sphinx_lab.policies.dp`, :mod:`~sphinx_lab.policies.dp3`,
:mod:`~sphinx_lab.policies.hydra`) differ only in what they see and how they encode it; the action
model is the same for all of them, and it is SPHINX's own dense machinery
(:mod:`sphinx_lab.policies.dense`): its :class:`~sphinx_lab.policies.dense.ConditionalUnet1D`
(FiLM-conditioned 1-D UNet), its :class:`~sphinx_lab.policies.dense.Normalizer`, its schedules and
:func:`~sphinx_lab.policies.dense.ddim_step`. So a gap in a table comes from the observation and
the method, not from the plumbing.

Read this file top to bottom:

1. Observation processing, shared by the datasets (:mod:`sphinx_lab.data.baseline_datasets`) and
   the policies' ``predict`` so training and inference see the same tensors:
   :func:`read_camera_images` / :func:`encode_views` (several cameras -> (V, 3, S, S) uint8),
   :func:`camera_inputs` (one observation -> the image policies' input tensors) and
   :func:`encode_cloud` (a stored or captured cloud -> FPS'd (N, 3) or (N, 6) float32).
2. :class:`DiffusionHeadConfig` — the diffusion knobs (the UNet, horizon, schedule) and the
   prediction type: ``epsilon`` (Chi et al., SPHINX's dense policy) or ``sample`` (DP3: the network
   outputs the clean chunk x0). The baseline configs subclass it.
3. :class:`DiffusionHead` — normalised chunk, masked MSE against ε or x0, DDIM sampling.

Shapes: B batch, V views, S image side, N points, H horizon (16), A action dim (8), G condition width.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any, Dict, Optional, Sequence, Tuple

import numpy as np
import torch
import torch.nn as nn

from sphinx_lab import geometry
from sphinx_lab.errors import ConfigError
from sphinx_lab.policies import processor
from sphinx_lab.policies.dense import ConditionalUnet1D, DensePolicyConfig, Normalizer, ddim_step, repeat_last_valid

# ----------------------------------------------------------------------------------------------
# 1. Observation processing (the datasets and predict share these functions)
# ----------------------------------------------------------------------------------------------

WRIST = "wrist"
"""The name the baselines give the wrist camera in their ``cameras`` list (its image is
``Observation.wrist_rgb`` / the dataset's ``wrist_rgb``; every other name is an external camera,
``Observation.external_rgb[name]`` / the dataset's ``rgb_<name>``)."""
DEFAULT_CAMERAS = ("cam_left", "cam_right", WRIST)
"""The two external cameras of every task and the wrist camera (DP and HYDRA as the SPHINX authors ran them)."""


def _get(obs: Any, key: str):
    return obs.get(key) if isinstance(obs, dict) else getattr(obs, key, None)


def read_camera_images(obs: Any, cameras: Sequence[str]) -> Dict[str, np.ndarray]:
    """The (H, W, 3) uint8 image of each camera of ``cameras`` in an observation (an
    :class:`~sphinx_lab.sim.base.Observation` or a dict with ``wrist_rgb`` / ``external_rgb``)."""
    ext = _get(obs, "external_rgb") or {}
    out = {}
    for c in cameras:
        img = _get(obs, "wrist_rgb") if c == WRIST else ext.get(c)
        if img is None or np.asarray(img).ndim != 3:
            raise ValueError(
                f"the policy needs the image of camera '{c}' and the observation has none; the executor renders the "
                "external cameras for a policy whose `observation` is 'cameras' (SimConfig.external_rgb for captures)"
            )
        out[c] = np.asarray(img)
    return out


def encode_views(images: Dict[str, np.ndarray], cameras: Sequence[str], size: int) -> np.ndarray:
    """Images by camera name, each (..., H, W, 3) uint8 -> (..., V, 3, size, size) uint8, in the order
    of ``cameras`` (resized by :func:`sphinx_lab.policies.processor.resize_wrist`, the dense policy's resizer)."""
    return np.stack([processor.resize_wrist(images[c], size) for c in cameras], axis=-4)


def camera_inputs(obs: Any, cameras: Sequence[str], size: int, device=None) -> Dict[str, torch.Tensor]:
    """One observation -> the image policies' inputs: ``images`` (1, V, 3, S, S) float32 in 0..1 and
    ``proprio`` (1, 10) (the dense policy's proprio, :func:`sphinx_lab.policies.processor.encode_dense_proprio`)."""
    views = encode_views(read_camera_images(obs, cameras), cameras, size)  # (V, 3, S, S) uint8
    prop = processor.encode_dense_proprio(_get(obs, "ee_pos"), _get(obs, "ee_quat"), _get(obs, "gripper"))  # (10,)
    return {
        "images": torch.from_numpy(processor.wrist_to_float(views))[None].to(device),
        "proprio": torch.from_numpy(prop)[None].to(device),
    }


def encode_cloud(points_xyz, points_rgb, points_count: int, num_points: int, use_rgb: bool) -> np.ndarray:
    """One cloud -> (num_points, 3) xyz or (num_points, 6) xyz + rgb in 0..1, float32.

    The real points (the first ``points_count``) are farthest-point sampled to ``num_points`` from
    a fixed start (:func:`sphinx_lab.geometry.fps` without an rng), as DP3 preprocesses its clouds
    once; world metres, no normalisation. The cloud is already cropped to the task's workspace
    (the table cut away) by the backend."""
    count = int(points_count)
    if count < 1:
        raise ValueError("got an empty point cloud (points_count = 0); check the task's crop box and cameras")
    xyz = np.asarray(points_xyz, np.float32)[:count]  # (M, 3)
    idx = geometry.fps(xyz, num_points)  # (N,)
    if not use_rgb:
        return np.ascontiguousarray(xyz[idx])
    rgb = np.asarray(points_rgb)[:count][idx].astype(np.float32) / 255.0
    return np.concatenate([xyz[idx], rgb], axis=1)  # (N, 6)


# ----------------------------------------------------------------------------------------------
# 2. Configuration of the diffusion head (the baselines' configs subclass it)
# ----------------------------------------------------------------------------------------------

PREDICTION_TYPES = ("epsilon", "sample")


@dataclass
class DiffusionHeadConfig:
    """The diffusion action head: the UNet, the chunk, the noise schedule, what the network predicts."""

    down_dims: Tuple[int, ...] = (256, 512, 1024)
    """Channels of the UNet's levels (Chi et al. and SPHINX's dense policy: 256, 512, 1024)."""
    kernel_size: int = 5
    """Temporal kernel of the UNet's convolutions (5)."""
    n_groups: int = 8
    """GroupNorm groups in the UNet (8); must divide every entry of down_dims."""
    step_embed_dim: int = 128
    """Width of the diffusion-step embedding (128)."""
    horizon: int = 16
    """H: actions predicted per call (16); divisible by 2^(len(down_dims) - 1)."""
    action_steps: int = 8
    """Actions of a chunk the executor runs before the next call (8; ``HybridConfig.action_steps`` is what runs)."""
    train_steps: int = 100
    """Diffusion steps of the training noise schedule (100)."""
    inference_steps: int = 10
    """DDIM steps at inference (10); must divide train_steps."""
    beta_schedule: str = "squaredcos_cap_v2"
    """The noise schedule (diffusers' name)."""
    clip_sample: bool = True
    """Clip the predicted clean chunk to [-1, 1] at every DDIM step."""
    prediction_type: str = "epsilon"
    """What the UNet outputs: 'epsilon' (the noise; Chi et al.) or 'sample' (the clean chunk x0; DP3)."""

    def __post_init__(self):
        self.down_dims = tuple(int(d) for d in self.down_dims)
        if self.prediction_type not in PREDICTION_TYPES:
            raise ConfigError(f"policy.prediction_type must be one of {PREDICTION_TYPES}, got {self.prediction_type!r}")
        self.dense_config()  # the dense policy's checks of every shared field (UNet, horizon, schedule, image)

    def dense_config(self) -> DensePolicyConfig:
        """The fields this config shares with :class:`~sphinx_lab.policies.dense.DensePolicyConfig`
        as one (what ``ConditionalUnet1D`` and ``WristEncoder`` take); building it runs its checks."""
        names = {f.name for f in fields(DensePolicyConfig)}
        return DensePolicyConfig(**{f.name: getattr(self, f.name) for f in fields(self) if f.name in names})

    def to_dict(self) -> dict:
        return asdict(self)


# ----------------------------------------------------------------------------------------------
# 3. The head: normalised chunk, masked MSE on ε or x0, DDIM sampling
# ----------------------------------------------------------------------------------------------


class DiffusionHead(nn.Module):
    """Action chunks (B, H, 8) given an observation condition (B, G), by conditional diffusion.

    ``stats``: the dataset's ``normalizer_stats()`` (``action_min``/``action_max`` (8,)); None gives
    the identity (``load_state_dict`` then restores the saved buffers)."""

    def __init__(self, cfg: DiffusionHeadConfig, cond_dim: int, stats: Optional[Dict[str, np.ndarray]] = None):
        super().__init__()
        from diffusers import DDIMScheduler, DDPMScheduler

        self.cfg = cfg
        dcfg = cfg.dense_config()
        s = stats or {}
        self.action_dim = dcfg.action_dim
        self.action_norm = Normalizer(dcfg.action_dim, s.get("action_min"), s.get("action_max"))
        self.unet = ConditionalUnet1D(dcfg, cond_dim)
        sched = dict(num_train_timesteps=cfg.train_steps, beta_schedule=cfg.beta_schedule, clip_sample=cfg.clip_sample)
        self.noise_scheduler = DDPMScheduler(**sched, prediction_type=cfg.prediction_type)
        self.ddim = DDIMScheduler(**sched, prediction_type=cfg.prediction_type, set_alpha_to_one=True, steps_offset=0)

    def loss(
        self,
        action: torch.Tensor,
        valid: torch.Tensor,
        cond: torch.Tensor,
        noise: Optional[torch.Tensor] = None,
        steps: Optional[torch.Tensor] = None,
    ):
        """Masked MSE of the UNet's output against its target: the noise ε (``epsilon``) or the
        normalised clean chunk x0 (``sample``); returns (loss, per-part terms).

        ``action`` (B, H, 8) physical units, ``valid`` (B, H) prefix mask, ``cond`` (B, G);
        ``noise`` (B, H, 8) and ``steps`` (B,) default to fresh draws (tests pass fixed ones)."""
        valid = valid.float()  # (B, H)
        x0 = self.action_norm.normalize(repeat_last_valid(action, valid))  # (B, H, A) in [-1, 1]
        noise = torch.randn_like(x0) if noise is None else noise  # ε ~ N(0, I)
        k = torch.randint(0, self.cfg.train_steps, (x0.shape[0],), device=x0.device) if steps is None else steps  # (B,)
        x_k = self.noise_scheduler.add_noise(x0, noise, k)  # sqrt(ᾱ_k) x0 + sqrt(1 - ᾱ_k) ε
        target = noise if self.cfg.prediction_type == "epsilon" else x0
        err = (self.unet(x_k, k, cond) - target) ** 2 * valid[..., None]  # (B, H, A), 0 past the end
        n = valid.sum().clamp_min(1.0)
        loss = err.sum() / (n * err.shape[2])
        parts = {"diff_pose": slice(0, 6), "diff_gripper": slice(6, 7), "diff_mode": slice(7, 8)}
        return loss, {name: err[..., sl].sum() / (n * (sl.stop - sl.start)) for name, sl in parts.items()}

    @torch.no_grad()
    def sample(self, cond: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        """DDIM from pure noise (drawn with ``gen``) in ``inference_steps`` deterministic steps:
        the normalised chunk (B, H, 8) in [-1, 1].

        With ``sample`` prediction the UNet's output is x0 itself; the ε it implies,
        ``(x_k − sqrt(ᾱ_k) x0) / sqrt(1 − ᾱ_k)``, goes into the same :func:`ddim_step` (which then
        recovers that x0, clips it and re-noises it): diffusers' ``DDIMScheduler.step`` for either type."""
        cfg, dev = self.cfg, cond.device
        x = torch.randn((cond.shape[0], cfg.horizon, self.action_dim), generator=gen).to(dev)  # x_K ~ N(0, I)
        self.ddim.set_timesteps(cfg.inference_steps)  # e.g. 90, 80, ..., 0
        abar, stride = self.ddim.alphas_cumprod, cfg.train_steps // cfg.inference_steps
        for k in self.ddim.timesteps:
            out = self.unet(x, k.to(dev).reshape(1), cond)  # (B, H, A)
            a_t = abar[int(k)].item()
            eps = out if cfg.prediction_type == "epsilon" else (x - a_t**0.5 * out) / (1.0 - a_t) ** 0.5
            prev = int(k) - stride
            a_prev = float(abar[prev]) if prev >= 0 else float(self.ddim.final_alpha_cumprod)  # 1 at the end
            x = ddim_step(x, eps, a_t, a_prev, cfg.clip_sample)
        return x

    def predict_chunk(self, cond: torch.Tensor, rng: Optional[np.random.Generator]) -> Dict[str, np.ndarray]:
        """One chunk from a (1, G) condition: ``actions`` (H, 8) float64 physical units and
        ``actions_normalized`` (H, 8). The same ``rng`` state gives the same chunk."""
        rng = rng if rng is not None else np.random.default_rng()
        gen = torch.Generator().manual_seed(int(rng.integers(0, 2**63 - 1)))
        x = self.sample(cond, gen)[0]  # (H, A)
        actions = self.action_norm.unnormalize(x).double().cpu().numpy()
        return {"actions": actions, "actions_normalized": x.double().cpu().numpy()}
