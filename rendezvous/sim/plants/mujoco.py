"""The MuJoCo plant: N TurtleBot3 robots in physics, driven through their motor drivers.

Multi-rate loop (each period an exact whole multiple of the next, checked):

    control period  = k x motor period     (the (v, omega) command is held)
    motor period    = m x physics timestep (MotorDriver: PI, torque-speed clamp)
    physics step    = model.opt.timestep   (mj_step)

After every ``mj_step`` the plant checks MuJoCo's warning counters
(``data.warning``, :class:`mujoco.mjtWarning`) and that qpos / qvel are finite. A
NaN/inf state makes ``mj_step`` reset the data silently (only bumping a counter),
so the plant raises :class:`~rendezvous.errors.SimulationError` naming the warning
and the simulated time, and restores the last good state (the state at the end of
the last successful control step, also readable as :attr:`MujocoPlant.last_good_state`).

Signals of :meth:`MujocoPlant.record` (per control step, at its end):

- ``wheel_ref`` (N, 2) rad/s: the driver's wheel references (after common-factor
  saturation and the acceleration limit).
- ``wheel_speed`` (N, 2) rad/s: wheel joint speed as the jointvel encoder sensors
  measure it (the joint velocity).
- ``wheel_speed_estimate`` (N, 2) rad/s: the speed the driver's PI used
  (quantized-encoder estimate; equal to ``wheel_speed`` without quantization).
- ``torque`` (N, 2) N m: motor torque applied over the last motor tick.
- ``slip`` (N, 2): longitudinal slip ratio per wheel,
  s = (w r_eff - v_c) / max(|w r_eff|, |v_c|, 1e-3 m/s), with w the wheel speed,
  r_eff the calibrated rolling radius and v_c the velocity of the wheel centre
  along the robot's heading (chassis x axis). s = 0 is pure rolling; s = +1 a
  wheel spinning while the robot stands (drive slip); s = -1 a locked wheel
  sliding (skid); |s| > 1 (up to 2) when wheel and centre move in opposite
  directions.
- ``contact_force`` (N, N) N: normal force between the body colliders of robots
  i and j, summed over their contacts (symmetric, zero diagonal), averaged over
  the physics steps of the control period (a body pressed against another by
  slipping wheels chatters on and off contact at the physics rate, so a snapshot
  is mostly 0 or a spike; the mean is the force the wheels push with). For
  N > :data:`~rendezvous.sim.plants.base.DENSE_PAIRS_MAX_N` a
  :class:`~rendezvous.sim.plants.base.PairValues` (the touching pairs and their
  forces): the plant sums per pair, never over an (N, N) array.
- ``wall_force`` (N,) N: the same between each robot's body collider and the wall
  ring.
- ``qpos`` (nq,): the full MuJoCo position state (videos replay it exactly).
- ``torque_saturated`` (N, 2), only with ``record_torque_saturation=True`` (the
  runner sets it): fraction of the motor ticks of the control period in which the
  driver clamped the wheel's torque at its limit (torque-speed line, stall torque
  or the optional torque clamp); 0 before the first step.
- ``wheel_mu`` (N, 2): the sliding friction of each wheel's contact during the
  last physics step (only with floor patches).

Perturbations (rendezvous.scenario.perturb) the plant applies itself, all off by default:

- floor patches (``built.patches``): before every physics step, a wheel whose
  centre lies over a patch gets the patch's mu in ``model.geom_friction`` (the
  builder keeps the floor's mu at or below every patch's, so the contact's mu,
  the element-wise max of the two geoms', is the patch's); restored on reset.
- ``stuck_wheels``: at its time the wheel joint's speed is set to 0 and its
  armature to :data:`STUCK_ARMATURE_KGM2` (a jammed gearbox: the wheel behaves as
  a flywheel of huge inertia at rest), so it stays at speed ~0 whatever the motor
  and the floor do (the stall torque moves it by about 1e-4 rad/s in 100 s); the
  floor then drags a locked wheel. (A huge joint damping instead makes MuJoCo's
  unconstrained acceleration overflow.) Restored on reset.
- ``driver_wheel_radius_m`` / ``driver_track_m``: the geometry the driver maps
  (v, omega) with, when it differs from the plant's (mismatch).
- ``torque_limit_nm``: the driver's torque clamp.

Fast path (``fast_path=True``, the default): a control period runs in compiled
code (:func:`rendezvous.sim.plants._fastloop.run_period`: the command mapping, the
driver's compiled twin, ``mj_step``, the checks, the floor patches and the contact
forces in one call, no Python per physics step), with the same operations in the
same order as the numpy loop: the two give bit-identical states and signals for
the same commands (pose and slip to the last bit; rendezvous.sim.plants._fastloop).
A period in which a wheel jams runs the numpy loop. ``fast_path=False`` runs the
numpy loop always (the reference).

``step(cmd, record=False)`` (the runner passes it for the periods it does not
record, ``--log-every``) skips what only :meth:`MujocoPlant.record` reports: the
period's contact forces and the slip; the state is the same bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from ...core import portable as pm
from ...core.kernels import all_finite, chassis_poses
from ...core.rates import RATE_TOLERANCE, whole_multiple
from ...errors import ScenarioError, SimulationError, real_number
from ...scenario.robot import RobotPhysics
from ..model import BuiltModel, calibrate_rolling_radius
from ..motor import MotorDriver
from .base import DENSE_PAIRS_MAX_N, PairValues, arena_exit

__all__ = ["MujocoPlant", "PhysicsState", "RATE_TOLERANCE", "MODEL_FIELDS",
           "STUCK_ARMATURE_KGM2"]

STUCK_ARMATURE_KGM2 = 1e6
"""Armature of a jammed wheel, kg m^2: the stall torque (1.5 N m) accelerates it at
1.5e-6 rad/s^2."""


_SLIP_FLOOR_MPS = 1e-3
_WARNING_NAMES = tuple(
    name for name, _ in sorted(mujoco.mjtWarning.__members__.items(), key=lambda kv: int(kv[1]))
    if name != "mjNWARNING"
)


@dataclass(frozen=True, eq=False)
class PhysicsState:
    """A copy of the simulation state.

    Attributes:
      time_s: simulated time, s.
      qpos: (nq,) generalized positions.
      qvel: (nv,) generalized velocities.
      act: (na,) actuator activations.
      ctrl: (nu,) controls (motor torques, N m).
    """

    time_s: float
    qpos: np.ndarray
    qvel: np.ndarray
    act: np.ndarray
    ctrl: np.ndarray


MODEL_FIELDS = ("wheel_radius_m", "track_m", "body_radius_m", "mass_kg", "wheel_friction",
                "stall_torque_nm", "armature_kgm2", "wheel_damping_nms")
"""RobotPhysics fields the model builder writes into the model."""


def _check_plant_robots(robots, built: BuiltModel) -> tuple[RobotPhysics, ...]:
    if robots is None:
        return built.robots
    robots = tuple(robots)
    if len(robots) != built.n_robots:
        raise ScenarioError("robots", f"must hold {built.n_robots} RobotPhysics (one per robot of "
                                      f"the model), got {len(robots)}")
    for i, (rob, ref) in enumerate(zip(robots, built.robots, strict=True)):
        if not isinstance(rob, RobotPhysics):
            raise ScenarioError(f"robots[{i}]", f"must be a RobotPhysics, got {type(rob).__name__}")
        for name in MODEL_FIELDS:
            if getattr(rob, name) != getattr(ref, name):
                raise ScenarioError(
                    f"robots[{i}].{name}", f"= {getattr(rob, name)!r} differs from the model's "
                    f"{getattr(ref, name)!r} (rebuild the model to change it)")
    return robots


def _check_stuck(stuck, n: int) -> tuple[tuple[int, int, float], ...]:
    out = []
    for k, item in enumerate(stuck):
        try:
            i, w, t = item
        except (TypeError, ValueError):
            raise ScenarioError(f"stuck_wheels[{k}]", f"must be (robot, wheel, time_s), "
                                                      f"got {item!r}") from None
        if not (isinstance(i, int | np.integer) and 0 <= i < n):
            raise ScenarioError(f"stuck_wheels[{k}]", f"robot must be in [0, {n - 1}], got {i!r}")
        if w not in (0, 1):
            raise ScenarioError(f"stuck_wheels[{k}]", f"wheel must be 0 (left) or 1 (right), "
                                                      f"got {w!r}")
        t = real_number(f"stuck_wheels[{k}]", t)
        if not (math.isfinite(t) and t >= 0.0):
            raise ScenarioError(f"stuck_wheels[{k}]", f"time_s must be finite and >= 0, got {t!r}")
        out.append((int(i), int(w), t))
    return tuple(sorted(out, key=lambda x: x[2]))


def _check_multiple(field: str, value: float, base_field: str, base: float) -> int:
    value = real_number(field, value)
    if not (math.isfinite(value) and value > 0.0):
        raise ScenarioError(field, f"must be a finite number > 0 (s), got {value!r}")
    ratio = value / base
    k = whole_multiple(value, base)
    if k is None:
        raise ScenarioError(
            field, f"= {value!r} s must be a whole multiple (>= 1) of {base_field} = {base!r} s "
            f"(ratio {ratio:.12g}, relative tolerance {RATE_TOLERANCE:g})"
        )
    return k


class MujocoPlant:
    """N robots simulated by MuJoCo, each wheel driven by a PI motor driver.

    Implements :class:`rendezvous.sim.plants.base.Plant`.

    Args:
      built: the model (from :func:`rendezvous.sim.model.build_model`); its timestep
        is the physics rate.
      robots: (N,) the figures the motor drivers use (gains, limits, encoder);
        default ``built.robots``. The figures the builder wrote into the model
        (:data:`MODEL_FIELDS`) must equal the model's.
      control_dt_s: control period, s; a whole multiple of ``motor_dt_s``.
      motor_dt_s: motor (inner-loop) period, s; a whole multiple of the physics
        timestep; default the physics timestep.
      physics_dt_s: optional check: must equal the model's timestep (relative
        tolerance :data:`RATE_TOLERANCE`).
      rolling_radius_m: (N,) rolling radius the drivers use to map (v, omega) to
        wheel speeds and the slip signal uses, m; default measured at rest with
        :func:`rendezvous.sim.model.calibrate_rolling_radius`.
      quantize: False gives the drivers the true wheel speeds (no encoder model).
      driver_wheel_radius_m: (N,) wheel radius the drivers believe (map (v, omega)
        with), m; default ``rolling_radius_m`` (the slip signal always uses the
        true ``rolling_radius_m``).
      driver_track_m: (N,) track the drivers believe, m; default each robot's.
      torque_limit_nm: (N,) or scalar torque clamp of the drivers, N m; None = none.
      stuck_wheels: ((robot, wheel, time_s), ...): wheel (0 left, 1 right) of robot
        jams from time_s (s) on; () = none.
      record_torque_saturation: add ``torque_saturated`` to :meth:`record`.
      fast_path: run control periods in compiled code (module docstring); False
        runs the numpy reference loop.
      model, data: the ``MjModel`` / ``MjData`` to drive (the dm_control environment
        passes its Physics' own); default ``built.model`` and a new ``MjData``. Another
        compilation of the scene (of ``built.xml`` or ``built.physics_xml``) is bound by
        name (:meth:`BuiltModel.bind <rendezvous.sim.model.BuiltModel.bind>`).

    Attributes:
      n_robots, control_dt_s, motor_dt_s, physics_dt_s, rolling_radius_m (N,), robots,
      built, model, data (the live ``MjData``), driver (the :class:`MotorDriver`).
    """

    def __init__(
        self,
        *,
        built: BuiltModel,
        control_dt_s: float,
        motor_dt_s: float | None = None,
        physics_dt_s: float | None = None,
        robots: Sequence[RobotPhysics] | None = None,
        rolling_radius_m=None,
        quantize: bool = True,
        driver_wheel_radius_m=None,
        driver_track_m=None,
        torque_limit_nm=None,
        stuck_wheels=(),
        record_torque_saturation: bool = False,
        fast_path: bool = True,
        model: mujoco.MjModel | None = None,
        data: mujoco.MjData | None = None,
    ):
        if model is not None and (model.nq, model.nv, model.nu) != (
                built.model.nq, built.model.nv, built.model.nu):
            raise ScenarioError("model", "must be compiled from built.xml (sizes differ)")
        if model is not None:  # e.g. of built.xml while built.model is the physics model
            built = built.bind(model)
        self.built = built
        self.fast_path = bool(fast_path)
        self._record_sat = bool(record_torque_saturation)
        self.model = built.model
        self.data = mujoco.MjData(self.model) if data is None else data
        self.n_robots = built.n_robots
        self.physics_dt_s = float(self.model.opt.timestep)
        if physics_dt_s is not None and not (
                abs(float(physics_dt_s) - self.physics_dt_s)
                <= RATE_TOLERANCE * self.physics_dt_s):
            raise ScenarioError("physics_dt_s", f"= {physics_dt_s!r} s differs from the model's "
                                                f"timestep {self.physics_dt_s!r} s")
        self.robots = _check_plant_robots(robots, built)
        motor_dt = self.physics_dt_s if motor_dt_s is None else motor_dt_s
        self._m = _check_multiple("motor_dt_s", motor_dt, "physics_dt_s", self.physics_dt_s)
        self.motor_dt_s = self._m * self.physics_dt_s
        self._k = _check_multiple("control_dt_s", control_dt_s, "motor_dt_s", self.motor_dt_s)
        self.control_dt_s = self._k * self.motor_dt_s
        if rolling_radius_m is None:
            rolling_radius_m = calibrate_rolling_radius(built)
        r_eff = np.asarray(rolling_radius_m, dtype=float)
        if r_eff.shape != (self.n_robots,) or not np.all(np.isfinite(r_eff) & (r_eff > 0)):
            raise ScenarioError("rolling_radius_m", f"must be {self.n_robots} finite numbers > 0 "
                                                    f"(m), got {rolling_radius_m!r}")
        self.rolling_radius_m = r_eff
        self.rolling_radius_m.setflags(write=False)
        drv_r = r_eff
        if driver_wheel_radius_m is not None:
            drv_r = np.asarray(driver_wheel_radius_m, dtype=float)
            if drv_r.shape != (self.n_robots,) or not np.all(np.isfinite(drv_r) & (drv_r > 0)):
                raise ScenarioError("driver_wheel_radius_m", f"must be {self.n_robots} finite "
                                    f"numbers > 0 (m), got {driver_wheel_radius_m!r}")
        drv_robots = self.robots
        if driver_track_m is not None:
            track = np.asarray(driver_track_m, dtype=float)
            if track.shape != (self.n_robots,) or not np.all(np.isfinite(track) & (track > 0)):
                raise ScenarioError("driver_track_m", f"must be {self.n_robots} finite numbers "
                                                      f"> 0 (m), got {driver_track_m!r}")
            drv_robots = tuple(r.with_overrides(track_m=float(t))
                               for r, t in zip(self.robots, track, strict=True))
        self.driver = MotorDriver(drv_robots, dt_s=self.motor_dt_s, wheel_radius_m=drv_r,
                                  quantize=quantize, torque_limit_nm=torque_limit_nm)
        self._stuck = _check_stuck(stuck_wheels, self.n_robots)
        self._stuck_dofs = np.array([built.wheel_dof_adr[i, w] for i, w, _ in self._stuck],
                                    dtype=np.int64)
        self._nominal_armature = self.model.dof_armature.copy()
        self._patches = np.asarray(built.patches, dtype=float).reshape(-1, 4)
        self._wheel_geoms = np.asarray(built.wheel_geom_ids)
        self._wheel_bodies = np.asarray(built.wheel_body_ids)
        self._nominal_friction = self.model.geom_friction.copy()
        self._nominal_wheel_mu = self._nominal_friction[self._wheel_geoms, 0].copy()
        self._sat_sum = np.zeros((self.n_robots, 2))
        self._effort = np.zeros(self.n_robots)
        # index arrays
        self._qpos_free = built.free_qpos_adr[:, None] + np.arange(7)
        self._qvel_free = built.free_qvel_adr[:, None] + np.arange(6)
        self._wheel_qpos = np.asarray(built.wheel_qpos_adr)
        self._wheel_qvel = np.asarray(built.wheel_qvel_adr)
        self._act = np.asarray(built.actuator_ids)
        # (N, 2, 3) wheel centres in the chassis frame
        self._wheel_pos = self.model.body_pos[built.wheel_body_ids].copy()
        self._robot_of_body_geom = np.full(self.model.ngeom, -1, dtype=np.int64)
        self._robot_of_body_geom[built.body_geom_ids] = np.arange(self.n_robots)
        self._is_wall = np.zeros(self.model.ngeom, dtype=bool)
        self._is_wall[built.wall_geom_ids] = True
        self._force6 = np.zeros(6)
        self._wall_sum = np.zeros(self.n_robots)
        self._init_fast_path()
        self.reset()

    def _init_fast_path(self) -> None:
        d, model, built = self.data, self.model, self.built
        if self.fast_path:
            from . import _fastloop

            self._run_period = _fastloop.run_period
            self._fast_status = (_fastloop.OK, _fastloop.WARNING, _fastloop.NONFINITE,
                                 _fastloop.FULL)
        self._good_buf = (np.zeros(self.model.nq), np.zeros(self.model.nv),
                          np.zeros(self.model.na), np.zeros(self.model.nu))
        from ._fastloop import pair_table_size

        size = pair_table_size(self.n_robots)  # the pair table of the compiled loop
        self._tab = (np.full(size, -1, dtype=np.int64), np.zeros(size),
                     np.zeros(size, dtype=np.int64), np.zeros(1, dtype=np.int64))
        self._pair_out = (np.zeros((size // 2, 2), dtype=np.int32), np.zeros(size // 2),
                          np.zeros(1, dtype=np.int64))
        self._wall_mean_buf = np.zeros(self.n_robots)
        self._sat_mean_buf = np.zeros((self.n_robots, 2))
        self._pose_buf = np.zeros((self.n_robots, 3))
        self._slip_buf = np.zeros((self.n_robots, 2))
        self._signals_valid = self._slip_valid = False
        # views of the MjData / MjModel buffers (they never move)
        self._qpos_v, self._qvel_v, self._ctrl_v = d.qpos, d.qvel, d.ctrl
        self._warning_v = d.warning.number
        self._xpos_v, self._friction_v = d.xpos, model.geom_friction
        n = self.n_robots
        self._free_qpos_c = np.ascontiguousarray(built.free_qpos_adr, dtype=np.int64)
        self._wq = np.ascontiguousarray(self._wheel_qpos, dtype=np.int64)
        self._wv = np.ascontiguousarray(self._wheel_qvel, dtype=np.int64)
        self._wa = np.ascontiguousarray(self._act, dtype=np.int64)
        self._wb = np.ascontiguousarray(self._wheel_bodies, dtype=np.int64)
        self._wg = np.ascontiguousarray(self._wheel_geoms, dtype=np.int64)
        self._nominal_mu_c = np.ascontiguousarray(self._nominal_wheel_mu, dtype=float)
        self._patches_c = np.ascontiguousarray(self._patches, dtype=float)
        self._scratch = np.zeros((3, n, 2))

    def _fast_args(self) -> tuple:
        """Arguments of _fastloop.run_period after the command (the driver's current
        arrays: call again after the driver is reset)."""
        from ._fastloop import LAYOUT

        d, sc, built = self.data, self._scratch, self.built
        r, track, wmax, _target, saturation = self.driver.command_kernel_args()
        return (
            self.model._address, d._address, self._k, self._m, self._qpos_v, self._qvel_v,
            self._ctrl_v, self._warning_v, self._wq, self._wv, self._wa,
            r, track, wmax, saturation, *self.driver.kernel_args(), self._record_sat,
            self._sat_sum, self._patches_c, self._xpos_v, self._friction_v, self._wb, self._wg,
            self._nominal_mu_c, sc[0], sc[1], sc[2], LAYOUT["ncon"], LAYOUT["contact"],
            LAYOUT["contact_size"], LAYOUT["contact_geom"], self._robot_of_body_geom,
            self._is_wall, self._force6, *self._tab, self._wall_sum,
            np.ascontiguousarray(built.free_qpos_adr, dtype=np.int64),
            np.ascontiguousarray(built.free_qvel_adr, dtype=np.int64),
            np.ascontiguousarray(self._wheel_pos), np.ascontiguousarray(self.rolling_radius_m),
            _SLIP_FLOOR_MPS, self._pose_buf, self._slip_buf, d.act, *self._good_buf,
            *self._pair_out, self._wall_mean_buf, self._sat_mean_buf, self._effort)

    # -- state

    @property
    def time_s(self) -> float:
        return float(self.data.time)

    @property
    def last_good_state(self) -> PhysicsState:
        """State at the end of the last control step that passed every check."""
        if self._good is None:  # the fast path keeps it in buffers
            qpos, qvel, act, ctrl = (a.copy() for a in self._good_buf)
            for a in (qpos, qvel, act, ctrl):
                a.setflags(write=False)
            self._good = PhysicsState(self._good_time, qpos, qvel, act, ctrl)
        return self._good

    def _snapshot(self) -> PhysicsState:
        d = self.data
        state = PhysicsState(float(d.time), d.qpos.copy(), d.qvel.copy(), d.act.copy(),
                             d.ctrl.copy())
        for a in (state.qpos, state.qvel, state.act, state.ctrl):
            a.setflags(write=False)
        return state

    def reset(self) -> None:
        """Back to the initial poses at rest, time 0, drivers reset."""
        self.model.dof_armature[:] = self._nominal_armature
        self.model.geom_friction[:] = self._nominal_friction
        self._stuck_next = 0  # index of the next stuck wheel to apply (sorted by time)
        self._sat_mean = np.zeros((self.n_robots, 2))
        self._effort[:] = 0.0
        mujoco.mj_resetData(self.model, self.data)
        mujoco.mj_forward(self.model, self.data)
        self.driver.reset()
        if self.fast_path:
            self._fast_static = self._fast_args()
        self._signals_valid = False
        self._good = self._snapshot()
        self._fault: str | None = None
        # the last period's signals: None before the first step, False for a period
        # stepped with record=False
        self._pair_mean: PairValues | bool | None = None
        self._wall_mean: np.ndarray | None = None

    def set_poses(self, poses) -> None:
        """Place the robots at ``poses`` (N, 3) x (m), y (m), theta (rad), at rest.

        Heights stay as in the model; the new state becomes the last good state.
        """
        poses = np.asarray(poses, dtype=float)
        if poses.shape != (self.n_robots, 3) or not np.all(np.isfinite(poses)):
            raise ScenarioError("poses", f"must be finite with shape ({self.n_robots}, 3), "
                                         f"got {poses.shape}")
        qf, d = self._qpos_free, self.data
        half = poses[:, 2] / 2.0
        z0 = self.model.qpos0[qf[:, 2]]
        d.qpos[qf[:, 0]] = poses[:, 0]
        d.qpos[qf[:, 1]] = poses[:, 1]
        d.qpos[qf[:, 2]] = z0
        d.qpos[qf[:, 3]] = pm.cos(half)
        d.qpos[qf[:, 4]] = 0.0
        d.qpos[qf[:, 5]] = 0.0
        d.qpos[qf[:, 6]] = pm.sin(half)
        d.qvel[self._qvel_free] = 0.0
        mujoco.mj_forward(self.model, d)
        self._signals_valid = False
        self._good = self._snapshot()

    def pose(self) -> np.ndarray:
        """(N, 3) x (m), y (m), theta (rad, chassis yaw wrapped to (-pi, pi])."""
        if self._signals_valid:
            return self._pose_buf.copy()
        pose = np.empty((self.n_robots, 3))
        chassis_poses(self._qpos_v, self._free_qpos_c, pose)  # the package's one extraction
        return pose

    # -- stepping

    def _fail(self, message: str, time_s: float) -> None:
        good = self.last_good_state
        d = self.data
        d.qpos[:] = good.qpos
        d.qvel[:] = good.qvel
        d.act[:] = good.act
        d.ctrl[:] = good.ctrl
        d.time = good.time_s
        d.warning.number[:] = 0
        mujoco.mj_forward(self.model, d)
        self._signals_valid = False
        self._fault = f"{message} (at t = {time_s:.6f} s)"
        raise SimulationError(
            f"{message}; the plant holds the last good state (t = {good.time_s:.6f} s)",
            time_s=time_s)

    def _check(self, t_before: float) -> None:
        d = self.data
        if d.warning.number.any():
            hits = [f"{name} (count {d.warning.number[i]}, info {d.warning.lastinfo[i]})"
                    for i, name in enumerate(_WARNING_NAMES) if d.warning.number[i]]
            self._fail(f"MuJoCo warning {', '.join(hits)} in the physics step from "
                       f"t = {t_before:.6f} s", t_before)
        if not (math.isfinite(d.qpos.sum()) and math.isfinite(d.qvel.sum())):
            self._fail(f"non-finite qpos/qvel after the physics step from t = {t_before:.6f} s",
                       t_before)

    selective_signals = True
    """:meth:`step` takes ``record=False`` (rendezvous.sim.plants.base.Plant)."""

    def step(self, cmd: np.ndarray, *, record: bool = True) -> None:
        """Advance one control period holding ``cmd`` (N, 2): v (m/s), omega (rad/s).

        ``record=False``: the period's signals will not be recorded, so the contact
        forces and the slip are not computed (:meth:`record` then refuses until the
        next recorded period); the state is the same bit for bit.

        Raises:
          ScenarioError: ``cmd`` has the wrong shape.
          SimulationError: a non-finite command, a MuJoCo warning, a non-finite
            state or a robot whose centre left the arena (|p| > R_w: through the
            wall) (the message names it; ``time_s`` is the simulated time of the
            failing step); the plant then holds :attr:`last_good_state` and refuses
            to step until :meth:`reset`.
        """
        if self._fault is not None:
            raise SimulationError(f"the plant stopped at a fault: {self._fault}; call reset()",
                                  time_s=self.data.time)
        cmd = np.ascontiguousarray(cmd, dtype=float)
        if cmd.shape != (self.n_robots, 2):
            raise ScenarioError("cmd", f"must have shape ({self.n_robots}, 2) (v m/s, omega "
                                       f"rad/s), got {cmd.shape}")
        if not all_finite(cmd):
            i = int(np.argwhere(~np.isfinite(cmd))[0, 0])
            raise SimulationError(f"non-finite command for robot {self.built.names[i]}: "
                                  f"{cmd[i].tolist()}", time_s=self.data.time)
        t_start = float(self.data.time)
        before = self.last_good_state
        self._step_period(cmd, bool(record))
        left = arena_exit(self.pose(), self.built.workspace_radius_m, self.built.names)
        if left is not None:  # through the wall: a fault, as on every backend
            self._good = before
            self._fail(f"{left} in the control step from t = {t_start:.6f} s", t_start)

    def _step_period(self, cmd: np.ndarray, record: bool) -> None:
        """One control period, on the compiled or the numpy path (``record``: as
        :meth:`step`)."""
        model, d, driver = self.model, self.data, self.driver
        self._signals_valid = self._slip_valid = False
        if self.fast_path and self._no_jam_in_period():
            self._step_fast(cmd, record)
            return
        driver.set_command(cmd)
        qa, va, act, m = self._wheel_qpos, self._wheel_qvel, self._act, self._m
        pair_sum: dict[int, float] = {}
        wall_sum = self._wall_sum
        wall_sum[:] = 0.0
        sat_sum = self._sat_sum
        sat_sum[:] = 0.0
        patches = len(self._patches) > 0
        record_sat = self._record_sat
        effort = self._effort
        for _ in range(self._k):
            tau = driver.step(wheel_angle_rad=d.qpos[qa], wheel_speed_radps=d.qvel[va])
            d.ctrl[act] = tau
            effort += (tau[:, 0] * tau[:, 0] + tau[:, 1] * tau[:, 1]) * driver.dt_s
            if record_sat:
                sat_sum += driver.saturated
            for _ in range(m):
                t_before = d.time
                if self._stuck_next < len(self._stuck):
                    self._apply_stuck(t_before)
                if patches:
                    self._apply_patches()
                mujoco.mj_step(model, d)
                self._check(t_before)
                if record and d.ncon:
                    self._add_contact_forces(pair_sum, wall_sum)
        n_sum = self._k * m
        if record:
            self._pair_mean = self._pair_values(pair_sum, n_sum)
            self._wall_mean = wall_sum / n_sum
        else:
            self._pair_mean = False
        self._sat_mean = sat_sum / self._k
        self._good = self._snapshot()

    def _pair_values(self, sums: dict[int, float], n_sum: int) -> PairValues:
        """The pair sums (keyed i * N + j, i < j) over ``n_sum`` steps, sorted by pair."""
        keys = np.array(sorted(sums), dtype=np.int64)
        pairs = np.stack(np.divmod(keys, self.n_robots), axis=1).astype(np.int32)
        values = np.array([sums[int(k)] for k in keys], dtype=float).reshape(-1) / n_sum
        return PairValues(self.n_robots, pairs.reshape(-1, 2), values)

    def _no_jam_in_period(self) -> bool:
        period = self._k * self._m * self.physics_dt_s
        return not (self._stuck_next < len(self._stuck)
                    and self._stuck[self._stuck_next][2] - 1e-9 * self.physics_dt_s
                    <= self.data.time + period)

    def _step_fast(self, cmd: np.ndarray, record: bool) -> None:
        """The control period in compiled code (same work as the numpy loop)."""
        t_start = self.data.time
        status, step = self._run_period(cmd, record, *self._fast_static)
        self._after_fast(status, step, t_start, record)

    def _after_fast(self, status: int, step: int, t_start: float, record: bool = True) -> None:
        """Book-keeping after a compiled period that started at ``t_start`` (s) (with
        ``record``: as :meth:`step`): the signals become the kernel's buffers, or a fault
        raises (as :meth:`step`)."""
        d = self.data
        if status != self._fast_status[0]:
            t_before = t_start
            for _ in range(step):  # the time mj_step had reached (it adds the timestep)
                t_before += self.model.opt.timestep
            if status == self._fast_status[1]:
                self._check(t_before)
            if status == self._fast_status[3]:  # cannot happen with disks (base docstring)
                raise RuntimeError(f"more touching robot pairs than the pair table holds "
                                   f"({len(self._tab[0]) // 2}) at t = {t_before:.6f} s")
            self._fail(f"non-finite qpos/qvel after the physics step from t = {t_before:.6f} s",
                       t_before)
        if record:
            pairs, values, k = self._pair_out
            kk = int(k[0])
            self._pair_mean = PairValues(self.n_robots, pairs[:kk], values[:kk])
            self._wall_mean = self._wall_mean_buf
        else:
            self._pair_mean = False
        self._sat_mean = self._sat_mean_buf
        self._good = None
        self._good_time = d.time
        self._signals_valid = True
        self._slip_valid = record

    def batch_args(self) -> tuple[tuple, tuple]:
        """What a loop over many worlds needs to run this plant's compiled periods.

        Returns:
          (period, signals): ``period``, the arguments of
          :func:`rendezvous.sim.plants._fastloop.run_period` after the command (valid
          until the next :meth:`reset`); ``signals``, the live arrays :meth:`record`
          reads after a compiled period, in the order of
          :data:`rendezvous.sim.plants._fastloop.SIGNAL_ARGS`.

        Raises:
          ScenarioError: the plant was made with ``fast_path=False``.
        """
        if not self.fast_path:
            raise ScenarioError("fast_path", "a batched loop needs the compiled period "
                                             "(fast_path=True)")
        sig = (self._qpos_v, self._qvel_v, self._ctrl_v, self.driver.wheel_ref,
               self.driver.measured_speed, self._wv, self._wa, self._slip_buf,
               *self._pair_out, self._wall_mean_buf, self._sat_mean_buf,
               self._friction_v, self._wg, self._record_sat, len(self._patches) > 0,
               self._free_qpos_c)
        return self._fast_static, sig

    def jam_ahead(self) -> bool:
        """A wheel jams in the next control period (which then runs the numpy loop)."""
        return self.fast_path and not self._no_jam_in_period()

    def _apply_stuck(self, t: float) -> None:
        """Jam every stuck wheel whose time has come (before the physics step at t)."""
        while (self._stuck_next < len(self._stuck)
               and t >= self._stuck[self._stuck_next][2] - 1e-9 * self.physics_dt_s):
            dof = self._stuck_dofs[self._stuck_next]
            self.model.dof_armature[dof] = STUCK_ARMATURE_KGM2
            self.data.qvel[dof] = 0.0
            self._stuck_next += 1

    def _apply_patches(self) -> None:
        """Give each wheel over a floor patch the patch's mu (smallest if several)."""
        xy = self.data.xpos[self._wheel_bodies][..., :2]  # (N, 2, 2)
        pat = self._patches
        d2 = np.sum((xy[..., None, :] - pat[:, :2]) ** 2, axis=-1)  # (N, 2, P)
        inside = d2 < pat[:, 2] ** 2
        mu = np.where(inside, pat[:, 3], np.inf).min(axis=-1)
        mu = np.where(np.isfinite(mu), mu, self._nominal_wheel_mu)
        self.model.geom_friction[self._wheel_geoms, 0] = mu

    def effort(self) -> np.ndarray:
        """(N,) integral of tau_L^2 + tau_R^2 over time since the last reset, N^2 m^2 s."""
        return self._effort.copy()

    def wheel_mu(self) -> np.ndarray:
        """(N, 2) sliding friction mu of each wheel geom now (the contact's mu)."""
        return self.model.geom_friction[self._wheel_geoms, 0].copy()

    # -- signals

    def slip(self) -> np.ndarray:
        """(N, 2) longitudinal slip ratio of each wheel (definition in the module doc)."""
        if self._slip_valid:
            return self._slip_buf.copy()
        d = self.data
        q = d.qpos[self._qpos_free]
        w, x, y, z = q[:, 3], q[:, 4], q[:, 5], q[:, 6]
        heading = np.stack([1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z),
                            2.0 * (x * z - w * y)], axis=1)  # chassis x axis, world frame
        qv = d.qvel[self._qvel_free]
        # origin velocity along the heading (summed left to right, as the compiled path)
        v_along = (heading[:, 0] * qv[:, 0] + heading[:, 1] * qv[:, 1]
                   + heading[:, 2] * qv[:, 2])[:, None]
        wy, wz = qv[:, 4:5], qv[:, 5:6]  # angular velocity, chassis frame
        p = self._wheel_pos
        v_c = v_along + wy * p[:, :, 2] - wz * p[:, :, 1]  # (omega x p)_x
        v_w = d.qvel[self._wheel_qvel] * self.rolling_radius_m[:, None]
        scale = np.maximum(np.maximum(np.abs(v_w), np.abs(v_c)), _SLIP_FLOOR_MPS)
        return (v_w - v_c) / scale

    def _add_contact_forces(self, pair: dict[int, float], wall: np.ndarray) -> None:
        """Add the current robot-robot (keyed i * N + j, i < j) and robot-wall (N,) normal
        forces, N."""
        d = self.data
        geom = d.contact.geom
        rob = self._robot_of_body_geom[geom]  # (ncon, 2), -1 where not a body collider
        hit = rob.max(axis=1) >= 0
        if not hit.any():
            return
        touching = hit & ((rob.min(axis=1) >= 0) | self._is_wall[geom].any(axis=1))
        for c in np.flatnonzero(touching):
            mujoco.mj_contactForce(self.model, d, int(c), self._force6)
            fn = abs(self._force6[0])
            i, j = int(rob[c, 0]), int(rob[c, 1])
            if i >= 0 and j >= 0:
                key = min(i, j) * self.n_robots + max(i, j)
                pair[key] = pair.get(key, 0.0) + fn
            else:
                wall[max(i, j)] += fn

    def contact_forces(self) -> tuple[np.ndarray, np.ndarray]:
        """Normal contact forces now: (N, N) robot-robot and (N,) robot-wall, N."""
        pairs, wall = self._contact_pairs_now()
        return pairs.dense(), wall

    def _contact_pairs_now(self) -> tuple[PairValues, np.ndarray]:
        pair: dict[int, float] = {}
        wall = np.zeros(self.n_robots)
        if self.data.ncon:
            self._add_contact_forces(pair, wall)
        return self._pair_values(pair, 1), wall

    def record(self) -> dict[str, np.ndarray]:
        """Signals of this control step (keys and shapes in the module doc)."""
        d = self.data
        if self._pair_mean is False:
            raise RuntimeError("record(): the last period was stepped with record=False "
                               "(its contact forces were not computed)")
        if self._pair_mean is not None:
            pv, wall = self._pair_mean, self._wall_mean.copy()
            pv = PairValues(pv.n, pv.pairs.copy(), pv.values.copy())
        else:  # before the first step: the forces now
            pv, wall = self._contact_pairs_now()
        pair = pv.dense() if self.n_robots <= DENSE_PAIRS_MAX_N else pv
        out = {
            "wheel_ref": self.driver.wheel_ref.copy(),
            "wheel_speed": d.qvel[self._wheel_qvel].copy(),
            "wheel_speed_estimate": self.driver.measured_speed.copy(),
            "torque": d.ctrl[self._act].copy(),
            "slip": self.slip(),
            "contact_force": pair,
            "wall_force": wall,
            "qpos": d.qpos.copy(),
        }
        if self._record_sat:
            out["torque_saturated"] = self._sat_mean.copy()
        if len(self._patches):
            out["wheel_mu"] = self.wheel_mu()
        return out
