"""Every notebook's ``.py``/``.ipynb`` pair is committed in sync and without outputs.

The check is ``scripts/check_notebooks.py`` (``make notebooks-sync`` re-syncs); these tests run the
same function on the repository, then on a temporary copy broken on purpose (a missing, stale or
executed ``.ipynb``), where it must fail and say which file and why.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NB_DIR = ROOT / "notebooks"
SCRIPT = ROOT / "scripts" / "check_notebooks.py"


def _load_check():
    spec = importlib.util.spec_from_file_location("sphinx_lab_check_notebooks", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


cn = _load_check()


@pytest.fixture
def nb_copy(tmp_path):
    """A copy of notebooks/ (the .py, the .ipynb and jupytext.toml) to break."""
    dst = tmp_path / "notebooks"
    shutil.copytree(NB_DIR, dst, ignore=shutil.ignore_patterns(".ipynb_checkpoints", "__pycache__", "runs"))
    cn.sync(dst, force=True)  # start from a synced state, whatever the working tree holds right now
    assert cn.check(dst) == []
    return dst


def _ipynb(nb_dir: Path, stem: str = "01_tour") -> Path:
    return nb_dir / f"{stem}.ipynb"


def test_repository_pairs_are_in_sync_without_outputs():
    problems = cn.check(NB_DIR)
    assert problems == [], "notebook pairs need a re-sync (make notebooks-sync):\n" + "\n".join(problems)


def test_every_notebook_has_a_pair():
    sources = cn.notebook_sources(NB_DIR)
    assert len(sources) >= 7
    assert sorted(p.stem for p in NB_DIR.glob("*.ipynb")) == sorted(p.stem for p in sources)


def test_pairs_point_back_to_the_py():
    """The .ipynb metadata pairs it with the percent script, so saving it under jupytext writes both."""
    for py in cn.notebook_sources(NB_DIR):
        meta = json.loads(py.with_suffix(".ipynb").read_text())["metadata"]
        assert meta["jupytext"]["formats"] == "ipynb,py:percent", py.name
        assert meta["kernelspec"]["name"] == "python3", py.name


def test_a_copy_is_in_sync(nb_copy):
    assert cn.check(nb_copy) == []


def test_unpaired_py_header_fails_and_sync_changes_only_that_line(nb_copy):
    """A .py whose header says `formats: py:percent`: JupyterLab could not save its .ipynb."""
    py = nb_copy / "01_tour.py"
    paired = py.read_text()
    py.write_text(paired.replace("formats: ipynb,py:percent", "formats: py:percent", 1))
    (problem,) = cn.check(nb_copy)
    assert "01_tour.py: its jupytext header says formats: py:percent" in problem
    assert cn.sync(nb_copy) == [py]
    assert py.read_text() == paired
    assert cn.check(nb_copy) == []


def test_missing_ipynb_fails(nb_copy):
    _ipynb(nb_copy).unlink()
    problems = cn.check(nb_copy)
    assert len(problems) == 1 and "01_tour.ipynb: missing" in problems[0]


def test_stale_ipynb_fails(nb_copy):
    """The .py was edited after the last sync: one changed line in one cell."""
    py = nb_copy / "01_tour.py"
    text = py.read_text()
    marker = "# %% [markdown]\n"
    i = text.index(marker, text.index(marker) + 1)  # the second markdown cell
    py.write_text(text[: i + len(marker)] + "# An extra line written after the last sync.\n" + text[i + len(marker) :])
    problems = cn.check(nb_copy)
    assert len(problems) == 1 and "01_tour.ipynb: out of sync with 01_tour.py" in problems[0]
    assert "differs (source)" in problems[0]


def test_added_cell_is_stale(nb_copy):
    py = nb_copy / "02_tasks_and_demos.py"
    py.write_text(py.read_text() + "\n# %%\nprint('one more cell')\n")
    (problem,) = cn.check(nb_copy)
    assert "02_tasks_and_demos.ipynb: out of sync" in problem and "cells" in problem


def _execute_first_code_cell(path: Path, execution_count=1, outputs=True):
    nb = json.loads(path.read_text())
    cell = next(c for c in nb["cells"] if c["cell_type"] == "code")
    cell["execution_count"] = execution_count
    if outputs:
        cell["outputs"] = [{"output_type": "stream", "name": "stdout", "text": ["hello\n"]}]
    path.write_text(json.dumps(nb, indent=1))


def test_ipynb_with_outputs_fails(nb_copy):
    _execute_first_code_cell(_ipynb(nb_copy, "03_hybrid_episode"))
    (problem,) = cn.check(nb_copy)
    assert "03_hybrid_episode.ipynb: committed with outputs" in problem


def test_ipynb_with_an_execution_count_only_fails(nb_copy):
    _execute_first_code_cell(_ipynb(nb_copy), outputs=False)
    (problem,) = cn.check(nb_copy)
    assert "01_tour.ipynb: committed with outputs or execution counts" in problem


def test_orphan_ipynb_fails(nb_copy):
    shutil.copy(_ipynb(nb_copy), nb_copy / "scratch.ipynb")
    (problem,) = cn.check(nb_copy)
    assert "scratch.ipynb: no scratch.py" in problem


def test_all_problems_are_listed(nb_copy):
    _ipynb(nb_copy, "01_tour").unlink()
    _execute_first_code_cell(_ipynb(nb_copy, "04_salient_points"))
    py = nb_copy / "05_waypoint_transformer.py"
    py.write_text(py.read_text() + "\n# %%\nx = 1\n")
    problems = cn.check(nb_copy)
    assert len(problems) == 3
    assert [p.split(":")[0] for p in problems] == [
        "notebooks/01_tour.ipynb",
        "notebooks/04_salient_points.ipynb",
        "notebooks/05_waypoint_transformer.ipynb",
    ]


def test_sync_repairs_and_is_idempotent(nb_copy):
    _ipynb(nb_copy).unlink()
    _execute_first_code_cell(_ipynb(nb_copy, "04_salient_points"))
    py = nb_copy / "05_waypoint_transformer.py"
    py.write_text(py.read_text() + "\n# %%\nx = 1\n")
    before = json.loads(_ipynb(nb_copy, "05_waypoint_transformer").read_text())
    changed = cn.sync(nb_copy, force=True)
    assert sorted(p.name for p in changed) == ["01_tour.ipynb", "04_salient_points.ipynb", "05_waypoint_transformer.ipynb"]
    assert cn.check(nb_copy) == []
    assert cn.sync(nb_copy) == []  # nothing left to write
    after = json.loads(_ipynb(nb_copy, "05_waypoint_transformer").read_text())
    assert [c["id"] for c in after["cells"][: len(before["cells"])]] == [c["id"] for c in before["cells"]]


def test_repository_ipynb_are_byte_identical_to_a_fresh_sync(nb_copy):
    """What is committed is exactly what `make notebooks-sync` writes (no hand-made differences)."""
    assert cn.sync(nb_copy) == []


def test_sync_keeps_an_ipynb_edited_after_its_py(nb_copy):
    """An .ipynb edited in VS Code or Colab (newer than its .py) is not overwritten without --force."""
    path = _ipynb(nb_copy)
    nb = json.loads(path.read_text())
    nb["cells"][0]["source"] = ["# edited in Colab\n"]
    path.write_text(json.dumps(nb, indent=1))
    py_time = (nb_copy / "01_tour.py").stat().st_mtime
    os.utime(path, (py_time + 60, py_time + 60))
    with pytest.raises(cn.NewerNotebookError, match="01_tour.ipynb: edited after the .py"):
        cn.sync(nb_copy)
    assert "edited in Colab" in path.read_text()
    cn.sync(nb_copy, force=True)
    assert cn.check(nb_copy) == []


def test_sync_leaves_no_ipynb_newer_than_its_py(nb_copy):
    """A newer .ipynb makes jupytext compare the pair's texts on opening (and fail on the .py header)."""
    path, py = _ipynb(nb_copy), nb_copy / "01_tour.py"
    t = py.stat().st_mtime
    os.utime(path, (t + 60, t + 60))  # in sync, but newer
    cn.sync(nb_copy)
    assert path.stat().st_mtime <= py.stat().st_mtime


def _cli(*args):
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=120)


def test_cli_exit_codes(nb_copy):
    ok = _cli("--dir", str(nb_copy))
    assert ok.returncode == 0, ok.stderr
    assert "pairs in sync" in ok.stdout
    _ipynb(nb_copy).unlink()
    _execute_first_code_cell(_ipynb(nb_copy, "04_salient_points"))
    bad = _cli("--dir", str(nb_copy))
    assert bad.returncode == 1
    assert "2 problem(s)" in bad.stderr
    assert "01_tour.ipynb: missing" in bad.stderr and "04_salient_points.ipynb: committed with outputs" in bad.stderr
    assert "make notebooks-sync" in bad.stderr
    fixed = _cli("--dir", str(nb_copy), "--sync")
    assert fixed.returncode == 0, fixed.stderr
    assert _cli("--dir", str(nb_copy)).returncode == 0
