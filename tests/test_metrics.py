"""compute_metrics (rendezvous.core.metrics) and the diagnostics on synthetic trajectories
whose answers are known by construction: a pair that crosses R at a known time, a
collision at a known time, a rendezvous at a known time, NaN samples."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rendezvous.core.diagnostics import compute_diagnostics
from rendezvous.core.kinematics import unicycle_step
from rendezvous.core.metrics import (
    METRIC_KEYS,
    compute_metrics,
    lost_positions,
    pair_distances_min,
)

DT = 0.5  # s between samples: the times below are exact in binary


def _metrics(t, pose, **kw):
    args = dict(t=t, pose=pose, cmd=np.zeros(pose.shape[:2] + (2,)),
                collision_avoidance=np.ones(len(t), bool), informed=[True] + [False] * (
                    pose.shape[1] - 1), edges=np.zeros((0, 2), int),
                body_radii=np.full(pose.shape[1], 0.1), goal_xy=(0.0, 0.0), goal_theta_rad=0.0,
                sensing_radius_m=2.0, rendezvous_tolerance_m=0.5, wall_time_s=1.25)
    args.update(kw)
    return compute_metrics(**args)


def _line(x_of_t):
    """(T, N, 3) poses on the x axis, heading 0: x_of_t (T, N)."""
    x = np.asarray(x_of_t, dtype=float)
    pose = np.zeros(x.shape + (3,))
    pose[..., 0] = x
    return pose


def test_an_edge_that_reaches_R_at_a_known_time():
    """Robot 1 recedes from robot 0 at 0.25 m per sample: d = 1.0, 1.25, ... reaches
    R = 2 exactly at sample 4 (t = 2.0 s): reaching R counts as lost."""
    t = np.arange(8) * DT
    d = 1.0 + 0.25 * np.arange(8)
    pose = _line(np.stack([np.zeros(8), d], axis=1))
    m = _metrics(t, pose, edges=[[1, 0]])
    assert m["connectivity_preserved"] is False
    assert m["connectivity_lost_time_s"] == 2.0
    assert m["max_edge_length_m"] == d.max() == 2.75
    # the same pair without the edge: nothing to preserve
    m = _metrics(t, pose)
    assert m["connectivity_preserved"] is True and m["connectivity_lost_time_s"] is None
    assert m["max_edge_length_m"] == 0.0
    # just below R all the way: preserved
    m = _metrics(t[:4], pose[:4], edges=[[1, 0]])
    assert m["connectivity_preserved"] is True and m["connectivity_lost_time_s"] is None
    assert m["max_edge_length_m"] == 1.75


def test_the_longest_of_several_edges_and_the_first_to_break():
    t = np.arange(5) * DT
    x = np.array([[0.0, 1.0, -1.0],
                  [0.0, 1.5, -1.9],
                  [0.0, 1.9, -2.5],  # edge (2, 0) breaks at t = 1.0
                  [0.0, 2.2, -1.0],  # edge (1, 0) at t = 1.5
                  [0.0, 1.0, -1.0]])
    m = _metrics(t, _line(x), edges=[[1, 0], [2, 0]])
    assert m["connectivity_lost_time_s"] == 1.0
    assert m["max_edge_length_m"] == 2.5


def test_a_collision_at_a_known_time_counts_pairs_while_avoidance_is_on():
    """Robots 0 and 1 (radii 0.1, 0.15) close in; their bodies overlap from t = 1.5 s
    (d = 0.2 < 0.25). A third pair overlaps only after avoidance is switched off."""
    t = np.arange(6) * DT
    x = np.array([[0.0, 1.0, 5.0, 6.0],
                  [0.0, 0.6, 5.0, 6.0],
                  [0.0, 0.3, 5.0, 6.0],
                  [0.0, 0.2, 5.0, 6.0],
                  [0.0, 0.25, 5.0, 5.2],  # 2-3 overlap (0.2 < 0.25) but avoidance is off
                  [0.0, 0.26, 5.0, 5.1]])
    radii = [0.1, 0.15, 0.1, 0.15]
    on = np.array([True, True, True, True, False, False])
    m = _metrics(t, _line(x), body_radii=radii, collision_avoidance=on)
    assert m["collisions"] == 1 and m["first_collision_time_s"] == 1.5
    assert m["min_pair_distance_collision_phase_m"] == pytest.approx(0.2)
    assert m["collision_avoidance_off_time_s"] == 2.0
    # touching is not overlapping: d = r_i + r_j exactly at t = 2.0 (avoidance on throughout)
    m = _metrics(t, _line(x), body_radii=radii, collision_avoidance=np.ones(6, bool))
    assert m["collisions"] == 2 and m["first_collision_time_s"] == 1.5
    assert m["min_pair_distance_collision_phase_m"] == pytest.approx(0.1)
    assert m["collision_avoidance_off_time_s"] is None
    # never on: no collision phase at all
    m = _metrics(t, _line(x), body_radii=radii, collision_avoidance=np.zeros(6, bool))
    assert m["collisions"] == 0 and m["first_collision_time_s"] is None
    assert m["min_pair_distance_collision_phase_m"] is None
    assert m["collision_avoidance_off_time_s"] == 0.0


def test_the_same_pair_colliding_twice_counts_once():
    t = np.arange(4) * DT
    x = np.array([[0.0, 0.1], [0.0, 1.0], [0.0, 0.15], [0.0, 1.0]])
    m = _metrics(t, _line(x))
    assert m["collisions"] == 1 and m["first_collision_time_s"] == 0.0


def test_a_rendezvous_at_a_known_time():
    """Three robots walk in to the tolerance disk (0.5 m) of p* = (1, -1); the last one is
    inside from t = 1.5 s; exactly on the tolerance counts as inside."""
    t = np.arange(5) * DT
    r = np.array([[3.0, 2.0, 1.0],
                  [2.0, 1.0, 0.5],
                  [1.0, 0.5, 0.5],
                  [0.5, 0.25, 0.4],
                  [0.2, 0.25, 0.1]])
    ang = np.array([0.0, 2.0, -2.5])
    pose = np.zeros((5, 3, 3))
    pose[..., 0] = 1.0 + r * np.cos(ang)
    pose[..., 1] = -1.0 + r * np.sin(ang)
    m = _metrics(t, pose, goal_xy=(1.0, -1.0))
    assert m["time_to_rendezvous_s"] == 1.5 and m["converged"] is True
    assert m["final_max_distance_to_goal_m"] == pytest.approx(0.25)
    assert m["final_mean_distance_to_goal_m"] == pytest.approx(0.55 / 3)
    # one robot leaves again: gathered once, but not at the end
    pose2 = pose.copy()
    pose2[-1, 0, 0] = 1.0 + 0.6
    m = _metrics(t, pose2, goal_xy=(1.0, -1.0))
    assert m["time_to_rendezvous_s"] == 1.5 and m["converged"] is False
    assert m["final_max_distance_to_goal_m"] == pytest.approx(0.6)
    # never gathered
    m = _metrics(t[:3], pose[:3], goal_xy=(1.0, -1.0))
    assert m["time_to_rendezvous_s"] is None and m["converged"] is False


def test_final_heading_errors_are_wrapped():
    t = np.array([0.0, 1.0])
    pose = np.zeros((2, 3, 3))
    pose[-1, :, 2] = [3.0, -3.0, 0.5]  # theta* = -3.0: errors 6 -> 2pi - 6, 0, 3.5 -> 2pi - 3.5
    m = _metrics(t, pose, goal_theta_rad=-3.0, informed=[True, False, False])
    assert m["leader_final_heading_error_rad"] == pytest.approx(2 * math.pi - 6.0)
    assert m["follower_final_heading_error_rad"] == pytest.approx(2 * math.pi - 3.5)
    m = _metrics(t, pose, goal_theta_rad=-3.0, informed=[False, True, True])
    assert m["leader_final_heading_error_rad"] == pytest.approx(2 * math.pi - 3.5)
    assert m["follower_final_heading_error_rad"] == pytest.approx(2 * math.pi - 6.0)
    m = _metrics(t, pose, goal_theta_rad=-3.0, informed=[True, True, True])
    assert m["follower_final_heading_error_rad"] is None


def test_nan_samples():
    t = np.arange(4) * DT
    pose = _line(np.array([[0.0, 1.0], [0.0, 1.0], [0.0, 1.0], [0.1, 0.2]]))
    m = _metrics(t, pose, edges=[[1, 0]])
    assert m["nan_detected"] is False
    bad = pose.copy()
    bad[2, 1, 0] = np.nan  # a robot lost for one sample: counts as out of range, not a crash
    m = _metrics(t, bad, edges=[[1, 0]])
    assert m["nan_detected"] is True
    assert m["connectivity_lost_time_s"] == 1.0 and m["max_edge_length_m"] == math.inf
    assert m["min_pair_distance_collision_phase_m"] == pytest.approx(0.1)
    assert m["collisions"] == 1 and m["first_collision_time_s"] == 1.5
    both = pose.copy()
    both[3, :, 0] = np.inf  # both robots of the edge lost at +inf: infinitely far apart
    m = _metrics(t, both, edges=[[1, 0]])  # (as numbers they would be 0 m apart and collide)
    assert m["connectivity_lost_time_s"] == 1.5 and m["max_edge_length_m"] == math.inf
    assert m["collisions"] == 0 and m["min_pair_distance_collision_phase_m"] == 1.0
    cmd = np.zeros((4, 2, 2))
    cmd[1, 0, 1] = np.inf
    m = _metrics(t, pose, cmd=cmd)
    assert m["nan_detected"] is True
    final_nan = pose.copy()
    final_nan[-1, 0, :2] = np.nan
    m = _metrics(t, final_nan, rendezvous_tolerance_m=5.0)
    assert m["time_to_rendezvous_s"] == 0.0 and m["converged"] is False
    assert m["final_max_distance_to_goal_m"] == math.inf


def test_keys_times_and_a_single_robot():
    t = np.array([0.0, 0.5, 1.25])
    pose = _line(np.array([[0.2], [0.1], [0.0]]))
    m = _metrics(t, pose, wall_time_s=3.5)
    assert list(m) == list(METRIC_KEYS)
    assert m["final_time_s"] == 1.25 and m["wall_time_s"] == 3.5
    assert m["min_pair_distance_collision_phase_m"] is None and m["collisions"] == 0
    assert m["follower_final_heading_error_rad"] is None


def test_pair_distances_min_small_and_large_teams():
    rng = np.random.default_rng(3)
    for n in (2, 10, 64, 65, 300):
        p = rng.uniform(-20, 20, (n, 2))
        brute = min(math.dist(p[i], p[j]) for i in range(n) for j in range(i + 1, n))
        assert pair_distances_min(p) == pytest.approx(brute, rel=1e-12)
    assert pair_distances_min(np.zeros((1, 2))) == math.inf


def test_the_collision_phase_in_blocks_of_samples_with_lost_robots(monkeypatch):
    """Four robots of radii 0.1, 0.15, 0.2, 0.12 m on the x axis, 3 m apart, avoidance on
    from sample 3 to 35, the samples taken 5 at a time (a block of 30 sample-pairs).
    Worked out by hand, sample by sample:

    * 1 and 38 (avoidance off): overlaps that do not count;
    * 12: robot 2 at 0.3 m from robot 1 (< 0.15 + 0.2): pair (1, 2), the first collision;
    * 20: robot 0 lost (NaN: its distances are inf), robot 3 at 0.2 m from robot 2
      (< 0.2 + 0.12): pair (2, 3);
    * 25: robots 0 and 1 lost (NaN: inf - inf would be NaN between them; they are
      infinitely far from everyone), robot 3 at 0.1 m from robot 2: pair (2, 3) again,
      and the smallest distance;
    * 27: robot 0 at 0.26 m from robot 1: no collision (0.26 > 0.1 + 0.15).
    """
    import rendezvous.core.metrics as metrics

    monkeypatch.setattr(metrics, "_PAIR_BLOCK", 30)
    t = np.arange(40) * DT
    x = np.tile([0.0, 3.0, 6.0, 9.0], (40, 1))
    x[1, 1] = 0.01
    x[38, 3] = 0.05
    x[12, 2] = 3.3
    x[20, 0], x[20, 3] = np.nan, 6.2
    x[25, :2], x[25, 3] = np.nan, 6.1
    x[27, 0] = 3.0 - 0.26
    on = (np.arange(40) >= 3) & (np.arange(40) <= 35)
    m = _metrics(t, _line(x), body_radii=[0.1, 0.15, 0.2, 0.12], collision_avoidance=on,
                 informed=[True, False, False, False])
    assert m["collisions"] == 2 and m["first_collision_time_s"] == 12 * DT
    assert m["min_pair_distance_collision_phase_m"] == pytest.approx(0.1, abs=1e-12)
    # one sample a block, or every sample in one block: the same answer
    for block in (6, 6 * 40):
        monkeypatch.setattr(metrics, "_PAIR_BLOCK", block)
        assert _metrics(t, _line(x), body_radii=[0.1, 0.15, 0.2, 0.12],
                        collision_avoidance=on, informed=[True, False, False, False]) == m


def _brute_min(p):
    """The smallest pair distance by a double loop in Python floats: NaN if any is NaN."""
    out = math.inf
    for i in range(len(p)):
        for j in range(i + 1, len(p)):
            d = math.sqrt((p[i][0] - p[j][0]) ** 2 + (p[i][1] - p[j][1]) ** 2)
            if math.isnan(d):
                return math.nan
            out = min(out, d)
    return out


@pytest.mark.parametrize("n", [5, 80])
def test_lost_robots_in_small_and_large_teams(n):
    """Robots lost at infinity or at NaN: no crash above 64 robots (the k-d tree took every
    point and raised on them), and the answers of the all-pairs rule at every size
    (checked against a double loop): one robot at inf is infinitely far; two at the same
    infinity of one axis, or a NaN coordinate, make a NaN distance; close pairs of the
    others are found."""
    from rendezvous.core.graph import disk_pairs

    base = np.stack([np.arange(n) * 3.0, np.zeros(n)], axis=1)
    base[2] = [6.0 - 0.18, 0.24]  # 0.3 m from robot 3 (the others are 3 m apart)
    base[3] = [6.0, 0.0]
    cases = {"none lost": [], "one at inf": [(0, 0, np.inf)],
             "two at +inf and -inf of x": [(0, 0, np.inf), (1, 0, -np.inf)],
             "four at the four infinities": [(0, 0, np.inf), (1, 0, -np.inf),
                                             (4, 1, np.inf), (n - 1, 1, -np.inf)],
             "two at +inf of y": [(0, 1, np.inf), (4, 1, np.inf)],
             "two at -inf of x": [(0, 0, -np.inf), (4, 0, -np.inf)],
             "a NaN": [(1, 1, np.nan)]}
    want = {"none lost": 0.3, "one at inf": 0.3, "two at +inf and -inf of x": 0.3,
            "four at the four infinities": 0.3, "two at +inf of y": math.nan,
            "two at -inf of x": math.nan, "a NaN": math.nan}
    for name, lost in cases.items():
        p = base.copy()
        for i, c, v in lost:
            p[i, c] = v
        brute = _brute_min(p.tolist())
        got = pair_distances_min(p)
        assert (math.isnan(got) and math.isnan(brute)) or got == pytest.approx(brute,
                                                                                rel=1e-12), name
        assert math.isnan(got) if math.isnan(want[name]) else got == pytest.approx(0.3), name
        pairs = {tuple(e) for e in disk_pairs(p, 0.5).tolist()}
        assert pairs == {(2, 3), (3, 2)}, name
    q, lost = lost_positions(np.array([[[1.5, np.nan, 0.0], [2.25, -0.5, 1.0]]], np.float32))
    assert q.dtype == np.float64 and lost.tolist() == [[True, False]]
    assert q.tolist() == [[[np.inf, np.inf], [2.25, -0.5]]]


@pytest.mark.parametrize("n", [4, 80])
def test_collisions_worked_out_by_hand_in_small_and_large_teams(n):
    """Robots of radii 0.125, 0.15, 0.25 and 1.5 m (and, for 80, robots of 0.125 m 10 m
    apart beyond x = 100), 3 m apart but for, sample by sample:

    * 0: robot 1 at (5.82, 0.34), robot 2 at (6, 0.1): 0.3 m (< 0.15 + 0.25), a collision;
    * 1: robot 0 at 1.625 m from robot 3, exactly r_0 + r_3: no collision;
    * 2: robot 3 at 1.6 m from robot 2: a collision of the large body;
    * 3: robots 0 and 1 lost at +inf of x (inf - inf between them; as numbers, both
      at the largest float would be 0 m apart): no collision, no distance, no
      RuntimeWarning;
    * 4 (avoidance off): robots 0 and 1 overlap, which does not count.
    """
    import warnings

    radii = np.r_[0.125, 0.15, 0.25, 1.5, np.full(n - 4, 0.125)]
    base = np.stack([np.r_[0.0, 3.0, 6.0, 9.0, 100.0 + 10.0 * np.arange(n - 4)],
                     np.zeros(n)], axis=1)
    pose = np.zeros((5, n, 3))
    pose[:, :, :2] = base
    pose[0, 1, :2], pose[0, 2, :2] = (5.82, 0.34), (6.0, 0.1)
    pose[1, 0, 0] = 9.0 - 1.625
    pose[2, 3, 0] = 7.6
    pose[3, :2, 0] = np.inf
    pose[4, 1, 0] = 0.05
    t = np.arange(5) * DT
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m = _metrics(t, pose, body_radii=radii, collision_avoidance=np.arange(5) < 4,
                     informed=[True] + [False] * (n - 1), rendezvous_tolerance_m=1e3)
    assert m["collisions"] == 2 and m["first_collision_time_s"] == 0.0
    assert m["min_pair_distance_collision_phase_m"] == pytest.approx(0.3, abs=1e-12)
    assert m["nan_detected"] is True and m["max_edge_length_m"] == 0.0  # no edges


def test_collisions_in_a_large_team_are_found_by_the_grid():
    """More than 64 robots: colliding pairs among 80 robots on a line, spaced 1 m except
    two pairs at 0.15 m (radii 0.1)."""
    x = np.arange(80, dtype=float)
    x[11] = 10.15
    x[51] = 50.15
    t = np.array([0.0, 1.0])
    pose = _line(np.stack([x + 1000.0, x]))  # far apart at t = 0 ... then the line
    pose[0, :, 0] = np.arange(80) * 5.0
    m = _metrics(t, pose, informed=[True] + [False] * 79, rendezvous_tolerance_m=1e3)
    assert m["collisions"] == 2 and m["first_collision_time_s"] == 1.0
    assert m["min_pair_distance_collision_phase_m"] == pytest.approx(0.15)


# ----------------------------------------------------------------------------- diagnostics


def _diag(t, pose, **kw):
    args = dict(t=t, pose=pose, cmd_applied=None,
                collision_avoidance=np.ones(len(t), bool), edges=np.zeros((0, 2), int),
                body_radii=np.full(pose.shape[1], 0.1), sensing_radius_m=2.0, control_dt_s=DT,
                converged=True)
    args.update(kw)
    return compute_diagnostics(**args)


@pytest.mark.parametrize("n", [4, 80])
@pytest.mark.parametrize("value", [np.inf, np.nan])
def test_the_margins_with_two_robots_lost(n, value):
    """Robots of radius 0.2 m, 3 m apart on the x axis but robot 3, 0.9 m from robot 2 at
    sample 0 (a gap of 0.5 m) and 0.7 m at sample 1 (0.3 m), where robots 0 and 1 are
    lost at +inf or NaN of x. Lost robots are infinitely far from everyone: the gap is
    0.3 m and the edge (1, 0) breaks (before, two robots at +inf were read as the largest
    float, 0 m apart: a gap of -0.4 m; two NaN robots hid the sample; above 64 robots the
    k-d tree raised)."""
    x = np.tile(np.arange(n) * 3.0, (2, 1))
    x[0, 3], x[1, 3] = 6.9, 6.7
    x[1, :2] = value
    import warnings

    pose = _line(x)
    kw = dict(body_radii=np.full(n, 0.2), edges=[[1, 0]], sensing_radius_m=3.5)
    with warnings.catch_warnings():  # inf - inf between the lost robots is not a warning
        warnings.simplefilter("error")
        g = _diag(np.arange(2) * DT, pose, **kw)
        m = _metrics(np.arange(2) * DT, pose, informed=[True] + [False] * (n - 1), **kw)
    assert g["collision_margin_m"] == pytest.approx(0.3, abs=1e-12)
    assert g["connectivity_margin_m"] is None  # 3.5 - inf is not finite
    assert m["connectivity_lost_time_s"] == DT and m["max_edge_length_m"] == math.inf
    assert m["min_pair_distance_collision_phase_m"] == pytest.approx(0.7, abs=1e-12)


def test_the_collision_margin_of_a_large_team_with_few_robots_left():
    """80 robots of radius 0.2 m, 3 m apart: at sample 0 all but one are lost (no pair, no
    margin), at sample 1 all but robots 5 and 6, 0.9 m apart (a gap of 0.5 m), at
    sample 2 none (2.6 m): the margin is 0.5 m, from the sample with two robots left."""
    x = np.tile(np.arange(80) * 3.0, (3, 1))
    x[0, 1:] = np.nan
    x[1, :] = np.nan
    x[1, 5], x[1, 6] = 15.0, 15.9
    g = _diag(np.arange(3) * DT, _line(x), body_radii=np.full(80, 0.2))
    assert g["collision_margin_m"] == pytest.approx(0.5, abs=1e-12)


def test_margins_at_known_times():
    t = np.arange(8) * DT
    d = 1.0 + 0.25 * np.arange(8)
    pose = _line(np.stack([np.zeros(8), d], axis=1))
    g = _diag(t, pose, edges=[[1, 0]], connectivity_lost_time_s=2.0, converged=False)
    assert g["connectivity_margin_m"] == pytest.approx(2.0 - 2.75)
    assert g["collision_margin_m"] == pytest.approx(1.0 - 0.2)
    assert (g["first_broken_guarantee"], g["first_broken_time_s"]) == ("connectivity", 2.0)
    g = _diag(t, pose, collision_avoidance=t >= 1.0)  # on from d = 1.5
    assert g["collision_margin_m"] == pytest.approx(1.5 - 0.2)
    assert g["connectivity_margin_m"] is None  # no edges
    assert (g["first_broken_guarantee"], g["first_broken_time_s"]) == (None, None)
    g = _diag(t, pose, converged=False, first_collision_time_s=0.5)
    assert (g["first_broken_guarantee"], g["first_broken_time_s"]) == ("collision", 0.5)
    g = _diag(t, pose, converged=False)
    assert (g["first_broken_guarantee"], g["first_broken_time_s"]) == ("convergence", 3.5)


def test_collision_margin_with_unequal_radii_and_many_robots():
    t = np.array([0.0, 1.0])
    x = np.array([[0.0, 1.0, 3.0], [0.0, 0.3, 3.0]])
    g = _diag(t, _line(x), body_radii=[0.1, 0.15, 0.1])
    assert g["collision_margin_m"] == pytest.approx(0.3 - 0.25)
    x = np.arange(70, dtype=float)
    x[40] = 39.1  # 0.1 m between the bodies of 39 and 40
    g = _diag(t, _line(np.stack([x * 2.0, x])), body_radii=np.full(70, 0.4))
    assert g["collision_margin_m"] == pytest.approx(0.1 - 0.8)


def test_slip_and_torque_saturation_statistics():
    t = np.arange(5) * DT  # 4 periods of 0.5 s
    pose = _line(np.zeros((5, 2)))
    slip = np.zeros((5, 2, 2))
    slip[:, 0, 0] = [0.0, 0.1, -0.2, 0.4, np.nan]  # |s| > 0.1 strictly: 2 of 19 samples
    g = _diag(t, pose, slip=slip)
    finite = np.abs(slip[np.isfinite(slip)])
    assert g["slip_mean_abs"] == pytest.approx(0.7 / 19)
    assert g["slip_p95_abs"] == pytest.approx(np.percentile(finite, 95))
    assert g["slip_fraction_above_0_1"] == pytest.approx(2 / 19)
    sat = np.zeros((5, 2, 2))
    sat[0] = 1.0  # record 0 covers no period: ignored
    sat[1:, 0, 0] = 1.0  # one wheel clamped the whole run: 2 s of 2 s
    sat[2, 1, 1] = 0.5  # another for half a period: 0.25 s
    g = _diag(t, pose, torque_saturated=sat)
    assert g["torque_saturation_time_s"] == pytest.approx((2.0 + 0.25) / 4)
    assert g["torque_saturation_fraction"] == pytest.approx((2.0 + 0.25) / 4 / 2.0)
    assert g["torque_saturation_max_wheel_fraction"] == pytest.approx(1.0)
    g = _diag(t, pose)
    assert g["slip_mean_abs"] is None and g["torque_saturation_time_s"] is None
    g = _diag(t, pose, slip=np.full((5, 2, 2), np.nan))
    assert g["slip_mean_abs"] is None and g["slip_p95_abs"] is None


def test_tracking_skips_nan_samples():
    dt = DT
    t = np.arange(4) * dt
    pose = np.zeros((4, 1, 3))
    pose[:, 0, 0] = [0.0, 0.1, 0.2, 0.3]  # achieved v = 0.2 m/s, omega = 0
    cmd = np.zeros((4, 1, 2))
    cmd[:, 0, 0] = [0.3, 0.2, np.nan, 0.0]
    cmd[:, 0, 1] = [0.0, 0.4, 0.0, 0.0]
    g = _diag(t, pose, cmd_applied=cmd)
    assert g["tracking_v_rms_mps"] == pytest.approx(math.sqrt(0.1 ** 2 / 2))
    assert g["tracking_omega_rms_radps"] == pytest.approx(math.sqrt(0.4 ** 2 / 2))
    cmd[:, 0, 0] = np.nan
    g = _diag(t, pose, cmd_applied=cmd)
    assert g["tracking_v_rms_mps"] is None and g["tracking_omega_rms_radps"] is None
    g = _diag(t[:1], pose[:1], cmd_applied=cmd[:1])
    assert g["tracking_v_rms_mps"] is None


def test_lambda2_statistics_skip_missing_samples():
    t = np.arange(5) * DT
    pose = _line(np.zeros((5, 2)))
    g = _diag(t, pose, lambda2=[np.nan, 2.0, 0.5, 1.0, np.nan])
    assert g["lambda2_min"] == 0.5 and g["lambda2_final"] == 1.0
    g = _diag(t, pose, lambda2=np.full(5, np.nan))
    assert g["lambda2_min"] is None and g["lambda2_final"] is None


def test_collisions_of_large_bodies():
    """Bodies of radius 1.5 m collide below 3 m: the candidate search must reach that far."""
    t = np.array([0.0, 1.0])
    pose = _line(np.array([[0.0, 4.0], [0.0, 2.5]]))
    m = _metrics(t, pose, body_radii=[1.5, 1.5], informed=[True, False])
    assert m["collisions"] == 1 and m["first_collision_time_s"] == 1.0
    g = _diag(t, pose, body_radii=[1.5, 1.5])
    assert g["collision_margin_m"] == pytest.approx(-0.5)


def test_lambda2_series_with_self_loops_and_many_samples():
    from rendezvous.core.diagnostics import lambda2_series

    path = np.zeros((1, 3, 3), bool)
    path[0, 0, 1] = path[0, 1, 2] = True
    loops = path.copy()
    loops[0, [0, 1, 2], [0, 1, 2]] = True  # a robot "sensing itself" adds nothing
    assert lambda2_series(loops)[0] == pytest.approx(1.0)  # the path of 3: lambda2 = 1
    # 1100 samples (more than one block of 512): a triangle (lambda2 = 3) at sample 1050
    adj = np.zeros((1100, 3, 3), bool)
    adj[:, 0, 1] = True  # robot 2 alone: disconnected, lambda2 = 0
    adj[1050] = ~np.eye(3, dtype=bool)
    lam = lambda2_series(adj)
    assert lam[1050] == pytest.approx(3.0) and np.all(np.delete(lam, 1050) == 0.0)


def test_diagnostics_of_a_trajectory_with_a_lost_robot():
    t = np.arange(4) * DT
    pose = _line(np.array([[0.0, 1.0], [0.0, 1.0], [0.0, 1.0], [0.0, 1.0]]))
    pose[2, 1, 0] = np.nan
    g = _diag(t, pose, edges=[[1, 0]])
    assert g["connectivity_margin_m"] is None  # R - inf: not a number to report
    assert g["collision_margin_m"] == pytest.approx(0.8)


def test_collision_margin_over_many_samples_and_late_starts():
    """The closest approach in the second block of 512 samples; a run that starts at
    t = 10 s (saturation time is measured from the first sample)."""
    n = 1200
    t = 10.0 + np.arange(n) * 0.02
    x = np.full((n, 2), 1.0)
    x[:, 0] = 0.0
    x[900, 1] = 0.35
    g = _diag(t, _line(x), control_dt_s=0.02)
    assert g["collision_margin_m"] == pytest.approx(0.15)
    sat = np.zeros((n, 2, 2))
    sat[1:, 1, 0] = 1.0
    g = _diag(t, _line(x), control_dt_s=0.02, torque_saturated=sat)
    assert g["torque_saturation_max_wheel_fraction"] == pytest.approx(1.0)
    assert g["torque_saturation_fraction"] == pytest.approx(0.25)


def test_collisions_with_bodies_of_different_sizes():
    """Radii 0.1, 0.1 and 0.5: the small pair 0.5 m apart is clear (0.3 m), a small and the
    big one 0.55 m apart overlap (0.6 m), whichever index comes first."""
    t = np.array([0.0])
    for order in ([0, 1, 2], [2, 0, 1]):
        x = np.array([0.0, 0.5, -0.55])[order]
        radii = np.array([0.1, 0.1, 0.5])[order]
        m = _metrics(t, _line(x[None]), body_radii=radii)
        assert m["collisions"] == 1 and m["first_collision_time_s"] == 0.0
    m = _metrics(t, _line(np.array([[0.0, 0.5, -2.0]])), body_radii=[0.1, 0.1, 0.5])
    assert m["collisions"] == 0  # only the small pair within 2 r_max: not touching


def test_touching_bodies_never_collide_and_the_tolerance_is_inclusive():
    t = np.array([0.0, 1.0])
    pose = _line(np.array([[0.0, 0.5], [0.0, 0.25]]))  # radii 0.125: touch at t = 1
    m = _metrics(t, pose, body_radii=[0.125, 0.125], rendezvous_tolerance_m=0.25)
    assert m["collisions"] == 0 and m["first_collision_time_s"] is None
    assert m["min_pair_distance_collision_phase_m"] == 0.25
    assert m["final_max_distance_to_goal_m"] == 0.25  # exactly the tolerance: gathered
    assert m["converged"] is True and m["time_to_rendezvous_s"] == 1.0


def test_flags_given_as_numbers_are_read_as_flags():
    t = np.arange(4) * DT
    pose = _line(np.array([[0.0, 1.0, 3.0], [0.0, 0.5, 3.0], [0.0, 0.15, 3.0],
                           [0.0, 0.1, 3.0]]))
    pose[-1, :, 2] = [0.5, 1.0, -1.0]
    flags = dict(informed=[True, False, False],
                 collision_avoidance=np.array([True, True, True, False]))
    numbers = dict(informed=[1, 0, 0], collision_avoidance=np.array([1, 1, 1, 0]))
    a, b = _metrics(t, pose, **flags), _metrics(t, pose, **numbers)
    assert a == b
    assert a["collision_avoidance_off_time_s"] == 1.5 and a["first_collision_time_s"] == 1.0
    assert a["leader_final_heading_error_rad"] == 0.5
    assert a["follower_final_heading_error_rad"] == 1.0


def test_collision_margin_of_64_bodies_of_two_sizes_is_exact():
    """Up to 64 robots every pair is compared: the closest bodies here are two big ones
    (gap 0.05 m) whose nearest centres are small robots (gap 0.09 m)."""
    x = [0.0, 1.05, 0.0, 1.05] + [10.0 + 5.0 * k for k in range(60)]
    y = [0.0, 0.0, 0.6, -0.6] + [0.0] * 60
    pose = np.zeros((1, 64, 3))
    pose[0, :, 0], pose[0, :, 1] = x, y
    radii = np.array([0.5, 0.5, 0.01, 0.01] + [0.01] * 60)
    g = _diag(np.array([0.0]), pose, body_radii=radii)
    assert g["collision_margin_m"] == pytest.approx(0.05)


def test_tracking_of_an_arc_is_the_chord_over_the_period():
    """On an arc the pose difference over a period is the chord, along the heading at
    mid-period, of length v dt sinc(w dt / 2): the tracking error of an ideal unicycle is
    exactly v (1 - sinc); two samples are enough."""
    dt = 0.02
    v, w = np.array([0.2, 0.15]), np.array([3.0, -2.0])
    pose = np.zeros((2, 2, 3))
    pose[0, :, 2] = [0.3, -1.0]
    pose[1] = unicycle_step(pose[0], v, w, dt)
    cmd = np.tile(np.stack([v, w], axis=1), (2, 1, 1))
    g = _diag(np.array([0.0, dt]), pose, cmd_applied=cmd, control_dt_s=dt)
    half = w * dt / 2
    want = v * (1 - np.sin(half) / half)
    assert g["tracking_v_rms_mps"] == pytest.approx(np.sqrt(np.mean(want ** 2)), rel=1e-6)
    assert g["tracking_omega_rms_radps"] == pytest.approx(0.0, abs=1e-12)


def test_torque_saturation_needs_a_period_and_a_duration():
    pose1 = _line(np.zeros((1, 1)))
    assert _diag(np.array([0.0]), pose1, torque_saturated=np.ones((1, 1, 2)))[
        "torque_saturation_time_s"] is None  # one sample: no period
    pose2 = _line(np.zeros((2, 1)))
    sat = np.ones((2, 1, 2))
    g = _diag(np.array([0.0, 0.5]), pose2, torque_saturated=sat)
    assert g["torque_saturation_time_s"] == 0.5 and g["torque_saturation_fraction"] == 1.0
    g = _diag(np.array([1.0, 1.0]), pose2, torque_saturated=sat)  # two records, no time
    assert g["torque_saturation_time_s"] == 0.0
    assert g["torque_saturation_fraction"] == 0.0
    assert g["torque_saturation_max_wheel_fraction"] == 0.0


def test_lambda2_of_two_robots():
    from rendezvous.core.diagnostics import lambda2_series

    adj = np.zeros((2, 2, 2), bool)
    adj[1, 0, 1] = True  # sample 1: one directed edge, symmetrized: lambda2 = 2
    np.testing.assert_array_equal(lambda2_series(adj), [0.0, 2.0])


def test_pair_distances_min_computes_in_double_precision_and_quietly_with_nan():
    """float32 points are measured in float64 (sqrt 2 to the last bit, not float32's); a NaN
    robot lost at infinity (inf - inf = NaN against itself) is measured without a
    RuntimeWarning, and a NaN sample gives a NaN minimum."""
    import warnings

    assert pair_distances_min(np.array([[0, 0], [1, 1]], np.float32)) == math.sqrt(2.0)
    assert pair_distances_min([[0, 0], [3, 4]]) == 5.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert pair_distances_min([[0.0, 0.0], [np.inf, 0.0], [0.0, 2.0]]) == 2.0
        assert math.isnan(pair_distances_min([[0.0, 0.0], [np.nan, 0.0], [0.0, 2.0]]))


def test_unequal_bodies_that_touch_do_not_collide():
    """Radii 1/8 and 1/4 (a third body of 1/4 sets the candidate radius 1/2): centres
    exactly 3/8 apart touch, they do not overlap."""
    x = np.array([[0.0, 3.0, 10.0], [0.0, 0.375, 10.0], [0.0, 0.37, 10.0]])
    m = _metrics(np.array([0.0, 1.0, 2.0]), _line(x), body_radii=[0.125, 0.25, 0.25])
    assert m["collisions"] == 1 and m["first_collision_time_s"] == 2.0
    m = _metrics(np.array([0.0, 1.0]), _line(x[:2]), body_radii=[0.125, 0.25, 0.25])
    assert m["collisions"] == 0 and m["first_collision_time_s"] is None


def test_metrics_and_diagnostics_compute_in_double_precision_whatever_the_input():
    """float32 times, poses, radii, commands, slip, saturation and lambda2 give the float64
    results exactly: the functions convert their inputs."""
    rng = np.random.default_rng(4)
    t = (np.arange(30) * 0.1).astype(np.float32)
    pose = np.zeros((30, 4, 3), np.float32)
    pose[..., :2] = rng.normal(0.0, 0.7, (30, 4, 2))
    pose[..., 2] = rng.uniform(-3, 3, (30, 4))
    cmd = rng.normal(0.0, 0.2, (30, 4, 2)).astype(np.float32)
    radii = np.array([0.1, 0.15, 0.1, 0.2], np.float32)
    kw = dict(collision_avoidance=np.arange(30) < 20, edges=[[1, 0], [2, 1], [3, 0]])
    kw_m = dict(kw, goal_theta_rad=0.3)  # (float32 headings - 0.3 would round in float32)
    m32 = _metrics(t, pose, cmd=cmd, body_radii=radii, **kw_m)
    m64 = _metrics(t.astype(float), pose.astype(float), cmd=cmd.astype(float),
                   body_radii=radii.astype(float), **kw_m)
    assert m32 == m64
    extra = dict(slip=rng.normal(0.0, 0.1, (30, 4, 2)).astype(np.float32),
                 torque_saturated=rng.uniform(0, 1, (30, 4, 2)).astype(np.float32),
                 lambda2=rng.uniform(0, 1, 30).astype(np.float32))
    d32 = compute_diagnostics(t=t, pose=pose, cmd_applied=cmd, body_radii=radii,
                              sensing_radius_m=2.0, control_dt_s=0.1, converged=False,
                              **kw, **extra)
    d64 = compute_diagnostics(t=t.astype(float), pose=pose.astype(float),
                              cmd_applied=cmd.astype(float), body_radii=radii.astype(float),
                              sensing_radius_m=2.0, control_dt_s=0.1, converged=False, **kw,
                              **{k: v.astype(float) for k, v in extra.items()})
    assert d32 == d64

