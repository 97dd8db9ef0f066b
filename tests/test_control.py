"""Control law: batched equals per-robot, the law's properties, limits, kinematics."""

import numpy as np
import pytest

from rendezvous.core.control import ControlParams, control_batch, control_local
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
from rendezvous.core.navigation import NavParams, dipolar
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
