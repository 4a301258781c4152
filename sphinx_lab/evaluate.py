"""Closed-loop evaluation of a trained waypoint policy in simulation.

    sphinx-lab eval --ckpt runs/can_sphinx --episodes 50 --backend maniskill

Each episode::

    reset(seed) ─► capture() ─► policy.predict ─► mode?  terminate: stop
                      ▲                            │     dense: stop (no dense policy here)
                      │                            ▼ waypoint
                      └──── WaypointController steps it (apply() each control step,
                            success checked each step, no rendering) until it is done

The cloud is rendered only at decision points, so a rollout pays one render per waypoint, not one
per control step. An episode ends on success, on the terminate mode, at the task's step cap
(``TaskSpec.max_steps`` control steps) or after ``max_decisions`` predictions.

Outputs in ``--out`` (default ``<run>/eval_<backend>``): ``episodes/ep_<seed>.json`` per episode
(written atomically; existing ones are reused, so an interrupted evaluation resumes) and
``summary.json`` with the success rate and its 95 % Wilson interval. Optional: a GIF of the
first episodes and a plot of the cloud with the predicted salient points and waypoints.
"""
from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass, fields
from typing import Dict, List, Optional

import numpy as np
import torch

from sphinx_lab import io
from sphinx_lab.controller import ControllerConfig, WaypointController
from sphinx_lab.data.format import MODE_DENSE, MODE_NAMES, MODE_TERMINATE
from sphinx_lab.policies.waypoint import WaypointPolicy
from sphinx_lab.spec import Pose, WaypointSegment
from sphinx_lab.stats import wilson
from sphinx_lab.train import load_checkpoint, policy_from_checkpoint


@dataclass
class EvalConfig:
    """Closed-loop evaluation of a waypoint-policy checkpoint."""

    ckpt: str = "runs/waypoint"
    """Run directory (holding ckpt.pt) or checkpoint file."""
    episodes: int = 50
    """Evaluation episodes (paper: 100)."""
    backend: str = "maniskill"
    """Simulator backend: maniskill or pybullet."""
    task: Optional[str] = None
    """Task name (default: the task of the checkpoint's training data)."""
    seed_offset: int = 100_000
    """Episode i uses seed seed_offset + i; far from the generator's training seeds (0, 1, ...)."""
    speed: float = 1.0
    """Controller speed factor (2.0: twice the step size of the demonstrations)."""
    max_steps: Optional[int] = None
    """Control-step cap per episode (default: the task's max_steps)."""
    max_decisions: int = 30
    """Cap on waypoint predictions per episode."""
    ema: bool = True
    """Evaluate the EMA weights (paper) instead of the raw ones."""
    out: Optional[str] = None
    """Output directory (default: <run dir>/eval_<backend>)."""
    policy_seed: int = 0
    """Seed of the policy's random FPS starts."""
    gif: int = 0
    """Record an RGB GIF of the first N episodes (renders every control step; slow)."""
    plot: int = 0
    """Save a plot of the cloud, predicted salient points and waypoints for the first N episodes."""
    num_points: Optional[int] = None
    """Points per captured cloud (default: the dataset's, recorded in the checkpoint)."""
    resume: bool = True
    """Reuse per-episode results already in the output directory."""
    progress: bool = True
    """Show a tqdm progress bar."""
    device: str = "cpu"
    """Torch device of the policy."""
    threads: Optional[int] = None
    """torch intra-op threads for the policy (None: torch's default; 1 is fastest on a busy CPU)."""


def controller_config(recorded: dict, speed: float) -> ControllerConfig:
    """The controller the demonstrations were recorded with (unknown keys dropped), at ``speed``."""
    names = {f.name for f in fields(ControllerConfig)}
    cfg = ControllerConfig(**{k: v for k, v in (recorded or {}).items() if k in names})
    cfg.speed = float(speed)
    return cfg


def rollout(sim, policy: WaypointPolicy, ctl_cfg: ControllerConfig, seed: int, max_steps: int, max_decisions: int,
            rng: np.random.Generator, frames: Optional[list] = None, keep_obs: bool = False) -> Dict[str, object]:
    """One closed-loop episode; returns a JSON-able record (success, steps, decisions, reason, waypoints).

    ``frames``: if a list, an RGB frame (the wrist image) is appended every control step.
    ``keep_obs``: keep the first observation and prediction (for plotting) under ``_first``.
    """
    t0 = time.time()
    state = sim.reset(seed)
    ctl = WaypointController(ctl_cfg)
    grip_cmd = 1.0
    steps, renders, ik_fail = 0, 0, 0
    success, reason = False, "step_cap"
    decisions: List[dict] = []
    first = None
    t_render = t_policy = 0.0
    while steps < max_steps:
        if len(decisions) >= max_decisions:
            reason = "decision_cap"
            break
        tr = time.time()
        obs = sim.capture()
        renders += 1
        tp = time.time()
        pred = policy.predict(obs, rng=rng)
        t_render += tp - tr
        t_policy += time.time() - tp
        if keep_obs and first is None:
            first = {"obs": obs, "pred": pred, "state": state}
        decisions.append({"step": steps, "mode": MODE_NAMES[pred["mode"]], "pos": pred["pos"], "euler": pred["euler"],
                          "gripper": pred["gripper"], "mode_probs": pred["mode_probs"]})
        if pred["mode"] == MODE_TERMINATE:
            reason = "terminate"
            break
        if pred["mode"] == MODE_DENSE:
            reason = "dense_requested"  # a waypoint-only evaluation has no dense policy to hand over to
            break
        target = Pose.from_arrays(pred["pos"], pred["quat"])
        ctl.start(state.ee_pose, target, pred["gripper"], grip_cmd)
        k = 0
        while steps < max_steps:
            cmd = ctl.step(state.ee_pose)
            if cmd is None:
                break
            info = sim.apply(*cmd)
            grip_cmd = cmd[1]
            ik_fail += int(not info.ik_ok)
            steps += 1
            k += 1
            state = sim.get_state()
            if frames is not None:
                frames.append(sim.capture().wrist_rgb)
            if sim.spec.success(state):
                success = True
                break
        decisions[-1]["k"] = k
        decisions[-1]["reached"] = bool(ctl.reached)
        if success:
            reason = "success"
            break
    rec = {"seed": int(seed), "success": bool(success), "steps": steps, "decisions": len(decisions), "renders": renders,
           "reason": reason, "ik_failures": ik_fail, "wall_s": time.time() - t0, "render_s": t_render, "policy_s": t_policy,
           "waypoints": decisions}
    if keep_obs:
        rec["_first"] = first
    return rec


def plot_prediction(obs, pred: dict, path: str, demo_waypoints: Optional[np.ndarray] = None) -> None:
    """Save a 3-D scatter of the cloud with the predicted salient points and waypoint (and the
    demonstrator's waypoints when given) to ``path`` (png)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xyz = np.asarray(obs.points_xyz)[: int(obs.points_count)]
    rgb = np.asarray(obs.points_rgb)[: int(obs.points_count)] / 255.0
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(111, projection="3d")
    ax.scatter(xyz[:, 0], xyz[:, 1], xyz[:, 2], c=rgb, s=2)
    if "salient_xyz" in pred:
        s = pred["salient_xyz"]
        ax.scatter(s[:, 0], s[:, 1], s[:, 2], c="red", s=30, label="predicted salient")
    p = pred["pos"]
    ax.scatter([p[0]], [p[1]], [p[2]], c="lime", marker="*", s=150, label="predicted waypoint")
    if demo_waypoints is not None:
        d = np.asarray(demo_waypoints)
        ax.scatter(d[:, 0], d[:, 1], d[:, 2], c="k", marker="x", s=60, label="demonstrator waypoints")
    ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    try:
        with io.atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110, format="png")
    finally:
        plt.close(fig)


def _save_gif(frames: List[np.ndarray], path: str, fps: int = 20) -> None:
    from PIL import Image

    imgs = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames[::2]]
    with io.atomic_path(path) as tmp:
        imgs[0].save(tmp, format="GIF", save_all=True, append_images=imgs[1:], duration=int(2000 / fps), loop=0)


def run(cfg: EvalConfig) -> dict:
    """Evaluate ``cfg.episodes`` episodes (resuming finished ones); returns the summary dict."""
    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))
    ckpt = load_checkpoint(cfg.ckpt)
    run_dir = cfg.ckpt if os.path.isdir(cfg.ckpt) else os.path.dirname(os.path.abspath(cfg.ckpt))
    out = cfg.out or os.path.join(run_dir, f"eval_{cfg.backend}")
    ep_dir = os.path.join(out, "episodes")
    os.makedirs(ep_dir, exist_ok=True)
    task_name = cfg.task or ckpt.get("task")
    if not task_name:
        raise ValueError("the checkpoint does not record its task; pass --task")

    from sphinx_lab import tasks
    from sphinx_lab.sim.base import SimConfig, make_backend

    spec = tasks.get(task_name)
    policy = policy_from_checkpoint(ckpt, ema=cfg.ema, device=cfg.device)
    ctl_cfg = controller_config(ckpt.get("controller", {}), cfg.speed)
    max_steps = int(cfg.max_steps or spec.max_steps)
    sim_kw = {}
    if cfg.num_points:
        sim_kw["num_points"] = int(cfg.num_points)
    sim = None
    results: List[dict] = []
    t0 = time.time()
    from tqdm.auto import tqdm

    bar = tqdm(range(cfg.episodes), desc=f"eval {task_name}/{cfg.backend}", disable=not cfg.progress, dynamic_ncols=True)
    n_new = 0
    try:
        for i in bar:
            seed = cfg.seed_offset + i
            path = os.path.join(ep_dir, f"ep_{seed:07d}.json")
            if cfg.resume and os.path.exists(path):
                results.append(io.read_json(path))
                continue
            if sim is None:
                if cfg.backend == "maniskill":
                    from sphinx_lab.sim import render_device

                    render_device.configure()
                sim = make_backend(cfg.backend, spec, SimConfig(**sim_kw))
            rng = np.random.default_rng([cfg.policy_seed, seed])
            frames = [] if i < cfg.gif else None
            rec = rollout(sim, policy, ctl_cfg, seed, max_steps, cfg.max_decisions, rng, frames, keep_obs=i < cfg.plot)
            first = rec.pop("_first", None)
            if frames:
                _save_gif(frames, os.path.join(out, f"rollout_{seed:07d}.gif"))
            if first is not None:  # beside the scripted demonstrator's waypoints for the same initial state
                segs = spec.solve(first["state"], spec.demo_rng(seed))
                demo = np.array([sg.pose.pa for sg in segs if isinstance(sg, WaypointSegment)]) if segs else None
                plot_prediction(first["obs"], first["pred"], os.path.join(out, f"prediction_{seed:07d}.png"), demo)
            rec["episode"] = i
            io.write_json(path, rec, indent=1)
            results.append(rec)
            n_new += 1
            bar.set_postfix(success=f"{np.mean([r['success'] for r in results]):.2f}")
    finally:
        if sim is not None:
            sim.close()
    wall = time.time() - t0
    n = len(results)
    k = int(sum(bool(r["success"]) for r in results))
    lo, hi = wilson(k, n)
    reasons: Dict[str, int] = {}
    for r in results:
        reasons[r["reason"]] = reasons.get(r["reason"], 0) + 1
    summary = {
        "ckpt": cfg.ckpt, "task": task_name, "backend": cfg.backend, "method": ckpt["policy_config"]["method"],
        "episodes": n, "successes": k, "success_rate": k / n if n else float("nan"), "wilson95": [lo, hi],
        "reasons": reasons, "mean_steps": float(np.mean([r["steps"] for r in results])) if n else None,
        "mean_decisions": float(np.mean([r["decisions"] for r in results])) if n else None,
        "new_episodes": n_new, "wall_s": wall, "wall_s_per_new_episode": wall / n_new if n_new else None,
        "seed_offset": cfg.seed_offset, "speed": cfg.speed, "ema": cfg.ema, "code_version": ckpt.get("code_version"),
        "config": asdict(cfg),
    }
    io.write_json(os.path.join(out, "summary.json"), summary)
    print(f"{task_name} / {summary['method']} / {cfg.backend}: success {k}/{n} = {summary['success_rate']:.1%} "
          f"(95% Wilson CI {lo:.1%}-{hi:.1%}), {wall:.0f} s")
    return summary


def main(argv=None) -> None:
    import tyro

    run(tyro.cli(EvalConfig, args=argv))


if __name__ == "__main__":
    main()
