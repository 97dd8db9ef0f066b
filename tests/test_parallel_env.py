"""The PettingZoo ParallelEnv: PettingZoo's own tests, what an agent observes, rewards,
episode ends, perturbations, and the nf policy per agent against `rendezvous run paper`."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

pettingzoo = pytest.importorskip("pettingzoo")
from pettingzoo.test import parallel_api_test, parallel_seed_test  # noqa: E402

import rendezvous.env as renv  # noqa: E402
from rendezvous.errors import ScenarioError, UnknownNameError  # noqa: E402
from rendezvous.run.backends import make_plant  # noqa: E402
from rendezvous.scenario import load_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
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


def test_render_spaces_state_and_bad_arguments():
    env = renv.parallel_env("paper", render_mode="rgb_array", render_size=(48, 64),
                            action="command", time_limit=0.2)
    obs, _ = env.reset()
    img = env.render()
    assert img.shape == (48, 64, 3) and img.dtype == np.uint8 and img.std() > 0.0
    env.close()  # frees the context; a later render makes a new one
    assert np.array_equal(env.render(), img)
    env.close()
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


def _digests():
    """The recorded digests of `rendezvous run paper` (tests/test_digests.py keeps them true)."""
    spec = importlib.util.spec_from_file_location("record_digests", ROOT / "scripts" /
                                                  "record_digests.py")
    rd = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rd)
    return rd, json.loads(rd.DATA.read_text())[rd.case_name("paper", "mujoco", False)]


def _drive(env, steps=None):
    """Poses (T + 1, N, 3) and actions (T + 1, N, 2) of the nf law per agent (the last
    action is the one the law gives at the final observation, as a run records it)."""
    pol = renv.agent_policy(env, "nf")
    obs, _ = env.reset(seed=0)
    poses, actions = [env.dm_env.physics.poses()], []
    while True:
        act = pol(obs)
        actions.append(np.stack([act[a] for a in AGENTS]))
        if not env.agents or (steps is not None and len(actions) > steps):
            break
        obs, *_ = env.step(act)
        poses.append(env.dm_env.physics.poses())
    return np.asarray(poses), np.asarray(actions)


@pytest.mark.slow
def test_nf_per_agent_reproduces_rendezvous_run():
    """With (v, omega) actions the 120 s trajectory is `rendezvous run paper`'s, bit for
    bit (its recorded digests: poses, and the actions are its limited commands). With the
    normalized box the actions are 1 ulp off for some commands ((v / v_max) v_max != v:
    no double a has a v_max == v for those), so the first 2 s agree to rounding only
    (the dm_control env's metrics test covers the rest of that run)."""
    rd, want = _digests()
    poses, acts = _drive(renv.parallel_env("paper", action="command"))
    assert len(poses) == len(acts) == 6001
    assert rd.array_digest(poses) == want["pose"]
    assert rd.array_digest(acts) == want["cmd_limited"]
    norm_poses, norm_acts = _drive(renv.parallel_env("paper"), steps=100)
    scale = np.array([0.22, 2.84])
    # the first step (same poses): the actions denormalize to the commands within 1 ulp
    np.testing.assert_array_max_ulp(norm_acts[0] * scale, acts[0], maxulp=1)
    assert np.any(norm_acts[0] * scale != acts[0])
    np.testing.assert_allclose(norm_acts * scale, acts[:101], rtol=0, atol=1e-9)
    dev = np.linalg.norm(norm_poses[..., :2] - poses[:101, :, :2], axis=-1)
    assert 0.0 < dev.max() < 1e-9
