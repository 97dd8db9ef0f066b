"""Many worlds of one scenario in lockstep: the closed loop of ``simulate`` over a world axis.

B worlds (each its own scenario values, seed, initial poses and perturbations,
the same robot count, control period and duration) advance one control step at
a time. Each world runs exactly the steps of
:func:`rendezvous.run.loop.simulate`, so its trajectory and metrics equal those
of a single run of the same scenario and seed to the last bit
(tests/test_batch.py); a world that faults stops there with the single run's
fault and record, the others go on.

Per control step:

1. **pipeline**: with the paper's law (the common case; sensing exact or with
   its noise, dropout and delays), its compiled twin for all worlds
   (:func:`rendezvous.core.pipeline_kernel.pipeline_worlds`, which also writes
   the loop's record); otherwise each world's own
   :class:`~rendezvous.run.pipeline.Pipeline` and
   :class:`~rendezvous.run.loop.Recorder`, in Python.
2. **plant**: MuJoCo worlds on the compiled path run their period in one
   compiled loop over worlds (:func:`rendezvous.sim.plants._fastloop.run_periods`:
   each world's own ``run_period``, its own ``MjData``), which also records the
   plant's signals; other plants (the ideal unicycle, the numpy reference loop,
   a period in which a wheel jams, the first step) step in Python
   (``plant.step``).

Stages 1-2 run on ``threads`` threads, each over a contiguous block of worlds
(the compiled loops release the GIL); the Python part of a step is serial.
"""

from __future__ import annotations

import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from ..core.kernels import all_finite, typed_list
from ..errors import ScenarioError, SimulationError, UnknownNameError
from ..policies import DEFAULT_POLICY, check_policy_names
from .backends import BACKENDS, make_plants
from .loop import (
    ADJACENCY_MAX_N,
    Recorder,
    RunResult,
    Trajectory,
    command_fault,
    control_steps,
    finish_arrays,
    free_qpos_adr,
    metrics_of,
)
from .pipeline import Pipeline
from .rundir import write_run_dir

__all__ = ["simulate_batch", "run_batch", "LOOP_KEYS"]

PIECES_PER_THREAD = 4
"""Pieces of worlds a batch step is cut into, per thread: a thread that ends its piece takes
the next, so worlds of unequal cost (faults, contacts) keep every thread busy."""

LOOP_KEYS = ("pose", "cmd", "cmd_limited", "cmd_applied", "phi", "collision_avoidance",
             "adjacency")
"""The loop's recorded arrays that the compiled pipeline writes, in its order."""


def _check_lockstep(scenarios) -> tuple[int, float, int]:
    if not scenarios:
        raise ScenarioError("scenarios", "must hold at least one world")
    s0 = scenarios[0]
    n, dt, steps = s0.n, s0.timing.control_dt_s, control_steps(s0)
    for b, sc in enumerate(scenarios):
        got = (sc.n, sc.timing.control_dt_s, control_steps(sc))
        if got != (n, dt, steps):
            raise ScenarioError(f"scenarios[{b}]", f"(n, control_dt_s, control steps) = {got} "
                                f"differs from world 0's {(n, dt, steps)}; a batch steps its "
                                "worlds in lockstep")
    return n, dt, steps


def _threads(threads, b: int) -> int:
    if threads is None:
        return max(1, min(os.cpu_count() or 1, b))
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ScenarioError("threads", f"must be an integer >= 1, got {threads!r}")
    return min(threads, b)


def simulate_batch(scenarios, plants, rngs, *, policy=DEFAULT_POLICY, log_every: int = 1,
                   fast_path: bool = True, threads: int | None = None) -> list[Trajectory]:
    """Run the closed loop of every world; world ``b`` is ``simulate(scenarios[b],
    plants[b], rng=rngs[b], ...)``, bit for bit.

    Args:
      scenarios: (B,) backend-adapted scenarios with one robot count, control period
        and number of control steps.
      plants: (B,) their plants (:func:`rendezvous.run.backends.make_plants`).
      rngs: (B,) the runs' generators (after their plant was made, as in ``run``).
      policy: a policy name (each world gets its own instance), a policy object
        (shared by the worlds: a stateless one) or a list of one per world.
      log_every, fast_path: as :func:`rendezvous.run.loop.simulate`.
      threads: threads stepping worlds (default the CPU count, at most B).

    Returns:
      (B,) trajectories; each ``wall_time_s`` is the batch's wall time over B.
    """
    if log_every < 1:
        raise ValueError(f"log_every must be >= 1, got {log_every}")
    scenarios, plants, rngs = list(scenarios), list(plants), list(rngs)
    nw = len(scenarios)
    policies = list(policy) if isinstance(policy, list | tuple) else [policy] * nw
    if not len(plants) == len(rngs) == len(policies) == nw:
        raise ScenarioError("plants", f"scenarios, plants, rngs (and a list of policies) must "
                                      f"have one length, got {nw}, {len(plants)}, {len(rngs)}, "
                                      f"{len(policies)}")
    check_policy_names([p for p in policies if isinstance(p, str)])
    n, dt, steps = _check_lockstep(scenarios)
    nthread = _threads(threads, nw)
    names = [p if isinstance(p, str) else getattr(p, "name", "custom") for p in policies]
    pipes = [Pipeline(sc, rng=rng, policy=pol, fast_path=fast_path)
             for sc, rng, pol in zip(scenarios, rngs, policies, strict=True)]
    for p in plants:
        p.reset()
    loop = _Loop(scenarios, plants, pipes, n=n, steps=steps, log_every=log_every,
                 compiled_pipeline=fast_path and n <= ADJACENCY_MAX_N
                 and all(p.has_compiled_twin for p in pipes))
    t0 = time.perf_counter()
    pool = ThreadPoolExecutor(nthread - 1) if nthread > 1 else None
    # pieces of worlds [lo, hi), a few per thread (:meth:`_Loop.step`)
    bounds = np.linspace(0, nw, min(nw, PIECES_PER_THREAD * nthread) + 1).round().astype(int)
    pieces = list(zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True))
    try:
        for k in range(steps + 1):
            loop.step(k, k * dt, pool, nthread - 1, pieces)
    finally:
        if pool is not None:
            pool.shutdown()
    wall = (time.perf_counter() - t0) / nw
    return [Trajectory(arrays=finish_arrays(sc, loop.arrays(b),
                                            free_qpos_adr=free_qpos_adr(plants[b])),
                       fault=loop.faults[b],
                       wall_time_s=wall, fast_path=fast_path, policy=names[b])
            for b, sc in enumerate(scenarios)]


class _Loop:
    """The state of a batch between control steps (see :func:`simulate_batch`)."""

    def __init__(self, scenarios, plants, pipes, *, n, steps, log_every, compiled_pipeline):
        nw = len(plants)
        self.plants, self.pipes, self.steps = plants, pipes, steps
        self.due = [k for k in range(steps + 1) if k % log_every == 0 or k == steps]
        self.row_of = {k: r for r, k in enumerate(self.due)}
        n_rec = len(self.due)
        self.compiled_pipeline = compiled_pipeline
        self.compiled_plant = all(getattr(p, "fast_path", False) and hasattr(p, "batch_args")
                                  for p in plants)
        self.active = np.ones(nw, bool)
        self.fresh = np.zeros(nw, bool)  # the plant's signals are its kernel's buffers
        self.jam = np.zeros(nw, bool)  # the next period runs the plant's numpy loop
        self.go = np.zeros(nw, bool)  # the compiled loop runs the world's period
        self.rec = np.zeros(nw, bool)  # the compiled loop records the world's plant signals
        self.finite = np.ones(nw, bool)
        self.status = np.zeros(nw, np.int64)
        self.psteps = np.zeros(nw, np.int64)
        self.poses = np.stack([p.pose() for p in plants])
        self.cmds = np.zeros((nw, n, 2))
        self.n_rec = np.zeros(nw, np.int64)
        self.faults: list[SimulationError | None] = [None] * nw
        self.plant_keys: list[tuple[str, ...] | None] = [None] * nw
        self.plant_rec: list[dict[str, np.ndarray]] = [{} for _ in range(nw)]
        if compiled_pipeline:
            self.worlds = typed_list([p.kernel_args() for p in pipes])
            self.loop_rec = [(np.zeros((n_rec, n, 3)), np.zeros((n_rec, n, 2)),
                              np.zeros((n_rec, n, 2)), np.zeros((n_rec, n, 2)),
                              np.zeros((n_rec, n)), np.zeros(n_rec, bool),
                              np.zeros((n_rec, n, n), bool)) for _ in range(nw)]
            self.loop_rec_l = typed_list(self.loop_rec)
        else:
            self.recorders = [Recorder(sc, steps, log_every, dense_max_n=ADJACENCY_MAX_N)
                              for sc in scenarios]
        if self.compiled_plant:
            from ..sim.plants import _fastloop

            self._fl = _fastloop
            args = [p.batch_args() for p in plants]
            self.periods = typed_list([a[0] for a in args])
            self.signals = typed_list([a[1] for a in args])
            rows = n_rec if compiled_pipeline else 0
            for b, (p, a) in enumerate(zip(plants, args, strict=True)):
                sig_at = _fastloop.SIGNAL_ARGS.index
                record_sat, has_patches = a[1][sig_at("record_sat")], a[1][sig_at("has_patches")]
                shapes = {"wheel_ref": (n, 2), "wheel_speed": (n, 2),
                          "wheel_speed_estimate": (n, 2), "torque": (n, 2), "slip": (n, 2),
                          "contact_force": (n, n), "wall_force": (n,), "qpos": (p.model.nq,),
                          "torque_saturated": (n, 2), "wheel_mu": (n, 2)}
                used = {"torque_saturated": record_sat, "wheel_mu": has_patches}
                self.plant_rec[b] = {k: np.zeros((rows if used.get(k, True) else 0, *shape))
                                     for k, shape in shapes.items()}
            self.signal_rec = typed_list([tuple(self.plant_rec[b][k]
                                                for k in _fastloop.RECORD_KEYS)
                                          for b in range(nw)])

    # -- one control step

    def step(self, k: int, t: float, pool, helpers: int, pieces) -> None:
        row = self.row_of.get(k, -1)
        last = k == self.steps
        if self.compiled_pipeline and row >= 0:  # plants whose signals are not the kernel's
            for b in np.flatnonzero(self.active & ~self.fresh):
                self._record_plant(b, row, self.plants[b].record())
        if not self.compiled_pipeline:
            self._python_pipelines(k, t, row)
        if self.compiled_pipeline or (self.compiled_plant and not last):
            # the threads take the pieces in turn as each ends one (worlds differ in cost:
            # faults, contacts); ``next`` on one shared iterator hands each piece out once
            todo = iter(pieces)

            def work():
                for lo, hi in todo:
                    self._chunk(lo, hi, row, last)

            futs = [pool.submit(work) for _ in range(helpers)] if pool is not None else []
            try:
                work()
            finally:
                for f in futs:
                    f.result()
        if row >= 0:
            self.n_rec[self.active] += 1
        if not last:
            self._python_plants(t)

    def _chunk(self, lo: int, hi: int, row: int, last: bool) -> None:
        """Stages 1-2 (module docstring) for worlds [lo, hi), on one thread."""
        if self.compiled_pipeline:
            from ..core.pipeline_kernel import pipeline_worlds

            pipeline_worlds(lo, hi, row, self.active, self.poses, self.worlds, self.loop_rec_l,
                            self.cmds, self.finite)
        if not self.compiled_plant:
            return
        sl = slice(lo, hi)
        rec, go = self.rec[sl], self.go[sl]
        np.logical_and(self.active[sl], self.fresh[sl], out=rec)
        np.logical_and(self.active[sl], self.finite[sl], out=go)
        go &= ~self.jam[sl]
        self._fl.run_periods(lo, hi, self.rec, self.go, row if self.compiled_pipeline else -1,
                             not last, self.cmds, self.periods, self.signals, self.signal_rec,
                             self.poses, self.status, self.psteps)

    def _python_pipelines(self, k: int, t: float, row: int) -> None:
        """Stage 1 in Python: each world's pipeline and recorder (as ``simulate``)."""
        for b in np.flatnonzero(self.active):
            pose = self.poses[b].copy()
            step = self.pipes[b].step(pose, t)
            self.cmds[b] = step.cmd_applied
            self.finite[b] = all_finite(step.cmd_applied)
            if row >= 0:
                self.recorders[b].add(k, t, pose, step, self.plants[b].record())

    def _python_plants(self, t: float) -> None:
        """What a step leaves to Python: the periods the compiled loop did not run, the
        book-keeping of those it ran, the faults."""
        ok = self._fl.OK if self.compiled_plant else 0
        done = self.go & self.active if self.compiled_plant else np.zeros_like(self.active)
        for b in np.flatnonzero(self.active):
            plant = self.plants[b]
            if not self.finite[b]:
                self._stop(b, command_fault(self.cmds[b], t))
                continue
            try:
                if done[b]:
                    st = int(self.status[b])
                    plant._after_fast(st, int(self.psteps[b]),
                                      plant.last_good_state.time_s if st != ok else math.nan)
                    self.fresh[b] = True
                else:
                    plant.step(self.cmds[b].copy())
                    self.poses[b] = plant.pose()
                    self.fresh[b] = self.compiled_plant and plant._signals_valid
            except SimulationError as e:
                self._stop(b, e)
                continue
            if self.compiled_plant:
                self.jam[b] = plant.jam_ahead()

    def _record_plant(self, b: int, row: int, rec: dict) -> None:
        if self.plant_keys[b] is None:
            self.plant_keys[b] = tuple(rec)
        out = self.plant_rec[b]
        for key, val in rec.items():
            if key not in out:
                out[key] = np.zeros((len(self.due), *np.shape(val)), np.asarray(val).dtype)
            out[key][row] = val

    def _stop(self, b: int, fault: SimulationError) -> None:
        self.faults[b] = fault
        self.active[b] = False

    # -- the result

    def arrays(self, b: int) -> dict[str, np.ndarray]:
        """World b's recorded arrays, as ``Recorder.arrays`` gives them."""
        if not self.compiled_pipeline:
            return self.recorders[b].arrays()
        m = int(self.n_rec[b])

        def cut(a):
            return a if len(a) == m else a[:m].copy()

        dt = self.pipes[b].scenario.timing.control_dt_s
        arrays = {"t": np.asarray([k * dt for k in self.due[:m]])}
        arrays.update((key, cut(a)) for key, a in zip(LOOP_KEYS, self.loop_rec[b], strict=True))
        for key in self.plant_keys[b] or ():
            arrays[key] = cut(self.plant_rec[b][key])
        return arrays


def run_batch(scenarios, *, backend: str = "mujoco", outs=None, policy: str = DEFAULT_POLICY,
              log_every: int = 1, threads: int | None = None) -> list[RunResult]:
    """:func:`rendezvous.run.loop.run` of every scenario, as one batch.

    Each scenario is adapted to ``backend`` and seeded with its own ``seed``; the
    run directory ``outs[b]`` (if given) is written as ``run`` writes it. A world's
    fault does not raise: its result's ``trajectory.fault`` says so.
    """
    if backend not in BACKENDS:
        raise UnknownNameError("backend", backend, BACKENDS)
    check_policy_names([policy])
    scenarios = [sc.for_backend(backend) for sc in scenarios]
    rngs = [np.random.default_rng(sc.seed) for sc in scenarios]
    plants = make_plants(scenarios, backend, rngs=rngs)
    trajs = simulate_batch(scenarios, plants, rngs, policy=policy, log_every=log_every,
                           threads=threads)
    results = []
    for b, (sc, plant, traj) in enumerate(zip(scenarios, plants, trajs, strict=True)):
        metrics = metrics_of(sc, traj)
        out = None if outs is None else Path(outs[b])
        if out is not None:
            built = getattr(plant, "built", None)
            write_run_dir(out, sc, traj, metrics, backend=backend,
                          model_xml=built.xml if built is not None else None, policy=policy)
            if traj.fault is not None:
                traj.fault.run_dir = out
        results.append(RunResult(out, metrics, traj))
    return results
