"""Baseline policies: consensus, barrier certificates, uniform random commands.

Each is a class over a :class:`~rendezvous.policies.base.Team` whose instances map
an :class:`~rendezvous.policies.base.Observation` to (v, omega) before the robots'
limits (the pipeline applies them). The decentralized ones read, for robot i,
row i of the local view only. Numpy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core import portable as pm
from ..core.kinematics import wrap_angle
from ..core.tension import tension_weight
from ..errors import ScenarioError, real_number
from .base import Observation, PolicyOutput, Team

__all__ = ["ConsensusConfig", "Consensus", "BarrierConfig", "Barrier", "UniformRandom",
           "offset_point_to_unicycle", "TENSION_CAP"]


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
    alpha = wrap_angle(pm.arctan2(vec[:, 1], vec[:, 0]) - heading)
    v = k_v * dist * pm.cos(alpha)
    w = k_w * alpha
    moving = dist > stop
    return np.stack([np.where(moving, v, 0.0), np.where(moving, w, 0.0)], axis=1)


class Consensus:
    """Plain baseline: go-to-goal for informed robots, centroid of sensed robots for followers.

    Informed robot i: target p* (``goal_rel``). Follower i: target the mean of the
    relative positions of the robots it senses (stops when it senses none). Then
    the unicycle go-to-point law v = k_v |e| cos(alpha), omega = k_w alpha. No
    connectivity or collision terms (decentralized: row i of the local view).
    """

    name = "consensus"
    senses_informed = False

    def __init__(self, team: Team, *, config: ConsensusConfig | None = None):
        self.team = team
        self.config = ConsensusConfig() if config is None else config

    def reset(self) -> None:
        pass

    def __call__(self, obs: Observation) -> PolicyOutput:
        cfg, informed = self.config, self.team.informed
        view = obs.local()
        mask = view.mask.astype(float)
        cnt = mask.sum(axis=1)
        target = np.einsum("ik,ikj->ij", mask, view.rel) / np.maximum(cnt, 1.0)[:, None]
        target[informed] = view.goal_rel[informed, :2]
        cmd = _go_to(target, view.heading, cfg.k_v, cfg.k_w, cfg.stop_radius_m)
        cmd[(cnt == 0) & ~informed] = 0.0
        return PolicyOutput(cmd)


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


def _check_barrier_config(cfg: BarrierConfig, team: Team) -> BarrierConfig:
    for name in ("offset_m", "k_goal", "k_consensus", "safety_distance_m",
                 "connectivity_margin_m", "gamma", "stop_radius_m"):
        value = real_number(f"config.{name}", getattr(cfg, name))
        if not (math.isfinite(value) and value > 0.0):
            raise ScenarioError(f"config.{name}", f"must be a finite number > 0, got {value!r}")
    contact = 2.0 * float(team.body_radius_m.max()) + cfg.offset_m
    if cfg.safety_distance_m <= contact:
        raise ScenarioError("config.safety_distance_m",
                            f"must exceed the sum of body radii plus offset_m = {contact:g} m, "
                            f"got {cfg.safety_distance_m!r}")
    reach = team.sensing_radius_m - cfg.offset_m - cfg.connectivity_margin_m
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


TENSION_CAP = 0.95
"""The edge length at which the tension weight stops growing, as a fraction of R: a
sampled robot can measure an edge at or past R (hysteresis), where w is infinite or
negative, so the weight is held at w(0.95 R) = 420 / R there."""


def offset_point_to_unicycle(u: np.ndarray, h: np.ndarray, offset_m: float) -> np.ndarray:
    """(N, 2) (v, omega) that move the offset point p + l h with velocity ``u`` (N, 2).

    The near-identity diffeomorphism of the offset point p~ = p + l (cos theta, sin theta):
    p~_dot = v h + l omega h_perp, so v = h . u and omega = h_perp . u / l, with
    h = (cos theta, sin theta) (``h``, (N, 2)) and h_perp = (-sin theta, cos theta).
    """
    v = np.einsum("ij,ij->i", h, u)
    w = (-h[:, 1] * u[:, 0] + h[:, 0] * u[:, 1]) / offset_m
    return np.stack([v, w], axis=1)


def _tension(d: np.ndarray, radius: float) -> np.ndarray:
    """Edge-tension weight (2R - d) / (R - d)^2 of Ji and Egerstedt (2007), d capped at 0.95 R."""
    return tension_weight(np.minimum(d, TENSION_CAP * radius), radius)


class Barrier:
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
    omega = (-sin theta_i, cos theta_i) . u_i / l, (the pipeline then applies the
    robots' limits, one common factor, which keeps the direction of u_i). Numpy only.
    """

    name = "barrier"
    senses_informed = True

    def __init__(self, team: Team, *, config: BarrierConfig | None = None):
        self.team = team
        self.config = _check_barrier_config(BarrierConfig() if config is None else config, team)

    def reset(self) -> None:
        pass

    def __call__(self, obs: Observation) -> PolicyOutput:
        cfg, team = self.config, self.team
        informed, v_max = team.informed, team.v_max_mps
        l_off = cfg.offset_m
        big_r = team.sensing_radius_m
        ds2 = cfg.safety_distance_m ** 2
        rc2 = (big_r - l_off - cfg.connectivity_margin_m) ** 2
        view = obs.local()
        th = view.heading
        h = np.stack([pm.cos(th), pm.sin(th)], axis=1)
        mask = view.mask
        rel = view.rel - l_off * h[:, None, :]  # p_j - p~_i
        dist = np.linalg.norm(rel, axis=-1)
        weight = np.where(mask, _tension(dist, big_r), 0.0)  # (N, K)
        u0 = cfg.k_consensus * np.einsum("ik,ikj->ij", weight, rel) \
            / np.maximum(weight.sum(axis=1), 1e-300)[:, None]
        goal = view.goal_rel[:, :2] - l_off * h  # p* - p~_i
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
        return PolicyOutput(offset_point_to_unicycle(u, h, l_off))


class UniformRandom:
    """Commands uniform in [-v_max, v_max] x [-omega_max, omega_max], from a seeded Generator.

    Args:
      team: the team (its limits).
      rng: the ``numpy.random.Generator`` the commands are drawn from (the run's
        stream ``policy.random``).
    """

    name = "random"
    senses_informed = False

    def __init__(self, team: Team, *, rng: np.random.Generator):
        self.team = team
        self.rng = rng

    def reset(self) -> None:
        pass

    def __call__(self, obs: Observation) -> PolicyOutput:
        n = self.team.n
        u = self.rng.uniform(-1.0, 1.0, size=(n, 2))
        return PolicyOutput(u * np.stack([self.team.v_max_mps, self.team.omega_max_radps], 1))
