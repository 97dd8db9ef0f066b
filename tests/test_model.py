"""The model builder (rendezvous.sim.model) and the MJCF files in models/."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from rendezvous.errors import RendezvousError, ScenarioError, SimulationError
from rendezvous.scenario.robot import RobotPhysics
from rendezvous.sim.model import (
    ARENA_XML,
    CAMERAS,
    ROBOT_XML,
    SCENE_ROBOT_XML,
    WHEELS,
    build_model,
    calibrate_rolling_radius,
)
from rendezvous.sim.plants.mujoco import MujocoPlant

O = mujoco.mjtObj


def ring_poses(n: int, spacing: float = 0.45) -> np.ndarray:
    """n robots on a circle, facing outwards, `spacing` m apart (>= 2 body radii)."""
    radius = max(0.6, n * spacing / (2 * math.pi))
    a = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    return np.stack([radius * np.cos(a), radius * np.sin(a), a], axis=1)


def build(n: int = 2, **overrides):
    args = dict(
        poses=ring_poses(n),
        informed=np.arange(n) == 0,
        robots=[RobotPhysics()] * n,
        workspace_radius_m=10.0,
        rendezvous_radius_m=1.5,
        goal_xy=(0.5, -0.5),
        goal_theta_rad=0.7,
    )
    args.update(overrides)
    return build_model(**args)


# ----------------------------------------------------------------------------- files


def test_model_files_load_on_their_own():
    robot = mujoco.MjModel.from_xml_path(str(ROBOT_XML))
    assert robot.nu == 2 and robot.njnt == 3  # root + two wheels
    scene = mujoco.MjModel.from_xml_path(str(SCENE_ROBOT_XML))
    assert mujoco.mj_name2id(scene, O.mjOBJ_GEOM, "floor") >= 0
    arena = mujoco.MjModel.from_xml_path(str(ARENA_XML))
    assert arena.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert arena.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    assert arena.opt.timestep == pytest.approx(0.002)
    assert (arena.vis.global_.offwidth, arena.vis.global_.offheight) == (1920, 1080)
    for cam in CAMERAS:
        assert mujoco.mj_name2id(arena, O.mjOBJ_CAMERA, cam) >= 0


def test_scene_robot_rests_on_its_wheels_and_caster():
    model = mujoco.MjModel.from_xml_path(str(SCENE_ROBOT_XML))
    data = mujoco.MjData(model)
    for _ in range(500):
        mujoco.mj_step(model, data)
    touching = {model.geom(int(g)).name for c in data.contact[: data.ncon] for g in c.geom}
    assert touching == {"floor", "left_wheel", "right_wheel", "caster"}
    assert not data.warning.number.any()


# ----------------------------------------------------------------------------- compile + drive


@pytest.mark.parametrize("n", [1, 2, 6, 50])
def test_compiles_and_drives_2s_without_warnings(n):
    built = build(n, workspace_radius_m=50.0)
    assert built.n_robots == n
    assert built.model.nu == 2 * n
    plant = MujocoPlant(built=built, control_dt_s=0.05)
    rng = np.random.default_rng(1234 + n)
    for _ in range(40):  # 2 s
        cmd = np.stack([rng.uniform(-0.22, 0.22, n), rng.uniform(-2.84, 2.84, n)], axis=1)
        plant.step(cmd)
    assert not plant.data.warning.number.any()
    assert np.all(np.isfinite(plant.pose()))
    # every robot stays upright on the floor (no tipping, no sinking)
    z = plant.data.qpos[built.free_qpos_adr + 2]
    assert np.all(np.abs(z) < 2e-3)


def test_every_element_is_named():
    built = build(3)
    m = built.model
    kinds = {
        "body": (O.mjOBJ_BODY, m.nbody),
        "joint": (O.mjOBJ_JOINT, m.njnt),
        "geom": (O.mjOBJ_GEOM, m.ngeom),
        "site": (O.mjOBJ_SITE, m.nsite),
        "sensor": (O.mjOBJ_SENSOR, m.nsensor),
        "actuator": (O.mjOBJ_ACTUATOR, m.nu),
        "camera": (O.mjOBJ_CAMERA, m.ncam),
        "light": (O.mjOBJ_LIGHT, m.nlight),
        "material": (O.mjOBJ_MATERIAL, m.nmat),
        "texture": (O.mjOBJ_TEXTURE, m.ntex),
    }
    for kind, (obj, count) in kinds.items():
        assert count > 0, kind
        names = [mujoco.mj_id2name(m, obj, i) for i in range(count)]
        assert all(names), f"unnamed {kind}: ids {[i for i, x in enumerate(names) if not x]}"
        assert len(set(names)) == count, f"duplicate {kind} names"
    for cam in CAMERAS:
        assert mujoco.mj_name2id(m, O.mjOBJ_CAMERA, cam) >= 0


def test_composed_xml_loads_in_mujoco_and_dm_control():
    built = build(3)
    again = mujoco.MjModel.from_xml_string(built.xml)
    m = built.model
    for field in ("nq", "nv", "nu", "nbody", "ngeom", "nsensor", "ncam", "nlight", "nmat"):
        assert getattr(again, field) == getattr(m, field), field
    np.testing.assert_array_equal(again.geom_size, m.geom_size)
    np.testing.assert_array_equal(again.geom_friction, m.geom_friction)
    np.testing.assert_array_equal(again.body_mass, m.body_mass)
    np.testing.assert_array_equal(again.qpos0, m.qpos0)
    np.testing.assert_array_equal(again.actuator_ctrlrange, m.actuator_ctrlrange)
    assert again.opt.timestep == m.opt.timestep
    dm_mujoco = pytest.importorskip("dm_control.mujoco")
    physics = dm_mujoco.Physics.from_xml_string(built.xml)
    assert physics.model.ngeom == m.ngeom
    physics.step()
    assert physics.named.data.qpos[f"{built.names[0]}/left_wheel"].shape == (1,)


# ----------------------------------------------------------------------------- handles


def test_handles_are_looked_up_by_name():
    built = build(3, names=["alpha", "beta", "gamma"])
    m = built.model
    assert built.names == ("alpha", "beta", "gamma")
    for i, name in enumerate(built.names):
        assert mujoco.mj_id2name(m, O.mjOBJ_BODY, built.chassis_body_ids[i]) == f"{name}/chassis"
        assert m.jnt_type[built.free_joint_ids[i]] == mujoco.mjtJoint.mjJNT_FREE
        assert m.jnt_qposadr[built.free_joint_ids[i]] == built.free_qpos_adr[i]
        assert m.jnt_dofadr[built.free_joint_ids[i]] == built.free_qvel_adr[i]
        assert mujoco.mj_id2name(m, O.mjOBJ_GEOM, built.body_geom_ids[i]) == f"{name}/bumper"
        assert mujoco.mj_id2name(m, O.mjOBJ_GEOM, built.caster_geom_ids[i]) == f"{name}/caster"
        for k, wheel in enumerate(WHEELS):
            full = f"{name}/{wheel}"
            j = built.wheel_joint_ids[i, k]
            assert mujoco.mj_id2name(m, O.mjOBJ_JOINT, j) == full
            assert m.jnt_qposadr[j] == built.wheel_qpos_adr[i, k]
            assert m.jnt_dofadr[j] == built.wheel_qvel_adr[i, k]
            a = built.actuator_ids[i, k]
            assert mujoco.mj_id2name(m, O.mjOBJ_ACTUATOR, a) == full
            assert m.actuator_trnid[a, 0] == j
            assert mujoco.mj_id2name(m, O.mjOBJ_GEOM, built.wheel_geom_ids[i, k]) == full
            assert mujoco.mj_id2name(m, O.mjOBJ_BODY, built.wheel_body_ids[i, k]) == full
    assert mujoco.mj_id2name(m, O.mjOBJ_GEOM, built.floor_geom_id) == "floor"
    # sensors read what their addresses say
    data = mujoco.MjData(m)
    data.qvel[built.wheel_qvel_adr] = np.arange(6).reshape(3, 2) + 1.0
    data.qpos[built.wheel_qpos_adr] = -(np.arange(6).reshape(3, 2) + 1.0)
    mujoco.mj_forward(m, data)
    np.testing.assert_allclose(data.sensordata[built.wheel_speed_sensor_adr],
                               np.arange(6).reshape(3, 2) + 1.0)
    np.testing.assert_allclose(data.sensordata[built.wheel_angle_sensor_adr],
                               -(np.arange(6).reshape(3, 2) + 1.0))
    pos = data.sensordata[built.chassis_pos_sensor_adr[:, None] + np.arange(3)]
    np.testing.assert_allclose(pos[:, :2], built.initial_poses[:, :2], atol=1e-12)
    quat = data.sensordata[built.chassis_quat_sensor_adr[:, None] + np.arange(4)]
    yaw = 2 * np.arctan2(quat[:, 3], quat[:, 0])
    np.testing.assert_allclose(np.angle(np.exp(1j * (yaw - built.initial_poses[:, 2]))), 0.0,
                               atol=1e-12)
    # handle arrays cannot be changed by accident
    with pytest.raises(ValueError):
        built.wheel_qvel_adr[0, 0] = 0


def test_initial_poses_are_the_free_joint_qpos0():
    built = build(4)
    q = built.model.qpos0[built.free_qpos_adr[:, None] + np.arange(7)]
    np.testing.assert_allclose(q[:, :2], built.initial_poses[:, :2], atol=1e-12)
    np.testing.assert_allclose(q[:, 2], 0.0)
    yaw = 2 * np.arctan2(q[:, 6], q[:, 3])
    np.testing.assert_allclose(np.angle(np.exp(1j * (yaw - built.initial_poses[:, 2]))), 0.0,
                               atol=1e-12)


# ----------------------------------------------------------------------------- physics figures


def test_per_robot_physics_is_applied():
    a = RobotPhysics()
    b = RobotPhysics(wheel_radius_m=0.04, track_m=0.2, body_radius_m=0.15, mass_kg=1.6,
                     wheel_friction=0.45, stall_torque_nm=0.9, armature_kgm2=0.03,
                     wheel_damping_nms=0.004)
    built = build(2, robots=[a, b], poses=[[0, 0, 0], [1, 0, 0]])
    m = built.model
    for i, rob in enumerate((a, b)):
        np.testing.assert_allclose(m.geom_size[built.wheel_geom_ids[i], 0], rob.wheel_radius_m)
        np.testing.assert_allclose(m.geom_friction[built.wheel_geom_ids[i], 0], rob.wheel_friction)
        wheel_pos = m.body_pos[built.wheel_body_ids[i]]
        np.testing.assert_allclose(wheel_pos[:, 1], [rob.track_m / 2, -rob.track_m / 2])
        np.testing.assert_allclose(wheel_pos[:, 2], rob.wheel_radius_m)
        np.testing.assert_allclose(m.geom_size[built.body_geom_ids[i], 0], rob.body_radius_m)
        np.testing.assert_allclose(m.body_subtreemass[built.chassis_body_ids[i]], rob.mass_kg)
        np.testing.assert_allclose(m.actuator_ctrlrange[built.actuator_ids[i]],
                                   [[-rob.stall_torque_nm, rob.stall_torque_nm]] * 2)
        np.testing.assert_allclose(m.dof_armature[built.wheel_qvel_adr[i]], rob.armature_kgm2)
        np.testing.assert_allclose(m.dof_damping[built.wheel_qvel_adr[i]], rob.wheel_damping_nms)
        # the wheel-tire visual follows the collider radius
        tire = mujoco.mj_name2id(m, O.mjOBJ_GEOM, f"{built.names[i]}/left_tire")
        assert m.geom_size[tire, 0] == pytest.approx(rob.wheel_radius_m)


def test_informed_robots_are_coloured_apart():
    built = build(4, informed=[True, False, True, False])
    m = built.model
    for i, name in enumerate(built.names):
        for part in ("plate_4", "lds_head"):
            g = mujoco.mj_name2id(m, O.mjOBJ_GEOM, f"{name}/{part}")
            mat = mujoco.mj_id2name(m, O.mjOBJ_MATERIAL, m.geom_matid[g])
            assert mat == ("informed" if built.informed[i] else "uninformed")
    informed = mujoco.mj_name2id(m, O.mjOBJ_MATERIAL, "informed")
    uninformed = mujoco.mj_name2id(m, O.mjOBJ_MATERIAL, "uninformed")
    assert not np.allclose(m.mat_rgba[informed], m.mat_rgba[uninformed])


def test_wheel_mu_is_the_contact_friction():
    """The configured wheel mu is the mu of the wheel-floor contacts (element-wise max rule)."""
    mus = [1.0, 0.45, 0.2, 1.4]  # 0.2 is below the arena floor's mu (0.3)
    built = build(4, robots=[RobotPhysics(wheel_friction=mu) for mu in mus])
    m = built.model
    assert m.geom_friction[built.floor_geom_id, 0] <= min(mus)
    data = mujoco.MjData(m)
    for _ in range(100):
        mujoco.mj_step(m, data)
    robot_of = {int(g): i for (i, _), g in np.ndenumerate(built.wheel_geom_ids)}
    seen = set()
    for c in data.contact[: data.ncon]:
        g1, g2 = int(c.geom1), int(c.geom2)
        if built.floor_geom_id in (g1, g2):
            other = g2 if g1 == built.floor_geom_id else g1
            if other in robot_of:
                i = robot_of[other]
                assert c.friction[0] == pytest.approx(mus[i]), built.names[i]
                assert c.friction[1] == pytest.approx(mus[i])  # isotropic tangential mu
                assert c.dim == 3
                seen.add(other)
            elif other in set(built.caster_geom_ids.tolist()):
                assert c.dim == 1  # frictionless caster (priority 1, condim 1)
    assert seen == set(built.wheel_geom_ids.ravel().tolist())


def _collides(m, g1, g2) -> bool:
    return bool((m.geom_contype[g1] & m.geom_conaffinity[g2])
                or (m.geom_contype[g2] & m.geom_conaffinity[g1]))


def test_contact_filtering():
    built = build(2)
    m = built.model
    floor = built.floor_geom_id
    wall = int(built.wall_geom_ids[0])
    wl, wr = (int(g) for g in built.wheel_geom_ids[0])
    other_wheel = int(built.wheel_geom_ids[1, 0])
    body0, body1 = (int(g) for g in built.body_geom_ids)
    caster = int(built.caster_geom_ids[0])
    # wheels touch the floor only
    assert _collides(m, wl, floor) and _collides(m, wr, floor)
    for g in (wall, body0, body1, other_wheel, caster, wr):
        assert not _collides(m, wl, g)
    # the caster touches the floor only
    assert _collides(m, caster, floor)
    assert not any(_collides(m, caster, g) for g in (wall, body0, body1, other_wheel))
    # bodies touch bodies and walls, never the floor
    assert _collides(m, body0, body1) and _collides(m, body0, wall)
    assert not _collides(m, body0, floor)
    # visual geoms touch nothing
    visual = [g for g in range(m.ngeom) if m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0]
    names = {mujoco.mj_id2name(m, O.mjOBJ_GEOM, g) for g in visual}
    assert {"goal_disk", "goal_arrow_shaft", f"{built.names[0]}/left_tire"} <= names
    for g in range(m.ngeom):
        name = mujoco.mj_id2name(m, O.mjOBJ_GEOM, g)
        if name.startswith(("goal", "rendezvous_ring")):
            assert g in visual and m.geom_group[g] == 1, name


# ----------------------------------------------------------------------------- scenario parts


def test_wall_ring_goal_arrow_and_rendezvous_ring():
    radius, ring, theta = 7.5, 1.2, 2.4
    built = build(3, workspace_radius_m=radius, rendezvous_radius_m=ring, goal_xy=(1.0, 2.0),
                  goal_theta_rad=theta)
    m = built.model
    data = mujoco.MjData(m)
    mujoco.mj_forward(m, data)
    walls = built.wall_geom_ids
    assert len(walls) >= 16
    centre_dist = np.hypot(*data.geom_xpos[walls, :2].T)
    # inner faces at R_w (box centre = R_w + half thickness); the XML keeps 6 digits
    np.testing.assert_allclose(centre_dist - m.geom_size[walls, 0], radius, rtol=2e-6)
    # neighbouring segments close the ring: vertex gap small
    k = len(walls)
    assert radius * (1 / math.cos(math.pi / k) - 1) <= 0.0101
    goal = mujoco.mj_name2id(m, O.mjOBJ_SITE, "goal")
    np.testing.assert_allclose(data.site_xpos[goal, :2], [1.0, 2.0], atol=1e-9)
    shaft = mujoco.mj_name2id(m, O.mjOBJ_GEOM, "goal_arrow_shaft")
    direction = data.geom_xpos[shaft, :2] - [1.0, 2.0]
    assert math.atan2(direction[1], direction[0]) == pytest.approx(theta, abs=1e-5)
    ring_geoms = [g for g in range(m.ngeom)
                  if mujoco.mj_id2name(m, O.mjOBJ_GEOM, g).startswith("rendezvous_ring_")]
    dist = np.hypot(*(data.geom_xpos[ring_geoms, :2] - [1.0, 2.0]).T)
    np.testing.assert_allclose(dist, ring * math.cos(math.pi / len(ring_geoms)), atol=1e-5)
    # no ring when no radius is given
    bare = build(1, rendezvous_radius_m=None)
    assert mujoco.mj_name2id(bare.model, O.mjOBJ_BODY, "rendezvous_region") < 0
    assert bare.rendezvous_radius_m is None


def test_large_workspace_wall_ring():
    built = build(2, workspace_radius_m=50.0)
    k = len(built.wall_geom_ids)
    assert 50.0 * (1 / math.cos(math.pi / k) - 1) <= 0.0101


def test_overview_camera_frames_the_scenario():
    built = build(6, workspace_radius_m=50.0, rendezvous_radius_m=3.0, goal_xy=(4.0, 0.0))
    m = built.model
    cam = mujoco.mj_name2id(m, O.mjOBJ_CAMERA, "overview")
    pos = m.cam_pos[cam]
    half_fov = math.radians(m.cam_fovy[cam]) / 2
    # every robot and the ring lie inside the vertical field of view
    pts = np.concatenate([built.initial_poses[:, :2], [[7.0, 0.0], [1.0, 0.0], [4.0, 3.0]]])
    assert np.all(np.abs(pts[:, 1] - pos[1]) <= pos[2] * math.tan(half_fov))
    assert np.all(np.abs(pts[:, 0] - pos[0]) <= pos[2] * math.tan(half_fov) * 16 / 9)
    np.testing.assert_allclose(m.cam_quat[cam], [1, 0, 0, 0])  # looks straight down


# ----------------------------------------------------------------------------- rolling radius


def test_rolling_radius_is_below_the_collider_radius():
    built = build(2, robots=[RobotPhysics(), RobotPhysics(wheel_radius_m=0.05, mass_kg=2.0)],
                  poses=[[0, 0, 0], [1, 0, 0]])
    r_eff = calibrate_rolling_radius(built)
    radius = np.array([0.033, 0.05])
    assert np.all(r_eff < radius)
    # half of a sub-millimetre penetration
    assert np.all(radius - r_eff > 1e-5) and np.all(radius - r_eff < 5e-4)
    with pytest.raises(ScenarioError, match="settle_s"):
        calibrate_rolling_radius(built, settle_s=0.0)


def test_rolling_radius_needs_floor_contact():
    built = build(1, poses=[[0, 0, 0]])
    lifted = mujoco.MjModel.from_xml_string(built.xml)
    lifted.opt.gravity[:] = [0, 0, 9.81]  # the robot flies off the floor
    import dataclasses

    with pytest.raises(SimulationError, match="does not touch the floor"):
        calibrate_rolling_radius(dataclasses.replace(built, model=lifted))


# ----------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("overrides", "field", "pattern"),
    [
        (dict(poses=np.zeros((2, 2))), "poses", r"shape \(N, 3\)"),
        (dict(poses=np.zeros((0, 3)), informed=np.zeros(0, bool), robots=[]), "poses", "N >= 1"),
        (dict(poses=[[0, 0, 0], [np.nan, 1, 0]]), "poses", "finite"),
        (dict(informed=[True]), "informed", r"shape \(2,\)"),
        (dict(informed=[2, 0]), "informed", "booleans"),
        (dict(robots=[RobotPhysics()]), "robots", "must hold 2"),
        (dict(robots=[RobotPhysics(), "tb3"]), "robots[1]", "RobotPhysics"),
        (dict(robots=[RobotPhysics(), RobotPhysics(wheel_radius_m=-0.03)]),
         "robots[1].wheel_radius_m", "> 0"),
        (dict(robots=[RobotPhysics(body_radius_m=0.0), RobotPhysics()]),
         "robots[0].body_radius_m", "> 0"),
        (dict(robots=[RobotPhysics(armature_kgm2=-1.0), RobotPhysics()]),
         "robots[0].armature_kgm2", ">= 0"),
        (dict(robots=[RobotPhysics(mass_kg=0.05), RobotPhysics()]),
         "robots[0].mass_kg", "wheels"),
        (dict(workspace_radius_m=0.0), "workspace_radius_m", "> 0"),
        (dict(workspace_radius_m=0.5), "poses", "beyond workspace_radius_m"),
        (dict(poses=[[0, 0, 0], [0.15, 0, 0]]), "poses", "overlap"),
        (dict(goal_xy=(20.0, 0.0)), "goal_xy", "outside the workspace"),
        (dict(goal_xy=(1.0,)), "goal_xy", "2 finite numbers"),
        (dict(goal_theta_rad=math.inf), "goal_theta_rad", "finite"),
        (dict(rendezvous_radius_m=-1.0), "rendezvous_radius_m", "> 0"),
        (dict(physics_dt_s=0.0), "physics_dt_s", "> 0"),
        (dict(names=["a", "a"]), "names", "unique"),
        (dict(names=["a"]), "names", "must hold 2"),
        (dict(names=["a", "b/c"]), "names[1]", "without '/'"),
    ],
)
def test_invalid_arguments_name_the_argument(overrides, field, pattern):
    with pytest.raises(ScenarioError, match=pattern) as info:
        build(2, **overrides)
    assert info.value.field == field
    assert str(info.value).startswith(field + ":")
    assert isinstance(info.value, RendezvousError)
