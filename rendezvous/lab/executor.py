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
============  ====================================================================

Workers never outlive the parent: each ignores SIGINT (the parent decides what
an interrupt means), asks the kernel to kill it when the parent dies
(``prctl(PR_SET_PDEATHSIG, SIGKILL)`` on Linux) and runs a watchdog thread that
ends it within :data:`WATCHDOG_PERIOD_S` once its parent is gone (any system);
when the parent's loop ends with an exception (Ctrl-C, SIGTERM, an error) the
workers are terminated at once instead of finishing their jobs.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Protocol

from ..errors import ScenarioError, UnknownNameError

__all__ = ["Executor", "InlineExecutor", "ProcessExecutor", "ENGINES", "make_executor",
           "worker_init", "WATCHDOG_PERIOD_S"]

WATCHDOG_PERIOD_S = 0.5
"""How often a worker checks that its parent still lives, s."""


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


def _die_with_parent() -> None:
    """Linux: the kernel sends SIGKILL to this process when its parent exits."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):  # pragma: no cover - no prctl
        pass


def _watchdog(parent_pid: int) -> None:
    while True:
        if os.getppid() != parent_pid:  # re-parented: the parent is gone
            os._exit(1)
        time.sleep(WATCHDOG_PERIOD_S)


def worker_init(parent_pid: int) -> None:
    """Initializer of every worker process (module docstring): ignore SIGINT, die with
    the parent (PR_SET_PDEATHSIG where it exists, and a watchdog thread)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent()
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)
    threading.Thread(target=_watchdog, args=(parent_pid,), name="parent-watchdog",
                     daemon=True).start()


def _terminate_workers(pool) -> None:
    """Kill the pool's processes now (running jobs are abandoned)."""
    stop = getattr(pool, "terminate_workers", None)  # Python >= 3.14
    if stop is not None:
        stop()
        return
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        with contextlib.suppress(Exception):
            proc.terminate()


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

        with worker_env():
            pool = ProcessPoolExecutor(max_workers=self.workers,
                                       mp_context=mp.get_context("spawn"),
                                       initializer=worker_init, initargs=(os.getpid(),))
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
            _terminate_workers(pool)
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown(wait=True)


ENGINES = ("process",)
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
    return InlineExecutor() if n == 1 else ProcessExecutor(n)
