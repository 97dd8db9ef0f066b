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
from rendezvous.policies.robust import minimax_shift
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


def test_body_margin_widens_the_collision_term_until_the_arrival_bit(sc):
    """Until the bit the law runs with delta1 = 0.5 m: B_ij = sigma(k1 (d - delta1/2)),
    k1 = 2 ln 99 / delta1, is 0.5 at d = 0.25 m (a 5 cm gap between two 0.1 m bodies)
    and 1 / (1 + 99**0.2) = 0.285 at body contact (0.2 m), against 0.5 there with the
    paper's 0.4 m; after it, the scenario's law."""
    from rendezvous.core.navigation import collision_weight

    wide = replace(sc.control_params().nav, delta1_m=0.5)
    assert float(collision_weight(0.25, wide)) == pytest.approx(0.5, abs=1e-15)
    assert float(collision_weight(0.2, wide)) == pytest.approx(1.0 / (1.0 + 99.0 ** 0.2),
                                                              rel=1e-12)
    assert float(collision_weight(0.2, sc.control_params().nav)) == pytest.approx(0.5)
    cfg = replace(ALL_OFF, body_margin=True)
    pose = [list(p) for p in POSE]
    pose[5][:2] = [-1.85, 0.9]  # followers 1 and 5 0.25 m apart
    obs = _obs(sc, pose, senses_informed=False)
    before = RobustNavigationFunction(sc, config=cfg)(obs).cmd
    params = replace(sc.control_params(), nav=wide)
    np.testing.assert_array_equal(before, NavigationFunction(sc, params=params)(obs).cmd)
    paper = NavigationFunction(sc)(obs).cmd
    assert np.abs(before[[1, 5]] - paper[[1, 5]]).max() > 1e-3
    after_bit = _arrived()  # robot 0 within 3 cm of p*: the bit is set at this step
    pol = RobustNavigationFunction(sc, config=cfg)
    pol(_obs(sc, after_bit, senses_informed=False))
    obs2 = _obs(sc, after_bit, t_s=0.02, senses_informed=False)
    np.testing.assert_array_equal(pol(obs2).cmd, NavigationFunction(sc)(obs2).cmd)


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
    # robot 0 at (-1, 0.2) facing -0.1 rad, where the law drives forward (v > 0) and turns
    # slower than the detour (|omega| < 1.5 rad/s); a follower 0.375 m ahead (midway
    # between 0.25 and 0.5 m), 0.05 m to the left of its line of travel, halves v, and
    # omega is half the law's plus half the detour turn away from it (to the right:
    # -k_detour = -1.5 rad/s)
    pose = [list(p) for p in POSE]
    pose[0][2] = -0.1
    h, left = np.array([math.cos(-0.1), math.sin(-0.1)]), np.array([math.sin(0.1), math.cos(0.1)])
    fwd = math.sqrt(0.375**2 - 0.05**2)
    pose[1][:2] = np.array([-1.0, 0.2]) + fwd * h + 0.05 * left
    got, ref = _leader_cmd(sc, pose, cfg)
    assert ref[0] > 0.0 and abs(ref[1]) < 1.5
    assert got[0] == pytest.approx(0.5 * ref[0], rel=1e-12)
    assert got[1] == pytest.approx(0.5 * ref[1] - 0.5 * 1.5, rel=1e-12)
    # the same distance on the right: the detour turns left
    pose[1][:2] = np.array([-1.0, 0.2]) + fwd * h - 0.05 * left
    got, ref = _leader_cmd(sc, pose, cfg)
    assert got[1] == pytest.approx(0.5 * ref[1] + 0.5 * 1.5, rel=1e-12)
    # 0.3 m to the side of its line of travel (outside the 0.25 m corridor), or behind:
    # nothing in its path, the law's command unchanged
    for at in (np.array([-1.0, 0.2]) + 0.2 * h + 0.3 * left,
               np.array([-1.0, 0.2]) - 0.375 * h):
        pose[1][:2] = at
        got, ref = _leader_cmd(sc, pose, cfg)
        np.testing.assert_array_equal(got, ref)
    # touching distance ahead, 1 cm to the left: it stops and turns right at k_detour
    pose[1][:2] = np.array([-1.0, 0.2]) + 0.24 * h + 0.01 * left
    got, ref = _leader_cmd(sc, pose, cfg)
    assert got[0] == 0.0 and got[1] == -1.5
    # a law that turns at least as fast as the detour keeps its own turn (a detour
    # against it would cancel it): facing 0.3 rad the law turns right at 7.9 rad/s; the
    # follower 0.375 m ahead on the left halves v, omega stays the law's, and at touching
    # distance it turns in place at the law's rate
    pose = [list(p) for p in POSE]
    h, left = np.array([math.cos(0.3), math.sin(0.3)]), np.array([-math.sin(0.3), math.cos(0.3)])
    pose[1][:2] = np.array([-1.0, 0.2]) + fwd * h + 0.05 * left
    got, ref = _leader_cmd(sc, pose, cfg)
    assert ref[0] > 0.0 and ref[1] <= -1.5
    assert got[0] == pytest.approx(0.5 * ref[0], rel=1e-12) and got[1] == ref[1]
    pose[1][:2] = np.array([-1.0, 0.2]) + 0.24 * h + 0.01 * left
    got, ref = _leader_cmd(sc, pose, cfg)
    assert got[0] == 0.0 and got[1] == ref[1]


def test_turn_first_by_hand(sc):
    cfg = replace(ALL_OFF, turn_first=True)
    pose = [list(p) for p in POSE]
    pose[4][:2] = (-1.4, -0.9)  # 0.4 m from robot 2: both within 0.5 m of a sensed robot
    obs = _obs(sc, pose)
    ref = RobustNavigationFunction(sc, config=ALL_OFF).law.law_output(obs)
    got = RobustNavigationFunction(sc, config=cfg)(obs).cmd
    xy = np.array(pose)[:, :2]
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(6) * 9.0
    crowded = d.min(axis=1) < 0.5
    assert crowded.tolist() == [False, False, True, False, True, False]
    for i in range(1, 6):  # followers: v times max(cos e, 0), except near a robot
        gate = 1.0 if crowded[i] else max(math.cos(ref.theta_err[i]), 0.0)
        assert got[i, 0] == pytest.approx(ref.cmd[i, 0] * gate, rel=1e-12, abs=1e-300)
        assert got[i, 1] == ref.cmd[i, 1]
    assert got[0, 0] == ref.cmd[0, 0]  # not the informed robot
    # away from everyone, a follower facing away from its descent direction turns in place
    far = [i for i in (1, 3, 5) if math.cos(ref.theta_err[i]) < 0.0]
    for i in far:
        assert got[i, 0] == 0.0


def test_minimax_shift_by_hand():
    # two points on the line at 0 and 1: the midpoint
    assert minimax_shift([0.0, 1.0], [0.0, 0.0]) == pytest.approx(0.5)
    # one of them 0.6 off the line: s^2 + 0.36 = (1 - s)^2 -> s = 0.32
    assert minimax_shift([0.0, 1.0], [0.6, 0.0]) == pytest.approx(0.32)
    # one far off the line dominates everywhere: its own foot, a = 0.2
    assert minimax_shift([0.2, 0.0, 0.3], [2.0, 0.1, -0.1]) == pytest.approx(0.2)
    # against a brute-force scan
    rng = np.random.default_rng(7)
    grid = np.linspace(-4.0, 4.0, 80001)
    for _ in range(20):
        a, b = rng.normal(size=5), rng.normal(size=5)
        f = ((a[None] - grid[:, None]) ** 2 + b**2).max(axis=1)
        s = minimax_shift(a, b)
        assert ((a - s) ** 2 + b**2).max() <= f.min() + 1e-12


def test_final_turn_and_pack_by_hand(sc):
    # robot 0 2 cm from p* facing 0.3 rad: it has arrived; it stops and turns at k_w = 2 1/s
    pose = _arrived(0.3)
    cfg = replace(ALL_OFF, leader_final_turn=True)
    got = RobustNavigationFunction(sc, config=cfg)(_obs(sc, pose)).cmd[0]
    assert got == pytest.approx([0.0, 2.0 * (0.0 - 0.3)])
    # with packing: move along h by the shift that brings the farthest robot nearest p*
    # (a brute-force scan here), the robot's own offset along h capped at 0.4 m;
    # v = clip(0.5 (target - a_0), +-0.05)
    cfg = replace(ALL_OFF, leader_final_turn=True, leader_pack=True, pack_speed_mps=1.0,
                  pack_offset_max_m=2.0)
    p = np.array(pose)[:, :2]  # p* = 0
    assert np.all(np.linalg.norm(p[1:] - p[0], axis=1) < 2.0)  # all sensed
    h = np.array([math.cos(0.3), math.sin(0.3)])
    a, b = p @ h, p[:, 1] * h[0] - p[:, 0] * h[1]
    grid = np.linspace(-3.0, 3.0, 600001)
    s = grid[np.argmin(((a[None] - grid[:, None]) ** 2 + b**2).max(axis=1))]
    v = 0.5 * ((a[0] - s) - a[0])  # no cap binds: -k_pack s
    got = RobustNavigationFunction(sc, config=cfg)(_obs(sc, pose)).cmd[0]
    assert got == pytest.approx([v, -0.6], abs=1e-5)
    # the default caps: its offset along h at most 0.4 m (binds here), speed 0.05 m/s
    assert a[0] - s > 0.4
    v = float(np.clip(0.5 * (0.4 - a[0]), -0.05, 0.05))
    got = RobustNavigationFunction(sc, config=replace(ALL_OFF, leader_final_turn=True,
                                                      leader_pack=True))(_obs(sc, pose)).cmd[0]
    assert got == pytest.approx([v, -0.6], abs=1e-5)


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
    obs = _obs(sc, pose, t_s=30.0)  # settle_s = 30 s later every follower aligns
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
        # in its path (ahead in the direction of travel, within 0.25 m of its line):
        # 0 at 0.25 m, 1 at 0.5 m
        travel = (-1.0 if law.cmd[i, 0] < 0.0 else 1.0) * np.array([math.cos(heads[i]),
                                                                     math.sin(heads[i])])
        rel = np.delete(xy, i, axis=0) - xy[i]
        lateral = np.abs(rel[:, 1] * travel[0] - rel[:, 0] * travel[1])
        ahead = np.linalg.norm(rel[(rel @ travel > 0.0) & (lateral < 0.25)], axis=1)
        near = ahead.min() if ahead.size else math.inf
        ramp = min(1.0, max(0.0, (near - 0.25) / 0.25))
        assert got[i, 0] == pytest.approx(law.cmd[i, 0] * ramp, rel=1e-12, abs=1e-300)
    pol.reset()  # the bit is cleared: the law again
    np.testing.assert_array_equal(pol(_obs(sc, POSE, t_s=20.0)).cmd[1:],
                                  ref(_obs(sc, POSE, t_s=20.0)).cmd[1:])


def test_ablation_names_everywhere_a_policy_is_named(sc, tmp_path):
    from rendezvous.cli import build_parser
    from rendezvous.lab.sweep import expand_runs, load_sweep
    from rendezvous.policies import ablation_names, check_policy_names

    assert ablation_names() == [f"nf_robust-{n}" for n in INGREDIENTS]
    pol = make("nf_robust-leader_yield-leader_pack", sc)
    assert isinstance(pol, RobustNavigationFunction)
    assert pol.config == RobustConfig().without("leader_yield", "leader_pack")
    # what an ablation name changes is the ingredient: its commands are the config's
    obs = _obs(sc, POSE)
    np.testing.assert_array_equal(
        make("nf_robust-turn_first", sc)(obs).cmd,
        RobustNavigationFunction(sc, config=RobustConfig().without("turn_first"))(obs).cmd)
    with pytest.raises(UnknownNameError, match="valid: always_avoid, body_margin, dipole_side"):
        check_policy_names(["nf_robust-magic"])
    for bad in ("nf_robust-", "nf_robust-turn_first-turn_first", "nf-turn_first"):
        with pytest.raises(UnknownNameError, match="nf_robust-INGREDIENT"):
            check_policy_names([bad])
    args = build_parser().parse_args(["run", "paper", "--policy", "nf_robust-dipole_side"])
    assert args.policy == "nf_robust-dipole_side"
    spec = load_sweep("beyond_paper_ablation")
    runs = expand_runs(spec)
    assert {r.policy for r in runs} == {"nf_robust", *ablation_names()} and len(runs) == 1600
    # every condition of it makes valid starts (the mirrored one too: Assumption 1 is
    # checked on the scenario's poses before the layout is drawn)
    from rendezvous.lab.sweep import validate_runs

    one = {(r.init, dict(r.values)["condition"]): r for r in runs if r.seed == 0}
    assert len(one) == 8
    validate_runs(spec, list(one.values()))
    # seed s of a cell is the study's start: the all-on rows are beyond_paper's
    study = {r.run_id for r in expand_runs(load_sweep("beyond_paper"))}
    assert sum(r.run_id in study for r in runs) == 2 * 3 * 20
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nscenario = "paper"\nbackend = "kinematic"\nseeds = [0]\n'
                   'mode = "grid"\n[parameters]\npolicy = ["nf_robust-magic"]\n')
    with pytest.raises(ScenarioError, match="nf_robust-INGREDIENT"):
        load_sweep(str(bad))


def test_packing_in_reverse_stops_for_a_robot_behind(sc):
    """After the arrival bit the informed robot 0.3 m past p* (theta = theta* = 0) packs in
    reverse; with leader_clearance a follower 0.375 m behind it halves that speed."""
    far = [(-9.0, 9.0, 0.0), (-9.0, -9.0, 0.0), (9.0, -9.0, 0.0), (9.0, 9.0, 0.0)]
    pose = [(0.3, 0.0, 0.0), (0.3 - 0.375, 0.0, 0.0), *far]  # robots 2-5 not sensed
    on = replace(ALL_OFF, leader_final_turn=True, leader_pack=True, leader_clearance=True)
    off = replace(on, leader_clearance=False)
    got = {}
    for name, cfg in (("on", on), ("off", off)):
        pol = RobustNavigationFunction(sc, config=cfg)
        pol(_obs(sc, [(0.01, 0.0, 0.0), *pose[1:]]))  # within 3 cm of p*: the bit
        got[name] = pol(_obs(sc, pose, t_s=1.0)).cmd[0]
    # the two robots along theta*: a = (0.3, -0.075), b = 0: s = 0.1125, target 0.1875 m,
    # v = 0.5 (0.1875 - 0.3) = -0.05625 -> -0.05 m/s; reversing, robot 1 is 0.375 m in
    # its path (midway between 0.25 and 0.5 m): -0.025 m/s
    assert got["off"][0] == pytest.approx(-0.05)
    assert got["on"][0] == pytest.approx(-0.025)
