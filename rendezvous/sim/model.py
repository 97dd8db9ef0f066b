"""The model builder: N prefixed TurtleBot3 copies in the arena, with named handles.

Every part that needs a MuJoCo model (the MuJoCo plant, video rendering, the
dm_control environment) calls :func:`build_model`. It composes
``models/arena.xml`` and N copies of ``models/turtlebot3_burger.xml``
(:mod:`rendezvous.sim.compose`: the arena through :class:`mujoco.MjSpec`, the
robots from one template, each robot's elements prefixed ``"<name>/"`` and its
physical figures written from its :class:`~rendezvous.scenario.robot.RobotPhysics`;
wall ring, goal marker with its theta* arrow, rendezvous-region ring, camera
framing), compiles it once, and returns a :class:`BuiltModel`: the ``MjModel``, the
composed XML and integer id/address arrays looked up by name. Nothing
downstream uses hard-coded indices.

``visuals=False`` compiles the physics model: the scene without the robots'
visual geoms, the sites no sensor reads and the accelerometer. It steps bit for
bit like the whole scene (what the MuJoCo plant of a run uses, rendezvous.run.backends);
its ``xml`` is still the whole scene (what videos render).

Conventions: world z is up; the workspace disk is centred on the world origin;
a robot's pose (x, y, theta) is the pose of its ``chassis`` body, whose origin
lies on the floor under the midpoint of the wheel axle.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from ..core import portable as pm
from ..errors import ScenarioError, SimulationError, real_number
from ..scenario.robot import RobotPhysics
from .compose import (
    ARENA_XML,
    MODELS_DIR,
    ROBOT_XML,
    SCENE_ROBOT_XML,
    WHEELS,
    compose,
    wheel_mass_kg,
)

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

CAMERAS = ("overview", "tracking")
"""Cameras of the arena: top-down view framing the scenario; view following the team."""

@dataclass(frozen=True, eq=False)
class BuiltModel:
    """A compiled model of N robots in the arena, with named handles.

    All arrays are read-only int arrays (ids or addresses into the model / data
    arrays); (N, 2) arrays are ordered [left, right] (see :data:`WHEELS`).

    Attributes:
      model: the compiled ``mujoco.MjModel`` (the whole scene, or the physics model:
        ``visuals``).
      xml: the whole scene as MJCF (robots with their visual geoms: what videos and
        a run directory's model.xml hold); self-contained (builtin textures only),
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
      physics_xml: the physics model as MJCF: the scene without the robots' visual
        geoms, the sites no sensor reads and the accelerometer (rendezvous.sim.compose).
      visuals: ``model`` is compiled from ``xml`` (True) or from ``physics_xml``
        (False: the physics model, which steps bit for bit like the whole scene).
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
    physics_xml: str | None = None
    visuals: bool = True

    @property
    def n_robots(self) -> int:
        return len(self.names)

    def bind(self, model: mujoco.MjModel, *, visuals: bool | None = None) -> BuiltModel:
        """These handles for ``model``, another compilation of this scene (e.g. of
        ``xml`` when this is the physics model): ids and addresses looked up by name
        in ``model``; the rest is kept. ``visuals``: whether ``model`` was compiled from
        ``xml`` (default: guessed from its geom count).

        Raises:
          ScenarioError: ``model`` has other joints or actuators (another scene).
        """
        if model is self.model:
            return self
        if (model.nq, model.nv, model.nu) != (self.model.nq, self.model.nv, self.model.nu):
            raise ScenarioError("model", f"must be a compilation of this scene: nq, nv, nu = "
                                         f"{model.nq}, {model.nv}, {model.nu}, the scene has "
                                         f"{self.model.nq}, {self.model.nv}, {self.model.nu}")
        geom = mujoco.mjtObj.mjOBJ_GEOM
        walls = [mujoco.mj_id2name(self.model, geom, int(g)) for g in self.wall_geom_ids]
        patches = [mujoco.mj_id2name(self.model, geom, int(g)) for g in self.patch_geom_ids]
        if visuals is None:  # the physics model has fewer geoms than the whole scene
            visuals = self.visuals if model.ngeom == self.model.ngeom else not self.visuals
        return _handles(model, self.xml, self.physics_xml, bool(visuals), self.names,
                        self.robots, self.informed, self.workspace_radius_m, self.goal_xy,
                        self.goal_theta_rad, self.rendezvous_radius_m, walls, self.patches,
                        patches)


# ----------------------------------------------------------------------------- checks


def _check_positive(field: str, value: float) -> float:
    value = real_number(field, value)
    if not (math.isfinite(value) and value > 0.0):
        raise ScenarioError(field, f"must be a finite number > 0, got {value!r}")
    return value


def _check_nonnegative(field: str, value: float) -> float:
    value = real_number(field, value)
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
    dist = pm.hypot(poses[:, 0], poses[:, 1]) + body
    if np.any(dist > radius):
        i = int(np.argmax(dist - radius))
        raise ScenarioError(
            "poses", f"robot {i} at ({poses[i, 0]:.3f}, {poses[i, 1]:.3f}) m reaches "
            f"{dist[i]:.3f} m from the centre, beyond workspace_radius_m = {radius:.3f} m"
        )
    if math.hypot(*goal_xy) >= radius:
        raise ScenarioError(
            "goal_xy", f"({goal_xy[0]:.3f}, {goal_xy[1]:.3f}) m lies outside the workspace "
            f"(radius {radius:.3f} m)"
        )
    n = len(poses)
    if n > 1:
        d = pm.hypot(*(poses[:, None, :2] - poses[None, :, :2]).transpose(2, 0, 1))
        gap = d - (body[:, None] + body[None, :]) + np.eye(n) * 1e9
        if np.any(gap < -1e-9):
            i, j = (int(k) for k in np.unravel_index(np.argmin(gap), gap.shape))
            raise ScenarioError(
                "poses", f"robots {i} and {j} overlap: centres {d[i, j]:.3f} m apart, less than "
                f"the sum of their body radii {body[i] + body[j]:.3f} m"
            )


# ----------------------------------------------------------------------------- build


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
    visuals: bool = True,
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
      visuals: compile the whole scene (True) or the physics model (False: without
        what only rendering needs; it steps bit for bit like the whole scene).

    Composition and compilation take time about linear in N, plus MuJoCo's
    compiler's O(N^2) constants (body_invweight0: a dense solve per body): about
    1 s for N = 1000 on this machine (docs/results/large-teams.md).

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

    wheel_mass = wheel_mass_kg()
    for i, rob in enumerate(robots):
        if rob.mass_kg <= wheel_mass:
            raise ScenarioError(f"robots[{i}].mass_kg", f"must exceed the mass of the two wheels "
                                                        f"({wheel_mass:g} kg), got {rob.mass_kg!r}")
    scene = compose(poses=poses, informed=informed, robots=robots, names=names, radius=radius,
                    goal_xy=goal_xy, goal_theta=goal_theta, ring=ring, dt=dt, patches=patch_arr,
                    inertia=inertia)
    # Compiled once, from the XML: the MjModel here and every later reader of the XML
    # (video, dm_control) hold one and the same model (the XML keeps 6 significant
    # digits); the initial poses are read back from it.
    model = (mujoco.MjModel.from_xml_string(scene.render_xml) if visuals
             else scene.compile_physics())
    return _handles(model, scene.render_xml, scene.physics_xml, visuals, names, robots,
                    informed, radius, goal_xy, goal_theta, ring, scene.wall_names, patch_arr,
                    scene.patch_names)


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


def _handles(model, xml, physics_xml, visuals, names, robots, informed, radius, goal_xy,
             goal_theta, ring, walls, patches, patch_names) -> BuiltModel:
    O = mujoco.mjtObj

    def per_robot(obj, suffix):
        return _ids(model, obj, [f"{nm}/{suffix}" for nm in names])

    def per_wheel(obj, fmt="{}"):
        return np.stack([_ids(model, obj, [f"{nm}/{fmt.format(w)}" for nm in names])
                         for w in WHEELS], axis=1)

    chassis = per_robot(O.mjOBJ_BODY, "chassis")
    free = per_robot(O.mjOBJ_JOINT, "root")
    q0 = model.qpos0[model.jnt_qposadr[free][:, None] + np.arange(7)]
    yaw = pm.arctan2(2.0 * (q0[:, 3] * q0[:, 6] + q0[:, 4] * q0[:, 5]),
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
        patches=_frozen(np.asarray(patches, dtype=float).reshape(-1, 4).copy()),
        patch_geom_ids=_frozen(_ids(model, O.mjOBJ_GEOM, list(patch_names))),
        physics_xml=physics_xml,
        visuals=bool(visuals),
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
      ScenarioError: a robot's wheels sink so far that r - p/2 is not above r/2 (tiny
        wheels, or a physics step that softens the contacts).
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
    r_eff = (radius - pen / 2.0).mean(axis=1)
    sunk = ~(r_eff > radius.mean(axis=1) / 2.0)  # (NaN too)
    if np.any(sunk):
        i = int(np.argmax(sunk))
        raise ScenarioError(
            f"robots[{i}].wheel_radius_m",
            f"robot {built.names[i]!r}: its wheels (radius {radius[i].mean():g} m) sink "
            f"{pen[i].mean() * 1e3:.3g} mm into the floor at rest in MuJoCo (at a physics step "
            f"of {model.opt.timestep:g} s): the rolling radius r - p/2 = {r_eff[i]:.3g} m is "
            "not above r/2; larger wheels, a lighter robot or a shorter physics step")
    return r_eff
