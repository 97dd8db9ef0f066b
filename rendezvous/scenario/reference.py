"""The scenario field reference: every field the validator accepts, with its unit,
default, valid range and meaning, read from the schema the validator reads.

:func:`field_tables` walks the schema (the parser's plain tables, the dataclasses of
``[goal]``, ``[constants]``, ``[timing]``, ``[controller]``, the robot's figures and
every ``[perturbations.*]`` table) and returns one :class:`FieldTable` per TOML table.
The docs' field reference (``docs/_ext/fields.py``) renders them; a field declared
without a description raises :class:`MissingDescription` here, so the docs build and
``tests/test_field_reference.py`` fail.
"""

from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, fields

from . import parse, perturb, tables
from .robot import PRESETS
from .schema import Field, FieldDoc, doc_of

__all__ = ["FieldRow", "FieldTable", "MissingDescription", "field_tables", "format_default"]


class MissingDescription(LookupError):
    """A field of the schema was declared without a unit, a range or a description."""


@dataclass(frozen=True)
class FieldRow:
    """One field: ``path`` as a user writes it in ``--set`` (``robots[0].x_m`` is
    ``robots[].x_m`` here), its TOML type, default (as text) and documentation."""

    path: str
    kind: str
    default: str
    unit: str
    range: str
    doc: str


@dataclass(frozen=True)
class FieldTable:
    """The fields of one TOML table (``key`` as :func:`field_tables` names it)."""

    key: str
    title: str
    intro: str
    rows: tuple[FieldRow, ...]


def format_default(value) -> str:
    """A default as TOML-ish text (``required`` for a field without one)."""
    if value is tables._REQUIRED or value is MISSING:
        return "required"
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "inf" if math.isinf(value) else f"{value:.6g}"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, tuple | list):
        return "[]" if not value else repr(list(value))
    return str(value)


def _checked(path: str, doc: FieldDoc | None) -> FieldDoc:
    if doc is None or not (doc.unit.strip() and doc.range.strip() and doc.doc.strip()):
        raise MissingDescription(
            f"scenario field {path!r} has no unit, range or description: declare them where "
            "the validator reads the field (rendezvous.scenario.schema)")
    return doc


def _plain(prefix: str, schema: dict[str, Field], defaults: dict | None = None) -> list[FieldRow]:
    out = []
    for name, f in schema.items():
        path = f"{prefix}{name}"
        if not isinstance(f, Field):
            raise MissingDescription(f"scenario field {path!r} is declared without a Field "
                                     "(rendezvous.scenario.schema.Field)")
        d = _checked(path, FieldDoc(f.unit, f.range, f.doc))
        default = (defaults or {}).get(name, format_default(f.default))
        out.append(FieldRow(path, f.kind, default, d.unit, d.range, d.doc))
    return out


def _dataclass(prefix: str, cls, instance=None) -> list[FieldRow]:
    out = []
    for f in fields(cls):
        path = f"{prefix}{f.name}"
        d = _checked(path, doc_of(f))
        value = getattr(instance, f.name) if instance is not None else f.default
        kind = tables._kind(value) if value not in (MISSING, ()) else (
            tables._FLOAT if f.type in ("float", float) else "a list")
        if f.name in ("robots", "patches"):
            kind = "a list"
        elif f.name == "robot" and cls is perturb.StuckWheel:
            kind = "a name or an integer"
        out.append(FieldRow(path, kind, format_default(value), d.unit, d.range, d.doc))
    return out


_INTRO = {
    "goal": "The goal p* and heading theta* of the informed robots.",
    "constants": "The paper's constants (its symbols in the descriptions).",
    "timing": "The three rates: the control period is a whole multiple of the motor period, "
              "which is a whole multiple of the physics step.",
    "controller": "Options of the paper's controller (the nf policy).",
    "perturbations.friction": "Wheel-floor friction (MuJoCo backend).",
    "perturbations.motor": "Actuator limits; what the controller believes is unchanged "
                           "(MuJoCo backend).",
    "perturbations.mismatch": "Geometry mismatch: the plant is built with scale x the "
                              "scenario's figure, while the controller's limits and the "
                              "driver's wheel mapping keep the scenario's (MuJoCo backend).",
    "perturbations.body": "Mass and inertia of the plant's robots (MuJoCo backend).",
    "perturbations.stuck_wheel": "One wheel of one robot jams: from time_s on it is braked "
                                 "to speed 0 (MuJoCo backend).",
    "perturbations.sensing": "Measurement faults (both backends).",
    "perturbations.actuation": "Commands reach the robots late (both backends).",
}
"""The line under each table's title (a table of the schema without one: KeyError)."""


def field_tables() -> tuple[FieldTable, ...]:
    """Every table of a scenario file and its fields, in the order of a file.

    Raises:
      MissingDescription: a field declared without its documentation.
    """
    t = []
    t.append(FieldTable("top", "Top level", "The fields outside any table.",
                        tuple(_plain("", tables._TOP))))
    for key, cls in tables._TABLES.items():
        t.append(FieldTable(key, f"[{key}]", _INTRO[key], tuple(_dataclass(f"{key}.", cls))))
    t.append(FieldTable("gains", "[gains]", "Every robot's gains (a robot may set its own).",
                        tuple(_plain("gains.", tables._GAINS))))
    preset = PRESETS[parse._PRESET.default]
    t.append(FieldTable(
        "robot", "[robot]", "Every robot's physical figures: a preset, and any figure "
        "overridden (a robot may set its own in [[robots]]).",
        tuple(_plain("robot.", {"preset": parse._PRESET})
              + _dataclass("robot.", type(preset), preset))))
    gains = {k: f._replace(doc=f"this robot's {k}.") for k, f in tables._GAINS.items()}
    t.append(FieldTable(
        "robots", "[[robots]]", "One table per robot (the team's order is the robots' index); "
        "each may also set any figure of [robot] but preset, for itself.",
        tuple(_plain("robots[].", tables._ROBOT)
              + _plain("robots[].", gains, {k: f"gains.{k}" for k in gains}))))
    t.append(FieldTable(
        "swarm", "[swarm]", "Generate the team instead of listing [[robots]]: a random "
        "connected tree placed behind p* (rendezvous.scenario.swarm).",
        tuple(_plain("swarm.", parse._SWARM))))
    for key, cls in perturb._CLASSES.items():
        t.append(FieldTable(f"perturbations.{key}", f"[perturbations.{key}]",
                            _INTRO[f"perturbations.{key}"],
                            tuple(_dataclass(f"perturbations.{key}.", cls))))
        if key == "friction":
            t.append(FieldTable(
                "perturbations.friction.patches", "perturbations.friction.patches",
                "Each patch is a low-friction disk on the floor.",
                tuple(_dataclass("perturbations.friction.patches[].", perturb.FloorPatch))))
    t.append(FieldTable("backends", "[backends.NAME]", "Adaptations for one backend.",
                        tuple(_plain("backends.NAME.", {"set": parse._BACKEND_SET}))))
    return tuple(t)
