"""compare's success rule, counts and intervals on hand-made episodes.

Trajectories are written by hand (two robots, five samples) and go through the code
compare runs on every episode (:func:`rendezvous.lab.compare._episode_result`: the run's
metrics, the env's score, the success rule), then :func:`summarize`. The expected
success of each is worked out from its poses; the Wilson intervals from the formula
(Wilson 1927) with z = 1.959963984540054, and checked against published values.
"""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from rendezvous.lab.compare import (
    CompareResult,
    HarnessConfig,
    _episode_result,
    format_markdown,
    summarize,
    write_outputs,
)
from rendezvous.run.loop import Trajectory, finish_arrays, make_plant
from rendezvous.scenario import load_scenario

TWO = ("robots=[{name='leader', x_m=1.0, y_m=0.0, theta_rad=0.0, informed=true}, "
       "{name='f1', x_m=1.5, y_m=0.0, theta_rad=0.0}]")
Z95 = 1.959963984540054


def wilson(k: int, n: int) -> tuple[float, float]:
    p = k / n
    c = (p + Z95 ** 2 / (2 * n)) / (1 + Z95 ** 2 / n)
    h = Z95 / (1 + Z95 ** 2 / n) * math.sqrt(p * (1 - p) / n + Z95 ** 2 / (4 * n * n))
    return (0.0 if k == 0 else c - h), (1.0 if k == n else c + h)


def test_wilson_formula_of_this_file_matches_published_values():
    # Newcombe (1998), Table I: 15/148 -> 0.0624, 0.1605; 0/20 -> 0, 0.1611
    lo, hi = wilson(15, 148)
    assert (round(lo, 4), round(hi, 4)) == (0.0624, 0.1605)
    assert round(wilson(0, 20)[1], 4) == 0.1611


@pytest.fixture(scope="module")
def two():
    sc = load_scenario("paper", overrides=[TWO, "duration_s=2.0", "rendezvous_tolerance_m=0.6"])
    sc = sc.for_backend("mujoco")
    return sc, make_plant(sc, "mujoco", rng=np.random.default_rng(0))


START = np.array([[1.0, 0.0, 0.0], [1.5, 0.0, 0.0]])
END = np.array([[-0.1, 0.0, 0.0], [0.15, 0.0, 0.0]])  # 0.1 and 0.15 m from p*, 0.25 apart


def poses(kind: str) -> np.ndarray:
    """(5, 2, 3) samples at t = 0, 0.5, .., 2 s; avoidance on for the first three."""
    s = np.linspace(0.0, 1.0, 5)[:, None, None]
    p = START + s * (END - START)  # straight to p*: never closer than 0.25 m, edge <= 0.5 m
    if kind == "collided":  # f1 drives into the leader at t = 0.5 (0.1 m < 2 x 0.1 m)
        p[1, 1, :2] = p[1, 0, :2] + [0.1, 0.0]
    elif kind == "far":  # nobody moves: not within 0.6 m of p*
        p[:] = START
    elif kind == "edge":  # f1 2.5 m from the leader at t = 1 s (R = 2 m)
        p[2, 1, :2] = p[2, 0, :2] + [2.5, 0.0]
    elif kind == "late_collision":  # the same overlap, but after avoidance is off
        p[3, 1, :2] = p[3, 0, :2] + [0.1, 0.0]
    return p


def episode(two, name: str, e: int, kind: str, run_dir=None):
    sc, plant = two
    arrays = {"t": np.arange(5) * 0.5, "pose": poses(kind), "cmd": np.zeros((5, 2, 2)),
              "cmd_limited": np.zeros((5, 2, 2)), "cmd_applied": np.zeros((5, 2, 2)),
              "collision_avoidance": np.array([True, True, True, False, False])}
    traj = Trajectory(arrays=finish_arrays(sc, arrays), fault=None, wall_time_s=0.01)
    cfg = HarnessConfig(policies=(name,), episodes=1)
    where = None if run_dir is None else str(run_dir)
    return _episode_result((cfg, name, e, 100 + e, where), sc, plant, traj)


@pytest.mark.parametrize("kind, success, converged, collisions, connected", [
    ("good", True, True, 0, True),
    ("collided", False, True, 1, True),   # converged, but it collided: a failure
    ("far", False, False, 0, True),
    ("edge", False, True, 0, False),
    ("late_collision", True, True, 0, True),  # overlap with avoidance off is no collision
])
def test_success_is_every_guarantee_kept(two, kind, success, converged, collisions, connected):
    r = episode(two, "p", 0, kind)
    m = r.metrics
    assert (m["converged"], m["collisions"], m["connectivity_preserved"]) == (
        converged, collisions, connected)
    assert r.success is success
    assert r.termination == {"collided": "collision", "edge": "edge"}.get(kind, "")


def test_counts_and_wilson_intervals_of_several_policies(two, tmp_path):
    eps = ([episode(two, "alpha", e, k) for e, k in enumerate(("good", "collided", "good"))]
           + [episode(two, "beta", e, k) for e, k in enumerate(("far", "good", "edge", "good"))]
           + [episode(two, "gamma", 0, "collided")])
    rows = summarize(eps, ["alpha", "beta", "gamma"])
    want = {  # key: (alpha k/3, beta k/4, gamma k/1)
        "success": (2, 2, 0), "rendezvous": (3, 3, 1), "connectivity_kept": (3, 3, 1),
        "collision_free": (2, 4, 0), "upright": (3, 4, 1)}
    assert [r["policy"] for r in rows] == ["alpha", "beta", "gamma"]
    assert [r["episodes"] for r in rows] == [3, 4, 1]
    for key, ks in want.items():
        for row, k in zip(rows, ks, strict=True):
            n = row["episodes"]
            assert row[f"{key}_count"] == k, (row["policy"], key)
            assert row[f"{key}_rate"] == pytest.approx(k / n)
            lo, hi = wilson(k, n)
            assert row[f"{key}_ci95_lo"] == pytest.approx(lo, abs=1e-12), (row["policy"], key)
            assert row[f"{key}_ci95_hi"] == pytest.approx(hi, abs=1e-12), (row["policy"], key)
    # by hand: 2/3 -> [0.2077, 0.9385], 2/4 -> [0.1500, 0.8500]
    assert (round(rows[0]["success_ci95_lo"], 4), round(rows[0]["success_ci95_hi"], 4)) == (
        0.2077, 0.9385)
    assert (round(rows[1]["success_ci95_lo"], 4), round(rows[1]["success_ci95_hi"], 4)) == (
        0.15, 0.85)
    md = format_markdown(rows)
    assert "| alpha | 3 | 2/3 = 67 % [21, 94] |" in md
    assert "| beta | 4 | 2/4 = 50 % [15, 85] |" in md
    # the tables written: success per episode, the counts per policy
    res = CompareResult(HarnessConfig(policies=("alpha", "beta", "gamma"), episodes=4),
                        tuple(eps), tuple(rows), 0.1, 0.2, 2.0, None)
    write_outputs(res, tmp_path)
    ep_rows = list(csv.DictReader(open(tmp_path / "episodes.csv")))
    assert [r["success"] for r in ep_rows] == ["True", "False", "True", "False", "True",
                                               "False", "True", "False"]
    summ = list(csv.DictReader(open(tmp_path / "summary.csv")))
    assert [int(r["success_count"]) for r in summ] == [2, 2, 0]
    assert [int(r["collision_free_count"]) for r in summ] == [2, 4, 0]


@pytest.mark.parametrize("kind, steps", [("good", 4), ("collided", 1), ("edge", 2)])
def test_score_is_the_env_reward_summed_up_to_the_end(two, kind, steps):
    """The episode ends where the env would end it (sample 1 for the collision, 2 for
    the edge, else the last); the return is the env's team reward summed over samples
    1 .. that one (sample 0 is the reset, never rewarded)."""
    from rendezvous.env.reward import RewardConfig, reward_terms

    sc, _ = two
    r = episode(two, "p", 0, kind)
    assert r.steps == steps
    on = [True, True, True, False, False]
    want = 0.0
    for i in range(1, steps + 1):
        t = reward_terms(poses(kind)[i], on[i], edges=sc.initial_edges(), scenario=sc,
                         config=RewardConfig())
        want += t["goal"] * t["heading"] * t["connectivity"] * t["safety"]
    assert r.episode_return == pytest.approx(want, rel=1e-12)
    assert (want > 0.0) is (kind != "collided")  # the collision step earns 0 (safety)


def test_every_summary_statistic_by_hand(two):
    """Policy beta's four episodes: means, sample stds (ddof 1), worsts, the fault count and
    the time-to-rendezvous statistics over the episodes that reached p*; a policy with
    no episode is left out (and does not end the table); one episode has a std of 0."""
    eps = [episode(two, "beta", e, k) for e, k in enumerate(("far", "good", "edge", "good"))]
    eps.append(episode(two, "solo", 0, "good"))
    rows = summarize(eps, ["nobody", "beta", "solo"])
    assert [r["policy"] for r in rows] == ["beta", "solo"]
    row, solo = rows
    sep = np.array([r.min_separation_m for r in eps[:4]])
    edge = np.array([r.metrics["max_edge_length_m"] for r in eps[:4]])
    fmax = np.array([r.metrics["final_max_distance_to_goal_m"] for r in eps[:4]])
    ret = np.array([r.episode_return for r in eps[:4]])
    ttr = np.array([r.metrics["time_to_rendezvous_s"] for r in eps[:4]
                    if r.metrics["time_to_rendezvous_s"] is not None])
    assert len(ttr) == 3 and row["time_to_rendezvous_n"] == 3
    for key, v in (("min_separation_m", sep), ("max_edge_m", edge),
                   ("final_max_distance_m", fmax), ("return", ret),
                   ("time_to_rendezvous_s", ttr)):
        assert row[f"{key}_mean"] == pytest.approx(v.mean(), rel=1e-12), key
        assert row[f"{key}_std"] == pytest.approx(v.std(ddof=1), rel=1e-12), key
    assert row["min_separation_m_worst"] == sep.min() and row["max_edge_m_worst"] == edge.max()
    assert row["effort_torque_sq_mean"] == 0.0 and row["effort_torque_sq_std"] == 0.0
    assert row["mean_sq_action_mean"] == 0.0 and row["fault_count"] == 0
    assert row["wall_time_s_mean"] == pytest.approx(0.01)
    assert solo["min_separation_m_std"] == 0.0 and solo["return_std"] == 0.0
    assert solo["time_to_rendezvous_n"] == 1


def test_an_episode_with_a_run_dir_writes_the_run(two, tmp_path):
    from rendezvous.run.rundir import read_run

    r = episode(two, "consensus", 0, "good", tmp_path / "ep")
    run = read_run(tmp_path / "ep")
    assert run.info["backend"] == "mujoco" and run.info["policy"] == "consensus"
    assert run.model_xml is not None and "<mujoco" in run.model_xml
    assert run.metrics["converged"] is r.metrics["converged"] is True
    np.testing.assert_array_equal(run.pose, poses("good"))


def driven(two, e, *, fault=None):
    """The "good" poses with the leader turned 1.5 rad (heading term < 1), commands applied:
    sample 0 (never scored) (5, 5) for both; then the leader at its v limit, (0.22, 0),
    at sample 1 and (0.11, -1.42) = half its limits after; f1 (-0.5, 4) beyond both of
    its limits (0.22 m/s, 2.84 rad/s: clipped to (-1, 1))."""
    sc, plant = two
    p = poses("good")
    p[:, 0, 2] = 1.5
    cmd = np.zeros((5, 2, 2))
    cmd[0] = 5.0
    cmd[1:, 0] = [0.11, -1.42]
    cmd[1, 0] = [0.22, 0.0]
    cmd[1:, 1] = [-0.5, 4.0]
    arrays = {"t": np.arange(5) * 0.5, "pose": p, "cmd": cmd, "cmd_limited": cmd,
              "cmd_applied": cmd, "collision_avoidance": np.array([True] * 3 + [False] * 2)}
    traj = Trajectory(arrays=finish_arrays(sc, arrays), fault=fault, wall_time_s=0.01)
    cfg = HarnessConfig(policies=("d",), episodes=1)
    return _episode_result((cfg, "d", e, 7 + e, None), sc, plant, traj), traj


def test_action_size_separation_and_seed_of_an_episode_by_hand(two):
    r, _ = driven(two, 0)
    # sample 1: leader 1^2 + 0 = 1; samples 2..4: 0.5^2 + 0.5^2 = 0.5; f1 always 1 + 1 = 2:
    # the mean over 4 samples x 2 robots (1 + 2 + 3 x 2.5) / 8 = 1.3125
    assert r.mean_sq_action == pytest.approx(1.3125, rel=1e-12)
    assert r.min_separation_m == pytest.approx(0.25, rel=1e-12)  # positions only
    assert r.seed == 7 and isinstance(r.seed, int) and r.fault is None


def test_a_faulted_episode_fails_and_says_so(two):
    from rendezvous.errors import SimulationError

    r, _ = driven(two, 1, fault=SimulationError("wheel went through the floor", time_s=1.0))
    assert r.success is False and r.termination == "fault"
    assert r.fault is not None and "through the floor" in r.fault


def test_score_with_its_reward_config_and_the_heading_term(two):
    from rendezvous.env.reward import RewardConfig, reward_terms
    from rendezvous.lab.compare import score_run

    sc, _ = two
    _, traj = driven(two, 0)
    cfg = RewardConfig(goal_margin_m=3.0, heading_weight=0.8)
    want = 0.0
    for i in range(1, 5):
        t = reward_terms(traj.arrays["pose"][i], i < 3, edges=sc.initial_edges(), scenario=sc,
                         config=cfg)
        assert t["heading"] < 1.0  # the leader is turned away from theta*
        want += t["goal"] * t["heading"] * t["connectivity"] * t["safety"]
    reason, k, total = score_run(sc, traj.arrays, reward=cfg)
    assert (reason, k) == ("", 4) and total == pytest.approx(want, rel=1e-12)
    assert score_run(sc, traj.arrays)[2] != pytest.approx(want, rel=1e-6)


def test_summary_means_stds_and_medians_of_distinct_values(two):
    """Episodes given distinct efforts, action sizes and times to p* (replaced in the
    hand-made results) so each mean, std and median differs from the others."""
    import dataclasses

    from rendezvous.core.stats import median_interval

    base = [episode(two, "p", e, k) for e, k in enumerate(("good", "edge", "good", "good",
                                                           "far"))]
    eff, act, ttr = [1.0, 4.0, 2.0, 8.0, 5.0], [0.1, 0.3, 0.2, 0.6, 0.9], [1.0, 2.0, 1.5, 0.5]
    eps = [dataclasses.replace(r, effort_torque_sq=eff[i], mean_sq_action=act[i],
                               metrics=dict(r.metrics, time_to_rendezvous_s=(
                                   ttr[i] if i < 4 else None)))
           for i, r in enumerate(base)]
    eps += [dataclasses.replace(episode(two, "pair", e, "good"), effort_torque_sq=x)
            for e, x in enumerate((3.0, 6.0))]
    row, pair = summarize(eps, ["p", "pair"])
    assert row["effort_torque_sq_mean"] == pytest.approx(4.0)
    assert row["effort_torque_sq_std"] == pytest.approx(np.std(eff, ddof=1))
    assert row["mean_sq_action_mean"] == pytest.approx(0.42)
    edges = [r.metrics["max_edge_length_m"] for r in eps[:5]]
    assert row["max_edge_m_mean"] == pytest.approx(np.mean(edges))
    assert row["max_edge_m_mean"] != pytest.approx(np.std(edges, ddof=1))
    med, lo, hi = median_interval(ttr)
    assert row["time_to_rendezvous_s_median"] == 1.25 == med  # of 0.5, 1, 1.5, 2
    assert (row["time_to_rendezvous_s_median_ci95_lo"],
            row["time_to_rendezvous_s_median_ci95_hi"]) == (lo, hi)
    assert pair["effort_torque_sq_std"] == pytest.approx(3.0 / np.sqrt(2.0))


THREE = ("robots=[{name='leader', x_m=1.0, y_m=0.0, theta_rad=0.0, informed=true}, "
         "{name='f1', x_m=1.5, y_m=0.0, theta_rad=0.0}, "
         "{name='f2', x_m=1.0, y_m=0.6, theta_rad=0.0}]")


@pytest.fixture(scope="module")
def three():
    sc = load_scenario("paper", overrides=[THREE, "duration_s=1.0"]).for_backend("mujoco")
    return sc, make_plant(sc, "mujoco", rng=np.random.default_rng(0))


def _three_episode(three, cmd, *, fault=None):
    sc, plant = three
    t = len(cmd)
    p = np.broadcast_to(np.array([[1.0, 0.0, 0.0], [1.5, 0.0, 0.0], [1.0, 0.6, 0.0]]),
                        (t, 3, 3)).copy()
    arrays = {"t": np.arange(t) * 0.5, "pose": p, "cmd": cmd, "cmd_limited": cmd,
              "cmd_applied": cmd, "collision_avoidance": np.ones(t, dtype=bool)}
    traj = Trajectory(arrays=finish_arrays(sc, arrays), fault=fault, wall_time_s=0.01)
    cfg = HarnessConfig(policies=("d",), episodes=1)
    return _episode_result((cfg, "d", 0, 3, None), sc, plant, traj)


def test_action_size_is_per_robot_and_sample_with_three_robots(three):
    """Three robots (limits 0.22 m/s, 2.84 rad/s), samples 1 and 2 scored: the leader at
    half its v limit (0.25), f1 at half its omega limit (0.25), f2 at both limits (2):
    (2 x 2.5) / (2 samples x 3 robots) = 5/6. Summing over the robots instead of the two
    action components gives 5/4; with two robots the two coincide."""
    cmd = np.zeros((3, 3, 2))
    cmd[0] = 9.0  # sample 0: the command before the first period, never scored
    cmd[1:, 0] = [0.11, 0.0]
    cmd[1:, 1] = [0.0, -1.42]
    cmd[1:, 2] = [0.22, 2.84]
    r = _three_episode(three, cmd)
    assert r.mean_sq_action == pytest.approx(5.0 / 6.0, rel=1e-12)


def test_an_episode_with_no_scored_sample_has_action_size_zero(three):
    """A fault before the first control period leaves one sample (t = 0): no action was
    scored, so the mean square action is 0 (not the NaN of an empty mean)."""
    from rendezvous.errors import SimulationError

    r = _three_episode(three, np.full((1, 3, 2), 9.0),
                       fault=SimulationError("the plant diverged", time_s=0.0))
    assert r.mean_sq_action == 0.0 and r.success is False and r.termination == "fault"
