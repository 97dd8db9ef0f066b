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


def test_every_policy_name_is_checked_and_the_bad_one_named(sc):
    """check_policy_names checks every name, not up to the first good one; it names the
    unknown ingredient, and a name that is not a string is an unknown policy (not a
    crash). make() passes compiled= on to nf_robust and its ablations (both of their
    laws)."""
    from rendezvous.policies import check_policy_names, is_policy_name

    assert check_policy_names(("nf", "nf_robust-turn_first")) == ["nf", "nf_robust-turn_first"]
    with pytest.raises(UnknownNameError, match="ingredient of policy 'nf_robust-magic' 'magic'"):
        check_policy_names(["nf", "consensus", "nf_robust-magic"])
    with pytest.raises(UnknownNameError, match="unknown policy 'bogus'"):
        check_policy_names(["nf_robust", "bogus"])
    with pytest.raises(UnknownNameError, match="unknown policy 3;"):
        check_policy_names(["nf", 3])
    assert not is_policy_name(3) and not is_policy_name(None) and not is_policy_name(b"nf")
    assert is_policy_name("nf_robust-leader_pack") and not is_policy_name("nf_robust-magic")
    for name in ("nf_robust", "nf_robust-turn_first"):
        for compiled in (True, False):
            pol = make(name, sc, compiled=compiled)
            assert pol.law.compiled is compiled and pol.approach_law.compiled is compiled
        assert make(name, sc).law.compiled is True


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


# ---- the constants' checks, at and just beyond each bound ----

POSITIVE = ("approach_delta1_m", "yield_full_m", "yield_stop_m", "clearance_stop_m",
            "clearance_free_m", "clearance_width_m", "k_detour", "final_turn_radius_m",
            "align_speed_mps", "settle_s", "k_align", "k_pack", "pack_speed_mps",
            "pack_offset_max_m")


def test_check_wants_every_constant_finite_and_positive():
    """0, a negative number, inf and NaN are refused for each constant (naming it); a tiny
    positive value is taken (with its ordered partner below it where there is one)."""
    for name in POSITIVE:
        for bad in (0.0, -1e-9, -1.0, math.inf, math.nan):
            with pytest.raises(ScenarioError, match=rf"config\.{name}: must be a finite number"):
                replace(RobustConfig(), **{name: bad}).check(2.0)
        for bad, what in ((10**400, "must be finite"), ("1", "must be a number"),
                          (None, "must be a number")):  # not OverflowError or TypeError
            with pytest.raises(ScenarioError, match=rf"^config\.{name}: {what}"):
                replace(RobustConfig(), **{name: bad}).check(2.0)
        ok = {name: 1e-6}
        if name == "yield_stop_m":
            ok["yield_full_m"] = 5e-7
        if name == "clearance_free_m":
            ok["clearance_stop_m"] = 5e-7
        cfg = replace(RobustConfig(), **ok)
        assert cfg.check(2.0) is cfg


def test_check_wants_the_ramps_ordered_and_the_yield_within_r():
    """yield_full_m < yield_stop_m and clearance_stop_m < clearance_free_m strictly (equal
    is refused, one ulp apart is taken); yield_stop_m <= R (equal to R is taken)."""
    up = math.nextafter
    with pytest.raises(ScenarioError, match=r"config\.yield_stop_m: must exceed yield_full_m"):
        RobustConfig(yield_full_m=1.7, yield_stop_m=1.7).check(2.0)
    RobustConfig(yield_full_m=1.7, yield_stop_m=up(1.7, 2.0)).check(2.0)
    with pytest.raises(ScenarioError,
                       match=r"config\.clearance_free_m: must exceed clearance_stop_m"):
        RobustConfig(clearance_stop_m=0.3, clearance_free_m=0.3).check(2.0)
    RobustConfig(clearance_stop_m=0.3, clearance_free_m=up(0.3, 1.0)).check(2.0)
    RobustConfig(yield_full_m=1.2, yield_stop_m=1.9).check(1.9)  # R = 1.9 m: at the bound
    with pytest.raises(ScenarioError, match=r"config\.yield_stop_m: must be at most R = 1.9"):
        RobustConfig(yield_full_m=1.2, yield_stop_m=up(1.9, 2.0)).check(1.9)


# ---- the law's options: compiled, always_avoid ----

def test_compiled_false_reaches_both_laws(sc):
    """``compiled=False`` evaluates the law (and, with body_margin, the approach law, which
    runs until the arrival bit) with the numpy reference: bit for bit the reference ``nf``
    (whose last bits can differ from the compiled twin's: 1 ulp on this team here)."""
    obs = _obs(sc, POSE)
    wide = replace(sc.control_params(), nav=replace(sc.control_params().nav, delta1_m=0.5))
    for cfg, params in ((ALL_OFF, None), (replace(ALL_OFF, body_margin=True), wide)):
        pol = RobustNavigationFunction(sc, config=cfg, compiled=False)
        assert not pol.law.compiled and not pol.approach_law.compiled
        ref = NavigationFunction(sc, compiled=False, params=params)(obs).cmd
        np.testing.assert_array_equal(pol(obs).cmd, ref)


def test_always_avoid_keeps_the_collision_term_with_the_bit_off(sc):
    """With always_avoid, B_ij enters whatever the broadcast bit says: with the bit off the
    commands are the paper's law with the bit on (robots 2 and 4 0.4 m apart, where B_ij
    matters), not the law with it off."""
    pose = [list(p) for p in POSE]
    pose[4][:2] = (-1.4, -0.9)
    obs = _obs(sc, pose)
    on, off = replace(obs, avoidance_on=True), replace(obs, avoidance_on=False)
    want = NavigationFunction(sc)(on).cmd
    assert np.abs(want - NavigationFunction(sc)(off).cmd).max() > 1e-3
    got = RobustNavigationFunction(sc, config=replace(ALL_OFF, always_avoid=True))(off).cmd
    np.testing.assert_array_equal(got, want)


# ---- the informed robot's yield and clearance ----

def _far(pose, robots):
    """``pose`` with ``robots`` moved 9 m out, each more than R from every other robot."""
    spots = [(-9.0, 9.0), (-9.0, -9.0), (9.0, -9.0), (9.0, 9.0), (0.0, 12.0)]
    pose = [list(p) for p in pose]
    for r, xy in zip(robots, spots[:len(robots)], strict=True):
        pose[r][:2] = xy
    return pose


def test_leader_yield_counts_only_sensed_robots(sc):
    """yield_full_m = 0.6, yield_stop_m = 1.2: robot 0 senses robot 1 only, 0.9 m away:
    v x (1 - (0.9 - 0.6) / 0.6) = v / 2 (the empty slots count for nothing); sensing
    nobody, full speed."""
    cfg = replace(ALL_OFF, leader_yield=True, yield_full_m=0.6, yield_stop_m=1.2)
    pose = _far(POSE, [2, 3, 4, 5])
    pose[1][:2] = (-1.9, 0.2)
    got, ref = _leader_cmd(sc, pose, cfg)
    assert got[0] == pytest.approx(0.5 * ref[0], rel=1e-12) and got[1] == ref[1]
    got, ref = _leader_cmd(sc, _far(pose, [1, 2, 3, 4, 5]), cfg)
    np.testing.assert_array_equal(got, ref)


def test_leader_yield_and_clearance_multiply(sc):
    """Robot 3 at 1.675 m (yield: 1/2) and robot 1 0.375 m ahead, 5 cm left of the line
    (clearance: 1/2): v x 1/4; omega half the law's plus half the detour (-1.5 rad/s)."""
    cfg = replace(ALL_OFF, leader_yield=True, leader_clearance=True)
    pose = [list(p) for p in POSE]
    pose[0][2] = -0.1
    h, left = np.array([math.cos(-0.1), math.sin(-0.1)]), np.array([math.sin(0.1), math.cos(0.1)])
    pose[1][:2] = np.array([-1.0, 0.2]) + math.sqrt(0.375**2 - 0.05**2) * h + 0.05 * left
    pose[3][:2] = (-1.0 - 1.675, 0.2)
    got, ref = _leader_cmd(sc, pose, cfg)
    assert ref[0] > 0.0 and abs(ref[1]) < 1.5
    assert got[0] == pytest.approx(0.25 * ref[0], rel=1e-12)
    assert got[1] == pytest.approx(0.5 * ref[1] - 0.75, rel=1e-12)


def test_leader_clearance_corridor_bounds(sc):
    """Robot 0 at (-1, 0.25) facing theta = 0 (the law: v > 0, omega = -4.0 rad/s), k_detour
    = 5 rad/s; robot 1 placed at exact offsets: on the corridor's edge (0.375 m ahead, 0.25 m
    to the side) or abeam (0 ahead, 0.125 m to the side) it is not in the path; dead ahead at
    0.375 m (on the line: the detour turns right) it halves v and omega is half the law's
    plus half of -5 rad/s."""
    cfg = replace(ALL_OFF, leader_clearance=True, k_detour=5.0)
    pose = [list(p) for p in POSE]
    pose[0] = [-1.0, 0.25, 0.0]
    for at in ((-0.625, 0.5), (-1.0, 0.375)):
        pose[1][:2] = at
        got, ref = _leader_cmd(sc, pose, cfg)
        np.testing.assert_array_equal(got, ref)
    pose[1][:2] = (-0.625, 0.25)
    got, ref = _leader_cmd(sc, pose, cfg)
    assert ref[0] > 0.0 and -5.0 < ref[1] < -1.5
    assert got[0] == pytest.approx(0.5 * ref[0], rel=1e-12)
    assert got[1] == pytest.approx(0.5 * ref[1] - 2.5, rel=1e-12)


def test_a_law_turning_exactly_at_k_detour_keeps_its_turn(sc):
    """k_detour set to the law's |omega| at robot 0 (at (-1, 0.25) facing 0): |omega| >=
    k_detour, so omega stays the law's even with robot 1 in the path on the right, where the
    detour would turn the other way; v x the ramp at hypot(0.375, 0.125) m."""
    pose = [list(p) for p in POSE]
    pose[0] = [-1.0, 0.25, 0.0]
    pose[1][:2] = (-0.625, 0.125)
    _, ref = _leader_cmd(sc, pose, ALL_OFF)
    assert ref[1] < 0.0
    cfg = replace(ALL_OFF, leader_clearance=True, k_detour=abs(float(ref[1])))
    got, ref = _leader_cmd(sc, pose, cfg)
    ramp = (math.hypot(0.375, 0.125) - 0.25) / 0.25
    assert got[0] == pytest.approx(ramp * ref[0], rel=1e-12)
    assert got[1] == pytest.approx(ref[1], rel=1e-12)


def test_leader_clearance_at_rest_looks_along_its_heading(sc):
    """Robot 0 in the goal deadband (within 2 cm of p*: the law's v = omega = 0) facing
    theta = 0: its path is along its heading, so a robot 0.375 m behind it changes nothing,
    and one 0.375 m ahead, 5 cm to the left, makes it turn right by (1 - ramp) k_detour."""
    cfg = replace(ALL_OFF, leader_clearance=True)
    pose = [list(p) for p in POSE]
    pose[0] = [0.01, 0.0, 0.0]
    pose[1][:2] = (0.01 - 0.375, 0.0)
    got, ref = _leader_cmd(sc, pose, cfg)
    assert ref.tolist() == [0.0, 0.0]
    np.testing.assert_array_equal(got, ref)
    pose[1][:2] = (0.01 + math.sqrt(0.375**2 - 0.05**2), 0.05)
    got, ref = _leader_cmd(sc, pose, cfg)
    assert got[0] == 0.0
    assert got[1] == pytest.approx(-(1.0 - 0.5) * 1.5, rel=1e-9)


def _view_obs(sc, pose, k):
    """The observation of ``pose`` as a ready local view with K = ``k`` slots."""
    obs = _obs(sc, pose)
    return replace(obs, view=obs.local(max_neighbours=k))


def test_views_with_one_slot_and_with_none(sc):
    """K = 1: the one slot holds robot 0's nearest robot, 0.375 m ahead: v halved, the
    detour blended (as with K = 5). K = 0 (nobody sensed): yield, clearance and turn_first
    leave the paper's law as it is."""
    cfg = replace(ALL_OFF, leader_clearance=True)
    pose = [list(p) for p in POSE]
    pose[0][2] = -0.1
    h, left = np.array([math.cos(-0.1), math.sin(-0.1)]), np.array([math.sin(0.1), math.cos(0.1)])
    pose[1][:2] = np.array([-1.0, 0.2]) + math.sqrt(0.375**2 - 0.05**2) * h + 0.05 * left
    obs = _view_obs(sc, pose, 1)
    assert obs.view.mask[0].tolist() == [True] and obs.view.rel[0, 0] == pytest.approx(
        np.array(pose[1][:2]) - [-1.0, 0.2])
    ref = RobustNavigationFunction(sc, config=ALL_OFF)(obs).cmd[0]
    got = RobustNavigationFunction(sc, config=cfg)(obs).cmd[0]
    assert got[0] == pytest.approx(0.5 * ref[0], rel=1e-12)
    assert got[1] == pytest.approx(0.5 * ref[1] - 0.75, rel=1e-12)
    obs = _view_obs(sc, pose, 0)
    assert obs.view.rel.shape == (6, 0, 2)
    ref = RobustNavigationFunction(sc, config=ALL_OFF)(obs).cmd
    assert ref[0, 0] > 0.0
    cfg = replace(ALL_OFF, leader_yield=True, leader_clearance=True, turn_first=True)
    np.testing.assert_array_equal(RobustNavigationFunction(sc, config=cfg)(obs).cmd, ref)


# ---- the arrival bit ----

def test_the_arrival_bit_is_the_informed_robots_alone(sc):
    """Robot 0 1.02 m from p*, followers anywhere: no bit, the law's commands, however long;
    exactly at final_turn_radius_m (0.375 m here) not yet; inside it, stop and turn."""
    cfg = replace(ALL_OFF, leader_final_turn=True)
    pol = RobustNavigationFunction(sc, config=cfg)
    for t in (0.0, 1.0):
        obs = _obs(sc, POSE, t_s=t)
        np.testing.assert_array_equal(pol(obs).cmd, NavigationFunction(sc)(obs).cmd)
    cfg = replace(cfg, final_turn_radius_m=0.375)
    pose = [list(p) for p in POSE]
    pose[0] = [-0.375, 0.0, 0.3]
    pol = RobustNavigationFunction(sc, config=cfg)
    obs = _obs(sc, pose)
    got, ref = pol(obs).cmd[0], NavigationFunction(sc)(obs).cmd[0]
    assert ref[0] != 0.0
    np.testing.assert_array_equal(got, ref)
    pose[0] = [-0.25, 0.125, 0.3]
    assert pol(_obs(sc, pose, t_s=0.02)).cmd[0] == pytest.approx([0.0, -0.6])


def test_the_arrival_bit_with_two_informed_robots(sc):
    """Two informed robots: robot 0, 1 cm from p*, sets the bit (its own distance counts,
    not the team's: robot 1 is 1.84 m from p*) and stops and turns to theta* (k_w = 2 1/s)."""
    sc2 = load_scenario("paper", overrides=["robots[1].informed=true"]).for_backend("mujoco")
    assert sc2.informed().tolist() == [True, True, False, False, False, False]
    pose = [list(p) for p in POSE]
    pose[0] = [0.01, 0.0, 0.3]
    pol = RobustNavigationFunction(sc2, config=replace(ALL_OFF, leader_final_turn=True))
    got = pol(_obs(sc2, pose)).cmd
    assert got[0] == pytest.approx([0.0, -0.6])


# ---- packing ----

def _packed(sc, cfg, pose):
    """Robot 0's command at ``pose`` (t = 1 s) after the arrival bit (set at t = 0 with
    robot 0 1 cm from p*, its heading as in ``pose``)."""
    pol = RobustNavigationFunction(sc, config=cfg)
    pol(_obs(sc, [(0.01, 0.0, pose[0][2]), *pose[1:]]))
    return pol(_obs(sc, pose, t_s=1.0)).cmd[0]


def test_pack_off_the_heading_by_hand(sc):
    """Robot 0 at (0.1, -0.05) facing 1.1 rad, sensing robot 1 only. Along h, a_k = p_k . h;
    neither parabola (a_k - s)^2 + b_k^2 dominates, so the optimum is their crossing, s =
    (|p_0|^2 - |p_1|^2) / (2 (a_0 - a_1)) (|p|^2 = a^2 + b^2: no cross-track formula
    needed). v = k_pack (target - a_0) (k_pack = 0.7 1/s), target = a_0 - s, capped at
    +-pack_offset_max_m:
    robot 1 ahead at (0.5, 0.6) (target -0.392 m), or behind at (-0.5, -0.6) (+0.393 m)."""
    th = 1.1
    h = np.array([math.cos(th), math.sin(th)])
    p0 = np.array([0.1, -0.05])
    for p1 in (np.array([0.5, 0.6]), np.array([-0.5, -0.6])):
        pose = _far([(0.1, -0.05, th), (*p1, 0.0), *POSE[2:]], [2, 3, 4, 5])
        a0, a1 = float(p0 @ h), float(p1 @ h)
        bb0, bb1 = p0 @ p0 - a0**2, p1 @ p1 - a1**2  # b_k^2
        assert bb0 < (a1 - a0) ** 2 + bb1 and bb1 < (a1 - a0) ** 2 + bb0  # no one dominates
        s = (p0 @ p0 - p1 @ p1) / (2.0 * (a0 - a1))
        assert abs(a0 - s) > 0.39
        cfg = replace(ALL_OFF, leader_final_turn=True, leader_pack=True, k_pack=0.7,
                      pack_speed_mps=1.0, pack_offset_max_m=2.0)
        assert _packed(sc, cfg, pose) == pytest.approx([0.7 * -s, -2.2], rel=1e-9)
        cap = math.copysign(0.3, a0 - s)
        got = _packed(sc, replace(cfg, pack_offset_max_m=0.3), pose)
        assert got == pytest.approx([0.7 * (cap - a0), -2.2], rel=1e-9)


def test_packing_forward_stops_for_a_robot_ahead(sc):
    """The mirror of the reverse case: robot 0 0.3 m short of p* packs forward at +0.05 m/s;
    with leader_clearance robot 1 0.375 m ahead halves that."""
    pose = _far([(-0.3, 0.0, 0.0), (-0.3 + 0.375, 0.0, 0.0), *POSE[2:]], [2, 3, 4, 5])
    on = replace(ALL_OFF, leader_final_turn=True, leader_pack=True, leader_clearance=True)
    assert _packed(sc, replace(on, leader_clearance=False), pose)[0] == pytest.approx(0.05)
    assert _packed(sc, on, pose)[0] == pytest.approx(0.025)


def test_minimax_shift_computes_in_double():
    """float32 coordinates give the double-precision optimum of the same values: here the
    crossing of the two parabolas, s = (c_1 - c_0) / (2 (a_1 - a_0)), c = a^2 + b^2 (about
    0.25: neither dominates, (0.1 - 0.7)^2 = 0.36 exceeds both b_k^2)."""
    a, b = np.float32([0.1, 0.7]), np.float32([0.3, 0.0])
    a0, a1, b0, b1 = (float(x) for x in (*a, *b))
    want = ((a1 * a1 + b1 * b1) - (a0 * a0 + b0 * b0)) / (2.0 * (a1 - a0))
    for aa, bb in ((a, b), (a.astype(float), b), (a, b.astype(float))):
        assert minimax_shift(aa, bb) == pytest.approx(want, rel=1e-14, abs=0.0)


def test_minimax_shift_warns_nothing_on_equal_coordinates():
    """Two points at the same a (a division by zero between their parabolas, and 0/0 on the
    diagonal) raise no warning; the answer is the crossing of (0.5, 0.4) and (1.5, 0):
    (2.25 - 0.41) / 2 = 0.92."""
    import warnings

    with warnings.catch_warnings(), np.errstate(all="warn"):
        warnings.simplefilter("error")
        assert minimax_shift([0.5, 0.5, 1.5], [0.1, 0.4, 0.0]) == pytest.approx(0.92)


# ---- follower_align ----

def _ramp_by_hand(pose, i, v):
    """The clearance ramp of robot i moving with speed v along its heading (0 at 0.25 m,
    1 at 0.5 m) from the robots within R, ahead and within 0.25 m of the line of travel."""
    xy = np.array(pose)[:, :2]
    th = pose[i][2]
    travel = (-1.0 if v < 0.0 else 1.0) * np.array([math.cos(th), math.sin(th)])
    rel = np.delete(xy, i, axis=0) - xy[i]
    sensed = np.linalg.norm(rel, axis=1) < 2.0
    lateral = np.abs(rel[:, 1] * travel[0] - rel[:, 0] * travel[1])
    ahead = np.linalg.norm(rel[sensed & (rel @ travel > 0.0) & (lateral < 0.25)], axis=1)
    near = ahead.min() if ahead.size else math.inf
    return min(1.0, max(0.0, (near - 0.25) / 0.25))


def test_followers_align_to_the_robots_they_sense_slowed_in_their_path(sc):
    """Robot 4 out of everyone's range (an empty slot in each row), robot 5 0.375 m ahead of
    follower 1, which drives forward (v > 0) while the law turns it right (omega < 0): after
    settle_s each follower turns toward the circular mean of the robots within R, with the
    law's v times the ramp of the nearest robot in its direction of travel (1/2 for
    follower 1); robot 4, with nobody to follow, keeps the law."""
    pose = _far(_arrived(0.0), [4])
    p1, th1 = np.array(pose[1][:2]), pose[1][2]
    h = np.array([math.cos(th1), math.sin(th1)])
    pose[5][:2] = list(p1 + 0.375 * h + 0.05 * np.array([-h[1], h[0]]))
    pol = RobustNavigationFunction(sc, config=replace(ALL_OFF, follower_align=True))
    pol(_obs(sc, pose, t_s=0.0))
    obs = _obs(sc, pose, t_s=30.0)
    law = NavigationFunction(sc).law_output(obs)
    got = pol(obs).cmd
    assert law.cmd[1, 0] > 0.0 > law.cmd[1, 1]
    assert _ramp_by_hand(pose, 1, law.cmd[1, 0]) == pytest.approx(0.5, abs=0.02)
    xy, heads = np.array(pose)[:, :2], np.array(pose)[:, 2]
    for i in (1, 2, 3, 5):
        d = np.linalg.norm(xy - xy[i], axis=1)
        others = heads[(d > 0.0) & (d < 2.0)]
        assert 0 < len(others) < 5
        mean = math.atan2(np.sin(others).sum(), np.cos(others).sum())
        err = (mean - heads[i] + math.pi) % (2 * math.pi) - math.pi
        assert got[i, 1] == pytest.approx(2.0 * err, abs=1e-12)
        ramp = _ramp_by_hand(pose, i, law.cmd[i, 0])
        assert got[i, 0] == pytest.approx(law.cmd[i, 0] * ramp, rel=1e-12, abs=1e-300)
    np.testing.assert_array_equal(got[4], law.cmd[4])


# follower 1 midway between followers 2 and 3 (exact binary offsets), its only neighbours:
# grad phi_1 = 0 by symmetry; robots 4 and 5 far from everyone; robot 0 1 cm from p*
REST = [(0.01, 0.0, 0.0), (-3.0, 0.0, 1.0), (-3.75, 0.25, -0.5), (-2.25, -0.25, 0.3),
        (3.0, 3.0, 0.0), (3.0, -3.0, 0.0)]


def _align_err(mean_of, th):
    mean = math.atan2(sum(math.sin(x) for x in mean_of), sum(math.cos(x) for x in mean_of))
    return (mean - th + math.pi) % (2 * math.pi) - math.pi


def test_a_follower_at_rest_aligns_before_settle_s(sc):
    """The bit is set at t = 5 s. Follower 1 (grad phi_1 = 0, its v 0) aligns at once to the
    mean of its neighbours' headings; followers 2 and 3 (k_v |grad phi| = 0.82 m/s each)
    keep the law until settle_s = 30 s after the bit (t = 35 s), not 30 s after t = 0."""
    pol = RobustNavigationFunction(sc, config=replace(ALL_OFF, follower_align=True))
    pol(_obs(sc, REST, t_s=5.0))
    obs = _obs(sc, REST, t_s=6.0)
    law = NavigationFunction(sc).law_output(obs)
    assert law.grad[1].tolist() == [0.0, 0.0] and law.cmd[1].tolist() == [0.0, 0.0]
    got = pol(obs).cmd
    assert got[1, 0] == 0.0
    assert got[1, 1] == pytest.approx(2.0 * _align_err([-0.5, 0.3], 1.0), abs=1e-12)
    np.testing.assert_array_equal(got[2:], law.cmd[2:])
    obs = _obs(sc, REST, t_s=34.5)
    np.testing.assert_array_equal(pol(obs).cmd[2:4], NavigationFunction(sc)(obs).cmd[2:4])
    got = pol(_obs(sc, REST, t_s=35.0)).cmd
    assert got[2, 1] == pytest.approx(2.0 * _align_err([1.0, 0.3], -0.5), abs=1e-12)
    assert got[3, 1] == pytest.approx(2.0 * _align_err([1.0, -0.5], 0.3), abs=1e-12)


def test_align_speed_is_a_strict_bound(sc):
    """align_speed_mps set to follower 2's own k_v |grad phi_2|: not below it, so it keeps
    the law; one ulp above, it is at rest and aligns (before settle_s)."""
    obs = _obs(sc, REST, t_s=1.0)
    law = NavigationFunction(sc).law_output(obs)
    speed = float((sc.k_v() * np.linalg.norm(law.grad, axis=1))[2])
    for bound, aligns in ((speed, False), (math.nextafter(speed, math.inf), True)):
        pol = RobustNavigationFunction(sc, config=replace(ALL_OFF, follower_align=True,
                                                          align_speed_mps=bound))
        pol(_obs(sc, REST, t_s=0.0))
        got = pol(obs).cmd[2]
        if aligns:
            assert got[1] == pytest.approx(2.0 * _align_err([1.0, 0.3], -0.5), abs=1e-12)
        else:
            np.testing.assert_array_equal(got, law.cmd[2])


def test_a_follower_whose_neighbours_headings_cancel_keeps_the_law(sc):
    """Follower 1's two neighbours face pi and a = 1e-9 - sin(pi) (sin a = a, cos a = 1):
    the sums of their sines and cosines are exactly 1e-9 and 0, a resultant of 1e-9, not
    above the 1e-9 bound: no mean heading, so follower 1 keeps the law after settle_s."""
    a = 1e-9 - math.sin(math.pi)
    assert math.sin(a) + math.sin(math.pi) == 1e-9 and math.cos(a) + math.cos(math.pi) == 0.0
    pose = [(0.01, 0.0, 0.0), (-3.0, 0.0, 1.0), (-3.5, 0.25, a), (-2.5, -0.5, math.pi),
            (3.0, 3.0, 0.0), (3.0, -3.0, 0.0)]
    pol = RobustNavigationFunction(sc, config=replace(ALL_OFF, follower_align=True))
    pol(_obs(sc, pose, t_s=0.0))
    obs = _obs(sc, pose, t_s=30.0)
    got, law = pol(obs).cmd, NavigationFunction(sc)(obs).cmd
    assert law[1, 1] != pytest.approx(2.0 * (math.pi / 2 - 1.0))
    np.testing.assert_array_equal(got[1], law[1])
    assert got[2, 1] == pytest.approx(2.0 * _align_err([1.0, math.pi], a), abs=1e-12)
