"""Raw scenario documents: ``--set key=value`` overrides and TOML writing.

These work on the dicts of TOML files, before or after validation, and know
nothing of :class:`~.spec.Scenario`.
"""

from __future__ import annotations

import copy
import math
import re
import tomllib

from ..errors import ScenarioError
from ..limits import MAX_DEPTH, check_depth

__all__ = ["apply_overrides", "to_toml"]


_INDEX = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?$")


def _what(value) -> str:
    """What a document node is, for a message ("an array of 6 items", "a string")."""
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return f"an array of {len(value)} item{'s' if len(value) != 1 else ''}"
    if isinstance(value, bool):
        return "true or false"
    if isinstance(value, str):
        shown = value if len(value) <= 20 else value[:17] + "..."
        return f"a string ({shown!r})"
    return "a number" if isinstance(value, int | float) else type(value).__name__


def _key_parts(key: str) -> list[str | int]:
    """The parts of a dotted key path (``robots[0].x_m`` and ``robots.0.x_m``: robots, 0, x_m)."""
    if key.count(".") >= MAX_DEPTH:
        raise ScenarioError(key[:80], f"a key path of {key.count('.') + 1:,} parts; at most "
                                      f"{MAX_DEPTH} (rendezvous.limits.MAX_DEPTH)")
    parts: list[str | int] = []
    for part in key.split("."):
        m = _INDEX.match(part)
        if m:
            parts.append(m.group(1))
            if m.group(2) is not None:
                parts.append(int(m.group(2)))
        elif part.isdigit():
            parts.append(int(part))
        else:
            raise ScenarioError(key, "not a valid key path (dotted names, e.g. gains.k_v or "
                                     "robots[0].x_m)")
    if isinstance(parts[0], int):
        raise ScenarioError(key, "not a valid key path (it starts with an index)")
    return parts


def _value(key: str, text: str):
    """The TOML literal ``text`` (a bare word: the string itself), checked for depth."""
    try:
        value = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        value = text
    except ValueError:  # an integer of more digits than Python converts (4,300)
        raise ScenarioError(key, "must be finite (at most about 1.8e308), got an integer "
                                 "of more than 4,300 digits") from None
    except RecursionError:  # tomllib recurses once per nested array or inline table
        raise ScenarioError(key, f"the value is nested more than {MAX_DEPTH} levels deep "
                                 "(rendezvous.limits.MAX_DEPTH)") from None
    check_depth(value, key)
    return value


def _label(parts) -> str:
    return "".join(f"[{p}]" if isinstance(p, int) else (f".{p}" if k else p)
                   for k, p in enumerate(parts))


def apply_overrides(doc: dict, overrides: list[str]) -> dict:
    """Apply ``--set key=value`` overrides to a raw document (returns a copy).

    Keys are dotted paths: ``constants.sensing_radius_m``, ``robots[0].x_m`` (or
    ``robots.0.x_m``), ``robot.wheel_friction``; a missing table on the way is made.
    Values are TOML literals (``1.5``, ``true``, ``"tree"``, ``[0, 1]``); a bare word
    is taken as a string. Unknown keys are reported when the document is validated.

    Raises:
      ScenarioError: naming the key: an override that is not ``key=value``, a key path
        that is not one, that goes through a value that is not a table (``name.x``)
        or an array (``robots.foo``), an index out of range, or more than
        :data:`~rendezvous.limits.MAX_DEPTH` parts or levels of nesting.
    """
    check_depth(doc, "")
    doc = copy.deepcopy(doc)
    for item in overrides:
        if not isinstance(item, str) or "=" not in item:
            raise ScenarioError(str(item)[:80], "an override must look like key=value")
        key, text = item.split("=", 1)
        key = key.strip()
        if not key:
            raise ScenarioError(repr(item[:80]), "an override must look like key=value "
                                                 "(the key is empty)")
        parts = _key_parts(key)
        value = _value(key, text.strip())
        node = doc
        for j, part in enumerate(parts):
            last = j == len(parts) - 1
            here = _label(parts[:j])
            if isinstance(part, int):
                if not isinstance(node, list):
                    raise ScenarioError(key, f"{here} is {_what(node)}, not an array (an "
                                             f"index [{part}] needs one)")
                if not 0 <= part < len(node):
                    raise ScenarioError(key, f"index {part} out of range: {here} has "
                                             f"{len(node)} item{'s' if len(node) != 1 else ''}")
                if last:
                    node[part] = value
                else:
                    node = node[part]
                continue
            if not isinstance(node, dict):
                hint = (f"; give an index: {here}[0].{'.'.join(map(str, parts[j:]))}"
                        if isinstance(node, list) else "")
                raise ScenarioError(key, f"{here} is {_what(node)}, not a table{hint}")
            if last:
                node[part] = value
            else:
                if part not in node:
                    node[part] = [] if isinstance(parts[j + 1], int) else {}
                node = node[part]
    return doc


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(v, dict):  # an inline table (e.g. perturbations.friction.patches)
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def to_toml(doc: dict) -> str:
    """Write a scenario document (scalars, tables, arrays of tables) as TOML."""
    lines = []
    for k, v in doc.items():
        if not isinstance(v, dict) and not (isinstance(v, list) and v and isinstance(v[0], dict)):
            lines.append(f"{k} = {_toml_value(v)}")
    def table(name, t):
        lines.append(f"\n[{name}]")
        lines.extend(f"{kk} = {_toml_value(vv)}" for kk, vv in t.items()
                     if vv is not None and not isinstance(vv, dict))
        for kk, vv in t.items():
            if isinstance(vv, dict):
                table(f"{name}.{kk}", vv)

    for k, v in doc.items():
        if isinstance(v, dict):
            table(k, v)
    for k, v in doc.items():
        if isinstance(v, list) and v and isinstance(v[0], dict):
            for item in v:
                lines.append(f"\n[[{k}]]")
                lines.extend(f"{kk} = {_toml_value(vv)}" for kk, vv in item.items())
    return "\n".join(lines) + "\n"
