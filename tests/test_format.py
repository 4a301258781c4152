"""Hybrid dataset format: round trip, bad files, crash safety."""

import json
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from sphinx_lab.data.format import SCHEMA_VERSION, STEP_FIELDS, DatasetError, validate_episode_arrays
from sphinx_lab.data.reader import HybridDataset
from sphinx_lab.data.synthetic import synthetic_episode
from sphinx_lab.data.writer import DatasetWriter


def _write(path, eps, task="synthetic"):
    w = DatasetWriter(str(path), task=task, task_spec_hash="h1", backend="synthetic")
    for e in eps:
        w.append(e)
    return w


def test_round_trip_equal(tmp_path, rng):
    eps = [synthetic_episode(rng, dense_len=d, seed=i) for i, d in enumerate((0, 3, 5))]
    p = tmp_path / "d.h5"
    _write(p, eps)
    ds = HybridDataset(str(p))
    assert len(ds) == 3
    for e, r in zip(eps, ds):
        assert r.seed == e.seed and r.success == e.success and r.task == e.task
        assert r.controller == e.controller and r.cameras == e.cameras
        for k, (dt, _) in STEP_FIELDS.items():
            np.testing.assert_array_equal(r[k], e[k].astype(dt), err_msg=k)
            assert r[k].dtype == dt
    assert ds.attrs["schema_version"] == SCHEMA_VERSION
    assert "numpy" in ds.package_versions and ds.attrs["task_spec_hash"] == "h1"


def test_summary_counts(tmp_path, rng):
    eps = [synthetic_episode(rng, seg_lens=(3, 4), dense_len=2), synthetic_episode(rng, seg_lens=(5, 5, 5, 5))]
    p = tmp_path / "d.h5"
    _write(p, eps)
    s = HybridDataset(str(p)).summary()
    assert s["episodes"] == 2
    assert s["steps"] == (3 + 4 + 2 + 1) + (20 + 1)
    assert s["steps_per_mode"] == {"waypoint": 27, "dense": 2, "terminate": 2}
    assert s["waypoints_per_episode"] == (3.0, 2, 4)
    assert s["success_rate"] == 1.0


def test_resume_keeps_episodes_and_rejects_other_task(tmp_path, rng):
    p = tmp_path / "d.h5"
    _write(p, [synthetic_episode(rng, seed=3)])
    w = DatasetWriter(str(p), task="synthetic", task_spec_hash="h1", backend="synthetic")
    w.append(synthetic_episode(rng, seed=4))
    assert w.committed_seeds() == [3, 4]
    with pytest.raises(DatasetError, match="holds task 'synthetic'"):
        DatasetWriter(str(p), task="can", task_spec_hash="h1", backend="synthetic")
    with pytest.raises(DatasetError, match="different version of the task spec"):
        DatasetWriter(str(p), task="synthetic", task_spec_hash="other", backend="synthetic")


def test_missing_file(tmp_path):
    with pytest.raises(DatasetError, match="file not found"):
        HybridDataset(str(tmp_path / "nope.h5"))


def test_truncated_file(tmp_path, rng):
    p = tmp_path / "d.h5"
    _write(p, [synthetic_episode(rng)])
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 3])
    with pytest.raises(DatasetError, match="truncated or corrupt") as ei:
        HybridDataset(str(p)).validate()
    assert str(p) in str(ei.value)


def test_missing_field_names_episode_and_field(tmp_path, rng):
    p = tmp_path / "d.h5"
    _write(p, [synthetic_episode(rng), synthetic_episode(rng)])
    with h5py.File(p, "a") as f:
        del f["episodes/ep_000001/salient"]
    with pytest.raises(DatasetError) as ei:
        HybridDataset(str(p))
    msg = str(ei.value)
    assert "ep_000001" in msg and "'salient'" in msg and str(p) in msg


def test_wrong_schema_version(tmp_path, rng):
    p = tmp_path / "d.h5"
    _write(p, [synthetic_episode(rng)])
    with h5py.File(p, "a") as f:
        f.attrs["schema_version"] = SCHEMA_VERSION + 1
    with pytest.raises(DatasetError, match="schema version"):
        HybridDataset(str(p))


def test_nan_in_points(tmp_path, rng):
    p = tmp_path / "d.h5"
    _write(p, [synthetic_episode(rng)])
    with h5py.File(p, "a") as f:
        d = f["episodes/ep_000000/points_xyz"]
        a = d[()]
        a[4, 7, 1] = np.nan
        d[...] = a
    ds = HybridDataset(str(p))
    with pytest.raises(DatasetError) as ei:
        ds.load(0)
    assert "NaN or Inf" in str(ei.value) and "step 4" in str(ei.value) and "points_xyz" in str(ei.value)


def test_inf_and_empty_cloud_rejected_on_write(tmp_path, rng):
    e = synthetic_episode(rng)
    e.steps["points_xyz"][2, 0, 0] = np.inf
    with pytest.raises(DatasetError, match="NaN or Inf"):
        validate_episode_arrays(e.steps)
    e = synthetic_episode(rng)
    e.steps["points_count"][5] = 0
    p = tmp_path / "d.h5"
    w = DatasetWriter(str(p), task="synthetic", task_spec_hash="h1", backend="synthetic")
    with pytest.raises(DatasetError, match="empty point cloud after cropping at step 5"):
        w.append(e)
    assert len(HybridDataset(str(p))) == 0  # nothing half-written


def test_empty_cloud_in_file(tmp_path, rng):
    p = tmp_path / "d.h5"
    _write(p, [synthetic_episode(rng)])
    with h5py.File(p, "a") as f:
        d = f["episodes/ep_000000/points_count"]
        a = d[()]
        a[3] = 0
        d[...] = a
    with pytest.raises(DatasetError, match="empty point cloud"):
        HybridDataset(str(p)).load(0)


def test_wrong_shape_rejected(rng):
    e = synthetic_episode(rng)
    e.steps["ee_quat"] = e.steps["ee_quat"][:, :3]
    with pytest.raises(DatasetError, match="ee_quat"):
        validate_episode_arrays(e.steps)


WRITER = r"""
import sys, numpy as np
from sphinx_lab.data.writer import DatasetWriter
from sphinx_lab.data.synthetic import synthetic_episode
w = DatasetWriter(sys.argv[1], task="synthetic", task_spec_hash="h1", backend="synthetic")
rng = np.random.default_rng(0)
i = 0
while True:
    ep = synthetic_episode(rng, num_points=512, seed=i)   # "simulating" the episode
    w.append(ep)
    print("committed", i, flush=True)
    i += 1
"""


def test_sigkill_mid_episode_leaves_readable_file(tmp_path):
    p = tmp_path / "d.h5"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(p)], stdout=subprocess.PIPE, text=True)
    committed = -1
    deadline = time.time() + 60
    while committed < 3 and time.time() < deadline:
        line = proc.stdout.readline()
        if line.startswith("committed"):
            committed = int(line.split()[1])
    time.sleep(0.037)  # land somewhere inside the next episode
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert committed >= 3
    ds = HybridDataset(str(p))
    assert len(ds) >= committed + 1
    ds.validate()  # every committed episode is complete and valid
    with h5py.File(p, "r") as f:
        visible = set(json.loads(f.attrs["committed"]))
        assert visible == set(ds.names)
    # a writer re-opened on the same file drops any leftover and appends after the committed ones
    w = DatasetWriter(str(p), task="synthetic", task_spec_hash="h1", backend="synthetic")
    n = len(ds)
    w.append(synthetic_episode(np.random.default_rng(1), seed=999))
    assert HybridDataset(str(p)).names[-1] == f"ep_{n:06d}"
