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
      optional (validated when present; ``sphinx-lab generate --store-external-rgb``):
        rgb_<camera> (T, H, W, 3) uint8  an external camera's image (e.g. rgb_cam_left)

Crash safety: an episode is assembled in memory and committed in one short write: it is written
to ``/episodes/.pending`` and then moved to its final name, and the root attribute ``committed``
(the list of complete episodes) is updated last. The file is closed between commits, so a
process killed while producing an episode leaves the file untouched, and readers only ever see
episodes named in ``committed``. A writer that opens a file drops uncommitted groups (by repacking),
holds the writer lock ``<file>.writer.lock``, waits while another process holds the file open,
and reserves a commit's room first, so a full disk stops it with one :class:`DiskFullError` line.
Validation: opening (schema, attributes), :meth:`HybridDataset.check` (light),
:meth:`HybridDataset.validate` (full); see ``docs/dataset_format.md``.

This module holds the schema (names, dtypes, shapes, the mode constants), the :class:`Episode`
record and the validation of its arrays. The writer is :class:`sphinx_lab.data.writer.DatasetWriter`,
the reader :class:`sphinx_lab.data.reader.HybridDataset`; both import this module, never the reverse.
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import dataclass, field
from typing import Any, Dict, Optional, Sequence

import numpy as np

from sphinx_lab.errors import DatasetError, DiskFullError, LockError  # noqa: F401 (re-exported: ``from sphinx_lab.data.format import DatasetError``)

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
EXTERNAL_RGB_PREFIX = "rgb_"
"""Optional per-step fields ``rgb_<camera>`` (T, H, W, 3) uint8: an external camera's RGB image.
Old files without them stay valid (same schema version); present ones are validated."""
_CAMERA_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_]*")


def external_rgb_field(camera: str) -> str:
    """The optional field of camera ``camera``'s images: ``rgb_<camera>``."""
    return EXTERNAL_RGB_PREFIX + camera


def optional_fields(keys) -> list:
    """The optional per-step fields among ``keys`` (the ``rgb_<camera>`` ones), sorted."""
    return sorted(k for k in keys if isinstance(k, str) and k.startswith(EXTERNAL_RGB_PREFIX))


def camera_of(field_name: str) -> str:
    """``rgb_cam_left`` -> ``cam_left``."""
    return field_name[len(EXTERNAL_RGB_PREFIX) :]


EPISODE_ATTRS = (
    "seed",
    "success",
    "task",
    "backend",
    "demonstrator",
    "demonstrator_version",
    "controller",
    "cameras",
    "num_steps",
)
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


# ----------------------------------------------------------------------------------------------
# Validation
# ----------------------------------------------------------------------------------------------

BIG_FIELDS = ("points_xyz", "points_rgb", "wrist_rgb")
"""The image/cloud fields (the bulk of a file); the light check reads only their first step."""
SMALL_FIELDS = tuple(k for k in STEP_FIELDS if k not in BIG_FIELDS)
_FLOAT_FIELDS = tuple(k for k, (dt, _) in STEP_FIELDS.items() if np.dtype(dt).kind == "f")


def _first_bad_step(ok_per_step: np.ndarray) -> int:
    return int(np.argmax(~ok_per_step))


def _check_structure(arrays: Dict[str, Any], path, episode, strict_dtype: bool) -> int:
    """Fields present, one length T, per-step shapes, dtypes. ``arrays`` may hold numpy arrays or
    h5py datasets (only ``.shape`` / ``.dtype`` are read). Returns T."""
    missing = [k for k in STEP_FIELDS if k not in arrays]
    if missing:
        raise DatasetError(
            path,
            f"missing field(s) {missing}",
            episode,
            missing[0],
            hint="the file was written by an incompatible tool; regenerate it with `sphinx-lab generate`",
        )
    T = int(arrays["mode"].shape[0]) if len(arrays["mode"].shape) else 0
    if T == 0:
        raise DatasetError(path, "episode has no steps", episode, "mode")
    for k, (dt, tail) in STEP_FIELDS.items():
        a = arrays[k]
        shape = tuple(a.shape)
        if not shape or shape[0] != T:
            raise DatasetError(path, f"has shape {shape}, expected {T} steps (the length of 'mode')", episode, k)
        if tail is not None and shape[1:] != tail:
            raise DatasetError(path, f"per-step shape {shape[1:]}, expected {tail}", episode, k)
        if strict_dtype and np.dtype(a.dtype) != np.dtype(dt):
            raise DatasetError(
                path,
                f"dtype {np.dtype(a.dtype)}, expected {np.dtype(dt)}",
                episode,
                k,
                hint="the file was written by an incompatible tool or edited; regenerate it",
            )
    xyz = tuple(arrays["points_xyz"].shape)
    if len(xyz) != 3 or xyz[2] != 3 or xyz[1] == 0:
        raise DatasetError(path, f"shape {xyz}, expected (T, N, 3) with N > 0", episode, "points_xyz")
    if tuple(arrays["points_rgb"].shape) != xyz:
        raise DatasetError(path, f"shape {tuple(arrays['points_rgb'].shape)} != points_xyz {xyz}", episode, "points_rgb")
    for k in ["wrist_rgb"] + optional_fields(arrays):
        w = tuple(arrays[k].shape)
        if k != "wrist_rgb":
            if not _CAMERA_NAME.fullmatch(camera_of(k)):
                raise DatasetError(path, "is not a valid optional field name (rgb_<camera>, letters, digits and _)", episode, k)
            if not w or w[0] != T:
                raise DatasetError(path, f"has shape {w}, expected {T} steps (the length of 'mode')", episode, k)
            if strict_dtype and np.dtype(arrays[k].dtype) != np.uint8:
                raise DatasetError(
                    path,
                    f"dtype {np.dtype(arrays[k].dtype)}, expected uint8",
                    episode,
                    k,
                    hint="the file was written by an incompatible tool or edited; regenerate it",
                )
        if len(w) != 4 or w[3] != 3 or w[1] == 0 or w[2] == 0:
            raise DatasetError(path, f"shape {w}, expected (T, H, W, 3)", episode, k)
    return T


def _check_small_values(steps: Dict[str, np.ndarray], path, episode) -> None:
    """Values of the per-step fields other than the clouds and images: finite floats, mode
    values, non-empty clouds, unit quaternions, segment bookkeeping."""
    m = np.asarray(steps["mode"])
    bad = ~np.isin(m, (MODE_WAYPOINT, MODE_DENSE, MODE_TERMINATE))
    if bad.any():
        t = int(np.argmax(bad))
        raise DatasetError(
            path, f"invalid mode value {m[t].item()!r} at step {t} (0 waypoint, 1 dense, 2 terminate)", episode, "mode"
        )
    if m[-1] != MODE_TERMINATE or (m[:-1] == MODE_TERMINATE).any():
        t = int(np.argmax(m == MODE_TERMINATE)) if (m[:-1] == MODE_TERMINATE).any() else len(m) - 1
        raise DatasetError(
            path, f"an episode ends with exactly one terminate step (mode 2); step {t} breaks that", episode, "mode"
        )
    for k in _FLOAT_FIELDS:
        if k in BIG_FIELDS:
            continue
        a = np.asarray(steps[k])
        fin = np.isfinite(a).reshape(len(a), -1).all(axis=1)
        if k == "salient":  # no click on dense/terminate steps: NaN there (never Inf)
            fin |= (m != MODE_WAYPOINT) & np.isnan(a).reshape(len(a), -1).all(axis=1)
        if not fin.all():
            t = _first_bad_step(fin)
            what = "NaN or Inf" + (" on a waypoint step" if k == "salient" else "")
            raise DatasetError(
                path, f"{what} at step {t}", episode, k, hint="the file is corrupt or was written by a broken tool; regenerate it"
            )
    for k, cols in (("ee_quat", slice(0, 4)), ("action", slice(3, 7))):
        q = np.asarray(steps[k], np.float64)[:, cols]
        ok = np.abs(np.linalg.norm(q, axis=1) - 1.0) < 1e-2
        if not ok.all():
            t = _first_bad_step(ok)
            raise DatasetError(
                path, f"quaternion of norm {np.linalg.norm(q[t]):.4f} at step {t} (expected a unit quaternion)", episode, k
            )
    pc = np.asarray(steps["points_count"])
    if (pc <= 0).any():
        raise DatasetError(
            path,
            f"empty point cloud after cropping at step {int(np.argmax(pc <= 0))}",
            episode,
            "points_xyz",
            hint="the crop box misses the scene or the cameras see nothing; check the task's crop box and camera poses",
        )
    # segment bookkeeping: contiguous runs of one segment_id, each with one mode, start and length
    sid, start, slen = (np.asarray(steps[k]).astype(np.int64) for k in ("segment_id", "segment_start", "segment_len"))
    if (sid < 0).any() or (np.diff(sid) < 0).any():
        t = int(np.argmax(sid < 0)) if (sid < 0).any() else int(np.argmax(np.diff(sid) < 0)) + 1
        raise DatasetError(path, f"segment ids must be >= 0 and non-decreasing; step {t} has {sid[t]}", episode, "segment_id")
    bounds = np.flatnonzero(np.diff(sid)) + 1
    for a, b in zip(np.r_[0, bounds], np.r_[bounds, len(sid)]):
        a, b = int(a), int(b)
        if (start[a:b] != a).any():
            t = a + int(np.argmax(start[a:b] != a))
            raise DatasetError(
                path,
                f"step {t} of segment {sid[a]} has segment_start {start[t]}, the segment starts at step {a}",
                episode,
                "segment_start",
            )
        if (slen[a:b] != slen[a]).any() or slen[a] < b - a:
            raise DatasetError(
                path,
                f"segment {sid[a]} (steps {a}..{b - 1}) has segment_len {sorted(set(slen[a:b].tolist()))}, "
                f"expected one value >= its {b - a} steps",
                episode,
                "segment_len",
            )
        if (m[a:b] != m[a]).any():
            raise DatasetError(
                path, f"segment {sid[a]} (steps {a}..{b - 1}) mixes modes {sorted(set(m[a:b].tolist()))}", episode, "mode"
            )


def _check_big_values(steps: Dict[str, np.ndarray], path, episode) -> None:
    xyz = steps.get("points_xyz")
    if xyz is not None and not np.isfinite(xyz).all():
        bad = int(np.argwhere(~np.isfinite(xyz).reshape(len(xyz), -1).all(axis=1))[0, 0])
        raise DatasetError(path, f"NaN or Inf in points at step {bad}", episode, "points_xyz")


def validate_episode_arrays(
    steps: Dict[str, np.ndarray], path="<memory>", episode: Optional[str] = None, strict_dtype: bool = False
) -> None:
    """Check an episode's per-step arrays (the optional ``rgb_<camera>`` ones where present):
    every field present, one length, per-step shapes,
    dtypes (``strict_dtype``: exactly the schema's, as on read), finite values (``salient`` may be
    NaN where no click exists: dense and terminate steps), mode values, unit quaternions, non-empty
    clouds and the segment bookkeeping (``segment_start``/``segment_len`` constant over each run of
    one ``segment_id``, ``segment_start`` = the run's first step). Raises :class:`DatasetError`
    naming the file, the episode and the field."""
    _check_structure(steps, path, episode, strict_dtype)
    _check_small_values(steps, path, episode)
    _check_big_values(steps, path, episode)


def _coerce_steps(steps: Dict[str, np.ndarray], path, episode) -> Dict[str, np.ndarray]:
    """The arrays in the schema's dtypes; a lossy cast (a float with fractional, NaN or Inf values
    into an integer field) is a :class:`DatasetError`."""
    out = {}
    dtypes = [(k, dt) for k, (dt, _) in STEP_FIELDS.items()] + [(k, np.uint8) for k in optional_fields(steps)]
    for k, dt in dtypes:
        if k not in steps:
            continue
        a = np.asarray(steps[k])
        if np.dtype(dt).kind in "iu" and a.dtype.kind not in "iub":
            if a.dtype.kind != "f" or not np.isfinite(a).all() or (a != np.round(a)).any():
                raise DatasetError(path, f"dtype {a.dtype} with non-integer values, expected {np.dtype(dt)}", episode, k)
        if k in STEP_FIELDS or a.dtype == np.uint8:
            out[k] = np.ascontiguousarray(a, dtype=dt)
        elif a.size and (a.min() < 0 or a.max() > 255):
            raise DatasetError(path, f"values {a.min()}..{a.max()} outside 0..255 of a uint8 image", episode, k)
        else:
            out[k] = np.ascontiguousarray(a, dtype=dt)
    return out


def _decode(v):
    return v.decode() if isinstance(v, bytes) else v


def _json_attr(path, attrs, key, episode=None):
    try:
        return json.loads(_decode(attrs[key]))
    except (ValueError, TypeError):
        raise DatasetError(
            path,
            "attribute is not valid JSON (the file is corrupt or was edited)",
            episode,
            key,
            hint="regenerate the dataset, or restore it from a copy",
        ) from None


def _int_attr(path, value, key, episode=None) -> int:
    try:
        f = float(_decode(value))
        if not np.isfinite(f) or f != int(f):
            raise ValueError
        return int(f)
    except (ValueError, TypeError):
        raise DatasetError(
            path,
            f"attribute {_decode(value)!r} is not an integer",
            episode,
            key,
            hint="the file is corrupt or was edited; regenerate it",
        ) from None


def check_duplicate_seeds(path, names: Sequence[str], seeds: Sequence[int]) -> None:
    first: Dict[int, str] = {}
    for n, s in zip(names, seeds):
        if s in first:
            raise DatasetError(
                path,
                f"seed {s} is stored twice (also in {first[s]})",
                n,
                "seed",
                hint="two writers appended to the file at once; regenerate it (one `sphinx-lab generate` per file)",
            )
        first[s] = n


# ----------------------------------------------------------------------------------------------
# Opening HDF5 files next to other processes
# ----------------------------------------------------------------------------------------------
# HDF5 (>= 1.10) locks the file itself while it is open: readers take a shared lock, a writer an
# exclusive one, and an open that cannot get its lock fails at once (BlockingIOError, errno 11).
# We keep that locking on (it protects a reader from a file changing under it) and wait instead.


def _is_busy(e: BaseException) -> bool:
    return isinstance(e, BlockingIOError) or "unable to lock file" in str(e)


def _open_read(path: str, timeout: float = 60.0):
    """``h5py.File(path, "r")``, waiting while a writer holds the file for a commit."""
    h5py = _h5()
    t0 = time.time()
    while True:
        try:
            return h5py.File(path, "r")
        except OSError as e:
            if not _is_busy(e):
                raise
            if time.time() - t0 > timeout:
                raise DatasetError(
                    path,
                    f"is held open for writing by another process for over {timeout:.0f} s",
                    hint="wait for the writer (`sphinx-lab generate`) to commit, or stop it",
                ) from None
            time.sleep(0.05)
