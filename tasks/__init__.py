"""Task registry. Each task is one simulator-free file in this package (see ``sphinx_lab.spec``).

>>> from sphinx_lab import tasks
>>> tasks.names()
['can', 'drawer', 'square']
>>> spec = tasks.get("can")

A task file defines a :class:`sphinx_lab.spec.TaskSpec` subclass decorated with
:func:`register_task`. Importing this package imports every module in it whose name does not
start with ``_`` (a ``pkgutil`` scan), so a new task needs its file and nothing else: no list to
edit here, no backend code, no test edit (``tests/test_task_registry.py`` shows it).
"""

from __future__ import annotations

import importlib
import pkgutil
from typing import List

from sphinx_lab.errors import ConfigError
from sphinx_lab.spec import DuplicateTaskError, TaskSpec, on_task_registered, register_task, registered_tasks, unregister_task

__all__ = ["names", "get", "register_task", "unregister_task", "on_task_registered", "UnknownTaskError", "DuplicateTaskError"]


class UnknownTaskError(ConfigError, KeyError):
    """No task of that name is registered; the message lists the known tasks."""

    def __str__(self):
        return self.args[0]


def names() -> List[str]:
    """The registered task names, sorted."""
    return sorted(registered_tasks())


def get(name: str) -> TaskSpec:
    """A fresh spec instance of task ``name``."""
    cls = registered_tasks().get(name)
    if cls is None:
        raise UnknownTaskError(f"unknown task '{name}'; known tasks: {', '.join(names())}")
    return cls()


def _import_task_modules() -> None:
    """Import every public module of this package, so that its ``@register_task`` runs."""
    for m in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if not m.name.startswith("_"):
            importlib.import_module(f"{__name__}.{m.name}")


_import_task_modules()
