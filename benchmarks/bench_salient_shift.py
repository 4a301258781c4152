"""Where SPHINX's salient point goes under the `ood` ablation's perturbations, on the very episodes
of its table.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_salient_shift.py --task drawer
    .venv/bin/python benchmarks/bench_salient_shift.py --task can --states 10 --conditions in_dist az30 dist3

The `ood` report says *that* SPHINX fails at a 60° viewpoint or with distractors; this measures
*where its first prediction goes* when it does. For every condition column of the sweep folder
(``--sweeps``, default ``runs/ablations/ood/teach``) and every model seed that column evaluated, it
rebuilds the column's evaluation (its perturbation, point count, episode seeds and policy seed, all
read from the cell's ``eval.json``), resets the simulator to each of the first ``--states``
evaluation seeds and predicts the first waypoint as the evaluation did. Then it compares:

* the mean of the selected salient points with the scripted demonstrator's salient click for the
  same initial state (the point the first waypoint is anchored to: the can, the drawer's handle);
* the predicted first waypoint with the demonstrator's first waypoint;
* the salient point with the nearest distractor's centre (under distractors).

The evaluation's own record of that episode holds the predicted first waypoint (and its mean
salient point, in evaluations newer than that field), so each state is also a check that this
script reproduced the evaluation: the largest gap between the two is saved (``replay_max_m``).
Results go to ``benchmarks/results/salient_shift_<task>.json``, with each
state's episode outcome from the evaluation, so that a miss can be read against a failure;
``pooled`` sums each column over its model seeds.
"""

from __future__ import annotations

import os
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _cli import run_cli  # noqa: E402

from sphinx_lab import io, tasks  # noqa: E402
from sphinx_lab.config import from_dict
from sphinx_lab.errors import SphinxLabError
from sphinx_lab.evaluate import EvalConfig, resolve_policies
from sphinx_lab.perturb import PerturbConfig, perturb
from sphinx_lab.sim.base import SimConfig, make_backend
from sphinx_lab.spec import WaypointSegment
from sphinx_lab.train import policy_from_checkpoint
from sphinx_lab.trainer import load_checkpoint


@dataclass
class ShiftConfig:
    """Options of the salient-shift measurement."""

    task: str = "drawer"
    """The `ood` task whose SPHINX columns are measured."""
    methods: List[str] = field(default_factory=lambda: ["sphinx", "sphinx_dd"])
    """The method rows to measure (policies with salient points; a row not in the sweep is skipped)."""
    sweeps: List[str] = field(default_factory=lambda: ["runs/ablations/ood/teach"])
    """The `ood` sweep folders whose finished cells are replayed, in order: a cell-seed that an
    earlier folder already gave (or one restored from kept results, which holds no episodes) is
    skipped."""
    conditions: List[str] = field(default_factory=list)
    """Condition columns to measure (empty: every finished one)."""
    states: int = 20
    """Initial states per column and model seed: the evaluation's first ``states`` episodes."""
    near: float = 0.02
    """A salient point within this distance (metres) of the click counts as on target."""
    on_distractor: float = 0.04
    """A salient point within this distance of a distractor's centre counts as on that distractor."""
    out: Optional[str] = None
    """Results file (default ``benchmarks/results/salient_shift_<task>.json``)."""


def _episode_files(ev_dir: Path) -> Dict[str, Path]:
    """The evaluation's episode records by file name (``ep_<seed>.json``), found in one pass."""
    files: Dict[str, Path] = {}
    for f in sorted(ev_dir.glob("**/episodes/ep_*.json")):
        files.setdefault(f.name, f)
    return files


def measure_cell(cell_dir: Path, cfg: ShiftConfig) -> dict:
    """Replay the first prediction of ``cfg.states`` episodes of one finished cell-seed folder."""
    ev = io.read_json(cell_dir / "eval.json")
    ecfg = ev["config"]
    pc = from_dict(PerturbConfig, ecfg["perturb"])
    ckpt, _ = resolve_policies(EvalConfig(ckpt=ev["ckpt"]))  # a hybrid bundle: its waypoint run
    policy = policy_from_checkpoint(load_checkpoint(ckpt), ema=bool(ecfg.get("ema", True)))
    spec = perturb(tasks.get(cfg.task), pc)
    num_points = int(ecfg.get("num_points") or SimConfig().num_points)
    rows: List[Dict] = []
    episodes = _episode_files(cell_dir / "eval")
    with make_backend(ecfg.get("backend", "pybullet"), spec, SimConfig(num_points=num_points)) as sim:
        for i in range(min(cfg.states, int(ecfg["episodes"]))):
            seed = int(ecfg["seed_offset"]) + i
            state = sim.reset(seed)
            pred = policy.predict(sim.capture(), np.random.default_rng([int(ecfg["policy_seed"]), seed]))
            first = next(sg for sg in spec.solve(state, spec.demo_rng(seed)) if isinstance(sg, WaypointSegment))
            sal = np.asarray(pred["salient_mean"])  # (3,)
            dis = [np.asarray(p.pa) for n, p in state.object_poses.items() if n.startswith("distractor_")]
            f = episodes.get(f"ep_{seed:07d}.json")
            rec = io.read_json(f) if f else None
            replay = None
            if rec and rec.get("waypoints"):  # the evaluation's first decision: its waypoint, and its
                was = rec["waypoints"][0]  # salient point where the record keeps one
                gaps = [np.abs(np.asarray(was["pos"]) - np.asarray(pred["pos"])).max()]
                gaps += [np.abs(np.asarray(was["salient"]) - sal).max()] if "salient" in was else []
                replay = float(max(gaps))
            rows.append(
                {
                    "seed": seed,
                    "salient_to_click_m": float(np.linalg.norm(sal - np.asarray(first.salient))),
                    "waypoint_to_demo_m": float(np.linalg.norm(np.asarray(pred["pos"]) - np.asarray(first.pose.pa))),
                    "salient_to_distractor_m": float(min(np.linalg.norm(sal - d) for d in dis)) if dis else None,
                    "success": None if rec is None else bool(rec["success"]),
                    "reason": None if rec is None else rec.get("reason"),
                    "replay_m": replay,
                }
            )
    inside = io.path_inside(ckpt, Path.cwd())  # named from the repository when it lies in it
    return {"perturb": pc.describe(), "ckpt": str(inside or ckpt), "states": rows, **summarize(rows, cfg)}


def summarize(rows: List[Dict], cfg: ShiftConfig) -> dict:
    """Median distances, the share on target and on a distractor, and success split by on target."""
    d = np.array([r["salient_to_click_m"] for r in rows])
    w = np.array([r["waypoint_to_demo_m"] for r in rows])
    on = d < cfg.near
    out = {
        "n": len(rows),
        "median_salient_to_click_m": float(np.median(d)),
        "median_waypoint_to_demo_m": float(np.median(w)),
        "on_target": int(on.sum()),
        "replay_max_m": max((r["replay_m"] for r in rows if r["replay_m"] is not None), default=None),
    }
    dd = [r["salient_to_distractor_m"] for r in rows if r["salient_to_distractor_m"] is not None]
    if dd:
        out["on_distractor"] = int(sum(x < cfg.on_distractor for x in dd))
    ok = [r["success"] for r in rows]
    if None not in ok:
        ok = np.array(ok)
        out["success_on_target"] = [int(ok[on].sum()), int(on.sum())]
        out["success_off_target"] = [int(ok[~on].sum()), int((~on).sum())]
    return out


def main(cfg: ShiftConfig) -> Path:
    out = Path(cfg.out or f"benchmarks/results/salient_shift_{cfg.task}.json")
    res: Dict[str, Dict[str, Dict[str, dict]]] = {}
    t0 = time.time()
    for sweep, m in ((Path(sw), m) for sw in cfg.sweeps for m in cfg.methods):
        prefix = f"{cfg.task}-{m}-"
        dirs = [d for d in sorted(sweep.glob(f"cells/{prefix}*/seed*")) if (d / "done").exists()]
        for c in cfg.conditions or sorted({d.parent.name[len(prefix) :] for d in dirs}):
            for d in (d for d in dirs if d.parent.name == prefix + c):
                if d.name in res.get(m, {}).get(c, {}):
                    continue  # an earlier folder gave it
                if "config" not in io.read_json(d / "eval.json"):  # restored from kept results: no episodes
                    print(f"{m:9s} {c:8s} {d.name}: skipped in {sweep} (restored from kept results; no episodes there)")
                    continue
                r = measure_cell(d, cfg)
                res.setdefault(m, {}).setdefault(c, {})[d.name] = {"sweep": str(sweep), **r}
                ot, n = r["on_target"], r["n"]
                extra = f", {r['on_distractor']}/{n} on a distractor" if "on_distractor" in r else ""
                print(
                    f"{m:9s} {c:8s} {d.name}: salient point {100 * r['median_salient_to_click_m']:.1f} cm from the "
                    f"click (median), {ot}/{n} within {100 * cfg.near:.0f} cm{extra}; replay gap {r['replay_max_m']} m",
                    flush=True,
                )
    if not res:
        where = ", ".join(cfg.sweeps)
        raise SphinxLabError(
            f"{where} hold no measurable {cfg.task}-{{{','.join(cfg.methods)}}}-* cells; run the `ood` ablation first"
        )
    pooled = {
        m: {c: summarize([r for x in seeds.values() for r in x["states"]], cfg) for c, seeds in cs.items()}
        for m, cs in res.items()
    }
    io.write_json(
        out,
        {
            "task": cfg.task,
            "sweeps": cfg.sweeps,
            "argv": sys.argv,
            "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "machine": f"{platform.machine()}, {os.cpu_count()} cores",
            "near_m": cfg.near,
            "on_distractor_m": cfg.on_distractor,
            "wall_s": round(time.time() - t0, 1),
            "pooled": pooled,
            "methods": res,
        },
    )
    print(f"wrote {out}")
    return out


if __name__ == "__main__":
    run_cli(main, ShiftConfig)
