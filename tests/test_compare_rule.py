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
from dataclasses import replace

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


# ----------------------------------------------------------------------------- the outputs


MD_HEAD = ("| policy | episodes | success | rendezvous | connectivity kept | collision-free "
           "| upright | time to rendezvous (s), median | final max distance to p* (m) "
           "| min separation (m), worst | longest edge (m), worst "
           "| effort ∫\\|τ\\|² dt (N² m² s) | return |")


def _row(policy, n, counts, **values):
    keys = ("success", "rendezvous", "connectivity_kept", "collision_free", "upright")
    return {"policy": policy, "episodes": n} | {
        f"{k}_count": c for k, c in zip(keys, counts, strict=True)} | values


def test_the_markdown_table_by_hand():
    """Two summary rows typed here: alpha with every statistic (rounded half away from the
    ties), beta whose two episodes diverged (no finite distance or separation: "–", the
    worsts as they are, nan and inf; no rendezvous time)."""
    alpha = _row("alpha", 4, (3, 4, 2, 3, 4), time_to_rendezvous_n=3,
                 time_to_rendezvous_s_median=41.26, time_to_rendezvous_s_median_ci95_lo=38.04,
                 time_to_rendezvous_s_median_ci95_hi=57.96,
                 final_max_distance_m_mean=0.4567, final_max_distance_m_std=0.0123,
                 min_separation_m_mean=0.31234, min_separation_m_std=0.02156,
                 min_separation_m_worst=0.25049, max_edge_m_mean=1.6789, max_edge_m_std=0.1234,
                 max_edge_m_worst=1.9876, effort_torque_sq_mean=12.346,
                 effort_torque_sq_std=1.234, return_mean=1234.6, return_std=56.4)
    beta = _row("beta", 2, (0, 0, 0, 2, 1), time_to_rendezvous_n=0,
                time_to_rendezvous_s_median=None, time_to_rendezvous_s_median_ci95_lo=None,
                time_to_rendezvous_s_median_ci95_hi=None,
                final_max_distance_m_mean=None, final_max_distance_m_std=None,
                min_separation_m_mean=None, min_separation_m_std=None,
                min_separation_m_worst=math.nan, max_edge_m_mean=None, max_edge_m_std=None,
                max_edge_m_worst=math.inf, effort_torque_sq_mean=3.5,
                effort_torque_sq_std=0.25, return_mean=12.0, return_std=0.0)
    want = "\n".join([
        MD_HEAD, "|" + "---|" * 13,
        "| alpha | 4 | 3/4 = 75 % [30, 95] | 4/4 = 100 % [51, 100] | 2/4 = 50 % [15, 85] "
        "| 3/4 = 75 % [30, 95] | 4/4 = 100 % [51, 100] | 41.3 [38.0, 58.0] (n=3) "
        "| 0.46 ± 0.01 | 0.312 ± 0.022, 0.250 | 1.68 ± 0.12, 1.99 | 12.35 ± 1.23 "
        "| 1235 ± 56 |",
        "| beta | 2 | 0/2 = 0 % [0, 66] | 0/2 = 0 % [0, 66] | 0/2 = 0 % [0, 66] "
        "| 2/2 = 100 % [34, 100] | 1/2 = 50 % [9, 91] | – | – | –, nan | –, inf "
        "| 3.50 ± 0.25 | 12 ± 0 |"]) + "\n"
    assert format_markdown([alpha, beta]) == want
    assert format_markdown([]) == MD_HEAD + "\n|" + "---|" * 13 + "\n"


def test_episodes_csv_and_config_json_hold_every_field(two, tmp_path):
    """episodes.csv: one row per episode, the columns in their documented order, None as an
    empty cell, the start rounded to 6 decimals, the fault's message (empty without
    one), "\\n" line ends; summary.csv with one policy (one row); config.json with the
    episode seeds and the versions of what ran."""
    import json

    import mujoco

    from rendezvous import __version__
    from rendezvous.errors import SimulationError
    from rendezvous.lab.compare import episode_seeds

    start = np.array([[1.23456789, -4e-7, 3.1415926535], [1.5000004, 0.0000016, -0.7]])
    good = replace(episode(two, "alpha", 0, "far"), initial_poses=start)
    bad, _ = driven(two, 1, fault=SimulationError("wheel went through the floor", time_s=1.0))
    eps = (good, bad)
    cfg = HarnessConfig(policies=("alpha", "d"), episodes=1, seed=3)
    res = CompareResult(cfg, eps, tuple(summarize(eps, ["alpha", "d"])), 0.25, 0.2, 2.0)
    write_outputs(res, tmp_path)
    text = (tmp_path / "episodes.csv").read_bytes().decode()
    assert "\r" not in text
    head = ["policy", "episode", "seed", "success", "steps", "termination",
            "min_separation_m", "effort_torque_sq", "mean_sq_action", "return",
            *good.metrics, "initial_poses", "fault"]
    assert text.splitlines()[0] == ",".join(head)
    rows = list(csv.DictReader(text.splitlines()))
    assert len(rows) == 2
    for row, r in zip(rows, eps, strict=True):
        assert (row["policy"], row["episode"], row["seed"]) == (r.policy, str(r.episode),
                                                                str(r.seed))
        assert (row["success"], row["steps"], row["termination"]) == (
            str(r.success), str(r.steps), r.termination)
        for key, v in (("min_separation_m", r.min_separation_m),
                       ("effort_torque_sq", r.effort_torque_sq),
                       ("mean_sq_action", r.mean_sq_action), ("return", r.episode_return),
                       *r.metrics.items()):
            assert row[key] == ("" if v is None else str(v)), key
    assert good.metrics["time_to_rendezvous_s"] is None  # "far": an empty cell
    assert json.loads(rows[0]["initial_poses"]) == [[1.234568, 0.0, 3.141593],
                                                    [1.5, 0.000002, -0.7]]
    assert rows[0]["fault"] == "" and rows[1]["fault"] == bad.fault
    assert "through the floor" in bad.fault
    info = json.loads((tmp_path / "config.json").read_text())
    assert info["policies"] == ["alpha", "d"] and info["seed"] == 3
    assert info["episode_seeds"] == episode_seeds(3, 1) and info["wall_time_s"] == 0.25
    assert (info["rendezvous_version"], info["mujoco"], info["numpy"]) == (
        __version__, mujoco.__version__, np.__version__)
    one = CompareResult(HarnessConfig(policies=("alpha",), episodes=1), (good,),
                        tuple(summarize([good], ["alpha"])), 0.5, 0.2, 2.0)
    write_outputs(one, tmp_path / "one")
    summ = list(csv.DictReader(open(tmp_path / "one" / "summary.csv")))
    assert [r["policy"] for r in summ] == ["alpha"] and summ[0]["success_count"] == "0"
    assert len(list(csv.DictReader(open(tmp_path / "one" / "episodes.csv")))) == 1


def test_a_compare_config_is_refused_field_by_field(monkeypatch):
    """Each field's bound, at its edge: the error names the field as written."""
    from rendezvous.errors import ScenarioError
    from rendezvous.lab import compare as cmp

    ok = HarnessConfig(policies=("nf", "consensus"), episodes=2)
    assert cmp._check_config(ok) is ok  # time_limit_s None: the scenario's duration
    assert cmp._check_config(replace(ok, time_limit_s=0.02, seed=0, jobs=1))
    for field, values in (("episodes", (True, 2.5, "3", 0)), ("seed", (True, 1.5, "2", -1)),
                          ("time_limit_s", (-1.0, 0.0, math.inf, math.nan, 10**400, "1")),
                          ("jobs", (0, True))):
        for v in values:
            with pytest.raises(ScenarioError) as err:
                cmp._check_config(replace(ok, **{field: v}))
            assert err.value.field == field, (field, v)
    monkeypatch.setattr(cmp, "MAX_JOBS", 12)
    three = ("nf", "consensus", "random")
    assert cmp._check_config(HarnessConfig(policies=three, episodes=4))  # 12: at the bound
    with pytest.raises(ScenarioError, match="5 episodes x 3 policies = 15 episodes"):
        cmp._check_config(HarnessConfig(policies=three, episodes=5))


def test_an_episode_scenario_starts_where_the_env_starts(tmp_path):
    """With random starts, episode_scenario writes in the poses the env draws after
    task.reseed(seed): here on a scenario whose MuJoCo adaptation changes what the draw
    depends on (R = 1.9 m), with overrides that do too (p*, a start), followers behind, and
    the seed kept."""
    from rendezvous import env as renv
    from rendezvous.env import InitConfig
    from rendezvous.lab.compare import episode_scenario
    from rendezvous.scenario.files import shipped_scenarios

    text = shipped_scenarios()["paper"].read_text().replace(
        'set = ["constants.switch_radius_m=0.0",',
        'set = ["constants.sensing_radius_m=1.9", "constants.switch_radius_m=0.0",')
    assert "sensing_radius_m=1.9" in text
    path = tmp_path / "adapted.toml"
    path.write_text(text)
    over = ("goal.x_m=0.75", "robots[0].x_m=-11.5")
    cfg = HarnessConfig(policies=("nf",), episodes=1, scenario=str(path), overrides=over,
                        time_limit_s=3.0, followers_behind=True)
    for seed in (5, 8):
        sc = episode_scenario(cfg, seed)
        assert sc.seed == seed and sc.duration_s == 3.0
        env = renv.load(str(path), overrides=list(over), random_init=True, time_limit=3.0,
                        init=InitConfig(followers_behind=True))
        env.task.reseed(seed)
        env.reset()
        np.testing.assert_allclose(sc.poses(), env.physics.poses(), rtol=0, atol=1e-12)
        plain = episode_scenario(replace(cfg, random_init=False), seed)
        assert plain.seed == seed and not np.allclose(plain.poses(), sc.poses())
