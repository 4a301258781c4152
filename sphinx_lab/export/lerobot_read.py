"""The import side of the LeRobot v3.0 format: ``sphinx-lab import lerobot DIR --out PATH.h5``.

Reads a folder written by ``sphinx-lab export lerobot --with-cloud`` (the layout is described in
:mod:`sphinx_lab.export.lerobot` and ``docs/export.md``) back into a hybrid dataset: every
non-video field exactly, the wrist images (and the external cameras' ``rgb_<camera>`` images, where
exported) as the H.264 video decodes them. The counts, indices,
timestamps and video spans are checked on the way; a mismatch is one :class:`DatasetError`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Dict, List, Optional, Tuple

import numpy as np
import tyro

from sphinx_lab import io
from sphinx_lab.data.format import STEP_FIELDS, Episode, external_rgb_field
from sphinx_lab.errors import ConfigError, DatasetError
from sphinx_lab.export import _media
from sphinx_lab.export.lerobot import (
    CLOUD,
    CLOUD_COUNT,
    CODEBASE_VERSION,
    COLUMNS,
    DEFAULT_FEATURES,
    IMAGES,
    INFO_PATH,
    SPHINX_FORMAT,
    SPHINX_PATH,
    WRIST,
    _out_ok,
)


@dataclass
class ImportConfig:
    """``sphinx-lab import lerobot DIR --out PATH.h5``: a sphinx-lab LeRobot export -> a hybrid dataset."""

    path: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="DIR")] = ""
    """The LeRobot v3.0 dataset folder, as written by `sphinx-lab export lerobot --with-cloud`."""
    out: str = ""
    """The hybrid dataset file (.h5) to write (refused if it exists, unless --overwrite)."""
    overwrite: bool = False
    """Replace an existing --out file (only once the new one is complete)."""

    def __post_init__(self):
        usage = "usage: sphinx-lab import lerobot DIR --out PATH.h5"
        if not self.path:
            raise ConfigError(f"sphinx-lab import lerobot needs the dataset folder DIR ({usage})")
        if not self.out:
            raise ConfigError(f"sphinx-lab import lerobot needs --out PATH.h5 ({usage})")


def _numpy_column(col, shape: List[int], dtype: str) -> np.ndarray:
    arr = col.combine_chunks() if hasattr(col, "combine_chunks") else col
    n = len(arr)
    if list(shape) != [1]:
        for _ in shape:
            arr = arr.flatten()
    return np.asarray(arr.to_numpy(zero_copy_only=False)).astype(dtype).reshape((n,) + tuple(shape if shape != [1] else ()))


# ----------------------------------------------------------------------------------------------
# Import
# ----------------------------------------------------------------------------------------------


def _read_json(root: Path, rel: str) -> Any:
    p = root / rel
    if not p.is_file():
        raise DatasetError(root, f"missing {rel}; is this a LeRobot v3.0 dataset written by `sphinx-lab export lerobot`?")
    try:
        return io.read_json(p)
    except ValueError:
        raise DatasetError(root, f"{rel} is not valid JSON (the folder is corrupt)") from None


class LeRobotReader:
    """Reads a sphinx-lab LeRobot v3.0 export back into :class:`Episode` s (``len``, ``load(i)``)."""

    def __init__(self, path: str):
        self.pa, self.pq = _media.require("pyarrow"), _media.require("pyarrow.parquet")
        _media.require("av")
        self.root = root = Path(path)
        if not root.is_dir():
            what = "is a file, not a dataset folder" if root.is_file() else "not found"
            raise DatasetError(root, f"{what}; pass the folder written by `sphinx-lab export lerobot`")
        self.info = info = _read_json(root, INFO_PATH)
        if info.get("codebase_version") != CODEBASE_VERSION:
            raise DatasetError(
                root,
                f"has codebase_version {info.get('codebase_version')!r}; this reader reads {CODEBASE_VERSION!r}",
                field="codebase_version",
            )
        self.sphinx = _read_json(root, SPHINX_PATH)
        if self.sphinx.get("format") != SPHINX_FORMAT:
            raise DatasetError(root, f"{SPHINX_PATH} is not a sphinx-lab export description")
        self.fps, self.feats = int(info["fps"]), info["features"]
        need = [WRIST, *COLUMNS, *DEFAULT_FEATURES]
        missing = [k for k in need if k not in self.feats]
        if missing:
            raise DatasetError(root, f"features {missing} are missing from {INFO_PATH}", field=missing[0])
        if CLOUD not in self.feats or CLOUD_COUNT not in self.feats:
            raise DatasetError(
                root,
                "holds no point cloud, which a hybrid dataset needs; "
                "export it again with `sphinx-lab export lerobot ... --with-cloud`",
            )
        files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
        if not files:
            raise DatasetError(root, "no episodes metadata (meta/episodes/chunk-*/file-*.parquet)")
        rows = [r for f in files for r in self.pq.read_table(f).to_pylist()]
        self.episodes = sorted(rows, key=lambda r: r["episode_index"])
        if len(self.episodes) != info.get("total_episodes") or len(self.episodes) != len(self.sphinx["episodes"]):
            raise DatasetError(
                root,
                f"{len(self.episodes)} episode rows, but info.json says {info.get('total_episodes')} "
                f"and {SPHINX_PATH} lists {len(self.sphinx['episodes'])}",
            )
        # the video features: the wrist and any external camera's (observation.images.<camera>)
        self.video_keys = [WRIST] + [k for k, f in self.feats.items() if f.get("dtype") == "video" and k != WRIST]
        bad = [k for k in self.video_keys if not k.startswith(IMAGES)]
        if bad:
            raise DatasetError(root, f"video feature {bad[0]!r} is not an observation.images.<camera> of a sphinx-lab export")
        self._data: Dict[Tuple[int, int], Any] = {}
        self._video: Dict[str, Tuple[Any, Optional[Dict[int, np.ndarray]]]] = {}

    def __len__(self) -> int:
        return len(self.episodes)

    def _table(self, at: Tuple[int, int]):
        if at not in self._data:
            p = self.root / self.info["data_path"].format(chunk_index=at[0], file_index=at[1])
            if not p.is_file():
                raise DatasetError(self.root, f"missing data file {p.relative_to(self.root)}")
            self._data = {at: self.pq.read_table(p)}  # one file in memory at a time
        return self._data[at]

    def _frames(self, key: str, at: Tuple[int, int]) -> Dict[int, np.ndarray]:
        """The decoded frames of video file ``at`` of ``key`` (one file per key in memory at a time)."""
        if self._video.get(key, (None,))[0] != at:
            p = self.root / self.info["video_path"].format(video_key=key, chunk_index=at[0], file_index=at[1])
            if not p.is_file():
                raise DatasetError(self.root, f"missing video file {p.relative_to(self.root)}")
            self._video[key] = (at, _media.read_video(str(p), self.fps)[0])
        return self._video[key][1]

    def _episode_frames(self, row: Dict[str, Any], key: str, T: int, name: str) -> np.ndarray:
        """An episode's (T, H, W, 3) frames of video ``key``, its span checked against its length."""
        f0, f1 = (float(row[f"videos/{key}/{k}_timestamp"]) * self.fps for k in ("from", "to"))
        if abs(f1 - f0 - T) > 1e-3 or abs(f0 - round(f0)) > 1e-3:
            raise DatasetError(
                self.root,
                f"video span {f0 / self.fps:.4f}..{f1 / self.fps:.4f} s does not hold {T} frames at {self.fps} fps",
                name,
                key,
            )
        frames = self._frames(key, (row[f"videos/{key}/chunk_index"], row[f"videos/{key}/file_index"]))
        idx = range(int(round(f0)), int(round(f0)) + T)
        lost = [j for j in idx if j not in frames]
        if lost:
            raise DatasetError(
                self.root, f"the video file lacks {len(lost)} of the episode's {T} frames (first: {lost[0]})", name, key
            )
        return np.stack([frames[j] for j in idx])

    def load(self, i: int) -> Episode:
        row, meta, root = self.episodes[i], self.sphinx["episodes"][i], self.root
        name, T = meta.get("name", f"episode {i}"), int(row["length"])
        pc = self.pa.compute
        table = self._table((row["data/chunk_index"], row["data/file_index"]))
        rows = table.filter(pc.equal(table["episode_index"], row["episode_index"]))
        cols = {
            k: _numpy_column(rows[k], self.feats[k]["shape"], self.feats[k]["dtype"])
            for k in rows.column_names
            if k in self.feats
        }
        if len(rows) != T or not (cols["frame_index"] == np.arange(T)).all():
            raise DatasetError(root, f"{len(rows)} data rows for an episode of length {T} (or frame_index out of order)", name)
        if not (cols["index"] == np.arange(row["dataset_from_index"], row["dataset_to_index"])).all():
            raise DatasetError(root, "index column disagrees with dataset_from_index/dataset_to_index", name, "index")
        if not np.allclose(cols["timestamp"], np.arange(T) / self.fps, atol=1e-4):
            raise DatasetError(root, f"timestamps are not frame_index / fps ({self.fps})", name, "timestamp")
        images = {key: self._episode_frames(row, key, T, name) for key in self.video_keys}
        st = cols["observation.state"]
        cloud = cols[CLOUD]
        steps = {
            "ee_pos": st[:, 0:3],
            "ee_quat": st[:, 3:7],
            "gripper": st[:, 7],
            "action": cols["action"],
            "mode": cols["mode"],
            "waypoint": cols["waypoint"],
            "salient": cols["salient_point"],
            "segment_id": cols["segment_index"],
            "segment_start": cols["segment_start"],
            "segment_len": cols["segment_len"],
            "points_xyz": cloud[..., :3],
            "points_rgb": cloud[..., 3:],
            "points_count": cols[CLOUD_COUNT],
            "wrist_rgb": images[WRIST],
        }
        steps = {k: np.ascontiguousarray(steps[k], dtype=dt) for k, (dt, _) in STEP_FIELDS.items()}
        steps.update({external_rgb_field(k[len(IMAGES) :]): v for k, v in images.items() if k != WRIST})
        return Episode(
            steps=steps,
            seed=int(meta["seed"]),
            success=bool(meta["success"]),
            task=meta["task"],
            backend=meta["backend"],
            demonstrator=meta["demonstrator"],
            demonstrator_version=str(meta["demonstrator_version"]),
            controller=meta["controller"],
            cameras=meta["cameras"],
            name=name,
        )


def import_lerobot(cfg: ImportConfig) -> int:
    """Rebuild a hybrid dataset ``cfg.out`` from the sphinx-lab LeRobot export ``cfg.path``; returns the episodes written."""
    from sphinx_lab.data.writer import DatasetWriter, writer_lock_path

    r = LeRobotReader(cfg.path)
    out = Path(cfg.out)
    _out_ok(out, cfg.overwrite, "it")
    if out.is_dir():
        raise ConfigError(f"{out} is a folder; --out names the hybrid dataset file (.h5) to write")
    root = r.sphinx["root"]
    with io.atomic_path(out) as tmp:
        try:
            if tmp.exists():
                tmp.unlink()
            w = DatasetWriter(str(tmp), task=root["task"], task_spec_hash=root["task_spec_hash"], backend=root["backend"])
            for i in range(len(r)):
                w.append(r.load(i))
            w.close()
        finally:
            Path(writer_lock_path(str(tmp))).unlink(missing_ok=True)
    return len(r)


def run_import(cfg: ImportConfig) -> None:
    n = import_lerobot(cfg)
    print(f"imported {n} episodes from {cfg.path} into {cfg.out}")
