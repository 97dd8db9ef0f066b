"""Policies and the comparison harness (`rendezvous compare`)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from rendezvous import env as renv
from rendezvous.cli import main
from rendezvous.core.metrics import METRIC_KEYS
from rendezvous.env import policies as pol
from rendezvous.errors import UnknownNameError
from rendezvous.lab.compare import (
    EpisodeResult,
    HarnessConfig,
    compare,
    episode_seeds,
    format_markdown,
    run_episode,
    summarize,
)
from rendezvous.policies.baselines import _qp_plane


def test_unknown_policy_lists_the_valid_names():
    env = renv.load("paper", time_limit=0.1)
    with pytest.raises(UnknownNameError) as err:
        pol.make_policy("pid", env)
    assert str(err.value) == ("unknown policy 'pid'; valid: barrier, consensus, ji_egerstedt, "
                              "nf, nf_robust, nf_robust-INGREDIENT, random")
    with pytest.raises(UnknownNameError):
        compare(HarnessConfig(policies=("nf", "pid"), episodes=1))


def test_cli_compare_unknown_policy_exits_2(capsys):
    assert main(["compare", "--policies", "nf,bogus", "--episodes", "1", "--quiet"]) == 2
    valid = ("valid: barrier, consensus, ji_egerstedt, nf, nf_robust, nf_robust-INGREDIENT, "
             "random")
    assert valid in capsys.readouterr().err


def test_episode_seeds():
    a = episode_seeds(3, 5)
    assert a == episode_seeds(3, 5) and len(set(a)) == 5
    assert a[:2] == episode_seeds(3, 2)
    assert a != episode_seeds(4, 5)


@pytest.mark.parametrize("name", ["nf", "consensus", "barrier", "ji_egerstedt", "nf_robust"])
def test_decentralized_policies_read_only_their_row(name):
    """Row i of the action depends on row i of the local observation only."""
    env = renv.load("paper", seed=4, random_init=True, time_limit=1.0)
    policy = pol.make_policy(name, env)
    ts = env.reset()
    for _ in range(3):
        ts = env.step(policy(ts))
    base = policy(ts)
    rng = np.random.default_rng(0)
    for i in range(6):
        obs = {k: v.copy() for k, v in ts.observation.items()}
        others = np.arange(6) != i
        for key, value in obs.items():
            if key in ("informed",):  # a robot's role is configuration, not sensing
                continue
            value[others] = value[others] + rng.uniform(0.05, 0.3, size=value[others].shape) \
                * (1.0 if key not in ("neighbour_mask", "neighbour_in_set",
                                      "collision_avoidance") else 0.0)
        perturbed = policy(ts._replace(observation=obs))
        np.testing.assert_array_equal(perturbed[i], base[i])
        assert not np.array_equal(perturbed[others], base[others])


def test_qp_plane_is_the_exact_projection():
    rng = np.random.default_rng(0)
    grid = np.stack(np.meshgrid(np.linspace(-4, 4, 401), np.linspace(-4, 4, 401)), -1)
    grid = grid.reshape(-1, 2)
    for _ in range(40):
        c = 4
        a = rng.normal(size=(1, c, 2))
        b = rng.uniform(0.0, 1.0, size=(1, c))
        active = rng.random((1, c)) < 0.8
        u0 = rng.normal(size=(1, 2)) * 2.0
        u = _qp_plane(u0, a, b, active)[0]
        assert np.all(a[0][active[0]] @ u <= b[0][active[0]] + 1e-9)
        feas = np.all(grid @ a[0][active[0]].T <= b[0][active[0]], axis=1)
        best = np.min(np.sum((grid[feas] - u0[0]) ** 2, axis=1))
        assert np.sum((u - u0[0]) ** 2) <= best + 1e-12


def test_consensus_informed_robot_heads_for_the_goal():
    env = renv.load("paper", time_limit=0.1)
    ts = env.reset()
    a = pol.consensus_policy(env)(ts)
    goal_rel = ts.observation["goal_rel"][0, :2]
    bearing = np.arctan2(goal_rel[1], goal_rel[0]) - ts.observation["heading"][0]
    assert np.sign(a[0, 1]) == np.sign(np.sin(bearing))


def test_run_episode_uses_the_metrics_vocabulary():
    env = renv.load("paper", time_limit=1.0)
    res = run_episode(env, pol.nf_policy(env), seed=0, policy_name="nf")
    assert set(METRIC_KEYS) <= set(res.metrics)
    assert res.steps == 50 and res.termination == ""
    assert res.metrics["final_time_s"] == pytest.approx(1.0)
    assert res.effort_torque_sq > 0.0 and res.min_separation_m > 0.2
    assert not res.success  # 1 s is far too short to gather


HEAD_ON = ("robots=[{name='leader', x_m=1.0, y_m=0.0, theta_rad=0.3, informed=true}, "
           "{name='f1', x_m=1.4, y_m=0.0, theta_rad=0.0}]")
# the leader ahead beyond its v limit, f1 backing into it beyond its own, both turning a
# little: clipped to the box [-1, 1], each step's sum of squares is 1 + 0.04 + 1 + 0.01
HEAD_ON_ACTION = np.array([[1.7, -0.2], [-2.5, 0.1]])


def _stepped(env, seed, policy):
    """The env driven step by step here, as the harness is documented to record it."""
    env.task.reseed(seed)
    ts = env.reset()
    pose, cmd, on, rew = [env.physics.poses()], [], [env.task.avoidance_on], []
    while not ts.last():
        ts = env.step(np.asarray(policy(ts), float))
        cmd.append(env.task.last_command.copy())
        pose.append(env.physics.poses())
        on.append(env.task.avoidance_on)
        rew.append(float(ts.reward))
    return np.asarray(pose), np.asarray(cmd), np.asarray(on, bool), np.asarray(rew)


def test_run_episode_records_the_episode_the_env_steps():
    """run_episode on a head-on pair (f1 backs into the leader: a collision ends the
    episode), against the same env stepped by hand: every array, the labels, the
    action size with the box clipped, the separation, the return, the effort, and the
    metrics of the recorded arrays."""
    import time

    from rendezvous.core.metrics import compute_metrics

    over = [HEAD_ON, "rendezvous_tolerance_m=20.0"]
    env = renv.load("paper", time_limit=1.0, overrides=over)
    t0 = time.perf_counter()
    res, arr = run_episode(env, lambda ts: HEAD_ON_ACTION, seed=11, policy_name="head-on",
                           episode=3, record=True)
    elapsed = time.perf_counter() - t0
    ref = renv.load("paper", time_limit=1.0, overrides=over)
    pose, cmd, on, rew = _stepped(ref, 11, lambda ts: HEAD_ON_ACTION)
    steps = len(cmd)
    assert 0 < steps < 50 and res.steps == steps and res.termination == "collision"
    assert set(arr) == {"t", "pose", "cmd", "collision_avoidance", "reward"}
    np.testing.assert_array_equal(arr["t"], np.arange(steps + 1) * 0.02)
    np.testing.assert_array_equal(arr["pose"], pose)
    np.testing.assert_array_equal(arr["cmd"][:-1], cmd)
    np.testing.assert_array_equal(arr["cmd"][-1], cmd[-1])  # the last command, held
    assert arr["collision_avoidance"].dtype == bool and on.all()
    np.testing.assert_array_equal(arr["collision_avoidance"], on)
    np.testing.assert_array_equal(arr["reward"], rew)
    assert (res.policy, res.episode, res.seed) == ("head-on", 3, 11)
    assert res.fault is None and not res.success
    np.testing.assert_array_equal(res.initial_poses, pose[0])
    assert res.mean_sq_action == pytest.approx(2.05 / 2, rel=1e-12)
    d = np.hypot(*(pose[:, 0, :2] - pose[:, 1, :2]).T)
    assert res.min_separation_m == pytest.approx(d.min(), rel=1e-12)  # positions only
    assert d.min() < 0.2  # the overlap of the collision
    assert res.episode_return == pytest.approx(rew.sum(), rel=1e-12)
    assert res.effort_torque_sq == float(np.mean(ref.physics.effort())) > 0.0
    assert 0.0 < res.metrics["wall_time_s"] <= elapsed
    want = compute_metrics(
        t=np.arange(steps + 1) * 0.02, pose=pose, cmd=np.concatenate([cmd, cmd[-1:]]),
        collision_avoidance=on, informed=np.array([True, False]),
        edges=np.array([[0, 1], [1, 0]]), body_radii=np.array([0.1, 0.1]),
        goal_xy=np.zeros(2), goal_theta_rad=0.0, sensing_radius_m=2.0,
        rendezvous_tolerance_m=20.0, wall_time_s=res.metrics["wall_time_s"])
    assert res.metrics == want
    first = np.flatnonzero(d < 0.2)[0]  # 2 x the 0.1 m body radius
    assert want["collisions"] == 1 and want["first_collision_time_s"] == first * 0.02
    assert want["collision_avoidance_off_time_s"] is None and want["converged"]
    # the mean is over steps x robots: one robot, one step, 1 + 0.04
    one = renv.load("paper", time_limit=0.02, overrides=[
        "robots=[{name='leader', x_m=1.0, y_m=0.0, theta_rad=0.3, informed=true}]"])
    solo = run_episode(one, lambda ts: HEAD_ON_ACTION[:1], seed=0)
    assert solo.steps == 1 and solo.mean_sq_action == pytest.approx(1.04, rel=1e-12)


def test_run_episode_success_and_a_fault_mid_episode():
    """nf within a 20 m tolerance for 0.5 s: converged, connected, no collision: a
    success. A fault mid-episode (the policy corrupts a velocity at step 5, MuJoCo's
    check raises) ends it there: termination "fault", the message kept, not a success,
    the 5 steps before it recorded; at the first step, nothing but the start."""
    env = renv.load("paper", time_limit=0.5, overrides=["rendezvous_tolerance_m=20.0"])
    ok, arr = run_episode(env, pol.nf_policy(env), seed=0, record=True)
    assert ok.success and ok.steps == 25 and ok.termination == "" and ok.fault is None
    assert ok.metrics["converged"] and ok.metrics["collisions"] == 0
    assert (ok.policy, ok.episode) == ("", 0)  # the default labels
    ref = renv.load("paper", time_limit=0.5, overrides=["rendezvous_tolerance_m=20.0"])
    _, cmd, _, _ = _stepped(ref, 0, pol.nf_policy(ref))
    assert not np.array_equal(cmd[-1], cmd[-2]) and not np.array_equal(cmd[-1], cmd[1])
    np.testing.assert_array_equal(arr["cmd"], np.concatenate([cmd, cmd[-1:]]))
    nf = pol.nf_policy(env)
    k = [0]

    def corrupting(ts):
        k[0] += 1
        if k[0] == 6:
            env.physics.data.qvel[0] = np.nan
        return nf(ts)

    bad, arr = run_episode(env, corrupting, seed=0, record=True)
    assert bad.termination == "fault" and not bad.success and bad.steps == 5
    assert bad.fault and ("MuJoCo warning" in bad.fault or "non-finite" in bad.fault)
    assert arr["pose"].shape == (6, 6, 3) and arr["cmd"].shape == (6, 6, 2)
    np.testing.assert_array_equal(arr["pose"][0], ok.initial_poses)
    k[0] = 5  # a fault at the first step: no step recorded, the command row is zeros
    first, arr = run_episode(env, corrupting, seed=0, record=True)
    assert first.termination == "fault" and first.steps == 0 and first.mean_sq_action == 0.0
    assert arr["pose"].shape == (1, 6, 3) and arr["reward"].shape == (0,)
    np.testing.assert_array_equal(arr["cmd"], np.zeros((1, 6, 2)))


def test_compare_same_starts_tables_and_figure(tmp_path):
    """Three 1 s episodes of two policies with a rendezvous tolerance of 13 m, between
    the episodes' final distances to p* (measured: nf 12.58, 12.96, 15.09 m; random
    12.70, 13.06, 15.21 m), so the success counts differ and are not 0: nf 2/3,
    random 1/3; each count is that of the episodes.csv rows, each interval Wilson's."""
    cfg = HarnessConfig(policies=("nf", "random"), episodes=3, seed=1, time_limit_s=1.0,
                        overrides=("rendezvous_tolerance_m=13.0",))
    res = compare(cfg, out=tmp_path, progress=False)
    assert [r.policy for r in res.episodes] == ["nf"] * 3 + ["random"] * 3
    for e in range(3):
        starts = [r.initial_poses for r in res.episodes if r.episode == e]
        np.testing.assert_array_equal(starts[0], starts[1])
    assert not np.array_equal(res.episodes[0].initial_poses, res.episodes[1].initial_poses)
    for name in ("episodes.csv", "summary.csv", "summary.md", "compare.png", "config.json"):
        assert (tmp_path / name).stat().st_size > 0
    eps = list(csv.DictReader(open(tmp_path / "episodes.csv")))
    for r in eps:  # success is the rule on the episode's own numbers
        want = (float(r["final_max_distance_to_goal_m"]) <= 13.0
                and r["connectivity_preserved"] == "True" and r["collisions"] == "0")
        assert (r["success"] == "True") is want
    rows = list(csv.DictReader(open(tmp_path / "summary.csv")))
    assert [r["policy"] for r in rows] == ["nf", "random"]
    assert [int(r["success_count"]) for r in rows] == [2, 1]
    z = 1.959963984540054
    for row in rows:
        k = sum(r["success"] == "True" for r in eps if r["policy"] == row["policy"])
        n = 3
        assert int(row["success_count"]) == k and float(row["success_rate"]) == k / n
        c = (k / n + z * z / (2 * n)) / (1 + z * z / n)
        h = z / (1 + z * z / n) * np.sqrt(k / n * (1 - k / n) / n + z * z / (4 * n * n))
        assert float(row["success_ci95_lo"]) == pytest.approx(c - h, abs=1e-9)
        assert float(row["success_ci95_hi"]) == pytest.approx(c + h, abs=1e-9)
    assert [r["upright_count"] for r in rows] == ["3", "3"]  # nobody tips over in 1 s
    assert all(r["tip_overs"] == "0" for r in eps)
    md = (tmp_path / "summary.md").read_text()
    assert "| collision-free | upright |" in md.splitlines()[0]
    assert md.startswith("| policy |") and "| nf | 3 | 2/3 = 67 % [21, 94] |" in md
    assert "| random | 3 | 1/3 = 33 % [6, 79] |" in md
    info = json.loads((tmp_path / "config.json").read_text())
    assert info["episode_seeds"] == episode_seeds(1, 3)


def test_summary_counts_episodes_with_a_tip_over_as_not_upright():
    """3 episodes: no tip-over, one robot over, two robots over: upright 1/3; an episode
    from before the key existed (no tip_overs) counts as upright."""
    def ep(i, tips):
        m = {"time_to_rendezvous_s": None, "final_max_distance_to_goal_m": 1.0,
             "max_edge_length_m": 1.0, "converged": False, "connectivity_preserved": True,
             "collisions": 0, "wall_time_s": 1.0}
        if tips is not None:
            m["tip_overs"] = tips
        return EpisodeResult(policy="p", episode=i, seed=i, success=False, steps=1,
                             termination="", fault=None, metrics=m, min_separation_m=0.3,
                             effort_torque_sq=1.0, mean_sq_action=0.1, episode_return=0.0,
                             initial_poses=np.zeros((2, 3)))

    (row,) = summarize([ep(0, 0), ep(1, 1), ep(2, 2)], ["p"])
    assert (row["upright_count"], row["collision_free_count"]) == (1, 3)
    assert "| 1/3 = 33 % [6, 79] |" in format_markdown([row])
    (row,) = summarize([ep(0, None)], ["p"])
    assert row["upright_count"] == 1


def test_cli_compare(tmp_path, capsys):
    out = tmp_path / "cmp"
    assert main(["compare", "--policies", "consensus,barrier", "--episodes", "1",
                 "--time-limit", "0.5", "--init", "behind", "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "| consensus | 1 |" in text and "| barrier | 1 |" in text
    assert (out / "summary.md").is_file()
