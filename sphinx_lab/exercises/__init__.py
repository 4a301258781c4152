"""Classroom exercises: checks that compare a student's function with the library's reference.

Students fill in the stubs in ``exercises/<name>.py`` (the ``YOUR CODE HERE`` boxes); the
solutions live apart in ``exercises/solutions/<name>.py``. Check a function in Python::

    from sphinx_lab.exercises import check_linear_step, load
    check_linear_step(load("linear_step"))   # raises ExerciseCheckError with input/expected/got, or prints PASS

:func:`load` finds the repository's ``exercises/`` folder from any working directory (see
:func:`exercises_dir`). From the shell, in the repository root::

    python -m sphinx_lab.exercises list
    python -m sphinx_lab.exercises check linear_step              # the student's stub
    python -m sphinx_lab.exercises check linear_step --solution   # the reference solution

In a notebook, :func:`try_check` prints the failure instead of raising, so the notebook goes on.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from typing import Callable, Optional

from sphinx_lab.errors import SphinxLabError
from sphinx_lab.exercises.checks import (
    EXERCISES,
    Case,
    Exercise,
    ExerciseCheckError,
    ReferenceMissingError,
    check,
    check_ddim_step,
    check_linear_step,
    check_mode_buffer,
    check_offset_loss,
    check_orbit_eye,
    check_soft_salient_target,
    check_temporal_aug_indices,
    check_topk_readout,
    get_exercise,
    make_episode_layout,
    names,
)

__all__ = [
    "EXERCISES",
    "Case",
    "Exercise",
    "ExerciseCheckError",
    "ReferenceMissingError",
    "check",
    "check_ddim_step",
    "check_mode_buffer",
    "check_linear_step",
    "check_offset_loss",
    "check_orbit_eye",
    "check_soft_salient_target",
    "check_temporal_aug_indices",
    "check_topk_readout",
    "exercises_dir",
    "get_exercise",
    "load",
    "make_episode_layout",
    "names",
    "reference",
    "try_check",
]


def exercises_dir() -> Path:
    """The repository's ``exercises/`` folder (the students' stubs; solutions in ``solutions/``).

    Found next to the installed package (a checkout installed with ``pip install -e .``), else in
    the current directory. Raises :class:`SphinxLabError` saying what to do when neither has it."""
    candidates = [Path(__file__).resolve().parents[2] / "exercises", Path.cwd() / "exercises"]
    for d in candidates:
        if (d / "__init__.py").is_file():
            return d
    raise SphinxLabError(
        "cannot find the exercises/ folder of the sphinx-lab repository (looked in "
        + " and ".join(str(d) for d in candidates)
        + "); the exercises are files of the repository, not of the "
        "installed package: clone the repository, install it with `pip install -e .` and run from its root"
    )


def _import_file(modname: str, path: Path):
    """Import ``path`` as module ``modname``, afresh (edits to the file are picked up)."""
    spec = importlib.util.spec_from_file_location(modname, path)
    mod = importlib.util.module_from_spec(spec)
    old = sys.modules.get(modname)
    sys.modules[modname] = mod  # so that inspect.getmodule / getsource find it
    try:
        spec.loader.exec_module(mod)
    except BaseException:
        if old is None:
            sys.modules.pop(modname, None)
        else:
            sys.modules[modname] = old
        raise
    return mod


def load(name: str, solution: bool = False) -> Callable:
    """The student's function ``<name>`` from ``exercises/<name>.py``, or the solution's from
    ``exercises/solutions/<name>.py`` when ``solution`` is True, as modules ``exercises.<name>`` /
    ``exercises.solutions.<name>`` (re-imported each call so that edits to the file are picked up).
    Works from any directory (see :func:`exercises_dir`)."""
    get_exercise(name)  # clear error for an unknown name
    d = exercises_dir()
    path = d / "solutions" / f"{name}.py" if solution else d / f"{name}.py"
    if not path.is_file():
        where = "the solutions are not handed out with this copy" if solution else "the stub is missing"
        raise SphinxLabError(f"{path} not found ({where}); restore it from the sphinx-lab repository")
    mod = _import_file(f"exercises.solutions.{name}" if solution else f"exercises.{name}", path)
    return getattr(mod, name)


def reference(name: str) -> Callable:
    """The library's reference of exercise ``name``, in the exercise's exact contract (the function
    the checks compare with; a notebook can use it while the student's function does not pass)."""
    return get_exercise(name).reference()


def try_check(name: str, fn: Optional[Callable] = None, solution: bool = False, seed: int = 0) -> bool:
    """Run the check of exercise ``name`` on ``fn`` (default: :func:`load` (name, solution)) and
    print the result; returns True on PASS, False (after printing the message) on a mismatch."""
    fn = fn if fn is not None else load(name, solution)
    try:
        check(name, fn, seed=seed)
        return True
    except ExerciseCheckError as e:
        print(f"NOT YET: {e}")
        return False
