"""The typed-table helpers of the scenario parser and the schema of each table.

A schema maps a field to ``(kind, default)``; :func:`_table` checks one TOML
table against it (unknown fields, TOML types, required fields) and fills in the
defaults. The range and choice checks raise :class:`~rendezvous.errors.ScenarioError`
naming the field and the valid range.
"""

from __future__ import annotations

import math
from dataclasses import fields
from typing import Any

from ..errors import ScenarioError
from .robot import RobotPhysics
from .spec import Constants, Controller, Goal, Timing

_REQUIRED = object()


# ----------------------------------------------------------------------------
# schema

_FLOAT = "a number"
_INT = "an integer"
_BOOL = "true or false"
_STR = "a string"

_TOP = {
    "name": (_STR, _REQUIRED),
    "description": (_STR, ""),
    "seed": (_INT, 0),
    "duration_s": (_FLOAT, _REQUIRED),
    "topology": (_STR, "proximity"),
    "collision_scope": (_STR, "neighbours"),
    "rendezvous_tolerance_m": (_FLOAT, 0.05),
}
_TABLES = {
    "goal": Goal,
    "constants": Constants,
    "timing": Timing,
    "controller": Controller,
}
_GAINS = {"k_v": (_FLOAT, 1.0), "k_w": (_FLOAT, 1.0)}
_PHYS = {f.name: (_INT if f.type in ("int", int) else _FLOAT) for f in fields(RobotPhysics)}
_ROBOT = {
    "name": (_STR, None),
    "x_m": (_FLOAT, _REQUIRED),
    "y_m": (_FLOAT, _REQUIRED),
    "theta_rad": (_FLOAT, 0.0),
    "informed": (_BOOL, False),
    "parents": ("a list of robot names or indices", None),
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
        value = float(value)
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
    for name, (kind, default) in schema.items():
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
        lo_s = "-inf" if lo is None else f"{lo:g}"
        hi_s = "inf" if hi is None else f"{hi:g}"
        raise ScenarioError(field, f"must be in {left}{lo_s}, {hi_s}{right}, got {value:g}")


def _check_choice(field: str, value: str, valid):
    if value not in valid:
        raise ScenarioError(field, f"must be one of {', '.join(valid)}; got {value!r}")
