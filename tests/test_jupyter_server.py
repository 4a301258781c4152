"""A headless Jupyter server with the repository's config serves the percent scripts as notebooks.

``make lab`` runs ``jupyter lab --config=.jupyter/jupyter_server_config.py``. These tests start the
same config in a subprocess (127.0.0.1, a free port, a token, a private Jupyter config/runtime dir)
on a copy of the repository's notebook files, talk to its REST API, and shut it down.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import secrets
import shutil
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

pytest.importorskip("jupyter_server")
pytest.importorskip("jupytext")

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / ".jupyter" / "jupyter_server_config.py"
START_TIMEOUT_S = 90
REQUEST_TIMEOUT_S = 30
STOP_TIMEOUT_S = 20

pytestmark = pytest.mark.slow


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    def __init__(self, url: str, token: str, log: Path):
        self.url, self.token, self.log = url, token, log

    def request(self, method: str, path: str, body=None):
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.url + path, data=data, method=method)
        req.add_header("Authorization", f"token {self.token}")
        if data is not None:
            req.add_header("Content-Type", "application/json")
        with urllib.request.urlopen(req, timeout=REQUEST_TIMEOUT_S) as resp:
            raw = resp.read()
            return resp.status, raw

    def json(self, method: str, path: str, body=None):
        status, raw = self.request(method, path, body)
        return status, json.loads(raw)


@contextlib.contextmanager
def jupyter(root: Path, tmp: Path, module: str = "jupyter_server"):
    """Start ``python -m <module>`` with the repository's config on ``root``; yield a :class:`Server`."""
    token = secrets.token_hex(16)
    port = _free_port()
    env = dict(os.environ)
    for var, sub in (("JUPYTER_CONFIG_DIR", "config"), ("JUPYTER_RUNTIME_DIR", "runtime"), ("JUPYTER_DATA_DIR", "data")):
        env[var] = str(tmp / "jupyter" / sub)  # no user-level config or state leaks in or out
    env.pop("JUPYTER_TOKEN", None)
    cmd = [
        sys.executable, "-m", module,
        f"--config={CONFIG}",
        f"--ServerApp.root_dir={root}",
        "--ServerApp.ip=127.0.0.1",
        f"--ServerApp.port={port}",
        "--ServerApp.port_retries=0",
        f"--IdentityProvider.token={token}",
        "--ServerApp.open_browser=False",
    ]  # fmt: skip
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        cmd.append("--allow-root")
    log = tmp / f"{module}.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env, cwd=root)
    server = Server(f"http://127.0.0.1:{port}", token, log)
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            if proc.poll() is not None:
                pytest.fail(f"the Jupyter server exited with {proc.returncode}:\n{log.read_text()[-4000:]}")
            try:
                if server.request("GET", "/api/status")[0] == 200:
                    break
            except (urllib.error.URLError, ConnectionError, OSError):
                pass
            if time.monotonic() > deadline:
                pytest.fail(f"the Jupyter server did not answer within {START_TIMEOUT_S} s:\n{log.read_text()[-4000:]}")
            time.sleep(0.3)
        yield server
    finally:
        try:
            server.request("POST", "/api/shutdown")
        except (urllib.error.URLError, ConnectionError, OSError):
            pass
        try:
            proc.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)


def _check_notebooks():
    spec = importlib.util.spec_from_file_location("sphinx_lab_check_notebooks", ROOT / "scripts" / "check_notebooks.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture
def root(tmp_path):
    """A copy of what the server needs: the jupytext configs, notebooks/ and one exercise stub."""
    dst = tmp_path / "repo"
    shutil.copytree(ROOT / "notebooks", dst / "notebooks", ignore=shutil.ignore_patterns(".ipynb_checkpoints", "runs"))
    (dst / "exercises").mkdir()
    shutil.copy(ROOT / "exercises" / "linear_step.py", dst / "exercises" / "linear_step.py")
    shutil.copy(ROOT / "jupytext.toml", dst / "jupytext.toml")
    _check_notebooks().sync(dst / "notebooks", force=True)  # the state `make notebooks-sync` leaves
    return dst


def test_server_serves_percent_script_as_notebook(root, tmp_path):
    with jupyter(root, tmp_path) as server:
        status, model = server.json("GET", "/api/contents/notebooks/01_tour.py?type=notebook&content=1")
        assert status == 200
        assert model["type"] == "notebook" and model["format"] == "json"
        cells = model["content"]["cells"]
        assert cells and cells[0]["cell_type"] == "markdown" and "Learning goal" in "".join(cells[0]["source"])
        assert sum(c["cell_type"] == "code" for c in cells) >= 3
        assert all(not c.get("outputs") for c in cells if c["cell_type"] == "code")
        assert model["content"]["metadata"]["kernelspec"]["name"] == "python3"

        # The paired .ipynb opens to the same cells.
        _, paired = server.json("GET", "/api/contents/notebooks/01_tour.ipynb?type=notebook&content=1")
        assert [c["source"] for c in paired["content"]["cells"]] == [c["source"] for c in cells]

        # Saving the .ipynb writes its .py too (jupytext pairing), and the pair stays in sync.
        nb = paired["content"]
        nb["cells"][0]["source"] += "\n\nAdded in JupyterLab."
        status, _ = server.json(
            "PUT", "/api/contents/notebooks/01_tour.ipynb", {"type": "notebook", "format": "json", "content": nb}
        )
        assert status == 200
        assert "Added in JupyterLab." in (root / "notebooks" / "01_tour.py").read_text()
        assert _check_notebooks().check(root / "notebooks") == []

        # A plain Python file (an exercise stub) opened as a notebook and saved keeps its exact text.
        stub = root / "exercises" / "linear_step.py"
        before = stub.read_text()
        _, ex = server.json("GET", "/api/contents/exercises/linear_step.py?type=notebook&content=1")
        assert ex["type"] == "notebook"
        status, _ = server.json(
            "PUT", "/api/contents/exercises/linear_step.py", {"type": "notebook", "format": "json", "content": ex["content"]}
        )
        assert status == 200
        assert stub.read_text() == before


def test_jupyterlab_opens_py_as_notebook_by_default(root, tmp_path):
    """With JupyterLab installed (the [notebooks] extra), .py files open with jupytext's notebook viewer."""
    pytest.importorskip("jupyterlab")
    with jupyter(root, tmp_path, module="jupyterlab") as server:
        _, settings = server.json("GET", "/lab/api/settings/@jupyterlab/docmanager-extension:plugin")
        viewers = settings["schema"]["properties"]["defaultViewers"]["default"]
        assert viewers.get("python") == "Jupytext Notebook"
        _, page = server.request("GET", "/lab")
        assert b"jupyterlab-jupytext" in page, "jupytext's JupyterLab extension is not installed"
        assert "/lab/tree/notebooks" in server.log.read_text()
