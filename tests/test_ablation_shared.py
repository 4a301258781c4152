"""Shared models of a sweep: cells that differ only in their evaluation (``ood``'s perturbations,
``speed``'s controller speeds, a transfer cell's evaluation backend) train once; ``--only``; the
time-to-success table. The policy's train / evaluate are injected (no simulator) except in the
last test, which runs the real ``ood`` smoke sweep in PyBullet."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import time
import types
from pathlib import Path

import pytest
from helpers import fake_dataset, fixed_fingerprint

import ablations
from ablations import run as run_cli
from sphinx_lab import ablation as ab
from sphinx_lab import io, registry
from sphinx_lab.ablation.sweep import shared_after, spread_shared

ROOT = Path(__file__).resolve().parents[1]


def _cells(name, budget="smoke", **kw):
    abl = ablations.get(name)
    return ab.expand(abl, abl.budget(budget), **kw)


def test_model_key_is_shared_by_evaluation_only_differences():
    cells = [c for c in _cells("ood", "teach", seeds=2) if c.cfg.runnable]
    groups = {}
    for c in cells:
        groups.setdefault(c.cfg.model_key(), set()).add((c.cfg.task, c.cfg.policy, c.seed))
    # one model per (task, method, seed), whatever the condition column
    assert all(len(v) == 1 for v in groups.values())
    assert len(groups) == 3 * 3 * 2  # tasks x methods (SPHINX, SPHINX on distractor demos, DP) x seeds
    # the perturbation reached the evaluation config, not the training
    az = next(c for c in cells if c.name == "drawer-sphinx-az30" and c.seed == 0)
    base = next(c for c in cells if c.name == "drawer-sphinx-in_dist" and c.seed == 0)
    assert az.cfg.eval.perturb.camera_azimuth_deg == 30.0 and not base.cfg.eval.perturb.active
    assert az.cfg.model_key() == base.cfg.model_key()
    h = next(c for c in cells if c.name == "drawer-dp-height" and c.seed == 1)
    assert h.cfg.eval.perturb.shift == {"cabinet": (0.0, 0.0, -0.06)}
    # every cell of temporal_aug trains its own model
    ta = _cells("temporal_aug", "teach", seeds=2)
    assert len({c.cfg.model_key() for c in ta}) == len(ta)
    # the speed ablation: SPHINX's three speeds share, DP has its own
    sp = [c for c in _cells("speed", "teach", seeds=1) if c.cfg.task == "can"]
    keys = {c.name: c.cfg.model_key() for c in sp}
    assert keys["can-sphinx_1x"] == keys["can-sphinx_2x"] == keys["can-sphinx_3x"] != keys["can-dp"]
    assert {c.name: c.cfg.eval.speed for c in sp} == {
        "can-sphinx_1x": 1.0,
        "can-sphinx_2x": 2.0,
        "can-sphinx_3x": 3.0,
        "can-dp": 1.0,
    }


def test_eval_backend_changes_the_evaluation_only():
    c = _cells("ood", "smoke")[0].cfg
    d = dataclasses.replace(c.copy(), eval_backend="maniskill").finalize()
    assert d.eval.backend == "maniskill" and d.gen.backend == c.gen.backend == "pybullet"
    assert d.model_key() == c.model_key() and d.dataset_request() == c.dataset_request()


def test_spread_shared_puts_each_first_training_first():
    cells = [c for c in _cells("ood", "teach", seeds=1, tasks=["drawer"]) if c.cfg.runnable]
    order = spread_shared(cells)
    assert sorted(c.key for c in order) == sorted(c.key for c in cells)
    firsts = order[:3]
    assert {c.cfg.model_key() for c in firsts} == {c.cfg.model_key() for c in cells}  # the three trainings first
    assert [c.name for c in firsts] == ["drawer-sphinx-in_dist", "drawer-sphinx_dd-in_dist", "drawer-dp-in_dist"]


_CALLS = {"train": [], "eval": [], "reuse": []}


def _fake_train(cfg):
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "ckpt.pt").write_text("weights")
    _CALLS["train"].append(str(out))
    return {"ckpt": str(out / "ckpt.pt"), "steps": 3, "policy": "waypoint"}


def _fake_eval(ecfg):
    _CALLS["eval"].append((ecfg.ckpt, ecfg.perturb.describe()))
    _CALLS["reuse"].append((ecfg.out, ecfg.reuse_from))
    ok = 1 if ecfg.perturb.active else 2
    return {"episodes": [{"success": i < ok} for i in range(ecfg.episodes)], "mean_steps_success": 40.0}


def test_run_cell_trains_once_per_shared_model(tmp_path, monkeypatch):
    real = registry.get_policy("waypoint")
    monkeypatch.setitem(registry._POLICIES, "waypoint", dataclasses.replace(real, train=_fake_train, evaluate=_fake_eval))
    for v in _CALLS.values():
        v.clear()
    abl = ablations.get("ood")
    budget = dataclasses.replace(abl.budget("smoke"), select={"method": ["sphinx"], "condition": ["in_dist", "az30", "dist3"]})
    plan = ab.make_plan(abl, budget, tmp_path / "out", tmp_path / "datasets", fingerprint=fixed_fingerprint)
    res = ab.run_sweep(plan, workers=1, dataset_fn=fake_dataset, progress=False, log=lambda s: None)
    assert len(res["ran"]) == 3 and not res["failed"]
    assert len(_CALLS["train"]) == 1  # one training for the three columns
    owner = _CALLS["train"][0]
    assert {ck for ck, _ in _CALLS["eval"]} == {str(Path(owner) / "ckpt.pt")}
    assert sorted(d for _, d in _CALLS["eval"]) == ["3 distractors", "azimuth +30°", "none"]
    evs = {c.name: io.read_json(c.dir(plan.out) / "eval.json") for c in plan.cells if c.cfg.runnable}
    shared = [n for n, e in evs.items() if e.get("train_shared_from")]
    assert sorted(shared) == ["drawer-sphinx-az30", "drawer-sphinx-dist3"]
    # the cells that evaluate the shared model may copy the training cell's own episodes (same eval key only)
    reuse = dict(_CALLS["reuse"])
    owner_eval = str(Path(owner).parent / "eval")
    assert reuse[owner_eval] == () and all(r == (owner_eval,) for o, r in reuse.items() if o != owner_eval)
    assert all(evs[n]["timing"]["train_s"] == 0.0 for n in shared)
    assert evs["drawer-sphinx-in_dist"]["success_rate"] == 1.0 and evs["drawer-sphinx-az30"]["success_rate"] == 0.5
    recs = list((plan.out / "models").glob("*.json"))
    assert len(recs) == 1 and io.read_json(recs[0])["train_dir"] == owner
    # the estimate knows the model is trained: nothing left to train after a cell is added
    assert ab.estimate(plan, 1)["train_s"] == 0.0


def test_a_cell_that_trained_then_was_interrupted_keeps_its_training(tmp_path, monkeypatch):
    """The training cell dies after training, before its evaluation is saved: on the re-run it
    evaluates its own recorded model, not as a shared one, and keeps its training time."""
    real = registry.get_policy("waypoint")
    monkeypatch.setitem(registry._POLICIES, "waypoint", dataclasses.replace(real, train=_fake_train, evaluate=_fake_eval))
    _CALLS["train"].clear()
    abl = ablations.get("ood")
    budget = dataclasses.replace(abl.budget("smoke"), select={"method": ["sphinx"], "condition": ["in_dist", "az30"]})
    plan = ab.make_plan(abl, budget, tmp_path / "out", tmp_path / "datasets", fingerprint=fixed_fingerprint)
    ab.run_sweep(plan, workers=1, dataset_fn=fake_dataset, progress=False, log=lambda s: None)
    owner = plan.out / "cells" / "drawer-sphinx-in_dist" / "seed0"
    first = io.read_json(owner / "eval.json")
    rec = io.read_json(next((plan.out / "models").glob("*.json")))
    assert rec["cell"] == str(owner) and rec["train_s"] == pytest.approx(first["timing"]["train_s"])
    (owner / "done").unlink()
    (owner / "eval.json").unlink()
    res = ab.run_sweep(plan, workers=1, dataset_fn=fake_dataset, progress=False, log=lambda s: None)
    assert res["ran"] == ["drawer-sphinx-in_dist/seed0"] and len(_CALLS["train"]) == 1  # not trained again
    again = io.read_json(owner / "eval.json")
    assert "train_shared_from" not in again and again["timing"]["train_s"] == pytest.approx(first["timing"]["train_s"])
    other = io.read_json(plan.out / "cells" / "drawer-sphinx-az30" / "seed0" / "eval.json")
    assert other["train_shared_from"] == str(owner / "train") and other["timing"]["train_s"] == 0.0


def test_a_sweep_from_another_directory_shares_the_models_of_a_relative_out(tmp_path, monkeypatch):
    """A sweep run with a relative --out, then a column added from another working directory: the
    added cell evaluates the recorded model, also when the record (as older runs wrote it) names
    its folders relative to the first run's directory."""
    real = registry.get_policy("waypoint")
    monkeypatch.setitem(registry._POLICIES, "waypoint", dataclasses.replace(real, train=_fake_train, evaluate=_fake_eval))
    for v in _CALLS.values():
        v.clear()
    abl = ablations.get("ood")
    first = dataclasses.replace(abl.budget("smoke"), select={"method": ["sphinx"], "condition": ["in_dist"]})
    here, elsewhere = tmp_path / "here", tmp_path / "elsewhere"
    here.mkdir()
    elsewhere.mkdir()
    monkeypatch.chdir(here)
    plan = ab.make_plan(abl, first, Path("out"), Path("datasets"), fingerprint=fixed_fingerprint)
    ab.run_sweep(plan, workers=1, dataset_fn=fake_dataset, progress=False, log=lambda s: None)
    owner = (here / "out" / "cells" / "drawer-sphinx-in_dist" / "seed0").resolve()
    rec_path = next((here / "out" / "models").glob("*.json"))
    rec = io.read_json(rec_path)
    assert rec["train_dir"] == str(owner / "train")  # written absolute, whatever --out was
    rel = lambda p: str(Path(p).relative_to(here.resolve()))  # noqa: E731
    tres = {**rec["train_result"], "ckpt": rel(rec["train_result"]["ckpt"])}
    io.write_json(rec_path, {**rec, "train_dir": rel(rec["train_dir"]), "cell": rel(rec["cell"]), "train_result": tres})
    monkeypatch.chdir(elsewhere)  # "out/cells/..." does not exist from here
    more = dataclasses.replace(first, select={"method": ["sphinx"], "condition": ["in_dist", "az30"]})
    plan2 = ab.make_plan(abl, more, here / "out", here / "datasets", fingerprint=fixed_fingerprint)
    res = ab.run_sweep(plan2, workers=1, dataset_fn=fake_dataset, progress=False, log=lambda s: None)
    assert res["ran"] == ["drawer-sphinx-az30/seed0"] and len(_CALLS["train"]) == 1  # not trained again
    ev = io.read_json(here / "out" / "cells" / "drawer-sphinx-az30" / "seed0" / "eval.json")
    assert ev["train_shared_from"] == str(owner / "train") and _CALLS["eval"][-1][0] == str(owner / "train" / "ckpt.pt")


def test_only_option_selects_and_checks_names(capsys):
    abl = ablations.get("hybrid")
    assert run_cli.parse_only(abl, "method=hybrid,waypoint_only; task=cup_stack") == {
        "method": ["hybrid", "waypoint_only"],
        "task": ["cup_stack"],
    }
    for bad, msg in (("metod=hybrid", "no axis 'metod'"), ("method=hybird", "no modifier"), ("method", "axis=mod1")):
        assert run_cli.main(["hybrid", "--only", bad, "--dry-run"]) == 2
        assert msg in capsys.readouterr().err
    assert run_cli.main(["hybrid", "--budget", "teach", "--only", "method=dp", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "dp-cup_stack" in out and "hybrid-cup_stack " not in out


def test_times_table_speed_up_against_the_reference(tmp_path):
    abl = ablations.get("speed")
    out = tmp_path / "out"
    steps = {"can-sphinx_1x": (80.0, 9), "can-sphinx_2x": (50.0, 8), "can-sphinx_3x": (40.0, 2), "can-dp": (100.0, 7)}
    for name, (st, k) in steps.items():
        d = out / "cells" / name / "seed0"
        d.mkdir(parents=True)
        io.write_json(d / "eval.json", {"successes": k, "num_episodes": 10, "success_rate": k / 10, "mean_steps_success": st})
        io.write_json(d / "done", {})
    table = ab.report.times_table(abl, out)
    rows = {ln.split("|")[1].strip(): [x.strip() for x in ln.split("|")[2:-1]] for ln in table.splitlines()[2:]}
    assert rows["can-sphinx_2x"] == ["8/10", "50", "5.0", f"{100 / 50:.2f}x"]
    assert rows["can-dp"][3] == "1.00x" and rows["can-sphinx_3x"][2] == "4.0"


@pytest.mark.sim
def test_same_task_reads_the_datasets_spec_hash(tmp_path):
    """A model is adopted only when its dataset was recorded from the task as it is today."""
    from sphinx_lab.ablation.sweep import _same_task
    from sphinx_lab.generate import GenerateConfig
    from sphinx_lab.generate import run as generate

    path = tmp_path / "can.h5"
    generate(GenerateConfig(task="can", backend="pybullet", episodes=1, out=str(path), progress=False, workers=1))
    assert _same_task(str(path), "can")
    assert not _same_task(str(path), "square") and not _same_task(str(tmp_path / "missing.h5"), "can")


@pytest.mark.sim
def test_ood_smoke_sweep_shares_the_model_in_the_simulator(tmp_path):
    """The real sweep (scripted demos, training, PyBullet evaluation) of SPHINX's columns."""
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "ablations.run", "ood", "--budget", "smoke", "--only", "method=sphinx"]
    cmd += ["--out", str(out), "--datasets", str(tmp_path / "ds"), "--workers", "1", "--no-progress"]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    evs = {d.parent.name: io.read_json(d / "eval.json") for d in out.glob("cells/*/seed0") if (d / "done").exists()}
    assert sorted(evs) == ["drawer-sphinx-az30", "drawer-sphinx-dist3", "drawer-sphinx-height", "drawer-sphinx-in_dist"]
    assert [n for n in evs if not evs[n].get("train_shared_from")] == ["drawer-sphinx-in_dist"]
    assert evs["drawer-sphinx-height"]["perturb"] == "cabinet moved (+0, +0, -6) cm"
    assert evs["drawer-sphinx-in_dist"]["perturb"] == "none"
    assert len({e["seed_offset"] for e in evs.values()}) == 1  # the same initial states in every column
    assert len(list(out.glob("cells/*/seed0/train"))) == 1


def test_models_from_another_sweep_are_evaluated_not_retrained(tmp_path, monkeypatch):
    """`ood --models-from <hybrid out>`: the hybrid sweep's Cup Stack bundle is the ood SPHINX model."""
    real = registry.get_policy("hybrid")
    monkeypatch.setitem(registry._POLICIES, "hybrid", dataclasses.replace(real, train=_fake_train, evaluate=_fake_eval))
    from sphinx_lab.ablation import sweep

    same = {"ok": False}
    monkeypatch.setattr(sweep, "_same_task", lambda dataset, task: same["ok"])  # fake datasets carry no spec hash
    _CALLS["train"].clear()
    _CALLS["eval"].clear()
    h = ablations.get("hybrid")
    hb = dataclasses.replace(h.budget("smoke"), select={"method": ["hybrid"]})
    hplan = ab.make_plan(h, hb, tmp_path / "hyb", tmp_path / "datasets", fingerprint=fixed_fingerprint, tasks=["cup_stack"])
    ab.run_sweep(hplan, workers=1, dataset_fn=fake_dataset, progress=False, log=lambda s: None)
    assert len(_CALLS["train"]) == 1
    o = ablations.get("ood")
    ob = dataclasses.replace(o.budget("smoke"), select={"method": ["sphinx"], "condition": ["in_dist", "az30"]})
    oplan = ab.make_plan(o, ob, tmp_path / "ood", tmp_path / "datasets", fingerprint=fixed_fingerprint, tasks=["cup_stack"])
    assert ab.adopt_models(tmp_path / "hyb", tmp_path / "ood") == []  # recorded from another version of the task
    same["ok"] = True
    assert ab.adopt_models(tmp_path / "hyb", tmp_path / "ood") == [hplan.cells[0].cfg.model_key()]
    assert ab.adopt_models(tmp_path / "hyb", tmp_path / "ood") == []  # already recorded
    res = ab.run_sweep(oplan, workers=1, dataset_fn=fake_dataset, progress=False, log=lambda s: None)
    assert len(res["ran"]) == 2 and len(_CALLS["train"]) == 1  # nothing trained again
    assert {ck for ck, _ in _CALLS["eval"][1:]} == {_CALLS["train"][0] + "/ckpt.pt"}
    with pytest.raises(ab.AblationError, match="holds no ablation cells"):
        ab.adopt_models(tmp_path / "nowhere", tmp_path / "ood")


def test_goal_checks_use_ratio_and_margin(tmp_path):
    """A goal check (ratio / margin) is judged on the point estimates, and says so."""
    abl = ablations.get("ood")
    out = tmp_path / "out"
    for name, k in (
        ("cup_stack-sphinx-in_dist", 40),
        ("cup_stack-sphinx-az30", 33),
        ("can-sphinx-in_dist", 40),
        ("can-sphinx-az30", 31),
    ):
        d = out / "cells" / name / "seed0"
        d.mkdir(parents=True)
        cfg = next(c for c in ab.expand(abl, abl.budget("smoke"), tasks=[name.split("-")[0]]) if c.name == name).cfg
        io.write_json(d / "config.json", {"cell": cfg.to_dict(), "dataset": ""})
        io.write_json(d / "eval.json", {"successes": k, "num_episodes": 50, "success_rate": k / 50})
        io.write_json(d / "done", {})
    res = ab.collect(abl, out)
    checks = dict(ab.check_results(abl, res))
    text = checks["SPHINX keeps ≥ 80 % of its in-distribution success under a 30° viewpoint change"]
    # 33/50 = 66 % >= 0.8 x 80 % = 64 % is met; 31/50 = 62 % < 64 % is not: the worst pair decides
    # (the check's other tasks did not run, so it is incomplete; what the two pairs that ran show follows)
    assert text.startswith("incomplete (not run: ") and "; not met on the pairs that ran: " in text, text
    assert "needs ≥ 64.0 (met" in text and "needs ≥ 64.0 (not met" in text
    assert "point estimates" in text


def _shared_cell(cfg, cell_dir, dataset):
    """run_cell with the waypoint entry's train / evaluate replaced (in this worker process)."""
    from helpers import quick_eval, slow_train

    from sphinx_lab.ablation.sweep import run_cell

    with open(Path(cell_dir).parents[2] / "starts.txt", "a") as f:  # when this cell's job started
        f.write(f"{Path(cell_dir).parent.name} {time.time()}\n")
    real = registry.get_policy("waypoint")
    registry._POLICIES["waypoint"] = dataclasses.replace(real, train=slow_train, evaluate=quick_eval)
    try:
        return run_cell(cfg, cell_dir, dataset)
    finally:
        registry._POLICIES["waypoint"] = real


def test_two_workers_wait_for_one_shared_training(tmp_path):
    """With two worker processes, the cell that needs a model another worker is training waits
    for it (a blocking lock), then evaluates it: one training, no failed cell."""
    abl = ablations.get("ood")
    budget = dataclasses.replace(abl.budget("smoke"), select={"method": ["sphinx"], "condition": ["in_dist", "az30", "dist3"]})
    plan = ab.make_plan(abl, budget, tmp_path / "out", tmp_path / "datasets", fingerprint=fixed_fingerprint)
    res = ab.run_sweep(plan, workers=2, cell_fn=_shared_cell, dataset_fn=fake_dataset, progress=False, log=lambda s: None)
    assert not res["failed"] and len(res["ran"]) == 3
    trained = (plan.out / "trained.txt").read_text().split()
    assert len(trained) == 1  # whichever worker took the lock first trained; the other cells waited
    evs = {c.name: io.read_json(c.dir(plan.out) / "eval.json") for c in plan.cells if c.cfg.runnable}
    owners = [n for n, e in evs.items() if not e.get("train_shared_from")]
    assert len(owners) == 1 and str(plan.out / "cells" / owners[0] / "seed0" / "train") == trained[0]
    assert all(e["train_shared_from"] == trained[0] for n, e in evs.items() if n != owners[0])
    # no worker sat on the model's lock: the cells that evaluate the shared model started after its training ended
    ended = float((plan.out / "trained_at.txt").read_text().split()[0])
    starts = dict(line.split() for line in (plan.out / "starts.txt").read_text().splitlines())
    assert sorted(starts) == sorted(evs) and float(starts[owners[0]]) < ended
    assert all(float(t) >= ended for n, t in starts.items() if n != owners[0]), (starts, ended)


def test_ready_queue_releases_a_job_once_its_training_cell_ended():
    from sphinx_lab.ablation.executors import Job, ReadyQueue

    def job(key, after=None):
        return Job(types.SimpleNamespace(key=key), print, (), after)

    q = ReadyQueue([job("a"), job("b", "a"), job("c"), job("d", "c"), job("e", "gone")])
    assert [j.cell.key for j in q.take()] == ["a", "c", "e"]  # "gone" is not in this run: e is ready at once
    assert q.take() == []
    q.end("c")
    assert [j.cell.key for j in q.take()] == ["d"]
    q.end("a")
    assert [j.cell.key for j in q.take()] == ["b"] and q.waiting == []


def test_shared_after_names_each_models_training_cell_unless_it_is_recorded(tmp_path):
    cells = spread_shared([c for c in _cells("ood", "teach", seeds=1, tasks=["drawer"]) if c.cfg.runnable])
    after = shared_after(cells, tmp_path)
    first = {}
    for c in cells:
        first.setdefault(c.cfg.model_key(), c.key)
    assert after == {c.key: first[c.cfg.model_key()] for c in cells if first[c.cfg.model_key()] != c.key}
    assert len(after) == len(cells) - 3  # three models (SPHINX, SPHINX on demos with distractors, DP)
    dp = next(c for c in cells if c.name == "drawer-dp-in_dist")
    io.write_json(tmp_path / "models" / f"{dp.cfg.model_key()}.json", {"train_dir": "x"})  # trained by an earlier run
    after2 = shared_after(cells, tmp_path)
    assert set(after) - set(after2) == {c.key for c in cells if c.cfg.model_key() == dp.cfg.model_key()} - {dp.key}
