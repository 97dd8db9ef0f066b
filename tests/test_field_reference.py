"""The scenario field reference (docs/reference/fields.md) is generated from the schema the
validator reads, covers exactly the fields the validator accepts, and states the ranges
the validator enforces. A field added without a description fails here (and the docs
build: docs/_ext/fields.py renders rendezvous.scenario.reference.field_tables)."""

from __future__ import annotations

import copy
import math
import re
from dataclasses import dataclass, fields

import pytest

from rendezvous.errors import ScenarioError
from rendezvous.scenario import parse, perturb, read_document, tables
from rendezvous.scenario.parse import parse_scenario
from rendezvous.scenario.reference import MissingDescription, field_tables
from rendezvous.scenario.schema import Field, described

TABLES = {t.key: t for t in field_tables()}
PAPER, _ = read_document("paper")
SWARM, _ = read_document("swarm")


def _valid_fields(doc: dict) -> set[str]:
    """The validator's own list of valid fields, from its unknown-field message."""
    with pytest.raises(ScenarioError) as e:
        parse_scenario(doc)
    m = re.search(r"valid fields: (.*)$", e.value.message)
    assert m, e.value.message
    return set(m.group(1).split(", "))


def _names(key: str) -> set[str]:
    return {r.path.rpartition(".")[2] for r in TABLES[key].rows}


def test_every_field_has_a_unit_a_range_and_a_description():
    assert sum(len(t.rows) for t in TABLES.values()) >= 85
    for t in TABLES.values():
        assert t.intro.strip(), t.key
        for r in t.rows:
            assert r.unit and r.range and len(r.doc) >= 8 and r.default, r


def _with(table: str | None, extra: dict, base=PAPER) -> dict:
    doc = copy.deepcopy(base)
    if table is None:
        doc.update(extra)
    else:
        node = doc
        for part in table.split("."):
            node = node.setdefault(part, {})
        node.update(extra)
    return doc


@pytest.mark.parametrize("key", ["goal", "constants", "timing", "controller", "gains", "robot",
                                 "swarm", *(f"perturbations.{k}" for k in perturb._CLASSES)])
def test_the_reference_lists_every_field_the_validator_accepts(key):
    base = SWARM if key == "swarm" else PAPER
    assert _valid_fields(_with(key, {"zz_unknown": 1}, base)) == _names(key)


def test_top_level_robots_patches_and_backends_are_covered():
    top = _valid_fields(_with(None, {"zz_unknown": 1}))
    assert top - {"goal", "constants", "timing", "controller", "gains", "robot", "robots",
                  "backends", "perturbations"} == _names("top")
    doc = copy.deepcopy(PAPER)
    doc["robots"][0]["zz_unknown"] = 1
    robot_figures = _names("robot") - {"preset"}
    assert _valid_fields(doc) == _names("robots") | robot_figures
    doc = _with("perturbations.friction", {"patches": [
        {"x_m": 0.0, "y_m": 0.0, "radius_m": 1.0, "mu": 0.1, "zz_unknown": 1}]})
    assert _valid_fields(doc) == _names("perturbations.friction.patches")
    with pytest.raises(ScenarioError, match="one field, set"):
        parse_scenario(_with("backends.mujoco", {"zz_unknown": 1}))
    assert _names("backends") == {"set"}


NUMBER = r"(-?inf|pi|-?[0-9.]+(?:e-?[0-9]+)?)"
INTERVAL = re.compile(rf"^([\[(]){NUMBER}, {NUMBER}([\])])")


def _value(text: str) -> float:
    return {"inf": math.inf, "-inf": -math.inf, "pi": math.pi}.get(text) or float(text)


def _set(path: str, value) -> dict:
    base = SWARM if path.startswith("swarm.") else PAPER
    doc = copy.deepcopy(base)
    parts = path.replace("[]", "[0]").split(".")
    node = doc
    for part in parts[:-1]:
        if part.endswith("[0]"):
            node = node[part[:-3]][0]
        else:
            node = node.setdefault(part, {})
    node[parts[-1]] = value
    return doc


def _numeric_ranges():
    for t in TABLES.values():
        for r in t.rows:
            m = INTERVAL.match(r.range)
            if m and r.kind in (tables._FLOAT, tables._INT) and "[]" not in r.path.replace(
                    "robots[]", "robots"):
                yield r, m


def test_the_stated_ranges_are_the_ranges_the_validator_enforces():
    """Every field whose range is a plain interval: a value just outside each finite end
    (or on an open end) is refused naming the field, and the default lies inside."""
    checked = 0
    for r, m in _numeric_ranges():
        left, lo, hi, right = m.group(1), _value(m.group(2)), _value(m.group(3)), m.group(4)
        integer = r.kind == tables._INT
        if re.fullmatch(NUMBER, r.default):
            d = _value(r.default)
            assert (lo < d if left == "(" else lo <= d) and (d < hi if right == ")" else d <= hi), r
        probes = []
        step = 1 if integer else None
        if math.isfinite(lo):
            probes.append(lo if left == "(" else lo - (step or max(1e-9, abs(lo) * 1e-6)))
        if math.isfinite(hi):
            probes.append(hi if right == ")" else hi + (step or max(1e-9, abs(hi) * 1e-6)))
        for v in probes:
            field = r.path.replace("[]", "[0]")
            with pytest.raises(ScenarioError) as e:
                parse_scenario(_set(r.path, int(v) if integer else float(v)))
            assert e.value.field == field, (r.path, v, e.value)
            checked += 1
    assert checked >= 45


def test_a_field_declared_without_a_description_fails(monkeypatch):
    """What happens to the next field someone adds and forgets to describe."""
    monkeypatch.setitem(tables._TOP, "new_field_s", Field(tables._FLOAT, 1.0))
    with pytest.raises(MissingDescription, match="new_field_s"):
        field_tables()
    monkeypatch.setitem(tables._TOP, "new_field_s", (tables._FLOAT, 1.0))
    with pytest.raises(MissingDescription, match="new_field_s"):
        field_tables()
    monkeypatch.delitem(tables._TOP, "new_field_s")

    @dataclass(frozen=True)
    class Wind:
        speed_mps: float = described(0.0, "m/s", "[0, 10]", "the wind's speed, pushing robots.")
        gust_s: float = 0.0

    monkeypatch.setitem(perturb._CLASSES, "wind", Wind)
    monkeypatch.setitem(__import__("rendezvous.scenario.reference", fromlist=["_INTRO"])._INTRO,
                        "perturbations.wind", "Wind.")
    with pytest.raises(MissingDescription, match="perturbations.wind.gust_s"):
        field_tables()
    assert [f.name for f in fields(Wind)] == ["speed_mps", "gust_s"]
    assert parse._PRESET.doc and parse._SWARM["n"].doc
