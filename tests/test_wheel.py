"""The built wheel installs in a clean venv and runs from outside the repository
(``benchmarks/bench_wheel.py``: build, content checks, install with --no-deps, doctor, tasks)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_wheel_builds_installs_and_runs(tmp_path):
    out = tmp_path / "wheel.json"
    r = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_wheel.py"), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
    )
    res = json.loads(out.read_text())
    assert r.returncode == 0 and res["ok"], r.stdout[-3000:] + r.stderr[-3000:]
