"""What a policy sees and returns, the local (per-robot) view, and the neighbour rows.

A policy maps an :class:`Observation` (what the team's sensors measured at one
control step) to a :class:`PolicyOutput` ((v, omega) per robot before the robot's
limits). The closed loop (:class:`rendezvous.run.pipeline.Pipeline`) builds the
observation; the dm_control environment's adapters
(:mod:`rendezvous.env.policies`) rebuild it from the environment's ``"local"``
observation. Decentralized policies read, for robot i, only row i of the
:class:`LocalView` (its own heading, what it senses of its neighbours, the goal
if it is informed, the broadcast avoidance bit).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..core.graph import padded_neighbours
from ..core.kinematics import wrap_angle
from ..core.sensing import SensedGraph

__all__ = ["Observation", "PolicyOutput", "LocalView", "local_view", "neighbour_rows", "Team"]


@dataclass(frozen=True)
class Team:
    """The fixed facts of a team that a policy is configured with (from the scenario).

    Attributes:
      informed: (N,) bool, robots that know p* and theta*.
      goal: (3,) x* (m), y* (m), theta* (rad).
      body_radius_m: (N,) m.
      v_max_mps, omega_max_radps: (N,) the robots' limits (m/s, rad/s).
      sensing_radius_m: R, m.
      collision_scope: ``"neighbours"`` or ``"sensed"``.
    """

    informed: np.ndarray
    goal: np.ndarray
    body_radius_m: np.ndarray
    v_max_mps: np.ndarray
    omega_max_radps: np.ndarray
    sensing_radius_m: float
    collision_scope: str

    @property
    def n(self) -> int:
        return len(self.informed)

    @classmethod
    def of(cls, scenario) -> Team:
        """The team of a :class:`rendezvous.scenario.Scenario`."""
        ph = scenario.physics()
        return cls(
            informed=scenario.informed(),
            goal=np.array([scenario.goal.x_m, scenario.goal.y_m, scenario.goal.theta_rad]),
            body_radius_m=scenario.body_radii(),
            v_max_mps=np.array([p.v_max_mps for p in ph]),
            omega_max_radps=np.array([p.omega_max_radps for p in ph]),
            sensing_radius_m=scenario.constants.sensing_radius_m,
            collision_scope=scenario.collision_scope,
        )


@dataclass(frozen=True)
class LocalView:
    """Row i: what robot i senses, padded to K slots (shapes with N robots, K slots).

    Attributes:
      heading: (N,) own heading theta_i, rad.
      rel: (N, K, 2) measured p_j - p_i of the sensed robots, world axes, m (0 padding).
      mask: (N, K) bool, slot holds a sensed robot.
      in_set: (N, K) bool, the robot is in N_i (False for informed robots).
      goal_rel: (N, 3) informed: p* - p_i (m) and wrap(theta* - theta_i) (rad); else 0.
      avoidance: (N,) bool, the broadcast avoidance bit.
      informed: (N,) bool.
      nbr_heading: (N, K) measured headings theta_j of the sensed robots, rad (0
        padding); None where they are not observed (the dm_control environment
        without ``neighbour_headings``).
    """

    heading: np.ndarray
    rel: np.ndarray
    mask: np.ndarray
    in_set: np.ndarray
    goal_rel: np.ndarray
    avoidance: np.ndarray
    informed: np.ndarray
    nbr_heading: np.ndarray | None = None


@dataclass(frozen=True)
class Observation:
    """What the sensors measured at one control step.

    Attributes:
      t_s: simulated time, s.
      pose: (N, 3) measured poses x (m), y (m), theta (rad) (after sensing delay and
        heading noise). A follower's law uses only its own heading and the relative
        positions of what it senses.
      graph: what each robot senses (:class:`rendezvous.core.sensing.SensedGraph`);
        ``graph.rel`` holds the measured relative positions when they differ from the
        differences of ``pose`` (noise, held values).
      avoidance_on: the broadcast collision-avoidance bit.
      team: the fixed facts of the team.
      view: a ready :class:`LocalView` (the environment's adapters pass one); else
        :meth:`local` builds it from ``pose`` and ``graph``.
    """

    t_s: float
    pose: np.ndarray
    graph: SensedGraph
    avoidance_on: bool
    team: Team
    view: LocalView | None = None

    def local(self, max_neighbours: int | None = None) -> LocalView:
        """The padded per-robot view (K = ``max_neighbours``, default N - 1)."""
        if self.view is not None:
            return self.view
        return local_view(self.pose, self.graph, self.avoidance_on, self.team,
                          max_neighbours=max_neighbours)


@dataclass(frozen=True)
class PolicyOutput:
    """cmd (N, 2) v (m/s), omega (rad/s) before the robots' limits; phi (N,) or None."""

    cmd: np.ndarray
    phi: np.ndarray | None = None


Policy = Callable[[Observation], PolicyOutput]


def local_view(pose: np.ndarray, graph: SensedGraph, avoidance_on: bool, team: Team, *,
               max_neighbours: int | None = None) -> LocalView:
    """The padded view of ``graph`` (slots in increasing j; more than K sensed: the K nearest).

    Args:
      pose: (N, 3) measured poses.
      graph: the sensed graph (its ``rel``, when present, is what is measured).
      avoidance_on: the broadcast bit.
      team: informed robots and the goal.
      max_neighbours: K >= 1; default N - 1.
    """
    n = len(pose)
    k = max(1, n - 1) if max_neighbours is None else int(max_neighbours)
    pairs = graph.pairs
    rel_pairs = (pose[pairs[:, 1], :2] - pose[pairs[:, 0], :2]) if graph.rel is None \
        else graph.rel
    in_nbr = graph.in_nbr & ~team.informed[pairs[:, 0]]
    counts = np.bincount(pairs[:, 0], minlength=n)
    if counts.max(initial=0) > k:  # keep the K nearest of each row, in increasing j
        d = np.linalg.norm(rel_pairs, axis=1)
        order = np.lexsort((d, pairs[:, 0]))
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        rank = np.empty(len(pairs), dtype=np.intp)
        rank[order] = np.arange(len(pairs)) - starts[pairs[order, 0]]
        keep = rank < k
        pairs, in_nbr, rel_pairs = pairs[keep], in_nbr[keep], rel_pairs[keep]
    idx, mask, slot = padded_neighbours(n, pairs, min_width=k)
    mask = mask[:, :k]
    nbr_heading = np.where(mask, pose[idx[:, :k], 2], 0.0)
    in_set = np.zeros_like(mask)
    in_set[pairs[:, 0], slot] = in_nbr
    rel = np.zeros((n, k, 2))
    rel[pairs[:, 0], slot] = rel_pairs
    informed = team.informed
    goal_rel = np.zeros((n, 3))
    goal_rel[informed, :2] = team.goal[None, :2] - pose[informed, :2]
    goal_rel[informed, 2] = wrap_angle(team.goal[2] - pose[informed, 2])
    return LocalView(heading=pose[:, 2].copy(), rel=rel, mask=mask, in_set=in_set,
                     goal_rel=goal_rel, avoidance=np.full(n, bool(avoidance_on)),
                     informed=informed.copy(), nbr_heading=nbr_heading)


def neighbour_rows(own_xy: np.ndarray, heading: np.ndarray, rel: np.ndarray,
                   in_set: np.ndarray, col: np.ndarray, *, informed, k_v, k_w) -> dict:
    """The law's inputs when each robot sees its neighbours at measured relative positions.

    Each slot (i, s) becomes a virtual robot at ``own_xy[i] + rel[i, s]`` that only
    robot i's neighbour list points at: the follower functions depend on relative
    positions only, so robot i's law on these rows is its law on its own
    measurements. Virtual rows (N .. N + N K) have no neighbours and are dropped
    by the caller (keep rows :N of the output). Row i's inputs (its neighbours, in
    slot order) are the same whatever the layout, so the law gives row i the same
    bits as on the true poses when ``rel`` is the exact difference.

    Args:
      own_xy: (N, 2) the position each robot's law is evaluated at, m.
      heading: (N,) rad.
      rel: (N, K, 2) measured p_j - p_i, m.
      in_set: (N, K) bool, slot is in N_i.
      col: (N, K) bool, slot enters B_ij.
      informed: (N,) bool. k_v, k_w: (N,) gains.

    Returns:
      keyword arguments of :func:`rendezvous.core.control.control_batch` (without
      ``params``): ``pose`` (N + N K, 3), ``informed``, ``nbr_idx``, ``nbr_mask``,
      ``col_mask``, ``k_v``, ``k_w``.
    """
    n, k = in_set.shape
    rows = n + n * k
    pose = np.zeros((rows, 3))
    pose[:n, :2] = own_xy
    pose[:n, 2] = heading
    pose[n:, :2] = (own_xy[:, None, :] + rel).reshape(n * k, 2)
    nbr_rows = n + np.arange(n * k).reshape(n, k)
    idx = np.concatenate([nbr_rows, np.repeat(np.arange(n, rows)[:, None], k, axis=1)])
    pad = np.zeros((n * k, k), dtype=bool)
    return dict(
        pose=pose,
        informed=np.concatenate([np.asarray(informed, dtype=bool), np.ones(n * k, dtype=bool)]),
        nbr_idx=idx,
        nbr_mask=np.concatenate([in_set, pad]),
        col_mask=np.concatenate([col, pad]),
        k_v=np.concatenate([k_v, np.zeros(n * k)]),
        k_w=np.concatenate([k_w, np.zeros(n * k)]),
    )
