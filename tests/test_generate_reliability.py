"""Issue 15, items 1, 2, 3 and 8 (generate part): one writer per file, readers that hold the
file open, a full disk, and bad `generate` input that fails before anything is created."""

import json
import os
import subprocess
import sys
import textwrap
import time

import h5py
import pytest

from sphinx_lab import generate, tasks
from sphinx_lab.cli import main
from sphinx_lab.data.reader import HybridDataset
from sphinx_lab.data.synthetic import synthetic_episode
from sphinx_lab.data.writer import DatasetWriter, writer_lock_path
from sphinx_lab.errors import BackendError, ConfigError, LockError

PY = sys.executable
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def _writer(path, **kw):
    return DatasetWriter(str(path), task="synthetic", task_spec_hash="h", backend="synthetic", **kw)


def _ep(seed, **kw):
    return synthetic_episode(seed, num_points=256, wrist=32, **kw)


def _wait_line(proc, text, timeout=120):
    deadline = time.time() + timeout
    while time.time() < deadline:
        line = proc.stdout.readline()
        if text in line:
            return line
        if not line and proc.poll() is not None:
            break
    raise AssertionError(f"no {text!r} from the helper process (rc {proc.poll()}): {proc.stderr.read()}")


# ---- 1. one writer per file ---------------------------------------------------------------------

HOLDER = textwrap.dedent("""
    import sys, time
    from sphinx_lab import tasks
    from sphinx_lab.data.writer import DatasetWriter
    spec = tasks.get("can")
    w = DatasetWriter(sys.argv[1], task="can", task_spec_hash=spec.spec_hash(), backend="pybullet", lock=True)
    print("ready", flush=True)
    time.sleep(float(sys.argv[2]))
""")


def test_second_generate_on_the_same_out_fails_at_once_naming_the_pid(tmp_path):
    out = tmp_path / "same.h5"
    holder = subprocess.Popen(
        [PY, "-c", HOLDER, str(out), "120"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV
    )
    try:
        _wait_line(holder, "ready")
        t0 = time.time()
        r = subprocess.run(
            [
                PY,
                "-m",
                "sphinx_lab",
                "generate",
                "--task",
                "can",
                "--backend",
                "pybullet",
                "--episodes",
                "2",
                "--out",
                str(out),
                "--no-progress",
            ],
            capture_output=True,
            text=True,
            timeout=300,
            env=ENV,
        )
        assert r.returncode == 2, r.stderr
        assert f"pid {holder.pid}" in r.stderr and "in use" in r.stderr and "Traceback" not in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1
        assert time.time() - t0 < 60  # at once: nothing was simulated
        assert len(HybridDataset(str(out))) == 0 and not os.path.exists(str(out) + ".attempts.json")
    finally:
        holder.kill()
        holder.wait()


def test_two_writers_in_one_process_and_lock_lifetime(tmp_path):
    p = tmp_path / "d.h5"
    with _writer(p, lock=True) as w:
        with pytest.raises(LockError, match=f"pid {os.getpid()}"):
            _writer(p, lock=True)
        with pytest.raises(LockError):  # a plain writer takes the lock per operation
            _writer(p).append(_ep(5))
        w.append(_ep(0))
    with _writer(p, lock=True) as w2:  # released on close
        w2.append(_ep(1))
    assert HybridDataset(str(p)).names == ["ep_000000", "ep_000001"]


# ---- 2. a reader that holds the file open -------------------------------------------------------

READER = textwrap.dedent("""
    import sys, time, h5py
    f = h5py.File(sys.argv[1], sys.argv[2])
    print("open", flush=True)
    time.sleep(float(sys.argv[3]))
    f.close()
    print("closed", flush=True)
""")


def test_writer_waits_for_a_reader_that_holds_the_file_and_loses_nothing(tmp_path, capfd):
    p = tmp_path / "d.h5"
    w = _writer(p, poll_s=0.1)
    w.append(_ep(0))
    reader = subprocess.Popen([PY, "-c", READER, str(p), "r", "3"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_line(reader, "open")
    t0 = time.time()
    w.append(_ep(1))  # today: BlockingIOError, and the episode is lost
    assert time.time() - t0 > 1.0
    reader.wait()
    assert "waiting:" in capfd.readouterr().err
    ds = HybridDataset(str(p))
    assert [m["seed"] for m in ds.meta] == [0, 1]
    ds.validate()


def test_writer_with_a_wait_timeout_fails_cleanly(tmp_path):
    p = tmp_path / "d.h5"
    w = _writer(p, poll_s=0.05, wait_timeout=0.5)
    reader = subprocess.Popen([PY, "-c", READER, str(p), "r", "20"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_line(reader, "open")
        with pytest.raises(LockError, match="held open by another process"):
            w.append(_ep(0))
    finally:
        reader.kill()
        reader.wait()
    w.append(_ep(0))
    assert len(HybridDataset(str(p))) == 1


def test_reader_waits_while_a_writer_holds_the_file(tmp_path):
    p = tmp_path / "d.h5"
    _writer(p).append(_ep(0))
    holder = subprocess.Popen([PY, "-c", READER, str(p), "a", "1.5"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_line(holder, "open")
    ds = HybridDataset(str(p))  # today: "cannot be opened as HDF5 ... truncated or corrupt"
    holder.wait()
    assert len(ds) == 1


# ---- 3. a full disk -----------------------------------------------------------------------------

FILLER = textwrap.dedent("""
    import sys
    import sphinx_lab.data.writer as F
    from sphinx_lab.data.synthetic import synthetic_episode
    from sphinx_lab.errors import SphinxLabError
    if sys.argv[2] == "no-precheck":  # as if the estimate were wrong: HDF5 itself hits EFBIG
        F.ensure_space = F.reserve_space = lambda *a, **k: None
    try:
        w = F.DatasetWriter(sys.argv[1], task="synthetic", task_spec_hash="h", backend="synthetic")
        for i in range(1000):
            w.append(synthetic_episode(i, num_points=256, wrist=32))
            print("committed", i, flush=True)
    except SphinxLabError as e:   # what the CLI does
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
""")


def _fill(path, mode, kib=1500):
    return subprocess.run(
        ["bash", "-c", f'ulimit -f {kib}; exec "$0" -c "$1" "$2" "$3"', PY, FILLER, str(path), mode],
        capture_output=True,
        text=True,
        timeout=300,
        env=ENV,
    )


def _resume_and_check(path, committed_before):
    w = _writer(path)
    seeds = w.committed_seeds()
    assert seeds == list(range(committed_before))  # every committed episode survived
    w.append(_ep(10_000))
    w.append(_ep(10_001))
    ds = HybridDataset(str(path))
    ds.validate()
    assert [m["seed"] for m in ds.meta] == seeds + [10_000, 10_001]
    with h5py.File(path, "r") as f:
        assert sorted(f["episodes"]) == sorted(ds.names)  # no leftover groups


def test_file_size_limit_stops_with_one_clear_line_and_resume_appends(tmp_path):
    p = tmp_path / "d.h5"
    r = _fill(p, "precheck")
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "ulimit -f" in err[0] and "Traceback" not in r.stderr
    n = r.stdout.count("committed")
    assert n >= 2
    assert os.path.getsize(p) <= 1500 * 1024
    _resume_and_check(p, n)


def test_hdf5_hitting_efbig_mid_commit_leaves_a_file_the_next_run_recovers(tmp_path):
    p = tmp_path / "d.h5"
    r = _fill(p, "no-precheck")
    assert r.returncode != 0
    assert "DiskFullError" in r.stderr or "error: " in r.stderr
    n = r.stdout.count("committed")
    assert n >= 2
    _resume_and_check(p, n)  # today: KeyError: Couldn't delete link


def test_uncommitted_groups_from_an_interrupted_commit_do_not_block_a_resume(tmp_path):
    p = tmp_path / "d.h5"
    w = _writer(p)
    w.append(_ep(0))
    w.append(_ep(1))
    with h5py.File(p, "a") as f:  # killed after the move, before `committed` was updated; and a .pending
        f.copy(f["episodes/ep_000001"], f["episodes"], name="ep_000002")
        f.copy(f["episodes/ep_000001"], f["episodes"], name=".pending")
    _resume_and_check(p, 2)  # today: ValueError: Unable to move link


def test_disk_full_preallocation_is_exact_for_the_file_size_limit(tmp_path):
    """A commit reserves its room first (posix_fallocate), then HDF5 trims the file back on close."""
    p = tmp_path / "d.h5"
    w = _writer(p)
    w.append(_ep(0))
    size = os.path.getsize(p)
    w.append(_ep(1))
    assert os.path.getsize(p) < 2.5 * size  # the reservation does not stay in the file
    HybridDataset(str(p)).validate()


# ---- 8. bad generate input: one line, exit 2, nothing left behind --------------------------------


@pytest.mark.parametrize(
    "args,msg",
    [
        (["--episodes", "0"], "--episodes must be an integer >= 1"),
        (["--backend", "bogus"], "unknown backend 'bogus'; known backends: maniskill, pybullet"),
        (["--num-points", "0"], "--num-points must be an integer >= 1"),
        (["--task", "bogus"], "unknown task 'bogus'; known tasks:"),
        (["--workers", "0"], "--workers must be an integer >= 1"),
        (["--max-attempts-factor", "nan"], "--max-attempts-factor must be a finite number"),
    ],
)
def test_generate_bad_options_are_one_line_errors(tmp_path, capsys, args, msg):
    out = tmp_path / "x.h5"
    assert main(["generate", "--backend", "pybullet", *args, "--out", str(out), "--no-progress"]) == 2
    assert msg in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_generate_config_validates_in_post_init():
    with pytest.raises(ConfigError, match="--episodes"):
        generate.GenerateConfig(episodes=0)
    with pytest.raises(ConfigError, match="unknown backend"):
        generate.GenerateConfig(backend="bogus")
    with pytest.raises(ConfigError, match="unknown task"):
        generate.GenerateConfig(task="nope")


def test_generate_bad_out_paths(tmp_path, capsys):
    text = tmp_path / "notes.txt"
    text.write_text("my notes")
    folder = tmp_path / "adir"
    folder.mkdir()
    before = sorted(p.name for p in tmp_path.iterdir())
    for out, msg in (
        (text, "exists and is not an HDF5 dataset"),
        (folder, "is a folder"),
        ("/proc/sphinx_lab_test/x.h5", "cannot create files in /proc"),
    ):
        assert (
            main(["generate", "--task", "can", "--backend", "pybullet", "--episodes", "1", "--out", str(out), "--no-progress"])
            == 2
        ), out
        assert msg in capsys.readouterr().err
    assert text.read_text() == "my notes"
    assert sorted(p.name for p in tmp_path.iterdir()) == before and list(folder.iterdir()) == []
    # a dataset of another task: an error before any lock or attempts file is made
    other = tmp_path / "other.h5"
    _writer(other).append(_ep(0))
    os.unlink(writer_lock_path(other))
    assert main(["generate", "--task", "can", "--backend", "pybullet", "--out", str(other), "--no-progress"]) == 2
    assert "holds task 'synthetic', not 'can'" in capsys.readouterr().err
    assert not os.path.exists(writer_lock_path(other)) and not os.path.exists(str(other) + ".attempts.json")


def test_generate_bad_input_through_the_real_cli_has_no_traceback(tmp_path):
    r = subprocess.run(
        [PY, "-m", "sphinx_lab", "generate", "--episodes", "0", "--out", str(tmp_path / "x.h5")],
        capture_output=True,
        text=True,
        timeout=300,
        env=ENV,
    )
    assert r.returncode == 2 and r.stderr.startswith("error: ") and "Traceback" not in r.stderr
    assert list(tmp_path.iterdir()) == []


def test_a_run_that_never_started_leaves_nothing_behind(tmp_path, monkeypatch):
    def broken(*a, **k):
        raise BackendError("no render device (test)")

    monkeypatch.setattr(generate, "_make_sim", broken)
    out = tmp_path / "sub" / "can.h5"
    cfg = generate.GenerateConfig(task="can", backend="pybullet", episodes=1, out=str(out), progress=False)
    with pytest.raises(BackendError):
        generate.run(cfg)
    assert not out.exists() and not os.path.exists(writer_lock_path(out)) and not os.path.exists(str(out) + ".attempts.json")
    # an existing dataset is never removed by a failed start
    spec = tasks.get("can")
    w = DatasetWriter(str(out), task="can", task_spec_hash=spec.spec_hash(), backend="pybullet")
    w.close()
    with pytest.raises(BackendError):
        generate.run(cfg)
    assert out.exists() and json.loads(h5py.File(out, "r").attrs["committed"]) == []


def test_generate_holds_the_lock_for_its_whole_run(tmp_path, monkeypatch):
    """While a run simulates, a second writer gets LockError (the simulator here is a stub)."""
    seen = {}

    class Sim:
        def close(self):
            pass

    def fake_record(spec, sim, seed, ctl, keep, demonstrator="hybrid"):
        with pytest.raises(LockError) as ei:
            DatasetWriter(str(out), task="can", task_spec_hash=spec.spec_hash(), backend="pybullet", lock=True)
        seen["msg"] = str(ei.value)
        ep = synthetic_episode(seed, num_points=64, wrist=8, task="can")
        return seed, ep, {"success": True}

    monkeypatch.setattr(generate, "_make_sim", lambda *a: (tasks.get("can"), Sim()))
    monkeypatch.setattr(generate, "_record", fake_record)
    out = tmp_path / "can.h5"
    s = generate.run(generate.GenerateConfig(task="can", backend="pybullet", episodes=2, out=str(out), progress=False))
    assert s["stored"] == 2 and f"pid {os.getpid()}" in seen["msg"]
    HybridDataset(str(out)).validate()
