"""The ablation report: the table in the paper's layout, the paper's orderings, the CSVs, the protocol.

Everything is rebuilt offline from the saved cell folders by :func:`write_report`
(``python -m ablations.run <name> --report-only``).
"""

from __future__ import annotations

import csv
import io as _io
import itertools
from collections import Counter
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from sphinx_lab import io
from sphinx_lab.ablation.cell import CellConfig
from sphinx_lab.ablation.costs import fmt_s
from sphinx_lab.ablation.datasets import dataset_done_path
from sphinx_lab.ablation.grid import CELL_JOIN, Ablation, AblationError, budget_cells
from sphinx_lab.ablation.plots import plot_bars, plot_curve
from sphinx_lab.ablation.results import CellResult, Finished, axis_label, collect, finished_by_cell, finished_of, read_finished
from sphinx_lab.ablation.sweep import measured_machines, read_sweep
from sphinx_lab.stats import ORDER_VERDICTS, order_verdict, two_proportion_test, wilson


def table_markdown(ablation: Ablation, results: Dict[str, CellResult]) -> str:
    """The results table in the paper's layout: ``ours mean ± std (paper X)`` per cell."""
    names = [a.name for a in ablation.axes]
    t = ablation.table
    row_combos = list(itertools.product(*[[m.name for m in ablation.axis(a).modifiers] for a in t.rows]))
    col_combos = list(itertools.product(*[[m.name for m in ablation.axis(a).modifiers] for a in t.cols]))

    def key(rc, cc):
        d = dict(zip(t.rows, rc))
        d.update(zip(t.cols, cc))
        return CELL_JOIN.join(d[n] for n in names)

    head = [" / ".join(ablation.axis(a).name for a in t.rows)]
    for cc in col_combos:
        head.append(" · ".join(axis_label(ablation, a, m, results) for a, m in zip(t.cols, cc)))
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for rc in row_combos:
        row = [" · ".join(axis_label(ablation, a, m, results) for a, m in zip(t.rows, rc))]
        for cc in col_combos:
            row.append(results[key(rc, cc)].text())
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


NO_DATA = "not enough data"
"""A check's verdict when none of its pairs has both cells evaluated (it may go on to say why)."""


def check_results(
    ablation: Ablation, results: Dict[str, CellResult], alpha: float = 0.05, budget: Optional[Dict[str, Any]] = None
) -> List[Tuple[str, str]]:
    """Evaluate each :class:`Check` honestly, pair by pair, on the episodes pooled over seeds:
    'holds (significant)' (a two-proportion test rejects equality at ``alpha``), 'holds within
    noise', 'tied' (equal rates: 0 ≥ 0 never "holds"), 'reversed within noise' or 'reversed
    (significant)'. A check's verdict is its worst pair's; missing cells are said, never skipped:
    where a cell the budget runs has not (yet), the verdict is 'incomplete', followed by what the
    pairs that did run show.

    ``budget``: the run's budget as ``sweep.json`` stores it. A missing cell that the budget never
    runs (its ``select`` or ``max_tasks`` leaves it out) is said to be outside the budget, not
    "not run"; a cell that ``--tasks`` or ``--only`` left out is not run, the user's choice."""
    runs = budget_cells(ablation, budget) if budget else None  # None: every missing cell reads "not run"
    name = (budget or {}).get("name", "?")
    out = []
    for c in ablation.checks:
        verdicts, worst, missing, beyond = [], None, [], []
        for big, small in c.pairs:
            a, b = results[big], results[small]
            if not a.episodes or not b.episodes:
                for n, r in ((big, a), (small, b)):
                    if not r.episodes:
                        (missing if runs is None or n in runs else beyond).append(n)
                continue
            if c.is_goal:
                need = c.ratio * b.mean - c.margin
                v = "met" if a.mean >= need else "not met"
                verdicts.append(f"{big} {a.mean:.1f} vs {small} {b.mean:.1f}: needs ≥ {need:.1f} ({v}, point estimates)")
                worst = v if worst is None or v == "not met" else worst
                continue
            v = order_verdict(a.successes, a.episodes, b.successes, b.episodes, alpha)
            _, p = two_proportion_test(a.successes, a.episodes, b.successes, b.episodes)
            sign = "≥" if a.mean >= b.mean else "<"
            verdicts.append(f"{big} {a.mean:.1f} {sign} {small} {b.mean:.1f} ({v}, p = {p:.2g})")
            worst = v if worst is None or ORDER_VERDICTS.index(v) < ORDER_VERDICTS.index(worst) else worst
        if worst is None:
            status = NO_DATA if missing or not beyond else f"{NO_DATA} (budget `{name}` runs none of its cells)"
        else:
            notes = [f"not run: {', '.join(sorted(set(missing)))}"] if missing else []
            if beyond:
                notes.append(f"outside budget `{name}`: {', '.join(sorted(set(beyond)))}")
            tail = "".join(f" ({n})" for n in notes)
            # a cell the budget runs is missing: the check is not decided, whatever the pairs that ran say
            status = f"incomplete{tail}; {worst} on the pairs that ran" if missing else worst + tail
        out.append((c.text, f"{status}: " + "; ".join(verdicts) if verdicts else status))
    return out


def axis_columns(ablation: Ablation) -> List[str]:
    """The CSV columns that hold each axis's modifier name: ``axis_<name>`` (never clashing with the
    config columns ``task``, ``method`` ... that follow them)."""
    return [f"axis_{a.name}" for a in ablation.axes]


def write_csv(
    ablation: Ablation,
    out: Path,
    results: Dict[str, CellResult],
    finished: Optional[List[Finished]] = None,
    dest: Optional[Path] = None,
) -> None:
    """``results.csv``: one row per finished (cell, seed); ``summary.csv``: one row per grid point.
    Every column name is unique, so ``csv.DictReader`` reads every value. ``finished``: the
    folders' files, if the caller has read them (:func:`read_finished`); ``dest``: where the two
    files go (default ``out``)."""
    dest = out if dest is None else dest
    by_cell = finished_by_cell(out, finished)
    buf = _io.StringIO()
    w = csv.writer(buf)
    w.writerow(
        [
            "ablation",
            "cell",
            *axis_columns(ablation),
            "task",
            "demos",
            "paper_demos",
            "method",
            "alpha",
            "preset",
            "backend",
            "seed",
            "episodes",
            "successes",
            "success_rate",
            "train_s",
            "eval_s",
            "paper",
        ]
    )
    for name, r in results.items():
        for f in by_cell.get(name, []):
            cfg, e = CellConfig.from_dict(f.config["cell"]), f.eval
            w.writerow(
                [
                    ablation.name,
                    name,
                    *r.mods,
                    cfg.task,
                    cfg.demos,
                    cfg.paper_demos,
                    cfg.method,
                    cfg.alpha,
                    cfg.preset,
                    cfg.backend,
                    cfg.seed,
                    e.get("num_episodes"),
                    e.get("successes"),
                    f"{float(e['success_rate']):.4f}",
                    f"{e.get('timing', {}).get('train_s', 0):.1f}",
                    f"{e.get('timing', {}).get('eval_s', 0):.1f}",
                    "" if r.paper is None else r.paper,
                ]
            )
    io.write_text(dest / "results.csv", buf.getvalue())
    buf = _io.StringIO()
    w = csv.writer(buf)
    w.writerow(
        [
            "ablation",
            "cell",
            *axis_columns(ablation),
            "status",
            "seeds",
            "episodes",
            "successes",
            "mean_pct",
            "std_pct",
            "wilson_lo_pct",
            "wilson_hi_pct",
            "paper_pct",
        ]
    )
    for name, r in results.items():
        lo, hi = wilson(r.successes, r.episodes)
        w.writerow(
            [
                ablation.name,
                name,
                *r.mods,
                r.status,
                len(r.rates),
                r.episodes,
                r.successes,
                "" if not r.rates else f"{r.mean:.2f}",
                "" if not r.rates else f"{r.std:.2f}",
                "" if not r.episodes else f"{100 * lo:.1f}",
                "" if not r.episodes else f"{100 * hi:.1f}",
                "" if r.paper is None else r.paper,
            ]
        )
    io.write_text(dest / "summary.csv", buf.getvalue())


def _total_steps(steps) -> int:
    """A cell's optimizer steps: a number, or the sum of a bundle's parts ({"waypoint": n, "dense": m})."""
    return int(sum(steps.values())) if isinstance(steps, dict) else int(steps or 0)


def compute_table(out: Path, finished: Optional[List[Finished]] = None) -> str:
    """Markdown table of what every finished cell cost: its policy, optimizer steps (per part for a
    hybrid bundle), training and evaluation wall time per seed; so that columns compare at stated cost."""
    rows = {cell: [f.eval for f in fs] for cell, fs in finished_by_cell(out, finished).items()}
    if not rows:
        return ""
    lines = ["| cell | policy | optimizer steps per seed | training per seed | evaluation per episode |", "|---|---|---|---|---|"]
    for cell, evs in rows.items():
        steps = [e.get("train_result", {}).get("steps", 0) for e in evs]
        if steps and isinstance(steps[0], dict):
            st = " + ".join(f"{k} {int(np.mean([s.get(k, 0) for s in steps]))}" for k in steps[0])
        else:
            st = str(int(np.mean([_total_steps(x) for x in steps]))) if steps else "—"
        tr = np.mean([float(e.get("timing", {}).get("train_s", 0.0)) for e in evs])
        ev = np.mean([float(e.get("timing", {}).get("eval_s", 0.0)) / max(int(e.get("num_episodes", 1)), 1) for e in evs])
        shared = sum(1 for e in evs if e.get("train_shared_from"))
        tr_txt = fmt_s(tr) if not shared else ("shared" if shared == len(evs) else f"{fmt_s(tr)} ({shared} shared)")
        n_reused = sum(_reused(e) for e in evs)
        n_eps = sum(int(e.get("num_episodes", 0)) for e in evs)
        ev_txt = "reused" if n_eps and n_reused == n_eps else (f"{ev:.1f} s ({n_reused} reused)" if n_reused else f"{ev:.1f} s")
        lines.append(f"| {cell} | {evs[0].get('train_result', {}).get('policy', 'waypoint')} | {st} | {tr_txt} | {ev_txt} |")
    n_shared = sum(1 for evs in rows.values() for e in evs if e.get("train_shared_from"))
    if n_shared:
        lines += [
            "",
            f"*shared*: {n_shared} cell-seed(s) evaluated a model another cell trained (the same dataset, policy, "
            "training config and seed; `train_shared_from` in their `eval.json`), so their training cost is counted once, "
            "where it ran.",
        ]
    total_reused = sum(_reused(e) for evs in rows.values() for e in evs)
    if total_reused:
        lines += [
            "",
            f"*reused*: {total_reused} episode(s) were not run again but copied from the evaluation of the cell that trained "
            "the model, which ran them under the same eval key (the same checkpoint, config and seed; `reused_episodes` in "
            "`eval.json`); their evaluation time is counted there.",
        ]
    return "\n".join(lines)


def _reused(ev: dict) -> int:
    """Episodes a cell copied from another evaluation (``reused_episodes``: folder -> count)."""
    r = ev.get("reused_episodes") or {}
    return int(sum(r.values())) if isinstance(r, dict) else 0


def times_table(ablation: Ablation, out: Path, finished: Optional[List[Finished]] = None) -> str:
    """Markdown table of the time to success per finished cell (see :class:`Times`): successful
    episodes' mean control steps, seconds at ``hz`` and the speed-up over the reference cell."""
    t = ablation.times
    if t is None:
        return ""
    names = [a.name for a in ablation.axes]
    i_ax = names.index(t.axis)
    steps: Dict[str, Tuple[float, int, int]] = {}  # cell -> (mean steps of successes, successes, episodes)
    for f in finished_of(out, finished):
        e, cell = f.eval, f.dir.parent.name
        k, n = int(e.get("successes", 0)), int(e.get("num_episodes", 0))
        s0, k0, n0 = steps.get(cell, (0.0, 0, 0))
        m = e.get("mean_steps_success")
        steps[cell] = (s0 + (float(m) * k if m is not None and k else 0.0), k0 + k, n0 + n)
    if not steps:
        return ""
    lines = [
        f"| cell | success | mean steps to success | seconds at {t.hz:g} Hz | speed-up vs {t.ref} |",
        "|---|---|---|---|---|",
    ]
    for cell, (tot, k, n) in steps.items():
        mods = cell.split(CELL_JOIN)
        ref = CELL_JOIN.join(mods[:i_ax] + [t.ref] + mods[i_ax + 1 :])
        mean = tot / k if k else float("nan")
        rk = steps.get(ref)
        ref_mean = rk[0] / rk[1] if rk and rk[1] else float("nan")
        up = f"{ref_mean / mean:.2f}x" if k and rk and rk[1] else "—"
        steps_txt = f"{mean:.0f}" if k else "—"
        secs = f"{mean / t.hz:.1f}" if k else "—"
        lines.append(f"| {cell} | {k}/{n} | {steps_txt} | {secs} | {up} |")
    return "\n".join(lines)


def training_length_text(cfgs: List[CellConfig], evals: List[Dict[str, Any]]) -> str:
    """Which training protocol ran: fixed epochs (the paper's) or fixed steps, and the steps per cell
    (``evals``: the finished cells' ``eval.json``)."""
    if not cfgs:
        return ""
    wp = [c for c in cfgs if c.policy in ("waypoint", "hybrid")]  # the cells whose waypoint policy cfg.train trains
    epoch_cells = [c for c in wp if c.train.optim.steps is None]
    epochs = sorted({c.train.optim.epochs for c in epoch_cells})
    steps = sorted({c.train.optim.steps for c in wp if c.train.optim.steps is not None})
    ran = sorted(_total_steps(e.get("train_result", {}).get("steps", 0)) for e in evals)
    ran = [r for r in ran if r > 0]
    parts = []
    floors = sorted({c.train.optim.min_steps for c in epoch_cells if c.train.optim.min_steps})
    if epochs:
        n_floor = sum(1 for c in epoch_cells if c.train.optim.min_steps)
        floor = (
            f", with a floor of {', '.join(map(str, floors))} steps in {n_floor} of {len(epoch_cells)} cells (`optim.min_steps`)"
            if floors
            else ""
        )
        ep = ", ".join(map(str, epochs))
        parts.append(f"fixed {ep} epochs per cell (the paper's protocol: more samples, more steps){floor}")
    if steps:
        parts.append(f"fixed {', '.join(map(str, steps))} optimizer steps per cell (steps-matched)")
    got = f", {ran[0]}–{ran[-1]} steps per cell" if ran and ran[0] != ran[-1] else (f", {ran[0]} steps per cell" if ran else "")
    others = sorted({c.policy for c in cfgs} - {"waypoint"})
    extra = f" The {', '.join(others)} cells train their own presets (steps in the compute table below)." if others else ""
    if not parts:
        return f"Training: see the compute table below.{extra}"
    return f"Training (waypoint policy): {' and '.join(parts)}{got}.{extra}"


def _kept_text(sources: List[Any], root: Optional[Path] = None, renamed: int = 0) -> str:
    """The protocol's sentence on cells restored from kept results (``--restore-from``).

    ``sources`` holds each finished cell's ``restored_from`` (None: measured in this folder). A
    source inside ``root`` (the folder the report's reader opens paths from: the CLI passes its
    working directory) is named by its path relative to it; the others (scratch copies, e.g. under
    /tmp), and every source when ``root`` is None, are counted together, since a reader cannot open
    them. A relative source is resolved against ``root``. ``renamed``: how many of them were kept
    under another cell's name with the same config (``--restore-by config``)."""
    shown: Dict[str, int] = {}
    here = Path(root) if root is not None else None
    for src in filter(None, sources):
        inside = io.path_inside(src, here) if here is not None else None
        name = f"`{inside}`" if inside is not None else "scratch folders outside the repository"
        shown[name] = shown.get(name, 0) + 1
    if not shown:
        return ""
    parts = "; ".join(f"{n} from {name}" for name, n in sorted(shown.items()))
    same = f", {renamed} of them kept under another ablation's name for the same cell config" if renamed else ""
    return (
        f" {sum(shown.values())} cell-seed(s) were measured by earlier runs and restored from kept results "
        f"({parts}{same}); the wall time counts only this folder's invocations, the work sums include theirs."
    )


def protocol_text(
    ablation: Ablation,
    out: Path,
    results: Dict[str, CellResult],
    root: Optional[Path] = None,
    finished: Optional[List[Finished]] = None,
    sweep: Optional[Dict[str, Any]] = None,
) -> str:
    """The protocol paragraph: demos, seeds, evaluation episodes, budget, wall time, machine
    (``root``: where kept sources are named from, see :func:`_kept_text`; ``finished``: the cell
    folders' files, and ``sweep``: ``out``'s ``sweep.json``, if the caller has read them)."""
    sweep = read_sweep(out) if sweep is None else sweep
    cfgs = [r.cfg for r in results.values() if r.cfg is not None and r.status != "not run"]
    demos: Dict[str, Tuple[int, int]] = {}
    for c in cfgs:
        demos[c.task] = (c.demos, c.paper_demos)
    finished = finished_of(out, finished)
    seeds = sorted({f.seed for f in finished})
    seed_sets: Dict[Tuple[int, ...], int] = {}
    for fs in finished_by_cell(out, finished).values():
        k = tuple(sorted(f.seed for f in fs))
        seed_sets[k] = seed_sets.get(k, 0) + 1
    if len(seed_sets) <= 1:
        seed_txt = f"{len(seeds)} ({', '.join(map(str, seeds)) or '—'})"
    else:  # cells finished different seeds: say which, never one list for all
        seed_txt = "differ by cell: " + "; ".join(
            f"{', '.join(map(str, k))} in {n} cell(s)" for k, n in sorted(seed_sets.items(), key=lambda kv: -kv[1])
        )
    eps = sorted({r.episodes // max(1, len(r.rates)) for r in results.values() if r.rates})
    tot = sorted({r.episodes for r in results.values() if r.rates})
    budget = sweep.get("budget", {})
    sessions = sweep.get("sessions", [])
    wall = sum(s["wall_s"] for s in sessions)
    killed = sum(1 for s in sessions if s.get("status") == "running")
    live = int(bool(sessions) and sessions[-1].get("status") == "running" and io.lock_held(out / ".sweep.lock"))
    parts = []
    if killed > live:
        parts.append(f"{killed - live} interrupted")
    if live:
        parts.append("1 still running")
    interrupted = f" ({', '.join(parts)}, counted up to its last finished cell)" if parts else ""
    idle = sum(1 for s in sessions if s.get("status") == "finished" and not s.get("ran") and not s.get("failed"))
    if idle:  # a re-run that found every cell finished: counted, and said apart
        interrupted += f" ({idle} of them found every cell finished and ran none)"
    if sessions:
        wall_txt = f"Wall time: {fmt_s(wall)} over {len(sessions)} invocation(s){interrupted}"
    else:  # rebuilt from restored cells alone (`--restore-from ... --report-only`): no wall time here
        wall_txt = (
            "Wall time: none in this folder, whose finished cells were all restored from kept results "
            "(their kept report gives the wall time of the runs that measured them)"
        )
    gen_s = 0.0  # every dataset the finished cells trained on, whichever invocation made it
    for p in sorted({f.config.get("dataset", "") for f in finished}):
        d = dataset_done_path(p)
        if p and d.exists():
            gen_s += float(io.read_json(d).get("gen_s", 0.0))
    train_s = sum(r.train_s for r in results.values())
    eval_s = sum(r.eval_s for r in results.values())
    mach_txt = _machine_text(*measured_machines(sweep))
    backends = sorted({c.backend for c in cfgs})
    presets = sorted({c.preset for c in cfgs})
    demo_txt = ", ".join(f"{t} {d} demos (paper {pd})" for t, (d, pd) in demos.items()) or "—"
    length_txt = training_length_text(cfgs, [f.eval for f in finished])
    renamed = sum(1 for f in finished if f.done.get("restored_from") and f.eval.get("restored_cell"))
    kept_txt = _kept_text([f.done.get("restored_from") for f in finished], root, renamed)
    threads_txt = threads_text([f.eval for f in finished])
    return (
        f"**Protocol.** Budget `{budget.get('name', '?')}` (training preset {', '.join(presets) or '?'}), "
        f"backend {', '.join(backends) or '?'}. Scripted demonstrations: {demo_txt}. {length_txt} "
        f"Seeds: {seed_txt}, one model trained per seed. "
        f"Evaluation: {', '.join(map(str, eps)) or '—'} episodes per seed, {', '.join(map(str, tot)) or '—'} per cell "
        f"in total; the evaluation initial states never overlap the demo seeds, and every cell with the same seed "
        f"sees the same ones. "
        f"Numbers are success rate %, mean ± sample std over seeds; the paper's number (its protocol: "
        f"human waypoint-mode demos, 100 evaluation episodes per evaluation in the authors' code, the 6-layer "
        f"512-wide model trained 2000 epochs on a GPU; the paper states no seed count) is in parentheses. "
        f"{wall_txt} "
        f"(work: generation {fmt_s(gen_s)}, training {fmt_s(train_s)}, evaluation {fmt_s(eval_s)}, summed over "
        f"processes).{kept_txt} {mach_txt} {threads_txt}"
    )


def threads_text(evals: List[Dict[str, Any]]) -> str:
    """Torch's thread count per training, over the finished cell-seeds' ``eval.json``: a model
    trains to the same weights again only from the same data (``data_digest``) at the same count,
    since the count changes the order of the sums (``benchmarks/results/reproducibility.json``)."""
    counts = Counter(e.get("train_result", {}).get("threads") or None for e in evals)
    if not counts:
        return ""
    order = sorted(counts, key=lambda n: (n is None, n or 0))  # by count, "not recorded" last
    parts = [f"{n or 'not recorded'} in {counts[n]} cell-seed(s)" for n in order]
    return (
        f"Torch threads per training: {', '.join(parts)}; a model trains to the same weights again only from "
        "the same data at the same thread count (`train_result.data_digest` and `.threads` in each `eval.json`)."
    )


def _describe_machine(m: Dict[str, Any]) -> str:
    return (
        f"{m.get('cpu', '?')}, {m.get('cores', '?')} cores, GPU {m.get('gpu', '?')}, {m.get('os', '?')}, "
        f"Python {m.get('python', '?')}, torch {m.get('torch', '?')}"
    )


def _machine_text(machines: List[Dict[str, Any]], unnamed: int = 0) -> str:
    """The machine sentence: every machine this folder's invocations and its restored kept results
    name (never the machine that rebuilds the report), and whether some restored cells name none."""
    named = sorted({_describe_machine(m) for m in machines})
    if not named:
        return "Machine: not recorded (every cell was restored from kept results that do not name it)."
    txt = f"Machine{'s' if len(named) > 1 else ''}: {'; '.join(named)}."
    if unnamed:
        txt += " Some cells were restored from kept results that do not name their machine, which may differ."
    return txt


def write_report(
    ablation: Ablation, out, root: Optional[Path] = None, dest=None, rebuild: Optional[str] = None
) -> Dict[str, Any]:
    """Rebuild ``report.md``, ``results.csv``, ``summary.csv`` and the plots from ``out``'s cell
    folders (``root``: the folder kept sources are named from, see :func:`_kept_text`).

    ``dest``: the folder the files go to (default ``out``; :func:`~sphinx_lab.ablation.kept.keep`
    writes a kept copy so). ``rebuild``: the report's closing sentence, how to rebuild it (default:
    ``--report-only`` on ``out``)."""
    out = Path(out)
    if not (out / "cells").exists():
        raise AblationError(
            f"{out} has no cell results; run `python -m ablations.run {ablation.name}` first (or pass the --out it used)"
        )
    dest = out if dest is None else Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    finished = read_finished(out)  # read once, for the results, the CSV, the protocol and the tables
    results = collect(ablation, out, finished)
    write_csv(ablation, out, results, finished, dest=dest)
    bars = plot_bars(ablation, dest, results)
    curve = plot_curve(ablation, dest, results)
    md = [f"# Ablation `{ablation.name}`", "", ablation.description, ""]
    if ablation.table.title:
        md += [f"**{ablation.table.title}** — success rate %, ours mean ± std over seeds (paper's number).", ""]
    md += [table_markdown(ablation, results), ""]
    if any(len(r.rates) == 1 for r in results.values()):
        md += [
            "A cell with one seed shows its success rate and, in brackets, the 95 % Wilson interval "
            "over its evaluation episodes (there is no spread over seeds to show).",
            "",
        ]
    if ablation.paper_source:
        md += [f"Paper numbers: {ablation.paper_source}", ""]
    sweep = read_sweep(out)  # read once, for the protocol and the checks' budget
    md += [protocol_text(ablation, out, results, root, finished, sweep), ""]
    comp = compute_table(out, finished)
    if comp:
        md += ["**Compute per cell** (means over the finished seeds):", "", comp, ""]
    times = times_table(ablation, out, finished)
    if times:
        md += ["**Time to success** (successful episodes only, pooled over the finished seeds):", "", times, ""]
    checks = check_results(ablation, results, budget=sweep.get("budget"))
    if checks:
        md += ["## The paper's orderings", ""]
        md += [f"- {t}: **{v}**" for t, v in checks] + [""]
    if ablation.notes:
        md += ["## Notes", "", ablation.notes, ""]
    plots = [p for p in (bars, curve) if p is not None]
    if plots:
        md += ["## Plots", ""] + [f"![{p.stem}]({p.name})" for p in plots] + [""]
    if rebuild is None:
        rebuild = f"Rebuild this report with `python -m ablations.run {ablation.name} --report-only --out {out}`."
    md += [
        "Files: `results.csv` (one row per cell and seed), `summary.csv` (one row per cell), "
        f"`cells/<cell>/seed<k>/` (config.json, train/, eval.json, done). {rebuild}",
        "",
    ]
    io.write_text(dest / "report.md", "\n".join(md))
    return {"report": str(dest / "report.md"), "results": results, "checks": checks, "plots": [str(p) for p in plots]}
