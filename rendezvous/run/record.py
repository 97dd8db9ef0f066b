"""The recorder of the closed loop: per-sample arrays in bounded memory.

:func:`rendezvous.run.loop.simulate` hands a :class:`Recorder` one sample per recorded
control step (a dict of arrays; a pairwise quantity as a
:class:`~rendezvous.sim.plants.base.PairValues`). The recorder stores:

- every fixed-shape signal as one (T, ...) array: in memory when the whole
  recording is estimated at most :data:`IN_MEMORY_MAX_BYTES`, else streamed to raw
  files in a spool directory, chunk by chunk (:data:`CHUNK_BYTES` of samples at a
  time), so the memory it holds stays flat in T; :meth:`Recorder.arrays` maps them
  back read-only (``numpy.memmap``) and the run directory's writer copies the files
  into ``trajectory.npz`` in pieces (:func:`rendezvous.run.rundir.atomic_savez`);
- a pairwise quantity of a team of N <= :data:`DENSE_PAIRS_MAX_N` robots as the
  (T, N, N) array it always was; above, sparse, in arrays whose size grows as the
  number of pairs, never as N^2 (dense[t, i, j] = value of each row of sample t)::

      KEY_pairs   (M, 2) int32    (i, j), sample after sample (a symmetric quantity
                                  has both (i, j) and (j, i))
      KEY_values  (M,)   float64  the value of each row (absent for a boolean
                                  relation: adjacency, every row is True)
      KEY_offsets (T+1,) int64    sample t holds rows KEY_offsets[t]:KEY_offsets[t+1]

  (:func:`rendezvous.run.rundir.RunData.pair_series` reads them back, and
  ``RunData.dense_pairs`` densifies them for a small team).

:func:`estimate_recording` says before a run how large its recording will be, and
:func:`check_recording` refuses a run whose recording would not fit (disk for the
spool and ``trajectory.npz``, memory for the metrics) with the estimate and the
``--log-every`` that would fit.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import weakref
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.graph import algebraic_connectivity
from ..errors import RendezvousError
from ..sim.plants.base import DENSE_PAIRS_MAX_N, PairValues

__all__ = ["Recorder", "RecordedArrays", "RecordingTooLarge", "RecordingEstimate",
           "estimate_recording", "check_recording", "samples_of", "IN_MEMORY_MAX_BYTES",
           "CHUNK_BYTES", "DENSE_PAIRS_MAX_N", "LAMBDA2_SAMPLES_LARGE_N", "PairValues"]

IN_MEMORY_MAX_BYTES = 256 * 2**20
"""A recording estimated larger than this is streamed to a spool directory."""

CHUNK_BYTES = 16 * 2**20
"""Samples are written to the spool about this many bytes at a time."""

LAMBDA2_SAMPLES_LARGE_N = 50
"""For N > DENSE_PAIRS_MAX_N, lambda2 is computed at about this many records per run."""

class RecordingTooLarge(RendezvousError):
    """A run whose recording would not fit on this machine (the message says how
    large it would be and which ``--log-every`` would fit)."""


def samples_of(steps: int, log_every: int) -> int:
    """Number of recorded samples of a run of ``steps`` control steps (every
    ``log_every``-th from step 0, and the last)."""
    return steps // log_every + 1 + (1 if steps % log_every else 0)


# ----------------------------------------------------------------------------- estimate


@dataclass(frozen=True)
class RecordingEstimate:
    """How large a run's recording will be.

    Attributes:
      samples: T, recorded samples.
      bytes_per_sample: of every recorded array together (sparse pairs estimated at
        N pairs per sample), bytes.
      total_bytes: samples * bytes_per_sample.
      metrics_bytes: what computing the metrics holds in memory at once (the (T, N, ...)
        arrays they read, with their temporaries), bytes.
      spooled: the recording is streamed to disk (total > IN_MEMORY_MAX_BYTES).
    """

    samples: int
    bytes_per_sample: int
    total_bytes: int
    metrics_bytes: int
    spooled: bool


def estimate_recording(*, n: int, samples: int, backend: str,
                       nq: int | None = None) -> RecordingEstimate:
    """The size of the recording of ``samples`` samples of N robots on ``backend``.

    Per sample (float64 = 8 bytes): pose 3 N, cmd / cmd_limited / cmd_applied 6 N, phi N,
    and on MuJoCo wheel_ref / wheel_speed / wheel_speed_estimate / torque / slip /
    torque_saturated 12 N, wall_force N, qpos nq (9 N: free joint and two wheels);
    pairwise: (N, N) contact forces and adjacency for N <= DENSE_PAIRS_MAX_N, else
    about N rows of each (16 and 8 bytes a row; the recorder measures its first
    sample: a dense neighbour graph has more).
    """
    floats = 10 * n + 4
    mujoco = backend == "mujoco"
    if mujoco:
        floats += 13 * n + (9 * n if nq is None else nq)
    if n <= DENSE_PAIRS_MAX_N:
        pair_bytes = n * n * ((8 if mujoco else 0) + 1)
    else:
        pair_bytes = n * ((16 if mujoco else 0) + 8) + 16  # KEY_pairs/_values + _offsets
    per = 8 * floats + pair_bytes
    total = per * samples
    # metrics read pose, cmd, cmd_applied (and slip, torque_saturated) whole, and
    # make a few temporaries of that size
    read = 8 * samples * n * (3 + 2 + 2 + (4 if mujoco else 0))
    return RecordingEstimate(samples=samples, bytes_per_sample=per, total_bytes=total,
                             metrics_bytes=3 * read, spooled=total > IN_MEMORY_MAX_BYTES)


def _available_memory() -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _gb(b: float) -> str:
    return f"{b / 1e9:.2f} GB" if b >= 1e8 else f"{b / 1e6:.1f} MB"


def check_recording(*, n: int, steps: int, log_every: int, backend: str,
                    spool_dir: Path | str | None = None, nq: int | None = None,
                    bytes_per_sample: int | None = None) -> RecordingEstimate:
    """The estimate of a run's recording; raises if it would not fit.

    A streamed recording needs twice its size on the spool directory's disk (the
    spool, then ``trajectory.npz`` beside it, compressed but not always by much); the
    memory must hold the metrics' working set (and an in-memory recording).
    ``bytes_per_sample`` replaces the estimate's (the recorder measures its first
    sample: a dense neighbour graph has more than N pairs).

    Raises:
      RecordingTooLarge: naming the estimate, what is free, and the smallest
        ``--log-every`` that fits.
    """
    def estimate(every: int) -> RecordingEstimate:
        e = estimate_recording(n=n, samples=samples_of(steps, every), backend=backend, nq=nq)
        if bytes_per_sample is None:
            return e
        total = int(bytes_per_sample) * e.samples
        return RecordingEstimate(samples=e.samples, bytes_per_sample=int(bytes_per_sample),
                                 total_bytes=total, metrics_bytes=e.metrics_bytes,
                                 spooled=total > IN_MEMORY_MAX_BYTES)

    est = estimate(log_every)
    free_mem = _available_memory()
    spool = Path(spool_dir) if spool_dir is not None else Path(tempfile.gettempdir())
    probe = spool
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    free_disk = shutil.disk_usage(probe).free

    def fits(e: RecordingEstimate) -> str | None:
        mem = e.metrics_bytes + (0 if e.spooled else e.total_bytes)
        if free_mem is not None and mem > free_mem:
            return (f"about {_gb(mem)} of memory (the metrics' working set"
                    f"{'' if e.spooled else ' and the recording'}) but {_gb(free_mem)} "
                    f"are available")
        if e.spooled and 2 * e.total_bytes > free_disk:
            return (f"about {_gb(2 * e.total_bytes)} of disk in {probe} (the spool and "
                    f"trajectory.npz) but {_gb(free_disk)} are free")
        return None

    why = fits(est)
    if why is None:
        return est
    hint = "no --log-every makes it fit (shorten duration_s)"
    for k in sorted({max(1, log_every * m) for m in (2, 4, 8, 16, 32, 64, 128, 256, 512)}
                    | {steps}):
        e = estimate(k)
        if fits(e) is None:
            hint = (f"--log-every {k} records every {k}-th control step: about "
                    f"{_gb(e.total_bytes)}")
            break
    raise RecordingTooLarge(
        f"log_every: the recording of {est.samples} samples x {_gb(est.bytes_per_sample)} "
        f"= {_gb(est.total_bytes)} of {n} robots would need {why}; {hint}")


# ----------------------------------------------------------------------------- recorder


class RecordedArrays(dict):
    """The recorded arrays by name (a dict); spooled ones are read-only ``numpy.memmap``
    views of files that are removed when this object is collected (or :meth:`close`).

    Attributes:
      spooled: {name: (path, dtype, shape)} of the arrays whose bytes are a raw file
        (the run directory's writer copies them into trajectory.npz in pieces).
    """

    def __init__(self, *args, spool_dir: Path | None = None, spooled=None, **kwargs):
        super().__init__(*args, **kwargs)
        self.spool_dir = spool_dir
        self.spooled: dict[str, tuple[Path, np.dtype, tuple[int, ...]]] = dict(spooled or {})
        self._finalizer = (weakref.finalize(self, shutil.rmtree, str(spool_dir), True)
                           if spool_dir is not None else None)

    def spooled_file(self, key: str):
        """(path, dtype, shape) when ``self[key]`` is still the spooled array, else None."""
        entry = self.spooled.get(key)
        if entry is None:
            return None
        value = super().get(key)
        if not isinstance(value, np.memmap) or value.shape != entry[2] or not entry[0].exists():
            return None
        return entry

    def close(self) -> None:
        """Remove the spool now (the mapped arrays stay readable on POSIX systems)."""
        if self._finalizer is not None:
            self._finalizer()


class _Fixed:
    """One fixed-shape signal: (T, *shape) in memory, or chunks appended to a raw file."""

    def __init__(self, key: str, value: np.ndarray, samples: int, spool: Path | None,
                 chunk: int):
        self.key, self.shape, self.dtype = key, value.shape, value.dtype
        self.count = 0
        if spool is None:
            self.data = np.empty((samples, *self.shape), dtype=self.dtype)
            self.file = None
        else:
            self.path = spool / f"{key}.bin"
            self.file = open(self.path, "wb")  # noqa: SIM115 - closed in flush(final=True)
            self.data = np.empty((chunk, *self.shape), dtype=self.dtype)
            self.start = 0

    def add(self, value) -> None:
        if self.file is None:
            self.data[self.count] = value
            self.count += 1
            return
        self.data[self.count - self.start] = value
        self.count += 1
        if self.count - self.start == len(self.data):
            self.flush()

    def flush(self, final: bool = False) -> None:
        if self.file is None:
            return
        if self.count > self.start:
            self.file.write(self.data[: self.count - self.start].tobytes())
            self.start = self.count
        if final:
            self.file.close()

    def array(self):
        if self.file is None:
            return self.data[: self.count]
        # a store is made with its first sample (Recorder.add_sample): count >= 1, the
        # file is not empty (numpy cannot map an empty file)
        return np.memmap(self.path, dtype=self.dtype, mode="r", shape=(self.count, *self.shape))


class _Sparse:
    """One pairwise series stored sparse (module docstring)."""

    def __init__(self, key: str, value: PairValues, spool: Path | None):
        self.key = key
        self.has_values = value.values is not None
        self.offsets = [0]
        self.pairs = _Ragged(f"{key}_pairs", np.int32, (2,), spool)
        self.values = _Ragged(f"{key}_values", np.float64, (), spool) if self.has_values \
            else None

    def add(self, value: PairValues) -> None:
        pairs, values = value.directed()
        self.pairs.add(pairs)
        if self.values is not None:  # (K',) float64 (PairValues.directed)
            self.values.add(values)
        self.offsets.append(self.offsets[-1] + len(pairs))

    def parts(self):
        yield self.pairs
        if self.values is not None:
            yield self.values


class _Ragged:
    """Rows appended in pieces: in memory (a list) or to a raw file."""

    def __init__(self, key: str, dtype, row: tuple[int, ...], spool: Path | None):
        self.key, self.dtype, self.row = key, np.dtype(dtype), row
        self.rows = 0
        self.pieces: list[np.ndarray] = []
        self.path = None if spool is None else spool / f"{key}.bin"
        self.file = None if spool is None else open(self.path, "wb")  # noqa: SIM115
        self.buffered = 0

    def add(self, a: np.ndarray) -> None:
        self.pieces.append(a)
        self.rows += len(a)
        self.buffered += a.nbytes
        if self.file is not None and self.buffered >= CHUNK_BYTES // 4:
            self.flush()

    def flush(self, final: bool = False) -> None:
        if self.file is None:
            return
        for a in self.pieces:
            self.file.write(np.ascontiguousarray(a, dtype=self.dtype).tobytes())
        self.pieces, self.buffered = [], 0
        if final:
            self.file.close()

    def array(self):
        shape = (self.rows, *self.row)
        if self.file is None:  # a piece a sample, made with the first: never no piece
            return np.concatenate(self.pieces).astype(self.dtype, copy=False).reshape(shape)
        if self.rows == 0:
            return np.empty(shape, dtype=self.dtype)
        return np.memmap(self.path, dtype=self.dtype, mode="r", shape=shape)


class Recorder:
    """The samples of one run (module docstring): the one recorder of
    :func:`rendezvous.run.loop.simulate` and of each world of
    :func:`rendezvous.run.batch.simulate_batch` run in Python.

    A run's recorder is ``Recorder(scenario, steps, log_every)``: :meth:`due` says which
    control steps it records, :meth:`add` takes one control step (the pipeline's step
    and the plant's signals) and :meth:`arrays` gives what was recorded. For
    N > :data:`DENSE_PAIRS_MAX_N` the adjacency is stored sparse and ``lambda2`` is
    computed at about :data:`LAMBDA2_SAMPLES_LARGE_N` samples (NaN between). The
    samples themselves go through :meth:`add_sample` (``Recorder(n=..., samples=...)``
    records any dict of arrays).

    Args:
      scenario: the run's scenario (gives ``n``).
      steps, log_every: the run's control steps and --log-every (give ``samples``);
        with ``steps``, the first sample's size is checked against the machine
        (:func:`check_recording`) before anything more is recorded.
      n: team size N (without ``scenario``).
      samples: T, the most samples the run records (:func:`samples_of`).
      spool: stream to disk (True), keep in memory (False), or decide from the size
        of the first sample (None: streamed when T x its size > IN_MEMORY_MAX_BYTES).
      spool_dir: where the spool directory is made (default the system's temporary
        folder; a run puts it beside its run directory).
      dense_max_n: pairwise quantities of teams up to this size are stored dense.
    """

    def __init__(self, scenario=None, steps: int | None = None, log_every: int = 1, *,
                 n: int | None = None, samples: int | None = None, spool: bool | None = None,
                 spool_dir: Path | str | None = None, dense_max_n: int = DENSE_PAIRS_MAX_N):
        if scenario is not None:
            n = scenario.n
        if n is None:
            raise ValueError("Recorder needs a scenario or n")
        if samples is None:
            if steps is None:
                raise ValueError("Recorder needs steps or samples")
            samples = samples_of(steps, log_every)
        if samples < 1:
            raise ValueError(f"samples must be >= 1, got {samples}")
        self.n, self.samples, self.dense_max_n = int(n), int(samples), int(dense_max_n)
        self._spool_choice = spool
        self._spool_parent = None if spool_dir is None else Path(spool_dir)
        self._spool: Path | None = None
        self._fixed: dict[str, _Fixed] = {}
        self._sparse: dict[str, _Sparse] = {}
        self._order: list[str] = []
        self._count = 0
        self._finalizer = None
        self._steps, self._log_every = steps, int(log_every)
        self.bytes_per_sample: int | None = None
        self.keep_adj = self.n <= self.dense_max_n
        if not self.keep_adj:
            every = int(log_every)
            self._lam_every = max(1, -(-((steps or 0) // every + 1) // LAMBDA2_SAMPLES_LARGE_N))
            self._n_logged = 0

    @property
    def steps(self) -> int | None:
        return self._steps

    @property
    def log_every(self) -> int:
        return self._log_every

    def due(self, k: int) -> bool:
        """Control step ``k`` is recorded (every ``log_every``-th and the last)."""
        return k % self._log_every == 0 or k == self._steps

    def add(self, k: int, t: float, pose: np.ndarray, step, plant_record: dict) -> None:
        """Record control step ``k`` at ``t`` (s): true poses (N, 3), the pipeline's step
        (:class:`rendezvous.run.pipeline.Step`), the plant's signals (:meth:`Plant.record`,
        fresh arrays)."""
        n = self.n
        nb = step.graph.neighbour_pairs()
        sample = {"t": t, "pose": pose, "cmd": step.cmd, "cmd_limited": step.cmd_limited,
                  "cmd_applied": step.cmd_applied, "phi": step.phi,
                  "collision_avoidance": bool(step.avoidance_on),
                  "adjacency": PairValues(n, nb, symmetric=False)}
        if not self.keep_adj:
            sample["lambda2"] = (algebraic_connectivity(n, nb)
                                 if self._n_logged % self._lam_every == 0 or k == self._steps
                                 else np.nan)
            self._n_logged += 1
        sample.update(plant_record)
        self.add_sample(sample)

    @property
    def count(self) -> int:
        """Samples recorded so far."""
        return self._count

    @property
    def spooled(self) -> bool:
        return self._spool is not None

    def _start(self, sample: dict) -> None:
        size = 0
        for v in sample.values():
            if isinstance(v, PairValues):  # sparse: at least N rows a sample (estimate)
                rows = len(v.pairs) * (2 if v.symmetric else 1)
                row_bytes = 8 + (0 if v.values is None else 8)
                size += (v.n * v.n * (1 if v.values is None else 8) if v.n <= self.dense_max_n
                         else row_bytes * max(v.n, rows) + 8)
            else:
                size += np.asarray(v).nbytes
        self.bytes_per_sample = size
        if self._steps is not None:
            check_recording(n=self.n, steps=self._steps, log_every=self._log_every,
                            backend="mujoco" if "slip" in sample else "kinematic",
                            spool_dir=self._spool_parent, bytes_per_sample=size)
        spool = self._spool_choice
        if spool is None:
            spool = size * self.samples > IN_MEMORY_MAX_BYTES
        if spool:
            parent = self._spool_parent or Path(tempfile.gettempdir())
            parent.mkdir(parents=True, exist_ok=True)
            self._spool = Path(tempfile.mkdtemp(prefix=".rendezvous-recording-", dir=parent))
            self._finalizer = weakref.finalize(self, shutil.rmtree, str(self._spool), True)
        self._chunk = max(1, CHUNK_BYTES // max(1, size))

    def add_sample(self, sample: dict) -> None:
        """Record one sample: ``{name: array | scalar | PairValues}``, the same names and
        shapes every time (arrays are copied)."""
        if self._count >= self.samples:
            raise ValueError(f"the recorder holds {self.samples} samples; one more was added")
        if self._count == 0:
            self._start(sample)
        for key, value in sample.items():
            if isinstance(value, PairValues):
                if value.n <= self.dense_max_n:
                    value = value.dense()
                else:
                    store = self._sparse.get(key)
                    if store is None:
                        if self._count:
                            raise ValueError(f"{key!r} appeared after the first sample")
                        store = self._sparse[key] = _Sparse(key, value, self._spool)
                        self._order.append(key)
                    store.add(value)
                    continue
            value = np.asarray(value)
            store = self._fixed.get(key)
            if store is None:
                if self._count:
                    raise ValueError(f"{key!r} appeared after the first sample")
                store = self._fixed[key] = _Fixed(key, value, self.samples, self._spool,
                                                  self._chunk)
                self._order.append(key)
            elif value.shape != store.shape:
                raise ValueError(f"{key!r} has shape {value.shape}, the first sample's "
                                 f"{store.shape}")
            store.add(value)
        self._count += 1

    def arrays(self) -> RecordedArrays:
        """The arrays recorded (the samples so far; the recorder is done), before
        :func:`rendezvous.run.loop.finish_arrays`."""
        spooled = {}
        out = {}
        for key in self._order:
            if key in self._fixed:
                store = self._fixed[key]
                store.flush(final=True)
                out[key] = store.array()
                if store.file is not None and len(out[key]):
                    spooled[key] = (store.path, store.dtype, out[key].shape)
                continue
            sp = self._sparse[key]
            for part in sp.parts():
                part.flush(final=True)
                out[part.key] = part.array()
                if part.file is not None and len(out[part.key]):
                    spooled[part.key] = (part.path, part.dtype, out[part.key].shape)
            out[f"{key}_offsets"] = np.asarray(sp.offsets, dtype=np.int64)
        arrays = RecordedArrays(out, spool_dir=self._spool, spooled=spooled)
        if self._finalizer is not None:
            self._finalizer.detach()  # the arrays own the spool now
            self._finalizer = None
        return arrays

    def close(self) -> None:
        """Drop what was recorded (removes the spool)."""
        for store in self._fixed.values():
            if store.file is not None and not store.file.closed:
                store.file.close()
        for sp in self._sparse.values():
            for part in sp.parts():
                if part.file is not None and not part.file.closed:
                    part.file.close()
        if self._finalizer is not None:
            self._finalizer()

