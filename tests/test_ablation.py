"""Unit tests of the ablation runner's mechanics (sphinx_lab.ablation, ablations/*).

The dataset and cell steps are injected as small real functions (no simulator), so these run in
seconds; the real end-to-end smoke sweep is in ``test_ablation_smoke.py``."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import statistics
from pathlib import Path

import numpy as np
import pytest
from helpers import failing_cell, fake_cell, fake_dataset, fixed_fingerprint, plan_sweep

import ablations
from ablations import run as run_cli
from sphinx_lab import ablation as ab
from sphinx_lab import io
from sphinx_lab.errors import LockError

# ---- grid, modifiers, key lock -----------------------------------------------------------------


def test_grid_expansion_names_and_budget():
    abl = ablations.get("temporal_aug")
    cells = ab.expand(abl, abl.budget("smoke"))
    assert [c.name for c in cells] == [f"can-{m}-{t}" for m in ("vanilla", "vanilla_auxsp", "sphinx") for t in ("no_ta", "ta")]
    assert all(c.cfg.demos == 3 and c.cfg.paper_demos == 20 and c.cfg.preset == "smoke" for c in cells)
    assert {c.cfg.alpha for c in cells} == {0.0, 0.2}
    teach = ab.expand(abl, abl.budget("teach"), tasks=["can", "square"], seeds=3)
    assert len(teach) == 2 * 3 * 2 * 3
    assert {c.key for c in teach} >= {"square-sphinx-ta/seed2", "can-vanilla-no_ta/seed0"}
    sq = [c for c in teach if c.cfg.task == "square"]
    assert {c.cfg.paper_demos for c in sq} == {50}
    with pytest.raises(ab.AblationError, match="no task"):
        ab.expand(abl, abl.budget("smoke"), tasks=["cann"])
    with pytest.raises(ab.AblationError, match="seeds"):
        ab.expand(abl, abl.budget("smoke"), seeds=0)


def test_alpha_and_waypoint_grids():
    a = ablations.get("alpha_sweep")
    cells = ab.expand(a, a.budget("teach"), seeds=1)
    assert sorted({c.cfg.alpha for c in cells}) == [0.0, 0.1, 0.2, 0.5, 1.0]
    assert "square-sphinx-alpha0.2" in {c.name for c in cells}
    w = ablations.get("waypoint")
    cells = ab.expand(w, w.budget("teach"), seeds=1)
    assert len(cells) == 5 * 3
    assert all(c.cfg.runnable for c in cells)  # the DP and DP3 columns run (docs/baselines.md)
    assert {c.cfg.policy for c in cells} == {"dp", "dp3", "waypoint"}
    assert all(c.cfg.alpha == 0.2 for c in cells)


def test_typos_in_modifiers_fail_at_definition():
    with pytest.raises(ab.ConfigKeyError, match="did you mean 'alpha'"):
        ab.setter("x", {"train.data.alpah": 0.2})
    with pytest.raises(ab.ConfigKeyError, match="no field 'mehtod'"):
        ab.setter("x", {"train.policy.mehtod": "sphinx"})
    with pytest.raises(ab.ConfigKeyError, match="'task' of CellConfig is not a nested config"):
        ab.setter("x", {"task.name": "can"})
    with pytest.raises(ab.ConfigKeyError, match="budget 'b'.*did you mean 'max_decisions'"):
        ab.Budget("b", preset="smoke", seeds=1, eval_episodes=1, overrides={"eval.max_decision": 3})

    @ab.modifier
    def typo(c):
        c.eval.episode = 5  # a plain attribute assignment: caught when the ablation probes its modifiers

    with pytest.raises(ab.ConfigKeyError, match="modifier 'typo'.*'eval.episode'.*did you mean 'episodes'"):
        ab.Ablation(
            "t", "t", axes=[ab.Axis("task", [ablations.CAN]), ab.Axis("bad", [typo])], table=ab.Table(rows=["bad"], cols=["task"])
        )


def test_modifier_function_name_becomes_cell_name():
    @ab.modifier(label="Big batch")
    def big_batch(c):
        c.train.optim.batch_size = 128

    abl = ab.Ablation(
        "t", "t", axes=[ab.Axis("task", [ablations.CAN]), ab.Axis("bs", [big_batch])], table=ab.Table(rows=["bs"], cols=["task"])
    )
    (cell,) = ab.expand(abl, ab.DEFAULT_BUDGETS["smoke"])
    assert cell.name == "can-big_batch" and cell.cfg.train.optim.batch_size == 128
    # the budget's preset is the start, the modifier wins, and the grid knobs reach the real configs
    assert cell.cfg.train.policy.n_layer == 1 and cell.cfg.preset == "smoke"
    assert (cell.cfg.gen.task, cell.cfg.gen.episodes, cell.cfg.eval.task, cell.cfg.eval.episodes) == ("can", 3, "can", 2)
    assert cell.cfg.eval.seed_offset == cell.cfg.eval_seed and cell.cfg.train.seed == 0


def test_cell_config_round_trips_through_json():
    abl = ablations.get("temporal_aug")
    for c in ab.expand(abl, abl.budget("teach"), tasks=["square"], seeds=2):
        back = ab.CellConfig.from_dict(json.loads(io.dumps(c.cfg.to_dict())))
        assert back == c.cfg and type(back.train.optim).__name__ == "OptimConfig"
    assert c.cfg.eval.max_decisions == 15 and c.cfg.eval.seed_offset == 100_000 + 1000 * c.seed


def test_ablation_definition_errors():
    with pytest.raises(ab.AblationError, match="no modifier 'sphnx'"):
        ab.Ablation(
            "t",
            "t",
            axes=[ab.Axis("task", [ablations.CAN]), ab.Axis("m", [ablations.SPHINX])],
            table=ab.Table(rows=["m"], cols=["task"]),
            paper={("can", "sphnx"): 1.0},
        )
    with pytest.raises(ab.AblationError, match="every axis"):
        ab.Ablation(
            "t",
            "t",
            axes=[ab.Axis("task", [ablations.CAN]), ab.Axis("m", [ablations.SPHINX])],
            table=ab.Table(rows=[], cols=["task"]),
        )
    with pytest.raises(ab.AblationError, match="duplicate"):
        ab.Axis("m", [ablations.SPHINX, ablations.SPHINX])
    with pytest.raises(ab.AblationError, match="unknown budget"):
        ablations.get("temporal_aug").budget("huge")


def test_registry_unknown_name_and_list(capsys):
    folder = os.path.dirname(ablations.__file__)  # every ablation file is registered, and only those
    files = sorted(f[:-3] for f in os.listdir(folder) if f.endswith(".py") and f not in ("__init__.py", "run.py"))
    assert ablations.names() == files and {"temporal_aug", "alpha_sweep", "waypoint"} <= set(files)
    with pytest.raises(ablations.UnknownAblationError) as e:
        ablations.get("temporal")
    assert all(n in str(e.value) for n in ablations.names())
    assert run_cli.main(["--list"]) == 0
    out = capsys.readouterr().out
    assert all(n in out for n in ablations.names()) and "Temporal augmentation" in out
    assert run_cli.main(["nope"]) == 2
    err = capsys.readouterr().err
    assert "unknown ablation 'nope'" in err and "temporal_aug" in err


# ---- datasets shared by content key ------------------------------------------------------------


def test_datasets_shared_by_content_key(tmp_path):
    plan = plan_sweep(tmp_path, budget="teach", tasks=["can", "square"], seeds=2)
    assert len(plan.datasets) == 2  # one per task, shared by methods, alphas and seeds
    can = [plan.cell_dataset[c.key] for c in plan.cells if c.cfg.task == "can"]
    assert len(set(can)) == 1 and Path(can[0]).name.startswith("can_20demos_pybullet_")
    # a different content gives a different file; the same content the same file
    r = dict(plan.datasets[can[0]])
    assert ab.dataset_path(tmp_path, r, "fp") == ab.dataset_path(tmp_path, dict(r), "fp")
    assert ab.dataset_path(tmp_path, {**r, "demos": 21}, "fp") != ab.dataset_path(tmp_path, r, "fp")
    assert ab.dataset_path(tmp_path, r, "other task code") != ab.dataset_path(tmp_path, r, "fp")
    # two ablations that need the same data share the file
    a2 = ablations.get("alpha_sweep")
    plan2 = ab.make_plan(a2, a2.budget("teach"), tmp_path / "o2", tmp_path / "datasets", fingerprint=fixed_fingerprint)
    assert set(plan2.datasets) == set(plan.datasets)


# ---- sweep: skip finished, parallel, failures, cost --------------------------------------------


def _runs(out):
    return {
        str(p.parent.relative_to(out / "cells")): len(p.read_text().splitlines()) for p in (out / "cells").glob("*/*/runs.txt")
    }


def test_sweep_runs_each_cell_once_and_skips_finished(tmp_path):
    plan = plan_sweep(tmp_path)
    res = ab.run_sweep(plan, workers=1, cell_fn=fake_cell, dataset_fn=fake_dataset, progress=False, log=lambda s: None)
    assert len(res["ran"]) == 6 and not res["failed"]
    assert (tmp_path / "datasets" / "calls.txt").read_text().split() == [Path(p).name for p in plan.datasets]
    for c in plan.cells:
        d = c.dir(plan.out)
        assert (d / "done").exists() and (d / "config.json").exists() and (d / "eval.json").exists()
        assert io.read_json(d / "config.json")["cell"]["train"]["policy"]["method"] == c.cfg.method
    mt = {c.key: (c.dir(plan.out) / "done").stat().st_mtime_ns for c in plan.cells}
    plan = plan_sweep(tmp_path)  # a new invocation
    assert "6 done, 0 to run" in ab.describe_plan(plan, 1)
    res = ab.run_sweep(plan, workers=1, cell_fn=fake_cell, dataset_fn=fake_dataset, progress=False, log=lambda s: None)
    assert res["ran"] == [] and res["skipped"] == 6
    assert set(_runs(plan.out).values()) == {1}
    assert mt == {c.key: (c.dir(plan.out) / "done").stat().st_mtime_ns for c in plan.cells}
    assert len((tmp_path / "datasets" / "calls.txt").read_text().split()) == 1
    assert len(io.read_json(plan.out / "sweep.json")["sessions"]) == 2


def test_parallel_executor(tmp_path):
    plan = plan_sweep(tmp_path, budget="teach", tasks=["can", "square"], seeds=1)
    res = ab.run_sweep(plan, workers=2, cell_fn=fake_cell, dataset_fn=fake_dataset, progress=False, log=lambda s: None)
    assert len(res["ran"]) == 12 and not res["failed"]
    assert sorted((tmp_path / "datasets" / "calls.txt").read_text().split()) == sorted(Path(p).name for p in plan.datasets)
    assert set(_runs(plan.out).values()) == {1} and len(_runs(plan.out)) == 12
    e = io.read_json(plan.out / "cells" / "square-sphinx-ta" / "seed0" / "eval.json")
    n = plan.budget.eval_episodes
    assert e["num_episodes"] == n and e["successes"] == round(0.9 * n)


def test_threads_per_cell_overrides_the_share_of_the_cores(tmp_path, capsys):
    """`--threads` sets torch's threads in every cell's process, in a spawned pool and in this process."""
    import torch

    from sphinx_lab.ablation.executors import PoolExecutor

    def threads_seen(out):
        return {line.split()[1] for p in (out / "cells").glob("*/*/runs.txt") for line in p.read_text().splitlines()}

    plan = plan_sweep(tmp_path / "pool", budget="teach", tasks=["can"], seeds=1)
    ex = PoolExecutor(2, threads_per_cell=3)  # 3 is no machine's share: cores // 2 workers
    ab.run_sweep(plan, workers=2, cell_fn=fake_cell, dataset_fn=fake_dataset, executor=ex, progress=False, log=lambda s: None)
    assert threads_seen(plan.out) == {"3"}
    assert io.read_json(plan.out / "sweep.json")["sessions"][-1]["executor"]["threads_per_cell"] == 3
    before = torch.get_num_threads()
    try:
        plan = plan_sweep(tmp_path / "inproc")
        ab.run_sweep(
            plan,
            workers=1,
            cell_fn=fake_cell,
            dataset_fn=fake_dataset,
            executor=PoolExecutor(1, threads_per_cell=3),
            progress=False,
            log=lambda s: None,
        )
        assert threads_seen(plan.out) == {"3"}
    finally:
        torch.set_num_threads(before)
    args = ["temporal_aug", "--out", str(tmp_path / "o"), "--datasets", str(tmp_path / "d"), "--dry-run"]
    assert run_cli.main([*args, "--threads", "0"]) == 2
    assert "--threads must be >= 1 (got 0)" in capsys.readouterr().err
    assert run_cli.main([*args, "--executor", "ray", "--threads", "1"]) == 2
    assert "--cpus-per-cell sets the threads" in capsys.readouterr().err


def test_failed_cell_is_reported_and_retried(tmp_path):
    plan = plan_sweep(tmp_path)
    lines = []
    res = ab.run_sweep(plan, workers=1, cell_fn=failing_cell, dataset_fn=fake_dataset, progress=False, log=lines.append)
    assert list(res["failed"]) == ["can-vanilla-no_ta/seed0"] and len(res["ran"]) == 5
    # without the progress bar (a log file) every cell gets a line: its count, successes and costs
    cells = [ln for ln in lines if " cells: " in ln or "FAILED" in ln]
    assert len(cells) == 6 and cells[0].endswith("FAILED: RuntimeError: boom on purpose")
    n = plan.budget.eval_episodes
    k = io.read_json(plan.out / "cells" / "can-sphinx-ta" / "seed0" / "eval.json")["successes"]
    assert any(ln.startswith("[ablation] 6/6 cells: can-sphinx-ta/seed0 ") and f" {k}/{n} (train 1 s" in ln for ln in cells)
    d = plan.out / "cells" / "can-vanilla-no_ta" / "seed0"
    assert "boom on purpose" in (d / "error.txt").read_text() and not (d / "done").exists()
    rep = ab.write_report(plan.ablation, plan.out)
    assert rep["results"]["can-vanilla-no_ta"].status == "failed"
    again = plan_sweep(tmp_path)
    res = ab.run_sweep(again, workers=1, cell_fn=fake_cell, dataset_fn=fake_dataset, progress=False, log=lambda s: None)
    assert res["ran"] == ["can-vanilla-no_ta/seed0"]
    assert io.read_json(d / "eval.json")["timing"]["attempts"] == 2
    assert not (d / "error.txt").exists()  # the retry's success clears the earlier failure


def test_second_sweep_on_same_folder_is_refused(tmp_path):
    plan = plan_sweep(tmp_path)
    with io.file_lock(plan.out / ".sweep.lock", "x"):
        with pytest.raises(LockError, match=f"in use by pid {os.getpid()}"):
            ab.run_sweep(plan, workers=1, cell_fn=fake_cell, dataset_fn=fake_dataset, progress=False, log=lambda s: None)


# ---- report from saved results -----------------------------------------------------------------


def _save_cell(out, name, seed, cfg, successes, n):
    d = out / "cells" / name / f"seed{seed}"
    io.write_json(d / "config.json", {"cell": cfg.to_dict(), "dataset": "x.h5"})
    io.write_json(
        d / "eval.json",
        ab.normalise_eval({"episodes": [{"success": i < successes} for i in range(n)]}, train_s=10.0, eval_s=20.0),
    )
    io.write_json(d / "done", {})


def _table_rows(md):
    return [[c.strip() for c in line.strip().strip("|").split("|")] for line in md.splitlines() if line.startswith("| ")]


def test_report_from_saved_results(tmp_path, capsys):
    abl = ablations.get("temporal_aug")
    out = tmp_path / "out"
    cells = {c.name: c for c in ab.expand(abl, abl.budget("teach"), tasks=["can", "square"], seeds=1)}
    rates = {}
    for i, (name, c) in enumerate(sorted(cells.items())):
        if name == "square-vanilla-no_ta":
            continue  # a cell that never ran
        ks = [(3 * i + 7 * s) % 26 for s in range(2)]
        for s, k in enumerate(ks):
            cfg = c.cfg.copy()
            cfg.seed = s
            _save_cell(out, name, s, cfg, k, 25)
        rates[name] = [100 * k / 25 for k in ks]
    rep = ab.write_report(abl, out)
    md = (out / "report.md").read_text()
    rows = _table_rows(md)
    header = rows[0]
    assert header[1].startswith("Can (20 demos)") and header[1].endswith("Vanilla") and header[6].endswith("SPHINX")
    assert rows[1][0] == "w/o Temp. Aug." and rows[2][0] == "w/ Temp. Aug."
    col = {
        (t, m): 1 + 3 * ("can", "square").index(t) + ("vanilla", "vanilla_auxsp", "sphinx").index(m)
        for t in ("can", "square")
        for m in ("vanilla", "vanilla_auxsp", "sphinx")
    }
    for name, r in rates.items():
        t, m, ta = name.split("-")
        cell = rows[1 + ("no_ta", "ta").index(ta)][col[(t, m)]]
        expected = f"{statistics.mean(r):.1f} ± {statistics.stdev(r):.1f} (paper {abl.paper[(t, m, ta)]:g})"
        assert cell == expected, (name, cell, expected)
    assert rows[1][col[("square", "vanilla")]] == "— (paper 8)"
    assert "**Protocol.**" in md and "Seeds: 2" in md and "50 per cell" in md
    assert "Machine: not recorded" in md  # no invocation wrote a sweep.json here: no machine is guessed
    # results.csv: one row per finished cell x seed, values equal to the saved evals
    with open(out / "results.csv") as f:
        table = list(csv.DictReader(f))
    assert len(table) == 2 * len(rates)
    for row in table:
        assert float(row["success_rate"]) * 100 == pytest.approx(rates[row["cell"]][int(row["seed"])], abs=1e-3)
    for p in rep["plots"]:
        assert Path(p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "bars.png").exists()
    # the orderings section is computed from the same numbers
    sq_ta = statistics.mean(rates["square-sphinx-ta"]) >= statistics.mean(rates["square-vanilla_auxsp-ta"])
    assert ("square-sphinx-ta" in md) and (("≥ square-vanilla_auxsp-ta" in md) == sq_ta)
    # --report-only rebuilds the same report offline
    (out / "report.md").unlink()
    (out / "results.csv").unlink()
    assert run_cli.main(["temporal_aug", "--report-only", "--out", str(out)]) == 0
    assert (out / "report.md").read_text() == md and (out / "results.csv").exists()
    assert "Waypoint Policy Ablations" in capsys.readouterr().out


def test_report_only_without_results_is_a_clear_error(tmp_path, capsys):
    assert run_cli.main(["temporal_aug", "--report-only", "--out", str(tmp_path / "empty")]) == 2
    assert "has no cell results" in capsys.readouterr().err
    assert not (tmp_path / "empty").exists()  # the refused report leaves no folder behind


def test_report_shows_not_run_never_a_number(tmp_path):
    """A column that cannot run shows "not run" beside the paper's number, never a number."""
    soon = ab.setter("soon", {"runnable": False, "not_run_reason": "not built yet"}, label="Future method")
    abl = ab.Ablation(
        name="notrun",
        description="a runnable and a not-runnable column",
        axes=[ab.Axis("method", [ablations.SPHINX, soon]), ab.Axis("task", [ablations.CAN, ablations.SQUARE])],
        table=ab.Table(rows=["method"], cols=["task"]),
        paper={("soon", "can"): 67.5, ("sphinx", "can"): 93.5, ("sphinx", "square"): 86.5},
    )
    out = tmp_path / "out"
    for c in ab.expand(abl, abl.budget("smoke"), tasks=["can"], seeds=1):
        if c.cfg.runnable:
            _save_cell(out, c.name, 0, c.cfg, 1, 2)
    ab.write_report(abl, out)
    rows = {r[0]: r[1:] for r in _table_rows((out / "report.md").read_text())}
    assert rows["Future method"] == ["not run (paper 67.5)", "not run (paper n/a)"]
    # one seed: the Wilson 95 % interval of 1/2 successes is [9.5 %, 90.5 %]
    assert rows["SPHINX"][0] == "50.0 [9–91] (paper 93.5)" and rows["SPHINX"][1] == "— (paper 86.5)"


def test_alpha_curve_plot(tmp_path, monkeypatch):
    import matplotlib.axes

    abl = ablations.get("alpha_sweep")
    out = tmp_path / "out"
    for c in ab.expand(abl, abl.budget("smoke"), seeds=1):
        _save_cell(out, c.name, 0, c.cfg, int(2 * min(1.0, c.cfg.alpha + 0.3)), 2)
    drawn = []
    real = matplotlib.axes.Axes.errorbar
    monkeypatch.setattr(matplotlib.axes.Axes, "errorbar", lambda ax, x, y, **kw: drawn.append((x, y, kw)) or real(ax, x, y, **kw))
    rep = ab.write_report(abl, out)
    assert any(p.endswith("alpha_curve.png") for p in rep["plots"])
    # one seed of 2 episodes per point: no spread over seeds, so each point's bar is its Wilson 95 %
    # interval, derived by hand: 0/2 -> [0, 65.8], 1/2 -> [9.5, 90.5], 2/2 -> [34.2, 100] (% below, above the mean)
    hand = {0.0: (0.0, 65.76), 50.0: (40.55, 40.55), 100.0: (65.76, 0.0)}
    (xs, ys, kw), *more = drawn
    assert not more and len(xs) == 5
    for y, (below, above) in zip(ys, np.asarray(kw["yerr"]).T):
        assert (below, above) == pytest.approx(hand[y], abs=0.01)
    assert Path(out / "alpha_curve.png").read_bytes()[:4] == b"\x89PNG"
    md = (out / "report.md").read_text()
    assert "(paper n/a)" in md and "(paper 77.5)" in md


def test_csv_columns_are_unique_and_read_back(tmp_path):
    abl = ablations.get("temporal_aug")
    out = tmp_path / "out"
    for c in ab.expand(abl, abl.budget("smoke"), seeds=1):
        _save_cell(out, c.name, 0, c.cfg, 1, 2)
    ab.write_report(abl, out)
    for name in ("results.csv", "summary.csv"):
        with open(out / name) as f:
            header = next(csv.reader(f))
        assert len(header) == len(set(header)), header
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert {(r["axis_task"], r["task"]) for r in rows} == {("can", "can")}
    assert {r["axis_method"] for r in rows} == {"vanilla", "vanilla_auxsp", "sphinx"}
    assert {r["method"] for r in rows} == {"vanilla", "vanilla_auxsp", "sphinx"}


def test_a_killed_invocation_still_counts_in_the_protocol(tmp_path):
    plan = plan_sweep(tmp_path)
    ab.run_sweep(plan, workers=1, cell_fn=fake_cell, dataset_fn=fake_dataset, progress=False, log=lambda s: None)
    sweep = io.read_json(plan.out / "sweep.json")
    assert [s["status"] for s in sweep["sessions"]] == ["finished"]
    # a second invocation that was SIGKILLed mid-run: its record says "running" and is never finished
    sweep["sessions"].append({**sweep["sessions"][0], "status": "running", "wall_s": 30.0})
    io.write_json(plan.out / "sweep.json", sweep)
    ab.run_sweep(plan_sweep(tmp_path), workers=1, cell_fn=fake_cell, dataset_fn=fake_dataset, progress=False, log=lambda s: None)
    md = ab.write_report(plan.ablation, plan.out) and (plan.out / "report.md").read_text()
    assert "over 3 invocation(s) (1 interrupted" in md
    # the third found every cell finished: counted, and said apart (the first ran them all)
    assert "(1 of them found every cell finished and ran none)" in md


def test_a_report_written_while_a_sweep_runs_says_still_running_not_interrupted(tmp_path):
    """A session marked running is a killed one unless its sweep still holds the folder's lock."""
    plan = plan_sweep(tmp_path)
    ab.run_sweep(plan, workers=1, cell_fn=fake_cell, dataset_fn=fake_dataset, progress=False, log=lambda s: None)
    sweep = io.read_json(plan.out / "sweep.json")
    sweep["sessions"] += [{**sweep["sessions"][0], "status": "running"}] * 2  # one killed, then the live one
    io.write_json(plan.out / "sweep.json", sweep)
    text = lambda: ab.protocol_text(plan.ablation, plan.out, ab.collect(plan.ablation, plan.out))  # noqa: E731
    assert "(2 interrupted," in text()
    with io.file_lock(plan.out / ".sweep.lock", "a live sweep"):  # as run_sweep holds it
        assert "(1 interrupted, 1 still running," in text()
    assert not io.lock_held(plan.out / ".sweep.lock") and not io.lock_held(tmp_path / "no.lock")


def test_probing_a_lock_writes_nothing_and_never_blocks_its_holder(tmp_path):
    """The report's probe takes a shared lock on a read-only descriptor: the lock file keeps its
    holder's pid, and a sweep starting right after the probe gets its lock."""
    lock = tmp_path / ".sweep.lock"
    lock.write_text("4242\n")  # the pid a finished sweep left there
    assert io.lock_held(lock) is False
    assert lock.read_text() == "4242\n"
    with io.file_lock(lock, "a live sweep"):
        mine = lock.read_text()
        assert io.lock_held(lock) is True and lock.read_text() == mine


def test_a_lock_file_that_cannot_be_opened_counts_as_free(tmp_path, monkeypatch):
    """A read-only copy of a sweep folder: the report is still written (the lock reads free)."""
    (tmp_path / ".sweep.lock").write_text("1\n")

    def denied(*a, **k):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(io.os, "open", denied)
    assert io.lock_held(tmp_path / ".sweep.lock") is False


def test_ordering_checks_are_honest(tmp_path):
    """'holds' needs evidence: a significant gap, not 0 ≥ 0, not a gap inside the noise."""
    from sphinx_lab.stats import two_proportion_test

    abl = ablations.get("temporal_aug")
    out = tmp_path / "out"
    cells = {c.name: c for c in ab.expand(abl, abl.budget("teach"), tasks=["can", "square"], seeds=1)}
    k = {
        "can-sphinx-ta": 45,
        "can-sphinx-no_ta": 20,  # 90 % vs 40 %: significant
        "square-sphinx-ta": 26,
        "square-sphinx-no_ta": 25,  # 52 % vs 50 %: noise
        "square-vanilla_auxsp-ta": 0,
        "square-vanilla-ta": 0,
    }  # 0 ≥ 0: tied, not "holds"
    for name, kk in k.items():
        _save_cell(out, name, 0, cells[name].cfg, kk, 50)
    checks = dict(ab.check_results(abl, ab.collect(abl, out)))
    ta = checks["SPHINX with temporal augmentation ≥ SPHINX without"]
    assert ta.startswith("holds within noise:")  # the worst of its two pairs
    assert "can-sphinx-ta 90.0 ≥ can-sphinx-no_ta 40.0 (holds (significant)" in ta
    z, p = two_proportion_test(45, 50, 20, 50)
    assert p < 1e-6 and f"p = {p:.2g}" in ta
    order = checks["Square (w/ TA): SPHINX ≥ Vanilla (+ Aux SP) ≥ Vanilla"]
    assert order.startswith("tied:") and "(tied, p = 1)" in order
    # a check whose cells never ran says so
    (out / "cells" / "square-vanilla-ta").rename(out / "gone")
    order = dict(ab.check_results(abl, ab.collect(abl, out)))["Square (w/ TA): SPHINX ≥ Vanilla (+ Aux SP) ≥ Vanilla"]
    assert order.startswith(
        "incomplete (not run: square-vanilla-ta); holds (significant) on the pairs that ran: square-sphinx-ta 52.0 ≥ "
    ), order  # never "holds" while a cell of the check is missing


def test_protocol_states_seeds_per_cell_and_all_generation_time(tmp_path):
    abl = ablations.get("temporal_aug")
    out = tmp_path / "out"
    cells = {c.name: c for c in ab.expand(abl, abl.budget("smoke"), seeds=1)}
    # two datasets made by different invocations, 30 s and 12 s
    for i, g in enumerate((30.0, 12.0)):
        io.write_json(ab.dataset_done_path(tmp_path / f"d{i}.h5"), {"gen_s": g})
    for j, (name, c) in enumerate(sorted(cells.items())):
        for s in (0, 1) if j == 0 else (0,):
            cfg = c.cfg.copy()
            cfg.seed = s
            _save_cell(out, name, s, cfg, 1, 2)
            io.write_json(
                out / "cells" / name / f"seed{s}" / "config.json",
                {"cell": cfg.to_dict(), "dataset": str(tmp_path / f"d{j % 2}.h5")},
            )
    text = ab.protocol_text(abl, out, ab.collect(abl, out))
    assert "Seeds: differ by cell: 0 in 5 cell(s); 0, 1 in 1 cell(s)" in text
    assert "generation 42 s" in text


def test_a_budget_can_select_a_sub_grid():
    abl = ablations.get("temporal_aug")
    cells = ab.expand(abl, abl.budget("demo"))
    assert [c.name for c in cells] == ["can-vanilla-ta", "can-sphinx-ta"]
    assert all(c.cfg.preset == "teach" and c.cfg.eval.episodes == 30 and c.cfg.demos == 20 for c in cells)
    bad = ab.Budget("b", preset="smoke", seeds=1, eval_episodes=1, select={"method": ["sphnx"]})
    with pytest.raises(ab.AblationError, match="selects \\['sphnx'\\] on axis 'method'"):
        ab.expand(abl, bad)
    with pytest.raises(ab.AblationError, match="budget 'demo' selects \\['vanilla'\\] on axis 'method'"):
        ab.expand(ablations.get("alpha_sweep"), abl.budget("demo"))


def test_loss_weight_demo_is_sphinx_against_vanilla_at_the_papers_weight():
    """The demo budget's grid: Can only, both methods at weight 1 (no weight-1000 cell), alpha 0.2, 600 steps."""
    abl = ablations.get("loss_weight")
    cells = ab.expand(abl, abl.budget("demo"))
    assert [c.name for c in cells] == ["can-vanilla-w1", "can-sphinx-w1"]
    for c in cells:
        assert c.cfg.train.policy.position_loss_weight == 1.0 and c.cfg.train.data.alpha == 0.2
        assert c.cfg.train.optim.steps == 600 and c.cfg.eval.episodes == 30 and c.cfg.demos == 20
    assert [c.cfg.train.policy.method for c in cells] == ["vanilla", "sphinx"]


def test_waypoint_demo_is_sphinx_against_vanilla_on_the_drawer_for_the_teach_epochs():
    """`make demo`'s grid: the Drawer, both methods, alpha 0.2, the teach budget's epochs (not steps)."""
    abl = ablations.get("waypoint")
    cells = ab.expand(abl, abl.budget("demo"))
    teach = {t.name: t for t in ab.expand(abl, abl.budget("teach"))}
    assert [c.name for c in cells] == ["vanilla-drawer", "sphinx-drawer"]
    for c in cells:
        assert c.cfg.train == teach[c.name].cfg.train  # the teach cell's training, only fewer episodes
        assert c.cfg.train.optim.epochs == 140 and c.cfg.train.optim.steps is None and c.cfg.train.data.alpha == 0.2
        assert c.cfg.eval.episodes == 30 and c.cfg.demos == 20 and c.cfg.task == "drawer" and c.seed == 0
    assert [c.cfg.train.policy.method for c in cells] == ["vanilla", "sphinx"]


def test_make_demo_runs_the_waypoint_demo_budget():
    """The README's `make demo` is the budget measured in benchmarks/results/waypoint_demo/."""
    make = (Path(__file__).resolve().parents[1] / "Makefile").read_text()
    recipe = make.split("\ndemo:", 1)[1].split("\n\n", 1)[0]
    assert "-m ablations.run waypoint --budget demo" in recipe, recipe


def test_a_run_ends_with_the_checks_that_had_data():
    """The console's last lines: the checks without data counted once, before the ones with data,
    so the conclusion is the last line (the demo budget's two other checks have no cells)."""
    abl = ablations.get("waypoint")
    cells = {c.name: c for c in ab.expand(abl, abl.budget("demo"))}
    results = {
        name: ab.CellResult(name, (), None, rates=[], episodes=0, successes=0, status="not run", paper=None)
        for name in (c.name for c in ab.expand(abl, abl.budget("teach")))
    }
    for name, k in (("vanilla-drawer", 21), ("sphinx-drawer", 29)):
        assert name in cells
        results[name] = ab.CellResult(name, (), None, rates=[k / 30], episodes=30, successes=k, status="done", paper=None)
    checks = ab.check_results(abl, results, budget=dataclasses.asdict(abl.budget("demo")))  # as sweep.json stores it
    lines = run_cli.check_lines(checks)
    assert sum(v.startswith(ab.NO_DATA) for _, v in checks) == 2
    assert lines[0] == "[ablation] 2 check(s) had no data in this run (report.md lists them)"
    assert len(lines) == 2 and lines[-1].startswith("[ablation] SPHINX ≥ Vanilla on every task: holds (significant)")
    everything = [(t, "holds within noise: x") for t, _ in checks]
    assert run_cli.check_lines(everything) == [f"[ablation] {t}: holds within noise: x" for t, _ in checks]


def test_a_check_says_which_missing_cells_are_outside_the_budget():
    """The demo budget runs only the Drawer: its check names the other tasks' cells as outside the
    budget (they were never meant to run), and a selected cell that is missing as not run."""
    abl = ablations.get("waypoint")
    demo = abl.budget("demo")
    budget = dataclasses.asdict(demo)  # as sweep.json stores it
    results = {
        c.name: ab.CellResult(c.name, c.mods, c.cfg, rates=[], episodes=0, successes=0, status="not run", paper=None)
        for c in ab.expand(abl, abl.budget("teach"))
    }
    for name, k in (("vanilla-drawer", 21), ("sphinx-drawer", 29)):
        results[name] = dataclasses.replace(results[name], rates=[k / 30], episodes=30, successes=k, status="done")
    checks = dict(ab.check_results(abl, results, budget=budget))
    v = checks["SPHINX ≥ Vanilla on every task"]
    assert v.startswith(
        "holds (significant) (outside budget `demo`: sphinx-can, sphinx-square, vanilla-can, vanilla-square): "
    ), v
    assert "not run" not in v
    assert checks["SPHINX ≥ DP and SPHINX ≥ DP3 on every task"] == f"{ab.NO_DATA} (budget `demo` runs none of its cells)"
    lines = run_cli.check_lines(list(checks.items()))
    assert len(lines) == 2 and lines[0].startswith("[ablation] 2 check(s) had no data")
    without = dict(ab.check_results(abl, results))["SPHINX ≥ Vanilla on every task"]
    assert without.startswith("incomplete (not run: sphinx-can, "), without
    assert "); holds (significant) on the pairs that ran: " in without, without
    # a Drawer cell the budget selects but that did not finish is "not run", beside the others
    results["vanilla-drawer"] = dataclasses.replace(results["vanilla-drawer"], rates=[], episodes=0, successes=0)
    results["vanilla-can"] = dataclasses.replace(results["vanilla-can"], rates=[0.5], episodes=30, successes=15)
    results["sphinx-can"] = dataclasses.replace(results["sphinx-can"], rates=[0.9], episodes=30, successes=27)
    v = dict(ab.check_results(abl, results, budget=budget))["SPHINX ≥ Vanilla on every task"]
    assert v.startswith(
        "incomplete (not run: vanilla-drawer) (outside budget `demo`: sphinx-square, vanilla-square); "
        "holds (significant) on the pairs that ran: "
    ), v
    # a budget that runs the first task only (max_tasks), as temporal_aug's demo does: Square is outside it
    abl = ablations.get("temporal_aug")
    demo = abl.budget("demo")
    assert demo.max_tasks == 1 and "task" not in demo.select
    results = {}
    for c in ab.expand(abl, abl.budget("teach")):  # Can finished, Square missing
        k = 15 if c.cfg.task == "can" else 0
        n = 30 if c.cfg.task == "can" else 0
        results[c.name] = ab.CellResult(c.name, c.mods, c.cfg, [k / 30] if n else [], n, k, "done" if n else "not run", None)
    checks = dict(ab.check_results(abl, results, budget=dataclasses.asdict(demo)))
    v = checks["SPHINX ≥ Vanilla (w/ TA)"]
    assert v.startswith("tied (outside budget `demo`: square-sphinx-ta, square-vanilla-ta): "), v
    v = dict(ab.check_results(abl, results, budget=dataclasses.asdict(abl.budget("teach"))))["SPHINX ≥ Vanilla (w/ TA)"]
    assert v.startswith("incomplete (not run: square-sphinx-ta, square-vanilla-ta); tied on the pairs that ran: "), (
        v
    )  # by --tasks
    old = {k: v for k, v in dataclasses.asdict(demo).items() if k != "preset"}  # a budget that cannot be rebuilt
    v = dict(ab.check_results(abl, results, budget=old))["SPHINX ≥ Vanilla (w/ TA)"]
    assert v.startswith("incomplete (not run: square-sphinx-ta, square-vanilla-ta); tied on the pairs that ran: "), v
    # `--only ta=no_ta` narrows the teach run (Budget.only): the TA cells it left out are not run,
    # and the check is short of data because of the user's choice, not the budget's
    teach = dataclasses.replace(abl.budget("teach"), only={"ta": ["no_ta"]})
    assert {c.cfg.alpha for c in ab.expand(abl, teach)} == {0.0}
    for c in ab.expand(abl, abl.budget("teach")):
        if c.mods[-1] == "ta":
            results[c.name] = dataclasses.replace(results[c.name], rates=[], episodes=0, successes=0, status="not run")
    v = dict(ab.check_results(abl, results, budget=dataclasses.asdict(teach)))["SPHINX ≥ Vanilla (w/ TA)"]
    assert v == ab.NO_DATA, v
    # on an axis it names, `only` replaces the budget's select: the demo's methods give way to Aux SP
    aux = dataclasses.replace(demo, only={"method": ["vanilla_auxsp"]})
    assert [c.name for c in ab.expand(abl, aux)] == ["can-vanilla_auxsp-ta"]


def test_teach_trains_fixed_epochs_and_the_protocol_says_so(tmp_path):
    abl = ablations.get("temporal_aug")
    teach = ab.expand(abl, abl.budget("teach"), tasks=["can"], seeds=1)
    assert all(c.cfg.train.optim.steps is None and c.cfg.train.optim.epochs == 140 for c in teach)
    # an alpha = 0 cell has a step floor (its epoch is one step on Can); the alpha = 0.2 cells have none
    assert {c.name: c.cfg.train.optim.min_steps for c in teach} == {
        f"can-{m}-{ta}": (1000 if ta == "no_ta" else None)
        for m in ("vanilla", "vanilla_auxsp", "sphinx")
        for ta in ("no_ta", "ta")
    }
    steps = ab.expand(abl, abl.budget("teach_steps"), tasks=["can"], seeds=1)
    assert all(c.cfg.train.optim.steps == 1000 for c in steps)
    out = tmp_path / "out"
    for i, c in enumerate(teach):
        d = out / "cells" / c.name / "seed0"
        io.write_json(d / "config.json", {"cell": c.cfg.to_dict(), "dataset": "x.h5"})
        io.write_json(
            d / "eval.json", ab.normalise_eval({"episodes": [{"success": True}]}, train_result={"steps": 300 + 100 * i})
        )
        io.write_json(d / "done", {})
    text = ab.protocol_text(abl, out, ab.collect(abl, out))
    assert (
        "Training (waypoint policy): fixed 140 epochs per cell (the paper's protocol" in text
        and "with a floor of 1000 steps in 3 of 6 cells (`optim.min_steps`), 300–800 steps per cell" in text
    )
