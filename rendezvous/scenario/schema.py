"""What each scenario field means: its unit, valid range and description.

The description is declared next to the declaration the validator reads: a dataclass
field (the tables ``[goal]``, ``[constants]``, ``[timing]``, ``[controller]``, the robot's
figures, every ``[perturbations.*]`` table) carries it in its metadata
(:func:`described`), a plain table of the parser (the top level, ``[gains]``,
``[[robots]]``, ``[swarm]``) as a :class:`Field`. :mod:`rendezvous.scenario.reference`
walks the whole schema; the docs' field reference is generated from it, and
``tests/test_field_reference.py`` fails on a field without a description.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, NamedTuple

__all__ = ["FieldDoc", "Field", "described", "doc_of"]


@dataclass(frozen=True)
class FieldDoc:
    """The documentation of one field.

    Attributes:
      unit: the field's unit (``m``, ``s``, ``rad``, ``m/s``; ``1`` for a pure number,
        ``–`` for a name, a choice, a flag or a list).
      range: the values the validator accepts, as it checks them: an interval
        (``(0, inf)``, ``[0, 1)``), a list of choices, or a rule in words.
      doc: what the field means.
    """

    unit: str
    range: str
    doc: str


class Field(NamedTuple):
    """One field of a plain (non-dataclass) table: what :func:`~.tables._table` checks
    (``kind``: its TOML type; ``default``) and its documentation."""

    kind: str
    default: Any
    unit: str = ""
    range: str = ""
    doc: str = ""


def described(default: Any, unit: str, range: str, doc: str) -> Any:
    """A dataclass field with ``default`` and its documentation in its metadata."""
    return dataclasses.field(default=default, metadata={"doc": FieldDoc(unit, range, doc)})


def doc_of(f: dataclasses.Field) -> FieldDoc | None:
    """The documentation a dataclass field was declared with (None: none)."""
    return f.metadata.get("doc")
