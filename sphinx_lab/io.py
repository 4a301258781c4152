"""File helpers: atomic writes, JSON, advisory locks, conversion to JSON-able values.

Every file the project writes goes through :func:`atomic_write` (a temp file in the same folder,
flushed and fsynced, then ``os.replace``), so a reader never sees a half-written file and a killed
writer leaves at most a ``.<name>.tmp<pid>`` file, which the next write replaces.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import json
import os
from pathlib import Path
from typing import Any, Callable, Iterator, Union

import numpy as np

from sphinx_lab.errors import DiskFullError, LockError

PathLike = Union[str, os.PathLike]


def tmp_path(path: PathLike) -> Path:
    """The temp file an atomic write of ``path`` uses (same folder, so ``os.replace`` is atomic)."""
    path = Path(path)
    return path.with_name(f".{path.name}.tmp{os.getpid()}")


@contextlib.contextmanager
def atomic_path(path: PathLike) -> Iterator[Path]:
    """Yield a temp path to write ``path``'s content to; on success it replaces ``path``
    atomically, on an error it is removed (nothing half-made is left behind), and a full disk
    (ENOSPC) or file-size limit (EFBIG) becomes one :class:`DiskFullError`::

        with atomic_path("ckpt.pt") as tmp:
            torch.save(obj, tmp)
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = tmp_path(path)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException as e:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(e, OSError) and not isinstance(e, DiskFullError) and e.errno in (errno.ENOSPC, errno.EFBIG):
            raise DiskFullError(
                f"{path}: {e.strerror} while writing it; the previous version (if any) is kept. "
                "Free some space (or raise `ulimit -f`) and re-run: the work resumes"
            ) from e
        raise


def atomic_write(path: PathLike, write: Callable[[Any], None], mode: str = "w") -> None:
    """Write ``path`` atomically: ``write(f)`` fills an open temp file, which is fsynced and then
    replaces ``path``."""
    with atomic_path(path) as tmp:
        with open(tmp, mode) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())


def write_text(path: PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    atomic_write(path, lambda f: f.write(text))


def to_jsonable(x: Any) -> Any:
    """``x`` with numpy scalars/arrays, paths, tuples and dataclasses turned into JSON types."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: to_jsonable(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, dict):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.bool_, np.integer, np.floating)):
        return x.item()
    if isinstance(x, Path):
        return str(x)
    return x


def _default(o: Any) -> Any:
    y = to_jsonable(o)
    return str(o) if y is o else y


def dumps(obj: Any, indent: int = 2) -> str:
    """JSON text of ``obj`` (keys sorted; numpy values and dataclasses converted)."""
    return json.dumps(to_jsonable(obj), indent=indent, sort_keys=True, default=_default)


def write_json(path: PathLike, obj: Any, indent: int = 2) -> None:
    """Write ``obj`` as JSON to ``path`` atomically."""
    write_text(path, dumps(obj, indent=indent))


def read_json(path: PathLike) -> Any:
    with open(path) as f:
        return json.load(f)


@contextlib.contextmanager
def file_lock(path: PathLike, what: str, blocking: bool = False) -> Iterator[None]:
    """An exclusive advisory lock (``fcntl.flock``) on the file ``path`` for the ``with`` block.

    The lock is released when the block ends or the holder dies (no stale locks). The lock file
    records the holder's pid. Non-blocking (the default), a second holder gets :class:`LockError`
    at once, naming ``what`` and the holder's pid."""
    import fcntl

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
        except OSError as e:
            if e.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise
            holder = ""
            with contextlib.suppress(OSError, ValueError):
                holder = f" by pid {int(os.pread(fd, 32, 0).decode().strip())}"
            raise LockError(f"{what} is in use{holder} (lock {path}); wait for it to finish or stop it first") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)


def lock_held(path: PathLike) -> bool:
    """Whether a holder has :func:`file_lock` on ``path`` now (a running sweep, say).

    The probe opens the file read-only and asks for a *shared* lock without waiting: it fails
    only while an exclusive holder has it. Nothing is written, so a read-only copy of a folder can
    be probed, and the probe's hold lasts only the call. A missing or unreadable lock file counts
    as free."""
    import fcntl

    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        return False
    except OSError as e:
        return e.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK)
    finally:
        os.close(fd)


def path_inside(path: PathLike, root: PathLike) -> Union[Path, None]:
    """``path`` relative to ``root`` when it lies inside it (a relative ``path`` is read from
    ``root``), else None: how a results file names a folder so that another clone can open it."""
    here = Path(root).resolve()
    try:  # "../x" resolves outside root
        return (here / path).resolve().relative_to(here)
    except ValueError:
        return None
