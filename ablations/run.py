"""Run an ablation sweep and write its report.

    python -m ablations.run --list
    python -m ablations.run temporal_aug --budget smoke
    python -m ablations.run temporal_aug --budget teach --tasks can,square --seeds 2 --workers 2
    python -m ablations.run temporal_aug --budget teach --report-only
    python -m ablations.run hybrid --budget teach --only "method=hybrid,waypoint_only" --tasks cup_stack
    python -m ablations.run temporal_aug --budget paper --executor ray --ray-address auto --cpus-per-cell 4 --gpus-per-cell 0.25

Before it starts it prints the grid (every cell x seed, done or to do) and an estimated cost.
Re-running the same command skips finished cells, so an interrupted sweep resumes. The report
(``report.md``, ``results.csv``, ``summary.csv``, PNG plots) is written to ``--out`` from the saved
cell folders only; ``--report-only`` rebuilds it without running anything.
Exit status: 0 all cells finished, 1 some cells failed, 2 a usage error (message, no traceback).
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Dict, List, Literal, Optional, Tuple

import tyro

import ablations
from sphinx_lab import ablation as ab
from sphinx_lab.ablation.executors import Executor, PoolExecutor, RayExecutor
from sphinx_lab.ablation.kept import restore
from sphinx_lab.errors import ConfigError, SphinxLabError


@dataclass
class RunArgs:
    """Run one ablation (a grid of named config modifiers x seeds) and write its report."""

    name: tyro.conf.Positional[Optional[str]] = None
    """The ablation to run (``--list`` shows them)."""
    budget: str = "smoke"
    """Compute budget: smoke (a minute, CI), demo (`make demo`, where the ablation has one), teach (hours on 2
    CPU cores: docs/ablations.md), cpu (>= 100 episodes per cell, 300 epochs: overnight on 2 cores), paper (the
    paper's protocol, a GPU); `--dry-run` shows what one costs."""
    tasks: Optional[str] = None
    """Comma-separated task names to run (default: the budget's choice; smoke runs the first task only)."""
    only: Optional[str] = None
    """Run only these modifiers of these axes, `axis=mod1,mod2` joined by `;`, e.g.
    `--only "method=hybrid,waypoint_only"` (other cells show as not run in the report)."""
    seeds: Optional[int] = None
    """Training seeds per grid point (default: the budget's)."""
    workers: Optional[int] = None
    """Cells run in parallel in this many processes (default: the number of CPU cores; 1 = in this process).
    With `--executor ray` it only sets the dataset generator's processes (Ray's resources pace the cells)."""
    threads: Optional[int] = None
    """torch threads in each cell's process, with the pool executor (default: the CPU cores divided among the
    busy workers). Give 1 when another job shares the machine: two jobs of two threads each on two cores run
    several times slower than two of one."""
    executor: Literal["pool", "ray"] = "pool"
    """What schedules the cells: pool (a local process pool of --workers processes) or ray (one Ray core task
    per cell, on a local instance or the cluster at --ray-address; needs `pip install -e .[ray]`). Done markers,
    resume, locks and the report are the same with both; docs/scale.md."""
    ray_address: Optional[str] = None
    """With --executor ray: the cluster to join (`auto`, `host:6379`, `ray://host:10001`); default: start a local
    Ray instance with the machine's cores and a 200 MB object store, shut down at the end."""
    cpus_per_cell: Optional[float] = None
    """With --executor ray: CPUs each cell's task asks for (default 1); torch runs floor(this) threads in it."""
    gpus_per_cell: Optional[float] = None
    """With --executor ray: GPUs each cell's task asks for (default 0; a fraction below 1, e.g. 0.25, puts
    several cells on one GPU; above 1 it must be whole)."""
    backend: str = "pybullet"
    """Simulator backend for generation and evaluation (pybullet or maniskill)."""
    out: Optional[str] = None
    """Output folder (default: runs/ablations/<name>/<budget>)."""
    datasets: str = "runs/datasets"
    """Folder of the shared dataset cache (datasets are keyed by content and reused across sweeps)."""
    models_from: Optional[str] = None
    """Evaluate the models another sweep trained (its --out folder) wherever a cell's training config
    matches one of its finished cells (same dataset, policy, training configs and seed), instead of
    training again; e.g. `ood --models-from runs/ablations/hybrid/teach`."""
    restore_from: Optional[str] = None
    """Before running, write the cells kept in this results folder (its `cells.json`, e.g.
    `benchmarks/results/ood_teach`) into --out as finished cells, so the run adds only the missing
    cells and the report covers both; with --report-only, rebuild a kept report without a sweep."""
    restore_by: Literal["name", "config"] = "name"
    """How --restore-from places kept cells: `name`, each into the cell of the same name (every record
    must match it); `config`, each into the cells of this grid whose whole config it agrees with,
    whatever their names, leaving the others out; e.g. `alpha_sweep --restore-from
    benchmarks/results/temporal_aug_teach --restore-by config` reuses SPHINX's alpha 0 and 0.2 cells."""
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


def parse_only(abl: ab.Ablation, text: str) -> Dict[str, List[str]]:
    """``"method=hybrid,waypoint_only;task=cup_stack"`` -> {axis: [modifier, ...]}, every name checked."""
    out: Dict[str, List[str]] = {}
    for part in [p.strip() for p in text.split(";") if p.strip()]:
        axis, sep, mods = part.partition("=")
        axis = axis.strip()
        names = [m.strip() for m in mods.split(",") if m.strip()]
        if not sep or not names:
            raise ab.AblationError(f"--only wants `axis=mod1,mod2` (got {part!r}); axes: {[a.name for a in abl.axes]}")
        try:
            known = [m.name for m in abl.axis(axis).modifiers]
        except KeyError:
            raise ab.AblationError(
                f"--only: ablation '{abl.name}' has no axis '{axis}'; its axes: {[a.name for a in abl.axes]}"
            ) from None
        bad = [m for m in names if m not in known]
        if bad:
            raise ab.AblationError(f"--only: axis '{axis}' has no modifier(s) {bad}; it has {known}")
        out[axis] = names
    return out


def make_executor(args: RunArgs, workers: int) -> Executor:
    """The executor the options ask for (checked before anything runs: a missing Ray is a one-line error)."""
    if args.executor == "pool":
        ray_only = ("ray_address", "cpus_per_cell", "gpus_per_cell")
        given = [f"--{n.replace('_', '-')}" for n in ray_only if getattr(args, n) is not None]
        if given:
            raise ConfigError(f"{', '.join(given)} only apply with --executor ray")
        if args.threads is not None and args.threads < 1:
            raise ConfigError(f"--threads must be >= 1 (got {args.threads})")
        return PoolExecutor(workers, threads_per_cell=args.threads)
    if args.threads is not None:
        raise ConfigError("--threads applies to the pool executor; with --executor ray, --cpus-per-cell sets the threads")
    return RayExecutor(
        address=args.ray_address,
        cpus_per_cell=1.0 if args.cpus_per_cell is None else args.cpus_per_cell,
        gpus_per_cell=0.0 if args.gpus_per_cell is None else args.gpus_per_cell,
    )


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
    if args.restore_from:
        base = {"backend": args.backend}
        got = restore(args.restore_from, abl, abl.budget(args.budget), out, args.datasets, base=base, by=args.restore_by)
        print(f"[ablation] {len(got)} kept cell-seed(s) restored from {args.restore_from} into {out}", flush=True)
    if args.report_only:
        rep = ab.write_report(abl, out, root=Path.cwd())  # kept sources named as the user's shell sees them
        print(open(rep["report"]).read())
        return 0
    budget = abl.budget(args.budget)
    if args.only:
        budget = replace(budget, only=parse_only(abl, args.only))  # apart from select: the report tells the two apart
    tasks = [t.strip() for t in args.tasks.split(",") if t.strip()] if args.tasks else None
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise ab.AblationError(f"--workers must be >= 1 (got {workers})")
    executor = make_executor(args, workers)
    plan = ab.make_plan(abl, budget, out, args.datasets, seeds=args.seeds, tasks=tasks, base={"backend": args.backend})
    if args.models_from:
        got = ab.adopt_models(args.models_from, out)
        print(f"[ablation] {len(got)} trained model(s) adopted from {args.models_from}", flush=True)
    print(ab.describe_plan(plan, workers, threads=executor.threads(len(plan.pending())), cores=executor.cores()), flush=True)
    if args.dry_run:
        return 0
    res = ab.run_sweep(plan, workers=workers, progress=args.progress, executor=executor)
    rep = ab.write_report(abl, out, root=Path.cwd())  # kept sources named as the user's shell sees them
    print(
        f"\n[ablation] ran {len(res['ran'])} cell(s), skipped {res['skipped']} finished, "
        f"failed {len(res['failed'])}, wall {res['wall_s']:.0f} s"
    )
    for k, v in res["failed"].items():
        print(f"  FAILED {k}: {v} (see {os.path.join(out, 'cells', k, 'error.txt')})")
    print(open(rep["report"]).read())
    print(f"[ablation] report: {rep['report']}")
    for line in check_lines(rep["checks"]):
        print(line)
    return 1 if res["failed"] else 0


def check_lines(checks: List[Tuple[str, str]]) -> List[str]:
    """The run's closing lines: one per check that had data, so the conclusion comes last; the
    checks without any (their cells outside this budget's grid, or not run yet) are counted on one
    line before them, and the report lists them."""
    have = [(text, verdict) for text, verdict in checks if not verdict.startswith(ab.NO_DATA)]
    lines = []
    if len(have) < len(checks):
        lines.append(f"[ablation] {len(checks) - len(have)} check(s) had no data in this run (report.md lists them)")
    return lines + [f"[ablation] {text}: {verdict}" for text, verdict in have]


if __name__ == "__main__":
    sys.exit(main())
