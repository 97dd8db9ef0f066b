"""The env adapters on both topologies (``paper``: proximity; ``paper-tree``: the
scenario's spanning tree), row by row against the reference, and their wheel mappings
on hand-worked turns.

References: for the PettingZoo, Gymnasium and MuJoCo vector envs, a separate dm_control
env (``rendezvous.env.load``, local observation) seeded and stepped alike; for the
kinematic vector env, the run's own sensing stage (``Pipeline.sense`` and
``local_view``) on the same poses; for N_i on the tree, the scenario's parent list.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

import rendezvous.env as renv
from rendezvous.errors import ScenarioError, UnknownNameError
from rendezvous.policies.base import Team, local_view
from rendezvous.run.backends import make_plant
from rendezvous.run.pipeline import Pipeline
from rendezvous.scenario import load_scenario

pytest.importorskip("pettingzoo")
gymnasium = pytest.importorskip("gymnasium")
from pettingzoo.test import parallel_api_test, parallel_seed_test  # noqa: E402

TOPOLOGIES = ["paper", "paper-tree"]
SCALARS = ("heading", "informed", "collision_avoidance")
R_M, TRACK_M, WHEEL_MAX = 0.033, 0.16, 6.0


def in_set_by_hand(sc, i, rel_true, obs_rel, mask):
    """N_i membership of each slot of robot i: sensed, and (tree) one of i's parents."""
    parents = {(int(c), int(p)) for c, p in sc.tree_pairs()} if sc.topology == "tree" else None
    out = []
    for s in range(len(mask)):
        if not mask[s] or sc.informed()[i]:
            out.append(0.0)
            continue
        j = int(np.argmin(np.linalg.norm(rel_true - obs_rel[s], axis=1)))
        out.append(float(parents is None or (i, j) in parents))
    return out


@pytest.mark.parametrize("name", TOPOLOGIES)
def test_pettingzoo_agent_rows_are_the_dm_control_rows(name):
    sc = load_scenario(name)
    penv = renv.parallel_env(name, random_init=True, time_limit=0.2)
    dm = renv.load(name, random_init=True, time_limit=0.2, observation="local")
    obs, _ = penv.reset(seed=5)
    dm.task.reseed(5)
    ts = dm.reset()
    rng = np.random.default_rng(1)
    differ = 0
    for _ in range(10):
        ref = ts.observation
        pose = dm.physics.poses()
        for i, agent in enumerate(penv.possible_agents):
            for key, value in obs[agent].items():
                want = np.array([ref[key][i]]) if key in SCALARS else ref[key][i]
                np.testing.assert_array_equal(value, want, err_msg=f"{agent} {key}")
            o = obs[agent]
            want = in_set_by_hand(sc, i, pose[:, :2] - pose[i, :2], o["neighbour_rel"],
                                  o["neighbour_mask"])
            assert o["neighbour_in_set"].tolist() == want, agent
            if not sc.informed()[i]:  # an informed robot senses, but has no N_i
                differ += int(want != o["neighbour_mask"].tolist())
        act = rng.uniform(-1.0, 1.0, (sc.n, 2))
        obs, *_ = penv.step({a: act[i] for i, a in enumerate(penv.possible_agents)})
        ts = dm.step(act)
    assert (differ > 0) == (sc.topology == "tree")


@pytest.mark.parametrize("env_id, name", [("rendezvous/Paper-v0", "paper"),
                                          ("rendezvous/PaperTree-v0", "paper-tree")])
def test_gym_observation_is_the_dm_control_observation(env_id, name):
    env = gymnasium.make(env_id, random_init=True, time_limit=0.1, observation="local")
    dm = renv.load(name, random_init=True, time_limit=0.1, observation="local")
    obs, _ = env.reset(seed=9)
    dm.task.reseed(9)
    ts = dm.reset()
    rng = np.random.default_rng(3)
    while not ts.last():
        assert sorted(obs) == sorted(ts.observation)
        for key in obs:
            np.testing.assert_array_equal(obs[key], ts.observation[key], err_msg=key)
        a = rng.uniform(-1.0, 1.0, (6, 2))
        obs, *_ = env.step(a)
        ts = dm.step(a)


def test_mujoco_vector_worlds_are_the_dm_control_envs_on_the_tree():
    venv = renv.vector_env("paper-tree", num_envs=2, backend="mujoco", time_limit=0.2,
                           seed=[3, 4], random_init=True)
    single = [renv.load("paper-tree", time_limit=0.2, random_init=True, observation="local")
              for _ in range(2)]
    obs, _ = venv.reset()
    ts = []
    for b, env in enumerate(single):
        env.task.reseed(3 + b)
        ts.append(env.reset())
    rng = np.random.default_rng(4)
    for _ in range(8):
        for b in range(2):
            for key in obs:
                np.testing.assert_array_equal(obs[key][b], ts[b].observation[key], err_msg=key)
        act = venv.sample_actions(rng)
        obs, *_ = venv.step(act)
        ts = [env.step(act[b]) for b, env in enumerate(single)]


@pytest.mark.parametrize("name", TOPOLOGIES)
def test_kinematic_vector_observation_is_the_runs_sensing(name):
    """Every world's observation, row by row, is what the run's sensing stage and its local
    view give on the same true poses (hysteresis carried step to step, the tree's N_i);
    the wheel speeds are those of the command applied, (v -+ omega L / 2) / r."""
    sc = load_scenario(name, overrides=["duration_s=2.0"]).for_backend("kinematic")
    b = 2
    venv = renv.vector_env(name, num_envs=b, backend="kinematic", action="command",
                           random_init=True, seed=[7, 8])
    obs, _ = venv.reset()
    pipes = [Pipeline(sc, rng=np.random.default_rng(0), policy=None, sense_informed=True,
                      limits=False) for _ in range(b)]
    team = Team.of(sc)
    rng = np.random.default_rng(2)
    differ = 0
    for _ in range(40):
        pose = venv.poses()
        for w in range(b):
            o = pipes[w].sense(pose[w], 0.0)
            view = local_view(o.pose, o.graph, o.avoidance_on, team)
            np.testing.assert_array_equal(obs["heading"][w], view.heading)
            np.testing.assert_array_equal(obs["neighbour_mask"][w], view.mask.astype(float))
            np.testing.assert_array_equal(obs["neighbour_in_set"][w], view.in_set.astype(float))
            np.testing.assert_allclose(obs["neighbour_rel"][w], view.rel, rtol=0, atol=1e-12)
            np.testing.assert_allclose(obs["goal_rel"][w], view.goal_rel, rtol=0, atol=1e-12)
            assert np.all(obs["collision_avoidance"][w] == float(o.avoidance_on))
            foll = ~sc.informed()
            differ += int(np.any(view.mask[foll] != view.in_set[foll]))
        v = rng.uniform(-0.1, 0.1, (b, sc.n))
        om = rng.uniform(-1.0, 1.0, (b, sc.n))
        obs, _, term, _, _ = venv.step(np.stack([v, om], axis=-1))
        assert not term.any()
        np.testing.assert_allclose(obs["wheel_speeds"][..., 0], (v - om * TRACK_M / 2) / R_M,
                                   rtol=1e-12)
        np.testing.assert_allclose(obs["wheel_speeds"][..., 1], (v + om * TRACK_M / 2) / R_M,
                                   rtol=1e-12)
    assert (differ > 0) == (sc.topology == "tree")


def test_kinematic_vector_wheel_mapping_on_a_hand_worked_turn():
    """Wheel actions (0.25, 0.75) of 6 rad/s: w = (1.5, 4.5) rad/s, so v = r (wl + wr) / 2
    = 0.099 m/s and omega = r (wr - wl) / L = 0.61875 rad/s; back, (v, omega) = (0.1, 0.5)
    gives w = (0.1 -+ 0.04) / 0.033 = (1.8182, 4.2424) rad/s, / 6 = (0.30303, 0.70707)."""
    venv = renv.vector_env("paper", num_envs=2, backend="kinematic", action="wheels")
    venv.reset(seed=0)
    a = np.tile([0.25, 0.75], (2, 6, 1))
    cmd = venv.actions_to_commands(a)
    np.testing.assert_allclose(cmd[..., 0], 0.099, rtol=1e-12)
    np.testing.assert_allclose(cmd[..., 1], 0.61875, rtol=1e-12)
    back = venv.commands_to_actions(np.tile([0.1, 0.5], (2, 6, 1)))
    np.testing.assert_allclose(back[..., 0], 0.06 / 0.033 / WHEEL_MAX, rtol=1e-12)
    np.testing.assert_allclose(back[..., 1], 0.14 / 0.033 / WHEEL_MAX, rtol=1e-12)
    # a pure spin: omega = 1 rad/s -> the wheels turn at -+ 0.08 / 0.033 rad/s
    spin = venv.commands_to_actions(np.tile([0.0, 1.0], (2, 6, 1)))
    np.testing.assert_allclose(spin[..., 0], -0.08 / 0.033 / WHEEL_MAX, rtol=1e-12)
    np.testing.assert_allclose(spin[..., 1], 0.08 / 0.033 / WHEEL_MAX, rtol=1e-12)
    uni = renv.vector_env("paper", num_envs=1, backend="kinematic", action="unicycle")
    np.testing.assert_allclose(uni.actions_to_commands(np.tile([0.5, -0.25], (1, 6, 1))),
                               np.tile([0.11, -0.71], (1, 6, 1)), rtol=1e-12)
    np.testing.assert_allclose(uni.commands_to_actions(np.tile([0.11, -0.71], (1, 6, 1))),
                               np.tile([0.5, -0.25], (1, 6, 1)), rtol=1e-12)


def test_dm_control_wheel_mapping_on_a_hand_worked_turn():
    """The MuJoCo env maps wheel actions with the calibrated rolling radius r_eff and the
    track: (0.25, 0.75) x 6 rad/s -> v = r_eff 3, omega = r_eff 3 / 0.16."""
    dm = renv.load("paper", action="wheels", time_limit=0.1)
    dm.reset()
    r_eff = dm.physics.plant.rolling_radius_m
    cmd = dm.task.action_to_command(np.tile([0.25, 0.75], (6, 1)), dm.physics)
    np.testing.assert_allclose(cmd[:, 0], r_eff * 3.0, rtol=1e-12)
    np.testing.assert_allclose(cmd[:, 1], r_eff * 3.0 / TRACK_M, rtol=1e-12)
    back = dm.task.command_to_action(np.tile([0.1, 0.5], (6, 1)), dm.physics)
    np.testing.assert_allclose(back[:, 0], (0.1 - 0.04) / r_eff / WHEEL_MAX, rtol=1e-12)
    np.testing.assert_allclose(back[:, 1], (0.1 + 0.04) / r_eff / WHEEL_MAX, rtol=1e-12)


@pytest.mark.parametrize("scope", ["sensed", "neighbours"])
def test_the_law_on_a_local_view_takes_b_ij_over_the_scenarios_collision_scope(scope):
    """On the tree, a follower senses robots outside N_i. With ``collision_scope =
    "sensed"`` its barrier B_ij runs over every sensed robot, with ``"neighbours"`` over
    N_i only. The law on each robot's local view (the env's observation, the follower at
    its own origin) must equal the law on the global sensed graph, whose collision mask
    the run's sensing builds for the scope; the two scopes give different commands here."""
    from rendezvous.policies import NavigationFunction
    from rendezvous.policies.base import Observation

    sc = load_scenario("paper-tree", overrides=[f"collision_scope={scope}"])
    team = Team.of(sc)
    pipe = Pipeline(sc, rng=np.random.default_rng(0), policy=None, sense_informed=True,
                    limits=False)
    pose = sc.poses()
    parents = {(int(c), int(p)) for c, p in sc.tree_pairs()}
    foll = ~sc.informed()
    # a follower 0.3 m beside a robot that is neither its parent nor its child (delta1 =
    # 0.4 m: the barrier is strong there; on the initial poses the others are far)
    i, j = next((i, j) for i in np.flatnonzero(foll) for j in range(sc.n)
                if j != i and (i, j) not in parents and (j, i) not in parents)
    pose[i, :2] = pose[j, :2] + [0.3, 0.0]
    o = pipe.sense(pose, 0.0)
    assert o.avoidance_on
    view = local_view(o.pose, o.graph, o.avoidance_on, team)
    assert np.any(view.mask[i] & ~view.in_set[i])  # j: sensed, outside N_i
    nf = NavigationFunction(sc)
    ref = nf(o)  # the global graph, followers in the world frame
    local = nf(Observation(t_s=0.0, pose=np.full((sc.n, 3), np.nan), graph=None,
                           avoidance_on=True, team=team, view=view))
    np.testing.assert_allclose(local.cmd[foll], ref.cmd[foll], rtol=1e-9, atol=1e-12)
    other = "neighbours" if scope == "sensed" else "sensed"  # the same view, the other rule
    sc2 = load_scenario("paper-tree", overrides=[f"collision_scope={other}"])
    local2 = NavigationFunction(sc2)(Observation(
        t_s=0.0, pose=np.full((sc.n, 3), np.nan), graph=None, avoidance_on=True,
        team=Team.of(sc2), view=view))
    assert not np.allclose(local2.cmd[foll], ref.cmd[foll], rtol=1e-6)


def test_the_dm_control_local_view_has_k_slots_and_the_switch_bit():
    """With K = 3 of N - 1 = 5 (paper), each robot's view holds its 3 nearest sensed robots
    and carries the broadcast avoidance bit (on at the start): the task's
    ``local_view()`` against the run's local view of the same sensed graph, by hand."""
    dm = renv.load("paper", time_limit=0.2, observation="local", max_neighbours=3)
    ts = dm.reset()
    task = dm.task
    view = task.local_view()
    assert view.rel.shape == (6, 3, 2) and ts.observation["neighbour_rel"].shape == (6, 3, 2)
    assert view.avoidance.all() and np.all(ts.observation["collision_avoidance"] == 1.0)
    st = task._state
    full = local_view(st.obs.pose, st.obs.graph, True, Team.of(task.scenario))
    assert full.mask.sum(axis=1).max() > 3  # some robot senses more than K: K matters
    for i in range(6):
        d = np.linalg.norm(full.rel[i][full.mask[i]], axis=1)
        want = full.rel[i][full.mask[i]][np.argsort(d, kind="stable")][:3]
        got = view.rel[i][view.mask[i]]
        assert len(got) == len(want)
        np.testing.assert_array_equal(got[np.lexsort(got.T)], want[np.lexsort(want.T)])


# ----------------------------------------------------------------------------- the PettingZoo env
# (moved from tests/test_parallel_env.py, whose slow run comparison stays there)

AGENTS = ["leader", "f1", "f2", "f3", "f4", "f5"]
PERTURBED = ["perturbations.stuck_wheel.robot=f2", "perturbations.stuck_wheel.time_s=0.5",
             "perturbations.sensing.position_noise_m=0.02",
             "perturbations.sensing.dropout_probability=0.1"]


@pytest.mark.parametrize("overrides", [[], PERTURBED], ids=["paper", "perturbed"])
def test_pettingzoo_api_and_seed_tests(overrides):
    env = renv.parallel_env("paper", overrides=overrides, time_limit=1.0)
    assert env.possible_agents == AGENTS
    parallel_api_test(env, num_cycles=120)
    parallel_seed_test(lambda: renv.parallel_env("paper", overrides=overrides, time_limit=1.0,
                                                 random_init=True))


def test_seeded_resets():
    env = renv.parallel_env("paper", random_init=True, time_limit=1.0,
                            overrides=PERTURBED[2:])
    a, _ = env.reset(seed=3)
    b, _ = env.reset(seed=3)
    c, _ = env.reset(seed=4)
    for agent in AGENTS:
        for key in a[agent]:
            np.testing.assert_array_equal(a[agent][key], b[agent][key])
    assert any(not np.array_equal(a[x]["neighbour_rel"], c[x]["neighbour_rel"]) for x in AGENTS)
    # whole episodes: same seed and actions, same everything (the noise streams included)
    twin = renv.parallel_env("paper", random_init=True, time_limit=1.0, overrides=PERTURBED[2:])
    outs = []
    for e in (env, twin):
        e.reset(seed=8)
        rng = np.random.default_rng(2)
        steps = []
        while e.agents:
            steps.append(e.step({x: rng.uniform(-1, 1, 2) for x in e.agents}))
        outs.append(steps)
    assert len(outs[0]) == len(outs[1]) == 50
    for sa, sb in zip(*outs, strict=True):
        for da, db in zip(sa, sb, strict=True):
            for x in AGENTS:
                if isinstance(da[x], dict):
                    for key in da[x]:
                        assert np.array_equal(da[x][key], db[x][key]) or da[x][key] == db[x][key]
                else:
                    assert da[x] == db[x]


def _true_rel(pose, i):
    return pose[:, :2] - pose[i, :2]


@pytest.mark.parametrize("name, k", [("paper", 5), ("paper", 2), ("paper-tree", 5)])
def test_an_agent_never_observes_a_robot_beyond_its_sensing_range(name, k):
    """Checked against the physics' true poses: a slot holds a robot closer than R + h (the
    hysteresis band keeps one that was sensed), a robot enters only below R, every robot
    within R is there (the K nearest of them when more), and followers never see the goal.
    A sensed robot is in N_i when the topology says so: every sensed robot (proximity), or
    one of i's parents in the scenario's tree (``paper-tree``)."""
    sc = load_scenario(name)
    big_r, h = sc.constants.sensing_radius_m, sc.constants.hysteresis_m
    parents = {(int(c), int(p)) for c, p in sc.tree_pairs()} if sc.topology == "tree" else None
    env = renv.parallel_env(name, random_init=True, max_neighbours=k, time_limit=4.0)
    differ = 0
    rng = np.random.default_rng(0)
    far = kept = 0
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        env.action_space("leader").seed(seed)
        before = {a: set() for a in AGENTS}
        while True:
            pose = env.dm_env.physics.poses()
            for i, agent in enumerate(AGENTS):
                o = obs[agent]
                assert o["neighbour_rel"].shape == (k, 2)
                rel = _true_rel(pose, i)
                d = np.linalg.norm(rel, axis=1)
                d[i] = np.inf
                seen = set()
                for s in range(k):
                    if o["neighbour_mask"][s] == 0.0:
                        assert np.all(o["neighbour_rel"][s] == 0.0)
                        continue
                    j = int(np.flatnonzero(np.all(rel == o["neighbour_rel"][s], axis=1))[0])
                    assert d[j] < big_r + h
                    assert d[j] < big_r or j in before[agent]
                    kept += int(d[j] >= big_r)
                    seen.add(j)
                within = set(np.flatnonzero(d < big_r).tolist())
                if len(within) <= k:
                    assert within <= seen
                else:
                    assert len(seen) == k and max(d[list(seen)]) <= np.sort(d)[k - 1] + h
                far += int(np.sum(d >= big_r + h) - 1)
                if agent != "leader":
                    assert np.all(o["goal_rel"] == 0.0) and o["informed"][0] == 0.0
                    slots = [int(np.flatnonzero(np.all(rel == o["neighbour_rel"][s], axis=1))[0])
                             if o["neighbour_mask"][s] else -1 for s in range(k)]
                    want = [float(j >= 0 and (parents is None or (i, j) in parents))
                            for j in slots]
                    assert o["neighbour_in_set"].tolist() == want
                    differ += int(want != o["neighbour_mask"].tolist())
                else:
                    np.testing.assert_allclose(o["goal_rel"][:2], -pose[0, :2], atol=1e-12)
                before[agent] = seen
            acts = {a: rng.uniform(-1.0, 1.0, 2) for a in env.agents}
            obs, _, term, trunc, _ = env.step(acts)
            if not env.agents:
                break
    assert far > 0  # robots beyond the range existed and were left out
    assert (differ > 0) == (name == "paper-tree")  # the tree leaves sensed robots out of N_i


def test_rewards_team_and_individual_shares():
    sc = load_scenario("paper").for_backend("mujoco")
    team = renv.parallel_env("paper", time_limit=0.5)
    indiv = renv.parallel_env("paper", time_limit=0.5, reward_sharing="individual")
    team.reset()
    indiv.reset()
    rng = np.random.default_rng(1)
    tol, ring = sc.rendezvous_tolerance_m, sc.constants.rendezvous_radius_m
    radii = sc.body_radii()
    edges = sc.initial_edges()
    for _ in range(5):
        acts = {a: rng.uniform(-1.0, 1.0, 2) for a in AGENTS}
        _, rt, *_ = team.step(acts)
        _, ri, _, _, info = indiv.step(acts)
        pose = indiv.dm_env.physics.poses()
        # by hand: goal reciprocal tolerance (value 0.1 at R_r beyond tol), heading of the
        # leader, longest incident initial edge, smallest gap to another body
        d = np.linalg.norm(pose[:, :2], axis=1)
        goal = np.where(d <= tol, 1.0, 1.0 / (1.0 + 9.0 * (d - tol) / ring))
        heading = np.ones(6)
        heading[0] = 1.0 - 0.5 * (1.0 - (1.0 + np.cos(pose[0, 2])) / 2.0)
        el = np.linalg.norm(pose[edges[:, 0], :2] - pose[edges[:, 1], :2], axis=1)
        longest = np.array([max(el[(edges[:, 0] == i) | (edges[:, 1] == i)], default=0.0)
                            for i in range(6)])
        connect = np.clip((2.0 - longest) / 0.2, 0.0, 1.0)
        pd = np.linalg.norm(pose[:, None, :2] - pose[None, :, :2], axis=-1)
        gap = pd - radii[:, None] - radii[None, :] + np.diag(np.full(6, np.inf))
        safe = np.clip(gap.min(axis=1) / 0.05, 0.0, 1.0)
        want = goal * heading * connect * safe
        np.testing.assert_allclose([ri[a] for a in AGENTS], want, rtol=1e-12)
        for i, a in enumerate(AGENTS):
            assert info[a]["reward_terms"]["goal"] == pytest.approx(goal[i], rel=1e-12)
        team_r = goal.mean() * heading[0] * connect.min() * safe.min()
        assert all(rt[a] == pytest.approx(team_r, rel=1e-12) for a in AGENTS)
        assert len(set(rt.values())) == 1


def test_collision_terminates_every_agent_time_limit_truncates():
    over = ["robots[1].x_m=-11.6", "robots[1].y_m=6.0", "robots[1].theta_rad=3.14159",
            "robots[0].theta_rad=0"]
    env = renv.parallel_env("paper", overrides=over, time_limit=10.0)
    env.reset()
    acts = {a: np.array([1.0 if a in ("leader", "f1") else 0.0, 0.0]) for a in AGENTS}
    steps = 0
    while env.agents:
        _, _, term, trunc, info = env.step(acts)
        steps += 1
    assert all(term.values()) and not any(trunc.values()) and steps < 150
    assert {info[a]["termination_reason"] for a in AGENTS} == {"collision"}
    with pytest.raises(ScenarioError, match="call reset"):
        env.step(acts)
    short = renv.parallel_env("paper", time_limit=0.2)
    short.reset()
    steps = 0
    while short.agents:
        _, _, term, trunc, info = short.step({a: np.zeros(2) for a in AGENTS})
        steps += 1
    assert steps == 10 and all(trunc.values()) and not any(term.values())
    assert info["f3"]["termination_reason"] == "time_limit"


def test_render_makes_an_rgb_array_and_a_new_context_after_close():
    if "MUTANT_UNDER_TEST" in os.environ:  # mutmut forks its runs from a process that
        pytest.skip("an EGL context does not survive mutmut's fork (the run hangs)")
    env = renv.parallel_env("paper", render_mode="rgb_array", render_size=(48, 64),
                            action="command", time_limit=0.2)
    env.reset()
    img = env.render()
    assert img.shape == (48, 64, 3) and img.dtype == np.uint8 and img.std() > 0.0
    env.close()  # frees the context; a later render makes a new one
    assert np.array_equal(env.render(), img)
    env.close()


def test_spaces_state_and_bad_arguments():
    env = renv.parallel_env("paper", render_mode="rgb_array", render_size=(48, 64),
                            action="command", time_limit=0.2)
    obs, _ = env.reset()
    assert env.observation_space("f1").contains(obs["f1"])
    hi = env.action_space("f1").high
    np.testing.assert_allclose(hi, [0.22, 2.84])  # the TurtleBot3 limits, m/s and rad/s
    assert env.state().shape == env.state_space.shape == (22,)
    with pytest.warns(UserWarning, match="render_mode"):
        assert renv.parallel_env("paper").render() is None
    with pytest.raises(UnknownNameError, match="valid: individual, team"):
        renv.parallel_env("paper", reward_sharing="shared")
    with pytest.raises(UnknownNameError, match="agent"):
        env.action_space("f9")
    with pytest.raises(ScenarioError, match="missing an action"):
        env.step({"leader": np.zeros(2)})
    with pytest.raises(ScenarioError, match=r"shape \(2,\)"):
        env.step({a: np.zeros(3) for a in AGENTS})


def test_a_plant_perturbation_applies():
    """A stuck wheel: the env's poses are those of the run's perturbed plant fed the same
    commands (and not those of the unperturbed one); the jammed wheel stands still."""
    over = ["perturbations.stuck_wheel.robot=f2", "perturbations.stuck_wheel.time_s=0.2"]
    env = renv.parallel_env("paper", overrides=over, action="command", time_limit=1.0)
    env.reset()
    sc = load_scenario("paper", overrides=over).for_backend("mujoco")
    plant = make_plant(sc, "mujoco", rng=np.random.default_rng(sc.seed))
    clean = make_plant(load_scenario("paper").for_backend("mujoco"), "mujoco",
                       rng=np.random.default_rng(sc.seed))
    plant.reset()
    clean.reset()
    cmd = np.tile([0.15, 0.5], (6, 1))
    while env.agents:
        env.step({a: cmd[i] for i, a in enumerate(AGENTS)})
        plant.step(cmd)
        clean.step(cmd)
        np.testing.assert_array_equal(env.dm_env.physics.poses(), plant.pose())
    assert not np.array_equal(plant.pose(), clean.pose())
    assert abs(env.dm_env.physics.wheel_speeds()[2, 0]) < 1e-3
    assert abs(env.dm_env.physics.wheel_speeds()[3, 0]) > 1.0


def test_a_sensing_perturbation_applies():
    """A 3-period sensing delay: each agent observes the poses of 3 periods ago; position
    noise: the observed relative positions scatter around the true ones with its std."""
    env = renv.parallel_env("paper", overrides=["perturbations.sensing.delay_steps=3"],
                            action="command", time_limit=1.0)
    obs, _ = env.reset()
    history = [env.dm_env.physics.poses()]
    cmd = {a: np.array([0.2, 1.0 + 0.2 * i]) for i, a in enumerate(AGENTS)}
    checked = 0
    while env.agents:
        obs, *_ = env.step(cmd)
        history.append(env.dm_env.physics.poses())
        seen = history[max(0, len(history) - 1 - 3)]
        for i, a in enumerate(AGENTS):
            assert obs[a]["heading"][0] == seen[i, 2]
            rel = seen[:, :2] - seen[i, :2]
            for s in np.flatnonzero(obs[a]["neighbour_mask"]):
                assert np.any(np.all(rel == obs[a]["neighbour_rel"][s], axis=1))
                checked += 1
        if len(history) > 4:
            assert not np.array_equal(history[-1], seen)
    assert checked > 100
    sigma = 0.05
    noisy = renv.parallel_env(
        "paper", overrides=[f"perturbations.sensing.position_noise_m={sigma}"], time_limit=0.4)
    errs = []
    for seed in range(3):
        obs, _ = noisy.reset(seed=seed)
        pose = noisy.dm_env.physics.poses()
        for i, a in enumerate(AGENTS):
            rel = pose[:, :2] - pose[i, :2]
            rel[i] = np.inf
            for s in np.flatnonzero(obs[a]["neighbour_mask"]):
                e = obs[a]["neighbour_rel"][s] - rel  # against the nearest true robot
                errs.append(e[np.argmin(np.linalg.norm(e, axis=1))])
    errs = np.asarray(errs)
    assert len(errs) > 30
    assert 0.6 * sigma < errs.std() < 1.4 * sigma and np.all(np.abs(errs) < 6 * sigma)


def test_parallel_env_passes_every_argument_to_its_dm_control_env():
    """parallel_env's defaults (paper, (v, omega) actions in the unit box, the compiled
    MuJoCo period, nf for agent_policy) and each of its arguments reaching the dm_control
    env it wraps: the seed's random starts are load()'s with that seed."""
    from rendezvous.env import InitConfig
    from rendezvous.env.reward import RewardConfig

    pz = renv.parallel_env(time_limit=0.1)
    assert pz.scenario.name == "paper" and pz.task.action_mode == "unicycle"
    assert pz.dm_env.physics.plant.fast_path and pz.render_mode is None
    assert type(renv.agent_policy(pz).core).__name__ == "NavigationFunction"
    init, rew = InitConfig(followers_behind=True), RewardConfig(heading_weight=0.8)
    pz = renv.parallel_env("paper", seed=7, action="command", time_limit=0.1,
                           random_init=True, overrides=["constants.hysteresis_m=0.05"],
                           init=init, reward=rew, reward_sharing="individual",
                           max_neighbours=3, fast_path=False, render_mode="rgb_array",
                           render_size=(48, 64))
    task = pz.task
    assert (task.action_mode, task.n_steps, task.random_init) == ("command", 5, True)
    assert (task.init_config, task.reward_config) == (init, rew)
    assert pz.scenario.constants.hysteresis_m == 0.05 and pz.max_neighbours == 3
    assert pz.reward_sharing == "individual" and not pz.dm_env.physics.plant.fast_path
    assert (pz.render_mode, pz.render_size) == ("rgb_array", (48, 64))
    pz.reset()
    ref = renv.load("paper", seed=7, random_init=True, init=init, time_limit=0.1,
                    overrides=["constants.hysteresis_m=0.05"])
    ref.reset()
    np.testing.assert_array_equal(pz.dm_env.physics.poses(), ref.physics.poses())


@pytest.mark.parametrize("name", ["nf", "consensus", "barrier"])
def test_an_agent_policy_acts_as_its_policy_on_the_whole_team(name):
    """AgentPolicy from one agent's observation only: the same command as the single-run
    policy on the whole team's sensed graph (Pipeline, limited), mapped to that agent's
    action; on the tree with f3 0.32 m from f2 (sensed, not in its N_i) and
    collision_scope "sensed", where the neighbour rows, N_i and the avoidance bit matter."""
    over = ['collision_scope="sensed"', "robots[3].x_m=-13.1", "robots[3].y_m=5.3"]
    pz = renv.parallel_env("paper-tree", overrides=over, time_limit=0.2)
    obs, _ = pz.reset()
    pol = renv.agent_policy(pz, name)
    sc = pz.scenario
    step = Pipeline(sc, rng=np.random.default_rng(0), policy=name).step(
        pz.dm_env.physics.poses(), 0.0)
    want = pz.task.command_to_action(step.cmd_limited, pz.dm_env.physics)
    for i, agent in enumerate(pz.possible_agents):
        np.testing.assert_allclose(pol.act(agent, obs[agent]), want[i], rtol=1e-12,
                                   atol=1e-12, err_msg=agent)


def test_the_parallel_modules_own_defaults_metadata_and_state():
    """rendezvous.env.parallel's own functions and classes called bare (rendezvous.env's
    lazy wrappers always pass their arguments): paper, (v, omega) actions, the scenario's
    starts, team rewards, the compiled period, nf; no agent before reset(); the render
    rate 1 / control_dt_s beside the class's metadata; the state worked out by hand,
    with the avoidance bit on and off."""
    from rendezvous.env import parallel as par

    for pz in (par.parallel_env(time_limit=0.1), par.RendezvousParallelEnv(time_limit=0.1)):
        assert pz.scenario.name == "paper" and pz.task.action_mode == "unicycle"
        assert not pz.task.random_init and pz.reward_sharing == "team"
        assert pz.dm_env.physics.plant.fast_path and pz.agents == []
        for pol in (par.agent_policy(pz), par.AgentPolicy(pz)):
            assert type(pol.core).__name__ == "NavigationFunction"
        assert pz.metadata == {"name": "rendezvous_parallel_v0", "render_modes": ["rgb_array"],
                               "is_parallelizable": True, "render_fps": 50}  # dt 0.02 s
        assert pz.state_space.dtype == np.float64 and np.all(pz.state_space.low == -np.inf)
        pz.reset()
        assert pz.task.avoidance_on  # the MuJoCo adaptation keeps avoidance on
        want = np.concatenate([pz.dm_env.physics.poses().ravel(), [0.0, 0.0, 0.0], [1.0]])
        np.testing.assert_array_equal(pz.state(), want)
    # the leader 0.71 m from p*, inside a switch radius of 1.5 m: avoidance off
    pz = par.parallel_env(overrides=["goal.x_m=-11.5", "goal.y_m=5.5", "goal.theta_rad=0.25",
                                     "constants.switch_radius_m=1.5", "timing.control_dt_s=0.04"],
                          time_limit=0.2)
    assert pz.metadata["render_fps"] == 25
    pz.reset()
    assert not pz.task.avoidance_on
    want = np.concatenate([pz.dm_env.physics.poses().ravel(), [-11.5, 5.5, 0.25], [0.0]])
    np.testing.assert_array_equal(pz.state(), want)


def test_step_names_unknown_agents_and_a_bad_action_and_no_reason_mid_episode():
    """The exact messages: one unknown agent, two and three (the first and a count), an
    action of the wrong shape by its agent; an ongoing step's infos hold no
    termination_reason."""
    pz = renv.parallel_env("paper", time_limit=0.2)
    obs, _ = pz.reset()
    zero = {a: np.zeros(2) for a in pz.agents}
    agents = ", ".join(pz.agents)
    with pytest.raises(ScenarioError) as err:
        pz.step({**zero, "ghost": np.zeros(2)})
    assert str(err.value) == f"actions: unknown agent 'ghost'; the agents: {agents}"
    with pytest.raises(ScenarioError) as err:
        pz.step({"g1": np.zeros(2), **zero, "g2": np.zeros(2), "g3": np.zeros(2)})
    assert str(err.value) == f"actions: unknown agent 'g1' (and 2 more); the agents: {agents}"
    with pytest.raises(ScenarioError) as err:
        pz.step({"g1": np.zeros(2), **zero, "g2": np.zeros(2)})
    assert str(err.value) == f"actions: unknown agent 'g1' (and 1 more); the agents: {agents}"
    with pytest.raises(ScenarioError, match=r"^actions\['f2'\]: must have shape \(2,\)"):
        pz.step({**zero, "f2": np.zeros(3)})
    *_, infos = pz.step(zero)
    assert all(set(info) == {"reward_terms"} for info in infos.values())


def test_an_agent_policy_acts_as_its_policy_on_the_whole_team_with_wheel_actions():
    """As above, in the "wheels" action mode, where the command's action depends on the
    physics (the wheels' effective radius)."""
    pz = renv.parallel_env("paper", action="wheels", time_limit=0.2)
    obs, _ = pz.reset()
    pol = renv.agent_policy(pz, "nf")
    step = Pipeline(pz.scenario, rng=np.random.default_rng(0), policy="nf").step(
        pz.dm_env.physics.poses(), 0.0)
    want = pz.task.command_to_action(step.cmd_limited, pz.dm_env.physics)
    assert np.abs(want).max() > 0.1  # the wheels turn
    for i, agent in enumerate(pz.possible_agents):
        np.testing.assert_allclose(pol.act(agent, obs[agent]), want[i], rtol=1e-12,
                                   atol=1e-12, err_msg=agent)
