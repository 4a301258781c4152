"""The waypoint policy's view of a hybrid dataset: waypoint steps + temporal augmentation.

Which steps become training samples (paper section 3.2, appendix B)::

    { (o_t, w_t', z_t', mode_t') | t' <= t <= t' + alpha * k_t' }

for every waypoint segment that starts at step ``t'`` and takes ``k_t'`` controller steps: the
observation of an interpolated step ``t`` keeps the *same* target waypoint ``w_t'``, salient click
``z_t'`` and mode label as the step ``t'`` where the demonstrator gave the waypoint.
``alpha = 0`` keeps only the ``t'`` steps; ``alpha = 1`` the whole segment.

In addition, the first steps of every dense segment and the terminate steps become *mode-only*
samples (``valid = 0``: the waypoint losses are masked out, only the mode head learns from them),
so the policy learns when to hand over to the dense policy and when to stop.

Per sample (each time it is drawn):

1. the soft salient target is computed on the stored cloud (before FPS, as the authors do);
2. farthest-point sampling from a random start picks ``num_points`` points; the labels are gathered
   with them and renormalised to sum 1; the points and the proprio are encoded by
   :func:`sphinx_lab.policies.processor.encode_observation`, the encoder the policy uses at inference;
3. one random translation ``U(-5 cm, 5 cm)`` per axis is added to the points, the target waypoint
   position, the click and the proprio position;
4. only when a ``color_*`` field is set (off by default): one colour-jitter draw per sample
   (brightness, contrast, saturation, hue; :mod:`sphinx_lab.data.color_aug`), the same for all
   of its points;
5. RGB (0..1) gets Gaussian noise ``N(0, 0.03)``.

The random FPS start of step 2 and steps 3-5 happen only with ``augment`` (training); inference
(:meth:`sphinx_lab.policies.waypoint.WaypointPolicy.predict`) applies none of them.

There is no coordinate normalisation (as in the authors' code).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from sphinx_lab import geometry
from sphinx_lab.data import color_aug
from sphinx_lab.data.format import MODE_DENSE, MODE_TERMINATE, MODE_WAYPOINT, DatasetError
from sphinx_lab.data.reader import HybridDataset
from sphinx_lab.errors import ConfigError
from sphinx_lab.policies import processor

NEEDED_FIELDS = (
    "points_xyz",
    "points_rgb",
    "points_count",
    "ee_pos",
    "ee_quat",
    "gripper",
    "mode",
    "waypoint",
    "segment_start",
    "segment_len",
    "salient",
)
"""The only per-step fields the waypoint dataset loads (no wrist images)."""


def temporal_aug_indices(mode, segment_start, segment_len, alpha: float, modes: Sequence[int] = (MODE_WAYPOINT,)) -> np.ndarray:
    """Steps kept by temporal augmentation.

    Step ``t`` of a segment that starts at ``t' = segment_start[t]`` and lasts
    ``k = segment_len[t]`` steps is kept when its mode is in ``modes`` and ``(t − t') / k <= alpha``.
    ``alpha = 0`` keeps exactly the first step of each segment.

    Args:
        mode, segment_start, segment_len: (T,) per-step arrays of one episode.
        alpha: fraction of each segment to keep, in [0, 1].
        modes: which segment modes to consider (default: waypoint segments only).
    Returns:
        (K,) int64 sorted step indices.
    """
    if not (0.0 <= float(alpha) <= 1.0):
        raise ValueError(f"alpha must be in [0, 1], got {alpha}")
    mode = np.asarray(mode)
    start = np.asarray(segment_start, dtype=np.int64)
    k = np.maximum(np.asarray(segment_len, dtype=np.int64), 1)
    t = np.arange(len(mode))
    if not (len(start) == len(k) == len(mode)):
        raise ValueError("mode, segment_start and segment_len must have the same length")
    rel = t - start
    if (rel < 0).any():
        raise ValueError(f"segment_start > t at step {int(np.argmax(rel < 0))}: the dataset's segment bookkeeping is broken")
    keep = np.isin(mode, np.asarray(modes)) & (rel <= alpha * k + 1e-9)
    return np.nonzero(keep)[0].astype(np.int64)


def soft_salient_target_np(xyz: np.ndarray, click: np.ndarray, radius: float, fallback_nearest: bool = True) -> np.ndarray:
    """The soft salient map ``p`` over the points (paper eq. 1, with the authors' weighting): the
    one implementation, used by the dataset's labels and as the exercise checks' reference.

    The paper writes ``p_i ∝ ||c_i − c_k|| if ||c_i − c_k|| <= r else 0`` but states in words that
    the probability *decreases* with the distance to the click; the authors' code uses the
    decreasing weight ``r − d``, which this function follows::

        d_i = ||c_i − c_k||,   w_i = max(r − d_i, 0),   w_i <- w_i / max_j w_j,   p_i = w_i / sum_j w_j

    Args:
        xyz: (M, 3) point positions (metres), or a batch (B, M, 3).
        click: (3,) the salient click ``c_k``, or (B, 3).
        radius: r, metres (paper: 5 cm).
        fallback_nearest: a cloud with no point within ``r`` gets a one-hot target on its nearest
            point (otherwise its row is all zeros).

    Returns:
        (M,) or (B, M) non-negative weights summing to 1 per cloud; float64 for float64 points,
        else float32. Computed in float64.
    """
    xyz, click = np.asarray(xyz), np.asarray(click)
    if xyz.ndim < 2 or xyz.shape[-1] != 3 or click.shape != xyz.shape[:-2] + (3,):
        raise ValueError(
            f"soft_salient_target expects xyz (M,3) or (B,M,3) and click (3,) or (B,3); got {xyz.shape}, {click.shape}"
        )
    if radius <= 0:
        raise ValueError(f"radius must be > 0 metres, got {radius}")
    d = np.linalg.norm(xyz.astype(np.float64) - click.astype(np.float64)[..., None, :], axis=-1)  # (..., M)
    w = np.clip(radius - d, 0.0, None)
    wmax = w.max(axis=-1, keepdims=True)  # (..., 1)
    empty = wmax[..., 0] <= 0  # no point within r
    w = w / np.maximum(wmax, 1e-300)
    if fallback_nearest and empty.any():
        onehot = (np.arange(d.shape[-1]) == d.argmin(axis=-1)[..., None]).astype(np.float64)
        w = np.where(empty[..., None], onehot, w)
    p = w / np.maximum(w.sum(axis=-1, keepdims=True), 1e-300)
    return p.astype(np.float64 if xyz.dtype == np.float64 else np.float32)


@dataclass
class WaypointDatasetConfig:
    """How a hybrid dataset is turned into waypoint-policy samples."""

    alpha: float = 0.2
    """Temporal augmentation: keep interpolated steps with (t − t')/k <= alpha (paper: 0.2)."""
    radius: float = 0.05
    """Saliency radius r of the soft salient target (metres, paper: 5 cm)."""
    translate: float = 0.05
    """Random translation half-range per axis (metres); 0 disables it."""
    rgb_noise: float = 0.03
    """Std of the Gaussian noise added to rgb in 0..1; 0 disables it."""
    mode_only_samples: bool = True
    """Add mode-only samples at the start of dense segments and at terminate steps."""
    augment: bool = True
    """Apply the random translation, colour jitter, rgb noise and random FPS start (False: deterministic)."""
    max_episodes: Optional[int] = None
    """Use only the first N episodes of the file (None: all)."""
    color_brightness: float = 0.0
    """Colour jitter, brightness: each sample's rgb is scaled by one factor drawn from
    U(max(0, 1 − j), 1 + j) (torchvision's ColorJitter); 0 disables it. See docs/transfer.md."""
    color_contrast: float = 0.0
    """Colour jitter, contrast: each sample's rgb is blended with its mean grey level by one factor
    drawn from U(max(0, 1 − j), 1 + j); 0 disables it."""
    color_saturation: float = 0.0
    """Colour jitter, saturation: each point is blended with its own grey level by one factor
    drawn per sample from U(max(0, 1 − j), 1 + j); 0 disables it."""
    color_hue: float = 0.0
    """Colour jitter, hue: each sample's HSV hue is turned by one angle drawn from U(−h, h)
    degrees (0 <= h <= 180); 0 disables it."""

    def __post_init__(self):
        for name in ("color_brightness", "color_contrast", "color_saturation"):
            v = getattr(self, name)
            if not (0.0 <= float(v) <= 10.0):
                raise ConfigError(f"data.{name} must be a jitter strength in [0, 10] (0 = off), got {v}")
        if not (0.0 <= float(self.color_hue) <= 180.0):
            raise ConfigError(f"data.color_hue must be a hue range in degrees in [0, 180] (0 = off), got {self.color_hue}")


def select_samples(mode, segment_start, segment_len, cfg: WaypointDatasetConfig, counts: Optional[Dict[str, int]] = None) -> list:
    """One episode's training samples as ``(t, valid, kind)``: the waypoint steps kept by temporal
    augmentation (valid 1, kind ``"wp"``), then, with ``cfg.mode_only_samples``, the dense steps the
    same alpha keeps and every terminate step (valid 0: they train only the mode head). ``counts``
    (optional) is incremented per kind: waypoints, temporal_aug, dense_mode_only, terminate_mode_only."""
    m = np.asarray(mode).astype(np.int64)
    counts = counts if counts is not None else {}
    wpi = temporal_aug_indices(m, segment_start, segment_len, cfg.alpha, (MODE_WAYPOINT,))
    starts = wpi[wpi == np.asarray(segment_start)[wpi]]
    counts["waypoints"] = counts.get("waypoints", 0) + len(starts)
    counts["temporal_aug"] = counts.get("temporal_aug", 0) + len(wpi) - len(starts)
    sel = [(t, 1, "wp") for t in wpi]
    if cfg.mode_only_samples:
        de = temporal_aug_indices(m, segment_start, segment_len, cfg.alpha, (MODE_DENSE,))
        te = np.nonzero(m == MODE_TERMINATE)[0]
        counts["dense_mode_only"] = counts.get("dense_mode_only", 0) + len(de)
        counts["terminate_mode_only"] = counts.get("terminate_mode_only", 0) + len(te)
        sel += [(t, 0, "dense") for t in de] + [(t, 0, "term") for t in te]
    return sel


def count_samples(path: str, cfg: Optional[WaypointDatasetConfig] = None) -> int:
    """How many samples :class:`WaypointDataset` builds from ``path`` with ``cfg``, reading only the
    mode and segment fields (no clouds): what a run's steps per epoch, and so its length, follow from."""
    cfg = cfg or WaypointDatasetConfig()
    hd = HybridDataset(str(path))
    n_eps = len(hd) if cfg.max_episodes is None else min(len(hd), int(cfg.max_episodes))
    total = 0
    for e in range(n_eps):
        s = hd.load(e, fields=("mode", "segment_start", "segment_len")).steps
        total += len(select_samples(s["mode"], s["segment_start"], s["segment_len"], cfg))
    return total


class WaypointDataset(Dataset):
    """Torch dataset of waypoint-policy samples from a hybrid HDF5 file (see module docstring).

    ``num_points`` (D) is the policy's input size (``WaypointPolicyConfig.num_points``, the one home
    of that number): each sample is farthest-point sampled to D points, as inference does.
    ``ds[i]`` is a dict of tensors: xyz (D,3), rgb (D,3), proprio (7,), salient_target (D,),
    target_pos (3,), target_euler (3,), target_gripper (), mode (), valid (), click (3,), episode ()
    (the index of the sample's episode, for error messages).
    The per-sample randomness is drawn from ``(seed, epoch, i)``: call :meth:`set_epoch` once per
    epoch for fresh augmentations; the same epoch gives the same samples (resumable training).
    """

    def __init__(self, path: str, cfg: Optional[WaypointDatasetConfig] = None, seed: int = 0, num_points: int = 1024):
        self.cfg = cfg or WaypointDatasetConfig()
        if num_points < 1:
            raise ConfigError(f"num_points must be >= 1 (got {num_points})")
        self.num_points = int(num_points)
        self.path = str(path)
        self.seed = int(seed)
        self.epoch = 0
        hd = HybridDataset(self.path)
        if len(hd) == 0:
            raise DatasetError(self.path, "holds no committed episodes", hint="generate some with `sphinx-lab generate`")
        self.task = hd.attrs.get("task", "")
        self.controller = hd.meta[0].get("controller", {})
        n_eps = len(hd) if self.cfg.max_episodes is None else min(len(hd), int(self.cfg.max_episodes))
        self.num_episodes = n_eps
        # Per kept step, in memory: cloud, proprio, targets. Only the selected steps are kept.
        xyz, rgb, counts, ee_pos, ee_quat, grip, wp, click, mode, valid, kind = [], [], [], [], [], [], [], [], [], [], []
        episode = []  # index of the episode each sample comes from (named in training errors)
        self.counts = {"episodes": n_eps, "waypoints": 0, "temporal_aug": 0, "dense_mode_only": 0, "terminate_mode_only": 0}
        for e in range(n_eps):
            ep = hd.load(e, fields=NEEDED_FIELDS)
            s = ep.steps
            m = s["mode"].astype(np.int64)
            sel = select_samples(m, s["segment_start"], s["segment_len"], self.cfg, self.counts)
            for t, v, kd in sel:
                if v and not np.isfinite(s["salient"][t]).all():
                    raise DatasetError(
                        self.path,
                        f"waypoint step {t} has no finite salient click",
                        ep.name,
                        "salient",
                        hint="every waypoint segment needs a salient point; regenerate the dataset",
                    )
                c = int(s["points_count"][t])
                xyz.append(s["points_xyz"][t][:c].astype(np.float32))
                rgb.append(s["points_rgb"][t][:c])
                counts.append(c)
                ee_pos.append(s["ee_pos"][t])
                ee_quat.append(s["ee_quat"][t])
                grip.append(s["gripper"][t])
                wp.append(s["waypoint"][t].astype(np.float32))
                click.append(np.nan_to_num(s["salient"][t].astype(np.float32)))  # dense steps have no click (NaN)
                mode.append(int(m[t]))
                valid.append(v)
                kind.append(kd)
                episode.append(e)
        if not xyz:
            raise DatasetError(
                self.path,
                f"no waypoint or mode samples at alpha={self.cfg.alpha}",
                hint="the episodes have no waypoint segments; is this a dense-only dataset?",
            )
        self._xyz, self._rgb = xyz, rgb
        self._ee_pos, self._ee_quat, self._gripper = np.stack(ee_pos), np.stack(ee_quat), np.asarray(grip)  # (S,3), (S,4), (S,)
        self._wp = np.stack(wp)  # (S, 7)
        self._click = np.stack(click)  # (S, 3)
        self._mode = np.asarray(mode, np.int64)  # (S,)
        self._valid = np.asarray(valid, np.float32)  # (S,)
        self.kind = kind
        self._episode = np.asarray(episode, np.int64)  # (S,)
        self.episode_names = [hd.names[e] for e in range(n_eps)]
        # Soft salient labels on the stored clouds (before FPS), once.
        self._label = [
            soft_salient_target_np(x, z, self.cfg.radius) if v else np.zeros(len(x), np.float32)
            for x, z, v in zip(xyz, self._click, valid)
        ]

    # -- bookkeeping ---------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self._mode)

    @property
    def num_waypoint_samples(self) -> int:
        """Samples with a waypoint target (waypoint steps + temporal augmentation)."""
        return int(self._valid.sum())

    def describe(self) -> Dict[str, object]:
        """Sample counts: episodes, waypoint steps t', temporal-augmentation steps, mode-only samples, total."""
        return {
            **self.counts,
            "alpha": self.cfg.alpha,
            "waypoint_samples": self.num_waypoint_samples,
            "total": len(self),
            "path": self.path,
            "task": self.task,
        }

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    # -- one sample ----------------------------------------------------------------------------

    def __getitem__(self, i: int) -> Dict[str, torch.Tensor]:
        cfg = self.cfg
        rng = np.random.default_rng([self.seed, self.epoch, int(i)])
        xyz_all, rgb_all, label_all = self._xyz[i], self._rgb[i], self._label[i]  # (M,3), (M,3), (M,)
        idx = geometry.fps(xyz_all, self.num_points, rng=rng if cfg.augment else None)  # (D,)
        enc = processor.encode_observation(xyz_all, rgb_all, self._ee_pos[i], self._ee_quat[i], self._gripper[i], idx)
        xyz, rgb, proprio = enc["xyz"], enc["rgb"], enc["proprio"]  # (D, 3), (D, 3) in 0..1, (7,)
        label = label_all[idx].astype(np.float32)  # (D,)
        if self._valid[i]:
            if label.sum() <= 0:  # FPS dropped every point within r: one-hot on the nearest sampled point
                label[int(np.argmin(np.linalg.norm(xyz - self._click[i], axis=1)))] = 1.0
            label = label / label.sum()
        wp = self._wp[i].copy()  # (7,) pos, tool-Euler, gripper
        click = self._click[i].copy()  # (3,)
        if cfg.augment and cfg.translate > 0:
            shift = rng.uniform(-cfg.translate, cfg.translate, size=3).astype(np.float32)  # one offset for everything
            xyz += shift
            wp[:3] += shift
            proprio[:3] += shift
            click += shift
        jitter = (cfg.color_brightness, cfg.color_contrast, cfg.color_saturation, cfg.color_hue)
        if cfg.augment and color_aug.enabled(*jitter):  # one draw per sample, shared by all its points
            draw = color_aug.sample_jitter(rng, *jitter)
            rgb = color_aug.color_jitter(rgb, **draw)
        if cfg.augment and cfg.rgb_noise > 0:
            rgb = rgb + rng.normal(0.0, cfg.rgb_noise, size=rgb.shape).astype(np.float32)
        return {
            "xyz": torch.from_numpy(xyz),
            "rgb": torch.from_numpy(rgb),
            "proprio": torch.from_numpy(proprio),
            "salient_target": torch.from_numpy(label),
            "target_pos": torch.from_numpy(wp[:3].copy()),
            "target_euler": torch.from_numpy(wp[3:6].copy()),
            "target_gripper": torch.tensor(float(wp[6] > 0.5)),
            "mode": torch.tensor(int(self._mode[i])),
            "valid": torch.tensor(float(self._valid[i])),
            "click": torch.from_numpy(click),
            "episode": torch.tensor(int(self._episode[i])),
        }


def collate(samples: List[Dict[str, torch.Tensor]]) -> Dict[str, torch.Tensor]:
    """Stack a list of samples into a batch (every field gains a leading B)."""
    return {k: torch.stack([s[k] for s in samples]) for k in samples[0]}
