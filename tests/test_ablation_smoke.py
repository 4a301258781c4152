"""The real ablation sweep end to end (scripted demos -> training -> closed-loop evaluation in the
PyBullet simulator): ``temporal_aug --budget smoke``, and a sweep killed with SIGKILL mid-cell
that a re-run completes without redoing or losing a finished cell."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.sim

ROOT = Path(__file__).resolve().parents[1]
CELLS = [f"can-{m}-{t}" for m in ("vanilla", "vanilla_auxsp", "sphinx") for t in ("no_ta", "ta")]


def _cmd(out, datasets, workers=1):
    return [
        sys.executable,
        "-m",
        "ablations.run",
        "temporal_aug",
        "--budget",
        "smoke",
        "--out",
        str(out),
        "--datasets",
        str(datasets),
        "--workers",
        str(workers),
        "--no-progress",
    ]


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    return tmp_path_factory.mktemp("datasets")


def test_smoke_sweep_end_to_end(tmp_path, datasets):
    """`make demo`'s command: every cell finishes and the report is written (real simulator)."""
    out = tmp_path / "out"
    r = subprocess.run(_cmd(out, datasets), cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "estimated cost" in r.stdout
    for c in CELLS:
        d = out / "cells" / c / "seed0"
        assert (d / "done").exists() and (d / "config.json").exists() and (d / "eval.json").exists()
        assert any((d / "train").iterdir()), "no training output"
    md = (out / "report.md").read_text()
    assert "Waypoint Policy Ablations" in md and "(paper 93.5)" in md and "**Protocol.**" in md
    rows = (out / "results.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + len(CELLS)
    assert (out / "bars.png").read_bytes()[:4] == b"\x89PNG"
    assert len(list(Path(datasets).glob("can_3demos_pybullet_*.h5"))) == 1  # one dataset shared by all cells


def _wait(pred, timeout, proc):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if pred():
            return True
        if proc.poll() is not None:
            return False
        time.sleep(0.2)
    return False


def test_sigkill_mid_cell_then_resume(tmp_path, datasets):
    """Kill the runner (SIGKILL, no clean-up) while a cell runs; the re-run finishes the sweep,
    redoes no finished cell and loses none."""
    out = tmp_path / "out"
    proc = subprocess.Popen(
        _cmd(out, datasets, workers=2), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )

    def done_cells():
        return sorted(p.parent.parent.name for p in out.glob("cells/*/seed0/done"))

    def mid_cell():  # at least one finished cell, and one started (config.json) but not finished
        started = {p.parent.parent.name for p in out.glob("cells/*/seed0/config.json")}
        return len(done_cells()) >= 1 and len(started - set(done_cells())) >= 1

    try:
        ok = _wait(mid_cell, 480, proc)
        assert ok, f"the sweep never reached a mid-cell state (rc={proc.poll()})"
        os.kill(proc.pid, signal.SIGKILL)  # the runner only: its workers must die with it
        proc.wait(30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    finished = done_cells()
    interrupted = {p.parent.parent.name for p in out.glob("cells/*/seed0/config.json")} - set(finished)
    assert interrupted, "the kill should land mid-cell"
    assert 1 <= len(finished) < len(CELLS)
    stamps = {c: (out / "cells" / c / "seed0" / "done").stat().st_mtime_ns for c in finished}
    evals = {c: (out / "cells" / c / "seed0" / "eval.json").read_text() for c in finished}
    time.sleep(1.0)
    r = subprocess.run(_cmd(out, datasets, workers=2), cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert done_cells() == sorted(CELLS)
    for c in finished:  # not redone, not lost
        d = out / "cells" / c / "seed0"
        assert d.joinpath("done").stat().st_mtime_ns == stamps[c]
        assert d.joinpath("eval.json").read_text() == evals[c]
        assert '"attempts": 1' in d.joinpath("attempts.json").read_text()
    for c in interrupted:  # the cells in flight at the kill were run again (resumed)
        assert '"attempts": 2' in (out / "cells" / c / "seed0" / "attempts.json").read_text()
    assert len((out / "results.csv").read_text().strip().splitlines()) == 1 + len(CELLS)
