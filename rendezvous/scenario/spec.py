"""Scenarios: the frozen dataclasses with units (:class:`Scenario` and its parts).

Field names carry their units (``_m``, ``_s``, ``_rad``, ``_mps``, ...). A
:class:`Scenario` is built by :func:`rendezvous.scenario.parse.parse_scenario`
(validation) or :func:`rendezvous.scenario.files.load_scenario` (a shipped name
or a file); this module holds only the data and its views.

A run writes the scenario resolved for its backend (adaptations applied, the
``[backends]`` table dropped), so reloading it reproduces the run.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..core.control import HEADING_MODES, ControlParams
from ..core.graph import disk_pairs
from ..core.kinematics import CommandLimits
from ..core.navigation import NavParams
from ..errors import ScenarioError
from .document import apply_overrides, to_toml
from .perturb import Perturbations
from .robot import RobotPhysics
from .schema import described

__all__ = [
    "BACKEND_NAMES",
    "Goal",
    "Constants",
    "Timing",
    "Controller",
    "RobotConfig",
    "Scenario",
]

BACKEND_NAMES = ("kinematic", "mujoco")
"""The backends a scenario may name in ``[backends.NAME]`` (the run layer's ``BACKENDS``
registry must hold exactly these; tests/test_scenario.py checks it)."""


# ----------------------------------------------------------------------------
# dataclasses


@dataclass(frozen=True)
class Goal:
    """p* = (x_m, y_m) in m and theta* = theta_rad in rad (the fields' documentation:
    their metadata, :mod:`rendezvous.scenario.schema`)."""

    x_m: float = described(0.0, "m", "|p*| < R_w", "x of the goal p*.")
    y_m: float = described(0.0, "m", "|p*| < R_w", "y of the goal p*.")
    theta_rad: float = described(0.0, "rad", "any finite number",
                                 "the goal heading theta* of the informed robots.")


@dataclass(frozen=True)
class Constants:
    """The paper's constants (symbol, unit, range and meaning: each field's metadata)."""

    sensing_radius_m: float = described(
        2.0, "m", "(0, inf)",
        "R: a robot senses the robots closer than R; an edge of the graph is kept below R.")
    delta1_m: float = described(
        0.4, "m", "(0, R)", "delta1: radius of the collision region of the followers' "
        "functions (B_ij is 1/2 at d = delta1 / 2).")
    delta2_m: float = described(0.4, "m", "(0, R)",
                                "delta2: width of the escape ring of the connectivity terms.")
    alpha: float = described(1.2, "1", "[1, inf)", "alpha: the exponent of the followers' "
                             "navigation functions.")
    epsilon: float = described(0.01, "1", "(0, 0.5)", "epsilon: the level the sigmoids reach "
                               "at their constraint (b_ij = epsilon at d = R).")
    epsilon_nh: float = described(0.1, "1", "(0, inf)",
                                  "epsilon_nh: the regularizer of the dipolar function.")
    workspace_radius_m: float = described(50.0, "m", "(0, inf)",
                                          "R_w: radius of the disk arena.")
    rendezvous_radius_m: float = described(
        11.5, "m", "(R (N - 1), R_w)", "R_r: radius of the rendezvous region (the paper "
        "needs R_r > R (N - 1)).")
    switch_radius_m: float = described(
        1.5, "m", "[0, R_r - R (N - 1)]", "collision avoidance is switched off once every "
        "informed robot is this close to p* (the paper's footnote); 0 keeps it on for the "
        "whole run. Default: R_r - R (N - 1).")
    hysteresis_m: float = described(0.05, "m", "[0, R)", "h: a sensed robot joins below R "
                                    "and is dropped above R + h.")


@dataclass(frozen=True)
class Timing:
    """Rates: control period = k x motor period = m x physics step, all in s."""

    control_dt_s: float = described(
        0.02, "s", "(0, duration_s], a whole multiple of motor_dt_s",
        "the control period: the policy runs and its command is held this long.")
    motor_dt_s: float = described(
        0.002, "s", "(0, inf), a whole multiple of physics_dt_s",
        "the motor driver's period (its PI wheel-velocity loop and encoder ticks).")
    physics_dt_s: float = described(
        0.002, "s", "(0, inf); at most 0.01 on MuJoCo",
        "the MuJoCo time step (the kinematic backend integrates at the control period).")


@dataclass(frozen=True)
class Controller:
    """Controller options (meaning: each field's metadata)."""

    heading_mode: str = described(
        "paper", "–", "one of " + ", ".join(HEADING_MODES),
        "paper: the law as printed; dipole_side: the informed robot drives backwards on the "
        "far side of the dipole line, so it arrives facing theta* from both sides.")
    limit_commands: bool = described(
        True, "–", "true or false", "apply the robot's (v, omega, wheel-speed) limits, one "
        "common factor per robot; the trajectory keeps the law's output before and after.")
    sampled_gain_cap: bool = described(
        False, "–", "true or false", "cap k_v so that one control period never steps past "
        "the minimum of phi along the heading; false is the law exactly as printed.")
    goal_deadband_m: float = described(
        0.0, "m", "[0, R)", "informed robots stop within this distance of p* (theta_d := "
        "theta, the paper's rule at p*, on a small disk); 0 = off.")


@dataclass(frozen=True)
class RobotConfig:
    """One robot: initial pose, role, gains, physics."""

    name: str
    x_m: float
    y_m: float
    theta_rad: float
    informed: bool
    parents: tuple[int, ...]
    k_v: float
    k_w: float
    physics: RobotPhysics


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. Build with :func:`load_scenario` or :func:`parse_scenario`."""

    name: str
    description: str
    seed: int
    duration_s: float
    topology: str
    collision_scope: str
    rendezvous_tolerance_m: float
    goal: Goal
    constants: Constants
    controller: Controller
    timing: Timing
    robots: tuple[RobotConfig, ...]
    raw: dict  # the fully resolved document (every default filled in)
    # the document before overrides, and the user's overrides (for for_backend)
    source: dict | None = dataclasses.field(default=None, compare=False, repr=False)
    overrides: tuple[str, ...] = dataclasses.field(default=(), compare=False)
    # [perturbations] (rendezvous.scenario.perturb); the default perturbs nothing
    perturbations: Perturbations = Perturbations()
    # the parser that made this scenario (for_backend re-parses with it; it lives in
    # rendezvous.scenario.parse, which imports this module, not the other way round)
    parser: object = dataclasses.field(default=None, compare=False, repr=False)

    # -- views used by the runner and the plants -------------------------------
    @property
    def n(self) -> int:
        return len(self.robots)

    def poses(self) -> np.ndarray:
        """(N, 3) initial x (m), y (m), theta (rad)."""
        return np.array([[r.x_m, r.y_m, r.theta_rad] for r in self.robots], dtype=float)

    def informed(self) -> np.ndarray:
        """(N,) bool."""
        return np.array([r.informed for r in self.robots], dtype=bool)

    def k_v(self) -> np.ndarray:
        return np.array([r.k_v for r in self.robots], dtype=float)

    def k_w(self) -> np.ndarray:
        return np.array([r.k_w for r in self.robots], dtype=float)

    def body_radii(self) -> np.ndarray:
        return np.array([r.physics.body_radius_m for r in self.robots], dtype=float)

    def physics(self) -> tuple[RobotPhysics, ...]:
        return tuple(r.physics for r in self.robots)

    def tree_pairs(self) -> np.ndarray:
        """(E, 2) (child, parent) pairs of the scenario's tree (tree topology)."""
        pairs = [(i, p) for i, r in enumerate(self.robots) for p in r.parents]
        return np.array(pairs, dtype=np.intp).reshape(-1, 2)

    def initial_edges(self) -> np.ndarray:
        """(E, 2) the initial edges whose preservation the paper guarantees.

        Tree topology: the tree. Proximity topology: every (follower, robot)
        pair closer than R at t = 0.
        """
        if self.topology == "tree":
            return self.tree_pairs()
        pairs = disk_pairs(self.poses()[:, :2], self.constants.sensing_radius_m)
        return pairs[~self.informed()[pairs[:, 0]]]

    def nav_params(self) -> NavParams:
        c = self.constants
        return NavParams(
            sensing_radius_m=c.sensing_radius_m,
            delta1_m=c.delta1_m,
            delta2_m=c.delta2_m,
            alpha=c.alpha,
            epsilon=c.epsilon,
            epsilon_nh=c.epsilon_nh,
            workspace_radius_m=c.workspace_radius_m,
        )

    def control_params(self) -> ControlParams:
        return ControlParams(
            nav=self.nav_params(),
            goal_xy=(self.goal.x_m, self.goal.y_m),
            goal_theta_rad=self.goal.theta_rad,
            heading_mode=self.controller.heading_mode,
            step_dt_s=self.timing.control_dt_s if self.controller.sampled_gain_cap else None,
            goal_deadband_m=self.controller.goal_deadband_m,
        )

    def command_limits(self) -> CommandLimits | None:
        if not self.controller.limit_commands:
            return None
        ph = self.physics()
        return CommandLimits(
            v_max_mps=np.array([p.v_max_mps for p in ph]),
            omega_max_radps=np.array([p.omega_max_radps for p in ph]),
            wheel_speed_max_radps=np.array([p.wheel_speed_max_radps for p in ph]),
            wheel_radius_m=np.array([p.wheel_radius_m for p in ph]),
            track_m=np.array([p.track_m for p in ph]),
        )

    def robot_field(self, i: int, name: str) -> str:
        """The field robot ``i``'s figure ``name`` comes from, as a user writes it:
        ``robots[i].NAME`` when that robot sets its own value, else ``robot.NAME``."""
        robots = self.raw.get("robots", [])
        own = i < len(robots) and name in robots[i]
        return f"robots[{i}].{name}" if own else f"robot.{name}"

    def backend_overrides(self, backend: str) -> tuple[str, ...]:
        """The ``[backends.<backend>] set`` adaptations of this scenario."""
        return tuple(self.raw.get("backends", {}).get(backend, {}).get("set", []))

    def for_backend(self, backend: str) -> Scenario:
        """This scenario as run on ``backend``: its adaptations, then the user's overrides.

        The result has no ``[backends]`` table (everything is applied).
        """
        if self.parser is None:
            raise ValueError("this Scenario was not made by parse_scenario (no parser to "
                             "re-parse it with); build scenarios with load_scenario")
        src = self.source if self.source is not None else self.raw
        try:
            doc = apply_overrides(src, list(self.backend_overrides(backend)))
        except ScenarioError as e:  # the scenario's own adaptation: say where it is
            raise ScenarioError(f"backends.{backend}.set: {e.field}", e.message) from None
        doc = apply_overrides(doc, list(self.overrides))
        doc.pop("backends", None)
        return self.parser(doc)

    def to_toml(self) -> str:
        """The fully resolved scenario as TOML (loads back to an equal scenario)."""
        return to_toml(self.raw)

