"""Acceptance tests of the MuJoCo plant (rendezvous.sim.plants.mujoco): real physics, no mocks.

Measured numbers (mujoco 4.0.1, default TurtleBot3 Burger preset, 4096-count encoders,
physics = motor dt = 2 ms) are quoted next to each bound.
"""

from __future__ import annotations

import dataclasses
import math
import re
import signal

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


# ----------------------------------------------------------------------------- numpy loop
# (fast_path=False: the reference loop; the compiled twin is pinned to it in test_fast_path)


def _forces_by_mujoco(plant: MujocoPlant) -> tuple[np.ndarray, np.ndarray]:
    """(N, N) robot-robot and (N,) robot-wall normal forces now: |mj_contactForce[0]| summed
    over MuJoCo's contact list, sorted by the builder's body-collider and wall geom ids."""
    b, d, n = plant.built, plant.data, plant.n_robots
    robot_of = {int(g): i for i, g in enumerate(b.body_geom_ids)}
    walls = {int(g) for g in b.wall_geom_ids}
    pair, wall, f6 = np.zeros((n, n)), np.zeros(n), np.zeros(6)
    for c in range(d.ncon):
        g1, g2 = (int(g) for g in d.contact.geom[c])
        mujoco.mj_contactForce(plant.model, d, c, f6)
        if g1 in robot_of and g2 in robot_of:
            i, j = robot_of[g1], robot_of[g2]
            pair[i, j] += abs(f6[0])
            pair[j, i] += abs(f6[0])
        elif g1 in robot_of and g2 in walls:
            wall[robot_of[g1]] += abs(f6[0])
        elif g2 in robot_of and g1 in walls:
            wall[robot_of[g2]] += abs(f6[0])
    return pair, wall


_SPREAD3 = np.array([[0.5, 0.0, 0.0], [0.0, 0.0, 0.0], [-0.5, 0.0, 0.0]])
# robot 0 pressed 5 mm into the wall ring (R_w = 1.25 m) and touched by robot 1 (west) and
# robot 2 (at 100 deg); robots 1 and 2 are 0.25 m apart (no contact): pairs (0, 1), (0, 2)
_A100 = math.radians(100.0)
_WALL = 1.25
_TOUCH3 = np.array([[_WALL - 0.095, 0.0, 0.4], [_WALL - 0.293, 0.0, 2.0],
                    [_WALL - 0.095 + 0.198 * math.cos(_A100), 0.198 * math.sin(_A100), -1.1]])


def _touching_plant(physics_steps: int) -> MujocoPlant:
    built = build_model(poses=_SPREAD3, informed=[True, False, False], robots=[TB3] * 3,
                        workspace_radius_m=_WALL)
    plant = MujocoPlant(built=built, control_dt_s=0.002 * physics_steps, fast_path=False)
    plant.set_poses(_TOUCH3)
    return plant


def test_numpy_loop_contact_forces_of_robot_0_against_two_robots_and_the_wall():
    """Robot 0 touches the wall and robots 1 and 2 at once: the forces now (before any step
    and after a one-physics-step period) are MuJoCo's, by mj_contactForce, per pair and per
    robot; and a 4-step period's record is the mean of the 4 steps' forces (a twin plant
    stepped one physics step at a time gives those steps, bit for bit)."""
    plant = _touching_plant(1)
    want_pair, want_wall = _forces_by_mujoco(plant)
    assert want_pair[0, 1] > 1.0 and want_pair[0, 2] > 1.0 and want_pair[1, 2] == 0.0
    assert want_wall[0] > 1.0 and not want_wall[1:].any()
    pair, wall = plant.contact_forces()
    np.testing.assert_allclose(pair, want_pair, rtol=1e-12, atol=0)
    np.testing.assert_allclose(wall, want_wall, rtol=1e-12, atol=0)
    rec = plant.record()  # before the first step: the forces now
    np.testing.assert_allclose(rec["contact_force"], want_pair, rtol=1e-12, atol=0)
    np.testing.assert_allclose(rec["wall_force"], want_wall, rtol=1e-12, atol=0)
    cmd = np.array([[0.1, 0.3], [0.2, -0.5], [0.05, 1.0]])
    steps = []
    for _ in range(4):
        plant.step(cmd)
        steps.append(_forces_by_mujoco(plant))
        rec = plant.record()
        np.testing.assert_allclose(rec["contact_force"], steps[-1][0], rtol=1e-12, atol=0)
        np.testing.assert_allclose(rec["wall_force"], steps[-1][1], rtol=1e-12, atol=0)
    period = _touching_plant(4)
    period.step(cmd)
    np.testing.assert_array_equal(period.data.qpos, plant.data.qpos)  # the same 4 steps
    rec = period.record()
    np.testing.assert_allclose(rec["contact_force"], np.mean([s[0] for s in steps], axis=0),
                               rtol=1e-12, atol=0)
    np.testing.assert_allclose(rec["wall_force"], np.mean([s[1] for s in steps], axis=0),
                               rtol=1e-12, atol=0)
    assert rec["wall_force"][0] > 1.0 and rec["contact_force"][0, 2] > 1.0


def _ring(n: int, radius: float) -> np.ndarray:
    ang = 2.0 * math.pi * np.arange(n) / n
    return np.stack([radius * np.cos(ang), radius * np.sin(ang), ang - 0.3], axis=1)


def test_pairwise_forces_stay_sparse_above_the_dense_limit():
    """N = 64 (the limit, rendezvous.sim.plants.base.DENSE_PAIRS_MAX_N): an (N, N) array;
    N = 65: the touching pairs, (K, 2) int32 sorted (0, 1), (0, 2), with MuJoCo's forces
    (robot 0 touched by robots 1 and 2, the rest of a 3.3 m ring apart)."""
    built = build_model(poses=_ring(64, 3.3), informed=np.zeros(64, bool), robots=[TB3] * 64,
                        workspace_radius_m=5.0)
    rec = MujocoPlant(built=built, control_dt_s=0.002, fast_path=False).record()
    assert isinstance(rec["contact_force"], np.ndarray)
    assert rec["contact_force"].shape == (64, 64) and not rec["contact_force"].any()
    poses = _ring(65, 3.3)
    built = build_model(poses=poses, informed=np.zeros(65, bool), robots=[TB3] * 65,
                        workspace_radius_m=5.0)
    plant = MujocoPlant(built=built, control_dt_s=0.002, fast_path=False)
    poses[1] = (3.3 - 0.198, 0.0, 2.0)
    poses[2] = (3.3 + 0.198 * math.cos(_A100), 0.198 * math.sin(_A100), -1.1)
    plant.set_poses(poses)
    plant.step(np.zeros((65, 2)))
    pv = plant.record()["contact_force"]
    want, _ = _forces_by_mujoco(plant)
    assert pv.n == 65 and pv.pairs.dtype == np.int32
    np.testing.assert_array_equal(pv.pairs, [[0, 1], [0, 2]])
    np.testing.assert_allclose(pv.values, [want[0, 1], want[0, 2]], rtol=1e-12, atol=0)
    assert np.count_nonzero(want) == 4 and want[0, 1] > 1.0 and want[0, 2] > 1.0


def test_numpy_loop_non_finite_state_restores_the_last_good_state():
    """A wheel angle made infinite inside MuJoCo's step (mjcb_control, after MuJoCo's own
    position check, so no warning): the plant names the physics step's start time, and holds
    the last good state: its qpos, its ctrl (the torques then), no warning pending (a
    dm_control Physics sharing the data would raise on one), and pose() reads that state."""
    built = build_model(poses=np.array([[0.3, -0.4, 0.5], [-0.6, 0.2, -2.0]]),
                        informed=[True, False], robots=[TB3] * 2, workspace_radius_m=2.0)
    plant = MujocoPlant(built=built, control_dt_s=0.01, fast_path=False)
    cmd = np.array([[0.12, 0.4], [-0.08, 1.3]])
    drive(plant, cmd, 0.02)
    good = plant.last_good_state
    assert np.all(np.abs(good.ctrl[plant.built.actuator_ids]) > 0.01)
    hinge = int(plant.built.wheel_qpos_adr[1, 0])
    calls = []

    def poison(m, d):
        calls.append(d.time)
        if len(calls) == 3:  # the third physics step of the period
            d.qpos[hinge] = math.inf

    mujoco.set_mjcb_control(poison)
    try:
        with pytest.raises(SimulationError, match=r": non-finite qpos/qvel after the physics "
                                                  r"step from t = 0\.024000 s") as info:
            plant.step(cmd)
    finally:
        mujoco.set_mjcb_control(None)
    assert info.value.time_s == pytest.approx(0.024, abs=1e-12)
    assert plant.time_s == good.time_s == pytest.approx(0.02, abs=1e-12)
    np.testing.assert_array_equal(plant.data.qpos, good.qpos)
    np.testing.assert_array_equal(plant.data.ctrl, good.ctrl)
    assert not plant.data.warning.number.any()
    q = good.qpos[plant.built.free_qpos_adr[:, None] + np.arange(7)]
    yaw = 2.0 * np.arctan2(q[:, 6], q[:, 3])  # near-planar: roll, pitch ~ 0
    np.testing.assert_allclose(plant.pose(), np.c_[q[:, :2], np.angle(np.exp(1j * yaw))],
                               atol=1e-6)


def test_numpy_loop_reports_every_warning_pending_after_a_step():
    """Two MuJoCo warning counters set (mjWARN_INERTIA, mjWARN_CNSTRFULL, with their counts
    and infos): the message lists both in MuJoCo's order, then the counters are cleared."""
    built = build_model(poses=_SPREAD3, informed=[True, False, False], robots=[TB3] * 3,
                        workspace_radius_m=2.0)
    plant = MujocoPlant(built=built, control_dt_s=0.004, fast_path=False)
    plant.step(np.zeros((3, 2)))
    w = plant.data.warning
    for name, count, info in (("mjWARN_INERTIA", 2, 7), ("mjWARN_CNSTRFULL", 3, 11)):
        k = int(getattr(mujoco.mjtWarning, name))
        w.number[k], w.lastinfo[k] = count, info
    want = ("MuJoCo warning mjWARN_INERTIA (count 2, info 7), mjWARN_CNSTRFULL (count 3, "
            "info 11) in the physics step from t = 0.004000 s")
    with pytest.raises(SimulationError, match=": " + re.escape(want)):
        plant.step(np.zeros((3, 2)))
    assert not plant.data.warning.number.any()


def test_bad_command_names_its_robot_and_a_robot_outside_the_arena_is_a_fault():
    """Robot index 2 (not 0), the NaN in its omega (column 1, not its robot index): named;
    None is no number (NaN). A robot set beyond R_w: the step faults naming it and the time
    the control step started, and the plant holds the state before that step."""
    built = build_model(poses=_SPREAD3, informed=[True, False, False], robots=[TB3] * 3,
                        workspace_radius_m=1.25, names=["ada", "bo", "cy"])
    plant = MujocoPlant(built=built, control_dt_s=0.05, fast_path=False)
    with pytest.raises(SimulationError, match=r": non-finite command for robot cy: "
                                              r"\[0\.05, nan\]"):
        plant.step(np.array([[0.1, 0.2], [0.0, 0.3], [0.05, np.nan]]))
    with pytest.raises(SimulationError, match=r": non-finite command for robot bo: "
                                              r"\[nan, 0\.3\]"):
        plant.step([[0.1, 0.2], [None, 0.3], [0.0, 0.0]])
    drive(plant, np.zeros((3, 2)), 0.1)
    outside = np.array([[0.5, 0.0, 0.0], [0.3, 1.45, 0.7], [-0.5, 0.0, 0.0]])
    plant.set_poses(outside)
    with pytest.raises(SimulationError, match=r": robot bo left the arena: \|p\| = 1\.48\d m "
                                              r"> R_w = 1\.25 m in the control step from "
                                              r"t = 0\.100000 s") as info:
        plant.step(np.zeros((3, 2)))
    assert info.value.time_s == pytest.approx(0.1, abs=1e-12)
    assert plant.time_s == plant.last_good_state.time_s == pytest.approx(0.1, abs=1e-12)
    np.testing.assert_allclose(plant.pose(), outside, atol=1e-12)


def test_set_poses_levels_the_robots_at_the_models_height_and_checks_its_input():
    """A robot lifted by 43.7 mm, tilted and moving: set_poses puts it at (x, y) with the
    model's height, the yaw quaternion (cos theta/2, 0, 0, sin theta/2), at rest."""
    built = build_model(poses=_SPREAD3, informed=[True, False, False], robots=[TB3] * 3,
                        workspace_radius_m=2.0)
    plant = MujocoPlant(built=built, control_dt_s=0.05, fast_path=False)
    adr = plant.built.free_qpos_adr
    vadr = plant.built.free_qvel_adr
    quat = np.array([0.9, 0.2, -0.3, 0.25])
    plant.data.qpos[adr[1] + 2] += 0.0437
    plant.data.qpos[adr[1] + 3:adr[1] + 7] = quat / np.linalg.norm(quat)
    plant.data.qvel[vadr[1]:vadr[1] + 6] = [0.1, -0.2, 0.3, 0.4, -0.5, 0.6]
    poses = np.array([[0.4, 0.3, 1.2], [-0.2, 0.6, -2.5], [-0.5, -0.45, 3.0]])
    plant.set_poses(poses)
    for i, (x, y, th) in enumerate(poses):
        want = [x, y, plant.model.qpos0[adr[i] + 2], math.cos(th / 2), 0.0, 0.0,
                math.sin(th / 2)]
        assert plant.data.qpos[adr[i]:adr[i] + 7].tolist() == want
        assert not plant.data.qvel[vadr[i]:vadr[i] + 6].any()
    assert plant.last_good_state.qpos.tolist() == plant.data.qpos.tolist()
    for bad in (poses[:2], poses[:, :2], np.where(poses == 0.3, np.nan, poses),
                [[0.4, 0.3, 1.2], [-0.2, None, -2.5], [-0.5, -0.45, 3.0]]):
        with pytest.raises(ScenarioError, match=r"^poses: must be finite with shape \(3, 3\)"):
            plant.set_poses(bad)


def test_numpy_loop_jams_each_stuck_wheel_at_the_first_physics_step_at_its_time():
    """Physics = control step 2 ms. Robot 2's right wheel at t = 2e-12 s (within the
    1e-9 dt tolerance of t = 0): jammed in the step from t = 0; robot 0's left wheel at
    t = 10.0003 ms: not in the step from 10 ms, jammed in the step from 12 ms (and only
    those two wheels, each once: the second jam comes after the first)."""
    built = build_model(poses=_SPREAD3, informed=[True, False, False], robots=[TB3] * 3,
                        workspace_radius_m=2.0)
    tol = 1e-9 * 0.002
    plant = MujocoPlant(built=built, control_dt_s=0.002, fast_path=False,
                        stuck_wheels=[(0, 0, 0.0100003), (2, 1, tol)])
    arm = plant.model.dof_armature
    dof = plant.built.wheel_dof_adr
    nominal = arm[dof].copy()
    cmd = np.full((3, 2), 0.1)

    def jammed():
        return arm[dof] == 1e6

    def timeout(*_):
        raise TimeoutError("the stuck wheels' loop did not end")

    old = signal.signal(signal.SIGALRM, timeout)
    signal.setitimer(signal.ITIMER_REAL, 30.0)
    try:
        plant.step(cmd)
        assert jammed().tolist() == [[False, False], [False, False], [False, True]]
        assert plant.data.qvel[plant.built.wheel_qvel_adr[2, 1]] == pytest.approx(0, abs=1e-6)
        for _ in range(5):  # the steps from 2, 4, 6, 8, 10 ms
            plant.step(cmd)
        assert jammed().tolist() == [[False, False], [False, False], [False, True]]
        plant.step(cmd)  # from 12 ms
        assert jammed().tolist() == [[True, False], [False, False], [False, True]]
        np.testing.assert_array_equal(arm[dof][~jammed()], nominal[~jammed()])
        for _ in range(3):
            plant.step(cmd)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, old)


def test_jam_ahead_says_whether_a_wheel_jams_in_the_next_control_period():
    """Physics 2 ms, motor 4 ms (m = 2), control 20 ms (k = 5, so k / m x dt = 5 ms is not
    the period). Jams at 13 ms (in the first period) and at 40.0001 ms (just after the
    second period's end: it jams in the step from 42 ms, in the third period)."""
    built = build_model(poses=_SPREAD3, informed=[True, False, False], robots=[TB3] * 3,
                        workspace_radius_m=2.0)
    plant = MujocoPlant(built=built, control_dt_s=0.02, motor_dt_s=0.004,
                        stuck_wheels=[(2, 0, 0.013), (1, 1, 0.0400001)])
    dof = plant.built.wheel_dof_adr
    cmd = np.full((3, 2), 0.1)
    answers, jams = [], []
    for _ in range(4):
        answers.append(plant.jam_ahead())
        plant.step(cmd)
        jams.append(np.argwhere(plant.model.dof_armature[dof] == 1e6).tolist())
    assert answers == [True, False, True, False]
    assert jams == [[[2, 0]], [[2, 0]], [[1, 1], [2, 0]], [[1, 1], [2, 0]]]


@pytest.mark.parametrize("fast_path", [False, True])
def test_a_wheel_exactly_on_a_patch_edge_is_off_the_patch(fast_path):
    """The patch is the open disk d < r: the left wheel's centre at exactly d^2 = r^2
    (r = 0.375 m, dx = r, dy = 0 in floating point) keeps the nominal mu, on both paths;
    the right wheel, at a small patch's centre, gets that patch's mu."""
    pose = np.array([[0.5, -0.25, 0.0]])
    probe = MujocoPlant(built=build_model(poses=pose, informed=[True], robots=[TB3],
                                          workspace_radius_m=2.0), control_dt_s=0.002)
    (left, right) = probe.data.xpos[probe.built.wheel_body_ids[0]][:, :2]
    r = 0.375
    patches = [(left[0] - r, left[1], r, 0.07), (right[0], right[1], 0.045, 0.13)]
    built = build_model(poses=pose, informed=[True], robots=[TB3], workspace_radius_m=2.0,
                        patches=patches)
    plant = MujocoPlant(built=built, control_dt_s=0.002, fast_path=fast_path)
    xy = plant.data.xpos[plant.built.wheel_body_ids[0]][:, :2]
    assert (xy[0, 0] - patches[0][0]) ** 2 + (xy[0, 1] - patches[0][1]) ** 2 == r ** 2
    nominal = plant.wheel_mu()[0, 0]
    assert nominal not in (0.07, 0.13)
    plant.step(np.zeros((1, 2)))
    assert plant.wheel_mu().tolist() == [[nominal, 0.13]]


def test_wall_force_counts_the_wall_ring_only():
    """A scene with one more static block (a box the body colliders hit, not part of the
    wall ring): robot 1 pressed against it, robot 0 against the wall in the same step. The
    block's push is neither a wall force nor a pair force."""
    built = build_model(poses=_SPREAD3, informed=[True, False, False], robots=[TB3] * 3,
                        workspace_radius_m=_WALL)
    spec = mujoco.MjSpec.from_string(built.xml)
    block = spec.worldbody.add_geom()
    block.name = "block"
    block.type = mujoco.mjtGeom.mjGEOM_BOX
    block.size = [0.05, 0.2, 0.15]
    block.pos = [0.0, 0.655, 0.15]  # its face at y = 0.605
    block.contype, block.conaffinity = 0, 2
    plant = MujocoPlant(built=built, model=spec.compile(), control_dt_s=0.002, fast_path=False)
    plant.set_poses(np.array([[_WALL - 0.095, 0.0, 0.4], [0.0, 0.51, 2.0], [-0.5, -0.3, -1.1]]))
    block_id = mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_GEOM, "block")
    plant.step(np.zeros((3, 2)))
    f6, on_block = np.zeros(6), 0.0
    for c in range(plant.data.ncon):
        if block_id in plant.data.contact.geom[c]:
            mujoco.mj_contactForce(plant.model, plant.data, c, f6)
            on_block += abs(f6[0])
    assert on_block > 1.0
    want_pair, want_wall = _forces_by_mujoco(plant)
    assert want_wall[0] > 1.0 and not want_pair.any()
    rec = plant.record()
    np.testing.assert_allclose(rec["wall_force"], want_wall, rtol=1e-12, atol=0)
    assert not rec["contact_force"].any()


@pytest.mark.parametrize("fast_path", [False, True])
def test_effort_integrates_each_wheels_squared_torque_over_the_motor_ticks(fast_path):
    """One motor tick per control step (2 ms): each step adds (tau_L^2 + tau_R^2) dt per
    robot, with the torques the tick applied (MuJoCo's ctrl), turning robots so that the
    two wheels' torques differ; reset() starts the integral again."""
    built = build_model(poses=_SPREAD3, informed=[True, False, False], robots=[TB3] * 3,
                        workspace_radius_m=2.0)
    plant = MujocoPlant(built=built, control_dt_s=0.002, fast_path=fast_path)
    cmd = np.array([[0.05, 0.4], [-0.03, -0.3], [0.02, 0.8]])
    act = plant.built.actuator_ids  # (N, 2): left, right
    want, differ = np.zeros(3), np.zeros(3, bool)
    for _ in range(40):
        plant.step(cmd)
        tau = plant.data.ctrl[act]
        differ |= np.abs(np.abs(tau[:, 0]) - np.abs(tau[:, 1])) > 1e-3
        want = want + (tau[:, 0] ** 2 + tau[:, 1] ** 2) * 0.002
        np.testing.assert_allclose(plant.effort(), want, rtol=1e-12, atol=0)
    assert differ.all() and np.all(want > 0.0)
    plant.reset()
    assert not plant.effort().any()


def test_a_periods_contact_forces_are_the_mean_over_its_physics_steps_with_two_per_tick():
    """Motor tick 4 ms = 2 physics steps (m = 2), control 8 ms (k = 2): the numpy loop's
    record is the mean over the period's k m = 4 physics steps, as the compiled period
    (written separately, in numba) computes it, and the mean of a twin's two 4 ms periods."""
    def plant(control_dt_s, fast_path=False):
        built = build_model(poses=_SPREAD3, informed=[True, False, False], robots=[TB3] * 3,
                            workspace_radius_m=_WALL)
        p = MujocoPlant(built=built, control_dt_s=control_dt_s, motor_dt_s=0.004,
                        fast_path=fast_path)
        p.set_poses(_TOUCH3)
        return p

    cmd = np.array([[0.1, 0.3], [0.2, -0.5], [0.05, 1.0]])
    whole, fast, twin = plant(0.008), plant(0.008, fast_path=True), plant(0.004)
    whole.step(cmd)
    fast.step(cmd)
    halves = []
    for _ in range(2):
        twin.step(cmd)
        halves.append(twin.record())
    np.testing.assert_array_equal(whole.data.qpos, twin.data.qpos)  # the same 4 steps
    np.testing.assert_array_equal(whole.data.qpos, fast.data.qpos)
    rec, ref = whole.record(), fast.record()
    for key in ("contact_force", "wall_force"):
        np.testing.assert_allclose(rec[key], ref[key], rtol=1e-12, atol=0)
        np.testing.assert_allclose(rec[key], 0.5 * (halves[0][key] + halves[1][key]),
                                   rtol=1e-12, atol=0)
    assert rec["wall_force"][0] > 1.0 and rec["contact_force"][0, 1] > 1.0
