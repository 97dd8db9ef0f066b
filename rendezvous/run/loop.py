"""The closed loop and the run contract, the same for every backend.

One run: sense (neighbours within R, with hysteresis) -> control law (batched)
-> command limits -> plant step (one control period) -> record. The result is
a run directory::

    DIR/scenario.toml     the fully resolved scenario
    DIR/trajectory.npz    t (T,), pose (T,N,3), cmd (T,N,2), cmd_limited (T,N,2),
                          phi (T,N), informed (N,), k_v (N,), k_w (N,),
                          edges (E,2) initial edges (child, parent),
                          collision_avoidance (T,), adjacency (T,N,N) for N <= 64,
                          body_radius (N,), goal (3,), cmd_applied (T,N,2) the command
                          the robots got (after any actuation delay), lambda2 (T,)
                          algebraic connectivity of the graph in use (NaN between
                          samples for N > 64), plus the plant's signals
    DIR/metrics.json      see rendezvous.core.metrics and rendezvous.core.diagnostics
    DIR/run.json          backend, seed, versions, status (ok / fault), fault message,
                          active perturbations (and those the backend ignores)
    DIR/model.xml         the compiled MuJoCo model (MuJoCo backend)

Files are written atomically (temporary file, then rename): a crash leaves the
last complete file, never a truncated one. A fault mid-run (NaN, physics
warning) writes what was recorded up to it and raises SimulationError with the
simulated time and the run directory.

Perturbations (rendezvous.scenario.perturb) enter here and nowhere in the controller: the
plant factory builds the model and the plant from the perturbed figures; the
loop feeds the controller what the faulty sensors measure (delayed poses, noisy
headings, the noisy / lost relative positions of ``Sensing``) and delays its
commands. The kinematic backend applies the loop-level ones (sensing,
actuation, the control rate) and ignores the plant-only ones (run.json lists
them).
"""

from __future__ import annotations

import json
import os
import platform
import tempfile
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import __version__
from ..core.control import batch_law, control_batch
from ..core.diagnostics import compute_diagnostics, lambda2_series
from ..core.graph import algebraic_connectivity
from ..core.kernels import all_finite
from ..core.kinematics import limit_commands, wrap_angle
from ..core.metrics import compute_metrics
from ..core.sensing import AvoidanceSwitch, Sensing
from ..errors import SimulationError, UnknownNameError
from ..scenario.perturb import plant_perturbation, substream
from ..scenario.spec import Scenario
from ..sim.plants.kinematic import KinematicPlant

__all__ = ["BACKENDS", "make_plant", "simulate", "run", "write_run_dir", "Trajectory", "RunResult"]

ADJACENCY_MAX_N = 64
LAMBDA2_SAMPLES_LARGE_N = 50
"""For N > ADJACENCY_MAX_N, lambda2 is computed at about this many records per run."""


def _kinematic(scenario: Scenario, rng: np.random.Generator, fast_path: bool = True):
    return KinematicPlant(initial_pose=scenario.poses(), control_dt_s=scenario.timing.control_dt_s)


def build_scenario_model(scenario: Scenario, *, robots=None, patches=None,
                         chassis_inertia_scale=None):
    """The MuJoCo model of ``scenario`` (the one builder, as every part calls it).

    Args:
      scenario: the scenario (already adapted with ``for_backend`` if wanted).
      robots: physical figures per robot; default ``scenario.physics()``.
      patches, chassis_inertia_scale: passed to :func:`rendezvous.sim.model.build_model`.
    """
    from ..sim.model import build_model

    return build_model(
        poses=scenario.poses(),
        informed=scenario.informed(),
        robots=scenario.physics() if robots is None else robots,
        workspace_radius_m=scenario.constants.workspace_radius_m,
        goal_xy=(scenario.goal.x_m, scenario.goal.y_m),
        goal_theta_rad=scenario.goal.theta_rad,
        rendezvous_radius_m=scenario.constants.rendezvous_radius_m,
        physics_dt_s=scenario.timing.physics_dt_s,
        names=[r.name for r in scenario.robots],
        patches=patches,
        chassis_inertia_scale=chassis_inertia_scale,
    )


def _mujoco(scenario: Scenario, rng: np.random.Generator, fast_path: bool = True):
    from ..sim.model import calibrate_rolling_radius
    from ..sim.plants.mujoco import MujocoPlant

    pp = plant_perturbation(scenario.physics(), scenario.perturbations, rng=rng)
    built = build_scenario_model(
        scenario,
        robots=pp.model_robots,
        patches=pp.patches if len(pp.patches) else None,
        chassis_inertia_scale=pp.inertia_scale if np.any(pp.inertia_scale != 1.0) else None,
    )
    extra: dict = {}
    if np.any(pp.wheel_radius_scale != 1.0):
        r_eff = calibrate_rolling_radius(built)
        extra["rolling_radius_m"] = r_eff
        extra["driver_wheel_radius_m"] = r_eff / pp.wheel_radius_scale
    if np.any(pp.driver_track_m != np.array([r.track_m for r in pp.model_robots])):
        extra["driver_track_m"] = pp.driver_track_m
    if pp.torque_limit_nm is not None:
        extra["torque_limit_nm"] = pp.torque_limit_nm
    if pp.stuck_wheels:
        extra["stuck_wheels"] = pp.stuck_wheels
    return MujocoPlant(
        built=built,
        robots=pp.driver_robots,
        control_dt_s=scenario.timing.control_dt_s,
        motor_dt_s=scenario.timing.motor_dt_s,
        physics_dt_s=scenario.timing.physics_dt_s,
        record_torque_saturation=True,
        fast_path=fast_path,
        **extra,
    )


BACKENDS: dict[str, Callable] = {"kinematic": _kinematic, "mujoco": _mujoco}


def make_plant(scenario: Scenario, backend: str, *, rng: np.random.Generator,
               fast_path: bool = True):
    """The plant of ``backend`` for ``scenario`` (raises UnknownNameError).

    ``fast_path=False`` gives the MuJoCo plant's numpy reference loop instead of
    its compiled one (bit-identical states; rendezvous.sim.plants.mujoco).
    """
    try:
        factory = BACKENDS[backend]
    except KeyError:
        raise UnknownNameError("backend", backend, BACKENDS) from None
    if fast_path:  # factories registered with (scenario, rng) only keep working
        return factory(scenario, rng)
    return factory(scenario, rng, fast_path=False)


@dataclass
class Trajectory:
    """Recorded arrays (see the module docstring) and the fault, if any."""

    arrays: dict[str, np.ndarray]
    fault: SimulationError | None
    wall_time_s: float
    fast_path: bool = True


def _limiter(limits, n: int, *, compiled: bool) -> Callable[[np.ndarray], np.ndarray]:
    """``limit_commands(cmd, limits)`` for N robots, or its compiled twin (bit-identical)."""
    if not compiled or limits is None:
        return lambda cmd: limit_commands(cmd, limits)
    from ..core.kernels import limit_kernel

    arrs = tuple(np.ascontiguousarray(np.broadcast_to(np.asarray(a, dtype=float), (n,)))
                 for a in (limits.v_max_mps, limits.omega_max_radps,
                           limits.wheel_speed_max_radps, limits.wheel_radius_m, limits.track_m))

    def limit(cmd: np.ndarray) -> np.ndarray:
        out = np.empty((n, 2))
        limit_kernel(np.ascontiguousarray(cmd, dtype=float), *arrs, out)
        return out

    return limit


def _augmented(pose, graph, informed, k_v, k_w, col):
    """The controller's inputs when relative positions are measured (noisy / held).

    Every sensed pair (i, j) becomes a virtual robot at p_i + rel_ij (what i
    measures of j) that only i's neighbour list points at; the follower
    functions depend on relative positions only, so follower i's law is the law
    on its own measurements. Virtual rows are flagged informed (no neighbours)
    and their outputs are dropped by the caller (rows N.. ).
    """
    n = len(pose)
    pairs = graph.pairs
    e = len(pairs)
    aug = np.zeros((n + e, 3))
    aug[:n] = pose
    aug[n:, :2] = pose[pairs[:, 0], :2] + graph.rel
    counts = np.bincount(pairs[:, 0], minlength=n)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    slot = np.arange(e) - starts[pairs[:, 0]]
    m = graph.nbr_idx.shape[1]
    idx = np.empty((n + e, m), dtype=np.intp)
    idx[:n] = graph.nbr_idx
    idx[n:] = np.arange(n, n + e)[:, None]
    idx[pairs[:, 0], slot] = n + np.arange(e)
    pad = np.zeros((e, m), dtype=bool)
    return dict(
        pose=aug,
        informed=np.concatenate([informed, np.ones(e, dtype=bool)]),
        nbr_idx=idx,
        nbr_mask=np.concatenate([graph.nbr_mask, pad]),
        col_mask=np.concatenate([col, pad]),
        k_v=np.concatenate([k_v, np.zeros(e)]),
        k_w=np.concatenate([k_w, np.zeros(e)]),
    )


def simulate(
    scenario: Scenario,
    plant,
    *,
    rng: np.random.Generator,
    log_every: int = 1,
    progress: bool = False,
    fast_path: bool = True,
) -> Trajectory:
    """Run the closed loop for ``scenario.duration_s`` on ``plant``.

    ``fast_path`` runs the control law's compiled twin
    (:func:`rendezvous.core.control.control_batch` with ``compiled=True``, equal to the
    numpy reference to about 1e-13); False runs the numpy reference. (The plant's
    own fast path is chosen when it is made: :func:`make_plant`.)

    A SimulationError in the plant or the controller ends the loop; what was
    recorded is returned with the fault (never raised here).

    The scenario's sensing and actuation perturbations are applied here
    (module docstring); their random draws come from named sub-streams of
    ``rng`` (:func:`rendezvous.scenario.perturb.substream`), so one seed gives one run.
    """
    if log_every < 1:
        raise ValueError(f"log_every must be >= 1, got {log_every}")
    n = scenario.n
    dt = scenario.timing.control_dt_s
    steps = int(round(scenario.duration_s / dt))
    informed = scenario.informed()
    k_v, k_w = scenario.k_v(), scenario.k_w()
    params = scenario.control_params()
    limits = scenario.command_limits()
    limit = _limiter(limits, n, compiled=fast_path)
    law = batch_law(params, informed=informed, k_v=k_v, k_w=k_w, compiled=fast_path)
    sp = scenario.perturbations.sensing
    sensing = Sensing(
        n=n,
        informed=informed,
        topology=scenario.topology,
        tree_pairs=scenario.tree_pairs(),
        collision_scope=scenario.collision_scope,
        radius_m=scenario.constants.sensing_radius_m,
        hysteresis_m=scenario.constants.hysteresis_m,
        position_noise_m=sp.position_noise_m,
        dropout_probability=sp.dropout_probability,
        dropout_mode=sp.dropout_mode,
        noise_rng=substream(rng, "sensing.position") if sp.position_noise_m > 0 else None,
        dropout_rng=substream(rng, "sensing.dropout") if sp.dropout_probability > 0 else None,
        compiled=fast_path,
    )
    heading_rng = substream(rng, "sensing.heading") if sp.heading_noise_rad > 0 else None
    seen_hist: deque = deque(maxlen=sp.delay_steps + 1)
    act_delay = scenario.perturbations.actuation.delay_steps
    act_queue: deque = deque()
    zero_cmd = np.zeros((n, 2))
    switch = AvoidanceSwitch(
        goal_xy=(scenario.goal.x_m, scenario.goal.y_m),
        switch_radius_m=scenario.constants.switch_radius_m,
        informed=informed,
    )
    plant.reset()
    keep_adj = n <= ADJACENCY_MAX_N
    rec: dict[str, list] = {k: [] for k in ("t", "pose", "cmd", "cmd_limited", "cmd_applied",
                                             "phi", "collision_avoidance")}
    if keep_adj:
        rec["adjacency"] = []
    else:
        rec["lambda2"] = []
        lam_every = max(1, -(-(steps // log_every + 1) // LAMBDA2_SAMPLES_LARGE_N))
        n_logged = 0
    extra: dict[str, list] = {}
    fault = None
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=steps, unit="step", desc=f"{scenario.name}", leave=False)
    t0 = time.perf_counter()
    for k in range(steps + 1):
        t = k * dt
        pose = plant.pose()
        on = switch.update(pose[:, :2])
        seen_hist.append(pose)
        seen = seen_hist[0]  # the measurement of delay_steps periods ago (or t = 0)
        if heading_rng is not None:
            seen = seen.copy()
            seen[:, 2] = wrap_angle(seen[:, 2] + heading_rng.normal(0.0, sp.heading_noise_rad,
                                                                    n))
        graph = sensing.update(seen[:, :2])
        col = graph.col_mask if on else np.zeros_like(graph.col_mask)
        if graph.rel is None:
            out = law(seen, graph.nbr_idx, graph.nbr_mask, col)
            cmd, phi = out.cmd, out.phi
        else:
            out = control_batch(**_augmented(seen, graph, informed, k_v, k_w, col),
                                params=params, compiled=fast_path)
            cmd, phi = out.cmd[:n], out.phi[:n]
        cmd_lim = limit(cmd)
        act_queue.append(cmd_lim)
        applied = act_queue.popleft() if len(act_queue) > act_delay else zero_cmd
        if k % log_every == 0 or k == steps:
            rec["t"].append(t)
            rec["pose"].append(pose)
            rec["cmd"].append(cmd)
            rec["cmd_limited"].append(cmd_lim)
            rec["cmd_applied"].append(applied)
            rec["phi"].append(phi)
            rec["collision_avoidance"].append(on)
            if keep_adj:
                a = np.zeros((n, n), dtype=bool)
                nb = graph.neighbour_pairs()
                a[nb[:, 0], nb[:, 1]] = True
                rec["adjacency"].append(a)
            else:
                rec["lambda2"].append(algebraic_connectivity(n, graph.neighbour_pairs())
                                      if n_logged % lam_every == 0 or k == steps else np.nan)
                n_logged += 1
            for key, val in plant.record().items():  # fresh arrays (Plant.record)
                extra.setdefault(key, []).append(val)
        if k == steps:
            break
        if not all_finite(applied):
            bad = np.flatnonzero(~np.all(np.isfinite(applied), axis=1)).tolist()
            fault = SimulationError(f"non-finite command for robots {bad}", time_s=t)
            break
        try:
            plant.step(applied)
        except SimulationError as e:
            fault = e
            break
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - t0
    arrays = {k: np.asarray(v) for k, v in rec.items()}
    arrays["collision_avoidance"] = arrays["collision_avoidance"].astype(bool)
    for k, v in extra.items():
        arrays[k] = np.asarray(v)
    if keep_adj:
        arrays["lambda2"] = lambda2_series(arrays["adjacency"].reshape(-1, n, n))
    arrays["informed"] = informed
    arrays["k_v"] = k_v
    arrays["k_w"] = k_w
    arrays["edges"] = scenario.initial_edges().astype(np.int64)
    arrays["body_radius"] = scenario.body_radii()
    arrays["goal"] = np.array([scenario.goal.x_m, scenario.goal.y_m, scenario.goal.theta_rad])
    return Trajectory(arrays=arrays, fault=fault, wall_time_s=wall, fast_path=fast_path)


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
    )
    return m | diag


# ----------------------------------------------------------------------------
# run directory


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temporary file in the same folder, then rename)."""
    _atomic_write_bytes(Path(path), data)


def atomic_write_text(path: Path, text: str) -> None:
    _atomic_write_bytes(Path(path), text.encode())


def atomic_savez(path: Path, arrays: dict[str, np.ndarray]) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, **arrays)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_run_dir(
    out: Path,
    scenario: Scenario,
    traj: Trajectory,
    metrics: dict,
    *,
    backend: str,
    model_xml: str | None = None,
) -> None:
    """Write the run directory (every file atomically)."""
    out = Path(out)
    atomic_write_text(out / "scenario.toml", scenario.to_toml())
    if model_xml is not None:
        atomic_write_text(out / "model.xml", model_xml)
    atomic_savez(out / "trajectory.npz", traj.arrays)
    atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=2) + "\n")
    info = {
        "scenario": scenario.name,
        "backend": backend,
        "seed": scenario.seed,
        "n_robots": scenario.n,
        "status": "ok" if traj.fault is None else "fault",
        "fault": None if traj.fault is None else str(traj.fault),
        "fault_time_s": None if traj.fault is None else traj.fault.time_s,
        "fast_path": bool(traj.fast_path),
        "rendezvous_version": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "perturbations": list(scenario.perturbations.active()),
        "ignored_perturbations": (list(scenario.perturbations.plant_only())
                                  if backend == "kinematic" else []),
    }
    if backend == "mujoco":
        import mujoco

        info["mujoco"] = mujoco.__version__
    atomic_write_text(out / "run.json", json.dumps(info, indent=2) + "\n")


@dataclass
class RunResult:
    run_dir: Path
    metrics: dict
    trajectory: Trajectory


def run(
    scenario: Scenario,
    *,
    backend: str = "mujoco",
    out: Path | str,
    log_every: int = 1,
    progress: bool = False,
    fast_path: bool = True,
) -> RunResult:
    """Run ``scenario`` on ``backend`` and write the run directory ``out``.

    The scenario's ``[backends.<backend>]`` adaptations are applied first
    (:meth:`Scenario.for_backend`); the run directory holds the result.
    ``fast_path=False`` runs the numpy reference of the control law and of the
    MuJoCo plant's loop instead of their compiled twins (run.json says which).

    Raises:
      SimulationError: after writing what was recorded, with ``run_dir`` set.
    """
    if backend not in BACKENDS:
        raise UnknownNameError("backend", backend, BACKENDS)
    scenario = scenario.for_backend(backend)
    rng = np.random.default_rng(scenario.seed)
    plant = make_plant(scenario, backend, rng=rng, fast_path=fast_path)
    traj = simulate(scenario, plant, rng=rng, log_every=log_every, progress=progress,
                    fast_path=fast_path)
    metrics = metrics_of(scenario, traj)
    built = getattr(plant, "built", None)
    xml = built.xml if built is not None else None
    write_run_dir(Path(out), scenario, traj, metrics, backend=backend, model_xml=xml)
    if traj.fault is not None:
        traj.fault.run_dir = Path(out)
        raise traj.fault
    return RunResult(Path(out), metrics, traj)
