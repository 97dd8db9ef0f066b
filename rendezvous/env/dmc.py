"""A dm_control environment of the rendezvous task on the MuJoCo robots.

:func:`load` returns a :class:`dm_control.rl.control.Environment` made of

* :class:`RendezvousPhysics`, a :class:`dm_control.mujoco.Physics` of the model
  :func:`rendezvous.sim.model.build_model` compiled (the whole scene, with its visual
  geoms; it steps bit for bit like the physics model the ``mujoco`` backend runs),
  handed over as MJB (``Physics.from_byte_string``: not compiled again), that owns the same
  :class:`~rendezvous.sim.motor.MotorDriver` as :class:`~rendezvous.sim.plants.mujoco.MujocoPlant`:
  :meth:`RendezvousPhysics.step` runs the driver's PI loop at every motor tick
  *inside* the physics sub-steps of one control step (the multi-rate loop of
  the plant: control period = k motor periods = k m physics steps), and checks
  MuJoCo's warning counters and the state after every ``mj_step``;
* :class:`RendezvousTask`, which maps the action to (v, omega), senses with the
  same :class:`~rendezvous.core.sensing.Sensing` (hysteresis) and
  :class:`~rendezvous.core.sensing.AvoidanceSwitch` as ``rendezvous run``, and
  computes the observation, the reward and the termination.

The scenario is always the MuJoCo-adapted one (:meth:`Scenario.for_backend`
``("mujoco")``); its control period is the environment's control timestep and
its duration the default time limit.

Actions (``action=``), a ``BoundedArray`` of shape (N, 2), float64, in [-1, 1]
except ``"command"`` (values outside are clipped; non-finite values are refused):

* ``"unicycle"``: row i = (v_i / v_max_i, omega_i / omega_max_i); the robot's
  limits come from its :class:`~rendezvous.scenario.robot.RobotPhysics`. The box is wider
  than what the wheels can do: the driver scales both wheel references by one
  common factor when either exceeds the wheel-speed limit (keeps the curvature).
* ``"wheels"``: row i = (w_left, w_right) / wheel_speed_max_i, wheel-speed
  references; they reach the same driver as the (v, omega) that produces them.
* ``"command"``: row i = (v_i m/s, omega_i rad/s) unnormalized, in
  [-v_max_i, v_max_i] x [-omega_max_i, omega_max_i] (clipped to that box). The
  round trip v -> v / v_max -> (v / v_max) v_max is not exact (about 7 % of the
  commands of a ``paper`` run are 1 ulp off, and no neighbouring action hits
  them: fl(a v_max) skips values), so only this mode hands a policy's commands to
  the robots bit for bit.

Observations (``observation=``), a dict of float64 arrays with fixed shapes
(masks and flags are 0.0 / 1.0, with ``BoundedArray`` specs in [0, 1]):

* ``"local"`` — row i holds only what robot i senses (a decentralized policy
  must read row i only). K = ``max_neighbours`` (default N - 1) slots:

  ============================  ==========  ==================================================
  ``heading``                   (N,)        own heading theta_i, rad, in (-pi, pi]
  ``wheel_speeds``              (N, 2)      own encoder wheel speeds [left, right], rad/s
  ``neighbour_rel``             (N, K, 2)   p_j - p_i of the sensed robots, world axes, m
                                            (robots closer than R, kept up to R + h:
                                            :class:`~rendezvous.core.sensing.Sensing`);
                                            slots in increasing j, zero padding. More
                                            than K sensed: the K nearest.
  ``neighbour_mask``            (N, K)      1 for a sensed robot, 0 for padding
  ``neighbour_in_set``          (N, K)      1 if j is in N_i (the controller's neighbour
                                            set: every sensed robot in the proximity
                                            topology, the sensed parents in the tree
                                            topology; 0 for informed robots)
  ``informed``                  (N,)        1 for a robot that knows the goal
  ``goal_rel``                  (N, 3)      informed: p* - p_i (m, world axes) and
                                            wrap(theta* - theta_i) (rad); followers: 0
  ``collision_avoidance``       (N,)        the broadcast bit: 1 while avoidance is on
  ``neighbour_heading``         (N, K)      only with ``load(neighbour_headings=True)``:
                                            the measured heading theta_j of each sensed
                                            robot, rad, in (-pi, pi] (0 padding); the
                                            paper's followers sense their neighbours'
                                            orientation (``nf_robust``'s heading
                                            alignment reads it)
  ============================  ==========  ==================================================

  Informed robots sense too (their rows of ``neighbour_*``); the paper's law
  ignores it (their function has no robot terms).
* ``"global"`` — ``poses`` (N, 3) x (m), y (m), theta (rad); ``wheel_speeds``
  (N, 2) rad/s (encoder); ``informed`` (N,); ``goal`` (3,) x*, y* (m), theta*
  (rad); ``collision_avoidance`` (1,).

Reward, in [0, 1]: the product of four shaped terms (goal, heading of the informed
robots, connectivity margin, safety margin; formula in :mod:`rendezvous.env.reward`,
:class:`RewardConfig`), with tol the scenario's rendezvous tolerance, goal_margin = R_r by default
(``dm_control.utils.rewards.tolerance``: 1 within tol of p*, 0.1 at R_r
beyond), w_h = 0.5, rho the body radii, m_c = 0.2 m, m_s = 0.05 m.

Termination: discount 0 (LAST) when an initial edge (the edges the paper
guarantees to keep: :meth:`RendezvousTask.initial_edges`) reaches R, or, while
collision avoidance is on, two bodies overlap (centre distance below the sum
of the body radii; the vocabulary of :mod:`rendezvous.core.metrics`). The time limit
truncates with discount 1. A physics fault (MuJoCo warning, non-finite state)
raises :class:`PhysicsFault`; call ``reset()`` after it.

Initial configurations: the scenario's poses (default), or with
``random_init=True`` seeded random ones (:func:`sample_initial_poses`,
:class:`InitConfig`) that satisfy Assumption 1 (a directed spanning tree
rooted at the informed robots within R, checked with
:func:`rendezvous.core.graph.unreachable_from`), with no overlap, inside the arena.
``seed`` seeds the task's ``numpy.random.RandomState``; :meth:`RendezvousTask.reseed`
re-seeds it between episodes.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from dm_control import mujoco as dm_mujoco
from dm_control.rl import control
from dm_env import specs

from ..core.sensing import SensedGraph
from ..errors import ScenarioError, SimulationError, UnknownNameError
from ..policies.base import LocalView, Observation
from ..run.backends import build_scenario_model as _build_scenario_model
from ..run.backends import mujoco_plant_parts
from ..run.pipeline import Pipeline
from ..scenario import Scenario, load_scenario
from ..sim.model import CAMERAS, BuiltModel
from ..sim.plants.mujoco import MujocoPlant
from .camera import overview_position
from .checks import check_action_array, check_max_neighbours, check_real, check_seed
from .init import InitConfig, _check_init_config, initial_edges, sample_initial_poses
from .reward import (
    RewardConfig,
    agent_reward_terms,
    agent_rewards,
    longest_edge,
    reward_terms,
    termination,
)

__all__ = [
    "ACTIONS",
    "OBSERVATIONS",
    "InitConfig",
    "RewardConfig",
    "PhysicsFault",
    "RendezvousPhysics",
    "RendezvousTask",
    "load",
    "build_scenario_model",
    "sample_initial_poses",
]

ACTIONS = ("unicycle", "wheels")
COMMAND_ACTION = "command"
"""The unnormalized (v, omega) action mode (module docstring), accepted besides ACTIONS."""
OBSERVATIONS = ("local", "global")

_WARNING_NAMES = tuple(
    name for name, _ in sorted(mujoco.mjtWarning.__members__.items(), key=lambda kv: int(kv[1]))
    if name != "mjNWARNING"
)


# ----------------------------------------------------------------------------- configs


def _check_finite_positive(field: str, value: float) -> float:
    value = check_real(value, field)
    if not (math.isfinite(value) and value > 0.0):
        raise ScenarioError(field, f"must be a finite number > 0, got {value!r}")
    return value


def _check_reward_config(cfg: RewardConfig) -> RewardConfig:
    if not isinstance(cfg, RewardConfig):
        raise ScenarioError("reward", f"must be a RewardConfig, got {type(cfg).__name__}")
    if cfg.goal_margin_m is not None:
        _check_finite_positive("reward.goal_margin_m", cfg.goal_margin_m)
    if not 0.0 < cfg.value_at_margin < 1.0:
        raise ScenarioError("reward.value_at_margin",
                            f"must be in (0, 1), got {cfg.value_at_margin!r}")
    if not 0.0 <= cfg.heading_weight <= 1.0:
        raise ScenarioError("reward.heading_weight",
                            f"must be in [0, 1], got {cfg.heading_weight!r}")
    _check_finite_positive("reward.connectivity_margin_m", cfg.connectivity_margin_m)
    _check_finite_positive("reward.collision_margin_m", cfg.collision_margin_m)
    return cfg


def _check_name(kind: str, value: str, valid: tuple[str, ...]) -> str:
    if value not in valid:
        raise UnknownNameError(kind, str(value), valid)
    return value


# ----------------------------------------------------------------------------- physics


class PhysicsFault(SimulationError, control.PhysicsError):
    """A MuJoCo warning or a non-finite state during :meth:`RendezvousPhysics.step`.

    Both a :class:`~rendezvous.errors.SimulationError` (``time_s``: simulated
    time of the failing physics step) and a dm_control ``PhysicsError``.
    """


class RendezvousPhysics(dm_mujoco.Physics):
    """dm_control Physics of N robots, advanced by the same plant as ``rendezvous run``.

    Build with :meth:`from_scenario` (the builder's compiled model of the scenario
    with its plant perturbations applied, as MJB, then a
    :class:`~rendezvous.sim.plants.mujoco.MujocoPlant` bound to this Physics' own
    ``MjModel`` / ``MjData``). :meth:`step` advances whole control periods through
    :meth:`MujocoPlant.step <rendezvous.sim.plants.mujoco.MujocoPlant.step>`: the
    motor driver at the motor rate, floor patches, stuck wheels, the torque
    limit, the warning and finiteness checks, on the compiled fast path or the
    numpy reference, exactly as in a run. With ``legacy_step`` (dm_control's
    default) an ``mj_step1`` after the period brings the position-dependent
    fields up to date for rendering; it does not change the state.

    Attributes:
      plant: the :class:`~rendezvous.sim.plants.mujoco.MujocoPlant`.
      built: the :class:`~rendezvous.sim.model.BuiltModel` the XML came from.
      driver: the plant's :class:`~rendezvous.sim.motor.MotorDriver` (N robots).
      rolling_radius_m: (N,) rolling radius the driver maps (v, omega) with, m.
      motor_dt_s, control_dt_s: the plant's periods, s.
    """

    @classmethod
    def from_scenario(cls, scenario: Scenario, *, rng: np.random.Generator,
                      fast_path: bool = True) -> RendezvousPhysics:
        """The Physics of the (MuJoCo-adapted) ``scenario``, perturbations drawn from ``rng``.

        The same model and plant arguments as ``rendezvous run`` builds
        (:func:`rendezvous.run.backends.mujoco_plant_parts`).
        """
        built, kwargs = mujoco_plant_parts(scenario, rng, visuals=True)  # it renders
        return cls.from_built(built, fast_path=fast_path, **kwargs)

    @classmethod
    def from_built(cls, built: BuiltModel, *, control_dt_s: float | None = None,
                   fast_path: bool = True, **plant_kwargs) -> RendezvousPhysics:
        """Physics of ``built`` with its plant.

        Args:
          built: the model (:func:`rendezvous.sim.model.build_model`).
          control_dt_s: the control period, s (:meth:`step` advances whole ones);
            default the motor period (``motor_dt_s``, else the physics timestep).
          fast_path: the plant's compiled control period.
          plant_kwargs: more keyword arguments of
            :class:`~rendezvous.sim.plants.mujoco.MujocoPlant` (``robots``,
            ``motor_dt_s``, ``rolling_radius_m``, ``quantize``, ``torque_limit_nm``, ...).
        """
        if built.visuals:  # the builder's compiled model, as MJB: not compiled again
            mjb = np.empty(mujoco.mj_sizeModel(built.model), dtype=np.uint8)
            mujoco.mj_saveModel(built.model, None, mjb)
            physics = cls.from_byte_string(mjb.tobytes())
        else:
            physics = cls.from_xml_string(built.xml)
        if physics.model.nq != built.model.nq or physics.model.nu != built.model.nu:
            raise RuntimeError("dm_control compiled a different model from the builder's XML")
        if control_dt_s is None:
            control_dt_s = plant_kwargs.get("motor_dt_s") or float(physics.model.opt.timestep)
        plant = MujocoPlant(built=built, control_dt_s=control_dt_s, fast_path=fast_path,
                            model=physics.model.ptr, data=physics.data.ptr, **plant_kwargs)
        physics._configure(plant, plant_kwargs)
        return physics

    def _configure(self, plant: MujocoPlant, plant_kwargs: dict) -> None:
        self.plant = plant
        self._plant_kwargs = dict(plant_kwargs)
        self.built = plant.built
        self.robots = plant.robots
        self.n_robots = plant.n_robots
        self.driver = plant.driver
        self.rolling_radius_m = self.driver.wheel_radius_m
        self.motor_dt_s = plant.motor_dt_s
        self.control_dt_s = plant.control_dt_s
        self._period_steps = int(round(plant.control_dt_s / plant.physics_dt_s))
        self._wheel_qvel = np.asarray(plant.built.wheel_qvel_adr)
        self._act = np.asarray(plant.built.actuator_ids)
        self._cmd = np.zeros((plant.n_robots, 2))

    # -- dm_control hooks

    def reset(self, keyframe_id=None):
        """MuJoCo reset (dm_control), then the plant (drivers, effort, fault, patches)."""
        super().reset(keyframe_id)
        if hasattr(self, "plant"):
            self.plant.reset()
            self._cmd = np.zeros((self.n_robots, 2))

    def copy(self, share_model=False):
        """A copy with its own data and plant, the drivers' state copied."""
        new = super().copy(share_model=share_model)
        p = self.plant
        twin = MujocoPlant(built=p.built, control_dt_s=p.control_dt_s, fast_path=p.fast_path,
                           model=new.model.ptr, data=new.data.ptr, **self._plant_kwargs)
        new._configure(twin, self._plant_kwargs)  # (the new plant reset the data)
        mujoco.mj_copyData(new.data.ptr, new.model.ptr, self.data.ptr)
        twin.driver.__dict__.update(copy.deepcopy(p.driver.__dict__))
        for key in ("_effort", "_stuck_next", "_sat_mean", "_pair_mean", "_wall_mean",
                    "_fault"):
            setattr(twin, key, copy.deepcopy(getattr(p, key)))
        twin._good = twin._snapshot()
        if twin.fast_path:
            twin._fast_static = twin._fast_args()
        new._cmd = self._cmd.copy()
        return new

    def set_command(self, cmd) -> None:
        """Command (N, 2) v (m/s), omega (rad/s), held from the next :meth:`step` on."""
        self._cmd = np.array(cmd, dtype=float)

    def step(self, nstep: int = 1) -> None:
        """Advance ``nstep`` physics timesteps: whole control periods of the plant.

        Raises:
          PhysicsFault: a MuJoCo warning or a non-finite state (the message names it
            and the time; the plant holds its last good state); every later step
            raises until :meth:`reset`.
          ScenarioError: ``nstep`` is not a whole number of control periods.
        """
        if self.plant._fault is not None:
            raise PhysicsFault(f"the physics stopped at a fault: {self.plant._fault}; "
                               "call reset()", time_s=self.data.time)
        periods, rest = divmod(int(nstep), self._period_steps)
        if rest or periods < 1:
            raise ScenarioError("nstep", f"= {nstep} must be a whole number (>= 1) of control "
                                         f"periods of {self._period_steps} physics steps")
        for _ in range(periods):
            try:
                self.plant.step(self._cmd)
            except SimulationError as e:
                raise PhysicsFault(str(e), time_s=e.time_s) from None
        if self.legacy_step:
            mujoco.mj_step1(self.model.ptr, self.data.ptr)

    # -- domain getters

    def poses(self) -> np.ndarray:
        """(N, 3) x (m), y (m), theta (rad, chassis yaw wrapped to (-pi, pi])."""
        return self.plant.pose()

    def pair_distances(self) -> np.ndarray:
        """(N, N) centre distances between the robots, m (zero diagonal)."""
        p = self.poses()[:, :2]
        return np.sqrt(np.sum((p[:, None, :] - p[None, :, :]) ** 2, axis=-1))

    def wheel_speeds(self) -> np.ndarray:
        """(N, 2) wheel joint speeds [left, right], rad/s (the true shaft speed)."""
        return self.data.ptr.qvel[self._wheel_qvel].copy()

    def wheel_speed_estimates(self) -> np.ndarray:
        """(N, 2) the speeds the drivers measured at their last tick (encoder), rad/s."""
        return self.driver.measured_speed.copy()

    def torques(self) -> np.ndarray:
        """(N, 2) wheel torques applied now, N m."""
        return self.data.ptr.ctrl[self._act].copy()

    def effort(self) -> np.ndarray:
        """(N,) integral of tau_L^2 + tau_R^2 over time since the last reset, N^2 m^2 s."""
        return self.plant.effort()

    def set_poses(self, poses) -> None:
        """Place the robots at ``poses`` (N, 3) x, y, theta, at rest (z as in the model)."""
        self.plant.set_poses(poses)


# ----------------------------------------------------------------------------- model


def build_scenario_model(scenario: Scenario) -> BuiltModel:
    """The model ``rendezvous run --backend mujoco`` builds for ``scenario`` (same builder)."""
    return _build_scenario_model(scenario)


# ----------------------------------------------------------------------------- task


@dataclass(frozen=True)
class _Sensed:
    """The task's view of one instant (cached after each step)."""

    pose: np.ndarray  # (N, 3) true poses (reward, termination)
    graph: SensedGraph
    avoidance_on: bool
    obs: Observation  # what the sensors measured (the observation)


class RendezvousTask(control.Task):
    """The rendezvous task (actions, observations, reward, termination: module docstring).

    Args:
      scenario: the MuJoCo-adapted scenario.
      random: seed or ``numpy.random.RandomState`` for the initial configurations.
      action: ``"unicycle"``, ``"wheels"`` or ``"command"``.
      observation: ``"local"`` or ``"global"``.
      random_init: draw initial configurations (:func:`sample_initial_poses`)
        instead of the scenario's poses.
      init: :class:`InitConfig` for ``random_init``.
      reward: :class:`RewardConfig`.
      max_neighbours: K, the slots of the local observation (>= 1); default N - 1.
      neighbour_headings: add ``neighbour_heading`` (N, K) to the local observation.

    Attributes:
      scenario, n_robots, action_mode, observation_mode, informed (N,) bool,
      body_radii (N,) m, v_max (N,) m/s, omega_max (N,) rad/s, wheel_max (N,) rad/s,
      track (N,) m, max_neighbours, neighbour_headings, last_command (N, 2) (v, omega)
      applied at the last step, termination_reason (None, ``"edge"`` or ``"collision"``),
      n_steps (control steps per episode, set by :func:`load`).
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        random=None,
        action: str = "unicycle",
        observation: str = "local",
        random_init: bool = False,
        init: InitConfig | None = None,
        reward: RewardConfig | None = None,
        max_neighbours: int | None = None,
        neighbour_headings: bool = False,
    ):
        self.scenario = scenario
        self.action_mode = _check_name("action", action, (*ACTIONS, COMMAND_ACTION))
        self.observation_mode = _check_name("observation", observation, OBSERVATIONS)
        if not isinstance(neighbour_headings, bool):
            raise ScenarioError("neighbour_headings",
                                f"must be True or False, got {neighbour_headings!r}")
        if neighbour_headings and self.observation_mode != "local":
            raise ScenarioError("neighbour_headings", "applies to observation='local' only "
                                                      "(the global observation has every pose)")
        self.neighbour_headings = neighbour_headings
        self.random_init = bool(random_init)
        self.init_config = _check_init_config(InitConfig() if init is None else init, scenario)
        self.reward_config = _check_reward_config(RewardConfig() if reward is None else reward)
        n = scenario.n
        self.n_robots = n
        max_neighbours = check_max_neighbours(max_neighbours, n)
        self.max_neighbours = max_neighbours
        self._random = random if isinstance(random, np.random.RandomState) \
            else np.random.RandomState(None if random is None else check_seed(random, "random"))
        ph = scenario.physics()
        self.informed = scenario.informed()
        self.body_radii = scenario.body_radii()
        self.v_max = np.array([p.v_max_mps for p in ph])
        self.omega_max = np.array([p.omega_max_radps for p in ph])
        self.wheel_max = np.array([p.wheel_speed_max_radps for p in ph])
        self.track = np.array([p.track_m for p in ph])
        c = scenario.constants
        self.sensing_radius_m = c.sensing_radius_m
        self.goal = np.array([scenario.goal.x_m, scenario.goal.y_m, scenario.goal.theta_rad])
        # Everyone senses (informed rows too), through the run's own sensing stage
        # (rendezvous.run.pipeline): hysteresis, sensing noise, dropout and delay, the
        # avoidance switch; the actuation delay acts on the agent's commands.
        self._pipeline_seed = 0
        self._pipeline = self._make_pipeline()
        self._edges = scenario.initial_edges().astype(np.intp)
        self._state: _Sensed | None = None
        self._overview_pos0 = None
        self.last_command = np.zeros((n, 2))
        self.termination_reason: str | None = None
        self.n_steps: int | None = None  # control steps per episode (set by load)
        self.flat_observation = False  # set by load from environment_kwargs

    def _make_pipeline(self) -> Pipeline:
        return Pipeline(self.scenario, rng=np.random.default_rng(self._pipeline_seed),
                        policy=None, sense_informed=True, limits=False)

    # -- randomness

    @property
    def random(self) -> np.random.RandomState:
        """The task's random state (initial configurations)."""
        return self._random

    def reseed(self, seed: int) -> None:
        """Re-seed the random state (the next episode's draw depends on ``seed`` only).

        Raises:
          ScenarioError: ``seed`` is not an integer in [0, 2**32 - 1] (1.5 is not 1).
        """
        self._random.seed(check_seed(seed))

    # -- specs

    def action_bounds(self) -> np.ndarray:
        """(N, 2) the upper corner of the action box (the lower one is its negative)."""
        if self.action_mode == "command":
            return np.stack([self.v_max, self.omega_max], axis=1)
        return np.ones((self.n_robots, 2))

    def action_spec(self, physics):
        n = self.n_robots
        name = {"unicycle": "v_omega_normalized", "wheels": "wheels_normalized",
                "command": "v_omega"}[self.action_mode]
        hi = self.action_bounds()
        return specs.BoundedArray((n, 2), np.float64, -hi, hi, name=name)

    def observation_spec(self, physics):
        spec = self._observation_spec()
        if self.flat_observation:  # what control.Environment(flat_observation=True) returns
            size = sum(int(np.prod(s.shape)) for s in spec.values())
            key = control.FLAT_OBSERVATION_KEY
            return {key: specs.Array((size,), np.float64, name=key)}
        return spec

    def _observation_spec(self):
        n, k = self.n_robots, self.max_neighbours

        def arr(name, shape):
            return specs.Array(shape, np.float64, name=name)

        def flag(name, shape):
            return specs.BoundedArray(shape, np.float64, 0.0, 1.0, name=name)

        if self.observation_mode == "global":
            return {
                "poses": arr("poses", (n, 3)),
                "wheel_speeds": arr("wheel_speeds", (n, 2)),
                "informed": flag("informed", (n,)),
                "goal": arr("goal", (3,)),
                "collision_avoidance": flag("collision_avoidance", (1,)),
            }
        spec = {
            "heading": specs.BoundedArray((n,), np.float64, -math.pi, math.pi, name="heading"),
            "wheel_speeds": arr("wheel_speeds", (n, 2)),
            "neighbour_rel": arr("neighbour_rel", (n, k, 2)),
            "neighbour_mask": flag("neighbour_mask", (n, k)),
            "neighbour_in_set": flag("neighbour_in_set", (n, k)),
            "informed": flag("informed", (n,)),
            "goal_rel": arr("goal_rel", (n, 3)),
            "collision_avoidance": flag("collision_avoidance", (n,)),
        }
        if self.neighbour_headings:
            spec["neighbour_heading"] = specs.BoundedArray(
                (n, k), np.float64, -math.pi, math.pi, name="neighbour_heading")
        return spec

    # -- actions

    def _r_eff(self, physics) -> np.ndarray:
        return physics.rolling_radius_m

    def action_to_command(self, action, physics) -> np.ndarray:
        """(N, 2) (v m/s, omega rad/s) of an action (clipped to the action box).

        Raises:
          ScenarioError: not real numbers (complex, strings, objects), the wrong shape or
            non-finite values (:func:`rendezvous.env.checks.check_action_array`).
        """
        a = check_action_array(action, (self.n_robots, 2), "action")
        if self.action_mode == "command":
            hi = self.action_bounds()
            return np.clip(a, -hi, hi)
        a = np.clip(a, -1.0, 1.0)
        if self.action_mode == "unicycle":
            return np.stack([a[:, 0] * self.v_max, a[:, 1] * self.omega_max], axis=1)
        r = self._r_eff(physics)
        wl, wr = a[:, 0] * self.wheel_max, a[:, 1] * self.wheel_max
        return np.stack([0.5 * r * (wl + wr), r * (wr - wl) / self.track], axis=1)

    def command_to_action(self, cmd, physics) -> np.ndarray:
        """The action (N, 2) of commands (N, 2) (v m/s, omega rad/s), clipped to the box.

        ``action_to_command(command_to_action(cmd))`` equals ``cmd`` to rounding
        (about 1 ulp) for commands within the limits; exactly in the ``"command"`` mode.
        """
        cmd = np.asarray(cmd, dtype=float)
        if self.action_mode == "command":
            hi = self.action_bounds()
            return np.clip(cmd, -hi, hi)
        if self.action_mode == "unicycle":
            a = np.stack([cmd[:, 0] / self.v_max, cmd[:, 1] / self.omega_max], axis=1)
        else:
            r = self._r_eff(physics)
            half = 0.5 * cmd[:, 1] * self.track
            a = np.stack([(cmd[:, 0] - half) / r, (cmd[:, 0] + half) / r], axis=1)
            a = a / self.wheel_max[:, None]
        return np.clip(a, -1.0, 1.0)

    # -- episode

    def initial_edges(self) -> np.ndarray:
        """(E, 2) (child, parent) edges of this episode's initial graph (Assumption 1)."""
        return self._edges.copy()

    def initialize_episode(self, physics):
        self.termination_reason = None
        self.last_command = np.zeros((self.n_robots, 2))
        cam = mujoco.mj_name2id(physics.model.ptr, mujoco.mjtObj.mjOBJ_CAMERA, CAMERAS[0])
        if self._overview_pos0 is None:
            self._overview_pos0 = physics.model.ptr.cam_pos[cam].copy()
        if self.random_init:
            poses = sample_initial_poses(self.scenario, rng=self._random, config=self.init_config)
            physics.set_poses(poses)
            self._edges = initial_edges(self.scenario, poses).astype(np.intp)
            physics.model.ptr.cam_pos[cam] = overview_position(physics, poses, self.scenario)
        else:
            self._edges = self.scenario.initial_edges().astype(np.intp)
            physics.model.ptr.cam_pos[cam] = self._overview_pos0
        if "sensing" in self.scenario.perturbations.active():
            # the sensing faults' streams of this episode (drawn after the layout)
            self._pipeline_seed = int(self._random.randint(0, 2**31 - 1))
            self._pipeline = self._make_pipeline()
        else:
            self._pipeline.reset()
        self._update(physics)

    def before_step(self, action, physics):
        cmd = self.action_to_command(action, physics)
        applied = self._pipeline.act(cmd)  # the scenario's actuation delay
        physics.set_command(applied)
        self.last_command = applied

    def after_step(self, physics):
        self._update(physics)

    def _update(self, physics) -> None:
        pose = physics.poses()
        obs = self._pipeline.sense(pose, float(physics.data.time))
        self._state = _Sensed(pose, obs.graph, bool(obs.avoidance_on), obs)

    @property
    def avoidance_on(self) -> bool:
        """Whether collision avoidance is on (the broadcast bit) at the last step."""
        return self._state.avoidance_on

    def sensed_graph(self) -> SensedGraph:
        """The sensed graph of the last step (every robot senses; see the module docstring)."""
        return self._state.graph

    # -- observation

    def local_view(self) -> LocalView:
        """The padded view of what each robot sensed at the last step (K slots)."""
        return self._state.obs.local(self.max_neighbours)

    def get_observation(self, physics):
        st = self._state
        n = self.n_robots
        speeds = physics.wheel_speed_estimates()
        inf = self.informed.astype(np.float64)
        on = 1.0 if st.avoidance_on else 0.0
        if self.observation_mode == "global":
            return {
                "poses": st.obs.pose.copy(),
                "wheel_speeds": speeds,
                "informed": inf,
                "goal": self.goal.copy(),
                "collision_avoidance": np.array([on]),
            }
        v = self.local_view()
        obs = {
            "heading": v.heading,
            "wheel_speeds": speeds,
            "neighbour_rel": v.rel,
            "neighbour_mask": v.mask.astype(np.float64),
            "neighbour_in_set": v.in_set.astype(np.float64),
            "informed": inf,
            "goal_rel": v.goal_rel,
            "collision_avoidance": np.full(n, on),
        }
        if self.neighbour_headings:
            obs["neighbour_heading"] = v.nbr_heading.copy()
        return obs

    # -- reward and termination

    def _longest_edge(self, pose: np.ndarray) -> float:
        return longest_edge(pose, self._edges)

    def reward_terms(self, physics) -> dict[str, float]:
        """The four terms of the reward at the last step (module docstring), each in [0, 1]."""
        return reward_terms(self._state.pose, self._state.avoidance_on, edges=self._edges,
                            scenario=self.scenario, config=self.reward_config)

    def agent_reward_terms(self) -> dict[str, np.ndarray]:
        """Each robot's share (N,) of the four terms at the last step (rendezvous.env.reward)."""
        return agent_reward_terms(self._state.pose, self._state.avoidance_on, edges=self._edges,
                                  scenario=self.scenario, config=self.reward_config)

    def agent_rewards(self, sharing: str = "team") -> np.ndarray:
        """(N,) each robot's reward at the last step (rendezvous.env.reward.agent_rewards)."""
        return agent_rewards(self._state.pose, self._state.avoidance_on, edges=self._edges,
                             scenario=self.scenario, config=self.reward_config, sharing=sharing)

    def get_reward(self, physics) -> float:
        t = self.reward_terms(physics)
        return float(t["goal"] * t["heading"] * t["connectivity"] * t["safety"])

    def get_termination(self, physics):
        reason = termination(self._state.pose, self._state.avoidance_on, edges=self._edges,
                             scenario=self.scenario)
        if reason is None:
            return None
        self.termination_reason = reason
        return 0.0


# ----------------------------------------------------------------------------- load


def load(
    scenario: str | Path | Scenario = "paper",
    *,
    seed: int | None = None,
    action: str = "unicycle",
    observation: str = "local",
    time_limit: float | None = None,
    random_init: bool = False,
    environment_kwargs: Mapping | None = None,
    overrides: list[str] | None = None,
    init: InitConfig | None = None,
    reward: RewardConfig | None = None,
    max_neighbours: int | None = None,
    fast_path: bool = True,
    neighbour_headings: bool = False,
) -> control.Environment:
    """The rendezvous environment of ``scenario`` on the MuJoCo robots.

    Args:
      scenario: a shipped scenario name, a .toml path, or a :class:`Scenario`;
        its MuJoCo adaptations are applied (``Scenario.for_backend("mujoco")``).
      seed: seed of the task's random state (initial configurations); None = the
        scenario's seed.
      action: ``"unicycle"`` (default), ``"wheels"`` or ``"command"`` (module docstring).
      observation: ``"local"`` (default) or ``"global"``.
      time_limit: episode length, s (> 0); default the scenario's ``duration_s``.
        Episodes last round(time_limit / control_dt) control steps.
      random_init: draw seeded random initial configurations (Assumption 1).
      environment_kwargs: more keyword arguments of ``control.Environment``
        (``flat_observation``, ``legacy_step``); the control timestep is the
        scenario's control period and cannot be set here.
      overrides: ``key=value`` scenario overrides (as ``--set``) when
        ``scenario`` is a name or a path.
      init: :class:`InitConfig` for ``random_init``.
      reward: :class:`RewardConfig`.
      max_neighbours: K slots of the local observation; default N - 1.
      fast_path: the plant's compiled control period (False: its numpy reference).
      neighbour_headings: add ``neighbour_heading`` (N, K), the measured headings of
        the sensed robots, to the local observation (default off: the observation
        keeps its keys and flat size).

    Returns:
      A ``dm_control.rl.control.Environment``.

    Raises:
      ScenarioError, UnknownNameError: a bad argument (the message names it).
    """
    if isinstance(scenario, Scenario):
        if overrides:
            raise ScenarioError("overrides", "apply overrides when loading the Scenario "
                                             "(load_scenario(..., overrides=...))")
        sc = scenario
    else:
        sc = load_scenario(scenario, overrides=overrides)
    sc = sc.for_backend("mujoco")
    dt = sc.timing.control_dt_s
    limit = sc.duration_s if time_limit is None else _check_finite_positive("time_limit",
                                                                            time_limit)
    steps = round(limit / dt)
    if steps < 1:
        raise ScenarioError("time_limit", f"= {limit!r} s is shorter than one control period "
                                          f"{dt!r} s")
    if environment_kwargs is not None and not isinstance(environment_kwargs, Mapping):
        raise ScenarioError("environment_kwargs", f"must be a mapping, got "
                                                  f"{type(environment_kwargs).__name__}")
    kwargs = dict(environment_kwargs or {})
    for key in ("time_limit", "control_timestep", "n_sub_steps"):
        if key in kwargs:
            raise ScenarioError(f"environment_kwargs.{key}",
                                "is set by load() from the scenario (use time_limit=)")
    # the task's arguments, checked before the model is built (the task checks them again)
    random = check_seed(sc.seed, "seed (the scenario's)") if seed is None else check_seed(seed)
    _check_name("action", action, (*ACTIONS, COMMAND_ACTION))
    _check_name("observation", observation, OBSERVATIONS)
    check_max_neighbours(max_neighbours, sc.n)
    physics = RendezvousPhysics.from_scenario(sc, rng=np.random.default_rng(sc.seed),
                                              fast_path=fast_path)
    task = RendezvousTask(
        sc, random=random, action=action,
        observation=observation, random_init=random_init, init=init, reward=reward,
        max_neighbours=max_neighbours, neighbour_headings=neighbour_headings,
    )
    task.n_steps = steps
    task.flat_observation = bool(kwargs.get("flat_observation", False))
    # dm_control ends the episode once step_count >= time_limit / control_dt; half a
    # period short of the limit makes that exactly `steps` steps despite rounding.
    return control.Environment(physics, task, time_limit=(steps - 0.5) * dt,
                               control_timestep=dt, **kwargs)
