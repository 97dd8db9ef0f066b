"""The model builder: N prefixed TurtleBot3 copies in the arena, with named handles.

Every part that needs a MuJoCo model (the MuJoCo plant, video rendering, the
dm_control environment) calls :func:`build_model`. It composes
``models/arena.xml`` and N copies of ``models/turtlebot3_burger.xml`` with
:class:`mujoco.MjSpec` (one frame per robot, ``frame.attach_body`` with the
prefix ``"<name>/"``), writes each robot's physical figures from its
:class:`~rendezvous.scenario.robot.RobotPhysics`, adds the scenario-dependent parts
(wall ring, goal marker with its theta* arrow, rendezvous-region ring, camera
framing), compiles, and returns a :class:`BuiltModel`: the ``MjModel``, the
composed XML and integer id/address arrays looked up by name. Nothing
downstream uses hard-coded indices.

Conventions: world z is up; the workspace disk is centred on the world origin;
a robot's pose (x, y, theta) is the pose of its ``chassis`` body, whose origin
lies on the floor under the midpoint of the wheel axle.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from ..errors import ScenarioError, SimulationError
from ..scenario.robot import RobotPhysics

__all__ = [
    "MODELS_DIR",
    "ROBOT_XML",
    "ARENA_XML",
    "SCENE_ROBOT_XML",
    "WHEELS",
    "CAMERAS",
    "BuiltModel",
    "build_model",
    "calibrate_rolling_radius",
]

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

CAMERAS = ("overview", "tracking")
"""Cameras of the arena: top-down view framing the scenario; view following the team."""

_WALL_THICKNESS_M = 0.10
_WALL_HEIGHT_M = 0.30
_WALL_MAX_GAP_M = 0.01  # polygon vertices lie at most this far outside the circle R_w
_RING_SEGMENTS = 96
_RING_TUBE_M = 0.012
_ARROW_LENGTH_M = 0.30
_ASPECT = 16.0 / 9.0  # of offwidth x offheight in arena.xml, used to frame `overview`


@dataclass(frozen=True, eq=False)
class BuiltModel:
    """A compiled model of N robots in the arena, with named handles.

    All arrays are read-only int arrays (ids or addresses into the model / data
    arrays); (N, 2) arrays are ordered [left, right] (see :data:`WHEELS`).

    Attributes:
      model: the compiled ``mujoco.MjModel``.
      xml: the composed model as MJCF; self-contained (builtin textures only),
        loads with ``mujoco.MjModel.from_xml_string`` and
        ``dm_control.mujoco.Physics.from_xml_string``.
      names: (N,) robot names; robot i's elements are named ``f"{names[i]}/..."``.
      robots: (N,) the RobotPhysics each robot was built from.
      informed: (N,) bool, which robots know the goal (coloured apart).
      initial_poses: (N, 3) x (m), y (m), theta (rad) the robots start from, read
        back from the compiled model (the XML keeps 6 significant digits).
      workspace_radius_m: radius of the wall ring's inner face, m.
      goal_xy: (2,) goal position p*, m.
      goal_theta_rad: goal heading theta*, rad.
      rendezvous_radius_m: radius of the drawn rendezvous ring, m (None: none).
      physics_dt_s: the model's timestep, s (as compiled from the XML).
      chassis_body_ids: (N,) body id of each chassis.
      free_joint_ids: (N,) id of each chassis free joint.
      free_qpos_adr: (N,) qpos address of each free joint (7 values: x y z qw qx qy qz).
      free_qvel_adr: (N,) qvel address of each free joint (6 values: linear velocity
        in the world frame, angular velocity in the chassis frame).
      wheel_body_ids, wheel_joint_ids, wheel_qpos_adr, wheel_qvel_adr, wheel_dof_adr,
        actuator_ids, wheel_geom_ids: (N, 2) per wheel.
      body_geom_ids: (N,) the body-disk collider ("bumper") of each robot.
      caster_geom_ids: (N,) the ball-caster collider of each robot.
      floor_geom_id: the floor plane.
      wall_geom_ids: (K,) the wall-ring segments.
      wheel_speed_sensor_adr: (N, 2) sensordata address of the wheel jointvel encoders.
      wheel_angle_sensor_adr: (N, 2) sensordata address of the wheel jointpos encoders.
      gyro_sensor_adr: (N,) sensordata address of each gyro (3 values, chassis frame).
      chassis_pos_sensor_adr: (N,) sensordata address of framepos (3 values).
      chassis_quat_sensor_adr: (N,) sensordata address of framequat (4 values).
      patches: (P, 4) low-friction floor disks x_m, y_m, radius_m, mu (P = 0: none);
        the MuJoCo plant lowers a wheel's mu to the patch's while its centre is over
        one (MuJoCo takes the element-wise max of two geoms' mu, so a floor geom of
        lower mu alone changes nothing); the floor's mu is at or below every patch's.
      patch_geom_ids: (P,) the patches' visual disks (no collision).
    """

    model: mujoco.MjModel
    xml: str
    names: tuple[str, ...]
    robots: tuple[RobotPhysics, ...]
    informed: np.ndarray
    initial_poses: np.ndarray
    workspace_radius_m: float
    goal_xy: np.ndarray
    goal_theta_rad: float
    rendezvous_radius_m: float | None
    physics_dt_s: float
    chassis_body_ids: np.ndarray
    free_joint_ids: np.ndarray
    free_qpos_adr: np.ndarray
    free_qvel_adr: np.ndarray
    wheel_body_ids: np.ndarray
    wheel_joint_ids: np.ndarray
    wheel_qpos_adr: np.ndarray
    wheel_qvel_adr: np.ndarray
    wheel_dof_adr: np.ndarray
    actuator_ids: np.ndarray
    wheel_geom_ids: np.ndarray
    body_geom_ids: np.ndarray
    caster_geom_ids: np.ndarray
    floor_geom_id: int
    wall_geom_ids: np.ndarray
    wheel_speed_sensor_adr: np.ndarray
    wheel_angle_sensor_adr: np.ndarray
    gyro_sensor_adr: np.ndarray
    chassis_pos_sensor_adr: np.ndarray
    chassis_quat_sensor_adr: np.ndarray
    patches: np.ndarray = dataclasses.field(
        default_factory=lambda: _frozen(np.zeros((0, 4))))
    patch_geom_ids: np.ndarray = dataclasses.field(
        default_factory=lambda: _frozen(np.zeros(0, dtype=np.int64)))

    @property
    def n_robots(self) -> int:
        return len(self.names)


# ----------------------------------------------------------------------------- checks


def _check_positive(field: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise ScenarioError(field, f"must be a finite number > 0, got {value!r}")
    return value


def _check_nonnegative(field: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value >= 0.0):
        raise ScenarioError(field, f"must be a finite number >= 0, got {value!r}")
    return value


def _check_poses(poses) -> np.ndarray:
    arr = np.asarray(poses, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] < 1:
        raise ScenarioError(
            "poses", f"must have shape (N, 3) with N >= 1 (x m, y m, theta rad), got {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        bad = int(np.argwhere(~np.isfinite(arr))[0, 0])
        raise ScenarioError("poses", f"must be finite; robot {bad} has {arr[bad].tolist()}")
    return arr


def _check_informed(informed, n: int) -> np.ndarray:
    arr = np.asarray(informed)
    if arr.shape != (n,):
        raise ScenarioError("informed",
                            f"must have shape ({n},) (one bool per robot), got {arr.shape}")
    if arr.dtype != bool:
        if not np.all((arr == 0) | (arr == 1)):
            raise ScenarioError("informed", f"must hold booleans, got {arr.tolist()}")
        arr = arr.astype(bool)
    return arr


def _check_robots(robots, n: int) -> tuple[RobotPhysics, ...]:
    robots = tuple(robots)
    if len(robots) != n:
        raise ScenarioError("robots",
                            f"must hold {n} RobotPhysics (one per pose), got {len(robots)}")
    for i, rob in enumerate(robots):
        if not isinstance(rob, RobotPhysics):
            raise ScenarioError(f"robots[{i}]", f"must be a RobotPhysics, got {type(rob).__name__}")
        for name in ("wheel_radius_m", "track_m", "body_radius_m", "mass_kg", "wheel_friction",
                     "stall_torque_nm"):
            _check_positive(f"robots[{i}].{name}", getattr(rob, name))
        for name in ("armature_kgm2", "wheel_damping_nms"):
            _check_nonnegative(f"robots[{i}].{name}", getattr(rob, name))
    return robots


def _check_names(names, n: int) -> tuple[str, ...]:
    if names is None:
        return tuple(f"robot{i}" for i in range(n))
    names = tuple(names)
    if len(names) != n:
        raise ScenarioError("names", f"must hold {n} names (one per robot), got {len(names)}")
    for i, name in enumerate(names):
        if not isinstance(name, str) or not name or "/" in name or name != name.strip():
            raise ScenarioError(
                f"names[{i}]", f"must be a non-empty string without '/' or surrounding spaces, "
                f"got {name!r}"
            )
    if len(set(names)) != n:
        dup = sorted({x for x in names if names.count(x) > 1})
        raise ScenarioError("names", f"must be unique, repeated: {', '.join(dup)}")
    return names


def _check_xy(field: str, value) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ScenarioError(field, f"must be 2 finite numbers (x m, y m), got {value!r}")
    return arr


def _check_layout(poses: np.ndarray, robots, radius: float, goal_xy: np.ndarray) -> None:
    body = np.array([r.body_radius_m for r in robots])
    dist = np.hypot(poses[:, 0], poses[:, 1]) + body
    if np.any(dist > radius):
        i = int(np.argmax(dist - radius))
        raise ScenarioError(
            "poses", f"robot {i} at ({poses[i, 0]:.3f}, {poses[i, 1]:.3f}) m reaches "
            f"{dist[i]:.3f} m from the centre, beyond workspace_radius_m = {radius:.3f} m"
        )
    if np.hypot(*goal_xy) >= radius:
        raise ScenarioError(
            "goal_xy", f"({goal_xy[0]:.3f}, {goal_xy[1]:.3f}) m lies outside the workspace "
            f"(radius {radius:.3f} m)"
        )
    n = len(poses)
    if n > 1:
        d = np.hypot(*(poses[:, None, :2] - poses[None, :, :2]).transpose(2, 0, 1))
        gap = d - (body[:, None] + body[None, :]) + np.eye(n) * 1e9
        if np.any(gap < -1e-9):
            i, j = (int(k) for k in np.unravel_index(np.argmin(gap), gap.shape))
            raise ScenarioError(
                "poses", f"robots {i} and {j} overlap: centres {d[i, j]:.3f} m apart, less than "
                f"the sum of their body radii {body[i] + body[j]:.3f} m"
            )


# ----------------------------------------------------------------------------- build


def _yaw_quat(theta: float) -> list[float]:
    return [math.cos(theta / 2.0), 0.0, 0.0, math.sin(theta / 2.0)]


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
    spread = float(np.max(np.hypot(*(poses[:, :2] - com).T))) + body
    scale = max(1.0, spread / 1.5)
    track = spec.camera("tracking")
    track.pos = [com[0], com[1] - 2.5 * scale, 2.0 * scale]


def build_model(
    *,
    poses: np.ndarray,
    informed: np.ndarray,
    robots: Sequence[RobotPhysics],
    workspace_radius_m: float,
    goal_xy=(0.0, 0.0),
    goal_theta_rad: float = 0.0,
    rendezvous_radius_m: float | None = None,
    physics_dt_s: float = 0.002,
    names: Sequence[str] | None = None,
    patches=None,
    chassis_inertia_scale=None,
) -> BuiltModel:
    """Compose the arena and N robots and compile them.

    Args:
      poses: (N, 3) initial x (m), y (m), theta (rad) of each robot, N >= 1. Robots
        must lie inside the workspace and must not overlap (body disks).
      informed: (N,) bool, robots that know the goal; drawn in the "informed" colour.
      robots: (N,) physical figures of each robot (wheel radius, track, mass, wheel
        friction mu, stall torque -> actuator ctrlrange, armature, damping, body radius).
      workspace_radius_m: radius R_w of the wall ring's inner face, centred on the origin, m.
      goal_xy: (2,) goal position p*, m (drawn as a disk; visual only).
      goal_theta_rad: goal heading theta*, rad (drawn as an arrow; visual only).
      rendezvous_radius_m: radius of the rendezvous-region ring drawn around p* (visual
        only), m; None draws no ring.
      physics_dt_s: MuJoCo timestep, s.
      names: (N,) robot names (element prefixes); default ``robot0 .. robot{N-1}``.
      patches: (P, 4) low-friction floor disks x_m, y_m, radius_m (> 0), mu (> 0),
        drawn as translucent disks; the floor's mu is lowered to at most the
        smallest patch mu; the MuJoCo plant applies them (see BuiltModel.patches).
        None = none.
      chassis_inertia_scale: (N,) factor (> 0) on each chassis' rotational inertia
        (on top of the scaling with mass); None = 1.

    Returns:
      The compiled :class:`BuiltModel`.

    Raises:
      ScenarioError: an argument is out of range; the message names it and the range.
    """
    poses = _check_poses(poses)
    n = poses.shape[0]
    informed = _check_informed(informed, n)
    robots = _check_robots(robots, n)
    names = _check_names(names, n)
    radius = _check_positive("workspace_radius_m", workspace_radius_m)
    goal_xy = _check_xy("goal_xy", goal_xy)
    goal_theta = float(goal_theta_rad)
    if not math.isfinite(goal_theta):
        raise ScenarioError("goal_theta_rad", f"must be finite, got {goal_theta_rad!r}")
    ring = None
    if rendezvous_radius_m is not None:
        ring = _check_positive("rendezvous_radius_m", rendezvous_radius_m)
    dt = _check_positive("physics_dt_s", physics_dt_s)
    _check_layout(poses, robots, radius, goal_xy)
    patch_arr = _check_patches(patches)
    inertia = _check_inertia_scale(chassis_inertia_scale, n)

    spec = mujoco.MjSpec.from_file(str(ARENA_XML))
    spec.option.timestep = dt
    template = mujoco.MjSpec.from_file(str(ROBOT_XML))
    wheel_mass = template.body("left_wheel").mass + template.body("right_wheel").mass
    for i, rob in enumerate(robots):
        if rob.mass_kg <= wheel_mass:
            raise ScenarioError(f"robots[{i}].mass_kg", f"must exceed the mass of the two wheels "
                                                        f"({wheel_mass:g} kg), got {rob.mass_kg!r}")
    for i in range(n):
        prefix = names[i] + "/"
        robot_spec = mujoco.MjSpec.from_file(str(ROBOT_XML))
        frame = spec.worldbody.add_frame(pos=[poses[i, 0], poses[i, 1], 0.0],
                                         quat=_yaw_quat(poses[i, 2]))
        frame.attach_body(robot_spec.body("chassis"), prefix, "")
        _apply_physics(spec, prefix, robots[i], bool(informed[i]), template,
                       float(inertia[i]))
    # MuJoCo takes the element-wise max of two geoms' friction: keep the floor's mu
    # at or below every wheel's so the wheel's mu is the contact's mu.
    floor = spec.geom("floor")
    mu_min = min([r.wheel_friction for r in robots] + [float(m) for m in patch_arr[:, 3]])
    if floor.friction[0] > mu_min:
        floor.friction = [mu_min, floor.friction[1], floor.friction[2]]
    walls = _add_walls(spec, radius)
    patch_names = _add_patches(spec, patch_arr)
    _add_markers(spec, goal_xy, goal_theta, ring)
    _frame_cameras(spec, poses, goal_xy, ring, max(r.body_radius_m for r in robots))

    spec.compile()
    xml = spec.to_xml()
    # The XML writer keeps 6 significant digits. Compile the model from the XML, so
    # that the MjModel here and every later reader of `xml` (video, dm_control) hold
    # one and the same model; the initial poses are read back from it.
    model = mujoco.MjModel.from_xml_string(xml)
    built = _handles(model, xml, names, robots, informed, radius, goal_xy, goal_theta, ring,
                     walls)
    if len(patch_arr):
        built = dataclasses.replace(
            built, patches=_frozen(patch_arr.copy()),
            patch_geom_ids=_frozen(_ids(model, mujoco.mjtObj.mjOBJ_GEOM, patch_names)))
    return built


def _check_patches(patches) -> np.ndarray:
    if patches is None:
        return np.zeros((0, 4))
    arr = np.asarray(patches, dtype=float)
    if arr.size == 0:
        return np.zeros((0, 4))
    if arr.ndim != 2 or arr.shape[1] != 4 or not np.all(np.isfinite(arr)):
        raise ScenarioError("patches", f"must have shape (P, 4) of finite numbers (x m, y m, "
                                       f"radius m, mu), got shape {arr.shape}")
    for k, (_, _, r, mu) in enumerate(arr):
        if not (r > 0.0 and mu > 0.0):
            raise ScenarioError(f"patches[{k}]", f"radius_m and mu must be > 0, got {r!r}, {mu!r}")
    return arr


def _check_inertia_scale(value, n: int) -> np.ndarray:
    if value is None:
        return np.ones(n)
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0.0):
        raise ScenarioError("chassis_inertia_scale",
                            f"must be {n} finite numbers > 0, got {value!r}")
    return arr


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


def _ids(model: mujoco.MjModel, obj: mujoco.mjtObj, names: Sequence[str]) -> np.ndarray:
    out = np.empty(len(names), dtype=np.int64)
    for k, name in enumerate(names):
        idx = mujoco.mj_name2id(model, obj, name)
        if idx < 0:  # the model files and this module disagree: a bug, not a user error
            raise RuntimeError(f"model has no {obj.name} named {name!r}")
        out[k] = idx
    return out


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


def _handles(model, xml, names, robots, informed, radius, goal_xy, goal_theta, ring,
             walls) -> BuiltModel:
    O = mujoco.mjtObj

    def per_robot(obj, suffix):
        return _ids(model, obj, [f"{nm}/{suffix}" for nm in names])

    def per_wheel(obj, fmt="{}"):
        return np.stack([_ids(model, obj, [f"{nm}/{fmt.format(w)}" for nm in names])
                         for w in WHEELS], axis=1)

    chassis = per_robot(O.mjOBJ_BODY, "chassis")
    free = per_robot(O.mjOBJ_JOINT, "root")
    q0 = model.qpos0[model.jnt_qposadr[free][:, None] + np.arange(7)]
    yaw = np.arctan2(2.0 * (q0[:, 3] * q0[:, 6] + q0[:, 4] * q0[:, 5]),
                     1.0 - 2.0 * (q0[:, 5] ** 2 + q0[:, 6] ** 2))
    poses = np.stack([q0[:, 0], q0[:, 1], yaw], axis=1)
    wheel_j = per_wheel(O.mjOBJ_JOINT)
    speed_s = per_wheel(O.mjOBJ_SENSOR)
    angle_s = per_wheel(O.mjOBJ_SENSOR, "{}_angle")
    return BuiltModel(
        model=model,
        xml=xml,
        names=tuple(names),
        robots=tuple(robots),
        informed=_frozen(informed.copy()),
        initial_poses=_frozen(poses.copy()),
        workspace_radius_m=radius,
        goal_xy=_frozen(goal_xy.copy()),
        goal_theta_rad=goal_theta,
        rendezvous_radius_m=ring,
        physics_dt_s=float(model.opt.timestep),
        chassis_body_ids=_frozen(chassis),
        free_joint_ids=_frozen(free),
        free_qpos_adr=_frozen(model.jnt_qposadr[free].astype(np.int64)),
        free_qvel_adr=_frozen(model.jnt_dofadr[free].astype(np.int64)),
        wheel_body_ids=_frozen(per_wheel(O.mjOBJ_BODY)),
        wheel_joint_ids=_frozen(wheel_j),
        wheel_qpos_adr=_frozen(model.jnt_qposadr[wheel_j].astype(np.int64)),
        wheel_qvel_adr=_frozen(model.jnt_dofadr[wheel_j].astype(np.int64)),
        wheel_dof_adr=_frozen(model.jnt_dofadr[wheel_j].astype(np.int64)),
        actuator_ids=_frozen(per_wheel(O.mjOBJ_ACTUATOR)),
        wheel_geom_ids=_frozen(per_wheel(O.mjOBJ_GEOM)),
        body_geom_ids=_frozen(per_robot(O.mjOBJ_GEOM, "bumper")),
        caster_geom_ids=_frozen(per_robot(O.mjOBJ_GEOM, "caster")),
        floor_geom_id=int(_ids(model, O.mjOBJ_GEOM, ["floor"])[0]),
        wall_geom_ids=_frozen(_ids(model, O.mjOBJ_GEOM, walls)),
        wheel_speed_sensor_adr=_frozen(model.sensor_adr[speed_s].astype(np.int64)),
        wheel_angle_sensor_adr=_frozen(model.sensor_adr[angle_s].astype(np.int64)),
        gyro_sensor_adr=_frozen(model.sensor_adr[per_robot(O.mjOBJ_SENSOR, "gyro")]
                                .astype(np.int64)),
        chassis_pos_sensor_adr=_frozen(model.sensor_adr[per_robot(O.mjOBJ_SENSOR, "chassis_pos")]
                                       .astype(np.int64)),
        chassis_quat_sensor_adr=_frozen(
            model.sensor_adr[per_robot(O.mjOBJ_SENSOR, "chassis_quat")].astype(np.int64)),
    )


# ----------------------------------------------------------------------------- calibration


def calibrate_rolling_radius(built: BuiltModel, *, settle_s: float = 0.3) -> np.ndarray:
    """Rolling radius r_eff of each robot's wheels, measured at rest, m.

    MuJoCo's soft contacts let a wheel sink into the floor by a penetration p
    (about 0.4 mm for the default robot) and place the contact point half-way
    through it, at r - p/2 from the wheel centre; friction holds that point still,
    so a wheel turning at w (rad/s) moves its centre at w (r - p/2). Settles a
    fresh copy of the model with zero torque for ``settle_s`` and returns the mean
    r - p/2 of each robot's two wheel-floor contacts.

    Args:
      built: the model.
      settle_s: settling time, s (> 0).

    Returns:
      (N,) float array, m.

    Raises:
      SimulationError: a wheel does not touch the floor after settling.
    """
    settle_s = _check_positive("settle_s", settle_s)
    model = built.model
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    for _ in range(max(1, round(settle_s / model.opt.timestep))):
        mujoco.mj_step(model, data)
    mujoco.mj_forward(model, data)
    n = built.n_robots
    pen = np.full((n, 2), np.nan)
    wheel_of = {int(g): (i, k) for (i, k), g in np.ndenumerate(built.wheel_geom_ids)}
    floor = built.floor_geom_id
    for c in data.contact[: data.ncon]:
        g1, g2 = int(c.geom1), int(c.geom2)
        if floor not in (g1, g2):
            continue
        hit = wheel_of.get(g2 if g1 == floor else g1)
        if hit is not None:
            pen[hit] = -float(c.dist)
    if np.any(np.isnan(pen)):
        i, k = (int(v) for v in np.argwhere(np.isnan(pen))[0])
        raise SimulationError(
            f"calibrate_rolling_radius: {built.names[i]}/{WHEELS[k]} does not touch the floor "
            f"after settling {settle_s} s", time_s=data.time)
    radius = model.geom_size[built.wheel_geom_ids, 0]
    return (radius - pen / 2.0).mean(axis=1)
