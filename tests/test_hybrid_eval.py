"""The hybrid executor in the real simulators, and the hybrid pipeline end to end.

* The task's scripted demonstrator, wrapped as a waypoint and a dense policy
  (``sphinx_lab.scripted``), goes through ``sphinx_lab.hybrid.rollout``: it must solve the hybrid
  tasks as the recorder does, which checks the executor's conventions (delta actions applied to
  the measured pose, gripper commands, mode switching) against the recorder's on both backends.
* ``sphinx-lab generate -> train hybrid smoke -> eval`` of a bundle, its dense part alone and its
  waypoint part alone, through the CLI; and the ``hybrid`` ablation at the smoke budget.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sphinx_lab import tasks
from sphinx_lab.cli import main as cli
from sphinx_lab.controller import ControllerConfig
from sphinx_lab.hybrid import rollout
from sphinx_lab.scripted import ScriptedPolicies
from sphinx_lab.sim.base import SimConfig, make_backend

pytestmark = pytest.mark.sim
ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("backend", ["pybullet", "maniskill"])
@pytest.mark.parametrize("task", ["cup_stack", "peg_insert"])
def test_scripted_policies_solve_the_hybrid_tasks_through_the_executor(task, backend):
    spec = tasks.get(task)
    with make_backend(backend, spec, SimConfig(num_points=128)) as sim:
        for seed in (0, 1):
            sp = ScriptedPolicies(sim, spec, seed)
            rec = sp.rollout()  # hybrid.rollout with one dense call per step, as the recorder runs it
            assert rec["success"], (seed, rec["reason"], rec["timeline"])
            modes = [m for m, _, _ in rec["timeline"]]
            assert modes[:2] == ["waypoint", "dense"]  # waypoints carry the object, the dense phase finishes it
            assert rec["switches"][0] == {"step": rec["timeline"][1][1], "from": "waypoint", "to": "dense"}
            assert sum(rec["mode_steps"].values()) == rec["steps"]
            assert rec["mode_steps"]["dense"] >= 5 and rec["dense_calls"] == rec["mode_steps"]["dense"]  # one call per step


def test_without_its_dense_phase_the_scripted_policy_fails():
    """The same waypoints with the dense phase cut off (the executor has no dense policy) do not solve Cup Stack."""
    spec = tasks.get("cup_stack")
    with make_backend("pybullet", spec, SimConfig(num_points=128)) as sim:
        sp = ScriptedPolicies(sim, spec, 0)
        rec = rollout(sim, sp.waypoint, ControllerConfig(), 0, spec.max_steps, 30, np.random.default_rng(0))
    assert not rec["success"] and rec["reason"] == "dense_requested" and rec["mode_steps"]["dense"] == 0


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    d = tmp_path_factory.mktemp("hybrid")
    data, out = d / "cup.h5", d / "bundle"
    assert (
        cli(
            [
                "generate",
                "--task",
                "cup_stack",
                "--backend",
                "pybullet",
                "--episodes",
                "2",
                "--out",
                str(data),
                "--num-points",
                "256",
                "--no-progress",
            ]
        )
        == 0
    )
    assert cli(["train", "hybrid", "smoke", "--dataset", str(data), "--out", str(out), "--no-progress"]) == 0
    return d, out


def test_bundle_trains_both_parts_and_evaluates_hybrid(bundle, capsys):
    d, out = bundle
    assert (out / "waypoint" / "ckpt.pt").exists() and (out / "dense" / "ckpt.pt").exists()
    assert json.loads((out / "dense" / "config.json").read_text())["policy"] == "dense"
    args = ["--backend", "pybullet", "--episodes", "1", "--num-points", "256", "--max-steps", "60", "--no-progress"]
    assert cli(["eval", "--ckpt", str(out), "--out", str(d / "ev_hybrid"), *args]) == 0
    s = json.loads((d / "ev_hybrid" / "summary.json").read_text())
    assert s["method"] == "hybrid" and s["dense_ckpt"].endswith("dense")
    ep = json.loads(next((d / "ev_hybrid" / "episodes").glob("ep_*.json")).read_text())
    assert sum(n for _, _, n in ep["timeline"]) == ep["steps"] and set(ep["mode_steps"]) >= {"waypoint", "dense"}
    # the dense part alone runs dense-only from the first step
    assert cli(["eval", "--ckpt", str(out / "dense"), "--out", str(d / "ev_dense"), *args]) == 0
    s2 = json.loads((d / "ev_dense" / "summary.json").read_text())
    ep2 = json.loads(next((d / "ev_dense" / "episodes").glob("ep_*.json")).read_text())
    assert s2["method"] == "dense" and ep2["mode_steps"]["waypoint"] == 0 and ep2["decisions"] == 0 and ep2["steps"] > 0
    # the waypoint part alone is waypoint-only: another eval key than the bundle's
    assert cli(["eval", "--ckpt", str(out / "waypoint"), "--out", str(d / "ev_wp"), *args]) == 0
    s3 = json.loads((d / "ev_wp" / "summary.json").read_text())
    assert s3["dense_ckpt"] is None and s3["eval_key"] != s["eval_key"]
    capsys.readouterr()


def test_dense_ckpt_must_be_a_dense_run(bundle, capsys):
    d, out = bundle
    rc = cli(
        [
            "eval",
            "--ckpt",
            str(out / "waypoint"),
            "--dense-ckpt",
            str(out / "waypoint"),
            "--backend",
            "pybullet",
            "--episodes",
            "1",
        ]
    )
    assert rc == 2 and "holds a waypoint policy" in capsys.readouterr().err


def test_hybrid_ablation_smoke(tmp_path):
    """The hybrid ablation at the smoke budget: hybrid and waypoint-only cells finish, the report is written."""
    out = tmp_path / "out"
    cmd = [
        sys.executable,
        "-m",
        "ablations.run",
        "hybrid",
        "--budget",
        "smoke",
        "--out",
        str(out),
        "--datasets",
        str(tmp_path / "ds"),
        "--workers",
        "1",
        "--no-progress",
    ]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    for cell in ("waypoint_only-cup_stack", "hybrid-cup_stack"):
        ev = json.loads((out / "cells" / cell / "seed0" / "eval.json").read_text())
        assert ev["num_episodes"] == 2
    hyb = json.loads((out / "cells" / "hybrid-cup_stack" / "seed0" / "eval.json").read_text())
    assert hyb["method"] == "hybrid" and "dense" in hyb["mode_steps"]
    assert "Hybrid tasks" in (out / "report.md").read_text()
