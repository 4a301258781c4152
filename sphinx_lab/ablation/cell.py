"""The config of one ablation cell (:class:`CellConfig`): the grid's knobs and the real
``GenerateConfig`` / ``TrainConfig`` / ``DenseTrainConfig`` / ``EvalConfig`` it runs with, plus the
content keys that decide when two cells share a dataset or a trained model.

:mod:`sphinx_lab.ablation.grid` builds these from an ablation's modifiers; the sweep, results,
report and kept modules read them back from each cell's ``config.json``.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from typing import Any, Dict, Mapping, Optional

from sphinx_lab.config import from_dict, revalidate, suggest, to_dict
from sphinx_lab.errors import ConfigKeyError
from sphinx_lab.evaluate import EvalConfig
from sphinx_lab.generate import GenerateConfig
from sphinx_lab.train import TrainConfig
from sphinx_lab.train import preset as train_preset
from sphinx_lab.train_dense import DenseTrainConfig
from sphinx_lab.train_dense import preset as dense_preset

_ADDED_FIELDS = ("min_steps",)
"""Training fields added after models were keyed: left unset (None), they stay out of the model
key, so the models trained before they existed keep their keys."""


def _unset_new(key: str, value: Any) -> bool:
    return value is None and key.rsplit(".", 1)[-1] in _ADDED_FIELDS


@dataclass
class CellConfig:
    """Everything that defines one cell of an ablation (one grid point and one training seed).

    The top-level fields are the knobs the grid turns; :meth:`finalize` copies them into the real
    ``gen`` / ``train`` / ``eval`` configs, which are what runs and what ``config.json`` records."""

    task: str = ""
    """Task name (see ``sphinx_lab.tasks.names()``)."""
    demos: int = 0
    """Demonstrations actually generated and trained on (after the budget's cap)."""
    paper_demos: int = 0
    """Demonstrations the paper used for this task (what the table header shows)."""
    backend: str = "pybullet"
    """Simulator backend used for generation and evaluation (``pybullet`` or ``maniskill``)."""
    eval_backend: Optional[str] = None
    """Backend of the evaluation when it differs from the generation's (a transfer cell); None: ``backend``."""
    policy: str = "waypoint"
    """Which registered policy trains and evaluates the cell (``sphinx_lab.registry``)."""
    preset: str = "smoke"
    """Name of the training preset ``train`` started from (set by the budget)."""
    seed: int = 0
    """Training seed; also selects this seed's block of evaluation initial states."""
    eval_seed: int = 100_000
    """First evaluation initial-state seed (far from the demo seeds, so evaluation never replays
    a training scene). Seed ``k`` evaluates seeds ``eval_seed + 1000 k ...``; every cell with the
    same training seed sees the same initial states (a paired comparison)."""
    data_seed: int = 0
    """First demo seed of the generated dataset."""
    runnable: bool = True
    """False for a column that cannot run yet (e.g. a baseline not implemented): shown as 'not run'."""
    not_run_reason: str = ""
    """Why the cell is not runnable (shown in the report)."""
    gen: GenerateConfig = field(default_factory=lambda: GenerateConfig(progress=False))
    """The dataset generation config (task, episodes, seed and backend come from the fields above)."""
    train: TrainConfig = field(default_factory=lambda: train_preset("smoke"))
    """The training config (dataset, out and seed are set per cell)."""
    dense: DenseTrainConfig = field(default_factory=lambda: dense_preset("smoke"))
    """The dense policy's training config, used by the ``dense`` and ``hybrid`` policies (dataset,
    out and seed are set per cell; a hybrid cell trains ``train`` and ``dense`` as one bundle)."""
    eval: EvalConfig = field(default_factory=lambda: EvalConfig(episodes=2, progress=False))
    """The evaluation config (ckpt, out, task, backend and seed_offset are set per cell)."""

    @property
    def method(self) -> str:
        """The method, for tables and plans: the waypoint variant (``train.policy.method``) or,
        for another policy, its registry name."""
        return self.train.policy.method if self.policy == "waypoint" else self.policy

    @property
    def alpha(self) -> float:
        """The temporal-augmentation alpha (``train.data.alpha``), for tables and plans."""
        return float(self.train.data.alpha)

    def eval_seed_start(self) -> int:
        """First evaluation initial-state seed of this cell (see ``eval_seed``)."""
        return int(self.eval_seed + 1000 * self.seed)

    def finalize(self) -> "CellConfig":
        """Copy the grid knobs into the real configs (in place) and re-check them."""
        self.gen.task, self.gen.backend = self.task, self.backend
        self.gen.episodes, self.gen.seed = int(self.demos), int(self.data_seed)
        self.train.seed = int(self.seed)
        self.dense.seed = int(self.seed)
        self.eval.task, self.eval.backend = self.task, self.eval_backend or self.backend
        self.eval.seed_offset = self.eval_seed_start()
        revalidate(self)
        return self

    def dataset_request(self) -> Dict[str, Any]:
        """The part of the config that decides the dataset content (the cache key's input)."""
        run_only = {"task", "backend", "episodes", "seed", "out", "workers", "progress"}
        gen = {k: v for k, v in sorted(to_dict(self.gen).items()) if k not in run_only}
        if not self.gen.perturb.active:  # datasets made before the field existed keep their keys
            gen.pop("perturb")
        return {
            "task": self.task,
            "demos": int(self.demos),
            "backend": self.backend,
            "data_seed": int(self.data_seed),
            "gen": gen,
        }

    def model_request(self) -> Dict[str, Any]:
        """The part of the config that decides the trained model: the dataset, the policy, the
        training config its registry entry makes of this cell (``PolicyEntry.from_cell``: the
        waypoint config, the dense one, or both for a bundle) without its run-only fields, and
        the seed. Cells that differ only in their evaluation (a moved camera, distractors, the
        controller's speed, the evaluation backend) share one trained model."""
        from sphinx_lab import registry
        from sphinx_lab.config import flatten

        run_only = {"dataset", "out", "progress", "threads", "num_workers", "log_every", "ckpt_every"}
        tcfg = flatten(to_dict(registry.get_policy(self.policy).from_cell(self)))
        return {
            "dataset": self.dataset_request(),
            "policy": self.policy,
            "seed": int(self.seed),
            "train": {k: v for k, v in sorted(tcfg.items()) if k.rsplit(".", 1)[-1] not in run_only and not _unset_new(k, v)},
        }

    def model_key(self) -> str:
        """A short hash of :meth:`model_request` (names the shared model's record)."""
        blob = json.dumps(self.model_request(), sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def to_dict(self) -> Dict[str, Any]:
        return to_dict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "CellConfig":
        return from_dict(cls, d)

    def copy(self) -> "CellConfig":
        return copy.deepcopy(self)


def check_fields(cfg: Any, prefix: str = "") -> None:
    """Fail if a modifier created an attribute that is not a field (``c.eval.episode = 5``)."""
    known = {f.name for f in dataclasses.fields(cfg)}
    for name, v in vars(cfg).items():
        if name not in known:
            raise ConfigKeyError(f"{type(cfg).__name__} has no field '{prefix}{name}'{suggest(name, known)}")
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            check_fields(v, f"{prefix}{name}.")
