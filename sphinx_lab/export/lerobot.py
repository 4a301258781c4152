"""The LeRobot v3.0 dataset format: ``sphinx-lab export lerobot`` and ``sphinx-lab import lerobot``.

Written with ``pyarrow`` and PyAV (``av``, H.264), without the ``lerobot`` package (it cannot be
installed beside our pinned torch). The layout is lerobot's ``codebase_version`` "v3.0" (lerobot
>= 0.4); see ``docs/export.md`` for the features, what is and is not exported, and the measured
video tolerance::

    meta/info.json                               codebase_version, fps, robot_type, features, totals,
                                                 chunks_size, file-size limits, path templates, splits
    meta/stats.json                              per feature: min, max, mean, std, count, q01..q99
    meta/tasks.parquet                           task (the index) -> task_index
    meta/episodes/chunk-000/file-000.parquet     one row per episode (lengths, file indices, offsets, stats)
    meta/sphinx.json                             what LeRobot has no place for (seeds, success, cameras, ...)
    data/chunk-XXX/file-XXX.parquet              one row per frame, episodes concatenated
    videos/observation.images.wrist/chunk-XXX/file-XXX.mp4   the wrist frames, episodes concatenated
    videos/observation.images.<camera>/...       an external camera's frames, where the dataset stores
                                                 them (``rgb_<camera>``, ``generate --store-external-rgb``)

A write goes to a hidden temp folder (or file) beside ``--out`` and is renamed into place at the
end: a failed or killed export leaves no half-made dataset behind.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Dict, List, Optional, Tuple

import numpy as np
import tyro

from sphinx_lab import io
from sphinx_lab.data.format import EPISODE_ATTRS, STEP_FIELDS, Episode, camera_of, optional_fields
from sphinx_lab.errors import ConfigError, DatasetError, DiskFullError
from sphinx_lab.export import _media

CODEBASE_VERSION = "v3.0"
DEFAULT_CHUNK_SIZE = 1000
DEFAULT_DATA_FILE_SIZE_IN_MB = 100
DEFAULT_VIDEO_FILE_SIZE_IN_MB = 200
CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}"
DATA_PATH = "data/" + CHUNK_FILE + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + CHUNK_FILE + ".mp4"
EPISODES_PATH = "meta/episodes/" + CHUNK_FILE + ".parquet"
INFO_PATH, STATS_PATH, TASKS_PATH, SPHINX_PATH = "meta/info.json", "meta/stats.json", "meta/tasks.parquet", "meta/sphinx.json"
SPHINX_FORMAT = "sphinx-lab-lerobot-export"

IMAGES = "observation.images."
WRIST = IMAGES + "wrist"
CLOUD, CLOUD_COUNT = "observation.point_cloud", "observation.point_cloud_count"
DEFAULT_FEATURES = {
    k: {"dtype": dt, "shape": [1], "names": None}
    for k, dt in (
        ("timestamp", "float32"),
        ("frame_index", "int64"),
        ("episode_index", "int64"),
        ("index", "int64"),
        ("task_index", "int64"),
    )
}
XYZ, QUAT = ["x", "y", "z"], ["qw", "qx", "qy", "qz"]
# LeRobot column -> (dtype, shape, names, the hybrid fields it holds, in order)
COLUMNS: Dict[str, Tuple[str, List[int], Optional[List[str]], Tuple[str, ...]]] = {
    "observation.state": ("float32", [8], [f"ee_{n}" for n in XYZ + QUAT] + ["gripper"], ("ee_pos", "ee_quat", "gripper")),
    "action": ("float32", [8], [f"target_{n}" for n in XYZ + QUAT] + ["gripper"], ("action",)),
    "mode": ("int64", [1], None, ("mode",)),
    "waypoint": ("float32", [7], XYZ + ["tool_euler_x", "tool_euler_y", "tool_euler_z", "gripper"], ("waypoint",)),
    "salient_point": ("float32", [3], XYZ, ("salient",)),
    "segment_index": ("int64", [1], None, ("segment_id",)),
    "segment_start": ("int64", [1], None, ("segment_start",)),
    "segment_len": ("int64", [1], None, ("segment_len",)),
}
CLOUD_FIELDS = ("points_xyz", "points_rgb", "points_count")


@dataclass
class ExportConfig:
    """``sphinx-lab export lerobot PATH --out DIR``: a hybrid dataset -> a LeRobot v3.0 dataset folder."""

    path: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="PATH")] = ""
    """The hybrid dataset file (.h5) to export."""
    out: str = ""
    """The LeRobot dataset folder to write (refused if it exists, unless --overwrite)."""
    fps: int = 10
    """Frames per second written to info.json and to the video; timestamps are frame_index / fps."""
    with_cloud: bool = False
    """Also export the point cloud (observation.point_cloud: N x 6, xyz + rgb, and its point count); import needs it."""
    overwrite: bool = False
    """Replace an existing --out folder (only once the new one is complete)."""
    crf: int = 18
    """H.264 constant rate factor of the wrist video (0 lossless .. 51 worst)."""
    gop: int = 2
    """Frames between H.264 key frames (lerobot's own encoder uses 2: fast random access)."""
    robot_type: str = "panda"
    """info.json's robot_type (every sphinx-lab task uses a Franka Panda)."""
    chunks_size: int = DEFAULT_CHUNK_SIZE
    """Files per chunk-XXX folder (lerobot's default: 1000)."""
    data_files_size_in_mb: float = DEFAULT_DATA_FILE_SIZE_IN_MB
    """A data parquet file is closed when the next episode would take it over this size (MiB)."""
    video_files_size_in_mb: float = DEFAULT_VIDEO_FILE_SIZE_IN_MB
    """A video file is closed when the next episode would take it over this size (MiB)."""

    def __post_init__(self):
        usage = "usage: sphinx-lab export lerobot PATH --out DIR [--fps 10] [--with-cloud]"
        if not self.path:
            raise ConfigError(f"sphinx-lab export lerobot needs the dataset PATH ({usage})")
        if not self.out:
            raise ConfigError(f"sphinx-lab export lerobot needs --out DIR ({usage})")
        for name, lo, hi in (("fps", 1, 1000), ("crf", 0, 51), ("gop", 1, 10_000), ("chunks_size", 1, 10**9)):
            v = getattr(self, name)
            if not lo <= v <= hi:
                raise ConfigError(f"--{name.replace('_', '-')} must be an integer in {lo}..{hi}, got {v}")
        for name in ("data_files_size_in_mb", "video_files_size_in_mb"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"--{name.replace('_', '-')} must be > 0, got {getattr(self, name)}")


def _video_feature(height: int, width: int, fps: int, pix_fmt: str) -> dict:
    return {
        "dtype": "video",
        "shape": [height, width, 3],
        "names": ["height", "width", "channels"],
        "info": _media.video_info(height, width, fps, pix_fmt),
    }


def features(
    height: int,
    width: int,
    fps: int,
    pix_fmt: str,
    cloud_points: Optional[int] = None,
    cameras: Optional[Dict[str, Tuple[int, int]]] = None,
) -> Dict[str, dict]:
    """The ``features`` of ``meta/info.json``; ``cameras``: external camera name -> (H, W) of its images."""
    out = {WRIST: _video_feature(height, width, fps, pix_fmt)}
    for cam, (h, w) in (cameras or {}).items():
        out[IMAGES + cam] = _video_feature(h, w, fps, _media.pick_pix_fmt(h, w, "yuv420p"))
    out.update({k: {"dtype": dt, "shape": list(shape), "names": names} for k, (dt, shape, names, _) in COLUMNS.items()})
    if cloud_points is not None:
        out[CLOUD] = {"dtype": "float32", "shape": [int(cloud_points), 6], "names": ["points", ["x", "y", "z", "r", "g", "b"]]}
        out[CLOUD_COUNT] = {"dtype": "int64", "shape": [1], "names": None}
    out.update(json.loads(json.dumps(DEFAULT_FEATURES)))
    return out


def _column_arrays(steps: Dict[str, np.ndarray], with_cloud: bool) -> Dict[str, np.ndarray]:
    """Per-frame arrays of every non-video, non-default column, from an episode's hybrid fields."""
    out = {}
    for k, (dt, _shape, _, fields) in COLUMNS.items():
        parts = [np.asarray(steps[f]).reshape(len(steps["mode"]), -1) for f in fields]
        out[k] = np.concatenate(parts, axis=1).astype(dt)
    if with_cloud:
        out[CLOUD] = np.concatenate([steps["points_xyz"], steps["points_rgb"].astype(np.float32)], axis=2).astype(np.float32)
        out[CLOUD_COUNT] = np.asarray(steps["points_count"], np.int64)
    return out


def _arrow_column(pa, a: np.ndarray, shape: List[int]):
    if list(shape) == [1]:
        return pa.array(np.ascontiguousarray(a).reshape(-1))
    arr = pa.array(np.ascontiguousarray(a).reshape(-1))
    for d in reversed(shape):
        arr = pa.FixedSizeListArray.from_arrays(arr, int(d))
    return arr


def _step_chunk(chunk: int, file: int, chunks_size: int) -> Tuple[int, int]:
    return (chunk + 1, 0) if file + 1 >= chunks_size else (chunk, file + 1)


def _fmt_mb(v: float):
    return int(v) if float(v) == int(v) else float(v)


def _out_ok(out: Path, overwrite: bool, what: str) -> None:
    if out.exists() and not overwrite:
        raise ConfigError(f"{out} exists; choose another --out or pass --overwrite to replace {what}")


# ----------------------------------------------------------------------------------------------
# Export
# ----------------------------------------------------------------------------------------------


class _Writer:
    """Writes one LeRobot dataset into ``root`` (a temp folder), episode after episode."""

    def __init__(self, root: Path, cfg: ExportConfig):
        self.pa, self.pq = _media.require("pyarrow"), _media.require("pyarrow.parquet")
        self.root, self.cfg = root, cfg
        self.rows: List[Dict[str, Any]] = []
        self.ep_stats: List[Dict[str, Dict[str, np.ndarray]]] = []
        self.tasks: Dict[str, int] = {}
        self.index = 0
        self.data_at, self.data_tables, self.data_mb = (0, 0), [], 0.0
        self.video_at: Dict[str, Tuple[int, int]] = {}  # per video key: the (chunk, file) being written
        self.videos: Dict[str, _media.VideoFile] = {}
        self.feats: Optional[Dict[str, dict]] = None

    def _path(self, template: str, at: Tuple[int, int], **kw) -> Path:
        return self.root / template.format(chunk_index=at[0], file_index=at[1], **kw)

    def add(self, ep_index: int, ep: Episode) -> None:
        cfg, s = self.cfg, ep.steps
        T, (H, W) = len(s["mode"]), s["wrist_rgb"].shape[1:3]
        N = s["points_xyz"].shape[1] if cfg.with_cloud else None
        pix_fmt = _media.pick_pix_fmt(H, W, "yuv420p")
        images = {WRIST: s["wrist_rgb"], **{IMAGES + camera_of(k): s[k] for k in optional_fields(s)}}  # video key -> frames
        if len(images) != 1 + len(optional_fields(s)):
            raise DatasetError(cfg.path, "an external camera named 'wrist' clashes with observation.images.wrist", ep.name)
        cams = {k[len(IMAGES) :]: v.shape[1:3] for k, v in images.items() if k != WRIST}
        feats = features(H, W, cfg.fps, pix_fmt, N, cams)
        if self.feats is None:
            self.feats = feats
        elif feats != self.feats:
            raise DatasetError(
                cfg.path,
                f"wrist image {H}x{W} / external camera images {cams} / cloud size {N} differ from the first "
                "episode's; one LeRobot dataset holds one shape per feature",
                ep.name,
            )
        task_index = self.tasks.setdefault(ep.task, len(self.tasks))
        cols = _column_arrays(s, cfg.with_cloud)
        cols.update(
            {
                "timestamp": (np.arange(T) / cfg.fps).astype(np.float32),
                "frame_index": np.arange(T, dtype=np.int64),
                "episode_index": np.full(T, ep_index, np.int64),
                "task_index": np.full(T, task_index, np.int64),
                "index": np.arange(self.index, self.index + T, dtype=np.int64),
            }
        )
        table = self.pa.table({k: _arrow_column(self.pa, cols[k], feats[k]["shape"]) for k in feats if k in cols})
        mb = table.nbytes / 2**20
        if self.data_tables and self.data_mb + mb > cfg.data_files_size_in_mb:
            self._flush_data()
            self.data_at = _step_chunk(*self.data_at, cfg.chunks_size)
        self.data_tables.append(table)
        self.data_mb += mb
        spans = {key: self._add_video(key, frames) for key, frames in images.items()}
        stats = {k: _media.feature_stats(v, point_axis=(k == CLOUD)) for k, v in cols.items()}
        stats.update({key: _media.feature_stats(frames, image=True) for key, frames in images.items()})
        self.ep_stats.append(stats)
        row = {
            "episode_index": ep_index,
            "tasks": [ep.task],
            "length": T,
            "data/chunk_index": self.data_at[0],
            "data/file_index": self.data_at[1],
            "dataset_from_index": self.index,
            "dataset_to_index": self.index + T,
        }
        for key, (at, t0, t1) in spans.items():
            row.update(
                {
                    f"videos/{key}/chunk_index": at[0],
                    f"videos/{key}/file_index": at[1],
                    f"videos/{key}/from_timestamp": t0,
                    f"videos/{key}/to_timestamp": t1,
                }
            )
        row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
        row.update(_media.stats_columns(stats))
        self.rows.append(row)
        self.index += T

    def _add_video(self, key: str, frames: np.ndarray) -> Tuple[Tuple[int, int], float, float]:
        """Append an episode's frames to the video of ``key``: ((chunk, file), from_timestamp, to_timestamp).
        A new file begins when this episode would take the current one over the size limit."""
        cfg, v, at = self.cfg, self.videos.get(key), self.video_at.get(key, (0, 0))
        if v is not None and v.frames:
            est = v.bytes / v.frames * len(frames) / 2**20
            if v.bytes / 2**20 + est > cfg.video_files_size_in_mb:
                v.close()
                v, at = None, _step_chunk(*at, cfg.chunks_size)
        if v is None:
            H, W = frames.shape[1:3]
            pix_fmt = _media.pick_pix_fmt(H, W, "yuv420p")
            v = _media.VideoFile(str(self._path(VIDEO_PATH, at, video_key=key)), cfg.fps, H, W, cfg.crf, cfg.gop, pix_fmt)
        self.videos[key], self.video_at[key] = v, at
        t0, t1 = v.append(frames)
        return at, t0, t1

    def _flush_data(self) -> None:
        path = self._path(DATA_PATH, self.data_at)
        path.parent.mkdir(parents=True, exist_ok=True)
        self.pq.write_table(self.pa.concat_tables(self.data_tables), path, compression="snappy")
        self.data_tables, self.data_mb = [], 0.0

    def finish(self, sphinx_meta: Dict[str, Any]) -> Dict[str, Any]:
        pa, pq, cfg = self.pa, self.pq, self.cfg
        self._flush_data()
        for v in self.videos.values():
            v.close()
        ep_path = self._path(EPISODES_PATH, (0, 0))
        ep_path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(self.rows), ep_path, compression="snappy")
        self._write_tasks()
        keys = self.ep_stats[0].keys()
        stats = {k: _media.aggregate_stats([e[k] for e in self.ep_stats]) for k in keys}
        io.write_text(self.root / STATS_PATH, json.dumps(_media.jsonable_stats(stats), indent=4))
        n = len(self.rows)
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": cfg.robot_type,
            "total_episodes": n,
            "total_frames": self.index,
            "total_tasks": len(self.tasks),
            "chunks_size": cfg.chunks_size,
            "data_files_size_in_mb": _fmt_mb(cfg.data_files_size_in_mb),
            "video_files_size_in_mb": _fmt_mb(cfg.video_files_size_in_mb),
            "fps": cfg.fps,
            "splits": {"train": f"0:{n}"},
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH,
            "features": self.feats,
        }
        io.write_text(self.root / INFO_PATH, json.dumps(info, indent=4))
        io.write_text(self.root / SPHINX_PATH, io.dumps(sphinx_meta))
        return info

    def _write_tasks(self) -> None:
        """``meta/tasks.parquet`` as pandas writes it (lerobot reads it with ``pd.read_parquet``: the
        ``task`` column is the frame's index, ``task_index`` its one column)."""
        pa = self.pa
        names = list(self.tasks)
        pandas_meta = {
            "index_columns": ["task"],
            "column_indexes": [
                {
                    "name": None,
                    "field_name": None,
                    "pandas_type": "unicode",
                    "numpy_type": "object",
                    "metadata": {"encoding": "UTF-8"},
                }
            ],
            "columns": [
                {
                    "name": "task_index",
                    "field_name": "task_index",
                    "pandas_type": "int64",
                    "numpy_type": "int64",
                    "metadata": None,
                },
                {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
            ],
            "creator": {"library": "pyarrow", "version": pa.__version__},
            "pandas_version": "2.2.0",
        }
        schema = pa.schema([("task_index", pa.int64()), ("task", pa.string())], metadata={"pandas": json.dumps(pandas_meta)})
        table = pa.table({"task_index": [self.tasks[t] for t in names], "task": names}, schema=schema)
        self.pq.write_table(table, self.root / TASKS_PATH)


def _staged_dir(out: Path):
    """A fresh hidden temp folder beside ``out`` (``.<name>.tmp<pid>``)."""
    tmp = io.tmp_path(out)
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    return tmp


def _publish_dir(tmp: Path, out: Path) -> None:
    """Move the finished ``tmp`` folder to ``out``; an existing ``out`` is replaced only now."""
    if out.exists():
        old = out.with_name(f".{out.name}.old{os.getpid()}")
        shutil.rmtree(old, ignore_errors=True)
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)


def export_lerobot(cfg: ExportConfig) -> Dict[str, Any]:
    """Export the hybrid dataset ``cfg.path`` as a LeRobot v3.0 dataset folder ``cfg.out``; returns its info.json."""
    from sphinx_lab.data.reader import HybridDataset

    _media.require("pyarrow"), _media.require("av")
    ds = HybridDataset(cfg.path)
    ds.check()
    if len(ds) == 0:
        raise DatasetError(cfg.path, "has no committed episodes; nothing to export")
    out = Path(cfg.out)
    _out_ok(out, cfg.overwrite, "it")
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out} is a file; --out names the dataset folder to write")
    fields = [k for k in STEP_FIELDS if cfg.with_cloud or k not in CLOUD_FIELDS]  # + each episode's rgb_<camera>
    tmp = _staged_dir(out)
    try:
        w = _Writer(tmp, cfg)
        for i in range(len(ds)):
            w.add(i, ds.load(i, fields=fields + ds.extra_fields[i]))
        eps = [{k: m[k] for k in ("name", *(a for a in EPISODE_ATTRS if a != "num_steps"))} for m in ds.meta]
        root = {k: ds.attrs.get(k) for k in ("task", "task_spec_hash", "backend", "created")}
        root["package_versions"] = ds.package_versions
        info = w.finish(
            {
                "format": SPHINX_FORMAT,
                "version": 1,
                "source": os.path.basename(cfg.path),
                "with_cloud": cfg.with_cloud,
                "root": root,
                "episodes": eps,
            }
        )
        _publish_dir(tmp, out)
    except BaseException as e:
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(e, OSError) and e.errno in (errno.ENOSPC, errno.EFBIG):
            raise DiskFullError(
                f"{out}: {e.strerror} while exporting; nothing was written"
                f"{' and the old export is kept' if out.exists() else ''}. Free some space "
                "(or raise `ulimit -f`) and re-run"
            ) from e
        raise
    return info


def run_export(cfg: ExportConfig) -> None:
    info = export_lerobot(cfg)
    print(
        f"exported {info['total_episodes']} episodes ({info['total_frames']} frames at {info['fps']} fps) to {cfg.out} "
        f"(LeRobot {CODEBASE_VERSION}{', with the point cloud' if cfg.with_cloud else ''})",
        file=sys.stdout,
    )


# the import side lives in lerobot_read.py (file length); its names are part of this module's API
from sphinx_lab.export.lerobot_read import ImportConfig, LeRobotReader, import_lerobot, run_import  # noqa: E402, F401
