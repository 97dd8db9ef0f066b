"""Scenario documents (dicts of TOML) validated into :class:`~.spec.Scenario`.

A scenario is refused before anything runs, with a message that names the
field and the valid range (:class:`~rendezvous.errors.ScenarioError`). Field
names carry their units (``_m``, ``_s``, ``_rad``, ``_mps``, ...).

Layout of a scenario file (every table but ``[[robots]]`` is optional; see
``rendezvous/scenario/presets/paper.toml`` for a commented example)::

    name, description, seed, duration_s, topology, collision_scope,
    rendezvous_tolerance_m
    [goal]        x_m, y_m, theta_rad
    [constants]   sensing_radius_m (R), delta1_m, delta2_m, alpha, epsilon,
                  epsilon_nh, workspace_radius_m (R_w), rendezvous_radius_m (R_r),
                  switch_radius_m, hysteresis_m
    [gains]       k_v, k_w                  (defaults of every robot)
    [controller]  heading_mode, limit_commands
    [timing]      control_dt_s, motor_dt_s, physics_dt_s
    [robot]       preset, and any RobotPhysics field (defaults of every robot)
    [[robots]]    name, x_m, y_m, theta_rad, informed, parents, k_v, k_w, and
                  any RobotPhysics field (per robot)
    [swarm]       n, seed, spacing_min_m, spacing_max_m, gap_m, informed_k_v:
                  generate the robots (instead of [[robots]]), see rendezvous.scenario.swarm
    [perturbations.*]  friction, motor, mismatch, body, stuck_wheel, sensing,
                  actuation: seeded transforms of the model, the plant and the
                  sensing (see rendezvous.scenario.perturb); none by default
    [backends.mujoco]  set = ["key=value", ...]: adaptations that only the
                  physical backend applies (documented in the file), applied
                  before the user's --set overrides
"""

from __future__ import annotations

import copy
import math
import re

import numpy as np

from ..core.control import HEADING_MODES
from ..core.graph import disk_pairs, find_cycle, unreachable_from
from ..core.rates import whole_multiple
from ..core.sensing import COLLISION_SCOPES, TOPOLOGIES
from ..errors import AssumptionError, ScenarioError, number_text
from ..limits import check_depth, check_name
from .perturb import parse_perturbations
from .robot import PRESETS, RobotPhysics
from .schema import Field
from .spec import BACKEND_NAMES, Constants, Controller, Goal, RobotConfig, Scenario, Timing
from .tables import (
    _FLOAT,
    _GAINS,
    _INT,
    _PHYS,
    _REQUIRED,
    _ROBOT,
    _STR,
    _TABLES,
    _TOP,
    _check_choice,
    _check_range,
    _dataclass_schema,
    _table,
    _typed,
)

__all__ = ["parse_scenario"]


# ----------------------------------------------------------------------------
# parsing


def parse_scenario(doc: dict, *, source: str = "<scenario>") -> Scenario:
    """Validate a scenario document (the dict of a TOML file).

    Raises:
      ScenarioError: naming the field and the valid range.
      AssumptionError: the initial graph violates Assumption 1.
    """
    if not isinstance(doc, dict):
        raise ScenarioError(source, "a scenario must be a TOML table")
    check_depth(doc, "")
    known = set(_TOP) | set(_TABLES) | {"gains", "robot", "robots", "backends", "perturbations"}
    unknown = sorted(set(doc) - known - ({"swarm"} if "swarm" in doc else set()))
    if unknown:
        raise ScenarioError(str(unknown[0])[:80],
                            f"unknown field; valid fields: {', '.join(sorted(known))}")
    if "swarm" in doc:
        doc = _expand_swarm(doc)

    top = _table(doc, "", _TOP, "")
    check_name(top["name"], "name")
    _check_choice("topology", top["topology"], TOPOLOGIES)
    _check_choice("collision_scope", top["collision_scope"], COLLISION_SCOPES)
    _check_range("duration_s", top["duration_s"], lo=0.0)
    _check_range("rendezvous_tolerance_m", top["rendezvous_tolerance_m"], lo=0.0)
    if top["seed"] < 0:
        raise ScenarioError("seed", f"must be >= 0, got {top['seed']}")

    tables = {}
    for key, cls in _TABLES.items():
        schema = _dataclass_schema(cls)
        if key == "constants":
            schema["switch_radius_m"] = (_FLOAT, None)
        tables[key] = _table(doc, key, schema, key)
    gains = _table(doc, "gains", _GAINS, "gains")

    base_phys = _robot_defaults(doc)
    preset_name = doc.get("robot", {}).get("preset", _PRESET.default)

    # -- robots --
    robots_doc = doc.get("robots")
    if robots_doc is None:
        raise ScenarioError("robots", "missing required field (an array of [[robots]] tables)")
    if not isinstance(robots_doc, list) or not robots_doc:
        raise ScenarioError("robots", "must be a non-empty array of [[robots]] tables")
    n = len(robots_doc)
    schema = (dict(_ROBOT) | {k: (_FLOAT, None) for k in _GAINS}
              | {k: (v, None) for k, v in _PHYS.items()})
    rows = []
    for i, rd in enumerate(robots_doc):
        where = f"robots[{i}]"
        if not isinstance(rd, dict):
            raise ScenarioError(where, "must be a table")
        row = _table({"r": rd}, "r", schema, where)
        row["name"] = row["name"] if row["name"] is not None else f"robot{i}"
        rows.append(row)
    names = [r["name"] for r in rows]
    index: dict[str, int] = {}  # name -> robot (a dict: large teams)
    for i, nm in enumerate(names):
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", nm):
            raise ScenarioError(f"robots[{i}].name", f"must be an identifier, got {nm!r}")
        if nm in index:
            raise ScenarioError(f"robots[{i}].name", f"duplicate robot name {nm!r}")
        index[nm] = i

    c = tables["constants"]
    for k in ("sensing_radius_m", "delta1_m", "delta2_m", "workspace_radius_m",
              "rendezvous_radius_m"):
        _check_range(f"constants.{k}", c[k], lo=0.0)
    R = c["sensing_radius_m"]
    _check_range("constants.delta1_m", c["delta1_m"], lo=0.0, hi=R)
    _check_range("constants.delta2_m", c["delta2_m"], lo=0.0, hi=R)
    _check_range("constants.alpha", c["alpha"], lo=1.0, lo_open=False)
    _check_range("constants.epsilon", c["epsilon"], lo=0.0, hi=0.5)
    _check_range("constants.epsilon_nh", c["epsilon_nh"], lo=0.0)
    _check_range("constants.hysteresis_m", c["hysteresis_m"], lo=0.0, lo_open=False, hi=R)
    spread = R * (n - 1)
    if c["rendezvous_radius_m"] <= spread:
        raise ScenarioError(
            "constants.rendezvous_radius_m",
            f"must be > R (N - 1) = {number_text(R)} x {n - 1} = {number_text(spread)} "
            f"(paper: R_r > R(N-1)), got {number_text(c['rendezvous_radius_m'])}",
        )
    _check_range(
        "constants.rendezvous_radius_m", c["rendezvous_radius_m"], lo=0.0,
        hi=c["workspace_radius_m"],
    )
    max_switch = c["rendezvous_radius_m"] - spread
    if c["switch_radius_m"] is None:
        c["switch_radius_m"] = max_switch
    _check_range("constants.switch_radius_m", c["switch_radius_m"], lo=0.0, hi=max_switch,
                 lo_open=False, hi_open=False)

    t = tables["timing"]
    for k in ("control_dt_s", "motor_dt_s", "physics_dt_s"):
        _check_range(f"timing.{k}", t[k], lo=0.0)
    _check_multiple("timing.control_dt_s", t["control_dt_s"], "timing.motor_dt_s", t["motor_dt_s"])
    _check_multiple("timing.motor_dt_s", t["motor_dt_s"], "timing.physics_dt_s", t["physics_dt_s"])
    if t["control_dt_s"] > top["duration_s"]:
        raise ScenarioError("timing.control_dt_s", "must not exceed duration_s")

    _check_choice("controller.heading_mode", tables["controller"]["heading_mode"], HEADING_MODES)
    _check_range("controller.goal_deadband_m", tables["controller"]["goal_deadband_m"], lo=0.0,
                 lo_open=False, hi=c["sensing_radius_m"])

    g = tables["goal"]
    if math.hypot(g["x_m"], g["y_m"]) >= c["workspace_radius_m"]:
        raise ScenarioError("goal", f"p* must lie inside the workspace of radius "
                                    f"{c['workspace_radius_m']:g} m")
    for k in ("k_v", "k_w"):
        _check_range(f"gains.{k}", gains[k], lo=0.0)

    robots = []
    for i, row in enumerate(rows):
        where = f"robots[{i}]"
        phys_over = {k: row[k] for k in _PHYS if row[k] is not None}
        phys = _physics(phys_over, base_phys, where)
        for k in ("k_v", "k_w"):
            if row[k] is None:
                row[k] = gains[k]
            _check_range(f"{where}.{k}", row[k], lo=0.0)
        parents = _parents(row["parents"], names, i, where, index)
        robots.append(
            RobotConfig(
                name=row["name"],
                x_m=row["x_m"],
                y_m=row["y_m"],
                theta_rad=row["theta_rad"],
                informed=row["informed"],
                parents=parents,
                k_v=row["k_v"],
                k_w=row["k_w"],
                physics=phys,
            )
        )

    _check_robots(robots, top["topology"], c)

    backends = _backends(doc.get("backends", {}))
    raw = {**top}
    raw.update({k: v for k, v in tables.items()})
    raw["gains"] = gains
    raw["robot"] = {"preset": preset_name} | {
        k: getattr(base_phys, k)
        for k in _PHYS
        if getattr(base_phys, k) != getattr(PRESETS[preset_name], k)
    }
    raw["robots"] = []
    for r in robots:
        entry = {
            "name": r.name,
            "x_m": r.x_m,
            "y_m": r.y_m,
            "theta_rad": r.theta_rad,
            "informed": r.informed,
        }
        if r.parents:
            entry["parents"] = [robots[p].name for p in r.parents]
        entry["k_v"] = r.k_v
        entry["k_w"] = r.k_w
        for k in _PHYS:
            if getattr(r.physics, k) != getattr(base_phys, k):
                entry[k] = getattr(r.physics, k)
        raw["robots"].append(entry)
    perturbations, pert_raw = parse_perturbations(
        doc.get("perturbations"), names=names, workspace_radius_m=c["workspace_radius_m"])
    if "perturbations" in doc:
        raw["perturbations"] = pert_raw
    if backends:
        raw["backends"] = backends

    return Scenario(
        name=top["name"],
        description=top["description"],
        seed=top["seed"],
        duration_s=top["duration_s"],
        topology=top["topology"],
        collision_scope=top["collision_scope"],
        rendezvous_tolerance_m=top["rendezvous_tolerance_m"],
        goal=Goal(**g),
        constants=Constants(**c),
        controller=Controller(**tables["controller"]),
        timing=Timing(**t),
        robots=tuple(robots),
        raw=raw,
        perturbations=perturbations,
        parser=parse_scenario,
    )


MAX_SWARM_N = 100_000
"""The largest generated team (rendezvous.run.backends.RUN_LIMITS caps each backend)."""
MAX_SWARM_GAP_M = 10_000.0
"""The largest ``swarm.gap_m`` between the team and p*, m."""
MAX_SWARM_SPACING_M = 1_000.0
"""The largest ``swarm.spacing_max_m``, m (the generated team spans about N times it)."""

_SWARM = {
    "n": Field(_INT, _REQUIRED, "–", f"[1, {MAX_SWARM_N}], an integer",
               "the number of robots to generate (robot r0 is informed)."),
    "seed": Field(_INT, None, "–", "[0, inf), an integer; default the scenario's seed",
                  "the seed of the layout."),
    "spacing_min_m": Field(_FLOAT, 0.6, "m", "[2 x body radius, spacing_max_m]",
                           "the shortest distance of a robot to its parent in the generated "
                           "tree."),
    "spacing_max_m": Field(_FLOAT, 1.6, "m", f"(0, {MAX_SWARM_SPACING_M:g}], below R",
                           "the longest distance of a robot to its parent."),
    "gap_m": Field(_FLOAT, 5.0, "m", f"[0, {MAX_SWARM_GAP_M:g}]",
                   "the distance from the team's rim to p*; the team is placed behind p* "
                   "(seen along theta*)."),
    "informed_k_v": Field(_FLOAT, None, "1", "(0, inf); default gains.k_v",
                          "k_v of the informed robot r0."),
}


MAX_ENCODER_WINDOW_S = 1.0
"""The longest ``encoder_window_s``, s."""


def _expand_swarm(doc: dict) -> dict:
    """Replace a ``[swarm]`` table by generated ``[[robots]]`` (see rendezvous.scenario.swarm).

    The team is placed behind p* (x < 0 for theta* = 0) with ``gap_m`` between its
    rim and p*. Missing constants are derived from N: R_r = R (N - 1) + 1.5 m
    (switch radius 1.5 m, as in the paper) and R_w large enough for the team.
    Everything the generator reads (``[swarm]``, ``seed``, ``[goal]``, ``[constants]``,
    ``[robot]``) is validated before anything is generated.
    """
    from .swarm import generate_swarm

    if "robots" in doc:
        raise ScenarioError("swarm", "give either [swarm] or [[robots]], not both")
    sw = _table(doc, "swarm", _SWARM, "swarm")
    if not 1 <= sw["n"] <= MAX_SWARM_N:
        raise ScenarioError("swarm.n", f"must be >= 1 and at most {MAX_SWARM_N:,} robots, "
                                       f"got {sw['n']}")
    _check_range("swarm.gap_m", sw["gap_m"], lo=0.0, lo_open=False, hi=MAX_SWARM_GAP_M,
                 hi_open=False)
    _check_range("swarm.spacing_max_m", sw["spacing_max_m"], lo=0.0, hi=MAX_SWARM_SPACING_M,
                 hi_open=False)
    if sw["informed_k_v"] is not None:
        _check_range("swarm.informed_k_v", sw["informed_k_v"], lo=0.0)
    top = _table(doc, "", _TOP, "")
    seed = sw["seed"] if sw["seed"] is not None else top["seed"]
    if seed < 0:
        raise ScenarioError("swarm.seed" if sw["seed"] is not None else "seed",
                            f"must be >= 0, got {seed}")
    c = _table(doc, "constants", _dataclass_schema(Constants) | {"switch_radius_m": (_FLOAT, None)},
               "constants")
    R = c["sensing_radius_m"]
    _check_range("constants.sensing_radius_m", R, lo=0.0)
    goal = _table(doc, "goal", _dataclass_schema(Goal), "goal")
    body = _robot_defaults(doc).body_radius_m
    _check_range("robot.body_radius_m", body, lo=0.0)
    doc = copy.deepcopy(doc)
    del doc["swarm"]
    consts = doc.setdefault("constants", {})
    gx, gy, th = goal["x_m"], goal["y_m"], goal["theta_rad"]
    poses, parents = generate_swarm(
        n=sw["n"], rng=np.random.default_rng(seed), sensing_radius_m=R, body_radius_m=body,
        spacing_min_m=sw["spacing_min_m"], spacing_max_m=sw["spacing_max_m"])
    extent = float(np.max(np.linalg.norm(poses[:, :2], axis=1)))
    back = -(extent + sw["gap_m"]) * np.array([math.cos(th), math.sin(th)])
    poses[:, :2] += np.array([gx, gy]) + back
    spread = R * (sw["n"] - 1)
    consts.setdefault("rendezvous_radius_m", spread + 1.5)
    rr = float(consts["rendezvous_radius_m"])
    far = float(np.max(np.linalg.norm(poses[:, :2], axis=1))) + body
    consts.setdefault("workspace_radius_m", float(np.ceil(max(50.0, 1.5 * rr, far + 5.0))))
    tree = top["topology"] == "tree"
    robots = []
    for i in range(sw["n"]):
        r = {"name": f"r{i}", "x_m": float(poses[i, 0]), "y_m": float(poses[i, 1]),
             "theta_rad": float(poses[i, 2]), "informed": i == 0}
        if tree and parents[i] >= 0:
            r["parents"] = [f"r{parents[i]}"]
        if i == 0 and sw["informed_k_v"] is not None:
            r["k_v"] = sw["informed_k_v"]
        robots.append(r)
    doc["robots"] = robots
    return doc


_PRESET = Field(_STR, "turtlebot3_burger", "–", "one of " + ", ".join(PRESETS),
                "the robot every figure below defaults to (sources in models/README.md).")
_BACKEND_SET = Field("a list of strings", [], "–",
                     "\"key=value\" strings, as --set takes them; NAME one of "
                     + ", ".join(BACKEND_NAMES),
                     "adaptations of the scenario that only the backend NAME applies, before "
                     "the user's --set overrides (the shipped scenarios adapt the MuJoCo "
                     "backend: a run directory holds the scenario with them applied).")


def _robot_defaults(doc: dict) -> RobotPhysics:
    """The ``[robot]`` table of ``doc`` validated: every robot's figures (preset, overrides)."""
    robot_doc = doc.get("robot", {})
    if not isinstance(robot_doc, dict):
        raise ScenarioError("robot", f"must be a table, got {type(robot_doc).__name__}")
    preset_name = robot_doc.get("preset", _PRESET.default)
    if not isinstance(preset_name, str) or preset_name not in PRESETS:
        raise ScenarioError(
            "robot.preset", f"unknown preset {preset_name!r}; valid: {', '.join(PRESETS)}"
        )
    return _physics({k: v for k, v in robot_doc.items() if k != "preset"},
                    PRESETS[preset_name], "robot")


def _backends(value) -> dict:
    if not isinstance(value, dict):
        raise ScenarioError("backends", "must be a table of [backends.NAME] tables")
    out = {}
    for name, table in value.items():
        where = f"backends.{name}"
        if name not in BACKEND_NAMES:
            raise ScenarioError(where,
                                f"unknown backend; valid: {', '.join(sorted(BACKEND_NAMES))}")
        if not isinstance(table, dict) or set(table) - {"set"}:
            raise ScenarioError(where, "must be a table with one field, set = [\"key=value\", ...]")
        items = table.get("set", [])
        if not isinstance(items, list) or not all(isinstance(x, str) and "=" in x for x in items):
            raise ScenarioError(f"{where}.set", "must be a list of \"key=value\" strings")
        out[name] = {"set": list(items)}
    return out


def _check_multiple(field: str, big: float, small_field: str, small: float):
    if whole_multiple(big, small) is None:
        raise ScenarioError(
            field, f"must be a whole multiple (>= 1) of {small_field} = {number_text(small)}, "
                   f"got {number_text(big)}"
        )


def _physics(values: dict, base: RobotPhysics, where: str) -> RobotPhysics:
    out = {}
    for k, v in values.items():
        if k not in _PHYS:
            raise ScenarioError(
                f"{where}.{k}",
                f"unknown field; valid fields: preset, {', '.join(sorted(_PHYS))}",
            )
        out[k] = _typed(f"{where}.{k}", v, _PHYS[k])
    phys = base.with_overrides(**out)
    for k in _PHYS:
        val = getattr(phys, k)
        if k == "encoder_counts":
            if val < 0:
                raise ScenarioError(f"{where}.{k}", f"must be >= 0, got {val}")
        elif k in ("wheel_damping_nms", "armature_kgm2"):
            _check_range(f"{where}.{k}", val, lo=0.0, lo_open=False)
        elif k == "wheel_accel_max_radps2":
            _check_range(f"{where}.{k}", val, lo=0.0)
        elif k == "encoder_window_s":
            _check_range(f"{where}.{k}", val, lo=0.0, hi=MAX_ENCODER_WINDOW_S, hi_open=False)
        else:
            _check_range(f"{where}.{k}", val, lo=0.0)
    return phys


def _parents(value, names: list[str], i: int, where: str, index: dict[str, int]
             ) -> tuple[int, ...]:
    if value is None:
        return ()
    field = f"{where}.parents"
    if not isinstance(value, list):
        raise ScenarioError(field, f"must be a list of robot names or indices, got {value!r}")
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, int | str):
            raise ScenarioError(field, f"must list robot names or indices, got {v!r}")
        if isinstance(v, str):
            if v not in index:
                shown = ", ".join(names[:20]) + (", ..." if len(names) > 20 else "")
                raise ScenarioError(field, f"unknown parent {v!r}; robots: {shown}")
            k = index[v]
        else:
            if not 0 <= v < len(names):
                raise ScenarioError(
                    field, f"unknown parent index {v}; valid: 0 .. {len(names) - 1}"
                )
            k = v
        if k == i:
            raise ScenarioError(field, f"robot {names[i]!r} cannot be its own parent")
        if k in out:
            raise ScenarioError(field, f"parent {names[k]!r} listed twice")
        out.append(k)
    return tuple(out)


def _check_robots(robots: list[RobotConfig], topology: str, c: dict) -> None:
    n = len(robots)
    names = [r.name for r in robots]
    informed = [i for i, r in enumerate(robots) if r.informed]
    if not informed:
        raise ScenarioError("robots", "no informed robot: set informed = true on at least one")
    rw = c["workspace_radius_m"]
    for i, r in enumerate(robots):
        reach = math.hypot(r.x_m, r.y_m) + r.physics.body_radius_m
        if reach >= rw:
            raise ScenarioError(
                f"robots[{i}]",
                f"robot {r.name!r} at ({r.x_m:g}, {r.y_m:g}) lies outside the arena: "
                f"|p| + body radius = {reach:g} m must be < R_w = {rw:g} m",
            )
        if topology == "tree":
            if r.informed and r.parents:
                raise ScenarioError(f"robots[{i}].parents",
                                    "an informed robot has no parents (its function has no "
                                    "robot terms)")
            if not r.informed and not r.parents:
                raise ScenarioError(f"robots[{i}].parents",
                                    "a follower needs at least one parent with topology = 'tree'")
        elif r.parents:
            raise ScenarioError(f"robots[{i}].parents",
                                "parents are used only with topology = 'tree' (proximity "
                                "topology senses everyone within R)")
    pos = np.array([[r.x_m, r.y_m] for r in robots])
    rad = np.array([r.physics.body_radius_m for r in robots])
    if n > 1:
        close = disk_pairs(pos, 2.0 * rad.max())
        for a, b in close:
            if a < b and np.linalg.norm(pos[a] - pos[b]) < rad[a] + rad[b]:
                raise ScenarioError(
                    f"robots[{b}]",
                    f"robot {names[b]!r} overlaps robot {names[a]!r}: distance "
                    f"{np.linalg.norm(pos[a] - pos[b]):.4g} m < sum of body radii "
                    f"{rad[a] + rad[b]:g} m",
                )
    R = c["sensing_radius_m"]
    if topology == "tree":
        cyc = find_cycle([list(r.parents) for r in robots])
        if cyc is not None:
            raise ScenarioError("robots.parents",
                                "the tree has a cycle: " + " -> ".join(names[k] for k in cyc))
        for i, r in enumerate(robots):
            for p in r.parents:
                d = float(np.linalg.norm(pos[i] - pos[p]))
                if d >= R:
                    raise AssumptionError(
                        f"robots[{i}].parents",
                        f"edge {r.name} -> {names[p]} has length {d:.4g} m >= R = {R:g} m at "
                        "t = 0: the parent cannot be sensed",
                    )
        edges = [(i, p) for i, r in enumerate(robots) for p in r.parents]
    else:
        edges = disk_pairs(pos, R)
    lost = unreachable_from(n, edges, informed)
    if lost:
        raise AssumptionError(
            "robots",
            "Assumption 1 fails: the initial graph has no directed spanning tree rooted at an "
            "informed robot; not reachable: " + ", ".join(names[k] for k in lost),
        )
