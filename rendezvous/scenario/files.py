"""Scenario files: the shipped presets, reading a document, loading a scenario."""

from __future__ import annotations

import dataclasses
import tomllib
from importlib import resources
from pathlib import Path

from ..errors import ScenarioError, UnknownNameError
from ..limits import MAX_DEPTH, MAX_DOCUMENT_BYTES, check_depth, read_at_most
from .document import apply_overrides
from .parse import parse_scenario
from .spec import Scenario

__all__ = ["shipped_scenarios", "read_document", "load_scenario", "parse_toml",
           "read_toml"]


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
    elif not _exists(path):
        raise UnknownNameError("scenario (shipped name or existing .toml path)",
                               _shown(name_or_path), shipped)
    if path.is_dir():
        raise ScenarioError(str(path), "is a folder; give a scenario .toml file or a shipped "
                                       f"name ({', '.join(sorted(shipped))})")
    return read_toml(path, what="a scenario"), str(path)


def _shown(name) -> str:
    text = str(name)
    return text if len(text) <= 80 else f"{text[:77]}... ({len(text):,} characters)"


def _exists(path: Path) -> bool:
    """Whether ``path`` exists (False for a name the file system cannot hold)."""
    try:
        return path.exists()
    except OSError:  # ENAMETOOLONG and the like: no such file can exist
        return False


def read_toml(path: Path, *, what: str) -> dict:
    """The TOML document in the file ``path`` (``what`` it should be, for messages): at
    most :data:`~rendezvous.limits.MAX_DOCUMENT_BYTES` of UTF-8 text, at most
    :data:`~rendezvous.limits.MAX_DEPTH` levels deep.

    Raises:
      ScenarioError: naming the file: unreadable, too large, not UTF-8, not valid TOML,
        nested too deep.
    """
    try:
        data = read_at_most(path, MAX_DOCUMENT_BYTES)
    except OSError as e:
        raise ScenarioError(_shown(path), f"cannot be read ({e.strerror or e})") from None
    if data is None:
        raise ScenarioError(str(path), f"is larger than {MAX_DOCUMENT_BYTES // 2**20} MiB "
                                       f"(rendezvous.limits.MAX_DOCUMENT_BYTES); {what} is a "
                                       "TOML file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ScenarioError(str(path), f"is not UTF-8 text (byte {e.start}: "
                                       f"{data[e.start:e.start + 1]!r}); {what} is a TOML "
                                       "file") from None
    return parse_toml(text, str(path))


def parse_toml(text: str, source: str) -> dict:
    """The TOML document ``text`` (from ``source``, named in errors), at most
    :data:`~rendezvous.limits.MAX_DEPTH` levels deep.

    Raises:
      ScenarioError: not valid TOML, or nested too deep (naming ``source``).
    """
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(source, f"not valid TOML: {e}") from None
    except RecursionError:  # tomllib recurses once per nested array or inline table
        raise ScenarioError(source, f"nested more than {MAX_DEPTH} levels deep (tables and "
                                    "arrays; rendezvous.limits.MAX_DEPTH)") from None
    check_depth(doc, "")
    return doc


def load_scenario(name_or_path: str | Path, *, overrides: list[str] | None = None,
                  seed: int | None = None) -> Scenario:
    """Load, override (``key=value`` strings) and validate a scenario."""
    doc, source = read_document(name_or_path)
    user = list(overrides or [])
    if seed is not None:
        user.append(f"seed={int(seed)}")
    sc = parse_scenario(apply_overrides(doc, user), source=source)
    return dataclasses.replace(sc, source=doc, overrides=tuple(user))

