"""The one training loop every registered policy uses: batches, optimizer, schedule, EMA,
checkpoints, resume and logs. A policy brings a model (``model.loss(batch) -> (loss, terms)``),
a dataset and a config with the run fields below; :func:`fit` does the rest.

The run config (``sphinx_lab.train.TrainConfig``, ``sphinx_lab.train_dense.DenseTrainConfig``)
must have these fields: ``dataset``, ``out``, ``seed``, ``optim`` (:class:`OptimConfig`),
``num_workers``, ``threads``, ``device``, ``bf16``, ``log_every``, ``ckpt_every``, ``progress``,
``stop_after``. The dataset must have ``__len__``, ``__getitem__``, ``set_epoch(epoch)``,
``describe()``, ``num_episodes``, ``episode_names``, ``task`` and ``controller``.

Outputs in ``cfg.out``:

* ``ckpt.pt`` — model, EMA, optimizer, step, the full config, the policy kind and config, the code
  version, the task name, the dataset's controller settings. Written atomically every
  ``ckpt_every`` steps and at the end.
* ``log.jsonl`` — one JSON line per ``log_every`` steps with the per-term losses.
* ``config.json`` and ``dataset.json`` (the dataset's ``describe()``).

A run that finds ``ckpt.pt`` in ``out`` resumes from it (same config and data required); a finished
run returns at once.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import os
import subprocess
import time
from dataclasses import dataclass
from typing import Any, Callable, Dict, Iterator, List, Optional, Union

import numpy as np
import torch

from sphinx_lab import io
from sphinx_lab.config import config_diff, flatten, to_dict
from sphinx_lab.data.reader import HybridDataset
from sphinx_lab.errors import CheckpointError, ConfigError, TrainingError
from sphinx_lab.policies import count_parameters


@dataclass
class OptimConfig:
    """Optimizer, learning-rate schedule, EMA and run length (paper appendix B)."""

    lr: float = 1e-4
    """Base learning rate, cosine-decayed to 0 over the run (paper: 1e-4)."""
    batch_size: int = 64
    """Samples per optimizer step (paper: 64)."""
    grad_clip: float = 1.0
    """Max gradient norm (paper: 1 for the waypoint policy, 5 for the dense one)."""
    ema_power: float = 0.75
    """EMA decay anneals as 1 − (1 + step)^−ema_power."""
    ema_max: float = 0.9999
    """Cap of the EMA decay."""
    epochs: Optional[int] = 2000
    """Run length in epochs (passes over the samples; paper: 2000). Ignored when ``steps`` is set."""
    steps: Optional[int] = None
    """Run length in optimizer steps (wins over ``epochs``)."""
    min_steps: Optional[int] = None
    """A floor on an epoch-defined run: ``max(epochs x steps per epoch, min_steps)`` steps (None: no
    floor; ignored when ``steps`` is set). A budget that cuts the paper's epochs keeps a tiny
    dataset from being starved: 20 Can demos at alpha = 0 fit in one batch, so 140 epochs would be
    140 steps."""
    optimizer: str = "adam"
    """'adam' (the waypoint policy) or 'adamw' (the dense diffusion policy)."""
    weight_decay: float = 0.0
    """Weight decay (AdamW's decoupled decay; the dense policy: 1e-6)."""
    warmup_steps: int = 0
    """Linear learning-rate warm-up steps before the cosine decay (the dense policy: 500)."""

    def __post_init__(self):
        if self.batch_size < 1:
            raise ConfigError(f"optim.batch_size must be >= 1 (got {self.batch_size})")
        if self.steps is None and self.epochs is None:
            raise ConfigError("set optim.steps or optim.epochs (both are None)")
        if self.optimizer not in ("adam", "adamw"):
            raise ConfigError(f"optim.optimizer must be 'adam' or 'adamw' (got {self.optimizer!r})")
        if self.min_steps is not None and self.min_steps < 1:
            raise ConfigError(f"optim.min_steps must be >= 1 or None (got {self.min_steps})")
        if self.warmup_steps < 0 or self.weight_decay < 0:
            raise ConfigError("optim.warmup_steps and optim.weight_decay must be >= 0")


@dataclass
class RunFields:
    """The run fields every training config has (:func:`fit` reads them); a policy's config
    subclasses this and adds its ``dataset``, ``out``, ``seed``, ``optim`` and model parts."""

    num_workers: int = 0
    """DataLoader worker processes (0: load in the training process)."""
    threads: Optional[int] = None
    """torch intra-op threads (None: torch's default)."""
    device: str = "auto"
    """'auto' (cuda if available, else cpu), 'cpu' or 'cuda'."""
    bf16: bool = False
    """bfloat16 autocast for the forward pass (helps transformers on CPUs with avx512_bf16; makes conv nets ~30x slower)."""
    log_every: int = 10
    """Write a log line every N steps."""
    ckpt_every: int = 500
    """Write the checkpoint every N steps."""
    progress: bool = True
    """Show a tqdm progress bar."""
    stop_after: Optional[int] = None
    """Stop this invocation after N more steps, leaving a checkpoint to resume from (time-sliced runs)."""


def code_version() -> str:
    """The package version plus the git commit (and '+dirty') when run from a checkout."""
    import sphinx_lab

    v = sphinx_lab.__version__
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    try:
        sha = subprocess.run(
            ["git", "-C", root, "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", root, "status", "--porcelain", "--", "sphinx_lab"], capture_output=True, text=True, timeout=5
        ).stdout.strip()
        if sha:
            v += f"+g{sha}" + (".dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return v


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device='cuda' but no CUDA GPU is visible; use --device cpu")
    return torch.device(name)


def ema_decay(step: int, power: float = 0.75, max_decay: float = 0.9999) -> float:
    """Annealed EMA decay ``min(1 − (1 + step)^−power, max_decay)``: 0 at step 0 (the EMA copies
    the weights), then rising towards ``max_decay``."""
    return float(min(1.0 - (1.0 + step) ** (-power), max_decay))


def cosine_lr(step: int, total: int, base: float, warmup: int = 0) -> float:
    """Linear warm-up over ``warmup`` steps, then cosine decay from ``base`` to 0 at ``total``."""
    if warmup > 0 and step < warmup:
        return base * (step + 1) / warmup
    s, n = step - warmup, max(total - warmup, 1)
    return 0.5 * base * (1.0 + math.cos(math.pi * min(max(s, 0), n) / n))


@torch.no_grad()
def ema_update(ema: torch.nn.Module, model: torch.nn.Module, decay: float) -> None:
    """``ema = decay * ema + (1 − decay) * model`` for every parameter; buffers are copied."""
    for pe, pm in zip(ema.parameters(), model.parameters()):
        pe.mul_(decay).add_(pm.detach(), alpha=1.0 - decay)
    for be, bm in zip(ema.buffers(), model.buffers()):
        be.copy_(bm)


def atomic_torch_save(obj, path: str) -> None:
    """``torch.save`` through a temp file (a killed or failed save leaves no partial checkpoint)."""
    with io.atomic_path(path) as tmp:
        torch.save(obj, tmp)


def batch_order(n: int, batch_size: int, seed: int, epoch: int) -> List[np.ndarray]:
    """The batches of one epoch: a seeded permutation cut into full batches (the last partial batch
    is dropped unless the dataset is smaller than one batch)."""
    perm = np.random.default_rng([seed, epoch, 0xBA7C]).permutation(n)
    if n <= batch_size:
        return [perm]
    return [perm[i : i + batch_size] for i in range(0, n - batch_size + 1, batch_size)]


def total_steps(optim: OptimConfig, steps_per_epoch: int) -> int:
    """The run's length in optimizer steps: ``optim.steps``, else ``optim.epochs`` epochs, at
    least ``optim.min_steps``."""
    if optim.steps is not None:
        total = int(optim.steps)
    else:
        total = max(int(optim.epochs) * steps_per_epoch, int(optim.min_steps or 0))
    if total < 1:
        raise ConfigError("the run has 0 steps; set --optim.steps or --optim.epochs >= 1")
    return total


def load_checkpoint(path: str, map_location="cpu") -> dict:
    """Load a checkpoint file, or ``ckpt.pt`` inside a run directory."""
    if os.path.isdir(path):
        path = os.path.join(path, "ckpt.pt")
    if not os.path.exists(path):
        raise CheckpointError(f"no checkpoint at {path}; train one with `sphinx-lab train <policy> --out <dir>`")
    try:
        ck = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as e:  # truncated, empty, random bytes, an .h5 ...: torch raises many kinds
        raise CheckpointError(
            f"cannot read the checkpoint {path} ({type(e).__name__}: {str(e)[:120]}); "
            "pass a run directory or ckpt.pt written by `sphinx-lab train`"
        ) from None
    if not isinstance(ck, dict) or not {"model", "ema", "policy_config", "step"} <= set(ck):
        raise CheckpointError(
            f"{path} is not a sphinx-lab checkpoint (no model/EMA/config); "
            "pass a run directory or ckpt.pt written by `sphinx-lab train`"
        )
    return ck


_RESUME_FREE = {"out", "progress", "log_every", "ckpt_every", "num_workers", "threads", "device", "stop_after"}
"""Config fields that may differ when resuming a run (``out`` is where the checkpoint was found)."""


def _resume_key(train_config: dict) -> dict:
    """The flattened config fields a resumed run must share with its checkpoint (paths resolved)."""
    flat = {k: v for k, v in flatten(train_config).items() if k not in _RESUME_FREE}
    if isinstance(flat.get("dataset"), str):
        flat["dataset"] = os.path.realpath(flat["dataset"])
    return flat


def dataset_fingerprint(path: Union[str, HybridDataset], num_episodes: int) -> str:
    """A hash of the episodes a run trains on (the first ``num_episodes`` committed ones: their
    names, seeds and step counts, and the file's task-spec hash and creation time); ``path`` is
    the file or an opened :class:`HybridDataset` of it."""
    hd = path if isinstance(path, HybridDataset) else HybridDataset(path)
    eps = [[n, int(m["seed"]), int(m["num_steps"])] for n, m in zip(hd.names[:num_episodes], hd.meta[:num_episodes])]
    blob = json.dumps({"episodes": eps, "spec": hd.attrs.get("task_spec_hash"), "created": hd.attrs.get("created")})
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _truncate_log(path: str, step: int) -> None:
    """Drop log lines written after the checkpoint's step (they will be redone)."""
    if not os.path.exists(path):
        return
    with open(path) as f:
        lines = [ln for ln in f if ln.strip()]
    keep = [ln for ln in lines if json.loads(ln).get("step", 0) <= step]
    io.write_text(path, "".join(keep))


def _last_log(path: str) -> Dict[str, float]:
    if not os.path.exists(path):
        return {}
    with open(path) as f:
        lines = [ln for ln in f if ln.strip()]
    return json.loads(lines[-1]) if lines else {}


def _to(batch: Dict[str, torch.Tensor], dev: torch.device) -> Dict[str, torch.Tensor]:
    return {k: v.to(dev, non_blocking=True) for k, v in batch.items()}


def make_optimizer(params, o: OptimConfig) -> torch.optim.Optimizer:
    if o.optimizer == "adamw":
        return torch.optim.AdamW(params, lr=o.lr, weight_decay=o.weight_decay)
    return torch.optim.Adam(params, lr=o.lr, weight_decay=o.weight_decay)


def fit(
    cfg: Any,
    make_model: Callable[[], torch.nn.Module],
    ds: Any,
    collate: Callable[[List[dict]], Dict[str, torch.Tensor]],
    *,
    kind: str,
    policy_config: dict,
    desc: str = "train",
) -> Dict[str, Any]:
    """Train (or resume) one run of the model ``make_model()`` on ``ds``; returns a summary dict
    (steps, epochs, final losses, wall time, paths). ``kind`` is the policy's registry name,
    stored in the checkpoint with ``policy_config`` so evaluation rebuilds the right model."""
    ocfg: OptimConfig = cfg.optim
    dev = resolve_device(cfg.device)
    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))
    ckpt_path = os.path.join(cfg.out, "ckpt.pt")
    log_path = os.path.join(cfg.out, "log.jsonl")
    spe = len(batch_order(len(ds), ocfg.batch_size, cfg.seed, 0))  # steps per epoch
    total = total_steps(ocfg, spe)
    hd = HybridDataset(cfg.dataset)  # the file's metadata, read once for both hashes
    data_fp = dataset_fingerprint(hd, ds.num_episodes)  # which file and episodes (resume guard)
    data_digest = hd.content_digest(ds.num_episodes)  # what it trains on, by content
    if os.path.exists(cfg.out) and not os.path.isdir(cfg.out):
        raise ConfigError(f"--out {cfg.out} is a file, not a run directory; pass a folder")
    os.makedirs(cfg.out, exist_ok=True)  # only now: a run that fails its checks leaves no empty folder

    torch.manual_seed(cfg.seed)
    model = make_model().to(dev)
    ema = copy.deepcopy(model).eval()
    for q in ema.parameters():
        q.requires_grad_(False)
    opt = make_optimizer(model.parameters(), ocfg)
    step = 0
    cfg_dict = to_dict(cfg)
    if os.path.exists(ckpt_path):
        ck = load_checkpoint(ckpt_path, map_location=dev)
        # a field added since the checkpoint was written, left at its default, is no difference
        diff = config_diff(_resume_key(ck["train_config"]), _resume_key(cfg_dict), to_dict(type(cfg)()))
        if diff:
            raise CheckpointError(
                f"{ckpt_path} was trained with a different config (differs in {diff}); "
                "use another --out or delete the run directory"
            )
        if ck.get("dataset_fingerprint", data_fp) != data_fp:
            raise CheckpointError(
                f"{ckpt_path} was trained on other data: {cfg.dataset} changed since (episodes added "
                "or replaced); use another --out, or restore the dataset the run started with"
            )
        model.load_state_dict(ck["model"])
        ema.load_state_dict(ck["ema"])
        opt.load_state_dict(ck["optimizer"])
        step = int(ck["step"])
        if "torch_rng" in ck:  # the dropout masks and noise continue as in an uninterrupted run
            torch.set_rng_state(ck["torch_rng"].cpu())
    _truncate_log(log_path, step)  # lines past the checkpoint (all of them without one) are redone
    io.write_json(os.path.join(cfg.out, "config.json"), {"train": cfg_dict, "policy": kind})
    io.write_json(os.path.join(cfg.out, "dataset.json"), ds.describe())

    def save():
        atomic_torch_save(
            {
                "model": model.state_dict(),
                "ema": ema.state_dict(),
                "optimizer": opt.state_dict(),
                "step": step,
                "total_steps": total,
                "train_config": cfg_dict,
                "policy": kind,
                "policy_config": policy_config,
                "code_version": code_version(),
                "task": ds.task,
                "controller": ds.controller,
                "dataset": ds.describe(),
                "torch": torch.__version__,
                "dataset_fingerprint": data_fp,
                "data_digest": data_digest,
                "torch_rng": torch.get_rng_state(),
            },
            ckpt_path,
        )

    def batches_from(step0: int) -> Iterator[Dict[str, torch.Tensor]]:
        epoch, b = divmod(step0, spe)
        loader_kw = dict(collate_fn=collate, num_workers=cfg.num_workers)
        while True:
            ds.set_epoch(epoch)
            order = batch_order(len(ds), ocfg.batch_size, cfg.seed, epoch)[b:]
            if cfg.num_workers > 0:
                yield from torch.utils.data.DataLoader(ds, batch_sampler=[o.tolist() for o in order], **loader_kw)
            else:
                for o in order:
                    yield collate([ds[int(i)] for i in o])
            epoch, b = epoch + 1, 0

    t0 = time.time()
    start_step = step
    last: Dict[str, float] = {}
    if step < total:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, initial=step, desc=desc, disable=not cfg.progress, dynamic_ncols=True)
        model.train()
        it = batches_from(step)
        acc: Dict[str, float] = {}
        n_acc = 0
        end = total if cfg.stop_after is None else min(total, step + int(cfg.stop_after))
        with open(log_path, "a") as log:
            while step < end:
                batch = _to(next(it), dev)
                lr = cosine_lr(step, total, ocfg.lr, ocfg.warmup_steps)
                for g in opt.param_groups:
                    g["lr"] = lr
                with torch.autocast(device_type=dev.type, dtype=torch.bfloat16, enabled=cfg.bf16):
                    loss, terms = model.loss(batch)
                if not torch.isfinite(loss):  # never train on (or checkpoint) a NaN: stop at once, say where
                    eps = sorted({ds.episode_names[int(e)] for e in batch["episode"].tolist()}) if "episode" in batch else []
                    bad = [k for k, v in terms.items() if not torch.isfinite(v)]
                    raise TrainingError(
                        f"non-finite loss at step {step + 1} (terms {bad or ['loss']}) on a batch from "
                        f"episodes {eps} of {cfg.dataset}; check them with `sphinx-lab inspect "
                        f"{cfg.dataset} --validate`. The last checkpoint is kept."
                    )
                opt.zero_grad(set_to_none=True)
                loss.backward()
                gnorm = torch.nn.utils.clip_grad_norm_(model.parameters(), ocfg.grad_clip)
                opt.step()
                ema_update(ema, model, ema_decay(step, ocfg.ema_power, ocfg.ema_max))
                step += 1
                for k, v in terms.items():
                    acc[k] = acc.get(k, 0.0) + float(v.detach())
                acc["loss"] = acc.get("loss", 0.0) + float(loss.detach())
                acc["grad_norm"] = acc.get("grad_norm", 0.0) + float(gnorm)
                n_acc += 1
                bar.update(1)
                if step % cfg.log_every == 0 or step == end:
                    last = {k: v / n_acc for k, v in acc.items()}
                    el = time.time() - t0
                    rec = {
                        "step": step,
                        "epoch": step / spe,
                        "lr": lr,
                        **last,
                        "elapsed_s": el,
                        "samples_per_s": (step - start_step) * ocfg.batch_size / max(el, 1e-9),
                    }
                    log.write(json.dumps(rec) + "\n")
                    log.flush()
                    bar.set_postfix(loss=f"{last['loss']:.3f}")
                    acc, n_acc = {}, 0
                if step % cfg.ckpt_every == 0 or step == end:
                    save()
        bar.close()
    elif not last:
        last = _last_log(log_path)
    wall = time.time() - t0
    return {
        "out": cfg.out,
        "ckpt": ckpt_path,
        "policy": kind,
        "steps": step,
        "total_steps": total,
        "steps_per_epoch": spe,
        "epochs": step / spe,
        "resumed_from": start_step,
        "wall_s": wall,
        "samples_per_s": (step - start_step) * ocfg.batch_size / wall if step > start_step else None,
        "final": last,
        "dataset": ds.describe(),
        "data_digest": data_digest,
        "parameters": count_parameters(model),
        "device": str(dev),
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
    }
