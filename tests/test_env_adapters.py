"""The env adapters on both topologies (``paper``: proximity; ``paper-tree``: the
scenario's spanning tree), row by row against the reference, and their wheel mappings
on hand-worked turns.

References: for the PettingZoo, Gymnasium and MuJoCo vector envs, a separate dm_control
env (``rendezvous.env.load``, local observation) seeded and stepped alike; for the
kinematic vector env, the run's own sensing stage (``Pipeline.sense`` and
``local_view``) on the same poses; for N_i on the tree, the scenario's parent list.
"""

from __future__ import annotations

import numpy as np
import pytest

import rendezvous.env as renv
from rendezvous.policies.base import Team, local_view
from rendezvous.run.pipeline import Pipeline
from rendezvous.scenario import load_scenario

pytest.importorskip("pettingzoo")
gymnasium = pytest.importorskip("gymnasium")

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
