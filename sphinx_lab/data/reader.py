"""Reading a hybrid dataset: :class:`HybridDataset`, a validated read-only view.

The layout is described in :mod:`sphinx_lab.data.format` and ``docs/dataset_format.md``.
"""

from __future__ import annotations

import hashlib
import json
import os
from typing import Any, Dict, Iterator, List, Optional, Sequence

import numpy as np

from sphinx_lab.data.format import (
    BIG_FIELDS,
    EPISODE_ATTRS,
    FORMAT_NAME,
    MODE_NAMES,
    MODE_WAYPOINT,
    ROOT_ATTRS,
    SCHEMA_VERSION,
    STEP_FIELDS,
    Episode,
    _check_big_values,
    _check_small_values,
    _check_structure,
    _decode,
    _int_attr,
    _json_attr,
    _open_read,
    camera_of,
    check_duplicate_seeds,
    optional_fields,
    validate_episode_arrays,
)
from sphinx_lab.errors import DatasetError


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
            raise DatasetError(
                self.path, "file not found", hint="generate one with `sphinx-lab generate --task can --out data/can.h5`"
            )
        if os.path.isdir(self.path):
            raise DatasetError(self.path, "is a folder, not a dataset file")
        try:
            f = _open_read(self.path)
        except OSError as e:
            raise DatasetError(
                self.path,
                f"cannot be opened as HDF5 ({e.__class__.__name__}: {e}); the file is truncated or corrupt",
                hint="regenerate it, or restore it from a copy",
            ) from None
        with f:
            attrs = {k: _decode(v) for k, v in f.attrs.items()}
            if attrs.get("format") != FORMAT_NAME:
                raise DatasetError(self.path, f"is not a {FORMAT_NAME} dataset (format={attrs.get('format')!r})")
            ver = attrs.get("schema_version")
            if ver is None or _int_attr(self.path, ver, "schema_version") != SCHEMA_VERSION:
                raise DatasetError(
                    self.path,
                    f"has schema version {ver}, this sphinx-lab reads version {SCHEMA_VERSION}",
                    field="schema_version",
                    hint="regenerate the dataset with this version of sphinx-lab",
                )
            for k in ROOT_ATTRS:
                if k not in attrs:
                    raise DatasetError(self.path, "missing root attribute", field=k)
            names = _json_attr(self.path, attrs, "committed")
            if not isinstance(names, list) or not all(isinstance(n, str) for n in names) or len(set(names)) != len(names):
                raise DatasetError(
                    self.path, "corrupt episode index (expected a list of distinct episode names)", field="committed"
                )
            self.names: List[str] = names
            self.attrs = attrs
            self.package_versions = _json_attr(self.path, attrs, "package_versions")
            if "episodes" not in f:
                raise DatasetError(self.path, "missing group", field="episodes")
            self.meta: List[Dict[str, Any]] = []
            self.extra_fields: List[List[str]] = []
            """Per episode, its optional fields (the ``rgb_<camera>`` images), sorted."""
            for n in self.names:
                if n not in f["episodes"]:
                    raise DatasetError(self.path, "listed as committed but missing", episode=n)
                g = f["episodes"][n]
                for k in EPISODE_ATTRS:
                    if k not in g.attrs:
                        raise DatasetError(self.path, "missing episode attribute", episode=n, field=k)
                for k in STEP_FIELDS:
                    if k not in g:
                        raise DatasetError(
                            self.path,
                            "missing field",
                            episode=n,
                            field=k,
                            hint="the file is incomplete or from an incompatible writer; regenerate it",
                        )
                m = {k: _decode(v) for k, v in g.attrs.items()}
                m["controller"] = _json_attr(self.path, g.attrs, "controller", n)
                m["cameras"] = _json_attr(self.path, g.attrs, "cameras", n)
                m["seed"] = _int_attr(self.path, m["seed"], "seed", n)
                m["num_steps"] = _int_attr(self.path, m["num_steps"], "num_steps", n)
                m["name"] = n
                self.meta.append(m)
                self.extra_fields.append(optional_fields(g.keys()))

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
                        raise DatasetError(
                            self.path,
                            f"unreadable data ({e})",
                            episode=n,
                            field=k,
                            hint="the file is truncated or corrupt; regenerate it",
                        ) from None
        except OSError as e:
            raise DatasetError(self.path, f"cannot be read ({e})", episode=n) from None
        return steps

    def load(self, i: int, fields: Optional[Sequence[str]] = None) -> Episode:
        """Load episode ``i``: every field (the optional ``rgb_<camera>`` ones it has included), or
        only ``fields`` (validation then covers those)."""
        n = self.names[i]
        keys = list(STEP_FIELDS) + self.extra_fields[i] if fields is None else list(fields)
        steps = self._read(i, keys)
        m = self.meta[i]
        if fields is None:
            validate_episode_arrays(steps, self.path, n, strict_dtype=True)
            self._check_num_steps(i, steps)
        elif "points_xyz" in steps:
            _check_big_values(steps, self.path, n)
        return Episode(
            steps=steps,
            seed=int(m["seed"]),
            success=bool(m["success"]),
            task=m["task"],
            backend=m["backend"],
            demonstrator=m["demonstrator"],
            demonstrator_version=m["demonstrator_version"],
            controller=m["controller"],
            cameras=m["cameras"],
            name=n,
        )

    def _check_num_steps(self, i: int, steps: Dict[str, Any]) -> None:
        T = int(steps["mode"].shape[0])
        if self.meta[i]["num_steps"] != T:
            raise DatasetError(
                self.path, f"num_steps {self.meta[i]['num_steps']} but the arrays hold {T} steps", self.names[i], "num_steps"
            )

    def external_cameras(self, i: int) -> List[str]:
        """The external cameras whose images episode ``i`` stores (``rgb_<camera>`` fields)."""
        return [camera_of(k) for k in self.extra_fields[i]]

    def check_episode(self, i: int) -> None:
        """The light check of episode ``i``: shapes and dtypes of every field (optional ones
        included), the values of the small per-step arrays, one step of each cloud/image field."""
        n = self.names[i]
        extra = self.extra_fields[i]
        steps = self._read(i, list(STEP_FIELDS) + extra, first_step_only=tuple(BIG_FIELDS) + tuple(extra))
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

    def episode_digest(self, i: int) -> str:
        """sha256 (16 hex digits) of episode ``i``'s content: its seed, success flag, demonstrator
        and controller, and every per-step array (name, dtype, shape, bytes). The file's creation
        time, package versions and the episode's name are left out, so the same demos generated
        twice have the same digest, and a single changed pixel gives another."""
        m = self.meta[i]
        steps = self._read(i, sorted(list(STEP_FIELDS) + self.extra_fields[i]))
        head = {
            "seed": m["seed"],
            "success": bool(m["success"]),
            "task": m["task"],
            "backend": m["backend"],
            "demonstrator": [m["demonstrator"], m["demonstrator_version"]],
            "controller": m["controller"],
        }
        h = hashlib.sha256(json.dumps(head, sort_keys=True).encode())
        for k in sorted(steps):
            a = np.ascontiguousarray(steps[k])
            h.update(f"{k}|{a.dtype.str}|{a.shape}".encode())
            h.update(a.tobytes())
        return h.hexdigest()[:16]

    def content_digest(self, num_episodes: Optional[int] = None) -> str:
        """sha256 (16 hex digits) of the first ``num_episodes`` committed episodes (default: all),
        in order, and the task-spec hash: what a training run reads. Two runs whose digests match
        trained on the same data, whichever machine or session made the file
        (:meth:`episode_digest` says which episodes differ when they do not)."""
        n = len(self) if num_episodes is None else int(num_episodes)
        if not 0 <= n <= len(self):
            raise DatasetError(self.path, f"has {len(self)} committed episodes, not {n}", hint="pass at most that many")
        parts = [str(self.attrs.get("task_spec_hash"))] + [self.episode_digest(i) for i in range(n)]
        return hashlib.sha256("|".join(parts).encode()).hexdigest()[:16]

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
            "waypoints_per_episode": (
                float(np.mean(wps)) if wps else 0.0,
                int(min(wps)) if wps else 0,
                int(max(wps)) if wps else 0,
            ),
            "success_rate": float(np.mean(succ)) if succ else float("nan"),
            "size_mb": os.path.getsize(self.path) / 2**20,
        }


class _Meta:
    """The ``shape``/``dtype`` of a field that was not read in full (the light check)."""

    def __init__(self, shape, dtype):
        self.shape, self.dtype = tuple(shape), np.dtype(dtype)
