"""``nf_robust``: each ingredient by hand on a fixed configuration, and all of them off = ``nf``."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from rendezvous.errors import ScenarioError, UnknownNameError
from rendezvous.policies import (
    INGREDIENTS,
    POLICIES,
    NavigationFunction,
    RobustConfig,
    RobustNavigationFunction,
    make,
)
from rendezvous.run.pipeline import Pipeline
from rendezvous.scenario import load_scenario

ALL_OFF = RobustConfig().without(*INGREDIENTS)


@pytest.fixture(scope="module")
def sc():
    return load_scenario("paper").for_backend("mujoco")


def _obs(sc, pose, t_s=0.0, senses_informed=True):
    """The closed loop's observation of the true poses ``pose`` (exact sensing)."""
    pipe = Pipeline(sc, rng=np.random.default_rng(0), policy=None,
                    sense_informed=senses_informed)
    return pipe.sense(np.array(pose, float), t_s)


# a team around p* = 0 (theta* = 0): the informed robot 0 and five followers, all within R
POSE = [(-1.0, 0.2, 0.3), (-1.6, 0.9, -1.0), (-1.4, -0.5, 2.0), (-2.2, 0.1, 0.0),
        (-1.9, -0.6, -2.5), (-2.1, 0.9, 1.2)]


def _arrived(theta0=0.3):
    """POSE moved so that robot 0 is 2 cm from p*, facing ``theta0``."""
    pose = [[x + 0.98, y - 0.2, th] for x, y, th in POSE]
    pose[0][2] = theta0
    return pose


def test_the_fixed_team_is_complete():
    p = np.array(POSE)[:, :2]
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    assert d.max() < 2.0 and d[0, 1:].max() < 1.5  # everyone senses everyone; yield: full


def test_registered_and_made(sc):
    assert POLICIES["nf_robust"] is RobustNavigationFunction
    pol = make("nf_robust", sc)
    assert isinstance(pol, RobustNavigationFunction) and pol.config == RobustConfig()
    assert pol.law.params.heading_mode == "dipole_side"


def test_ablation_and_checks():
    cfg = RobustConfig().without("leader_yield", "follower_align")
    assert not cfg.leader_yield and not cfg.follower_align and cfg.turn_first
    assert all(not getattr(ALL_OFF, n) for n in INGREDIENTS)
    with pytest.raises(UnknownNameError):
        RobustConfig().without("magic")
    with pytest.raises(ScenarioError):
        RobustConfig(yield_full_m=1.9, yield_stop_m=1.85).check(2.0)
    with pytest.raises(ScenarioError):
        RobustConfig(yield_stop_m=2.5).check(2.0)


def test_every_ingredient_off_is_the_papers_law_bit_for_bit(sc):
    obs = _obs(sc, POSE, senses_informed=False)
    want = NavigationFunction(sc)(obs)
    got = RobustNavigationFunction(sc, config=ALL_OFF)(obs)
    np.testing.assert_array_equal(got.cmd, want.cmd)
    np.testing.assert_array_equal(got.phi, want.phi)


def _leader_cmd(sc, pose, cfg):
    obs = _obs(sc, pose)
    return RobustNavigationFunction(sc, config=cfg)(obs).cmd[0], \
        RobustNavigationFunction(sc, config=ALL_OFF)(obs).cmd[0]


def test_leader_yield_by_hand(sc):
    cfg = replace(ALL_OFF, leader_yield=True)
    # longest sensed edge of robot 0: robot 3 at 1.2 m, <= 1.5 m: full speed
    got, ref = _leader_cmd(sc, POSE, cfg)
    np.testing.assert_array_equal(got, ref)
    # robot 3 at 1.675 m from robot 0 (midway between 1.5 and 1.85): v halved, omega kept
    pose = [list(p) for p in POSE]
    pose[3][:2] = (-1.0 - 1.675, 0.2)
    got, ref = _leader_cmd(sc, pose, cfg)
    assert got[0] == pytest.approx(0.5 * ref[0], rel=1e-12) and got[1] == ref[1]
    # at 1.9 m (sensed: hysteresis) it stops
    pose[3][:2] = (-1.0 - 1.9, 0.2)
    got, ref = _leader_cmd(sc, pose, cfg)
    assert got[0] == 0.0 and ref[0] != 0.0


def test_leader_clearance_by_hand(sc):
    cfg = replace(ALL_OFF, leader_clearance=True)
    # robot 0 at (-1, 0.2) facing 0.3 rad and driving forward (v > 0); a follower 0.375 m
    # straight ahead (midway between 0.25 and 0.5 m) halves v; one behind does nothing
    pose = [list(p) for p in POSE]
    ahead = (-1.0 + 0.375 * math.cos(0.3), 0.2 + 0.375 * math.sin(0.3))
    pose[1][:2] = ahead
    got, ref = _leader_cmd(sc, pose, cfg)
    assert ref[0] > 0.0 and got[0] == pytest.approx(0.5 * ref[0], rel=1e-12)
    pose[1][:2] = (-1.0 - 0.375 * math.cos(0.3), 0.2 - 0.375 * math.sin(0.3))
    got, ref = _leader_cmd(sc, pose, cfg)
    np.testing.assert_array_equal(got, ref)


def test_turn_first_by_hand(sc):
    cfg = replace(ALL_OFF, turn_first=True)
    obs = _obs(sc, POSE)
    ref = RobustNavigationFunction(sc, config=ALL_OFF).law.law_output(obs)
    got = RobustNavigationFunction(sc, config=cfg)(obs).cmd
    for i in range(1, 6):  # followers: v times max(cos e, 0); omega as the law
        assert got[i, 0] == pytest.approx(ref.cmd[i, 0] * max(math.cos(ref.theta_err[i]), 0.0),
                                          rel=1e-12, abs=1e-300)
        assert got[i, 1] == ref.cmd[i, 1]
    assert got[0, 0] == ref.cmd[0, 0]  # not the informed robot


def test_final_turn_and_pack_by_hand(sc):
    # robot 0 2 cm from p* facing 0.3 rad: it has arrived; it stops and turns at k_w = 2 1/s
    pose = _arrived(0.3)
    cfg = replace(ALL_OFF, leader_final_turn=True)
    got = RobustNavigationFunction(sc, config=cfg)(_obs(sc, pose)).cmd[0]
    assert got == pytest.approx([0.0, 2.0 * (0.0 - 0.3)])
    # with packing: e = (p* - p_0) - sum_j (p_j - p_0) / 6, v = clip(0.5 e . h, +-0.05)
    cfg = replace(ALL_OFF, leader_final_turn=True, leader_pack=True)
    p = np.array(pose)
    rel = p[1:, :2] - p[0, :2]
    assert np.all(np.linalg.norm(rel, axis=1) < 2.0)  # all sensed
    off = rel.sum(axis=0) / 6.0
    off *= min(1.0, 0.4 / np.linalg.norm(off))  # the offset is capped at 0.4 m
    e = -p[0, :2] - off  # p* = 0
    v = float(np.clip(0.5 * (e[0] * math.cos(0.3) + e[1] * math.sin(0.3)), -0.05, 0.05))
    got = RobustNavigationFunction(sc, config=cfg)(_obs(sc, pose)).cmd[0]
    assert got == pytest.approx([v, -0.6])


def test_followers_align_to_the_circular_mean_after_the_arrival_bit(sc):
    pose = _arrived(0.0)
    cfg = replace(ALL_OFF, follower_align=True)
    pol = RobustNavigationFunction(sc, config=cfg)
    ref = RobustNavigationFunction(sc, config=ALL_OFF)
    obs0 = _obs(sc, pose, t_s=0.0)
    law0 = ref.law.law_output(obs0)
    first = pol(obs0).cmd  # the bit is set at t = 0; followers not at rest keep the law
    rest = sc.k_v()[1:] * np.linalg.norm(law0.grad[1:], axis=1) < 0.01
    np.testing.assert_array_equal(first[1:][~rest], law0.cmd[1:][~rest])
    obs = _obs(sc, pose, t_s=10.0)  # settle_s = 10 s later every follower aligns
    law = ref.law.law_output(obs)
    got = pol(obs).cmd
    heads = np.array(pose)[:, 2]
    xy = np.array(pose)[:, :2]
    for i in range(1, 6):  # every robot senses every other here (all within 2 m)
        others = np.delete(heads, i)
        mean = math.atan2(np.sin(others).sum(), np.cos(others).sum())
        err = (mean - heads[i] + math.pi) % (2 * math.pi) - math.pi
        assert got[i, 1] == pytest.approx(2.0 * err, abs=1e-12)  # k_align = 2 1/s
        # the law's v along the heading, times the clearance ramp of the nearest robot
        # ahead (in the direction of travel): 0 at 0.25 m, 1 at 0.5 m
        travel = math.copysign(1.0, law.cmd[i, 0]) * np.array([math.cos(heads[i]),
                                                                math.sin(heads[i])])
        rel = np.delete(xy, i, axis=0) - xy[i]
        ahead = np.linalg.norm(rel[rel @ travel > 0.0], axis=1)
        near = ahead.min() if ahead.size else math.inf
        ramp = min(1.0, max(0.0, (near - 0.25) / 0.25))
        assert got[i, 0] == pytest.approx(law.cmd[i, 0] * ramp, rel=1e-12, abs=1e-300)
    pol.reset()  # the bit is cleared: the law again
    np.testing.assert_array_equal(pol(_obs(sc, POSE, t_s=20.0)).cmd[1:],
                                  ref(_obs(sc, POSE, t_s=20.0)).cmd[1:])
