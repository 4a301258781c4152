"""Issue 15, items 6, 7 and 8 (dataset part): every array is validated on read, plain `inspect`
runs a light validation, a mistyped flag is an error, and corrupt attributes are DatasetErrors."""

import json
import os
import subprocess
import sys

import h5py
import numpy as np
import pytest

from sphinx_lab.cli import main
from sphinx_lab.data.format import DatasetError
from sphinx_lab.data.reader import HybridDataset
from sphinx_lab.data.synthetic import synthetic_episode
from sphinx_lab.data.writer import DatasetWriter


def _dataset(path, n=2, **kw):
    w = DatasetWriter(str(path), task="synthetic", task_spec_hash="h", backend="synthetic")
    for i in range(n):
        w.append(synthetic_episode(i, num_points=64, wrist=8, dense_len=3, **kw))
    return str(path)


def _edit(path, field, fn, ep="ep_000001", dtype=None):
    """Replace a field of an episode in place with ``fn(old)`` (optionally in another dtype)."""
    with h5py.File(path, "a") as f:
        g = f["episodes"][ep]
        a = fn(g[field][()].copy())
        del g[field]
        g.create_dataset(field, data=a if dtype is None else a.astype(dtype))


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "sphinx_lab", *args], capture_output=True, text=True, timeout=300)


def _nan_at(a, idx):
    a = a.astype(np.float32) if a.dtype.kind != "f" else a
    a[idx] = np.nan
    return a


CASES = {
    # name: (field, edit, expected message part)
    "nan_waypoint": ("waypoint", lambda a: _nan_at(a, (2, 1)), "NaN or Inf at step 2"),
    "nan_salient_on_waypoint_step": ("salient", lambda a: _nan_at(a, (0, 0)), "NaN or Inf on a waypoint step at step 0"),
    "inf_action": (
        "action",
        lambda a: np.where(np.arange(len(a))[:, None] == 3, np.inf, a).astype(np.float32),
        "NaN or Inf at step 3",
    ),
    "nan_ee_pos": ("ee_pos", lambda a: _nan_at(a, (1, 2)), "NaN or Inf at step 1"),
    "float_segment_start": ("segment_start", lambda a: _nan_at(a, 5), "dtype float32, expected int32"),
    "float_mode": ("mode", lambda a: (a + 0.5 * (np.arange(len(a)) == 4)).astype(np.float32), "dtype float32, expected uint8"),
    "bad_mode_value": (
        "mode",
        lambda a: np.where(np.arange(len(a)) == 4, 7, a).astype(np.uint8),
        "invalid mode value 7 at step 4",
    ),
    "segment_start_off": (
        "segment_start",
        lambda a: np.where(np.arange(len(a)) == 3, a + 1, a).astype(np.int32),
        "has segment_start",
    ),
    "segment_len_mixed": ("segment_len", lambda a: np.where(np.arange(len(a)) == 3, a + 1, a).astype(np.int32), "segment_len"),
    "segment_id_backwards": (
        "segment_id",
        lambda a: np.where(np.arange(len(a)) == len(a) - 1, 0, a).astype(np.int32),
        "non-decreasing",
    ),
    "wrong_shape_waypoint": ("waypoint", lambda a: a[:, :6], "per-step shape (6,), expected (7,)"),
    "short_gripper": ("gripper", lambda a: a[:-1], "expected"),
    "unnormalised_quat": ("ee_quat", lambda a: a * 2, "unit quaternion"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_arrays_are_dataset_errors_naming_file_episode_field(tmp_path, case):
    field, edit, msg = CASES[case]
    p = _dataset(tmp_path / "d.h5")
    _edit(p, field, edit)
    ds = HybridDataset(p)
    for check in (ds.validate, ds.check, lambda: ds.load(1)):  # full, light, one episode
        with pytest.raises(DatasetError) as ei:
            check()
        text = str(ei.value)
        assert msg in text and p in text and "ep_000001" in text and f"'{field}'" in text, text
    ds.load(0)  # the untouched episode stays readable


def test_salient_nan_on_dense_steps_is_fine(tmp_path):
    p = _dataset(tmp_path / "d.h5")
    e = HybridDataset(p).load(0)
    assert np.isnan(e["salient"][e["mode"] == 1]).all()  # dense steps have no click
    HybridDataset(p).validate()


def test_float_mode_is_a_dtype_error_not_invalid_mode_2(tmp_path):
    p = _dataset(tmp_path / "d.h5")
    _edit(p, "mode", lambda a: a.astype(np.float32))
    with pytest.raises(DatasetError, match="dtype float32, expected uint8") as ei:
        HybridDataset(p).validate()
    assert "invalid mode value 2" not in str(ei.value)


def test_duplicate_seeds_are_a_validation_error(tmp_path):
    p = str(tmp_path / "d.h5")
    w = DatasetWriter(p, task="synthetic", task_spec_hash="h", backend="synthetic")
    for s in (0, 1, 0):
        w.append(synthetic_episode(s, num_points=64, wrist=8))
    ds = HybridDataset(p)
    for check in (ds.check, ds.validate):
        with pytest.raises(DatasetError, match="seed 0 is stored twice") as ei:
            check()
        assert "ep_000002" in str(ei.value) and "ep_000000" in str(ei.value)
    r = _cli("inspect", p)
    assert r.returncode == 2 and "seed 0 is stored twice" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize(
    "attr,value,msg",
    [
        ("schema_version", "one", "is not an integer"),
        ("committed", "[not json", "not valid JSON"),
        ("package_versions", "{oops", "not valid JSON"),
        ("committed", '{"a": 1}', "corrupt episode index"),
    ],
)
def test_bad_root_attributes_are_dataset_errors(tmp_path, attr, value, msg):
    p = _dataset(tmp_path / "d.h5")
    with h5py.File(p, "a") as f:
        f.attrs[attr] = value
    with pytest.raises(DatasetError, match=msg) as ei:
        HybridDataset(p)
    assert p in str(ei.value)
    r = _cli("inspect", p)
    assert r.returncode == 2 and "error:" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize(
    "attr,value,msg",
    [
        ("controller", "{bad", "not valid JSON"),
        ("cameras", "", "not valid JSON"),
        ("seed", "x", "is not an integer"),
        ("num_steps", 3, "num_steps 3 but the arrays hold"),
    ],
)
def test_bad_episode_attributes_are_dataset_errors(tmp_path, attr, value, msg):
    p = _dataset(tmp_path / "d.h5")
    with h5py.File(p, "a") as f:
        f["episodes/ep_000001"].attrs[attr] = value
    with pytest.raises(DatasetError, match=msg) as ei:
        HybridDataset(p).check()
    assert "ep_000001" in str(ei.value) and f"'{attr}'" in str(ei.value)


def test_plain_inspect_runs_the_light_validation(tmp_path, capsys):
    p = _dataset(tmp_path / "d.h5")
    assert main(["inspect", p]) == 0
    assert "episodes     2" in capsys.readouterr().out
    _edit(p, "waypoint", lambda a: _nan_at(a, (2, 1)))
    assert main(["inspect", p]) == 2
    err = capsys.readouterr().err
    assert "ep_000001" in err and "'waypoint'" in err and "NaN" in err


def test_plain_inspect_catches_a_wrong_shape_and_bit_rot_in_small_arrays(tmp_path):
    p = _dataset(tmp_path / "d.h5")
    _edit(p, "ee_pos", lambda a: a[:, :2])
    r = _cli("inspect", p)
    assert r.returncode == 2 and "'ee_pos'" in r.stderr and "Traceback" not in r.stderr
    # bit rot: flip bytes inside the stored 'action' values of episode 1
    p2 = _dataset(tmp_path / "e.h5")
    with h5py.File(p2, "r") as f:
        d = f["episodes/ep_000001/action"]
        off = d.id.get_offset()
        n = d.id.get_storage_size()
    assert off is not None
    with open(p2, "r+b") as fh:
        fh.seek(off + n // 2)
        fh.write(b"\xff" * 16)  # float32 0xffffffff is NaN
    r = _cli("inspect", p2)
    assert r.returncode == 2 and "'action'" in r.stderr and "ep_000001" in r.stderr


def test_inspect_mistyped_flag_is_an_error_listing_the_flags(tmp_path):
    p = _dataset(tmp_path / "d.h5")
    r = _cli("inspect", p, "--valdiate")
    assert r.returncode == 2
    assert "--valdiate" in r.stderr and "--validate" in r.stderr and "--help" in r.stderr and "Traceback" not in r.stderr
    r = _cli("inspect", p, p)
    assert r.returncode == 2 and "one PATH" in r.stderr
    r = _cli("inspect", "--help")
    assert r.returncode == 0 and "--validate" in r.stdout


def test_written_episode_with_lossy_dtype_is_rejected(tmp_path):
    e = synthetic_episode(0, num_points=64, wrist=8)
    e.steps["segment_start"] = e.steps["segment_start"].astype(np.float32) + 0.5
    w = DatasetWriter(str(tmp_path / "d.h5"), task="synthetic", task_spec_hash="h", backend="synthetic")
    with pytest.raises(DatasetError, match="non-integer values"):
        w.append(e)
    e = synthetic_episode(0, num_points=64, wrist=8)
    e.steps["waypoint"][1, 0] = np.nan
    with pytest.raises(DatasetError, match="'waypoint'"):
        w.append(e)
    assert len(HybridDataset(str(tmp_path / "d.h5"))) == 0
    assert json.loads(h5py.File(tmp_path / "d.h5", "r").attrs["committed"]) == []
    assert os.path.exists(tmp_path / "d.h5")
