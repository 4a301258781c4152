"""Generate a hybrid demonstration dataset with a task's scripted demonstrator.

    sphinx-lab generate --task can --backend maniskill --episodes 20 --seed 0 --out data/can.h5

Seeds ``seed, seed+1, ...`` are tried until ``episodes`` successful demos are stored (at most
``ceil(episodes * max_attempts_factor)`` attempts). Only successful demos are kept unless
``--keep-failures``. With ``--workers N`` each worker process owns its own simulator and the
parent alone writes the file; results are committed in seed order, so the dataset does not
depend on the number of workers.

Resuming: run the same command again. Episodes already committed to ``--out`` are skipped, and
failed attempts are remembered in a small side file ``<out>.attempts.json`` so they are not
re-run either. An interrupted run loses at most the episodes in flight.

One run per file: a run holds the exclusive lock ``<out>.writer.lock`` from start to end, and a
second run on the same ``--out`` fails at once, naming the first one's pid. Every option and the
``--out`` path are checked before anything is created, so a bad input leaves no file behind; a
run that fails before its first attempt removes the files it created. A full disk (or
``ulimit -f``) stops the run with one line; the committed episodes are kept and the same command
resumes once there is room.
"""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import tempfile
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from typing import Any, Dict, Optional, Tuple

from sphinx_lab import io
from sphinx_lab.controller import ControllerConfig
from sphinx_lab.errors import ConfigError, DiskFullError
from sphinx_lab.perturb import PerturbConfig


@dataclass
class GenerateConfig:
    """Options of ``sphinx-lab generate``."""

    task: str = "can"
    """Task name (see ``tasks.names()``: can, drawer, square)."""
    backend: str = "maniskill"
    """Simulator backend: maniskill or pybullet."""
    episodes: int = 20
    """Number of demonstrations to store (successful ones unless --keep-failures)."""
    seed: int = 0
    """First seed; seeds seed, seed+1, ... are tried in order."""
    out: str = "data/{task}.h5"
    """Output HDF5 file; ``{task}`` is replaced by the task name. An existing file is resumed."""
    workers: int = 1
    """Parallel worker processes, each with its own simulator (the parent writes the file)."""
    keep_failures: bool = False
    """Also store failed demonstrations (their ``success`` attribute is False)."""
    num_points: int = 2048
    """Points per stored cloud (FPS of the fused, cropped cloud)."""
    max_attempts_factor: float = 3.0
    """Give up after ``ceil(episodes * max_attempts_factor)`` attempts in total."""
    camera_size: Optional[int] = None
    """Override the external cameras' resolution (pixels per side); default: the task's."""
    wrist_size: int = 96
    """Wrist camera image side (pixels)."""
    store_external_rgb: bool = False
    """Also store each external camera's RGB image per step (optional fields ``rgb_cam_left``,
    ``rgb_cam_right``: (T, H, W, 3) uint8 at the camera's resolution, see --camera-size), taken from
    the renders the cloud is built from (no extra render; on PyBullet those renders then draw the
    whole scene: ~2x the capture time). Off: the dataset is exactly as before. PyBullet Can, 192 px:
    the file is ~1.3x larger (gzip)."""
    demonstrator: str = "hybrid"
    """Which scripted demonstrator records the demos: ``hybrid`` (the task's ``solve``: waypoints,
    and dense segments where the task needs them) or ``waypoint_only`` (the task's
    ``solve_waypoint_only``, on tasks that have one: waypoints only, aimed as precisely as a point
    cloud resolves; the baseline that shows why a dense phase is needed)."""
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    """The linear waypoint controller that executes the demonstrator's waypoints."""
    perturb: PerturbConfig = field(default_factory=PerturbConfig)
    """Perturb the demonstrations' scenes, the same config as an evaluation's ``--perturb.*``
    (``sphinx_lab.perturb``): e.g. ``--perturb.distractors 3 --perturb.seed 1`` records every demo
    with three distractor objects on the table, a training-time augmentation. Give it a ``seed``
    other than the evaluation's, so the evaluation's distractors are objects the policy never saw.
    The default changes nothing, and the stored task spec hash stays the task's own."""
    progress: bool = True
    """Show a progress bar with the running success rate."""

    def __post_init__(self):
        if isinstance(self.perturb, dict):
            self.perturb = PerturbConfig(**self.perturb)
        self.validate()

    def validate(self) -> "GenerateConfig":
        """Raise :class:`ConfigError` on the first bad value (a message naming the flag)."""
        from sphinx_lab import tasks
        from sphinx_lab.sim.base import backend_names

        def need(ok: bool, msg: str) -> None:
            if not ok:
                raise ConfigError(msg)

        def is_int(v) -> bool:
            return isinstance(v, int) and not isinstance(v, bool)

        need(is_int(self.episodes) and self.episodes >= 1, f"--episodes must be an integer >= 1, got {self.episodes!r}")
        need(is_int(self.workers) and self.workers >= 1, f"--workers must be an integer >= 1, got {self.workers!r}")
        need(is_int(self.num_points) and self.num_points >= 1, f"--num-points must be an integer >= 1, got {self.num_points!r}")
        need(is_int(self.wrist_size) and self.wrist_size >= 1, f"--wrist-size must be an integer >= 1, got {self.wrist_size!r}")
        need(
            self.camera_size is None or (is_int(self.camera_size) and self.camera_size >= 1),
            f"--camera-size must be an integer >= 1 (or left out), got {self.camera_size!r}",
        )
        need(is_int(self.seed) and self.seed >= 0, f"--seed must be an integer >= 0, got {self.seed!r}")
        f = self.max_attempts_factor
        need(
            isinstance(f, (int, float)) and math.isfinite(f) and f >= 1.0,
            f"--max-attempts-factor must be a finite number >= 1, got {f!r}",
        )
        need(self.backend in backend_names(), f"unknown backend '{self.backend}'; known backends: {', '.join(backend_names())}")
        need(self.task in tasks.names(), f"unknown task '{self.task}'; known tasks: {', '.join(tasks.names())}")
        need(
            self.demonstrator in ("hybrid", "waypoint_only"),
            f"--demonstrator must be 'hybrid' or 'waypoint_only', got {self.demonstrator!r}",
        )
        need(
            self.demonstrator == "hybrid" or hasattr(tasks.get(self.task), "solve_waypoint_only"),
            f"task '{self.task}' has no waypoint-only demonstrator (solve_waypoint_only); use --demonstrator hybrid",
        )
        need(isinstance(self.out, str) and self.out.strip() != "", "--out must be a file path, e.g. data/{task}.h5")
        return self

    def out_path(self) -> str:
        return self.out.replace("{task}", self.task)


def check_out(out: str) -> None:
    """Check that ``--out`` can be written, creating nothing: not a folder, not an existing file
    of another kind, in a folder this process can create files in. Raises ConfigError."""
    import h5py

    if out.endswith(os.sep) or os.path.isdir(out):
        raise ConfigError(f"--out {out} is a folder; give a file path such as {os.path.join(out, 'data.h5')}")
    if os.path.lexists(out):
        if not os.path.isfile(out):
            raise ConfigError(f"--out {out} exists and is not a regular file; choose another path")
        if not h5py.is_hdf5(out):
            raise ConfigError(f"--out {out} exists and is not an HDF5 dataset; choose another path (it is left as it is)")
        if not os.access(out, os.R_OK | os.W_OK):
            raise ConfigError(f"--out {out} is not writable by this user; choose another path or fix its permissions")
    folder = os.path.dirname(os.path.abspath(out))
    probe = folder
    while not os.path.isdir(probe):  # the nearest existing folder is where files get created
        if os.path.lexists(probe):
            raise ConfigError(f"--out {out}: {probe} exists and is not a folder; choose another path")
        probe = os.path.dirname(probe)
    try:  # os.access says yes to root on read-only file systems: really create (and remove) a file
        fd, tmp = tempfile.mkstemp(prefix=".sphinx-lab-probe", dir=probe)
        os.close(fd)
        os.unlink(tmp)
    except OSError as e:
        raise ConfigError(f"--out {out}: cannot create files in {probe} ({e.strerror or e}); choose a writable path") from None


# ----------------------------------------------------------------------------------------------
# Workers
# ----------------------------------------------------------------------------------------------

_WORKER: Dict[str, Any] = {}  # per-process simulator of a worker (set by _worker_init only)


def _make_sim(task: str, backend: str, sim_cfg: Dict[str, Any], perturb_cfg: Optional[Dict[str, Any]] = None):
    """The task (perturbed by ``perturb_cfg``, a :class:`PerturbConfig` as a dict, when given) and its simulator."""
    from sphinx_lab import tasks
    from sphinx_lab.perturb import perturb
    from sphinx_lab.sim.base import SimConfig, make_backend

    spec = perturb(tasks.get(task), PerturbConfig(**perturb_cfg) if perturb_cfg else None)
    return spec, make_backend(backend, spec, SimConfig(**sim_cfg))


def _worker_init(task: str, backend: str, sim_cfg: Dict[str, Any], perturb_cfg: Optional[Dict[str, Any]] = None) -> None:
    _WORKER["spec"], _WORKER["sim"] = _make_sim(task, backend, sim_cfg, perturb_cfg)


def _record(spec, sim, seed: int, ctl: Dict[str, Any], keep_failures: bool, demonstrator: str = "hybrid"):
    from sphinx_lab.recorder import record_episode

    ep, info = record_episode(sim, spec, seed, ControllerConfig(**ctl), demonstrator=demonstrator)
    return seed, (ep if (info["success"] or keep_failures) else None), info


def _worker_run(seed: int, ctl: Dict[str, Any], keep_failures: bool, demonstrator: str = "hybrid"):
    return _record(_WORKER["spec"], _WORKER["sim"], seed, ctl, keep_failures, demonstrator)


# ----------------------------------------------------------------------------------------------
# Resume bookkeeping
# ----------------------------------------------------------------------------------------------


def _attempts_path(out: str) -> str:
    return out + ".attempts.json"


def _load_attempts(out: str, spec_hash: str) -> Dict[int, Dict[str, Any]]:
    p = _attempts_path(out)
    if not os.path.exists(p) or not os.path.exists(out):
        return {}
    try:
        d = io.read_json(p)
        if d.get("task_spec_hash") != spec_hash:
            return {}
        return {int(k): dict(v) for k, v in d.get("attempts", {}).items()}
    except (OSError, ValueError, TypeError, AttributeError):
        print(f"warning: ignoring the unreadable {p}; failed seeds are tried again")
        return {}


def _save_attempts(out: str, task: str, spec_hash: str, attempts: Dict[int, Dict[str, Any]], perturb: PerturbConfig) -> None:
    io.write_json(
        _attempts_path(out),
        {
            "task": task,
            "task_spec_hash": spec_hash,
            "perturb": asdict(perturb),
            "attempts": {str(k): v for k, v in sorted(attempts.items())},
        },
    )


def _check_same_perturb(out: str, cfg: "GenerateConfig") -> None:
    """A dataset is resumed with the perturbation it was made with (its side file records it; a
    file made before perturbations existed was made without one)."""
    p = _attempts_path(out)
    try:
        then = PerturbConfig(**io.read_json(p).get("perturb", {})) if os.path.exists(p) else PerturbConfig()
    except (OSError, ValueError, TypeError, ConfigError):
        return  # an unreadable side file is reported by _load_attempts
    if then != cfg.perturb:
        raise ConfigError(
            f"--out {out} was generated with perturbation '{then.describe()}' (seed {then.seed}), not "
            f"'{cfg.perturb.describe()}' (seed {cfg.perturb.seed}); resume it with the same --perturb.* options, "
            "or choose another --out"
        )


# ----------------------------------------------------------------------------------------------
# Main entry
# ----------------------------------------------------------------------------------------------


def run(cfg: GenerateConfig) -> Dict[str, Any]:
    """Generate (or resume) the dataset described by ``cfg``; returns a summary dict."""
    from sphinx_lab import tasks
    from sphinx_lab.data.writer import DatasetWriter, check_compatible, writer_lock_path

    cfg.validate()  # before anything is created (also a config edited after construction)
    spec = tasks.get(cfg.task)  # unknown task -> error listing the known ones
    out = cfg.out_path()
    spec_hash = spec.spec_hash()
    check_out(out)
    if os.path.exists(out):
        check_compatible(out, spec.name, spec_hash)  # another task / spec: an error before anything is created
    created = [p for p in (out, _attempts_path(out), writer_lock_path(out)) if not os.path.lexists(p)]
    with DatasetWriter(out, task=spec.name, task_spec_hash=spec_hash, backend=cfg.backend, lock=True) as writer:
        started = [False]
        try:
            return _run_locked(cfg, spec, spec_hash, out, writer, started)
        except BaseException:
            if not started[0]:  # the run never started: leave nothing behind that it created
                for p in created:
                    with contextlib.suppress(OSError):
                        os.unlink(p)
            raise


def _run_locked(cfg: GenerateConfig, spec, spec_hash: str, out: str, writer, started) -> Dict[str, Any]:
    from tqdm import tqdm

    from sphinx_lab.data.reader import HybridDataset

    attempts = _load_attempts(out, spec_hash)  # {} unless resuming an existing file
    ds = HybridDataset(out)
    committed = {int(m["seed"]): bool(m["success"]) for m in ds.meta}
    has_rgb = {bool(x) for x in ds.extra_fields}
    if has_rgb and has_rgb != {bool(cfg.store_external_rgb)}:
        how = "with" if True in has_rgb else "without"
        raise ConfigError(
            f"--out {out} was generated {how} --store-external-rgb; resume it with the same setting, or choose another --out"
        )
    if committed:
        _check_same_perturb(out, cfg)
    # a seed marked committed in the side file but missing from the dataset is tried again
    attempts = {s: v for s, v in attempts.items() if not v.get("committed") or s in committed}
    for s, ok in committed.items():
        attempts[s] = {"success": ok, "committed": True, "error": attempts.get(s, {}).get("error")}
    n_success = sum(committed.values())
    n_stored = len(committed)
    resumed = n_stored
    budget = int(math.ceil(cfg.episodes * cfg.max_attempts_factor))
    target = cfg.episodes

    def done() -> bool:
        return (n_stored if cfg.keep_failures else n_success) >= target

    # the seeds still to try, in order (skipping everything attempted before)
    def seed_iter():
        s = cfg.seed
        while True:
            if s not in attempts:
                yield s
            s += 1

    seeds = seed_iter()
    n_attempts = sum(1 for s in attempts if s >= cfg.seed)
    sim_cfg = dict(num_points=cfg.num_points, wrist_size=cfg.wrist_size, camera_size=cfg.camera_size)
    if cfg.store_external_rgb:
        sim_cfg["external_rgb"] = True
    ctl = asdict(cfg.controller)
    t0 = time.time()
    bar = tqdm(
        total=target,
        initial=min(target, n_stored if cfg.keep_failures else n_success),
        desc=f"generate {spec.name}",
        disable=not cfg.progress,
        unit="demo",
    )

    def postfix():
        tried = [v for s, v in attempts.items() if s >= cfg.seed]
        rate = f"{sum(v['success'] for v in tried) / len(tried):.0%}" if tried else "-"
        bar.set_postfix(success=rate, tried=len(tried))

    def handle(seed: int, ep, info) -> None:
        nonlocal n_success, n_stored
        stored = False
        if ep is not None and not done():
            writer.append(ep)
            n_stored += 1
            stored = True
            if info["success"] or cfg.keep_failures:
                bar.update(1)
            n_success += int(info["success"])
        attempts[seed] = {"success": bool(info["success"]), "committed": stored, "error": info.get("error")}
        started[0] = True
        try:
            _save_attempts(out, spec.name, spec_hash, attempts, cfg.perturb)
        except OSError as e:
            if e.errno not in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT):
                raise
            raise DiskFullError(
                f"{_attempts_path(out)}: {e.strerror}; the {n_stored} committed episode(s) are safe: "
                "free some space and re-run the same command to resume"
            ) from None
        postfix()

    postfix()
    try:
        if done() or n_attempts >= budget:
            pass  # nothing left to do (a finished run resumed)
        elif cfg.workers == 1:
            spec_w, sim = _make_sim(cfg.task, cfg.backend, sim_cfg, asdict(cfg.perturb))
            try:
                while not done() and n_attempts < budget:
                    seed = next(seeds)
                    n_attempts += 1
                    handle(*_record(spec_w, sim, seed, ctl, cfg.keep_failures, cfg.demonstrator))
            finally:
                sim.close()
        else:
            import multiprocessing as mp

            ctx = mp.get_context("spawn")  # a fresh interpreter per worker: no inherited simulator state
            init = (cfg.task, cfg.backend, sim_cfg, asdict(cfg.perturb))
            with ProcessPoolExecutor(cfg.workers, mp_context=ctx, initializer=_worker_init, initargs=init) as pool:
                inflight: Dict[Any, int] = {}
                ready: Dict[int, Tuple] = {}
                order = []  # seeds submitted, in order; results are committed in this order
                while True:
                    while not done() and n_attempts < budget and len(inflight) < cfg.workers:
                        s = next(seeds)
                        n_attempts += 1
                        order.append(s)
                        inflight[pool.submit(_worker_run, s, ctl, cfg.keep_failures, cfg.demonstrator)] = s
                    if not inflight:
                        break
                    finished, _ = wait(list(inflight), return_when=FIRST_COMPLETED)
                    for fut in finished:
                        inflight.pop(fut)
                        r = fut.result()
                        ready[r[0]] = r
                    while order and order[0] in ready:
                        handle(*ready.pop(order.pop(0)))
                    if done():  # drop what is still running; it is not needed
                        for fut in inflight:
                            fut.cancel()
                        break
    finally:
        bar.close()
    elapsed = time.time() - t0
    tried = {s: v for s, v in attempts.items() if s >= cfg.seed}
    summary = {
        "out": out,
        "task": spec.name,
        "backend": cfg.backend,
        "stored": n_stored,
        "successes_stored": n_success,
        "requested": target,
        "complete": done(),
        "attempts": len(tried),
        "success_rate": (sum(v["success"] for v in tried.values()) / len(tried)) if tried else float("nan"),
        "failures": {int(s): v.get("error") for s, v in tried.items() if not v["success"]},
        "resumed_from": resumed,
        "elapsed_s": round(elapsed, 2),
        "size_mb": round(os.path.getsize(out) / 2**20, 2),
    }
    if cfg.perturb.active:
        summary["perturb"] = cfg.perturb.describe()
    if not summary["complete"]:
        print(
            f"warning: only {n_success} of {target} demos succeeded within {budget} attempts "
            f"(raise --max-attempts-factor or check the task's demonstrator)"
        )
    return summary


def main(argv=None) -> None:
    import tyro

    cfg = tyro.cli(GenerateConfig, args=argv)
    print(json.dumps(run(cfg), indent=1))


if __name__ == "__main__":
    main()
