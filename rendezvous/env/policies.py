"""Policies for the rendezvous environment: ``policy(time_step) -> action``.

Each factory takes the environment from :func:`rendezvous.env.load` (it reads
the task's scenario, limits and action mode, never the simulator state) and
returns a callable that maps a ``dm_env.TimeStep`` to an (N, 2) action. A
policy is reset by a FIRST time step. The decentralized ones read, for robot
i, row i of the ``"local"`` observation only (vectorized over the rows).

=============  ==================================================================
``nf``         the paper's navigation-function law (Kan et al.) through
               :func:`rendezvous.core.control.control_batch` with the scenario's
               gains, sensing (hysteresis, topology, collision scope) and command
               limits, exactly as ``rendezvous run`` (decentralized).
``consensus``  plain baseline: the informed robots go to p* with a go-to-goal
               unicycle law; followers drive toward the mean position of the
               robots they sense; no connectivity or collision terms
               (decentralized).
``barrier``    single-integrator consensus with safety barrier certificates
               (Wang, Ames, Egerstedt 2017) and connectivity barriers, mapped to
               the unicycle through a near-identity offset point
               (decentralized).
``random``     seeded uniform actions in [-1, 1].
=============  ==================================================================
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import dm_env
import numpy as np

from ..core.control import control_batch
from ..core.kinematics import limit_commands, wrap_angle
from ..core.sensing import AvoidanceSwitch, Sensing
from ..errors import ScenarioError, UnknownNameError

__all__ = [
    "Policy",
    "POLICIES",
    "make_policy",
    "nf_policy",
    "consensus_policy",
    "barrier_policy",
    "random_policy",
    "ConsensusConfig",
    "BarrierConfig",
]

Policy = Callable[[dm_env.TimeStep], np.ndarray]


def _task(env):
    task = getattr(env, "task", None)
    if task is None or not hasattr(task, "command_to_action"):
        raise ScenarioError("env", "must be an environment from rendezvous.env.load")
    return task


def _check_local(env, name: str):
    task = _task(env)
    if task.observation_mode != "local":
        raise ScenarioError("observation", f"the {name!r} policy is decentralized and reads the "
                                           f"'local' observation; load(observation='local')")
    return task


def _to_action(cmd: np.ndarray, env) -> np.ndarray:
    return env.task.command_to_action(cmd, env.physics)


# ----------------------------------------------------------------------------- nf


def nf_policy(env) -> Policy:
    """The paper's navigation-function controller (as ``rendezvous run``).

    With the ``"local"`` observation (decentralized): each follower's law is
    evaluated from its own frame, at the origin, with its sensed robots at
    ``neighbour_rel`` (N_i = ``neighbour_in_set``; B_ij over N_i or over every
    sensed robot by the scenario's ``collision_scope``, and only while the
    broadcast ``collision_avoidance`` bit is 1); each informed robot's from its
    position p* - ``goal_rel``. All robots go through one
    :func:`~rendezvous.core.control.control_batch` call (own frames and neighbour
    copies stacked as rows), then :func:`~rendezvous.core.kinematics.limit_commands`
    with the scenario's limits, then the normalization of the action mode.

    With the ``"global"`` observation: the policy runs its own
    :class:`~rendezvous.core.sensing.Sensing` and
    :class:`~rendezvous.core.sensing.AvoidanceSwitch` on ``poses``, exactly the
    runner's loop (a centralized simulation of the decentralized law).
    """
    task = _task(env)
    sc = task.scenario
    n = sc.n
    informed = sc.informed()
    k_v, k_w = sc.k_v(), sc.k_w()
    params = sc.control_params()
    limits = sc.command_limits()
    goal_xy = np.array([sc.goal.x_m, sc.goal.y_m])
    scope_all = sc.collision_scope == "sensed"

    if task.observation_mode == "global":
        sensing = Sensing(n=n, informed=informed, topology=sc.topology,
                          tree_pairs=sc.tree_pairs(), collision_scope=sc.collision_scope,
                          radius_m=sc.constants.sensing_radius_m,
                          hysteresis_m=sc.constants.hysteresis_m)
        switch = AvoidanceSwitch(goal_xy=goal_xy, switch_radius_m=sc.constants.switch_radius_m,
                                 informed=informed)

        def policy_global(time_step: dm_env.TimeStep) -> np.ndarray:
            if time_step.first():
                sensing.reset()
                switch.reset()
            pose = np.asarray(time_step.observation["poses"], dtype=float)
            on = switch.update(pose[:, :2])
            graph = sensing.update(pose[:, :2])
            col = graph.col_mask if on else np.zeros_like(graph.col_mask)
            out = control_batch(pose, informed=informed, nbr_idx=graph.nbr_idx,
                                nbr_mask=graph.nbr_mask, col_mask=col, k_v=k_v, k_w=k_w,
                                params=params)
            return _to_action(limit_commands(out.cmd, limits), env)

        return policy_global

    k = task.max_neighbours
    rows = n + n * k
    aug_informed = np.zeros(rows, dtype=bool)
    aug_informed[:n] = informed
    aug_kv = np.concatenate([k_v, np.ones(n * k)])
    aug_kw = np.concatenate([k_w, np.ones(n * k)])
    nbr_rows = n + np.arange(n * k).reshape(n, k)
    aug_idx = np.concatenate([nbr_rows, np.repeat(np.arange(n, rows)[:, None], k, axis=1)])
    no_mask = np.zeros((n * k, k), dtype=bool)

    def policy_local(time_step: dm_env.TimeStep) -> np.ndarray:
        obs = time_step.observation
        heading = np.asarray(obs["heading"], dtype=float)
        rel = np.asarray(obs["neighbour_rel"], dtype=float)  # (N, K, 2)
        sensed = np.asarray(obs["neighbour_mask"]) > 0.5
        in_set = np.asarray(obs["neighbour_in_set"]) > 0.5
        on = np.asarray(obs["collision_avoidance"]) > 0.5  # (N,)
        own = np.zeros((n, 2))  # each follower at the origin of its own frame
        own[informed] = goal_xy[None, :] - np.asarray(obs["goal_rel"], dtype=float)[informed, :2]
        pose = np.zeros((rows, 3))
        pose[:n, :2] = own
        pose[:n, 2] = heading
        pose[n:, :2] = (own[:, None, :] + rel).reshape(n * k, 2)
        col = (sensed if scope_all else in_set) & on[:, None]
        out = control_batch(
            pose, informed=aug_informed, nbr_idx=aug_idx,
            nbr_mask=np.concatenate([in_set, no_mask]), col_mask=np.concatenate([col, no_mask]),
            k_v=aug_kv, k_w=aug_kw, params=params,
        )
        return _to_action(limit_commands(out.cmd[:n], limits), env)

    return policy_local


# ----------------------------------------------------------------------------- consensus


@dataclass(frozen=True)
class ConsensusConfig:
    """Gains of the consensus baseline.

    Attributes:
      k_v: linear gain, 1/s (v = k_v |e| cos(alpha), e the vector to the target).
      k_w: angular gain, 1/s (omega = k_w alpha, alpha the bearing error).
      stop_radius_m: a robot closer than this to its target stops, m.
    """

    k_v: float = 1.0
    k_w: float = 2.0
    stop_radius_m: float = 0.02


def _go_to(vec: np.ndarray, heading: np.ndarray, k_v: float, k_w: float,
           stop: float) -> np.ndarray:
    """Unicycle go-to-point law: (N, 2) (v, omega) toward ``vec`` (N, 2) (world axes)."""
    dist = np.linalg.norm(vec, axis=1)
    alpha = wrap_angle(np.arctan2(vec[:, 1], vec[:, 0]) - heading)
    v = k_v * dist * np.cos(alpha)
    w = k_w * alpha
    moving = dist > stop
    return np.stack([np.where(moving, v, 0.0), np.where(moving, w, 0.0)], axis=1)


def consensus_policy(env, *, config: ConsensusConfig | None = None) -> Policy:
    """Plain baseline: go-to-goal for informed robots, centroid of sensed robots for followers.

    Informed robot i: target p* (``goal_rel``). Follower i: target the mean of
    ``neighbour_rel`` over its sensed robots (stops when it senses none). Then
    the unicycle go-to-point law v = k_v |e| cos(alpha), omega = k_w alpha and
    the scenario's command limits. No connectivity or collision terms.
    """
    task = _check_local(env, "consensus")
    cfg = ConsensusConfig() if config is None else config
    limits = task.scenario.command_limits()
    informed = task.informed

    def policy(time_step: dm_env.TimeStep) -> np.ndarray:
        obs = time_step.observation
        mask = np.asarray(obs["neighbour_mask"], dtype=float)
        rel = np.asarray(obs["neighbour_rel"], dtype=float)
        cnt = mask.sum(axis=1)
        target = np.einsum("ik,ikj->ij", mask, rel) / np.maximum(cnt, 1.0)[:, None]
        target[informed] = np.asarray(obs["goal_rel"], dtype=float)[informed, :2]
        cmd = _go_to(target, np.asarray(obs["heading"], dtype=float), cfg.k_v, cfg.k_w,
                     cfg.stop_radius_m)
        cmd[(cnt == 0) & ~informed] = 0.0
        return _to_action(limit_commands(cmd, limits), env)

    return policy


# ----------------------------------------------------------------------------- barrier


@dataclass(frozen=True)
class BarrierConfig:
    """Parameters of the barrier-certificate policy.

    Attributes:
      offset_m: l, distance of the controlled point ahead of the axle, m.
      k_goal: informed robots' single-integrator gain toward p*, 1/s.
      k_consensus: followers' (tension-weighted) consensus gain, 1/s.
      safety_distance_m: D_s, the barrier keeps |p~_i - p_j| >= D_s, m; it must
        exceed the sum of body radii plus l.
      connectivity_margin_m: the connectivity barrier keeps |p~_i - p_j| <=
        R - l - margin for every sensed robot j, m.
      gamma: barrier gain, 1/s (class-K function gamma h).
      stop_radius_m: informed robots stop within this distance of p*, m.
    """

    offset_m: float = 0.05
    k_goal: float = 1.0
    k_consensus: float = 4.0
    safety_distance_m: float = 0.32
    connectivity_margin_m: float = 0.15
    gamma: float = 5.0
    stop_radius_m: float = 0.02


def _check_barrier_config(cfg: BarrierConfig, task) -> BarrierConfig:
    for name in ("offset_m", "k_goal", "k_consensus", "safety_distance_m",
                 "connectivity_margin_m", "gamma", "stop_radius_m"):
        value = getattr(cfg, name)
        if not (math.isfinite(value) and value > 0.0):
            raise ScenarioError(f"config.{name}", f"must be a finite number > 0, got {value!r}")
    contact = 2.0 * float(task.body_radii.max()) + cfg.offset_m
    if cfg.safety_distance_m <= contact:
        raise ScenarioError("config.safety_distance_m",
                            f"must exceed the sum of body radii plus offset_m = {contact:g} m, "
                            f"got {cfg.safety_distance_m!r}")
    reach = task.sensing_radius_m - cfg.offset_m - cfg.connectivity_margin_m
    if reach <= cfg.safety_distance_m:
        raise ScenarioError("config.connectivity_margin_m",
                            f"R - offset_m - connectivity_margin_m = {reach:g} m must exceed "
                            f"safety_distance_m = {cfg.safety_distance_m:g} m")
    return cfg


def _qp_plane(u0: np.ndarray, a: np.ndarray, b: np.ndarray, active: np.ndarray) -> np.ndarray:
    """argmin |u - u0|^2 s.t. a_c . u <= b_c (active c), per row, exactly, for u in the plane.

    In two dimensions the optimum has at most two active constraints (in
    general position), so it is u0 itself, the projection of u0 onto one
    constraint line, or the intersection of two lines: every candidate is in
    closed form, and the solution is the feasible candidate nearest to u0.
    When no candidate is feasible (the constraints conflict) the candidate with
    the smallest worst violation is returned.

    Args:
      u0: (N, 2) nominal inputs.
      a: (N, C, 2) constraint normals.
      b: (N, C) bounds.
      active: (N, C) bool, constraint is present.

    Returns:
      (N, 2) the inputs.
    """
    n, c = active.shape
    if not active.any():
        return u0.copy()
    a = np.where(active[..., None], a, 0.0)
    b = np.where(active, b, 0.0)
    aa = np.einsum("ncj,ncj->nc", a, a)
    ok1 = active & (aa > 0.0)
    lam = (np.einsum("ncj,nj->nc", a, u0) - b) / np.where(ok1, aa, 1.0)
    single = u0[:, None, :] - lam[..., None] * a  # (N, C, 2)
    i1, i2 = np.triu_indices(c, k=1)
    a1, a2 = a[:, i1], a[:, i2]  # (N, P, 2)
    det = a1[..., 0] * a2[..., 1] - a1[..., 1] * a2[..., 0]
    ok2 = ok1[:, i1] & ok1[:, i2] & (np.abs(det) > 1e-12 * np.sqrt(aa[:, i1] * aa[:, i2]))
    det = np.where(ok2, det, 1.0)
    b1, b2 = b[:, i1], b[:, i2]
    vertex = np.stack([(b1 * a2[..., 1] - b2 * a1[..., 1]) / det,
                       (a1[..., 0] * b2 - a2[..., 0] * b1) / det], axis=-1)
    cand = np.concatenate([u0[:, None, :], single, vertex], axis=1)  # (N, 1 + C + P, 2)
    valid = np.concatenate([np.ones((n, 1), bool), ok1, ok2], axis=1)
    viol = np.einsum("ncj,nkj->nkc", a, cand) - b[:, None, :]  # (N, cand, C)
    worst = np.where(active[:, None, :], viol, -np.inf).max(axis=2)
    feasible = valid & (worst <= 1e-9 * (1.0 + np.abs(b).max(axis=1, keepdims=True)))
    cost = np.sum((cand - u0[:, None, :]) ** 2, axis=-1)
    cost = np.where(feasible, cost, np.inf)
    best = np.argmin(cost, axis=1)
    none = ~feasible.any(axis=1)
    if none.any():
        best = np.where(none, np.argmin(np.where(valid, worst, np.inf), axis=1), best)
    return cand[np.arange(n), best]


def _tension(d: np.ndarray, radius: float) -> np.ndarray:
    """Edge-tension weight (2R - d) / (R - d)^2 of Ji and Egerstedt (2007), d capped at 0.95 R."""
    d = np.minimum(d, 0.95 * radius)
    return (2.0 * radius - d) / (radius - d) ** 2


def barrier_policy(env, *, config: BarrierConfig | None = None) -> Policy:
    """Consensus with safety and connectivity barrier certificates (decentralized).

    After L. Wang, A. D. Ames, M. Egerstedt, "Safety barrier certificates for
    collisions-free multirobot systems", IEEE Transactions on Robotics 33(3),
    661-674, 2017 (collision barriers, each robot taking half of every pairwise
    constraint), with the connectivity barriers of L. Wang, A. D. Ames,
    M. Egerstedt, "Multi-objective compositions for collision-free connectivity
    maintenance in teams of mobile robots", IEEE CDC 2016.

    Robot i controls its offset point p~_i = p_i + l (cos theta_i, sin theta_i)
    as a single integrator u_i. Nominal input: informed robots k_goal (p* - p~_i);
    followers k_consensus times the mean of (p_j - p~_i) over the sensed robots
    weighted by the edge tension w(d) = (2R - d) / (R - d)^2 of M. Ji and
    M. Egerstedt, "Distributed coordination control of multiagent systems while
    preserving connectedness", IEEE Transactions on Robotics 23(4), 2007 (far
    neighbours pull hardest, so followers keep up with the informed robot;
    plain averaging jams the team: the followers behind outvote the leader);
    neighbours' headings are not sensed, so p_j is their centre. Both nominal
    inputs are capped at v_max. Each sensed
    robot j adds, with h_s = |p~_i - p_j|^2 - D_s^2 and
    h_c = (R - l - margin)^2 - |p~_i - p_j|^2, the constraints

        -2 (p~_i - p_j) . u_i <= (gamma / 2) h_s        (collision)
         2 (p~_i - p_j) . u_i <= (gamma / 2) h_c        (connectivity)

    and u_i is the input nearest to the nominal one that meets them (a QP per
    robot in the plane, solved exactly in closed form: :func:`_qp_plane`), then
    scaled to |u_i| <= v_max (which keeps the constraints, whose bounds are >= 0
    inside the safe set). The offset point maps to the
    unicycle by the near-identity diffeomorphism v = h_i . u_i,
    omega = (-sin theta_i, cos theta_i) . u_i / l, then the scenario's command
    limits (one common factor, which keeps the direction of u_i). Numpy only.
    """
    task = _check_local(env, "barrier")
    cfg = _check_barrier_config(BarrierConfig() if config is None else config, task)
    limits = task.scenario.command_limits()
    informed = task.informed
    v_max = task.v_max
    l_off = cfg.offset_m
    big_r = task.sensing_radius_m
    ds2 = cfg.safety_distance_m ** 2
    rc2 = (task.sensing_radius_m - l_off - cfg.connectivity_margin_m) ** 2

    def policy(time_step: dm_env.TimeStep) -> np.ndarray:
        obs = time_step.observation
        th = np.asarray(obs["heading"], dtype=float)
        h = np.stack([np.cos(th), np.sin(th)], axis=1)
        mask = np.asarray(obs["neighbour_mask"]) > 0.5
        rel = np.asarray(obs["neighbour_rel"], dtype=float) - l_off * h[:, None, :]  # p_j - p~_i
        dist = np.linalg.norm(rel, axis=-1)
        weight = np.where(mask, _tension(dist, big_r), 0.0)  # (N, K)
        u0 = cfg.k_consensus * np.einsum("ik,ikj->ij", weight, rel) \
            / np.maximum(weight.sum(axis=1), 1e-300)[:, None]
        goal = np.asarray(obs["goal_rel"], dtype=float)[:, :2] - l_off * h  # p* - p~_i
        far = np.linalg.norm(goal, axis=1) > cfg.stop_radius_m
        u0[informed] = np.where(far[informed, None], cfg.k_goal * goal[informed], 0.0)
        speed = np.linalg.norm(u0, axis=1)
        u0 *= np.minimum(1.0, v_max / np.maximum(speed, 1e-300))[:, None]
        diff = -rel  # p~_i - p_j
        d2 = np.einsum("ikj,ikj->ik", diff, diff)
        a = np.concatenate([-2.0 * diff, 2.0 * diff], axis=1)
        b = np.concatenate([0.5 * cfg.gamma * (d2 - ds2), 0.5 * cfg.gamma * (rc2 - d2)], axis=1)
        u = _qp_plane(u0, a, b, np.concatenate([mask, mask], axis=1))
        speed = np.linalg.norm(u, axis=1)
        u *= np.minimum(1.0, v_max / np.maximum(speed, 1e-300))[:, None]
        v = np.einsum("ij,ij->i", h, u)
        w = (-h[:, 1] * u[:, 0] + h[:, 0] * u[:, 1]) / l_off
        return _to_action(limit_commands(np.stack([v, w], axis=1), limits), env)

    return policy


# ----------------------------------------------------------------------------- random


def random_policy(env, *, seed: int | None = 0) -> Policy:
    """Uniform actions in [-1, 1] from ``numpy.random.default_rng(seed)``.

    The stream runs on across episodes; make a new policy for a repeatable episode.
    """
    spec = env.action_spec()
    rng = np.random.default_rng(seed)

    def policy(time_step: dm_env.TimeStep) -> np.ndarray:
        return rng.uniform(spec.minimum, spec.maximum, size=spec.shape)

    return policy


# ----------------------------------------------------------------------------- registry


POLICIES: dict[str, Callable[..., Policy]] = {
    "nf": nf_policy,
    "consensus": consensus_policy,
    "barrier": barrier_policy,
    "random": random_policy,
}
"""Policy factories by name (``rendezvous compare --policies``)."""


def check_policy_names(names) -> list[str]:
    """The names, each checked against :data:`POLICIES` (raises UnknownNameError)."""
    names = list(names)
    for name in names:
        if name not in POLICIES:
            raise UnknownNameError("policy", name, POLICIES)
    return names


def make_policy(name: str, env, *, seed: int | None = 0) -> Policy:
    """The policy ``name`` for ``env``; ``seed`` is used by ``random`` only.

    Raises:
      UnknownNameError: ``name`` is not one of :data:`POLICIES` (lists them).
    """
    check_policy_names([name])
    if name == "random":
        return random_policy(env, seed=seed)
    return POLICIES[name](env)
