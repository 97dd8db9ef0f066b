"""Perturbations: composable, seeded transforms of the scenario, the model and the sensing.

The controller (``rendezvous.core.control``, ``rendezvous.core.navigation``) never sees a
perturbation flag. Each perturbation is a transform applied at one layer:

- ``friction`` (model, plant): wheel mu x scale (some robots), a seeded per-robot
  spread, low-friction floor disks (``patches``: the plant lowers a wheel's mu
  while it is over one).
- ``motor`` (driver, model): a torque clamp (fraction of the stall torque), the
  torque-speed line (stall torque, no-load speed), the driver's wheel-speed limit.
- ``mismatch`` (model, driver): the plant's wheel radius / track are scale x what
  the controller and the driver believe.
- ``body`` (model): chassis mass and inertia scales.
- ``stuck_wheel`` (plant): one wheel of one robot jams (speed 0) from ``time_s`` on.
- ``sensing`` (sensing, runner): noise on sensed relative positions and on heading,
  dropped measurements, sensing delay.
- ``actuation`` (runner): commands reach the robots k control periods late.

The control rate is the scenario's ``timing.control_dt_s`` (a whole multiple of
``timing.motor_dt_s``); it needs no perturbation of its own.

TOML (every table and field optional; the defaults perturb nothing)::

    [perturbations.friction]
    wheel_mu_scale = 0.3         # x each selected robot's wheel mu, (0, 10]
    wheel_mu_spread = 0.1        # mu_i x U(1 - s, 1 + s), drawn per robot from the seed, [0, 1)
    robots = []                  # names or indices the scale applies to; [] = every robot
    patches = [{x_m = -8.0, y_m = 4.0, radius_m = 1.0, mu = 0.05}]   # disks, radius >= 1 mm

    [perturbations.motor]
    torque_limit_scale = 0.1     # driver clamps |tau| <= scale x stall torque, (0, 1]
    stall_torque_scale = 1.0     # torque-speed line: stall torque (and ctrlrange) x, (0, 10]
    no_load_speed_scale = 1.0    # torque-speed line: no-load speed x, (0, 10]
    wheel_speed_limit_scale = 1.0  # driver's wheel-reference limit x, (0, 10]
    robots = []

    [perturbations.mismatch]
    wheel_radius_scale = 1.0     # true wheel radius / believed, [0.5, 2]
    track_scale = 1.0            # true track / believed, [0.5, 2]
    robots = []

    [perturbations.body]
    mass_scale = 1.0             # chassis + wheels mass x, [0.2, 10]
    inertia_scale = 1.0          # chassis rotational inertia x (on top of the mass), (0, 10]
    robots = []

    [perturbations.stuck_wheel]
    robot = "f2"                 # name or index; -1 = none
    wheel = "left"               # "left" or "right"
    time_s = 10.0                # from this simulated time on, s, >= 0

    [perturbations.sensing]
    position_noise_m = 0.05      # std of Gaussian noise per axis on each p_j - p_i, [0, 10]
    heading_noise_rad = 0.02     # std of Gaussian noise on each robot's heading, [0, 3.14]
    dropout_probability = 0.1    # each measurement lost with this probability per step, [0, 1)
    dropout_mode = "absent"      # "absent": j leaves N_i for that step; "hold": the last value
    delay_steps = 0              # the controller sees measurements this many periods old

    [perturbations.actuation]
    delay_steps = 0              # commands reach the robots this many periods late

Sweeps set these with the usual overrides (``perturbations.motor.torque_limit_scale=0.1``).

Randomness: the run's one ``numpy.random.Generator`` (``runner.run`` seeds it from
the scenario seed) is passed in; each consumer draws from a named sub-stream
(:func:`substream`) derived from it deterministically and independently of call
order, so enabling dropout does not change the noise realization, and a run
without random perturbations draws nothing.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from dataclasses import MISSING, dataclass, fields

import numpy as np

from ..core.sensing import DROPOUT_MODES
from ..errors import ScenarioError, finite_float, number_text
from .schema import described

__all__ = [
    "FloorPatch",
    "FrictionPerturbation",
    "MotorPerturbation",
    "MismatchPerturbation",
    "BodyPerturbation",
    "StuckWheel",
    "SensingPerturbation",
    "ActuationPerturbation",
    "Perturbations",
    "PlantPerturbation",
    "DROPOUT_MODES",
    "parse_perturbations",
    "plant_perturbation",
    "substream",
]

WHEEL_NAMES = ("left", "right")
MAX_DELAY_STEPS = 100_000
MIN_PATCH_RADIUS_M = 1e-3
"""The smallest floor patch, m (the model writes sizes to 6 significant digits, and MuJoCo
refuses a geom smaller than 1e-15 m)."""


# ----------------------------------------------------------------------------- dataclasses


@dataclass(frozen=True)
class FloorPatch:
    """A low-friction disk on the floor (``perturbations.friction.patches``)."""

    x_m: float = described(MISSING, "m", "the centre inside the arena (|c| < R_w)",
                           "x of the disk's centre.")
    y_m: float = described(MISSING, "m", "as x_m", "y of the disk's centre.")
    radius_m: float = described(MISSING, "m", "[0.001, R_w]", "radius of the disk.")
    mu: float = described(MISSING, "1", "(0, 10]",
                          "sliding friction of a wheel whose centre is over the disk.")


@dataclass(frozen=True)
class FrictionPerturbation:
    """Wheel-floor friction (each field's meaning: its metadata)."""

    wheel_mu_scale: float = described(1.0, "1", "(0, 10]",
                                      "each selected robot's wheel mu is multiplied by this.")
    wheel_mu_spread: float = described(
        0.0, "1", "[0, 1)", "every robot's mu is multiplied by U(1 - s, 1 + s), drawn per "
        "robot from the run's seed.")
    robots: tuple[int, ...] = described(
        (), "–", "names or indices of robots of the team, each once",
        "the robots wheel_mu_scale applies to; [] = every robot.")
    patches: tuple[FloorPatch, ...] = described(
        (), "–", "a list of {x_m, y_m, radius_m, mu} tables (fields below)",
        "low-friction floor disks: the plant lowers a wheel's mu to the patch's while the "
        "wheel's centre is over it (the floor's mu is kept at or below every patch's).")


@dataclass(frozen=True)
class MotorPerturbation:
    """Actuator limits (what the controller believes is unchanged)."""

    torque_limit_scale: float = described(
        1.0, "1", "(0, 1]", "the driver clamps |tau| <= scale x stall torque (a current "
        "limit below the torque-speed line).")
    stall_torque_scale: float = described(
        1.0, "1", "(0, 10]", "stall torque x scale (the driver's line and the actuator's "
        "ctrlrange).")
    no_load_speed_scale: float = described(1.0, "1", "(0, 10]",
                                           "no-load speed x scale (the driver's line).")
    wheel_speed_limit_scale: float = described(
        1.0, "1", "(0, 10]", "the driver's wheel-speed reference limit x scale; the "
        "controller's command limits keep the scenario's value.")
    robots: tuple[int, ...] = described(
        (), "–", "names or indices of robots of the team, each once",
        "the robots these apply to; [] = every robot.")


@dataclass(frozen=True)
class MismatchPerturbation:
    """Geometry mismatch: the plant is built with scale x the scenario's figure;
    the controller (command limits) and the driver (wheel mapping) keep the
    scenario's figure."""

    wheel_radius_scale: float = described(1.0, "1", "[0.5, 2]",
                                          "true wheel radius / believed.")
    track_scale: float = described(1.0, "1", "[0.5, 2]", "true track / believed.")
    robots: tuple[int, ...] = described(
        (), "–", "names or indices of robots of the team, each once",
        "the robots these apply to; [] = every robot.")


@dataclass(frozen=True)
class BodyPerturbation:
    """Mass and inertia of the plant's robots."""

    mass_scale: float = described(
        1.0, "1", "[0.2, 10]", "total mass x scale (the chassis inertia scales with its "
        "mass, as the builder does for any mass).")
    inertia_scale: float = described(1.0, "1", "(0, 10]",
                                     "chassis rotational inertia x scale, on top of that.")
    robots: tuple[int, ...] = described(
        (), "–", "names or indices of robots of the team, each once",
        "the robots these apply to; [] = every robot.")


@dataclass(frozen=True)
class StuckWheel:
    """One wheel jams: from ``time_s`` on its joint is braked to speed 0."""

    robot: int = described(-1, "–", "a robot's name or index; -1 = none",
                           "the robot whose wheel jams.")
    wheel: str = described("left", "–", "one of " + ", ".join(WHEEL_NAMES), "which wheel.")
    time_s: float = described(0.0, "s", "[0, inf)", "the simulated time the wheel jams.")

    @property
    def wheel_index(self) -> int:
        """0 = left, 1 = right (the column of every (..., 2) wheel array)."""
        return WHEEL_NAMES.index(self.wheel)


@dataclass(frozen=True)
class SensingPerturbation:
    """Measurement faults."""

    position_noise_m: float = described(
        0.0, "m", "[0, 10]", "standard deviation of zero-mean Gaussian noise added to each "
        "axis of each sensed relative position p_j - p_i, independently per ordered pair "
        "and control step; the sensed graph is decided on the noisy distance.")
    heading_noise_rad: float = described(
        0.0, "rad", "[0, pi]", "standard deviation of Gaussian noise on each robot's "
        "own heading measurement, per step.")
    dropout_probability: float = described(
        0.0, "1", "[0, 1)", "each measurement (ordered pair, step) is lost with this "
        "probability.")
    dropout_mode: str = described(
        "absent", "–", "one of " + ", ".join(DROPOUT_MODES), "absent: a lost neighbour is "
        "not in N_i for that step (its hysteresis memory is kept); hold: the follower uses "
        "the last value it received.")
    delay_steps: int = described(
        0, "control periods", f"[0, {MAX_DELAY_STEPS}], an integer", "the controller acts "
        "on measurements this many control periods old (positions, headings and who is "
        "sensed).")


@dataclass(frozen=True)
class ActuationPerturbation:
    """Actuation delay."""

    delay_steps: int = described(
        0, "control periods", f"[0, {MAX_DELAY_STEPS}], an integer", "the command computed "
        "at step k is applied during step k + d; the robots get (0, 0) for the first d "
        "steps.")


@dataclass(frozen=True)
class Perturbations:
    """Every perturbation of one scenario (all defaults: none)."""

    friction: FrictionPerturbation = FrictionPerturbation()
    motor: MotorPerturbation = MotorPerturbation()
    mismatch: MismatchPerturbation = MismatchPerturbation()
    body: BodyPerturbation = BodyPerturbation()
    stuck_wheel: StuckWheel = StuckWheel()
    sensing: SensingPerturbation = SensingPerturbation()
    actuation: ActuationPerturbation = ActuationPerturbation()

    def active(self) -> tuple[str, ...]:
        """Names of the tables that differ from their defaults."""
        return tuple(f.name for f in fields(self)
                     if getattr(self, f.name) != type(getattr(self, f.name))())

    def plant_only(self) -> tuple[str, ...]:
        """Active tables that only a physical plant can apply (friction, motor,
        mismatch, body, stuck_wheel)."""
        loop = {"sensing", "actuation"}
        return tuple(k for k in self.active() if k not in loop)


# ----------------------------------------------------------------------------- checks


def _check_number(field: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ScenarioError(field, f"must be a number, got {value!r}")
    value = finite_float(field, value)
    if not math.isfinite(value):
        raise ScenarioError(field, f"must be finite, got {value!r}")
    return value


def _check_int(field: str, value, *, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ScenarioError(field, f"must be an integer, got {value!r}")
    if not lo <= value <= hi:
        raise ScenarioError(field, f"must be in [{lo}, {hi}], got {value}")
    return value


def _check_range(field: str, value: float, *, lo: float, hi: float, lo_open: bool,
                 hi_open: bool) -> float:
    bad = (value <= lo if lo_open else value < lo) or (value >= hi if hi_open else value > hi)
    if bad:
        left, right = ("(" if lo_open else "["), (")" if hi_open else "]")
        raise ScenarioError(field, f"must be in {left}{number_text(lo)}, {number_text(hi)}"
                                   f"{right}, got {number_text(value)}")
    return value


def _check_choice(field: str, value, valid) -> str:
    if value not in valid:
        raise ScenarioError(field, f"must be one of {', '.join(valid)}; got {value!r}")
    return value


def _check_table(field: str, value) -> dict:
    if not isinstance(value, dict):
        raise ScenarioError(field, f"must be a table, got {type(value).__name__}")
    return value


def _check_keys(field: str, table: dict, valid) -> None:
    unknown = sorted(set(table) - set(valid))
    if unknown:
        raise ScenarioError(f"{field}.{unknown[0]}",
                            f"unknown field; valid fields: {', '.join(sorted(valid))}")


def _check_robot_ref(field: str, value, names: list[str], *, allow_none: bool) -> int:
    if allow_none and isinstance(value, int) and not isinstance(value, bool) and value == -1:
        return -1
    if isinstance(value, str):
        if value not in names:
            raise ScenarioError(field, f"unknown robot {value!r}; robots: {', '.join(names)}")
        return names.index(value)
    if isinstance(value, bool) or not isinstance(value, int):
        raise ScenarioError(field, f"must be a robot name or index, got {value!r}")
    lo = -1 if allow_none else 0
    if not lo <= value < len(names):
        raise ScenarioError(field, f"must be a robot index in [{lo}, {len(names) - 1}]"
                                   f"{' (-1 = none)' if allow_none else ''}, got {value}")
    return value


def _check_robots(field: str, value, names: list[str]) -> tuple[int, ...]:
    if not isinstance(value, list):
        raise ScenarioError(field, f"must be a list of robot names or indices, got {value!r}")
    out = []
    for v in value:
        k = _check_robot_ref(field, v, names, allow_none=False)
        if k in out:
            raise ScenarioError(field, f"robot {names[k]!r} listed twice")
        out.append(k)
    return tuple(sorted(out))


# (field -> (lo, hi, lo_open, hi_open)) of the scale fields
_SCALES = {
    "friction": {"wheel_mu_scale": (0.0, 10.0, True, False),
                 "wheel_mu_spread": (0.0, 1.0, False, True)},
    "motor": {"torque_limit_scale": (0.0, 1.0, True, False),
              "stall_torque_scale": (0.0, 10.0, True, False),
              "no_load_speed_scale": (0.0, 10.0, True, False),
              "wheel_speed_limit_scale": (0.0, 10.0, True, False)},
    "mismatch": {"wheel_radius_scale": (0.5, 2.0, False, False),
                 "track_scale": (0.5, 2.0, False, False)},
    "body": {"mass_scale": (0.2, 10.0, False, False),
             "inertia_scale": (0.0, 10.0, True, False)},
}
_CLASSES = {
    "friction": FrictionPerturbation,
    "motor": MotorPerturbation,
    "mismatch": MismatchPerturbation,
    "body": BodyPerturbation,
    "stuck_wheel": StuckWheel,
    "sensing": SensingPerturbation,
    "actuation": ActuationPerturbation,
}
_PATCH_FIELDS = ("x_m", "y_m", "radius_m", "mu")


def _parse_patches(field: str, value, workspace_radius_m: float) -> tuple[FloorPatch, ...]:
    if not isinstance(value, list):
        raise ScenarioError(field, "must be a list of {x_m, y_m, radius_m, mu} tables")
    out = []
    for k, item in enumerate(value):
        where = f"{field}[{k}]"
        _check_table(where, item)
        _check_keys(where, item, _PATCH_FIELDS)
        vals = {}
        for name in _PATCH_FIELDS:
            if name not in item:
                raise ScenarioError(f"{where}.{name}", "missing required field")
            vals[name] = _check_number(f"{where}.{name}", item[name])
        _check_range(f"{where}.radius_m", vals["radius_m"], lo=MIN_PATCH_RADIUS_M,
                     hi=workspace_radius_m, lo_open=False, hi_open=False)
        _check_range(f"{where}.mu", vals["mu"], lo=0.0, hi=10.0, lo_open=True, hi_open=False)
        if math.hypot(vals["x_m"], vals["y_m"]) >= workspace_radius_m:
            raise ScenarioError(where, f"centre ({vals['x_m']:g}, {vals['y_m']:g}) must lie "
                                       f"inside the workspace (radius {workspace_radius_m:g} m)")
        out.append(FloorPatch(**vals))
    return tuple(out)


def parse_perturbations(doc, *, names: list[str], workspace_radius_m: float,
                        where: str = "perturbations") -> tuple[Perturbations, dict]:
    """Validate a ``[perturbations]`` table.

    Args:
      doc: the table (dict of sub-tables), or None.
      names: (N,) robot names (robots may be given by name or index).
      workspace_radius_m: R_w, m (patches must lie inside).
      where: the field prefix of error messages.

    Returns:
      (Perturbations, resolved document with every default filled in; robots
      written by name).

    Raises:
      ScenarioError: naming the field and the valid range.
    """
    doc = {} if doc is None else _check_table(where, doc)
    _check_keys(where, doc, _CLASSES)
    parts: dict = {}
    raw: dict = {}
    for key, cls in _CLASSES.items():
        field = f"{where}.{key}"
        table = _check_table(field, doc.get(key, {}))
        valid = [f.name for f in fields(cls)]
        _check_keys(field, table, valid)
        vals: dict = {}
        for f in fields(cls):
            fname = f"{field}.{f.name}"
            if f.name not in table:
                vals[f.name] = f.default
                continue
            v = table[f.name]
            if f.name == "robots":
                vals[f.name] = _check_robots(fname, v, names)
            elif f.name == "patches":
                vals[f.name] = _parse_patches(fname, v, workspace_radius_m)
            elif key == "stuck_wheel" and f.name == "robot":
                vals[f.name] = _check_robot_ref(fname, v, names, allow_none=True)
            elif f.name == "wheel":
                vals[f.name] = _check_choice(fname, v, WHEEL_NAMES)
            elif f.name == "dropout_mode":
                vals[f.name] = _check_choice(fname, v, DROPOUT_MODES)
            elif f.name == "delay_steps":
                vals[f.name] = _check_int(fname, v, lo=0, hi=MAX_DELAY_STEPS)
            else:
                vals[f.name] = _check_number(fname, v)
        for name, (lo, hi, lo_open, hi_open) in _SCALES.get(key, {}).items():
            _check_range(f"{field}.{name}", vals[name], lo=lo, hi=hi, lo_open=lo_open,
                         hi_open=hi_open)
        if key == "stuck_wheel":
            _check_range(f"{field}.time_s", vals["time_s"], lo=0.0, hi=math.inf, lo_open=False,
                         hi_open=True)
        if key == "sensing":
            _check_range(f"{field}.position_noise_m", vals["position_noise_m"], lo=0.0, hi=10.0,
                         lo_open=False, hi_open=False)
            _check_range(f"{field}.heading_noise_rad", vals["heading_noise_rad"], lo=0.0,
                         hi=math.pi, lo_open=False, hi_open=False)
            _check_range(f"{field}.dropout_probability", vals["dropout_probability"], lo=0.0,
                         hi=1.0, lo_open=False, hi_open=True)
        parts[key] = cls(**vals)
        out = {}
        for name, v in vals.items():
            if name == "robots":
                v = [names[k] for k in v]
            elif name == "patches":
                v = [dataclasses.asdict(p) for p in v]
            elif key == "stuck_wheel" and name == "robot":
                v = names[v] if v >= 0 else -1
            out[name] = v
        raw[key] = out
    return Perturbations(**parts), raw


# ----------------------------------------------------------------------------- randomness

_STREAM_BASE = 0x5EED0000


def substream(rng: np.random.Generator, name: str) -> np.random.Generator:
    """A generator for one named consumer, derived deterministically from ``rng``.

    The child's seed sequence is ``rng``'s with the key ``crc32(name)`` appended
    to its spawn key, so the result depends on ``rng``'s seed and ``name`` only
    (not on the order of calls, and ``rng`` itself is not advanced). Falls back
    to ``rng.spawn(1)[0]`` for a generator without a seed sequence.
    """
    ss = getattr(rng.bit_generator, "seed_seq", None)
    if not isinstance(ss, np.random.SeedSequence):
        return rng.spawn(1)[0]
    key = _STREAM_BASE + (zlib.crc32(name.encode()) & 0xFFFF)
    child = np.random.SeedSequence(entropy=ss.entropy, spawn_key=tuple(ss.spawn_key) + (key,),
                                   pool_size=ss.pool_size)
    return np.random.Generator(type(rng.bit_generator)(child))


# ----------------------------------------------------------------------------- plant


@dataclass(frozen=True)
class PlantPerturbation:
    """What a physical plant is built and driven with under the perturbations.

    Attributes:
      model_robots: (N,) RobotPhysics written into the model (true wheel mu,
        radius, track, mass, stall torque) and given to the plant.
      driver_robots: (N,) the same with the driver-only figures changed
        (no-load speed, wheel-speed limit); pass as the plant's ``robots``.
      inertia_scale: (N,) chassis inertia factor for the model builder.
      patches: (P, 4) x_m, y_m, radius_m, mu of the floor patches.
      wheel_radius_scale: (N,) true / believed wheel radius (the driver maps
        (v, omega) with the measured rolling radius / this).
      driver_track_m: (N,) track the driver believes, m.
      torque_limit_nm: (N,) the driver's torque clamp, N m, or None.
      stuck_wheels: ((robot, wheel, time_s), ...).
    """

    model_robots: tuple
    driver_robots: tuple
    inertia_scale: np.ndarray
    patches: np.ndarray
    wheel_radius_scale: np.ndarray
    driver_track_m: np.ndarray
    torque_limit_nm: np.ndarray | None
    stuck_wheels: tuple[tuple[int, int, float], ...]


def _mask(n: int, robots: tuple[int, ...]) -> np.ndarray:
    if not robots:
        return np.ones(n, dtype=bool)
    m = np.zeros(n, dtype=bool)
    m[list(robots)] = True
    return m


def plant_perturbation(robots, pert: Perturbations, *, rng: np.random.Generator | None = None
                       ) -> PlantPerturbation:
    """Resolve the plant-side perturbations for robots of figures ``robots``.

    Args:
      robots: (N,) RobotPhysics of the scenario (what the controller believes).
      pert: the scenario's perturbations.
      rng: the run's generator (the friction spread draws from its sub-stream
        ``"friction"``); needed only when ``wheel_mu_spread > 0``.

    Returns:
      PlantPerturbation; with default perturbations its robots are ``robots``.
    """
    robots = tuple(robots)
    n = len(robots)
    fr, mo, mi, bo = pert.friction, pert.motor, pert.mismatch, pert.body
    mu = np.array([r.wheel_friction for r in robots])
    mu = np.where(_mask(n, fr.robots), mu * fr.wheel_mu_scale, mu)
    if fr.wheel_mu_spread > 0.0:
        if rng is None:
            raise ValueError("wheel_mu_spread > 0 needs the run's generator")
        mu = mu * substream(rng, "friction").uniform(1.0 - fr.wheel_mu_spread,
                                                      1.0 + fr.wheel_mu_spread, n)
    m_mo, m_mi, m_bo = _mask(n, mo.robots), _mask(n, mi.robots), _mask(n, bo.robots)
    model, driver = [], []
    for i, r in enumerate(robots):
        changes = {}
        if mu[i] != r.wheel_friction:
            changes["wheel_friction"] = float(mu[i])
        if m_mo[i] and mo.stall_torque_scale != 1.0:
            changes["stall_torque_nm"] = r.stall_torque_nm * mo.stall_torque_scale
        if m_mi[i] and mi.wheel_radius_scale != 1.0:
            changes["wheel_radius_m"] = r.wheel_radius_m * mi.wheel_radius_scale
        if m_mi[i] and mi.track_scale != 1.0:
            changes["track_m"] = r.track_m * mi.track_scale
        if m_bo[i] and bo.mass_scale != 1.0:
            changes["mass_kg"] = r.mass_kg * bo.mass_scale
        rm = r.with_overrides(**changes) if changes else r
        model.append(rm)
        dchanges = {}
        if m_mo[i] and mo.no_load_speed_scale != 1.0:
            dchanges["no_load_speed_radps"] = r.no_load_speed_radps * mo.no_load_speed_scale
        if m_mo[i] and mo.wheel_speed_limit_scale != 1.0:
            dchanges["wheel_speed_max_radps"] = (r.wheel_speed_max_radps
                                                 * mo.wheel_speed_limit_scale)
        driver.append(rm.with_overrides(**dchanges) if dchanges else rm)
    torque_limit = None
    if mo.torque_limit_scale != 1.0:
        scale = np.where(m_mo, mo.torque_limit_scale, 1.0)
        torque_limit = np.array([r.stall_torque_nm for r in model]) * scale
    patches = np.array([[p.x_m, p.y_m, p.radius_m, p.mu] for p in fr.patches],
                       dtype=float).reshape(-1, 4)
    sw = pert.stuck_wheel
    stuck = ((sw.robot, sw.wheel_index, sw.time_s),) if sw.robot >= 0 else ()
    return PlantPerturbation(
        model_robots=tuple(model),
        driver_robots=tuple(driver),
        inertia_scale=np.where(m_bo, bo.inertia_scale, 1.0),
        patches=patches,
        wheel_radius_scale=np.where(m_mi, mi.wheel_radius_scale, 1.0),
        driver_track_m=np.array([r.track_m for r in robots]),
        torque_limit_nm=torque_limit,
        stuck_wheels=stuck,
    )
