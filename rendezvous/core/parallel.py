"""Worlds over threads: the thread count, and chunks of a world axis run side by side.

The batched kernels (:mod:`rendezvous.core.batch_kernels`,
:mod:`rendezvous.core.batch_sensing`) take the worlds ``[lo, hi)`` they step and
release the GIL (``@njit(nogil=True)``). A :class:`WorldPool` splits B worlds into
C contiguous chunks, chunk c holding worlds ``[c B // C, (c + 1) B // C)``, and runs
a step's kernels on every chunk at once, one thread per chunk (the caller's thread
takes the first). Each world's result is computed by one thread, from that world's
own inputs, in a fixed order: the bits do not depend on C or on the thread count
(there is no reduction across worlds). A chunk is at least ``min_chunk`` worlds, so
a batch too small to pay for waking a thread runs on the caller's thread alone.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

from ..errors import ScenarioError

__all__ = ["MIN_CHUNK", "default_threads", "check_num_threads", "chunk_bounds", "WorldPool"]

MIN_CHUNK = 128
"""Fewest worlds of a chunk (one thread's share): below 2 x this, one thread steps all."""


def default_threads() -> int:
    """The CPUs this process may run on (its affinity mask; else the CPU count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def check_num_threads(value) -> int:
    """``value`` (an integer >= 1), or :func:`default_threads` for None.

    Raises:
      ScenarioError: not an integer >= 1 (the message names ``num_threads``).
    """
    if value is None:
        return default_threads()
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ScenarioError("num_threads", f"must be an integer >= 1, got {value!r}")
    return int(value)


def chunk_bounds(num_worlds: int, num_threads: int, min_chunk: int = MIN_CHUNK
                 ) -> list[tuple[int, int]]:
    """The chunks ``[(lo, hi), ...]`` of ``num_worlds`` worlds: min(threads, B // min_chunk)
    of them (at least one), contiguous, sizes differing by at most one."""
    c = max(1, min(int(num_threads), int(num_worlds) // max(1, int(min_chunk))))
    return [(num_worlds * k // c, num_worlds * (k + 1) // c) for k in range(c)]


class WorldPool:
    """Run ``fn(lo, hi, *args)`` over the chunks of B worlds, one thread per chunk.

    Args:
      num_worlds: B >= 1.
      num_threads: threads at most (None: :func:`default_threads`; >= 1).
      min_chunk: fewest worlds per chunk (:data:`MIN_CHUNK`).

    Attributes:
      num_threads: as given (checked). bounds: the chunks ``[(lo, hi), ...]``.
    """

    def __init__(self, num_worlds: int, num_threads=None, *, min_chunk: int = MIN_CHUNK):
        self.num_threads = check_num_threads(num_threads)
        self.bounds = chunk_bounds(num_worlds, self.num_threads, min_chunk)
        self._pool = (ThreadPoolExecutor(len(self.bounds) - 1, thread_name_prefix="worlds")
                      if len(self.bounds) > 1 else None)

    def run(self, fn, *args) -> None:
        """``fn(lo, hi, *args)`` for every chunk (the first on this thread); returns when
        all are done, raising the first chunk's exception if any."""
        if self._pool is None:
            lo, hi = self.bounds[0]
            fn(lo, hi, *args)
            return
        futs = [self._pool.submit(fn, lo, hi, *args) for lo, hi in self.bounds[1:]]
        try:
            fn(*self.bounds[0], *args)
        finally:
            for f in futs:
                f.result()

    def close(self) -> None:
        """Stop the threads (the pool runs on the caller's thread afterwards)."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
            self.bounds = [(self.bounds[0][0], self.bounds[-1][1])]
