"""The classic baselines against worked cases of their papers: commands computed by hand.

Each case is a fixed configuration of 2-3 robots given as a local view (what each
robot senses), and the expected (v, omega) is worked out here step by step with
the numbers written out, from the law as its paper states it, not from the code.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.optimize import minimize

from rendezvous.core.tension import tension_energy, tension_weight
from rendezvous.errors import ScenarioError
from rendezvous.policies import POLICIES, Barrier, BarrierConfig, JiEgerstedt, JiEgerstedtConfig
from rendezvous.policies.base import LocalView, Observation, Team
from rendezvous.policies.baselines import UniformRandom, _qp_plane, offset_point_to_unicycle


def _team(informed, goal=(0.0, 0.0, 0.0), radius=2.0, body=0.1):
    n = len(informed)
    return Team(informed=np.array(informed, bool), goal=np.array(goal, float),
                body_radius_m=np.full(n, body), v_max_mps=np.full(n, 0.22),
                omega_max_radps=np.full(n, 2.84), sensing_radius_m=radius,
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


# ------------------------------------------------------------------------ barrier: more cases


def test_barrier_tension_weighted_mean_uncapped_by_hand():
    """R = 4 m (so w(d) = (8 - d) / (4 - d)^2 < 1 for short edges) and k_consensus = 0.1 1/s,
    small enough that no nominal input reaches v_max = 0.22 m/s: the weighted mean, its
    normalisation by the sum of the weights of the SENSED robots only (an empty slot weighs
    nothing) and the absence of any scaling below v_max are all visible in the commands."""
    team = _team([False, False, False], radius=4.0)
    cfg = BarrierConfig(k_consensus=0.1)
    # robot 0 at (0, 0) facing +x: p~_0 = (0.05, 0); robot 1 at p~_0 + (0.6, 0.8) = (0.65, 0.8)
    # facing +y, robot 2 at p~_0 + (-1.2, 0.5) = (-1.15, 0.5); 0 senses 1 and 2, 1 senses 0 (its
    # second slot is empty), 2 senses nobody.
    pose = [(0.0, 0.0, 0.0), (0.65, 0.8, math.pi / 2), (-1.15, 0.5, 0.0)]
    cmd = Barrier(team, config=cfg)(_obs(team, pose, [[1, 2], [0], []])).cmd
    # robot 0: d_1 = 1, w_1 = 7 / 9 = 0.777778; d_2 = sqrt(1.44 + 0.25) = 1.3,
    # w_2 = 6.7 / 2.7^2 = 0.919067; sum 1.696845; mean = (0.777778 (0.6, 0.8) + 0.919067
    # (-1.2, 0.5)) / 1.696845 = (-0.374939, 0.637510); u0 = 0.1 mean = (-0.037494, 0.063751),
    # |u0| = 0.073959 < 0.22 (kept as is). Barriers: neighbour 1, -2 (p~ - p_1) . u = 0.057009
    # <= 2.5 (1 - 0.1024) = 2.244; neighbour 2, 0.153736 <= 2.5 (1.69 - 0.1024) = 3.969;
    # connectivity bounds 2.5 (3.8^2 - d^2) >= 31.8: all slack, u = u0.
    # heading 0: v = -0.037494, omega = 0.063751 / 0.05 = 1.275020
    assert cmd[0] == pytest.approx([-0.037494, 1.275020], abs=1e-6)
    # robot 1: p~_1 = (0.65, 0.85), p_0 - p~_1 = (-0.65, -0.85), d = 1.070047, w = 0.807252 (< 1),
    # one sensed robot: the weighted mean is (-0.65, -0.85) whatever w; u0 = (-0.065, -0.085),
    # |u0| = 0.107005 < 0.22; barriers 0.229 <= 2.5 (1.145 - 0.1024) = 2.6065: slack.
    # heading pi/2: v = u_y = -0.085, omega = (-1, 0) . u / 0.05 = 1.3
    assert cmd[1] == pytest.approx([-0.085, 1.3], abs=1e-9)
    # robot 2 senses nobody: no nominal input, no constraint
    assert cmd[2] == pytest.approx([0.0, 0.0], abs=1e-12)


def test_barrier_connectivity_certificate_binds_by_hand():
    """Informed robot 0 heads for p* = (3, 0) at v_max while the follower it senses is
    1.7923 m behind, close to R - l - margin = 2 - 0.05 - 0.15 = 1.8 m: the connectivity
    constraint 2 (p~_i - p_j) . u <= (gamma / 2) ((R - l - margin)^2 - |p~_i - p_j|^2) binds."""
    team = _team([True, False], goal=(3.0, 0.0, 0.0))
    cmd = Barrier(team)(_obs(team, [(0.0, 0.0, 0.0), (-1.6, -0.7, 0.0)], [[1], []])).cmd
    # robot 0: p~ = (0.05, 0), p* - p~ = (2.95, 0), k_goal |.| > 0.22: u0 = (0.22, 0).
    # p~ - p_1 = (1.65, 0.7), d^2 = 2.7225 + 0.49 = 3.2125; h_c = 1.8^2 - 3.2125 = 0.0275,
    # bound 2.5 * 0.0275 = 0.06875; row 2 (1.65, 0.7) = (3.3, 1.4), at u0: 0.726 > 0.06875.
    # lambda = (0.726 - 0.06875) / (3.3^2 + 1.4^2 = 12.85) = 0.0511479,
    # u = (0.22 - 3.3 lambda, -1.4 lambda) = (0.051212, -0.071607), |u| = 0.088 < 0.22;
    # collision row (-3.3, -1.4) . u = -0.06875 <= 2.5 (3.2125 - 0.1024) = 7.775: slack.
    # heading 0: v = 0.051212, omega = -0.071607 / 0.05 = -1.432140
    assert cmd[0] == pytest.approx([0.051212, -1.432140], abs=1e-6)
    # robot 1 senses nobody and is a follower: it stays
    assert cmd[1] == pytest.approx([0.0, 0.0], abs=1e-12)


def test_barrier_caps_the_certified_input_at_v_max():
    """An informed robot at p* (nominal 0) with a neighbour inside D_s: the collision
    certificate alone demands a retreat faster than v_max, and the certified input is then
    scaled down to |u| = v_max (the direction kept)."""
    team = _team([True, False], goal=(0.05, 0.0, 0.0))  # p* = p~_0
    cmd = Barrier(team)(_obs(team, [(0.0, 0.0, 0.0), (0.17, 0.16, 0.0)], [[1], []])).cmd
    # robot 0: p~ = (0.05, 0) = p*: u0 = 0. p~ - p_1 = (-0.12, -0.16), d^2 = 0.04,
    # h_s = 0.04 - 0.32^2 = -0.0624, bound 2.5 h_s = -0.156; row -2 (p~ - p_1) = (0.24, 0.32),
    # |row|^2 = 0.16: lambda = (0 + 0.156) / 0.16 = 0.975, u = -0.975 (0.24, 0.32) =
    # (-0.234, -0.312), |u| = 0.39 > 0.22 -> u = 0.22 / 0.39 u = (-0.132, -0.176)
    # (connectivity: (-0.24, -0.32) . (-0.234, -0.312) = 0.156 <= 2.5 (3.24 - 0.04) = 8, slack).
    # heading 0: v = -0.132, omega = -0.176 / 0.05 = -3.52
    assert cmd[0] == pytest.approx([-0.132, -3.52], abs=1e-9)


# The boundaries of the configuration checks, on values exact in binary: body radius 0.125 m,
# offset 0.25 m, so 2 r + l = 0.5 m; R = 2 m, margin 0.75 m, so R - l - margin = 1.0 m.
_CHECK_TEAM = _team([False, False], radius=2.0, body=0.125)


@pytest.mark.parametrize("field", ["offset_m", "k_goal", "k_consensus", "safety_distance_m",
                                   "connectivity_margin_m", "gamma", "stop_radius_m"])
@pytest.mark.parametrize("value", [0.0, -1e-9, math.inf, -math.inf, math.nan])
def test_barrier_config_rejects_non_positive_or_non_finite(field, value):
    """Every parameter must be a finite number > 0: 0, just below, +-inf and nan are refused,
    with the field named."""
    cfg = dataclasses.replace(BarrierConfig(), **{field: value})
    with pytest.raises(ScenarioError, match=rf"^config\.{field}:"):
        Barrier(_team([False, False]), config=cfg)


@pytest.mark.parametrize("field", ["offset_m", "k_goal", "k_consensus", "safety_distance_m",
                                   "connectivity_margin_m", "gamma", "stop_radius_m"])
@pytest.mark.parametrize(("value", "what"), [(10**400, "must be finite"),
                                             ("1", "must be a number"),
                                             (None, "must be a number")])
def test_barrier_config_refuses_a_huge_int_or_a_non_number_by_its_field(field, value, what):
    """An integer too large for a float, a string or None: a ScenarioError naming the
    field, not OverflowError or TypeError from math.isfinite."""
    cfg = dataclasses.replace(BarrierConfig(), **{field: value})
    with pytest.raises(ScenarioError, match=rf"^config\.{field}: {what}"):
        Barrier(_team([False, False]), config=cfg)


@pytest.mark.parametrize("field", ["offset_m", "k_goal", "k_consensus", "gamma",
                                   "stop_radius_m", "connectivity_margin_m"])
def test_barrier_config_accepts_tiny_positive_values(field):
    """The bound is > 0, not >= some margin: the smallest positive double passes."""
    cfg = dataclasses.replace(BarrierConfig(), **{field: 5e-324})
    assert Barrier(_team([False, False]), config=cfg).config == cfg


def test_barrier_config_safety_distance_boundary():
    """D_s must exceed 2 max(r) + l = 2 * 0.125 + 0.25 = 0.5 m: 0.5 is refused, the next
    double above passes (and a D_s between 2 r - l = 0 and 2 r + l is refused too)."""
    with pytest.raises(ScenarioError, match=r"^config\.safety_distance_m:"):
        Barrier(_CHECK_TEAM, config=BarrierConfig(offset_m=0.25, safety_distance_m=0.5))
    with pytest.raises(ScenarioError, match=r"^config\.safety_distance_m:"):
        Barrier(_CHECK_TEAM, config=BarrierConfig(offset_m=0.25, safety_distance_m=0.3))
    ok = BarrierConfig(offset_m=0.25, safety_distance_m=math.nextafter(0.5, 1.0))
    assert Barrier(_CHECK_TEAM, config=ok).config == ok


def test_barrier_config_connectivity_reach_boundary():
    """R - l - margin = 2 - 0.25 - 0.75 = 1.0 m must exceed D_s: D_s = 1.0 is refused, the
    next double below passes, and a margin one ulp larger is refused again."""
    with pytest.raises(ScenarioError, match=r"^config\.connectivity_margin_m:"):
        Barrier(_CHECK_TEAM, config=BarrierConfig(offset_m=0.25, connectivity_margin_m=0.75,
                                                  safety_distance_m=1.0))
    below = math.nextafter(1.0, 0.0)
    ok = BarrierConfig(offset_m=0.25, connectivity_margin_m=0.75, safety_distance_m=below)
    assert Barrier(_CHECK_TEAM, config=ok).config == ok
    with pytest.raises(ScenarioError, match=r"^config\.connectivity_margin_m:"):
        Barrier(_CHECK_TEAM, config=BarrierConfig(
            offset_m=0.25, connectivity_margin_m=math.nextafter(0.75, 1.0),
            safety_distance_m=below))


# ------------------------------------------------------------------------------ the plane QP


def _slsqp(u0, a, b):
    """min |u - u0|^2 s.t. a u <= b by scipy's SLSQP (an independent solver)."""
    keep = np.einsum("cj,cj->c", a, a) > 0.0
    a, b = a[keep], b[keep]
    cons = [{"type": "ineq", "fun": lambda u: b - a @ u, "jac": lambda u: -a}] if len(b) else []
    res = minimize(lambda u: np.sum((u - u0) ** 2), u0, jac=lambda u: 2.0 * (u - u0),
                   constraints=cons, method="SLSQP", options={"ftol": 1e-12, "maxiter": 200})
    assert res.success, res.message
    return res.x


def _random_feasible_problems(rng, n=60, c=4):
    """Feasible by construction (a point p meets every constraint), with degenerate rows:
    a constraint repeated scaled (parallel, same line), active zero normals with b >= 0,
    rows with nothing active; inactive slots hold garbage that would bind if it counted."""
    p = rng.normal(size=(n, 2)) * 1.5
    direction = rng.normal(size=(n, c, 2))
    a = direction / np.linalg.norm(direction, axis=-1, keepdims=True) \
        * rng.uniform(0.5, 2.0, size=(n, c, 1))
    b = np.einsum("ncj,nj->nc", a, p) + rng.uniform(0.0, 1.0, size=(n, c))
    active = rng.random((n, c)) < 0.75
    u0 = p + rng.normal(size=(n, 2)) * 2.5
    for r in range(n):
        if r % 5 == 0:      # constraint 1 = 2.5 x constraint 0: parallel normals, one line
            a[r, 1], b[r, 1], active[r, :2] = 2.5 * a[r, 0], 2.5 * b[r, 0], True
        elif r % 5 == 1:    # an active zero normal, trivially met (0 <= b)
            a[r, 2], b[r, 2], active[r, 2] = 0.0, 0.3, True
        elif r % 5 == 2:    # nothing active
            active[r] = False
    garbage = ~active
    a[garbage] = rng.normal(size=(garbage.sum(), 2)) * 3.0
    b[garbage] = rng.uniform(-5.0, -1.0, size=garbage.sum())
    return u0, a, b, active


def test_qp_plane_matches_slsqp_on_random_feasible_problems():
    """Against scipy's SLSQP, problem by problem (60 rows solved in one batch): the same
    minimiser, feasible, and no worse; also after scaling the problem (u0, b) by 1e6 (the
    solution scales with it; the feasibility test must be relative to the bounds) and the
    constraint rows (a, b) by 1e-3 (the same half-planes: the solution must not change)."""
    rng = np.random.default_rng(20240607)
    u0, a, b, active = _random_feasible_problems(rng)
    ref = np.array([_slsqp(u0[r], a[r][active[r]], b[r][active[r]]) for r in range(len(u0))])
    assert np.any(np.linalg.norm(ref - u0, axis=1) > 0.5)  # many constraints bind
    u = _qp_plane(u0, a, b, active)
    for r in range(len(u0)):
        assert np.all(a[r][active[r]] @ u[r] <= b[r][active[r]] + 1e-9), r
        assert np.sum((u[r] - u0[r]) ** 2) <= np.sum((ref[r] - u0[r]) ** 2) + 1e-9, r
    np.testing.assert_allclose(u, ref, atol=1e-6)
    big = 1e6
    np.testing.assert_allclose(_qp_plane(big * u0, a, big * b, active) / big, ref, atol=1e-6)
    small = 1e-3
    np.testing.assert_allclose(_qp_plane(u0, small * a, small * b, active), ref, atol=1e-5)


def test_qp_plane_vertex_of_a_unit_and_a_tiny_normal():
    """x <= 0 (normal (1, 0)) and 1e-7 y <= 0 (the half-plane y <= 0 with a tiny normal), from
    u0 = (1, 1): the optimum is the corner (0, 0), in either order of the two constraints
    (the parallelism test of a pair must be scale-free: |det| against |a_1| |a_2|)."""
    u0 = np.array([[1.0, 1.0], [1.0, 1.0]])
    a = np.array([[[1.0, 0.0], [0.0, 1e-7]], [[0.0, 1e-7], [1.0, 0.0]]])
    b = np.zeros((2, 2))
    u = _qp_plane(u0, a, b, np.ones((2, 2), bool))
    # projections: onto x = 0, (0, 1), violates 1e-7 y <= 0 by 1e-7; onto y = 0, (1, 0),
    # violates x <= 0 by 1; the corner (0, 0) meets both: it is the answer
    np.testing.assert_allclose(u, [[0.0, 0.0], [0.0, 0.0]], atol=1e-12)


def test_qp_plane_infeasible_rows_fall_back_to_the_least_violating_candidate():
    """Worked by hand, five rows in one batch (3 constraint slots each), so that infeasible
    rows sit beside feasible ones: the fallback is per row."""
    nan = math.nan
    u0 = np.array([[3.0, 2.0], [3.0, 4.0], [3.0, 0.5], [3.0, 0.0], [0.3, -0.4]])
    a = np.array([
        [[1.0, 0.0], [0.0, 1.0], [-2.0, 5.0]],    # x <= 1, y <= 1; slot 2 inactive
        [[0.0, 0.0], [3.0, 4.0], [1.0, 1.0]],     # 0 <= 0.25 (zero normal), 3x + 4y <= 5
        [[1.0, 0.0], [-2.0, 0.0], [0.0, 10.0]],   # x <= -1, -2x <= -4 (x >= 2), 10 y <= 0
        [[0.0, 0.0], [1.0, 0.0], [4.0, -1.0]],    # 0 <= -0.5 (impossible), x <= 1; slot 2 off
        [[1.0, 2.0], [-3.0, 1.0], [nan, 1.0]],    # nothing active (garbage, even nan)
    ])
    b = np.array([[1.0, 1.0, -7.0], [0.25, 5.0, -1.0], [-1.0, -4.0, 0.0], [-0.5, 1.0, -3.0],
                  [-9.0, -9.0, nan]])
    active = np.array([[True, True, False], [True, True, False], [True, True, True],
                       [True, True, False], [False, False, False]])
    u = _qp_plane(u0, a, b, active)
    assert u.shape == (5, 2)
    # row 0, feasible: the corner (1, 1) (the inactive -2x + 5y <= -7 would cut it off)
    # row 1, feasible: projection onto 3x + 4y = 5: (3, 4) - (25 - 5) / 25 (3, 4) = (0.6, 0.8)
    # row 2, x <= -1 and x >= 2 conflict. Candidates and worst violations (x + 1, 4 - 2x, 10 y):
    #   u0 (3, 0.5): max(4, -2, 5) = 5;  x = -1: (-1, 0.5): 6;  x = 2: (2, 0.5): 5;
    #   y = 0: (3, 0): 4;  corner (-1, 0): 6;  corner (2, 0): max(3, 0, 0) = 3  <- least;
    #   the two parallel lines have no corner.
    # row 3, no point meets 0 <= -0.5 (violated by 0.5 everywhere): u0 has worst max(0.5, 2)
    #   = 2, the projection (1, 0) onto x = 1 has 0.5 <- least; a zero normal has no projection.
    # row 4: nothing active, u = u0.
    expected = [[1.0, 1.0], [0.6, 0.8], [2.0, 0.0], [1.0, 0.0], [0.3, -0.4]]
    np.testing.assert_allclose(u, expected, atol=1e-12)


def test_qp_plane_tolerance_is_per_row_and_ignores_inactive_bounds():
    """The QP is solved exactly: a nominal input that violates x <= 0 by only 1.5e-9 is still
    projected onto x = 0, even beside an inactive slot whose bound is garbage and beside
    another row whose bounds are large (a row's feasibility test must scale with that row's
    own active bounds only, not with garbage or with the other rows)."""
    u0 = np.array([[1.5e-9, 0.3], [0.1, 0.2]])
    a = np.array([[[1.0, 0.0], [3.0, -2.0]], [[0.0, 2.0], [0.0, 0.0]]])
    b = np.array([[0.0, 5.0], [4.0e4, 0.0]])
    active = np.array([[True, False], [True, False]])
    u = _qp_plane(u0, a, b, active)
    # row 0: lambda = 1.5e-9 / 1, u = (0, 0.3); row 1: 2 * 0.2 <= 4e4, u = u0
    np.testing.assert_allclose(u, [[0.0, 0.3], [0.1, 0.2]], rtol=0.0, atol=1e-13)


# --------------------------------------------------------------------------- uniform random


def test_uniform_random_is_uniform_in_each_robots_box_and_seeded():
    """(v, omega) uniform in [-v_max, v_max] x [-omega_max, omega_max] per robot (limits
    differing robot by robot, and v_max != omega_max), drawn from the given Generator: the
    same seed gives the same commands, the entries are independent draws that fill the box
    (not one number scaled), and the sample mean is about 0."""
    n = 2000
    team = Team(informed=np.zeros(n, bool), goal=np.zeros(3),
                body_radius_m=np.full(n, 0.1), v_max_mps=np.linspace(0.1, 0.3, n),
                omega_max_radps=np.linspace(3.0, 1.5, n), sensing_radius_m=2.0,
                collision_scope="neighbours")
    obs = Observation(t_s=0.0, pose=np.zeros((n, 3)), graph=None, avoidance_on=True, team=team)
    cmd = UniformRandom(team, rng=np.random.default_rng(7))(obs).cmd
    assert cmd.shape == (n, 2)
    again = UniformRandom(team, rng=np.random.default_rng(7))(obs).cmd
    np.testing.assert_array_equal(cmd, again)
    unit = cmd / np.stack([team.v_max_mps, team.omega_max_radps], axis=1)  # should be U(-1, 1)
    assert np.all(np.abs(unit) <= 1.0)
    for col in unit.T:
        # 2000 draws of U(-1, 1): min and max within 0.01 of -1 and 1 (each fails with
        # probability 0.995^2000 = 4e-5), mean 0 +- 0.1 (std 0.013), 1999+ distinct values
        assert col.min() < -0.99 and col.max() > 0.99
        assert abs(col.mean()) < 0.1
        assert len(np.unique(col)) > n - 5
    assert abs(np.corrcoef(unit[:, 0], unit[:, 1])[0, 1]) < 0.1  # v and omega independent
