"""Observation processing, kept apart from the model (as LeRobot's processors): one observation
in, the waypoint policy's input tensors out.

Training and inference use the same code, so they cannot drift apart:
:meth:`sphinx_lab.data.waypoint_dataset.WaypointDataset.__getitem__` (training samples, before
augmentation) and :meth:`sphinx_lab.policies.waypoint.WaypointPolicy.predict` (closed loop) both
call :func:`encode_observation`.

One observation (the fields of ``sphinx_lab.sim.base.Observation`` and of one dataset step)::

    points_xyz    (M, 3) float      fused, cropped world-frame cloud, metres
    points_rgb    (M, 3) uint8      colours 0..255
    points_count  ()     int        real points; rows >= points_count are padding
    ee_pos        (3,)   float      TCP position (world, metres)
    ee_quat       (4,)   float      TCP orientation, wxyz (world)
    gripper       ()     float      measured opening, 1 open .. 0 closed

Encoded (:func:`encode_observation`; ``idx`` (..., N) picks N cloud points, e.g. one FPS sample
(N,) for training or P FPS passes (P, N) at inference)::

    xyz      (..., N, 3) float32    world metres, no normalisation (as in the authors' code)
    rgb      (..., N, 3) float32    colours in 0..1
    proprio  (7,)        float32    ee position (3), ee tool-Euler xyz (3), gripper opening (1)

Model inputs (:func:`to_model_inputs`, what ``WaypointPolicy.forward`` takes), batched::

    xyz (B, N, 3), rgb (B, N, 3), proprio (B, 7)      float32 torch tensors; B = P passes at inference

The point tokens read :func:`point_inputs` of them: ``(x, y, z, r, g, b)`` (the default) or, with
``WaypointPolicyConfig.point_features = "xyz"``, ``(x, y, z)`` only.

The dense policy's observation (wrist image + proprio, :func:`encode_dense_observation`) is
processed by the functions at the end of this module, shared the same way by
:class:`sphinx_lab.data.dense_dataset.DenseDataset` and :meth:`sphinx_lab.policies.dense.DensePolicy.predict`.
"""

from __future__ import annotations

from typing import Any, Dict, Optional

import numpy as np
import torch

from sphinx_lab import geometry

PROPRIO_DIM = 7
"""ee position (3) + ee tool-Euler (3) + gripper opening (1)."""
POINT_DIM = 6
"""Per-point features: xyz (3) + rgb (3)."""
POINT_FEATURES: Dict[str, int] = {"xyzrgb": 6, "xyz": 3}
"""``WaypointPolicyConfig.point_features`` -> the width of a point token's input (:func:`point_inputs`)."""


def encode_proprio(ee_pos, ee_quat, gripper) -> np.ndarray:
    """Proprio vector (7,) float32: ee position (3,), tool-Euler angles of ``ee_quat`` (wxyz) (3,), gripper (1,)."""
    return np.concatenate(
        [np.asarray(ee_pos, np.float64), geometry.tool_euler(np.asarray(ee_quat, np.float64)), [float(gripper)]]
    ).astype(np.float32)


def read_observation(obs: Any) -> Dict[str, np.ndarray]:
    """The fields of one observation (an ``Observation`` or a dict with the same keys), with the
    cloud cut to its ``points_count`` real points: points_xyz (M, 3) float32, points_rgb (M, 3)
    uint8, ee_pos (3,), ee_quat (4,), gripper (). Raises ValueError on an empty cloud."""
    get = (lambda k: obs[k]) if isinstance(obs, dict) else (lambda k: getattr(obs, k))
    count = int(get("points_count"))
    out = {
        "points_xyz": np.asarray(get("points_xyz"), dtype=np.float32)[:count],
        "points_rgb": np.asarray(get("points_rgb"))[:count],
        "ee_pos": np.asarray(get("ee_pos")),
        "ee_quat": np.asarray(get("ee_quat")),
        "gripper": np.asarray(get("gripper")),
    }
    if len(out["points_xyz"]) == 0:
        raise ValueError("got an empty point cloud (points_count = 0); check the task's crop box and cameras")
    return out


def encode_observation(
    points_xyz, points_rgb, ee_pos, ee_quat, gripper, idx: Optional[np.ndarray] = None
) -> Dict[str, np.ndarray]:
    """One observation -> ``{"xyz": (..., N, 3), "rgb": (..., N, 3), "proprio": (7,)}`` float32
    numpy arrays (see the module docstring). ``idx`` (..., N) selects the points (None: all M)."""
    xyz = np.asarray(points_xyz, dtype=np.float32)
    rgb = np.asarray(points_rgb)
    if idx is not None:
        xyz, rgb = xyz[idx], rgb[idx]
    return {
        "xyz": xyz.astype(np.float32),
        "rgb": rgb.astype(np.float32) / 255.0,
        "proprio": encode_proprio(ee_pos, ee_quat, gripper),
    }


def to_model_inputs(enc: Dict[str, np.ndarray], device: Optional[torch.device] = None) -> Dict[str, torch.Tensor]:
    """Encoded arrays -> batched torch tensors ``xyz`` (B, N, 3), ``rgb`` (B, N, 3), ``proprio``
    (B, 7) on ``device``; an unbatched cloud (N, 3) becomes B = 1, the proprio is repeated B times."""
    xyz = torch.as_tensor(enc["xyz"], device=device)
    rgb = torch.as_tensor(enc["rgb"], device=device)
    if xyz.ndim == 2:
        xyz, rgb = xyz[None], rgb[None]
    prop = torch.as_tensor(enc["proprio"], device=device)
    if prop.ndim == 1:
        prop = prop[None].expand(xyz.shape[0], -1)
    return {"xyz": xyz, "rgb": rgb, "proprio": prop}


def point_inputs(xyz: torch.Tensor, rgb: torch.Tensor, features: str = "xyzrgb") -> torch.Tensor:
    """The per-point input of the point tokens: ``xyzrgb`` -> cat(xyz, rgb) (..., N, 6); ``xyz`` ->
    xyz (..., N, 3), the colours dropped (a model built so never reads them)."""
    if features == "xyzrgb":
        return torch.cat([xyz, rgb], dim=-1)
    if features == "xyz":
        return xyz
    raise ValueError(f"unknown point features {features!r}; choose one of {sorted(POINT_FEATURES)}")


# ----------------------------------------------------------------------------------------------
# The dense policy's observation: the wrist image and proprio (sphinx_lab.policies.dense).
# Used by sphinx_lab.data.dense_dataset.DenseDataset (once per episode, at load) and by
# DensePolicy.predict (once per call), so training and inference see the same pixels::
#
#     wrist    (3, S, S) float32   the wrist RGB image resized to S x S, values in 0..1
#     proprio  (10,)     float32   ee position (3), the first two columns of the ee rotation
#                                  matrix (6), gripper opening (1)
#
# The rotation enters as two matrix columns (Zhou et al. 2019), not as the quaternion: q and -q
# are the same rotation and a simulator may report either, so a quaternion input can jump.
# ----------------------------------------------------------------------------------------------

DENSE_PROPRIO_DIM = 10
"""ee position (3) + first two columns of the ee rotation matrix (6) + gripper opening (1)."""


def encode_dense_proprio(ee_pos, ee_quat, gripper) -> np.ndarray:
    """Dense proprio (..., 10) float32 from ee_pos (..., 3), ee_quat (..., 4) wxyz, gripper (...)."""
    R = geometry.quat_to_matrix(np.asarray(ee_quat, np.float64))  # (..., 3, 3)
    cols = np.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)  # (..., 6)
    g = np.asarray(gripper, np.float64)[..., None]  # (..., 1)
    return np.concatenate([np.asarray(ee_pos, np.float64), cols, g], axis=-1).astype(np.float32)


def resize_wrist(images, size: int, chunk: int = 256) -> np.ndarray:
    """Wrist images (..., H, W, 3) uint8 -> (..., 3, size, size) uint8, channels first.

    Bilinear with antialiasing (``F.interpolate(..., antialias=True)``), rounded back to uint8;
    an image already ``size`` x ``size`` is only transposed. Processed ``chunk`` images at a time."""
    a = np.asarray(images)
    if a.ndim < 3 or a.shape[-1] != 3:
        raise ValueError(f"wrist images must be (..., H, W, 3) uint8, got shape {a.shape}")
    lead, (H, W) = a.shape[:-3], a.shape[-3:-1]
    flat = a.reshape((-1, H, W, 3))
    if (H, W) == (size, size):
        out = np.ascontiguousarray(flat.transpose(0, 3, 1, 2))
    else:
        out = np.empty((len(flat), 3, size, size), np.uint8)
        for i in range(0, len(flat), chunk):
            x = torch.from_numpy(np.ascontiguousarray(flat[i : i + chunk])).permute(0, 3, 1, 2).float()  # (n, 3, H, W)
            y = torch.nn.functional.interpolate(x, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
            out[i : i + chunk] = y.round().clamp(0, 255).to(torch.uint8).numpy()
    return out.reshape(lead + (3, size, size))


def wrist_to_float(images: np.ndarray) -> np.ndarray:
    """(..., 3, S, S) uint8 -> float32 in 0..1."""
    return np.asarray(images, np.float32) / 255.0


def encode_dense_observation(wrist_rgb, ee_pos, ee_quat, gripper, image_size: int) -> Dict[str, np.ndarray]:
    """One observation -> ``{"wrist": (3, S, S) float32 in 0..1, "proprio": (10,) float32}``."""
    return {
        "wrist": wrist_to_float(resize_wrist(wrist_rgb, image_size)),
        "proprio": encode_dense_proprio(ee_pos, ee_quat, gripper),
    }


def read_dense_observation(obs: Any) -> Dict[str, np.ndarray]:
    """The fields the dense policy reads from an observation (an ``Observation`` or a dict):
    wrist_rgb (H, W, 3) uint8, ee_pos (3,), ee_quat (4,), gripper ()."""
    get = (lambda k: obs[k]) if isinstance(obs, dict) else (lambda k: getattr(obs, k))
    wrist = get("wrist_rgb")
    if wrist is None or np.asarray(wrist).ndim != 3:
        raise ValueError("the dense policy needs the wrist image (H, W, 3) uint8; the observation has none")
    return {
        "wrist_rgb": np.asarray(wrist),
        "ee_pos": np.asarray(get("ee_pos")),
        "ee_quat": np.asarray(get("ee_quat")),
        "gripper": np.asarray(get("gripper")),
    }
