"""Rewrite the "The paper's orderings" section of kept ablation reports with today's checks.

A kept report (``benchmarks/results/<folder>/report.md``) is written once, when its run is kept,
and its ordering checks are the report code's of that day. When the checks' wording changes (for
example, a check with a missing cell now reads *incomplete* instead of *holds*), this script
recomputes each kept report's checks from its own ``results.csv`` (successes and episodes per cell
and seed) and the budget its run recorded (``sweep.json``, else ``cells.json``'s budget name), and
replaces that one section. The tables, the protocol paragraph and the times stay as the run wrote
them, since their sources (the run folder's ``sweep.json`` sessions) are not all kept.

    .venv/bin/python scripts/refresh_report_checks.py            # every kept report
    .venv/bin/python scripts/refresh_report_checks.py --check    # exit 1 if any is out of date
"""

from __future__ import annotations

import csv
import dataclasses
import json
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional

import tyro

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the ablations package lives at the repository root, beside scripts/
HEAD = "## The paper's orderings"


@dataclass
class RefreshConfig:
    """Which kept reports to refresh."""

    folders: List[str] = field(default_factory=list)
    """Kept results folders (default: every ``benchmarks/results/*/`` whose report has the section)."""
    check: bool = False
    """Write nothing; exit 1 if a report's section differs from today's checks."""


def _budget(folder: Path, ablation) -> Optional[Dict[str, Any]]:
    """The budget the run recorded, as ``sweep.json`` stores it (None: unknown, every missing cell
    then reads "not run")."""
    sweep = folder / "sweep.json"
    if sweep.exists():
        b = json.loads(sweep.read_text()).get("budget")
        if b:
            return b
    cells = folder / "cells.json"
    name = json.loads(cells.read_text()).get("budget") if cells.exists() else None
    return dataclasses.asdict(ablation.budget(name)) if name else None


def checks_section(folder: Path, text: Optional[str] = None) -> List[str]:
    """The section's lines as today's :func:`check_results` writes them, from the folder's files
    (``text``: its ``report.md``, if the caller has read it)."""
    import ablations
    from sphinx_lab import ablation as ab

    text = (folder / "report.md").read_text() if text is None else text
    m = re.match(r"# Ablation `([^`]+)`", text)
    if not m:
        raise ab.AblationError(f"{folder / 'report.md'} does not start with '# Ablation `<name>`'; is it a report?")
    abl = ablations.get(m.group(1))
    budget = _budget(folder, abl)
    rows: Dict[str, List[Dict[str, str]]] = {}
    with open(folder / "results.csv", newline="") as f:
        for r in csv.DictReader(f):
            rows.setdefault(r["cell"], []).append(r)
    results = {}
    for c in ab.expand(abl, abl.budget("teach")):  # the full grid, whatever the run's budget selected
        rs = rows.get(c.name, [])
        k, n = sum(int(r["successes"]) for r in rs), sum(int(r["episodes"]) for r in rs)
        rates = [int(r["successes"]) / int(r["episodes"]) for r in rs]
        results[c.name] = ab.CellResult(c.name, c.mods, c.cfg, rates, n, k, "done" if rs else "not run", None)
    checks = ab.check_results(abl, results, budget=budget)
    return [HEAD, ""] + [f"- {t}: **{v}**" for t, v in checks] + [""]


def refresh(folder: Path, write: bool = True) -> bool:
    """Replace the folder's section with today's; returns whether it changed."""
    text = (folder / "report.md").read_text()
    lines = text.split("\n")
    start = lines.index(HEAD)
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
    new = lines[:start] + checks_section(folder, text) + lines[end:]
    if new == lines:
        return False
    if write:
        from sphinx_lab import io

        io.write_text(folder / "report.md", "\n".join(new))
    return True


def main(cfg: RefreshConfig) -> int:
    from sphinx_lab.errors import SphinxLabError

    folders = [Path(f) for f in cfg.folders] or sorted(
        p.parent for p in (ROOT / "benchmarks" / "results").glob("*/report.md") if HEAD in p.read_text().split("\n")
    )
    for f in folders:
        missing = [n for n in ("report.md", "results.csv") if not (f / n).exists()]
        if missing or HEAD not in (f / "report.md").read_text().split("\n"):
            what = f"has no {' or '.join(missing)}" if missing else f"has no '{HEAD}' section"
            print(f"error: {f} {what}; pass a kept ablation results folder", file=sys.stderr)
            return 2
    try:
        changed = [f for f in folders if refresh(f, write=not cfg.check)]
    except SphinxLabError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for f in changed:
        print(f"{'out of date' if cfg.check else 'refreshed'}: {f / 'report.md'}")
    return 1 if cfg.check and changed else 0


if __name__ == "__main__":
    sys.exit(main(tyro.cli(RefreshConfig)))
