"""The registry of ablations. Each ablation is one file in this package defining ``ABLATION``
(a :class:`sphinx_lab.ablation.Ablation`); add a file and one line to ``_MODULES`` to add one.

>>> import ablations
>>> ablations.names()
['alpha_sweep', 'hybrid', 'loss_weight', 'ood', 'spatial', 'speed', 'temporal_aug', 'transfer', 'waypoint']
>>> ab = ablations.get("temporal_aug")

Run one with ``python -m ablations.run <name>`` (see ``docs/ablations.md``).
"""

from __future__ import annotations

import importlib
from typing import Dict, List

from sphinx_lab.ablation import Ablation, AblationError

# name -> module in this package that defines ABLATION
_MODULES: Dict[str, str] = {
    "temporal_aug": "ablations.temporal_aug",
    "alpha_sweep": "ablations.alpha_sweep",
    "waypoint": "ablations.waypoint",
    "spatial": "ablations.spatial",
    "loss_weight": "ablations.loss_weight",
    "hybrid": "ablations.hybrid",
    "ood": "ablations.ood",
    "speed": "ablations.speed",
    "transfer": "ablations.transfer",
}


class UnknownAblationError(AblationError):
    """No ablation has that name."""


def names() -> List[str]:
    return sorted(_MODULES)


def get(name: str) -> Ablation:
    """The ablation called ``name``; an unknown name raises an error listing the known ones."""
    if name not in _MODULES:
        raise UnknownAblationError(f"unknown ablation '{name}'; known ablations:\n{listing()}")
    return importlib.import_module(_MODULES[name]).ABLATION


def listing() -> str:
    """One line per ablation: its name and description."""
    return "\n".join(f"  {n:14s} {get(n).description.splitlines()[0]}" for n in names())


# ------------------------------------------------------------------------------------------------
# Building blocks shared by the ablation files (named modifiers; the name becomes the cell name)
# ------------------------------------------------------------------------------------------------
import dataclasses  # noqa: E402

from sphinx_lab.ablation import DEFAULT_BUDGETS, Budget, setter  # noqa: E402


def teach_two_seeds(**cost: float) -> Budget:
    """The default ``teach`` budget (the teach model for 140 epochs, <= 15 waypoint decisions) with
    2 seeds x 50 episodes, >= 100 per cell; ``cost`` sets this ablation's cost model
    (``est_gen_s_per_demo``, ``est_train_s``, ``est_eval_s_per_episode``)."""
    return dataclasses.replace(DEFAULT_BUDGETS["teach"], seeds=2, **cost)


def demo_budget(select: Dict[str, List[str]], est_train_s: float, **fields) -> Budget:
    """A ``demo`` budget (`make demo`'s size): the teach preset, one seed x 30 episodes, the
    sub-grid ``select``; ``est_train_s`` is this demo's training cost per cell, ``fields`` any other
    :class:`~sphinx_lab.ablation.Budget` field (e.g. ``overrides``, ``max_tasks``)."""
    return Budget(
        "demo",
        preset="teach",
        seeds=1,
        eval_episodes=30,
        select=select,
        est_gen_s_per_demo=2.5,
        est_train_s=est_train_s,
        est_eval_s_per_episode=1.0,
        **fields,
    )


CAN = setter("can", {"task": "can", "demos": 20}, label="Can (20 demos)")
"""Can with the paper's 20 demos."""
CAN_WIDE = setter("can_wide", {"task": "can_wide", "demos": 20}, label="Can, wide (20 demos)")
"""Can on the wide distribution (can anywhere on 22 x 22 cm, target bin moved too) with 20 demos."""
SQUARE = setter("square", {"task": "square", "demos": 50}, label="Square (50 demos)")
"""Square with the paper's 50 demos."""
DRAWER = setter("drawer", {"task": "drawer", "demos": 20}, label="Drawer (20 demos)")
"""Drawer with the paper's 20 demos (a real-robot task in the paper; a simulated analogue here)."""

VANILLA = setter("vanilla", {"train.policy.method": "vanilla"}, label="Vanilla")
"""Vanilla waypoint: position from a translation token, MSE; no salient points."""
VANILLA_AUXSP = setter("vanilla_auxsp", {"train.policy.method": "vanilla_auxsp"}, label="Vanilla (+ Aux SP)")
"""Vanilla waypoint plus the salient-point classification as an auxiliary loss."""
SPHINX = setter("sphinx", {"train.policy.method": "sphinx"}, label="SPHINX")
"""SPHINX: salient point + offset."""
WAYPOINT_METHODS = [VANILLA, VANILLA_AUXSP, SPHINX]

ALPHA0_MIN_STEPS = 1000
"""The fewest optimizer steps an alpha = 0 cell trains. Without temporal augmentation the samples
are the waypoint steps only (about 3 per Can demo: 20 demos fit one batch of 64), so an epoch is
one step. The paper's 2000 epochs give such a cell 2000 steps; a budget that cuts the epochs
(`teach` 140, `cpu` 300) would give it 140-300, and at 140 both methods scored 0/50 on Can. On the
alpha = 0 Can learning curve (benchmarks/results/learning_curve_can_alpha0.json) SPHINX climbs
from 63 % at 500 steps to 93 % at 1000; the floor stops there so that Can's alpha = 0 cells get no
more steps than its alpha = 0.2 cells (1120 at 140 epochs). At the paper's epochs it changes nothing."""

NO_TA = setter("no_ta", {"train.data.alpha": 0.0, "train.optim.min_steps": ALPHA0_MIN_STEPS}, label="w/o Temp. Aug.")
"""No temporal augmentation (alpha = 0): waypoint steps only, at least ``ALPHA0_MIN_STEPS`` steps."""
TA = setter("ta", {"train.data.alpha": 0.2}, label="w/ Temp. Aug.")
"""Temporal augmentation with the paper's alpha = 0.2."""
