"""Backends: scenario -> plant. The one place that builds a plant (and its model).

``BACKENDS`` maps a name to a factory ``(scenario, rng, fast_path=True) -> Plant``;
:func:`make_plant` is what runs, sweeps and comparisons call, and
:func:`mujoco_plant_parts` is what the dm_control environment calls (the same
model and driver figures, perturbations applied, for a plant bound to the
environment's own ``MjData``).

A process that runs many jobs (a sweep or comparison worker) can keep the
MuJoCo models it built (:func:`model_cache`, :func:`use_model_cache`): a plant
asked for again with the same resolved scenario and the same random state (the
same run with another policy, say) gets a copy of the compiled model, its
calibrated rolling radii and the random state after the build, so the run is
bit for bit the one an uncached build gives.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import json
from collections import OrderedDict
from collections.abc import Callable

import numpy as np

from ..errors import ScenarioError, UnknownNameError
from ..scenario import BACKEND_NAMES, Scenario
from ..scenario.perturb import plant_perturbation
from ..sim.plants.kinematic import KinematicPlant

__all__ = ["BACKENDS", "make_plant", "make_plants", "build_scenario_model",
           "mujoco_plant_parts", "ModelCache", "model_cache", "use_model_cache",
           "active_model_cache", "check_run_size", "check_mujoco_scenario", "RUN_LIMITS",
           "MUJOCO_LIMITS"]

RUN_LIMITS = {
    "control_steps": 10_000_000,
    "physics_steps": 200_000_000,
    "recorded_values": 400_000_000,
    "robots_kinematic": 100_000,
    "robots_mujoco": 5_000,
}
"""The largest run :func:`check_run_size` lets start: control steps (duration_s /
control_dt_s; 10^7 is 55 h simulated at 50 Hz), MuJoCo physics steps (duration_s /
physics_dt_s; 2e8 is about 2 h of wall time for six robots), recorded values
(records x robots x about 10 floats, 38 on MuJoCo, pairwise arrays sparse above 64
robots: about 3.2 GB; record less often with ``log_every``; whether the recording fits
this machine's memory and disk is :func:`rendezvous.run.record.check_recording`'s),
robots per backend (the MuJoCo model of 2,000 robots is built in a few seconds,
``scripts/bench.py --large``; 5,000 steps at a few times slower than real time)."""


def _values_per_record(n: int, backend: str) -> float:
    """About how many 8-byte values one record holds (rendezvous.run.loop, Plant.record)."""
    dense = n <= 64  # rendezvous.run.record: pairwise arrays sparse above (about N pairs)
    per = 10.0 * n + (n * n / 8.0 if dense else float(n))  # pose, commands, phi; adjacency
    if backend == "mujoco":  # wheel signals, qpos; contact_force (N, N) or pairs and values
        per += 25.0 * n + (float(n) * n if dense else 2.0 * n)
    return per


def check_run_size(scenario: Scenario, backend: str, *, log_every: int = 1) -> None:
    """Refuse a run too large to finish or to hold in memory, naming the limit.

    Raises:
      ScenarioError: ``log_every`` < 1, or a size above :data:`RUN_LIMITS` (the
        message names the field, the size and the limit), or on MuJoCo a figure
        outside :data:`MUJOCO_LIMITS` (:func:`check_mujoco_scenario`).
    """
    if isinstance(log_every, bool) or not isinstance(log_every, int) or log_every < 1:
        raise ScenarioError("log_every", f"must be an integer >= 1, got {log_every!r}")
    lim = RUN_LIMITS
    n = scenario.n
    key = f"robots_{backend}"
    if key in lim and n > lim[key]:
        raise ScenarioError("robots", f"{n} robots; the {backend} backend runs at most "
                                      f"{lim[key]:,} (RUN_LIMITS)")
    t = scenario.timing
    steps = scenario.duration_s / t.control_dt_s
    if steps > lim["control_steps"]:
        raise ScenarioError("duration_s", f"duration_s / timing.control_dt_s = {steps:.3g} "
                                          f"control steps; at most {lim['control_steps']:.0e}")
    if backend == "mujoco":
        phys = scenario.duration_s / t.physics_dt_s
        if phys > lim["physics_steps"]:
            raise ScenarioError("timing.physics_dt_s",
                                f"duration_s / timing.physics_dt_s = {phys:.3g} physics steps; "
                                f"at most {lim['physics_steps']:.0e}")
        check_mujoco_scenario(scenario)
    records = steps // log_every + 2
    values = records * _values_per_record(n, backend)
    if values > lim["recorded_values"]:
        raise ScenarioError("log_every", f"{records:.0f} records x {n} robots "
                                         f"would hold {values:.3g} values (about "
                                         f"{values * 8 / 1e9:.0f} GB); at most "
                                         f"{lim['recorded_values']:.0e}: record every K-th "
                                         f"step (--log-every K) or shorten duration_s")


MUJOCO_LIMITS = {
    "physics_dt_s": 0.01,
    "wheel_radius_m": 1e-3,
    "encoder_window_ticks": 10_000,
}
"""What the MuJoCo backend needs of a scenario besides :data:`RUN_LIMITS`
(:func:`check_mujoco_scenario`): a physics step of at most 10 ms (MuJoCo's contacts have
a time constant of 20 ms and need two steps of it; a longer step softens every contact,
and at 0.5 s a wheel sinks into the floor by more than its radius), wheels of at least
1 mm (a wheel sinks about 0.4 mm into the floor at rest) and an encoder window of at
most 10,000 motor ticks (the driver keeps one reading per tick and wheel)."""


def check_mujoco_scenario(scenario: Scenario) -> None:
    """Refuse a scenario the MuJoCo backend cannot run faithfully (:data:`MUJOCO_LIMITS`),
    before anything is built, naming the field as the user wrote it.

    Raises:
      ScenarioError: naming ``timing.physics_dt_s``, ``robot.wheel_radius_m`` (or
        ``robots[i].wheel_radius_m``) or ``robot.encoder_window_s``, and the limit.
    """
    lim = MUJOCO_LIMITS
    t = scenario.timing
    if t.physics_dt_s > lim["physics_dt_s"]:
        raise ScenarioError("timing.physics_dt_s",
                            f"must be at most {lim['physics_dt_s']:g} s on the MuJoCo backend "
                            f"(its contacts' time constant is 0.02 s and needs two steps), "
                            f"got {t.physics_dt_s:g}")
    for i, phys in enumerate(scenario.physics()):
        if phys.wheel_radius_m < lim["wheel_radius_m"]:
            raise ScenarioError(scenario.robot_field(i, "wheel_radius_m"),
                                f"must be at least {lim['wheel_radius_m']:g} m on the MuJoCo "
                                f"backend (a wheel sinks about 0.4 mm into the floor at rest), "
                                f"got {phys.wheel_radius_m:g}")
        ticks = phys.encoder_window_s / t.motor_dt_s
        if ticks > lim["encoder_window_ticks"]:
            raise ScenarioError(scenario.robot_field(i, "encoder_window_s"),
                                f"= {phys.encoder_window_s:g} s is {ticks:.3g} motor ticks of "
                                f"timing.motor_dt_s = {t.motor_dt_s:g} s; at most "
                                f"{lim['encoder_window_ticks']:,} on the MuJoCo backend (the "
                                "driver keeps one reading per tick)")


def _kinematic(scenario: Scenario, rng: np.random.Generator, fast_path: bool = True):
    return KinematicPlant(initial_pose=scenario.poses(), control_dt_s=scenario.timing.control_dt_s,
                          workspace_radius_m=scenario.constants.workspace_radius_m,
                          names=[r.name for r in scenario.robots])


def build_scenario_model(scenario: Scenario, *, robots=None, patches=None,
                         chassis_inertia_scale=None, visuals: bool = True):
    """The MuJoCo model of ``scenario`` (the one builder, as every part calls it).

    Args:
      scenario: the scenario (already adapted with ``for_backend`` if wanted).
      robots: physical figures per robot; default ``scenario.physics()``.
      patches, chassis_inertia_scale, visuals: passed to
        :func:`rendezvous.sim.model.build_model` (``visuals=False``: the physics model).
    """
    from ..sim.model import build_model

    return build_model(
        poses=scenario.poses(),
        informed=scenario.informed(),
        robots=scenario.physics() if robots is None else robots,
        workspace_radius_m=scenario.constants.workspace_radius_m,
        goal_xy=(scenario.goal.x_m, scenario.goal.y_m),
        goal_theta_rad=scenario.goal.theta_rad,
        rendezvous_radius_m=scenario.constants.rendezvous_radius_m,
        physics_dt_s=scenario.timing.physics_dt_s,
        names=[r.name for r in scenario.robots],
        patches=patches,
        chassis_inertia_scale=chassis_inertia_scale,
        visuals=visuals,
    )


def mujoco_plant_parts(scenario: Scenario, rng: np.random.Generator, *,
                       visuals: bool = False, build=None, calibrate=None):
    """The perturbed model and the MujocoPlant keyword arguments of ``scenario``.

    Draws the plant perturbations (:func:`rendezvous.scenario.perturb.plant_perturbation`)
    from ``rng`` and builds the model from the perturbed figures: the physics model
    (no visual geoms: compiled faster, stepped faster, bit for bit the same
    trajectories), or with ``visuals`` the whole scene (for a plant that renders).

    Args:
      visuals: the whole scene instead of the physics model.
      build, calibrate: stand-ins for :func:`build_scenario_model` and
        :func:`rendezvous.sim.model.calibrate_rolling_radius` with their signatures
        (:func:`make_plants` passes memoized ones).

    Returns:
      (built, kwargs): the :class:`~rendezvous.sim.model.BuiltModel` and the keyword
      arguments of :class:`~rendezvous.sim.plants.mujoco.MujocoPlant` besides ``built``.
    """
    from ..sim.model import calibrate_rolling_radius

    check_mujoco_scenario(scenario)
    calibrate = calibrate_rolling_radius if calibrate is None else calibrate
    pp = plant_perturbation(scenario.physics(), scenario.perturbations, rng=rng)
    built = (build_scenario_model if build is None else build)(
        scenario,
        robots=pp.model_robots,
        patches=pp.patches if len(pp.patches) else None,
        chassis_inertia_scale=pp.inertia_scale if np.any(pp.inertia_scale != 1.0) else None,
        visuals=visuals,
    )
    extra: dict = {}
    if np.any(pp.wheel_radius_scale != 1.0):
        r_eff = calibrate(built)
        extra["rolling_radius_m"] = r_eff
        extra["driver_wheel_radius_m"] = r_eff / pp.wheel_radius_scale
    if np.any(pp.driver_track_m != np.array([r.track_m for r in pp.model_robots])):
        extra["driver_track_m"] = pp.driver_track_m
    if pp.torque_limit_nm is not None:
        extra["torque_limit_nm"] = pp.torque_limit_nm
    if pp.stuck_wheels:
        extra["stuck_wheels"] = pp.stuck_wheels
    return built, dict(
        robots=pp.driver_robots,
        control_dt_s=scenario.timing.control_dt_s,
        motor_dt_s=scenario.timing.motor_dt_s,
        physics_dt_s=scenario.timing.physics_dt_s,
        record_torque_saturation=True,
        **extra,
    )


class ModelCache:
    """The MuJoCo models one process built, most recently used first (module docstring).

    Keyed by the resolved scenario (:meth:`Scenario.to_toml`) and the state of the
    run's generator before the build; holds the compiled model (never handed out:
    each plant gets a copy, since a plant may change its model, e.g. a patch's
    friction), the plant's keyword arguments with the calibrated rolling radii,
    and the generator's state after the build.

    Args:
      maxsize: models kept, >= 1.

    Attributes:
      hits, misses: lookups that found / did not find a model.
    """

    def __init__(self, maxsize: int = 8):
        if isinstance(maxsize, bool) or not isinstance(maxsize, int) or maxsize < 1:
            raise ScenarioError("maxsize", f"must be an integer >= 1, got {maxsize!r}")
        self.maxsize = maxsize
        self.hits = 0
        self.misses = 0
        self._entries: OrderedDict = OrderedDict()

    def __len__(self) -> int:
        return len(self._entries)

    def parts(self, scenario: Scenario, rng: np.random.Generator):
        """(built, kwargs) as :func:`mujoco_plant_parts` gives them, from the cache if
        there, leaving ``rng`` in the state the build leaves it in."""
        from ..sim.model import calibrate_rolling_radius

        key = (scenario.to_toml(), json.dumps(rng.bit_generator.state, sort_keys=True,
                                              default=int))
        entry = self._entries.get(key)
        if entry is None:
            self.misses += 1
            built, kwargs = mujoco_plant_parts(scenario, rng)
            if "rolling_radius_m" not in kwargs:  # what the plant would calibrate
                kwargs["rolling_radius_m"] = calibrate_rolling_radius(built)
            entry = (dataclasses.replace(built, model=copy.copy(built.model)), kwargs,
                     copy.deepcopy(rng.bit_generator.state))
            self._entries[key] = entry
            while len(self._entries) > self.maxsize:
                self._entries.popitem(last=False)
            return built, dict(kwargs)
        self.hits += 1
        self._entries.move_to_end(key)
        built, kwargs, state = entry
        rng.bit_generator.state = copy.deepcopy(state)
        return dataclasses.replace(built, model=copy.copy(built.model)), dict(kwargs)


_CACHE: ModelCache | None = None


def active_model_cache() -> ModelCache | None:
    """The model cache :func:`make_plant` uses in this process, or None."""
    return _CACHE


def use_model_cache(maxsize: int = 8) -> ModelCache:
    """Keep MuJoCo models in this process from now on (a worker's set-up); idempotent."""
    global _CACHE
    if _CACHE is None:
        _CACHE = ModelCache(maxsize)
    return _CACHE


@contextlib.contextmanager
def model_cache(maxsize: int = 8):
    """Keep MuJoCo models while the block runs (yields the :class:`ModelCache`);
    an already active cache is used and kept."""
    global _CACHE
    if _CACHE is not None:
        yield _CACHE
        return
    _CACHE = ModelCache(maxsize)
    try:
        yield _CACHE
    finally:
        _CACHE = None


def _mujoco(scenario: Scenario, rng: np.random.Generator, fast_path: bool = True):
    from ..sim.plants.mujoco import MujocoPlant

    if _CACHE is not None:
        built, kwargs = _CACHE.parts(scenario, rng)
    else:
        built, kwargs = mujoco_plant_parts(scenario, rng)
    return MujocoPlant(built=built, fast_path=fast_path, **kwargs)


def _model_key(scenario: Scenario, robots, patches, chassis_inertia_scale) -> str:
    """Everything :func:`build_scenario_model` reads, as an exact string (floats by repr)."""
    c = scenario.constants
    return repr((scenario.poses().tolist(), scenario.informed().tolist(), tuple(robots),
                 c.workspace_radius_m, scenario.goal, c.rendezvous_radius_m,
                 scenario.timing.physics_dt_s, [r.name for r in scenario.robots],
                 None if patches is None else np.asarray(patches).tolist(),
                 None if chassis_inertia_scale is None
                 else np.asarray(chassis_inertia_scale).tolist()))


def make_plants(scenarios, backend: str, *, rngs, fast_path: bool = True) -> list:
    """:func:`make_plant` for many worlds (``scenarios[b]`` with ``rngs[b]``).

    Each plant is the one :func:`make_plant` gives (same perturbation draws, same
    model, same figures), but a MuJoCo model is built and calibrated once per
    distinct model: worlds whose plant never edits its model share it, the others
    (floor patches, stuck wheels) get a copy of their own.
    """
    if backend != "mujoco":
        return [make_plant(sc, backend, rng=rng, fast_path=fast_path)
                for sc, rng in zip(scenarios, rngs, strict=True)]
    import copy

    from ..sim.model import calibrate_rolling_radius
    from ..sim.plants.mujoco import MujocoPlant

    models: dict[str, object] = {}
    radii: dict[int, np.ndarray] = {}

    def build(scenario, *, robots, patches, chassis_inertia_scale, visuals=True):
        key = _model_key(scenario, robots, patches, chassis_inertia_scale) + repr(visuals)
        if key not in models:
            models[key] = build_scenario_model(scenario, robots=robots, patches=patches,
                                               chassis_inertia_scale=chassis_inertia_scale,
                                               visuals=visuals)
        return models[key]

    def calibrate(built):
        if id(built) not in radii:
            radii[id(built)] = calibrate_rolling_radius(built)
        return radii[id(built)].copy()

    plants = []
    for sc, rng in zip(scenarios, rngs, strict=True):
        built, kwargs = mujoco_plant_parts(sc, rng, build=build, calibrate=calibrate)
        kwargs.setdefault("rolling_radius_m", calibrate(built))
        edits = len(built.patches) > 0 or bool(kwargs.get("stuck_wheels"))
        plants.append(MujocoPlant(built=built, fast_path=fast_path,
                                  model=copy.copy(built.model) if edits else None, **kwargs))
    return plants


BACKENDS: dict[str, Callable] = {"kinematic": _kinematic, "mujoco": _mujoco}
"""Plant factories by name; the names are the scenario layer's ``BACKEND_NAMES``."""
assert tuple(sorted(BACKENDS)) == tuple(sorted(BACKEND_NAMES)), "backend names disagree"


def make_plant(scenario: Scenario, backend: str, *, rng: np.random.Generator,
               fast_path: bool = True):
    """The plant of ``backend`` for ``scenario`` (raises UnknownNameError).

    ``fast_path=False`` gives the MuJoCo plant's numpy reference loop instead of
    its compiled one (bit-identical states; rendezvous.sim.plants.mujoco).
    """
    try:
        factory = BACKENDS[backend]
    except KeyError:
        raise UnknownNameError("backend", backend, BACKENDS) from None
    if fast_path:  # factories registered with (scenario, rng) only keep working
        return factory(scenario, rng)
    return factory(scenario, rng, fast_path=False)
