"""The closed loop and ``run``, the same for every backend and every policy.

One run: every control period, the pipeline (:class:`~rendezvous.run.pipeline.Pipeline`:
sense with faults -> avoidance switch -> policy -> command limits -> actuation
delay) turns the plant's poses into the command the plant holds for the next
period; the loop records both. The result is a run directory
(:mod:`rendezvous.run.rundir`) whose ``trajectory.npz`` holds::

    t (T,), pose (T,N,3), cmd (T,N,2) the policy's (v, omega) before any limit,
    cmd_limited (T,N,2) after the robots' limits, cmd_applied (T,N,2) what the robots
    got (after any actuation delay), phi (T,N) (NaN for policies without one),
    informed (N,), k_v (N,), k_w (N,), edges (E,2) initial edges (child, parent),
    collision_avoidance (T,), adjacency (T,N,N) for N <= 64 (sparse above:
    adjacency_pairs, adjacency_offsets), lambda2 (T,) algebraic connectivity of the
    graph in use (NaN between samples for N > 64), body_radius (N,), goal (3,), plus
    the plant's signals (Plant.record; pairwise ones sparse for N > 64:
    contact_force_pairs, contact_force_values, contact_force_offsets), and on MuJoCo
    tilt (T,N), each chassis's tilt from upright (rad, from qpos)

The recorder (:class:`rendezvous.run.record.Recorder`) keeps them in bounded memory: a
long run's recording is streamed to disk in chunks, and a run whose recording would
not fit is refused before it starts (with the ``--log-every`` that would fit). A plant
with ``selective_signals`` (MuJoCo) steps the periods that are not recorded with
``record=False``.

A fault mid-run (NaN, physics warning, a robot leaving the arena) ends the loop:
what was recorded up to it is written, and :func:`run` raises SimulationError
with the simulated time and the run directory. SIGINT or SIGTERM during
:func:`run` end the loop the same way (:mod:`rendezvous.run.interrupt`): the run
directory is written with what was recorded, ``run.json`` says
``status: "interrupted"``, and :func:`run` raises
:class:`rendezvous.errors.Interrupted`. The run directory is built beside its
folder and swapped in as a whole (:mod:`rendezvous.run.outdir`), and the folder is
checked before anything is simulated.

Perturbations (rendezvous.scenario.perturb) enter in two places and nowhere in
the policies: the plant factory (:mod:`rendezvous.run.backends`) builds the model
and the plant from the perturbed figures; the pipeline feeds the policy what the
faulty sensors measure and delays its commands. The kinematic backend applies
the pipeline's perturbations and ignores the plant-only ones (run.json lists
them).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.diagnostics import compute_diagnostics, lambda2_series, tilt_from_quaternion
from ..core.kernels import all_finite
from ..core.metrics import compute_metrics
from ..errors import Interrupted, SimulationError, UnknownNameError
from ..policies import DEFAULT_POLICY, check_policy_names
from ..scenario import Scenario
from ..sim.plants.base import DENSE_PAIRS_MAX_N
from .backends import BACKENDS, build_scenario_model, check_run_size, make_plant
from .interrupt import catch_stop_signals, stop_requested
from .outdir import staged_dir
from .pipeline import Pipeline
from .progress import RunProgress
from .record import LAMBDA2_SAMPLES_LARGE_N, Recorder, check_recording
from .rundir import (
    atomic_savez,
    atomic_write_bytes,
    atomic_write_text,
    write_run_dir,
    write_run_files,
)

__all__ = ["BACKENDS", "make_plant", "simulate", "run", "write_run_dir", "Trajectory",
           "RunResult", "metrics_of", "build_scenario_model", "atomic_write_bytes",
           "atomic_write_text", "atomic_savez", "Recorder", "finish_arrays", "command_fault",
           "control_steps", "ADJACENCY_MAX_N", "LAMBDA2_SAMPLES_LARGE_N"]

ADJACENCY_MAX_N = DENSE_PAIRS_MAX_N
"""Pairwise arrays (adjacency, contact_force) are dense (T, N, N) up to this N, sparse above
(rendezvous.run.record); lambda2 is then computed at about LAMBDA2_SAMPLES_LARGE_N records."""


@dataclass
class Trajectory:
    """Recorded arrays (see the module docstring), the fault if any, and the signal
    that ended the loop early if any (``interrupted``, a signal number)."""

    arrays: dict[str, np.ndarray]
    fault: SimulationError | None
    wall_time_s: float
    fast_path: bool = True
    policy: str = DEFAULT_POLICY
    interrupted: int | None = None

    @property
    def end(self) -> str | None:
        """``"fault"``, ``"interrupted"`` or None (the run reached its duration)."""
        if self.interrupted is not None:
            return "interrupted"
        return None if self.fault is None else "fault"

    @property
    def end_time_s(self) -> float:
        """The last recorded time, s."""
        t = self.arrays.get("t")
        return float(t[-1]) if t is not None and len(t) else 0.0


def finish_arrays(scenario: Scenario, arrays: dict[str, np.ndarray], *,
                  free_qpos_adr=None) -> dict[str, np.ndarray]:
    """The recorded arrays plus what every trajectory carries (module docstring): lambda2
    from the adjacency, the team's constants, the edges and the goal; and, given the
    qpos address of each robot's free joint (N,) (MuJoCo), ``tilt`` (T, N), each
    chassis's tilt from upright (rad) from the recorded ``qpos``."""
    n = scenario.n
    if "adjacency" in arrays:
        arrays["lambda2"] = lambda2_series(arrays["adjacency"].reshape(-1, n, n))
    if free_qpos_adr is not None and "qpos" in arrays:
        adr = np.asarray(free_qpos_adr, dtype=np.intp).reshape(n, 1) + np.arange(3, 7)
        arrays["tilt"] = tilt_from_quaternion(np.asarray(arrays["qpos"])[:, adr])
    arrays["informed"] = scenario.informed()
    arrays["k_v"] = scenario.k_v()
    arrays["k_w"] = scenario.k_w()
    arrays["edges"] = scenario.initial_edges().astype(np.int64)
    arrays["body_radius"] = scenario.body_radii()
    arrays["goal"] = np.array([scenario.goal.x_m, scenario.goal.y_m, scenario.goal.theta_rad])
    return arrays


def free_qpos_adr(plant) -> np.ndarray | None:
    """The qpos address of each robot's free joint (N,) of a MuJoCo plant, else None."""
    return getattr(getattr(plant, "built", None), "free_qpos_adr", None)


def command_fault(applied: np.ndarray, t: float) -> SimulationError | None:
    """The fault of a non-finite command (N, 2) at ``t`` (s), or None."""
    if all_finite(applied):
        return None
    bad = np.flatnonzero(~np.all(np.isfinite(applied), axis=1)).tolist()
    return SimulationError(f"non-finite command for robots {bad}", time_s=t)


def control_steps(scenario: Scenario) -> int:
    """The number of control periods of a run of ``scenario``."""
    return int(round(scenario.duration_s / scenario.timing.control_dt_s))


def simulate(
    scenario: Scenario,
    plant,
    *,
    rng: np.random.Generator,
    log_every: int = 1,
    progress: bool = False,
    fast_path: bool = True,
    policy=DEFAULT_POLICY,
    spool_dir: Path | str | None = None,
) -> Trajectory:
    """Run the closed loop for ``scenario.duration_s`` on ``plant``.

    Args:
      scenario: the backend-adapted scenario.
      plant: a :class:`rendezvous.sim.plants.base.Plant` (:func:`make_plant`).
      rng: the run's generator (the pipeline's random streams derive from it).
      log_every: record every K-th control step (and the last).
      progress: a progress bar (rendezvous.run.progress.progress_bar: tqdm on a terminal,
        a line now and then in a log).
      fast_path: the compiled twins of sensing, the law and the limits (the
        plant's own fast path is chosen when it is made: :func:`make_plant`).
      policy: a name of :data:`rendezvous.policies.POLICIES` (default ``"nf"``,
        the paper's law) or a policy object.
      spool_dir: where a recording too large for memory is streamed
        (:class:`~rendezvous.run.record.Recorder`; default the temporary folder).

    A SimulationError in the plant or the controller ends the loop; what was
    recorded is returned with the fault (never raised here). So does a stop
    signal caught by :func:`rendezvous.run.interrupt.catch_stop_signals` (checked
    once per control step; the step is recorded, ``interrupted`` is set; after a
    period stepped with ``record=False`` the loop steps one more period, recorded,
    first, so the stop comes at most one control period later). Many worlds
    at once: :func:`rendezvous.run.batch.simulate_batch` (the same steps, bit for bit).
    """
    if log_every < 1:
        raise ValueError(f"log_every must be >= 1, got {log_every}")
    if isinstance(policy, str):
        check_policy_names([policy])
    dt = scenario.timing.control_dt_s
    steps = control_steps(scenario)
    pipe = Pipeline(scenario, rng=rng, policy=policy, fast_path=fast_path)
    policy_name = policy if isinstance(policy, str) else getattr(policy, "name", "custom")
    plant.reset()
    recorder = Recorder(scenario, steps, log_every, spool_dir=spool_dir,
                        dense_max_n=ADJACENCY_MAX_N)
    selective = getattr(plant, "selective_signals", False)
    signals = True  # the last period's signals were computed (record=True)
    fault = None
    bar = RunProgress(total=steps, desc=scenario.name) if progress else None
    t0 = time.perf_counter()
    interrupted = None
    for k in range(steps + 1):
        interrupted = stop_requested()
        stop = interrupted is not None and signals
        t = k * dt
        pose = plant.pose()
        step = pipe.step(pose, t)
        applied = step.cmd_applied
        if recorder.due(k) or stop:
            recorder.add(k, t, pose, step, plant.record())  # fresh arrays (Plant.record)
        if k == steps or stop:
            break
        fault = command_fault(applied, t)
        if fault is not None:
            break
        try:
            if selective:  # skip what only record() reports in periods not recorded
                signals = recorder.due(k + 1) or interrupted is not None
                plant.step(applied, record=signals)
            else:
                plant.step(applied)
        except SimulationError as e:
            fault = e
            break
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - t0
    arrays = finish_arrays(scenario, recorder.arrays(), free_qpos_adr=free_qpos_adr(plant))
    return Trajectory(arrays=arrays, fault=fault, wall_time_s=wall, fast_path=fast_path,
                      policy=policy_name, interrupted=interrupted)


def metrics_of(scenario: Scenario, traj: Trajectory) -> dict:
    """compute_metrics of the trajectory, then the diagnostics (new keys after)."""
    a = traj.arrays
    m = compute_metrics(
        t=a["t"],
        pose=a["pose"],
        cmd=a["cmd"],
        collision_avoidance=a["collision_avoidance"],
        informed=a["informed"],
        edges=a["edges"],
        body_radii=a["body_radius"],
        goal_xy=(scenario.goal.x_m, scenario.goal.y_m),
        goal_theta_rad=scenario.goal.theta_rad,
        sensing_radius_m=scenario.constants.sensing_radius_m,
        rendezvous_tolerance_m=scenario.rendezvous_tolerance_m,
        wall_time_s=traj.wall_time_s,
    )
    diag = compute_diagnostics(
        t=a["t"],
        pose=a["pose"],
        cmd_applied=a.get("cmd_applied"),
        collision_avoidance=a["collision_avoidance"],
        edges=a["edges"],
        body_radii=a["body_radius"],
        sensing_radius_m=scenario.constants.sensing_radius_m,
        control_dt_s=scenario.timing.control_dt_s,
        connectivity_lost_time_s=m["connectivity_lost_time_s"],
        first_collision_time_s=m["first_collision_time_s"],
        converged=m["converged"],
        lambda2=a.get("lambda2"),
        slip=a.get("slip"),
        torque_saturated=a.get("torque_saturated"),
        tilt=a.get("tilt"),
        end=traj.end,
        end_time_s=traj.end_time_s,
    )
    return m | diag


@dataclass
class RunResult:
    """What :func:`run` wrote.

    Attributes:
      run_dir: the run directory (as given). metrics: metrics.json.
      trajectory: the recording.
      dropped: what the previous run in the folder held that was drawn from it
        (``figures/``, videos), removed with it (rendezvous.run.outdir).
    """

    run_dir: Path
    metrics: dict
    trajectory: Trajectory
    dropped: tuple[str, ...] = ()


def run(
    scenario: Scenario,
    *,
    backend: str = "mujoco",
    out: Path | str,
    log_every: int = 1,
    progress: bool = False,
    fast_path: bool = True,
    policy: str = DEFAULT_POLICY,
) -> RunResult:
    """Run ``scenario`` on ``backend`` with ``policy`` and write the run directory ``out``.

    The scenario's ``[backends.<backend>]`` adaptations are applied first
    (:meth:`Scenario.for_backend`); the run directory holds the result.
    ``fast_path=False`` runs the numpy reference of the control law, the sensing
    and the MuJoCo plant's loop instead of their compiled twins (run.json says
    which). ``policy`` names any policy of :data:`rendezvous.policies.POLICIES`
    (default ``"nf"``, the paper's law).

    The folder ``out`` is checked first (a run directory there is replaced, with what
    was drawn from it: ``RunResult.dropped``; a folder holding anything rendezvous
    cannot prove it wrote is refused, rendezvous.run.manifest), and the sizes of the run
    (:func:`rendezvous.run.backends.check_run_size`) and whether its recording fits this
    machine (:func:`rendezvous.run.record.check_recording`), before anything is built.

    Raises:
      SimulationError: after writing what was recorded, with ``run_dir`` set.
      Interrupted: SIGINT/SIGTERM, after writing what was recorded (``run_dir``,
        ``time_s`` set); a second signal raises it at once, without writing. A signal
        that came after the loop (while the complete run was written) raises it with
        ``committed`` set instead: the folder holds the whole run, status ``ok``.
      OutputError: ``out`` cannot be written or holds another kind of output.
      ScenarioError: ``log_every`` < 1, or a run larger than the limits.
      RecordingTooLarge: the recording would not fit (before anything is built; the
        message gives the estimate and the ``log_every`` that fits).
      UnknownNameError: an unknown backend or policy (the message lists them).
    """
    if backend not in BACKENDS:
        raise UnknownNameError("backend", backend, BACKENDS)
    check_policy_names([policy])
    scenario = scenario.for_backend(backend)
    check_run_size(scenario, backend, log_every=log_every)
    out = Path(out)
    with catch_stop_signals() as guard:
        with staged_dir(out, kind="run") as stage:
            check_recording(n=scenario.n, steps=control_steps(scenario), log_every=log_every,
                            backend=backend, spool_dir=out.parent)  # before the model is built
            rng = np.random.default_rng(scenario.seed)
            plant = make_plant(scenario, backend, rng=rng, fast_path=fast_path)
            traj = simulate(scenario, plant, rng=rng, log_every=log_every, progress=progress,
                            fast_path=fast_path, policy=policy, spool_dir=out.parent)
            metrics = metrics_of(scenario, traj)
            built = getattr(plant, "built", None)
            xml = built.xml if built is not None else None
            write_run_files(stage.path, scenario, traj, metrics, backend=backend,
                            model_xml=xml, policy=policy)
            if hasattr(traj.arrays, "close"):  # the spool is in trajectory.npz now (the
                traj.arrays.close()            # mapped arrays stay readable)
        late = guard.signum if traj.interrupted is None else None
    if traj.interrupted is not None:
        raise Interrupted(traj.interrupted, time_s=traj.end_time_s, run_dir=out)
    if traj.fault is not None:
        traj.fault.run_dir = out
        raise traj.fault
    if late is not None:  # the signal came after the loop: the run is complete and written
        raise Interrupted(late, committed=out, status="ok")
    return RunResult(out, metrics, traj, stage.dropped)
