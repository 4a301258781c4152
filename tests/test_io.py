"""sphinx_lab.io: atomic writes, JSON conversion, and advisory file locks across processes."""

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from sphinx_lab import io
from sphinx_lab.errors import LockError, SphinxLabError


def _leftovers(folder: Path, name: str):
    return [p.name for p in folder.iterdir() if p.name != name]


def test_atomic_write_replaces_and_leaves_nothing_else(tmp_path):
    p = tmp_path / "sub" / "a.txt"  # the folder is created
    io.write_text(p, "one")
    io.write_text(p, "two")
    assert p.read_text() == "two"
    assert _leftovers(p.parent, "a.txt") == []


def test_atomic_write_failure_keeps_old_content_and_removes_temp(tmp_path):
    p = tmp_path / "a.json"
    io.write_json(p, {"v": 1})

    def half_then_crash(f):
        f.write('{"v": 2, "trunc')
        raise RuntimeError("writer died")

    with pytest.raises(RuntimeError, match="writer died"):
        io.atomic_write(p, half_then_crash)
    assert io.read_json(p) == {"v": 1}  # the reader never sees the half-written file
    assert _leftovers(tmp_path, "a.json") == []  # and no temp file is left behind
    assert not io.tmp_path(p).exists()


def test_atomic_path_failure_on_a_new_file(tmp_path):
    p = tmp_path / "ckpt.bin"
    with pytest.raises(KeyboardInterrupt):
        with io.atomic_path(p) as tmp:
            tmp.write_bytes(b"partial")
            raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []
    with io.atomic_path(p) as tmp:
        assert tmp.parent == p.parent and tmp != p  # same folder: os.replace is atomic
        tmp.write_bytes(b"full")
    assert p.read_bytes() == b"full" and _leftovers(tmp_path, "ckpt.bin") == []


@dataclass
class _Inner:
    where: Path
    shape: tuple = (2, 3)


@dataclass
class _Outer:
    name: str
    inner: _Inner
    values: np.ndarray = field(default_factory=lambda: np.arange(3, dtype=np.int64))


def test_to_jsonable_round_trips_numpy_dataclasses_and_paths(tmp_path):
    obj = {
        "f32": np.float32(0.25),
        "f64": np.float64(1.5),
        "i": np.int64(7),
        "u8": np.uint8(200),
        "b": np.bool_(True),
        "arr": np.array([[1.0, 2.5], [3.0, -4.0]], np.float32),
        "path": Path("/tmp/x.h5"),
        "tuple": (1, np.int32(2)),
        "cfg": _Outer("run", _Inner(Path("data/can.h5"))),
    }
    expected = {
        "f32": 0.25,
        "f64": 1.5,
        "i": 7,
        "u8": 200,
        "b": True,
        "arr": [[1.0, 2.5], [3.0, -4.0]],
        "path": "/tmp/x.h5",
        "tuple": [1, 2],
        "cfg": {"name": "run", "inner": {"where": "data/can.h5", "shape": [2, 3]}, "values": [0, 1, 2]},
    }
    assert io.to_jsonable({3: "a", np.int64(4): "b"}) == {"3": "a", "4": "b"}  # keys become strings
    plain = io.to_jsonable(obj)
    assert json.loads(json.dumps(plain)) == expected  # plain JSON types only: the stdlib encoder accepts it
    assert type(plain["i"]) is int and type(plain["b"]) is bool and type(plain["f32"]) is float
    with pytest.raises(TypeError):
        json.dumps(obj)  # (the raw object is not JSON-able: the conversion does the work)
    io.write_json(tmp_path / "o.json", obj)  # write_json converts on the way out
    assert io.read_json(tmp_path / "o.json") == expected
    text = io.dumps({"b": 1, "a": np.float32(2.0)})
    assert text.index('"a"') < text.index('"b"')  # keys sorted: stable files


def test_write_json_converts_keys(tmp_path):
    io.write_json(tmp_path / "k.json", {3: "a", "b": 1, np.int64(4): "c"})
    assert io.read_json(tmp_path / "k.json") == {"3": "a", "b": 1, "4": "c"}


LOCK_HOLDER = r"""
import sys, time
from sphinx_lab.io import file_lock
with file_lock(sys.argv[1], "the test sweep"):
    print("locked", flush=True)
    time.sleep(600)
"""

LOCK_TRY = r"""
import sys
from sphinx_lab.errors import LockError
from sphinx_lab.io import file_lock
try:
    with file_lock(sys.argv[1], "the test sweep"):
        print("acquired", flush=True)
except LockError as e:
    print("LockError:", e, flush=True)
"""


def _start_holder(lock: Path) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", LOCK_HOLDER, str(lock)], stdout=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    line = ""
    while time.time() < deadline and not line:
        line = proc.stdout.readline().strip()
    assert line == "locked", f"the holder process did not take the lock (got {line!r})"
    return proc


def test_file_lock_second_holder_in_another_process_gets_lock_error(tmp_path):
    lock = tmp_path / "sweep.lock"
    proc = _start_holder(lock)
    try:
        with pytest.raises(LockError) as ei:
            with io.file_lock(lock, "the test sweep"):
                pass
        msg = str(ei.value)
        assert f"pid {proc.pid}" in msg and "the test sweep" in msg and str(lock) in msg
        assert isinstance(ei.value, SphinxLabError)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    # the holder died without releasing anything: the lock is free (no stale lock)
    with io.file_lock(lock, "the test sweep"):
        assert lock.read_text().strip() == str(os.getpid())  # the lock file names the new holder


def test_file_lock_held_here_blocks_another_process(tmp_path):
    lock = tmp_path / "gen.lock"
    with io.file_lock(lock, "the test sweep"):
        r = subprocess.run([sys.executable, "-c", LOCK_TRY, str(lock)], capture_output=True, text=True, timeout=120)
        assert r.stdout.startswith("LockError:") and f"pid {os.getpid()}" in r.stdout, r.stdout + r.stderr
    r = subprocess.run([sys.executable, "-c", LOCK_TRY, str(lock)], capture_output=True, text=True, timeout=120)
    assert r.stdout.strip() == "acquired", r.stdout + r.stderr  # released when the block ends
