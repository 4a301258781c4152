"""Closed-loop evaluation of a trained waypoint policy in simulation.

    sphinx-lab eval --ckpt runs/can_sphinx --episodes 50 --backend maniskill

Each episode::

    reset(seed) ─► capture() ─► policy.predict ─► mode?  terminate: stop
                      ▲                            │     dense: stop (no dense policy here)
                      │                            ▼ waypoint
                      └──── WaypointController steps it (apply() each control step,
                            success checked each step, no rendering) until it is done

The cloud is rendered only at decision points, so a rollout pays one render per waypoint, not one
per control step. An episode ends on success, on the terminate mode, at the task's step cap
(``TaskSpec.max_steps`` control steps) or after ``max_decisions`` predictions.

Outputs in ``--out`` (default ``<run>/eval_<backend>``): ``eval_key.json`` (the config the
results belong to, see :class:`EvalConfig`), ``episodes/ep_<seed>.json`` per episode (written
atomically; records of the same config are reused, so an interrupted evaluation resumes) and
``summary.json`` with the success rate and its 95 % Wilson interval. A re-run with another
config writes to ``<out>/config_<key>/`` instead. Optional: a GIF of the first episodes and a
plot of the cloud with the predicted salient points and waypoints.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import numbers
import os
import sys
import time
from dataclasses import asdict, dataclass, field, fields
from typing import Dict, List, Optional, Tuple

import numpy as np
import torch

from sphinx_lab import io
from sphinx_lab.controller import ControllerConfig
from sphinx_lab.errors import CheckpointError, ConfigError, SphinxLabError
from sphinx_lab.eval_results import (  # noqa: F401 (KEY_FILE, checkpoint_hash, eval_key are re-exported)
    KEY_FILE,
    _episode_key,
    _prepare_out,
    _remove_created,
    _reusable,
    checkpoint_hash,
    eval_key,
    find_episode,
    results_dir,
    results_of,
)
from sphinx_lab.hybrid import HybridConfig
from sphinx_lab.hybrid import rollout as hybrid_rollout
from sphinx_lab.perturb import PerturbConfig, perturb
from sphinx_lab.policies.waypoint import WaypointPolicy
from sphinx_lab.spec import WaypointSegment
from sphinx_lab.stats import wilson
from sphinx_lab.train import load_checkpoint


@dataclass
class EvalConfig:
    """Closed-loop evaluation of a waypoint-policy checkpoint.

    Every value is checked when the config is made (and again when :func:`run` starts): a bad one
    raises :class:`sphinx_lab.errors.ConfigError`, which ``sphinx-lab eval`` prints as one
    ``error:`` line (exit 2) before anything is written.

    Reuse of earlier results: the per-episode records of a results folder are keyed by the *eval
    key*, the hash of every field that can change a result (task, backend, seed_offset, speed,
    max_steps, max_decisions, ema, policy_seed, num_points, after defaults are resolved) and of the
    checkpoint's weights, policy config and recorded controller (not its path or file bytes). The
    fields that cannot change a result are left out: ckpt's path, out, resume, progress, device,
    threads, plot and the episode count itself (more episodes extend a folder, fewer reuse its
    first ones). ``gif`` renders every control step, which draws from the backend's FPS stream, so
    an episode recorded with a GIF is only reused by a run that records its GIF too.

    When ``out`` already holds results of a *different* key (another task, speed, a retrained
    checkpoint ...), nothing is reused or overwritten: the run starts fresh in the sub-folder
    ``<out>/config_<first 12 hex digits of the key>/`` (printed on stderr), where a later run of
    the same config resumes. Results written before eval keys existed count as a different key.
    Evaluating a checkpoint on a task other than the one it was trained on prints a warning.
    """

    ckpt: str = "runs/waypoint"
    """Run directory (holding ckpt.pt) or checkpoint file."""
    episodes: int = 50
    """Evaluation episodes (paper: 100)."""
    backend: str = "maniskill"
    """Simulator backend: maniskill or pybullet."""
    task: Optional[str] = None
    """Task name (default: the task of the checkpoint's training data)."""
    seed_offset: int = 100_000
    """Episode i uses seed seed_offset + i; far from the generator's training seeds (0, 1, ...)."""
    speed: float = 1.0
    """Controller speed factor (2.0: twice the step size of the demonstrations)."""
    max_steps: Optional[int] = None
    """Control-step cap per episode (default: the task's max_steps)."""
    max_decisions: int = 30
    """Cap on waypoint predictions per episode."""
    ema: bool = True
    """Evaluate the EMA weights (paper) instead of the raw ones."""
    out: Optional[str] = None
    """Output directory (default: <run dir>/eval_<backend>)."""
    policy_seed: int = 0
    """Seed of the policy's random FPS starts."""
    gif: int = 0
    """Record an RGB GIF of the first N episodes (renders every control step; slow)."""
    plot: int = 0
    """Save a plot of the cloud, predicted salient points and waypoints for the first N episodes."""
    num_points: Optional[int] = None
    """Points per captured cloud (default: the backend's SimConfig.num_points, 2048; the policy
    farthest-point-samples its own number of points from it)."""
    resume: bool = True
    """Reuse per-episode results already in the output directory."""
    reuse_from: Tuple[str, ...] = ()
    """Other evaluations' output folders whose episode records are copied here instead of run again
    when they belong to the same eval key and seed: the same checkpoint under the same config (an
    ablation cell that repeats another ablation's evaluation). A folder that holds no such record
    is skipped."""
    progress: bool = True
    """Show a tqdm progress bar."""
    device: str = "cpu"
    """Torch device of the policy."""
    threads: Optional[int] = None
    """torch intra-op threads for the policy (None: torch's default; 1 is fastest on a busy CPU)."""
    dense_ckpt: Optional[str] = None
    """Dense-policy run (folder or ckpt.pt) for hybrid execution: the waypoint policy hands the
    precise phase over to it when it predicts the dense mode. Unset: when ``ckpt`` is a hybrid
    bundle (a folder holding ``waypoint/`` and ``dense/`` runs) its dense run is used, otherwise
    the evaluation is waypoint-only (a predicted dense mode ends the episode). A dense checkpoint
    passed as ``ckpt`` alone runs dense-only for the whole episode."""
    hybrid: HybridConfig = field(default_factory=HybridConfig)
    """The hybrid executor: mode-buffer window and thresholds, chunk length, delta clipping, dense step cap."""
    perturb: PerturbConfig = field(default_factory=PerturbConfig)
    """Evaluation-time perturbations of the task (moved cameras, distractors, shifted task parameters,
    colour shifts; ``sphinx_lab.perturb``). The default changes nothing."""

    def __post_init__(self):
        self.validate()

    def validate(self) -> "EvalConfig":
        """Raise :class:`ConfigError` on the first bad value (a message naming the flag and the fix)."""
        from sphinx_lab.sim.base import backend_names

        def integer(name: str, lo: int, optional: bool = False) -> None:
            v = getattr(self, name)
            if v is None and optional:
                return
            if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < lo:
                flag = "--" + name.replace("_", "-")
                raise ConfigError(f"{flag} must be an integer >= {lo}{' (or left unset)' if optional else ''}, got {v!r}")

        if not isinstance(self.ckpt, (str, os.PathLike)) or not str(self.ckpt):
            raise ConfigError("--ckpt must name a run directory or a ckpt.pt file")
        integer("episodes", 1)
        if self.backend not in backend_names():
            raise ConfigError(f"unknown backend {self.backend!r}; known backends: {', '.join(backend_names())}")
        if self.task is not None and (not isinstance(self.task, str) or not self.task):
            raise ConfigError(f"--task must be a task name (or left unset for the checkpoint's), got {self.task!r}")
        integer("seed_offset", 0)
        if (
            isinstance(self.speed, bool)
            or not isinstance(self.speed, numbers.Real)
            or not math.isfinite(self.speed)
            or self.speed <= 0
        ):
            raise ConfigError(f"--speed must be a finite number > 0 (1.0: the demonstrations' speed), got {self.speed!r}")
        integer("max_steps", 1, optional=True)
        integer("max_decisions", 1)
        integer("policy_seed", 0)
        integer("gif", 0)
        integer("plot", 0)
        integer("num_points", 1, optional=True)
        integer("threads", 1, optional=True)
        if self.dense_ckpt is not None and (not isinstance(self.dense_ckpt, (str, os.PathLike)) or not str(self.dense_ckpt)):
            raise ConfigError("--dense-ckpt must name a dense run directory or ckpt.pt (or be left unset)")
        if isinstance(self.hybrid, dict):
            self.hybrid = HybridConfig(**self.hybrid)
        if isinstance(self.perturb, dict):
            self.perturb = PerturbConfig(**self.perturb)
        self.perturb.validate()
        if isinstance(self.reuse_from, (str, os.PathLike)) or not all(isinstance(f, (str, os.PathLike)) for f in self.reuse_from):
            raise ConfigError(f"--reuse-from must list folders (another evaluation's --out), got {self.reuse_from!r}")
        self.reuse_from = tuple(str(f) for f in self.reuse_from)
        if self.out is not None and (not isinstance(self.out, (str, os.PathLike)) or not str(self.out)):
            raise ConfigError("--out must name a folder (or be left unset for <run dir>/eval_<backend>)")
        try:
            torch.device(self.device)
        except (RuntimeError, TypeError, ValueError):
            raise ConfigError(f"--device {self.device!r} is not a torch device; use cpu, cuda or cuda:<index>") from None
        return self


def controller_config(recorded: dict, speed: float) -> ControllerConfig:
    """The controller the demonstrations were recorded with (unknown keys dropped), at ``speed``."""
    names = {f.name for f in fields(ControllerConfig)}
    cfg = ControllerConfig(**{k: v for k, v in (recorded or {}).items() if k in names})
    cfg.speed = float(speed)
    return cfg


def rollout(
    sim,
    policy: WaypointPolicy,
    ctl_cfg: ControllerConfig,
    seed: int,
    max_steps: int,
    max_decisions: int,
    rng: np.random.Generator,
    frames: Optional[list] = None,
    keep_obs: bool = False,
    dense=None,
    hybrid: Optional[HybridConfig] = None,
) -> Dict[str, object]:
    """One closed-loop episode through the hybrid executor (:func:`sphinx_lab.hybrid.rollout`);
    without ``dense`` it is the waypoint-only SPHINX. Returns a JSON-able record (success, steps,
    decisions, reason, waypoints, the mode timeline and the steps per mode).

    ``frames``: if a list, an RGB frame (the wrist image) is appended every control step.
    ``keep_obs``: keep the first observation and prediction (for plotting) under ``_first``.
    """
    return hybrid_rollout(sim, policy, ctl_cfg, seed, max_steps, max_decisions, rng, frames, keep_obs, dense, hybrid)


def plot_prediction(obs, pred: dict, path: str, demo_waypoints: Optional[np.ndarray] = None) -> None:
    """Save a 3-D scatter of the cloud with the predicted salient points and waypoint (and the
    demonstrator's waypoints when given) to ``path`` (png)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xyz = np.asarray(obs.points_xyz)[: int(obs.points_count)]
    rgb = np.asarray(obs.points_rgb)[: int(obs.points_count)] / 255.0
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(111, projection="3d")
    ax.scatter(xyz[:, 0], xyz[:, 1], xyz[:, 2], c=rgb, s=2)
    if "salient_xyz" in pred:
        s = pred["salient_xyz"]
        ax.scatter(s[:, 0], s[:, 1], s[:, 2], c="red", s=30, label="predicted salient")
    p = pred["pos"]
    ax.scatter([p[0]], [p[1]], [p[2]], c="lime", marker="*", s=150, label="predicted waypoint")
    if demo_waypoints is not None:
        d = np.asarray(demo_waypoints)
        ax.scatter(d[:, 0], d[:, 1], d[:, 2], c="k", marker="x", s=60, label="demonstrator waypoints")
    ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    try:
        with io.atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110, format="png")
    finally:
        plt.close(fig)


def _save_gif(frames: List[np.ndarray], path: str, fps: int = 20) -> None:
    from PIL import Image

    imgs = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames[::2]]
    with io.atomic_path(path) as tmp:
        imgs[0].save(tmp, format="GIF", save_all=True, append_images=imgs[1:], duration=int(2000 / fps), loop=0)


def _load(cfg: EvalConfig, where: Optional[str] = None) -> dict:
    """The checkpoint dict at ``where`` (default ``cfg.ckpt``); every way it can be unreadable is a
    :class:`CheckpointError`."""
    where = str(where or cfg.ckpt)
    path = os.path.join(where, "ckpt.pt") if os.path.isdir(where) else where
    with contextlib.suppress(OSError):
        with open(path, "rb") as f:
            is_hdf5 = f.read(8) == b"\x89HDF\r\n\x1a\n"
        if is_hdf5:
            raise CheckpointError(
                f"{path} is an HDF5 dataset, not a checkpoint; train on it with `sphinx-lab train "
                f"waypoint --dataset {path} --out <dir>` and pass --ckpt <dir>"
            )
    try:
        ckpt = load_checkpoint(where)
    except SphinxLabError:
        raise
    except Exception as e:  # load_checkpoint wraps torch's errors; this is a second net
        raise CheckpointError(
            f"cannot read the checkpoint {where} ({type(e).__name__}: {str(e)[:120]}); "
            "pass a run directory or ckpt.pt written by `sphinx-lab train`"
        ) from None
    if (
        not isinstance(ckpt, dict)
        or not isinstance(ckpt.get("policy_config"), dict)
        or not isinstance(ckpt.get("ema" if cfg.ema else "model"), dict)
    ):
        raise CheckpointError(
            f"{where} is not a sphinx-lab waypoint checkpoint (no policy config or "
            f"{'EMA' if cfg.ema else 'model'} weights); pass a run directory or ckpt.pt written by "
            "`sphinx-lab train`"
        )
    return ckpt


def policy_kind(ckpt: dict) -> str:
    """The registry name of the policy a checkpoint holds (checkpoints from before the dense
    policy existed are waypoint ones)."""
    return str(ckpt.get("policy") or "waypoint")


POLICY_LOADERS: Dict[str, Tuple[str, str]] = {
    "waypoint": ("sphinx_lab.train:policy_from_checkpoint", "waypoint"),
    "dense": ("sphinx_lab.train_dense:policy_from_checkpoint", "dense"),
    "dp": ("sphinx_lab.train_baselines:dp_policy_from_checkpoint", "dense"),
    "dp3": ("sphinx_lab.train_baselines:dp3_policy_from_checkpoint", "dense"),
    "hydra": ("sphinx_lab.train_baselines:hydra_policy_from_checkpoint", "hybrid"),
}
"""Checkpoint kind -> (``module:function`` that rebuilds its policy from a checkpoint dict, its
role in the executor): ``waypoint`` predicts waypoints and modes, ``dense`` runs the dense mode
(alone, a dense-only policy runs the whole episode), ``hybrid`` does both (one model, two heads).
A new policy kind adds a line here."""


def _role(kind: str) -> str:
    if kind not in POLICY_LOADERS:
        raise CheckpointError(f"cannot evaluate a '{kind}' checkpoint; known kinds: {', '.join(POLICY_LOADERS)}")
    return POLICY_LOADERS[kind][1]


def resolve_policies(cfg: EvalConfig) -> Tuple[Optional[str], Optional[str]]:
    """(waypoint run, dense run) to evaluate: ``--ckpt`` and ``--dense-ckpt``, or the ``waypoint/``
    and ``dense/`` runs of a hybrid bundle folder passed as ``--ckpt``. A dense checkpoint passed as
    ``--ckpt`` alone is a dense-only policy: (None, that run)."""
    ck = str(cfg.ckpt)
    if os.path.isdir(ck) and os.path.exists(os.path.join(ck, "waypoint", "ckpt.pt")):
        bundled = os.path.join(ck, "dense")
        has_dense = os.path.exists(os.path.join(bundled, "ckpt.pt"))
        return os.path.join(ck, "waypoint"), cfg.dense_ckpt or (bundled if has_dense else None)
    return ck, cfg.dense_ckpt


def _policy(ckpt: dict, cfg: EvalConfig, where: Optional[str] = None):
    """The (EMA) policy of a loaded checkpoint, by its kind: the waypoint policy or the dense one."""
    where = str(where or cfg.ckpt)
    part = "ema" if cfg.ema else "model"
    for k, t in ckpt[part].items():
        if torch.is_tensor(t) and t.is_floating_point() and not bool(torch.isfinite(t).all()):
            raise CheckpointError(
                f"{where}: the {part} weights hold NaN or Inf (tensor {k}); the run diverged. "
                "Validate its dataset (`sphinx-lab inspect --validate`) and train again"
            )
    try:
        import importlib

        mod, fn = POLICY_LOADERS[policy_kind(ckpt)][0].split(":")
        policy = getattr(importlib.import_module(mod), fn)(ckpt, ema=cfg.ema, device="cpu")
    except Exception as e:  # a foreign or edited policy config, missing or mis-shaped weights
        msg = " ".join(ln.strip() for ln in str(e).strip().splitlines()[:2])[:200] or type(e).__name__
        raise CheckpointError(
            f"{where}: its policy cannot be rebuilt ({type(e).__name__}: {msg}); "
            "pass a checkpoint written by `sphinx-lab train` with this version of sphinx-lab"
        ) from None
    if cfg.device != "cpu":
        try:
            policy = policy.to(cfg.device)
        except (RuntimeError, AssertionError, ValueError) as e:
            raise ConfigError(
                f"--device {cfg.device} is not usable here ({str(e).strip().splitlines()[0][:120]}); use --device cpu"
            ) from None
    return policy


def run(cfg: EvalConfig) -> dict:
    """Evaluate ``cfg.episodes`` episodes (resuming finished ones of the same eval key, see
    :class:`EvalConfig`); returns the summary dict."""
    cfg.validate()
    wp_path, dense_path = resolve_policies(cfg)
    ckpt = _load(cfg, wp_path)
    hcfg = dataclasses.replace(cfg.hybrid)
    dense_policy, dense_sha = None, None
    role = _role(policy_kind(ckpt))
    if role == "dense":  # a dense-only policy: it runs the whole episode
        dense_path, dense_ckpt, hcfg.start_mode = wp_path, ckpt, "dense"
    elif role == "hybrid":  # one model with waypoint, mode and dense heads (HYDRA)
        dense_path, dense_ckpt = wp_path, ckpt
    elif dense_path is not None:
        dense_ckpt = _load(cfg, dense_path)
        if _role(policy_kind(dense_ckpt)) != "dense":
            raise CheckpointError(
                f"--dense-ckpt {dense_path} holds a {policy_kind(dense_ckpt)} policy; pass a `sphinx-lab train dense` run"
            )
    if dense_path is not None:
        dense_policy = _policy(dense_ckpt, cfg, dense_path)
        dense_sha = checkpoint_hash(dense_ckpt)
    task_name = cfg.task or ckpt.get("task")
    if not task_name:
        raise CheckpointError(f"the checkpoint {cfg.ckpt} does not record its task; pass --task")

    from sphinx_lab import tasks
    from sphinx_lab.sim.base import SimConfig

    spec = perturb(tasks.get(task_name), cfg.perturb)  # an unknown name: UnknownTaskError (a ConfigError)
    trained_on = ckpt.get("task")
    if trained_on and trained_on != task_name:
        print(
            f"warning: the checkpoint {cfg.ckpt} was trained on task '{trained_on}' and is evaluated on "
            f"'{task_name}': these results measure transfer to another task",
            file=sys.stderr,
        )
    if role == "hybrid":
        policy = dense_policy
    else:
        policy = _policy(ckpt, cfg, wp_path) if role == "waypoint" else None
    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))
    ctl_cfg = controller_config(ckpt.get("controller", {}), cfg.speed)
    max_steps = int(cfg.max_steps or spec.max_steps)
    num_points = int(cfg.num_points or SimConfig().num_points)
    ckpt_sha = checkpoint_hash(ckpt)
    key = eval_key(cfg, ckpt_sha, task_name, max_steps, num_points, dense_sha, hcfg)

    run_dir = cfg.ckpt if os.path.isdir(cfg.ckpt) else os.path.dirname(os.path.abspath(cfg.ckpt))
    base = str(cfg.out or os.path.join(run_dir, f"eval_{cfg.backend}"))
    if os.path.exists(base) and not os.path.isdir(base):
        raise ConfigError(f"--out {base} is a file, not a folder; pass a folder")
    out = results_dir(base, key)
    ep_dir = os.path.join(out, "episodes")
    created = _prepare_out(out)
    key_path = os.path.join(out, KEY_FILE)
    wrote_key = not os.path.exists(key_path)
    if wrote_key:
        io.write_json(key_path, {**key, "ckpt": str(cfg.ckpt), "trained_task": trained_on})

    sim = None
    results: List[dict] = []
    t0 = time.time()
    from tqdm.auto import tqdm

    bar = tqdm(range(cfg.episodes), desc=f"eval {task_name}/{cfg.backend}", disable=not cfg.progress, dynamic_ncols=True)
    n_new = 0
    reused: Dict[str, int] = {}  # episodes copied from each --reuse-from folder
    reuse_dirs = results_of(cfg.reuse_from, key)  # the --reuse-from folders that hold this key's results, read once
    try:
        for i in bar:
            seed = cfg.seed_offset + i
            path = os.path.join(ep_dir, f"ep_{seed:07d}.json")
            ep_key = _episode_key(key["hash"], i < cfg.gif)
            rec = _reusable(path, seed, ep_key) if cfg.resume else None
            if rec is None and reuse_dirs:  # the same episode, evaluated by another run
                rec, src = find_episode(reuse_dirs, seed, ep_key)
                if rec is not None:
                    io.write_json(path, rec, indent=1)
                    reused[src] = reused.get(src, 0) + 1
            if rec is not None:
                results.append(rec)
                continue
            if sim is None:
                ext = any(
                    getattr(p, "observation", "wrist") == "cameras" or getattr(p, "needs_external_rgb", False)
                    for p in (policy, dense_policy)
                )
                sim = _make_sim(cfg.backend, spec, SimConfig(num_points=num_points, external_rgb=ext))
            rng = np.random.default_rng([cfg.policy_seed, seed])
            frames = [] if i < cfg.gif else None
            hyb = {} if dense_policy is None else {"dense": dense_policy, "hybrid": hcfg}
            rec = rollout(sim, policy, ctl_cfg, seed, max_steps, cfg.max_decisions, rng, frames, keep_obs=i < cfg.plot, **hyb)
            first = rec.pop("_first", None)
            if frames:
                _save_gif(frames, os.path.join(out, f"rollout_{seed:07d}.gif"))
            if first is not None:  # beside the scripted demonstrator's waypoints for the same initial state
                segs = spec.solve(first["state"], spec.demo_rng(seed))
                demo = np.array([sg.pose.pa for sg in segs if isinstance(sg, WaypointSegment)]) if segs else None
                plot_prediction(first["obs"], first["pred"], os.path.join(out, f"prediction_{seed:07d}.png"), demo)
            rec["episode"] = i
            rec["eval_key"] = ep_key
            io.write_json(path, rec, indent=1)
            results.append(rec)
            n_new += 1
            bar.set_postfix(success=f"{np.mean([r['success'] for r in results]):.2f}")
    except BaseException:
        if not results:  # a run that never got going leaves nothing behind
            _remove_created(created, (key_path,) if wrote_key else ())
        raise
    finally:
        if sim is not None:
            sim.close()
    wall = time.time() - t0
    n = len(results)  # >= 1: validate() requires episodes >= 1
    k = int(sum(bool(r["success"]) for r in results))
    lo, hi = wilson(k, n)
    reasons: Dict[str, int] = {}
    for r in results:
        reasons[r["reason"]] = reasons.get(r["reason"], 0) + 1
    summary = {
        "ckpt": cfg.ckpt,
        "task": task_name,
        "trained_task": trained_on,
        "backend": cfg.backend,
        "method": ckpt["policy_config"].get("method")
        if dense_policy is None
        else ("hybrid" if role == "waypoint" else policy_kind(ckpt)),
        "dense_ckpt": dense_path,
        "mode_steps": _mean_mode_steps(results),
        "episodes": n,
        "successes": k,
        "success_rate": k / n,
        "wilson95": [lo, hi],
        "reasons": reasons,
        "mean_steps": float(np.mean([r["steps"] for r in results])),
        "mean_steps_success": float(np.mean([r["steps"] for r in results if r["success"]])) if k else None,
        "mean_decisions": float(np.mean([r["decisions"] for r in results])),
        "new_episodes": n_new,
        "reused_episodes": reused,
        "wall_s": wall,
        "wall_s_per_new_episode": wall / n_new if n_new else None,
        "seed_offset": cfg.seed_offset,
        "speed": cfg.speed,
        "perturb": cfg.perturb.describe(),
        "perturb_config": asdict(cfg.perturb) if cfg.perturb.active else None,
        "ema": cfg.ema,
        "code_version": ckpt.get("code_version"),
        "eval_key": key["hash"],
        "ckpt_sha256": ckpt_sha,
        "results_dir": out,
        "config": asdict(cfg),
    }
    io.write_json(os.path.join(out, "summary.json"), summary)
    print(
        f"{task_name} / {summary['method']} / {cfg.backend}: success {k}/{n} = {summary['success_rate']:.1%} "
        f"(95% Wilson CI {lo:.1%}-{hi:.1%}), {wall:.0f} s"
    )
    return summary


def _mean_mode_steps(results: List[dict]) -> Dict[str, float]:
    """Mean control steps per episode in each mode (records from before the timeline count all as waypoint)."""
    tot: Dict[str, float] = {}
    for r in results:
        for m, n in (r.get("mode_steps") or {"waypoint": r.get("steps", 0)}).items():
            tot[m] = tot.get(m, 0.0) + float(n)
    return {m: v / max(len(results), 1) for m, v in tot.items()}


def _make_sim(backend: str, spec, sim_cfg):
    """The simulator for the episodes (a seam for tests)."""
    from sphinx_lab.sim.base import make_backend

    if backend == "maniskill":
        from sphinx_lab.sim import render_device

        render_device.configure()
    return make_backend(backend, spec, sim_cfg)


def main(argv=None) -> None:
    """``python -m sphinx_lab.evaluate ...``: the same as ``sphinx-lab eval ...`` (one error line, exit 2)."""
    from sphinx_lab.cli import main as cli_main

    sys.exit(cli_main(["eval", *(sys.argv[1:] if argv is None else list(argv))]))


if __name__ == "__main__":
    main()
