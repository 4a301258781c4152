"""The hybrid dataset format: one HDF5 file per dataset, append-by-episode, crash-safe.

See ``docs/dataset_format.md`` for the full layout. In short::

    /                       attrs: format, schema_version, created, task, task_spec_hash,
                                   backend, package_versions (JSON), committed (JSON list)
    /episodes/ep_000000/    attrs: seed, success, task, backend, demonstrator,
                                   demonstrator_version, controller (JSON), cameras (JSON),
                                   num_steps
        points_xyz   (T, N, 3) float32   fused, cropped world-frame cloud (N fixed)
        points_rgb   (T, N, 3) uint8
        points_count (T,)      int32     real points before padding to N (> 0)
        wrist_rgb    (T, H, W, 3) uint8
        ee_pos       (T, 3) float32      proprio: TCP position (world)
        ee_quat      (T, 4) float32      proprio: TCP orientation, wxyz (world)
        gripper      (T,)   float32      proprio: measured opening, 1 open .. 0 closed
        action       (T, 8) float32      commanded ee target: pos (3), quat wxyz (4), gripper (1)
        mode         (T,)   uint8        0 waypoint, 1 dense, 2 terminate
        waypoint     (T, 7) float32      w_t': pos (3), tool Euler xyz (3), gripper (1)
        segment_id   (T,)   int32        index of the segment this step belongs to
        segment_start(T,)   int32        t' (first step of the segment)
        segment_len  (T,)   int32        k_t' (controller steps of the segment)
        salient      (T, 3) float32      z_t': demonstrator's salient point (world)

Crash safety: an episode is assembled in memory and committed in one short write: it is written
to ``/episodes/.pending`` and then moved to its final name, and the root attribute ``committed``
(the list of complete episodes) is updated last. The file is closed between commits, so a
process killed while producing an episode leaves the file untouched, and readers only ever see
episodes named in ``committed``.
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from typing import Any, Dict, Iterator, List, Optional, Sequence

import numpy as np

from sphinx_lab import io
from sphinx_lab.errors import DatasetError  # noqa: F401 (re-exported: ``from sphinx_lab.data.format import DatasetError``)

FORMAT_NAME = "sphinx-lab-hybrid"
SCHEMA_VERSION = 1
MODE_WAYPOINT, MODE_DENSE, MODE_TERMINATE = 0, 1, 2
MODE_NAMES = ("waypoint", "dense", "terminate")
"""Mode labels m_t of a hybrid step (the only definition in the package)."""

# field -> (dtype, per-step trailing shape; None = from data)
STEP_FIELDS: Dict[str, tuple] = {
    "points_xyz": (np.float32, None),
    "points_rgb": (np.uint8, None),
    "points_count": (np.int32, ()),
    "wrist_rgb": (np.uint8, None),
    "ee_pos": (np.float32, (3,)),
    "ee_quat": (np.float32, (4,)),
    "gripper": (np.float32, ()),
    "action": (np.float32, (8,)),
    "mode": (np.uint8, ()),
    "waypoint": (np.float32, (7,)),
    "segment_id": (np.int32, ()),
    "segment_start": (np.int32, ()),
    "segment_len": (np.int32, ()),
    "salient": (np.float32, (3,)),
}
EPISODE_ATTRS = ("seed", "success", "task", "backend", "demonstrator", "demonstrator_version", "controller", "cameras", "num_steps")
ROOT_ATTRS = ("format", "schema_version", "created", "task", "task_spec_hash", "package_versions", "committed")


@dataclass
class Episode:
    """One demonstration in memory: per-step arrays (see module docstring) + metadata."""

    steps: Dict[str, np.ndarray]
    seed: int
    success: bool
    task: str
    backend: str
    demonstrator: str
    demonstrator_version: str
    controller: Dict[str, Any] = field(default_factory=dict)
    cameras: Dict[str, Any] = field(default_factory=dict)
    name: str = ""

    @property
    def num_steps(self) -> int:
        return int(len(self.steps["mode"]))

    def __getitem__(self, key: str) -> np.ndarray:
        return self.steps[key]


def package_versions() -> Dict[str, str]:
    from importlib import metadata

    out = {}
    for pkg in ("sphinx-lab", "numpy", "h5py", "torch", "mani-skill", "sapien", "pybullet"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    return out


def _h5():
    import h5py

    return h5py


def validate_episode_arrays(steps: Dict[str, np.ndarray], path="<memory>", episode: Optional[str] = None) -> None:
    """Check an episode's per-step arrays: every field present, same length, right dtype/shape,
    finite non-empty clouds. Raises :class:`DatasetError`."""
    missing = [k for k in STEP_FIELDS if k not in steps]
    if missing:
        raise DatasetError(path, f"missing field(s) {missing}", episode, missing[0],
                           hint="the file was written by an incompatible tool; regenerate it with `sphinx-lab generate`")
    T = len(steps["mode"])
    if T == 0:
        raise DatasetError(path, "episode has no steps", episode, "mode")
    for k, (dt, tail) in STEP_FIELDS.items():
        a = steps[k]
        if a.shape[0] != T:
            raise DatasetError(path, f"has {a.shape[0]} steps, expected {T}", episode, k)
        if tail is not None and tuple(a.shape[1:]) != tail:
            raise DatasetError(path, f"per-step shape {tuple(a.shape[1:])}, expected {tail}", episode, k)
    xyz = steps["points_xyz"]
    if xyz.ndim != 3 or xyz.shape[2] != 3:
        raise DatasetError(path, f"shape {xyz.shape}, expected (T, N, 3)", episode, "points_xyz")
    if steps["points_rgb"].shape != xyz.shape:
        raise DatasetError(path, f"shape {steps['points_rgb'].shape} != points_xyz {xyz.shape}", episode, "points_rgb")
    if xyz.shape[1] == 0 or (np.asarray(steps["points_count"]) <= 0).any():
        bad = int(np.argmax(np.asarray(steps["points_count"]) <= 0)) if xyz.shape[1] else 0
        raise DatasetError(path, f"empty point cloud after cropping at step {bad}", episode, "points_xyz",
                           hint="the crop box misses the scene or the cameras see nothing; check the task's crop box and camera poses")
    if not np.isfinite(xyz).all():
        bad = int(np.argwhere(~np.isfinite(xyz).all(axis=(1, 2)))[0, 0])
        raise DatasetError(path, f"NaN or Inf in points at step {bad}", episode, "points_xyz")
    w = steps["wrist_rgb"]
    if w.ndim != 4 or w.shape[3] != 3:
        raise DatasetError(path, f"shape {w.shape}, expected (T, H, W, 3)", episode, "wrist_rgb")
    m = np.asarray(steps["mode"])
    if (m > MODE_TERMINATE).any():
        raise DatasetError(path, f"invalid mode value {int(m.max())}", episode, "mode")


class DatasetWriter:
    """Append episodes to a hybrid dataset file, atomically per episode.

    >>> w = DatasetWriter("data/can.h5", task="can", task_spec_hash="…", backend="maniskill")
    >>> w.append(episode)          # committed (visible to readers) when this returns
    >>> w.committed_seeds()        # for resuming an interrupted generation run
    """

    def __init__(self, path: str, task: str, task_spec_hash: str, backend: str, compression: str = "gzip"):
        self.path = str(path)
        self.compression = compression
        h5py = _h5()
        if os.path.exists(self.path):
            ds = HybridDataset(self.path)  # validates schema
            if ds.attrs.get("task") != task:
                raise DatasetError(self.path, f"holds task '{ds.attrs.get('task')}', not '{task}'",
                                   hint="choose another --out path or delete the file")
            if ds.attrs.get("task_spec_hash") != task_spec_hash:
                raise DatasetError(self.path, "was generated from a different version of the task spec",
                                   hint="choose another --out path or delete the file to regenerate")
            with h5py.File(self.path, "a") as f:  # drop an uncommitted leftover
                if "episodes/.pending" in f:
                    del f["episodes/.pending"]
        else:
            with io.atomic_path(self.path) as tmp, h5py.File(tmp, "w") as f:
                f.attrs["format"] = FORMAT_NAME
                f.attrs["schema_version"] = SCHEMA_VERSION
                f.attrs["created"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
                f.attrs["task"] = task
                f.attrs["task_spec_hash"] = task_spec_hash
                f.attrs["backend"] = backend
                f.attrs["package_versions"] = json.dumps(package_versions())
                f.attrs["committed"] = "[]"
                f.create_group("episodes")

    def committed(self) -> List[str]:
        with _h5().File(self.path, "r") as f:
            return json.loads(f.attrs["committed"])

    def committed_seeds(self) -> List[int]:
        with _h5().File(self.path, "r") as f:
            names = json.loads(f.attrs["committed"])
            return [int(f["episodes"][n].attrs["seed"]) for n in names]

    def append(self, ep: Episode) -> str:
        """Validate and commit one episode; returns its name (``ep_000012``)."""
        validate_episode_arrays(ep.steps, self.path, "<new>")
        h5py = _h5()
        with h5py.File(self.path, "a") as f:
            committed = json.loads(f.attrs["committed"])
            name = f"ep_{len(committed):06d}"
            eps = f["episodes"]
            if ".pending" in eps:
                del eps[".pending"]
            g = eps.create_group(".pending")
            for k, (dt, _) in STEP_FIELDS.items():
                a = np.ascontiguousarray(ep.steps[k], dtype=dt)
                kw = {}
                if a.ndim >= 2 and a.nbytes > 4096:
                    kw = dict(chunks=(1,) + a.shape[1:], compression=self.compression, shuffle=True)
                g.create_dataset(k, data=a, **kw)
            g.attrs["seed"] = int(ep.seed)
            g.attrs["success"] = bool(ep.success)
            g.attrs["task"] = ep.task
            g.attrs["backend"] = ep.backend
            g.attrs["demonstrator"] = ep.demonstrator
            g.attrs["demonstrator_version"] = str(ep.demonstrator_version)
            g.attrs["controller"] = json.dumps(ep.controller)
            g.attrs["cameras"] = json.dumps(ep.cameras)
            g.attrs["num_steps"] = ep.num_steps
            f.flush()
            eps.move(".pending", name)
            f.attrs["committed"] = json.dumps(committed + [name])
            f.flush()
        return name


class HybridDataset:
    """Read-only view of a hybrid dataset file. Validates the schema on open.

    ``len(ds)`` episodes; ``ds[i]`` loads episode ``i`` fully (validated) as an :class:`Episode`.
    """

    def __init__(self, path: str):
        self.path = str(path)
        if not os.path.exists(self.path):
            raise DatasetError(self.path, "file not found",
                               hint="generate one with `sphinx-lab generate --task can --out data/can.h5`")
        h5py = _h5()
        try:
            f = h5py.File(self.path, "r")
        except OSError as e:
            raise DatasetError(self.path, f"cannot be opened as HDF5 ({e.__class__.__name__}: {e}); the file is truncated or corrupt",
                               hint="regenerate it, or restore it from a copy") from None
        with f:
            attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
            if attrs.get("format") != FORMAT_NAME:
                raise DatasetError(self.path, f"is not a {FORMAT_NAME} dataset (format={attrs.get('format')!r})")
            ver = attrs.get("schema_version")
            if ver is None or int(ver) != SCHEMA_VERSION:
                raise DatasetError(self.path, f"has schema version {ver}, this sphinx-lab reads version {SCHEMA_VERSION}",
                                   field="schema_version", hint="regenerate the dataset with this version of sphinx-lab")
            for k in ROOT_ATTRS:
                if k not in attrs:
                    raise DatasetError(self.path, "missing root attribute", field=k)
            try:
                self.names: List[str] = json.loads(attrs["committed"])
            except Exception:
                raise DatasetError(self.path, "corrupt episode index", field="committed") from None
            self.attrs = attrs
            self.package_versions = json.loads(attrs["package_versions"])
            if "episodes" not in f:
                raise DatasetError(self.path, "missing group", field="episodes")
            self.meta: List[Dict[str, Any]] = []
            for n in self.names:
                if n not in f["episodes"]:
                    raise DatasetError(self.path, "listed as committed but missing", episode=n)
                g = f["episodes"][n]
                for k in EPISODE_ATTRS:
                    if k not in g.attrs:
                        raise DatasetError(self.path, "missing episode attribute", episode=n, field=k)
                for k in STEP_FIELDS:
                    if k not in g:
                        raise DatasetError(self.path, "missing field", episode=n, field=k,
                                           hint="the file is incomplete or from an incompatible writer; regenerate it")
                m = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in g.attrs.items()}
                m["controller"] = json.loads(m["controller"])
                m["cameras"] = json.loads(m["cameras"])
                m["name"] = n
                self.meta.append(m)

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, i: int) -> Episode:
        return self.load(i)

    def __iter__(self) -> Iterator[Episode]:
        for i in range(len(self)):
            yield self.load(i)

    def load(self, i: int, fields: Optional[Sequence[str]] = None) -> Episode:
        """Load episode ``i`` (optionally only some fields; validation then covers those)."""
        n = self.names[i]
        h5py = _h5()
        try:
            with h5py.File(self.path, "r") as f:
                g = f["episodes"][n]
                keys = list(STEP_FIELDS) if fields is None else list(fields)
                steps = {}
                for k in keys:
                    try:
                        steps[k] = g[k][()]
                    except KeyError:
                        raise DatasetError(self.path, "missing field", episode=n, field=k) from None
                    except OSError as e:
                        raise DatasetError(self.path, f"unreadable data ({e})", episode=n, field=k,
                                           hint="the file is truncated or corrupt; regenerate it") from None
        except OSError as e:
            raise DatasetError(self.path, f"cannot be read ({e})", episode=n) from None
        if fields is None:
            validate_episode_arrays(steps, self.path, n)
        elif "points_xyz" in steps and not np.isfinite(steps["points_xyz"]).all():
            raise DatasetError(self.path, "NaN or Inf in points", n, "points_xyz")
        m = self.meta[i]
        return Episode(steps=steps, seed=int(m["seed"]), success=bool(m["success"]), task=m["task"], backend=m["backend"],
                       demonstrator=m["demonstrator"], demonstrator_version=m["demonstrator_version"],
                       controller=m["controller"], cameras=m["cameras"], name=n)

    def validate(self) -> None:
        """Load and check every episode (slow on big files); raises :class:`DatasetError`."""
        for i in range(len(self)):
            self.load(i)

    def summary(self) -> Dict[str, Any]:
        """Episodes, steps, steps per mode, waypoints per episode, demo success rate, size."""
        steps = 0
        per_mode = [0] * len(MODE_NAMES)
        wps = []
        for i in range(len(self)):
            e = self.load(i, fields=("mode", "segment_id"))
            m = e["mode"]
            steps += len(m)
            for k in range(len(MODE_NAMES)):
                per_mode[k] += int((m == k).sum())
            wps.append(len(np.unique(e["segment_id"][m == MODE_WAYPOINT])))
        succ = [bool(m["success"]) for m in self.meta]
        return {
            "path": self.path,
            "task": self.attrs["task"],
            "backend": self.attrs.get("backend", "?"),
            "schema_version": int(self.attrs["schema_version"]),
            "created": self.attrs["created"],
            "episodes": len(self),
            "steps": steps,
            "steps_per_mode": dict(zip(MODE_NAMES, per_mode)),
            "waypoints_per_episode": (float(np.mean(wps)) if wps else 0.0, int(min(wps)) if wps else 0, int(max(wps)) if wps else 0),
            "success_rate": float(np.mean(succ)) if succ else float("nan"),
            "size_mb": os.path.getsize(self.path) / 2**20,
        }
