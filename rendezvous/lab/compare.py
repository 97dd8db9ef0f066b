"""Comparison harness: several policies, the same K initial configurations each.

``rendezvous compare --policies nf,consensus --episodes K --seed S`` runs every
policy of :mod:`rendezvous.policies` for K episodes on the MuJoCo robots. An
episode is a run: the one closed loop (:func:`rendezvous.run.loop.simulate`, the
pipeline of :mod:`rendezvous.run.pipeline`) with the policy, on the MuJoCo plant
with every perturbation of the scenario, executed by the lab's executor
(:mod:`rendezvous.lab.executor`). Episode e of every policy uses the e-th seed
spawned from S (``numpy.random.SeedSequence(S).spawn(K)``) as the scenario's
seed, and with ``random_init`` (the default here) the random start drawn from
it (:func:`episode_scenario`, the layouts of :func:`rendezvous.env.sample_initial_poses`),
so all policies see the same K starts; without it the scenario's poses. Each
episode is reproduced by ``rendezvous run SCENARIO --policy P --seed SEED`` with
the episode's overrides (``--keep-runs`` keeps its run directory).

Per episode the metrics of ``rendezvous run`` (:mod:`rendezvous.core.metrics` and
:mod:`rendezvous.core.diagnostics`, one vocabulary), plus:

* ``success``: no guarantee broken (``first_broken_guarantee`` empty: rendezvous
  within the tolerance, every initial edge below R, no collision while avoidance
  is on), no NaN and no physics fault;
* ``min_separation_m``: smallest centre distance between two robots over the
  whole run, m;
* ``effort_torque_sq``: mean over robots of the integral of
  tau_L^2 + tau_R^2 over the run (every motor tick), N^2 m^2 s;
* ``mean_sq_action``: mean over steps and robots of |a|^2 for the normalized
  command a = (v / v_max, omega / omega_max), clipped to [-1, 1];
* ``termination``, ``steps``, ``return``: how the dm_control environment would
  have scored it: ``"edge"`` or ``"collision"`` at the first step where it would
  have ended the episode (``"fault"`` for a physics fault, empty: the time
  limit), the steps up to there, and the sum of the environment's rewards
  (:mod:`rendezvous.env.reward`) up to there. The run itself goes on to the time
  limit, so the metrics cover the whole run.

Written to DIR (atomically): ``episodes.csv`` (one row per policy and episode,
with the initial poses), ``summary.csv`` and ``summary.md`` (per policy, means
and standard deviations over episodes), ``compare.png`` (box plots and success
bars) and ``config.json`` (the arguments and versions).
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.metrics import compute_metrics, pair_distances_min
from ..core.stats import format_rate, median_interval, wilson_interval
from ..env.reward import RewardConfig
from ..errors import ScenarioError, SimulationError, real_number
from ..limits import MAX_JOBS, check_workers
from ..policies import check_policy_names
from ..run.loop import atomic_write_text
from ..run.rundir import dumps_json
from ..scenario.files import load_scenario
from ..scenario.spec import Scenario

__all__ = [
    "compare_figure",
    "run_episode_dir",
    "HarnessConfig",
    "EpisodeResult",
    "CompareResult",
    "episode_seeds",
    "run_episode",
    "compare",
    "summarize",
    "format_markdown",
    "write_outputs",
]


@dataclass(frozen=True)
class HarnessConfig:
    """What :func:`compare` runs.

    Attributes:
      policies: policy names (:data:`rendezvous.env.policies.POLICIES`).
      episodes: K >= 1 episodes per policy.
      seed: base seed S >= 0 (episode seeds are spawned from it).
      scenario: shipped scenario name or .toml path.
      overrides: ``key=value`` scenario overrides (as ``--set``).
      time_limit_s: episode length, s; None = the scenario's duration.
      random_init: random initial configurations (else the scenario's poses).
      followers_behind: random layouts with every follower behind the informed
        robot as seen from p* (:class:`rendezvous.env.InitConfig`).
      jobs: worker processes (1 = in this process).
    """

    policies: tuple[str, ...]
    episodes: int
    seed: int = 0
    scenario: str = "paper"
    overrides: tuple[str, ...] = ()
    time_limit_s: float | None = None
    random_init: bool = True
    followers_behind: bool = False
    jobs: int = 1


@dataclass(frozen=True)
class EpisodeResult:
    """One episode of one policy (keys of ``metrics``: :mod:`rendezvous.core.metrics`)."""

    policy: str
    episode: int
    seed: int
    success: bool
    steps: int
    termination: str
    fault: str | None
    metrics: dict
    min_separation_m: float
    effort_torque_sq: float
    mean_sq_action: float
    episode_return: float
    initial_poses: np.ndarray = field(repr=False)


@dataclass(frozen=True)
class CompareResult:
    """Everything :func:`compare` measured.

    ``contact_distance_m``: the largest sum of two body radii (bodies touch
    below it); ``sensing_radius_m``: R (an initial edge breaks at it).
    """

    config: HarnessConfig
    episodes: tuple[EpisodeResult, ...]
    summary: tuple[dict, ...]
    wall_time_s: float
    contact_distance_m: float
    sensing_radius_m: float
    out: Path | None = None


def _check_config(cfg: HarnessConfig) -> HarnessConfig:
    check_policy_names(cfg.policies)
    if not cfg.policies:
        raise ScenarioError("policies", "must name at least one policy")
    if len(set(cfg.policies)) != len(cfg.policies):
        raise ScenarioError("policies", f"must not repeat a name, got {list(cfg.policies)}")
    if isinstance(cfg.episodes, bool) or not isinstance(cfg.episodes, int) or cfg.episodes < 1:
        raise ScenarioError("episodes", f"must be an integer >= 1, got {cfg.episodes!r}")
    if isinstance(cfg.seed, bool) or not isinstance(cfg.seed, int) or cfg.seed < 0:
        raise ScenarioError("seed", f"must be an integer >= 0, got {cfg.seed!r}")
    total = cfg.episodes * len(cfg.policies)
    if total > MAX_JOBS:
        raise ScenarioError("episodes", f"{cfg.episodes:,} episodes x {len(cfg.policies)} "
                                        f"policies = {total:,} episodes; at most {MAX_JOBS:,} "
                                        "(rendezvous.limits.MAX_JOBS)")
    check_workers(cfg.jobs, "jobs")
    if cfg.time_limit_s is not None and not (
            math.isfinite(real_number("time_limit_s", cfg.time_limit_s))
            and cfg.time_limit_s > 0):
        raise ScenarioError("time_limit_s", f"must be a finite number > 0 (s), "
                                            f"got {cfg.time_limit_s!r}")
    return cfg


def episode_seeds(seed: int, episodes: int) -> list[int]:
    """The K episode seeds spawned from ``seed`` (numpy SeedSequence), each < 2**32."""
    return [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(seed).spawn(episodes)]


# ----------------------------------------------------------------------------- one episode


def run_episode(env, policy, *, seed: int, policy_name: str = "", episode: int = 0,
                record: bool = False):
    """Run one episode of ``policy`` on ``env`` from the task re-seeded with ``seed``.

    Args:
      env: an environment from :func:`rendezvous.env.load`.
      policy: ``policy(time_step) -> action``.
      seed: episode seed (initial configuration).
      policy_name, episode: labels of the result.
      record: also return the recorded arrays.

    Returns:
      :class:`EpisodeResult`, or ``(EpisodeResult, arrays)`` with ``record``:
      ``t`` (T,), ``pose`` (T, N, 3), ``cmd`` (T, N, 2), ``collision_avoidance`` (T,),
      ``reward`` (T - 1,).
    """
    task, physics = env.task, env.physics
    sc = task.scenario
    dt = env.control_timestep()
    task.reseed(seed)
    t0 = time.perf_counter()
    ts = env.reset()
    poses = [physics.poses()]
    cmds: list[np.ndarray] = []
    on = [task.avoidance_on]
    rewards: list[float] = []
    sq_action = 0.0
    fault = None
    while not ts.last():
        action = np.asarray(policy(ts), dtype=float)
        try:
            ts = env.step(action)
        except SimulationError as e:
            fault = str(e)
            break
        cmds.append(task.last_command.copy())
        sq_action += float(np.sum(np.clip(action, -1.0, 1.0) ** 2))
        poses.append(physics.poses())
        on.append(task.avoidance_on)
        rewards.append(float(ts.reward))
    wall = time.perf_counter() - t0
    n_steps = len(cmds)
    pose = np.asarray(poses)
    cmd = np.asarray(cmds + [cmds[-1] if cmds else np.zeros((sc.n, 2))])
    t = np.arange(len(pose)) * dt
    metrics = compute_metrics(
        t=t, pose=pose, cmd=cmd, collision_avoidance=np.asarray(on, dtype=bool),
        informed=task.informed, edges=task.initial_edges(), body_radii=task.body_radii,
        goal_xy=task.goal[:2], goal_theta_rad=float(task.goal[2]),
        sensing_radius_m=task.sensing_radius_m,
        rendezvous_tolerance_m=sc.rendezvous_tolerance_m, wall_time_s=wall,
    )
    termination = "fault" if fault is not None else (task.termination_reason or "")
    success = bool(metrics["converged"] and metrics["connectivity_preserved"]
                   and metrics["collisions"] == 0 and not metrics["nan_detected"]
                   and fault is None)
    min_sep = min(pair_distances_min(p[:, :2]) for p in pose)
    result = EpisodeResult(
        policy=policy_name, episode=episode, seed=int(seed), success=success, steps=n_steps,
        termination=termination, fault=fault, metrics=metrics, min_separation_m=float(min_sep),
        effort_torque_sq=float(np.mean(physics.effort())),
        mean_sq_action=sq_action / max(1, n_steps * sc.n),
        episode_return=float(np.sum(rewards)), initial_poses=pose[0].copy(),
    )
    if not record:
        return result
    arrays = {"t": t, "pose": pose, "cmd": cmd, "collision_avoidance": np.asarray(on, bool),
              "reward": np.asarray(rewards)}
    return result, arrays


# ----------------------------------------------------------------------------- many episodes


def episode_scenario(config: HarnessConfig, seed: int) -> Scenario:
    """The scenario of the episode with ``seed``: what ``rendezvous run`` reproduces.

    The scenario with the config's overrides, ``duration_s`` = the time limit and
    ``seed``; with random starts, the robots' poses drawn by
    :func:`rendezvous.env.sample_initial_poses` from ``RandomState(seed)`` (as the
    environment does after ``task.reseed(seed)``) written in as overrides. So
    ``rendezvous run SCENARIO --seed SEED --set ...`` with the same values (the
    episode's ``scenario.toml`` with ``--keep-runs``) gives the same trajectory.
    """
    from ..env import InitConfig, sample_initial_poses

    overrides = list(config.overrides)
    if config.time_limit_s is not None:
        overrides.append(f"duration_s={float(config.time_limit_s)!r}")
    sc = load_scenario(config.scenario, overrides=overrides, seed=seed)
    if not config.random_init:
        return sc
    poses = sample_initial_poses(sc.for_backend("mujoco"), rng=np.random.RandomState(seed),
                                 config=InitConfig(followers_behind=config.followers_behind))
    for i, (x, y, th) in enumerate(poses):
        overrides += [f"robots[{i}].x_m={float(x)!r}", f"robots[{i}].y_m={float(y)!r}",
                      f"robots[{i}].theta_rad={float(th)!r}"]
    return load_scenario(config.scenario, overrides=overrides, seed=seed)


def score_run(scenario: Scenario, arrays: dict, *, reward: RewardConfig | None = None
              ) -> tuple[str, int, float]:
    """(termination, steps, return) of a recorded run, as the environment would score it.

    The episode would end at the first sample where an initial edge reaches R
    (``"edge"``) or two bodies overlap while avoidance is on (``"collision"``);
    the return sums the reward (:mod:`rendezvous.env.reward`) of every step up
    to there.
    """
    from ..env.reward import RewardConfig as _Cfg
    from ..env.reward import reward_terms, termination

    cfg = _Cfg() if reward is None else reward
    pose, on, edges = arrays["pose"], arrays["collision_avoidance"], arrays["edges"]
    total, reason, k = 0.0, "", len(pose) - 1
    for i in range(1, len(pose)):
        r = reward_terms(pose[i], bool(on[i]), edges=edges, scenario=scenario, config=cfg)
        total += r["goal"] * r["heading"] * r["connectivity"] * r["safety"]
        why = termination(pose[i], bool(on[i]), edges=edges, scenario=scenario)
        if why is not None:
            reason, k = why, i
            break
    return reason, k, float(total)


def _episode(job) -> EpisodeResult:
    """One episode (a run of the pipeline on the MuJoCo plant) -> its result."""
    from ..run.loop import make_plant, simulate

    config, name, episode, seed, run_dir = job
    sc = episode_scenario(config, seed).for_backend("mujoco")
    rng = np.random.default_rng(sc.seed)
    plant = make_plant(sc, "mujoco", rng=rng)
    return _episode_result(job, sc, plant, simulate(sc, plant, rng=rng, policy=name))


def run_episode_dir(config: HarnessConfig, policy: str, episode: int, seed: int,
                    run_dir: Path | str) -> EpisodeResult:
    """Episode ``episode`` (seed ``seed``) of ``policy`` run again, as :func:`compare` runs
    it, with its run directory written to ``run_dir`` (what ``rendezvous report`` renders)."""
    return _episode((config, policy, int(episode), int(seed), str(run_dir)))


def _episodes_batched(jobs, *, threads: int | None = None):
    """:func:`_episode` of every job, as batches of worlds (the ``batch`` engine's form)."""
    from .batch import WorldJob, simulate_jobs

    scs = [episode_scenario(job[0], job[3]).for_backend("mujoco") for job in jobs]
    worlds = [WorldJob(sc, "mujoco", job[1]) for sc, job in zip(scs, jobs, strict=True)]
    for i, plant, traj, err in simulate_jobs(worlds, threads=threads):
        if err is not None:
            raise err
        yield _episode_result(jobs[i], scs[i], plant, traj)


_episode.batched = _episodes_batched


def _episode_result(job, sc, plant, traj) -> EpisodeResult:
    from ..run.loop import metrics_of
    from ..run.rundir import write_run_dir

    _config, name, episode, seed, run_dir = job
    metrics = metrics_of(sc, traj)
    if run_dir is not None:
        write_run_dir(Path(run_dir), sc, traj, metrics, backend="mujoco",
                      model_xml=plant.built.xml, policy=name)
    a = traj.arrays
    termination, steps, ret = score_run(sc, a)
    fault = None if traj.fault is None else str(traj.fault)
    if fault is not None:
        termination = "fault"
    lim = np.stack([[p.v_max_mps, p.omega_max_radps] for p in sc.physics()])
    act = np.clip(a["cmd_applied"][1:] / lim[None], -1.0, 1.0)
    success = bool(metrics["first_broken_guarantee"] is None and not metrics["nan_detected"]
                   and fault is None)
    min_sep = min(pair_distances_min(p[:, :2]) for p in a["pose"])
    return EpisodeResult(
        policy=name, episode=episode, seed=int(seed), success=success, steps=steps,
        termination=termination, fault=fault, metrics=metrics, min_separation_m=float(min_sep),
        effort_torque_sq=float(np.mean(plant.effort())),
        mean_sq_action=float(np.mean(np.sum(act ** 2, axis=-1))) if len(act) else 0.0,
        episode_return=ret, initial_poses=a["pose"][0].copy(),
    )


def compare(config: HarnessConfig, *, out: Path | str | None = None,
            progress: bool = True, keep_runs: bool = False, engine: str = "process",
            address: str | None = None, ray_timeout_s: float | None = None) -> CompareResult:
    """Run every policy of ``config`` for its episodes; write the tables to ``out``.

    ``out`` is written as a whole (rendezvous.run.outdir: a previous comparison there
    is replaced when this one is complete, a folder holding anything else is
    refused before anything runs); an interrupted comparison leaves ``out`` as it was.

    Each episode is a run (:func:`rendezvous.run.loop.simulate` with the policy,
    on the MuJoCo plant, every perturbation of the scenario applied), executed by
    the lab's executor (:func:`rendezvous.lab.executor.make_executor`, ``jobs``
    workers, or a Ray cluster), so episode e of policy P is reproduced by
    ``rendezvous run`` with the episode's scenario (:func:`episode_scenario`) and
    ``--policy P``. The jobs go out episode by episode, so a worker that runs
    one episode for several policies builds its model once.

    Args:
      config: what to run.
      out: where the tables go (and, with ``keep_runs``, ``runs/POLICY-EPISODE``).
      progress: a progress bar (rendezvous.run.progress.progress_bar: tqdm on a terminal,
        a line now and then in a log).
      keep_runs: write each episode's run directory.
      engine: ``"process"`` (``jobs`` worker processes), ``"batch"`` (batches of
        worlds on ``jobs`` threads, :mod:`rendezvous.lab.batch`: the same episodes) or
        ``"ray"``; address: the Ray cluster (engine ray; None: ``RAY_ADDRESS``,
        ``ray start`` or a local Ray with ``jobs`` CPUs); ray_timeout_s: the bound on
        joining it and on its silence (:func:`rendezvous.lab.ray_engine.ray_timeout_s`).

    Raises:
      UnknownNameError: a policy name is not known (the message lists them).
      ScenarioError: a bad argument.
      ClusterLost: the Ray cluster stopped answering (nothing is written).
    """
    from ..run.outdir import StagedDir

    cfg = _check_config(config)
    scenario = load_scenario(cfg.scenario, overrides=list(cfg.overrides))
    seeds = episode_seeds(cfg.seed, cfg.episodes)
    if keep_runs and out is None:
        raise ScenarioError("keep_runs", "needs out (where the run directories go)")
    for s in seeds:  # a bad override or layout is found before anything runs
        episode_scenario(cfg, s)
    stage = None if out is None else StagedDir(out, kind="compare")
    try:
        res = _compare(cfg, scenario, seeds, stage, progress=progress, keep_runs=keep_runs,
                       engine=engine, address=address, ray_timeout_s=ray_timeout_s)
        if stage is not None:
            write_outputs(res, stage.path)
            stage.commit()
    except BaseException:
        if stage is not None:
            stage.discard()
        raise
    return res


def _compare(cfg: HarnessConfig, scenario: Scenario, seeds, stage, *, progress: bool,
             keep_runs: bool, engine: str, address: str | None,
             ray_timeout_s: float | None = None) -> CompareResult:
    from ..run.interrupt import check_raised_signal
    from .executor import make_executor

    jobs = [(cfg, name, e, s,
             str(stage.path / "runs" / f"{name}-{e:03d}") if keep_runs else None)
            for e, s in enumerate(seeds) for name in cfg.policies]
    executor = make_executor(engine, workers=cfg.jobs, jobs=len(jobs), address=address,
                             timeout_s=ray_timeout_s)
    if keep_runs:
        executor.check_shared_dir(stage.path / "runs")
    bar = None
    if progress:
        from ..run.progress import progress_bar

        bar = progress_bar(total=len(jobs), unit="episode",
                           desc=f"compare [{executor.workers} CPUs]")
    t0 = time.perf_counter()
    results: list[EpisodeResult] = []
    try:
        for res in executor.map_unordered(_episode, jobs):
            check_raised_signal()  # a stop signal whose exception was lost in an episode
            results.append(res)
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    order = {name: i for i, name in enumerate(cfg.policies)}
    results.sort(key=lambda r: (order[r.policy], r.episode))
    summary = summarize(results, cfg.policies)
    res = CompareResult(cfg, tuple(results), tuple(summary), time.perf_counter() - t0,
                        2.0 * float(scenario.body_radii().max()),
                        scenario.constants.sensing_radius_m, None if stage is None else stage.out)
    return res


# ----------------------------------------------------------------------------- tables


def _stats(values) -> tuple[float | None, float | None, int]:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if not v.size:
        return None, None, 0
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0, int(v.size)


def summarize(results: Sequence[EpisodeResult], policies: Sequence[str]) -> list[dict]:
    """Per-policy summary rows (means, sample standard deviations, rates)."""
    rows = []
    for name in policies:
        rs = [r for r in results if r.policy == name]
        if not rs:
            continue
        m = [r.metrics for r in rs]
        ttr = _stats(x["time_to_rendezvous_s"] for x in m)
        sep = _stats(r.min_separation_m for r in rs)
        fmax = _stats(x["final_max_distance_to_goal_m"] for x in m)
        edge = _stats(x["max_edge_length_m"] for x in m)
        eff = _stats(r.effort_torque_sq for r in rs)
        act = _stats(r.mean_sq_action for r in rs)
        ret = _stats(r.episode_return for r in rs)
        row = {"policy": name, "episodes": len(rs)}
        n = len(rs)
        for key, hits in (("success", [r.success for r in rs]),
                          ("rendezvous", [x["converged"] for x in m]),
                          ("connectivity_kept", [x["connectivity_preserved"] for x in m]),
                          ("collision_free", [x["collisions"] == 0 for x in m]),
                          ("upright", [not x.get("tip_overs") for x in m])):
            k = int(sum(bool(h) for h in hits))
            lo, hi = wilson_interval(k, n)
            row |= {f"{key}_rate": k / n, f"{key}_count": k, f"{key}_ci95_lo": lo,
                    f"{key}_ci95_hi": hi}
        med = median_interval(x["time_to_rendezvous_s"] for x in m)
        rows.append(row | {
            "fault_count": sum(r.fault is not None for r in rs),
            "time_to_rendezvous_s_median": None if med is None else med[0],
            "time_to_rendezvous_s_median_ci95_lo": None if med is None else med[1],
            "time_to_rendezvous_s_median_ci95_hi": None if med is None else med[2],
            "time_to_rendezvous_s_mean": ttr[0],
            "time_to_rendezvous_s_std": ttr[1],
            "time_to_rendezvous_n": ttr[2],
            "final_max_distance_m_mean": fmax[0],
            "final_max_distance_m_std": fmax[1],
            "min_separation_m_mean": sep[0],
            "min_separation_m_std": sep[1],
            "min_separation_m_worst": min(r.min_separation_m for r in rs),
            "max_edge_m_mean": edge[0],
            "max_edge_m_std": edge[1],
            "max_edge_m_worst": max(x["max_edge_length_m"] for x in m),
            "effort_torque_sq_mean": eff[0],
            "effort_torque_sq_std": eff[1],
            "mean_sq_action_mean": act[0],
            "return_mean": ret[0],
            "return_std": ret[1],
            "wall_time_s_mean": float(np.mean([x["wall_time_s"] for x in m])),
        })
    return rows


def _pm(mean, std, fmt: str) -> str:
    if mean is None:
        return "–"
    return f"{mean:{fmt}} ± {std:{fmt}}"


def format_markdown(summary: Sequence[dict]) -> str:
    """The summary as a markdown table (rates: k/n = % [95 % Wilson interval]; means ±
    sample std over episodes).

    Upright: no robot tipped over (``tip_overs``, :mod:`rendezvous.core.diagnostics`).
    Time to rendezvous: median [95 % order-statistics interval] over the episodes
    that reached it (n); min separation:
    over the whole episode; longest edge: of the initial edges; "worst" is the
    extreme over the episodes.
    """
    head = ("| policy | episodes | success | rendezvous | connectivity kept | collision-free "
            "| upright | time to rendezvous (s), median | final max distance to p* (m) "
            "| min separation (m), worst | longest edge (m), worst "
            "| effort ∫\\|τ\\|² dt (N² m² s) | return |")
    lines = [head, "|" + "---|" * 13]
    for r in summary:
        ttr = "–"
        if r["time_to_rendezvous_n"]:
            ttr = (f"{r['time_to_rendezvous_s_median']:.1f} "
                   f"[{r['time_to_rendezvous_s_median_ci95_lo']:.1f}, "
                   f"{r['time_to_rendezvous_s_median_ci95_hi']:.1f}] "
                   f"(n={r['time_to_rendezvous_n']})")
        rate = {k: format_rate(r[f"{k}_count"], r["episodes"])
                for k in ("success", "rendezvous", "connectivity_kept", "collision_free",
                          "upright")}
        lines.append(
            f"| {r['policy']} | {r['episodes']} | {rate['success']} "
            f"| {rate['rendezvous']} | {rate['connectivity_kept']} "
            f"| {rate['collision_free']} | {rate['upright']} | {ttr} "
            f"| {_pm(r['final_max_distance_m_mean'], r['final_max_distance_m_std'], '.2f')} "
            f"| {_pm(r['min_separation_m_mean'], r['min_separation_m_std'], '.3f')}, "
            f"{r['min_separation_m_worst']:.3f} "
            f"| {_pm(r['max_edge_m_mean'], r['max_edge_m_std'], '.2f')}, "
            f"{r['max_edge_m_worst']:.2f} "
            f"| {_pm(r['effort_torque_sq_mean'], r['effort_torque_sq_std'], '.2f')} "
            f"| {_pm(r['return_mean'], r['return_std'], '.0f')} |"
        )
    return "\n".join(lines) + "\n"


def _csv(rows: Sequence[dict]) -> str:
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    return buf.getvalue()


def _episode_rows(results: Sequence[EpisodeResult]) -> list[dict]:
    rows = []
    for r in results:
        row = {"policy": r.policy, "episode": r.episode, "seed": r.seed, "success": r.success,
               "steps": r.steps, "termination": r.termination,
               "min_separation_m": r.min_separation_m, "effort_torque_sq": r.effort_torque_sq,
               "mean_sq_action": r.mean_sq_action, "return": r.episode_return}
        row.update(r.metrics)
        row["initial_poses"] = json.dumps(np.round(r.initial_poses, 6).tolist())
        row["fault"] = r.fault or ""
        rows.append(row)
    return rows


def compare_figure(res: CompareResult):
    """``compare.png`` as a Matplotlib Figure (object API, Agg canvas): success rate with
    its 95 % Wilson interval and k/n per policy, then the distributions of time to
    rendezvous (over the successful episodes), minimum separation, longest initial edge
    and effort. A panel with no value to show says so instead of drawing an empty axis.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    names = list(res.config.policies)
    by = {n: [r for r in res.episodes if r.policy == n] for n in names}
    fig = Figure(figsize=(max(14.0, 5 * (0.55 * len(names) + 0.8)), 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 5)
    x = np.arange(len(names))
    ks = [sum(r.success for r in by[n]) for n in names]
    ns = [len(by[n]) for n in names]
    rates = [k / max(m, 1) for k, m in zip(ks, ns, strict=True)]
    ci = np.array([wilson_interval(k, m) for k, m in zip(ks, ns, strict=True)])
    axes[0].bar(x, rates, color="tab:green",
                yerr=[np.subtract(rates, ci[:, 0]), ci[:, 1] - rates], capsize=3)
    for xi, k, m, hi in zip(x, ks, ns, ci[:, 1], strict=True):
        axes[0].annotate(f"{k}/{m}", (xi, hi), xytext=(0, 3), textcoords="offset points",
                         ha="center", va="bottom", fontsize=7)
    axes[0].set_ylim(0, 1.18)
    axes[0].set_yticks(np.linspace(0.0, 1.0, 6))
    axes[0].set_title("success rate\n(95 % Wilson interval, k/n)")
    panels = [
        ("time to rendezvous (s)\nof the episodes that gathered",
         lambda r: r.metrics["time_to_rendezvous_s"], None, "no episode gathered"),
        ("min separation (m)", lambda r: r.min_separation_m, res.contact_distance_m, None),
        ("longest initial edge (m)", lambda r: r.metrics["max_edge_length_m"],
         res.sensing_radius_m, None),
        ("effort ∫|τ|² dt (N² m² s)",  # none on the kinematic backend: no wheels
         lambda r: r.effort_torque_sq if r.effort_torque_sq > 0 else None, None,
         "no torques (kinematic backend)"),
    ]
    for ax, (title, get, line, empty) in zip(axes[1:], panels, strict=True):
        data = [[v for v in (get(r) for r in by[n]) if v is not None] for n in names]
        ax.set_title(title)
        if not any(data):
            ax.set_yticks([])
            ax.text(0.5, 0.5, empty or "no values", transform=ax.transAxes, ha="center",
                    va="center", fontsize=9, color="0.35")
            continue
        ax.boxplot([d if d else [np.nan] for d in data], positions=x, widths=0.6)
        if line is not None:
            ax.axhline(line, color="tab:red", ls="--", lw=1)
        if title.startswith("effort"):
            ax.set_yscale("log")
    for ax in axes:
        ax.set_xticks(x, names, rotation=90)
        ax.set_xlim(-0.6, len(names) - 0.4)
        ax.grid(alpha=0.3, axis="y")
    cfg = res.config
    starts = ("scenario poses" if not cfg.random_init else
              "random starts, followers behind" if cfg.followers_behind else "random starts")
    fig.suptitle(f"{cfg.scenario}: {cfg.episodes} episodes per policy, {starts}, seed {cfg.seed}"
                 " (dashed: bodies touch / R)")
    return fig


def _figure(res: CompareResult, path: Path) -> None:
    fig = compare_figure(res)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    _atomic_bytes(path, buf.getvalue())


def _atomic_bytes(path: Path, data: bytes) -> None:
    from ..run.loop import atomic_write_bytes

    atomic_write_bytes(path, data)


def write_outputs(res: CompareResult, out: Path) -> list[Path]:
    """Write episodes.csv, summary.csv, summary.md, compare.png, config.json to ``out``."""
    import dataclasses

    import mujoco

    from .. import __version__

    out = Path(out)
    paths = [out / "episodes.csv", out / "summary.csv", out / "summary.md", out / "compare.png",
             out / "config.json"]
    atomic_write_text(paths[0], _csv(_episode_rows(res.episodes)))
    atomic_write_text(paths[1], _csv(list(res.summary)))
    atomic_write_text(paths[2], format_markdown(res.summary))
    _figure(res, paths[3])
    info = dataclasses.asdict(res.config) | {
        "episode_seeds": episode_seeds(res.config.seed, res.config.episodes),
        "wall_time_s": res.wall_time_s,
        "rendezvous_version": __version__,
        "mujoco": mujoco.__version__,
        "numpy": np.__version__,
    }
    atomic_write_text(paths[4], dumps_json(info))
    return paths
