"""Gymnasium registration of the single-agent environment: gymnasium.make + check_env."""

from __future__ import annotations

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")
from gymnasium.utils.env_checker import check_env  # noqa: E402

import rendezvous.env as renv  # noqa: E402


@pytest.mark.parametrize("env_id,kwargs", [
    ("rendezvous/Paper-v0", {}),
    ("rendezvous/PaperTree-v0", {"action": "wheels", "observation": "global"}),
    ("rendezvous/Rendezvous-v0", {"random_init": True, "action": "command",
                                  "overrides": ["perturbations.sensing.position_noise_m=0.02"]}),
])
@pytest.mark.filterwarnings("ignore:.*Box observation space m.*infinity")
def test_make_and_check_env(env_id, kwargs):
    assert env_id in renv.GYM_IDS
    env = gymnasium.make(env_id, time_limit=0.4, render_mode="rgb_array",
                         render_size=(48, 64), **kwargs)
    check_env(env.unwrapped)
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    frame = env.render()
    assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8
    steps, done = 0, False
    while not done:
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert 0.0 <= reward <= 1.0 and set(info["reward_terms"]) == {
            "goal", "heading", "connectivity", "safety"}
        done = terminated or truncated
        steps += 1
    assert truncated and not terminated and steps == 20
    assert info["termination_reason"] == "time_limit"
    env.close()


def test_gym_episode_is_the_dm_control_episode():
    """Same seed, same actions: the Gymnasium env's observations and rewards are the
    dm_control env's (it wraps it, nothing else)."""
    env = gymnasium.make("rendezvous/Paper-v0", random_init=True, time_limit=0.3)
    dm = renv.load("paper", random_init=True, time_limit=0.3)
    obs, _ = env.reset(seed=7)
    dm.task.reseed(7)
    ts = dm.reset()
    rng = np.random.default_rng(0)
    while not ts.last():
        for key in obs:
            np.testing.assert_array_equal(obs[key], ts.observation[key])
        a = rng.uniform(-1.0, 1.0, (6, 2))
        obs, reward, terminated, truncated, _ = env.step(a)
        ts = dm.step(a)
        assert reward == ts.reward
    assert truncated
