"""Task registry. Each task is one simulator-free file in this package (see ``sphinx_lab.spec``).

>>> import tasks
>>> tasks.names()
['can', 'drawer', 'square']
>>> spec = tasks.get("can")
"""
from __future__ import annotations

import importlib
from typing import Dict, List

from sphinx_lab.spec import TaskSpec

# name -> module in this package defining a TaskSpec subclass called ``Task``
_MODULES: Dict[str, str] = {
    "can": "sphinx_lab.tasks.can",
    "square": "sphinx_lab.tasks.square",
    "drawer": "sphinx_lab.tasks.drawer",
}


class UnknownTaskError(KeyError):
    def __str__(self):
        return self.args[0]


def names() -> List[str]:
    return sorted(_MODULES)


def get(name: str) -> TaskSpec:
    """A fresh spec instance of task ``name``."""
    if name not in _MODULES:
        raise UnknownTaskError(f"unknown task '{name}'; known tasks: {', '.join(names())}")
    mod = importlib.import_module(_MODULES[name])
    return mod.Task()
