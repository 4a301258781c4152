"""The baselines' views of a hybrid dataset: the dense dataset's samples plus what each one sees.

Every baseline trains on the dense policy's samples (:class:`sphinx_lab.data.dense_dataset.DenseDataset`,
subclassed here): the same steps, the same 16 x 8 action chunks (Δpos, Δeuler, gripper, mode),
the same validity masks, proprio and min/max normalisation statistics. Each class adds its
observation to a sample:

=======================  =======================================================================
:class:`MultiViewDataset` DP and HYDRA: ``images`` (V, 3, S, S) float32 in 0..1, the cameras in
                          the policy's order: 'wrist' (the parent's wrist image, random shift
                          included) and external cameras, read from the optional ``rgb_<camera>``
                          fields (``sphinx-lab generate --store-external-rgb``), resized once at load
                          and shifted by their own random offset per view.
                          With ``waypoint_alpha`` (HYDRA) also the waypoint labels: ``wp_pose`` (6,),
                          ``wp_gripper`` () and ``wp_valid`` () (see below).
:class:`CloudDataset`     DP3: ``points`` (N, 3) xyz or (N, 6) xyz + rgb: the stored cloud
                          farthest-point sampled to N once at load, with the function the policy
                          uses at inference (:func:`sphinx_lab.policies.baseline_common.encode_cloud`).
=======================  =======================================================================

``dense_only`` (DP, DP3): the mode column of every action label is set to dense (1): a plain
diffusion policy has no mode (the executor runs it in dense mode for the whole episode).

HYDRA's waypoint labels are the waypoint policy's (:mod:`sphinx_lab.data.waypoint_dataset`): the
step's segment target waypoint (the ``waypoint`` field: position, tool-Euler, gripper), on the
waypoint-mode steps that temporal augmentation keeps
(:func:`~sphinx_lab.data.waypoint_dataset.temporal_aug_indices` with ``waypoint_alpha``);
elsewhere ``wp_valid = 0`` and the waypoint loss is masked. :meth:`MultiViewDataset.normalizer_stats`
then adds ``waypoint_min`` / ``waypoint_max`` (6,) over those steps.

:func:`write_synthetic_multiview_dataset` writes a synthetic dataset with external-camera images
(no simulator), for the tests, the benchmark and quick experiments.
"""

from __future__ import annotations

import os
from typing import Dict, List, Optional, Sequence

import numpy as np
import torch

from sphinx_lab.data.dense_dataset import DenseDataset, DenseDatasetConfig
from sphinx_lab.data.format import MODE_DENSE, MODE_WAYPOINT, DatasetError, external_rgb_field
from sphinx_lab.data.reader import HybridDataset
from sphinx_lab.data.waypoint_dataset import temporal_aug_indices
from sphinx_lab.errors import ConfigError
from sphinx_lab.policies import processor
from sphinx_lab.policies.baseline_common import WRIST, encode_cloud

CLOUD_FIELDS = ("points_xyz", "points_rgb", "points_count")
WAYPOINT_FIELDS = ("mode", "waypoint", "segment_start", "segment_len")


def _shift(img: np.ndarray, pad: int, rng: np.random.Generator) -> np.ndarray:
    """DrQ's random shift of one (3, S, S) image: edge-pad by ``pad``, crop back at a random offset."""
    dy, dx = rng.integers(0, 2 * pad + 1, size=2)
    S = img.shape[-1]
    return np.pad(img, ((0, 0), (pad, pad), (pad, pad)), mode="edge")[:, dy : dy + S, dx : dx + S]


class MultiViewDataset(DenseDataset):
    """DP / HYDRA samples: the dense dataset's plus ``images`` (V, 3, S, S) of ``cameras`` (see the module docstring).

    Raises :class:`DatasetError` naming ``--store-external-rgb`` when an episode lacks a camera's images."""

    def __init__(
        self,
        path: str,
        cfg: Optional[DenseDatasetConfig] = None,
        seed: int = 0,
        horizon: int = 16,
        image_size: int = 96,
        cameras: Sequence[str] = ("cam_left", "cam_right", WRIST),
        dense_only: bool = False,
        waypoint_alpha: Optional[float] = None,
    ):
        super().__init__(path, cfg, seed=seed, horizon=horizon, image_size=image_size)
        self.cameras = tuple(cameras)
        external = [c for c in self.cameras if c != WRIST]
        hd = HybridDataset(self.path)
        for e in range(self.num_episodes):
            lack = [c for c in external if c not in hd.external_cameras(e)]
            if lack:
                raise DatasetError(
                    self.path,
                    f"has no images of the external camera(s) {lack} (the optional rgb_<camera> fields), which "
                    f"this policy sees (policy.cameras = {list(self.cameras)})",
                    episode=self.episode_names[e],
                    field=external_rgb_field(lack[0]),
                    hint="generate the dataset with `sphinx-lab generate --store-external-rgb` "
                    "(GenerateConfig.store_external_rgb=True), or drop those cameras from --policy.cameras",
                )
        # Per episode, in memory: the external views resized once, (T, V_ext, 3, S, S) uint8.
        self._external: List[np.ndarray] = []
        for e in range(self.num_episodes):
            if not external:
                self._external.append(np.zeros((len(self._actions[e]), 0, 3, image_size, image_size), np.uint8))
                continue
            s = hd.load(e, fields=[external_rgb_field(c) for c in external]).steps
            self._external.append(np.stack([processor.resize_wrist(s[external_rgb_field(c)], image_size) for c in external], 1))
        if dense_only:
            for a in self._actions:
                a[:, 7] = MODE_DENSE
        self.waypoint_alpha = waypoint_alpha
        self._wp: List[np.ndarray] = []  # per episode (T, 7) target waypoint: pos, tool-Euler, gripper
        self._wp_valid: List[np.ndarray] = []  # per episode (T,) 1 where the waypoint head learns
        if waypoint_alpha is not None:
            if not 0.0 <= float(waypoint_alpha) <= 1.0:
                raise ConfigError(f"data.waypoint_alpha must be in [0, 1], got {waypoint_alpha}")
            for e in range(self.num_episodes):
                s = hd.load(e, fields=WAYPOINT_FIELDS).steps
                keep = temporal_aug_indices(
                    s["mode"], s["segment_start"], s["segment_len"], float(waypoint_alpha), (MODE_WAYPOINT,)
                )
                v = np.zeros(len(s["mode"]), np.float32)
                v[keep] = 1.0
                self._wp.append(s["waypoint"].astype(np.float32))
                self._wp_valid.append(v)
            if not any(v.any() for v in self._wp_valid):
                raise DatasetError(self.path, "has no waypoint steps for the waypoint head", hint="HYDRA needs waypoint segments")

    def normalizer_stats(self) -> Dict[str, np.ndarray]:
        """The dense dataset's statistics, plus ``waypoint_min``/``waypoint_max`` (6,) of the waypoint
        targets' position and tool-Euler over the waypoint head's steps (with ``waypoint_alpha``)."""
        out = super().normalizer_stats()
        if self._wp:
            wp = np.concatenate([w[v > 0, :6] for w, v in zip(self._wp, self._wp_valid)])
            out["waypoint_min"], out["waypoint_max"] = wp.min(0).astype(np.float32), wp.max(0).astype(np.float32)
        return out

    def describe(self) -> Dict[str, object]:
        d = super().describe()
        d["cameras"] = list(self.cameras)
        if self._wp:
            d["waypoint_alpha"] = self.waypoint_alpha
            d["waypoint_samples"] = int(sum(v.sum() for v in self._wp_valid))
        return d

    def __getitem__(self, i: int) -> Dict[str, torch.Tensor]:
        sample = super().__getitem__(i)  # wrist (3, S, S) float, shifted; proprio, action, valid, mode, episode
        e, t = self.step_of(i)
        ext = self._external[e][t]  # (V_ext, 3, S, S) uint8
        pad = self.cfg.shift_pad
        if self.cfg.augment and pad > 0 and len(ext):
            rng = np.random.default_rng([self.seed, self.epoch, int(i), 1])  # independent of the wrist's shift
            ext = np.stack([_shift(img, pad, rng) for img in ext])
        ext_f = processor.wrist_to_float(ext)
        wrist = sample.pop("wrist")
        views, k = [], 0
        for c in self.cameras:  # (3, S, S) each, in the policy's order
            if c == WRIST:
                views.append(wrist)
            else:
                views.append(torch.from_numpy(ext_f[k]))
                k += 1
        sample["images"] = torch.stack(views)  # (V, 3, S, S)
        if self._wp:
            wp = self._wp[e][t]
            sample["wp_pose"] = torch.from_numpy(wp[:6].copy())
            sample["wp_gripper"] = torch.tensor(float(wp[6] > 0.5))
            sample["wp_valid"] = torch.tensor(float(self._wp_valid[e][t]))
        return sample


class CloudDataset(DenseDataset):
    """DP3 samples: the dense dataset's (no image) plus ``points`` (N, 3) or (N, 6) (see the module docstring)."""

    def __init__(
        self,
        path: str,
        cfg: Optional[DenseDatasetConfig] = None,
        seed: int = 0,
        horizon: int = 16,
        num_points: int = 512,
        use_rgb: bool = False,
        dense_only: bool = True,
    ):
        cfg = cfg or DenseDatasetConfig(shift_pad=0)
        if cfg.shift_pad:
            raise ConfigError("DP3 sees no image to shift: set data.shift_pad to 0")
        super().__init__(path, cfg, seed=seed, horizon=horizon, image_size=8)  # the parent's wrist images are unused: 8 px
        self.num_points, self.use_rgb = int(num_points), bool(use_rgb)
        hd = HybridDataset(self.path)
        self._points: List[np.ndarray] = []  # per episode (T, N, C) float32
        for e in range(self.num_episodes):
            s = hd.load(e, fields=CLOUD_FIELDS).steps
            pts = [
                encode_cloud(x, r, c, self.num_points, self.use_rgb)
                for x, r, c in zip(s["points_xyz"], s["points_rgb"], s["points_count"])
            ]
            self._points.append(np.stack(pts))
        if dense_only:
            for a in self._actions:
                a[:, 7] = MODE_DENSE

    def describe(self) -> Dict[str, object]:
        d = super().describe()
        d.pop("image_size", None)
        d.update(num_points=self.num_points, use_rgb=self.use_rgb)
        return d

    def __getitem__(self, i: int) -> Dict[str, torch.Tensor]:
        sample = super().__getitem__(i)
        sample.pop("wrist")
        e, t = self.step_of(i)
        sample["points"] = torch.from_numpy(self._points[e][t])  # (N, C)
        return sample


def write_synthetic_multiview_dataset(
    path: str, episodes: int = 3, cameras: Sequence[str] = ("cam_left", "cam_right"), size: int = 24, seed: int = 0, **kw
) -> str:
    """Synthetic episodes (:func:`sphinx_lab.data.synthetic.synthetic_episode`, ``kw`` passed on)
    with random ``size`` x ``size`` images of each camera in ``cameras`` as ``rgb_<camera>`` fields
    (what ``--store-external-rgb`` stores); returns the path."""
    from sphinx_lab.data.synthetic import synthetic_episode
    from sphinx_lab.data.writer import DatasetWriter

    if os.path.exists(path):
        raise FileExistsError(f"{path} exists; choose another path or delete it")
    w = DatasetWriter(path, task=kw.get("task", "synthetic"), task_spec_hash="synthetic", backend="synthetic")
    for e in range(episodes):
        ep = synthetic_episode(seed + e, **kw)
        g = np.random.default_rng([seed + e, 5])
        for c in cameras:
            ep.steps[external_rgb_field(c)] = g.integers(0, 255, (ep.num_steps, size, size, 3), dtype=np.uint8)
        w.append(ep)
    return path
