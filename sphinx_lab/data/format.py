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
episodes named in ``committed``. A writer that opens a file drops uncommitted groups (by repacking),
holds the writer lock ``<file>.writer.lock``, waits while another process holds the file open,
and reserves a commit's room first, so a full disk stops it with one :class:`DiskFullError` line.
Validation: opening (schema, attributes), :meth:`HybridDataset.check` (light),
:meth:`HybridDataset.validate` (full); see ``docs/dataset_format.md``.
"""
from __future__ import annotations

import contextlib
import errno
import json
import os
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Dict, Iterator, List, Optional, Sequence

import numpy as np

from sphinx_lab import io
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
        raise DatasetError(path, f"missing field(s) {missing}", episode, missing[0],
                           hint="the file was written by an incompatible tool; regenerate it with `sphinx-lab generate`")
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
            raise DatasetError(path, f"dtype {np.dtype(a.dtype)}, expected {np.dtype(dt)}", episode, k,
                               hint="the file was written by an incompatible tool or edited; regenerate it")
    xyz = tuple(arrays["points_xyz"].shape)
    if len(xyz) != 3 or xyz[2] != 3 or xyz[1] == 0:
        raise DatasetError(path, f"shape {xyz}, expected (T, N, 3) with N > 0", episode, "points_xyz")
    if tuple(arrays["points_rgb"].shape) != xyz:
        raise DatasetError(path, f"shape {tuple(arrays['points_rgb'].shape)} != points_xyz {xyz}", episode, "points_rgb")
    w = tuple(arrays["wrist_rgb"].shape)
    if len(w) != 4 or w[3] != 3 or w[1] == 0 or w[2] == 0:
        raise DatasetError(path, f"shape {w}, expected (T, H, W, 3)", episode, "wrist_rgb")
    return T


def _check_small_values(steps: Dict[str, np.ndarray], path, episode) -> None:
    """Values of the per-step fields other than the clouds and images: finite floats, mode
    values, non-empty clouds, unit quaternions, segment bookkeeping."""
    m = np.asarray(steps["mode"])
    bad = ~np.isin(m, (MODE_WAYPOINT, MODE_DENSE, MODE_TERMINATE))
    if bad.any():
        t = int(np.argmax(bad))
        raise DatasetError(path, f"invalid mode value {m[t].item()!r} at step {t} (0 waypoint, 1 dense, 2 terminate)",
                           episode, "mode")
    if m[-1] != MODE_TERMINATE or (m[:-1] == MODE_TERMINATE).any():
        t = int(np.argmax(m == MODE_TERMINATE)) if (m[:-1] == MODE_TERMINATE).any() else len(m) - 1
        raise DatasetError(path, f"an episode ends with exactly one terminate step (mode 2); step {t} breaks that",
                           episode, "mode")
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
            raise DatasetError(path, f"{what} at step {t}", episode, k,
                               hint="the file is corrupt or was written by a broken tool; regenerate it")
    for k, cols in (("ee_quat", slice(0, 4)), ("action", slice(3, 7))):
        q = np.asarray(steps[k], np.float64)[:, cols]
        ok = np.abs(np.linalg.norm(q, axis=1) - 1.0) < 1e-2
        if not ok.all():
            t = _first_bad_step(ok)
            raise DatasetError(path, f"quaternion of norm {np.linalg.norm(q[t]):.4f} at step {t} (expected a unit quaternion)",
                               episode, k)
    pc = np.asarray(steps["points_count"])
    if (pc <= 0).any():
        raise DatasetError(path, f"empty point cloud after cropping at step {int(np.argmax(pc <= 0))}", episode, "points_xyz",
                           hint="the crop box misses the scene or the cameras see nothing; check the task's crop box and camera poses")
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
            raise DatasetError(path, f"step {t} of segment {sid[a]} has segment_start {start[t]}, the segment starts at step {a}",
                               episode, "segment_start")
        if (slen[a:b] != slen[a]).any() or slen[a] < b - a:
            raise DatasetError(path, f"segment {sid[a]} (steps {a}..{b - 1}) has segment_len {sorted(set(slen[a:b].tolist()))}, "
                               f"expected one value >= its {b - a} steps", episode, "segment_len")
        if (m[a:b] != m[a]).any():
            raise DatasetError(path, f"segment {sid[a]} (steps {a}..{b - 1}) mixes modes {sorted(set(m[a:b].tolist()))}",
                               episode, "mode")


def _check_big_values(steps: Dict[str, np.ndarray], path, episode) -> None:
    xyz = steps.get("points_xyz")
    if xyz is not None and not np.isfinite(xyz).all():
        bad = int(np.argwhere(~np.isfinite(xyz).reshape(len(xyz), -1).all(axis=1))[0, 0])
        raise DatasetError(path, f"NaN or Inf in points at step {bad}", episode, "points_xyz")


def validate_episode_arrays(steps: Dict[str, np.ndarray], path="<memory>", episode: Optional[str] = None,
                            strict_dtype: bool = False) -> None:
    """Check an episode's per-step arrays: every field present, one length, per-step shapes,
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
    for k, (dt, _) in STEP_FIELDS.items():
        if k not in steps:
            continue
        a = np.asarray(steps[k])
        if np.dtype(dt).kind in "iu" and a.dtype.kind not in "iub":
            if a.dtype.kind != "f" or not np.isfinite(a).all() or (a != np.round(a)).any():
                raise DatasetError(path, f"dtype {a.dtype} with non-integer values, expected {np.dtype(dt)}", episode, k)
        out[k] = np.ascontiguousarray(a, dtype=dt)
    return out


def _decode(v):
    return v.decode() if isinstance(v, bytes) else v


def _json_attr(path, attrs, key, episode=None):
    try:
        return json.loads(_decode(attrs[key]))
    except (ValueError, TypeError):
        raise DatasetError(path, "attribute is not valid JSON (the file is corrupt or was edited)", episode, key,
                           hint="regenerate the dataset, or restore it from a copy") from None


def _int_attr(path, value, key, episode=None) -> int:
    try:
        f = float(_decode(value))
        if not np.isfinite(f) or f != int(f):
            raise ValueError
        return int(f)
    except (ValueError, TypeError):
        raise DatasetError(path, f"attribute {_decode(value)!r} is not an integer", episode, key,
                           hint="the file is corrupt or was edited; regenerate it") from None


def check_duplicate_seeds(path, names: Sequence[str], seeds: Sequence[int]) -> None:
    first: Dict[int, str] = {}
    for n, s in zip(names, seeds):
        if s in first:
            raise DatasetError(path, f"seed {s} is stored twice (also in {first[s]})", n, "seed",
                               hint="two writers appended to the file at once; regenerate it "
                                    "(one `sphinx-lab generate` per file)")
        first[s] = n


# ----------------------------------------------------------------------------------------------
# Opening HDF5 files next to other processes
# ----------------------------------------------------------------------------------------------
# HDF5 (>= 1.10) locks the file itself while it is open: readers take a shared lock, a writer an
# exclusive one, and an open that cannot get its lock fails at once (BlockingIOError, errno 11).
# We keep that locking on (it protects a reader from a file changing under it) and wait instead.


def _is_busy(e: BaseException) -> bool:
    return isinstance(e, BlockingIOError) or "unable to lock file" in str(e)



def _disk_full_errno(e: BaseException) -> Optional[int]:
    """ENOSPC / EFBIG if ``e`` (an OSError, or h5py's error with HDF5's ``errno = N``) is one."""
    import re

    codes = (errno.ENOSPC, errno.EFBIG, errno.EDQUOT)
    if getattr(e, "errno", None) in codes:
        return e.errno
    for m in re.finditer(r"errno = (\d+)", str(e)):
        if int(m.group(1)) in codes:
            return int(m.group(1))
    return None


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
                raise DatasetError(path, f"is held open for writing by another process for over {timeout:.0f} s",
                                   hint="wait for the writer (`sphinx-lab generate`) to commit, or stop it") from None
            time.sleep(0.05)


def file_size_limit() -> Optional[int]:
    """The soft RLIMIT_FSIZE (``ulimit -f``) in bytes, or None when unlimited."""
    try:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
        return None if soft == resource.RLIM_INFINITY else int(soft)
    except (ImportError, OSError, ValueError):
        return None


def ensure_space(path: str, need: int, what: str, committed: int = 0) -> None:
    """Raise :class:`DiskFullError` unless ``need`` more bytes fit in ``path`` (its folder's free
    space and the file-size limit)."""
    cur = os.path.getsize(path) if os.path.exists(path) else 0
    limit = file_size_limit()
    kept = f"the {committed} committed episode(s) are safe; " if committed else ""
    if limit is not None and cur + need > limit:
        raise DiskFullError(f"{path}: the file-size limit (ulimit -f, {limit / 2**20:.1f} MiB) leaves no room for {what} "
                            f"(~{need / 2**20:.1f} MiB more); {kept}raise the limit and re-run the same command to resume")
    st = os.statvfs(os.path.dirname(os.path.abspath(path)))
    free = st.f_bavail * st.f_frsize
    if free < need:
        raise DiskFullError(f"{path}: the disk is full ({free / 2**20:.1f} MiB free, {what} needs ~{need / 2**20:.1f} MiB); "
                            f"{kept}free some space and re-run the same command to resume")


def reserve_space(path: str, need: int, what: str, committed: int = 0) -> None:
    """Allocate ``need`` bytes at the end of ``path`` (``posix_fallocate``) before HDF5 writes
    there, so a commit cannot run out of room half-way: a full disk or ``ulimit -f`` shows here, as
    :class:`DiskFullError`, while the file is untouched. HDF5 accepts a file longer than its
    end-of-allocation mark and truncates it back to that mark when the file is closed."""
    if not hasattr(os, "posix_fallocate"):
        return
    fd = os.open(path, os.O_RDWR)
    try:
        size = os.fstat(fd).st_size
        try:
            os.posix_fallocate(fd, size, need)
        except OSError as e:
            os.ftruncate(fd, size)
            if e.errno in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT):
                kept = f"the {committed} committed episode(s) are safe; " if committed else ""
                raise DiskFullError(f"{path}: no room for {what} (~{need / 2**20:.1f} MiB: {e.strerror}); {kept}free space "
                                    "(or raise `ulimit -f`) and re-run the same command to resume") from None
            if e.errno not in (errno.EOPNOTSUPP, errno.EINVAL, errno.ENOSYS):
                raise
    finally:
        os.close(fd)


def _close_quietly(f, e: BaseException) -> None:
    """Close an h5py file after a failed commit without HDF5's noise: the failing objects of the
    commit are released (and the file closed) with unraisable-exception printing switched off."""
    import traceback

    hook = sys.unraisablehook
    sys.unraisablehook = lambda u: None
    try:
        if e.__traceback__ is not None:
            traceback.clear_frames(e.__traceback__)
        try:
            f.close()
        except Exception:
            pass
        import gc

        gc.collect()
    finally:
        sys.unraisablehook = hook


def _episode_bytes(steps: Dict[str, np.ndarray]) -> int:
    """An upper bound of the bytes one episode adds to a file (raw data + HDF5 metadata)."""
    raw = sum(int(np.asarray(a).nbytes) for a in steps.values())
    T = len(steps["mode"])
    return int(raw * 1.02) + 64 * T * len(BIG_FIELDS) + 256 * 1024


def check_compatible(path: str, task: str, task_spec_hash: str) -> "HybridDataset":
    """Open the existing dataset ``path`` and check that a writer for ``task`` may append to it."""
    ds = HybridDataset(path)  # validates schema
    if ds.attrs.get("task") != task:
        raise DatasetError(path, f"holds task '{ds.attrs.get('task')}', not '{task}'",
                           hint="choose another --out path or delete the file")
    if ds.attrs.get("task_spec_hash") != task_spec_hash:
        raise DatasetError(path, "was generated from a different version of the task spec",
                           hint="choose another --out path or delete the file to regenerate")
    return ds


def writer_lock_path(path: str) -> str:
    """The sibling lock file of a dataset's writer: ``<path>.writer.lock`` (it holds the pid)."""
    return str(path) + ".writer.lock"


class DatasetWriter:
    """Append episodes to a hybrid dataset file, atomically per episode.

    >>> w = DatasetWriter("data/can.h5", task="can", task_spec_hash="…", backend="maniskill")
    >>> w.append(episode)          # committed (visible to readers) when this returns
    >>> w.committed_seeds()        # for resuming an interrupted generation run

    One writer per file: ``lock=True`` (what ``sphinx-lab generate`` uses, best as
    ``with DatasetWriter(..., lock=True) as w:``) holds the exclusive lock ``<path>.writer.lock``
    until :meth:`close`; otherwise each operation takes it briefly. Either way a second writer gets
    :class:`~sphinx_lab.errors.LockError` naming the holder's pid.

    Opening an existing file recovers it: episode groups not in ``committed`` (left by a writer
    killed, or stopped by a full disk, during a commit) are dropped by repacking the committed
    episodes into a fresh file. A commit that would not fit (free space, ``ulimit -f``) raises
    :class:`~sphinx_lab.errors.DiskFullError` before touching the file.

    While another process holds the file open (an ``h5py.File`` in a notebook), HDF5's own file
    lock forbids writing: the writer then waits, with a message every minute, and the episode in
    memory is committed as soon as the file is free (``wait_timeout`` seconds at most; None: no
    limit, then :class:`~sphinx_lab.errors.LockError`).
    """

    def __init__(self, path: str, task: str, task_spec_hash: str, backend: str, compression: str = "gzip",
                 lock: bool = False, wait_timeout: Optional[float] = None, poll_s: float = 0.5):
        self.path = str(path)
        self.lock_path = writer_lock_path(self.path)
        self.compression = compression
        self.wait_timeout, self.poll_s = wait_timeout, poll_s
        self._stack = contextlib.ExitStack()
        self._held = False
        h5py = _h5()
        try:
            if lock:
                self._stack.enter_context(io.file_lock(self.lock_path, f"dataset {self.path}"))
                self._held = True
            with self._op_lock():
                if os.path.exists(self.path):
                    check_compatible(self.path, task, task_spec_hash)
                    self._recover()
                else:
                    ensure_space(self.path, 1 << 20, "a new dataset file")
                    try:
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
                    except (OSError, RuntimeError) as e:
                        if _disk_full_errno(e) is None:
                            raise
                        raise DiskFullError(f"{self.path}: disk full or file-size limit reached while creating the file; "
                                            "free some space and re-run") from None
        except BaseException:
            self.close()
            raise

    # -- locking / lifetime -------------------------------------------------------------------

    def _op_lock(self):
        return contextlib.nullcontext() if self._held else io.file_lock(self.lock_path, f"dataset {self.path}")

    def close(self) -> None:
        """Release the writer lock (if held). Every committed episode is already on disk."""
        self._held = False
        self._stack.close()

    def __enter__(self) -> "DatasetWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    def _open_write(self):
        """``h5py.File(path, "a")``, waiting (with a message) while another process holds it open."""
        h5py = _h5()
        t0 = last = time.time()
        told = False
        while True:
            try:
                return h5py.File(self.path, "a")
            except OSError as e:
                if not _is_busy(e):
                    raise
            now = time.time()
            if not told or now - last >= 60:
                print(f"waiting: {self.path} is open in another process (an h5py.File in a notebook?); close it there "
                      "and the episode in memory is committed as soon as the file is free", file=sys.stderr, flush=True)
                told, last = True, now
            if self.wait_timeout is not None and now - t0 > self.wait_timeout:
                raise LockError(f"{self.path} is held open by another process for over {self.wait_timeout:.0f} s; close it "
                                "(e.g. the notebook's h5py.File) and re-run the same command to resume")
            time.sleep(self.poll_s)

    # -- recovery -----------------------------------------------------------------------------

    def _recover(self) -> None:
        """Drop episode groups that are not committed (a `.pending` or a moved but unlisted group)
        by repacking the committed episodes into a fresh file; a no-op on a clean file."""
        with _open_read(self.path) as f:
            committed = json.loads(_decode(f.attrs["committed"]))
            leftovers = [n for n in f["episodes"] if n not in committed]
        if leftovers:
            print(f"recovering {self.path}: dropping uncommitted {leftovers} from an interrupted commit "
                  f"(repacking its {len(committed)} committed episodes)", file=sys.stderr, flush=True)
            self.repack()

    def repack(self) -> None:
        """Rewrite the file with only its committed episodes (atomically: the old file stays
        until the new one is complete)."""
        h5py = _h5()
        ensure_space(self.path, os.path.getsize(self.path) + (1 << 20), "repacking the file")
        try:
            with io.atomic_path(self.path) as tmp:
                with _open_read(self.path) as src, h5py.File(tmp, "w") as dst:
                    committed = json.loads(_decode(src.attrs["committed"]))
                    for k, v in src.attrs.items():
                        dst.attrs[k] = v
                    eps = dst.create_group("episodes")
                    for n in committed:
                        src.copy(src["episodes"][n], eps, name=n)
        except (OSError, RuntimeError) as e:
            if _disk_full_errno(e) is None:
                raise
            raise DiskFullError(f"{self.path}: disk full or file-size limit reached while repacking; the file is unchanged, "
                                "free some space and re-run") from None

    # -- reading ------------------------------------------------------------------------------

    def committed(self) -> List[str]:
        with _open_read(self.path) as f:
            return json.loads(_decode(f.attrs["committed"]))

    def committed_seeds(self) -> List[int]:
        with _open_read(self.path) as f:
            names = json.loads(_decode(f.attrs["committed"]))
            return [int(f["episodes"][n].attrs["seed"]) for n in names]

    # -- writing ------------------------------------------------------------------------------

    def append(self, ep: Episode) -> str:
        """Validate and commit one episode; returns its name (``ep_000012``)."""
        steps = _coerce_steps(ep.steps, self.path, "<new>")
        validate_episode_arrays(steps, self.path, "<new>", strict_dtype=True)
        with self._op_lock():
            n_before = len(self.committed())
            need = _episode_bytes(steps)
            ensure_space(self.path, need, "the next episode", n_before)
            reserve_space(self.path, need, "the next episode", n_before)
            f = self._open_write()
            seen: List[BaseException] = []  # errors HDF5 raises while h5py frees objects (printed by default)
            hook = sys.unraisablehook
            sys.unraisablehook = lambda u: seen.append(u.exc_value)
            try:
                name = self._commit(f, ep, steps)
                if any(_disk_full_errno(x) for x in seen):
                    raise next(x for x in seen if _disk_full_errno(x))
            except BaseException as e:
                code = _disk_full_errno(e) if isinstance(e, Exception) else None
                _close_quietly(f, e)
                if code is not None:
                    what = "the disk is full" if code != errno.EFBIG else "the file-size limit (ulimit -f) was reached"
                    raise DiskFullError(f"{self.path}: {what} while committing an episode; the {n_before} committed "
                                        "episode(s) are safe, and the next run drops the partial one: free space (or raise "
                                        "the limit) and re-run the same command to resume") from None
                raise
            finally:
                sys.unraisablehook = hook
            f.close()
        return name

    def _commit(self, f, ep: Episode, steps: Dict[str, np.ndarray]) -> str:
        committed = json.loads(_decode(f.attrs["committed"]))
        name = f"ep_{len(committed):06d}"
        eps = f["episodes"]
        for n in (".pending", name):
            if n in eps:  # a leftover of an interrupted commit (normally dropped on open)
                del eps[n]
        g = eps.create_group(".pending")
        for k, (dt, _) in STEP_FIELDS.items():
            a = steps[k]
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
        g.attrs["controller"] = json.dumps(io.to_jsonable(ep.controller))
        g.attrs["cameras"] = json.dumps(io.to_jsonable(ep.cameras))
        g.attrs["num_steps"] = ep.num_steps
        f.flush()
        eps.move(".pending", name)
        f.attrs["committed"] = json.dumps(committed + [name])
        f.flush()
        return name


class HybridDataset:
    """Read-only view of a hybrid dataset file. Validates the schema on open.

    ``len(ds)`` episodes; ``ds[i]`` loads episode ``i`` fully (validated) as an :class:`Episode`.
    :meth:`check` is the light validation (attributes, shapes, dtypes, the small per-step arrays,
    duplicate seeds: what plain ``sphinx-lab inspect`` runs), :meth:`validate` the full one (also
    every cloud and image). The file is open only during a call, never between calls.
    """

    def __init__(self, path: str):
        self.path = str(path)
        if not os.path.exists(self.path):
            raise DatasetError(self.path, "file not found",
                               hint="generate one with `sphinx-lab generate --task can --out data/can.h5`")
        if os.path.isdir(self.path):
            raise DatasetError(self.path, "is a folder, not a dataset file")
        try:
            f = _open_read(self.path)
        except OSError as e:
            raise DatasetError(self.path, f"cannot be opened as HDF5 ({e.__class__.__name__}: {e}); the file is truncated or corrupt",
                               hint="regenerate it, or restore it from a copy") from None
        with f:
            attrs = {k: _decode(v) for k, v in f.attrs.items()}
            if attrs.get("format") != FORMAT_NAME:
                raise DatasetError(self.path, f"is not a {FORMAT_NAME} dataset (format={attrs.get('format')!r})")
            ver = attrs.get("schema_version")
            if ver is None or _int_attr(self.path, ver, "schema_version") != SCHEMA_VERSION:
                raise DatasetError(self.path, f"has schema version {ver}, this sphinx-lab reads version {SCHEMA_VERSION}",
                                   field="schema_version", hint="regenerate the dataset with this version of sphinx-lab")
            for k in ROOT_ATTRS:
                if k not in attrs:
                    raise DatasetError(self.path, "missing root attribute", field=k)
            names = _json_attr(self.path, attrs, "committed")
            if not isinstance(names, list) or not all(isinstance(n, str) for n in names) or len(set(names)) != len(names):
                raise DatasetError(self.path, "corrupt episode index (expected a list of distinct episode names)",
                                   field="committed")
            self.names: List[str] = names
            self.attrs = attrs
            self.package_versions = _json_attr(self.path, attrs, "package_versions")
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
                m = {k: _decode(v) for k, v in g.attrs.items()}
                m["controller"] = _json_attr(self.path, g.attrs, "controller", n)
                m["cameras"] = _json_attr(self.path, g.attrs, "cameras", n)
                m["seed"] = _int_attr(self.path, m["seed"], "seed", n)
                m["num_steps"] = _int_attr(self.path, m["num_steps"], "num_steps", n)
                m["name"] = n
                self.meta.append(m)

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, i: int) -> Episode:
        return self.load(i)

    def __iter__(self) -> Iterator[Episode]:
        for i in range(len(self)):
            yield self.load(i)

    def _read(self, i: int, keys: Sequence[str], first_step_only: Sequence[str] = ()) -> Dict[str, Any]:
        """Read fields of episode ``i`` (the ``first_step_only`` ones: only their first step; the
        ``shape`` and ``dtype`` of every read field are checked against the file's metadata)."""
        n = self.names[i]
        try:
            with _open_read(self.path) as f:
                g = f["episodes"][n]
                steps: Dict[str, Any] = {}
                for k in keys:
                    try:
                        d = g[k]
                        if k in first_step_only:
                            if len(d.shape) and d.shape[0]:
                                d[0]  # reads (and decompresses) one chunk: a broken chunk index shows
                            steps[k] = _Meta(d.shape, d.dtype)
                        else:
                            steps[k] = d[()]
                    except KeyError:
                        raise DatasetError(self.path, "missing field", episode=n, field=k) from None
                    except (OSError, RuntimeError, ValueError) as e:
                        raise DatasetError(self.path, f"unreadable data ({e})", episode=n, field=k,
                                           hint="the file is truncated or corrupt; regenerate it") from None
        except OSError as e:
            raise DatasetError(self.path, f"cannot be read ({e})", episode=n) from None
        return steps

    def load(self, i: int, fields: Optional[Sequence[str]] = None) -> Episode:
        """Load episode ``i`` (optionally only some fields; validation then covers those)."""
        n = self.names[i]
        keys = list(STEP_FIELDS) if fields is None else list(fields)
        steps = self._read(i, keys)
        m = self.meta[i]
        if fields is None:
            validate_episode_arrays(steps, self.path, n, strict_dtype=True)
            self._check_num_steps(i, steps)
        elif "points_xyz" in steps:
            _check_big_values(steps, self.path, n)
        return Episode(steps=steps, seed=int(m["seed"]), success=bool(m["success"]), task=m["task"], backend=m["backend"],
                       demonstrator=m["demonstrator"], demonstrator_version=m["demonstrator_version"],
                       controller=m["controller"], cameras=m["cameras"], name=n)

    def _check_num_steps(self, i: int, steps: Dict[str, Any]) -> None:
        T = int(steps["mode"].shape[0])
        if self.meta[i]["num_steps"] != T:
            raise DatasetError(self.path, f"num_steps {self.meta[i]['num_steps']} but the arrays hold {T} steps",
                               self.names[i], "num_steps")

    def check_episode(self, i: int) -> None:
        """The light check of episode ``i``: shapes and dtypes of every field, the values of the
        small per-step arrays, one step of each cloud/image field."""
        n = self.names[i]
        steps = self._read(i, list(STEP_FIELDS), first_step_only=BIG_FIELDS)
        _check_structure(steps, self.path, n, strict_dtype=True)
        _check_small_values(steps, self.path, n)
        self._check_num_steps(i, steps)

    def check(self) -> None:
        """The light validation (cheap: attributes, shapes, dtypes, finiteness and bookkeeping of the
        small per-step arrays, duplicate seeds); raises :class:`DatasetError`."""
        check_duplicate_seeds(self.path, self.names, [m["seed"] for m in self.meta])
        for i in range(len(self)):
            self.check_episode(i)

    def validate(self) -> None:
        """Load and check every episode fully (slow on big files); raises :class:`DatasetError`."""
        check_duplicate_seeds(self.path, self.names, [m["seed"] for m in self.meta])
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


class _Meta:
    """The ``shape``/``dtype`` of a field that was not read in full (the light check)."""

    def __init__(self, shape, dtype):
        self.shape, self.dtype = tuple(shape), np.dtype(dtype)
