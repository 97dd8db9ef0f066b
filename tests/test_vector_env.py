"""The vector environments: the kinematic one against `rendezvous run --backend kinematic` (with
the sensing faults and delays too), the MuJoCo one against single dm_control environments,
per-world auto-reset and seeds, the same bits on any number of threads."""

from __future__ import annotations

import numpy as np
import pytest

import rendezvous.env as renv
from rendezvous.env.init import sample_initial_poses
from rendezvous.env.kinematic_vector import KinematicVectorEnv
from rendezvous.env.vector import vector_policy
from rendezvous.errors import ScenarioError, UnknownNameError
from rendezvous.run.backends import make_plant
from rendezvous.run.loop import run, simulate
from rendezvous.scenario import load_scenario

FAULTS = {
    "noise, hold, heading, delays": [
        "perturbations.sensing.position_noise_m=0.02",
        "perturbations.sensing.dropout_probability=0.1",
        'perturbations.sensing.dropout_mode="hold"',
        "perturbations.sensing.heading_noise_rad=0.01",
        "perturbations.sensing.delay_steps=3", "perturbations.actuation.delay_steps=2"],
    "dropout absent, delay": ["perturbations.sensing.dropout_probability=0.01",
                              "perturbations.sensing.delay_steps=1"],
    # exact offsets, some held: a world measures inexactly at the steps it holds a value
    "hold, no noise": ["perturbations.sensing.dropout_probability=0.2",
                       'perturbations.sensing.dropout_mode="hold"'],
}


def test_kinematic_nf_reproduces_the_kinematic_run(tmp_path):
    """Every world, driven by the batched nf law on its local observation with (v, omega)
    actions, follows `rendezvous run paper --backend kinematic` bit for bit for 120 s."""
    ref = run(load_scenario("paper"), backend="kinematic", out=tmp_path / "run")
    pose_ref = ref.trajectory.arrays["pose"]
    venv = renv.vector_env("paper", num_envs=3, backend="kinematic", action="command")
    pol = vector_policy(venv)
    obs, _ = venv.reset(seed=0)
    for k in range(len(pose_ref) - 1):
        for b in range(3):
            np.testing.assert_array_equal(venv.poses()[b], pose_ref[k])
        obs, reward, term, trunc, info = venv.step(pol(obs))
        assert not term.any()
    assert trunc.all() and np.all(info["episode_length"] == 6000)
    np.testing.assert_array_equal(info["final_observation"]["heading"][1], pose_ref[-1][:, 2])
    assert ref.metrics["converged"]


@pytest.mark.parametrize("faults", list(FAULTS))
def test_faulty_kinematic_worlds_follow_their_runs(faults):
    """With position and heading noise, dropout and delays, world b (seed 10 + b) driven by
    the batched nf law follows `rendezvous run paper --backend kinematic --set seed=10+b`
    with the same perturbations bit for bit, its own noise in each world."""
    over = FAULTS[faults] + ["duration_s=30"]
    refs = []
    for b in range(2):
        sc = load_scenario("paper", overrides=over, seed=10 + b).for_backend("kinematic")
        rng = np.random.default_rng(sc.seed)
        refs.append(simulate(sc, make_plant(sc, "kinematic", rng=rng), rng=rng).arrays["pose"])
    venv = renv.vector_env("paper", num_envs=2, overrides=over, action="command")
    pol = vector_policy(venv)
    obs, _ = venv.reset(seed=10)
    for k in range(len(refs[0]) - 1):
        for b in range(2):
            np.testing.assert_array_equal(venv.poses()[b], refs[b][k], err_msg=f"{b}, {k}")
        obs, reward, term, trunc, info = venv.step(pol(obs))
        assert not term.any()
    assert trunc.all()
    assert not np.array_equal(refs[0], refs[1])  # each world its own noise
    if "heading" in faults:  # what the robots observe is not the truth
        assert not np.array_equal(obs["heading"], venv.poses()[:, :, 2])


def test_batched_consensus_is_the_consensus_run():
    """The batched consensus baseline on each world's observation, (v, omega) actions:
    `rendezvous run paper --backend kinematic --policy consensus`, bit for bit, until the
    baseline (no connectivity terms) breaks an initial edge, at 3.3 s."""
    sc = load_scenario("paper", overrides=["duration_s=20"]).for_backend("kinematic")
    rng = np.random.default_rng(sc.seed)
    ref = simulate(sc, make_plant(sc, "kinematic", rng=rng), rng=rng,
                   policy="consensus").arrays["pose"]
    venv = renv.vector_env("paper", num_envs=2, action="command", time_limit=20.0)
    pol = vector_policy(venv, "consensus")
    obs, _ = venv.reset()
    for k in range(len(ref) - 1):
        np.testing.assert_array_equal(venv.poses()[1], ref[k], err_msg=str(k))
        obs, _, term, trunc, info = venv.step(pol(obs))
        if term.any():
            break
    assert k == 165 and list(info["termination_code"]) == [1, 1]  # an initial edge broke
    with pytest.raises(UnknownNameError, match="valid: consensus, nf"):
        vector_policy(venv, "barrier")


def test_the_bits_do_not_depend_on_the_thread_count():
    """40 worlds in chunks of at least 8 on 1, 2 and 3 threads, with sensing faults, random
    starts, auto-resets, random actions and the nf law: the same observations, rewards,
    terminations and book-keeping to the last bit."""
    over = FAULTS["noise, hold, heading, delays"]
    outs = {}
    for threads in (1, 2, 3):
        venv = KinematicVectorEnv(load_scenario("paper", overrides=over), num_envs=40,
                                  random_init=True, time_limit=2.4, seed=3,
                                  num_threads=threads, _min_chunk=8)
        assert len(venv._pool.bounds) == threads and venv.num_threads == threads
        pol = vector_policy(venv)
        rng = np.random.default_rng(1)
        obs, _ = venv.reset()
        rows = []
        for k in range(160):
            act = venv.sample_actions(rng) if k % 4 else pol(obs)
            act[..., 0] = 1.0 if k % 4 else act[..., 0]  # full ahead: bodies meet
            obs, reward, term, trunc, info = venv.step(act)
            going = ~(term | trunc)
            for key in obs:  # the worlds that go on observe what they observed before
                np.testing.assert_array_equal(obs[key][going],
                                              info["final_observation"][key][going])
            rows.append((obs, reward, term, trunc, info["termination_code"],
                         info["episode_return"], info["final_observation"]))
        venv.close()
        outs[threads] = rows
    assert any(r[3].any() for r in outs[1]) and any(r[2].any() for r in outs[1])
    for threads in (2, 3):
        for a, b in zip(outs[1], outs[threads], strict=True):
            for x, y in zip(a, b, strict=True):
                if isinstance(x, dict):
                    for key in x:
                        np.testing.assert_array_equal(x[key], y[key], err_msg=key)
                else:
                    np.testing.assert_array_equal(x, y)


def test_auto_reset_seeds_and_episode_book_keeping():
    sc = load_scenario("paper").for_backend("kinematic")
    venv = renv.vector_env("paper", num_envs=3, random_init=True, time_limit=0.1, seed=10)
    obs, _ = venv.reset()
    rngs = [np.random.RandomState(10 + b) for b in range(3)]
    first = [sample_initial_poses(sc, rng=r) for r in rngs]
    np.testing.assert_array_equal(venv.poses(), np.stack(first))
    np.testing.assert_array_equal(obs["heading"], np.stack(first)[:, :, 2])
    zero = np.zeros((3, 6, 2))
    for _ in range(4):
        obs, _, term, trunc, info = venv.step(zero)
        assert not (term | trunc).any()
    obs, reward, term, trunc, info = venv.step(zero)
    assert trunc.all() and not term.any()
    np.testing.assert_array_equal(info["termination_code"], [3, 3, 3])
    np.testing.assert_array_equal(info["episode_length"], [5, 5, 5])
    second = np.stack([sample_initial_poses(sc, rng=r) for r in rngs])
    np.testing.assert_array_equal(venv.poses(), second)  # each world's next draw
    np.testing.assert_array_equal(obs["heading"], second[:, :, 2])
    np.testing.assert_array_equal(info["final_observation"]["heading"], np.stack(first)[:, :, 2])
    np.testing.assert_allclose(info["episode_return"], 5 * reward, rtol=1e-12)  # at rest
    for _ in range(4):  # the next episode's counters start again from 0
        venv.step(zero)
    _, reward2, _, trunc, info = venv.step(zero)
    assert trunc.all() and not np.allclose(reward2, reward)
    np.testing.assert_array_equal(info["episode_length"], [5, 5, 5])
    np.testing.assert_allclose(info["episode_return"], 5 * reward2, rtol=1e-12)
    # the same seeds again: the same worlds; another seed list: others
    again = renv.vector_env("paper", num_envs=3, random_init=True, time_limit=0.1)
    np.testing.assert_array_equal(again.reset(seed=10)[0]["neighbour_rel"],
                                  renv.vector_env("paper", num_envs=3, random_init=True,
                                                  seed=10).reset()[0]["neighbour_rel"])
    other = again.reset(seed=[10, 99, 12])[0]
    np.testing.assert_array_equal(again.poses()[0], first[0])
    assert not np.array_equal(again.poses()[1], first[1])
    assert other["heading"].shape == (3, 6)


def test_a_world_that_collides_terminates_and_resets_alone():
    over = ["robots[1].x_m=-11.6", "robots[1].y_m=6.0", "robots[1].theta_rad=3.14159",
            "robots[0].theta_rad=0"]
    for backend in ("kinematic", "mujoco"):
        venv = renv.vector_env("paper", num_envs=2, backend=backend, overrides=over,
                               time_limit=10.0)
        obs0, _ = venv.reset()
        act = np.zeros((2, 6, 2))
        act[0, :2, 0] = 1.0  # world 0: the two robots drive into each other
        steps, term = 0, np.zeros(2, bool)
        while not term[0] and steps < 200:
            obs, _, term, trunc, info = venv.step(act)
            steps += 1
        assert term[0] and not term[1] and not trunc.any(), backend
        assert info["termination_code"][0] == 2 and info["episode_length"][0] == steps
        for key in obs0:  # world 0 starts again, world 1 goes on
            np.testing.assert_array_equal(obs[key][0], obs0[key][0])
        final = info["final_observation"]["neighbour_rel"][0, 0, 0]  # the leader sees f1 close
        assert np.linalg.norm(final) < 0.3 < np.linalg.norm(obs0["neighbour_rel"][0, 0, 0])
        gap = np.linalg.norm(venv.poses()[1, 0, :2] - venv.poses()[1, 1, :2])
        assert gap > 0.3


def _single_envs(count: int, **kw):
    """``count`` single dm_control envs of paper, env b reseeded with 5 + b and reset:
    (envs, their first time steps)."""
    envs = [renv.load("paper", **kw) for _ in range(count)]
    first = []
    for b, env in enumerate(envs):
        env.task.reseed(5 + b)
        first.append(env.reset())
    return envs, first


def test_mujoco_worlds_are_the_single_environments():
    venv = renv.vector_env("paper", num_envs=2, backend="mujoco", time_limit=0.3,
                           overrides=["perturbations.sensing.position_noise_m=0.02"], seed=[5, 6])
    single, ts = _single_envs(2, time_limit=0.3,
                              overrides=["perturbations.sensing.position_noise_m=0.02"])
    obs, _ = venv.reset()
    rng = np.random.default_rng(4)
    for step in range(20):
        for b in range(2):
            for key in obs:
                np.testing.assert_array_equal(obs[key][b], ts[b].observation[key])
        act = venv.sample_actions(rng)
        obs, reward, term, trunc, info = venv.step(act)
        ts = [env.step(act[b]) for b, env in enumerate(single)]
        for b in range(2):
            if ts[b].last():
                assert trunc[b] and step == 14
                ts[b] = single[b].reset()
            else:
                assert reward[b, 0] == ts[b].reward
    assert not np.array_equal(obs["neighbour_rel"][0], obs["neighbour_rel"][1])  # own streams


MUJOCO_EVERYTHING = [
    "perturbations.friction.wheel_mu_spread=0.2",
    "perturbations.friction.patches=[{x_m = -12.0, y_m = 6.0, radius_m = 0.5, mu = 0.05}]",
    'perturbations.stuck_wheel.robot="f2"', "perturbations.stuck_wheel.time_s=0.1",
    "perturbations.motor.torque_limit_scale=0.5", "perturbations.mismatch.track_scale=1.1",
    "perturbations.sensing.position_noise_m=0.02", "perturbations.sensing.heading_noise_rad=0.02",
    "perturbations.sensing.dropout_probability=0.3", 'perturbations.sensing.dropout_mode="hold"',
    "perturbations.sensing.delay_steps=2", "perturbations.actuation.delay_steps=1"]


@pytest.mark.parametrize("action,sharing", [("wheels", "individual"), ("unicycle", "team")])
def test_mujoco_worlds_are_the_single_environments_under_every_perturbation(action, sharing):
    """Friction spread, a floor patch under the leader, a wheel that jams mid-run, a torque
    limit, a track mismatch, noisy lossy delayed sensing, an actuation delay, random starts
    and auto-resets: each world of the batched MuJoCo env is its single dm_control env, bit
    for bit, in its observation, reward and termination."""
    kw = dict(time_limit=0.3, overrides=MUJOCO_EVERYTHING, action=action, random_init=True)
    venv = renv.vector_env("paper", num_envs=3, backend="mujoco", seed=[5, 6, 7],
                           reward_sharing=sharing, **kw)
    single, ts = _single_envs(3, **kw)
    obs, _ = venv.reset()
    rng = np.random.default_rng(4)
    ends = 0
    for _ in range(35):
        for b in range(3):
            for key in obs:
                np.testing.assert_array_equal(obs[key][b], ts[b].observation[key], err_msg=key)
        act = venv.sample_actions(rng)
        obs, reward, term, trunc, info = venv.step(act)
        ts = [env.step(act[b]) for b, env in enumerate(single)]
        for b in range(3):
            want = single[b].task.agent_rewards(sharing)
            np.testing.assert_array_equal(reward[b], want)
            assert reward[b, 0] == ts[b].reward or sharing == "individual"
            assert (term[b] or trunc[b]) == ts[b].last()
            if ts[b].last():
                ends += 1
                ts[b] = single[b].reset()
    assert ends >= 3
    assert not np.array_equal(obs["neighbour_rel"][0], obs["neighbour_rel"][1])


def test_mujoco_worlds_step_dm_controls_legacy_step_over_floor_patches():
    """A field of small floor patches (3 cm apart) ahead of the leader: a wheel crossing an
    edge at a period's first physics step sees the position-dependent fields dm_control's
    ``legacy_step`` (mj_step1 after each period) leaves; the batch steps them too."""
    pts = [f"{{x_m = {-12.0 + 0.03 * i:.4f}, y_m = {6.0 + 0.03 * j:.4f}, radius_m = 0.012, "
           f"mu = 0.05}}" for i in range(-8, 9) for j in range(-8, 9)]
    kw = dict(time_limit=2.0, overrides=["perturbations.friction.patches=[" + ", ".join(pts)
                                         + "]"])
    venv = renv.vector_env("paper", num_envs=1, backend="mujoco", **kw)
    single = renv.load("paper", **kw)
    obs, _ = venv.reset()
    single.reset()
    act = np.zeros((1, 6, 2))
    act[0, 0] = [1.0, 0.0]
    for _ in range(80):
        obs, *_ = venv.step(act)
        ts = single.step(act[0])
        np.testing.assert_array_equal(obs["heading"][0], ts.observation["heading"])
        np.testing.assert_array_equal(obs["wheel_speeds"][0], ts.observation["wheel_speeds"])


def test_mujoco_bits_do_not_depend_on_the_thread_count():
    outs = []
    for threads in (1, 2):
        venv = renv.vector_env("paper", num_envs=4, backend="mujoco", time_limit=0.2,
                               overrides=MUJOCO_EVERYTHING[:3] + MUJOCO_EVERYTHING[6:],
                               num_threads=threads)
        assert len(venv._pool.bounds) == threads
        rng = np.random.default_rng(2)
        obs, _ = venv.reset(seed=1)
        rows = [obs]
        for _ in range(14):
            obs, reward, term, trunc, info = venv.step(venv.sample_actions(rng))
            rows.append((obs, reward, term | trunc))
        venv.close()
        outs.append(rows)
    for a, b in zip(*outs, strict=True):
        for x, y in zip(a if isinstance(a, tuple) else (a,), b if isinstance(b, tuple) else (b,),
                        strict=True):
            for key in x if isinstance(x, dict) else [None]:
                np.testing.assert_array_equal(x[key] if key else x, y[key] if key else y)


def test_vector_nf_gives_the_agent_policy_actions_on_mujoco():
    venv = renv.vector_env("paper", num_envs=2, backend="mujoco", time_limit=0.4)
    pz = renv.parallel_env("paper", time_limit=0.4)
    pol, agent = vector_policy(venv), renv.agent_policy(pz)
    obs, _ = venv.reset()
    pobs, _ = pz.reset()
    while pz.agents:
        act = pol(obs)
        pact = agent(pobs)
        np.testing.assert_array_equal(act[0], np.stack([pact[a] for a in pz.possible_agents]))
        np.testing.assert_array_equal(act[0], act[1])
        obs, *_ = venv.step(act)
        pobs, *_ = pz.step(pact)


def test_gains_per_world_and_bad_arguments():
    venv = renv.vector_env("paper", num_envs=4)
    obs, _ = venv.reset()
    k_v = np.broadcast_to(load_scenario("paper").k_v(), (4, 6)) * np.array([[0.5], [1], [2], [4]])
    cmd = vector_policy(venv, k_v=k_v).commands(obs)
    assert len({tuple(c.ravel()) for c in cmd}) > 1  # the gains differ per world
    for bad in (0, 1.5, "2", True):
        with pytest.raises(ScenarioError, match=r"num_threads.*integer >= 1"):
            renv.vector_env("paper", num_envs=4, num_threads=bad)
    with pytest.raises(ScenarioError, match="num_envs"):
        renv.vector_env("paper", num_envs=0)
    with pytest.raises(UnknownNameError, match="valid: kinematic, mujoco"):
        renv.vector_env("paper", backend="warp")
    with pytest.raises(UnknownNameError, match="action"):
        renv.vector_env("paper", action="torque")
    with pytest.raises(ScenarioError, match=r"shape \(4, 6, 2\)"):
        venv.step(np.zeros((3, 6, 2)))
    with pytest.raises(ScenarioError, match="one seed per world"):
        venv.reset(seed=[1, 2])


def test_parallel_env_without_pettingzoo_names_the_extra(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "pettingzoo", None)  # import pettingzoo -> ImportError
    with pytest.raises(renv.MissingExtraError,
                       match=r"the 'rl' extra of rendezvous-lab: pip install -e '\.\[rl\]'"):
        renv.parallel_env("paper")


def test_num_envs_bounds_at_their_edges():
    """B x N x (N + K) entries at most 50,000,000 on the kinematic backend (K defaults to
    N - 1, at least 1), B x N robots at most 2,000 on MuJoCo: each at the bound and one
    world beyond; B itself an integer >= 1 (numpy integers too)."""
    from rendezvous.env.vector_base import VECTOR_LIMITS, check_num_envs

    assert VECTOR_LIMITS == {"kinematic_entries": 50_000_000, "mujoco_robots": 2_000}
    # N = 6, K = 5: 66 entries a world; 757,575 x 66 = 49,999,950
    assert check_num_envs(757_575, n=6) == 757_575
    with pytest.raises(ScenarioError, match="757,576 worlds x 6 robots x .N . K. = "
                                            "50,000,016 entries"):
        check_num_envs(757_576, n=6)
    # N = 6, K = 3: 54 a world; 925,925 x 54 = 49,999,950
    assert check_num_envs(925_925, n=6, k=3) == 925_925
    with pytest.raises(ScenarioError, match="50,000,004 entries"):
        check_num_envs(925_926, n=6, k=3)
    # N = 5, K = 5: 50 a world; 1,000,000 x 50 = 50,000,000: at the bound
    assert check_num_envs(1_000_000, n=5, k=5) == 1_000_000
    with pytest.raises(ScenarioError, match="50,000,050 entries"):
        check_num_envs(1_000_001, n=5, k=5)
    # N = 2: K = 1, 6 a world; 8,333,333 x 6 = 49,999,998
    assert check_num_envs(8_333_333, n=2) == 8_333_333
    with pytest.raises(ScenarioError, match="50,000,004 entries"):
        check_num_envs(8_333_334, n=2)
    # MuJoCo: 333 x 6 = 1,998 robots; 334 x 6 = 2,004
    assert check_num_envs(333, n=6, backend="mujoco") == 333
    with pytest.raises(ScenarioError, match="334 worlds x 6 robots = 2,004 MuJoCo robots; "
                                            "at most 2,000 .* at most 333 worlds"):
        check_num_envs(334, n=6, backend="mujoco")
    assert check_num_envs(400, n=5, backend="mujoco") == 400  # 2,000: at the bound
    with pytest.raises(ScenarioError, match="at most 1 worlds of this scenario"):
        check_num_envs(1, n=2_500, backend="mujoco")
    assert check_num_envs(334, n=6) == 334  # the default backend is the kinematic one
    got = check_num_envs(np.int64(7))
    assert got == 7 and type(got) is int
    for bad in (0, -3, True, 2.0, "4", None):
        with pytest.raises(ScenarioError) as err:
            check_num_envs(bad, n=6)
        assert err.value.field == "num_envs" and "integer >= 1" in err.value.message


def test_observation_shapes_and_action_samples_of_the_vector_envs():
    """Each key's per-world shape is the dm_control env's (the reference), on both
    backends; sampled actions fill the box, here the command box of the robots' limits
    (v in [-0.22, 0.22] m/s, omega in [-2.84, 2.84] rad/s), not [-1, 1]."""
    ref = renv.load("paper", max_neighbours=3).observation_spec()
    for backend in ("kinematic", "mujoco"):
        venv = renv.vector_env("paper", num_envs=2, backend=backend, max_neighbours=3,
                               action="command", time_limit=0.1)
        assert venv.observation_shapes == {k: ref[k].shape for k in venv.observation_shapes}
        obs, _ = venv.reset()
        assert {k: v.shape[1:] for k, v in obs.items()} == venv.observation_shapes
        a = venv.sample_actions(np.random.default_rng(4))
        assert a.shape == (2, 6, 2)
        np.testing.assert_array_equal(venv.action_high, np.tile([0.22, 2.84], (6, 1)))
        assert (a >= venv.action_low).all() and (a <= venv.action_high).all()
        assert np.abs(a[..., 1]).max() > 1.0 and np.abs(a[..., 0]).max() < 0.22
        venv.close()


def test_vector_env_agents_sharing_lengths_and_the_action_box():
    """Both backends: the agents are the scenario's robot names, the reward sharing is the
    one asked for, episode lengths are integers; actions beyond the box on either side are
    clipped to it (unicycle: full ahead and full right turn are (0.22 m/s, -2.84 rad/s)
    for every TurtleBot3), and a wrong shape is refused naming ``actions``."""
    for backend in ("kinematic", "mujoco"):
        venv = renv.vector_env("paper", num_envs=2, backend=backend, time_limit=0.1,
                               reward_sharing="individual")
        assert venv.agents == ["leader", "f1", "f2", "f3", "f4", "f5"]
        assert venv.reward_sharing == "individual"
        venv.reset()
        a = np.zeros((2, 6, 2))
        a[..., 0], a[..., 1] = 3.5, -4.0
        venv.step(a)
        np.testing.assert_array_equal(venv._check_actions(a), np.tile([1.0, -1.0], (2, 6, 1)))
        np.testing.assert_array_equal(venv._check_actions(-a), np.tile([-1.0, 1.0], (2, 6, 1)))
        if backend == "kinematic":
            np.testing.assert_allclose(venv.actions_to_commands(a),
                                       np.tile([0.22, -2.84], (2, 6, 1)), rtol=1e-12)
        _, _, _, _, info = venv.step(np.zeros((2, 6, 2)))
        assert info["episode_length"].dtype == np.int64
        with pytest.raises(ScenarioError) as err:
            venv.step(np.zeros((3, 6, 2)))
        assert err.value.field == "actions"
        venv.close()


@pytest.mark.parametrize("action", ["unicycle", "command", "wheels"])
def test_kinematic_actions_beyond_the_box_step_as_the_actions_clipped(action):
    """The step kernel clips the actions on its threads: actions beyond the box on either
    side (and at its bounds, and -0.0) give the same bits as the same actions clipped
    by numpy first, with the sensing faults on, on two threads."""
    over = FAULTS["noise, hold, heading, delays"]
    envs = [renv.vector_env("paper", num_envs=260, action=action, num_threads=2,
                            overrides=over) for _ in range(2)]
    low, high = envs[0].action_low, envs[0].action_high
    rng = np.random.default_rng(12)
    for env in envs:
        env.reset(seed=5)
    beyond = 0
    for _ in range(25):
        a = envs[0].sample_actions(rng) * 1.7
        a[0, :, 0], a[1, :, 1], a[2, 0, 0] = low[:, 0], high[:, 1], -0.0
        beyond += int(((a < low) | (a > high)).sum())
        steps = [env.step(x) for env, x in zip(envs, (a, np.clip(a, low, high)), strict=True)]
        for key in steps[0][0]:
            assert steps[0][0][key].tobytes() == steps[1][0][key].tobytes(), key
        assert steps[0][1].tobytes() == steps[1][1].tobytes()
    assert beyond > 10_000  # the clip was exercised
    for env in envs:
        env.close()


@pytest.mark.parametrize("action", ["unicycle", "command", "wheels"])
def test_batched_policies_map_their_commands_as_the_env_does(action):
    """A batched policy's actions (mapped on the env's threads, compiled) are the env's
    numpy ``commands_to_actions`` of its commands, bit for bit: both policies, in states
    the random actions reach, and commands three times the limits (clipped to the box)."""
    for name in ("nf", "consensus"):
        venv = renv.vector_env("paper", num_envs=300, num_threads=2, action=action)
        pol = vector_policy(venv, name)
        obs, _ = venv.reset(seed=2)
        rng = np.random.default_rng(6)
        for k in range(8):
            a = pol(obs)
            assert a.tobytes() == venv.commands_to_actions(pol.commands(obs)).tobytes()
            obs, *_ = venv.step(a if k % 2 else venv.sample_actions(rng))
        cmd = pol.commands(obs) * 3.0
        out = np.empty_like(cmd)
        venv._chunk_actions(0, venv.num_envs, cmd, out)
        want = venv.commands_to_actions(cmd)
        assert out.tobytes() == want.tobytes()
        assert (np.abs(want) == venv.action_high).any()  # the box clipped some
        venv.close()


def test_the_kinematic_vector_env_of_a_scenario_as_adapted_and_sized(monkeypatch, tmp_path):
    """KinematicVectorEnv takes the scenario's kinematic adaptation (here a 3 s episode:
    150 steps of 20 ms, not the 120 s of paper), starts every world at the scenario's poses
    unless asked for random starts, and sizes its check with its own K (the limit lowered
    here to 96 entries: 2 worlds x 6 robots x (6 + 2) fit, 3 do not, nor 2 with K = 5)."""
    from rendezvous.env import vector_base
    from rendezvous.scenario.files import shipped_scenarios

    path = tmp_path / "adapted.toml"
    path.write_text(shipped_scenarios()["paper"].read_text()
                    + '\n[backends.kinematic]\nset = ["duration_s=3.0"]\n')
    sc = load_scenario(path)
    assert sc.duration_s == 120.0
    venv = KinematicVectorEnv(sc, num_envs=2)
    assert venv.max_episode_steps == 150 and venv.scenario.duration_s == 3.0
    with pytest.raises(ScenarioError, match=r"call reset\(\) first"):
        venv.step(np.zeros((2, 6, 2)))
    venv.reset()
    np.testing.assert_array_equal(venv.poses(), np.stack([sc.poses()] * 2))
    e0 = np.zeros((6, 6), bool)  # the scenario's initial edges (child, parent), as documented
    e0[tuple(sc.for_backend("kinematic").initial_edges().T)] = True
    assert venv.edges.dtype == bool and e0.any()
    np.testing.assert_array_equal(venv.edges, np.stack([e0] * 2))
    monkeypatch.setitem(vector_base.VECTOR_LIMITS, "kinematic_entries", 96)
    small = KinematicVectorEnv(sc, num_envs=2, max_neighbours=2)
    assert small.observation_shapes["neighbour_rel"] == (6, 2, 2)
    with pytest.raises(ScenarioError, match=r"3 worlds x 6 robots x \(N \+ K\) = 144 entries"):
        KinematicVectorEnv(sc, num_envs=3, max_neighbours=2)
    with pytest.raises(ScenarioError, match=r"2 worlds x 6 robots x \(N \+ K\) = 132 entries"):
        KinematicVectorEnv(sc, num_envs=2)


def test_the_kinematic_vector_envs_time_limit_at_its_edges():
    """time_limit: a real number (named as written), finite and > 0, and at least one
    control period of 20 ms once rounded to steps (0.011 s is 1 step, 0.009 s none)."""
    sc = load_scenario("paper")
    for bad, msg in (("3", "time_limit"), (True, "time_limit"),
                     (-1.0, "finite number > 0"), (0.0, "finite number > 0"),
                     (float("inf"), "finite number > 0"), (float("nan"), "finite number > 0"),
                     (0.009, "shorter than one control period")):
        with pytest.raises(ScenarioError, match=msg) as err:
            KinematicVectorEnv(sc, num_envs=1, time_limit=bad)
        assert err.value.field == "time_limit", bad
    assert KinematicVectorEnv(sc, num_envs=1, time_limit=0.011).max_episode_steps == 1
    assert KinematicVectorEnv(sc, num_envs=1, time_limit=0.05).max_episode_steps == 2


def test_kinematic_worlds_limit_their_commands_and_score_with_the_reward_config():
    """Command actions at the box's corners ask more of a wheel than it turns (0.22 m/s
    with 2.84 rad/s): each world scales (v, omega) by one factor (limit_commands) before
    its unicycle step, as a single kinematic run does. The reward is the plain
    agent_rewards of the poses reached with the config given (every field off its
    default) and the sharing asked for."""
    from rendezvous.core.kinematics import limit_commands
    from rendezvous.env.reward import RewardConfig, agent_rewards

    sc = load_scenario("paper").for_backend("kinematic")
    cfg = RewardConfig(goal_margin_m=7.5, value_at_margin=0.3, heading_weight=0.8,
                       connectivity_margin_m=0.35, collision_margin_m=0.07)
    a = np.tile([0.22, 2.84], (2, 6, 1))
    a[1, :, 1] = -1.3
    a[1, 2] = (-0.1, 0.4)  # within every limit: as asked
    lim = sc.command_limits()
    for sharing in ("team", "individual"):
        venv = KinematicVectorEnv(load_scenario("paper"), num_envs=2, action="command",
                                  reward=cfg, reward_sharing=sharing)
        assert venv.reward_config == cfg
        venv.reset()
        obs, reward, _, _, _ = venv.step(a)
        for b in range(2):
            cmd = limit_commands(a[b], lim)
            assert not np.allclose(cmd, a[b]) and np.array_equal(cmd[2], a[b, 2]) is (b == 1)
            plant = make_plant(sc, "kinematic", rng=np.random.default_rng(0))
            plant.step(cmd)
            np.testing.assert_allclose(venv.poses()[b], plant.pose(), rtol=0, atol=1e-15)
            want = agent_rewards(venv.poses()[b], bool(obs["collision_avoidance"][b, 0]),
                                 edges=sc.initial_edges(), scenario=sc, config=cfg,
                                 sharing=sharing)
            np.testing.assert_allclose(reward[b], want, rtol=1e-12)
            default = agent_rewards(venv.poses()[b], True, edges=sc.initial_edges(),
                                    scenario=sc, config=RewardConfig(), sharing=sharing)
            assert not np.allclose(reward[b], default, rtol=1e-6)
        if sharing == "individual":
            assert len(set(reward[0].tolist())) > 1
        np.testing.assert_array_equal(venv.actions_to_commands(a), a)  # command actions
        venv.close()
    # a scenario that leaves the commands unlimited: the corner commands as they are
    free = load_scenario("paper", overrides=["controller.limit_commands=false"])
    venv = KinematicVectorEnv(free, num_envs=2, action="command")
    venv.reset()
    venv.step(a)
    for b in range(2):
        plant = make_plant(sc, "kinematic", rng=np.random.default_rng(0))
        plant.step(a[b])
        np.testing.assert_allclose(venv.poses()[b], plant.pose(), rtol=0, atol=1e-15)


def test_random_starts_follow_the_init_config_given():
    """random_init with followers behind: each world's start is sample_initial_poses of its
    seed's RandomState with that config (not the default one)."""
    from rendezvous.env import InitConfig
    from rendezvous.env.init import initial_edges

    sc = load_scenario("paper").for_backend("kinematic")
    cfg = InitConfig(followers_behind=True)
    venv = KinematicVectorEnv(load_scenario("paper"), num_envs=2, random_init=True, init=cfg,
                              seed=21)
    assert venv.init_config == cfg
    venv.reset()
    differ = []
    for b in range(2):
        want = sample_initial_poses(sc, rng=np.random.RandomState(21 + b), config=cfg)
        np.testing.assert_array_equal(venv.poses()[b], want)
        other = sample_initial_poses(sc, rng=np.random.RandomState(21 + b))
        differ.append(not np.array_equal(want, other))
    assert any(differ)  # a draw the default config accepts may have them behind already
    for b in range(2):  # each world's initial edges are those of its own start
        e = initial_edges(sc, venv.poses()[b])
        want = np.zeros((6, 6), bool)
        want[e[:, 0], e[:, 1]] = True
        np.testing.assert_array_equal(venv.edges[b], want)


TREE_CLOSE = ['collision_scope="sensed"', "robots[3].x_m=-13.1", "robots[3].y_m=5.3"]


@pytest.mark.parametrize("name, over", [
    ("paper", []),
    ("paper", ["controller.limit_commands=false"]),
    ("paper-tree", TREE_CLOSE),  # f3 0.32 m from f2, sensed but not in its N_i
    ("paper-tree", TREE_CLOSE[1:]),  # the same, B_ij over N_i: f2 does not push f3
])
def test_vector_nf_with_gains_per_world_is_each_worlds_own_law(name, over):
    """VectorNF with (B, N) gains: world b's first command is the single-run pipeline's
    (its NavigationFunction, then the robots' limits if the scenario has them) on a
    scenario whose gains are world b's, bit for bit. On the tree with collision_scope
    "sensed", f3 beside f2 (sensed, not in its N_i) is pushed away, which a law with B_ij
    over N_i alone does not do."""
    from rendezvous.env.vector import VectorNF
    from rendezvous.run.pipeline import Pipeline

    gains = [["gains.k_v=1.5", "robots[0].k_v=30.0", "gains.k_w=2.6"],
             ["gains.k_v=4.5", "robots[0].k_v=90.0", "gains.k_w=1.4"]]
    scs = [load_scenario(name, overrides=over + g).for_backend("kinematic") for g in gains]
    venv = renv.vector_env(name, num_envs=2, overrides=over, action="command")
    obs, _ = venv.reset()
    pol = VectorNF(venv, k_v=[s.k_v().tolist() for s in scs],
                   k_w=[s.k_w().tolist() for s in scs])
    cmd = pol.commands(obs)
    for b, sc in enumerate(scs):
        step = Pipeline(sc, rng=np.random.default_rng(sc.seed)).step(sc.poses(), 0.0)
        np.testing.assert_array_equal(cmd[b], step.cmd_limited)
        assert np.array_equal(step.cmd_limited, step.cmd) is ("limit_commands=false" in
                                                             " ".join(over))
    assert not np.array_equal(cmd[0], cmd[1])
    if name == "paper-tree":  # the other scope gives f3 another command
        other = [o for o in TREE_CLOSE if o not in over] + [o for o in over
                                                           if o not in TREE_CLOSE[:1]]
        alt = load_scenario(name, overrides=other + gains[0]).for_backend("kinematic")
        assert alt.collision_scope != scs[0].collision_scope
        apart = Pipeline(alt, rng=np.random.default_rng(0)).step(alt.poses(), 0.0)
        assert not np.array_equal(cmd[0, 3], apart.cmd_limited[3])  # f3's own command
    venv.close()


def test_vector_consensus_takes_its_config():
    """VectorConsensus with every gain off its default gives the single-run Consensus with
    that config (world by world, the first command, limited), not the default's."""
    from rendezvous.policies.base import Team
    from rendezvous.policies.baselines import Consensus, ConsensusConfig
    from rendezvous.run.pipeline import Pipeline

    cfg = ConsensusConfig(k_v=0.7, k_w=1.3, stop_radius_m=0.05)
    sc = load_scenario("paper").for_backend("kinematic")
    venv = renv.vector_env("paper", num_envs=2, action="command")
    obs, _ = venv.reset()
    cmd = vector_policy(venv, "consensus", config=cfg).commands(obs)
    want = Pipeline(sc, rng=np.random.default_rng(0),
                    policy=Consensus(Team.of(sc), config=cfg)).step(sc.poses(), 0.0)
    default = Pipeline(sc, rng=np.random.default_rng(0),
                       policy=Consensus(Team.of(sc))).step(sc.poses(), 0.0)
    for b in range(2):
        np.testing.assert_allclose(cmd[b], want.cmd_limited, rtol=1e-12, atol=1e-15)
    assert not np.allclose(want.cmd_limited, default.cmd_limited)
    venv.close()


def test_vector_env_passes_every_argument_to_its_backend():
    """vector_env's defaults (paper, 64 worlds, the compiled MuJoCo period) and each
    argument reaching the env of either backend; a batched policy on an env without a
    thread pool steps every world on the calling thread, to the same bits."""
    from rendezvous.env import InitConfig
    from rendezvous.env.reward import RewardConfig

    init, rew = InitConfig(followers_behind=True), RewardConfig(heading_weight=0.8)
    venv = renv.vector_env()
    assert venv.scenario.name == "paper" and venv.num_envs == 64 and venv.backend == "kinematic"
    kin = renv.vector_env("paper", num_envs=2, init=init, reward=rew, max_neighbours=3,
                          reward_sharing="individual")
    assert (kin.init_config, kin.reward_config, kin.max_neighbours) == (init, rew, 3)
    assert kin.reward_sharing == "individual"
    mj = renv.vector_env("paper", num_envs=2, backend="mujoco", init=init, reward=rew,
                         max_neighbours=3, fast_path=False, time_limit=0.1)
    task = mj.envs[0].task
    assert (task.init_config, task.reward_config, mj.max_neighbours) == (init, rew, 3)
    assert not any(p.fast_path for p in mj.plants)
    fast = renv.vector_env("paper", num_envs=1, backend="mujoco", time_limit=0.1)
    assert all(p.fast_path for p in fast.plants)
    obs, _ = venv.reset()
    pooled = vector_policy(venv).commands(obs)
    venv._pool.close()
    venv._pool = None
    np.testing.assert_array_equal(vector_policy(venv).commands(obs), pooled)
    for env in (kin, mj, fast):
        env.close()


@pytest.mark.parametrize("random_init", [True, False])
def test_a_world_observes_the_same_whatever_its_neighbours_worlds_do(random_init):
    """World 0 at rest beside world 1 driving full ahead (its edges break, it resets, again
    and again): world 0's observations, rewards and codes are those of world 0 alone in an
    env of one world, bit for bit, and the path of a step that follows a reset gives the
    same bits as the plain one; the codes are integers, wheel actions beyond the box are
    clipped, and a wheels action is the unicycle command worked by hand."""
    sc = load_scenario("paper", overrides=FAULTS["noise, hold, heading, delays"])
    pair = KinematicVectorEnv(sc, num_envs=2, random_init=random_init, seed=[5, 6],
                              time_limit=60.0, action="wheels")
    solo = KinematicVectorEnv(sc, num_envs=1, random_init=random_init, seed=[5],
                              time_limit=60.0, action="wheels")
    # the same pair, made to take the path of a step right after a reset every time (the
    # kernel writes the auto-reset's copy as it goes): the same bits as the plain path
    forced = KinematicVectorEnv(sc, num_envs=2, random_init=random_init, seed=[5, 6],
                                time_limit=60.0, action="wheels")
    obs2, _ = pair.reset()
    obs1, _ = solo.reset()
    forced.reset()
    a = np.full((2, 6, 2), 0.15)  # world 0 creeps (its rings, memory and poses move)
    a[1] = 1.7  # both wheels beyond full ahead: clipped to 1
    ends = 0
    for _ in range(3000):
        if ends >= 3:
            break
        forced._resets = True
        obs2, r2, term2, trunc2, info2 = pair.step(a)
        obs1, r1, term1, trunc1, info1 = solo.step(a[:1])
        got = forced.step(a)
        ends += bool(term2[1])
        assert info2["termination_code"].dtype == np.int64
        for key in obs1:
            np.testing.assert_array_equal(obs2[key][0], obs1[key][0], err_msg=key)
            np.testing.assert_array_equal(got[0][key], obs2[key], err_msg=key)
            np.testing.assert_array_equal(got[4]["final_observation"][key],
                                          info2["final_observation"][key], err_msg=key)
        np.testing.assert_array_equal(r2[0], r1[0])
        np.testing.assert_array_equal(got[1], r2)
        assert info2["termination_code"][0] == info1["termination_code"][0]
        np.testing.assert_array_equal(got[4]["termination_code"], info2["termination_code"])
    assert ends >= 3
    # a wheels action of (0.5, 0.8) of the top wheel speed is, by hand, v = r (wl + wr) / 2
    # and omega = r (wr - wl) / track, within every limit: one unicycle step of it
    one = KinematicVectorEnv(load_scenario("paper"), num_envs=1, action="wheels")
    one.reset()
    one.step(np.tile([[[0.5, 0.8]]], (1, 6, 1)))
    ref = load_scenario("paper").for_backend("kinematic")
    wl, wr = 0.5 * one.wheel_max, 0.8 * one.wheel_max
    cmd = np.stack([one._r * (wl + wr) / 2, one._r * (wr - wl) / one._track], axis=1)
    assert np.all(cmd[:, 0] < one.v_max) and np.all(cmd[:, 1] < one.omega_max)
    plant = make_plant(ref, "kinematic", rng=np.random.default_rng(0))
    plant.step(cmd)
    np.testing.assert_allclose(one.poses()[0], plant.pose(), rtol=0, atol=1e-15)
    np.testing.assert_allclose(pair.actions_to_commands(a)[1, :, 0],
                               pair._r * pair.wheel_max, rtol=1e-12)
    # 0.5 m/s straight ahead (or back) asks 15 rad/s of both wheels: clipped to +-1
    np.testing.assert_array_equal(pair.commands_to_actions(np.tile([[0.5, 0.0]], (2, 6, 1))),
                                  np.ones((2, 6, 2)))
    np.testing.assert_array_equal(pair.commands_to_actions(np.tile([[-0.5, 0.0]], (2, 6, 1))),
                                  -np.ones((2, 6, 2)))
