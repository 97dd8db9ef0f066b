"""Per-run diagnostics (rendezvous.core.diagnostics) and their place in the run contract."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from rendezvous.core.diagnostics import (
    DIAGNOSTIC_KEYS,
    TIP_KEYS,
    TIP_OVER_RAD,
    compute_diagnostics,
    first_broken_guarantee,
    lambda2_series,
    tilt_from_quaternion,
)
from rendezvous.core.graph import algebraic_connectivity
from rendezvous.core.kinematics import unicycle_step
from rendezvous.core.metrics import METRIC_KEYS
from rendezvous.run.loop import run
from rendezvous.scenario import load_scenario


def test_lambda2_series_matches_the_graph_module():
    rng = np.random.default_rng(0)
    adj = rng.random((40, 7, 7)) < 0.25
    lam = lambda2_series(adj)
    for k in range(40):
        pairs = np.argwhere(adj[k])
        assert lam[k] == pytest.approx(algebraic_connectivity(7, pairs), abs=1e-12)
    assert lambda2_series(np.zeros((3, 1, 1), bool)).tolist() == [0.0, 0.0, 0.0]
    for shape in ((3, 2, 4), (3, 4, 2), (4, 4), (2, 3, 3, 3)):  # not (T, N, N)
        with pytest.raises(ValueError, match=rf"must have shape \(T, N, N\), got "
                                             rf"{re.escape(str(shape))}"):
            lambda2_series(np.zeros(shape, bool))
    path = np.zeros((1, 3, 3), bool)
    path[0, 0, 1] = path[0, 2, 1] = True  # directed edges, symmetrized: a path of 3
    assert lambda2_series(path)[0] == pytest.approx(1.0)


def test_first_broken_guarantee_order():
    f = first_broken_guarantee
    assert f(connectivity_lost_time_s=None, first_collision_time_s=None, converged=True,
             final_time_s=10.0) == (None, None)
    assert f(connectivity_lost_time_s=None, first_collision_time_s=None, converged=False,
             final_time_s=10.0) == ("convergence", 10.0)
    assert f(connectivity_lost_time_s=4.0, first_collision_time_s=3.0, converged=False,
             final_time_s=10.0) == ("collision", 3.0)
    assert f(connectivity_lost_time_s=3.0, first_collision_time_s=3.0, converged=True,
             final_time_s=10.0) == ("connectivity", 3.0)


def test_a_run_that_ended_early_reports_how_unless_a_guarantee_broke_strictly_before():
    """end = "fault" / "interrupted": reported at end_time_s (default: the final time);
    a connectivity or collision event strictly before it wins, one at that instant or
    later does not; convergence is not judged."""
    f = first_broken_guarantee
    base = dict(connectivity_lost_time_s=None, first_collision_time_s=None, converged=False,
                final_time_s=10.0)
    assert f(**base, end="fault") == ("fault", 10.0)
    assert f(**base, end="interrupted", end_time_s=4) == ("interrupted", 4.0)
    assert f(**(base | {"converged": True}), end="fault", end_time_s=2.5) == ("fault", 2.5)
    assert f(**(base | {"connectivity_lost_time_s": 3.0}), end="fault",
             end_time_s=4.0) == ("connectivity", 3.0)
    assert f(**(base | {"connectivity_lost_time_s": 3.5, "first_collision_time_s": 2.0}),
             end="interrupted", end_time_s=4.0) == ("collision", 2.0)
    assert f(**(base | {"first_collision_time_s": 4.0}), end="fault",
             end_time_s=4.0) == ("fault", 4.0)
    assert f(**(base | {"connectivity_lost_time_s": 5.0}), end="interrupted",
             end_time_s=4.0) == ("interrupted", 4.0)
    with pytest.raises(ValueError, match="end must be one of"):
        f(**base, end="crashed")


def _two_robots(d0: float, d1: float, steps: int = 11, dt: float = 0.1):
    t = np.arange(steps) * dt
    x = np.linspace(d0, d1, steps)
    pose = np.zeros((steps, 2, 3))
    pose[:, 1, 0] = x
    return t, pose


def test_margins_on_a_synthetic_trajectory():
    t, pose = _two_robots(1.5, 0.15)
    d = compute_diagnostics(
        t=t, pose=pose, cmd_applied=None, collision_avoidance=t < 0.95, edges=[[1, 0]],
        body_radii=[0.1, 0.1], sensing_radius_m=2.0, control_dt_s=0.1, converged=True)
    assert d["connectivity_margin_m"] == pytest.approx(2.0 - 1.5)
    # avoidance on up to t = 0.9, where the distance is 1.5 - 0.9 * 1.35 = 0.285
    assert d["collision_margin_m"] == pytest.approx(0.285 - 0.2)
    assert d["slip_mean_abs"] is None and d["torque_saturation_time_s"] is None
    assert d["tracking_v_rms_mps"] is None and d["lambda2_min"] is None
    t2, pose2 = _two_robots(1.5, 2.5)
    d2 = compute_diagnostics(
        t=t2, pose=pose2, cmd_applied=None, collision_avoidance=np.zeros(11, bool),
        edges=[[1, 0]], body_radii=[0.1, 0.1], sensing_radius_m=2.0, control_dt_s=0.1,
        connectivity_lost_time_s=0.5, converged=False)
    assert d2["connectivity_margin_m"] == pytest.approx(-0.5)
    assert d2["collision_margin_m"] is None  # avoidance never on
    assert (d2["first_broken_guarantee"], d2["first_broken_time_s"]) == ("connectivity", 0.5)


def test_tracking_error_is_zero_for_an_ideal_unicycle_and_sees_a_slow_robot():
    dt, steps = 0.02, 200
    cmd = np.tile([[0.2, 1.5], [0.1, -0.5]], (steps, 1, 1))
    pose = [np.array([[0.0, 0.0, 0.3], [1.0, 0.0, -2.0]])]
    for k in range(steps - 1):
        pose.append(unicycle_step(pose[-1], cmd[k, :, 0], cmd[k, :, 1], dt))
    pose = np.array(pose)
    t = np.arange(steps) * dt
    kw = dict(t=t, pose=pose, collision_avoidance=np.zeros(steps, bool), edges=[],
              body_radii=[0.1, 0.1], sensing_radius_m=2.0, control_dt_s=dt, converged=True)
    d = compute_diagnostics(cmd_applied=cmd, **kw)
    assert d["tracking_v_rms_mps"] < 1e-4 and d["tracking_omega_rms_radps"] < 1e-12
    slow = cmd.copy()
    slow[:, :, 0] *= 2.0  # commanded twice what was achieved
    d = compute_diagnostics(cmd_applied=slow, **kw)
    assert d["tracking_v_rms_mps"] == pytest.approx(np.sqrt((0.2**2 + 0.1**2) / 2), rel=1e-3)
    d = compute_diagnostics(cmd_applied=cmd, **(kw | {"control_dt_s": 0.04}))
    assert d["tracking_v_rms_mps"] is None  # records are not one control period apart


@pytest.mark.parametrize("backend", ["kinematic", "mujoco"])
def test_metrics_json_gains_the_diagnostics_and_keeps_every_old_key(tmp_path, backend):
    sc = load_scenario("paper", overrides=["duration_s=3.0"])
    res = run(sc, backend=backend, out=tmp_path)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert list(m)[: len(METRIC_KEYS)] == list(METRIC_KEYS)
    assert list(m)[len(METRIC_KEYS):] == list(DIAGNOSTIC_KEYS) + list(TIP_KEYS)
    a = np.load(tmp_path / "trajectory.npz")
    assert a["lambda2"].shape == a["t"].shape
    assert m["lambda2_min"] == pytest.approx(a["lambda2"].min())
    assert m["lambda2_final"] == pytest.approx(a["lambda2"][-1])
    # the paper's cluster stays connected, and at least as well as it starts: lambda2 of
    # the initial proximity graph (everyone within R), from the Laplacian by hand
    p = sc.poses()[:, :2]
    adj = (np.linalg.norm(p[:, None] - p[None], axis=-1) < 2.0) & ~np.eye(6, dtype=bool)
    lap = np.diag(adj.sum(axis=1)) - adj
    assert m["lambda2_min"] == pytest.approx(np.linalg.eigvalsh(lap)[1], rel=1e-12)
    assert m["lambda2_min"] == pytest.approx(a["lambda2"][0])
    assert m["connectivity_margin_m"] == pytest.approx(2.0 - m["max_edge_length_m"])
    assert m["collision_margin_m"] == pytest.approx(
        m["min_pair_distance_collision_phase_m"] - 0.2)
    assert m["first_broken_guarantee"] == "convergence"  # 3 s is too short to gather
    assert m["first_broken_time_s"] == pytest.approx(3.0)
    if backend == "kinematic":
        assert m["slip_mean_abs"] is None and m["torque_saturation_fraction"] is None
        assert all(m[k] is None for k in TIP_KEYS) and "tilt" not in a
        assert m["tracking_v_rms_mps"] < 1e-4 and m["tracking_omega_rms_radps"] < 1e-10
    else:
        # measured over these 3 s: slip mean 0.0043, p95 0.016, 0.6 % of samples above 0.1;
        # the wheels sit at their torque clamp 11 % of the time (acceleration from rest),
        # and the achieved v lags the command by 1.8 cm/s RMS
        assert 0.002 < m["slip_mean_abs"] < 0.01 and 0.008 < m["slip_p95_abs"] < 0.03
        assert 0.002 < m["slip_fraction_above_0_1"] < 0.015
        assert 0.05 < m["torque_saturation_fraction"] < 0.2
        assert 0.01 < m["tracking_v_rms_mps"] < 0.03
        assert 0.08 < m["tracking_omega_rms_radps"] < 0.3
        assert a["torque_saturated"].shape == a["torque"].shape
        # upright all the way: the chassis pitches under 0.02 rad as it accelerates
        assert a["tilt"].shape == a["pose"].shape[:2]
        assert m["tip_overs"] == 0 and m["first_tip_over_time_s"] is None
        assert 0.0 < m["max_tilt_rad"] == a["tilt"].max() < 0.02
    assert res.metrics == m


def test_a_broken_guarantee_is_reported_with_its_time(tmp_path):
    """Followers with k_v = 0.5 cannot keep up (README): an edge breaks."""
    sc = load_scenario("paper", overrides=["duration_s=40.0", "gains.k_v=0.5"])
    m = run(sc, backend="kinematic", out=tmp_path).metrics
    assert m["first_broken_guarantee"] == "connectivity"
    assert m["first_broken_time_s"] == m["connectivity_lost_time_s"] < 40.0
    assert m["connectivity_margin_m"] < 0


def test_collision_margin_of_a_large_team_a_lost_robot_and_an_early_end():
    """100 robots (the k-d tree path) on a 1 m grid, radii 0.1, two of them 0.5 m apart at
    t = 0.1: margin 0.5 - 0.2; a NaN sample in a small team is measured without an
    "invalid value" warning (its NaN distances are left out); a fault at 0.05 s is the
    first broken guarantee then."""
    import warnings

    t = np.array([0.0, 0.1])
    grid = np.stack(np.meshgrid(np.arange(10.0), np.arange(10.0)), axis=-1).reshape(100, 2)
    pose = np.zeros((2, 100, 3))
    pose[:, :, :2] = grid
    pose[1, 1, 0] = 0.5  # robot 1 moves from (1, 0) to (0.5, 0)
    d = compute_diagnostics(t=t, pose=pose, cmd_applied=None,
                            collision_avoidance=np.ones(2, bool), edges=[[1, 0]],
                            body_radii=np.full(100, 0.1), sensing_radius_m=2.0,
                            control_dt_s=0.1, converged=False, end="fault", end_time_s=0.05)
    assert d["collision_margin_m"] == pytest.approx(0.5 - 0.2, abs=1e-12)
    assert (d["first_broken_guarantee"], d["first_broken_time_s"]) == ("fault", 0.05)
    small = np.zeros((2, 3, 3))
    small[:, 1, 0], small[:, 2, 0] = 3.0, 1.0
    small[1, 2, 0] = np.nan  # robot 2's sample at t = 0.1 is unknown
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        warnings.filterwarnings("error", message="invalid value", category=RuntimeWarning)
        d = compute_diagnostics(t=t, pose=small, cmd_applied=None,
                                collision_avoidance=np.ones(2, bool), edges=[[1, 0]],
                                body_radii=[0.1, 0.1, 0.1], sensing_radius_m=5.0,
                                control_dt_s=0.1, converged=False)
    assert d["collision_margin_m"] == pytest.approx(1.0 - 0.2, abs=1e-12)


# ----------------------------------------------------------------------------- tip-overs


def _rot(axis: str, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return {"x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
            "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def _quat(axis: str, angle: float) -> np.ndarray:
    v = {"x": [1, 0, 0], "y": [0, 1, 0], "z": [0, 0, 1]}[axis]
    return np.array([np.cos(angle / 2), *(np.sin(angle / 2) * np.array(v, dtype=float))])


def _mul(a, b):  # Hamilton product, (w, x, y, z)
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def test_tilt_of_hand_worked_rotations():
    """The tilt is the angle between R e_z and e_z, R from rotation matrices by hand."""
    cases = [(("z", 1.0),), (("x", np.radians(30)),), (("y", np.pi),), (("y", -0.3),),
             (("z", 2.0), ("x", np.radians(40))), (("x", 0.5), ("y", 0.5))]
    for rots in cases:
        q, m = np.array([1.0, 0, 0, 0]), np.eye(3)
        for axis, angle in rots:
            q, m = _mul(q, _quat(axis, angle)), m @ _rot(axis, angle)
        want = np.arccos(np.clip((m @ [0, 0, 1])[2], -1, 1))
        assert tilt_from_quaternion(q) == pytest.approx(want, abs=1e-12), rots
        assert tilt_from_quaternion(3.0 * q) == pytest.approx(want, abs=1e-12)  # not unit
    assert tilt_from_quaternion(_quat("z", 1.0)) == 0.0  # a heading does not tilt
    assert tilt_from_quaternion(_quat("x", np.radians(30))) == pytest.approx(np.radians(30))
    assert tilt_from_quaternion(_quat("y", np.pi)) == pytest.approx(np.pi)  # upside down
    assert tilt_from_quaternion(np.zeros((2, 3, 4)) + [1, 0, 0, 0]).shape == (2, 3)
    with pytest.raises(ValueError, match=r"quat must have shape \(\.\.\., 4\), got \(3,\)"):
        tilt_from_quaternion([1.0, 0.0, 0.0])


def test_tip_overs_of_a_hand_made_series():
    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    tilt = np.array([[0.0, 0.0, 0.1], [0.5, 0.0, 0.1], [0.9, 0.0, np.nan], [0.2, 0.0, 0.8],
                     [0.2, 0.0, 3.1]])  # robot 0 over 45 deg at 2 s and back; robot 2 at 3 s
    pose = np.zeros((5, 3, 3))
    pose[..., 0] = [0.0, 1.0, 2.0]
    kw = dict(t=t, pose=pose, cmd_applied=None, collision_avoidance=np.ones(5, bool),
              edges=np.zeros((0, 2)), body_radii=np.full(3, 0.1), sensing_radius_m=2.0,
              control_dt_s=1.0, converged=True)
    d = compute_diagnostics(**kw, tilt=tilt)
    assert (d["max_tilt_rad"], d["tip_overs"], d["first_tip_over_time_s"]) == (3.1, 2, 2.0)
    d = compute_diagnostics(**kw, tilt=np.minimum(tilt, TIP_OVER_RAD))  # 45 deg is not over
    assert (d["tip_overs"], d["first_tip_over_time_s"]) == (0, None)
    d = compute_diagnostics(**kw)
    assert all(d[k] is None for k in TIP_KEYS)
    with pytest.raises(ValueError, match=r"tilt must have shape \(T, N\) = \(5, N\)"):
        compute_diagnostics(**kw, tilt=tilt[:4])


def test_a_robot_laid_on_its_side_is_counted_as_tipped_over(tmp_path):
    """Robot 2 starts on its side (rotated 90 deg about its forward axis after the
    plant's reset): the recorded tilt is MuJoCo's own chassis orientation (the z column
    of xmat), robot 2 tipped over from t = 0 and the others stay upright."""
    import mujoco

    from rendezvous.run.loop import make_plant, metrics_of, simulate

    sc = load_scenario("paper", overrides=["duration_s=0.5"]).for_backend("mujoco")
    rng = np.random.default_rng(0)
    plant = make_plant(sc, "mujoco", rng=rng)
    reset = plant.reset
    adr = int(plant.built.free_qpos_adr[2])

    def reset_on_its_side():
        reset()
        d = plant.data
        d.qpos[adr + 2] = 0.1  # the body disk's radius: it lies on its side
        d.qpos[adr + 3:adr + 7] = _mul(d.qpos[adr + 3:adr + 7].copy(), _quat("x", np.pi / 2))
        mujoco.mj_forward(plant.model, d)

    plant.reset = reset_on_its_side
    traj = simulate(sc, plant, rng=rng)
    tilt = traj.arrays["tilt"]
    body = plant.built.chassis_body_ids
    mujoco.mj_kinematics(plant.model, plant.data)  # xmat of the final qpos (mj_step's is older)
    want = np.arccos(np.clip(plant.data.xmat[body].reshape(-1, 3, 3)[:, 2, 2], -1, 1))
    np.testing.assert_allclose(tilt[-1], want, atol=1e-9)
    assert abs(tilt[0, 2] - np.pi / 2) < 1e-9 and tilt[:, 2].min() > np.radians(60)
    assert np.delete(tilt, 2, axis=1).max() < 0.02
    m = metrics_of(sc, traj)
    assert (m["tip_overs"], m["first_tip_over_time_s"]) == (1, 0.0)
