"""How precise must a waypoint be, on each backend? The scripted demonstrator with noisy waypoints.

    .venv/bin/python benchmarks/bench_waypoint_tolerance.py [--task can] [--seeds 30] [--sigmas-mm 0 5 10 20]

Issue 17's cross-simulator transfer: a Can SPHINX model that never reads colour (xyz-only point
tokens), trained on PyBullet demos, succeeds in 92 % of PyBullet episodes and in 60 % of ManiSkill
ones (``benchmarks/results/transfer_teach/``). The two backends' clouds agree to about 4.5 mm
Chamfer (``benchmarks/results/backends.json``), so one suspect is execution: the same imprecise
waypoint may grasp the can on one backend and miss or drop it on the other.

This benchmark measures that without any learned model. The task's scripted demonstrator runs
through the hybrid executor (:class:`sphinx_lab.scripted.ScriptedPolicies`, the policy interface a
learned model uses), but every waypoint it predicts is moved by Gaussian noise of standard deviation
``sigma`` per axis (xyz, independent per waypoint), the error a learned waypoint head makes
(``--only grasp``: only the waypoints of these names, to find which one the backend is strict about). For
each ``sigma`` and seed the noise draws are the same on both backends (seeded by ``sigma`` and the
seed), so the two columns are paired episode by episode. A backend whose success falls faster with
``sigma`` is the less tolerant one: a policy with that error transfers to it worse even when it sees
the same geometry.

Written to ``benchmarks/results/waypoint_tolerance.json`` (atomically, after every (backend,
sigma) block; ``--resume`` continues an interrupted run): per backend and sigma the successes,
episodes, Wilson 95 % interval, the failure reasons, and per sigma the paired two-proportion test
between the backends; ``machine``, ``config`` and the wall time.
"""

from __future__ import annotations

import argparse
import collections
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from sphinx_lab import io, stats, tasks
from sphinx_lab.data.format import MODE_WAYPOINT
from sphinx_lab.scripted import ScriptedPolicies
from sphinx_lab.sim.base import SimConfig, make_backend

ROOT = Path(__file__).resolve().parents[1]
BACKENDS = ("pybullet", "maniskill")


class NoisyScripted(ScriptedPolicies):
    """The scripted demonstrator whose every predicted waypoint position is off by N(0, sigma^2)
    per axis (the orientation, gripper and mode are the demonstrator's)."""

    def __init__(self, sim, spec, seed: int, sigma: float, noise_seed: int, only: Sequence[str] = ()):
        super().__init__(sim, spec, seed)
        self.sigma = float(sigma)
        self.noise = np.random.default_rng(noise_seed)
        self.only = tuple(only)

    def predict_waypoint(self, obs=None, rng=None):
        out = super().predict_waypoint(obs, rng)
        if out["mode"] == MODE_WAYPOINT and self.sigma > 0:  # a move (dense and terminate carry no pose)
            dx = self.noise.normal(0.0, self.sigma, 3)  # drawn for every waypoint: the draws stay paired across --only
            if not self.only or self.segments[self.next - 1].name in self.only:
                out = {**out, "pos": np.asarray(out["pos"], float) + dx}
        return out


def run_block(backend: str, task: str, sigma: float, seeds: range, only: Sequence[str] = ()) -> dict:
    """``len(seeds)`` noisy scripted episodes of ``task`` on ``backend``: successes and reasons."""
    spec = tasks.get(task)
    wins, reasons = [], collections.Counter()
    with make_backend(backend, spec, SimConfig(num_points=256)) as sim:
        for seed in seeds:
            noise_seed = int(seed) * 1000 + int(round(sigma * 1e4))
            sp = NoisyScripted(sim, spec, seed, sigma, noise_seed, only)
            rec = sp.rollout()
            wins.append(bool(rec["success"]))
            if not rec["success"]:
                reasons[rec["reason"]] += 1
    k, n = int(sum(wins)), len(wins)
    lo, hi = stats.wilson(k, n)
    return {"successes": k, "episodes": n, "rate": k / n, "wilson95": [lo, hi], "failures": dict(reasons), "per_seed": wins}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--task", default="can")
    ap.add_argument("--seeds", type=int, default=30, help="episodes per backend and sigma (seeds 0..n-1)")
    ap.add_argument("--sigmas-mm", type=float, nargs="+", default=[0.0, 5.0, 10.0, 20.0])
    ap.add_argument("--only", nargs="*", default=[], help="move only the waypoints of these names (default: every waypoint)")
    ap.add_argument("--result", default=str(ROOT / "benchmarks/results/waypoint_tolerance.json"))
    ap.add_argument("--resume", action="store_true", help="keep the blocks already in --result")
    a = ap.parse_args()
    if a.task not in tasks.names():
        raise SystemExit(f"unknown task {a.task!r}; choose one of {', '.join(tasks.names())}")
    from sphinx_lab.ablation.sweep import machine_info

    config = {"task": a.task, "seeds": a.seeds, "sigmas_mm": a.sigmas_mm, "only": a.only}
    out = io.read_json(a.result) if a.resume and Path(a.result).exists() else {}
    if out and out.get("config") != config:
        raise SystemExit(f"{a.result} was made with {out.get('config')}; rerun without --resume or with those flags")
    out.update({"config": config, "machine": machine_info()})
    blocks = out.setdefault("blocks", {})
    t0 = time.time()
    for sigma_mm in a.sigmas_mm:
        for backend in BACKENDS:
            key = f"{backend}/{sigma_mm:g}"
            if key in blocks:
                continue
            t = time.time()
            blocks[key] = run_block(backend, a.task, sigma_mm / 1000.0, range(a.seeds), a.only)
            blocks[key]["wall_s"] = time.time() - t
            b = blocks[key]
            msg = f"{b['successes']}/{b['episodes']} {b['failures']} ({b['wall_s']:.0f} s)"
            print(f"{a.task} {backend:9s} sigma {sigma_mm:4g} mm: {msg}", flush=True)
            out["wall_s"] = out.get("wall_s", 0.0) + (time.time() - t)
            io.write_json(a.result, out)
    out["paired"] = {}
    for sigma_mm in a.sigmas_mm:
        p, m = blocks[f"pybullet/{sigma_mm:g}"], blocks[f"maniskill/{sigma_mm:g}"]
        _, pval = stats.two_proportion_test(p["successes"], p["episodes"], m["successes"], m["episodes"])
        both = sum(x and y for x, y in zip(p["per_seed"], m["per_seed"]))
        out["paired"][f"{sigma_mm:g}"] = {
            "pybullet_minus_maniskill_points": 100.0 * (p["rate"] - m["rate"]),
            "p_value": pval,
            "both_succeed": both,
            "only_pybullet": sum(x and not y for x, y in zip(p["per_seed"], m["per_seed"])),
            "only_maniskill": sum(y and not x for x, y in zip(p["per_seed"], m["per_seed"])),
        }
    io.write_json(a.result, out)
    print(f"written {a.result} ({time.time() - t0:.0f} s this run)")


if __name__ == "__main__":
    main()
