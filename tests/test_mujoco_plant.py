"""Acceptance tests of the MuJoCo plant (rendezvous.sim.plants.mujoco): real physics, no mocks.

Measured numbers (mujoco 4.0.1, default TurtleBot3 Burger preset, 4096-count encoders,
physics = motor dt = 2 ms) are quoted next to each bound.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from rendezvous.errors import ScenarioError, SimulationError
from rendezvous.scenario.robot import RobotPhysics
from rendezvous.sim.model import build_model
from rendezvous.sim.motor import torque_limits
from rendezvous.sim.plants.mujoco import MujocoPlant

TB3 = RobotPhysics()


def one_robot(robot: RobotPhysics = TB3, *, hold_wheels: bool = False):
    built = build_model(poses=np.zeros((1, 3)), informed=[True], robots=[robot],
                        workspace_radius_m=20.0)
    if hold_wheels:  # joint equalities that can pin both wheels at angle 0 (off at start)
        spec = mujoco.MjSpec.from_string(built.xml)
        for wheel in ("left_wheel", "right_wheel"):
            eq = spec.add_equality()
            eq.name = f"hold_{wheel}"
            eq.type = mujoco.mjtEq.mjEQ_JOINT
            eq.objtype = mujoco.mjtObj.mjOBJ_JOINT
            eq.name1 = f"{built.names[0]}/{wheel}"
            eq.active = False
        built = dataclasses.replace(built, model=spec.compile())
    return built


def drive(plant: MujocoPlant, cmd, seconds: float) -> np.ndarray:
    """Step holding cmd; returns the (steps, N, 3) poses after each control step."""
    cmd = np.atleast_2d(np.asarray(cmd, float))
    out = []
    for _ in range(round(seconds / plant.control_dt_s)):
        plant.step(cmd)
        out.append(plant.pose())
    return np.array(out)


def path_rates(poses: np.ndarray, dt: float) -> tuple[float, float]:
    """Mean speed (arc length / time) and yaw rate of a (steps, 3) trajectory."""
    arc = np.sum(np.hypot(*np.diff(poses[:, :2], axis=0).T))
    yaw = np.unwrap(poses[:, 2])
    duration = dt * (len(poses) - 1)
    return arc / duration, (yaw[-1] - yaw[0]) / duration


# ----------------------------------------------------------------------------- rates


def test_rates_must_be_whole_multiples():
    built = one_robot()
    plant = MujocoPlant(built=built, control_dt_s=0.05, motor_dt_s=0.01)
    assert (plant.physics_dt_s, plant.motor_dt_s, plant.control_dt_s) == pytest.approx(
        (0.002, 0.01, 0.05))
    MujocoPlant(built=built, control_dt_s=0.1 + 0.2)  # 0.30000000000000004: within tolerance
    with pytest.raises(ScenarioError, match=r"control_dt_s: = 0.05 s must be a whole multiple "
                                            r"\(>= 1\) of motor_dt_s = 0.02 s"):
        MujocoPlant(built=built, control_dt_s=0.05, motor_dt_s=0.02)
    with pytest.raises(ScenarioError, match=r"motor_dt_s: = 0.003 s must be a whole multiple "
                                            r"\(>= 1\) of physics_dt_s = 0.002 s"):
        MujocoPlant(built=built, control_dt_s=0.06, motor_dt_s=0.003)
    with pytest.raises(ScenarioError, match="control_dt_s"):
        MujocoPlant(built=built, control_dt_s=0.001)
    with pytest.raises(ScenarioError, match="control_dt_s: must be a finite number > 0"):
        MujocoPlant(built=built, control_dt_s=-1.0)
    for bad, what in ((10**400, "must be finite"), ("0.05", "must be a number")):
        with pytest.raises(ScenarioError, match=f"^control_dt_s: {what}"):
            MujocoPlant(built=built, control_dt_s=bad)
        with pytest.raises(ScenarioError, match=f"^motor_dt_s: {what}"):
            MujocoPlant(built=built, control_dt_s=0.05, motor_dt_s=bad)
    with pytest.raises(ScenarioError, match="rolling_radius_m"):
        MujocoPlant(built=built, control_dt_s=0.05, rolling_radius_m=[0.03, 0.03])
    # the optional physics_dt_s and robots must agree with the model
    MujocoPlant(built=built, control_dt_s=0.05, physics_dt_s=0.002, robots=[TB3])
    with pytest.raises(ScenarioError, match="physics_dt_s: = 0.001 s differs"):
        MujocoPlant(built=built, control_dt_s=0.05, physics_dt_s=0.001)
    with pytest.raises(ScenarioError, match=r"robots\[0\].mass_kg: = 2.0 differs"):
        MujocoPlant(built=built, control_dt_s=0.05, robots=[TB3.with_overrides(mass_kg=2.0)])
    with pytest.raises(ScenarioError, match="robots: must hold 1"):
        MujocoPlant(built=built, control_dt_s=0.05, robots=[TB3, TB3])
    # driver-only figures may differ from the model's robots
    soft = TB3.with_overrides(kp_nm_per_radps=0.5, ki_nm_per_rad=2.0)
    plant = MujocoPlant(built=built, control_dt_s=0.05, robots=[soft])
    assert plant.robots == (soft,)


def test_stuck_wheels_are_checked_item_by_item_and_sorted_by_time():
    """Each (robot, wheel, time_s) is refused naming its index and what is wrong; the good
    ones are kept as (int, int, float), in the order of their times."""
    built = build_model(poses=np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.5, 0.0]]),
                        informed=[True, False, False], robots=[TB3] * 3,
                        workspace_radius_m=20.0)
    plant = MujocoPlant(built=built, control_dt_s=0.05,
                        stuck_wheels=[(2, 1, 0.75), (np.int64(0), 0, 0), (1, 1, 0.25)])
    assert plant._stuck == ((0, 0, 0.0), (1, 1, 0.25), (2, 1, 0.75))
    assert all(type(x) is t for s in plant._stuck
               for x, t in zip(s, (int, int, float), strict=True))
    for item, what in (((0, 0), r"must be \(robot, wheel, time_s\), got \(0, 0\)"),
                       (5, r"must be \(robot, wheel, time_s\), got 5"),
                       ((3, 0, 1.0), r"robot must be in \[0, 2\], got 3"),
                       ((-1, 0, 1.0), r"robot must be in \[0, 2\], got -1"),
                       ((1.0, 0, 1.0), r"robot must be in \[0, 2\], got 1.0"),
                       ((0, 2, 1.0), r"wheel must be 0 \(left\) or 1 \(right\), got 2"),
                       ((0, 0, -0.5), "time_s must be finite and >= 0, got -0.5"),
                       ((0, 0, math.inf), "time_s must be finite and >= 0, got inf"),
                       ((0, 0, math.nan), "time_s must be finite and >= 0, got nan"),
                       ((0, 0, 10**400), "must be finite .*an integer of 401 digits"),
                       ((0, 0, "1"), "must be a number, got '1'")):
        with pytest.raises(ScenarioError, match=rf"^stuck_wheels\[1\]: {what}"):
            MujocoPlant(built=built, control_dt_s=0.05, stuck_wheels=[(0, 0, 0.0), item])


# ----------------------------------------------------------------------------- wheel loop


def test_wheel_step_response():
    """Wheel-speed step 0 -> 3 rad/s on the floor, measured at every physics step.

    Measured: rise time (10-90 %) 54 ms (the stall torque on ~0.025 kg m^2 limits it),
    overshoot 2.3 %, steady-state error 0.025 % (mean over 0.5-1 s; the 4096-count
    encoder leaves 0.5 % rms of noise on the speed).
    """
    plant = MujocoPlant(built=one_robot(), control_dt_s=0.002)
    drive(plant, [0.0, 0.0], 0.2)  # settle on the floor
    ref = 3.0
    speeds = []
    for _ in range(500):
        plant.step(np.array([[ref * plant.rolling_radius_m[0], 0.0]]))
        speeds.append(plant.record()["wheel_speed"][0])
    speeds = np.array(speeds)
    t = 0.002 * (np.arange(len(speeds)) + 1)
    for w in speeds.T:  # both wheels
        rise = t[np.argmax(w >= 0.9 * ref)] - t[np.argmax(w >= 0.1 * ref)]
        overshoot = w.max() / ref - 1
        steady = w[t > 0.5].mean() / ref - 1
        assert 0.02 < rise < 0.08, rise
        assert overshoot < 0.05, overshoot
        assert abs(steady) < 0.002, steady


@pytest.mark.parametrize("ref", [1.0, 3.0])
def test_held_wheel_released_overshoots_less_than_10_percent(ref):
    """Both wheels pinned (joint equality) for 1 s while commanded, then released.

    Measured overshoot: 2.3 % at 3 rad/s, 7.5 % at 1 rad/s (at the stall the
    integrator holds tau_s - kp * ref, so slow references overshoot more).
    """
    plant = MujocoPlant(built=one_robot(hold_wheels=True), control_dt_s=0.002)
    drive(plant, [0.0, 0.0], 0.1)
    cmd = np.array([[ref * plant.rolling_radius_m[0], 0.0]])
    plant.data.eq_active[:] = 1
    held = []
    for _ in range(500):
        plant.step(cmd)
        held.append(plant.record()["wheel_speed"][0])
    assert np.max(np.abs(held)) < 0.05  # really held
    np.testing.assert_allclose(plant.record()["torque"], TB3.stall_torque_nm, rtol=0.01)  # stall
    plant.data.eq_active[:] = 0
    after = []
    for _ in range(750):
        plant.step(cmd)
        after.append(plant.record()["wheel_speed"][0])
    after = np.array(after)
    assert after.max() / ref - 1 < 0.10
    assert abs(after[-100:].mean() / ref - 1) < 0.005  # and it settles on the reference


def test_motor_torque_stays_in_the_torque_speed_envelope():
    """Every tick, the torque obeys the limits at the speed it was computed from."""
    n = 4
    poses = np.array([[0, 0, 0], [0.5, 0, math.pi], [0, 0.5, 0], [0.5, 0.5, math.pi]])
    built = build_model(poses=poses, informed=np.zeros(n, bool), robots=[TB3] * n,
                        workspace_radius_m=1.0)  # small arena: pushing, walls
    plant = MujocoPlant(built=built, control_dt_s=0.002)
    rng = np.random.default_rng(3)
    prev_speed = plant.record()["wheel_speed"]
    at_limit = 0
    for k in range(1500):
        if k % 25 == 0:
            cmd = np.stack([rng.uniform(-0.4, 0.4, n), rng.uniform(-6, 6, n)], axis=1)
        plant.step(cmd)
        rec = plant.record()
        lo, hi = torque_limits(prev_speed, TB3.stall_torque_nm, TB3.no_load_speed_radps)
        assert np.all(rec["torque"] <= hi + 1e-12) and np.all(rec["torque"] >= lo - 1e-12)
        at_limit += int(np.sum(np.isclose(rec["torque"], hi) | np.isclose(rec["torque"], lo)))
        prev_speed = rec["wheel_speed"]
    assert at_limit > 100  # the limits were exercised


# ----------------------------------------------------------------------------- robot motion


@pytest.mark.parametrize("v", [0.05, 0.15])
def test_straight_driving_matches_v(v):
    """Measured error: -0.003 % (0.05 m/s), -0.003 % (0.15 m/s) once r_eff is calibrated;
    -0.56 % with the collider radius."""
    plant = MujocoPlant(built=one_robot(), control_dt_s=0.05)
    poses = drive(plant, [v, 0.0], 4.0)[20:, 0]  # after 1 s
    speed, yaw_rate = path_rates(poses, plant.control_dt_s)
    assert speed == pytest.approx(v, rel=0.01)
    assert abs(yaw_rate) < 1e-3
    assert abs(poses[-1, 1]) < 1e-3  # kept its line


@pytest.mark.parametrize("omega", [1.0, -2.0])
def test_spinning_in_place_matches_omega(omega):
    """Measured error: +0.002 % at 1 rad/s, +0.009 % at 2 rad/s."""
    plant = MujocoPlant(built=one_robot(), control_dt_s=0.05)
    poses = drive(plant, [0.0, omega], 3.0)[20:, 0]
    _, yaw_rate = path_rates(poses, plant.control_dt_s)
    assert yaw_rate == pytest.approx(omega, rel=0.01)
    assert np.max(np.hypot(poses[:, 0], poses[:, 1])) < 0.01  # stayed in place


def test_saturated_command_keeps_its_curvature():
    """(0.3 m/s, 2 rad/s) needs 13.9 rad/s on the right wheel; scaled to 6 rad/s.

    Measured curvature error: 0.11 %.
    """
    plant = MujocoPlant(built=one_robot(), control_dt_s=0.05)
    cmd = [0.3, 2.0]
    poses = drive(plant, cmd, 5.0)[20:, 0]
    assert plant.driver.saturation[0] < 0.5
    speed, yaw_rate = path_rates(poses, plant.control_dt_s)
    assert speed < 0.2  # really saturated
    curvature = yaw_rate / speed
    assert curvature == pytest.approx(cmd[1] / cmd[0], rel=0.01)
    # the same from the geometry: radius of the circle through the trajectory
    xy = poses[:, :2]
    a = np.c_[2 * xy, np.ones(len(xy))]
    cx, cy, c = np.linalg.lstsq(a, np.sum(xy**2, axis=1), rcond=None)[0]
    radius = math.sqrt(c + cx**2 + cy**2)
    assert 1 / radius == pytest.approx(cmd[1] / cmd[0], rel=0.01)


def test_pose_and_record_shapes():
    n = 3
    poses = np.array([[0, 0, 3.0], [1, 0, -3.0], [0, 1, math.pi]])
    built = build_model(poses=poses, informed=[True, False, False], robots=[TB3] * n,
                        workspace_radius_m=5.0)
    plant = MujocoPlant(built=built, control_dt_s=0.05)
    pose = plant.pose()
    assert pose.shape == (n, 3)
    np.testing.assert_allclose(pose[:, :2], poses[:, :2], atol=1e-9)
    np.testing.assert_allclose(pose[:, 2], [3.0, -3.0, math.pi], atol=1e-5)
    assert np.all((pose[:, 2] > -math.pi) & (pose[:, 2] <= math.pi))
    shapes = {"wheel_ref": (n, 2), "wheel_speed": (n, 2), "wheel_speed_estimate": (n, 2),
              "torque": (n, 2), "slip": (n, 2), "contact_force": (n, n), "wall_force": (n,),
              "qpos": (plant.model.nq,)}
    for _ in range(3):
        plant.step(np.array([[0.1, 1.0]] * n))
        rec = plant.record()
        assert {k: v.shape for k, v in rec.items()} == shapes
    assert plant.time_s == pytest.approx(0.15)


# ----------------------------------------------------------------------------- contacts, slip


def test_robots_pushing_each_other_report_contact_force_and_slip():
    poses = np.array([[-0.15, 0, 0], [0.15, 0, math.pi]])  # facing each other, 0.1 m gap
    built = build_model(poses=poses, informed=[True, False], robots=[TB3] * 2,
                        workspace_radius_m=5.0)
    plant = MujocoPlant(built=built, control_dt_s=0.05)
    rec = plant.record()
    assert not rec["contact_force"].any()
    drive(plant, [[0.15, 0.0], [0.15, 0.0]], 2.0)
    rec = plant.record()
    force = rec["contact_force"]
    np.testing.assert_allclose(force, force.T)
    assert np.all(np.diag(force) == 0)
    assert force[0, 1] > 1.0  # N: they push
    gap = np.hypot(*(plant.pose()[0, :2] - plant.pose()[1, :2]))
    assert gap == pytest.approx(0.2, abs=0.005)  # bodies touch at two body radii
    # both stand still while their wheels turn at the reference: drive slip ~ +1
    assert np.all(rec["slip"] > 0.9)


def test_wall_stops_a_robot():
    built = build_model(poses=np.array([[0.5, 0, 0]]), informed=[True], robots=[TB3],
                        workspace_radius_m=1.0)
    plant = MujocoPlant(built=built, control_dt_s=0.05)
    drive(plant, [0.15, 0.0], 3.0)
    assert plant.pose()[0, 0] == pytest.approx(1.0 - TB3.body_radius_m, abs=0.005)
    assert plant.record()["wall_force"][0] > 1.0


def test_rolling_wheels_do_not_slip():
    plant = MujocoPlant(built=one_robot(), control_dt_s=0.05)
    drive(plant, [0.1, 0.5], 1.0)
    assert np.max(np.abs(plant.record()["slip"])) < 0.01


# ----------------------------------------------------------------------------- faults


def test_nan_state_raises_with_the_time_and_keeps_the_last_good_state(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warning to ./MUJOCO_LOG.TXT
    plant = MujocoPlant(built=one_robot(), control_dt_s=0.05)
    drive(plant, [0.1, 0.3], 0.5)
    t_good = plant.time_s
    pose_good = plant.pose()
    plant.data.qvel[plant.built.wheel_qvel_adr[0, 0]] = np.nan
    with pytest.raises(SimulationError, match="mjWARN_BADQVEL") as info:
        plant.step(np.array([[0.1, 0.3]]))
    assert info.value.time_s == pytest.approx(t_good)
    assert f"t = {t_good:.4f} s" in str(info.value)
    assert plant.last_good_state.time_s == pytest.approx(t_good)
    assert plant.time_s == pytest.approx(t_good)
    np.testing.assert_array_equal(plant.pose(), pose_good)
    assert np.all(np.isfinite(plant.last_good_state.qvel))
    with pytest.raises(SimulationError, match="call reset"):
        plant.step(np.array([[0.1, 0.3]]))
    plant.reset()
    assert plant.time_s == 0.0
    plant.step(np.array([[0.1, 0.3]]))


def test_non_finite_command_raises():
    plant = MujocoPlant(built=one_robot(), control_dt_s=0.05)
    drive(plant, [0.1, 0.0], 0.1)
    with pytest.raises(SimulationError, match="non-finite command") as info:
        plant.step(np.array([[np.inf, 0.0]]))
    assert info.value.time_s == pytest.approx(0.1)
    with pytest.raises(ScenarioError, match=r"cmd: must have shape \(1, 2\)"):
        plant.step(np.zeros(2))


# ----------------------------------------------------------------------------- determinism


def _run(seed: int) -> tuple[np.ndarray, np.ndarray]:
    n = 3
    poses = np.array([[0, 0, 0], [0.5, 0.1, 2.0], [-0.4, 0.3, -1.0]])
    built = build_model(poses=poses, informed=[True, False, False], robots=[TB3] * n,
                        workspace_radius_m=2.0)
    plant = MujocoPlant(built=built, control_dt_s=0.05)
    rng = np.random.default_rng(seed)
    traj, torques = [], []
    for _ in range(30):
        plant.step(np.stack([rng.uniform(-0.2, 0.2, n), rng.uniform(-2, 2, n)], axis=1))
        traj.append(plant.pose())
        torques.append(plant.record()["torque"])
    return np.array(traj), np.array(torques)


def test_two_runs_with_one_seed_are_bit_identical():
    a, ta = _run(5)
    b, tb = _run(5)
    assert np.array_equal(a, b) and np.array_equal(ta, tb)
    c, _ = _run(6)
    assert not np.array_equal(a, c)


def test_reset_replays_bit_identically():
    plant = MujocoPlant(built=one_robot(), control_dt_s=0.05)
    first = drive(plant, [0.12, 0.7], 1.0)
    plant.reset()
    assert plant.time_s == 0.0
    np.testing.assert_array_equal(plant.pose(), plant.built.initial_poses)
    assert np.array_equal(drive(plant, [0.12, 0.7], 1.0), first)
