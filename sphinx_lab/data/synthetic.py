"""The one synthetic-dataset generator: valid hybrid episodes with a known structure, no simulator.

Used by the tests, the benchmarks and the exercises. The scene is a 4 cm red cube (the object) at
a random xy and a flat blue pad (the goal) at another; the cloud holds both plus a few grey
table-height distractor points (colours 200/30/30, 30/30/200, 120/120/120). The default plan is a
pick and place with exactly known waypoints, clicks and segments::

    above the cube (open) -> at the cube (close) -> lift -> above the pad -> release (open)

Each motion segment moves the ee along a straight line in ``seg_len`` steps; a segment that
changes the gripper lasts ``settle`` more steps. The cube follows the ee while it is grasped.
Salient clicks are on the cube top, then on the pad. An optional dense segment (``dense_len``
steps, salient NaN as in recorded data) comes before the final terminate step.

``seg_lens=(k_0, k_1, ...)`` instead gives exactly ``len(seg_lens)`` waypoint segments of those
lengths (no settle steps; the plan above repeated as needed), so an episode has
``sum(seg_lens) + dense_len + 1`` steps.

The randomness comes from ``rng``: an int seed (the same seed gives the same episode) or a
``numpy`` Generator (successive calls give different episodes).
"""

from __future__ import annotations

import os
from typing import Dict, Optional, Sequence, Union

import numpy as np

from sphinx_lab import geometry
from sphinx_lab.data.format import MODE_DENSE, MODE_TERMINATE, MODE_WAYPOINT, Episode
from sphinx_lab.data.writer import DatasetWriter


def synthetic_episode(
    rng: Union[int, np.random.Generator] = 0,
    num_points: int = 512,
    seg_len: int = 10,
    settle: int = 3,
    seg_lens: Optional[Sequence[int]] = None,
    dense_len: int = 0,
    wrist: int = 8,
    seed: Optional[int] = None,
    task: str = "synthetic",
) -> Episode:
    """One synthetic episode (see the module docstring).

    Args:
        rng: an int seed or a numpy Generator.
        num_points: points per cloud (N).
        seg_len, settle: steps per motion segment, and the extra steps of a gripper change (default plan).
        seg_lens: explicit waypoint-segment lengths (overrides ``seg_len`` and ``settle``).
        dense_len: steps of a dense segment before the terminate step (0: none).
        wrist: side of the (random) wrist images, pixels.
        seed: the episode's recorded seed (default: ``rng`` if it is an int, else 0).
        task: the episode's task name.
    """
    if isinstance(rng, (int, np.integer)):
        seed = int(rng) if seed is None else seed
        rng = np.random.default_rng([int(rng), 77])
    seed = 0 if seed is None else int(seed)
    cube = np.array([rng.uniform(-0.15, 0.05), rng.uniform(-0.2, 0.2), 0.02])
    pad = np.array([rng.uniform(0.1, 0.2), rng.uniform(-0.2, 0.2), 0.005])
    yaw = rng.uniform(-0.6, 0.6)
    n_cube, n_pad = num_points // 2, num_points // 3
    n_rest = num_points - n_cube - n_pad
    cube_pts0 = rng.uniform(-0.02, 0.02, size=(n_cube, 3))  # relative to the cube centre
    pad_pts = pad + np.c_[rng.uniform(-0.05, 0.05, size=(n_pad, 2)), np.zeros(n_pad)]
    rest = np.c_[rng.uniform(-0.3, 0.3, size=(n_rest, 2)), rng.uniform(0.005, 0.01, size=n_rest)]
    col = np.concatenate(
        [np.tile([200, 30, 30], (n_cube, 1)), np.tile([30, 30, 200], (n_pad, 1)), np.tile([120, 120, 120], (n_rest, 1))]
    ).astype(np.uint8)
    q_top = geometry.top_down_quat(yaw)
    euler = geometry.tool_euler(q_top)
    home = np.array([-0.2, 0.0, 0.3])
    # (position, gripper after the segment, click, object attached during the segment)
    plan = [
        (cube + [0, 0, 0.10], 1.0, cube + [0, 0, 0.02], False),
        (cube + [0, 0, 0.00], 0.0, cube + [0, 0, 0.02], False),
        (cube + [0, 0, 0.15], 0.0, cube + [0, 0, 0.02], True),
        (pad + [0, 0, 0.10], 0.0, pad, True),
        (pad + [0, 0, 0.06], 1.0, pad, True),
    ]
    n_seg = len(plan) if seg_lens is None else len(seg_lens)
    steps: Dict[str, list] = {
        k: []
        for k in (
            "points_xyz",
            "ee_pos",
            "ee_quat",
            "gripper",
            "mode",
            "waypoint",
            "segment_id",
            "segment_start",
            "segment_len",
            "salient",
            "action",
        )
    }
    ee, grip, obj = home.copy(), 1.0, cube.copy()
    t = 0

    def emit(mode, wp, seg, start, k, click, cmd_pos, cmd_g):
        steps["points_xyz"].append(np.concatenate([obj + cube_pts0, pad_pts, rest]))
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

    for seg in range(n_seg):
        pos, g, click, attached = plan[seg % len(plan)]
        if seg_lens is None:
            move = seg_len
            k = seg_len + (settle if abs(g - grip) > 0.25 else 0)
        else:
            move = k = int(seg_lens[seg])
        wp = np.r_[pos, euler, g]
        start, p0 = t, ee.copy()
        for j in range(k):
            cmd = p0 + (pos - p0) * min(1.0, (j + 1) / move)
            emit(MODE_WAYPOINT, wp, seg, start, k, click, cmd, g if (seg_lens is not None or j >= move) else grip)
            ee = cmd.copy()
            if attached:
                obj = ee.copy()
            if j >= move:
                grip = g
            t += 1
        grip = g
    start = t
    for j in range(dense_len):  # a small dense motion along +y; no salient click (NaN)
        cmd = ee + np.array([0.0, 0.002, 0.0])
        emit(MODE_DENSE, np.r_[cmd, euler, grip], n_seg, start, dense_len, np.full(3, np.nan), cmd, grip)
        ee = cmd
        t += 1
    emit(MODE_TERMINATE, np.r_[ee, euler, grip], n_seg + (1 if dense_len else 0), t, 1, obj, ee, grip)
    T = len(steps["mode"])
    arr = {
        "points_xyz": np.stack(steps["points_xyz"]).astype(np.float32),
        "points_rgb": np.repeat(col[None], T, 0),
        "points_count": np.full(T, num_points, np.int32),
        "wrist_rgb": rng.integers(0, 255, (T, wrist, wrist, 3), dtype=np.uint8),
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
    return Episode(
        steps=arr,
        seed=seed,
        success=True,
        task=task,
        backend="synthetic",
        demonstrator="synthetic",
        demonstrator_version="1",
        controller={"delta": 0.01},
        cameras={"front": {"K": np.eye(3).tolist()}},
    )


def write_synthetic_dataset(path: str, episodes: int = 4, num_points: int = 512, seg_len: int = 10, seed: int = 0, **kw) -> str:
    """Write ``episodes`` :func:`synthetic_episode` s (seeds ``seed, seed+1, ...``; ``kw`` passed on)
    to a new hybrid dataset at ``path``; returns the path."""
    if os.path.exists(path):
        raise FileExistsError(f"{path} exists; choose another path or delete it")
    w = DatasetWriter(path, task=kw.get("task", "synthetic"), task_spec_hash="synthetic", backend="synthetic")
    for e in range(episodes):
        w.append(synthetic_episode(seed + e, num_points=num_points, seg_len=seg_len, **kw))
    return path
