"""The dm_control env's action mapping against the robots' motion, each reward term and
each termination against hand computations, and the local view (fast tier)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rendezvous import env as renv
from rendezvous.core.sensing import SensedGraph
from rendezvous.env.reward import RewardConfig, reward_terms, termination
from rendezvous.policies.base import Team, local_view

SETTLE, MEASURE = 40, 25  # control steps (50 Hz): settle 0.8 s, then measure over 0.5 s


def _drive(env, action):
    """Hold ``action`` for SETTLE + MEASURE steps; (v, omega, wheel speeds) of each robot
    from its poses over the last MEASURE steps (m/s, rad/s, rad/s)."""
    env.reset()
    for _ in range(SETTLE):
        env.step(action)
    p0 = env.physics.poses()
    heading = []
    for _ in range(MEASURE):
        env.step(action)
        heading.append(env.physics.poses()[:, 2])
    p1 = env.physics.poses()
    dt = MEASURE * env.task.scenario.timing.control_dt_s
    dth = np.unwrap(np.concatenate([p0[None, :, 2], np.array(heading)]), axis=0)
    mid = p0[:, 2] + 0.5 * (dth[-1] - dth[0])
    dp = p1[:, :2] - p0[:, :2]
    along = dp[:, 0] * np.cos(mid) + dp[:, 1] * np.sin(mid)
    chord = np.sinc((dth[-1] - dth[0]) / (2 * np.pi))  # an arc's chord / its length
    return along / chord / dt, (dth[-1] - dth[0]) / dt, env.physics.wheel_speeds()


def test_unicycle_actions_move_the_robots_with_their_sign_and_scale():
    env = renv.load("paper", time_limit=10.0)
    task = env.task
    a = np.array([[0.0, 0.0], [0.5, 0.0], [-0.5, 0.0], [0.0, 0.5], [0.0, -0.5], [0.3, 0.3]])
    v, w, _ = _drive(env, a)
    want_v = a[:, 0] * task.v_max  # a = (v / v_max, omega / omega_max)
    want_w = a[:, 1] * task.omega_max
    np.testing.assert_allclose(v, want_v, rtol=0.01, atol=2e-4)
    np.testing.assert_allclose(w, want_w, rtol=0.01, atol=3e-3)
    np.testing.assert_array_equal(task.last_command, np.stack([want_v, want_w], axis=1))


def test_a_full_action_is_capped_by_the_wheels_and_beyond_it_clipped():
    """v_max = 0.22 m/s needs 6.7 rad/s at the wheels: the driver's 6 rad/s cap gives
    6 r_eff = 0.197 m/s (README); an action of 3 is clipped to 1."""
    env = renv.load("paper", time_limit=10.0)
    r = env.physics.rolling_radius_m
    a = np.zeros((6, 2))
    a[1, 0], a[2, 0] = 1.0, 3.0
    v, _, wheels = _drive(env, a)
    np.testing.assert_allclose(v[1:3], 6.0 * r[1:3], rtol=0.01)
    np.testing.assert_allclose(wheels[1:3], 6.0, rtol=0.01)
    np.testing.assert_array_equal(env.task.last_command[2], [0.22, 0.0])


def test_wheel_actions_are_wheel_speed_references():
    env = renv.load("paper", time_limit=10.0, action="wheels")
    task = env.task
    a = np.array([[0.0, 0.0], [0.3, 0.3], [-0.3, -0.3], [-0.3, 0.3], [0.5, 0.2], [-0.1, -0.6]])
    v, w, wheels = _drive(env, a)
    ref = a * task.wheel_max[:, None]  # (w_left, w_right) / wheel_speed_max
    np.testing.assert_allclose(wheels, ref, rtol=0.02, atol=0.02)
    r = env.physics.rolling_radius_m
    np.testing.assert_allclose(v, r * (ref[:, 0] + ref[:, 1]) / 2, rtol=0.01, atol=2e-4)
    np.testing.assert_allclose(w, r * (ref[:, 1] - ref[:, 0]) / task.track, rtol=0.01,
                               atol=3e-3)
    cmd = task.last_command
    np.testing.assert_allclose(cmd[:, 0], r * (ref[:, 0] + ref[:, 1]) / 2, rtol=1e-15)
    np.testing.assert_allclose(cmd[:, 1], r * (ref[:, 1] - ref[:, 0]) / task.track, rtol=1e-15)


@pytest.mark.parametrize("mode", ["unicycle", "wheels"])
def test_command_to_action_inverts_and_clips(mode):
    env = renv.load("paper", time_limit=0.2, action=mode)
    env.reset()
    task, ph = env.task, env.physics
    r, L = ph.rolling_radius_m, task.track
    cmd = np.array([[0.1, 0.5], [-0.05, -1.0], [0.0, 2.0], [0.15, 0.0], [-0.02, 0.3],
                    [5.0, -40.0]])
    a = task.command_to_action(cmd, ph)
    if mode == "unicycle":
        want = cmd / np.array([0.22, 2.84])
    else:
        want = np.stack([(cmd[:, 0] - cmd[:, 1] * L / 2) / r,
                         (cmd[:, 0] + cmd[:, 1] * L / 2) / r], axis=1) / 6.0
    np.testing.assert_allclose(a, np.clip(want, -1, 1), rtol=1e-14)
    assert np.abs(want[5]).max() > 1 and np.abs(a[5]).max() == 1.0  # clipped
    back = task.action_to_command(a, ph)
    np.testing.assert_allclose(back[:5], cmd[:5], rtol=1e-14, atol=1e-16)
    np.testing.assert_array_equal(task.action_to_command(3.0 * a, ph),
                                  task.action_to_command(np.clip(3.0 * a, -1, 1), ph))


def test_command_actions_are_the_commands_clipped_to_each_robots_limits():
    """action="command": (v m/s, omega rad/s) as given inside [-0.22, 0.22] x [-2.84, 2.84]
    (the paper robots' limits), clipped to that box outside it, both ways; one step hands
    the command to the robots bit for bit."""
    env = renv.load("paper", time_limit=0.2, action="command")
    env.reset()
    task, ph = env.task, env.physics
    cmd = np.array([[0.1, 0.5], [-0.05, -1.0], [0.3, 2.0], [-0.4, 0.0], [0.02, 3.5],
                    [-0.021, -9.0]])
    want = np.array([[0.1, 0.5], [-0.05, -1.0], [0.22, 2.0], [-0.22, 0.0], [0.02, 2.84],
                     [-0.021, -2.84]])
    np.testing.assert_array_equal(task.action_to_command(cmd, ph), want)
    np.testing.assert_array_equal(task.command_to_action(cmd, ph), want)
    spec = task.action_spec(ph)
    np.testing.assert_array_equal(spec.maximum, np.tile([0.22, 2.84], (6, 1)))
    np.testing.assert_array_equal(spec.minimum, -spec.maximum)
    env.step(cmd)
    np.testing.assert_array_equal(task.last_command, want)


# ----------------------------------------------------------------------------- reward terms


@pytest.fixture(scope="module")
def paper_env():
    env = renv.load("paper", time_limit=1.0)
    env.reset()
    return env


def _terms(env, pose, avoidance=True, config=None):
    return reward_terms(pose, avoidance, edges=env.task.initial_edges(),
                        scenario=env.task.scenario, config=config or RewardConfig())


def test_goal_term_is_the_mean_of_a_reciprocal_tolerance(paper_env):
    """1 within the tolerance (0.6 m), 0.1 at R_r = 11.5 m beyond it:
    1 / (9 (d - tol) / R_r + 1)."""
    sc = paper_env.task.scenario
    pose = np.zeros((6, 3))
    dist = np.array([0.0, 0.3, 0.6, 0.6 + 11.5, 0.6 + 11.5 / 2, 0.6 + 2 * 11.5])
    pose[:, 0] = sc.goal.x_m + dist * np.cos(np.arange(6))
    pose[:, 1] = sc.goal.y_m + dist * np.sin(np.arange(6))
    want = np.mean([1.0, 1.0, 1.0, 0.1, 1 / 5.5, 1 / 19.0])
    assert _terms(paper_env, pose)["goal"] == pytest.approx(want, rel=1e-12)
    narrow = RewardConfig(goal_margin_m=1.0, value_at_margin=0.5)  # 1 / ((d - tol) + 1)
    want = np.mean([1.0, 1.0, 1.0, 1 / 12.5, 1 / 6.75, 1 / 24.0])
    assert _terms(paper_env, pose, config=narrow)["goal"] == pytest.approx(want, rel=1e-12)


def test_heading_connectivity_and_safety_terms(paper_env):
    task = paper_env.task
    p0 = paper_env.physics.poses()
    edges = task.initial_edges()
    longest = np.linalg.norm(p0[edges[:, 0], :2] - p0[edges[:, 1], :2], axis=1).max()
    lead = np.flatnonzero(task.informed)[0]
    pose = p0.copy()
    for turn, want in ((0.0, 1.0), (math.pi / 2, 0.75), (math.pi, 0.5), (-2.0, None)):
        pose[lead, 2] = task.goal[2] + turn
        if want is None:  # 1 - w_h (1 - (1 + cos) / 2)
            want = 1 - 0.5 * (1 - (1 + math.cos(-2.0)) / 2)
        assert _terms(paper_env, pose)["heading"] == pytest.approx(want, abs=1e-12)
    # scale the team about the leader: the longest initial edge becomes l, clearances grow
    for length, want in ((1.7, 1.0), (1.8, 1.0), (1.9, 0.5), (1.95, 0.25), (2.0, 0.0),
                         (2.3, 0.0)):
        scaled = p0.copy()
        scaled[:, :2] = p0[lead, :2] + (p0[:, :2] - p0[lead, :2]) * (length / longest)
        t = _terms(paper_env, scaled)
        assert t["connectivity"] == pytest.approx(want, abs=1e-9), length
        assert t["safety"] == 1.0
    # shrink the team: the closest pair's clearance d - 0.2 against m_s = 0.05 m
    d = np.linalg.norm(p0[:, None, :2] - p0[None, :, :2], axis=-1) + 1e9 * np.eye(6)
    for gap, want in ((0.06, 1.0), (0.025, 0.5), (0.01, 0.2), (0.0, 0.0), (-0.05, 0.0)):
        shrunk = p0.copy()
        shrunk[:, :2] = p0[lead, :2] + (p0[:, :2] - p0[lead, :2]) * ((0.2 + gap) / d.min())
        assert _terms(paper_env, shrunk)["safety"] == pytest.approx(want, abs=1e-9), gap
        assert _terms(paper_env, shrunk, avoidance=False)["safety"] == 1.0
        assert _terms(paper_env, shrunk)["connectivity"] == 1.0


def test_the_env_reward_is_the_product_of_the_terms_at_the_robots_poses():
    env = renv.load("paper", time_limit=1.0)
    env.reset()
    task, ph = env.task, env.physics
    p0 = ph.poses()
    lead = np.flatnonzero(task.informed)[0]
    pose = p0.copy()
    pose[:, :2] = p0[lead, :2] + (p0[:, :2] - p0[lead, :2]) * 1.05  # longest edge 1.936 m
    pose[lead, 2] = task.goal[2] + math.pi / 2
    ph.set_poses(pose)
    task.after_step(ph)
    got = task.reward_terms(ph)
    want = _terms(env, ph.poses())
    assert got == pytest.approx(want)
    assert 0.0 < got["connectivity"] < 1.0 and got["heading"] == pytest.approx(0.75, abs=1e-6)
    assert 0.0 < got["goal"] < 0.2
    assert task.get_reward(ph) == pytest.approx(math.prod(got.values()), rel=1e-12)


# ----------------------------------------------------------------------------- terminations


def test_termination_rules(paper_env):
    """An initial edge at R (2 m) ends the episode, one just below does not; bodies
    (radius 0.1 m) that touch do not collide, overlapping ones do, and only while
    avoidance is on; a broken edge is reported before a collision."""
    sc = paper_env.task.scenario
    edges = np.array([[1, 0], [2, 1], [3, 1], [4, 3], [5, 4]])
    x = np.array([0.0, 1.5, 3.0, 1.5, 1.5, 1.5])
    y = np.array([0.0, 0.0, 0.0, 1.0, 2.5, 4.0])
    pose = np.stack([x, y, np.zeros(6)], axis=1)

    def term(p, on=True):
        return termination(p, on, edges=edges, scenario=sc)

    assert term(pose) is None
    at_r = pose.copy()
    at_r[5, 1] = 4.5  # edge (5, 4) exactly 2 m
    assert term(at_r) == "edge" and term(at_r, on=False) == "edge"
    below = pose.copy()
    below[5, 1] = 4.4375
    assert term(below) is None
    touch = pose.copy()
    touch[2] = [1.5, 0.25, 0.0]  # robot 1 at (1.5, 0): centres 0.25 apart, 0.05 clear
    assert term(touch) is None
    touch[2] = [1.5, 0.2, 0.0]  # 0.2 apart: touching, clearance 0
    assert term(touch) is None
    overlap = pose.copy()
    overlap[2] = [1.5, 0.1875, 0.0]
    assert term(overlap) == "collision"
    assert term(overlap, on=False) is None
    both = overlap.copy()
    both[5, 1] = 6.0
    assert term(both) == "edge"  # checked first
    assert termination(pose, True, edges=np.zeros((0, 2), int), scenario=sc) is None


def test_a_receding_follower_ends_the_episode_on_its_edge():
    """Place follower f5 1.99 m from its parent, facing away, and drive it: the episode
    ends with discount 0 when the edge reaches R (within a few control steps)."""
    env = renv.load("paper", time_limit=5.0)
    ts = env.reset()
    task, ph = env.task, env.physics
    pose = ph.poses()
    child, parent = 5, 3
    assert [child, parent] in task.initial_edges().tolist()
    away = pose[child, :2] - pose[parent, :2]
    away /= np.linalg.norm(away)
    pose[child, :2] = pose[parent, :2] + 1.99 * away
    pose[child, 2] = math.atan2(away[1], away[0])
    ph.set_poses(pose)
    action = np.zeros((6, 2))
    action[child, 0] = 1.0
    steps = 0
    while not ts.last():
        ts = env.step(action)
        steps += 1
    assert ts.discount == 0.0 and task.termination_reason == "edge"
    assert steps < 20
    p = ph.poses()
    assert np.linalg.norm(p[child, :2] - p[parent, :2]) >= 2.0


# ----------------------------------------------------------------------------- local view


def _graph(pairs, in_nbr, rel=None):
    pairs = np.array(pairs, dtype=np.intp).reshape(-1, 2)
    e = len(pairs)
    return SensedGraph(pairs=pairs, in_nbr=np.array(in_nbr, bool).reshape(e),
                       in_col=np.zeros(e, bool), nbr_idx=np.zeros((0, 0), np.intp),
                       nbr_mask=np.zeros((0, 0), bool), col_mask=np.zeros((0, 0), bool),
                       rel=None if rel is None else np.array(rel, float).reshape(e, 2))


def _team(informed, goal=(1.0, -2.0, 3.0)):
    n = len(informed)
    return Team(informed=np.array(informed, bool), goal=np.array(goal, float),
                body_radius_m=np.full(n, 0.1), v_max_mps=np.full(n, 0.22),
                omega_max_radps=np.full(n, 2.84), sensing_radius_m=2.0,
                collision_scope="neighbours")


POSE = np.array([[0.0, 0.0, -3.0], [1.0, 0.0, 0.5], [0.0, 1.5, 1.0], [1.5, 1.0, -1.0]])
PAIRS = [(0, 1), (0, 2), (1, 0), (1, 2), (1, 3), (2, 1), (3, 1)]
IN_NBR = [True, True, True, False, True, True, True]


def test_local_view_rows_slots_and_goal():
    v = local_view(POSE, _graph(PAIRS, IN_NBR), True, _team([True, False, False, False]))
    assert v.rel.shape == (4, 3, 2) and v.mask.shape == (4, 3)
    np.testing.assert_array_equal(v.heading, POSE[:, 2])
    np.testing.assert_array_equal(v.mask, [[1, 1, 0], [1, 1, 1], [1, 0, 0], [1, 0, 0]])
    # slots in increasing j: row 1 senses 0, 2, 3
    np.testing.assert_array_equal(v.rel[1], [[-1.0, 0.0], [-1.0, 1.5], [0.5, 1.0]])
    np.testing.assert_array_equal(v.rel[0], [[1.0, 0.0], [0.0, 1.5], [0.0, 0.0]])
    np.testing.assert_array_equal(v.rel[3], [[-0.5, -1.0], [0.0, 0.0], [0.0, 0.0]])
    # the sensed robots' headings in the same slots (theta_j of POSE), 0 in the padding
    np.testing.assert_array_equal(v.nbr_heading, [[0.5, 1.0, 0.0], [-3.0, 1.0, -1.0],
                                                  [0.5, 0.0, 0.0], [0.5, 0.0, 0.0]])
    # N_i: the informed robot has none; row 1 keeps 0 and 3, not 2
    np.testing.assert_array_equal(v.in_set, [[0, 0, 0], [1, 0, 1], [1, 0, 0], [1, 0, 0]])
    # goal: p* - p_i and wrap(theta* - theta_i) for the informed robot only
    np.testing.assert_allclose(v.goal_rel[0], [1.0, -2.0, 6.0 - 2 * math.pi])
    assert not v.goal_rel[1:].any()
    assert v.avoidance.tolist() == [True] * 4
    assert v.informed.tolist() == [True, False, False, False]
    off = local_view(POSE, _graph(PAIRS, IN_NBR), False, _team([False, True, False, False]))
    assert off.avoidance.tolist() == [False] * 4
    np.testing.assert_array_equal(off.in_set[0], [1, 1, 0])
    np.testing.assert_allclose(off.goal_rel[1], [0.0, -2.0, 2.5])


def test_local_view_uses_measured_positions_and_keeps_the_k_nearest():
    measured = [(1.1, 0.0), (0.0, 1.4), (-1.0, 0.1), (-0.9, 1.5), (0.2, 0.9), (0.0, -1.5),
                (-0.6, -1.1)]
    g = _graph(PAIRS, IN_NBR, rel=measured)
    v = local_view(POSE, g, True, _team([True, False, False, False]))
    np.testing.assert_array_equal(v.rel[1], [[-1.0, 0.1], [-0.9, 1.5], [0.2, 0.9]])
    # K = 2: row 1 keeps its two nearest (robot 3 at 0.92 m, robot 0 at 1.0 m), still in
    # increasing j, with their N_i flags; rows with fewer are unchanged
    v2 = local_view(POSE, g, True, _team([True, False, False, False]), max_neighbours=2)
    np.testing.assert_array_equal(v2.rel[1], [[-1.0, 0.1], [0.2, 0.9]])
    np.testing.assert_array_equal(v2.in_set[1], [1, 1])
    np.testing.assert_array_equal(v2.rel[0], [[1.1, 0.0], [0.0, 1.4]])
    np.testing.assert_array_equal(v2.mask, [[1, 1], [1, 1], [1, 0], [1, 0]])
    np.testing.assert_array_equal(v2.nbr_heading, [[0.5, 1.0], [-3.0, -1.0], [0.5, 0.0],
                                                   [0.5, 0.0]])
    v1 = local_view(POSE, g, True, _team([True, False, False, False]), max_neighbours=1)
    np.testing.assert_array_equal(v1.rel[:, 0], [[1.1, 0.0], [0.2, 0.9], [0.0, -1.5],
                                                 [-0.6, -1.1]])
    np.testing.assert_array_equal(v1.in_set[:, 0], [0, 1, 1, 1])


def test_local_view_of_a_team_that_senses_nobody():
    v = local_view(POSE[:2], _graph([], []), True, _team([True, False]))
    assert v.rel.shape == (2, 1, 2) and not v.mask.any() and not v.rel.any()
    np.testing.assert_array_equal(v.nbr_heading, [[0.0], [0.0]])  # padding, not a heading
    assert not v.in_set.any()


def test_bad_actions_are_refused_naming_the_robot():
    from rendezvous.errors import ScenarioError

    env = renv.load("paper", time_limit=0.2)
    env.reset()
    task, ph = env.task, env.physics
    for bad in (np.zeros((5, 2)), np.zeros((6, 3)), np.zeros(12)):
        with pytest.raises(ScenarioError, match=r"action: must have shape \(6, 2\)"):
            task.action_to_command(bad, ph)
    a = np.zeros((6, 2))
    a[3, 1] = np.inf
    with pytest.raises(ScenarioError, match=r"action: must be finite; robot 3 has \[0.0, inf\]"):
        task.action_to_command(a, ph)
    a[3, 1] = 0.0
    a[4, 0] = np.nan
    with pytest.raises(ScenarioError, match="robot 4 has"):
        task.action_to_command(a, ph)
    low = task.action_to_command(np.full((6, 2), -7.0), ph)
    np.testing.assert_array_equal(low, task.action_to_command(np.full((6, 2), -1.0), ph))
    np.testing.assert_array_equal(low[0], [-0.22, -2.84])
    # finite actions whose sum overflows to inf pass (the fast check falls back to the
    # full one); one NaN or inf among them is still found and named
    huge = np.full((6, 2), 1.5e308)
    np.testing.assert_array_equal(task.action_to_command(huge, ph),
                                  task.action_to_command(np.ones((6, 2)), ph))
    huge[5, 0] = -np.inf
    with pytest.raises(ScenarioError, match=r"robot 5 has \[-inf, 1.5e\+308\]"):
        task.action_to_command(huge, ph)
    huge[5, 0], huge[2, 1] = 1.5e308, np.nan
    with pytest.raises(ScenarioError, match=r"robot 2 has \[1.5e\+308, nan\]"):
        task.action_to_command(huge, ph)
