"""Initial configurations of the environment: the scenario's poses or seeded random ones.

:func:`sample_initial_poses` draws a layout that satisfies Assumption 1 (a
directed spanning tree rooted at the informed robots within R, checked with
:func:`rendezvous.core.graph.unreachable_from`), with no overlap, inside the arena
(:class:`InitConfig` says how). The comparisons (:mod:`rendezvous.lab.compare`)
draw their random starts with it too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.graph import disk_pairs, unreachable_from
from ..core.kinematics import wrap_angle
from ..errors import AssumptionError, ScenarioError, real_number
from ..scenario import Scenario

__all__ = ["InitConfig", "sample_initial_poses", "initial_edges"]


@dataclass(frozen=True)
class InitConfig:
    """How :func:`sample_initial_poses` draws a random initial configuration.

    Robots are placed one by one (parents before children in the tree
    topology): each informed robot uniformly in a disk of radius
    ``leader_jitter_m`` around its scenario position; each follower at a
    distance uniform in [``min_separation_m``, ``max_edge_fraction`` R] and a
    uniform bearing from a robot already placed (proximity topology: any; tree
    topology: its first parent). A candidate is refused if it comes closer than
    ``min_separation_m`` to any robot placed, leaves the arena, or would make an
    initial edge (Assumption 1: a pair closer than R with a follower in it;
    tree topology: its parents) longer than ``max_edge_fraction`` R, so every
    edge the law must keep starts with a margin of at least
    (1 - ``max_edge_fraction``) R (the paper's layout: edges of 1.3-1.6 m for
    R = 2 m); with ``followers_behind`` also if it lies ahead of the
    first informed robot (closer to p* along the line from that robot to p*),
    as in the paper's layout. Headings are uniform in (-pi, pi]. A layout that
    fails Assumption 1 is drawn again (at most ``max_tries`` layouts).

    Attributes:
      leader_jitter_m: radius of the disk around each informed robot's scenario
        position, m (>= 0). Keeping the team near the scenario's layout keeps it
        on the same side of the dipole line and in the ``overview`` framing.
      min_separation_m: smallest centre distance between two robots, m; must
        exceed the largest sum of two body radii.
      max_edge_fraction: a follower lies within this fraction of R of the robot
        it attaches to, in (0, 1).
      max_tries: layouts drawn before giving up (AssumptionError), >= 1.
      followers_behind: place every follower behind the first informed robot
        as seen from p* (the paper's layout: the informed robot leads).
    """

    leader_jitter_m: float = 2.0
    min_separation_m: float = 0.5
    max_edge_fraction: float = 0.8
    max_tries: int = 1000
    followers_behind: bool = False


def _check_init_config(cfg: InitConfig, scenario: Scenario) -> InitConfig:
    if not isinstance(cfg, InitConfig):
        raise ScenarioError("init", f"must be an InitConfig, got {type(cfg).__name__}")
    if not (math.isfinite(real_number("init.leader_jitter_m", cfg.leader_jitter_m))
            and cfg.leader_jitter_m >= 0.0):
        raise ScenarioError("init.leader_jitter_m",
                            f"must be a finite number >= 0 (m), got {cfg.leader_jitter_m!r}")
    radii = scenario.body_radii()
    contact = 2.0 * float(radii.max())
    if not (math.isfinite(real_number("init.min_separation_m", cfg.min_separation_m))
            and cfg.min_separation_m > contact):
        raise ScenarioError("init.min_separation_m",
                            f"must exceed the largest sum of two body radii {contact:g} m, "
                            f"got {cfg.min_separation_m!r}")
    if not 0.0 < cfg.max_edge_fraction < 1.0:
        raise ScenarioError("init.max_edge_fraction",
                            f"must be in (0, 1), got {cfg.max_edge_fraction!r}")
    reach = cfg.max_edge_fraction * scenario.constants.sensing_radius_m
    if reach <= cfg.min_separation_m:
        raise ScenarioError("init.max_edge_fraction",
                            f"max_edge_fraction R = {reach:g} m must exceed min_separation_m = "
                            f"{cfg.min_separation_m:g} m")
    if not (isinstance(cfg.max_tries, int) and cfg.max_tries >= 1):
        raise ScenarioError("init.max_tries", f"must be an integer >= 1, got {cfg.max_tries!r}")
    return cfg


def initial_edges(scenario: Scenario, poses: np.ndarray) -> np.ndarray:
    """(E, 2) (child, parent) edges of Assumption 1 at ``poses`` (Scenario.initial_edges rule)."""
    if scenario.topology == "tree":
        return scenario.tree_pairs()
    pairs = disk_pairs(poses[:, :2], scenario.constants.sensing_radius_m)
    return pairs[~scenario.informed()[pairs[:, 0]]]


def _placement_order(scenario: Scenario) -> list[int]:
    informed = scenario.informed()
    order = [int(i) for i in np.flatnonzero(informed)]
    if scenario.topology != "tree":
        return order + [int(i) for i in np.flatnonzero(~informed)]
    placed = set(order)
    rest = [int(i) for i in np.flatnonzero(~informed)]
    while rest:  # parents before children (the scenario refuses cycles)
        ready = [i for i in rest if set(scenario.robots[i].parents) <= placed]
        order += ready
        placed |= set(ready)
        rest = [i for i in rest if i not in placed]
    return order


def sample_initial_poses(scenario: Scenario, *, rng: np.random.RandomState,
                         config: InitConfig | None = None) -> np.ndarray:
    """A random initial configuration that satisfies Assumption 1 (see :class:`InitConfig`).

    Args:
      scenario: the scenario (robots, topology, R, arena, body radii).
      rng: the random state (``numpy.random.RandomState`` or ``Generator``).
      config: how to draw; default ``InitConfig()``.

    Returns:
      (N, 3) x (m), y (m), theta (rad).

    Raises:
      AssumptionError: no valid layout in ``config.max_tries`` draws.
    """
    cfg = _check_init_config(InitConfig() if config is None else config, scenario)
    n = scenario.n
    base = scenario.poses()
    informed = scenario.informed()
    radii = scenario.body_radii()
    big_r = scenario.constants.sensing_radius_m
    rw = scenario.constants.workspace_radius_m
    order = _placement_order(scenario)
    goal = np.array([scenario.goal.x_m, scenario.goal.y_m])
    reach = cfg.max_edge_fraction * big_r
    randint = rng.integers if hasattr(rng, "integers") else rng.randint
    for _ in range(cfg.max_tries):
        pos = np.full((n, 2), np.nan)
        placed: list[int] = []
        ok = True
        for i in order:
            for _attempt in range(200):
                if informed[i]:
                    rad = cfg.leader_jitter_m * math.sqrt(rng.uniform(0.0, 1.0))
                    ang = rng.uniform(-math.pi, math.pi)
                    cand = base[i, :2] + rad * np.array([math.cos(ang), math.sin(ang)])
                else:
                    if scenario.topology == "tree":
                        anchor = scenario.robots[i].parents[0]
                    else:
                        anchor = placed[int(randint(len(placed)))]
                    dist = rng.uniform(cfg.min_separation_m, reach)
                    ang = rng.uniform(-math.pi, math.pi)
                    cand = pos[anchor] + dist * np.array([math.cos(ang), math.sin(ang)])
                if math.hypot(cand[0], cand[1]) + radii[i] >= rw:
                    continue
                if cfg.followers_behind and not informed[i]:
                    lead = pos[order[0]]
                    ahead = cand - lead
                    if ahead[0] * (goal[0] - lead[0]) + ahead[1] * (goal[1] - lead[1]) > 0.0:
                        continue
                dist_placed = np.linalg.norm(pos[placed] - cand, axis=1)
                if placed and np.min(dist_placed) < cfg.min_separation_m:
                    continue
                if scenario.topology == "tree":
                    if not informed[i]:
                        par = list(scenario.robots[i].parents)
                        if np.max(np.linalg.norm(pos[par] - cand, axis=1)) > reach:
                            continue
                elif placed:  # no initial edge (a pair with a follower) in (reach, R)
                    edge = ~informed[placed] | (not informed[i])
                    if np.any(edge & (dist_placed > reach) & (dist_placed < big_r)):
                        continue
                pos[i] = cand
                placed.append(i)
                break
            else:
                ok = False
                break
        if not ok:
            continue
        poses = np.column_stack([pos, wrap_angle(rng.uniform(-math.pi, math.pi, size=n))])
        edges = initial_edges(scenario, poses)
        if not unreachable_from(n, edges, np.flatnonzero(informed)):
            return poses
    raise AssumptionError("init", f"no random layout satisfying Assumption 1 in "
                                  f"{cfg.max_tries} tries; loosen InitConfig")
