"""The task's reward and termination as plain functions of one instant.

Shared by the dm_control task (:class:`rendezvous.env.RendezvousTask`) and the
comparisons (:mod:`rendezvous.lab.compare`, which score recorded runs with the
same terms). Formula (the env module docstring has the rationale)::

    r = r_goal * r_heading * r_connect * r_safe
    r_goal    = mean_i tolerance(|p_i - p*|, bounds=(0, tol), margin=goal_margin,
                                 sigmoid="reciprocal", value_at_margin=0.1)
    r_heading = 1 - w_h (1 - mean_{i informed} (1 + cos(theta_i - theta*)) / 2)
    r_connect = clip((R - l_max) / m_c, 0, 1)    l_max: longest initial edge
    r_safe    = clip(min_{i<j} (d_ij - rho_i - rho_j) / m_s, 0, 1)   while
                                                  avoidance is on, else 1

Per robot (:func:`agent_reward_terms`, the multi-agent environments), each team
term splits into robot i's share so that the team term is recovered exactly::

    goal_i         = tolerance(|p_i - p*|, ...)           r_goal    = mean_i goal_i
    heading_i      = 1 - w_h (1 - (1 + cos(theta_i - theta*)) / 2) for informed i,
                     1 for followers                      r_heading = mean_{informed} heading_i
    connectivity_i = clip((R - l_i) / m_c, 0, 1), l_i the longest initial edge at i
                     (either end; 1 without one)          r_connect = min_i connectivity_i
    safety_i       = clip(min_{j != i} (d_ij - rho_i - rho_j) / m_s, 0, 1) while
                     avoidance is on, else 1              r_safe    = min_i safety_i

:func:`agent_rewards` gives every robot the team reward (``sharing="team"``, the
default: a cooperative task) or its own product goal_i heading_i connectivity_i
safety_i (``sharing="individual"``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from dm_control.utils import rewards

from ..core import portable as pm

__all__ = ["RewardConfig", "REWARD_SHARING", "longest_edge", "min_clearance", "reward_terms",
           "termination", "agent_reward_terms", "agent_rewards"]

REWARD_SHARING = ("team", "individual")


@dataclass(frozen=True)
class RewardConfig:
    """Shape of the reward (formula in the module docstring).

    Attributes:
      goal_margin_m: distance beyond the rendezvous tolerance at which the goal
        term is ``value_at_margin``, m; None = the scenario's R_r.
      value_at_margin: goal term at ``goal_margin_m``, in (0, 1).
      heading_weight: w_h in [0, 1]: how much a wrong informed heading removes.
      connectivity_margin_m: m_c > 0, m.
      collision_margin_m: m_s > 0, m.
    """

    goal_margin_m: float | None = None
    value_at_margin: float = 0.1
    heading_weight: float = 0.5
    connectivity_margin_m: float = 0.2
    collision_margin_m: float = 0.05


def longest_edge(pose: np.ndarray, edges: np.ndarray) -> float:
    """Longest of the (E, 2) edges at ``pose`` (N, 3), m (0 without edges)."""
    if not len(edges):
        return 0.0
    return float(np.max(np.linalg.norm(pose[edges[:, 0], :2] - pose[edges[:, 1], :2], axis=1)))


def min_clearance(pose: np.ndarray, body_radii: np.ndarray) -> float:
    """Smallest gap between two bodies, d_ij - rho_i - rho_j, m (inf for one robot)."""
    n = len(pose)
    if n < 2:
        return math.inf
    p = pose[:, :2]
    d = np.sqrt(np.sum((p[:, None] - p[None]) ** 2, axis=-1))
    gap = d - (body_radii[:, None] + body_radii[None, :])
    gap[np.diag_indices(n)] = np.inf
    return float(gap.min())


def reward_terms(pose: np.ndarray, avoidance_on: bool, *, edges: np.ndarray, scenario,
                 config: RewardConfig) -> dict[str, float]:
    """The four terms of the reward at ``pose`` (N, 3), each in [0, 1]."""
    sc, cfg = scenario, config
    goal_xy = np.array([sc.goal.x_m, sc.goal.y_m])
    informed = sc.informed()
    dist = np.linalg.norm(pose[:, :2] - goal_xy[None, :], axis=1)
    margin = sc.constants.rendezvous_radius_m if cfg.goal_margin_m is None \
        else cfg.goal_margin_m
    goal = float(np.mean(rewards.tolerance(
        dist, bounds=(0.0, sc.rendezvous_tolerance_m), margin=margin, sigmoid="reciprocal",
        value_at_margin=cfg.value_at_margin)))
    align = np.mean((1.0 + pm.cos(pose[informed, 2] - sc.goal.theta_rad)) / 2.0)
    heading = float(1.0 - cfg.heading_weight * (1.0 - align))
    big_r = sc.constants.sensing_radius_m
    connect = float(np.clip((big_r - longest_edge(pose, edges)) / cfg.connectivity_margin_m,
                            0.0, 1.0))
    safe = 1.0
    if avoidance_on:
        safe = float(np.clip(min_clearance(pose, sc.body_radii()) / cfg.collision_margin_m,
                             0.0, 1.0))
    return {"goal": goal, "heading": heading, "connectivity": connect, "safety": safe}


def termination(pose: np.ndarray, avoidance_on: bool, *, edges: np.ndarray,
                scenario) -> str | None:
    """``"edge"`` when an initial edge reaches R, ``"collision"`` when two bodies overlap
    while avoidance is on, else None (checked in that order)."""
    if longest_edge(pose, edges) >= scenario.constants.sensing_radius_m:
        return "edge"
    if avoidance_on and min_clearance(pose, scenario.body_radii()) < 0.0:
        return "collision"
    return None


def _goal_tolerance(dist: np.ndarray, scenario, config: RewardConfig) -> np.ndarray:
    margin = scenario.constants.rendezvous_radius_m if config.goal_margin_m is None \
        else config.goal_margin_m
    return np.asarray(rewards.tolerance(
        dist, bounds=(0.0, scenario.rendezvous_tolerance_m), margin=margin,
        sigmoid="reciprocal", value_at_margin=config.value_at_margin), dtype=float)


def agent_reward_terms(pose: np.ndarray, avoidance_on: bool, *, edges: np.ndarray, scenario,
                       config: RewardConfig) -> dict[str, np.ndarray]:
    """Each robot's share of the four terms at ``pose`` (N, 3): (N,) arrays in [0, 1].

    Formula in the module docstring; ``edges`` (E, 2) are the initial edges.
    """
    sc, cfg = scenario, config
    n = len(pose)
    goal_xy = np.array([sc.goal.x_m, sc.goal.y_m])
    goal = _goal_tolerance(np.linalg.norm(pose[:, :2] - goal_xy[None, :], axis=1), sc, cfg)
    informed = sc.informed()
    heading = np.ones(n)
    align = (1.0 + pm.cos(pose[informed, 2] - sc.goal.theta_rad)) / 2.0
    heading[informed] = 1.0 - cfg.heading_weight * (1.0 - align)
    longest = np.zeros(n)
    if len(edges):
        d = np.linalg.norm(pose[edges[:, 0], :2] - pose[edges[:, 1], :2], axis=1)
        np.maximum.at(longest, edges[:, 0], d)
        np.maximum.at(longest, edges[:, 1], d)
    big_r = sc.constants.sensing_radius_m
    connect = np.clip((big_r - longest) / cfg.connectivity_margin_m, 0.0, 1.0)
    safe = np.ones(n)
    if avoidance_on and n > 1:
        p = pose[:, :2]
        radii = sc.body_radii()
        dist = np.sqrt(np.sum((p[:, None] - p[None]) ** 2, axis=-1))
        gap = dist - (radii[:, None] + radii[None, :])
        gap[np.diag_indices(n)] = np.inf
        safe = np.clip(gap.min(axis=1) / cfg.collision_margin_m, 0.0, 1.0)
    return {"goal": goal, "heading": heading, "connectivity": connect, "safety": safe}


def agent_rewards(pose: np.ndarray, avoidance_on: bool, *, edges: np.ndarray, scenario,
                  config: RewardConfig, sharing: str = "team") -> np.ndarray:
    """(N,) each robot's reward: the team reward (``"team"``) or its own product."""
    if sharing == "team":
        t = reward_terms(pose, avoidance_on, edges=edges, scenario=scenario, config=config)
        return np.full(len(pose), t["goal"] * t["heading"] * t["connectivity"] * t["safety"])
    if sharing != "individual":
        from ..errors import UnknownNameError

        raise UnknownNameError("reward_sharing", sharing, REWARD_SHARING)
    t = agent_reward_terms(pose, avoidance_on, edges=edges, scenario=scenario, config=config)
    return t["goal"] * t["heading"] * t["connectivity"] * t["safety"]
