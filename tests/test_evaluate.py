"""Closed-loop evaluation: real rollouts in the simulators (the Wilson interval: test_stats.py)."""

import json

import numpy as np
import pytest

from sphinx_lab import tasks
from sphinx_lab.evaluate import EvalConfig, controller_config, rollout, run
from sphinx_lab.sim.base import make_backend


def test_controller_config_from_recording():
    c = controller_config({"delta": 0.02, "settle_steps": 4, "unknown_key": 1}, speed=2.0)
    assert c.delta == 0.02 and c.settle_steps == 4 and c.speed == 2.0


def _backend_ok(name):
    """Skip only when the machine has no render device; an import error of the project fails."""
    if name == "maniskill":
        from sphinx_lab.sim import render_device

        dev = render_device.configure()
        if dev is not None and hasattr(dev, "usable") and not dev.usable:
            pytest.skip("no Vulkan device for SAPIEN (see `sphinx-lab doctor`)")
    return tasks, make_backend


class ScriptedWaypointPolicy:
    """Replays the task's scripted waypoints through ``predict`` (then terminates): checks that the
    evaluation loop itself (capture -> predict -> controller -> apply -> success) works."""

    def __init__(self, segments):
        self.segments = list(segments)
        self.i = 0

    def predict(self, obs, rng=None):
        from sphinx_lab.geometry import tool_euler

        if self.i >= len(self.segments):
            return {
                "mode": 2,
                "pos": obs.ee_pos,
                "quat": obs.ee_quat,
                "euler": tool_euler(obs.ee_quat),
                "gripper": obs.gripper,
                "mode_probs": np.array([0, 0, 1.0]),
            }
        s = self.segments[self.i]
        self.i += 1
        return {
            "mode": 0,
            "pos": s.pose.pa,
            "quat": s.pose.qa,
            "euler": tool_euler(s.pose.qa),
            "gripper": s.gripper,
            "mode_probs": np.array([1.0, 0, 0]),
        }


@pytest.mark.sim
def test_closed_loop_with_scripted_waypoints_succeeds_pybullet():
    tasks, make_backend = _backend_ok("pybullet")
    from sphinx_lab.controller import ControllerConfig
    from sphinx_lab.sim.base import SimConfig

    spec = tasks.get("can")
    sim = make_backend("pybullet", spec, SimConfig(num_points=512))
    try:
        seed = 100_000
        state = sim.reset(seed)
        segs = spec.solve(state, spec.demo_rng(seed))
        pol = ScriptedWaypointPolicy(segs)
        rec = rollout(sim, pol, ControllerConfig(), seed, spec.max_steps, 30, np.random.default_rng(0))
    finally:
        sim.close()
    assert rec["success"], rec["reason"]
    assert rec["renders"] == rec["decisions"] <= len(segs) + 1  # one render per decision, none per control step
    assert rec["steps"] == sum(w.get("k", 0) for w in rec["waypoints"]) > 0


@pytest.mark.sim
@pytest.mark.parametrize("backend", ["pybullet", "maniskill"])
def test_eval_run_writes_results_and_resumes(tmp_path, backend):
    """Record one real Can demo, train the smoke preset on it, evaluate 1 short episode."""
    tasks, make_backend = _backend_ok(backend)
    from sphinx_lab.data.writer import DatasetWriter
    from sphinx_lab.recorder import record_episode
    from sphinx_lab.sim.base import SimConfig
    from sphinx_lab.train import preset
    from sphinx_lab.train import run as train_run

    spec = tasks.get("can")
    data = str(tmp_path / "can.h5")
    with make_backend(backend, spec, SimConfig(num_points=512)) as sim:
        ep, info = record_episode(sim, spec, 0)
    assert info["success"], info["error"]
    DatasetWriter(data, task=spec.name, task_spec_hash=spec.spec_hash(), backend=backend).append(ep)
    train_run(preset("smoke", dataset=data, out=str(tmp_path / "run"), progress=False, threads=1, **{"optim.steps": 3}))
    cfg = EvalConfig(
        ckpt=str(tmp_path / "run"),
        episodes=1,
        backend=backend,
        max_steps=40,
        max_decisions=5,
        progress=False,
        num_points=512,
        plot=1,
    )
    s = run(cfg)
    assert s["episodes"] == 1 and s["task"] == "can" and 0.0 <= s["success_rate"] <= 1.0
    assert s["wilson95"][0] <= s["success_rate"] <= s["wilson95"][1]
    out = tmp_path / "run" / f"eval_{backend}"
    rec = json.load(open(out / "episodes" / "ep_0100000.json"))
    assert rec["steps"] <= 40 and rec["renders"] == rec["decisions"] <= 5
    assert rec["reason"] in ("success", "terminate", "dense_requested", "step_cap", "decision_cap")
    assert (out / "prediction_0100000.png").exists() and (out / "summary.json").exists()
    again = run(cfg)  # resumes: nothing new to run
    assert again["new_episodes"] == 0 and again["episodes"] == 1
    if backend == "pybullet":  # issue 15 item 4: another config never reuses these results
        import dataclasses

        fast = run(dataclasses.replace(cfg, speed=2.0, plot=0))
        assert fast["new_episodes"] == 1 and fast["results_dir"] != again["results_dir"]
        sq = run(dataclasses.replace(cfg, task="square", plot=0))
        assert sq["new_episodes"] == 1 and sq["task"] == "square" and sq["trained_task"] == "can"
        assert json.load(open(out / "episodes" / "ep_0100000.json")) == rec  # the Can record is untouched
