"""The machinery of the exercise checks: cases, exercises, comparison and the check runner.

:mod:`sphinx_lab.exercises.checks` builds each exercise's cases on top of it (see its docstring).
"""

from __future__ import annotations

import importlib
import traceback
from dataclasses import dataclass
from typing import Any, Callable, Dict, List, Optional

import numpy as np

from sphinx_lab.errors import SphinxLabError

# ----------------------------------------------------------------------------------------------
# Machinery
# ----------------------------------------------------------------------------------------------


class ExerciseCheckError(AssertionError):
    """The student's function disagrees with the reference (or crashed) on one case.

    Attributes: ``exercise`` (name), ``case`` (case name), ``inputs`` (dict), ``expected``,
    ``actual`` (``None`` if the function raised).
    """

    def __init__(
        self,
        message: str,
        exercise: str = "",
        case: str = "",
        inputs: Optional[dict] = None,
        expected: Any = None,
        actual: Any = None,
    ):
        super().__init__(message)
        self.exercise, self.case, self.inputs = exercise, case, inputs or {}
        self.expected, self.actual = expected, actual


class ReferenceMissingError(SphinxLabError, ImportError):
    """The library function an exercise is checked against cannot be imported (not built yet)."""


@dataclass
class Case:
    """One input for an exercise: ``make()`` returns fresh keyword arguments on every call, so the
    reference and the student each get their own copy (an in-place edit cannot leak)."""

    name: str
    make: Callable[[], Dict[str, Any]]
    hint: str = ""


@dataclass
class Exercise:
    """Description of one exercise (see the table in the module docstring)."""

    name: str
    """Exercise name; also the module name under ``exercises/`` and the function name in it."""
    title: str
    """One-line description."""
    notebook: str
    """The notebook that uses it."""
    reference_path: str
    """``module:function`` of the reference implementation."""
    cases: Callable[[np.random.Generator], List[Case]]
    """Builds the cases from a seeded RNG."""
    compare: Callable[[Any, Any, Dict[str, Any]], Optional[str]]
    """``compare(expected, actual, inputs)``: ``None`` if they match, else a description."""
    prepare_reference: Optional[Callable[[Callable], Callable]] = None
    """Optional wrapper turning the library function into the exercise's exact contract."""
    extra: Optional[Callable[[Callable, Callable, Case], Optional[str]]] = None
    """Optional extra test per case, ``extra(student, reference, case)`` (e.g. gradients)."""

    def reference(self) -> Callable:
        """Import the reference function (raises :class:`ReferenceMissingError` if unavailable)."""
        mod, fn = self.reference_path.split(":")
        try:
            f = getattr(importlib.import_module(mod), fn)
        except (ImportError, AttributeError) as e:
            raise ReferenceMissingError(
                f"the reference for exercise '{self.name}' ({mod}.{fn}) cannot be imported: {e}. "
                "It is part of the library; update or reinstall sphinx-lab."
            ) from e
        return self.prepare_reference(f) if self.prepare_reference else f


def _to_numpy(x):
    """torch tensor / numpy / list / scalar -> numpy array (float64 for floats), or None."""
    if x is None:
        return None
    if hasattr(x, "detach"):  # torch tensor
        x = x.detach().cpu().numpy()
    a = np.asarray(x)
    if a.dtype.kind == "f":
        a = a.astype(np.float64)
    return a


def _fmt(x, width: int = 12) -> str:
    """Short readable text of a value: small arrays in full, large ones as shape + a few entries."""
    if hasattr(x, "detach"):
        kind = f"torch.{str(x.dtype).replace('torch.', '')}"
        a = _to_numpy(x)
    elif isinstance(x, np.ndarray):
        kind, a = f"np.{x.dtype}", x
    elif isinstance(x, (tuple, list)) and any(hasattr(v, "shape") for v in x):
        return "(" + ", ".join(_fmt(v, width) for v in x) + ")"
    else:
        return repr(x)
    if a.ndim == 0:
        return f"{a.item()!r} ({kind} scalar)"
    opts = dict(precision=5, suppress_small=True, max_line_width=100)
    if a.size <= 2 * width or (a.ndim == 1 and a.size <= 64):
        body = np.array2string(a, **opts).replace("\n", "\n" + " " * 16)
        return f"{kind} shape {tuple(a.shape)}: {body}"
    # large: the first and last entries of the flattened leading dims, one row per line
    rows = a.reshape(-1, a.shape[-1]) if a.ndim > 1 else a.reshape(1, -1)
    if a.ndim == 1:
        body = np.array2string(a, threshold=width, edgeitems=4, **opts)
    else:
        shown = [np.array2string(r, threshold=width, edgeitems=3, **opts) for r in rows[:2]]
        body = ", ".join(shown) + f", ... ({len(rows)} rows of the last axis)"
    return f"{kind} shape {tuple(a.shape)}: {body}"


def _first_diff(expected: np.ndarray, actual: np.ndarray, atol: float, rtol: float) -> str:
    bad = ~np.isclose(actual, expected, atol=atol, rtol=rtol, equal_nan=True)
    idx = tuple(int(i) for i in np.argwhere(bad)[0])
    n = int(bad.sum())
    return (
        f"{n} of {bad.size} entries differ; first at index {idx}: expected {expected[idx]:.6g}, "
        f"got {actual[idx]:.6g} (tolerance atol={atol:g}, rtol={rtol:g})"
    )


def compare_arrays(expected, actual, atol: float = 1e-6, rtol: float = 1e-5, what: str = "the result") -> Optional[str]:
    """``None`` if ``actual`` matches ``expected`` in shape and values, else a description."""
    if actual is None:
        return f"{what} is None (did you forget to `return` it?)"
    e, a = _to_numpy(expected), _to_numpy(actual)
    if a.dtype == object:
        return f"{what} is not numeric (type {type(actual).__name__})"
    if e.shape != a.shape:
        return f"{what} has shape {tuple(a.shape)}, expected shape {tuple(e.shape)}"
    if a.dtype.kind in "biu" and e.dtype.kind == "f":
        a = a.astype(np.float64)
    if a.dtype.kind == "f" and not np.isfinite(a[np.isfinite(e)]).all():
        return f"{what} contains NaN or Inf where the reference is finite"
    if not np.allclose(a, e, atol=atol, rtol=rtol, equal_nan=True):
        return _first_diff(e, a, atol, rtol)
    return None


def run_check(ex: Exercise, student_fn: Callable, seed: int = 0, verbose: bool = True) -> int:
    """Run every case of exercise ``name`` on ``student_fn``; raise :class:`ExerciseCheckError`
    on the first mismatch. Returns the number of cases passed (and prints a PASS line)."""
    name = ex.name
    if not callable(student_fn):
        raise ExerciseCheckError(f"check_{name}: expected a function, got {type(student_fn).__name__}", exercise=name)
    ref = ex.reference()
    cases = ex.cases(np.random.default_rng(seed))
    # small hand-made edge cases first (their failures are easy to read), random cases after
    cases = [c for c in cases if not c.name.startswith("random")] + [c for c in cases if c.name.startswith("random")]
    for i, case in enumerate(cases):
        where = f"check_{name} failed on case {i + 1} of {len(cases)}, '{case.name}'"
        expected = ref(**case.make())
        inputs = case.make()
        shown = "\n".join(f"    {k:<14}= {_fmt(v)}" for k, v in inputs.items())
        try:
            actual = student_fn(**inputs)
        except NotImplementedError:
            raise ExerciseCheckError(
                f"{where}:\n  your function raised NotImplementedError: it is still the blank stub.\n"
                f"  -> Fill in the `YOUR CODE HERE` box of exercises/{name}.py.",
                exercise=name,
                case=case.name,
                inputs=inputs,
                expected=expected,
            ) from None
        except Exception as e:  # show the student's own traceback, then the input
            tb = "".join(traceback.format_exception_only(type(e), e)).strip()
            raise ExerciseCheckError(
                f"{where}:\n  your function raised {tb}\n  input:\n{shown}\n  expected: {_fmt(expected)}",
                exercise=name,
                case=case.name,
                inputs=inputs,
                expected=expected,
            ) from e
        problem = ex.compare(expected, actual, inputs)
        if problem is None and ex.extra is not None:
            problem = ex.extra(student_fn, ref, case)
        if problem is not None:
            hint = f"\n  hint: {case.hint}" if case.hint else ""
            raise ExerciseCheckError(
                f"{where}:\n  input:\n{shown}\n  expected: {_fmt(expected)}\n  got:      {_fmt(actual)}\n"
                f"  problem:  {problem}{hint}",
                exercise=name,
                case=case.name,
                inputs=inputs,
                expected=expected,
                actual=actual,
            )
    if verbose:
        print(f"PASS {name}: your function matches the reference on all {len(cases)} cases (random and edge cases, seed {seed}).")
    return len(cases)
