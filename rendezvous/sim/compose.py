"""The scene's MJCF, composed in time linear in N: the arena, then N robots from one template.

:mod:`rendezvous.sim.model` compiles what this module writes. Two compositions of
one scene, which compile to the same physics:

- :func:`compose_reference`, the specification: ``mujoco.MjSpec`` attaches a
  prefixed copy of ``models/turtlebot3_burger.xml`` per robot
  (``frame.attach_body``), writes each robot's figures into it, and
  ``spec.to_xml()`` writes the scene. Every attach, and every element MuJoCo adds
  to a spec, rebuilds the spec's element lists (``MakeTreeLists``), and each copy
  brings its own default classes and materials, so composing and parsing grow as
  N^2 (about 87 s to compose N = 1000 robots, 9 s to parse the result).
- :func:`compose`, what runs: the arena alone through ``MjSpec`` (walls, patches,
  markers, cameras), then the robots as text, each from a template written
  once per process by :func:`compose_reference` for one robot: the same elements,
  attributes and values, with the robot's name prefix, pose and figures filled
  in (each number as MuJoCo's XML writer prints it: :func:`mujoco_vector`), the
  default classes and the robot materials shared by all robots
  (``turtlebot3/...``) instead of copied per robot.

The physics XML leaves out what only rendering needs: the robots' visual geoms
(group 2, contype = conaffinity = 0: 22 of the robot's 26 geoms), the sites no
sensor reads, and the accelerometer (no part of the package reads it; it would
make MuJoCo run ``mj_rnePostConstraint`` every step). None of them takes part in
the dynamics: a model compiled from the physics XML steps bit for bit like one
compiled from the render XML (``tests/test_compose.py``). The render XML is the
whole scene: videos, the dm_control environment and a run directory's
``model.xml`` use it.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from ..core import portable as pm
from ..scenario.robot import RobotPhysics

__all__ = ["MODELS_DIR", "ROBOT_XML", "ARENA_XML", "SCENE_ROBOT_XML", "WHEELS", "SHARED",
           "Composed", "compose", "compose_reference", "mujoco_number", "mujoco_vector",
           "wheel_mass_kg"]


def _models_dir() -> Path:
    """models/ of the source tree, or its copy shipped in the wheel (rendezvous._models)."""
    tree = Path(__file__).resolve().parents[2] / "models"
    if (tree / "arena.xml").is_file():
        return tree
    from importlib import resources

    return Path(str(resources.files("rendezvous._models") / "arena.xml")).parent


MODELS_DIR = _models_dir()
ROBOT_XML = MODELS_DIR / "turtlebot3_burger.xml"
ARENA_XML = MODELS_DIR / "arena.xml"
SCENE_ROBOT_XML = MODELS_DIR / "scene_robot.xml"

WHEELS = ("left_wheel", "right_wheel")
"""Wheel order of every (..., 2) array: column 0 = left (+y side), 1 = right."""

SHARED = "turtlebot3/"
"""Prefix of the robots' default classes and materials, shared by every robot (compose)."""

_WALL_THICKNESS_M = 0.10
_WALL_HEIGHT_M = 0.30
_WALL_MAX_GAP_M = 0.01  # polygon vertices lie at most this far outside the circle R_w
_RING_SEGMENTS = 96
_RING_TUBE_M = 0.012
_ARROW_LENGTH_M = 0.30
_ASPECT = 16.0 / 9.0  # of offwidth x offheight in arena.xml, used to frame `overview`
_TEMPLATE_PREFIX = "robot0/"


_INT_MAX = 2147483647


def mujoco_number(value: float) -> str:
    """``value`` as MuJoCo's XML writer prints a number (``mjXUtil::WriteAttr``): a
    whole number (to 1e-12) below INT_MAX without a decimal point (-0 as 0), any
    other in 6 significant digits (C's %g)."""
    x = float(value)
    if -_INT_MAX < x < _INT_MAX:
        lo, hi = math.floor(x), math.ceil(x)
        if abs(x - lo) < 1e-12 or abs(x - hi) < 1e-12:
            whole = lo if abs(x - lo) < abs(x - hi) else hi
            if whole != 0 or x == 0:
                return str(int(whole))
    return format(x, "g")


def mujoco_vector(values, *, unit: bool = False) -> str:
    """An attribute's numbers as MuJoCo's XML writer prints them: a number at most
    1e-12 of the largest is written 0; ``unit`` normalizes first (as the writer does
    a quaternion)."""
    v = [float(x) for x in values]
    if unit:
        norm = math.sqrt(sum(x * x for x in v))
        v = [x / norm for x in v]
    top = max(abs(x) for x in v)
    return " ".join(mujoco_number(0.0 if top > 0 and abs(x) <= 1e-12 * top else x) for x in v)


# ----------------------------------------------------------------------------- the arena


def _yaw_quat(theta: float) -> list[float]:
    return [math.cos(theta / 2.0), 0.0, 0.0, math.sin(theta / 2.0)]


def _add_walls(spec: mujoco.MjSpec, radius: float) -> list[str]:
    # smallest K with the polygon's vertices at most _WALL_MAX_GAP_M outside the circle
    k = max(16, math.ceil(math.pi / math.acos(radius / (radius + _WALL_MAX_GAP_M))))
    k = min(k, 1024)
    t = _WALL_THICKNESS_M
    half_len = (radius + 2 * t) * math.tan(math.pi / k)
    names = []
    wall_class = spec.find_default("wall")
    for i in range(k):
        phi = 2.0 * math.pi * i / k
        name = f"wall_{i:04d}"
        spec.worldbody.add_geom(
            name=name, default=wall_class, type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[t / 2.0, half_len, _WALL_HEIGHT_M / 2.0],
            pos=[(radius + t / 2.0) * math.cos(phi), (radius + t / 2.0) * math.sin(phi),
                 _WALL_HEIGHT_M / 2.0],
            quat=_yaw_quat(phi),
        )
        names.append(name)
    return names


def _add_patches(spec: mujoco.MjSpec, patches: np.ndarray) -> list[str]:
    """Translucent disks marking the low-friction patches (visual only)."""
    marker = spec.find_default("marker")
    names = []
    for k, (x, y, r, _) in enumerate(patches):
        name = f"patch_{k:03d}"
        spec.worldbody.add_geom(name=name, default=marker, type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                                size=[r, 0.0005, 0.0], pos=[x, y, 0.0005],
                                rgba=[0.35, 0.75, 0.95, 0.45])
        names.append(name)
    return names


def _add_markers(spec: mujoco.MjSpec, goal_xy: np.ndarray, goal_theta: float,
                 ring_radius: float | None) -> None:
    marker = spec.find_default("marker")
    goal = spec.worldbody.add_body(name="goal", pos=[goal_xy[0], goal_xy[1], 0.0],
                                   quat=_yaw_quat(goal_theta))
    capsule = mujoco.mjtGeom.mjGEOM_CAPSULE
    goal.add_geom(name="goal_disk", default=marker, type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                  size=[0.06, 0.002, 0.0], pos=[0.0, 0.0, 0.002], material="goal")
    z = 0.006
    tip = _ARROW_LENGTH_M
    goal.add_geom(name="goal_arrow_shaft", default=marker, type=capsule, size=[0.010, 0, 0],
                  fromto=[0.0, 0.0, z, tip, 0.0, z], material="goal_arrow")
    for side, name in ((1.0, "goal_arrow_head_left"), (-1.0, "goal_arrow_head_right")):
        goal.add_geom(name=name, default=marker, type=capsule, size=[0.010, 0, 0],
                      fromto=[tip, 0.0, z, tip - 0.07, side * 0.05, z], material="goal_arrow")
    goal.add_site(name="goal", pos=[0.0, 0.0, 0.0], size=[0.01, 0.01, 0.01], group=4)
    if ring_radius is None:
        return
    ring = spec.worldbody.add_body(name="rendezvous_region", pos=[goal_xy[0], goal_xy[1], 0.0])
    k = _RING_SEGMENTS
    for i in range(k):
        a0, a1 = 2 * math.pi * i / k, 2 * math.pi * (i + 1) / k
        ring.add_geom(
            name=f"rendezvous_ring_{i:03d}", default=marker, type=capsule,
            size=[_RING_TUBE_M, 0, 0], material="rendezvous_ring",
            fromto=[ring_radius * math.cos(a0), ring_radius * math.sin(a0), 0.004,
                    ring_radius * math.cos(a1), ring_radius * math.sin(a1), 0.004],
        )


def _frame_cameras(spec: mujoco.MjSpec, poses: np.ndarray, goal_xy: np.ndarray,
                   ring_radius: float | None, body: float) -> None:
    pts = [poses[:, :2], goal_xy[None, :]]
    if ring_radius is not None:
        pts.append(goal_xy[None, :] + ring_radius * np.array([[1, 0], [-1, 0], [0, 1], [0, -1]]))
    pts = np.concatenate(pts)
    lo, hi = pts.min(axis=0) - (body + 0.3), pts.max(axis=0) + (body + 0.3)
    centre = (lo + hi) / 2.0
    half = (hi - lo) / 2.0
    cam = spec.camera("overview")
    tan_half = math.tan(math.radians(cam.fovy) / 2.0)
    height = max(half[1] / tan_half, half[0] / (tan_half * _ASPECT), 1.0)
    cam.pos = [centre[0], centre[1], height]
    # tracking: constant offset from the team's centre of mass, seen from the south
    com = poses[:, :2].mean(axis=0)
    spread = float(np.max(pm.hypot(*(poses[:, :2] - com).T))) + body
    scale = max(1.0, spread / 1.5)
    track = spec.camera("tracking")
    track.pos = [com[0], com[1] - 2.5 * scale, 2.0 * scale]


def _finish_arena(spec, *, poses, robots, radius, goal_xy, goal_theta, ring, patches):
    """Floor mu, walls, patches, markers, cameras: the scenario's parts of the arena."""
    # MuJoCo takes the element-wise max of two geoms' friction: keep the floor's mu
    # at or below every wheel's so the wheel's mu is the contact's mu.
    floor = spec.geom("floor")
    mu_min = min([r.wheel_friction for r in robots] + [float(m) for m in patches[:, 3]])
    if floor.friction[0] > mu_min:
        floor.friction = [mu_min, floor.friction[1], floor.friction[2]]
    walls = _add_walls(spec, radius)
    patch_names = _add_patches(spec, patches)
    _add_markers(spec, goal_xy, goal_theta, ring)
    _frame_cameras(spec, poses, goal_xy, ring, max(r.body_radius_m for r in robots))
    return tuple(walls), tuple(patch_names)


# ----------------------------------------------------------------------------- reference


def _apply_physics(spec: mujoco.MjSpec, prefix: str, rob: RobotPhysics, informed: bool,
                   template: mujoco.MjSpec, inertia_scale: float = 1.0) -> None:
    """Write one robot's figures into its attached (prefixed) copy."""
    r = rob.wheel_radius_m
    for side, wheel in zip((1.0, -1.0), WHEELS, strict=True):
        body = spec.body(prefix + wheel)
        body.pos = [0.0, side * rob.track_m / 2.0, r]
        geom = spec.geom(prefix + wheel)
        geom.size = [r, 0.0, 0.0]
        geom.friction = [rob.wheel_friction, geom.friction[1], geom.friction[2]]
        side_name = wheel.split("_")[0]
        tire = spec.geom(f"{prefix}{side_name}_tire")
        tire.size = [r, tire.size[1], 0.0]
        hub = spec.geom(f"{prefix}{side_name}_hub")
        hub.size = [0.6 * r, hub.size[1], 0.0]
        spoke = spec.geom(f"{prefix}{side_name}_spoke")
        spoke.size = [0.8 * r, spoke.size[1], spoke.size[2]]
        joint = spec.joint(prefix + wheel)
        joint.armature = rob.armature_kgm2
        joint.damping = [rob.wheel_damping_nms, 0.0, 0.0]  # [linear, higher-order terms]
        act = spec.actuator(prefix + wheel)
        act.ctrlrange = [-rob.stall_torque_nm, rob.stall_torque_nm]
    # chassis mass: total minus the two wheels of the file; inertia scales with mass
    wheel_mass = template.body("left_wheel").mass + template.body("right_wheel").mass
    chassis_mass = rob.mass_kg - wheel_mass
    ref = template.body("chassis")
    chassis = spec.body(prefix + "chassis")
    chassis.mass = chassis_mass
    chassis.inertia = np.asarray(ref.inertia) * (chassis_mass / ref.mass)
    if inertia_scale != 1.0:
        chassis.inertia = np.asarray(chassis.inertia) * inertia_scale
    bumper = spec.geom(prefix + "bumper")
    bumper.size = [rob.body_radius_m, 0.0, 0.0]
    team = "informed" if informed else "uninformed"
    for name in ("plate_4", "lds_head"):
        spec.geom(prefix + name).material = team


def compose_reference(*, poses: np.ndarray, informed: np.ndarray,
                      robots: Sequence[RobotPhysics], names: Sequence[str], radius: float,
                      goal_xy: np.ndarray, goal_theta: float, ring: float | None,
                      dt: float, patches: np.ndarray, inertia: np.ndarray) -> Composed:
    """The scene composed by ``MjSpec.attach_body`` per robot (the specification; O(N^2)).

    Arguments as checked by :func:`rendezvous.sim.model.build_model` (poses (N, 3),
    informed (N,), patches (P, 4), inertia (N,) scale factors). Its
    ``render_xml`` is ``spec.to_xml()``; ``physics_xml`` is the same text (the
    reference keeps every element).
    """
    spec = mujoco.MjSpec.from_file(str(ARENA_XML))
    spec.option.timestep = dt
    template = mujoco.MjSpec.from_file(str(ROBOT_XML))
    for i in range(len(poses)):
        prefix = names[i] + "/"
        robot_spec = mujoco.MjSpec.from_file(str(ROBOT_XML))
        frame = spec.worldbody.add_frame(pos=[poses[i, 0], poses[i, 1], 0.0],
                                         quat=_yaw_quat(poses[i, 2]))
        frame.attach_body(robot_spec.body("chassis"), prefix, "")
        _apply_physics(spec, prefix, robots[i], bool(informed[i]), template, float(inertia[i]))
    walls, patch_names = _finish_arena(spec, poses=poses, robots=robots, radius=radius,
                                       goal_xy=goal_xy, goal_theta=goal_theta, ring=ring,
                                       patches=patches)
    spec.compile()
    xml = spec.to_xml()
    return Composed(xml, xml, walls, patch_names)


# ----------------------------------------------------------------------------- the template


@dataclass(frozen=True)
class _Template:
    defaults: ET.Element       # the robots' default classes (SHARED prefix)
    materials: list            # their materials (SHARED prefix)
    render_body: str           # str.format template of <body name="{p}chassis" ...>
    physics_body: str          # the same without what only rendering needs
    render_actuators: str
    render_sensors: str
    physics_sensors: str
    chassis_inertia: np.ndarray  # (3,) of the file's chassis, kg m^2
    chassis_mass_kg: float     # of the file's chassis
    wheel_mass_kg: float       # the two wheels of the file together


def _token(name: str) -> str:
    return f"@@{name}@@"


def _as_format(text: str) -> str:
    """XML text with @@field@@ tokens -> a str.format template."""
    text = text.replace("{", "{{").replace("}", "}}")
    parts = text.split("@@")
    return "".join(p if k % 2 == 0 else "{" + p + "}" for k, p in enumerate(parts))


def _rename(elem: ET.Element, prefix: str) -> None:
    """Class/material names -> SHARED; element names and references -> the {p} field."""
    for e in elem.iter():
        for key, value in list(e.attrib.items()):
            if not value.startswith(prefix):
                continue
            rest = value[len(prefix):]
            if key in ("class", "childclass", "material") or (e.tag == "material"
                                                              and key == "name"):
                e.set(key, SHARED + rest)
            else:  # name, joint, site, objname, ...
                e.set(key, _token("p") + rest)


def _by_name(root: ET.Element, tag: str, name: str) -> ET.Element:
    for e in root.iter(tag):
        if e.get("name") == _token("p") + name:
            return e
    raise RuntimeError(f"robot template: no <{tag} name={name!r}> in the composed robot "
                       f"(models/turtlebot3_burger.xml and rendezvous.sim.compose disagree)")


def _keep_values(attr: str | None, first: str) -> str:
    """``first`` followed by the template attribute's other values."""
    if attr is None:
        raise RuntimeError("robot template: an attribute the builder writes is missing")
    return " ".join([first] + attr.split()[1:])


@functools.cache
def _template() -> _Template:
    """The robot as the reference composes it, with its per-robot values as fields."""
    # a pose other than the identity, so that the writer keeps the robot's <frame>
    ref = compose_reference(
        poses=np.array([[0.5, 0.25, 0.3]]), informed=np.ones(1, bool), robots=[RobotPhysics()],
        names=[_TEMPLATE_PREFIX[:-1]], radius=2.0, goal_xy=np.zeros(2), goal_theta=0.0,
        ring=None, dt=0.002, patches=np.zeros((0, 4)), inertia=np.ones(1))
    root = ET.fromstring(ref.render_xml)
    p = _TEMPLATE_PREFIX
    defaults = next(d for d in root.find("default") if d.get("class") == p + "main")
    materials = [m for m in root.find("asset") if m.get("name", "").startswith(p)]
    frame = root.find("worldbody").find("frame")
    actuators = list(root.find("actuator"))
    sensors = list(root.find("sensor"))
    for e in [defaults, *materials, frame, *actuators, *sensors]:
        _rename(e, p)
    # the robot's pose on its chassis body instead of a <frame> around it: MuJoCo
    # adds one element less per robot and compiles the same numbers (tests/test_compose.py)
    chassis = _by_name(frame, "body", "chassis")
    chassis.attrib = {"name": chassis.get("name"), "pos": _token("pos"),
                      "quat": _token("quat"),
                      **{k: v for k, v in chassis.attrib.items() if k != "name"}}
    inertial = chassis.find("inertial")
    inertial.set("mass", _token("mass"))
    inertial.set("diaginertia", _token("inertia"))
    bumper = _by_name(frame, "geom", "bumper")
    bumper.set("size", _keep_values(bumper.get("size"), _token("body_r")))
    for part in ("plate_4", "lds_head"):
        _by_name(frame, "geom", part).set("material", _token("team"))
    model = mujoco.MjModel.from_xml_string(ref.render_xml)
    friction = model.geom_friction[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM,
                                                     p + "left_wheel")]
    for wheel, side in zip(WHEELS, ("left_pos", "right_pos"), strict=True):
        _by_name(frame, "body", wheel).set("pos", _token(side))
        joint = _by_name(frame, "joint", wheel)
        joint.set("armature", _token("armature"))
        joint.set("damping", _token("damping"))
        geom = _by_name(frame, "geom", wheel)
        geom.set("size", _token("r"))
        geom.set("friction", " ".join([_token("mu")] + [mujoco_number(f) for f in friction[1:]]))
        s = wheel.split("_")[0]
        for part, field in (("tire", "r"), ("hub", "hub_r"), ("spoke", "spoke_r")):
            g = _by_name(frame, "geom", f"{s}_{part}")
            g.set("size", _keep_values(g.get("size"), _token(field)))
    for act in actuators:
        act.set("ctrlrange", _token("ctrlrange"))
    render_body = ET.tostring(chassis, encoding="unicode")
    # physics: no visual geoms, no site that no sensor reads, no accelerometer
    physics_sensors = [s for s in sensors if s.tag != "accelerometer"]
    read_sites = {s.get("site") for s in physics_sensors if s.get("site")}
    for body in chassis.iter("body"):
        for child in list(body):
            if ((child.tag == "geom" and child.get("class") == SHARED + "visual")
                    or (child.tag == "site" and child.get("name") not in read_sites)):
                body.remove(child)
    physics_body = ET.tostring(chassis, encoding="unicode")
    spec = mujoco.MjSpec.from_file(str(ROBOT_XML))
    return _Template(
        defaults=defaults, materials=materials,
        render_body=_as_format(render_body), physics_body=_as_format(physics_body),
        render_actuators=_as_format("".join(ET.tostring(a, encoding="unicode")
                                            for a in actuators)),
        render_sensors=_as_format("".join(ET.tostring(s, encoding="unicode") for s in sensors)),
        physics_sensors=_as_format("".join(ET.tostring(s, encoding="unicode")
                                           for s in physics_sensors)),
        chassis_inertia=np.asarray(spec.body("chassis").inertia, dtype=float).copy(),
        chassis_mass_kg=float(spec.body("chassis").mass),
        wheel_mass_kg=float(spec.body("left_wheel").mass + spec.body("right_wheel").mass),
    )


def wheel_mass_kg() -> float:
    """Mass of the two wheels of models/turtlebot3_burger.xml together, kg."""
    return _template().wheel_mass_kg


def _fields(prefix: str, pose, rob: RobotPhysics, informed: bool, inertia_scale: float,
            t: _Template) -> dict[str, str]:
    """The template's fields for one robot: the same arithmetic as the reference."""
    g, vec = mujoco_number, mujoco_vector
    r = rob.wheel_radius_m
    chassis_mass = rob.mass_kg - t.wheel_mass_kg
    inertia = t.chassis_inertia * (chassis_mass / t.chassis_mass_kg)
    if inertia_scale != 1.0:
        inertia = inertia * inertia_scale
    return {
        "p": prefix, "pos": vec([pose[0], pose[1], 0.0]),
        "quat": vec(_yaw_quat(pose[2]), unit=True), "mass": g(chassis_mass),
        "inertia": vec(inertia), "body_r": g(rob.body_radius_m),
        "team": "informed" if informed else "uninformed",
        "left_pos": vec([0.0, 1.0 * rob.track_m / 2.0, r]),
        "right_pos": vec([0.0, -1.0 * rob.track_m / 2.0, r]),
        "r": g(r), "hub_r": g(0.6 * r), "spoke_r": g(0.8 * r),
        "armature": g(rob.armature_kgm2), "damping": g(rob.wheel_damping_nms),
        "mu": g(rob.wheel_friction),
        "ctrlrange": vec([-rob.stall_torque_nm, rob.stall_torque_nm]),
    }


_MARK = "__rendezvous_robots__"


def _split(root: ET.Element) -> tuple[str, str, str, str]:
    """The scene's text around the robots' bodies, actuators and sensors."""
    for tag in ("actuator", "sensor"):
        ET.SubElement(ET.SubElement(root, tag), _MARK, kind=tag)
    head, body_end, act_end, tail = ET.tostring(root, encoding="unicode").split(
        f"<{_MARK} kind=")
    return head, body_end.split("/>", 1)[1], act_end.split("/>", 1)[1], tail.split("/>", 1)[1]


def _common_prefix(names: Sequence[str]) -> str:
    first, last = min(names), max(names)
    k = 0
    while k < min(len(first), len(last)) and first[k] == last[k]:
        k += 1
    return first[:k]


def _blocks(prefixes: Sequence[str], size: int) -> list[tuple[int, int, str]]:
    """(start, stop, common prefix): runs of at most ``size`` robots whose element
    prefixes share a non-empty beginning (MuJoCo attaches a block under it)."""
    out, start = [], 0
    n = len(prefixes)
    while start < n:
        stop = start + 1
        common = prefixes[start]
        while stop < n and stop - start < size:
            c = _common_prefix([common, prefixes[stop]])
            if not c:
                break
            common, stop = c, stop + 1
        out.append((start, stop, common))
        start = stop
    return out


@dataclass(frozen=True)
class Composed:
    """The scene as MJCF, and the parts :meth:`compile_physics` attaches.

    Attributes:
      render_xml: the whole scene (robots with their visual geoms).
      physics_xml: the scene without what only rendering needs (module docstring);
        the robots come after the goal and ring bodies, as :meth:`compile_physics`
        orders them.
      wall_names: (K,) names of the wall-ring segments.
      patch_names: (P,) names of the floor patches' visual disks.
    """

    render_xml: str
    physics_xml: str
    wall_names: tuple[str, ...]
    patch_names: tuple[str, ...]
    arena_xml: str = dataclasses.field(repr=False, default="")
    fields: tuple = dataclasses.field(repr=False, default=())

    def compile_physics(self, *, block_size: int | None = None) -> mujoco.MjModel:
        """The physics model, compiled as ``MjModel.from_xml_string(physics_xml)`` is,
        bit for bit, in time about linear in N (before MuJoCo's own compiler).

        MuJoCo rebuilds a spec's element lists whenever it adds an element, so
        parsing N robots in one go costs O(N^2) element visits. Here blocks of
        about sqrt(40 N) robots are parsed apart (small) and attached to the arena
        (one list rebuild per block), O(N^1.5) in all.
        """
        if not self.fields:
            return mujoco.MjModel.from_xml_string(self.physics_xml)
        t = _template()
        n = len(self.fields)
        size = block_size or max(1, math.ceil(math.sqrt(40.0 * n)))
        blocks = _blocks([f["p"] for f in self.fields], size)
        if len(blocks) > 4 * math.ceil(n / size):  # names without common beginnings
            return mujoco.MjModel.from_xml_string(self.physics_xml)
        spec = mujoco.MjSpec.from_string(self.arena_xml)
        compiler = ET.tostring(ET.fromstring(self.arena_xml).find("compiler"),
                               encoding="unicode")
        defaults = ET.tostring(t.defaults, encoding="unicode")
        for k, (start, stop, common) in enumerate(blocks):
            # each block's default classes get their own names (they are copied along)
            own = f'class="{SHARED[:-1]}_{k}/'
            fields = [dict(f, p=f["p"][len(common):]) for f in self.fields[start:stop]]
            body, acts, sens, dflt = (x.replace('class="' + SHARED, own) for x in (
                t.physics_body, t.render_actuators, t.physics_sensors, defaults))
            block = "".join([
                "<mujoco>", compiler, "<default>", dflt, "</default><worldbody>",
                *(body.format_map(f) for f in fields), "</worldbody><actuator>",
                *(acts.format_map(f) for f in fields), "</actuator><sensor>",
                *(sens.format_map(f) for f in fields), "</sensor></mujoco>"])
            spec.attach(mujoco.MjSpec.from_string(block), frame=spec.worldbody.add_frame(),
                        prefix=common)
        return spec.compile()


def compose(*, poses: np.ndarray, informed: np.ndarray, robots: Sequence[RobotPhysics],
            names: Sequence[str], radius: float, goal_xy: np.ndarray, goal_theta: float,
            ring: float | None, dt: float, patches: np.ndarray,
            inertia: np.ndarray) -> Composed:
    """The scene composed from the robot template (linear in N; arguments as the reference)."""
    t = _template()
    spec = mujoco.MjSpec.from_file(str(ARENA_XML))
    spec.option.timestep = dt
    walls, patch_names = _finish_arena(spec, poses=poses, robots=robots, radius=radius,
                                       goal_xy=goal_xy, goal_theta=goal_theta, ring=ring,
                                       patches=patches)
    spec.compile()
    arena_xml = spec.to_xml()
    fields = tuple(_fields(names[i] + "/", poses[i], robots[i], bool(informed[i]),
                           float(inertia[i]), t) for i in range(len(poses)))

    def scene(body: str, sensors: str, *, materials: bool, robots_last: bool) -> str:
        root = ET.fromstring(arena_xml)
        root.find("default").append(t.defaults)
        if materials:
            asset = root.find("asset")
            for m in t.materials:
                asset.append(m)
        world = root.find("worldbody")
        at = len(world) if robots_last else next(
            (k for k, e in enumerate(world) if e.tag == "body"), len(world))
        world.insert(at, ET.Element(_MARK, kind="body"))
        head, body_end, act_end, tail = _split(root)
        return "".join([head, *(body.format_map(f) for f in fields), body_end,
                        *(t.render_actuators.format_map(f) for f in fields), act_end,
                        *(sensors.format_map(f) for f in fields), tail])

    return Composed(
        render_xml=scene(t.render_body, t.render_sensors, materials=True, robots_last=False),
        physics_xml=scene(t.physics_body, t.physics_sensors, materials=False,
                          robots_last=True),
        wall_names=walls, patch_names=patch_names, arena_xml=arena_xml, fields=fields)
