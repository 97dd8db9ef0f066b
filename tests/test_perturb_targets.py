"""Each perturbation and fault parameter, its own effect on exactly what it names.

Every value is checked against a hand computation on the MuJoCo model and data (geom
friction, actuator ctrlrange, geom sizes, body positions, masses, the driver's torque
for a saturated command), on the noise drawn (sample standard deviations within a
bound derived from n), or on exact shifts (delays). Values are chosen so that a wrong
formula gives another answer: no scale of 1, no radius of 1 m, no two parameters
equal, a robot's mu that is not 1, robots named that are neither all nor the first.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rendezvous.core.kinematics import wrap_angle
from rendezvous.run.loop import make_plant
from rendezvous.run.pipeline import Pipeline
from rendezvous.scenario import load_scenario
from rendezvous.scenario.perturb import substream

STALL_NM, NO_LOAD_RADPS, WHEEL_MAX_RADPS = 1.5, 6.387905062299246, 6.0
WHEEL_R_M, TRACK_M = 0.033, 0.16


def mujoco_sc(*overrides, seed=None):
    sc = load_scenario("paper", overrides=["duration_s=1.0", *overrides], seed=seed)
    return sc.for_backend("mujoco")


def plant_of(*overrides, fast_path=True, seed=None):
    sc = mujoco_sc(*overrides, seed=seed)
    return sc, make_plant(sc, "mujoco", rng=np.random.default_rng(sc.seed), fast_path=fast_path)


def sample_std_bound(n: int) -> float:
    """5 sigma of the relative error of a sample std of n normal draws (sd ~ 1/sqrt(2n))."""
    return 5.0 / math.sqrt(2.0 * n)


# ----------------------------------------------------------------------------- friction


def test_wheel_mu_scale_reaches_exactly_the_named_robots():
    """mu 0.8 (not 1: a scale written over mu would give 0.4), x 0.4 on f1 and f4 only."""
    sc, plant = plant_of("robot.wheel_friction=0.8", "perturbations.friction.wheel_mu_scale=0.4",
                         "perturbations.friction.robots=['f1', 'f4']")
    mu = plant.model.geom_friction[plant.built.wheel_geom_ids, 0]  # (N, 2)
    want = np.array([0.8, 0.32, 0.8, 0.8, 0.32, 0.8])
    np.testing.assert_allclose(mu, np.repeat(want[:, None], 2, axis=1), rtol=1e-12)
    # the contact uses it (the floor's mu is kept at or below every wheel's)
    assert plant.model.geom_friction[plant.built.floor_geom_id, 0] <= 0.32


def test_wheel_mu_spread_multiplies_every_robot_by_its_own_draw():
    """Spread 0.3 on top of a scale 0.5 on f2: mu_i = 0.8 x (0.5 on f2) x U_i(0.7, 1.3),
    U drawn from the run's ``friction`` sub-stream, one per robot."""
    sc, plant = plant_of("robot.wheel_friction=0.8", "perturbations.friction.wheel_mu_scale=0.5",
                         "perturbations.friction.robots=['f2']",
                         "perturbations.friction.wheel_mu_spread=0.3", seed=11)
    mu = plant.model.geom_friction[plant.built.wheel_geom_ids, 0]
    u = substream(np.random.default_rng(11), "friction").uniform(0.7, 1.3, sc.n)
    scale = np.array([1.0, 1.0, 0.5, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(mu[:, 0], 0.8 * scale * u, rtol=2e-6)  # 6 digits in the XML
    np.testing.assert_array_equal(mu[:, 0], mu[:, 1])


def _place(plant, sc, moves: dict[int, tuple[float, float, float]]):
    poses = np.array([[r.x_m, r.y_m, r.theta_rad] for r in sc.robots])
    for i, p in moves.items():
        poses[i] = p
    plant.set_poses(poses)


@pytest.mark.parametrize("fast_path", [True, False])
def test_floor_patch_lowers_mu_exactly_on_wheels_within_its_radius(fast_path):
    """Two patches, radius 0.45 m and 1.3 m (one below 1 m, one above, so r, r^2 and
    sqrt(r) all differ), centres with x != y. f1 stands with its right wheel 0.39 m from
    patch A's centre (in) and its left wheel 0.55 m (out); f2 with its left wheel 1.25 m
    from patch B's (in) and its right wheel 1.41 m (out)."""
    a, b = (3.1, -2.4, 0.45, 0.07), (-4.2, 5.6, 1.3, 0.11)
    patches = ", ".join(f"{{x_m={x}, y_m={y}, radius_m={r}, mu={m}}}" for x, y, r, m in (a, b))
    sc, plant = plant_of("robot.wheel_friction=0.9",
                         f"perturbations.friction.patches=[{patches}]", fast_path=fast_path)
    # theta = 0: the left wheel sits at +0.08 m in y; theta = pi/2: the left wheel at -0.08 in x
    _place(plant, sc, {1: (a[0], a[1] + 0.47, 0.0), 2: (b[0] + 1.33, b[1], math.pi / 2)})
    xy = plant.data.xpos[plant.built.wheel_body_ids][..., :2]
    d_a = np.hypot(*(xy[1] - a[:2]).T)
    d_b = np.hypot(*(xy[2] - b[:2]).T)
    np.testing.assert_allclose(d_a, [0.55, 0.39], atol=1e-9)  # left, right
    np.testing.assert_allclose(d_b, [1.25, 1.41], atol=1e-9)
    plant.step(np.zeros((sc.n, 2)))
    mu = plant.wheel_mu()
    assert mu[1].tolist() == [0.9, 0.07]
    assert mu[2].tolist() == [0.11, 0.9]
    assert np.all(mu[[0, 3, 4, 5]] == 0.9)


# ----------------------------------------------------------------------------- motor


def _first_torque(plant, sc, cmd):
    """The driver's torque (N, 2) on its first tick from rest for the command (v, omega)."""
    drv = plant.driver
    drv.reset()
    drv.set_command(np.tile(cmd, (sc.n, 1)))
    return drv.step(wheel_angle_rad=np.zeros((sc.n, 2)), wheel_speed_radps=np.zeros((sc.n, 2)))


def test_motor_scales_and_the_torque_limit_reach_exactly_the_named_robots():
    """Stall torque x 0.6, torque limit 0.3 of it, no-load speed x 1.7, wheel-speed limit
    x 0.7, on f2 and f5 only: their ctrlrange is +-0.9 N m, a saturated command from rest
    gets 0.3 x 0.9 = 0.27 N m (not 0.3 x 1.5, the believed stall torque), their wheel
    references stop at 4.2 rad/s; the other robots keep 1.5 N m and 6 rad/s."""
    sc, plant = plant_of("perturbations.motor.stall_torque_scale=0.6",
                         "perturbations.motor.torque_limit_scale=0.3",
                         "perturbations.motor.no_load_speed_scale=1.7",
                         "perturbations.motor.wheel_speed_limit_scale=0.7",
                         "perturbations.motor.robots=['f2', 'f5']")
    named = np.array([False, False, True, False, False, True])
    hi = plant.model.actuator_ctrlrange[plant.built.actuator_ids][..., 1]  # (N, 2)
    np.testing.assert_allclose(hi, np.where(named, 0.6 * STALL_NM, STALL_NM)[:, None]
                               * np.ones(2), rtol=1e-12)
    lo = plant.model.actuator_ctrlrange[plant.built.actuator_ids][..., 0]
    np.testing.assert_allclose(lo, -hi, rtol=0)
    tau = _first_torque(plant, sc, [0.2, 0.0])
    np.testing.assert_allclose(np.abs(tau), np.where(named, 0.27, STALL_NM)[:, None]
                               * np.ones(2), rtol=1e-9)
    plant.driver.set_command(np.tile([10.0, 0.0], (sc.n, 1)))
    np.testing.assert_allclose(plant.driver.wheel_target.max(axis=1),
                               np.where(named, 0.7 * WHEEL_MAX_RADPS, WHEEL_MAX_RADPS), rtol=1e-12)
    # the torque-speed line: at the no-load speed the line gives 0 torque; x 1.7 on f2, f5
    drv = plant.driver
    drv.reset()
    drv.set_command(np.tile([0.2, 0.0], (sc.n, 1)))
    w = np.full((sc.n, 2), NO_LOAD_RADPS)
    tau = drv.step(wheel_angle_rad=np.zeros((sc.n, 2)), wheel_speed_radps=w)
    # unnamed: at their no-load speed the line allows no drive torque (only braking, <= 0);
    # named: the line reaches 0 at 1.7 x, so at 1 x it still allows 0.9 (1 - 1/1.7) > 0
    assert np.all(tau[~named] <= 1e-12)
    np.testing.assert_allclose(np.abs(tau[named]), 0.27, rtol=1e-9)  # the limit binds first


def test_torque_limit_alone_applies_to_every_robot():
    sc, plant = plant_of("perturbations.motor.torque_limit_scale=0.35")
    tau = _first_torque(plant, sc, [0.2, 0.0])
    np.testing.assert_allclose(np.abs(tau), 0.35 * STALL_NM, rtol=1e-9)


# ----------------------------------------------------------------------------- mismatch


def test_geometry_mismatch_on_one_robot_and_the_driver_keeps_its_belief():
    """f3's true wheel radius is 1.2 x 0.033 m and its track 0.85 x 0.16 m; the driver maps
    (v, omega) = (0.1, 0.9) with what it believes: the measured rolling radius / 1.2
    and a track of 0.16 m, (v -+ omega 0.16 / 2) / r, by hand."""
    sc, plant = plant_of("perturbations.mismatch.wheel_radius_scale=1.2",
                         "perturbations.mismatch.track_scale=0.85",
                         "perturbations.mismatch.robots=['f3']")
    b, m = plant.built, plant.model
    radius = m.geom_size[b.wheel_geom_ids, 0]
    want_r = np.where(np.arange(sc.n) == 3, 1.2 * WHEEL_R_M, WHEEL_R_M)
    np.testing.assert_allclose(radius, want_r[:, None] * np.ones(2), rtol=1e-6)
    half_track = m.body_pos[b.wheel_body_ids][..., 1]  # (N, 2): +L/2 left, -L/2 right
    want_half = np.where(np.arange(sc.n) == 3, 0.85 * TRACK_M / 2, TRACK_M / 2)
    np.testing.assert_allclose(half_track[:, 0], want_half, rtol=1e-6)
    np.testing.assert_allclose(half_track[:, 1], -want_half, rtol=1e-6)
    r_eff = plant.rolling_radius_m
    assert r_eff[3] == pytest.approx(1.2 * r_eff[0], rel=2e-3)  # measured on the true wheel
    v, om = 0.1, 0.9
    plant.driver.set_command(np.tile([v, om], (sc.n, 1)))
    believed_r = np.where(np.arange(sc.n) == 3, r_eff / 1.2, r_eff)
    want = np.stack([(v - om * TRACK_M / 2) / believed_r, (v + om * TRACK_M / 2) / believed_r],
                    axis=1)
    np.testing.assert_allclose(plant.driver.wheel_target, want, rtol=1e-12)


# ----------------------------------------------------------------------------- body


def test_mass_and_inertia_scales_reach_exactly_the_named_robots():
    """Mass x 1.7 and inertia x 2.5 on the leader and f3: their robot's total mass is
    1.7 x the others', and the chassis' inertia is 2.5 x what its mass alone gives."""
    sc, plant = plant_of("perturbations.body.mass_scale=1.7",
                         "perturbations.body.inertia_scale=2.5",
                         "perturbations.body.robots=['leader', 'f3']")
    m, ch = plant.model, plant.built.chassis_body_ids
    named = np.array([True, False, False, True, False, False])
    total = m.body_subtreemass[ch]
    np.testing.assert_allclose(total / total[1], np.where(named, 1.7, 1.0), rtol=1e-9)
    chassis_mass = m.body_mass[ch]
    inertia = m.body_inertia[ch]  # (N, 3)
    per_mass = inertia / chassis_mass[:, None]
    np.testing.assert_allclose(per_mass / per_mass[1], np.where(named, 2.5, 1.0)[:, None]
                               * np.ones(3), rtol=1e-6)


# ----------------------------------------------------------------------------- stuck wheel


@pytest.mark.parametrize("fast_path", [True, False])
def test_stuck_right_wheel_jams_that_wheel_only_at_its_time(fast_path):
    sc, plant = plant_of("perturbations.stuck_wheel.robot='f4'",
                         "perturbations.stuck_wheel.wheel='right'",
                         "perturbations.stuck_wheel.time_s=0.1", fast_path=fast_path)
    b, m = plant.built, plant.model
    nominal = m.dof_armature[b.wheel_dof_adr].copy()
    cmd = np.tile([0.15, 0.0], (sc.n, 1))
    while plant.time_s < 0.1 - 1e-9:
        plant.step(cmd)
        assert np.array_equal(m.dof_armature[b.wheel_dof_adr], nominal)
    for _ in range(10):
        plant.step(cmd)
    arm = m.dof_armature[b.wheel_dof_adr]
    jammed = np.zeros((sc.n, 2), dtype=bool)
    jammed[4, 1] = True
    assert np.all(arm[jammed] == 1e6) and np.array_equal(arm[~jammed], nominal[~jammed])
    ws = plant.data.qvel[b.wheel_qvel_adr]
    assert abs(ws[4, 1]) < 1e-3 and abs(ws[4, 0]) > 0.5 and np.all(np.abs(ws[:4]) > 0.5)


# ----------------------------------------------------------------------------- sensing faults


def kin_pipeline(*overrides, seed=3):
    sc = load_scenario("paper", overrides=["duration_s=1.0", *overrides],
                       seed=seed).for_backend("kinematic")
    return sc, Pipeline(sc, rng=np.random.default_rng(sc.seed), policy=None)


def _packed_pose(sc):
    """The paper's team packed within 0.6 m of f1, so every follower senses everyone
    (R = 2 m) whatever noise of ~0.1 m is added."""
    rng = np.random.default_rng(0)
    pose = np.array([[r.x_m, r.y_m, r.theta_rad] for r in sc.robots])
    pose[:, :2] = pose[1, :2] + rng.uniform(-0.3, 0.3, (sc.n, 2))
    return pose


def test_heading_and_position_noise_each_have_their_own_std():
    """Heading noise 0.03 rad and position noise 0.11 m (different on purpose): the sample
    std of each over n draws within 5 sigma (sd of a sample std ~ sigma / sqrt(2n)); the
    measured positions of the pose are exact (noise goes on relative positions)."""
    sc, pipe = kin_pipeline("perturbations.sensing.heading_noise_rad=0.03",
                            "perturbations.sensing.position_noise_m=0.11")
    pose = _packed_pose(sc)
    dh, dp = [], []
    for k in range(400):
        obs = pipe.sense(pose, 0.02 * k)
        assert np.array_equal(obs.pose[:, :2], pose[:, :2])
        dh.append(wrap_angle(obs.pose[:, 2] - pose[:, 2]))
        g = obs.graph
        assert len(g.pairs) == 5 * 5  # every follower senses the 5 others
        dp.append(g.rel - (pose[g.pairs[:, 1], :2] - pose[g.pairs[:, 0], :2]))
    dh, dp = np.concatenate(dh), np.concatenate(dp).reshape(-1)
    assert abs(np.std(dh) / 0.03 - 1.0) < sample_std_bound(dh.size)
    assert abs(np.std(dp) / 0.11 - 1.0) < sample_std_bound(dp.size)
    assert abs(np.mean(dh)) < 5 * 0.03 / math.sqrt(dh.size)
    assert abs(np.mean(dp)) < 5 * 0.11 / math.sqrt(dp.size)


def test_heading_noise_alone_leaves_positions_exact():
    sc, pipe = kin_pipeline("perturbations.sensing.heading_noise_rad=0.2")
    pose = _packed_pose(sc)
    dh = []
    for k in range(300):
        obs = pipe.sense(pose, 0.02 * k)
        assert obs.graph.rel is None  # exact relative positions
        dh.append(wrap_angle(obs.pose[:, 2] - pose[:, 2]))
    dh = np.concatenate(dh)
    assert abs(np.std(dh) / 0.2 - 1.0) < sample_std_bound(dh.size)


def test_dropout_loses_each_measurement_with_its_probability():
    """p = 0.23: over n ordered pairs x steps, the fraction lost within 5 binomial sigma."""
    sc, pipe = kin_pipeline("perturbations.sensing.dropout_probability=0.23")
    pose = _packed_pose(sc)
    seen = 0
    steps = 400
    for k in range(steps):
        seen += len(pipe.sense(pose, 0.02 * k).graph.pairs)
    n = steps * 25
    lost = 1.0 - seen / n
    assert abs(lost - 0.23) < 5 * math.sqrt(0.23 * 0.77 / n)


def test_sensing_delay_is_an_exact_shift_of_the_poses():
    """delay 3: the observation at step k is the pose of step max(k - 3, 0), bit for bit
    (positions, headings and who is sensed)."""
    sc, pipe = kin_pipeline("perturbations.sensing.delay_steps=3")
    base = _packed_pose(sc)
    poses = [base + np.array([0.01 * k, -0.02 * k, 0.03 * k]) for k in range(10)]
    for k, p in enumerate(poses):
        obs = pipe.sense(p, 0.02 * k)
        assert np.array_equal(obs.pose, poses[max(k - 3, 0)])


def test_actuation_delay_is_an_exact_shift_of_the_commands():
    sc, pipe = kin_pipeline("perturbations.actuation.delay_steps=2")
    cmds = [np.full((sc.n, 2), 0.1 * (k + 1)) for k in range(7)]
    out = [pipe.act(c) for c in cmds]
    assert np.all(out[0] == 0) and np.all(out[1] == 0)
    for k in range(2, 7):
        assert np.array_equal(out[k], cmds[k - 2])


def test_plant_figures_by_hand_with_every_scale_at_2_on_one_robot():
    """Every scale at 2 (the top of the mismatch ranges) on f1 alone: f1's model figures
    are twice the scenario's, its driver's no-load speed and wheel limit too, its torque
    clamp 0.3 x its doubled stall torque (0.9 N m); the others keep the scenario's figures.
    With no perturbation, no generator is needed and the robots come back as they are."""
    from rendezvous.scenario.perturb import (
        Perturbations,
        parse_perturbations,
        plant_perturbation,
    )

    sc = load_scenario("paper")
    robots = sc.physics()
    doc = {"motor": {"stall_torque_scale": 2.0, "no_load_speed_scale": 2.0,
                     "wheel_speed_limit_scale": 2.0, "torque_limit_scale": 0.3,
                     "robots": ["f1"]},
           "mismatch": {"wheel_radius_scale": 2.0, "track_scale": 2.0, "robots": ["f1"]},
           "body": {"mass_scale": 2.0, "inertia_scale": 2.0, "robots": ["f1"]},
           "friction": {"wheel_mu_scale": 2.0, "robots": ["f1"]}}
    pert, _ = parse_perturbations(doc, names=[r.name for r in sc.robots],
                                  workspace_radius_m=50.0)
    pp = plant_perturbation(robots, pert)  # no spread: no generator needed
    r0, m1, d1 = robots[0], pp.model_robots[1], pp.driver_robots[1]
    assert (m1.stall_torque_nm, m1.wheel_radius_m, m1.track_m, m1.mass_kg,
            m1.wheel_friction) == (3.0, 0.066, 0.32, 2.0, 2.0)
    assert (d1.no_load_speed_radps, d1.wheel_speed_max_radps) == (2 * NO_LOAD_RADPS, 12.0)
    assert pp.model_robots[0] == r0 and pp.driver_robots[2] == robots[2]
    np.testing.assert_allclose(pp.torque_limit_nm, [1.5, 0.9, 1.5, 1.5, 1.5, 1.5], rtol=1e-12)
    assert pp.inertia_scale.tolist() == [1.0, 2.0, 1.0, 1.0, 1.0, 1.0]
    assert pp.wheel_radius_scale.tolist() == [1.0, 2.0, 1.0, 1.0, 1.0, 1.0]
    assert pp.driver_track_m.tolist() == [0.16] * 6
    none = plant_perturbation(robots, Perturbations())
    assert none.model_robots == robots and none.driver_robots == robots
    assert none.torque_limit_nm is None and none.stuck_wheels == () and none.patches.shape == (0, 4)


def test_substream_is_the_seed_sequence_with_the_names_key_appended():
    """The derivation by hand: the child of the run's SeedSequence whose spawn key gets
    0x5EED0000 + (crc32(name) & 0xFFFF) appended (so one seed gives one noise realization
    across versions: changing it changes every seeded perturbed run)."""
    import zlib

    rng = np.random.default_rng(1234)
    for name in ("friction", "sensing.position", "sensing.heading"):
        key = 0x5EED0000 + (zlib.crc32(name.encode()) & 0xFFFF)
        ss = np.random.SeedSequence(entropy=1234, spawn_key=(key,))
        want = np.random.Generator(np.random.PCG64(ss)).random(4)
        np.testing.assert_array_equal(substream(rng, name).random(4), want)
    assert rng.random() == np.random.default_rng(1234).random()  # rng is not advanced


def test_stuck_wheel_of_robot_0_is_a_stuck_wheel():
    """Robot index 0 (the leader) is a robot, -1 is none."""
    from rendezvous.scenario.perturb import parse_perturbations, plant_perturbation

    sc = load_scenario("paper")
    names = [r.name for r in sc.robots]
    for ref, want in ((0, ((0, 1, 0.5),)), ("leader", ((0, 1, 0.5),)), (-1, ())):
        pert, _ = parse_perturbations(
            {"stuck_wheel": {"robot": ref, "wheel": "right", "time_s": 0.5}}, names=names,
            workspace_radius_m=50.0)
        assert plant_perturbation(sc.physics(), pert).stuck_wheels == want
