"""Unit tests of a sweep's cost estimate (sphinx_lab.ablation.costs): what its finished cells
measured, looked up by what each pending cell is, per optimizer step of its own length, and a
model trained elsewhere counted once. The cells are injected small real functions (no simulator)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from helpers import fake_cell, fixed_fingerprint, plan_sweep

import ablations
from sphinx_lab import ablation as ab
from sphinx_lab import io
from sphinx_lab.ablation.sweep import cell_job


def test_cost_estimate_model_then_measured(tmp_path):
    plan = plan_sweep(tmp_path)
    b = plan.budget
    e = ab.estimate(plan, workers=1)
    assert e["gen_s"] == pytest.approx(3 * b.est_gen_s_per_demo)
    assert e["train_s"] == pytest.approx(6 * b.est_train_s)
    assert e["eval_s"] == pytest.approx(6 * 2 * b.est_eval_s_per_episode)
    assert not e["measured"]
    text = ab.describe_plan(plan, 1)
    assert "estimated cost" in text and "can-sphinx-ta" in text and "to make" in text
    # after one finished cell (train 1 s, eval 0.5 s/episode) the estimate uses the measurements
    (c0,) = [c for c in plan.cells if c.name == "can-sphinx-ta"]
    cell_job(c0.cfg.to_dict(), str(c0.dir(plan.out)), str(tmp_path / "x.h5"), _cell_touching_dataset)
    e = ab.estimate(plan, workers=1)
    assert e["measured"] and e["train_s"] == pytest.approx(5 * 1.0) and e["eval_s"] == pytest.approx(5 * 2 * 0.5)


def _timed_cell(cfg, cell_dir, dataset):
    """A finished 'cell' whose costs depend on what it is: DP trains 10x and evaluates 4x SPHINX's
    time, distractors double an episode's cost."""
    n = cfg.eval.episodes
    per_ep = (4.0 if cfg.policy == "dp" else 1.0) * (2.0 if cfg.eval.perturb.distractors else 1.0)
    train_s = 10.0 if cfg.policy == "dp" else 1.0
    return ab.normalise_eval({"episodes": [{"success": True}] * n}, train_s=train_s, eval_s=per_ep * n)


def test_cost_estimate_looks_costs_up_by_what_a_cell_is(tmp_path):
    """A pending cell costs what finished cells like it cost, not the folder's mean."""
    abl = ablations.get("ood")
    budget = dataclasses.replace(abl.budget("smoke"), select={"method": ["sphinx", "dp"], "condition": ["in_dist", "dist3"]})
    plan = ab.make_plan(abl, budget, tmp_path / "out", tmp_path / "datasets", fingerprint=fixed_fingerprint)
    by = {c.name: c for c in plan.cells if c.cfg.runnable}
    for name in ("drawer-sphinx-in_dist", "drawer-dp-in_dist", "drawer-sphinx-dist3"):
        c = by[name]
        cell_job(c.cfg.to_dict(), str(c.dir(plan.out)), str(tmp_path / "x.h5"), _timed_cell)
    costs = ab.measured_costs(plan.out, plan.budget)
    dp3 = by["drawer-dp-dist3"].cfg
    # no DP cell with distractors has finished: its episodes cost what DP's cost, not the mean 7/3
    assert costs.eval_s_per_episode(dp3) == pytest.approx(4.0)
    assert costs.eval_s_per_episode(by["drawer-sphinx-dist3"].cfg) == pytest.approx(2.0)
    # the same training at another seed costs what this one did
    other_seed = dataclasses.replace(dp3.copy(), seed=1).finalize()
    assert costs.train_s(other_seed) == pytest.approx(10.0)
    e = ab.estimate(plan, workers=1)  # only drawer-dp-dist3 is left; its model is DP's, not yet recorded
    assert e["eval_s"] == pytest.approx(dp3.eval.episodes * 4.0)


def _save_finished_cell(out, cell, train_s, shared=None, wall_s=None):
    """A finished two-episode cell-seed in ``out``: its config, and an ``eval.json`` whose training
    took ``train_s`` here, or (``shared``: the model's folder) was recorded at ``wall_s`` where it ran."""
    d = out / "cells" / cell.name / f"seed{cell.cfg.seed}"
    io.write_json(d / "config.json", {"cell": cell.cfg.to_dict(), "dataset": "x.h5"})
    ev = ab.normalise_eval({"episodes": [{"success": True}] * 2}, train_result={"wall_s": wall_s}, train_s=train_s, eval_s=2.0)
    if shared:
        ev["train_shared_from"] = str(shared)
    io.write_json(d / "eval.json", ev)
    io.write_json(d / "done", {})


def test_a_model_trained_elsewhere_is_costed_once_at_its_own_training_time(tmp_path):
    """A restored or shared cell records no training time of its own (``train_s`` 0), but its
    ``train_result`` says what training its model took where it ran: that counts once per model, and
    never again for a model a cell of this folder trained. A hybrid cell's seeds sit in each phase's
    config, so the same training at another seed is still found."""
    abl = ablations.get("ood")
    budget = dataclasses.replace(abl.budget("smoke"), select={})  # every method, SPHINX with distractor demos too
    cells = {(c.name, c.cfg.seed): c for c in ab.expand(abl, budget, seeds=2, tasks=["cup_stack"])}
    out = tmp_path / "out"

    def save(name, seed, train_s, shared=None, wall_s=None):
        _save_finished_cell(out, cells[(name, seed)], train_s, shared, wall_s)

    elsewhere = tmp_path / "scratch" / "cells" / "cup_stack-sphinx_dd-in_dist" / "seed0" / "train"
    save("cup_stack-sphinx_dd-in_dist", 0, 0.0, shared=elsewhere, wall_s=5000.0)  # restored: trained elsewhere
    save("cup_stack-sphinx_dd-az30", 0, 0.0, shared=elsewhere, wall_s=5000.0)  # the same model again
    save("cup_stack-sphinx-in_dist", 0, 1000.0, wall_s=990.0)  # trained here
    here = out / "cells" / "cup_stack-sphinx-in_dist" / "seed0" / "train"
    save("cup_stack-sphinx-az30", 0, 0.0, shared=here, wall_s=990.0)  # shares the model trained here
    costs = ab.measured_costs(out, budget)
    assert sorted(costs.train["*"]) == [1000.0, 5000.0]
    assert costs.train["cup_stack/hybrid"] and sorted(costs.train["cup_stack/hybrid"]) == [1000.0, 5000.0]
    # seed 1 of the distractor-demo training costs what its seed 0 did, not the hybrid mean of 3000
    assert cells[("cup_stack-sphinx_dd-in_dist", 1)].cfg.policy == "hybrid"
    assert costs.train_s(cells[("cup_stack-sphinx_dd-in_dist", 1)].cfg) == pytest.approx(5000.0)
    assert costs.train_s(cells[("cup_stack-sphinx-in_dist", 1)].cfg) == pytest.approx(1000.0)


def test_another_sweeps_model_with_one_of_our_cell_names_is_costed_as_trained_elsewhere(tmp_path):
    """Models are told apart by where they are, not by their cell name alone: another sweep's
    ``cells/<cell>/seed0/train`` is costed at its own training time even when this folder trained
    a cell of the same name; once that other folder is gone, the name is all there is to go by."""
    abl = ablations.get("ood")
    budget = dataclasses.replace(abl.budget("smoke"), select={})  # every condition
    cells = {(c.name, c.cfg.seed): c for c in ab.expand(abl, budget, seeds=1, tasks=["can"])}
    out = tmp_path / "out"
    name = "can-sphinx-in_dist"
    other = tmp_path / "other_sweep" / "cells" / name / "seed0" / "train"
    other.mkdir(parents=True)

    def save(cell, train_s, shared=None, wall_s=None):
        _save_finished_cell(out, cells[(cell, 0)], train_s, shared, wall_s)

    save(name, 100.0, wall_s=99.0)  # trained here
    save("can-sphinx-az15", 0.0, shared=out / "cells" / name / "seed0" / "train", wall_s=99.0)  # shares ours
    save("can-sphinx-az30", 0.0, shared=other, wall_s=700.0)  # shares the other sweep's model of the same name
    assert sorted(ab.measured_costs(out, budget).train["*"]) == [100.0, 700.0]
    other.rmdir()  # the other folder is gone: its name matches ours, so it is taken for ours
    assert sorted(ab.measured_costs(out, budget).train["*"]) == [100.0]


def _ten_steps_in_five_seconds(cfg, cell_dir, dataset):
    """A finished 'cell' that trained 10 steps in 5 s (0.5 s per step)."""
    n = cfg.eval.episodes
    return ab.normalise_eval({"episodes": [{"success": True}] * n}, train_result={"steps": 10}, train_s=5.0, eval_s=1.0)


def test_training_is_costed_per_step_of_each_pending_cells_own_length(tmp_path, synthetic_dataset):
    """From the same epochs alpha = 1 trains several times alpha = 0.2's steps: the estimate scales
    the measured seconds per step by the length the trainer will then run for each pending cell,
    and the wall time is never less than the longest of them."""
    from sphinx_lab.ablation.costs import planned_steps
    from sphinx_lab.ablation.datasets import dataset_done_path
    from sphinx_lab.train import run

    abl = ablations.get("alpha_sweep")
    budget = dataclasses.replace(abl.budget("smoke"), select={"task": ["can"]})
    plan = ab.make_plan(abl, budget, tmp_path / "out", tmp_path / "d", fingerprint=fixed_fingerprint)
    cells = {c.name: c for c in plan.cells}
    path = plan.cell_dataset[cells["can-sphinx-alpha1"].key]
    Path(path).parent.mkdir(parents=True)
    Path(path).write_bytes(Path(synthetic_dataset).read_bytes())
    for c in cells.values():  # epochs-defined, as the teach budget is: the length follows from alpha
        o = c.cfg.train.optim
        o.steps, o.epochs, o.min_steps, o.batch_size = None, 2, None, 8
    assert planned_steps(cells["can-sphinx-alpha1"].cfg, path) is None  # no length before the dataset is made
    io.write_json(dataset_done_path(path), {"gen_s": 0.0})
    length = {n: planned_steps(c.cfg, path) for n, c in cells.items()}
    for n in ("can-sphinx-alpha0", "can-sphinx-alpha1"):  # what the trainer then runs
        tcfg = dataclasses.replace(cells[n].cfg.train, dataset=path, out=str(tmp_path / n), progress=False, threads=1)
        assert run(tcfg)["steps"] == length[n]
    assert length["can-sphinx-alpha1"] > 2 * length["can-sphinx-alpha0.2"] > 2 * length["can-sphinx-alpha0"]
    (row,) = [ln for ln in ab.describe_plan(plan, 1).splitlines() if ln.startswith("can-sphinx-alpha1 ")]
    assert row.split()[-2:] == [str(length["can-sphinx-alpha1"]), "0:todo"]  # the plan prints each length
    # nothing measured yet: the budget's model, per cell, or per step of each length where it has one
    assert ab.estimate(plan, workers=8)["train_s"] == pytest.approx(len(cells) * budget.est_train_s)
    per_step = dataclasses.replace(plan, budget=dataclasses.replace(budget, est_step_s=0.25))
    assert ab.estimate(per_step, workers=8)["train_s"] == pytest.approx(0.25 * sum(length.values()))
    done = cells["can-sphinx-alpha0.2"]
    cell_job(done.cfg.to_dict(), str(done.dir(plan.out)), path, _ten_steps_in_five_seconds)
    pending = [n for n in length if n != done.name]
    for p in (plan, per_step):  # then what was measured, 0.5 s per step, whatever the model says
        e = ab.estimate(p, workers=8)
        assert e["train_s"] == pytest.approx(0.5 * sum(length[n] for n in pending))
    assert e["wall_s"] >= 0.5 * length["can-sphinx-alpha1"] > e["train_s"] / 8


def _cell_touching_dataset(cfg, cell_dir, dataset):
    Path(dataset).write_text("x")
    return fake_cell(cfg, cell_dir, dataset)


def test_the_sweep_costs_its_cells_again_once_their_datasets_give_their_lengths(tmp_path, synthetic_dataset):
    """Before its dataset exists an epochs-defined cell's length is unknown, so the plan costs it
    at a finished cell's whole training time; once the sweep has made the datasets, it logs the
    estimate again, per measured step of each pending cell's own length."""
    from sphinx_lab.ablation.costs import fmt_s, planned_steps

    abl = ablations.get("alpha_sweep")
    budget = dataclasses.replace(abl.budget("smoke"), select={"task": ["can"]})
    plan = ab.make_plan(abl, budget, tmp_path / "out", tmp_path / "d", fingerprint=fixed_fingerprint)
    cells = {c.name: c for c in plan.cells}
    for c in cells.values():  # epochs-defined: the length follows from alpha and the dataset
        o = c.cfg.train.optim
        o.steps, o.epochs, o.min_steps, o.batch_size = None, 2, None, 8
    done = cells["can-sphinx-alpha0.2"]
    cell_job(done.cfg.to_dict(), str(done.dir(plan.out)), "unused.h5", _ten_steps_in_five_seconds)
    pending = [n for n in cells if n != done.name]
    assert ab.estimate(plan, workers=1)["train_s"] == pytest.approx(5.0 * len(pending))  # no lengths yet

    def copy_synthetic(request, path, workers):
        Path(path).write_bytes(Path(synthetic_dataset).read_bytes())
        return {"episodes": request["demos"]}

    lines = []
    ab.run_sweep(plan, workers=1, cell_fn=_ten_steps_in_five_seconds, dataset_fn=copy_synthetic, progress=False, log=lines.append)
    path = plan.cell_dataset[done.key]
    expected = 0.5 * sum(planned_steps(cells[n].cfg, path) for n in pending)
    assert expected != pytest.approx(5.0 * len(pending))
    (line,) = [ln for ln in lines if "dataset(s) made" in ln]
    assert f"training {fmt_s(expected)}," in line and "generation 0 s" in line
    assert lines.index(line) < min(i for i, ln in enumerate(lines) if " cells: " in ln)  # before the first cell


def test_the_estimate_after_generation_leaves_out_the_cells_whose_dataset_failed(tmp_path, synthetic_dataset):
    """Square's dataset fails, Can's is made: the estimate logged then prices Can's pending cells
    alone (each at the finished cell's measured time), and says how many it left out."""
    abl = ablations.get("alpha_sweep")
    plan = ab.make_plan(
        abl, abl.budget("smoke"), tmp_path / "out", tmp_path / "d", tasks=["can", "square"], fingerprint=fixed_fingerprint
    )
    cells = {c.name: c for c in plan.cells}
    done = cells["can-sphinx-alpha0.2"]
    cell_job(done.cfg.to_dict(), str(done.dir(plan.out)), "unused.h5", _ten_steps_in_five_seconds)
    can = [c for c in plan.cells if c.cfg.task == "can" and c is not done]
    square = [c for c in plan.cells if c.cfg.task == "square"]
    assert can and square
    per = ab.estimate(plan, workers=1)["train_s"] / (len(can) + len(square))  # every pending cell alike here

    def square_fails(request, path, workers):
        if request["task"] == "square":
            raise RuntimeError("no square today")
        Path(path).write_bytes(Path(synthetic_dataset).read_bytes())
        return {"episodes": request["demos"]}

    lines = []
    res = ab.run_sweep(
        plan, workers=1, cell_fn=_ten_steps_in_five_seconds, dataset_fn=square_fails, progress=False, log=lines.append
    )
    assert sorted(res["failed"]) == sorted(c.key for c in square)
    (line,) = [ln for ln in lines if "dataset(s) made" in ln]
    assert f"{len(square)} cell-seed(s) left out as their dataset failed" in line
    expected = ab.estimate(plan, workers=1, skip=[])  # after the run: nothing pending but the failed Square cells
    assert expected["train_s"] == pytest.approx(per * len(square))
    from sphinx_lab.ablation.costs import fmt_s

    assert f"training {fmt_s(per * len(can))}," in line and "generation 0 s" in line


def _steps_at_threads(per_step_s):
    """A finished 'cell' that trained 10 steps at ``per_step_s`` s each, at the torch threads its
    config asks for (``train.threads``, as the sweep's worker sets them)."""

    def cell(cfg, cell_dir, dataset):
        n = cfg.eval.episodes
        tr = {"steps": 10, "threads": int(cfg.train.threads)}
        secs = 10 * per_step_s[tr["threads"]]
        return ab.normalise_eval({"episodes": [{"success": True}] * n}, train_result=tr, train_s=secs, eval_s=1.0)

    return cell


def test_a_pending_training_is_costed_from_trainings_at_its_own_thread_count(tmp_path):
    """On 2 cores a one-thread step takes about 1.5x a two-thread one: a cell that will run at one
    thread is costed from the one-thread trainings, and at a count nobody measured, from all of
    them with the plan's line saying so."""
    abl = ablations.get("alpha_sweep")
    budget = dataclasses.replace(abl.budget("smoke"), select={"task": ["can"]})
    plan = ab.make_plan(abl, budget, tmp_path / "out", tmp_path / "d", fingerprint=fixed_fingerprint)
    cells = {c.name: c for c in plan.cells}
    per_step = {1: 0.75, 2: 0.5}
    for name, threads in (("can-sphinx-alpha0", 2), ("can-sphinx-alpha0.2", 1)):
        cfg = dataclasses.replace(cells[name].cfg.copy(), train=dataclasses.replace(cells[name].cfg.train, threads=threads))
        cell_job(cfg.to_dict(), str(cells[name].dir(plan.out)), "unused.h5", _steps_at_threads(per_step))
    costs = ab.measured_costs(plan.out, plan.budget)
    assert costs.threads_seen == {1, 2}
    pending = cells["can-sphinx-alpha1"].cfg
    assert costs.train_s(pending, steps=100, threads=1) == pytest.approx(75.0)
    assert costs.train_s(pending, steps=100, threads=2) == pytest.approx(50.0)
    assert not costs.across_threads
    assert costs.train_s(pending, steps=100) == pytest.approx(62.5)  # no thread count given: every training
    assert costs.train_s(pending, steps=100, threads=4) == pytest.approx(62.5) and costs.across_threads
    from sphinx_lab.ablation.costs import planned_steps
    from sphinx_lab.ablation.sweep import cost_line

    steps = sum(planned_steps(c.cfg, "") for c in plan.cells if not plan.done(c))  # the smoke budget's fixed steps
    for threads, per in ((1, 0.75), (2, 0.5)):
        e = ab.estimate(plan, workers=1, threads=threads)
        assert e["train_s"] == pytest.approx(per * steps) and e["other_threads"] == []
        assert "thread" not in cost_line(e, 1)
    e = ab.estimate(plan, workers=1, threads=4)
    assert e["other_threads"] == [1, 2]
    assert "measured at 1/2 torch thread(s) only, this run gives each cell 4" in ab.describe_plan(plan, 1, threads=4)


def test_the_plan_says_when_its_workers_threads_exceed_the_cores(tmp_path):
    """Two two-thread cells on 2 cores contend (measured several times slower than two one-thread
    ones, docs/scale.md), which the estimate does not model: its line must say so, from the busy
    workers and threads against the cores, and stay quiet where they fit or one cell runs alone."""
    from sphinx_lab.ablation.executors import PoolExecutor, RayExecutor
    from sphinx_lab.ablation.sweep import cost_line

    plan = plan_sweep(tmp_path)  # 6 pending cells
    e = ab.estimate(plan, workers=2, threads=2, cores=2)
    assert e["contended"] == 4
    assert "4 torch threads on 2 cores" in cost_line(e, 2)
    for workers, threads, cores in ((2, 1, 2), (1, 4, 2), (2, 2, 4), (2, 2, None)):
        e = ab.estimate(plan, workers=workers, threads=threads, cores=cores)
        assert e["contended"] is None and "cores" not in cost_line(e, workers), (workers, threads, cores)
    assert "4 torch threads on 2 cores" in ab.describe_plan(plan, 2, threads=2, cores=2)
    # the executors: the pool's cells share this machine's cores; Ray's are paced by its resources
    pool = PoolExecutor(2, threads_per_cell=2)
    assert pool.cores() is not None and pool.cores() >= 1
    assert RayExecutor(cpus_per_cell=2).cores() is None
