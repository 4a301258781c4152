"""The dataset cache of the ablation runner: datasets keyed by content, generated once, shared.

A cell needs the dataset its ``gen`` config describes. The file is
``<datasets>/<task>_<n>demos_<backend>_<hash>.h5``, where the hash covers the request (task, demos,
backend, first seed, every other ``GenerateConfig`` field) and the task's fingerprint (its spec
hash and the source of its module). So every cell and every ablation that needs the same data
shares one file, and editing a task or a generator setting makes a new one. A dataset is
complete when its ``.done.json`` marker exists; generation holds a lock, so two sweeps that need
the same dataset make it once.
"""

from __future__ import annotations

import hashlib
import importlib
import inspect
import json
import time
from pathlib import Path
from typing import Any, Callable, Dict

from sphinx_lab import io
from sphinx_lab.config import from_dict


def task_fingerprint(task: str) -> str:
    """A hash of what shapes a task's data: its spec hash and the source of its module, so editing
    a task (randomization ranges, demonstrator) invalidates the cached datasets built from it."""
    from sphinx_lab import tasks

    spec = tasks.get(task)
    src = inspect.getsource(importlib.import_module(type(spec).__module__))
    return hashlib.sha256((spec.spec_hash() + src).encode()).hexdigest()[:16]


def dataset_path(datasets_dir, request: Dict[str, Any], fingerprint: str) -> Path:
    """``<datasets>/<task>_<n>demos_<backend>_<hash>.h5``; the hash covers the request + task fingerprint."""
    blob = json.dumps({"request": request, "task": fingerprint}, sort_keys=True, default=str).encode()
    h = hashlib.sha256(blob).hexdigest()[:10]
    return Path(datasets_dir) / f"{request['task']}_{request['demos']}demos_{request['backend']}_{h}.h5"


def dataset_done_path(path) -> Path:
    path = Path(path)
    return path.with_name(path.name + ".done.json")


def generate_dataset(request: Dict[str, Any], path: str, workers: int = 1) -> Dict[str, Any]:
    """Real dataset step: ``sphinx_lab.generate.run`` into ``path`` (resumable)."""
    from sphinx_lab import generate

    cfg = from_dict(
        generate.GenerateConfig,
        {
            **request["gen"],
            "task": request["task"],
            "backend": request["backend"],
            "episodes": request["demos"],
            "seed": request["data_seed"],
            "out": str(path),
            "workers": workers,
            "progress": False,
        },
    )
    return generate.run(cfg) or {}


def dataset_job(request: Dict[str, Any], path: str, dataset_fn: Callable, workers: int) -> Dict[str, Any]:
    """Generate one dataset unless its done marker exists; returns the marker's content."""
    done = dataset_done_path(path)
    if done.exists():
        return io.read_json(done)
    with io.file_lock(str(path) + ".lock", f"dataset {path}", blocking=True):
        if done.exists():  # another sweep made it while we waited
            return io.read_json(done)
        t0 = time.time()
        summary = dataset_fn(request, str(path), workers)
        marker = {
            "request": request,
            "path": str(path),
            "gen_s": time.time() - t0,
            "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "summary": summary,
        }
        io.write_json(done, marker)
        return marker
