"""The policy registry: one entry per trainable policy, used by the CLI and the ablation runner.

An entry says how to build a policy's training config (its presets), how to train it and how to
evaluate a trained run. ``sphinx-lab train <name> [PRESET] [--field value ...]`` and an ablation
cell with ``policy = "<name>"`` both go through it, so a new policy (the dense diffusion policy,
the DP / DP3 / HYDRA baselines) plugs in with one :func:`register_policy` call and no edit to the
CLI or the ablation runner. docs/extending.md walks through it.

    >>> from sphinx_lab import registry
    >>> registry.names()
    ['dense', 'dp', 'dp3', 'hybrid', 'hydra', 'waypoint']
    >>> entry = registry.get_policy("waypoint")
    >>> sorted(entry.presets)
    ['paper', 'smoke', 'teach']
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Dict, List, Mapping, Optional

from sphinx_lab.errors import ConfigError


@dataclass(frozen=True)
class PolicyEntry:
    """How the kit trains and evaluates one kind of policy."""

    name: str
    """Registry key (``sphinx-lab train <name>``, ``CellConfig.policy``)."""
    description: str
    """One line for ``sphinx-lab train --help``."""
    config_class: type
    """The training config dataclass (its fields are the command-line flags)."""
    presets: Mapping[str, Any]
    """Preset name -> config instance (the first argument of ``sphinx-lab train <name>``)."""
    train: Callable[[Any], Dict[str, Any]]
    """``train(cfg) -> summary``; the summary's ``ckpt`` is the checkpoint to evaluate."""
    evaluate: Callable[[Any], Dict[str, Any]]
    """``evaluate(eval_cfg) -> summary`` with ``success_rate`` and per-episode records."""
    cli: Callable[[Optional[List[str]]], Any]
    """``cli(argv) -> cfg``: parse ``[PRESET] [--field value ...]``."""
    from_cell: Callable[[Any], Any] = lambda cell: cell.train
    """``from_cell(cell_config) -> cfg``: the training config of an ablation cell (the ablation
    runner then sets its dataset, out, progress and threads): ``cell.train`` for the waypoint
    policy, ``cell.dense`` for the dense one, both for a hybrid bundle."""


_POLICIES: Dict[str, PolicyEntry] = {}


def register_policy(entry: PolicyEntry) -> PolicyEntry:
    """Add ``entry`` to the registry (a second entry with the same name is an error)."""
    if entry.name in _POLICIES and _POLICIES[entry.name] is not entry:
        raise ConfigError(f"a policy named '{entry.name}' is already registered")
    _POLICIES[entry.name] = entry
    return entry


def names() -> List[str]:
    return sorted(_POLICIES)


def get_policy(name: str) -> PolicyEntry:
    """The entry called ``name``; an unknown name raises a :class:`ConfigError` listing the known ones."""
    if name not in _POLICIES:
        raise ConfigError(f"unknown policy '{name}'; known policies: {', '.join(names())}")
    return _POLICIES[name]


def _register_builtin() -> None:
    from sphinx_lab import evaluate, train, train_baselines, train_dense, train_hybrid

    register_policy(
        PolicyEntry(
            name="waypoint",
            description="the SPHINX / Vanilla / Vanilla+AuxSP waypoint policy on point clouds",
            config_class=train.TrainConfig,
            presets=train.PRESETS,
            train=train.run,
            evaluate=evaluate.run,
            cli=train.cli_config,
        )
    )
    register_policy(
        PolicyEntry(
            name="dense",
            description="the dense diffusion policy on wrist images (SPHINX's dense mode)",
            config_class=train_dense.DenseTrainConfig,
            presets=train_dense.PRESETS,
            train=train_dense.run,
            evaluate=evaluate.run,
            cli=train_dense.cli_config,
            from_cell=lambda cell: cell.dense,
        )
    )
    register_policy(
        PolicyEntry(
            name="hybrid",
            description="SPHINX hybrid: the waypoint policy and the dense policy, trained as one bundle",
            config_class=train_hybrid.HybridTrainConfig,
            presets=train_hybrid.PRESETS,
            train=train_hybrid.run,
            evaluate=evaluate.run,
            cli=train_hybrid.cli_config,
            from_cell=lambda cell: train_hybrid.HybridTrainConfig(waypoint=cell.train, dense=cell.dense),
        )
    )
    # the baselines (docs/baselines.md): one harness, the dense policy's machinery, trainer and evaluator
    for name, desc in (
        ("dp", "baseline: Diffusion Policy on the images of every camera (dense-only)"),
        ("dp3", "baseline: 3D Diffusion Policy on the point cloud (dense-only)"),
        ("hydra", "baseline: HYDRA, a shared image encoder with dense, waypoint and mode heads (hybrid)"),
    ):
        register_policy(
            PolicyEntry(
                name=name,
                description=desc,
                config_class=train_baselines.BASELINES[name].config_class,
                presets=train_baselines.BASELINES[name].presets,
                train=getattr(train_baselines, f"run_{name}"),
                evaluate=evaluate.run,
                cli=getattr(train_baselines, f"{name}_cli_config"),
                from_cell=train_baselines.from_cell(name),
            )
        )


_register_builtin()
