"""The classic baselines against worked cases of their papers: commands computed by hand.

Each case is a fixed configuration of 2-3 robots given as a local view (what each
robot senses), and the expected (v, omega) is worked out here step by step with
the numbers written out, from the law as its paper states it, not from the code.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rendezvous.core.tension import tension_energy, tension_weight
from rendezvous.policies import POLICIES, Barrier, BarrierConfig, JiEgerstedt, JiEgerstedtConfig
from rendezvous.policies.base import LocalView, Observation, Team
from rendezvous.policies.baselines import offset_point_to_unicycle


def _team(informed, goal=(0.0, 0.0, 0.0)):
    n = len(informed)
    return Team(informed=np.array(informed, bool), goal=np.array(goal, float),
                body_radius_m=np.full(n, 0.1), v_max_mps=np.full(n, 0.22),
                omega_max_radps=np.full(n, 2.84), sensing_radius_m=2.0,
                collision_scope="neighbours")


def _obs(team, pose, sensed):
    """The observation of exact sensing: ``sensed[i]`` lists the robots i senses."""
    pose = np.array(pose, float)
    n, k = len(pose), max(1, len(pose) - 1)
    rel, mask = np.zeros((n, k, 2)), np.zeros((n, k), bool)
    for i, js in enumerate(sensed):
        for s, j in enumerate(js):
            rel[i, s], mask[i, s] = pose[j, :2] - pose[i, :2], True
    goal_rel = np.zeros((n, 3))
    goal_rel[team.informed, :2] = team.goal[:2] - pose[team.informed, :2]
    view = LocalView(heading=pose[:, 2], rel=rel, mask=mask,
                     in_set=mask & ~team.informed[:, None], goal_rel=goal_rel,
                     avoidance=np.ones(n, bool), informed=team.informed)
    return Observation(t_s=0.0, pose=pose, graph=None, avoidance_on=True, team=team, view=view)


# ----------------------------------------------------------------------------- Ji-Egerstedt


def test_tension_weight_by_hand():
    # Delta = 2 m: w(d) = (2 Delta - d) / (Delta - d)^2
    assert tension_weight(0.0, 2.0) == pytest.approx(1.0)            # 4 / 4
    assert tension_weight(0.5, 2.0) == pytest.approx(14.0 / 9.0)     # 3.5 / 2.25
    assert tension_weight(1.9, 2.0) == pytest.approx(210.0)          # 2.1 / 0.01
    assert tension_energy(0.5, 2.0) == pytest.approx(0.25 / 1.5)     # d^2 / (Delta - d)


@pytest.mark.parametrize("xi,xj", [((0.0, 0.0), (0.5, 0.0)), ((0.3, -0.2), (-0.9, 0.7)),
                                   ((1.0, 1.0), (2.7, 1.7)), ((0.0, 0.0), (0.01, -0.02))])
def test_the_weights_are_the_gradient_of_the_tension_energy(xi, xj):
    """Central differences of V(|x_i - x_j|) in x_i equal w(|l|) (x_i - x_j)."""
    xi, xj, delta, h = np.array(xi), np.array(xj), 2.0, 1e-6
    grad = np.zeros(2)
    for a in range(2):
        e = np.zeros(2)
        e[a] = h
        grad[a] = (tension_energy(np.linalg.norm(xi + e - xj), delta)
                   - tension_energy(np.linalg.norm(xi - e - xj), delta)) / (2 * h)
    expected = tension_weight(np.linalg.norm(xi - xj), delta) * (xi - xj)
    np.testing.assert_allclose(grad, expected, rtol=1e-7, atol=1e-9)


def test_ji_egerstedt_worked_three_robots():
    """Leader 0 at (-3, 4) facing +y, goal 0; followers 1 at (0, 0) facing +x and
    2 at (0.55, 0) facing +y, sensing each other (R = 2 m, l = 0.05 m, k_tension
    = 0.1 m/s, k_goal = 1 1/s capped at 0.15 m/s)."""
    team = _team([True, False, False])
    pol = JiEgerstedt(team)
    assert pol.config == JiEgerstedtConfig(offset_m=0.05, k_tension=0.1, k_goal=1.0,
                                           leader_speed_mps=0.15, stop_radius_m=0.02)
    cmd = pol(_obs(team, [(-3.0, 4.0, math.pi / 2), (0.0, 0.0, 0.0), (0.55, 0.0, math.pi / 2)],
                   [[], [2], [1]])).cmd
    # leader: p~ = (-3, 4.05), g = p* - p~ = (3, -4.05), |g| = sqrt(25.4025) = 5.040089;
    # k_goal |g| > 0.15, so u = 0.15 g / |g| = (0.089284, -0.120534); h = (0, 1), h_perp = (-1, 0)
    # v = h . u = -0.120534, omega = h_perp . u / l = -0.089284 / 0.05 = -1.785683
    assert cmd[0] == pytest.approx([-0.15 * 4.05 / math.sqrt(25.4025),
                                    -0.15 * 3.0 / math.sqrt(25.4025) / 0.05])
    assert cmd[0] == pytest.approx([-0.120534, -1.785683], abs=1e-6)
    # follower 1: p~ = (0.05, 0), p_2 - p~ = (0.5, 0), w = 3.5 / 1.5^2 = 14/9;
    # u = 0.1 * 14/9 * (0.5, 0) = (0.077778, 0): v = 0.077778, omega = 0
    assert cmd[1] == pytest.approx([0.7 / 9.0, 0.0], abs=1e-12)
    # follower 2: p~ = (0.55, 0.05), p_1 - p~ = (-0.55, -0.05), d = sqrt(0.305) = 0.552268,
    # w = 3.447732 / 1.447732^2 = 1.644967; u = 0.1 w (-0.55, -0.05) = (-0.090473, -0.008225)
    # h = (0, 1): v = -0.008225; h_perp = (-1, 0): omega = 0.090473 / 0.05 = 1.809464
    assert cmd[2] == pytest.approx([-0.008225, 1.809464], abs=1e-6)


def test_ji_egerstedt_caps_at_v_max_and_stops_at_the_goal():
    team = _team([True, False])
    pol = JiEgerstedt(team)
    # follower 1 at (0, 0) facing +x senses 0 at (1.9, 0): p_0 - p~ = (1.85, 0), w = 2.15 / 0.0225
    # = 95.56, k w d = 17.7 m/s > v_max: u = (0.22, 0)
    cmd = pol(_obs(team, [(1.9, 0.0, 0.0), (0.0, 0.0, 0.0)], [[1], [0]])).cmd
    assert cmd[1] == pytest.approx([0.22, 0.0])
    # leader at (1.9, 0) facing +x: p~ = (1.95, 0); with p* = (1.96, 0), |p* - p~| = 0.01 m
    # is inside the 0.02 m stop radius: no leader term, and a leader has no tension terms
    team = _team([True, False], goal=(1.96, 0.0, 0.0))
    cmd = JiEgerstedt(team)(_obs(team, [(1.9, 0.0, 0.0), (0.0, 0.0, 0.0)], [[1], [0]])).cmd
    assert cmd[0] == pytest.approx([0.0, 0.0])
    # p* = (2.0, 0): |g| = 0.05, k_goal |g| = 0.05 m/s < 0.15: u = (0.05, 0), v = 0.05
    team = _team([True, False], goal=(2.0, 0.0, 0.0))
    cmd = JiEgerstedt(team)(_obs(team, [(1.9, 0.0, 0.0), (0.0, 0.0, 0.0)], [[1], [0]])).cmd
    assert cmd[0] == pytest.approx([0.05, 0.0])


def test_ji_egerstedt_is_registered():
    assert POLICIES["ji_egerstedt"] is JiEgerstedt


# ----------------------------------------------------------------------------- barrier


def test_barrier_worked_two_robots_the_collision_certificate_binds():
    """The structure of the Robotarium's consensus-with-barriers example: consensus
    u_i = k (p_j - p~_i), capped at v_max, then the barrier-certificate QP, for two
    followers 0.41 m apart, driving at each other (R = 2 m, l = 0.05 m,
    k_consensus = 4 1/s, D_s = 0.32 m, gamma = 5 1/s)."""
    team = _team([False, False])
    cmd = Barrier(team)(_obs(team, [(0.0, 0.0, 0.0), (0.45, 0.1, math.pi)], [[1], [0]])).cmd
    # robot 0: p~ = (0.05, 0), p_1 - p~ = (0.4, 0.1); one neighbour, so the weighted mean is
    # (0.4, 0.1) and u0 = 4 (0.4, 0.1) = (1.6, 0.4), |u0| = 1.649242 > 0.22:
    # u0 = 0.22 / 1.649242 (1.6, 0.4) = (0.213431, 0.053358)
    # collision: h_s = |p~ - p_1|^2 - D_s^2 = 0.17 - 0.1024 = 0.0676;
    # -2 (p~ - p_1) . u <= gamma/2 h_s  ->  (0.8, 0.2) . u <= 0.169; at u0: 0.181417 > 0.169
    # connectivity: (R - l - margin)^2 - 0.17 = 3.07 -> (-0.8, -0.2) . u <= 7.675, slack
    # projection on the active line: lambda = (0.181417 - 0.169) / (0.64 + 0.04) = 0.018260,
    # u = u0 - lambda (0.8, 0.2) = (0.198824, 0.049706), |u| < 0.22
    # heading 0: v = u_x = 0.198824, omega = u_y / l = 0.994118
    assert cmd[0] == pytest.approx([0.198824, 0.994118], abs=1e-6)
    # robot 1 is its mirror image through the midpoint: u = -(0.198824, 0.049706), facing -x:
    # v = h . u = 0.198824, omega = (-sin pi, cos pi) . u / l = 0.049706 / 0.05 = 0.994118
    assert cmd[1] == pytest.approx([0.198824, 0.994118], abs=1e-6)


def test_barrier_is_the_nominal_consensus_when_no_certificate_binds():
    """Two followers 1.05 m apart: no constraint is active, u = u0 (capped)."""
    team = _team([False, False])
    cmd = Barrier(team)(_obs(team, [(0.0, 0.0, math.pi / 2), (1.0, 0.0, 0.0)], [[1], [0]])).cmd
    # robot 0: h = (0, 1), p~ = (0, 0.05), p_1 - p~ = (1, -0.05); u0 = 4 (1, -0.05) capped at
    # 0.22: u = 0.22 (1, -0.05) / sqrt(1.0025) = (0.219726, -0.010986)
    # collision: (p~ - p_1) = (-1, 0.05), |.|^2 = 1.0025: (2, -0.1) . u = 0.440551 <= 2.5 *
    # (1.0025 - 0.1024) = 2.250; connectivity: (-2, 0.1) . u <= 2.5 * (3.24 - 1.0025): slack
    # v = h . u = -0.010986, omega = (-1, 0) . u / 0.05 = -4.394510
    assert cmd[0] == pytest.approx([-0.010986, -4.394510], abs=1e-6)


def test_offset_point_map_by_hand():
    # theta = pi/2: h = (0, 1); u = (0.1, 0.2): v = 0.2, omega = -0.1 / 0.05 = -2
    out = offset_point_to_unicycle(np.array([[0.1, 0.2]]), np.array([[0.0, 1.0]]), 0.05)
    assert out[0] == pytest.approx([0.2, -2.0])


# ------------------------------------------------------------------------ barrier vs Robotarium
#
# The Robotarium's published code, robotarium/robotarium_python_simulator (file versions read:
# rps/utilities/barrier_certificates.py at 0fae8e30, rps/utilities/transformations.py at c4e8f9f3,
# rps/examples/consensus/consensus.py at 3f0c1128):
#   consensus.py: dxi_i = sum_{j in cycle-graph neighbours} (x~_j - x~_i) (gain 1, offset points),
#     si_barrier_cert = create_single_integrator_barrier_certificate_with_boundary() (defaults:
#     the script's `safety_radius = 0.15` is never passed), create_si_to_uni_mapping(
#     projection_distance=0.03).
#   create_single_integrator_barrier_certificate[_with_boundary](barrier_gain=100,
#     safety_radius=0.17, magnitude_limit=0.2): dxi is first scaled to |dxi_i| <= 0.2, then ONE QP
#     over all 2N inputs, min sum_i |u_i - dxi_i|^2 (H = 2 I, f = -2 dxi) subject to, per pair
#     i < j, with e = x~_i - x~_j and h = |e|^2 - 0.17^2,
#         -2 e . u_i + 2 e . u_j <= 100 h^3
#     (the boundary version adds u_i,y <= 0.4 * 100 (1.0 - 0.085 - y~_i)^3 and the like for the
#     arena [-1.6, 1.6] x [-1, 1], slack in the cases below); cvxopt with reltol = feastol = 1e-2.
#   create_si_to_uni_mapping: x~ = p + 0.03 (cos theta, sin theta), v = cos theta u_x +
#     sin theta u_y, omega = (-sin theta u_x + cos theta u_y) / 0.03, clipped to [-pi, pi].


def _robotarium_team(informed, goal=(0.0, 0.0, 0.0)):
    """GRITSbot-like: diameter 0.12 m (the Robotarium's minimum safety radius), |u| <= 0.2 m/s."""
    n = len(informed)
    return Team(informed=np.array(informed, bool), goal=np.array(goal, float),
                body_radius_m=np.full(n, 0.06), v_max_mps=np.full(n, 0.2),
                omega_max_radps=np.full(n, math.pi), sensing_radius_m=2.0,
                collision_scope="neighbours")


# The head-on pair of the binding cases: robot 0 at (0, 0) facing +x, robot 1 at (0.36, 0) facing
# -x. Offset points (l = 0.03): x~_0 = (0.03, 0), x~_1 = (0.33, 0).
# Robotarium: e = x~_0 - x~_1 = (-0.30, 0), h_R = 0.09 - 0.0289 = 0.0611,
# h_R^3 = 2.2809913e-4, bound 100 h_R^3 = 0.022809913; constraint 0.6 u_0x - 0.6 u_1x <= 0.022810.
# Ours measures from the own offset point to the neighbour's CENTRE (headings are not sensed):
# |x~_0 - p_1| = 0.33, so D_s = 0.17 + l = 0.20 keeps the same offset-point clearance on this line,
# h = 0.1089 - 0.04 = 0.0689; the class-K functions differ (100 h^3 vs gamma h), so gamma is the
# one that gives the same bound on this configuration: per robot, the Robotarium's symmetric half
# u_0x <= 0.022809913 / (2 * 0.6) = 0.019008261 and ours u_0x <= (gamma / 2) 0.0689 / 0.66, so
# gamma = 4 * 0.33 * 0.019008261 / 0.0689 = 0.364164070.
_HEAD_ON = [(0.0, 0.0, 0.0), (0.36, 0.0, math.pi)]
_HEAD_ON_CONFIG = BarrierConfig(offset_m=0.03, safety_distance_m=0.20, gamma=0.364164070)


def test_barrier_agrees_with_the_robotarium_consensus_certificate_on_a_symmetric_pair():
    """Robotarium's consensus example (nominal x~_j - x~_i, capped at 0.2 m/s, then the
    centralized QP with 100 h^3, safety radius 0.17 m, projection distance 0.03 m) worked by
    hand for a head-on pair, against ``Barrier`` with offset_m = 0.03, v_max = 0.2 m/s.

    They must agree here and only because: (i) both nominal inputs point along the line of
    centres and exceed 0.2 m/s, so both are (0.2, 0) after the cap (the Robotarium's is gain 1,
    the sum over neighbours of x~_j - x~_i = (0.30, 0); ours k_consensus = 4 times the mean of
    p_j - x~_i = (1.32, 0)); (ii) the pair is symmetric, e . u0_0 = -e . u0_1, so the
    centralized QP moves each robot by half the correction, which is what each robot's own
    half-constraint does; (iii) the configuration is collinear, so our normal x~_i - p_j is
    parallel to the Robotarium's x~_i - x~_j; (iv) gamma and D_s are chosen (see _HEAD_ON) so
    the bounds coincide: ours is linear gamma h, the Robotarium's cubic 100 h^3, they agree at
    one h only.
    """
    team = _robotarium_team([False, False])
    cmd = Barrier(team, config=_HEAD_ON_CONFIG)(_obs(team, _HEAD_ON, [[1], [0]])).cmd
    # Robotarium: dxi_0 = x~_1 - x~_0 = (0.30, 0) -> capped (0.2, 0); dxi_1 = (-0.2, 0).
    # At dxi: 0.6 * 0.2 - 0.6 * (-0.2) = 0.24 > 0.022810, violation 0.217190; the constraint row
    # is (0.6, 0, -0.6, 0), |row|^2 = 0.72, lambda = 0.217190 / 0.72 = 0.301653:
    # u_0 = (0.2 - 0.6 * 0.301653, 0) = (0.019008, 0), u_1 = (-0.019008, 0).
    # Unicycle (theta_0 = 0, theta_1 = pi): v_0 = 0.019008, v_1 = -(-0.019008) = 0.019008,
    # omega = 0 for both (|omega| <= pi, no clip).
    assert cmd[0] == pytest.approx([0.019008, 0.0], abs=1e-6)
    assert cmd[1] == pytest.approx([0.019008, 0.0], abs=1e-6)


def test_barrier_agrees_with_the_robotarium_certificate_when_no_constraint_binds():
    """The Robotarium's default constants (100 h^3, 0.17 m, cap 0.2 m/s, projection 0.03 m) on a
    pair 0.55 m apart, off the line of headings: no constraint binds, so the Robotarium returns
    the capped consensus input mapped to the unicycle, and so must ``Barrier`` (here with its
    default gamma = 5 1/s, D_s = 0.20 m: also slack). Two informed robots with k_goal = 2 and
    p* the midpoint of the offset points make our nominal 2 (p* - x~_i) = x~_j - x~_i exactly
    the Robotarium's consensus input, in any configuration (our followers' nominal aims at the
    neighbour's centre, not its offset point)."""
    # robot 0 at (0, 0) facing +x: x~_0 = (0.03, 0); robot 1 at (0.6, 0.1) facing -x:
    # x~_1 = (0.57, 0.1); p* = (0.3, 0.05).
    team = _robotarium_team([True, True], goal=(0.3, 0.05, 0.0))
    cfg = BarrierConfig(offset_m=0.03, k_goal=2.0, safety_distance_m=0.20)
    cmd = Barrier(team, config=cfg)(_obs(team, [(0.0, 0.0, 0.0), (0.6, 0.1, math.pi)],
                                         [[1], [0]])).cmd
    # Robotarium: dxi_0 = x~_1 - x~_0 = (0.54, 0.1), |.| = 0.549181 > 0.2:
    # dxi_0 = 0.2 / 0.549181 (0.54, 0.1) = (0.196656, 0.036418), dxi_1 = -dxi_0.
    # e = (-0.54, -0.1), |e|^2 = 0.2916 + 0.01 = 0.3016, h = 0.2727, 100 h^3 = 2.027941;
    # row . dxi = 2 * 2 * (0.54 * 0.196656 + 0.1 * 0.036418) = 0.439345 <= 2.027941: slack;
    # the arena rows, e.g. u_1x <= 40 (1.6 - 0.085 - 0.57)^3 = 33.7, are slack too; u = dxi.
    # (Ours: |x~_0 - p_1|^2 = 0.3349, 2.5 (0.3349 - 0.04) = 0.73725 >= 0.231472: slack.)
    # Unicycle: v_0 = 0.196656, omega_0 = 0.036418 / 0.03 = 1.213928 (< pi, no clip);
    # theta_1 = pi, u_1 = (-0.196656, -0.036418): v_1 = 0.196656, omega_1 = 0.036418 / 0.03.
    assert cmd[0] == pytest.approx([0.196656, 1.213928], abs=1e-6)
    assert cmd[1] == pytest.approx([0.196656, 1.213928], abs=1e-6)


def test_barrier_differs_from_the_robotarium_certificate_when_one_robot_is_still():
    """Where the formulations part: the centralized QP makes a still robot yield, the
    decentralized split does not. Same head-on pair, gains and bounds as the symmetric case
    (where they agree), but robot 1 sits at p* (informed, inside stop_radius: nominal 0) while
    robot 0 heads for it (k_goal = 1, capped at 0.2 m/s). The Robotarium's certificate applied
    to the nominal ((0.2, 0), (0, 0)) lets the pair close at the full bound 100 h^3 = 0.022810
    (robot 1 backs away by half the correction); ``Barrier`` lets robot 0 use only its half
    (gamma / 2) h and robot 1 does not move, so the pair closes at half that rate."""
    team = _robotarium_team([True, True], goal=(0.33, 0.0, 0.0))  # p* = x~_1
    cfg = BarrierConfig(offset_m=0.03, k_goal=1.0, safety_distance_m=0.20, gamma=0.364164070)
    cmd = Barrier(team, config=cfg)(_obs(team, _HEAD_ON, [[1], [0]])).cmd
    # Robotarium, worked by hand: dxi = ((0.2, 0), (0, 0)); row (0.6, 0, -0.6, 0) . dxi = 0.12 >
    # 0.022810, violation 0.097190, lambda = 0.097190 / 0.72 = 0.134986:
    # u_0 = (0.2 - 0.6 * 0.134986, 0) = (0.119008, 0), u_1 = (0 + 0.6 * 0.134986, 0) =
    # (0.080992, 0): v_0 = 0.119008, v_1 = cos(pi) 0.080992 = -0.080992 (it reverses).
    robotarium = np.array([[0.119008, 0.0], [-0.080992, 0.0]])
    # Ours, by the decentralized law: robot 0 u_0x <= 0.019008 (its half, see _HEAD_ON), so
    # u_0 = (0.019008, 0); robot 1: nominal 0, its rows 0.66 * 0 <= bounds > 0 are slack: u_1 = 0.
    assert cmd[0] == pytest.approx([0.019008, 0.0], abs=1e-6)
    assert cmd[1] == pytest.approx([0.0, 0.0], abs=1e-12)
    assert np.abs(cmd - robotarium).max() > 0.08
