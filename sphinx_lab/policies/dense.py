"""The SPHINX dense policy: a diffusion policy on the wrist image (paper section 3.3, appendix B).

In dense mode the hybrid executor (:mod:`sphinx_lab.hybrid`) asks this policy for a chunk of
H = 16 future actions from one observation (observation horizon 1) and runs the first 8 open-loop.
An action is 8-D: Δposition (3), Δrotation as world-frame Euler xyz (3), gripper (1) and the
*mode* (1: 0 waypoint, 1 dense, 2 terminate, as a real number the executor thresholds).
The pose part is :func:`sphinx_lab.geometry.pose_delta` (see :mod:`sphinx_lab.data.dense_dataset`).

Read this file top to bottom:

1. :class:`DensePolicyConfig` — every knob.
2. :class:`Normalizer` — min/max of each action and proprio dimension -> [-1, 1], kept as buffers
   (saved in the checkpoint, so inference un-normalises with the training statistics).
3. The observation encoder :class:`WristEncoder`: a ResNet-18 with GroupNorm instead of BatchNorm,
   not pretrained, no global pooling: its last feature map (512 x 3 x 3 at 96 px) is flattened,
   then ``Linear -> LayerNorm -> ReLU`` to 512 features; the proprio is concatenated.
4. The noise predictor :class:`ConditionalUnet1D` (Chi et al., 2023): a 1-D UNet over the H chunk
   steps whose residual blocks are FiLM-conditioned (a per-channel scale and bias) on the
   observation features plus an embedding of the diffusion step.
5. :meth:`DensePolicy.loss` — DDPM training: noise a normalised chunk to a random step k of 100
   (``squaredcos_cap_v2`` schedule, diffusers' ``DDPMScheduler.add_noise``), predict the noise,
   MSE on the valid chunk steps (those before the episode's end).
6. :func:`ddim_step` and :meth:`DensePolicy.predict` — DDIM sampling in 10 deterministic steps
   from pure noise, the predicted clean chunk clipped to [-1, 1] at every step.

Shapes: B batch, H horizon (16), A action dim (8), S image side, F image features (512),
P proprio (10), G = F + P the observation condition, C = G + the step embedding (128).

Cameras: the paper's dense policy sees only the wrist camera, as here; one of the configs the
authors ship uses three cameras and no mode dimension (a plain diffusion policy), which this
module does not follow.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Dict, Optional, Tuple

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from sphinx_lab.errors import ConfigError
from sphinx_lab.policies import count_parameters, processor  # noqa: F401 (count_parameters is re-exported)

# ----------------------------------------------------------------------------------------------
# 1. Configuration
# ----------------------------------------------------------------------------------------------


@dataclass
class DensePolicyConfig:
    """Architecture, diffusion and inference settings of the dense policy."""

    image_size: int = 96
    """Side S of the square wrist image the encoder sees (pixels; paper: 96)."""
    encoder: str = "resnet18"
    """Image backbone: 'resnet18' (the paper: ResNet-18 with GroupNorm) or 'conv' (4 strided
    GroupNorm convolutions: a small encoder for CPU presets)."""
    encoder_width: int = 64
    """Channels of the backbone's first stage; the stages double it (ResNet-18: 64)."""
    encoder_features: int = 512
    """F: width of the Linear + LayerNorm + ReLU after the flattened feature map (paper: 512)."""
    proprio_dim: int = processor.DENSE_PROPRIO_DIM
    """P: proprio width (ee position, two rotation-matrix columns, gripper; fixed by the processor)."""
    down_dims: Tuple[int, ...] = (256, 512, 1024)
    """Channels of the UNet's levels (paper: 256, 512, 1024)."""
    kernel_size: int = 5
    """Temporal kernel of the UNet's convolutions (paper: 5)."""
    n_groups: int = 8
    """GroupNorm groups in the UNet (Chi et al.: 8); must divide every entry of down_dims."""
    step_embed_dim: int = 128
    """Width of the diffusion-step embedding (paper: 128)."""
    horizon: int = 16
    """H: actions predicted per call (paper: 16); divisible by 2^(len(down_dims) - 1)."""
    action_steps: int = 8
    """Actions of a chunk the executor runs before the next call (paper: 8; the executor's
    ``HybridConfig.action_steps`` is what runs, this records what the policy was trained for)."""
    action_dim: int = 8
    """A: Δposition (3), Δeuler (3), gripper (1), mode (1)."""
    train_steps: int = 100
    """Diffusion steps of the training noise schedule (paper: 100)."""
    inference_steps: int = 10
    """DDIM steps at inference (paper: 10); must divide train_steps."""
    beta_schedule: str = "squaredcos_cap_v2"
    """The noise schedule (diffusers' name; paper: squaredcos_cap_v2)."""
    clip_sample: bool = True
    """Clip the predicted clean chunk to [-1, 1] at every DDIM step (paper: on)."""

    def __post_init__(self):
        self.down_dims = tuple(int(d) for d in self.down_dims)
        if self.encoder not in ENCODERS:
            raise ConfigError(f"unknown encoder {self.encoder!r}; choose one of {sorted(ENCODERS)}")
        if not self.down_dims or any(d % self.n_groups for d in self.down_dims):
            raise ConfigError(f"every entry of policy.down_dims {self.down_dims} must be divisible by n_groups {self.n_groups}")
        if self.horizon % 2 ** (len(self.down_dims) - 1):
            raise ConfigError(
                f"policy.horizon {self.horizon} must be divisible by 2^{len(self.down_dims) - 1} (the UNet's downsamplings)"
            )
        if self.train_steps % self.inference_steps or not 1 <= self.action_steps <= self.horizon:
            raise ConfigError("policy.inference_steps must divide train_steps, and 1 <= action_steps <= horizon")
        if self.proprio_dim != processor.DENSE_PROPRIO_DIM or self.action_dim != 8:
            raise ConfigError(
                f"policy.proprio_dim is {processor.DENSE_PROPRIO_DIM} and policy.action_dim is 8 (fixed by the data)"
            )
        if self.image_size < 8 or self.encoder_width < 1 or self.encoder_features < 1 or self.kernel_size % 2 == 0:
            raise ConfigError("policy.image_size >= 8, encoder_width and encoder_features >= 1, and an odd kernel_size")

    def to_dict(self) -> dict:
        return asdict(self)


# ----------------------------------------------------------------------------------------------
# 2. Normalisation: [min, max] of each dimension -> [-1, 1]
# ----------------------------------------------------------------------------------------------


class Normalizer(nn.Module):
    """``normalize(x) = x * scale + offset`` maps each dimension's [min, max] to [-1, 1]; a
    dimension whose range is below ``eps`` (a constant) gets scale 1 and maps its value to 0
    (as Chi et al.'s ``SingleFieldLinearNormalizer``). No statistics: the identity."""

    def __init__(self, dim: int, lo=None, hi=None, eps: float = 1e-4):
        super().__init__()
        lo = torch.full((dim,), -1.0) if lo is None else torch.as_tensor(np.asarray(lo), dtype=torch.float32)
        hi = torch.full((dim,), 1.0) if hi is None else torch.as_tensor(np.asarray(hi), dtype=torch.float32)
        const = (hi - lo) < eps
        scale = torch.where(const, torch.ones_like(lo), 2.0 / (hi - lo).clamp_min(eps))
        self.register_buffer("scale", scale)  # (dim,)
        self.register_buffer("offset", torch.where(const, -lo, -1.0 - scale * lo))  # (dim,)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.scale + self.offset

    def unnormalize(self, y: torch.Tensor) -> torch.Tensor:
        return (y - self.offset) / self.scale


# ----------------------------------------------------------------------------------------------
# 3. Observation encoder: ResNet-18 with GroupNorm (or a small conv net), no global pooling
# ----------------------------------------------------------------------------------------------


def _gn(c: int) -> nn.GroupNorm:
    return nn.GroupNorm(max(1, c // 16), c)  # 16 channels per group, as Chi et al.'s BatchNorm swap


class BasicBlock(nn.Module):
    """ResNet basic block: two 3x3 convs with GroupNorm, a 1x1 projection when the shape changes."""

    def __init__(self, cin: int, cout: int, stride: int):
        super().__init__()
        self.conv1, self.gn1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False), _gn(cout)
        self.conv2, self.gn2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False), _gn(cout)
        self.proj = None if stride == 1 and cin == cout else nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), _gn(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.gn1(self.conv1(x)))
        y = self.gn2(self.conv2(y))
        return F.relu(y + (x if self.proj is None else self.proj(x)))


def resnet18_gn(w: int) -> nn.Sequential:
    """ResNet-18 trunk (no pooling, no fc): (B, 3, S, S) -> (B, 8w, S/32, S/32)."""
    layers = [nn.Conv2d(3, w, 7, 2, 3, bias=False), _gn(w), nn.ReLU(), nn.MaxPool2d(3, 2, 1)]  # S/4
    cin = w
    for i, c in enumerate((w, 2 * w, 4 * w, 8 * w)):  # stages at S/4, S/8, S/16, S/32
        layers += [BasicBlock(cin, c, 1 if i == 0 else 2), BasicBlock(c, c, 1)]
        cin = c
    return nn.Sequential(*layers)


def conv_gn(w: int) -> nn.Sequential:
    """Small trunk: 4 x (3x3 conv stride 2, GroupNorm, ReLU): (B, 3, S, S) -> (B, 8w, S/16, S/16)."""
    layers, cin = [], 3
    for c in (w, 2 * w, 4 * w, 8 * w):
        layers += [nn.Conv2d(cin, c, 3, 2, 1), _gn(c), nn.ReLU()]
        cin = c
    return nn.Sequential(*layers)


ENCODERS = {"resnet18": resnet18_gn, "conv": conv_gn}


class WristEncoder(nn.Module):
    """Wrist image (B, 3, S, S) in [0, 1] -> features (B, F): trunk, flatten, Linear, LayerNorm, ReLU."""

    def __init__(self, cfg: DensePolicyConfig):
        super().__init__()
        self.trunk = ENCODERS[cfg.encoder](cfg.encoder_width)
        with torch.no_grad():  # the flattened size of the last feature map, e.g. 512 * 3 * 3
            n = self.trunk(torch.zeros(1, 3, cfg.image_size, cfg.image_size)).numel()
        self.head = nn.Sequential(nn.Linear(n, cfg.encoder_features), nn.LayerNorm(cfg.encoder_features), nn.ReLU())

    def forward(self, img: torch.Tensor) -> torch.Tensor:
        return self.head(self.trunk(img).flatten(1))  # (B, 8w, s, s) -> (B, F)


# ----------------------------------------------------------------------------------------------
# 4. The noise predictor: a 1-D UNet over the chunk, FiLM-conditioned (Chi et al.'s ConditionalUnet1D)
# ----------------------------------------------------------------------------------------------


class SinusoidalPosEmb(nn.Module):
    """Diffusion step k (B,) -> (B, dim): sin/cos at geometrically spaced frequencies."""

    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, k: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freq = torch.exp(torch.arange(half, device=k.device) * (-math.log(10000.0) / (half - 1)))  # (dim/2,)
        x = k.float()[:, None] * freq[None]  # (B, dim/2)
        return torch.cat([x.sin(), x.cos()], dim=-1)  # (B, dim)


def conv_block(cin: int, cout: int, k: int, groups: int) -> nn.Sequential:
    """Conv1d (same length) -> GroupNorm -> Mish, on (B, C, H)."""
    return nn.Sequential(nn.Conv1d(cin, cout, k, padding=k // 2), nn.GroupNorm(groups, cout), nn.Mish())


class FiLMResBlock(nn.Module):
    """Two conv blocks; between them each channel is scaled and shifted by the condition (FiLM):
    ``h = scale(c) * h + bias(c)``; plus a residual (1x1 conv when the width changes)."""

    def __init__(self, cin: int, cout: int, cond_dim: int, k: int, groups: int):
        super().__init__()
        self.block1, self.block2 = conv_block(cin, cout, k, groups), conv_block(cout, cout, k, groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * cout))
        self.residual = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        h = self.block1(x)  # (B, Cout, H')
        scale, bias = self.film(cond)[..., None].chunk(2, dim=1)  # 2 x (B, Cout, 1)
        h = self.block2(scale * h + bias)  # (B, Cout, H')
        return h + self.residual(x)


class ConditionalUnet1D(nn.Module):
    """Noisy chunk (B, H, A), step k (B,), observation condition (B, G) -> predicted noise (B, H, A).

    Down path: per level two FiLM blocks, then a stride-2 conv (not after the last level); a middle
    of two blocks; up path: concatenate the matching skip, two blocks, a transposed conv that doubles
    the length. Every block is conditioned on ``[step embedding, observation]`` (B, C)."""

    def __init__(self, cfg: DensePolicyConfig, global_cond_dim: int):
        super().__init__()
        d, k, g = cfg.step_embed_dim, cfg.kernel_size, cfg.n_groups
        self.step_embed = nn.Sequential(SinusoidalPosEmb(d), nn.Linear(d, 4 * d), nn.Mish(), nn.Linear(4 * d, d))
        C = d + global_cond_dim
        dims = [cfg.action_dim, *cfg.down_dims]
        in_out = list(zip(dims[:-1], dims[1:]))  # e.g. (8, 256), (256, 512), (512, 1024)
        self.down = nn.ModuleList()
        for n, (i, o) in enumerate(in_out):
            downsample = nn.Conv1d(o, o, 3, 2, 1) if n < len(in_out) - 1 else nn.Identity()  # halves the length
            self.down.append(nn.ModuleList([FiLMResBlock(i, o, C, k, g), FiLMResBlock(o, o, C, k, g), downsample]))
        m = cfg.down_dims[-1]
        self.mid = nn.ModuleList([FiLMResBlock(m, m, C, k, g), FiLMResBlock(m, m, C, k, g)])
        self.up = nn.ModuleList()
        for i, o in reversed(in_out[1:]):  # e.g. (512, 1024), (256, 512)
            upsample = nn.ConvTranspose1d(i, i, 4, 2, 1)  # doubles the length
            self.up.append(nn.ModuleList([FiLMResBlock(2 * o, i, C, k, g), FiLMResBlock(i, i, C, k, g), upsample]))
        w0 = cfg.down_dims[0]
        self.final = nn.Sequential(conv_block(w0, w0, k, g), nn.Conv1d(w0, cfg.action_dim, 1))

    def forward(self, x: torch.Tensor, k: torch.Tensor, obs_cond: torch.Tensor) -> torch.Tensor:
        x = x.transpose(1, 2)  # (B, A, H): channels first for Conv1d
        cond = torch.cat([self.step_embed(k.expand(x.shape[0])), obs_cond], dim=-1)  # (B, C)
        skips = []
        for block1, block2, downsample in self.down:
            x = block2(block1(x, cond), cond)  # (B, o, H / 2^n)
            skips.append(x)
            x = downsample(x)
        for block in self.mid:
            x = block(x, cond)
        for block1, block2, upsample in self.up:  # the first level's skip is left unused, as in Chi et al.'s code
            x = torch.cat([x, skips.pop()], dim=1)  # (B, 2o, H')
            x = upsample(block2(block1(x, cond), cond))  # (B, i, 2H')
        return self.final(x).transpose(1, 2)  # (B, H, A)


# ----------------------------------------------------------------------------------------------
# 5./6. The policy: training loss and DDIM sampling
# ----------------------------------------------------------------------------------------------


def ddim_step(
    x_t: torch.Tensor, eps: torch.Tensor, alpha_bar_t, alpha_bar_prev, clip_sample: bool = True, clip_range: float = 1.0
):
    """One deterministic DDIM update (eta = 0) with an epsilon-predicting model.

    The clean sample the prediction implies, optionally clipped, is noised again to the earlier step::

        x0     = (x_t - sqrt(1 - ᾱ_t) · ε) / sqrt(ᾱ_t)          then clip to [-r, r] if clip_sample
        x_prev = sqrt(ᾱ_prev) · x0 + sqrt(1 - ᾱ_prev) · ε

    Args: x_t, eps: tensors of one shape; alpha_bar_t, alpha_bar_prev: the cumulative products ᾱ
    at the current and the next (earlier) step, floats or 0-d tensors (ᾱ_prev = 1 at the last step,
    which returns x0). The same as diffusers' ``DDIMScheduler.step`` with ``eta=0``."""
    x0 = (x_t - (1.0 - alpha_bar_t) ** 0.5 * eps) / alpha_bar_t**0.5
    if clip_sample:
        x0 = x0.clamp(-clip_range, clip_range)
    return alpha_bar_prev**0.5 * x0 + (1.0 - alpha_bar_prev) ** 0.5 * eps


def repeat_last_valid(action: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Chunk (B, H, A) with the steps where ``valid`` (B, H) is 0 replaced by the last valid one
    (``valid`` is a prefix mask: the steps past an episode's end come last)."""
    last = (valid.sum(1).long() - 1).clamp_min(0)  # (B,) index of the last valid step
    rep = action.gather(1, last[:, None, None].expand(-1, 1, action.shape[2]))  # (B, 1, A)
    return torch.where(valid[..., None] > 0, action, rep)


class DensePolicy(nn.Module):
    """Wrist image + proprio -> a chunk of H 8-D actions (see the module docstring).

    ``stats``: the dataset's ``normalizer_stats()`` (action_min/max (8,), proprio_min/max (10,));
    None gives identity normalizers (e.g. before ``load_state_dict`` restores the saved ones)."""

    def __init__(self, cfg: DensePolicyConfig, stats: Optional[Dict[str, np.ndarray]] = None):
        super().__init__()
        from diffusers import DDIMScheduler, DDPMScheduler

        self.cfg = cfg
        s = stats or {}
        self.action_norm = Normalizer(cfg.action_dim, s.get("action_min"), s.get("action_max"))
        self.proprio_norm = Normalizer(cfg.proprio_dim, s.get("proprio_min"), s.get("proprio_max"))
        self.encoder = WristEncoder(cfg)
        self.unet = ConditionalUnet1D(cfg, cfg.encoder_features + cfg.proprio_dim)
        sched = dict(num_train_timesteps=cfg.train_steps, beta_schedule=cfg.beta_schedule, clip_sample=cfg.clip_sample)
        self.noise_scheduler = DDPMScheduler(**sched, prediction_type="epsilon")
        self.ddim = DDIMScheduler(**sched, prediction_type="epsilon", set_alpha_to_one=True, steps_offset=0)

    def condition(self, wrist: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        """Observation condition (B, G): image features (B, F) and normalised proprio (B, P)."""
        return torch.cat([self.encoder(wrist), self.proprio_norm.normalize(proprio)], dim=-1)

    def loss(self, batch: Dict[str, torch.Tensor], noise: Optional[torch.Tensor] = None, steps: Optional[torch.Tensor] = None):
        """Masked noise-prediction MSE and its per-part terms for a training batch.

        ``batch`` keys: wrist (B,3,S,S), proprio (B,P), action (B,H,A) physical units, valid (B,H).
        ``noise`` (B,H,A) and ``steps`` (B,) default to fresh draws (tests pass fixed ones)."""
        valid = batch["valid"].float()  # (B, H)
        x0 = self.action_norm.normalize(repeat_last_valid(batch["action"], valid))  # (B, H, A) in [-1, 1]
        B = x0.shape[0]
        cond = self.condition(batch["wrist"], batch["proprio"])  # (B, G)
        noise = torch.randn_like(x0) if noise is None else noise  # ε ~ N(0, I)
        k = torch.randint(0, self.cfg.train_steps, (B,), device=x0.device) if steps is None else steps  # (B,)
        x_k = self.noise_scheduler.add_noise(x0, noise, k)  # sqrt(ᾱ_k) x0 + sqrt(1 - ᾱ_k) ε
        err = (self.unet(x_k, k, cond) - noise) ** 2 * valid[..., None]  # (B, H, A), 0 past the end
        n = valid.sum().clamp_min(1.0)
        loss = err.sum() / (n * err.shape[2])
        parts = {"eps_pose": slice(0, 6), "eps_gripper": slice(6, 7), "eps_mode": slice(7, 8)}
        terms = {name: err[..., sl].sum() / (n * (sl.stop - sl.start)) for name, sl in parts.items()}
        return loss, terms

    # -- inference -----------------------------------------------------------------------------

    @torch.no_grad()
    def predict(self, obs, rng: Optional[np.random.Generator] = None) -> Dict[str, np.ndarray]:
        """One chunk of actions from one observation.

        Args:
            obs: a :class:`sphinx_lab.sim.base.Observation` (wrist_rgb (H,W,3) uint8, ee_pos (3,),
                ee_quat (4,) wxyz, gripper) or a dict with those keys.
            rng: the source of the initial noise (the same seed gives the same chunk).

        Returns a dict: ``actions`` (H, 8) float64 un-normalised (Δpos, Δeuler, gripper, mode),
        ``mode`` (H,) the mode column, ``actions_normalized`` (H, 8) the sampled chunk in [-1, 1].
        """
        rng = rng if rng is not None else np.random.default_rng()
        cfg, dev = self.cfg, next(self.parameters()).device
        enc = processor.encode_dense_observation(**processor.read_dense_observation(obs), image_size=cfg.image_size)
        wrist = torch.from_numpy(enc["wrist"])[None].to(dev)  # (1, 3, S, S)
        proprio = torch.from_numpy(enc["proprio"])[None].to(dev)  # (1, P)
        was_training = self.training
        self.eval()
        cond = self.condition(wrist, proprio)  # (1, G)
        gen = torch.Generator().manual_seed(int(rng.integers(0, 2**63 - 1)))
        x = torch.randn((1, cfg.horizon, cfg.action_dim), generator=gen).to(dev)  # x_K ~ N(0, I)
        self.ddim.set_timesteps(cfg.inference_steps)  # e.g. 90, 80, ..., 0
        abar, stride = self.ddim.alphas_cumprod, cfg.train_steps // cfg.inference_steps
        for k in self.ddim.timesteps:
            eps = self.unet(x, k.to(dev).reshape(1), cond)  # (1, H, A)
            prev = int(k) - stride
            abar_prev = abar[prev] if prev >= 0 else self.ddim.final_alpha_cumprod  # 1 at the end
            x = ddim_step(x, eps, abar[int(k)].item(), float(abar_prev), cfg.clip_sample)
        self.train(was_training)
        actions = self.action_norm.unnormalize(x[0]).double().cpu().numpy()  # (H, A)
        return {"actions": actions, "mode": actions[:, 7].copy(), "actions_normalized": x[0].double().cpu().numpy()}
