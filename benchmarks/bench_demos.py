"""Benchmark the scripted demonstrators: success over many seeds, and dataset generation cost.

    .venv/bin/python benchmarks/bench_demos.py                      # everything (~30 min on 2 cores)
    .venv/bin/python benchmarks/bench_demos.py --tasks square --seeds 20 --no-generation
    .venv/bin/python benchmarks/bench_demos.py --tasks can can_wide square square_wide \
        --backends pybullet maniskill --no-generation --out benchmarks/results/demos_faithful.json

1. *Sweep*: for every task, run ``--seeds`` scripted episodes (seeds 0..N-1) on the chosen
   backend through the recorder and count successes (acceptance: >= 95 % each). Rendering is
   skipped unless ``--observe`` (it does not change the physics); the tests check the rendered
   observations.
2. *Generation*: time ``sphinx-lab generate --task square --episodes 50 --workers 2`` into a
   temporary file and report wall time and file size (acceptance: <= 10 min, <= 1 GB).

Results go to ``benchmarks/results/demos.json`` under ``sweep["<task>:<backend>"]`` (written
atomically after every task, and an interrupted sweep resumes from it: tasks already finished with
the same settings are skipped). ``benchmarks/results/demos_faithful.json`` holds the sweep of the
Robomimic-faithful ``can`` / ``square`` and their ``_wide`` variants on both backends.
The machine's load average is recorded beside every timing, because other processes share the CPU.
"""

from __future__ import annotations

import json
import os
import resource
import tempfile
import time
from dataclasses import dataclass, field
from typing import Dict, List

from sphinx_lab import io


@dataclass
class BenchConfig:
    """Options of the demonstrator benchmark."""

    tasks: List[str] = field(default_factory=lambda: ["can", "square", "drawer"])
    """Tasks to sweep."""
    seeds: int = 100
    """Seeds per task in the success sweep (0 .. seeds-1)."""
    backends: List[str] = field(default_factory=lambda: ["maniskill"])
    """Simulator backends to sweep each task on (the generation timing uses the first)."""
    generation: bool = True
    """Also time the Square x 50 generation run."""
    gen_task: str = "square"
    """Task of the generation timing."""
    gen_episodes: int = 50
    """Demos in the generation timing."""
    gen_workers: int = 2
    """Worker processes in the generation timing."""
    sweep: bool = True
    """Run the success sweep."""
    observe: bool = False
    """Render observations during the sweep too (slower; the success rate is the same)."""
    out: str = "benchmarks/results/demos.json"
    """Results file (JSON)."""
    fresh: bool = False
    """Ignore earlier results in ``out`` instead of resuming."""


def task_fingerprint(task: str) -> str:
    """Hash of the task's source files (its module and the modules of its base classes), and spec,
    so a changed demonstrator is swept again."""
    import hashlib
    import importlib
    import inspect

    from sphinx_lab import tasks as registry

    mod = importlib.import_module(registry.registered_tasks()[task].__module__)
    mods = [mod] + [
        importlib.import_module(c.__module__)
        for c in registry.registered_tasks()[task].__mro__[1:]
        if c.__module__.startswith("sphinx_lab.tasks.")
    ]
    src = "".join(inspect.getsource(m) for m in mods) + inspect.getsource(importlib.import_module("sphinx_lab.tasks._common"))
    return hashlib.sha256((src + registry.get(task).spec_hash()).encode()).hexdigest()[:16]


def sweep_task(task: str, seeds: int, backend: str, observe: bool = False) -> Dict:
    """Run ``seeds`` scripted episodes of ``task``; success rate, failures, steps, timing.

    ``observe=False`` skips rendering (the physics, and so the success, is the same)."""
    from tqdm import tqdm

    from sphinx_lab import tasks as registry
    from sphinx_lab.recorder import record_episode
    from sphinx_lab.sim.base import SimConfig, make_backend

    spec = registry.get(task)
    sim = make_backend(backend, spec, SimConfig())
    ok, steps, fails, times = 0, [], {}, []
    bar = tqdm(range(seeds), desc=f"sweep {task}")
    try:
        for s in bar:
            t = time.time()
            _, info = record_episode(sim, spec, s, observe=observe)
            times.append(time.time() - t)
            steps.append(info["num_steps"])
            if info["success"]:
                ok += 1
            else:
                fails[str(s)] = info["error"] or "task predicate false at the end"
                bar.write(f"{task} seed {s} failed: {fails[str(s)]}")
            bar.set_postfix(success=f"{ok / (s + 1):.0%}")
    finally:
        sim.close()
    return {
        "task": task,
        "backend": backend,
        "seeds": seeds,
        "successes": ok,
        "success_rate": ok / seeds,
        "failures": fails,
        "mean_steps": float(sum(steps) / len(steps)),
        "max_steps": int(max(steps)),
        "mean_episode_s": float(sum(times) / len(times)),
        "load_avg_end": os.getloadavg()[0],
        "observed": observe,
    }


def time_generation(task: str, episodes: int, workers: int, backend: str) -> Dict:
    from sphinx_lab.data.reader import HybridDataset
    from sphinx_lab.generate import GenerateConfig, run

    with tempfile.TemporaryDirectory() as d:
        out = os.path.join(d, f"{task}.h5")
        load0 = os.getloadavg()[0]
        cpu0 = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.time()
        summary = run(GenerateConfig(task=task, backend=backend, episodes=episodes, workers=workers, out=out))
        wall = time.time() - t
        cpu1 = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        # CPU seconds used by this process and its (joined) worker processes: independent of how
        # busy the machine was; divided by the usable cores it estimates the wall time on an idle machine
        cpu = sum((b.ru_utime + b.ru_stime) - (a.ru_utime + a.ru_stime) for a, b in zip(cpu0, cpu1))
        s = HybridDataset(out).summary()
        return {
            "task": task,
            "episodes": episodes,
            "workers": workers,
            "wall_s": round(wall, 1),
            "size_mb": round(os.path.getsize(out) / 2**20, 1),
            "attempts": summary["attempts"],
            "success_rate": summary["success_rate"],
            "steps": s["steps"],
            "waypoints_per_episode": s["waypoints_per_episode"],
            "load_avg_start": load0,
            "load_avg_end": os.getloadavg()[0],
            "cpus": os.cpu_count(),
            "cpu_s": round(cpu, 1),
            "idle_machine_estimate_s": round(cpu / min(workers, os.cpu_count() or 1), 1),
            "meets_10min": wall <= 600,
            "meets_1GB": os.path.getsize(out) <= 2**30,
        }


def main(cfg: BenchConfig) -> Dict:
    data: Dict = {}
    if os.path.exists(cfg.out) and not cfg.fresh:
        data = io.read_json(cfg.out)
    data.setdefault("sweep", {})
    if cfg.sweep:
        for backend in cfg.backends:
            for task in cfg.tasks:
                key = f"{task}:{backend}"
                prev = data["sweep"].get(key)
                fp = task_fingerprint(task)
                if prev and prev.get("seeds") == cfg.seeds and prev.get("fingerprint") == fp:
                    print(f"{key}: already swept ({prev['successes']}/{prev['seeds']}), skipping")
                    continue
                data["sweep"][key] = sweep_task(task, cfg.seeds, backend, cfg.observe)
                data["sweep"][key]["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S")
                data["sweep"][key]["fingerprint"] = fp
                io.write_json(cfg.out, data, indent=1)
                print(json.dumps(data["sweep"][key]), flush=True)
    if cfg.generation:
        data["generation"] = time_generation(cfg.gen_task, cfg.gen_episodes, cfg.gen_workers, cfg.backends[0])
        data["generation"]["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S")
        io.write_json(cfg.out, data, indent=1)
        print(json.dumps(data["generation"]))
    return data


if __name__ == "__main__":
    import tyro

    main(tyro.cli(BenchConfig))
