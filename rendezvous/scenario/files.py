"""Scenario files: the shipped presets, reading a document, loading a scenario."""

from __future__ import annotations

import dataclasses
import tomllib
from importlib import resources
from pathlib import Path

from ..errors import ScenarioError, UnknownNameError
from .document import apply_overrides
from .parse import parse_scenario
from .spec import Scenario

__all__ = ["shipped_scenarios", "read_document", "load_scenario"]


# ----------------------------------------------------------------------------
# files, shipped scenarios, overrides


def shipped_scenarios() -> dict[str, Path]:
    """Names and paths of the scenarios that ship with the package."""
    root = resources.files("rendezvous.scenario") / "presets"
    return {Path(p.name).stem: Path(str(p)) for p in root.iterdir() if p.name.endswith(".toml")}


def read_document(name_or_path: str | Path) -> tuple[dict, str]:
    """The raw TOML document of a shipped scenario name or a file path."""
    shipped = shipped_scenarios()
    path = Path(name_or_path)
    if str(name_or_path) in shipped:
        path = shipped[str(name_or_path)]
    elif not path.exists():
        raise UnknownNameError("scenario (shipped name or existing .toml path)",
                               str(name_or_path), shipped)
    if path.is_dir():
        raise ScenarioError(str(path), "is a folder; give a scenario .toml file or a shipped "
                                       f"name ({', '.join(sorted(shipped))})")
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as e:
        raise ScenarioError(str(path), f"cannot be read ({e.strerror or e})") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ScenarioError(str(path), f"is not UTF-8 text (byte {e.start}: "
                                       f"{data[e.start:e.start + 1]!r}); a scenario is a TOML "
                                       "file") from None
    try:
        return tomllib.loads(text), str(path)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(str(path), f"not valid TOML: {e}") from None


def load_scenario(name_or_path: str | Path, *, overrides: list[str] | None = None,
                  seed: int | None = None) -> Scenario:
    """Load, override (``key=value`` strings) and validate a scenario."""
    doc, source = read_document(name_or_path)
    user = list(overrides or [])
    if seed is not None:
        user.append(f"seed={int(seed)}")
    sc = parse_scenario(apply_overrides(doc, user), source=source)
    return dataclasses.replace(sc, source=doc, overrides=tuple(user))

