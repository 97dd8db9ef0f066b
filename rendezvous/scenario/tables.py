"""The typed-table helpers of the scenario parser and the schema of each table.

A schema maps a field to ``(kind, default)`` (a :class:`~.schema.Field`, which also
documents it, or a plain pair); :func:`_table` checks one TOML
table against it (unknown fields, TOML types, required fields) and fills in the
defaults. The range and choice checks raise :class:`~rendezvous.errors.ScenarioError`
naming the field and the valid range.
"""

from __future__ import annotations

import math
from dataclasses import fields
from typing import Any

from ..core.sensing import COLLISION_SCOPES, TOPOLOGIES
from ..errors import ScenarioError, finite_float, number_text
from ..limits import MAX_NAME_CHARS
from .robot import RobotPhysics
from .schema import Field
from .spec import Constants, Controller, Goal, Timing

_REQUIRED = object()


# ----------------------------------------------------------------------------
# schema

_FLOAT = "a number"
_INT = "an integer"
_BOOL = "true or false"
_STR = "a string"

_TOP = {
    "name": Field(_STR, _REQUIRED, "–", f"at most {MAX_NAME_CHARS} characters",
                  "the scenario's name (it names the default output folders)."),
    "description": Field(_STR, "", "–", "any string", "one line on what the scenario is."),
    "seed": Field(_INT, 0, "–", "[0, inf), an integer",
                  "the run's seed: every random draw of a run (noise, dropout, a random "
                  "start, a swarm's layout) derives from it."),
    "duration_s": Field(_FLOAT, _REQUIRED, "s", "(0, inf)", "simulated time of a run."),
    "topology": Field(_STR, "proximity", "–", "one of " + ", ".join(TOPOLOGIES),
                      "proximity: N_i is every robot within R (the paper's definition); tree: "
                      "each follower senses the parents the scenario lists (the paper's "
                      "Fig. 1)."),
    "collision_scope": Field(_STR, "neighbours", "–", "one of " + ", ".join(COLLISION_SCOPES),
                             "neighbours: B_ij covers N_i only (as printed); sensed: every "
                             "robot within R (matters in tree topology)."),
    "rendezvous_tolerance_m": Field(_FLOAT, 0.05, "m", "(0, inf)",
                                    "the team has gathered when every robot is this close to "
                                    "p* (converged, time_to_rendezvous_s)."),
}
_TABLES = {
    "goal": Goal,
    "constants": Constants,
    "timing": Timing,
    "controller": Controller,
}
_GAINS = {
    "k_v": Field(_FLOAT, 1.0, "1", "(0, inf)",
                 "gain of the linear speed, v = k_v |grad phi| cos(theta_tilde), every "
                 "robot's default (a robot may set its own)."),
    "k_w": Field(_FLOAT, 1.0, "1/s", "(0, inf)",
                 "gain of the turn rate toward theta_d, every robot's default."),
}
_PHYS = {f.name: (_INT if f.type in ("int", int) else _FLOAT) for f in fields(RobotPhysics)}
_ROBOT = {
    "name": Field(_STR, None, "–", "an identifier, unique in the team; default robotI",
                  "the robot's name (agents, videos, perturbations name robots by it)."),
    "x_m": Field(_FLOAT, _REQUIRED, "m", "inside the arena: |p| + body radius < R_w; no "
                 "two bodies overlap", "the initial x position."),
    "y_m": Field(_FLOAT, _REQUIRED, "m", "as x_m", "the initial y position."),
    "theta_rad": Field(_FLOAT, 0.0, "rad", "any finite number", "the initial heading."),
    "informed": Field(_BOOL, False, "–", "true or false; at least one robot is informed",
                      "an informed robot knows p* and theta*; the followers sense only their "
                      "neighbours."),
    "parents": Field("a list of robot names or indices", None, "–",
                     "other robots of the team, each closer than R at t = 0; tree topology "
                     "only (every follower lists one at least, informed robots none)",
                     "the robots this follower senses in tree topology (its edges child -> "
                     "parent)."),
}


def _kind(default) -> str:
    if isinstance(default, bool):
        return _BOOL
    if isinstance(default, int):
        return _INT
    if isinstance(default, float):
        return _FLOAT
    return _STR


def _typed(field: str, value, kind: str):
    """Check the TOML type of ``value`` and return it converted."""
    if kind == _FLOAT:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ScenarioError(field, f"must be {kind}, got {value!r}")
        value = finite_float(field, value)
        if not math.isfinite(value) and not field.endswith("wheel_accel_max_radps2"):
            raise ScenarioError(field, f"must be finite, got {value!r}")
        if math.isnan(value):
            raise ScenarioError(field, f"must not be NaN, got {value!r}")
        return value
    if kind == _INT:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(field, f"must be {kind}, got {value!r}")
        return value
    if kind == _BOOL:
        if not isinstance(value, bool):
            raise ScenarioError(field, f"must be {kind}, got {value!r}")
        return value
    if kind == _STR:
        if not isinstance(value, str):
            raise ScenarioError(field, f"must be {kind}, got {value!r}")
        return value
    return value


def _table(doc: dict, key: str, schema: dict[str, tuple[str, Any]], where: str) -> dict:
    """Validate one table against ``schema`` (field -> (kind, default))."""
    src = doc.get(key, {}) if key else {k: v for k, v in doc.items() if k in schema}
    if not isinstance(src, dict):
        raise ScenarioError(where, f"must be a table, got {type(src).__name__}")
    unknown = sorted(set(src) - set(schema))
    if unknown:
        raise ScenarioError(
            f"{where}.{unknown[0]}" if where else unknown[0],
            f"unknown field; valid fields: {', '.join(sorted(schema))}",
        )
    out = {}
    for name, spec in schema.items():
        kind, default = spec[0], spec[1]
        field = f"{where}.{name}" if where else name
        if name in src:
            out[name] = _typed(field, src[name], kind)
        elif default is _REQUIRED:
            raise ScenarioError(field, "missing required field")
        else:
            out[name] = default
    return out


def _dataclass_schema(cls) -> dict:
    return {f.name: (_kind(f.default), f.default) for f in fields(cls)}


def _check_range(field: str, value: float, *, lo=None, hi=None, lo_open=True, hi_open=True):
    bad = (lo is not None and (value <= lo if lo_open else value < lo)) or (
        hi is not None and (value >= hi if hi_open else value > hi)
    )
    if bad:
        left = "(" if lo_open else "["
        right = ")" if hi_open else "]"
        lo_s = "-inf" if lo is None else number_text(lo)
        hi_s = "inf" if hi is None else number_text(hi)
        raise ScenarioError(field, f"must be in {left}{lo_s}, {hi_s}{right}, "
                                   f"got {number_text(value)}")


def _check_choice(field: str, value: str, valid):
    if value not in valid:
        raise ScenarioError(field, f"must be one of {', '.join(valid)}; got {value!r}")
