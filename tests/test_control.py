"""Control law: batched equals per-robot, the law's properties, limits, kinematics."""

import dataclasses
import math
import warnings

import numpy as np
import pytest

from rendezvous.core.control import ControlParams, batch_law, control_batch, control_local
from rendezvous.core.graph import disk_pairs, padded_neighbours
from rendezvous.core.kinematics import (
    CommandLimits,
    limit_commands,
    saturate_wheels,
    unicycle_step,
    unicycle_to_wheels,
    wheels_to_unicycle,
    wrap_angle,
)
from rendezvous.core.navigation import NavParams, dipolar, follower
from rendezvous.errors import UnknownNameError

PARAMS = ControlParams()


def _random_team(rng, n):
    p = rng.uniform(-3.0, 3.0, (n, 2)) + np.array([-8.0, 4.0])
    th = rng.uniform(-np.pi, np.pi, n)
    return np.column_stack([p, th])


@pytest.mark.parametrize("mode", ["paper", "dipole_side"])
def test_batched_equals_per_robot(rng, mode):
    params = ControlParams(heading_mode=mode, goal_xy=(0.5, -0.5), goal_theta_rad=0.3)
    for _trial in range(20):
        n = int(rng.integers(2, 30))
        pose = _random_team(rng, n)
        informed = rng.random(n) < 0.2
        informed[0] = True
        pairs = disk_pairs(pose[:, :2], 2.0)
        pairs = pairs[~informed[pairs[:, 0]]]
        idx, mask, slot = padded_neighbours(n, pairs)
        nbr_mask = np.zeros_like(mask)
        col_mask = np.zeros_like(mask)
        in_nbr = rng.random(len(pairs)) < 0.8
        in_col = rng.random(len(pairs)) < 0.5
        nbr_mask[pairs[:, 0], slot] = in_nbr
        col_mask[pairs[:, 0], slot] = in_col
        k_v = rng.uniform(0.5, 60, n)
        k_w = rng.uniform(0.5, 5, n)
        out = control_batch(pose, informed=informed, nbr_idx=idx, nbr_mask=nbr_mask,
                            col_mask=col_mask, k_v=k_v, k_w=k_w, params=params)
        for i in range(n):
            sel = pairs[:, 0] == i
            rel = pose[pairs[sel, 1], :2] - pose[i, :2]
            loc = control_local(
                heading=pose[i, 2], informed=bool(informed[i]), rel_positions=rel,
                in_neighbour_set=in_nbr[sel], in_collision_set=in_col[sel],
                position=pose[i, :2] if informed[i] else None,
                k_v=k_v[i], k_w=k_w[i], params=params,
            )
            scale = max(1.0, np.abs(out.cmd[i]).max())
            assert np.allclose(loc.cmd[0], out.cmd[i], rtol=0, atol=1e-12 * scale)
            assert loc.phi[0] == pytest.approx(out.phi[i], abs=1e-12)


def test_heading_error_is_wrapped_and_zero_gradient_keeps_heading():
    pose = np.array([[0.0, 0.0, 3.0]])  # at p*: grad = 0
    out = control_batch(pose, informed=[True], nbr_idx=np.zeros((1, 1), int),
                        nbr_mask=np.zeros((1, 1), bool), col_mask=np.zeros((1, 1), bool),
                        k_v=1.0, k_w=1.0, params=PARAMS)
    assert out.theta_d[0] == 3.0 and out.cmd[0].tolist() == [0.0, 0.0]
    assert wrap_angle(np.pi) == pytest.approx(np.pi)
    assert wrap_angle(-np.pi) == pytest.approx(np.pi)
    assert wrap_angle(3 * np.pi / 2) == pytest.approx(-np.pi / 2)


def test_law_moves_along_negative_gradient_when_aligned():
    p = np.array([-6.0, 2.0])
    _, g, _ = dipolar(p, (0, 0), 0.0, NavParams())
    th = np.arctan2(-g[1], -g[0])
    out = control_local(heading=th, informed=True, position=p, k_v=2.0, k_w=1.0, params=PARAMS)
    v = out.cmd[0, 0]
    assert out.theta_err[0] == pytest.approx(0.0, abs=1e-12)
    assert v == pytest.approx(2.0 * np.linalg.norm(g))
    # p_dot = v (cos th, sin th) = -k_v grad phi  (eq. p_close)
    assert np.allclose(v * np.array([np.cos(th), np.sin(th)]), -2.0 * g)


def test_thetad_dot_is_the_derivative_of_theta_d_along_the_motion():
    """eq. thetad_dot: d(theta_d)/dt along p_dot = v (cos th, sin th), by finite differences."""
    p = np.array([-5.0, 3.0])
    th = 0.4
    params = PARAMS
    out = control_local(heading=th, informed=True, position=p, k_v=3.0, k_w=1.0, params=params)
    v = out.cmd[0, 0]
    h = 1e-6
    p2 = p + v * h * np.array([np.cos(th), np.sin(th)])
    out2 = control_local(heading=th, informed=True, position=p2, k_v=3.0, k_w=1.0, params=params)
    numeric = wrap_angle(out2.theta_d[0] - out.theta_d[0]) / h
    assert out.theta_d_dot[0] == pytest.approx(numeric, rel=1e-4)


def test_dipole_side_variant_reverses_on_the_far_side():
    p = np.array([3.0, 1.0])  # (p - p*) . n > 0 for theta* = 0
    _, g, _ = dipolar(p, (0, 0), 0.0, NavParams())
    paper = control_local(heading=0.0, informed=True, position=p, k_v=1.0, k_w=1.0,
                          params=ControlParams(heading_mode="paper"))
    side = control_local(heading=0.0, informed=True, position=p, k_v=1.0, k_w=1.0,
                         params=ControlParams(heading_mode="dipole_side"))
    assert paper.theta_d[0] == pytest.approx(np.arctan2(-g[1], -g[0]))
    assert side.theta_d[0] == pytest.approx(np.arctan2(g[1], g[0]))
    # aligned with its theta_d the variant drives backwards, still along -grad phi
    th = side.theta_d[0]
    aligned = control_local(heading=th, informed=True, position=p, k_v=1.0, k_w=1.0,
                            params=ControlParams(heading_mode="dipole_side"))
    v = aligned.cmd[0, 0]
    assert v < 0
    assert np.allclose(v * np.array([np.cos(th), np.sin(th)]), -g)


def test_unknown_heading_mode_lists_valid_names():
    with pytest.raises(UnknownNameError, match="valid: dipole_side, paper"):
        ControlParams(heading_mode="bogus")


def test_unicycle_step_is_exact(rng):
    pose = np.column_stack([rng.normal(size=(5, 2)), rng.uniform(-3, 3, 5)])
    v = rng.uniform(-1, 1, 5)
    w = np.array([0.0, 1e-12, 0.5, -2.0, 3.0])
    one = unicycle_step(pose, v, w, 1.0)
    many = pose.copy()
    for _ in range(10000):
        many = unicycle_step(many, v, w, 1e-4)
    assert np.allclose(one, many, atol=1e-9)
    # closed form for a circle
    r = v[2] / w[2]
    th0 = pose[2, 2]
    x = pose[2, 0] + r * (np.sin(th0 + w[2]) - np.sin(th0))
    y = pose[2, 1] - r * (np.cos(th0 + w[2]) - np.cos(th0))
    assert one[2, :2] == pytest.approx([x, y], abs=1e-12)


def test_wheel_mapping_round_trip_and_common_factor(rng):
    v = rng.uniform(-1, 1, 50)
    w = rng.uniform(-5, 5, 50)
    wl, wr = unicycle_to_wheels(v, w, 0.033, 0.16)
    v2, w2 = wheels_to_unicycle(wl, wr, 0.033, 0.16)
    assert np.allclose(v, v2) and np.allclose(w, w2)
    sl, sr = saturate_wheels(wl, wr, 6.0)
    assert np.all(np.maximum(np.abs(sl), np.abs(sr)) <= 6.0 + 1e-12)
    v3, w3 = wheels_to_unicycle(sl, sr, 0.033, 0.16)
    moving = np.abs(w) > 1e-3
    assert np.allclose(v3[moving] / w3[moving], v[moving] / w[moving])


def test_limit_commands_keeps_curvature_and_respects_every_limit(rng):
    cmd = np.column_stack([rng.uniform(-100, 100, 200), rng.uniform(-50, 50, 200)])
    lim = CommandLimits(v_max_mps=0.22, omega_max_radps=2.84, wheel_speed_max_radps=6.0,
                        wheel_radius_m=0.033, track_m=0.16)
    out = limit_commands(cmd, lim)
    assert np.all(np.abs(out[:, 0]) <= 0.22 + 1e-12)
    assert np.all(np.abs(out[:, 1]) <= 2.84 + 1e-12)
    wl, wr = unicycle_to_wheels(out[:, 0], out[:, 1], 0.033, 0.16)
    assert np.all(np.maximum(np.abs(wl), np.abs(wr)) <= 6.0 + 1e-9)
    assert np.allclose(out[:, 0] / out[:, 1], cmd[:, 0] / cmd[:, 1])
    small = np.array([[0.01, 0.02]])
    assert np.array_equal(limit_commands(small, lim), small)
    assert np.array_equal(limit_commands(cmd, None), cmd)


# ----------------------------------------------------------------------------- the law, pinned
#
# Each equation of the law against an independent computation: the navigation functions
# as printed (scalar math, eqs phi_d, dipolar, eq:B_i0, phi_f, goal fcn, beta, eq:b_ij,
# eq:B_ik), their gradient by central differences, theta_d = atan2(-dphi/dy, -dphi/dx),
# and theta_d_dot as the finite difference of theta_d along the robot's own motion
# p_dot = v (cos theta, sin theta). Nothing below reads the package's gradients.

FD_H = 1e-5  # m, central differences of phi
FD_S = 1e-4  # m, central differences of theta_d along the motion


def _printed_phi_d(p, goal, theta_star, nav: NavParams) -> float:
    ex, ey = p[0] - goal[0], p[1] - goal[1]
    gamma = ex * ex + ey * ey
    big_h = nav.epsilon_nh + (ex * math.cos(theta_star) + ey * math.sin(theta_star)) ** 2
    d_i0 = nav.workspace_radius_m - math.hypot(p[0], p[1])
    k1 = 2.0 / nav.delta1_m * math.log((1.0 - nav.epsilon) / nav.epsilon)
    beta = 1.0 / (1.0 + math.exp(-k1 * (d_i0 - 0.5 * nav.delta1_m)))
    return gamma / (gamma ** nav.alpha + big_h * beta) ** (1.0 / nav.alpha)


def _printed_phi_f(p, nbrs, in_set, in_col, nav: NavParams) -> float:
    lg = math.log((1.0 - nav.epsilon) / nav.epsilon)
    k1, k2 = 2.0 / nav.delta1_m * lg, 2.0 / nav.delta2_m * lg
    gamma, beta = 0.0, 1.0
    for q, n_, c_ in zip(nbrs, in_set, in_col, strict=True):
        d = math.hypot(p[0] - q[0], p[1] - q[1])
        if n_:
            gamma += d * d
            beta *= 1.0 / (1.0 + math.exp(-k2 * (nav.sensing_radius_m - 0.5 * nav.delta2_m - d)))
        if c_:
            beta *= 1.0 / (1.0 + math.exp(-k1 * (d - 0.5 * nav.delta1_m)))
    return gamma / (gamma ** nav.alpha + beta) ** (1.0 / nav.alpha)


def _fd_gradient(phi, p):
    p = np.asarray(p, dtype=float)
    ex, ey = np.array([FD_H, 0.0]), np.array([0.0, FD_H])
    return np.array([(phi(p + ex) - phi(p - ex)) / (2 * FD_H),
                     (phi(p + ey) - phi(p - ey)) / (2 * FD_H)])


def _expected_law(phi, p, theta, k_v, k_w, *, sign=1.0, dt_cap=None):
    """(v, omega, theta_d, theta_err, theta_d_dot) of eqs theta_d .. v_angular, by hand."""
    def theta_d_at(q):
        g = _fd_gradient(phi, q)
        return math.atan2(-sign * g[1], -sign * g[0])

    g = _fd_gradient(phi, p)
    h = np.array([math.cos(theta), math.sin(theta)])
    if dt_cap is not None:  # curvature along the heading, second difference of phi
        s = 1e-4
        c = (phi(p + s * h) - 2 * phi(p) + phi(p - s * h)) / (s * s)
        k_v = k_v / max(1.0, k_v * max(c, 0.0) * dt_cap)
    th_d = theta_d_at(p)
    err = math.remainder(theta - th_d, 2 * math.pi)
    v = sign * k_v * math.hypot(*g) * math.cos(err)
    # d theta_d / dt along p_dot = v h: v times the derivative along h (step FD_S in m)
    th_dot = v * math.remainder(theta_d_at(p + FD_S * h) - theta_d_at(p - FD_S * h),
                                2 * math.pi) / (2 * FD_S)
    return v, -k_w * err + th_dot, th_d, err, th_dot


def _assert_law(out, want, *, rtol=2e-5):
    v, w, th_d, err, th_dot = want
    assert out.theta_d[0] == pytest.approx(th_d, abs=1e-7)
    assert out.theta_err[0] == pytest.approx(err, abs=1e-7)
    assert out.theta_d_dot[0] == pytest.approx(th_dot, rel=rtol, abs=1e-6)
    assert out.cmd[0, 0] == pytest.approx(v, rel=1e-6, abs=1e-12)
    # eq. v_angular: omega = -k_w theta_err + theta_d_dot
    assert out.cmd[0, 1] == pytest.approx(w, rel=rtol, abs=1e-6)


# hand-made states of the informed robot: (x, y, heading offset from theta_d, k_v, k_w);
# offsets beyond +-pi/2 drive backwards, beyond pi test the wrap of theta_err
INFORMED_STATES = [(-1.5, 0.8, 0.3, 3.0, 2.0), (-0.7, -1.1, -1.2, 5.0, 1.0),
                   (-2.0, 1.5, 2.9, 2.0, 3.0), (-1.0, 0.4, -3.0, 4.0, 0.5),
                   (-6.0, 2.0, 0.8, 60.0, 2.0)]


@pytest.mark.parametrize("compiled", [False, True])
@pytest.mark.parametrize("state", INFORMED_STATES)
def test_informed_law_against_the_printed_equations(state, compiled):
    x, y, off, k_v, k_w = state
    goal, theta_star = (0.2, -0.1), 0.4
    nav = NavParams()
    params = ControlParams(nav=nav, goal_xy=goal, goal_theta_rad=theta_star)

    def phi(q):
        return _printed_phi_d(q, goal, theta_star, nav)

    p = np.array([x, y])
    g = _fd_gradient(phi, p)
    theta = math.remainder(math.atan2(-g[1], -g[0]) + off, 2 * math.pi)
    want = _expected_law(phi, p, theta, k_v, k_w)
    assert abs(want[4]) > 1e-3 * abs(want[1]) + 1e-4  # theta_d_dot matters in omega here
    out = control_batch(np.array([[x, y, theta]]), informed=[True],
                        nbr_idx=np.zeros((1, 1), int), nbr_mask=np.zeros((1, 1), bool),
                        col_mask=np.zeros((1, 1), bool), k_v=k_v, k_w=k_w, params=params,
                        compiled=compiled)
    _assert_law(out, want)
    assert out.phi[0] == pytest.approx(phi(p), rel=1e-12)
    np.testing.assert_allclose(out.grad[0], g, rtol=1e-7)


FOLLOWER_CASES = [
    # neighbours (relative positions, m), in N_i, in the collision set, heading offset
    ([(1.2, 0.3)], [True], [False], 0.4),
    ([(1.2, 0.3), (-0.4, 0.9)], [True, True], [False, True], -0.9),
    ([(0.3, 0.1), (1.7, -0.4), (-1.0, -1.0)], [True, True, False], [True, True, True], 2.5),
    ([(0.8, 0.0), (0.0, 1.85)], [True, True], [True, False], -2.8),
]


@pytest.mark.parametrize("compiled", [False, True])
@pytest.mark.parametrize("case", FOLLOWER_CASES)
def test_follower_law_against_the_printed_equations(case, compiled):
    rel, in_set, in_col, off = case
    nav = NavParams()
    own = np.array([0.7, -0.4])
    nbrs = [own + np.array(r) for r in rel]

    def phi(q):
        return _printed_phi_f(q, nbrs, in_set, in_col, nav)

    g = _fd_gradient(phi, own)
    theta = math.remainder(math.atan2(-g[1], -g[0]) + off, 2 * math.pi)
    k_v, k_w = 3.0, 2.0
    want = _expected_law(phi, own, theta, k_v, k_w)
    m = len(rel)
    pose = np.zeros((m + 1, 3))
    pose[0] = [own[0], own[1], theta]
    pose[1:, :2] = nbrs
    out = control_batch(pose, informed=[False] + [True] * m,
                        nbr_idx=np.array([list(range(1, m + 1))] + [[0] * m] * m),
                        nbr_mask=np.array([in_set] + [[False] * m] * m),
                        col_mask=np.array([in_col] + [[False] * m] * m),
                        k_v=k_v, k_w=k_w, params=ControlParams(nav=nav), compiled=compiled)
    _assert_law(out, want)
    assert out.phi[0] == pytest.approx(phi(own), rel=1e-12)
    loc = control_local(heading=theta, informed=False, rel_positions=np.array(rel),
                        in_neighbour_set=in_set, in_collision_set=in_col, k_v=k_v, k_w=k_w,
                        params=ControlParams(nav=nav))
    _assert_law(loc, want)


@pytest.mark.parametrize("compiled", [False, True])
def test_dipole_side_law_against_the_printed_equations(compiled):
    """Far side of the dipole line: theta_d along +grad phi, v = -k_v |grad phi| cos err,
    and theta_d_dot is still the derivative of theta_d along the (backward) motion."""
    goal, theta_star = (0.0, 0.0), 0.3
    nav = NavParams()
    params = ControlParams(nav=nav, goal_xy=goal, goal_theta_rad=theta_star,
                           heading_mode="dipole_side")

    def phi(q):
        return _printed_phi_d(q, goal, theta_star, nav)

    for (x, y), off in (((1.5, 0.5), 0.4), ((0.8, -1.2), -2.0), ((-1.2, 0.6), 0.7)):
        p = np.array([x, y])
        ahead = (x * math.cos(theta_star) + y * math.sin(theta_star)) > 0.0
        sign = -1.0 if ahead else 1.0
        g = _fd_gradient(phi, p)
        theta = math.remainder(math.atan2(-sign * g[1], -sign * g[0]) + off, 2 * math.pi)
        want = _expected_law(phi, p, theta, 3.0, 2.0, sign=sign)
        out = control_batch(np.array([[x, y, theta]]), informed=[True],
                            nbr_idx=np.zeros((1, 1), int), nbr_mask=np.zeros((1, 1), bool),
                            col_mask=np.zeros((1, 1), bool), k_v=3.0, k_w=2.0, params=params,
                            compiled=compiled)
        _assert_law(out, want)
        if ahead and abs(off) < math.pi / 2:
            assert out.cmd[0, 0] < 0.0  # facing its theta_d, it backs towards p*


@pytest.mark.parametrize("compiled", [False, True])
def test_sampled_gain_cap_against_the_curvature_along_the_heading(compiled):
    """step_dt_s: k_v / max(1, k_v c dt) in v and theta_d_dot alike, c = d2 phi / ds2
    along the heading (second difference of the printed phi_d)."""
    goal, theta_star, dt = (0.0, 0.0), 0.0, 0.02
    nav = NavParams()

    def phi(q):
        return _printed_phi_d(q, goal, theta_star, nav)

    capped = 0
    for x, y, off, k_v in ((-0.05, 0.02, 0.1, 60.0), (-0.1, 0.0, 0.3, 60.0),
                           (-0.3, 0.05, 0.2, 60.0), (-0.1, 0.0, 0.3, 0.5)):
        p = np.array([x, y])
        g = _fd_gradient(phi, p)
        theta = math.atan2(-g[1], -g[0]) + off
        want = _expected_law(phi, p, theta, k_v, 2.0, dt_cap=dt)
        plain = _expected_law(phi, p, theta, k_v, 2.0)
        capped += abs(want[0]) < 0.9 * abs(plain[0])
        out = control_batch(np.array([[x, y, theta]]), informed=[True],
                            nbr_idx=np.zeros((1, 1), int), nbr_mask=np.zeros((1, 1), bool),
                            col_mask=np.zeros((1, 1), bool), k_v=k_v, k_w=2.0,
                            params=ControlParams(nav=nav, step_dt_s=dt), compiled=compiled)
        _assert_law(out, want, rtol=1e-4)
    assert capped == 2  # where phi_d curves up along the heading; not where it curves down,
    # nor at a small gain


@pytest.mark.parametrize("compiled", [False, True])
def test_goal_deadband_stops_the_informed_robot_inside_only(compiled):
    band = 0.02
    params = ControlParams(goal_xy=(1.0, -2.0), goal_deadband_m=band)
    nav = params.nav
    for r, inside in ((0.5 * band, True), (1.5 * band, False)):
        p = np.array([1.0 + r * math.cos(0.7), -2.0 + r * math.sin(0.7)])
        theta = 2.0
        out = control_batch(np.array([[p[0], p[1], theta]]), informed=[True],
                            nbr_idx=np.zeros((1, 1), int), nbr_mask=np.zeros((1, 1), bool),
                            col_mask=np.zeros((1, 1), bool), k_v=60.0, k_w=2.0, params=params,
                            compiled=compiled)
        if inside:  # the paper's rule at p* (theta_d := theta) widened to the disk
            assert out.theta_d[0] == theta and out.cmd[0].tolist() == [0.0, 0.0]
        else:
            def phi(q):
                return _printed_phi_d(q, params.goal_xy, 0.0, nav)

            _assert_law(out, _expected_law(phi, p, theta, 60.0, 2.0), rtol=1e-4)


def _lone_informed_robot(x_m, heading_mode, duration_s=70.0):
    """The kinematic closed loop of one informed robot (the paper's constants and limits)."""
    from rendezvous.run.loop import make_plant, simulate
    from rendezvous.scenario import load_scenario

    sc = load_scenario("paper", overrides=[
        f"duration_s={duration_s!r}", f"controller.heading_mode='{heading_mode}'",
        f"robots=[{{name='leader', x_m={x_m!r}, y_m=3.0, theta_rad=0.0, informed=true, "
        "k_v=60.0}]", "constants.rendezvous_radius_m=11.5"])
    rng = np.random.default_rng(0)
    tr = simulate(sc, make_plant(sc, "kinematic", rng=rng), rng=rng)
    return tr.arrays["pose"]


@pytest.mark.parametrize("x_m, mode, heading", [
    (-8.0, "paper", 0.0), (-8.0, "dipole_side", 0.0),
    (8.0, "paper", math.pi), (8.0, "dipole_side", 0.0)])
def test_heading_modes_in_closed_loop(x_m, mode, heading):
    """README claim: from behind p* (x < 0) both modes arrive facing theta* = 0; from
    ahead the paper's law arrives facing theta* + pi and dipole_side facing theta*
    (measured: 0.009, 0.008, 3.133, 0.008 rad; within 1 mm of p* after 70 s, the
    limit cycle of the held law at 50 Hz)."""
    pose = _lone_informed_robot(x_m, mode)
    assert np.linalg.norm(pose[-1, 0, :2]) < 2e-3
    assert abs(wrap_angle(pose[-1, 0, 2] - heading)) < 0.05
    if mode == "dipole_side" and x_m > 0:  # it got there backwards: heading opposes motion
        step = np.diff(pose[:, 0, :2], axis=0)
        fwd = step[:, 0] * np.cos(pose[:-1, 0, 2]) + step[:, 1] * np.sin(pose[:-1, 0, 2])
        assert np.sum(fwd[fwd < 0]) < -1.0


def test_saturation_leaves_reachable_wheels_alone_and_caps_the_others_at_the_limit():
    wl = np.array([1.0, -2.0, 9.0, -12.0, 3.0])
    wr = np.array([2.0, 5.9, 3.0, 6.0, -7.5])
    sl, sr = saturate_wheels(wl, wr, 6.0)
    np.testing.assert_array_equal(sl[:2], wl[:2])  # within the limit: unchanged
    np.testing.assert_array_equal(sr[:2], wr[:2])
    np.testing.assert_allclose(np.maximum(np.abs(sl), np.abs(sr))[2:], 6.0)  # peak at 6
    np.testing.assert_allclose(sl[2:] / wl[2:], sr[2:] / wr[2:])  # one factor per robot
    np.testing.assert_allclose(sl[2:] / wl[2:], [6 / 9, 6 / 12, 6 / 7.5])


def test_limits_stop_a_robot_whose_speed_limit_is_zero_without_warnings():
    lim = CommandLimits(v_max_mps=np.array([0.0, 0.0, 0.5]), omega_max_radps=2.0,
                        wheel_speed_max_radps=np.inf)
    cmd = np.array([[0.0, 1.0], [0.3, 1.0], [0.0, 0.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # 0/0 and x/0 in the ratios are handled, not warned
        out = limit_commands(cmd, lim)
    np.testing.assert_array_equal(out[[0, 2]], [[0.0, 1.0], [0.0, 0.0]])
    # x / 0 = inf becomes DBL_MAX (numpy's nan_to_num, and the compiled twin), so the
    # robot with a command stops to a denormal, not to an exact 0
    assert np.all(np.abs(out[1]) < 1e-300) and np.all(out[1] > 0.0)


@pytest.mark.parametrize("dtype", [np.int64, np.float32])
def test_kinematics_computes_in_double_precision_whatever_the_input(dtype):
    """Integer or single-precision inputs give the float64 results of the same values."""
    pose = np.array([[1, 2, 3], [-4, 0, -2]])
    v, w = np.array([1, -2]), np.array([3, 0])
    if dtype == np.float32:
        v, w = np.array([0.3, -1.7]), np.array([2.9, 0.1])

    def f64(x):
        return np.asarray(x, dtype=np.float64)

    def cast(x):
        return np.asarray(x).astype(dtype)

    for dt in (0.5, 0.1):  # (v dt in single precision would round for dt = 0.1)
        got = unicycle_step(cast(pose), cast(v), cast(w), dt)
        assert got.dtype == np.float64
        np.testing.assert_array_equal(got, unicycle_step(f64(cast(pose)), f64(cast(v)),
                                                         f64(cast(w)), dt))
    for fn, args in ((unicycle_to_wheels, (v, w, 0.033, 0.16)),
                     (wheels_to_unicycle, (v, w, 0.033, 0.16)),
                     (saturate_wheels, (v, w, 2.5))):
        a, b = fn(cast(args[0]), cast(args[1]), *args[2:])
        ra, rb = fn(f64(cast(args[0])), f64(cast(args[1])), *args[2:])
        assert a.dtype == b.dtype == np.float64
        np.testing.assert_array_equal(a, ra)
        np.testing.assert_array_equal(b, rb)
    np.testing.assert_array_equal(wrap_angle(cast([4, -7, 1])), wrap_angle(f64(cast([4, -7, 1]))))
    assert wrap_angle(cast([4])).dtype == np.float64
    track = np.array([1, 2])  # an integer track (m) is a number of metres, not truncated
    np.testing.assert_array_equal(unicycle_to_wheels(v, w, 1, cast(track))[0],
                                  unicycle_to_wheels(v, w, 1, f64(cast(track)))[0])
    cmd = cast([[3, 1], [0, 5]])
    lim = CommandLimits(v_max_mps=2.0, omega_max_radps=2.0)
    np.testing.assert_array_equal(limit_commands(cmd, lim), limit_commands(f64(cmd), lim))


def test_control_local_defaults_and_outputs():
    """No neighbours given: nothing to follow (phi = 0, no command); neighbours without
    sets given: all in N_i, none in the collision set. One robot's outputs have N = 1."""
    params = ControlParams()
    alone = control_local(heading=0.7, informed=False, k_v=3.0, k_w=2.0, params=params)
    assert alone.cmd.tolist() == [[0.0, 0.0]] and alone.phi.tolist() == [0.0]
    assert alone.theta_d.tolist() == [0.7] and alone.grad.tolist() == [[0.0, 0.0]]
    rel = np.array([[1.2, 0.3], [-0.1, 0.35]])
    plain = control_local(heading=0.7, informed=False, rel_positions=rel, k_v=3.0, k_w=2.0,
                          params=params)
    explicit = control_local(heading=0.7, informed=False, rel_positions=rel,
                             in_neighbour_set=[True, True], in_collision_set=[False, False],
                             k_v=3.0, k_w=2.0, params=params)
    for a, b in zip(dataclasses.astuple(plain), dataclasses.astuple(explicit), strict=True):
        np.testing.assert_array_equal(a, b)
    col = control_local(heading=0.7, informed=False, rel_positions=rel,
                        in_collision_set=[False, True], k_v=3.0, k_w=2.0, params=params)
    assert col.phi[0] != plain.phi[0]  # the close one (0.36 m) enters B_ij
    assert plain.cmd.shape == (1, 2) and plain.grad.shape == (1, 2)
    for field in ("phi", "theta_d", "theta_err", "theta_d_dot"):
        assert getattr(plain, field).shape == (1,), field
    pose = np.array([[0.0, 0.0, 0.7], [1.2, 0.3, 0.0], [-0.1, 0.35, 0.0]])
    batch = control_batch(pose, informed=[False, True, True],
                          nbr_idx=np.array([[1, 2], [0, 0], [0, 0]]),
                          nbr_mask=np.array([[True, True], [False, False], [False, False]]),
                          col_mask=np.zeros((3, 2), bool), k_v=3.0, k_w=2.0, params=params)
    np.testing.assert_allclose(plain.grad[0], batch.grad[0], rtol=1e-14)
    np.testing.assert_allclose(plain.cmd[0], batch.cmd[0], rtol=1e-14)
    with pytest.raises(ValueError, match="an informed robot needs its own position"):
        control_local(heading=0.0, informed=True, k_v=1.0, k_w=1.0, params=params)


def test_options_reach_control_local():
    """The gain cap and the deadband act on one robot's law as on the batch."""
    for params, p in ((ControlParams(step_dt_s=0.02), (-0.05, 0.02)),
                      (ControlParams(goal_deadband_m=0.02), (0.01, -0.005))):
        loc = control_local(heading=0.4, informed=True, position=p, k_v=60.0, k_w=2.0,
                            params=params)
        plain = control_local(heading=0.4, informed=True, position=p, k_v=60.0, k_w=2.0,
                              params=ControlParams())
        batch = control_batch(np.array([[p[0], p[1], 0.4]]), informed=[True],
                              nbr_idx=np.zeros((1, 1), int), nbr_mask=np.zeros((1, 1), bool),
                              col_mask=np.zeros((1, 1), bool), k_v=60.0, k_w=2.0,
                              params=params)
        np.testing.assert_array_equal(loc.cmd, batch.cmd)
        assert abs(loc.cmd[0, 0]) < 0.5 * abs(plain.cmd[0, 0])  # capped, or stopped


def test_goal_deadband_boundary_and_dipole_line():
    """Exactly at the deadband radius the robot is outside it (distance < radius stops);
    exactly on the dipole line, dipole_side drives as the paper's law."""
    params = ControlParams(goal_deadband_m=0.25)
    on = control_local(heading=1.0, informed=True, position=(0.25, 0.0), k_v=1.0, k_w=1.0,
                       params=params)
    assert on.cmd[0, 0] != 0.0 and on.theta_d[0] != 1.0
    inside = control_local(heading=1.0, informed=True, position=(0.0, 0.24), k_v=1.0, k_w=1.0,
                           params=params)
    assert inside.cmd.tolist() == [[0.0, 0.0]]
    for y in (0.5, -1.5):  # on the line x = 0 through p*, normal to theta* = 0
        side = control_local(heading=0.3, informed=True, position=(0.0, y), k_v=1.0, k_w=1.0,
                             params=ControlParams(heading_mode="dipole_side"))
        paper = control_local(heading=0.3, informed=True, position=(0.0, y), k_v=1.0, k_w=1.0,
                              params=ControlParams())
        np.testing.assert_array_equal(side.cmd, paper.cmd)


def test_compiled_law_checks_its_shapes():
    pose = np.zeros((2, 3))
    pose[1, 0] = 1.0
    ok = dict(pose=pose, informed=[True, False], nbr_idx=np.array([[1], [0]]),
              nbr_mask=np.array([[False], [True]]), col_mask=np.array([[False], [False]]),
              k_v=1.0, k_w=1.0, params=PARAMS, compiled=True)
    control_batch(**ok)
    for key in ("nbr_mask", "col_mask"):
        with pytest.raises(ValueError, match="nbr_mask and col_mask must have shape"):
            control_batch(**(ok | {key: np.zeros((2, 2), bool)}))
    for idx in ([[-1], [0]], [[1], [2]]):
        with pytest.raises(ValueError, match=r"nbr_idx must hold indices in \[0, 1\]"):
            control_batch(**(ok | {"nbr_idx": np.array(idx)}))


def test_batch_inputs_may_be_lists_of_numbers_and_the_default_is_the_reference(rng):
    pose, informed, nbr_idx, nbr_mask, col_mask = _team_of(rng, 25)
    args = dict(nbr_idx=nbr_idx, nbr_mask=nbr_mask, col_mask=col_mask, k_v=3.0, k_w=2.0,
                params=PARAMS)
    ref = control_batch(pose, informed=informed, compiled=False, **args)
    as_ints = control_batch(pose, informed=informed.astype(int).tolist(), **args)
    default = control_batch(pose, informed=informed, **args)
    fast = control_batch(pose, informed=informed, compiled=True, **args)
    for field in ("cmd", "phi", "theta_d_dot"):
        np.testing.assert_array_equal(getattr(as_ints, field), getattr(ref, field))
        np.testing.assert_array_equal(getattr(default, field), getattr(ref, field))
    # the compiled twin agrees to rounding, not to the bit (so the default is the numpy one)
    assert not np.array_equal(fast.cmd, ref.cmd)
    np.testing.assert_allclose(fast.cmd, ref.cmd, rtol=1e-9, atol=1e-12)
    law = batch_law(PARAMS, informed=informed.astype(int), k_v=3, k_w=2, compiled=True)
    np.testing.assert_array_equal(law(pose, nbr_idx, nbr_mask, col_mask).cmd, fast.cmd)


def _team_of(rng, n):
    pose = _random_team(rng, n)
    informed = np.zeros(n, bool)
    informed[:3] = True
    pairs = disk_pairs(pose[:, :2], 2.0)
    pairs = pairs[~informed[pairs[:, 0]]]
    idx, mask, slot = padded_neighbours(n, pairs)
    col = np.zeros_like(mask)
    col[pairs[:, 0], slot] = True
    return pose, informed, idx, mask, col


def test_batch_shapes_are_checked(rng):
    pose, informed, nbr_idx, nbr_mask, col_mask = _team_of(rng, 6)
    args = dict(informed=informed, nbr_mask=nbr_mask, col_mask=col_mask, k_v=1.0, k_w=1.0,
                params=PARAMS)
    for bad in (nbr_idx[:, 0], nbr_idx[:5], nbr_idx[None]):
        with pytest.raises(ValueError, match=r"nbr_idx must have shape \(6, M\)"):
            control_batch(pose, nbr_idx=bad, **args)
    with pytest.raises(ValueError, match=r"pose must have shape \(N, 3\)"):
        control_batch(pose[:, :2], nbr_idx=nbr_idx, **args)
    law = batch_law(PARAMS, informed=informed, k_v=1.0, k_w=1.0, compiled=True)
    law(pose, nbr_idx, nbr_mask, col_mask)
    m = nbr_idx.shape[1]
    for bad in ((pose[:5], nbr_idx, nbr_mask, col_mask),
                (pose, nbr_idx[:5], nbr_mask[:5], col_mask[:5]),
                (pose, nbr_idx, np.zeros((6, m + 1), bool), col_mask),
                (pose, nbr_idx, nbr_mask, np.zeros((6, m + 1), bool))):
        with pytest.raises(ValueError, match=r"pose must have shape \(6, 3\) and nbr_idx"):
            law(*bad)


def test_dipolar_value_near_the_workspace_boundary_is_the_printed_one():
    """Close to R_w the boundary term beta_d (eq. eq:B_i0) is active: the value and the
    gradient follow the printed formula there too (R_w = 5 m, goal off-centre)."""
    nav = NavParams(workspace_radius_m=5.0)
    goal, theta_star = (0.5, -0.3), 0.8
    for r, a in ((4.95, 0.3), (4.8, 2.0), (4.6, -2.5), (4.85, -1.0), (4.0, 1.2)):
        p = np.array([r * math.cos(a), r * math.sin(a)])
        phi, g, _ = dipolar(p, goal, theta_star, nav)
        want = _printed_phi_d(p, goal, theta_star, nav)
        assert phi == pytest.approx(want, rel=1e-12), r
        np.testing.assert_allclose(g, _fd_gradient(
            lambda q: _printed_phi_d(q, goal, theta_star, nav), p), rtol=1e-6)
    # beta_d is 1/2 at delta1/2 from the boundary: phi there by hand
    p = np.array([5.0 - 0.2, 0.0])
    gamma = (4.8 - 0.5) ** 2 + 0.3 ** 2
    big_h = 0.1 + ((4.8 - 0.5) * math.cos(0.8) + 0.3 * math.sin(0.8)) ** 2
    assert dipolar(p, goal, theta_star, nav)[0] == pytest.approx(
        gamma / (gamma ** 1.2 + 0.5 * big_h) ** (1 / 1.2), rel=1e-12)


def test_hessians_at_the_minima_are_the_finite_differences_of_the_gradient():
    """At p* (phi_d = 0) and on a follower's only neighbour (phi_f = 0) phi is smooth
    (about gamma c^(-1/alpha)): the Hessian there is the derivative of the gradient."""
    nav = NavParams()
    goal = (0.4, -0.2)
    _, g0, h = dipolar(np.array(goal), goal, 0.6, nav)
    assert not g0.any()
    fd = np.stack([(dipolar(np.array(goal) + e, goal, 0.6, nav)[1]
                    - dipolar(np.array(goal) - e, goal, 0.6, nav)[1]) / 2e-6
                   for e in (np.array([1e-6, 0.0]), np.array([0.0, 1e-6]))], axis=1)
    np.testing.assert_allclose(h, fd, rtol=1e-5, atol=1e-8)
    assert h[0, 0] == pytest.approx(13.6, abs=0.05)  # README: the curvature of phi_d at p*
    nbr = np.array([[[0.0, 0.0], [1.1, 0.3]]])
    nm, cm = np.array([[True, False]]), np.array([[False, True]])

    def grad(q):
        return follower(q[None], nbr, nm, cm, nav)[1][0]

    _, g0, h = follower(np.zeros((1, 2)), nbr, nm, cm, nav)
    assert not g0.any()
    fd = np.stack([(grad(e) - grad(-e)) / 2e-6
                   for e in (np.array([1e-6, 0.0]), np.array([0.0, 1e-6]))], axis=1)
    np.testing.assert_allclose(h[0], fd, rtol=1e-5, atol=1e-8)
