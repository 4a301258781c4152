"""The dense policy's view of a hybrid dataset: wrist image + proprio -> a chunk of 8-D actions.

Which steps become training samples (paper section 3.3 and appendix B): every dense-mode step
*and* the waypoint-mode steps (in this kit every control step of a waypoint segment is recorded,
so these are the interpolated steps), so the dense policy tolerates a hand-over that comes a little
early or late; plus the final terminate step. ``waypoint_steps`` picks how many waypoint steps.

The action label of one step ``j`` (8-D, the hybrid executor's action, ``sphinx_lab.hybrid``)::

    a_j = [ pose_delta(ee_pos[j], ee_quat[j], action[j, :3], action[j, 3:7])   (6: Δpos, Δeuler)
            action[j, 7]                                                      (1: commanded gripper)
            mode label m_j ]                                                  (1: 0 / 1 / 2)

The 6-D part is :func:`sphinx_lab.geometry.pose_delta` (its one definition, which the executor
inverts with ``apply_pose_delta``). The mode label is the *next* step's recorded mode
``m_j = mode[j + 1]``, and the last ``terminate_tail`` (10) steps of a demo are labelled terminate
(2), so the executor's mode buffer sees several terminate values before it stops.

A sample at step ``t`` is the observation of step ``t`` (observation horizon 1) and the chunk
``a_t .. a_{t+H-1}`` (prediction horizon H = 16). Chunk steps past the episode's end repeat the last
action and are marked invalid (``valid = 0``); the loss masks them out.

Normalisation: :meth:`DenseDataset.normalizer_stats` gives per-dimension min/max of the action
labels and of the proprio over every step of the loaded episodes; the policy maps them to [-1, 1]
(as Chi et al.'s diffusion policy does) and keeps them as buffers, so inference un-normalises with
the same numbers. The samples themselves are in physical units.

Per sample (each time it is drawn), with ``augment``: the wrist image is shifted by a random
integer offset in ``[-shift_pad, shift_pad]`` pixels per axis (edge-padded, then cropped back:
DrQ's random shift). The wrist images are resized once, at load, by
:func:`sphinx_lab.policies.processor.resize_wrist` (the function ``DensePolicy.predict`` uses).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Optional, Tuple

import numpy as np
import torch
from torch.utils.data import Dataset

from sphinx_lab import geometry
from sphinx_lab.data.format import MODE_DENSE, MODE_TERMINATE, MODE_WAYPOINT, DatasetError
from sphinx_lab.data.reader import HybridDataset
from sphinx_lab.errors import ConfigError
from sphinx_lab.policies import processor

NEEDED_FIELDS = ("wrist_rgb", "ee_pos", "ee_quat", "gripper", "action", "mode")
"""The only per-step fields the dense dataset loads (no point clouds)."""

ACTION_DIM = 8
"""Δposition (3) + Δeuler (3) + gripper (1) + mode (1)."""

WAYPOINT_STEPS = ("all", "near_dense", "none")


@dataclass
class DenseDatasetConfig:
    """How a hybrid dataset is turned into dense-policy samples (horizon and image size are the
    policy's: ``DensePolicyConfig.horizon`` / ``image_size``, passed to :class:`DenseDataset`)."""

    shift_pad: int = 6
    """Random-shift augmentation: pad (pixels) of the random integer shift of the wrist image
    (paper: 6 at 96 px); 0 disables it."""
    terminate_tail: int = 10
    """The last N steps of every demo get the terminate mode label 2 (authors: 10)."""
    waypoint_steps: str = "all"
    """Which waypoint-mode (interpolated) steps become samples besides the dense steps: 'all' (the
    paper), 'near_dense' (only those within ``near_dense_window`` steps of a dense step) or 'none'."""
    near_dense_window: int = 16
    """With waypoint_steps='near_dense': how many steps before/after a dense segment are kept."""
    normalize_actions: bool = True
    """Map each action dimension's min/max over the dataset to [-1, 1] (Chi et al.; constant
    dimensions map to 0). False: the policy sees the raw actions, and the sampler's clipping to
    [-1, 1] then cuts the terminate mode 2 to 1: only for ablations."""
    normalize_proprio: bool = True
    """The same min/max normalisation of the proprio vector."""
    augment: bool = True
    """Apply the random shift (False: deterministic samples)."""
    max_episodes: Optional[int] = None
    """Use only the first N episodes of the file (None: all)."""

    def __post_init__(self):
        if self.waypoint_steps not in WAYPOINT_STEPS:
            raise ConfigError(f"data.waypoint_steps must be one of {WAYPOINT_STEPS}, got {self.waypoint_steps!r}")
        if self.shift_pad < 0 or self.terminate_tail < 0 or self.near_dense_window < 0:
            raise ConfigError("data.shift_pad, data.terminate_tail and data.near_dense_window must be >= 0")


def mode_labels(mode: np.ndarray, terminate_tail: int = 10) -> np.ndarray:
    """Per-step mode labels (T,) int64: the next step's mode, the last ``terminate_tail`` steps
    (and the last step always) terminate."""
    mode = np.asarray(mode, np.int64)
    lab = np.empty_like(mode)
    lab[:-1] = mode[1:]
    lab[-1] = MODE_TERMINATE
    if terminate_tail > 0:
        lab[-terminate_tail:] = MODE_TERMINATE
    return lab


def action_labels(ee_pos, ee_quat, action, mode, terminate_tail: int = 10) -> np.ndarray:
    """Per-step 8-D action labels (T, 8) float32 of one episode (see the module docstring)."""
    action = np.asarray(action, np.float64)
    delta = geometry.pose_delta(ee_pos, ee_quat, action[:, :3], action[:, 3:7])  # (T, 6)
    lab = mode_labels(mode, terminate_tail).astype(np.float64)[:, None]  # (T, 1)
    return np.concatenate([delta, action[:, 7:8], lab], axis=1).astype(np.float32)


def chunk_indices(t: int, T: int, horizon: int):
    """Steps of the chunk at ``t`` (clamped to the last step T-1) and their validity: (H,), (H,)."""
    j = t + np.arange(horizon)
    return np.minimum(j, T - 1), (j <= T - 1).astype(np.float32)


def sample_steps(mode: np.ndarray, cfg: DenseDatasetConfig) -> np.ndarray:
    """The steps of one episode that become samples (sorted int64): dense steps, the terminate
    step, and the waypoint steps ``cfg.waypoint_steps`` selects."""
    mode = np.asarray(mode)
    keep = np.isin(mode, (MODE_DENSE, MODE_TERMINATE))
    wp = mode == MODE_WAYPOINT
    if cfg.waypoint_steps == "all":
        keep |= wp
    elif cfg.waypoint_steps == "near_dense":
        dense = np.nonzero(mode == MODE_DENSE)[0]
        if len(dense):
            t = np.arange(len(mode))
            dist = np.abs(t[:, None] - dense[None, :]).min(axis=1)
            keep |= wp & (dist <= cfg.near_dense_window)
    return np.nonzero(keep)[0].astype(np.int64)


class DenseDataset(Dataset):
    """Torch dataset of dense-policy samples from a hybrid HDF5 file (see module docstring).

    ``ds[i]`` is a dict of tensors: wrist (3, S, S) float32 in [0, 1], proprio (10,), action (H, 8)
    (physical units), valid (H,), mode () (the label of the sample's own step), episode () (the
    index of the sample's episode, for error messages). ``horizon`` (H) and ``image_size`` (S) are
    the policy's (``DensePolicyConfig``). The random shift of sample ``i`` is drawn from
    ``(seed, epoch, i)``: call :meth:`set_epoch` once per epoch; the same epoch gives the same samples.
    """

    def __init__(
        self, path: str, cfg: Optional[DenseDatasetConfig] = None, seed: int = 0, horizon: int = 16, image_size: int = 96
    ):
        self.cfg = cfg or DenseDatasetConfig()
        if horizon < 1 or image_size < 8:
            raise ConfigError(f"horizon must be >= 1 and image_size >= 8 (got {horizon}, {image_size})")
        self.path, self.seed, self.epoch = str(path), int(seed), 0
        self.horizon, self.image_size = int(horizon), int(image_size)
        hd = HybridDataset(self.path)
        if len(hd) == 0:
            raise DatasetError(self.path, "holds no committed episodes", hint="generate some with `sphinx-lab generate`")
        self.task = hd.attrs.get("task", "")
        self.controller = hd.meta[0].get("controller", {})
        n_eps = len(hd) if self.cfg.max_episodes is None else min(len(hd), int(self.cfg.max_episodes))
        self.num_episodes = n_eps
        self.episode_names = [hd.names[e] for e in range(n_eps)]
        # Per episode, in memory: resized images (T, 3, S, S) uint8, proprio (T, 10), labels (T, 8).
        self._images: List[np.ndarray] = []
        self._proprio: List[np.ndarray] = []
        self._actions: List[np.ndarray] = []
        index = []  # (episode, step) of every sample
        self.counts = {"episodes": n_eps, "dense": 0, "waypoint": 0, "terminate": 0}
        for e in range(n_eps):
            s = hd.load(e, fields=NEEDED_FIELDS).steps
            m = s["mode"].astype(np.int64)
            self._images.append(processor.resize_wrist(s["wrist_rgb"], self.image_size))
            self._proprio.append(processor.encode_dense_proprio(s["ee_pos"], s["ee_quat"], s["gripper"]))
            self._actions.append(action_labels(s["ee_pos"], s["ee_quat"], s["action"], m, self.cfg.terminate_tail))
            steps = sample_steps(m, self.cfg)
            for name, k in (("waypoint", MODE_WAYPOINT), ("dense", MODE_DENSE), ("terminate", MODE_TERMINATE)):
                self.counts[name] += int((m[steps] == k).sum())
            index += [(e, int(t)) for t in steps]
        if not index:
            raise DatasetError(
                self.path,
                f"no dense-policy samples with waypoint_steps={self.cfg.waypoint_steps!r}",
                hint="the episodes have no dense steps; use --data.waypoint-steps all",
            )
        self._index = np.asarray(index, np.int64)  # (S, 2)

    # -- bookkeeping ---------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self._index)

    def step_of(self, i: int) -> Tuple[int, int]:
        """(episode index, step) of sample ``i``."""
        e, t = self._index[int(i)]
        return int(e), int(t)

    def normalizer_stats(self) -> Dict[str, np.ndarray]:
        """Per-dimension ``action_min``/``action_max`` (8,) and ``proprio_min``/``proprio_max`` (10,)
        over every step of the loaded episodes (a superset of every chunk's steps). A part whose
        normalisation is off gets min -1, max 1 (the identity map)."""
        acts, prop = np.concatenate(self._actions), np.concatenate(self._proprio)
        out = {}
        for name, x, on in (("action", acts, self.cfg.normalize_actions), ("proprio", prop, self.cfg.normalize_proprio)):
            d = x.shape[1]
            out[f"{name}_min"] = x.min(0).astype(np.float32) if on else -np.ones(d, np.float32)
            out[f"{name}_max"] = x.max(0).astype(np.float32) if on else np.ones(d, np.float32)
        return out

    def describe(self) -> Dict[str, object]:
        """Sample counts per mode of the sample's step, total, and the normalisation stats."""
        return {
            **self.counts,
            "total": len(self),
            "waypoint_steps": self.cfg.waypoint_steps,
            "horizon": self.horizon,
            "image_size": self.image_size,
            "path": self.path,
            "task": self.task,
            **{k: v.tolist() for k, v in self.normalizer_stats().items()},
        }

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    # -- one sample ----------------------------------------------------------------------------

    def __getitem__(self, i: int) -> Dict[str, torch.Tensor]:
        e, t = self.step_of(i)
        img = self._images[e][t]  # (3, S, S) uint8
        pad = self.cfg.shift_pad
        if self.cfg.augment and pad > 0:
            rng = np.random.default_rng([self.seed, self.epoch, int(i)])
            dy, dx = rng.integers(0, 2 * pad + 1, size=2)
            S = self.image_size
            img = np.pad(img, ((0, 0), (pad, pad), (pad, pad)), mode="edge")[:, dy : dy + S, dx : dx + S]
        acts = self._actions[e]
        idx, valid = chunk_indices(t, len(acts), self.horizon)  # (H,), (H,)
        return {
            "wrist": torch.from_numpy(processor.wrist_to_float(img)),
            "proprio": torch.from_numpy(self._proprio[e][t].copy()),
            "action": torch.from_numpy(acts[idx]),
            "valid": torch.from_numpy(valid),
            "mode": torch.tensor(int(acts[t, 7])),
            "episode": torch.tensor(e),
        }


def collate(samples: List[Dict[str, torch.Tensor]]) -> Dict[str, torch.Tensor]:
    """Stack a list of samples into a batch (every field gains a leading B)."""
    return {k: torch.stack([s[k] for s in samples]) for k in samples[0]}
