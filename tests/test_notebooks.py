"""Every notebook executes top to bottom (jupytext percent script -> notebook -> nbclient) with the
small CI budget ``SPHINX_LAB_NB_BUDGET=smoke``, and the notebooks are committed without outputs.

Notebooks are stored only as jupytext percent scripts (``notebooks/NN_name.py``); open one in
Jupyter with the jupytext extension, or convert it with ``jupytext --to notebook notebooks/01_tour.py``.
A notebook that fails to import a module of the project fails its test (nothing is skipped).
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NB_DIR = ROOT / "notebooks"

# notebook -> uses a simulator (those run only without `-m "not sim"`)
NOTEBOOKS = {
    "01_tour.py": False,
    "02_tasks_and_demos.py": True,
    "03_hybrid_episode.py": True,
    "04_salient_points.py": True,
    "05_waypoint_transformer.py": True,
    "06_temporal_augmentation.py": True,
    "07_ablation_tables.py": True,
    "08_dense_policy.py": True,
    "09_hybrid_execution.py": True,
    "10_why_waypoints.py": True,
    "11_why_sphinx_generalizes.py": True,
}

CELL_TIMEOUT_S = 600
"""Per-cell cap of nbclient, a safety net on a loaded CI machine (each notebook targets <= 5 min on 2 cores)."""


def test_every_notebook_is_listed():
    on_disk = sorted(p.name for p in NB_DIR.glob("[0-9][0-9]_*.py"))
    assert on_disk == sorted(NOTEBOOKS), "tests/test_notebooks.py NOTEBOOKS must list every notebook"


@pytest.mark.parametrize("name", sorted(NOTEBOOKS))
def test_notebook_is_a_clean_percent_script(name):
    """Readable diffs: a jupytext percent script, no outputs, no paired .ipynb with outputs."""
    import jupytext

    path = NB_DIR / name
    text = path.read_text()
    assert "format_name: percent" in text and "# %%" in text
    nb = jupytext.read(path)
    assert nb.cells[0].cell_type == "markdown" and "Learning goal" in nb.cells[0].source
    assert sum(c.cell_type == "code" for c in nb.cells) >= 3
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code")
    paired = path.with_suffix(".ipynb")
    if paired.exists():
        saved = json.loads(paired.read_text())
        assert all(not c.get("outputs") for c in saved["cells"]), f"{paired.name} is committed with outputs"


def _tracked_ipynb_have_no_outputs():
    r = subprocess.run(["git", "ls-files", "*.ipynb"], cwd=ROOT, capture_output=True, text=True)
    return [f for f in r.stdout.split() if any(c.get("outputs") for c in json.loads((ROOT / f).read_text())["cells"])]


def test_no_committed_notebook_outputs():
    assert _tracked_ipynb_have_no_outputs() == []


def execute_notebook(path: Path, workdir: Path, budget: str = "smoke", solutions: bool = False):
    """Execute ``path`` (a percent script) in a fresh kernel with cwd = repo root; returns the notebook.

    ``solutions`` sets ``SPHINX_LAB_NB_SOLUTIONS=1``: the exercise cells use ``exercises/solutions/``.
    """
    import jupytext
    import nbclient

    nb = jupytext.read(path)
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    env_keep = {
        k: os.environ.get(k) for k in ("SPHINX_LAB_NB_BUDGET", "SPHINX_LAB_NB_OUT", "SPHINX_LAB_NB_SOLUTIONS", "MPLBACKEND")
    }
    os.environ.pop("MPLBACKEND", None)  # let ipykernel use its inline backend (figures become PNG outputs)
    os.environ.update(
        SPHINX_LAB_NB_BUDGET=budget, SPHINX_LAB_NB_OUT=str(workdir), SPHINX_LAB_NB_SOLUTIONS="1" if solutions else "0"
    )
    try:
        client = nbclient.NotebookClient(
            nb, timeout=CELL_TIMEOUT_S, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}
        )
        client.execute()
    finally:
        for k, v in env_keep.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return nb


@pytest.fixture(scope="session")
def nb_out(tmp_path_factory):
    """One SPHINX_LAB_NB_OUT for the session: notebooks 05-06 share their generated dataset, as in class."""
    return tmp_path_factory.mktemp("nb_out")


def _run(name, tmp_path, solutions=False):
    nb = execute_notebook(NB_DIR / name, tmp_path, solutions=solutions)
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors
    return nb


def _text(nb) -> str:
    out = []
    for c in nb.cells:
        for o in c.get("outputs", []):
            if o.get("output_type") == "stream":
                out.append(o.get("text", ""))
            elif "data" in o and "text/plain" in o["data"]:
                out.append(o["data"]["text/plain"])
    return "\n".join(out)


def _images(nb) -> int:
    return sum("image/png" in o.get("data", {}) for c in nb.cells for o in c.get("outputs", []))


def test_notebook_01_tour(nb_out):
    nb = _run("01_tour.py", nb_out)
    text = _text(nb)
    assert "budget: smoke" in text
    assert "k per waypoint" in text or "steps per waypoint k" in text
    assert _images(nb) >= 2


@pytest.mark.sim
@pytest.mark.parametrize("name", [n for n in sorted(NOTEBOOKS) if NOTEBOOKS[n]])
def test_notebook_executes(name, nb_out):
    nb = _run(name, nb_out)
    assert _images(nb) >= 1, f"{name} drew no figure"
    text = _text(nb)
    assert "budget: smoke" in text
    for ex in EXERCISES_IN.get(name, []):  # the blank stubs fail their check inside the notebook, which goes on
        assert f"NOT YET: check_{ex} failed" in text


EXERCISES_IN = {
    "03_hybrid_episode.py": ["linear_step"],
    "04_salient_points.py": ["soft_salient_target"],
    "05_waypoint_transformer.py": ["offset_loss", "topk_readout"],
    "06_temporal_augmentation.py": ["temporal_aug_indices"],
    "11_why_sphinx_generalizes.py": ["orbit_eye"],
}


@pytest.mark.sim
def test_notebook_03_with_solutions(nb_out):
    """With SPHINX_LAB_NB_SOLUTIONS=1 the exercise passes and the replay uses the solution."""
    text = _text(_run("03_hybrid_episode.py", nb_out, solutions=True))
    assert "PASS linear_step" in text and "using the solution" in text
    assert "max difference to the recorded commands" in text
