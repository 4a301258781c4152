"""The sweep: cells run (train -> evaluate) in their folders, a plan with a cost estimate, executors.

A cell (one grid point and one seed) runs: dataset (generated once, cached and shared, see
:mod:`sphinx_lab.ablation.datasets`) -> train -> evaluate, through the policy's entry in
:mod:`sphinx_lab.registry`. Its folder ``<out>/cells/<cell>/seed<k>/`` holds ``config.json``
(written first), the training run (``train/``, with its log), ``eval.json`` and finally the
``done`` marker, written last and atomically. A re-run skips every cell with a ``done`` marker,
so a killed sweep resumes and loses nothing; an unfinished cell resumes from its training
checkpoint. The cells are scheduled by an executor (:mod:`sphinx_lab.ablation.executors`): a local
process pool of ``workers`` processes (the default) or Ray core tasks; it only schedules.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Collection, Dict, List, Optional, Sequence, Tuple

from sphinx_lab import io
from sphinx_lab.ablation.cell import CellConfig
from sphinx_lab.ablation.costs import fmt_s, measured_costs, planned_steps
from sphinx_lab.ablation.datasets import dataset_done_path, dataset_job, dataset_path, generate_dataset, task_fingerprint
from sphinx_lab.ablation.executors import Executor, Job, PoolExecutor
from sphinx_lab.ablation.grid import Ablation, AblationError, Budget, Cell, expand

# ------------------------------------------------------------------------------------------------
# One cell: train -> evaluate
# ------------------------------------------------------------------------------------------------


def models_root(out) -> Path:
    """The folder of a sweep's shared-model records, ``<out>/models``."""
    return Path(out) / "models"


def models_dir(cell_dir) -> Path:
    """:func:`models_root` of the sweep that owns the cell folder ``<out>/cells/<cell>/seed<k>``."""
    return models_root(Path(cell_dir).parents[2])


def run_cell(cfg: CellConfig, cell_dir: str, dataset: str) -> Dict[str, Any]:
    """Real cell: the registered policy's train entry, then its evaluation. Returns ``eval.json``'s
    content: at least ``success_rate``, ``episodes``, ``successes`` and ``timing``.

    Cells whose trained model would be the same (:meth:`CellConfig.model_key`: they differ only in
    their evaluation) train it once: the first one trains into its own ``train/`` folder and
    records it in ``<out>/models/<key>.json``; the others wait for it on that record's lock and
    evaluate the recorded checkpoint (their ``train_s`` is 0 and ``train_shared_from`` names it).
    Such a cell copies the episodes that the training cell's own evaluation already ran under the
    same eval key (``EvalConfig.reuse_from``; e.g. ``speed``'s DP cell repeats ``ood``'s
    in-distribution DP cell, whose model ``--models-from`` adopted), instead of running them again."""
    import torch

    from sphinx_lab import registry

    entry = registry.get_policy(cfg.policy)
    cell_dir = Path(cell_dir).resolve()  # records name absolute folders: any working directory reads them
    t0 = time.time()
    rec_path = models_dir(cell_dir) / f"{cfg.model_key()}.json"
    rec_path.parent.mkdir(parents=True, exist_ok=True)
    shared_from, train_s, reuse = None, None, ()
    with io.file_lock(rec_path.with_suffix(".lock"), f"shared model {rec_path.stem}", blocking=True):
        rec = _anchored_record(io.read_json(rec_path), cell_dir.parents[2]) if rec_path.exists() else None
        if rec is not None and Path(rec["train_dir"]).exists():
            tres = dict(rec["train_result"])
            if rec.get("cell") == str(cell_dir):  # this cell trained it in an earlier, interrupted attempt
                train_s = float(rec.get("train_s", 0.0))
            else:
                shared_from = rec["train_dir"]
                reuse = (str(Path(rec["cell"]) / "eval"),) if rec.get("cell") else ()  # the trainer's own evaluation
        else:
            # progress off (the sweep shows one bar); threads: this worker's share of the cores
            tcfg = dataclasses.replace(
                entry.from_cell(cfg),
                dataset=str(dataset),
                out=str(cell_dir / "train"),
                progress=False,
                threads=torch.get_num_threads(),
            )
            tres = entry.train(tcfg) or {}
            tres = {k: v for k, v in tres.items() if _small(v)}
            train_s = time.time() - t0
            rec = {"train_dir": str(cell_dir / "train"), "train_result": tres, "cell": str(cell_dir), "train_s": train_s}
            io.write_json(rec_path, rec)
    t1 = time.time()
    ecfg = dataclasses.replace(
        cfg.eval,
        ckpt=str(tres.get("ckpt") or shared_from or cell_dir / "train"),
        out=str(cell_dir / "eval"),
        progress=False,
        reuse_from=tuple(cfg.eval.reuse_from) + reuse,
    )
    eres = entry.evaluate(ecfg) or {}
    t2 = time.time()
    out = normalise_eval(eres, train_result=tres, train_s=0.0 if shared_from else train_s, eval_s=t2 - t1)
    if shared_from:
        out["train_shared_from"] = shared_from
    return out


def _anchored_record(rec: Dict[str, Any], sweep_root: Path) -> Dict[str, Any]:
    """A shared-model record with its folders made absolute. Records written with a relative
    ``--out`` name folders relative to the working directory of that run; such a folder is found
    again under the sweep that owns it (``adopted_from``, else ``sweep_root``) by its
    ``cells/<cell>/seed<k>/...`` tail, so that a sweep started from another directory shares the
    model instead of training it again."""
    base = Path(rec.get("adopted_from") or sweep_root)

    def anchor(path: str) -> str:
        p = Path(path)
        if p.is_absolute():
            return path
        if "cells" in p.parts:
            tail = Path(*p.parts[len(p.parts) - 1 - p.parts[::-1].index("cells") :])
            if (base / tail).exists():
                return str((base / tail).resolve())
        return str(p.resolve())

    out = {k: anchor(rec[k]) if isinstance(rec.get(k), str) and k in ("train_dir", "cell") else v for k, v in rec.items()}
    if isinstance(out.get("train_result", {}).get("ckpt"), str):
        out["train_result"] = {**out["train_result"], "ckpt": anchor(out["train_result"]["ckpt"])}
    return out


def adopt_models(src_out, dst_out) -> List[str]:
    """Record the models trained by the finished cells of another sweep (folder ``src_out``) in
    ``dst_out``'s shared-model records, so that a cell of this sweep whose :meth:`CellConfig.model_key`
    matches evaluates that model instead of training it again (e.g. ``ood`` evaluating the models
    ``hybrid`` trained). Records already there win. Returns the adopted keys."""
    src, dst = Path(src_out).resolve(), models_root(dst_out)
    if not (src / "cells").is_dir():
        raise AblationError(f"--models-from {src} holds no ablation cells; pass the --out folder of a finished sweep")
    dst.mkdir(parents=True, exist_ok=True)
    adopted = []
    for d in sorted(src.glob("cells/*/seed*")):
        if not (d / "done").exists() or not (d / "train").is_dir():
            continue
        conf = io.read_json(d / "config.json")
        cfg = CellConfig.from_dict(conf["cell"])
        rec = dst / f"{cfg.model_key()}.json"
        if rec.exists() or not _same_task(conf.get("dataset", ""), cfg.task):
            continue
        tres = io.read_json(d / "eval.json").get("train_result", {})
        got = _anchored_record({"train_dir": str(d / "train"), "train_result": tres, "cell": str(d)}, src)
        ckpt = got["train_result"].get("ckpt")
        if ckpt and not Path(ckpt).exists():  # a checkpoint that is gone
            continue
        io.write_json(rec, {**got, "adopted_from": str(src)})
        adopted.append(cfg.model_key())
    return adopted


def _same_task(dataset: str, task: str) -> bool:
    """Whether the dataset a model was trained on was recorded from today's version of ``task``
    (its file's ``task_spec_hash`` equals the task's :meth:`~sphinx_lab.spec.TaskSpec.spec_hash`)."""
    from sphinx_lab import tasks
    from sphinx_lab.data.reader import HybridDataset

    if not dataset or not Path(dataset).exists():
        return False
    try:
        return HybridDataset(dataset).attrs.get("task_spec_hash") == tasks.get(task).spec_hash()
    except Exception:  # noqa: BLE001 - an unreadable file adopts nothing
        return False


def spread_shared(cells: Sequence[Cell]) -> List[Cell]:
    """``cells`` reordered so that the first cell of every shared model comes first (stable
    otherwise): with several workers the trainings run side by side and the cells that only
    evaluate a shared model follow, instead of waiting on a worker that trains it."""
    rank: Dict[str, int] = {}
    order = []
    for i, c in enumerate(cells):
        k = c.cfg.model_key() if c.cfg.runnable else f"_{i}"
        order.append((rank.get(k, 0), i, c))
        rank[k] = rank.get(k, 0) + 1
    return [c for _, _, c in sorted(order, key=lambda t: (t[0], t[1]))]


def shared_after(cells: Sequence[Cell], out) -> Dict[str, str]:
    """For each cell (in ``cells``' order) that will evaluate a model an earlier cell of ``cells``
    trains, that cell's key: the executors start it once the training cell has ended
    (:attr:`~sphinx_lab.ablation.executors.Job.after`). A model already recorded in
    ``<out>/models`` (an earlier run, ``--models-from``) makes no one wait."""
    first: Dict[str, str] = {}
    after: Dict[str, str] = {}
    for c in cells:
        if not c.cfg.runnable:
            continue
        k = c.cfg.model_key()
        if (models_root(out) / f"{k}.json").exists():
            continue
        if k in first:
            after[c.key] = first[k]
        else:
            first[k] = c.key
    return after


def normalise_eval(
    eres: Dict[str, Any], train_result: Optional[Dict[str, Any]] = None, train_s: float = 0.0, eval_s: float = 0.0
) -> Dict[str, Any]:
    """Bring an evaluation result into the ``eval.json`` shape used by the report."""
    out = dict(eres)
    eps = eres.get("episodes")
    if isinstance(eps, list):  # per-episode records
        n = len(eps)
        k = int(sum(bool(e.get("success")) for e in eps))
    else:
        n = int(eps if eps is not None else eres.get("num_episodes", 0))
        k = int(eres.get("successes", round(float(eres.get("success_rate", 0.0)) * n)))
    out["num_episodes"] = n
    out["successes"] = k
    out["success_rate"] = float(eres.get("success_rate", k / n if n else float("nan")))
    out["timing"] = {"train_s": float(train_s), "eval_s": float(eval_s)}
    if train_result is not None:
        out["train_result"] = {k2: v for k2, v in train_result.items() if _small(v)}
    return out


def _small(v) -> bool:
    try:
        return len(io.dumps(v, indent=0)) < 20000
    except Exception:
        return False


def cell_job(cfg_dict: Dict[str, Any], cell_dir: str, dataset: str, cell_fn: Callable) -> Dict[str, Any]:
    """Run one cell in its folder: config.json, cell_fn, eval.json, timing, then ``done`` (last).

    Holds an exclusive lock on the cell folder while running."""
    cfg = CellConfig.from_dict(cfg_dict)
    d = Path(cell_dir)
    d.mkdir(parents=True, exist_ok=True)
    with io.file_lock(d / ".lock", f"cell {d}"):
        if (d / "done").exists():
            return io.read_json(d / "eval.json")
        attempts = io.read_json(d / "attempts.json")["attempts"] + 1 if (d / "attempts.json").exists() else 1
        io.write_json(d / "attempts.json", {"attempts": attempts})
        io.write_json(d / "config.json", {"cell": cfg.to_dict(), "dataset": dataset})
        t0 = time.time()
        res = cell_fn(cfg, str(d), dataset)
        res = dict(res)
        res.setdefault("timing", {})
        res["timing"]["cell_s"] = time.time() - t0
        res["timing"]["attempts"] = attempts
        io.write_json(d / "eval.json", res)
        io.write_json(d / "done", {"finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
        (d / "error.txt").unlink(missing_ok=True)  # an earlier attempt's failure is no longer the cell's state
        return res


# ------------------------------------------------------------------------------------------------
# Cost estimate and the grid printout
# ------------------------------------------------------------------------------------------------


@dataclass
class Plan:
    """What a run will do: every cell, its dataset, and which parts are already done."""

    ablation: Ablation
    budget: Budget
    cells: List[Cell]
    out: Path
    datasets: Dict[str, Dict[str, Any]]  # dataset path -> request
    cell_dataset: Dict[str, str]  # cell key -> dataset path

    def done(self, cell: Cell) -> bool:
        return (cell.dir(self.out) / "done").exists()

    def pending(self) -> List[Cell]:
        """The runnable cell-seeds not finished yet."""
        return [c for c in self.cells if c.cfg.runnable and not self.done(c)]

    def dataset_done(self, path: str) -> bool:
        return dataset_done_path(path).exists()


def estimate(
    plan: Plan,
    workers: int,
    counts: Optional[Dict[Tuple[str, str], int]] = None,
    skip: Collection[str] = (),
    threads: Optional[int] = None,
    cores: Optional[int] = None,
) -> Dict[str, Any]:
    """Estimated seconds of the pending work: generation, training, evaluation, and wall time
    (``counts``: the datasets' sample counts already read, see :func:`planned_steps`; ``skip``: keys
    of pending cells that will not run, e.g. those whose dataset failed; ``threads``: each cell's
    torch threads, so that trainings measured at that count are preferred; ``cores``: the cores the
    cells share, None where a scheduler paces them). ``other_threads``: the thread counts measured,
    where a training had to be costed from other counts than ``threads``. ``contended``: the busy
    cells' threads, where they exceed ``cores``; the estimate does not model that slow-down."""
    c = measured_costs(plan.out, plan.budget)
    pending = [cl for cl in plan.pending() if cl.key not in skip]
    needed = {plan.cell_dataset[cl.key] for cl in pending}  # every runnable cell has one
    to_make = [p for p in plan.datasets if p in needed and not plan.dataset_done(p)]
    gen = sum(plan.datasets[p]["demos"] * plan.budget.est_gen_s_per_demo for p in to_make)
    recorded = models_root(plan.out)
    trained = {p.stem for p in recorded.glob("*.json")} if recorded.exists() else set()
    models = {cl.cfg.model_key(): cl for cl in pending if cl.cfg.model_key() not in trained}
    lengths = {
        k: planned_steps(cl.cfg, plan.cell_dataset.get(cl.key, ""), counts) if c.step or plan.budget.est_step_s else None
        for k, cl in models.items()
    }
    each = [c.train_s(cl.cfg, lengths[k], threads) for k, cl in models.items()]
    train = sum(each)
    ev = sum(cl.cfg.eval.episodes * c.eval_s_per_episode(cl.cfg) for cl in pending)
    ndata = max(1, len(to_make))
    # the work shared by the workers, but never less than the longest single training
    busy = min(workers, len(pending))  # the cells that run at once
    wall = gen / min(workers, ndata) + max((train + ev) / max(1, busy), max(each, default=0.0))
    other = sorted(c.threads_seen) if c.across_threads else []
    contended = busy * threads if cores and threads and busy > 1 and busy * threads > cores else None
    return {
        "gen_s": gen,
        "train_s": train,
        "eval_s": ev,
        "cpu_s": gen + train + ev,
        "wall_s": wall,
        "measured": c.measured,
        "threads": threads,
        "other_threads": other,
        "contended": contended,
        "cores": cores,
    }


def describe_plan(plan: Plan, workers: int, threads: Optional[int] = None, cores: Optional[int] = None) -> str:
    """The grid as text (cells x seeds with status) and the estimated cost (``threads``: each
    cell's torch threads, ``cores``: the cores they share, see :func:`estimate`)."""
    counts: Dict[Tuple[str, str], int] = {}  # each dataset's samples, read once for the table and the estimate
    ab, b = plan.ablation, plan.budget
    lines = [
        f"ablation '{ab.name}' — budget '{b.name}' (preset {b.preset}, "
        f"{len({c.seed for c in plan.cells})} seed(s), {b.eval_episodes} eval episodes per seed) -> {plan.out}"
    ]
    lines.append("axes: " + " x ".join(f"{a.name}{{{', '.join(m.name for m in a.modifiers)}}}" for a in ab.axes))
    lines.append("datasets:")
    for p, r in plan.datasets.items():
        lines.append(
            f"  {'cached ' if plan.dataset_done(p) else 'to make'}  {p}  ({r['task']}, {r['demos']} demos, {r['backend']})"
        )
    lines.append(f"{'cell':40s} {'task':8s} {'demos':>5s} {'method':14s} {'alpha':>5s} {'steps':>6s}  seeds")
    by_name: Dict[str, List[Cell]] = {}
    for c in plan.cells:
        by_name.setdefault(c.name, []).append(c)
    for name, cs in by_name.items():
        cfg = cs[0].cfg
        if not cfg.runnable:
            st = f"not run ({cfg.not_run_reason or 'not runnable'})"
        else:
            st = " ".join(f"{c.seed}:{'done' if plan.done(c) else 'todo'}" for c in cs)
        steps = planned_steps(cfg, plan.cell_dataset.get(cs[0].key, ""), counts)  # '?': known once its dataset is made
        lines.append(f"{name:40s} {cfg.task:8s} {cfg.demos:5d} {cfg.method:14s} {cfg.alpha:5.2f} {steps or '?':>6}  {st}")
    runnable = [c for c in plan.cells if c.cfg.runnable]
    todo = plan.pending()
    lines.append(
        f"{len(runnable)} runnable cells x seeds, {len(runnable) - len(todo)} done, {len(todo)} to run; "
        + cost_line(estimate(plan, workers, counts, threads=threads, cores=cores), workers)
    )
    return "\n".join(lines)


def cost_line(e: Dict[str, float], workers: int) -> str:
    """An :func:`estimate` as one line: where its costs come from, each part, the work and the wall
    time, and whether its trainings were measured at another thread count than this run's."""
    other = e.get("other_threads")
    caveat = (
        f"; trainings measured at {'/'.join(map(str, other))} torch thread(s) only, this run gives each cell "
        f"{e['threads']}, so expect another speed (docs/scale.md)"
        if other
        else ""
    )
    if e.get("contended"):
        caveat += (
            f"; {e['contended']} torch threads on {e['cores']} cores: the cells will contend and run "
            f"slower than this, give --threads so that workers x threads <= cores (docs/scale.md)"
        )
    return (
        f"estimated cost ({'from this folder’s measurements' if e['measured'] else 'budget cost model'}): "
        f"generation {fmt_s(e['gen_s'])}, training {fmt_s(e['train_s'])}, evaluation {fmt_s(e['eval_s'])}"
        f" = {fmt_s(e['cpu_s'])} of work, ~{fmt_s(e['wall_s'])} wall with {workers} worker(s){caveat}"
    )


def make_plan(
    ablation: Ablation,
    budget: Budget,
    out,
    datasets_dir,
    seeds: Optional[int] = None,
    tasks: Optional[Sequence[str]] = None,
    base: Optional[Dict[str, Any]] = None,
    fingerprint: Callable[[str], str] = task_fingerprint,
) -> Plan:
    cells = expand(ablation, budget, seeds=seeds, tasks=tasks, base=base)
    datasets: Dict[str, Dict[str, Any]] = {}
    cell_dataset: Dict[str, str] = {}
    prints: Dict[str, str] = {}
    for c in cells:
        if not c.cfg.runnable:
            continue
        t = c.cfg.task
        if t not in prints:
            prints[t] = fingerprint(t)
        req = c.cfg.dataset_request()
        p = str(dataset_path(datasets_dir, req, prints[t]))
        datasets[p] = req
        cell_dataset[c.key] = p
    return Plan(ablation, budget, cells, Path(out), datasets, cell_dataset)


# ------------------------------------------------------------------------------------------------
# The sweep
# ------------------------------------------------------------------------------------------------


def read_sweep(out) -> Dict[str, Any]:
    """``out``'s ``sweep.json`` (its budget, invocations and restores), or a record of none."""
    p = Path(out) / "sweep.json"
    return io.read_json(p) if p.exists() else {"sessions": []}


def measured_machines(sweep: Dict[str, Any]) -> Tuple[List[Dict[str, Any]], int]:
    """The machines that measured a sweep folder's cells, from its ``sweep.json`` content: the
    distinct machines of its invocations and of the kept results restored into it, and how many
    restores name none (their cells' machine is unknown)."""
    named = [s.get("machine") for s in sweep.get("sessions", [])] + [r.get("machine") for r in sweep.get("restored", [])]
    seen = {json.dumps(m, sort_keys=True) for m in named if m}
    unnamed = sum(1 for r in sweep.get("restored", []) if not r.get("machine"))
    return [json.loads(m) for m in sorted(seen)], unnamed


def machine_info() -> Dict[str, Any]:
    """The machine a sweep ran on (for the report's protocol paragraph)."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    info = {
        "host": platform.node(),
        "os": platform.platform(),
        "python": platform.python_version(),
        "cpu": cpu,
        "cores": os.cpu_count(),
    }
    try:
        import torch

        info["torch"] = torch.__version__
        info["gpu"] = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none"
    except Exception:
        info["gpu"] = "unknown"
    return info


def run_sweep(
    plan: Plan,
    workers: int = 1,
    cell_fn: Callable = run_cell,
    dataset_fn: Callable = generate_dataset,
    progress: bool = True,
    log: Callable[[str], None] = print,
    executor: Optional[Executor] = None,
) -> Dict[str, Any]:
    """Run every pending cell of ``plan``: first the missing datasets (each once, in this process,
    the generator using ``workers`` processes), then the cells through ``executor`` (default
    :class:`~sphinx_lab.ablation.executors.PoolExecutor`: a pool of ``workers`` processes, 1 = in
    this process; or a :class:`~sphinx_lab.ablation.executors.RayExecutor`). Finished cells are skipped.

    ``cell_fn(cfg, cell_dir, dataset) -> dict`` and ``dataset_fn(request, path, workers) -> dict``
    default to the real generate/train/evaluate pieces; tests may pass small real functions
    (they must be importable top-level functions when the cells run in other processes).
    Returns a summary: cells run, failed, skipped, wall time."""
    from tqdm import tqdm

    executor = executor if executor is not None else PoolExecutor(workers)
    out = plan.out
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.time()
    failed: Dict[str, str] = {}
    ran: List[str] = []
    with io.file_lock(out / ".sweep.lock", f"output folder {out}"):
        todo = plan.pending()
        ex = executor.describe()
        session = _record_session(plan, workers, t_start, ran, failed, status="running", executor=ex)  # a killed run still counts
        # 1. datasets, each once, in this process; the generator parallelises over episodes itself
        bad_data: Dict[str, str] = {}
        made: List[str] = []
        for p in sorted({plan.cell_dataset[c.key] for c in todo}):
            if plan.dataset_done(p):
                continue
            log(f"[ablation] generating dataset {p} ({plan.datasets[p]['demos']} demos, {workers} worker(s))")
            try:
                m = dataset_job(plan.datasets[p], p, dataset_fn, workers)
                log(f"[ablation] dataset ready in {m['gen_s']:.0f} s: {p}")
                made.append(p)
            except Exception as e:  # noqa: BLE001 - its cells fail, the others go on
                bad_data[p] = f"dataset {p} failed: {type(e).__name__}: {e}"
                log(f"[ablation] {bad_data[p]}\n{traceback.format_exc()}")
        for c in todo:
            if plan.cell_dataset[c.key] in bad_data:
                failed[c.key] = bad_data[plan.cell_dataset[c.key]]
        if made:  # an epochs-defined cell's length was unknown until its dataset existed: cost it again
            left = f", {len(failed)} cell-seed(s) left out as their dataset failed" if failed else ""
            log(
                f"[ablation] {len(made)} dataset(s) made, so the cells' lengths are known{left}; "
                + cost_line(
                    estimate(plan, workers, skip=failed, threads=executor.threads(len(todo)), cores=executor.cores()), workers
                )
            )
        # 2. cells, through the executor (it only schedules: cell_job writes the folder and its marker)
        jobs = spread_shared([c for c in todo if c.key not in failed])
        after = shared_after(jobs, out)  # a cell evaluating a model that another cell trains starts after it
        bar = tqdm(total=len(jobs), desc=f"{plan.ablation.name} cells", unit="cell", disable=not progress)

        def finished(cell: Cell, result=None, error: Optional[BaseException] = None, tb: str = ""):
            bar.update(1)
            if error is not None:
                failed[cell.key] = f"{type(error).__name__}: {error}"
                io.write_text(cell.dir(out) / "error.txt", tb or str(error))
                log(f"[ablation] cell {cell.key} FAILED: {type(error).__name__}: {error}")
            else:
                ran.append(cell.key)
                _record_session(plan, workers, t_start, ran, failed, status="running", index=session, executor=ex)
                bar.set_postfix_str(f"{cell.key}: {100 * float(result.get('success_rate', float('nan'))):.0f}%")
                if not progress:  # a log file (nohup) gets one line per cell instead of the bar
                    log(f"[ablation] {len(ran) + len(failed)}/{len(jobs)} cells: {cell_line(cell.key, result, t_start)}")

        try:
            executor.run(
                [
                    Job(c, cell_job, (c.cfg.to_dict(), str(c.dir(out)), plan.cell_dataset[c.key], cell_fn), after.get(c.key))
                    for c in jobs
                ],
                finished,
            )
        finally:
            bar.close()
        wall = time.time() - t_start
        _record_session(plan, workers, t_start, ran, failed, status="finished", index=session, executor=ex)
    return {"ran": ran, "failed": failed, "skipped": len(plan.cells) - len(todo), "wall_s": wall}


def cell_line(key: str, result: Dict[str, Any], t_start: float) -> str:
    """One finished cell for a log: its successes, training and evaluation time, and the wall time
    since the invocation started."""
    t = result.get("timing", {})
    return (
        f"{key} {result.get('successes', '?')}/{result.get('num_episodes', '?')} "
        f"(train {fmt_s(t.get('train_s', 0.0))}, eval {fmt_s(t.get('eval_s', 0.0))}); {fmt_s(time.time() - t_start)} wall so far"
    )


def _record_session(
    plan: Plan,
    workers: int,
    t_start: float,
    ran: List[str],
    failed: Dict[str, str],
    status: str,
    executor: Dict[str, Any],
    index: Optional[int] = None,
) -> int:
    """Record this invocation in ``<out>/sweep.json`` (budget, workers, executor, wall time so far, machine):
    appended when it starts (``index`` None), then updated in place after each cell and at the end,
    so an invocation that was killed still counts, with the wall time up to its last finished cell.
    Returns the session's index."""
    p = plan.out / "sweep.json"
    data = {"ablation": plan.ablation.name, **read_sweep(plan.out)}
    rec = {
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(t_start)),
        "wall_s": time.time() - t_start,
        "status": status,
        "budget": plan.budget.name,
        "workers": workers,
        "executor": executor,  # the executor's own describe()
        "ran": list(ran),
        "failed": dict(failed),
        "machine": machine_info(),
        "argv": sys.argv,
    }
    if index is None:
        data["sessions"].append(rec)
        index = len(data["sessions"]) - 1
    else:
        data["sessions"][index] = rec
    data["budget"] = dataclasses.asdict(plan.budget)
    data["datasets"] = {p2: r for p2, r in plan.datasets.items()}
    io.write_json(p, data)
    return index
