"""Writing a hybrid dataset: one writer per file, crash-safe commits, a full disk stops cleanly.

The layout and the commit protocol are described in :mod:`sphinx_lab.data.format` and
``docs/dataset_format.md``. A :class:`DatasetWriter` holds ``<file>.writer.lock`` (a second writer
fails at once, naming the holder's pid), waits while a reader holds the file, drops uncommitted
groups on open (by repacking), and reserves a commit's room first, so a full disk or a file-size
limit stops it with one :class:`~sphinx_lab.errors.DiskFullError` line.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import sys
import time
from typing import Dict, List, Optional

import numpy as np

from sphinx_lab import io
from sphinx_lab.data.format import (
    BIG_FIELDS,
    FORMAT_NAME,
    SCHEMA_VERSION,
    STEP_FIELDS,
    Episode,
    _coerce_steps,
    _decode,
    _h5,
    _is_busy,
    _open_read,
    optional_fields,
    package_versions,
    validate_episode_arrays,
)
from sphinx_lab.data.reader import HybridDataset
from sphinx_lab.errors import DatasetError, DiskFullError, LockError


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
        raise DiskFullError(
            f"{path}: the file-size limit (ulimit -f, {limit / 2**20:.1f} MiB) leaves no room for {what} "
            f"(~{need / 2**20:.1f} MiB more); {kept}raise the limit and re-run the same command to resume"
        )
    st = os.statvfs(os.path.dirname(os.path.abspath(path)))
    free = st.f_bavail * st.f_frsize
    if free < need:
        raise DiskFullError(
            f"{path}: the disk is full ({free / 2**20:.1f} MiB free, {what} needs ~{need / 2**20:.1f} MiB); "
            f"{kept}free some space and re-run the same command to resume"
        )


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
                raise DiskFullError(
                    f"{path}: no room for {what} (~{need / 2**20:.1f} MiB: {e.strerror}); {kept}free space "
                    "(or raise `ulimit -f`) and re-run the same command to resume"
                ) from None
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
    return int(raw * 1.02) + 64 * T * (len(BIG_FIELDS) + len(optional_fields(steps))) + 256 * 1024


def check_compatible(path: str, task: str, task_spec_hash: str) -> "HybridDataset":
    """Open the existing dataset ``path`` and check that a writer for ``task`` may append to it."""
    ds = HybridDataset(path)  # validates schema
    if ds.attrs.get("task") != task:
        raise DatasetError(
            path, f"holds task '{ds.attrs.get('task')}', not '{task}'", hint="choose another --out path or delete the file"
        )
    if ds.attrs.get("task_spec_hash") != task_spec_hash:
        raise DatasetError(
            path,
            "was generated from a different version of the task spec",
            hint="choose another --out path or delete the file to regenerate",
        )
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

    def __init__(
        self,
        path: str,
        task: str,
        task_spec_hash: str,
        backend: str,
        compression: str = "gzip",
        lock: bool = False,
        wait_timeout: Optional[float] = None,
        poll_s: float = 0.5,
    ):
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
                        raise DiskFullError(
                            f"{self.path}: disk full or file-size limit reached while creating the file; "
                            "free some space and re-run"
                        ) from None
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
                print(
                    f"waiting: {self.path} is open in another process (an h5py.File in a notebook?); close it there "
                    "and the episode in memory is committed as soon as the file is free",
                    file=sys.stderr,
                    flush=True,
                )
                told, last = True, now
            if self.wait_timeout is not None and now - t0 > self.wait_timeout:
                raise LockError(
                    f"{self.path} is held open by another process for over {self.wait_timeout:.0f} s; close it "
                    "(e.g. the notebook's h5py.File) and re-run the same command to resume"
                )
            time.sleep(self.poll_s)

    # -- recovery -----------------------------------------------------------------------------

    def _recover(self) -> None:
        """Drop episode groups that are not committed (a `.pending` or a moved but unlisted group)
        by repacking the committed episodes into a fresh file; a no-op on a clean file."""
        with _open_read(self.path) as f:
            committed = json.loads(_decode(f.attrs["committed"]))
            leftovers = [n for n in f["episodes"] if n not in committed]
        if leftovers:
            print(
                f"recovering {self.path}: dropping uncommitted {leftovers} from an interrupted commit "
                f"(repacking its {len(committed)} committed episodes)",
                file=sys.stderr,
                flush=True,
            )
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
            raise DiskFullError(
                f"{self.path}: disk full or file-size limit reached while repacking; the file is unchanged, "
                "free some space and re-run"
            ) from None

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
                    raise DiskFullError(
                        f"{self.path}: {what} while committing an episode; the {n_before} committed "
                        "episode(s) are safe, and the next run drops the partial one: free space (or raise "
                        "the limit) and re-run the same command to resume"
                    ) from None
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
        for k in list(STEP_FIELDS) + optional_fields(steps):  # the optional rgb_<camera> images where present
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
