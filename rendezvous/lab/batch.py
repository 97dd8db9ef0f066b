"""The ``batch`` engine: the lab's jobs as batches of worlds stepped in lockstep.

Jobs that can share a batch (one backend and policy, one robot count, control
period and number of control steps; sensing faults or none: the compiled pipeline
takes both) run together through :func:`rendezvous.run.batch.simulate_batch` on the
executor's threads, ``batch_size`` worlds at a time; each world is its single
run bit for bit, so a sweep or a comparison writes the rows the process engine
writes (except ``wall_time_s``, the batch's wall time shared out over its
worlds). Worlds may differ in everything else (perturbations, initial poses,
seeds): each has its own model where its figures differ
(:func:`rendezvous.run.backends.make_plants`).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import RendezvousError, SimulationError
from ..run.backends import make_plants
from ..run.batch import simulate_batch
from ..run.loop import control_steps

__all__ = ["WorldJob", "simulate_jobs", "DEFAULT_BATCH_SIZE"]

DEFAULT_BATCH_SIZE = 64
"""Worlds per batch (memory: a MuJoCo world of ``paper`` holds about 0.6 MB of
``MjData`` and 2 KB of records per control step, 12 MB for 120 s, plus 5 MB for a
model of its own)."""


@dataclass(frozen=True)
class WorldJob:
    """One run to do: a backend-adapted scenario (seeded), its backend and policy name."""

    scenario: object
    backend: str
    policy: str = "nf"


def _group_key(job: WorldJob) -> tuple:
    sc = job.scenario
    return (job.backend, job.policy, sc.n, sc.timing.control_dt_s, control_steps(sc))


def simulate_jobs(jobs: Sequence[WorldJob], *, threads: int | None = None,
                  batch_size: int = DEFAULT_BATCH_SIZE) -> Iterator[tuple]:
    """Run every job; yield ``(index, plant, trajectory, None)`` or ``(index, None, None,
    error)`` (a RendezvousError or SimulationError making its plant) per job, a batch at
    a time, batches in the order of their first job."""
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise RendezvousError(f"batch_size must be an integer >= 1, got {batch_size!r}")
    groups: dict[tuple, list[int]] = {}
    for i, job in enumerate(jobs):
        groups.setdefault(_group_key(job), []).append(i)
    for key, members in groups.items():
        backend, policy = key[0], key[1]
        for start in range(0, len(members), batch_size):
            idx = members[start:start + batch_size]
            scs = [jobs[i].scenario for i in idx]
            rngs = [np.random.default_rng(sc.seed) for sc in scs]
            try:
                plants = make_plants(scs, backend, rngs=rngs)
            except (RendezvousError, SimulationError):
                plants = None
            if plants is None:  # find the worlds whose plant cannot be made
                plants, keep = [], []
                for i, sc in zip(idx, scs, strict=True):
                    rng = np.random.default_rng(sc.seed)
                    try:
                        plants.append(make_plants([sc], backend, rngs=[rng])[0])
                    except (RendezvousError, SimulationError) as e:
                        yield i, None, None, e
                        continue
                    keep.append((i, sc, rng))
                if not keep:
                    continue
                idx, scs, rngs = ([k[0] for k in keep], [k[1] for k in keep],
                                  [k[2] for k in keep])
            trajs = simulate_batch(scs, plants, rngs, policy=policy, threads=threads)
            for i, plant, traj in zip(idx, plants, trajs, strict=True):
                yield i, plant, traj, None
