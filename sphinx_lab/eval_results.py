"""Where evaluation results live, and when they may be reused.

An evaluation writes one JSON record per episode under ``<out>/episodes/``. Each record, and the
folder's ``eval_key.json``, carry the *eval key*: a hash of every :class:`~sphinx_lab.evaluate.EvalConfig`
field that can change an episode's result (defaults resolved) and of the checkpoint's weights. A
re-run reuses a record only under the same key; another config goes to ``<out>/config_<hash12>/``
(:func:`results_dir`), so results of different configs never mix.
"""

from __future__ import annotations

import contextlib
import dataclasses
import glob
import hashlib
import os
import sys
from typing import TYPE_CHECKING, Any, Dict, List, Optional, Tuple

import torch

from sphinx_lab import io
from sphinx_lab.errors import ConfigError

if TYPE_CHECKING:  # only for the annotation: evaluate imports this module
    from sphinx_lab.evaluate import EvalConfig

KEY_FILE = "eval_key.json"
"""The file in a results folder that names the eval config its episodes belong to."""

NOT_IN_KEY = ("ckpt", "dense_ckpt", "out", "episodes", "resume", "reuse_from", "progress", "device", "threads", "gif", "plot")
"""EvalConfig fields that do not change an episode's result, so they are not part of the key
(``ckpt`` is replaced by the hash of the checkpoint's weights; ``gif`` is keyed per episode)."""


def checkpoint_hash(ckpt: dict) -> str:
    """sha256 of a checkpoint's weights (model and EMA), policy config and recorded controller:
    what decides its behaviour, not its path, step counter or file bytes."""
    h = hashlib.sha256()
    h.update(io.dumps({"policy_config": ckpt.get("policy_config"), "controller": ckpt.get("controller")}).encode())
    for part in ("model", "ema"):
        sd = ckpt.get(part) or {}
        h.update(f"[{part}]".encode())
        for k in sorted(sd):
            t = sd[k]
            if torch.is_tensor(t):
                t = t.detach().cpu().contiguous().reshape(-1)
                h.update(f"{k}|{t.dtype}|{tuple(sd[k].shape)}|".encode())
                h.update(t.view(torch.uint8).numpy().tobytes())
            else:
                h.update(f"{k}|{t!r}|".encode())
    return h.hexdigest()


def eval_key(
    cfg: "EvalConfig",
    ckpt_sha256: str,
    task: str,
    max_steps: int,
    num_points: int,
    dense_sha256: Optional[str] = None,
    hybrid: Any = None,
) -> Dict[str, Any]:
    """The fields an episode's result depends on (defaults resolved) and their hash, ``hash``.
    A waypoint-only evaluation leaves the executor's settings out (they cannot change it), so its
    key is the one it had before hybrid execution existed."""
    conf = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg) if f.name not in NOT_IN_KEY}
    conf.update(task=task, max_steps=int(max_steps), num_points=int(num_points), speed=float(cfg.speed))
    conf["ckpt_sha256"] = ckpt_sha256
    conf.pop("hybrid", None)
    pert = conf.pop("perturb", None)
    if pert is not None and pert.active:  # an unperturbed evaluation keeps the key it had before
        conf["perturb"] = dataclasses.asdict(pert)
    if dense_sha256 is not None:
        conf["dense_ckpt_sha256"] = dense_sha256
        conf["hybrid"] = dataclasses.asdict(hybrid if hybrid is not None else cfg.hybrid)
    return {"config": conf, "hash": hashlib.sha256(io.dumps(conf).encode()).hexdigest()}


def _key_diff(old: Optional[dict], new: dict) -> str:
    if not isinstance(old, dict) or not isinstance(old.get("config"), dict):
        return "results of an unknown config (written before eval keys)"
    a, b = old["config"], new["config"]
    parts = []
    for k in sorted(set(a) | set(b)):
        if a.get(k) != b.get(k):
            parts.append("the checkpoint's weights" if k == "ckpt_sha256" else f"{k} {a.get(k)!r} -> {b.get(k)!r}")
    return "another config (" + ", ".join(parts or ["its key"]) + ")"


def _read_key(folder: str) -> Tuple[bool, Optional[dict]]:
    path = os.path.join(folder, KEY_FILE)
    if not os.path.exists(path):
        return False, None
    try:
        return True, io.read_json(path)
    except (OSError, ValueError):
        return True, None


def _has_results(folder: str) -> bool:
    return bool(glob.glob(os.path.join(folder, "episodes", "ep_*.json"))) or os.path.exists(os.path.join(folder, "summary.json"))


def _sub(base: str, key: Dict[str, Any]) -> str:
    """Where the results of ``key`` go when ``base`` holds another key's: ``base/config_<hash12>``."""
    return os.path.join(base, f"config_{key['hash'][:12]}")


def _names(old: Any, key: Dict[str, Any]) -> bool:
    """Whether a folder's stored key ``old`` is ``key``."""
    return isinstance(old, dict) and old.get("hash") == key["hash"]


def results_dir(base: str, key: Dict[str, Any]) -> str:
    """The folder for the results of ``key``: ``base`` when it is new, empty or holds the same key,
    else ``base/config_<hash[:12]>`` (a stderr note says why). Creates and claims nothing."""
    has_key, old = _read_key(base)
    if has_key and _names(old, key):
        return base
    if not has_key and not _has_results(base):
        return base
    sub = _sub(base, key)
    has_sub, sub_old = _read_key(sub)
    if (has_sub and not _names(sub_old, key)) or (not has_sub and _has_results(sub)):
        raise ConfigError(f"{sub} holds results of {_key_diff(sub_old, key)}; pass another --out")
    print(f"note: {base} holds {_key_diff(old, key)}; these results go to {sub}", file=sys.stderr)
    return sub


def _prepare_out(out: str) -> List[str]:
    """Create ``out/episodes`` and check that it is writable; returns the folders it created
    (deepest last). A folder that cannot be made or written is a :class:`ConfigError`."""
    if os.path.exists(out) and not os.path.isdir(out):
        raise ConfigError(f"--out {out} is a file, not a folder; pass a folder")
    created: List[str] = []
    d = os.path.abspath(os.path.join(out, "episodes"))
    todo = []
    while not os.path.exists(d):
        todo.append(d)
        parent = os.path.dirname(d)
        if parent == d:
            break
        d = parent
    try:
        for d in reversed(todo):
            os.mkdir(d)
            created.append(d)
        probe = os.path.join(out, "episodes", f".write_probe{os.getpid()}")
        with open(probe, "w") as f:
            f.write("ok")
        os.unlink(probe)
    except OSError as e:
        _remove_created(created)
        raise ConfigError(f"cannot write the results to --out {out} ({e.strerror or e}); pass a writable folder") from None
    return created


def _remove_created(created: List[str], files: Tuple[str, ...] = ()) -> None:
    """Undo a run that wrote no episode: remove ``files``, then the (empty) folders it created."""
    for f in files:
        with contextlib.suppress(OSError):
            os.unlink(f)
    for d in reversed(created):
        with contextlib.suppress(OSError):
            os.rmdir(d)  # only an empty folder goes


def _episode_key(key_hash: str, with_gif: bool) -> str:
    return key_hash + ("+gif" if with_gif else "")


def _reusable(path: str, seed: int, ep_key: str) -> Optional[dict]:
    """The record at ``path`` if it belongs to this episode and key, else None."""
    if not os.path.exists(path):
        return None
    try:
        rec = io.read_json(path)
    except (OSError, ValueError):
        return None
    if isinstance(rec, dict) and rec.get("eval_key") == ep_key and rec.get("seed") == seed:
        return rec
    return None


def results_of(folders, key: Dict[str, Any]) -> List[str]:
    """The results folders of ``key`` inside ``folders`` (other evaluations' ``--out``): where
    :func:`results_dir` puts them (the folder itself, or its ``config_<hash12>/``), when that folder
    names ``key``. Creates, claims and prints nothing."""
    found = []
    for base in folders:
        for d in (base, _sub(base, key)):
            has_key, old = _read_key(d)
            if has_key and _names(old, key):
                found.append(d)
    return found


def find_episode(dirs, seed: int, ep_key: str) -> Tuple[Optional[dict], Optional[str]]:
    """The record of episode ``seed`` under ``ep_key`` in the first of the results folders ``dirs``
    (:func:`results_of`) that holds one, and that folder; ``(None, None)`` when none does."""
    for d in dirs:
        rec = _reusable(os.path.join(d, "episodes", f"ep_{seed:07d}.json"), seed, ep_key)
        if rec is not None:
            return rec, d
    return None, None
