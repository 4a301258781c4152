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
   with them and renormalised to sum 1;
3. one random translation ``U(-5 cm, 5 cm)`` per axis is added to the points, the target waypoint
   position, the click and the proprio position;
4. RGB (0..1) gets Gaussian noise ``N(0, 0.03)``.

There is no coordinate normalisation (as in the authors' code).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch
from torch.utils.data import Dataset

from sphinx_lab import geometry
from sphinx_lab.data.format import (MODE_DENSE, MODE_TERMINATE, MODE_WAYPOINT, DatasetError, DatasetWriter, Episode,
                                    HybridDataset)

NEEDED_FIELDS = ("points_xyz", "points_rgb", "points_count", "ee_pos", "ee_quat", "gripper", "mode", "waypoint",
                 "segment_start", "segment_len", "salient")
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


def soft_salient_target_np(xyz: np.ndarray, click: np.ndarray, radius: float) -> np.ndarray:
    """Numpy twin of :func:`sphinx_lab.policies.losses.soft_salient_target` for one cloud:
    xyz (M, 3), click (3,) -> (M,) weights ``max(r − d, 0) / max``, normalised to sum 1; a cloud
    with no point within ``r`` gets a one-hot on its nearest point."""
    d = np.linalg.norm(xyz.astype(np.float64) - np.asarray(click, np.float64), axis=1)  # (M,)
    w = np.clip(radius - d, 0.0, None)
    if w.max() <= 0:
        w = np.zeros_like(d)
        w[int(np.argmin(d))] = 1.0
    w = w / w.max()
    return (w / w.sum()).astype(np.float32)


@dataclass
class WaypointDatasetConfig:
    """How a hybrid dataset is turned into waypoint-policy samples."""

    alpha: float = 0.2
    """Temporal augmentation: keep interpolated steps with (t − t')/k <= alpha (paper: 0.2)."""
    num_points: int = 1024
    """Points per sample after farthest-point sampling."""
    radius: float = 0.05
    """Saliency radius r (metres)."""
    translate: float = 0.05
    """Random translation half-range per axis (metres); 0 disables it."""
    rgb_noise: float = 0.03
    """Std of the Gaussian noise added to rgb in 0..1; 0 disables it."""
    mode_only_samples: bool = True
    """Add mode-only samples at the start of dense segments and at terminate steps."""
    augment: bool = True
    """Apply the random translation, rgb noise and random FPS start (False: deterministic)."""
    max_episodes: Optional[int] = None
    """Use only the first N episodes of the file (None: all)."""


class WaypointDataset(Dataset):
    """Torch dataset of waypoint-policy samples from a hybrid HDF5 file (see module docstring).

    ``ds[i]`` is a dict of tensors: xyz (D,3), rgb (D,3), proprio (7,), salient_target (D,),
    target_pos (3,), target_euler (3,), target_gripper (), mode (), valid (), click (3,).
    The per-sample randomness is drawn from ``(seed, epoch, i)``: call :meth:`set_epoch` once per
    epoch for fresh augmentations; the same epoch gives the same samples (resumable training).
    """

    def __init__(self, path: str, cfg: Optional[WaypointDatasetConfig] = None, seed: int = 0):
        self.cfg = cfg or WaypointDatasetConfig()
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
        xyz, rgb, counts, proprio, wp, click, mode, valid, kind = [], [], [], [], [], [], [], [], []
        self.counts = {"episodes": n_eps, "waypoints": 0, "temporal_aug": 0, "dense_mode_only": 0, "terminate_mode_only": 0}
        for e in range(n_eps):
            ep = hd.load(e, fields=NEEDED_FIELDS)
            s = ep.steps
            m = s["mode"].astype(np.int64)
            wpi = temporal_aug_indices(m, s["segment_start"], s["segment_len"], self.cfg.alpha, (MODE_WAYPOINT,))
            starts = wpi[wpi == s["segment_start"][wpi]]
            self.counts["waypoints"] += len(starts)
            self.counts["temporal_aug"] += len(wpi) - len(starts)
            sel = [(t, 1, "wp") for t in wpi]
            if self.cfg.mode_only_samples:
                de = temporal_aug_indices(m, s["segment_start"], s["segment_len"], self.cfg.alpha, (MODE_DENSE,))
                te = np.nonzero(m == MODE_TERMINATE)[0]
                self.counts["dense_mode_only"] += len(de)
                self.counts["terminate_mode_only"] += len(te)
                sel += [(t, 0, "dense") for t in de] + [(t, 0, "term") for t in te]
            for t, v, kd in sel:
                if v and not np.isfinite(s["salient"][t]).all():
                    raise DatasetError(self.path, f"waypoint step {t} has no finite salient click", ep.name, "salient",
                                       hint="every waypoint segment needs a salient point; regenerate the dataset")
                c = int(s["points_count"][t])
                xyz.append(s["points_xyz"][t][:c].astype(np.float32))
                rgb.append(s["points_rgb"][t][:c])
                counts.append(c)
                proprio.append(np.concatenate([s["ee_pos"][t], geometry.tool_euler(s["ee_quat"][t].astype(np.float64)),
                                               [s["gripper"][t]]]).astype(np.float32))
                wp.append(s["waypoint"][t].astype(np.float32))
                click.append(np.nan_to_num(s["salient"][t].astype(np.float32)))  # dense steps have no click (NaN)
                mode.append(int(m[t]))
                valid.append(v)
                kind.append(kd)
        if not xyz:
            raise DatasetError(self.path, f"no waypoint or mode samples at alpha={self.cfg.alpha}",
                               hint="the episodes have no waypoint segments; is this a dense-only dataset?")
        self._xyz, self._rgb = xyz, rgb
        self._proprio = np.stack(proprio)  # (S, 7)
        self._wp = np.stack(wp)  # (S, 7)
        self._click = np.stack(click)  # (S, 3)
        self._mode = np.asarray(mode, np.int64)  # (S,)
        self._valid = np.asarray(valid, np.float32)  # (S,)
        self.kind = kind
        # Soft salient labels on the stored clouds (before FPS), once.
        self._label = [soft_salient_target_np(x, z, self.cfg.radius) if v else np.zeros(len(x), np.float32)
                       for x, z, v in zip(xyz, self._click, valid)]

    # -- bookkeeping ---------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self._mode)

    @property
    def num_waypoint_samples(self) -> int:
        """Samples with a waypoint target (waypoint steps + temporal augmentation)."""
        return int(self._valid.sum())

    def describe(self) -> Dict[str, object]:
        """Sample counts: episodes, waypoint steps t', temporal-augmentation steps, mode-only samples, total."""
        return {**self.counts, "alpha": self.cfg.alpha, "waypoint_samples": self.num_waypoint_samples,
                "total": len(self), "path": self.path, "task": self.task}

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    # -- one sample ----------------------------------------------------------------------------

    def __getitem__(self, i: int) -> Dict[str, torch.Tensor]:
        cfg = self.cfg
        rng = np.random.default_rng([self.seed, self.epoch, int(i)])
        xyz_all, rgb_all, label_all = self._xyz[i], self._rgb[i], self._label[i]  # (M,3), (M,3), (M,)
        idx = geometry.fps(xyz_all, cfg.num_points, rng=rng if cfg.augment else None)  # (D,)
        xyz = xyz_all[idx].astype(np.float32)  # (D, 3)
        rgb = rgb_all[idx].astype(np.float32) / 255.0  # (D, 3)
        label = label_all[idx].astype(np.float32)  # (D,)
        if self._valid[i]:
            if label.sum() <= 0:  # FPS dropped every point within r: one-hot on the nearest sampled point
                label[int(np.argmin(np.linalg.norm(xyz - self._click[i], axis=1)))] = 1.0
            label = label / label.sum()
        wp = self._wp[i].copy()  # (7,) pos, tool-Euler, gripper
        proprio = self._proprio[i].copy()  # (7,)
        click = self._click[i].copy()  # (3,)
        if cfg.augment and cfg.translate > 0:
            shift = rng.uniform(-cfg.translate, cfg.translate, size=3).astype(np.float32)  # one offset for everything
            xyz += shift
            wp[:3] += shift
            proprio[:3] += shift
            click += shift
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
        }


def collate(samples: List[Dict[str, torch.Tensor]]) -> Dict[str, torch.Tensor]:
    """Stack a list of samples into a batch (every field gains a leading B)."""
    return {k: torch.stack([s[k] for s in samples]) for k in samples[0]}


# ----------------------------------------------------------------------------------------------
# A synthetic dataset with a known structure (tests, benchmarks, exercises without a simulator)
# ----------------------------------------------------------------------------------------------


def synthetic_episode(seed: int, num_points: int = 512, seg_len: int = 10, settle: int = 3) -> Episode:
    """A pick-and-place episode with exactly known waypoints, clicks and segments.

    The scene is a 4 cm red cube (the object) at a random xy and a flat blue pad (the goal) at
    another; the cloud holds both plus a few table-height distractor points. Waypoints:
    above the cube (open), at the cube (close, ``settle`` gripper steps), lift, above the pad,
    release (open). Each motion segment lasts ``seg_len`` steps along a straight line; the episode
    ends with one terminate step. Salient clicks are on the cube top, then on the pad.
    """
    rng = np.random.default_rng([seed, 77])
    cube = np.array([rng.uniform(-0.15, 0.05), rng.uniform(-0.2, 0.2), 0.02])
    pad = np.array([rng.uniform(0.1, 0.2), rng.uniform(-0.2, 0.2), 0.005])
    yaw = rng.uniform(-0.6, 0.6)
    n_cube, n_pad = num_points // 2, num_points // 3
    n_rest = num_points - n_cube - n_pad
    cube_pts0 = rng.uniform(-0.02, 0.02, size=(n_cube, 3)) - np.array([0, 0, 0.0])  # relative to cube centre
    pad_pts = pad + np.c_[rng.uniform(-0.05, 0.05, size=(n_pad, 2)), np.zeros(n_pad)]
    rest = np.c_[rng.uniform(-0.3, 0.3, size=(n_rest, 2)), rng.uniform(0.005, 0.01, size=n_rest)]
    q_top = geometry.top_down_quat(yaw)
    home = np.array([-0.2, 0.0, 0.3])
    # (position, gripper after the segment, click, object attached during segment)
    plan = [
        (cube + [0, 0, 0.10], 1.0, cube + [0, 0, 0.02], False),
        (cube + [0, 0, 0.00], 0.0, cube + [0, 0, 0.02], False),
        (cube + [0, 0, 0.15], 0.0, cube + [0, 0, 0.02], True),
        (pad + [0, 0, 0.10], 0.0, pad, True),
        (pad + [0, 0, 0.06], 1.0, pad, True),
    ]
    steps: Dict[str, list] = {k: [] for k in ("points_xyz", "points_rgb", "ee_pos", "ee_quat", "gripper", "mode", "waypoint",
                                              "segment_id", "segment_start", "segment_len", "salient", "action")}
    ee, grip, obj = home.copy(), 1.0, cube.copy()
    t = 0

    def emit(mode, wp, seg, start, k, click, cmd_pos, cmd_g):
        cloud = np.concatenate([obj + cube_pts0, pad_pts, rest]).astype(np.float32)
        col = np.concatenate([np.tile([200, 30, 30], (n_cube, 1)), np.tile([30, 30, 200], (n_pad, 1)),
                              np.tile([120, 120, 120], (n_rest, 1))]).astype(np.uint8)
        steps["points_xyz"].append(cloud)
        steps["points_rgb"].append(col)
        steps["ee_pos"].append(ee.copy())
        steps["ee_quat"].append(q_top)
        steps["gripper"].append(grip)
        steps["mode"].append(mode)
        steps["waypoint"].append(wp)
        steps["segment_id"].append(seg)
        steps["segment_start"].append(start)
        steps["segment_len"].append(k)
        steps["salient"].append(click)
        steps["action"].append(np.r_[cmd_pos, q_top, cmd_g])

    for seg, (pos, g, click, attached) in enumerate(plan):
        gripper_change = abs(g - grip) > 0.25
        k = seg_len + (settle if gripper_change else 0)
        wp = np.r_[pos, geometry.tool_euler(q_top), g].astype(np.float32)
        start, p0 = t, ee.copy()
        for j in range(k):
            cmd = p0 + (pos - p0) * min(1.0, (j + 1) / seg_len)
            emit(MODE_WAYPOINT, wp, seg, start, k, click, cmd, g if j >= seg_len else grip)
            ee = cmd.copy()
            if attached:
                obj = ee - np.array([0, 0, 0.0])
            if j >= seg_len:
                grip = g
            t += 1
        grip = g
    emit(MODE_TERMINATE, np.r_[ee, geometry.tool_euler(q_top), grip].astype(np.float32), len(plan), t, 1, obj, ee, grip)
    T = len(steps["mode"])
    arr = {
        "points_xyz": np.stack(steps["points_xyz"]).astype(np.float32),
        "points_rgb": np.stack(steps["points_rgb"]).astype(np.uint8),
        "points_count": np.full(T, num_points, np.int32),
        "wrist_rgb": np.zeros((T, 8, 8, 3), np.uint8),
        "ee_pos": np.stack(steps["ee_pos"]).astype(np.float32),
        "ee_quat": np.stack(steps["ee_quat"]).astype(np.float32),
        "gripper": np.asarray(steps["gripper"], np.float32),
        "action": np.stack(steps["action"]).astype(np.float32),
        "mode": np.asarray(steps["mode"], np.uint8),
        "waypoint": np.stack(steps["waypoint"]).astype(np.float32),
        "segment_id": np.asarray(steps["segment_id"], np.int32),
        "segment_start": np.asarray(steps["segment_start"], np.int32),
        "segment_len": np.asarray(steps["segment_len"], np.int32),
        "salient": np.stack(steps["salient"]).astype(np.float32),
    }
    return Episode(steps=arr, seed=seed, success=True, task="synthetic", backend="synthetic", demonstrator="synthetic",
                   demonstrator_version="1", controller={"delta": 0.01}, cameras={})


def write_synthetic_dataset(path: str, episodes: int = 4, num_points: int = 512, seg_len: int = 10, seed: int = 0) -> str:
    """Write ``episodes`` :func:`synthetic_episode` s to a hybrid dataset at ``path``; returns the path."""
    if os.path.exists(path):
        raise FileExistsError(f"{path} exists; choose another path or delete it")
    w = DatasetWriter(path, task="synthetic", task_spec_hash="synthetic", backend="synthetic")
    for e in range(episodes):
        w.append(synthetic_episode(seed + e, num_points=num_points, seg_len=seg_len))
    return path
