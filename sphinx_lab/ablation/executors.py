"""Executors: how a sweep's cells are scheduled. They only schedule.

An executor takes the sweep's :class:`Job` s (one per pending cell: ``fn(*args)`` is
:func:`sphinx_lab.ablation.sweep.cell_job`, which writes the cell's folder, its ``done`` marker
last, under the cell's lock) and calls ``finished(cell, result, error, tb)`` in the driver process
as each one ends: the done markers, resume, locks, ``attempts.json``, ``sweep.json`` and the report
are the sweep's, identical whichever executor ran the cells.

* :class:`PoolExecutor` (``--executor pool``, the default): a local ``spawn`` process pool of
  ``workers`` processes (in this process when ``workers == 1`` or there is one cell); each worker
  dies with the driver (``PR_SET_PDEATHSIG``) and runs ``cores // workers`` torch threads.
* :class:`RayExecutor` (``--executor ray``): each cell is a Ray core task (``ray.remote``) asking
  for ``cpus_per_cell`` CPUs and ``gpus_per_cell`` GPUs (fractional GPUs share a card), on an
  existing cluster (``address``) or on a local instance it starts and shuts down (``num_cpus`` = the
  machine's cores, a 200 MB object store instead of Ray's multi-GB default). The task runs torch
  with ``floor(cpus_per_cell)`` threads. Ray is an optional extra: ``pip install -e .[ray]``.
  No Ray Tune: its trial folders would duplicate the cell folders.
"""

from __future__ import annotations

import math
import os
import sys
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List, Optional, Protocol, Sequence, Tuple

from sphinx_lab.errors import ConfigError

RAY_INSTALL = "pip install -e .[ray]"
"""The install command named by the error when Ray is missing."""

Finished = Callable[..., None]
"""``finished(cell, result=None, error=None, tb="")``: called in the driver as each cell ends."""


@dataclass
class Job:
    """One pending cell: ``fn(*args)`` runs it (in whatever process the executor picks)."""

    cell: Any  # sphinx_lab.ablation.grid.Cell
    fn: Callable[..., Dict[str, Any]]
    args: Tuple[Any, ...]
    after: Optional[str] = None
    """The key of another job of the same run that must end first (the cell that trains the shared
    model this one evaluates): the executors start this job only once that one has ended, so a
    worker never sits on a model lock while other cells could run."""


class ReadyQueue:
    """The jobs in their order, released as their :attr:`Job.after` ends (a job whose ``after`` is
    not in this run is ready at once)."""

    def __init__(self, jobs: Sequence[Job]):
        self.waiting = list(jobs)
        self.keys = {j.cell.key for j in jobs}
        self.ended: set = set()

    def take(self) -> List[Job]:
        """The waiting jobs that may start now, in order (removed from the queue)."""
        ready, waiting = [], []
        for j in self.waiting:
            (ready if j.after is None or j.after not in self.keys or j.after in self.ended else waiting).append(j)
        self.waiting = waiting
        return ready

    def end(self, key: str) -> None:
        """The job ``key`` ended (finished or failed)."""
        self.ended.add(key)


class Executor(Protocol):
    name: str

    def run(self, jobs: Sequence[Job], finished: Finished) -> None:
        """Run every job; report each one through ``finished``; a failed job must not stop the others."""

    def describe(self) -> Dict[str, Any]:
        """What ran the cells, for ``sweep.json``."""

    def threads(self, n_jobs: int) -> int:
        """torch threads in each cell's process when ``n_jobs`` cells are to run."""

    def cores(self) -> Optional[int]:
        """The CPU cores that this executor's cells share (None: a scheduler's resources pace them)."""


def _format_tb(e: BaseException) -> str:
    return "".join(traceback.format_exception(type(e), e, e.__traceback__))


def set_threads(threads: int) -> None:
    """torch's intra-op threads (and ``OMP_NUM_THREADS`` for libraries started after this)."""
    os.environ["OMP_NUM_THREADS"] = str(threads)
    try:
        import torch

        torch.set_num_threads(threads)
    except Exception:
        pass


def worker_init(threads: int) -> None:
    """Pool worker set-up: die with the parent (Linux), and share the cores fairly."""
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except Exception:
        pass
    set_threads(threads)


# ------------------------------------------------------------------------------------------------
# The local process pool
# ------------------------------------------------------------------------------------------------


@dataclass
class PoolExecutor:
    """Cells in a local ``spawn`` process pool of ``workers`` processes (1 = in this process)."""

    workers: int = 1
    threads_per_cell: Optional[int] = None
    """torch threads in each cell's process; None: the machine's cores divided among the busy workers."""
    name: str = field(default="pool", init=False)

    def threads(self, n_jobs: int) -> int:
        if self.threads_per_cell is not None:
            return self.threads_per_cell
        return max(1, (os.cpu_count() or 1) // max(1, min(self.workers, max(1, n_jobs))))

    def cores(self) -> Optional[int]:
        """This machine's cores: the pool's workers all run on them."""
        return os.cpu_count()

    def describe(self) -> Dict[str, Any]:
        return {"kind": "pool", "workers": self.workers, "threads_per_cell": self.threads_per_cell}

    def run(self, jobs: Sequence[Job], finished: Finished) -> None:
        threads = self.threads(len(jobs))
        if self.workers <= 1 or len(jobs) <= 1:
            set_threads(threads)
            for j in jobs:
                try:
                    res = j.fn(*j.args)
                except Exception as e:  # noqa: BLE001 - one bad cell must not stop the sweep
                    finished(j.cell, error=e, tb=traceback.format_exc())
                else:
                    finished(j.cell, res)
            return
        import multiprocessing as mp

        with ProcessPoolExecutor(
            max_workers=min(self.workers, len(jobs)),
            mp_context=mp.get_context("spawn"),
            initializer=worker_init,
            initargs=(threads,),
        ) as pool:
            queue = ReadyQueue(jobs)
            futures: Dict[Any, Any] = {}
            pending: set = set()
            while True:
                for j in queue.take():  # only ready jobs enter the pool's FIFO queue
                    fut = pool.submit(j.fn, *j.args)
                    futures[fut] = j.cell
                    pending.add(fut)
                if not pending:
                    break
                done_set, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done_set:
                    try:
                        res = fut.result()
                    except Exception as e:  # noqa: BLE001
                        finished(futures[fut], error=e, tb=_format_tb(e))
                    else:
                        finished(futures[fut], res)
                    queue.end(futures[fut].key)


# ------------------------------------------------------------------------------------------------
# Ray core tasks
# ------------------------------------------------------------------------------------------------


def require_ray():
    """Import Ray, or fail with the install command (a :class:`ConfigError`: one line, exit 2)."""
    try:
        import ray
    except ImportError:
        raise ConfigError(f"--executor ray needs Ray, which is not installed here: {RAY_INSTALL}") from None
    return ray


def ray_cell_task(payload: bytes, sys_path: List[str], threads: int) -> Dict[str, Any]:
    """The body of a cell's Ray task: the driver's import path (as a ``spawn`` pool passes it on),
    ``threads`` torch threads, then the pickled ``fn(*args)``."""
    for p in sys_path:  # after Ray's own entries, so the worker's set-up is not shadowed
        if p not in sys.path and os.path.isdir(p):
            sys.path.append(p)
    set_threads(threads)
    from ray import cloudpickle

    fn, args = cloudpickle.loads(payload)
    return fn(*args)


def _unwrap(ray, e: BaseException) -> Tuple[BaseException, str]:
    """A task's own exception (``RayTaskError.cause``) and the remote traceback."""
    if isinstance(e, ray.exceptions.RayTaskError):
        cause = getattr(e, "cause", None)
        return (cause if isinstance(cause, BaseException) else e), str(e)
    return e, _format_tb(e)


@dataclass
class RayExecutor:
    """Cells as Ray core tasks (``--executor ray``).

    ``address`` None starts a local instance (``num_cpus`` CPUs, default the machine's cores;
    ``num_gpus`` default Ray's detection; an ``object_store_mb`` object store) and shuts it down at
    the end; an address (``auto``, ``ray://host:10001``, ``host:6379``) joins an existing cluster,
    where the output and dataset folders must be on a file system every node sees at the same path.
    Each cell asks for ``cpus_per_cell`` CPUs and ``gpus_per_cell`` GPUs (a fraction below 1 shares
    a GPU; above 1 it must be whole). ``max_retries``: Ray's retries when a worker or node dies
    (0: the cell is reported failed, and the next invocation resumes it like any failed cell)."""

    address: Optional[str] = None
    cpus_per_cell: float = 1.0
    gpus_per_cell: float = 0.0
    num_cpus: Optional[int] = None
    num_gpus: Optional[int] = None
    object_store_mb: int = 200
    max_retries: int = 0
    log: Callable[[str], None] = print
    name: str = field(default="ray", init=False)

    def __post_init__(self) -> None:
        if not self.cpus_per_cell > 0:
            raise ConfigError(f"--cpus-per-cell must be > 0 (got {self.cpus_per_cell})")
        if self.gpus_per_cell < 0 or (self.gpus_per_cell > 1 and self.gpus_per_cell != int(self.gpus_per_cell)):
            raise ConfigError(f"--gpus-per-cell must be a fraction in [0, 1] or a whole number (got {self.gpus_per_cell})")
        if self.object_store_mb < 80:
            raise ConfigError(f"the Ray object store needs at least 80 MB (got {self.object_store_mb})")
        require_ray()

    def threads(self, n_jobs: int = 1) -> int:
        """torch threads in each cell's task: ``floor(cpus_per_cell)``, whatever the number of jobs."""
        return max(1, math.floor(self.cpus_per_cell))

    def cores(self) -> Optional[int]:
        """None: Ray starts a cell only where its ``cpus_per_cell`` are free, so cells never share cores."""
        return None

    def describe(self) -> Dict[str, Any]:
        return {
            "kind": "ray",
            "address": self.address or "local",
            "cpus_per_cell": self.cpus_per_cell,
            "gpus_per_cell": self.gpus_per_cell,
        }

    def _connect(self, ray) -> bool:
        """Join or start Ray; True when this call started (and so must shut down) the instance."""
        import logging

        if ray.is_initialized():
            return False
        if self.address:
            ray.init(address=self.address, logging_level=logging.WARNING)
            return False
        ncpu = self.num_cpus or os.cpu_count() or 1
        ray.init(
            address="local",
            num_cpus=ncpu,
            num_gpus=self.num_gpus,
            object_store_memory=self.object_store_mb * 1024 * 1024,
            include_dashboard=False,
            logging_level=logging.WARNING,
        )
        return True

    def _check_fits(self, ray, local: bool) -> None:
        res = ray.cluster_resources()
        cpus, gpus = float(res.get("CPU", 0)), float(res.get("GPU", 0))
        self.log(
            f"[ablation] Ray {'local instance' if local else 'cluster ' + str(self.address or 'connected')}: "
            f"{cpus:g} CPU(s), {gpus:g} GPU(s); each cell takes {self.cpus_per_cell:g} CPU(s), {self.gpus_per_cell:g} GPU(s)"
        )
        short = []
        if self.cpus_per_cell > cpus:
            short.append(f"{self.cpus_per_cell:g} CPU(s) per cell, {cpus:g} in the cluster")
        if self.gpus_per_cell > gpus:
            short.append(f"{self.gpus_per_cell:g} GPU(s) per cell, {gpus:g} in the cluster")
        if short and local:  # a local instance never grows: the tasks would wait forever
            raise ConfigError(
                f"the cells do not fit the local Ray instance ({'; '.join(short)}): "
                "lower --cpus-per-cell / --gpus-per-cell, or pass --ray-address of a cluster that has them"
            )
        if short:
            self.log(f"[ablation] warning: {'; '.join(short)}: the cells wait until the autoscaler adds nodes")

    def run(self, jobs: Sequence[Job], finished: Finished) -> None:
        if not jobs:
            return
        ray = require_ray()
        from ray import cloudpickle

        started = self._connect(ray)
        refs: Dict[Any, Any] = {}
        pending: List[Any] = []
        try:
            self._check_fits(ray, local=started)
            task = ray.remote(ray_cell_task)
            opts = dict(num_cpus=self.cpus_per_cell, num_gpus=self.gpus_per_cell, max_retries=self.max_retries)
            sys_path = [os.path.abspath(p) for p in sys.path if p]
            queue = ReadyQueue(jobs)
            while True:
                for j in queue.take():  # a cell waiting for a shared training is submitted once that has ended
                    payload = cloudpickle.dumps((j.fn, j.args))
                    ref = task.options(name=f"cell {j.cell.key}", **opts).remote(payload, sys_path, self.threads(len(jobs)))
                    refs[ref] = j.cell
                    pending.append(ref)
                if not pending:
                    break
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    try:
                        res = ray.get(ref)
                    except Exception as e:  # noqa: BLE001 - a failed cell (or a dead worker) must not stop the sweep
                        err, tb = _unwrap(ray, e)
                        finished(refs[ref], error=err, tb=tb)
                    else:
                        finished(refs[ref], res)
                    queue.end(refs[ref].key)
        except BaseException:
            for ref in pending:  # Ctrl-C / an error here: the cells still queued or running stop too
                try:
                    ray.cancel(ref, force=True)
                except Exception:
                    pass
            raise
        finally:
            if started:
                ray.shutdown()
