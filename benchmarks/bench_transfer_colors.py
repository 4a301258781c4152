"""The point colours of the two simulator backends at the same scene (issue 17, cross-simulator transfer).

    .venv/bin/python benchmarks/bench_transfer_colors.py [--seeds 5] [--tasks can square cup_stack]

For every task and seed, both backends (``pybullet``, ``maniskill``) are reset to the same initial
state (``spec.initial_state(seed)``, robot at home) and capture the fused, cropped cloud the policy
reads (``SimBackend.capture()``: ``points_xyz`` / ``points_rgb``, ``SimConfig.num_points`` rows, of
which those past ``points_count`` are padding).

Each point is assigned to a body of the task's scene: the body whose surface is nearest, when that
distance is at most ``--tol`` (1 cm by default); points farther than that from every body (the
robot's hand and fingers, mostly) are counted as ``other``. A body's surface is the union of its
shapes (``spec.Box``, ``spec.Cylinder``, ``spec.ConvexMesh``) placed at the body's pose in the
backend's own state (``get_state().object_poses``; a static body keeps its spec pose). The distance
to a box or a cylinder is exact outside the shape; to a convex mesh it is the largest distance to
its face planes (exact on and near the faces, a lower bound far away); a point inside a shape is at
distance 0.

Written to ``benchmarks/results/transfer_colors.json`` (atomically, ``sphinx_lab.io.write_json``):

* ``tasks.<task>.bodies.<body>.<backend>``: points pooled over the seeds, the mean RGB (0..255) and
  the per-channel std, the HSV of the mean colour (hue in degrees, saturation and value in 0..1,
  ``colorsys``), and the spec colour x 255 beside them (``spec_rgb``);
* ``tasks.<task>.cloud.<backend>``: the whole clouds' mean and std RGB over all their points
  (``points``, pooled over the seeds), and the mean ``points_count`` (real points in the fused,
  cropped cloud before the FPS to ``num_points``);
* ``affine_fit``: per channel, the least-squares ``maniskill ≈ a · pybullet + b`` over the mean
  colours (0..1) of every body of every task (``other`` left out), and its largest residual (how
  well one affine map per channel, e.g. a brightness / contrast change, explains the gap);
* ``machine``, ``config`` and the wall time.

A table of the body means is printed at the end.
"""

from __future__ import annotations

import argparse
import colorsys
import os
import time
from pathlib import Path
from typing import Dict, List

import numpy as np

from sphinx_lab import io
from sphinx_lab.spec import Box, Cylinder, Pose

ROOT = Path(__file__).resolve().parents[1]

BACKENDS = ("pybullet", "maniskill")
OTHER = "other"
"""Points farther than ``tol`` from every body of the scene (the robot, mostly)."""


# ----------------------------------------------------------------------------------------------
# Point-to-shape distances (world frame)
# ----------------------------------------------------------------------------------------------


def _local(points: np.ndarray, pose: Pose) -> np.ndarray:
    """World points (M, 3) in the frame of ``pose``."""
    T = pose.matrix()
    return (points - T[:3, 3]) @ T[:3, :3]  # (M, 3): R^T (x - p), row-wise


def shape_distance(points: np.ndarray, shape, pose: Pose) -> np.ndarray:
    """Distance (M,) from each world point to ``shape`` placed at world pose ``pose`` (0 inside)."""
    q = _local(points, pose)
    if isinstance(shape, Box):
        return np.linalg.norm(np.maximum(np.abs(q) - np.asarray(shape.half_size), 0.0), axis=1)
    if isinstance(shape, Cylinder):
        dr = np.maximum(np.linalg.norm(q[:, :2], axis=1) - shape.radius, 0.0)
        dz = np.maximum(np.abs(q[:, 2]) - shape.half_length, 0.0)
        return np.hypot(dr, dz)
    v = np.asarray(shape.vertices, np.float64)  # ConvexMesh: the largest face-plane distance
    f = np.asarray(shape.faces, np.int64)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # (F, 3)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    c = v.mean(axis=0)
    off = np.einsum("fi,fi->f", n, v[f[:, 0]])  # (F,)
    flip = np.where(n @ c > off, -1.0, 1.0)  # outward normals: the centroid is on the inner side
    n, off = n * flip[:, None], off * flip
    return np.maximum((q @ n.T - off).max(axis=1), 0.0)


def body_poses(spec, state) -> Dict[str, List]:
    """Body name -> list of (shape, world pose) for every body of the scene (articulation bases
    included; their moving links are left out)."""
    scene = spec.scene()
    out: Dict[str, List] = {}
    for b in scene.bodies:
        bp = state.object_poses.get(b.name, b.pose)
        out[b.name] = [(s, bp * s.pose) for s in b.shapes]
    for a in scene.articulations:
        ap = state.articulation_poses.get(a.name, a.pose)
        out[a.name] = [(s, ap * s.pose) for s in a.base_shapes]
    return out


def assign_bodies(xyz: np.ndarray, bodies: Dict[str, List], tol: float) -> np.ndarray:
    """For each point (M,), the name of its nearest body within ``tol`` metres, else :data:`OTHER`."""
    names = list(bodies)
    d = np.stack([np.min([shape_distance(xyz, s, p) for s, p in bodies[n]], axis=0) for n in names], axis=1)  # (M, B)
    best = d.argmin(axis=1)
    label = np.asarray(names, dtype=object)[best]
    label[d[np.arange(len(xyz)), best] > tol] = OTHER
    return label


# ----------------------------------------------------------------------------------------------
# The measurement
# ----------------------------------------------------------------------------------------------


def spec_colors(spec) -> Dict[str, List[float]]:
    """Body name -> the mean of its shapes' spec RGB colours x 255."""
    scene = spec.scene()
    groups = [(b.name, b.shapes) for b in scene.bodies] + [(a.name, a.base_shapes) for a in scene.articulations]
    return {n: (255.0 * np.mean([s.color[:3] for s in shapes], axis=0)).round(1).tolist() for n, shapes in groups}


def measure_task(task: str, seeds: List[int], tol: float, num_points: int) -> dict:
    from sphinx_lab import tasks
    from sphinx_lab.sim.base import SimConfig, make_backend

    spec = tasks.get(task)
    rgb: Dict[str, Dict[str, List[np.ndarray]]] = {b: {} for b in BACKENDS}
    cloud: Dict[str, List[np.ndarray]] = {b: [] for b in BACKENDS}
    counts: Dict[str, List[int]] = {b: [] for b in BACKENDS}
    for b in BACKENDS:
        sim = make_backend(b, spec, SimConfig(num_points=num_points))
        try:
            for seed in seeds:
                sim.reset(seed)
                obs = sim.capture()
                n = min(int(obs.points_count), len(obs.points_xyz))  # rows past points_count are padding
                xyz, col = np.asarray(obs.points_xyz[:n], np.float64), np.asarray(obs.points_rgb[:n], np.float64)
                labels = assign_bodies(xyz, body_poses(spec, sim.get_state()), tol)
                for name in np.unique(labels):
                    rgb[b].setdefault(str(name), []).append(col[labels == name])
                cloud[b].append(col)
                counts[b].append(int(obs.points_count))
        finally:
            sim.close()
    colors = spec_colors(spec)
    bodies = {}
    for name in sorted(set(rgb["pybullet"]) | set(rgb["maniskill"]), key=lambda s: (s == OTHER, s)):
        row = {"spec_rgb": colors.get(name)}
        for b in BACKENDS:
            pts = np.concatenate(rgb[b][name]) if name in rgb[b] else np.zeros((0, 3))
            row[b] = {
                "points": int(len(pts)),
                "mean_rgb": pts.mean(axis=0).round(1).tolist() if len(pts) else None,
                "std_rgb": pts.std(axis=0).round(1).tolist() if len(pts) else None,
                "mean_hsv": hsv(pts.mean(axis=0)) if len(pts) else None,
            }
        bodies[name] = row
    whole = {}
    for b in BACKENDS:
        c = np.concatenate(cloud[b])
        whole[b] = {
            "mean_rgb": c.mean(axis=0).round(1).tolist(),
            "std_rgb": c.std(axis=0).round(1).tolist(),
            "points": int(len(c)),
            "mean_points_count": float(np.mean(counts[b])),
        }
    return {"bodies": bodies, "cloud": whole}


def hsv(mean_rgb: np.ndarray) -> List[float]:
    """HSV of a mean colour (0..255): hue in degrees, saturation and value in 0..1 (``colorsys``)."""
    h, s, v = colorsys.rgb_to_hsv(*(np.asarray(mean_rgb, np.float64) / 255.0))
    return [round(360.0 * h, 1), round(s, 3), round(v, 3)]


def affine_fit(tasks_result: Dict[str, dict]) -> dict:
    """Per channel, least squares ``maniskill = a * pybullet + b`` (0..1) over the mean colours of
    every body of every task seen on both backends (``other`` left out), and the largest residual
    (0..255)."""
    pairs = [
        (r["pybullet"]["mean_rgb"], r["maniskill"]["mean_rgb"])
        for t in tasks_result.values()
        for n, r in t["bodies"].items()
        if n != OTHER and r["pybullet"]["mean_rgb"] is not None and r["maniskill"]["mean_rgb"] is not None
    ]
    if len(pairs) < 3:
        return {"bodies": len(pairs), "note": "fewer than 3 bodies seen on both backends: no fit"}
    x = np.asarray([p for p, _ in pairs]) / 255.0  # (K, 3)
    y = np.asarray([m for _, m in pairs]) / 255.0
    out = {"bodies": len(pairs), "a": [], "b": [], "max_residual_255": []}
    for ch in range(3):
        A = np.stack([x[:, ch], np.ones(len(x))], axis=1)
        (a, b), *_ = np.linalg.lstsq(A, y[:, ch], rcond=None)
        out["a"].append(round(float(a), 3))
        out["b"].append(round(float(b), 3))
        out["max_residual_255"].append(round(float(255 * np.abs(A @ [a, b] - y[:, ch]).max()), 1))
    return out


def fmt(v) -> str:
    return "—" if v is None else "(" + ", ".join(f"{x:.0f}" for x in v) + ")"


def table(result: dict) -> str:
    lines = [
        "| task | body | spec colour x 255 | PyBullet mean RGB (points) | ManiSkill mean RGB (points) |",
        "|---|---|---|---|---|",
    ]
    for task, r in result["tasks"].items():
        for name, row in r["bodies"].items():
            pb, ms = row["pybullet"], row["maniskill"]
            lines.append(
                f"| {task} | {name} | {fmt(row['spec_rgb'])} | {fmt(pb['mean_rgb'])} ({pb['points']}) "
                f"| {fmt(ms['mean_rgb'])} ({ms['points']}) |"
            )
        pb, ms = r["cloud"]["pybullet"], r["cloud"]["maniskill"]
        lines.append(
            f"| {task} | whole cloud (mean ± std) | | {fmt(pb['mean_rgb'])} ± {fmt(pb['std_rgb'])} "
            f"| {fmt(ms['mean_rgb'])} ± {fmt(ms['std_rgb'])} |"
        )
    return "\n".join(lines)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", nargs="+", default=["can", "square", "cup_stack"])
    ap.add_argument("--seeds", type=int, default=5, help="seeds 0 .. N-1 per task")
    ap.add_argument("--tol", type=float, default=0.01, help="metres: a point farther from every body is 'other'")
    ap.add_argument("--num-points", type=int, default=2048, help="SimConfig.num_points")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "transfer_colors.json"))
    a = ap.parse_args(argv)
    from sphinx_lab.ablation.sweep import machine_info

    t0 = time.time()
    seeds = list(range(a.seeds))
    result = {
        "machine": machine_info(),
        "config": {"tasks": a.tasks, "seeds": seeds, "tol_m": a.tol, "num_points": a.num_points, "backends": list(BACKENDS)},
        "tasks": {},
    }
    for task in a.tasks:
        t = time.time()
        result["tasks"][task] = measure_task(task, seeds, a.tol, a.num_points)
        print(f"{task}: {time.time() - t:.1f} s", flush=True)
    result["affine_fit"] = affine_fit(result["tasks"])
    result["wall_s"] = round(time.time() - t0, 1)
    os.makedirs(os.path.dirname(a.out), exist_ok=True)
    io.write_json(a.out, result)
    print(table(result))
    print("affine fit, maniskill ≈ a·pybullet + b (0..1, per channel):", io.dumps(result["affine_fit"], indent=None))
    print("wrote", a.out)
    return result


if __name__ == "__main__":
    main()
