"""Run an ablation sweep and write its report.

    python -m ablations.run --list
    python -m ablations.run temporal_aug --budget smoke
    python -m ablations.run temporal_aug --budget teach --tasks can,square --seeds 2 --workers 2
    python -m ablations.run temporal_aug --budget teach --report-only

Before it starts it prints the grid (every cell x seed, done or to do) and an estimated cost.
Re-running the same command skips finished cells, so an interrupted sweep resumes. The report
(``report.md``, ``results.csv``, ``summary.csv``, PNG plots) is written to ``--out`` from the saved
cell folders only; ``--report-only`` rebuilds it without running anything.
Exit status: 0 all cells finished, 1 some cells failed, 2 a usage error (message, no traceback).
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from typing import List, Optional

import tyro

import ablations
from sphinx_lab import ablation as ab
from sphinx_lab.errors import SphinxLabError


@dataclass
class RunArgs:
    """Run one ablation (a grid of named config modifiers x seeds) and write its report."""

    name: tyro.conf.Positional[Optional[str]] = None
    """The ablation to run (``--list`` shows them)."""
    budget: str = "smoke"
    """Compute budget: smoke (a minute, CI), demo (`make demo`, where the ablation has one), teach (about an
    hour on 2 CPU cores), paper (the paper's protocol, a GPU); `--dry-run` shows what one costs."""
    tasks: Optional[str] = None
    """Comma-separated task names to run (default: the budget's choice; smoke runs the first task only)."""
    seeds: Optional[int] = None
    """Training seeds per grid point (default: the budget's)."""
    workers: Optional[int] = None
    """Cells run in parallel in this many processes (default: the number of CPU cores; 1 = in this process)."""
    backend: str = "pybullet"
    """Simulator backend for generation and evaluation (pybullet or maniskill)."""
    out: Optional[str] = None
    """Output folder (default: runs/ablations/<name>/<budget>)."""
    datasets: str = "runs/datasets"
    """Folder of the shared dataset cache (datasets are keyed by content and reused across sweeps)."""
    report_only: bool = False
    """Only rebuild the report from the cells saved in --out; run nothing."""
    dry_run: bool = False
    """Print the grid and the estimated cost, then stop."""
    list: bool = False
    """List the ablations with a one-line description."""
    progress: bool = True
    """Show progress bars."""


def resolve_out(args: RunArgs) -> str:
    return args.out or os.path.join("runs", "ablations", args.name, args.budget)


def main(argv: Optional[List[str]] = None) -> int:
    args = tyro.cli(RunArgs, args=argv, description=__doc__)
    try:
        return _main(args)
    except SphinxLabError as e:  # every user error of the kit: one line, exit 2
        print(f"error: {e}", file=sys.stderr)
        return 2


def _main(args: RunArgs) -> int:
    if args.list:
        print("ablations:\n" + ablations.listing())
        return 0
    if not args.name:
        raise ab.AblationError(
            "name an ablation to run, e.g. `python -m ablations.run temporal_aug`; known ablations:\n" + ablations.listing()
        )
    abl = ablations.get(args.name)
    out = resolve_out(args)
    if args.report_only:
        rep = ab.write_report(abl, out)
        print(open(rep["report"]).read())
        return 0
    budget = abl.budget(args.budget)
    tasks = [t.strip() for t in args.tasks.split(",") if t.strip()] if args.tasks else None
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise ab.AblationError(f"--workers must be >= 1 (got {workers})")
    plan = ab.make_plan(abl, budget, out, args.datasets, seeds=args.seeds, tasks=tasks, base={"backend": args.backend})
    print(ab.describe_plan(plan, workers), flush=True)
    if args.dry_run:
        return 0
    res = ab.run_sweep(plan, workers=workers, progress=args.progress)
    rep = ab.write_report(abl, out)
    print(
        f"\n[ablation] ran {len(res['ran'])} cell(s), skipped {res['skipped']} finished, "
        f"failed {len(res['failed'])}, wall {res['wall_s']:.0f} s"
    )
    for k, v in res["failed"].items():
        print(f"  FAILED {k}: {v} (see {os.path.join(out, 'cells', k, 'error.txt')})")
    print(open(rep["report"]).read())
    print(f"[ablation] report: {rep['report']}")
    for text, verdict in rep["checks"]:
        print(f"[ablation] {text}: {verdict}")
    return 1 if res["failed"] else 0


if __name__ == "__main__":
    sys.exit(main())
