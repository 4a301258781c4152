"""The Ray executor (``python -m ablations.run ... --executor ray``): cells as Ray core tasks on a
local Ray instance, with the sweep's own done markers, locks, attempts and report.

* unit tests with injected cell / dataset functions (no simulator): the cells run through Ray,
  once each, the same results as the process pool; a failing cell; the option errors;
* ``slow`` + ``sim``: the real ``temporal_aug --budget smoke`` sweep gives the same ``results.csv``
  (timing columns aside) through Ray as through the process pool, and a driver killed with SIGKILL
  mid-cell leaves no Ray process behind and a re-run with the pool loses and redoes no cell.

Every local Ray instance here runs under its own ``RAY_TMPDIR`` (a fresh temporary folder), so the
clean-up finds exactly the processes these tests started (by that variable) and kills them by pid.
"""

from __future__ import annotations

import csv
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from helpers import failing_cell, fake_cell, fake_dataset, plan_sweep

from ablations import run as run_cli
from sphinx_lab import ablation as ab
from sphinx_lab import io
from sphinx_lab.ablation.executors import RayExecutor
from sphinx_lab.errors import ConfigError

ray = pytest.importorskip("ray")

ROOT = Path(__file__).resolve().parents[1]
QUIET = dict(progress=False, log=lambda s: None)


# ---- Ray processes of one RAY_TMPDIR -------------------------------------------------------------


def _ray_pids(tmpdir: str):
    """Our own processes whose environment has ``RAY_TMPDIR=<tmpdir>`` (the instance these tests
    started: gcs, raylet, agents, workers), with their command lines."""
    key = f"RAY_TMPDIR={tmpdir}".encode()
    found = {}
    for p in Path("/proc").iterdir():
        if not p.name.isdigit() or int(p.name) == os.getpid():
            continue
        try:
            if p.stat().st_uid != os.getuid() or key not in (p / "environ").read_bytes().split(b"\0"):
                continue
            found[int(p.name)] = (p / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")[:120]
        except OSError:
            continue
    return found


def _kill_all(tmpdir: str) -> None:
    for pid in _ray_pids(tmpdir):
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass


@pytest.fixture
def ray_tmp(monkeypatch):
    """A short, fresh ``RAY_TMPDIR`` (Ray's socket paths must stay under 108 characters); every
    process left under it is killed at the end."""
    d = tempfile.mkdtemp(prefix="rt", dir="/tmp")
    monkeypatch.setenv("RAY_TMPDIR", d)
    yield d
    if ray.is_initialized():
        ray.shutdown()
    _kill_all(d)
    shutil.rmtree(d, ignore_errors=True)


# ---- injected steps (top-level: the Ray worker imports this module by the driver's sys.path) ----


def _evals(out):
    """Each finished cell's eval.json without its timing."""
    return {
        str(p.parent.relative_to(out / "cells")): {k: v for k, v in io.read_json(p).items() if k != "timing"}
        for p in (out / "cells").glob("*/*/eval.json")
    }


# ---- unit: injected functions through Ray ----------------------------------------------------------


def test_cells_run_as_ray_tasks_once_with_the_pools_results(tmp_path, ray_tmp):
    pool = plan_sweep(tmp_path / "pool")
    ab.run_sweep(pool, workers=1, cell_fn=fake_cell, dataset_fn=fake_dataset, **QUIET)
    plan = plan_sweep(tmp_path / "ray")
    ex = RayExecutor(num_cpus=2, cpus_per_cell=1, log=lambda s: None)
    res = ab.run_sweep(plan, workers=1, cell_fn=fake_cell, dataset_fn=fake_dataset, executor=ex, **QUIET)
    assert len(res["ran"]) == 6 and not res["failed"]
    assert not ray.is_initialized(), "the local instance the executor started must be shut down"
    runs = [(c.dir(plan.out) / "runs.txt").read_text().split() for c in plan.cells]
    assert all(len(r) == 2 for r in runs), "each cell ran exactly once"
    assert {r[0] for r in runs} - {str(os.getpid())}, "the cells ran in Ray worker processes"
    assert {r[1] for r in runs} == {"1"}, "torch threads = the cell's CPUs"
    assert _evals(plan.out) == _evals(pool.out)
    for c in plan.cells:
        d = c.dir(plan.out)
        assert (d / "done").exists() and io.read_json(d / "attempts.json") == {"attempts": 1}
    s = io.read_json(plan.out / "sweep.json")["sessions"][-1]
    assert s["status"] == "finished" and s["executor"]["kind"] == "ray" and s["executor"]["cpus_per_cell"] == 1
    # resume: a second invocation (through Ray) has nothing to do and starts no Ray instance
    res = ab.run_sweep(plan_sweep(tmp_path / "ray"), workers=1, cell_fn=fake_cell, dataset_fn=fake_dataset, executor=ex, **QUIET)
    assert res["ran"] == [] and res["skipped"] == 6
    ab.write_report(plan.ablation, plan.out)
    ab.write_report(pool.ablation, pool.out)
    assert _rows(plan.out / "results.csv") == _rows(pool.out / "results.csv")


def test_a_failing_cell_through_ray_is_reported_and_retried_by_the_pool(tmp_path, ray_tmp):
    plan = plan_sweep(tmp_path)
    ex = RayExecutor(num_cpus=2, log=lambda s: None)
    res = ab.run_sweep(plan, workers=1, cell_fn=failing_cell, dataset_fn=fake_dataset, executor=ex, **QUIET)
    assert res["failed"] == {"can-vanilla-no_ta/seed0": "RuntimeError: boom on purpose"}
    assert len(res["ran"]) == 5
    d = plan.out / "cells" / "can-vanilla-no_ta" / "seed0"
    assert "boom on purpose" in (d / "error.txt").read_text() and "failing_cell" in (d / "error.txt").read_text()
    assert not (d / "done").exists()
    res = ab.run_sweep(plan_sweep(tmp_path), workers=1, cell_fn=fake_cell, dataset_fn=fake_dataset, **QUIET)
    assert res["ran"] == ["can-vanilla-no_ta/seed0"]
    assert io.read_json(d / "eval.json")["timing"]["attempts"] == 2


def test_cells_that_do_not_fit_the_local_instance_are_a_config_error(tmp_path, ray_tmp):
    ex = RayExecutor(num_cpus=1, num_gpus=0, gpus_per_cell=0.5, log=lambda s: None)
    with pytest.raises(ConfigError, match="do not fit the local Ray instance"):
        ab.run_sweep(plan_sweep(tmp_path), workers=1, cell_fn=fake_cell, dataset_fn=fake_dataset, executor=ex, **QUIET)
    assert not ray.is_initialized()


def test_option_errors(tmp_path, capsys, monkeypatch):
    args = ["temporal_aug", "--out", str(tmp_path / "o"), "--datasets", str(tmp_path / "d"), "--dry-run"]
    assert run_cli.main([*args, "--gpus-per-cell", "0.5"]) == 2
    assert "--gpus-per-cell only apply with --executor ray" in capsys.readouterr().err
    assert run_cli.main([*args, "--executor", "ray", "--gpus-per-cell", "1.5"]) == 2
    assert "--gpus-per-cell must be" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    assert run_cli.main([*args, "--executor", "ray"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and "pip install -e .[ray]" in err
    assert not (tmp_path / "o").exists(), "nothing ran"


# ---- slow, real simulator: the smoke sweep through Ray and through the pool -----------------------

CELLS = [f"can-{m}-{t}" for m in ("vanilla", "vanilla_auxsp", "sphinx") for t in ("no_ta", "ta")]
TIMING = {"train_s", "eval_s"}
THREADS = max(1, (os.cpu_count() or 1) // 2)  # two cells at a time, the same torch threads in both executors


def _cmd(out, datasets, executor="pool"):
    cmd = [sys.executable, "-m", "ablations.run", "temporal_aug", "--budget", "smoke", "--backend", "pybullet"]
    cmd += ["--out", str(out), "--datasets", str(datasets), "--workers", "2", "--no-progress"]
    if executor == "ray":
        cmd += ["--executor", "ray", "--cpus-per-cell", str(THREADS)]
    return cmd


def _rows(path):
    with open(path) as f:
        return sorted(tuple((k, v) for k, v in row.items() if k not in TIMING) for row in csv.DictReader(f))


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    return tmp_path_factory.mktemp("datasets")


@pytest.mark.slow
@pytest.mark.sim
def test_smoke_sweep_same_results_through_ray_as_the_pool(tmp_path, datasets, ray_tmp):
    env = dict(os.environ, OMP_NUM_THREADS=str(THREADS))
    r = subprocess.run(_cmd(tmp_path / "pool", datasets), cwd=ROOT, capture_output=True, text=True, timeout=900, env=env)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    r = subprocess.run(_cmd(tmp_path / "ray", datasets, "ray"), cwd=ROOT, capture_output=True, text=True, timeout=900, env=env)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "Ray local instance" in r.stdout
    pool_rows, ray_rows = _rows(tmp_path / "pool" / "results.csv"), _rows(tmp_path / "ray" / "results.csv")
    assert len(ray_rows) == len(CELLS) and ray_rows == pool_rows
    for c in CELLS:  # beyond the CSV: the same trained model (its final loss) in both
        a, b = (io.read_json(tmp_path / x / "cells" / c / "seed0" / "eval.json") for x in ("pool", "ray"))
        loss = [e.get("train_result", {}).get("final", {}).get("loss") for e in (a, b)]
        assert loss[0] is not None and loss[0] == loss[1]
    sessions = io.read_json(tmp_path / "ray" / "sweep.json")["sessions"]
    assert [s["executor"]["kind"] for s in sessions] == ["ray"]
    time.sleep(2.0)
    assert not _ray_pids(ray_tmp), "the local Ray instance was shut down"


def _wait(pred, timeout, proc=None):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if pred():
            return True
        if proc is not None and proc.poll() is not None:
            return False
        time.sleep(0.2)
    return False


@pytest.mark.slow
@pytest.mark.sim
def test_sigkill_of_the_ray_driver_then_resume_with_the_pool(tmp_path, datasets, ray_tmp):
    """Kill the Ray driver (SIGKILL) just after a cell started; Ray's fate-sharing stops its tasks
    and the raylet; a re-run with the process pool finishes the sweep, redoes no finished cell and
    loses none. A cell that a Ray worker finishes in the second or two before it dies is simply
    done (its marker is written last, atomically); if every cell in flight got that far, the Ray
    driver is started and killed again (at most 3 times) until a kill lands mid-cell."""
    out = tmp_path / "out"

    def cell_dirs(name):
        return {p.parent.parent.name: p.parent for p in out.glob(f"cells/*/seed0/{name}")}

    def just_started():  # a cell done, and a cell that started (attempts.json) less than 1 s ago, not done
        done = cell_dirs("done")
        fresh = [
            c
            for c, d in cell_dirs("attempts.json").items()
            if c not in done and time.time() - (d / "attempts.json").stat().st_mtime < 1.0
        ]
        return len(done) >= 1 and bool(fresh)

    interrupted, kills = set(), 0
    while not interrupted and kills < 3 and len(cell_dirs("done")) < len(CELLS) - 1:
        proc = subprocess.Popen(
            _cmd(out, datasets, "ray"), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
        )
        try:
            assert _wait(just_started, 600, proc), f"the sweep never reached a mid-cell state (rc={proc.poll()})"
            os.kill(proc.pid, signal.SIGKILL)  # the driver only: Ray's own fate-sharing takes the rest down
            kills += 1
            proc.wait(30)
            # the cell tasks (and raylet / gcs) die with the driver; Ray's agents follow within about a minute
            gone = _wait(lambda: not [c for c in _ray_pids(ray_tmp).values() if "agent" not in c.lower()], 60)
            assert gone, f"Ray processes outlived the killed driver: {_ray_pids(ray_tmp)}"
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
            _kill_all(ray_tmp)
        interrupted = set(cell_dirs("attempts.json")) - set(cell_dirs("done"))
    assert interrupted, f"no kill out of {kills} landed mid-cell"
    finished = sorted(cell_dirs("done"))
    assert 1 <= len(finished) < len(CELLS)
    attempts = {c: io.read_json(d / "attempts.json")["attempts"] for c, d in cell_dirs("attempts.json").items()}
    stamps = {c: (out / "cells" / c / "seed0" / "done").stat().st_mtime_ns for c in finished}
    evals = {c: (out / "cells" / c / "seed0" / "eval.json").read_text() for c in finished}
    time.sleep(1.0)
    r = subprocess.run(_cmd(out, datasets), cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert sorted(cell_dirs("done")) == sorted(CELLS)
    for c in finished:  # not redone, not lost
        d = out / "cells" / c / "seed0"
        assert d.joinpath("done").stat().st_mtime_ns == stamps[c]
        assert d.joinpath("eval.json").read_text() == evals[c]
        assert io.read_json(d / "attempts.json")["attempts"] == attempts[c]
    for c in interrupted:  # the cells in flight at the kill were run again (resumed), once
        assert io.read_json(out / "cells" / c / "seed0" / "attempts.json")["attempts"] == attempts[c] + 1
    for c in set(CELLS) - set(attempts):  # never started by Ray: run once, by the pool
        assert io.read_json(out / "cells" / c / "seed0" / "attempts.json") == {"attempts": 1}
    assert len(_rows(out / "results.csv")) == len(CELLS)
    assert [s["executor"]["kind"] for s in io.read_json(out / "sweep.json")["sessions"]] == ["ray"] * kills + ["pool"]
