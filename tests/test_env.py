"""The dm_control environment: dm_env contract, determinism, specs, rendering, and the
navigation-function policy against `rendezvous run` on the paper scenario."""

from __future__ import annotations

import math

import dm_env
import numpy as np
import pytest
from absl.testing import absltest
from dm_control.rl import control
from dm_env import test_utils

from rendezvous import env as renv
from rendezvous.core.graph import unreachable_from
from rendezvous.env.policies import nf_policy, random_policy
from rendezvous.errors import ScenarioError, SimulationError, UnknownNameError
from rendezvous.lab.compare import run_episode
from rendezvous.policies.base import PolicyOutput
from rendezvous.scenario import load_scenario

SHORT = 0.2  # s: 10 control steps


class PaperEnvContract(test_utils.EnvironmentTestMixin, absltest.TestCase):
    """dm_env's contract on the default env (scenario poses, unicycle, local)."""

    def make_object_under_test(self):
        return renv.load("paper", time_limit=SHORT)

    def make_action_sequence(self):
        rng = np.random.default_rng(0)
        for _ in range(25):  # 10-step episodes: LAST is reached twice
            yield rng.uniform(-1.0, 1.0, size=(6, 2))


class RandomInitWheelsGlobalContract(test_utils.EnvironmentTestMixin, absltest.TestCase):
    """The same contract with random layouts, wheel actions and global observations."""

    def make_object_under_test(self):
        return renv.load("paper", time_limit=SHORT, action="wheels", observation="global",
                         random_init=True, seed=7)

    def make_action_sequence(self):
        rng = np.random.default_rng(1)
        for _ in range(25):
            yield rng.uniform(-1.0, 1.0, size=(6, 2))


def _rollout(env, steps, seed=3):
    rng = np.random.default_rng(seed)
    ts = env.reset()
    out = [ts]
    for _ in range(steps):
        ts = env.step(rng.uniform(-1.0, 1.0, size=(6, 2)))
        out.append(ts)
    return out


def test_seeded_determinism_random_init():
    a = _rollout(renv.load("paper", seed=11, random_init=True, time_limit=2.0), 15)
    b = _rollout(renv.load("paper", seed=11, random_init=True, time_limit=2.0), 15)
    for ta, tb in zip(a, b, strict=True):
        assert ta.step_type == tb.step_type
        assert ta.reward == tb.reward
        for key in ta.observation:
            np.testing.assert_array_equal(ta.observation[key], tb.observation[key])
    c = renv.load("paper", seed=12, random_init=True, time_limit=2.0).reset()
    assert not np.array_equal(c.observation["neighbour_rel"], a[0].observation["neighbour_rel"])


def test_observations_finite_valid_and_not_shared():
    for obs_mode in ("local", "global"):
        env = renv.load("paper", seed=2, random_init=True, observation=obs_mode, time_limit=1.0)
        spec = env.observation_spec()
        steps = _rollout(env, 12)
        for ts in steps:
            assert set(ts.observation) == set(spec)
            for key, value in ts.observation.items():
                assert value.dtype == np.float64
                assert np.all(np.isfinite(value)), key
                spec[key].validate(value)
            if ts.reward is not None:
                assert 0.0 <= ts.reward <= 1.0
        for prev, nxt in zip(steps[:-1], steps[1:], strict=True):
            for key in prev.observation:
                assert not np.shares_memory(prev.observation[key], nxt.observation[key]), key
        # mutating an observation changes neither the next one nor the simulation
        ts = env.reset()
        keep = env.physics.poses()
        for value in ts.observation.values():
            value[...] = 1e9
        nxt = env.step(np.zeros((6, 2)))
        for value in nxt.observation.values():
            assert np.all(np.abs(value) < 1e8)
        assert np.all(np.abs(env.physics.poses() - keep) < 0.01)


def test_local_observation_contents():
    env = renv.load("paper")
    obs = env.reset().observation
    pose = env.physics.poses()
    task = env.task
    assert obs["neighbour_rel"].shape == (6, 5, 2)
    np.testing.assert_array_equal(obs["heading"], pose[:, 2])
    np.testing.assert_array_equal(obs["informed"], [1, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(obs["goal_rel"][0, :2], -pose[0, :2])
    assert np.all(obs["goal_rel"][1:] == 0.0)
    assert np.all(obs["collision_avoidance"] == 1.0)  # MuJoCo paper: avoidance stays on
    d = env.physics.pair_distances()
    for i in range(6):
        sensed = sorted(j for j in range(6) if j != i and d[i, j] < task.sensing_radius_m)
        assert int(obs["neighbour_mask"][i].sum()) == len(sensed)
        for k, j in enumerate(sensed):
            np.testing.assert_array_equal(obs["neighbour_rel"][i, k], pose[j, :2] - pose[i, :2])
        assert np.all(obs["neighbour_rel"][i, len(sensed):] == 0.0)
    assert np.all(obs["neighbour_in_set"][0] == 0.0)  # the informed robot has no N_i
    np.testing.assert_array_equal(obs["neighbour_in_set"][1:], obs["neighbour_mask"][1:])


def test_neighbour_headings_are_an_opt_in_key():
    plain = renv.load("paper", time_limit=SHORT)
    env = renv.load("paper", time_limit=SHORT, neighbour_headings=True)
    assert "neighbour_heading" not in plain.observation_spec()
    spec = env.observation_spec()["neighbour_heading"]
    assert spec.shape == (6, 5) and spec.minimum == -math.pi and spec.maximum == math.pi
    obs = env.reset().observation
    pose = env.physics.poses()
    d = env.physics.pair_distances()
    for i in range(6):  # slot k holds the k-th sensed robot in increasing j
        sensed = [j for j in range(6) if j != i and d[i, j] < env.task.sensing_radius_m]
        np.testing.assert_array_equal(obs["neighbour_heading"][i, :len(sensed)], pose[sensed, 2])
        assert np.all(obs["neighbour_heading"][i, len(sensed):] == 0.0)
    for key in set(obs) - {"neighbour_heading"}:
        np.testing.assert_array_equal(obs[key], plain.reset().observation[key])
    with pytest.raises(ScenarioError, match="neighbour_headings.*observation='local'"):
        renv.load("paper", observation="global", neighbour_headings=True)
    with pytest.raises(ScenarioError, match="neighbour_headings.*True or False"):
        renv.load("paper", neighbour_headings=1)


def test_nf_robust_in_the_env_is_the_closed_loop_heading_alignment_included():
    """With ``neighbour_headings`` the env's ``nf_robust`` (command actions) is `rendezvous
    run --policy nf_robust` bit for bit, the followers' heading alignment included (here
    the arrival bit is set at t = 0 and a follower at rest aligns at once); without the
    headings the alignment is skipped and the commands differ."""
    from rendezvous.env.policies import make_policy
    from rendezvous.run.loop import make_plant, simulate

    # POSE of tests/test_robust.py moved so that the informed robot starts 2 cm from p*:
    # the arrival bit is set at t = 0
    pose = [(-0.02, 0.0, 0.3), (-0.62, 0.7, -1.0), (-0.42, -0.7, 2.0), (-1.22, -0.1, 0.0),
            (-0.92, -0.8, -2.5), (-1.12, 0.7, 1.2)]
    over = ["duration_s=12.0"] + [f"robots[{i}].{k}={v!r}" for i, p in enumerate(pose)
                                  for k, v in zip(("x_m", "y_m", "theta_rad"), p, strict=True)]
    sc = load_scenario("paper", overrides=over).for_backend("mujoco")
    rng = np.random.default_rng(sc.seed)
    ref = simulate(sc, make_plant(sc, "mujoco", rng=rng), rng=rng, policy="nf_robust").arrays
    got = {}
    for heads in (True, False):
        env = renv.load(sc, action="command", neighbour_headings=heads)
        policy = make_policy("nf_robust", env)
        ts, cmds = env.reset(), []
        while not ts.last():
            cmds.append(policy(ts))
            ts = env.step(cmds[-1])
        got[heads] = np.array(cmds)
    n = len(got[True])
    assert n == 600
    np.testing.assert_array_equal(got[True], ref["cmd_limited"][:n])
    differ = np.flatnonzero((got[False] != got[True]).any(axis=(1, 2)))
    assert differ.size and differ[0] > 0  # nobody is at rest at t = 0
    assert np.abs(got[False][:, 1:, 1] - got[True][:, 1:, 1]).max() > 0.1  # followers' omega


def test_the_adapters_clock_counts_control_periods_from_first():
    """A policy's observation carries t = k x control period, k counted from FIRST (the
    robots' clock: nf_robust times its alignment with it)."""
    from rendezvous.env.policies import _adapter

    class Clock:
        def __init__(self):
            self.t = []

        def reset(self):
            self.t.append("reset")

        def __call__(self, obs):
            self.t.append(obs.t_s)
            return PolicyOutput(np.zeros((obs.team.n, 2)))

    env = renv.load("paper", time_limit=0.06)
    core = Clock()
    policy = _adapter(env, core)
    for _ in range(2):
        ts = env.reset()
        while not ts.last():
            ts = env.step(policy(ts))
    assert core.t == ["reset", 0.0, 0.02, 0.04] * 2


def test_domain_getters_cameras_and_headless_render():
    env = renv.load("paper", time_limit=SHORT)
    env.reset()
    ph = env.physics
    assert isinstance(ph, renv.RendezvousPhysics)
    assert ph.poses().shape == (6, 3)
    assert ph.pair_distances().shape == (6, 6)
    assert ph.wheel_speeds().shape == (6, 2)
    assert ph.model.ncam >= 2
    for cam in ("overview", "tracking"):
        img = ph.render(48, 64, camera_id=cam)
        assert img.shape == (48, 64, 3) and img.dtype == np.uint8
        assert img.std() > 0.0
    ph.free()


def test_time_limit_truncates_with_discount_one():
    env = renv.load("paper", time_limit=SHORT)
    ts = env.reset()
    n = 0
    while not ts.last():
        ts = env.step(np.zeros((6, 2)))
        n += 1
    assert n == 10 and ts.discount == 1.0
    assert env.physics.time() == pytest.approx(SHORT)
    assert env.step(np.zeros((6, 2))).first()


def test_collision_terminates_with_discount_zero():
    # f1 0.4 m ahead of the leader, facing it; both drive forward at full speed
    sc = load_scenario("paper", overrides=["robots[1].x_m=-11.6", "robots[1].y_m=6.0",
                                            "robots[1].theta_rad=3.14159", "robots[0].theta_rad=0"])
    env = renv.load(sc, time_limit=10.0)
    ts = env.reset()
    action = np.zeros((6, 2))
    action[:2, 0] = 1.0
    while not ts.last():
        ts = env.step(action)
    assert ts.discount == 0.0
    assert env.task.termination_reason == "collision"
    assert env.physics.time() < 3.0


def test_physics_fault_is_raised_and_cleared_by_reset():
    env = renv.load("paper", time_limit=1.0)
    env.reset()
    env.physics.data.qvel[0] = np.nan
    with pytest.raises(SimulationError) as err:
        env.step(np.zeros((6, 2)))
    assert isinstance(err.value, control.PhysicsError)
    assert "MuJoCo warning" in str(err.value) or "non-finite" in str(err.value)
    with pytest.raises(renv.PhysicsFault):
        env.physics.step(1)
    ts = env.reset()
    assert ts.first()
    env.step(np.zeros((6, 2)))


def test_bad_arguments():
    with pytest.raises(UnknownNameError, match="valid: command, unicycle, wheels$"):
        renv.load("paper", action="torque")  # every mode (command was left out, issue 28)
    with pytest.raises(UnknownNameError, match="valid: global, local"):
        renv.load("paper", observation="pixels")
    with pytest.raises(ScenarioError, match="control_timestep"):
        renv.load("paper", environment_kwargs={"control_timestep": 0.01})
    with pytest.raises(ScenarioError, match="time_limit"):
        renv.load("paper", time_limit=0.001)
    env = renv.load("paper", time_limit=SHORT)
    env.reset()
    with pytest.raises(ScenarioError, match=r"must have shape \(6, 2\)"):
        env.step(np.zeros((5, 2)))
    with pytest.raises(ScenarioError, match="must be finite"):
        env.step(np.full((6, 2), np.nan))


def test_action_modes_round_trip():
    for mode in ("unicycle", "wheels"):
        env = renv.load("paper", action=mode, time_limit=SHORT)
        env.reset()
        cmd = np.tile([[0.1, 0.5], [-0.05, -1.0]], (3, 1))
        a = env.task.command_to_action(cmd, env.physics)
        assert np.all(np.abs(a) <= 1.0)
        np.testing.assert_allclose(env.task.action_to_command(a, env.physics), cmd, atol=1e-15)


def test_random_layouts_satisfy_assumption_1():
    sc = load_scenario("paper").for_backend("mujoco")
    rng = np.random.RandomState(0)
    radii = sc.body_radii()
    for behind in (False, True):
        cfg = renv.InitConfig(followers_behind=behind)
        for _ in range(20):
            poses = renv.sample_initial_poses(sc, rng=rng, config=cfg)
            p = poses[:, :2]
            d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(6) * 1e9
            assert d.min() >= cfg.min_separation_m
            assert np.all(np.linalg.norm(p, axis=1) + radii < sc.constants.workspace_radius_m)
            pairs = np.argwhere(d < sc.constants.sensing_radius_m)
            edges = pairs[~sc.informed()[pairs[:, 0]]]
            assert unreachable_from(6, edges, [0]) == []
            assert d[edges[:, 0], edges[:, 1]].max() <= cfg.max_edge_fraction * 2.0
            if behind:
                ahead = (p[1:] - p[0]) @ (-p[0])  # goal at the origin
                assert np.all(ahead <= 0.0)


def test_nf_policy_local_equals_global():
    local = renv.load("paper", observation="local", time_limit=1.0)
    glob = renv.load("paper", observation="global", time_limit=1.0)
    pl, pg = nf_policy(local), nf_policy(glob)
    tl, tg = local.reset(), glob.reset()
    while not tl.last():
        al, ag = pl(tl), pg(tg)
        np.testing.assert_array_equal(al, ag)
        tl, tg = local.step(al), glob.step(ag)


@pytest.fixture
def paper_reference(mujoco_paper_run):
    """`rendezvous run paper --backend mujoco`, the full 120 s (tests/conftest.py)."""
    return mujoco_paper_run


def test_env_physics_replays_the_runner_bit_for_bit(paper_reference):
    """The same commands give the same trajectory: same model, driver and multi-rate loop."""
    arr = paper_reference.trajectory.arrays
    env = renv.load("paper")
    env.reset()
    ph = env.physics
    for k in range(250):
        np.testing.assert_array_equal(ph.poses(), arr["pose"][k])
        ph.set_command(arr["cmd_limited"][k])
        ph.step(10)
    np.testing.assert_array_equal(ph.wheel_speeds(), arr["wheel_speed"][250])


@pytest.mark.slow
def test_nf_policy_reproduces_rendezvous_run(paper_reference):
    """The NF policy in the env against `rendezvous run` on `paper`, the full 120 s.

    The normalized action (v / v_max) * v_max differs from v by 1 ulp for ~2-13 %
    of the commands; the physical loop (4096-count encoders, contacts) amplifies
    that: 1e-12 m after 2.4 s, 1e-3 m after 9 s. One-ulp perturbations of the
    runner's own commands (8 runs) spread the metrics over: time to rendezvous
    95.5-101.1 s, final max distance 0.537-0.539 m, min separation 0.252-0.258 m,
    longest edge 1.8439 m, RMS path deviation 0.073-0.114 m. The tolerances
    below cover that spread.
    """
    ref = paper_reference.metrics
    arr = paper_reference.trajectory.arrays
    env = renv.load("paper")
    res, got = run_episode(env, nf_policy(env), seed=0, record=True)
    assert res.steps == 6000 and res.termination == ""
    m = res.metrics
    for key in ("converged", "connectivity_preserved", "collisions", "nan_detected",
                "collision_avoidance_off_time_s", "final_time_s"):
        assert m[key] == ref[key], key
    assert m["converged"] and res.success
    assert abs(m["time_to_rendezvous_s"] - ref["time_to_rendezvous_s"]) <= 6.0
    for key in ("final_max_distance_to_goal_m", "final_mean_distance_to_goal_m",
                "min_pair_distance_collision_phase_m", "max_edge_length_m"):
        assert abs(m[key] - ref[key]) <= 0.01, key
    assert m["leader_final_heading_error_rad"] < 0.01
    assert ref["leader_final_heading_error_rad"] < 0.01
    dev = np.linalg.norm(got["pose"][..., :2] - arr["pose"][..., :2], axis=-1)
    assert dev[:100].max() < 1e-9  # the first 2 s agree to rounding
    assert math.sqrt(float(np.mean(dev ** 2))) < 0.2


def test_random_policy_is_seeded():
    env = renv.load("paper", time_limit=SHORT)
    ts = env.reset()
    a, b = random_policy(env, seed=5), random_policy(env, seed=5)
    np.testing.assert_array_equal(a(ts), b(ts))
    assert isinstance(ts, dm_env.TimeStep)


def test_flat_observation_spec_and_physics_copy():
    env = renv.load("paper", time_limit=SHORT, environment_kwargs={"flat_observation": True})
    spec = env.observation_spec()
    ts = env.reset()
    assert list(spec) == ["observations"]
    spec["observations"].validate(ts.observation["observations"])
    env.step(np.full((6, 2), 0.5))
    ph = env.physics
    twin = ph.copy()
    for p in (ph, twin):
        p.set_command(np.full((6, 2), 0.1))
        p.step(10)
    np.testing.assert_array_equal(ph.poses(), twin.poses())
    np.testing.assert_array_equal(ph.effort(), twin.effort())
