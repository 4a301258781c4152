"""Kept results (``sphinx_lab.ablation.kept``): a sweep's measurements saved to a results folder and
restored into another sweep folder as finished cells, so that a later sweep adds only its missing
cells. The policy's train / evaluate are injected (no simulator)."""

from __future__ import annotations

import copy
import dataclasses
import re
from pathlib import Path

import pytest
from helpers import fake_dataset, fixed_fingerprint

import ablations
from ablations import run as run_cli
from sphinx_lab import ablation as ab
from sphinx_lab import io, registry
from sphinx_lab.ablation.kept import keep, restore

ROOT = Path(__file__).resolve().parents[1]
TRAINED = []


def _fake_train(cfg):
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "ckpt.pt").write_text("weights")
    TRAINED.append(str(out))
    return {"ckpt": str(out / "ckpt.pt"), "steps": 3, "policy": "waypoint"}


def _fake_eval(ecfg):  # 2 of 2 in distribution, 1 of 2 perturbed
    ok = 1 if ecfg.perturb.active else 2
    return {"episodes": [{"success": i < ok} for i in range(ecfg.episodes)], "mean_steps_success": 40.0}


@pytest.fixture
def swept(tmp_path, monkeypatch):
    """A finished ood smoke sweep of three SPHINX columns, its report, and its kept results."""
    real = registry.get_policy("waypoint")
    monkeypatch.setitem(registry._POLICIES, "waypoint", dataclasses.replace(real, train=_fake_train, evaluate=_fake_eval))
    abl = ablations.get("ood")
    budget = dataclasses.replace(abl.budget("smoke"), select={"method": ["sphinx"], "condition": ["in_dist", "az30", "dist3"]})
    plan = ab.make_plan(abl, budget, tmp_path / "a", tmp_path / "datasets", fingerprint=fixed_fingerprint)
    ab.run_sweep(plan, workers=1, dataset_fn=fake_dataset, progress=False, log=lambda s: None)
    rep = ab.write_report(abl, plan.out)
    kept = tmp_path / "kept"
    assert keep(abl, plan.out, kept) == 3
    return abl, budget, plan, rep, kept


def _table(report_md: Path):
    return [ln for ln in report_md.read_text().splitlines() if ln.startswith("|")]


def test_keep_then_restore_gives_the_same_report_and_runs_nothing(swept, tmp_path):
    abl, budget, plan, rep, kept = swept
    got = restore(kept, abl, abl.budget("smoke"), tmp_path / "b", tmp_path / "datasets")
    assert sorted(got) == sorted(c.key for c in plan.cells if c.cfg.runnable)
    rep_b = ab.write_report(abl, tmp_path / "b")
    a = {k: (r.status, r.rates, r.episodes) for k, r in rep["results"].items()}
    b = {k: (r.status, r.rates, r.episodes) for k, r in rep_b["results"].items()}
    assert a == b and a["drawer-sphinx-az30"][1] == [0.5]
    assert _table(Path(rep_b["report"])) == _table(Path(rep["report"]))
    # tmp_path lies outside the working directory: the report counts it, it does not name it
    assert (
        "3 cell-seed(s) were measured by earlier runs and restored from kept results (3 from scratch folders"
        in Path(rep_b["report"]).read_text()
    )
    # no invocation ran in the restored folder: its report names no wall time of its own, never "0 s over 0"
    text_a, text_b = Path(rep["report"]).read_text(), Path(rep_b["report"]).read_text()
    assert "over 1 invocation(s)" in text_a and "invocation(s)" not in text_b
    assert "Wall time: none in this folder, whose finished cells were all restored from kept results" in text_b
    # a sweep into the restored folder finds every cell finished: nothing trains or evaluates again
    TRAINED.clear()
    plan_b = ab.make_plan(abl, budget, tmp_path / "b", tmp_path / "datasets", fingerprint=fixed_fingerprint)
    res = ab.run_sweep(plan_b, workers=1, dataset_fn=fake_dataset, progress=False, log=lambda s: None)
    assert res["ran"] == [] and TRAINED == []
    # restoring again leaves the finished cells alone; keeping the restored folder keeps the source
    assert restore(kept, abl, abl.budget("smoke"), tmp_path / "b", tmp_path / "datasets") == []
    keep(abl, tmp_path / "b", tmp_path / "kept2")
    recs = io.read_json(tmp_path / "kept2" / "cells.json")["cells"]
    assert all(r["restored_from"] == str(kept / "cells.json") for r in recs.values())
    # kept with a root: the folders inside it are named relative to it, the others as they are
    keep(abl, tmp_path / "b", tmp_path / "kept3", root=tmp_path)
    kept3 = io.read_json(tmp_path / "kept3" / "cells.json")
    assert kept3["source"] == "b"
    # so are the evaluation folders that episodes were copied from
    ev_path = plan.out / "cells" / "drawer-sphinx-az30" / "seed0" / "eval.json"
    io.write_json(ev_path, {**io.read_json(ev_path), "reused_episodes": {str(tmp_path / "other" / "eval"): 2}})
    keep(abl, plan.out, tmp_path / "kept5", root=tmp_path)
    rec5 = io.read_json(tmp_path / "kept5" / "cells.json")["cells"]["drawer-sphinx-az30/seed0"]
    assert rec5["reused_episodes"] == {str(Path("other") / "eval"): 2}
    assert {r["restored_from"] for r in kept3["cells"].values()} == {str(Path("kept") / "cells.json")}
    keep(abl, tmp_path / "b", tmp_path / "kept4", root=tmp_path / "b")
    assert io.read_json(tmp_path / "kept4" / "cells.json")["source"] == "."
    assert {r["restored_from"] for r in io.read_json(tmp_path / "kept4" / "cells.json")["cells"].values()} == {
        str(kept / "cells.json")
    }


def test_a_report_of_restored_cells_names_their_budget_and_machine_not_todays(swept, tmp_path, monkeypatch):
    abl, budget, plan, rep, kept = swept
    measured = io.read_json(plan.out / "sweep.json")["sessions"][-1]["machine"]
    head = io.read_json(kept / "cells.json")
    assert head["budget"] == "smoke" and head["machine"] == measured
    # the report is rebuilt on another machine: its protocol still names the one that measured the cells
    other = {**measured, "cpu": "Rebuilding CPU 9000", "cores": 64}
    monkeypatch.setattr("sphinx_lab.ablation.sweep.machine_info", lambda: other)
    restore(kept, abl, abl.budget("smoke"), tmp_path / "b", tmp_path / "datasets")
    text = Path(ab.write_report(abl, tmp_path / "b")["report"]).read_text()
    assert "Budget `smoke`" in text and "Rebuilding CPU" not in text
    assert f"Machine: {measured['cpu']}, {measured['cores']} cores" in text
    # kept before the machine was recorded: the report says so instead of guessing
    io.write_json(kept / "cells.json", {k: v for k, v in head.items() if k != "machine"})
    restore(kept, abl, abl.budget("smoke"), tmp_path / "c", tmp_path / "datasets")
    text = Path(ab.write_report(abl, tmp_path / "c")["report"]).read_text()
    assert "Machine: not recorded" in text and "Budget `smoke`" in text
    # a kept folder re-kept from a restored one keeps what measured it
    keep(abl, tmp_path / "b", tmp_path / "kept_again")
    assert io.read_json(tmp_path / "kept_again" / "cells.json")["machine"] == measured


def test_the_machine_sentence_names_every_measuring_machine_and_admits_unnamed_restores():
    from sphinx_lab.ablation.report import _machine_text
    from sphinx_lab.ablation.sweep import measured_machines

    a = {"cpu": "CPU A", "cores": 2, "gpu": "none", "os": "Linux", "python": "3.11", "torch": "2"}
    b = {**a, "cpu": "CPU B"}
    # resumed on another machine: both are named, not only the last invocation's
    sweep = {"sessions": [{"machine": a}, {"machine": b}, {"machine": a}]}
    machines, unnamed = measured_machines(sweep)
    assert sorted(m["cpu"] for m in machines) == ["CPU A", "CPU B"] and unnamed == 0
    assert _machine_text(machines, unnamed).startswith("Machines: CPU A, 2 cores") and "CPU B" in _machine_text(machines)
    # cells restored from kept results that name no machine, then new cells run here: the sentence
    # names this machine and says that the restored cells' machine is unknown
    sweep = {"sessions": [{"machine": a}], "restored": [{"from": "kept/cells.json", "machine": None}]}
    machines, unnamed = measured_machines(sweep)
    assert [m["cpu"] for m in machines] == ["CPU A"] and unnamed == 1
    text = _machine_text(machines, unnamed)
    assert text.startswith("Machine: CPU A") and "do not name their machine" in text
    assert _machine_text(*measured_machines({"restored": [{"machine": None}]})).startswith("Machine: not recorded")


def test_keep_names_no_single_machine_for_cells_that_several_measured(swept, tmp_path):
    abl, _, plan, _, _ = swept
    a = {"cpu": "CPU A", "cores": 2}
    src, dst = plan.out, tmp_path / "kept_machines"
    session = io.read_json(src / "sweep.json")["sessions"][-1]
    io.write_json(dst / "cells.json", {"machine": a, "cells": {}})  # kept earlier, on machine A
    # resumed on machine B: the kept head must not go on claiming A (nor B) for every cell
    sweep = io.read_json(src / "sweep.json")
    two = [{**session, "machine": a}, {**session, "machine": {**a, "cpu": "CPU B"}}]
    io.write_json(src / "sweep.json", {**sweep, "sessions": two})
    keep(abl, src, dst)
    assert "machine" not in io.read_json(dst / "cells.json")
    # one machine beside restored cells that name none: not claimed either
    io.write_json(src / "sweep.json", {**sweep, "sessions": [{**session, "machine": a}], "restored": [{"machine": None}]})
    keep(abl, src, dst)
    assert "machine" not in io.read_json(dst / "cells.json")
    # one machine and nothing else: that one
    io.write_json(src / "sweep.json", {**sweep, "sessions": [{**session, "machine": a}]})
    keep(abl, src, dst)
    assert io.read_json(dst / "cells.json")["machine"] == a
    with pytest.raises(ab.AblationError, match="has no cell results"):  # nothing to keep: nothing written
        keep(abl, tmp_path / "empty", tmp_path / "kept_empty")
    assert not (tmp_path / "kept_empty").exists()


def test_path_inside_names_a_folder_from_its_root_or_not_at_all(tmp_path):
    assert io.path_inside(tmp_path / "a" / "b", tmp_path) == Path("a/b")
    assert io.path_inside("a/../c", tmp_path) == Path("c")  # relative: read from the root
    assert io.path_inside(tmp_path / ".." / "x", tmp_path) is None
    assert io.path_inside("../x", tmp_path) is None


def test_a_record_that_no_longer_matches_its_cell_is_refused(swept, tmp_path):
    abl, _, _, _, kept = swept
    f = kept / "cells.json"
    good = io.read_json(f)
    # a kept config that differs from today's cell names the field
    bad = io.read_json(f)
    bad["cells"]["drawer-sphinx-az30/seed0"]["cell"]["eval"]["perturb"]["camera_azimuth_deg"] = 45.0
    io.write_json(f, bad)
    with pytest.raises(ab.AblationError, match="eval.perturb.camera_azimuth_deg"):
        restore(kept, abl, abl.budget("smoke"), tmp_path / "b", tmp_path / "datasets")
    assert not (tmp_path / "b" / "cells").exists()  # nothing written, not even the matching cells
    # an old record without its config is checked on its perturbation, speed, backend and policy
    old = io.read_json(f)
    for r in old["cells"].values():
        r.pop("cell")
    old["cells"]["drawer-sphinx-az30/seed0"] = dict(good["cells"]["drawer-sphinx-az30/seed0"], perturb="azimuth +45°")
    old["cells"]["drawer-sphinx-az30/seed0"].pop("cell")
    io.write_json(f, old)
    with pytest.raises(ab.AblationError, match="its perturb was 'azimuth \\+45°'"):
        restore(kept, abl, abl.budget("smoke"), tmp_path / "b", tmp_path / "datasets")
    old["cells"]["drawer-sphinx-az30/seed0"]["perturb"] = "azimuth +30°"
    io.write_json(f, old)
    assert len(restore(kept, abl, abl.budget("smoke"), tmp_path / "b", tmp_path / "datasets")) == 3


def test_unknown_cells_and_missing_files_are_one_line_errors(swept, tmp_path, capsys):
    abl, _, _, _, kept = swept
    f = kept / "cells.json"
    d = io.read_json(f)
    d["cells"]["drawer-sphinx-az45/seed0"] = d["cells"]["drawer-sphinx-az30/seed0"]
    io.write_json(f, d)
    argv = ["ood", "--restore-from", str(kept), "--report-only", "--out", str(tmp_path / "b")]
    assert run_cli.main(argv + ["--datasets", str(tmp_path / "datasets")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "drawer-sphinx-az45/seed0 is not in ablation 'ood'" in err
    assert run_cli.main(["ood", "--restore-from", str(tmp_path / "nothing"), "--report-only"]) == 2
    assert "has no cells.json" in capsys.readouterr().err


def test_a_kept_reports_rebuild_command_works_in_a_clone_from_the_kept_cells(swept, tmp_path, monkeypatch, capsys):
    """The sweep folder holds models and is not committed; the kept report's command restores the kept
    cells into a scratch folder instead, and rebuilds the same table."""
    abl, _, plan, rep, kept = swept
    (line,) = [ln for ln in (kept / "report.md").read_text().splitlines() if "Rebuild this report" in ln]
    cmd = re.search(r"`python -m ablations\.run ([^`]+)`", line).group(1).split()
    assert str(plan.out) not in line and cmd[cmd.index("--restore-from") + 1] == str(kept)

    # the kept report is the sweep's own, rendered from the same cells, but for that one sentence
    def others(path):
        return [ln for ln in Path(path).read_text().splitlines() if "Rebuild this report" not in ln]

    assert others(kept / "report.md") == others(rep["report"])
    assert sorted(p.name for p in kept.glob("*.png")) == sorted(p.name for p in plan.out.glob("*.png"))
    monkeypatch.chdir(tmp_path)
    assert run_cli.main(cmd) == 0
    assert _table(tmp_path / "runs" / "kept" / "ood_smoke" / "report.md") == _table(Path(rep["report"]))
    assert f"--out {plan.out}" in Path(rep["report"]).read_text()  # the sweep's own report names its folder


def test_restore_by_config_places_records_by_what_they_measure_not_their_names(swept, tmp_path):
    abl, _, plan, _, kept = swept
    f = kept / "cells.json"
    d = io.read_json(f)
    renamed = {f"elsewhere-{k.replace('/', '-')}/seed0": r for k, r in d["cells"].items()}
    stale = copy.deepcopy(d["cells"]["drawer-sphinx-az30/seed0"])  # a camera no cell of today's grid has
    stale["cell"]["eval"]["perturb"]["camera_azimuth_deg"] = 45.0
    io.write_json(f, {**d, "cells": {**renamed, "other-az45/seed0": stale}})
    with pytest.raises(ab.AblationError, match="--restore-by config"):
        restore(kept, abl, abl.budget("smoke"), tmp_path / "b", tmp_path / "datasets")
    got = restore(kept, abl, abl.budget("smoke"), tmp_path / "b", tmp_path / "datasets", by="config")
    assert sorted(got) == sorted(c.key for c in plan.cells if c.cfg.runnable)  # the stale record is left out
    for key in got:  # each record landed in the cell it measured under its own name
        ev = io.read_json(tmp_path / "b" / "cells" / key / "eval.json")
        assert ev["restored_cell"] == f"elsewhere-{key.replace('/', '-')}/seed0"
        assert ev["successes"] == d["cells"][key]["successes"]
    text = Path(ab.write_report(abl, tmp_path / "b")["report"]).read_text()
    assert "3 of them kept under another ablation's name for the same cell config" in text
    assert _table(Path(ab.write_report(abl, tmp_path / "b")["report"])) == _table(kept / "report.md")
    io.write_json(f, {**d, "cells": {"other-az45/seed0": stale}})
    with pytest.raises(ab.AblationError, match="none of its 1 record"):
        restore(kept, abl, abl.budget("smoke"), tmp_path / "c", tmp_path / "datasets", by="config")
    assert not (tmp_path / "c" / "cells").exists()


def test_temporal_augs_kept_sphinx_cells_are_alpha_sweeps_alpha_0_and_02_cells(tmp_path):
    """The repository's kept temporal_aug teach run measured SPHINX at alpha 0 and 0.2 with the
    very configs alpha_sweep's teach cells have: restored by config, they fill those 8 cell-seeds
    with the kept counts, and the Vanilla cells (no alpha_sweep cell) are left out."""
    kept = ROOT / "benchmarks" / "results" / "temporal_aug_teach"
    recs = io.read_json(kept / "cells.json")["cells"]
    abl = ablations.get("alpha_sweep")
    got = restore(kept, abl, abl.budget("teach"), tmp_path / "out", tmp_path / "datasets", by="config")
    names = {"no_ta": "alpha0", "ta": "alpha0.2"}
    want = {}  # alpha_sweep's name of each kept SPHINX cell
    for k in recs:
        (task, method, ta), seed = k.split("/")[0].split("-"), k.split("/")[1]
        if method == "sphinx":
            want[f"{task}-sphinx-{names[ta]}/{seed}"] = k
    assert sorted(got) == sorted(want) and len(got) == 8
    for key, src in want.items():
        assert io.read_json(tmp_path / "out" / "cells" / key / "eval.json")["successes"] == recs[src]["successes"]


KEPT_TEACH = [
    (n, "teach") for n in ("alpha_sweep", "hybrid", "loss_weight", "ood", "speed", "temporal_aug", "transfer", "waypoint")
]
# kept before train.optim.min_steps existed, steps-defined: it restores only through _inert_floor
KEPT_TEACH.append(("temporal_aug", "teach_steps"))


@pytest.mark.parametrize("name,budget", KEPT_TEACH)
def test_the_repositorys_kept_teach_results_restore_to_their_own_tables(name, budget, tmp_path):
    """benchmarks/results/<name>_<budget> was written by a real run; restored into an empty
    folder, today's report code rebuilds the very table that run wrote."""
    kept = ROOT / "benchmarks" / "results" / f"{name}_{budget}"
    abl = ablations.get(name)
    got = restore(kept, abl, abl.budget(budget), tmp_path / "out", tmp_path / "datasets")
    assert len(got) == len(io.read_json(kept / "cells.json")["cells"]) > 0
    rep = ab.write_report(abl, tmp_path / "out")
    assert _table(Path(rep["report"])) == _table(kept / "report.md")
    # every teach cell ran the paper's demo count, so no task label adds "[here N demos]" (a cell that
    # is not run, e.g. ood's Can at the drawer's unseen height, has no count of its own)
    assert "[here" not in Path(rep["report"]).read_text()


def test_the_protocol_names_kept_sources_inside_the_repository_and_counts_the_others(tmp_path, monkeypatch):
    from sphinx_lab.ablation.report import _kept_text

    (tmp_path / "benchmarks").mkdir()
    inside = str(tmp_path / "benchmarks" / "cells.json")  # absolute, but under the root
    srcs = [None, "benchmarks/r/cells.json", inside, "/elsewhere/a/cells.json", "/elsewhere/b/cells.json", "../x/cells.json"]
    monkeypatch.chdir("/")  # the root, not the process's working directory, decides
    got = _kept_text(srcs, root=tmp_path)
    assert got.startswith(" 5 cell-seed(s) were measured by earlier runs")
    assert "1 from `benchmarks/cells.json`; 1 from `benchmarks/r/cells.json`; 3 from scratch folders" in got
    assert "/elsewhere" not in got and "../x" not in got
    assert "5 from scratch folders" in _kept_text(srcs)  # no root: nothing is named
    assert _kept_text([None, None], root=tmp_path) == ""


def test_a_step_floor_added_since_a_record_was_kept_refuses_only_the_runs_it_would_lengthen():
    """A record kept before ``train.optim.min_steps`` existed still describes today's cell when its
    run was at least the floor's length (``max(epochs x steps per epoch, floor)`` is unchanged); a
    shorter one, e.g. alpha = 0 Can's 140 steps under a floor of 500, no longer does."""
    from sphinx_lab.ablation.kept import _as_json, _disagreement

    then = ab.CellConfig()
    then.train.optim.steps, then.train.optim.epochs = None, 140
    rec = {"cell": _as_json(then)}
    rec["cell"]["train"]["optim"].pop("min_steps")  # as a record written before the field existed
    now = ab.CellConfig()
    now.train.optim.steps, now.train.optim.epochs, now.train.optim.min_steps = None, 140, 500
    default = _as_json(ab.CellConfig())
    assert _disagreement({**rec, "train": {"steps": 1120}}, now, default) == ""
    assert _disagreement({**rec, "train": {"steps": {"waypoint": 700, "dense": 3000}}}, now, default) == ""
    assert "train.optim.min_steps" in _disagreement({**rec, "train": {"steps": 140}}, now, default)
    assert "train.optim.min_steps" in _disagreement(rec, now, default)  # length unknown: not assumed
    now.train.optim.min_steps = None
    assert _disagreement({**rec, "train": {"steps": 140}}, now, default) == ""


def test_the_kept_run_from_before_the_alpha0_floor_is_refused_where_the_floor_lengthens_it(tmp_path):
    """``temporal_aug_teach_140epochs`` trained its alpha = 0 Can cells 140 steps; today's ``no_ta``
    cells have a 1000-step floor, so those records no longer describe them and nothing restores."""
    abl = ablations.get("temporal_aug")
    kept = ROOT / "benchmarks" / "results" / "temporal_aug_teach_140epochs"
    with pytest.raises(ab.AblationError, match=r"no_ta/seed0 no longer measures .*train\.optim\.min_steps"):
        restore(kept, abl, abl.budget("teach"), tmp_path / "out", tmp_path / "datasets")
    assert not (tmp_path / "out" / "cells").exists()


def test_every_kept_reports_ordering_checks_are_todays(tmp_path):
    """The kept reports' "paper's orderings" sections are what today's checks compute from their
    results.csv (scripts/refresh_report_checks.py rewrites them), so no kept report still says
    "holds" for a check with a cell missing; and the script changes a stale section back."""
    import shutil
    import sys

    sys.path.insert(0, str(ROOT / "scripts"))
    import refresh_report_checks as rr

    kept = sorted(p.parent for p in (ROOT / "benchmarks" / "results").glob("*/report.md") if rr.HEAD in p.read_text())
    assert len(kept) >= 10
    stale = [str(f) for f in kept if rr.refresh(f, write=False)]
    assert not stale, f"run scripts/refresh_report_checks.py: {stale}"
    for f in kept:  # a check with a cell that the budget runs missing is never "holds"
        section = rr.checks_section(f)
        assert not [ln for ln in section if "(not run: " in ln and not ln.split("**")[1].startswith("incomplete")], f
    # a stale copy (the old wording: the verdict first, the missing cells after it) is found and
    # rewritten to today's, the rest of the file unchanged
    src = next(f for f in kept if "**incomplete (not run: " in (f / "report.md").read_text())
    copy_dir = tmp_path / src.name
    shutil.copytree(src, copy_dir)
    text = (copy_dir / "report.md").read_text()
    old = re.sub(r"\*\*incomplete (\(not run: [^)]*\)); (.+?) on the pairs that ran:", r"**\2 \1:", text)
    assert old != text and "**incomplete" not in old.split(rr.HEAD)[1].split("\n## ")[0]
    (copy_dir / "report.md").write_text(old)
    assert rr.main(rr.RefreshConfig(folders=[str(copy_dir)], check=True)) == 1
    assert rr.refresh(copy_dir) and (copy_dir / "report.md").read_text() == text
    assert rr.main(rr.RefreshConfig(folders=[str(tmp_path)])) == 2  # not a results folder: exit 2
