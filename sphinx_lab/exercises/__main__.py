"""Command line for the exercises: ``python -m sphinx_lab.exercises {list,check} ...``."""

from __future__ import annotations

import sys
from dataclasses import dataclass

import tyro

from sphinx_lab.errors import SphinxLabError
from sphinx_lab.exercises import EXERCISES, ExerciseCheckError, check, load


@dataclass
class Check:
    """Check one exercise against the reference implementation."""

    name: tyro.conf.Positional[str]
    """Exercise name (see `list`)."""
    solution: bool = False
    """Check the solution in exercises/solutions/ instead of the student's stub in exercises/."""
    seed: int = 0
    """Seed of the random test cases."""


@dataclass
class List:
    """List the exercises."""


def main(argv=None) -> int:
    cmd = tyro.extras.subcommand_cli_from_dict({"check": Check, "list": List}, args=argv, prog="python -m sphinx_lab.exercises")
    if isinstance(cmd, List):
        for n, ex in EXERCISES.items():
            print(f"{n:<22} {ex.title:<48} notebook {ex.notebook}  (exercises/{n}.py)")
        return 0
    if cmd.name not in EXERCISES:
        print(f"unknown exercise '{cmd.name}'; known exercises: {', '.join(EXERCISES)}", file=sys.stderr)
        return 2
    try:
        check(cmd.name, load(cmd.name, cmd.solution), seed=cmd.seed)
    except ExerciseCheckError as e:
        print(f"FAIL {e}", file=sys.stderr)
        return 1
    except SphinxLabError as e:  # no exercises/ folder, a missing file, a missing reference
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
