"""Benchmark the hybrid tasks' scripted demonstrators: the hybrid one (waypoints + a dense phase)
against a waypoint-only one that places the object at a goal estimate with a point cloud's error.

    .venv/bin/python benchmarks/bench_hybrid_demos.py          # 100 seeds x 2 tasks x 2 backends x 2 demonstrators
    .venv/bin/python benchmarks/bench_hybrid_demos.py --tasks peg_insert --backends pybullet --seeds 20

For every (task, backend, demonstrator) it runs ``--seeds`` episodes (seeds 0..N-1) through the
recorder without rendering (``observe=False``: the physics, and so the success, is the same) and
records the success count, the failures, the steps per episode, the dense steps per episode and
the dense phase's step sizes: per episode the largest change of the commanded TCP target between
consecutive dense steps (the first one measured from the preceding waypoint, where the command
starts), in translation (mm) and rotation (rad). The dense controllers bound them by 5 mm and
0.1 rad.

``hybrid`` is the task's ``solve``; ``waypoint_only`` its ``solve_waypoint_only`` (waypoints only,
the goal estimated with ``goal_noise`` metres of Gaussian error per axis).

Results go to ``benchmarks/results/demos_hybrid.json`` under ``sweep["<task>:<backend>:<demonstrator>"]``,
written atomically after every combination; an interrupted run resumes (a combination already
swept with the same seeds and the same task source is skipped; ``--fresh`` ignores the file).
"""

from __future__ import annotations

import hashlib
import inspect
import json
import os
import time
from dataclasses import dataclass, field
from typing import Dict, List

import numpy as np

from sphinx_lab import io


@dataclass
class HybridBenchConfig:
    """Options of the hybrid-demonstrator benchmark."""

    tasks: List[str] = field(default_factory=lambda: ["cup_stack", "peg_insert"])
    """Tasks to sweep (each needs ``solve`` and ``solve_waypoint_only``)."""
    backends: List[str] = field(default_factory=lambda: ["pybullet", "maniskill"])
    """Simulator backends."""
    demonstrators: List[str] = field(default_factory=lambda: ["hybrid", "waypoint_only"])
    """``hybrid`` (``solve``) and/or ``waypoint_only`` (``solve_waypoint_only``)."""
    seeds: int = 100
    """Seeds per combination (0 .. seeds-1)."""
    out: str = "benchmarks/results/demos_hybrid.json"
    """Results file (JSON)."""
    fresh: bool = False
    """Ignore earlier results in ``out`` instead of resuming."""


def task_fingerprint(task: str) -> str:
    """Hash of the task's module source and its spec hash, so a changed task is swept again."""
    import importlib

    from sphinx_lab import tasks as registry

    mod = importlib.import_module(registry.registered_tasks()[task].__module__)
    src = inspect.getsource(mod) + inspect.getsource(importlib.import_module("sphinx_lab.tasks._common"))
    return hashlib.sha256((src + registry.get(task).spec_hash()).encode()).hexdigest()[:16]


def instrument(segments, log: List[list]) -> None:
    """Wrap every dense segment's ``act`` so that its commands are appended to ``log``: one list
    of TCP target Poses per dense segment, starting with the preceding waypoint's pose."""
    from sphinx_lab.spec import DenseSegment, WaypointSegment

    prev = None
    for seg in segments:
        if isinstance(seg, WaypointSegment):
            prev = seg.pose
        elif isinstance(seg, DenseSegment):
            cmds = [prev] if prev is not None else []
            log.append(cmds)

            def act(state, _act=seg.act, _cmds=cmds):
                out = _act(state)
                if out is not None:
                    _cmds.append(out[0])
                return out

            seg.act = act


def step_sizes(cmds) -> tuple:
    """(largest translation (m), largest rotation (rad)) between consecutive commands."""
    from sphinx_lab.geometry import quat_angle

    if len(cmds) < 2:
        return 0.0, 0.0
    P = np.array([c.pa for c in cmds])  # (K, 3)
    dt = np.linalg.norm(np.diff(P, axis=0), axis=1)
    dr = [float(quat_angle(a.qa, b.qa)) for a, b in zip(cmds[:-1], cmds[1:])]
    return float(dt.max()), float(max(dr))


def sweep(task: str, backend: str, demonstrator: str, seeds: int) -> Dict:
    """Run ``seeds`` episodes of one demonstrator; success, failures, steps, dense-step statistics."""
    from tqdm import tqdm

    from sphinx_lab import tasks as registry
    from sphinx_lab.recorder import record_episode
    from sphinx_lab.sim.base import SimConfig, make_backend

    spec = registry.get(task)
    base = spec.solve_waypoint_only if demonstrator == "waypoint_only" else spec.solve
    if demonstrator not in ("hybrid", "waypoint_only"):
        raise ValueError(f"unknown demonstrator {demonstrator!r}; use hybrid or waypoint_only")
    logs: List[list] = []

    def solve(state, rng):
        segs = base(state, rng)
        instrument(segs, logs)
        return segs

    spec.solve = solve  # the recorder calls spec.solve(state, rng)
    sim = make_backend(backend, spec, SimConfig())
    ok, steps, dense_steps, max_t, max_r, times, fails = 0, [], [], [], [], [], {}
    bar = tqdm(range(seeds), desc=f"{task}:{backend}:{demonstrator}")
    try:
        for s in bar:
            logs.clear()
            t = time.time()
            _, info = record_episode(sim, spec, s, observe=False)
            times.append(time.time() - t)
            steps.append(info["num_steps"])
            dense_steps.append(sum(g["k"] for g in info["segments"] if g["kind"] == "dense"))
            if logs:
                sizes = [step_sizes(c) for c in logs]
                max_t.append(max(a for a, _ in sizes))
                max_r.append(max(b for _, b in sizes))
            if info["success"]:
                ok += 1
            else:
                fails[str(s)] = info["error"] or "task predicate false at the end"
            bar.set_postfix(success=f"{ok / (s + 1):.0%}")
    finally:
        sim.close()
    return {
        "task": task,
        "backend": backend,
        "demonstrator": demonstrator,
        "seeds": seeds,
        "successes": ok,
        "success_rate": ok / seeds,
        "failures": fails,
        "mean_steps": float(np.mean(steps)),
        "max_steps": int(max(steps)),
        "mean_dense_steps": float(np.mean(dense_steps)),
        "mean_max_dense_step_mm": float(1000 * np.mean(max_t)) if max_t else None,
        "max_dense_step_mm": float(1000 * max(max_t)) if max_t else None,
        "mean_max_dense_rot_rad": float(np.mean(max_r)) if max_r else None,
        "max_dense_rot_rad": float(max(max_r)) if max_r else None,
        "mean_episode_s": float(np.mean(times)),
        "load_avg_end": os.getloadavg()[0],
        "observed": False,
    }


def main(cfg: HybridBenchConfig) -> Dict:
    data: Dict = {}
    if os.path.exists(cfg.out) and not cfg.fresh:
        data = io.read_json(cfg.out)
    data.setdefault("sweep", {})
    for backend in cfg.backends:
        for task in cfg.tasks:
            fp = task_fingerprint(task)
            for demo in cfg.demonstrators:
                key = f"{task}:{backend}:{demo}"
                prev = data["sweep"].get(key)
                if prev and prev.get("seeds") == cfg.seeds and prev.get("fingerprint") == fp:
                    print(f"{key}: already swept ({prev['successes']}/{prev['seeds']}), skipping")
                    continue
                r = sweep(task, backend, demo, cfg.seeds)
                r.update(finished=time.strftime("%Y-%m-%dT%H:%M:%S"), fingerprint=fp)
                data["sweep"][key] = r
                io.write_json(cfg.out, data, indent=1)
                print(json.dumps({k: v for k, v in r.items() if k != "failures"}), flush=True)
    return data


if __name__ == "__main__":
    import tyro

    main(tyro.cli(HybridBenchConfig))
