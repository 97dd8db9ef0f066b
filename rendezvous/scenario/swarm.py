"""Large teams: seeded random initial configurations with a connected tree.

Pure numpy. A swarm is grown one robot at a time: each new robot picks a random
existing robot as its parent and is placed at a random bearing and a distance in
[spacing_min_m, spacing_max_m] (< R) from it, rejecting places that overlap any
robot already placed. The result has a directed spanning tree rooted at robot 0
(the informed robot) whose every edge is shorter than R, so Assumption 1 holds
in both topologies.
"""

from __future__ import annotations

import numpy as np

from ..errors import ScenarioError

__all__ = ["generate_swarm"]

_TRIES = 64


def generate_swarm(
    *,
    n: int,
    rng: np.random.Generator,
    sensing_radius_m: float,
    body_radius_m: float,
    spacing_min_m: float,
    spacing_max_m: float,
    center_xy=(0.0, 0.0),
):
    """A random connected team.

    Args:
      n: number of robots, >= 1.
      rng: the generator (seeded by the caller).
      sensing_radius_m: R, m; every tree edge is shorter than R.
      body_radius_m: robots keep at least 2 body radii + 1 cm apart, m.
      spacing_min_m, spacing_max_m: range of parent-child distances, m.
      center_xy: where the team's centroid is moved to, m.

    Returns:
      (poses (N, 3) x, y, theta; parents (N,) int, -1 for the root robot 0).
    """
    if n < 1:
        raise ScenarioError("swarm.n", f"must be >= 1, got {n}")
    clear = 2.0 * body_radius_m + 0.01
    if not clear <= spacing_min_m <= spacing_max_m < sensing_radius_m:
        raise ScenarioError(
            "swarm.spacing_min_m",
            f"need 2 body radii + 1 cm = {clear:g} <= spacing_min_m <= spacing_max_m < R = "
            f"{sensing_radius_m:g}; got {spacing_min_m:g} and {spacing_max_m:g}",
        )
    pos = np.zeros((n, 2))
    parents = np.full(n, -1, dtype=np.int64)
    placed = 1
    while placed < n:
        for _ in range(_TRIES):
            par = int(rng.integers(placed))
            ang = rng.uniform(-np.pi, np.pi)
            dist = rng.uniform(spacing_min_m, spacing_max_m)
            cand = pos[par] + dist * np.array([np.cos(ang), np.sin(ang)])
            d2 = np.sum((pos[:placed] - cand) ** 2, axis=1)
            if d2.min() >= clear * clear:
                pos[placed] = cand
                parents[placed] = par
                placed += 1
                break
        else:  # crowded: restart from a random robot on the rim next time
            continue
    pos += np.asarray(center_xy, dtype=float) - pos.mean(axis=0)
    theta = rng.uniform(-np.pi, np.pi, n)
    return np.column_stack([pos, theta]), parents
