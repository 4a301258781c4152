"""The SPHINX waypoint policy (paper section 3.2, appendix B), with swappable heads.

Read this file top to bottom:

1. :class:`WaypointPolicyConfig` — every knob, including ``method``, which picks the variant:

   ============== ============================================ ===============================
   method         position comes from                          salient loss
   ============== ============================================ ===============================
   sphinx         mean of (point − offset) over salient points yes
   vanilla        the translation token, MSE                   no
   vanilla_auxsp  the translation token, MSE                   yes (auxiliary task only)
   ============== ============================================ ===============================

2. Tokens. Each point ``(x, y, z, r, g, b)`` (world metres, rgb in 0..1) goes through one shared
   ``Linear(6 → D)`` (``point_features="xyz"``: ``(x, y, z)`` through ``Linear(3 → D)``, the
   colours never read). Three learned tokens (translation, rotation, gripper) and one proprio token
   ``Linear(7 → D)`` (ee position, ee tool-Euler, gripper opening) are appended. There is no
   positional embedding and no causal mask: the cloud is a set.
3. Backbone: a pre-LN GPT-2 style transformer (:class:`Block`), GELU MLP of width 4·D, dropout.
4. Heads (:class:`PointHead`, :class:`TranslationHead`, :class:`RotationHead`,
   :class:`GripperHead`, :class:`ModeHead`): small modules, each reading the token(s) it needs and
   owning its loss. A variant is a list of heads (:data:`METHODS`); register a new list to plug in
   a new head.
5. Inference (:meth:`WaypointPolicy.predict`): the observation is encoded by
   :mod:`sphinx_lab.policies.processor` (the encoder of the training samples too), with several
   farthest-point-sampling passes with random starts; a read-out rule over the salient logits
   (:func:`topk_readout` by default); quaternion averaging of the rotations with sign alignment.

Shapes: B batch, N points per cloud, D embedding width, T = N + 4 tokens.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Callable, Dict, List, Optional

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from sphinx_lab import geometry
from sphinx_lab.data.format import MODE_DENSE, MODE_TERMINATE, MODE_WAYPOINT  # noqa: F401 (re-exported)
from sphinx_lab.errors import ConfigError
from sphinx_lab.policies import count_parameters, losses, processor  # noqa: F401 (count_parameters is re-exported)

# ----------------------------------------------------------------------------------------------
# 1. Configuration
# ----------------------------------------------------------------------------------------------


@dataclass
class WaypointPolicyConfig:
    """Architecture, loss and inference settings of the waypoint policy."""

    method: str = "sphinx"
    """Variant: 'sphinx' (salient + offset), 'vanilla' (translation token) or 'vanilla_auxsp'
    (translation token + salient loss as an auxiliary task). Any key of ``METHODS``."""
    n_layer: int = 6
    """Transformer blocks (paper: 6)."""
    n_embd: int = 512
    """Token width D (paper: 512)."""
    n_head: int = 8
    """Attention heads; must divide ``n_embd`` (paper: 8)."""
    dropout: float = 0.1
    """Dropout of the token embeddings and of the residual branches (paper: 0.1)."""
    attn_dropout: float = 0.1
    """Dropout of the attention probabilities (GPT-2's attn_pdrop, paper: 0.1). On a CPU any value
    > 0 makes F.scaled_dot_product_attention fall back to a slow path (~4x slower training), so
    the CPU presets set it to 0."""
    num_points: int = 1024
    """D in the paper: points per cloud after farthest-point sampling (paper: 1024)."""
    offset_weighting: str = "soft"
    """Offset-loss weighting: 'soft' (authors' code: weighted by the soft labels) or 'mask'
    (paper eq. 3: plain mean over points with p > 0)."""
    position_loss_weight: float = 1.0
    """Weight of the position terms (offset for SPHINX, translation MSE for Vanilla) in the total
    loss. 1.0 is the paper's unweighted sum. Metres make these terms ~100x smaller than the
    salient cross-entropy, so a small model on a short schedule learns them slowly (see
    docs/presets.md); the CPU presets use 100."""
    selection: str = "topk"
    """Position read-out at inference: 'topk' (mean over the top-k logits), 'argmax' (the single
    best point) or 'prob' (softmax-weighted mean over all points)."""
    topk: int = 3
    """k of the top-k read-out, per FPS pass (authors: 3)."""
    fps_passes: int = 3
    """Farthest-point-sampling passes with random starts at inference (authors: 3)."""
    point_features: str = "xyzrgb"
    """What each point token reads: 'xyzrgb' (position and colour, the paper's) or 'xyz' (position
    only: the model never sees the colours, e.g. to transfer between simulators whose colours
    differ; docs/transfer.md)."""

    def __post_init__(self):
        if self.method not in METHODS:
            raise ConfigError(f"unknown method {self.method!r}; choose one of {sorted(METHODS)}")
        if self.n_embd % self.n_head:
            raise ConfigError(f"n_embd ({self.n_embd}) must be divisible by n_head ({self.n_head})")
        if self.selection not in READOUTS:
            raise ConfigError(f"unknown selection {self.selection!r}; choose one of {sorted(READOUTS)}")
        if self.offset_weighting not in ("soft", "mask"):
            raise ConfigError(f"offset_weighting must be 'soft' or 'mask', got {self.offset_weighting!r}")
        if self.point_features not in processor.POINT_FEATURES:
            raise ConfigError(f"unknown point_features {self.point_features!r}; choose one of {sorted(processor.POINT_FEATURES)}")
        if self.num_points < 1 or self.topk < 1 or self.fps_passes < 1:
            raise ConfigError("num_points, topk and fps_passes must be >= 1")

    def to_dict(self) -> dict:
        return asdict(self)


# ----------------------------------------------------------------------------------------------
# 2./3. Backbone: a pre-LN transformer block with F.scaled_dot_product_attention
# ----------------------------------------------------------------------------------------------


class SelfAttention(nn.Module):
    """Multi-head self-attention over all tokens (no mask)."""

    def __init__(self, d: int, n_head: int, dropout: float, attn_dropout: float):
        super().__init__()
        self.n_head = n_head
        self.qkv = nn.Linear(d, 3 * d)
        self.proj = nn.Linear(d, d)
        self.attn_dropout = attn_dropout
        self.resid_drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, T, D = x.shape
        q, k, v = self.qkv(x).split(D, dim=2)  # 3 x (B, T, D)
        # (B, T, D) -> (B, H, T, D/H)
        q, k, v = (t.view(B, T, self.n_head, D // self.n_head).transpose(1, 2) for t in (q, k, v))
        y = F.scaled_dot_product_attention(q, k, v, dropout_p=self.attn_dropout if self.training else 0.0)  # (B, H, T, D/H)
        y = y.transpose(1, 2).reshape(B, T, D)  # (B, T, D)
        return self.resid_drop(self.proj(y))


class Block(nn.Module):
    """GPT-2 style pre-LN block: ``x + attn(ln(x))``, then ``x + mlp(ln(x))``."""

    def __init__(self, d: int, n_head: int, dropout: float, attn_dropout: float = 0.0):
        super().__init__()
        self.ln1 = nn.LayerNorm(d)
        self.attn = SelfAttention(d, n_head, dropout, attn_dropout)
        self.ln2 = nn.LayerNorm(d)
        self.mlp = nn.Sequential(nn.Linear(d, 4 * d), nn.GELU(), nn.Linear(4 * d, d), nn.Dropout(dropout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.ln1(x))
        return x + self.mlp(self.ln2(x))


# ----------------------------------------------------------------------------------------------
# 4. Heads. Each reads the backbone output it needs and owns its loss terms.
#    ``feats`` is a dict: "points" (B, N, D), "translation", "rotation", "gripper", "proprio" (B, D).
#    ``batch`` is a training batch (see sphinx_lab.data.waypoint_dataset), ``valid`` (B,) masks
#    the samples that carry a waypoint target.
# ----------------------------------------------------------------------------------------------


class Head(nn.Module):
    """Base class: ``forward(feats) -> predictions``; ``loss(pred, batch, cfg) -> {term: scalar}``."""

    def forward(self, feats: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:  # pragma: no cover
        raise NotImplementedError

    def loss(
        self, pred: Dict[str, torch.Tensor], batch: Dict[str, torch.Tensor], cfg: WaypointPolicyConfig
    ) -> Dict[str, torch.Tensor]:
        return {}


class PointHead(Head):
    """Per point, ``Linear(D → 4)``: one salient logit and a 3-D offset (point − waypoint).

    ``use_offset=False`` (Vanilla+AuxSP) still predicts offsets but trains only the salient logit.
    """

    def __init__(self, d: int, use_offset: bool = True):
        super().__init__()
        self.use_offset = use_offset
        self.fc = nn.Linear(d, 4)

    def forward(self, feats):
        out = self.fc(feats["points"])  # (B, N, 4)
        return {"salient_logit": out[..., 0], "offset": out[..., 1:]}  # (B, N), (B, N, 3)

    def loss(self, pred, batch, cfg):
        v = batch["valid"]
        terms = {"salient": losses.salient_loss(pred["salient_logit"], batch["salient_target"], v)}
        if self.use_offset:
            terms["offset"] = losses.offset_loss(
                pred["offset"], batch["xyz"], batch["target_pos"], batch["salient_target"], v, cfg.offset_weighting
            )
        return terms


class TranslationHead(Head):
    """The Vanilla variants' translation token -> waypoint position (3), trained with MSE."""

    def __init__(self, d: int):
        super().__init__()
        self.fc = nn.Linear(d, 3)

    def forward(self, feats):
        return {"translation": self.fc(feats["translation"])}  # (B, 3)

    def loss(self, pred, batch, cfg):
        return {"position": losses.position_loss(pred["translation"], batch["target_pos"], batch["valid"])}


class RotationHead(Head):
    """Rotation token -> tool-Euler angles (3), trained with MSE."""

    def __init__(self, d: int):
        super().__init__()
        self.fc = nn.Linear(d, 3)

    def forward(self, feats):
        return {"euler": self.fc(feats["rotation"])}  # (B, 3)

    def loss(self, pred, batch, cfg):
        return {"rotation": losses.rotation_loss(pred["euler"], batch["target_euler"], batch["valid"])}


class GripperHead(Head):
    """Gripper token -> 1 logit of 'open', trained with BCE."""

    def __init__(self, d: int):
        super().__init__()
        self.fc = nn.Linear(d, 1)

    def forward(self, feats):
        return {"gripper_logit": self.fc(feats["gripper"])[..., 0]}  # (B,)

    def loss(self, pred, batch, cfg):
        return {"gripper": losses.gripper_loss(pred["gripper_logit"], batch["target_gripper"], batch["valid"])}


class ModeHead(Head):
    """Proprio token's output -> 3 mode logits (waypoint / dense / terminate), as in the authors' code."""

    def __init__(self, d: int):
        super().__init__()
        self.fc = nn.Linear(d, 3)

    def forward(self, feats):
        return {"mode_logit": self.fc(feats["proprio"])}  # (B, 3)

    def loss(self, pred, batch, cfg):
        return {"mode": losses.mode_loss(pred["mode_logit"], batch["mode"])}


METHODS: Dict[str, Callable[[int], List[Head]]] = {
    "sphinx": lambda d: [PointHead(d, use_offset=True), RotationHead(d), GripperHead(d), ModeHead(d)],
    "vanilla": lambda d: [TranslationHead(d), RotationHead(d), GripperHead(d), ModeHead(d)],
    "vanilla_auxsp": lambda d: [PointHead(d, use_offset=False), TranslationHead(d), RotationHead(d), GripperHead(d), ModeHead(d)],
}
"""method name -> factory ``(D) -> list of heads``. Add an entry to plug in a new variant."""


def uses_salient_position(method: str) -> bool:
    """True when the waypoint position is read out from salient points (not the translation token)."""
    return method == "sphinx"


# ----------------------------------------------------------------------------------------------
# 5. Read-out rules: cloud + per-point predictions -> one waypoint position
# ----------------------------------------------------------------------------------------------


def _as_tensors(*xs):
    is_np = isinstance(xs[0], np.ndarray)
    return is_np, [torch.as_tensor(np.asarray(x), dtype=torch.float64) if is_np else x for x in xs]


def _back(is_np: bool, t: torch.Tensor):
    return t.detach().cpu().numpy() if is_np else t


def topk_readout(xyz, logits, offsets, k: int = 3):
    """Mean of ``xyz − offset`` over the ``k`` points with the highest salient logits.

    Args:
        xyz: (N, 3) points; logits: (N,); offsets: (N, 3). numpy arrays or torch tensors.
        k: how many points (clipped to N).
    Returns:
        (3,) waypoint position, the same array type as the input.
    """
    is_np, (xyz, logits, offsets) = _as_tensors(xyz, logits, offsets)
    idx = torch.topk(logits, min(int(k), logits.shape[0])).indices  # (k,)
    return _back(is_np, (xyz[idx] - offsets[idx]).mean(dim=0))


def argmax_readout(xyz, logits, offsets):
    """``xyz − offset`` of the single point with the highest salient logit. Shapes as :func:`topk_readout`."""
    return topk_readout(xyz, logits, offsets, k=1)


def prob_readout(xyz, logits, offsets):
    """Softmax(logits)-weighted mean of ``xyz − offset`` over all points. Shapes as :func:`topk_readout`."""
    is_np, (xyz, logits, offsets) = _as_tensors(xyz, logits, offsets)
    p = torch.softmax(logits, dim=0)  # (N,)
    return _back(is_np, (p[:, None] * (xyz - offsets)).sum(dim=0))


READOUTS = {"topk": topk_readout, "argmax": argmax_readout, "prob": prob_readout}


# ----------------------------------------------------------------------------------------------
# The policy
# ----------------------------------------------------------------------------------------------


class WaypointPolicy(nn.Module):
    """Point cloud + proprio -> waypoint (position, rotation, gripper) and next mode."""

    N_EXTRA = 4  # translation, rotation, gripper, proprio tokens

    def __init__(self, cfg: WaypointPolicyConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.n_embd
        self.point_embed = nn.Linear(processor.POINT_FEATURES[cfg.point_features], d)  # xyz + rgb (or xyz) -> D, shared
        self.proprio_embed = nn.Linear(7, d)  # ee pos, ee tool-Euler, gripper -> D
        self.learned_tokens = nn.Parameter(torch.zeros(3, d))  # translation, rotation, gripper
        self.drop = nn.Dropout(cfg.dropout)
        self.blocks = nn.ModuleList([Block(d, cfg.n_head, cfg.dropout, cfg.attn_dropout) for _ in range(cfg.n_layer)])
        self.ln_f = nn.LayerNorm(d)
        self.heads = nn.ModuleList(METHODS[cfg.method](d))
        self.apply(self._init_weights)
        nn.init.normal_(self.learned_tokens, std=0.02)

    @staticmethod
    def _init_weights(m):
        if isinstance(m, nn.Linear):
            nn.init.normal_(m.weight, std=0.02)
            nn.init.zeros_(m.bias)

    def features(self, xyz: torch.Tensor, rgb: torch.Tensor, proprio: torch.Tensor) -> Dict[str, torch.Tensor]:
        """Backbone output per token. xyz (B, N, 3), rgb (B, N, 3) in 0..1 (unread with
        ``point_features="xyz"``), proprio (B, 7)."""
        B, N, _ = xyz.shape
        pts = self.point_embed(processor.point_inputs(xyz, rgb, self.cfg.point_features))  # (B, N, D)
        extra = self.learned_tokens[None].expand(B, -1, -1)  # (B, 3, D)
        prop = self.proprio_embed(proprio)[:, None]  # (B, 1, D)
        x = self.drop(torch.cat([pts, extra, prop], dim=1))  # (B, T, D), T = N + 4
        for blk in self.blocks:
            x = blk(x)
        x = self.ln_f(x)  # (B, T, D)
        return {
            "points": x[:, :N],
            "translation": x[:, N],
            "rotation": x[:, N + 1],
            "gripper": x[:, N + 2],
            "proprio": x[:, N + 3],
        }

    def forward(self, xyz: torch.Tensor, rgb: torch.Tensor, proprio: torch.Tensor) -> Dict[str, torch.Tensor]:
        """All head predictions: e.g. salient_logit (B, N), offset (B, N, 3), euler (B, 3),
        gripper_logit (B,), mode_logit (B, 3), translation (B, 3) for the Vanilla variants."""
        feats = self.features(xyz, rgb, proprio)
        out: Dict[str, torch.Tensor] = {}
        for h in self.heads:
            out.update(h(feats))
        return out

    def loss(self, batch: Dict[str, torch.Tensor]):
        """Total loss (the sum of the terms; position terms times ``position_loss_weight``) and the
        per-term (unweighted) losses for a training batch.

        ``batch`` keys: xyz (B,N,3), rgb (B,N,3), proprio (B,7), salient_target (B,N),
        target_pos (B,3), target_euler (B,3), target_gripper (B,), mode (B,), valid (B,).
        """
        pred = self(batch["xyz"], batch["rgb"], batch["proprio"])
        terms: Dict[str, torch.Tensor] = {}
        for h in self.heads:
            terms.update(h.loss(pred, batch, self.cfg))
        w = {"offset": self.cfg.position_loss_weight, "position": self.cfg.position_loss_weight}
        total = sum(w.get(k, 1.0) * v for k, v in terms.items())  # the paper: all weights 1
        return total, terms

    # -- inference -----------------------------------------------------------------------------

    @torch.no_grad()
    def predict(self, obs, rng: Optional[np.random.Generator] = None) -> Dict[str, object]:
        """One waypoint from one observation.

        Args:
            obs: a :class:`sphinx_lab.sim.base.Observation` (points_xyz (M,3), points_rgb (M,3)
                uint8, points_count, ee_pos (3,), ee_quat (4,) wxyz, gripper) or a dict with
                those keys.
            rng: the source of the random FPS starts.

        Returns a dict: ``pos`` (3,), ``quat`` (4,) wxyz, ``euler`` (3,) tool-Euler, ``gripper``
        (1.0 open / 0.0 closed), ``gripper_prob``, ``mode`` (int), ``mode_probs`` (3,) and, for
        salient variants, ``salient_idx`` (indices into the observed cloud of the selected points)
        and ``salient_xyz`` with their mean ``salient_mean`` (3,); ``points_idx`` (P, N) the FPS samples of each pass.
        """
        rng = rng if rng is not None else np.random.default_rng()
        o = processor.read_observation(obs)  # the cloud cut to its real points
        xyz_all = o["points_xyz"]  # (M, 3)
        P, N = self.cfg.fps_passes, self.cfg.num_points
        idx = np.stack([geometry.fps(xyz_all, N, rng=rng) for _ in range(P)])  # (P, N)
        inputs = processor.to_model_inputs(processor.encode_observation(**o, idx=idx), next(self.parameters()).device)
        xyz, rgb, prop = inputs["xyz"], inputs["rgb"], inputs["proprio"]  # (P, N, 3), (P, N, 3), (P, 7)
        was_training = self.training
        self.eval()
        pred = self(xyz, rgb, prop)
        self.train(was_training)

        out: Dict[str, object] = {"points_idx": idx}
        if uses_salient_position(self.cfg.method):
            readout = READOUTS[self.cfg.selection]
            logits, offs = pred["salient_logit"].double().cpu(), pred["offset"].double().cpu()  # (P, N), (P, N, 3)
            xyz64 = xyz.double().cpu()
            kw = {"k": self.cfg.topk} if self.cfg.selection == "topk" else {}
            pos = torch.stack([readout(xyz64[p], logits[p], offs[p], **kw) for p in range(P)]).mean(0)  # (3,)
            out["pos"] = pos.numpy()
        else:
            out["pos"] = pred["translation"].double().mean(0).cpu().numpy()
        if "salient_logit" in pred:
            k = 1 if self.cfg.selection == "argmax" else self.cfg.topk
            top = torch.topk(pred["salient_logit"], min(k, N), dim=1).indices.cpu().numpy()  # (P, k)
            sel = np.take_along_axis(idx, top, axis=1).reshape(-1)  # indices into the observed cloud
            out["salient_idx"] = sel
            out["salient_xyz"] = xyz_all[sel]  # (P * k, 3)
            out["salient_mean"] = out["salient_xyz"].mean(0)  # (3,): where the policy looks, on average
        eulers = pred["euler"].double().cpu().numpy()  # (P, 3)
        quat = geometry.quat_average([geometry.tool_euler_to_quat(e) for e in eulers])  # sign-aligned mean
        out["quat"] = quat
        out["euler"] = geometry.tool_euler(quat)
        gp = float(torch.sigmoid(pred["gripper_logit"].double()).mean())
        out["gripper_prob"] = gp
        out["gripper"] = 1.0 if gp >= 0.5 else 0.0
        mp = torch.softmax(pred["mode_logit"].double(), dim=-1).mean(0).cpu().numpy()  # (3,)
        out["mode_probs"] = mp
        out["mode"] = int(np.argmax(mp))
        return out
