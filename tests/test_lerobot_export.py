"""`sphinx-lab export lerobot` / `import lerobot`: the LeRobot v3.0 layout, the round trip, frames and
timestamps, and the command line's errors (docs/export.md)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
av = pytest.importorskip("av")
import pyarrow.parquet as pq  # noqa: E402

from sphinx_lab.cli import main  # noqa: E402
from sphinx_lab.data.format import STEP_FIELDS  # noqa: E402
from sphinx_lab.data.reader import HybridDataset  # noqa: E402
from sphinx_lab.data.synthetic import synthetic_episode  # noqa: E402
from sphinx_lab.data.writer import DatasetWriter  # noqa: E402
from sphinx_lab.errors import DiskFullError  # noqa: E402
from sphinx_lab.export import _media  # noqa: E402
from sphinx_lab.export import lerobot as lr  # noqa: E402

FIXTURE = Path(__file__).parent / "fixtures" / "lerobot_info_v3.json"
WRIST_MAE = 6.0
"""Mean absolute error (0..255) allowed between a wrist image and its H.264 copy (crf 18, yuv420p),
as docs/export.md states: these saturated, colourful test patterns measure 4.7-4.9 (4:2:0 chroma
subsampling costs most of it), the pybullet Can wrist renders 2.4."""
FPS = 10


def smooth_frames(T: int, side: int, phase: float) -> np.ndarray:
    """(T, side, side, 3) uint8 images that move smoothly from frame to frame (video-like content)."""
    y, x = np.mgrid[0:side, 0:side].astype(np.float64)
    t = np.arange(T, dtype=np.float64)[:, None, None]
    ch = [128 + 90 * np.sin(x / 4 + t / 5 + phase + k) * np.cos(y / 5 - t / 7 + k) for k in range(3)]
    return np.clip(np.stack(ch, -1), 0, 255).astype(np.uint8)


def make_dataset(path, episodes=3, side=16, points=24, first_seed=0) -> str:
    w = DatasetWriter(str(path), task="synthetic", task_spec_hash="syn", backend="synthetic")
    for i in range(episodes):
        seed = first_seed + i
        e = synthetic_episode(seed, num_points=points, seg_len=3 + i, settle=1, dense_len=2 * i, wrist=side, seed=seed)
        e.steps["wrist_rgb"] = smooth_frames(e.num_steps, side, phase=seed)
        e.steps["points_count"][::3] = points - 1 - i  # vary it, so a dropped column would show
        w.append(e)
    return str(path)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """(source .h5, its export with the cloud, the import back) through the command line."""
    d = tmp_path_factory.mktemp("lerobot")
    src = make_dataset(d / "src.h5")
    out, back = d / "exp", d / "back.h5"
    assert main(["export", "lerobot", src, "--out", str(out), "--fps", str(FPS), "--with-cloud"]) == 0
    assert main(["import", "lerobot", str(out), "--out", str(back)]) == 0
    return src, out, str(back)


def listing(d) -> list:
    """The entries of folder ``d``, without the writer locks DatasetWriter leaves beside a dataset."""
    return sorted(n for n in os.listdir(d) if not n.endswith(".writer.lock"))


def _shape(spec, H, W, N):
    return [{"H": H, "W": W, "N": N}.get(d, d) for d in spec]


def test_info_json_matches_the_spec_fixture(exported):
    src, out, _ = exported
    spec = json.loads(FIXTURE.read_text())
    info = json.loads((out / "meta" / "info.json").read_text())
    ds = HybridDataset(src)
    assert set(info) == set(spec["keys"])
    for k in (
        "codebase_version",
        "robot_type",
        "chunks_size",
        "data_files_size_in_mb",
        "video_files_size_in_mb",
        "data_path",
        "video_path",
    ):
        assert info[k] == spec[k], k
    T = sum(m["num_steps"] for m in ds.meta)
    assert (info["fps"], info["total_episodes"], info["total_frames"], info["total_tasks"]) == (FPS, len(ds), T, 1)
    assert info["splits"] == {"train": f"0:{len(ds)}"}
    want = {**spec["features"], **spec["cloud_features"]}
    assert set(info["features"]) == set(want)
    for k, ft in want.items():
        got = info["features"][k]
        assert got["dtype"] == ft["dtype"] and got["names"] == ft["names"], k
        assert got["shape"] == _shape(ft["shape"], 16, 16, 24), k
    vinfo = info["features"]["observation.images.wrist"]["info"]
    assert set(vinfo) == set(spec["video_info_keys"])
    assert (vinfo["video.codec"], vinfo["video.fps"], vinfo["video.height"], vinfo["video.width"]) == ("h264", FPS, 16, 16)
    # the path templates resolve to the files there
    assert (out / info["data_path"].format(chunk_index=0, file_index=0)).is_file()
    assert (out / info["video_path"].format(video_key="observation.images.wrist", chunk_index=0, file_index=0)).is_file()
    rows = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet")
    assert set(spec["episodes_columns"]) <= set(rows.column_names)
    assert rows.column("tasks").to_pylist() == [["synthetic"]] * len(ds)


def test_stats_and_tasks(exported):
    src, out, _ = exported
    spec = json.loads(FIXTURE.read_text())
    stats = json.loads((out / "meta" / "stats.json").read_text())
    info = json.loads((out / "meta" / "info.json").read_text())
    assert set(stats) == set(info["features"])
    for k, s in stats.items():
        assert set(spec["stats_keys"]) <= set(s), k
    assert np.asarray(stats["observation.images.wrist"]["mean"]).shape == (3, 1, 1)
    ds = HybridDataset(src)
    act = np.concatenate([ds.load(i, fields=["action"])["action"] for i in range(len(ds))])
    np.testing.assert_allclose(stats["action"]["mean"], act.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(stats["action"]["std"], act.std(0), rtol=1e-4, atol=1e-6)
    assert stats["action"]["count"] == [len(act)]
    sal = np.concatenate([ds.load(i, fields=["salient"])["salient"] for i in range(len(ds))])
    np.testing.assert_allclose(stats["salient_point"]["max"], np.nanmax(sal, 0), rtol=1e-6)  # NaN (dense steps) ignored
    t = pq.read_table(out / "meta" / "tasks.parquet")
    assert t.to_pydict() == {"task_index": [0], "task": ["synthetic"]}
    assert json.loads(t.schema.metadata[b"pandas"])["index_columns"] == ["task"]  # pd.read_parquet: task is the index


def test_import_round_trips_every_field_and_the_video_within_tolerance(exported):
    src, _, back = exported
    a, b = HybridDataset(src), HybridDataset(back)
    b.validate()
    assert len(a) == len(b) == 3
    for k in ("task", "task_spec_hash", "backend"):
        assert a.attrs[k] == b.attrs[k]
    for i in range(len(a)):
        ea, eb = a.load(i), b.load(i)
        for k in ("seed", "success", "task", "backend", "demonstrator", "demonstrator_version", "controller", "cameras"):
            assert getattr(ea, k) == getattr(eb, k), k
        for k in STEP_FIELDS:
            if k == "wrist_rgb":
                continue
            assert eb[k].dtype == ea[k].dtype and eb[k].shape == ea[k].shape, k
            assert np.array_equal(ea[k], eb[k], equal_nan=True), (i, k)
        assert eb["wrist_rgb"].shape == ea["wrist_rgb"].shape
        mae = np.abs(ea["wrist_rgb"].astype(int) - eb["wrist_rgb"].astype(int)).mean()
        assert mae < WRIST_MAE, (i, mae)
        assert mae > 0  # it is a lossy video: an exact copy would mean the images did not go through it


def test_frames_timestamps_and_video_spans_agree(tmp_path):
    """Tiny file-size limits and 2 files per chunk: episodes spread over several data and video files
    and chunks; every count and timestamp agrees, read back with pyarrow and av, and import still works."""
    src = make_dataset(tmp_path / "src.h5", episodes=5, side=8, first_seed=10)
    out = tmp_path / "exp"
    cfg = lr.ExportConfig(
        path=src, out=str(out), fps=FPS, with_cloud=True, chunks_size=2, data_files_size_in_mb=0.01, video_files_size_in_mb=0.001
    )
    info = lr.export_lerobot(cfg)
    assert info["chunks_size"] == 2 and info["data_files_size_in_mb"] == 0.01
    rows = sorted(pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist(), key=lambda r: r["episode_index"])
    ds = HybridDataset(src)
    assert [r["length"] for r in rows] == [m["num_steps"] for m in ds.meta]
    assert rows[0]["dataset_from_index"] == 0 and rows[-1]["dataset_to_index"] == info["total_frames"]
    assert all(r["dataset_to_index"] == s["dataset_from_index"] for r, s in zip(rows, rows[1:]))
    data_files = sorted(out.glob("data/chunk-*/file-*.parquet"))
    vkey = "observation.images.wrist"
    video_files = sorted(out.glob(f"videos/{vkey}/chunk-*/file-*.mp4"))
    assert len(data_files) >= 3 and len(video_files) >= 3 and (out / "data" / "chunk-001").is_dir()
    total = 0
    for f in data_files:
        t = pq.read_table(f).to_pydict()
        n = len(t["index"])
        total += n
        fi, ts = np.asarray(t["frame_index"]), np.asarray(t["timestamp"], np.float32)
        assert np.array_equal(ts, (fi / FPS).astype(np.float32))
        assert np.array_equal(np.diff(t["index"]), np.ones(n - 1))
    assert total == info["total_frames"]
    by_file = {}
    for r in rows:
        n_frames = r["length"]
        t0, t1 = r[f"videos/{vkey}/from_timestamp"], r[f"videos/{vkey}/to_timestamp"]
        assert t1 - t0 == pytest.approx(n_frames / FPS, abs=1e-9)
        by_file.setdefault((r[f"videos/{vkey}/chunk_index"], r[f"videos/{vkey}/file_index"]), []).append((t0, t1))
        t = pq.read_table(out / info["data_path"].format(chunk_index=r["data/chunk_index"], file_index=r["data/file_index"]))
        ep = t.filter(pa.compute.equal(t["episode_index"], r["episode_index"])).to_pydict()
        assert ep["frame_index"] == list(range(n_frames))
        assert ep["index"] == list(range(r["dataset_from_index"], r["dataset_to_index"]))
    assert len(by_file) == len(video_files)
    for (c, f), spans in by_file.items():
        path = out / info["video_path"].format(video_key=vkey, chunk_index=c, file_index=f)
        with av.open(str(path)) as cont:
            times = [float(fr.pts * fr.time_base) for fr in cont.decode(cont.streams.video[0])]
        assert spans[0][0] == 0 and all(a[1] == pytest.approx(b[0]) for a, b in zip(spans, spans[1:]))
        assert len(times) == round(spans[-1][1] * FPS)  # the concatenated video holds exactly its episodes' frames
        np.testing.assert_allclose(times, np.arange(len(times)) / FPS, atol=1e-6)
    back = tmp_path / "back.h5"
    assert lr.import_lerobot(lr.ImportConfig(path=str(out), out=str(back))) == 5
    b = HybridDataset(str(back))
    for i in range(5):
        assert np.array_equal(b.load(i)["action"], ds.load(i)["action"])


def test_a_failed_export_leaves_nothing_and_overwrite_replaces_only_at_the_end(tmp_path, monkeypatch):
    src = make_dataset(tmp_path / "src.h5", episodes=2, first_seed=20)
    out = tmp_path / "exp"
    calls = []

    def boom(self, frames):
        calls.append(1)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        return real(self, frames)

    real = _media.VideoFile.append
    monkeypatch.setattr(_media.VideoFile, "append", boom)
    with pytest.raises(DiskFullError, match="nothing was written"):
        lr.export_lerobot(lr.ExportConfig(path=src, out=str(out)))
    assert listing(tmp_path) == ["src.h5"]  # no half-made folder, no temp folder
    monkeypatch.setattr(_media.VideoFile, "append", real)
    lr.export_lerobot(lr.ExportConfig(path=src, out=str(out)))
    (out / "marker").write_text("old")
    monkeypatch.setattr(_media.VideoFile, "append", boom)
    calls.clear()
    with pytest.raises(DiskFullError, match="the old export is kept"):
        lr.export_lerobot(lr.ExportConfig(path=src, out=str(out), overwrite=True))
    assert (out / "marker").read_text() == "old"  # the old export is intact
    monkeypatch.setattr(_media.VideoFile, "append", real)
    lr.export_lerobot(lr.ExportConfig(path=src, out=str(out), overwrite=True))
    assert not (out / "marker").exists() and listing(tmp_path) == ["exp", "src.h5"]


@pytest.mark.parametrize(
    "args,msg",
    [
        (["export", "lerobot", "{d}/missing.h5", "--out", "{d}/o"], "file not found"),
        (["export", "lerobot", "{src}", "--out", "{d}/exists"], "exists; choose another --out or pass --overwrite"),
        (["export", "lerobot", "{src}", "--out", "{d}/o", "--fps", "0"], "--fps must be an integer in 1..1000"),
        (["export", "lerobot", "{src}"], "needs --out DIR"),
        (["export", "lerobot", "--out", "{d}/o"], "needs the dataset PATH"),
        (["export", "rlds", "{src}", "--out", "{d}/o"], "unknown export format 'rlds'; known formats: lerobot"),
        (["import", "lerobot", "{d}/nowhere", "--out", "{d}/o.h5"], "not found"),
        (["import", "lerobot", "{nocloud}", "--out", "{d}/o.h5"], "--with-cloud"),
        (["import", "lerobot", "{src}", "--out", "{d}/o.h5"], "is a file, not a dataset folder"),
        (["import", "lerobot", "{cloud}", "--out", "{src}"], "exists; choose another --out or pass --overwrite"),
    ],
)
def test_cli_errors_exit_2_with_one_line(args, msg, tmp_path, capsys, exported):
    src = make_dataset(tmp_path / "src.h5", episodes=1, first_seed=30) if "{src}" in " ".join(args) else ""
    (tmp_path / "exists").mkdir()
    nocloud = tmp_path / "nocloud"
    if "{nocloud}" in args:
        lr.export_lerobot(lr.ExportConfig(path=make_dataset(tmp_path / "n.h5", episodes=1, first_seed=40), out=str(nocloud)))
    args = [a.format(d=tmp_path, src=src, nocloud=nocloud, cloud=exported[1]) for a in args]
    before = listing(tmp_path)
    assert main(args) == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    hint = [ln for ln in lines[1:] if ln.startswith("  -> ")]  # a DatasetError of the reader adds its hint line
    assert len(lines) == 1 + len(hint) <= 2 and lines[0].startswith("error: ") and msg in lines[0], err
    assert listing(tmp_path) == before  # nothing written, no temp left behind


def test_cli_error_through_a_real_process(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "sphinx_lab", "export", "lerobot", str(tmp_path / "x.h5"), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert r.returncode == 2 and lines[0].startswith("error: ") and "file not found" in lines[0], r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "o").exists()


def test_an_odd_image_side_is_coded_in_444(tmp_path):
    """4:2:0 needs even sides: a 7x7 wrist camera is coded yuv444p, and info.json says so."""
    src = make_dataset(tmp_path / "src.h5", episodes=1, side=7, first_seed=50)
    info = lr.export_lerobot(lr.ExportConfig(path=src, out=str(tmp_path / "exp"), with_cloud=True))
    assert info["features"]["observation.images.wrist"]["info"]["video.pix_fmt"] == "yuv444p"
    lr.import_lerobot(lr.ImportConfig(path=str(tmp_path / "exp"), out=str(tmp_path / "back.h5")))
    a, b = HybridDataset(src).load(0)["wrist_rgb"], HybridDataset(str(tmp_path / "back.h5")).load(0)["wrist_rgb"]
    assert a.shape == b.shape and np.abs(a.astype(int) - b.astype(int)).mean() < WRIST_MAE


CAMERAS = {"cam_left": (16, 16), "cam_right": (12, 20)}


def test_external_cameras_export_as_videos_and_import_back(tmp_path):
    """A dataset that stores `rgb_<camera>` images (generate --store-external-rgb) exports each as an
    `observation.images.<camera>` video, as the wrist; import reads them back within the tolerance."""
    w = DatasetWriter(str(tmp_path / "src.h5"), task="synthetic", task_spec_hash="syn", backend="synthetic")
    for i in range(3):
        e = synthetic_episode(60 + i, num_points=24, seg_len=3 + i, settle=1, dense_len=i, wrist=16, seed=60 + i)
        e.steps["wrist_rgb"] = smooth_frames(e.num_steps, 16, phase=i)
        for j, (cam, (h, w_)) in enumerate(CAMERAS.items()):
            e.steps[f"rgb_{cam}"] = smooth_frames(e.num_steps, max(h, w_), phase=10 * j + i)[:, :h, :w_]
        w.append(e)
    src, out, back = str(tmp_path / "src.h5"), tmp_path / "exp", tmp_path / "back.h5"
    # small video files: episodes roll over to new files, per camera
    info = lr.export_lerobot(lr.ExportConfig(path=src, out=str(out), fps=FPS, with_cloud=True, video_files_size_in_mb=0.001))
    keys = [f"observation.images.{c}" for c in ("wrist", *CAMERAS)]
    for key, (h, w_) in zip(keys, [(16, 16), *CAMERAS.values()]):
        ft = info["features"][key]
        assert ft["dtype"] == "video" and ft["shape"] == [h, w_, 3] and ft["names"] == ["height", "width", "channels"]
        assert (ft["info"]["video.height"], ft["info"]["video.width"]) == (h, w_)
        assert len(list(out.glob(f"videos/{key}/chunk-*/file-*.mp4"))) >= 2
    rows = sorted(pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist(), key=lambda r: r["episode_index"])
    stats = json.loads((out / "meta" / "stats.json").read_text())
    for key in keys:
        spans = [r[f"videos/{key}/to_timestamp"] - r[f"videos/{key}/from_timestamp"] for r in rows]
        assert spans == pytest.approx([r["length"] / FPS for r in rows])
        assert np.asarray(stats[key]["mean"]).shape == (3, 1, 1)
    assert lr.import_lerobot(lr.ImportConfig(path=str(out), out=str(back))) == 3
    a, b = HybridDataset(src), HybridDataset(str(back))
    b.validate()
    assert b.extra_fields == a.extra_fields == [["rgb_cam_left", "rgb_cam_right"]] * 3
    for i in range(3):
        ea, eb = a.load(i), b.load(i)
        for k in STEP_FIELDS:
            if k != "wrist_rgb":
                assert np.array_equal(ea[k], eb[k], equal_nan=True), (i, k)
        for k in ("wrist_rgb", "rgb_cam_left", "rgb_cam_right"):
            assert eb[k].shape == ea[k].shape and eb[k].dtype == np.uint8, k
            mae = np.abs(ea[k].astype(int) - eb[k].astype(int)).mean()
            assert 0 < mae < WRIST_MAE, (i, k, mae)


def test_a_dataset_without_external_images_exports_no_camera_video(exported):
    _, out, back = exported
    info = json.loads((out / "meta" / "info.json").read_text())
    assert [k for k, f in info["features"].items() if f["dtype"] == "video"] == ["observation.images.wrist"]
    assert sorted(p.name for p in (out / "videos").iterdir()) == ["observation.images.wrist"]
    assert HybridDataset(back).extra_fields == [[]] * 3
