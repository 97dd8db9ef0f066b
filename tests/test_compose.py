"""The scene's composition (rendezvous.sim.compose) against its specification.

The template composition must compile to the model that MuJoCo's own
``MjSpec.attach_body`` composition (the reference, what the builder did before)
compiles to, number for number; the physics model (no visual geoms) must step
bit for bit like the whole scene; the block compilation must equal compiling the
physics XML in one go.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest

from rendezvous.scenario.robot import RobotPhysics
from rendezvous.sim import compose as C
from rendezvous.sim.model import build_model
from rendezvous.sim.plants.mujoco import MujocoPlant

O = mujoco.mjtObj
RENDER_ONLY = ("mat_", "geom_matid", "name", "nmat")  # materials and name tables


def _scene(rng, n: int, *, names=None, ring=1.5, patches=True, zero_pose=True) -> dict:
    side = math.ceil(math.sqrt(n))
    grid = np.stack([np.arange(n) % side, np.arange(n) // side], axis=1) * 0.55
    poses = np.column_stack([grid + rng.uniform(-0.1, 0.1, (n, 2)) - grid.mean(axis=0),
                             rng.uniform(-math.pi, math.pi, n)])
    if zero_pose:
        poses[0] = 0.0  # the identity pose: MuJoCo's writer leaves out pos and quat
    robots = [RobotPhysics(
        wheel_radius_m=float(rng.uniform(0.03, 0.04)), track_m=float(rng.uniform(0.14, 0.2)),
        body_radius_m=float(rng.uniform(0.1, 0.12)), mass_kg=float(rng.uniform(0.8, 1.6)),
        wheel_friction=float(rng.uniform(0.2, 1.2)), stall_torque_nm=float(rng.uniform(0.5, 1.5)),
        armature_kgm2=float(rng.uniform(0.01, 0.03)),
        wheel_damping_nms=float(rng.uniform(0.0, 0.004))) for _ in range(n)]
    robots[-1] = RobotPhysics()  # the defaults: the writer leaves out more attributes
    return dict(
        poses=poses, informed=rng.uniform(size=n) < 0.3, robots=robots,
        names=names or [f"r{i}" for i in range(n)], radius=12.0,
        goal_xy=np.array([0.5, -0.5]), goal_theta=float(rng.uniform(-3, 3)), ring=ring,
        dt=0.002, patches=np.array([[1.0, 1.0, 0.5, 0.1]]) if patches else np.zeros((0, 4)),
        inertia=rng.uniform(0.8, 1.2, n) if n > 1 else np.ones(1))


def _differing(a: mujoco.MjModel, b: mujoco.MjModel, skip=()) -> list[str]:
    """Model arrays that differ in any bit (shape, dtype or bytes)."""
    out = []
    for key in dir(a):
        if key.startswith("_") or key.startswith(skip):
            continue
        x = getattr(a, key)
        if isinstance(x, np.ndarray):
            y = getattr(b, key)
            if x.shape != y.shape or x.dtype != y.dtype or x.tobytes() != y.tobytes():
                out.append(key)
    return out


def _names(m: mujoco.MjModel, obj, count: int) -> list[str]:
    return [mujoco.mj_id2name(m, obj, i) for i in range(count)]


@pytest.mark.parametrize("seed, n, ring, patches", [(0, 1, None, False), (1, 4, 1.5, True),
                                                    (2, 9, 2.0, False)])
def test_template_compiles_to_the_reference_model(seed, n, ring, patches):
    args = _scene(np.random.default_rng(seed), n, ring=ring, patches=patches)
    ref = mujoco.MjModel.from_xml_string(C.compose_reference(**args).render_xml)
    got = mujoco.MjModel.from_xml_string(C.compose(**args).render_xml)
    assert _differing(ref, got, RENDER_ONLY) == []
    for obj, count in ((O.mjOBJ_BODY, ref.nbody), (O.mjOBJ_JOINT, ref.njnt),
                       (O.mjOBJ_GEOM, ref.ngeom), (O.mjOBJ_SITE, ref.nsite),
                       (O.mjOBJ_ACTUATOR, ref.nu), (O.mjOBJ_SENSOR, ref.nsensor)):
        assert _names(ref, obj, count) == _names(got, obj, count)
    # the robots share one set of materials (7 per robot in the reference) and look the same
    assert got.nmat == ref.nmat - 7 * (n - 1)
    for field in ("mat_rgba", "mat_emission", "mat_specular", "mat_shininess",
                  "mat_reflectance"):
        a = getattr(ref, field)[ref.geom_matid]
        b = getattr(got, field)[got.geom_matid]
        np.testing.assert_array_equal(a[ref.geom_matid >= 0], b[got.geom_matid >= 0], field)
    np.testing.assert_array_equal(ref.geom_matid >= 0, got.geom_matid >= 0)


def test_physics_model_leaves_out_only_what_rendering_needs():
    args = _scene(np.random.default_rng(3), 3)
    scene = C.compose(**args)
    whole = mujoco.MjModel.from_xml_string(scene.render_xml)
    phys = mujoco.MjModel.from_xml_string(scene.physics_xml)
    assert (phys.nq, phys.nv, phys.nu, phys.nbody, phys.njnt) == (
        whole.nq, whole.nv, whole.nu, whole.nbody, whole.njnt)
    visual = {mujoco.mj_id2name(whole, O.mjOBJ_GEOM, g) for g in range(whole.ngeom)
              if whole.geom_group[g] == 2}
    kept = set(_names(phys, O.mjOBJ_GEOM, phys.ngeom))
    assert len(visual) == 22 * 3 and not visual & kept
    assert kept | visual == set(_names(whole, O.mjOBJ_GEOM, whole.ngeom))
    # every geom that can touch anything is kept, with the same figures
    for g in range(whole.ngeom):
        if whole.geom_contype[g] or whole.geom_conaffinity[g]:
            name = mujoco.mj_id2name(whole, O.mjOBJ_GEOM, g)
            h = mujoco.mj_name2id(phys, O.mjOBJ_GEOM, name)
            for f in ("geom_size", "geom_friction", "geom_pos", "geom_quat", "geom_contype",
                      "geom_conaffinity", "geom_condim", "geom_priority", "geom_solref"):
                assert getattr(phys, f)[h].tobytes() == getattr(whole, f)[g].tobytes(), (name, f)
    sensors = set(_names(phys, O.mjOBJ_SENSOR, phys.nsensor))
    assert not any(s.endswith("/accelerometer") for s in sensors)
    assert {f"r0/{s}" for s in ("gyro", "left_wheel", "chassis_quat")} <= sensors
    assert _names(phys, O.mjOBJ_SITE, phys.nsite) == ["goal", "r0/imu", "r1/imu", "r2/imu"]


def test_physics_model_steps_bit_for_bit_like_the_whole_scene():
    # two robots driven into each other and one into the wall: body, wheel, caster and
    # wall contacts, slip
    poses = np.array([[-0.15, 0.0, 0.0], [0.15, 0.02, math.pi], [2.75, 0.0, 0.0]])
    kw = dict(poses=poses, informed=[True, False, False], robots=[RobotPhysics()] * 3,
              workspace_radius_m=3.0, rendezvous_radius_m=1.0)
    phys = build_model(**kw, visuals=False)
    whole = build_model(**kw)
    assert not phys.visuals and whole.visuals and phys.model.ngeom < whole.model.ngeom
    assert phys.xml == whole.xml and phys.physics_xml == whole.physics_xml
    rng = np.random.default_rng(7)
    cmds = np.stack([rng.uniform(0.1, 0.25, (60, 3)), rng.normal(0, 0.5, (60, 3))], axis=-1)
    cmds[:, 2, 1] = 0.0  # straight into the wall
    runs = []
    for built in (phys, whole):
        plant = MujocoPlant(built=built, control_dt_s=0.02)
        recs = []
        for c in cmds:
            plant.step(c)
            recs.append(plant.record())
        runs.append((plant, recs))
    (p1, r1), (p2, r2) = runs
    assert p1.data.qpos.tobytes() == p2.data.qpos.tobytes()
    assert p1.data.qvel.tobytes() == p2.data.qvel.tobytes()
    for a, b in zip(r1, r2, strict=True):
        for key in a:
            assert a[key].tobytes() == b[key].tobytes(), key
    assert max(r["contact_force"][0, 1] for r in r1) > 1.0  # they did push
    assert max(r["wall_force"][2] for r in r1) > 1.0


def test_handles_bind_to_another_compilation_of_the_scene():
    args = dict(poses=np.array([[0.0, 0.0, 0.3], [0.5, 0.0, -1.0]]), informed=[True, False],
                robots=[RobotPhysics()] * 2, workspace_radius_m=3.0,
                patches=[[0.5, 0.0, 0.2, 0.05]])
    phys = build_model(**args, visuals=False)
    whole = mujoco.MjModel.from_xml_string(phys.xml)
    bound = phys.bind(whole)
    assert bound.model is whole and bound.visuals
    for field in ("wheel_geom_ids", "body_geom_ids", "caster_geom_ids", "wall_geom_ids",
                  "patch_geom_ids", "chassis_body_ids", "actuator_ids", "gyro_sensor_adr"):
        ids = getattr(bound, field).ravel()
        ref = getattr(phys, field).ravel()
        obj = O.mjOBJ_BODY if "body_ids" in field else O.mjOBJ_GEOM
        if field in ("actuator_ids", "gyro_sensor_adr"):
            continue
        assert [mujoco.mj_id2name(whole, obj, int(i)) for i in ids] == \
            [mujoco.mj_id2name(phys.model, obj, int(i)) for i in ref], field
    # the accelerometer sits before the frame sensors in the whole scene only
    assert not np.array_equal(bound.chassis_pos_sensor_adr, phys.chassis_pos_sensor_adr)
    np.testing.assert_array_equal(bound.free_qpos_adr, phys.free_qpos_adr)


@pytest.mark.parametrize("names, block", [
    (None, 1), (None, 3), (None, None),
    (["alpha", "beta", "gamma", "b2", "b3", "leader"], 2),  # no common beginnings: blocks of 1
    ([f"team{i % 3}_{i}" for i in range(11)], 4),
])
def test_block_compilation_equals_compiling_the_physics_xml(names, block):
    n = 11 if names is None else len(names)
    args = _scene(np.random.default_rng(11), n, names=names)
    scene = C.compose(**args)
    flat = mujoco.MjModel.from_xml_string(scene.physics_xml)
    assert _differing(flat, scene.compile_physics(block_size=block)) == []


def test_blocks_are_runs_of_names_with_a_common_beginning():
    prefixes = ["r0/", "r1/", "r10/", "x/", "leader/", "l2/", "l3/"]
    assert C._blocks(prefixes, 2) == [(0, 2, "r"), (2, 3, "r10/"), (3, 4, "x/"),
                                      (4, 6, "l"), (6, 7, "l3/")]
    assert C._blocks(prefixes, 10) == [(0, 3, "r"), (3, 4, "x/"), (4, 7, "l")]


def test_numbers_are_written_as_mujoco_writes_them():
    """The template's numbers against MuJoCo's own XML writer: tiny, whole, negative
    zero, large, and random numbers and quaternions."""
    rng = np.random.default_rng(5)
    special = [0.0, -0.0, 1.0, -12.0, 2.0000000000001, 0.9999999999999, 1e-5, -1e-13, 3e-12,
               123456789.0, 999999.5, 1e10, 375.05, 2.0 / 3.0, 0.1234567891]
    vectors = [[a, b, 0.0] for a in special for b in (0.5, 123456789.0, 1e-12, -0.0)]
    vectors += [list(v) for v in rng.normal(0, 1, (200, 3)) * 10.0 ** rng.integers(-8, 8, (200, 1))]
    quats = [C._yaw_quat(float(a)) for a in rng.uniform(-7, 7, 300)]
    quats += [C._yaw_quat(a) for a in (0.0, -0.0, math.pi, -math.pi, 1e-9, 2 * math.pi)]
    quats += [[-0.1, 0.0, 0.0, 0.99], [0.9, 0.0, 0.0, 1e-13]]
    spec = mujoco.MjSpec()
    for k, v in enumerate(vectors):
        spec.worldbody.add_body(name=f"p{k}", pos=v)
    for k, q in enumerate(quats):
        spec.worldbody.add_body(name=f"q{k}", pos=[1.0, 0.0, 0.0], quat=q)
    spec.compile()
    root = ET.fromstring(spec.to_xml())
    written = {b.get("name"): b for b in root.iter("body")}
    for k, v in enumerate(vectors):
        assert written[f"p{k}"].get("pos", "0 0 0") in (C.mujoco_vector(v),), v
    for k, q in enumerate(quats):
        mine = C.mujoco_vector(q, unit=True)
        got = written[f"q{k}"].get("quat")
        if got is None:  # the writer leaves out the identity
            assert mujoco.MjModel.from_xml_string(f"<mujoco><worldbody><body quat='{mine}'>"
                                                  "<geom size='1'/></body></worldbody></mujoco>"
                                                  ).body_quat[1].tolist() == [1, 0, 0, 0], q
        else:
            assert got == mine, q


def test_the_whole_scene_looks_as_the_reference_does():
    """Same pixels from both cameras: shared materials change no colour."""
    from rendezvous.errors import RenderError
    from rendezvous.viz import render

    try:
        render.probe_gl()
    except RenderError as e:
        pytest.skip(f"no OpenGL context for off-screen rendering: {e}")
    args = _scene(np.random.default_rng(8), 5)
    images = []
    for xml in (C.compose_reference(**args).render_xml, C.compose(**args).render_xml):
        m = mujoco.MjModel.from_xml_string(xml)
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        with mujoco.Renderer(m, height=90, width=160) as r:
            for cam in ("overview", "tracking"):
                r.update_scene(d, camera=cam)
                images.append(r.render().copy())
    ref, got = images[:2], images[2:]
    for a, b in zip(ref, got, strict=True):
        assert a.std() > 1.0  # not blank
        np.testing.assert_array_equal(a, b)
