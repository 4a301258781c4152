"""The registry of ablations. Each ablation is one file in this package defining ``ABLATION``
(a :class:`sphinx_lab.ablation.Ablation`); add a file and one line to ``_MODULES`` to add one.

>>> import ablations
>>> ablations.names()
['alpha_sweep', 'temporal_aug', 'waypoint']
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
}


class UnknownAblationError(AblationError, KeyError):
    def __str__(self):
        return self.args[0]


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
from sphinx_lab.ablation import setter  # noqa: E402

CAN = setter("can", label="Can (20 demos)", task="can", demos=20)
"""Can with the paper's 20 demos."""
SQUARE = setter("square", label="Square (50 demos)", task="square", demos=50)
"""Square with the paper's 50 demos."""
DRAWER = setter("drawer", label="Drawer (20 demos)", task="drawer", demos=20)
"""Drawer with the paper's 20 demos (a real-robot task in the paper; a simulated analogue here)."""

VANILLA = setter("vanilla", label="Vanilla", method="vanilla")
"""Vanilla waypoint: position from a translation token, MSE; no salient points."""
VANILLA_AUXSP = setter("vanilla_auxsp", label="Vanilla (+ Aux SP)", method="vanilla_auxsp")
"""Vanilla waypoint plus the salient-point classification as an auxiliary loss."""
SPHINX = setter("sphinx", label="SPHINX", method="sphinx")
"""SPHINX: salient point + offset."""
WAYPOINT_METHODS = [VANILLA, VANILLA_AUXSP, SPHINX]

NO_TA = setter("no_ta", label="w/o Temp. Aug.", alpha=0.0)
"""No temporal augmentation (alpha = 0): waypoint steps only."""
TA = setter("ta", label="w/ Temp. Aug.", alpha=0.2)
"""Temporal augmentation with the paper's alpha = 0.2."""
