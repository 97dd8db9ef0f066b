"""The PettingZoo ParallelEnv's nf policy per agent against `rendezvous run paper` (slow).
Its fast tests (PettingZoo's own tests, what an agent observes, rewards, episode ends,
perturbations) are in tests/test_env_adapters.py, in the mutation pass's selection."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pettingzoo")

import rendezvous.env as renv  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
AGENTS = ["leader", "f1", "f2", "f3", "f4", "f5"]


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
