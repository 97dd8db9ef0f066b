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
``ray``       Ray tasks on a cluster, or on a local Ray started for the call
              (:mod:`rendezvous.lab.ray_engine`; the optional extra
              ``rendezvous[ray]``): retries for lost workers and nodes, then
              ``on_lost``; Ctrl-C cancels the tasks.
============  ====================================================================

Every worker (and the inline executor, while it runs) keeps the MuJoCo models it
built (:func:`rendezvous.run.backends.use_model_cache`): a job that asks for a
model again (the same run with another policy) reuses it, bit for bit.
"""

from __future__ import annotations

import contextlib
import itertools
import os
from collections.abc import Callable, Iterable, Iterator
from typing import Protocol

from ..errors import ScenarioError, UnknownNameError

__all__ = ["Executor", "InlineExecutor", "ProcessExecutor", "ENGINES", "make_executor",
           "worker_setup"]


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

        pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=mp.get_context("spawn"),
                                   initializer=worker_setup)
        try:
            pending = set()
            it = iter(tasks)
            with worker_env():  # the pool spawns a worker per submit, up to `workers`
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

    def check_shared_dir(self, path) -> None:
        _local_dir(path)


ENGINES = ("process", "ray")
"""Engine names of ``--engine`` (the process pool runs inline with one worker)."""


def _check_workers(workers) -> int:
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ScenarioError("workers", f"must be an integer >= 1, got {workers!r}")
    return workers


def make_executor(engine: str = "process", *, workers: int | None = None,
                  jobs: int | None = None, address: str | None = None) -> Executor:
    """The executor ``engine`` with ``workers`` (default: the CPU count, at most ``jobs``).

    ``engine="ray"`` connects now (:class:`rendezvous.lab.ray_engine.RayExecutor`):
    to ``address``; without one to the cluster named by ``RAY_ADDRESS`` or started
    with ``ray start``, else to a local Ray started with ``workers`` CPUs
    (``address="local"`` always starts one).

    Raises:
      UnknownNameError: an unknown engine (the message lists them).
      ScenarioError: workers is not an integer >= 1; an address for another
        engine than ray; ray not installed or not reachable.
    """
    if engine not in ENGINES:
        raise UnknownNameError("engine", engine, ENGINES)
    n = (os.cpu_count() or 1) if workers is None else _check_workers(workers)
    if jobs is not None:
        n = max(1, min(n, jobs))
    if engine == "ray":
        from .ray_engine import RayExecutor

        return RayExecutor(address=address, workers=n)
    if address is not None:
        raise ScenarioError("address", f"names a Ray cluster; it needs --engine ray "
                                       f"(got --engine {engine})")
    return InlineExecutor() if n == 1 else ProcessExecutor(n)
