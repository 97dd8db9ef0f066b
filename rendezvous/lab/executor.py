"""Executors: how the lab runs many independent jobs (sweeps and comparisons).

An executor maps a picklable function over picklable tasks and yields each
result as its job finishes (completion order), so the caller can write a row
the moment it exists. Sweeps (:mod:`rendezvous.lab.sweep`) and comparisons
(:mod:`rendezvous.lab.compare`) run every job through one, so a new engine (a
cluster, a batch of worlds) plugs in once, here, for both.

============  ====================================================================
``inline``    in the calling process, one job after another (``--workers 1``).
``process``   a pool of worker processes (spawn start method: nothing of the
              parent's MuJoCo state is inherited; one BLAS thread per worker;
              ``MUJOCO_GL`` set before any worker imports mujoco). A short queue
              (twice the workers) keeps Ctrl-C quick: the jobs not started are
              cancelled, the finished results have already been yielded.
``batch``     the jobs as batches of worlds stepped in lockstep in this process, on
              ``workers`` threads (:mod:`rendezvous.lab.batch`): ``fn`` must have a
              ``batched`` form (``fn.batched(tasks, threads=...)`` yielding what
              ``fn`` returns per task); the same results.
============  ====================================================================
"""

from __future__ import annotations

import contextlib
import itertools
import os
from collections.abc import Callable, Iterable, Iterator
from typing import Protocol

from ..errors import ScenarioError, UnknownNameError

__all__ = ["Executor", "InlineExecutor", "ProcessExecutor", "BatchExecutor", "ENGINES",
           "make_executor"]


class Executor(Protocol):
    """Runs ``fn(task)`` for every task; yields the results as the jobs finish.

    Attributes:
      workers: how many jobs run at once.
    """

    workers: int

    def map_unordered(self, fn: Callable, tasks: Iterable) -> Iterator:
        """Yield ``fn(task)`` for each task, in completion order; an exception in a
        job (or KeyboardInterrupt) cancels the jobs not started and propagates."""


class InlineExecutor:
    """Every job in this process, in order."""

    workers = 1

    def map_unordered(self, fn: Callable, tasks: Iterable) -> Iterator:
        for task in tasks:
            yield fn(task)


@contextlib.contextmanager
def worker_env():
    """One BLAS thread per worker; MUJOCO_GL set before any worker imports mujoco."""
    keys = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
            "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    old = {k: os.environ.get(k) for k in keys}
    os.environ.update(keys)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class ProcessExecutor:
    """A pool of ``workers`` spawned processes (module docstring).

    Args:
      workers: worker processes, >= 1.
    """

    def __init__(self, workers: int):
        self.workers = _check_workers(workers)

    def map_unordered(self, fn: Callable, tasks: Iterable) -> Iterator:
        import multiprocessing as mp
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        with worker_env():  # held while workers start (the pool spawns them on demand)
            pool = ProcessPoolExecutor(max_workers=self.workers,
                                       mp_context=mp.get_context("spawn"))
            try:
                pending = set()
                it = iter(tasks)
                for task in itertools.islice(it, 2 * self.workers):
                    pending.add(pool.submit(fn, task))
                while pending:
                    finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in finished:
                        result = fut.result()
                        nxt = next(it, None)
                        if nxt is not None:
                            pending.add(pool.submit(fn, nxt))
                        yield result
            except BaseException:
                pool.shutdown(wait=False, cancel_futures=True)
                raise
            pool.shutdown(wait=True)


class BatchExecutor:
    """Jobs as batches of worlds on ``workers`` threads (module docstring).

    Args:
      workers: threads, >= 1.
    """

    def __init__(self, workers: int):
        self.workers = _check_workers(workers)

    def map_unordered(self, fn: Callable, tasks: Iterable) -> Iterator:
        batched = getattr(fn, "batched", None)
        if batched is None:
            raise ScenarioError("engine", f"{getattr(fn, '__name__', fn)!r} has no batched form; "
                                          "use the process engine")
        yield from batched(list(tasks), threads=self.workers)


ENGINES = ("process", "batch")
"""Engine names of ``--engine`` (the process pool runs inline with one worker)."""


def _check_workers(workers) -> int:
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ScenarioError("workers", f"must be an integer >= 1, got {workers!r}")
    return workers


def make_executor(engine: str = "process", *, workers: int | None = None,
                  jobs: int | None = None) -> Executor:
    """The executor ``engine`` with ``workers`` (default: the CPU count, at most ``jobs``).

    Raises:
      UnknownNameError: an unknown engine (the message lists them).
      ScenarioError: workers is not an integer >= 1.
    """
    if engine not in ENGINES:
        raise UnknownNameError("engine", engine, ENGINES)
    n = (os.cpu_count() or 1) if workers is None else _check_workers(workers)
    if jobs is not None:
        n = max(1, min(n, jobs))
    if engine == "batch":
        return BatchExecutor(n)
    return InlineExecutor() if n == 1 else ProcessExecutor(n)
