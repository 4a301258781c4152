"""Small, valid synthetic episodes in the hybrid format, for tests and notebooks.

The scene is a box-shaped "object" on the table; every episode has a few waypoint segments whose
interpolated steps move the ee linearly towards the waypoint, an optional dense segment, and a final
terminate step. Nothing here is random unless you pass an RNG.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from sphinx_lab.data.format import MODE_DENSE, MODE_TERMINATE, MODE_WAYPOINT, Episode
from sphinx_lab.geometry import quat_to_euler, tool_euler, top_down_quat


def synthetic_episode(rng: np.random.Generator, num_points: int = 256, seg_lens=(5, 4, 6), dense_len: int = 0,
                      wrist: int = 16, seed: int = 0, task: str = "synthetic") -> Episode:
    """An episode of ``sum(seg_lens) + dense_len + 1`` steps (the last one is ``terminate``)."""
    center = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), 0.03])
    obj = center + rng.uniform(-0.03, 0.03, size=(num_points // 2, 3))
    table = np.c_[rng.uniform(-0.3, 0.3, (num_points - len(obj), 2)), rng.uniform(0.005, 0.01, num_points - len(obj))]
    cloud = np.concatenate([obj, table]).astype(np.float32)
    rgb = np.concatenate([np.tile([200, 30, 30], (len(obj), 1)), np.tile([120, 120, 120], (len(table), 1))]).astype(np.uint8)
    T = int(sum(seg_lens)) + dense_len + 1
    st = {k: [] for k in ("ee_pos", "ee_quat", "gripper", "action", "mode", "waypoint", "segment_id", "segment_start", "segment_len", "salient")}
    ee = np.array([-0.1, 0.0, 0.3])
    q = top_down_quat(0.0)
    grip = 1.0
    t = 0
    for sid, k in enumerate(seg_lens):
        tgt = center + np.array([0, 0, 0.1 if sid % 2 == 0 else 0.02]) + rng.normal(0, 0.005, 3)
        g_tgt = 1.0 if sid % 2 == 0 else 0.0
        click = obj[rng.integers(len(obj))]
        wp = np.concatenate([tgt, tool_euler(q), [g_tgt]])
        start = t
        p0 = ee.copy()
        for i in range(k):
            st["ee_pos"].append(ee.copy()); st["ee_quat"].append(q.copy()); st["gripper"].append(grip)
            ee = p0 + (i + 1) / k * (tgt - p0)
            st["action"].append(np.concatenate([ee, q, [g_tgt]]))
            st["mode"].append(MODE_WAYPOINT); st["waypoint"].append(wp); st["segment_id"].append(sid)
            st["segment_start"].append(start); st["segment_len"].append(k); st["salient"].append(click)
            t += 1
        grip = g_tgt
    for i in range(dense_len):
        st["ee_pos"].append(ee.copy()); st["ee_quat"].append(q.copy()); st["gripper"].append(grip)
        ee = ee + np.array([0.0, 0.002, 0.0])
        st["action"].append(np.concatenate([ee, q, [grip]]))
        st["mode"].append(MODE_DENSE); st["waypoint"].append(np.zeros(7)); st["segment_id"].append(len(seg_lens))
        st["segment_start"].append(t - i); st["segment_len"].append(dense_len); st["salient"].append(np.zeros(3))
        t += 1
    st["ee_pos"].append(ee.copy()); st["ee_quat"].append(q.copy()); st["gripper"].append(grip)
    st["action"].append(np.concatenate([ee, q, [grip]])); st["mode"].append(MODE_TERMINATE)
    st["waypoint"].append(np.zeros(7)); st["segment_id"].append(len(seg_lens) + (1 if dense_len else 0))
    st["segment_start"].append(t); st["segment_len"].append(1); st["salient"].append(np.zeros(3))
    steps = {k: np.asarray(v) for k, v in st.items()}
    jitter = rng.normal(0, 0.001, (T, num_points, 3)).astype(np.float32)
    steps["points_xyz"] = (cloud[None] + jitter).astype(np.float32)
    steps["points_rgb"] = np.repeat(rgb[None], T, 0)
    steps["points_count"] = np.full(T, num_points, np.int32)
    steps["wrist_rgb"] = rng.integers(0, 255, (T, wrist, wrist, 3), dtype=np.uint8)
    return Episode(steps=steps, seed=seed, success=True, task=task, backend="synthetic", demonstrator="synthetic",
                   demonstrator_version="1", controller={"delta": 0.01}, cameras={"front": {"K": np.eye(3).tolist()}})
