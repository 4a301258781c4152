"""Benchmark where the policy's points land: the mean number of points per step on each task object.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_points.py --label after          # all tasks, PyBullet
    .venv/bin/python benchmarks/bench_points.py --tasks can square --episodes 3 --label try

For every task it records ``--episodes`` scripted demonstrations (seeds 0..E-1) with observations,
exactly as ``sphinx-lab generate`` stores them (the fused, cropped cloud FPS'd to ``--stored``
points per step), then, per step, draws the policy's cloud as training does
(``geometry.fps(cloud, --num-points, rng)``, a random start: the teach preset's N = 256) and labels
each of those points by the object part it lies on. The segmentation is geometric: a point belongs
to a part when it lies within ``--tol`` of one of the part's primitives (box, cylinder, convex
mesh: the task spec's own shapes, placed at the object poses of that step), so it is simulator-free
and the same on both backends. The parts:

    can, bin (target bin), start_bin, nut_handle, nut_ring, peg, drawer_handle (bar + standoffs),
    drawer (the rest of the drawer and cabinet), gripper (within 6 cm of the hand's axis from the
    TCP to 12 cm above it, and on no object), other (the arm above the hand, anything else)

Results go to ``benchmarks/results/points.json`` under ``[label][task]`` (other labels in the file
are kept), with the crop box, the cameras and the settings they were measured with.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Dict, List, Tuple

import numpy as np

from sphinx_lab import io


@dataclass
class PointsConfig:
    """Options of the point-count benchmark."""

    tasks: List[str] = field(default_factory=lambda: ["can", "square", "drawer"])
    """Tasks to measure."""
    episodes: int = 5
    """Scripted episodes per task (seeds 0 .. episodes-1)."""
    backend: str = "pybullet"
    """Simulator backend."""
    num_points: int = 256
    """Points the policy sees per step (the teach preset's ``policy.num_points``)."""
    stored: int = 2048
    """Points stored per step in the dataset (``sphinx-lab generate --num-points``)."""
    tol: float = 0.005
    """A point within this distance (metres) of a part's surface is on that part."""
    label: str = "after"
    """Key of this measurement in the results file (e.g. ``before`` / ``after``)."""
    out: str = "benchmarks/results/points.json"
    """Results file (JSON); other labels in it are kept."""


# ----------------------------------------------------------------------------------------------
# distances to the spec's primitives (all vectorised over points (M, 3))
# ----------------------------------------------------------------------------------------------


def _local(points: np.ndarray, pose) -> np.ndarray:
    T = pose.matrix()
    return (points - T[:3, 3]) @ T[:3, :3]  # world -> local (M, 3)


def shape_distance(points: np.ndarray, shape, body_pose) -> np.ndarray:
    """Unsigned distance (M,) of world ``points`` to the surface of ``shape`` (a spec Box, Cylinder
    or ConvexMesh placed at ``shape.pose`` in a body at ``body_pose``). For a convex mesh it is the
    largest face-plane distance, exact on the faces and a lower bound near edges."""
    from sphinx_lab.spec import Box, ConvexMesh, Cylinder

    q = _local(points, body_pose * shape.pose)
    if isinstance(shape, Box):
        d = np.abs(q) - np.asarray(shape.half_size)
        out = np.linalg.norm(np.maximum(d, 0.0), axis=1)
        inside = d.max(axis=1)
        return np.where(inside > 0, out, -inside)
    if isinstance(shape, Cylinder):
        dr = np.linalg.norm(q[:, :2], axis=1) - shape.radius
        dz = np.abs(q[:, 2]) - shape.half_length
        d = np.stack([dr, dz], 1)
        out = np.linalg.norm(np.maximum(d, 0.0), axis=1)
        inside = d.max(axis=1)
        return np.where(inside > 0, out, -inside)
    if isinstance(shape, ConvexMesh):
        v = np.asarray(shape.vertices, dtype=np.float64)
        f = np.asarray(shape.faces, dtype=np.int64)
        n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        c = v.mean(0)
        sign = np.sign(((v[f[:, 0]] - c) * n).sum(1))  # orient the normals outwards
        n *= sign[:, None]
        off = (v[f[:, 0]] * n).sum(1)
        return np.abs((q @ n.T - off).max(axis=1))
    raise TypeError(type(shape).__name__)


def part_shapes(spec, state) -> List[Tuple[str, object, object]]:
    """(part name, shape, body pose) for every shape of the scene's objects at ``state``."""
    from sphinx_lab.spec import Pose

    scene = spec.scene()
    out = []
    for b in scene.bodies:
        if b.name == "table":
            continue
        pose = state.object_poses.get(b.name, b.pose)
        for i, s in enumerate(b.shapes):
            if b.name == "nut":
                part = "nut_handle" if i == len(b.shapes) - 1 else "nut_ring"
            else:
                part = b.name
            out.append((part, s, pose))
    for a in scene.articulations:
        base = state.articulation_poses.get(a.name, a.pose)
        q = state.joint_positions.get(a.joint_name, 0.0)
        axis = np.asarray(a.axis, dtype=np.float64)
        link = base * Pose(tuple(float(x) for x in axis / np.linalg.norm(axis) * q))
        for s in a.base_shapes:
            out.append(("drawer", s, base))
        n = len(a.link_shapes)
        for i, s in enumerate(a.link_shapes):
            # the drawer task's last three link shapes are the handle: the bar and its two standoffs
            out.append(("drawer_handle" if i >= n - 3 else "drawer", s, link))
    return out


def label_points(points: np.ndarray, spec, state, ee_pose, tol: float) -> np.ndarray:
    """A part name per point (M,) (object dtype): the nearest part within ``tol``, else gripper / other."""
    parts = part_shapes(spec, state)
    best = np.full(len(points), np.inf)
    lab = np.full(len(points), "other", dtype=object)
    for part, s, pose in parts:
        d = shape_distance(points, s, pose)
        better = (d < tol) & (d < best)
        best[better] = d[better]
        lab[better] = part
    # the gripper: near the hand's axis, from the TCP up the tool (tool z points down) 12 cm
    R = ee_pose.matrix()[:3, :3]
    up = -R[:, 2]
    rel = points - ee_pose.pa
    t = np.clip(rel @ up, 0.0, 0.12)
    near = np.linalg.norm(rel - t[:, None] * up, axis=1) < 0.06
    lab[(lab == "other") & near] = "gripper"
    return lab


class _StateRecorder:
    """Wraps a backend: every ``capture()`` also stores the state it was taken in."""

    def __init__(self, sim):
        self._sim = sim
        self.states = []

    def capture(self):
        self.states.append(self._sim.get_state())
        return self._sim.capture()

    def __getattr__(self, k):
        return getattr(self._sim, k)


PARTS = ("can", "bin", "start_bin", "nut_handle", "nut_ring", "peg", "drawer_handle", "drawer", "gripper", "other")


def measure_task(task: str, cfg: PointsConfig) -> Dict:
    from sphinx_lab import geometry as G
    from sphinx_lab import tasks as registry
    from sphinx_lab.recorder import record_episode
    from sphinx_lab.sim.base import SimConfig, make_backend

    spec = registry.get(task)
    sim = make_backend(cfg.backend, spec, SimConfig(num_points=cfg.stored))
    counts: Dict[str, List[float]] = {p: [] for p in PARTS}
    full = {p: [] for p in PARTS}
    raw, ok, t0 = [], 0, time.time()
    try:
        for seed in range(cfg.episodes):
            rec = _StateRecorder(sim)
            ep, info = record_episode(rec, spec, seed)
            ok += bool(info["success"])
            rng = np.random.default_rng([seed, 256])
            st = ep.steps
            for k, state in enumerate(rec.states):
                xyz = np.asarray(st["points_xyz"][k], dtype=np.float64)[: int(st["points_count"][k])]
                raw.append(int(st["points_count"][k]))
                idx = G.fps(xyz, cfg.num_points, rng=rng)
                lab = label_points(xyz[idx], spec, state, state.ee_pose, cfg.tol)
                lab_all = label_points(xyz, spec, state, state.ee_pose, cfg.tol)
                for p in PARTS:
                    counts[p].append(float((lab == p).sum()))
                    full[p].append(float((lab_all == p).mean()))
    finally:
        sim.close()
    scene = spec.scene()
    present = {p for p, _, _ in part_shapes(spec, spec_state(spec))} | {"gripper", "other"}
    return {
        "task": task,
        "backend": cfg.backend,
        "episodes": cfg.episodes,
        "demo_successes": ok,
        "steps": len(counts["other"]),
        "num_points": cfg.num_points,
        "stored": cfg.stored,
        "tol": cfg.tol,
        "mean_points_per_step": {p: round(float(np.mean(v)), 2) for p, v in counts.items() if p in present},
        "fraction_of_stored_cloud": {p: round(float(np.mean(v)), 4) for p, v in full.items() if p in present},
        "mean_cropped_cloud_size": round(float(np.mean(raw)), 1),
        "crop_min": list(scene.crop_min),
        "crop_max": list(scene.crop_max),
        "cameras": [
            {"name": c.name, "eye": list(c.eye), "target": list(c.target), "size": [c.width, c.height], "fov_y_deg": c.fov_y_deg}
            for c in scene.external_cameras()
        ],
        "wall_s": round(time.time() - t0, 1),
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }


def spec_state(spec):
    """The state at seed 0 (enough to list which parts a scene has)."""
    from sphinx_lab.spec import Pose, SimState

    init = spec.initial_state(0)
    return SimState(
        object_poses=init.object_poses,
        joint_positions=init.joint_positions,
        articulation_poses=init.articulation_poses,
        ee_pose=Pose(),
        gripper=1.0,
    )


def main(cfg: PointsConfig) -> Dict:
    data = io.read_json(cfg.out) if os.path.exists(cfg.out) else {}
    data.setdefault(cfg.label, {})
    for task in cfg.tasks:
        r = measure_task(task, cfg)
        data[cfg.label][task] = r
        io.write_json(cfg.out, data, indent=1)
        print(task, r["mean_points_per_step"], f"(cloud {r['mean_cropped_cloud_size']} px, {r['wall_s']} s)", flush=True)
    return data


if __name__ == "__main__":
    import tyro

    main(tyro.cli(PointsConfig))
