"""Benchmark and parity sweep of the two simulator backends (issue 4).

    .venv/bin/python benchmarks/bench_backends.py [--seeds 100] [--resume] [--skip-sweep]

Measures and writes to ``benchmarks/results/backends.json``:

* ``step_time``: time per control step, physics (``apply``) + capture (``capture``: 2 external
  RGB-D cameras fused, cropped and FPS'd to ``SimConfig.num_points``, plus the wrist image), on
  ManiSkill and on PyBullet, per task. Goal: PyBullet >= 3x faster.
* ``parity``: the largest initial object / articulation / TCP pose difference between the backends
  over ``parity_seeds`` seeds, and the Chamfer distance between the two backends' clouds captured
  from the same initial state (full cropped clouds, no FPS; goal <= 1 cm), per task.
* ``demo_parity``: the scripted demonstrator on both backends for ``demo_parity_seeds`` seeds:
  success on each, and the difference in control steps per waypoint (the controller's k).
* ``sweep``: the scripted demonstrator's success rate over ``seeds`` seeds per task on PyBullet,
  recorded with the real recorder (``sphinx_lab.recorder.record_episode``; an IK failure or an
  unreached waypoint counts as a failure). Goal >= 95 %.

The sweep saves each finished seed (atomically) to ``benchmarks/results/backends_sweep.partial.json``;
``--resume`` continues from it after an interruption.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Tuple

import numpy as np
import tyro

from sphinx_lab import io

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class BenchConfig:
    """Backend timing, parity and the scripted-demo sweep."""

    tasks: Tuple[str, ...] = ("can", "square", "drawer")
    """Tasks to measure."""
    seeds: int = 100
    """Seeds per task in the PyBullet scripted-demo sweep."""
    parity_seeds: int = 10
    """Seeds per task for the initial-pose parity check."""
    chamfer_seeds: int = 3
    """Seeds per task for the cloud Chamfer check (each builds both scenes and renders)."""
    demo_parity_seeds: int = 20
    """Seeds per task for running the scripted demonstrator on both backends (no rendering)."""
    timing_steps: int = 30
    """Timed control steps per backend and task (after a warm-up)."""
    num_points: int = 2048
    """Points per captured cloud in the timing runs (``SimConfig.num_points``)."""
    result: str = "benchmarks/results/backends.json"
    """Where the numbers go (relative to the repository root)."""
    resume: bool = False
    """Continue an interrupted sweep from its partial file instead of starting over."""
    skip_sweep: bool = False
    """Only time the backends and check parity (the sweep takes the longest)."""
    skip_maniskill: bool = False
    """Skip everything that needs ManiSkill (no Vulkan device); timing then covers PyBullet only."""


def time_backends(backends: List[str], task: str, steps: int, num_points: int) -> Dict[str, Dict[str, float]]:
    """Per backend: median wall and CPU milliseconds per control step, split into physics
    (``apply``) and capture, plus the scene creation time.

    The backends run side by side and take turns in blocks of 5 steps, so a load change on a
    shared machine hits both alike. CPU time (``time.process_time``, all threads of the process,
    lavapipe's render threads included) is the cost that other processes on the machine do not
    inflate; wall time is what a user waits.
    """
    from sphinx_lab import tasks
    from sphinx_lab.sim.base import SimConfig, make_backend
    from sphinx_lab.spec import Pose

    spec = tasks.get(task)
    sims, make_s, homes = {}, {}, {}
    try:
        for b in backends:
            t0 = time.perf_counter()
            sims[b] = make_backend(b, spec, SimConfig(num_points=num_points))
            make_s[b] = time.perf_counter() - t0
            st = sims[b].reset(0)
            homes[b] = st.ee_pose
            for _ in range(3):  # warm-up: the first render of a process is slow on SAPIEN
                sims[b].capture()
                sims[b].apply(st.ee_pose, 1.0)
        rec = {b: {"phys_wall": [], "cap_wall": [], "phys_cpu": [], "cap_cpu": []} for b in backends}
        i = {b: 0 for b in backends}
        block = 5
        for _ in range(0, steps, block):
            for b in backends:
                sim, home, r = sims[b], homes[b], rec[b]
                for _ in range(block):  # a small circle in front of the home pose: the arm really moves
                    a = 2 * np.pi * i[b] / steps
                    i[b] += 1
                    target = Pose.from_arrays(home.pa + 0.05 * np.array([np.cos(a) - 1, np.sin(a), 0.0]), home.qa)
                    w, c = time.perf_counter(), time.process_time()
                    sim.capture()
                    w2, c2 = time.perf_counter(), time.process_time()
                    sim.apply(target, 1.0)
                    w3, c3 = time.perf_counter(), time.process_time()
                    r["cap_wall"].append(w2 - w)
                    r["cap_cpu"].append(c2 - c)
                    r["phys_wall"].append(w3 - w2)
                    r["phys_cpu"].append(c3 - c2)
    finally:
        for sim in sims.values():
            sim.close()
    out = {}
    for b, r in rec.items():
        med = lambda x: float(1e3 * np.median(x))
        out[b] = {
            "physics_ms": med(r["phys_wall"]),
            "capture_ms": med(r["cap_wall"]),
            "step_ms": med(np.add(r["phys_wall"], r["cap_wall"])),
            "physics_cpu_ms": med(r["phys_cpu"]),
            "capture_cpu_ms": med(r["cap_cpu"]),
            "step_cpu_ms": med(np.add(r["phys_cpu"], r["cap_cpu"])),
            "make_s": float(make_s[b]),
        }
    return out


def parity(task: str, seeds: int, chamfer_seeds: int) -> Dict[str, float]:
    """Largest initial-state differences between ManiSkill and PyBullet, and cloud Chamfer distances."""
    from sphinx_lab import geometry as G
    from sphinx_lab import tasks
    from sphinx_lab.sim.base import SimConfig, make_backend

    spec = tasks.get(task)
    cfg = SimConfig(num_points=65536)  # more than any cloud has: FPS then keeps every point
    ms = make_backend("maniskill", spec, cfg)
    pb = make_backend("pybullet", spec, cfg)
    out = {
        "max_object_pos_mm": 0.0,
        "max_object_rot_rad": 0.0,
        "max_articulation_pos_mm": 0.0,
        "max_ee_pos_mm": 0.0,
        "max_ee_rot_rad": 0.0,
        "chamfer_mm": [],
        "points": [],
    }
    try:
        for seed in range(seeds):
            a, b = ms.reset(seed), pb.reset(seed)
            if sorted(a.object_poses) != sorted(b.object_poses):
                raise AssertionError(
                    f"{task}: the backends report different bodies: {sorted(a.object_poses)} vs {sorted(b.object_poses)}"
                )
            for k in a.object_poses:
                out["max_object_pos_mm"] = max(
                    out["max_object_pos_mm"], 1e3 * float(np.linalg.norm(a.object_poses[k].pa - b.object_poses[k].pa))
                )
                out["max_object_rot_rad"] = max(
                    out["max_object_rot_rad"], float(G.quat_angle(a.object_poses[k].qa, b.object_poses[k].qa))
                )
            for k in a.articulation_poses:
                out["max_articulation_pos_mm"] = max(
                    out["max_articulation_pos_mm"],
                    1e3 * float(np.linalg.norm(a.articulation_poses[k].pa - b.articulation_poses[k].pa)),
                )
            out["max_ee_pos_mm"] = max(out["max_ee_pos_mm"], 1e3 * float(np.linalg.norm(a.ee_pose.pa - b.ee_pose.pa)))
            out["max_ee_rot_rad"] = max(out["max_ee_rot_rad"], float(G.quat_angle(a.ee_pose.qa, b.ee_pose.qa)))
            if seed < chamfer_seeds:
                oa, ob = ms.capture(), pb.capture()
                xa = oa.points_xyz[: oa.points_count]  # the full cropped clouds
                xb = ob.points_xyz[: ob.points_count]
                out["chamfer_mm"].append(1e3 * G.chamfer_distance(xa, xb))
                out["points"].append([int(oa.points_count), int(ob.points_count)])
    finally:
        ms.close()
        pb.close()
    out["max_chamfer_mm"] = float(max(out["chamfer_mm"])) if out["chamfer_mm"] else None
    return out


def demo_parity(task: str, seeds: int) -> Dict[str, object]:
    """The scripted demonstrator on both backends, without rendering: success on each, and how
    alike the runs are (control steps per waypoint, the controller's k)."""
    from sphinx_lab import tasks
    from sphinx_lab.recorder import record_episode
    from sphinx_lab.sim.base import SimConfig, make_backend

    spec = tasks.get(task)
    runs: Dict[str, List[dict]] = {}
    for b in ("maniskill", "pybullet"):
        sim = make_backend(b, spec, SimConfig())
        try:
            runs[b] = [record_episode(sim, spec, seed, observe=False)[1] for seed in range(seeds)]
        finally:
            sim.close()
    ms, pb = runs["maniskill"], runs["pybullet"]
    dk = [abs(a["k"] - b["k"]) for x, y in zip(ms, pb) for a, b in zip(x["segments"], y["segments"])]
    return {
        "seeds": seeds,
        "maniskill_success": float(np.mean([r["success"] for r in ms])),
        "pybullet_success": float(np.mean([r["success"] for r in pb])),
        "both_agree": float(np.mean([a["success"] == b["success"] for a, b in zip(ms, pb)])),
        "mean_abs_k_diff": float(np.mean(dk)) if dk else None,
        "max_abs_k_diff": int(max(dk)) if dk else None,
        "mean_steps": {
            "maniskill": float(np.mean([r["num_steps"] for r in ms])),
            "pybullet": float(np.mean([r["num_steps"] for r in pb])),
        },
    }


def sweep(task: str, seeds: int, partial: Dict[str, Dict], save) -> Dict[str, object]:
    """Scripted-demo success over ``seeds`` seeds on PyBullet (resumable through ``partial``)."""
    from tqdm import tqdm

    from sphinx_lab import tasks
    from sphinx_lab.recorder import record_episode
    from sphinx_lab.sim.base import SimConfig, make_backend

    spec = tasks.get(task)
    done = partial.setdefault(task, {})
    if done and done.get("_spec_hash") != spec.spec_hash():
        done.clear()  # the task changed since the partial results were saved: start over
    done["_spec_hash"] = spec.spec_hash()
    sim = make_backend("pybullet", spec, SimConfig())
    try:
        todo = [s for s in range(seeds) if str(s) not in done]
        for seed in tqdm(todo, desc=f"sweep {task}", initial=seeds - len(todo), total=seeds):
            # observe=False: the same physics without rendering (rendering never changes it)
            _, info = record_episode(sim, spec, seed, observe=False)
            done[str(seed)] = {"success": bool(info["success"]), "error": info["error"], "steps": int(info["num_steps"])}
            save()
    finally:
        sim.close()
    res = [done[str(s)] for s in range(seeds)]
    fails = {str(s): r["error"] or "task not solved" for s, r in zip(range(seeds), res) if not r["success"]}
    return {
        "seeds": seeds,
        "spec_hash": spec.spec_hash(),
        "successes": int(sum(r["success"] for r in res)),
        "success_rate": float(np.mean([r["success"] for r in res])),
        "mean_steps": float(np.mean([r["steps"] for r in res])),
        "failures": fails,
    }


def main(cfg: BenchConfig) -> dict:
    sys.path.insert(0, str(ROOT))
    out_path = ROOT / cfg.result
    partial_path = out_path.with_name("backends_sweep.partial.json")
    result: dict = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cpus",
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(cfg).items()},
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    ms_ok = not cfg.skip_maniskill
    if ms_ok:
        try:
            from sphinx_lab.sim import render_device

            render_device.configure()
        except RuntimeError as e:
            ms_ok = False
            result["maniskill_unavailable"] = str(e)

    result["step_time"] = {}
    backends = ["maniskill", "pybullet"] if ms_ok else ["pybullet"]
    for task in cfg.tasks:
        row = time_backends(backends, task, cfg.timing_steps, cfg.num_points)
        if ms_ok:
            row["speedup_wall"] = row["maniskill"]["step_ms"] / row["pybullet"]["step_ms"]
            row["speedup_cpu"] = row["maniskill"]["step_cpu_ms"] / row["pybullet"]["step_cpu_ms"]
        result["step_time"][task] = row
        print(task, json.dumps(row))
    if ms_ok:
        for k in ("speedup_wall", "speedup_cpu"):
            result[f"{k}_min"] = float(min(r[k] for r in result["step_time"].values()))
        result["speedup_goal_met"] = bool(result["speedup_wall_min"] >= 3.0)
    result["load_average"] = list(os.getloadavg())

    if ms_ok:
        result["parity"] = {t: parity(t, cfg.parity_seeds, cfg.chamfer_seeds) for t in cfg.tasks}
        for t, r in result["parity"].items():
            print(t, "parity", json.dumps({k: v for k, v in r.items() if k != "points"}))
        result["demo_parity"] = {t: demo_parity(t, cfg.demo_parity_seeds) for t in cfg.tasks}
        for t, r in result["demo_parity"].items():
            print(t, "demo parity", json.dumps(r))
    io.write_json(out_path, result)

    if not cfg.skip_sweep:
        partial = {}
        if cfg.resume and partial_path.exists():
            partial = io.read_json(partial_path)
        elif partial_path.exists():
            partial_path.unlink()
        result["sweep"] = {}
        for task in cfg.tasks:
            result["sweep"][task] = sweep(task, cfg.seeds, partial, lambda: io.write_json(partial_path, partial))
            print(task, "sweep", result["sweep"][task]["successes"], "/", cfg.seeds)
        result["sweep_goal_met"] = bool(all(r["success_rate"] >= 0.95 for r in result["sweep"].values()))
    io.write_json(out_path, result)
    return result


if __name__ == "__main__":
    main(tyro.cli(BenchConfig))
