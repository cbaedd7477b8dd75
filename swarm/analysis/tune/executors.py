"""Where the batches of a sweep run: worker processes on this machine, or an existing
Dask cluster. Either way each worker runs whole :class:`~swarm.analysis.tune.trials.Job` s and
the results are put back in job order, so that the answer does not depend on how many
workers there are nor on which finished first (each trial's result does not depend on
its batch: the engine's batch invariant).
"""

from __future__ import annotations

import multiprocessing
import os
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, Literal, get_args

import numpy as np

from swarm.analysis.tune.trials import Job, run_job

Executor = Literal["local", "dask"]
EXECUTORS: tuple[Executor, ...] = get_args(Executor)
DASK_EXTRA = "pip install 'ladrc-swarm[dask]'"


class ExecutorError(RuntimeError):
    """The executor cannot run (Dask missing, no scheduler, ...); the message says why."""


def default_workers() -> int:
    """The cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # (not on Linux)
        return os.cpu_count() or 1


class Progress:
    """A tqdm bar when stderr is a terminal, else a plain line every ~10 % (on stderr,
    so that ``--json`` keeps stdout to its one object)."""

    def __init__(self, total: int, what: str, quiet: bool = False) -> None:
        self.total, self.what, self.done, self.quiet = total, what, 0, quiet
        self.t0 = time.perf_counter()
        self._bar: Any = None
        self._next = 0.0
        if not quiet and sys.stderr.isatty():
            import tqdm

            tqdm.tqdm.monitor_interval = 0  # no monitor thread (one thread fewer to wake)
            self._bar = tqdm.tqdm(total=total, desc=what, unit="batch", file=sys.stderr)

    def update(self) -> None:
        self.done += 1
        if self._bar is not None:
            self._bar.update(1)
        elif not self.quiet and (self.done / self.total >= self._next or
                                 self.done == self.total):
            self._next = self.done / self.total + 0.1
            print(f"{self.what}: {self.done}/{self.total} batches "
                  f"({100 * self.done / self.total:.0f} %), "
                  f"{time.perf_counter() - self.t0:.1f} s", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def run_jobs(jobs: Sequence[Job], workers: int = 1, executor: Executor = "local",
             scheduler: str | None = None, progress: Progress | None = None,
             ) -> list[np.ndarray]:
    """Every job's result, in job order.

    Args:
        jobs: the batches.
        workers: local worker processes (1: run here, in this process).
        executor: ``local`` or ``dask`` (then ``scheduler`` is the cluster's address).
        progress: told of every finished job.
    """
    tick: Callable[[], None] = progress.update if progress else (lambda: None)
    if executor == "dask":
        return _run_dask(jobs, scheduler, tick)
    if executor != "local":
        raise ExecutorError(f"--executor: expected one of {', '.join(EXECUTORS)}, "
                            f"got {executor!r}")
    if workers <= 1 or len(jobs) <= 1:
        out = []
        for j in jobs:
            out.append(run_job(j))
            tick()
        return out
    # Not fork: once the engine's parallel kernel has run, this process holds an OpenMP
    # thread pool, which a forked child cannot use (GNU OpenMP terminates it). A
    # forkserver (else spawn) starts the workers clean; they load the cached kernels.
    methods = multiprocessing.get_all_start_methods()
    ctx = multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")
    results: list[np.ndarray | None] = [None] * len(jobs)
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=ctx,
                             initializer=_one_thread) as pool:
        index = {pool.submit(run_job, j): k for k, j in enumerate(jobs)}
        _collect(index, results, tick)
    return [r for r in results if r is not None]


def _one_thread() -> None:
    """A worker process is one core: one numba thread (more would oversubscribe the
    cores)."""
    import numba

    numba.set_num_threads(1)


def _collect(index: dict[Any, int], results: list[np.ndarray | None],
             tick: Callable[[], None]) -> None:
    for fut in as_completed(index):
        results[index[fut]] = fut.result()
        tick()


def _run_dask(jobs: Sequence[Job], scheduler: str | None,
              tick: Callable[[], None]) -> list[np.ndarray]:
    try:
        from dask.distributed import Client
        from dask.distributed import as_completed as dask_completed
    except ImportError as exc:
        raise ExecutorError(f"--executor dask needs dask.distributed ({exc}): "
                            f"{DASK_EXTRA}") from None
    if not scheduler:
        raise ExecutorError("--executor dask needs --scheduler ADDRESS (e.g. "
                            "tcp://10.0.0.1:8786, what `dask scheduler` prints)")
    try:
        client = Client(scheduler, timeout=30)
    except OSError as exc:
        raise ExecutorError(f"--scheduler {scheduler}: cannot connect: {exc}") from None
    results: list[np.ndarray | None] = [None] * len(jobs)
    with client:
        futures = client.map(run_job, list(jobs), pure=False)
        index: dict[Any, int] = {f: k for k, f in enumerate(futures)}
        for fut in dask_completed(futures):
            results[index[fut]] = fut.result()
            tick()
    return [r for r in results if r is not None]
