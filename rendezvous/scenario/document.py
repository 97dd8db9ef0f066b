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

__all__ = ["apply_overrides", "to_toml"]


_INDEX = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?$")


def apply_overrides(doc: dict, overrides: list[str]) -> dict:
    """Apply ``--set key=value`` overrides to a raw document (returns a copy).

    Keys are dotted paths: ``constants.sensing_radius_m``, ``robots[0].x_m`` (or
    ``robots.0.x_m``), ``robot.wheel_friction``. Values are TOML literals
    (``1.5``, ``true``, ``"tree"``, ``[0, 1]``); a bare word is taken as a string.
    Unknown keys are reported when the document is validated.
    """
    doc = copy.deepcopy(doc)
    for item in overrides:
        if "=" not in item:
            raise ScenarioError(item, "an override must look like key=value")
        key, text = item.split("=", 1)
        key = key.strip()
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        parts = []
        for part in key.split("."):
            m = _INDEX.match(part)
            if m:
                parts.append(m.group(1))
                if m.group(2) is not None:
                    parts.append(int(m.group(2)))
            elif part.isdigit():
                parts.append(int(part))
            else:
                raise ScenarioError(key, "not a valid key path")
        node = doc
        for j, part in enumerate(parts[:-1]):
            nxt = parts[j + 1]
            if isinstance(part, int):
                if not isinstance(node, list) or not 0 <= part < len(node):
                    raise ScenarioError(key, f"index {part} out of range")
                node = node[part]
            else:
                if part not in node:
                    node[part] = [] if isinstance(nxt, int) else {}
                node = node[part]
        last = parts[-1]
        if isinstance(last, int):
            if not isinstance(node, list) or not 0 <= last < len(node):
                raise ScenarioError(key, f"index {last} out of range")
            node[last] = value
        else:
            if not isinstance(node, dict):
                raise ScenarioError(key, "not a table")
            node[last] = value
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
