"""Classroom exercises: checks that compare a student's function with the library's reference.

Students fill in the stubs in ``exercises/<name>.py`` (the ``YOUR CODE HERE`` boxes); the
solutions live apart in ``exercises/solutions/<name>.py``. Check a function in Python::

    from sphinx_lab.exercises import check_linear_step
    from exercises.linear_step import linear_step
    check_linear_step(linear_step)        # raises ExerciseCheckError with input/expected/got, or prints PASS

or from the shell::

    python -m sphinx_lab.exercises list
    python -m sphinx_lab.exercises check linear_step              # the student's stub
    python -m sphinx_lab.exercises check linear_step --solution   # the reference solution

In a notebook, :func:`try_check` prints the failure instead of raising, so the notebook goes on.
"""
from __future__ import annotations

import importlib
from typing import Callable

from sphinx_lab.exercises.checks import (
    EXERCISES,
    Case,
    Exercise,
    ExerciseCheckError,
    ReferenceMissingError,
    check,
    check_linear_step,
    check_offset_loss,
    check_soft_salient_target,
    check_temporal_aug_indices,
    check_topk_readout,
    get_exercise,
    make_episode_layout,
    names,
)

__all__ = [
    "EXERCISES", "Case", "Exercise", "ExerciseCheckError", "ReferenceMissingError", "check", "check_linear_step",
    "check_offset_loss", "check_soft_salient_target", "check_temporal_aug_indices", "check_topk_readout",
    "get_exercise", "load", "make_episode_layout", "names", "try_check",
]


def load(name: str, solution: bool = False) -> Callable:
    """The student's function ``exercises.<name>.<name>``, or the solution's
    ``exercises.solutions.<name>.<name>`` when ``solution`` is True (re-imported each call so
    that edits to the file are picked up)."""
    get_exercise(name)  # clear error for an unknown name
    modname = f"exercises.solutions.{name}" if solution else f"exercises.{name}"
    try:
        mod = importlib.import_module(modname)
    except ImportError as e:
        raise ImportError(f"cannot import {modname} ({e}); run from the sphinx-lab repository root or "
                          "install it with `pip install -e .`") from e
    mod = importlib.reload(mod)
    return getattr(mod, name)


def try_check(name: str, fn: Callable = None, solution: bool = False, seed: int = 0) -> bool:
    """Run the check of exercise ``name`` on ``fn`` (default: :func:`load` (name, solution)) and
    print the result; returns True on PASS, False (after printing the message) on a mismatch."""
    fn = fn if fn is not None else load(name, solution)
    try:
        check(name, fn, seed=seed)
        return True
    except ExerciseCheckError as e:
        print(f"NOT YET: {e}")
        return False
