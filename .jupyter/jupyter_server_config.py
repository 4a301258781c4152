"""Jupyter configuration of sphinx-lab's notebooks, used by ``make lab`` (``jupyter lab --config=...``).

* The server's root is the repository (the exercises in ``exercises/`` are a click away) and
  JupyterLab opens on ``notebooks/``.
* jupytext's contents manager is on, so the percent scripts ``notebooks/NN_name.py`` are notebooks
  (``notebooks/jupytext.toml`` pairs each with its ``.ipynb``), and JupyterLab opens ``.py`` files
  as notebooks by default (``lab/settings/overrides.json``: default viewer "Jupytext Notebook";
  right-click > Open With > Editor for the text view).
* Datasets and runs written by the notebooks go to ``runs/notebooks/`` in the repository, as when
  they run from its root (``SPHINX_LAB_NB_OUT``; a kernel starts in the notebook's own folder).
"""

import os
from pathlib import Path

_HERE = Path(__file__).resolve().parent
_REPO = _HERE.parent

c = get_config()  # noqa: F821 - provided by traitlets when it loads this file

c.ServerApp.root_dir = str(_REPO)
c.ServerApp.jpserver_extensions.update({"jupyterlab_jupytext": True})
c.LabApp.default_url = "/lab/tree/notebooks"
c.LabApp.app_settings_dir = str(_HERE / "lab" / "settings")

os.environ.setdefault("SPHINX_LAB_NB_OUT", str(_REPO / "runs" / "notebooks"))
