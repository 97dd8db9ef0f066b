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
``ray``       Ray tasks on a cluster, or on a local Ray started for the call
              (:mod:`rendezvous.lab.ray_engine`; the optional ``ray``
              extra): retries for lost workers and nodes, then
              ``on_lost``; Ctrl-C cancels the tasks.
============  ====================================================================

Every worker (and the inline executor, while it runs) keeps the MuJoCo models it
built (:func:`rendezvous.run.backends.use_model_cache`): a job that asks for a
model again (the same run with another policy) reuses it, bit for bit.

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
from ..limits import check_workers, warn_above_cpus

__all__ = ["Executor", "InlineExecutor", "ProcessExecutor", "BatchExecutor", "ENGINES",
           "make_executor", "worker_setup", "worker_init", "WATCHDOG_PERIOD_S"]

WATCHDOG_PERIOD_S = 0.5
"""How often a worker checks that its parent still lives, s."""


class Executor(Protocol):
    """Runs ``fn(task)`` for every task; yields the results as the jobs finish.

    Attributes:
      workers: how many jobs run at once (for a cluster: its CPUs, as last seen).
    """

    workers: int

    def map_unordered(self, fn: Callable, tasks: Iterable, *,
                      on_lost: Callable | None = None) -> Iterator:
        """Yield ``fn(task)`` for each task, in completion order; an exception in a
        job (or KeyboardInterrupt) cancels the jobs not started and propagates.

        ``on_lost(task, message) -> result`` stands in for a job that the engine
        lost (its worker or node died) after its retries; without it the loss is
        raised. Engines that cannot lose a single job (inline, the process pool,
        where a dead worker breaks the pool) never call it.
        """

    def check_shared_dir(self, path) -> None:
        """Make ``path`` (a directory jobs write into) and check that every worker
        can write it; raises :class:`~rendezvous.errors.ScenarioError` naming
        ``--keep-runs`` when one cannot."""


def worker_setup() -> None:
    """What every worker process does once: keep the MuJoCo models it builds."""
    from ..run.backends import use_model_cache

    use_model_cache()


def _local_dir(path) -> None:
    from pathlib import Path

    try:
        Path(path).mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ScenarioError("--keep-runs", f"cannot create {path}: {e}") from None


class InlineExecutor:
    """Every job in this process, in order."""

    workers = 1

    def map_unordered(self, fn: Callable, tasks: Iterable, *,
                      on_lost: Callable | None = None) -> Iterator:
        from ..run.backends import model_cache

        with model_cache():
            for task in tasks:
                yield fn(task)

    def check_shared_dir(self, path) -> None:
        _local_dir(path)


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
    worker_setup()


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

    def map_unordered(self, fn: Callable, tasks: Iterable, *,
                      on_lost: Callable | None = None) -> Iterator:
        import multiprocessing as mp
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        with worker_env():  # held while workers start (the pool spawns them on demand)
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

    def check_shared_dir(self, path) -> None:
        _local_dir(path)


class BatchExecutor:
    """Jobs as batches of worlds on ``workers`` threads (module docstring).

    Args:
      workers: threads, >= 1.
    """

    def __init__(self, workers: int):
        self.workers = _check_workers(workers)

    def map_unordered(self, fn: Callable, tasks: Iterable, *,
                      on_lost: Callable | None = None) -> Iterator:
        batched = getattr(fn, "batched", None)
        if batched is None:
            raise ScenarioError("engine", f"{getattr(fn, '__name__', fn)!r} has no batched form; "
                                          "use the process engine")
        yield from batched(list(tasks), threads=self.workers)

    def check_shared_dir(self, path) -> None:
        _local_dir(path)


ENGINES = ("process", "batch", "ray")
"""Engine names of ``--engine`` (the process pool runs inline with one worker)."""


def _check_workers(workers) -> int:
    return check_workers(workers, "workers")




def make_executor(engine: str = "process", *, workers: int | None = None,
                  jobs: int | None = None, address: str | None = None,
                  timeout_s: float | None = None) -> Executor:
    """The executor ``engine`` with ``workers`` (default: the CPU count, at most ``jobs``).

    ``engine="ray"`` connects now (:class:`rendezvous.lab.ray_engine.RayExecutor`):
    to ``address``; without one to the cluster named by ``RAY_ADDRESS`` or started
    with ``ray start``, else to a local Ray started with ``workers`` CPUs
    (``address="local"`` always starts one), within ``timeout_s`` (default
    :func:`rendezvous.lab.ray_engine.ray_timeout_s`). More workers than this machine's
    CPUs print a warning (they share the cores).

    Raises:
      UnknownNameError: an unknown engine (the message lists them).
      ScenarioError: workers is not an integer in [1, WORKERS_PER_CPU x the CPUs]
        (rendezvous.limits); an address for another engine than ray; ray not
        installed or not reachable.
    """
    if engine not in ENGINES:
        raise UnknownNameError("engine", engine, ENGINES)
    n = (os.cpu_count() or 1) if workers is None else _check_workers(workers)
    if jobs is not None:
        n = max(1, min(n, jobs))
    if engine == "ray":
        from .ray_engine import RayExecutor

        return RayExecutor(address=address, workers=n, timeout_s=timeout_s)
    if address is not None:
        raise ScenarioError("address", f"names a Ray cluster; it needs --engine ray "
                                       f"(got --engine {engine})")
    warn_above_cpus(n, "worker threads" if engine == "batch" else "worker processes")
    if engine == "batch":
        return BatchExecutor(n)
    return InlineExecutor() if n == 1 else ProcessExecutor(n)
