"""Metrics over a recorded trajectory. Pure numpy/scipy; stable names and units.

Every backend, the sweeps and the comparison harness read this one vocabulary.
Keys of :func:`compute_metrics` (``metrics.json``):

=======================================  =====================================================
``converged``                            every robot within the tolerance of p* at the end
``time_to_rendezvous_s``                 first time every robot is within the tolerance (null)
``final_max_distance_to_goal_m``         largest |p_i - p*| at the end, m
``final_mean_distance_to_goal_m``        mean |p_i - p*| at the end, m
``leader_final_heading_error_rad``       largest |theta_i - theta*| over informed robots, rad
``follower_final_heading_error_rad``     largest |theta_i - theta*| over followers (null: none)
``min_pair_distance_collision_phase_m``  smallest centre distance while avoidance is on (null)
``max_edge_length_m``                    longest initial edge over the whole run, m
``connectivity_preserved``               every initial edge stayed shorter than R
``connectivity_lost_time_s``             first time an initial edge reached R (null)
``collisions``                           pairs closer than the sum of body radii while
                                         avoidance is on
``first_collision_time_s``               first such time (null)
``collision_avoidance_off_time_s``       when avoidance was switched off (null: never)
``nan_detected``                         a non-finite pose or command was recorded
``final_time_s``                         last recorded time, s
``wall_time_s``                          wall-clock time of the run, s
=======================================  =====================================================
"""

from __future__ import annotations

import math

import numpy as np

from .kinematics import wrap_angle

__all__ = ["compute_metrics", "pair_distances_min", "lost_positions", "edge_lengths", "METRIC_KEYS"]

METRIC_KEYS = (
    "converged",
    "time_to_rendezvous_s",
    "final_max_distance_to_goal_m",
    "final_mean_distance_to_goal_m",
    "leader_final_heading_error_rad",
    "follower_final_heading_error_rad",
    "min_pair_distance_collision_phase_m",
    "max_edge_length_m",
    "connectivity_preserved",
    "connectivity_lost_time_s",
    "collisions",
    "first_collision_time_s",
    "collision_avoidance_off_time_s",
    "nan_detected",
    "final_time_s",
    "wall_time_s",
)


def pair_distances_min(p) -> float:
    """Smallest distance between two of the points ``p`` (N, 2); inf for N < 2.

    NaN when a distance is NaN: a NaN coordinate, or two points at the same infinity
    (inf - inf); a point at infinity is otherwise infinitely far from the others. Every
    pair's distance up to 64 points, a k-d tree over the finite ones above."""
    p = np.asarray(p, dtype=float)
    if len(p) < 2:
        return float("inf")
    if len(p) <= 64:
        with np.errstate(invalid="ignore"):  # NaN samples: their distances are NaN
            d = np.sqrt(np.sum((p[:, None] - p[None]) ** 2, axis=-1))
        np.fill_diagonal(d, np.inf)
        return float(d.min())
    from scipy.spatial import cKDTree

    finite = np.isfinite(p).all(axis=1)
    if not finite.all():
        lost = p[~finite]
        # two points at one infinity of one axis
        same = any(np.count_nonzero(lost[:, c] == inf) > 1
                   for c in (0, 1) for inf in (np.inf, -np.inf))
        if same or np.isnan(lost).any():
            return math.nan
        p = p[finite]  # at most 4 points lost without a NaN: more than 2 remain
    dist, _ = cKDTree(p).query(p, k=2)
    return float(dist[:, 1].min())


def lost_positions(pose) -> tuple[np.ndarray, np.ndarray]:
    """(positions (T, N, 2) float64, lost (T, N) bool) of (T, N, >= 2) poses: ``lost``
    marks a robot whose position is not finite, and its position is set to inf in both
    coordinates: infinitely far from the goal and from every other robot (the metrics
    and diagnostics read them so)."""
    pos = np.asarray(pose, dtype=float)[..., :2]
    lost = ~np.all(np.isfinite(pos), axis=-1)
    return np.where(lost[..., None], np.inf, pos), lost


def edge_lengths(p, lost, edges) -> np.ndarray:
    """(T, E) lengths of the (E, 2) edges over :func:`lost_positions`' positions and
    flags, m: inf where a robot of the edge is lost."""
    with np.errstate(invalid="ignore"):  # two lost robots: inf - inf
        el = np.linalg.norm(p[:, edges[:, 0]] - p[:, edges[:, 1]], axis=-1)
    el[lost[:, edges[:, 0]] | lost[:, edges[:, 1]]] = np.inf
    return el


def _colliding_pairs(p, radii) -> set[tuple[int, int]]:
    from .graph import disk_pairs

    cand = disk_pairs(p, 2.0 * float(np.max(radii)))
    cand = cand[cand[:, 0] < cand[:, 1]]
    if not len(cand):
        return set()
    d = np.linalg.norm(p[cand[:, 0]] - p[cand[:, 1]], axis=1)
    hit = d < radii[cand[:, 0]] + radii[cand[:, 1]]
    return {(int(a), int(b)) for a, b in cand[hit]}


_PAIR_BLOCK = 1 << 18
"""Sample-pairs (samples x robot pairs) :func:`_collision_phase` takes at once (2 MB a
float array)."""


def _collision_phase(t, p, lost, radii) -> tuple[float, int, float | None]:
    """(smallest pair distance, pairs that collided, first collision time) over samples.

    Args:
      t: (S,) times, s. p: (S, N, 2) positions, m. lost: (S, N) bool, the robots whose
        position is not finite: infinitely far from every other. radii: (N,) m.

    Teams of up to 64 robots: every pair of a block of samples at once; larger ones
    sample by sample through the k-d tree.
    """
    n = p.shape[1]
    min_pair, first_col = float("inf"), None
    if n > 64:
        collided: set[tuple[int, int]] = set()
        for k in range(len(t)):
            min_pair = min(min_pair, pair_distances_min(p[k][~lost[k]]))
            hits = _colliding_pairs(p[k], radii)
            if hits and first_col is None:
                first_col = float(t[k])
            collided |= hits
        return min_pair, len(collided), first_col
    a, b = np.triu_indices(n, 1)
    reach = radii[a] + radii[b]
    ever = np.zeros(len(a), dtype=bool)
    step = max(1, _PAIR_BLOCK // len(a))
    for k0 in range(0, len(t), step):
        q = p[k0:k0 + step]
        gone = lost[k0:k0 + step]
        with np.errstate(invalid="ignore"):  # the lost robots' rows (inf - inf)
            d = np.sqrt((q[:, a, 0] - q[:, b, 0]) ** 2 + (q[:, a, 1] - q[:, b, 1]) ** 2)
        d[gone[:, a] | gone[:, b]] = np.inf
        min_pair = min(min_pair, float(d.min()))
        hit = d < reach
        if first_col is None:
            rows = np.flatnonzero(hit.any(axis=1))
            if rows.size:
                first_col = float(t[k0 + rows[0]])
        ever |= hit.any(axis=0)
    return min_pair, int(ever.sum()), first_col


def _first_time(t, flags):
    idx = np.flatnonzero(flags)
    return float(t[idx[0]]) if idx.size else None


def compute_metrics(
    *,
    t,
    pose,
    cmd,
    collision_avoidance,
    informed,
    edges,
    body_radii,
    goal_xy,
    goal_theta_rad: float,
    sensing_radius_m: float,
    rendezvous_tolerance_m: float,
    wall_time_s: float,
) -> dict:
    """Metrics of one run (see the module docstring for the keys).

    Args:
      t: (T,) times, s.
      pose: (T, N, 3) poses (a robot whose position is not finite is lost: infinitely
        far from the goal and from every other robot, so its edges count as broken).
      cmd: (T, N, 2) commands (checked for NaN).
      collision_avoidance: (T,) bool.
      informed: (N,) bool.
      edges: (E, 2) initial edges (child, parent).
      body_radii: (N,) m.
      goal_xy: p*. goal_theta_rad: theta*.
      sensing_radius_m: R. rendezvous_tolerance_m: tolerance around p*.
      wall_time_s: wall-clock time of the run.
    """
    t = np.asarray(t, dtype=float)
    pose = np.asarray(pose, dtype=float)
    informed = np.asarray(informed, dtype=bool)
    edges = np.asarray(edges, dtype=np.intp).reshape(-1, 2)
    radii = np.asarray(body_radii, dtype=float)
    ca = np.asarray(collision_avoidance, dtype=bool)
    nan = bool(not np.all(np.isfinite(pose)) or not np.all(np.isfinite(cmd)))

    p, gone = lost_positions(pose)
    dgoal = np.linalg.norm(p - np.asarray(goal_xy, dtype=float), axis=-1)  # (T, N)
    inside = np.all(dgoal <= rendezvous_tolerance_m, axis=1)
    ttr = _first_time(t, inside)
    final_max = float(dgoal[-1].max())
    converged = bool(ttr is not None and final_max <= rendezvous_tolerance_m)

    herr = np.abs(wrap_angle(pose[-1, :, 2] - goal_theta_rad))
    lead = float(herr[informed].max())
    foll = float(herr[~informed].max()) if np.any(~informed) else None

    if len(edges):
        el = edge_lengths(p, gone, edges)  # (T, E)
        max_edge = float(el.max())
        lost = _first_time(t, np.any(el >= sensing_radius_m, axis=1))
    else:
        max_edge, lost = 0.0, None

    on = np.flatnonzero(ca)
    min_pair, collided, first_col = None, 0, None
    if on.size and pose.shape[1] > 1:
        min_pair, collided, first_col = _collision_phase(t[on], p[on], gone[on], radii)
    off = _first_time(t, ~ca)

    return {
        "converged": converged,
        "time_to_rendezvous_s": ttr,
        "final_max_distance_to_goal_m": final_max,
        "final_mean_distance_to_goal_m": float(dgoal[-1].mean()),
        "leader_final_heading_error_rad": lead,
        "follower_final_heading_error_rad": foll,
        "min_pair_distance_collision_phase_m": min_pair,
        "max_edge_length_m": max_edge,
        "connectivity_preserved": bool(lost is None),
        "connectivity_lost_time_s": lost,
        "collisions": collided,
        "first_collision_time_s": first_col,
        "collision_avoidance_off_time_s": off,
        "nan_detected": nan,
        "final_time_s": float(t[-1]),
        "wall_time_s": float(wall_time_s),
    }
