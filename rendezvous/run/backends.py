"""Backends: scenario -> plant. The one place that builds a plant (and its model).

``BACKENDS`` maps a name to a factory ``(scenario, rng, fast_path=True) -> Plant``;
:func:`make_plant` is what runs, sweeps and comparisons call, and
:func:`mujoco_plant_parts` is what the dm_control environment calls (the same
model and driver figures, perturbations applied, for a plant bound to the
environment's own ``MjData``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..errors import UnknownNameError
from ..scenario import BACKEND_NAMES, Scenario
from ..scenario.perturb import plant_perturbation
from ..sim.plants.kinematic import KinematicPlant

__all__ = ["BACKENDS", "make_plant", "build_scenario_model", "mujoco_plant_parts"]


def _kinematic(scenario: Scenario, rng: np.random.Generator, fast_path: bool = True):
    return KinematicPlant(initial_pose=scenario.poses(), control_dt_s=scenario.timing.control_dt_s)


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
                       visuals: bool = False):
    """The perturbed model and the MujocoPlant keyword arguments of ``scenario``.

    Draws the plant perturbations (:func:`rendezvous.scenario.perturb.plant_perturbation`)
    from ``rng`` and builds the model from the perturbed figures: the physics model
    (no visual geoms: compiled faster, stepped faster, bit for bit the same
    trajectories), or with ``visuals`` the whole scene (for a plant that renders).

    Returns:
      (built, kwargs): the :class:`~rendezvous.sim.model.BuiltModel` and the keyword
      arguments of :class:`~rendezvous.sim.plants.mujoco.MujocoPlant` besides ``built``.
    """
    from ..sim.model import calibrate_rolling_radius

    pp = plant_perturbation(scenario.physics(), scenario.perturbations, rng=rng)
    built = build_scenario_model(
        scenario,
        robots=pp.model_robots,
        patches=pp.patches if len(pp.patches) else None,
        chassis_inertia_scale=pp.inertia_scale if np.any(pp.inertia_scale != 1.0) else None,
        visuals=visuals,
    )
    extra: dict = {}
    if np.any(pp.wheel_radius_scale != 1.0):
        r_eff = calibrate_rolling_radius(built)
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


def _mujoco(scenario: Scenario, rng: np.random.Generator, fast_path: bool = True):
    from ..sim.plants.mujoco import MujocoPlant

    built, kwargs = mujoco_plant_parts(scenario, rng)
    return MujocoPlant(built=built, fast_path=fast_path, **kwargs)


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
