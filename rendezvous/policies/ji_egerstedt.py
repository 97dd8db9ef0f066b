"""Connectivity-preserving rendezvous with edge-tension weights (Ji and Egerstedt 2007).

M. Ji and M. Egerstedt, "Distributed coordination control of multiagent systems
while preserving connectedness", IEEE Transactions on Robotics 23(4), 693-703,
2007, Section IV (rendezvous): each agent descends the sum of the tensions
V_ij = |l_ij|^2 / (Delta - |l_ij|) of its edges (l_ij = x_i - x_j, Delta the
sensing radius R), which gives the weighted consensus

    x_i_dot = -sum_{j in N_i} w_ij (x_i - x_j),   w_ij = (2 Delta - |l_ij|) / (Delta - |l_ij|)^2

(:mod:`rendezvous.core.tension`); V_ij is infinite at |l_ij| = Delta, so no
edge of the graph ever breaks for the single integrators of the paper. The
paper has no goal; here the informed robot is a leader driven toward p*, as in
the leader-follower setting of the same paper (Section V: leaders move on an
outside input, followers run the tension law). The leader has no tension terms:
with them the team's centroid would move at 1/N of the leader term (the
tension terms of a symmetric graph sum to zero), measured: 14.7 m from p* after
120 s from the paper's start. Its speed is capped below v_max instead, so that
the followers, on weights that grow without bound near R, keep up.

Mapped to unicycles the way the field does (and as ``barrier`` does): robot i
controls its offset point p~_i = p_i + l (cos theta_i, sin theta_i) as a single
integrator, and (v, omega) = (h . u, h_perp . u / l)
(:func:`~.baselines.offset_point_to_unicycle`). Numpy only; robot i reads row i
of the local view (the relative positions of the robots it senses, and p* - p_i
if it is informed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core import portable as pm
from ..errors import ScenarioError, real_number
from .base import Observation, PolicyOutput, Team
from .baselines import _tension, offset_point_to_unicycle

__all__ = ["JiEgerstedtConfig", "JiEgerstedt"]


@dataclass(frozen=True)
class JiEgerstedtConfig:
    """Constants of the Ji-Egerstedt policy.

    Attributes:
      offset_m: l, distance of the controlled point ahead of the axle, m (as ``barrier``).
      k_tension: gain of the tension law, m/s: u_i = k_tension sum_j w_ij (p_j - p~_i),
        w_ij in 1/m (so k_tension w_ij is a rate, 1/s; at d = 0, w = 2/R = 1 /m for R = 2 m).
      k_goal: the informed robot's leader term k_goal (p* - p~_i), 1/s.
      leader_speed_mps: the leader term is capped at this speed, m/s (below v_max =
        0.22 m/s of the TurtleBot3, so the followers, limited to v_max too, can keep up).
      stop_radius_m: the leader term is 0 within this distance of p*, m.

    The weight w is held at its value at 0.95 R beyond 0.95 R
    (:data:`~.baselines.TENSION_CAP`), and |u_i| is capped at v_max before the mapping.
    """

    offset_m: float = 0.05
    k_tension: float = 0.1
    k_goal: float = 1.0
    leader_speed_mps: float = 0.15
    stop_radius_m: float = 0.02

    def check(self) -> JiEgerstedtConfig:
        for name in ("offset_m", "k_tension", "k_goal", "leader_speed_mps", "stop_radius_m"):
            value = real_number(f"config.{name}", getattr(self, name))
            if not (math.isfinite(value) and value > 0.0):
                raise ScenarioError(f"config.{name}", f"must be a finite number > 0, got {value!r}")
        return self


class JiEgerstedt:
    """Ji and Egerstedt's tension-weighted rendezvous on an offset point, leader term toward p*.

    For robot i with offset point p~_i and the robots j it senses (row i of the
    local view, measured p_j - p_i, centres: headings are not sensed):

        follower:  u_i = k_tension sum_j w(|p_j - p~_i|) (p_j - p~_i)
        informed:  u_i = min(1, s / (k_goal |g|)) k_goal g,  g = p* - p~_i,  s = leader_speed_mps

    then |u_i| <= v_max, then the offset-point map to (v, omega). Every sensed
    robot is an edge (the paper keeps every edge that has formed). No collision
    term: the paper's agents are points, and they meet at one.
    """

    name = "ji_egerstedt"
    senses_informed = True

    def __init__(self, team: Team, *, config: JiEgerstedtConfig | None = None):
        self.team = team
        self.config = (JiEgerstedtConfig() if config is None else config).check()

    def reset(self) -> None:
        pass

    def __call__(self, obs: Observation) -> PolicyOutput:
        cfg, team = self.config, self.team
        view = obs.local()
        th = view.heading
        h = np.stack([pm.cos(th), pm.sin(th)], axis=1)
        rel = view.rel - cfg.offset_m * h[:, None, :]  # p_j - p~_i
        dist = np.linalg.norm(rel, axis=-1)
        weight = np.where(view.mask, _tension(dist, team.sensing_radius_m), 0.0)
        u = cfg.k_tension * np.einsum("ik,ikj->ij", weight, rel)
        goal = view.goal_rel[:, :2] - cfg.offset_m * h  # p* - p~_i
        gd = np.linalg.norm(goal, axis=1)
        lead = cfg.k_goal * goal * np.minimum(
            1.0, cfg.leader_speed_mps / np.maximum(cfg.k_goal * gd, 1e-300))[:, None]
        lead[gd <= cfg.stop_radius_m] = 0.0
        u = np.where(team.informed[:, None], lead, u)
        speed = np.linalg.norm(u, axis=1)
        u *= np.minimum(1.0, team.v_max_mps / np.maximum(speed, 1e-300))[:, None]
        return PolicyOutput(offset_point_to_unicycle(u, h, cfg.offset_m))
