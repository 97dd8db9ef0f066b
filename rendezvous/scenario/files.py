"""Scenario files: the shipped presets, reading a document (and the files it includes),
loading a scenario."""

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

__all__ = ["shipped_scenarios", "read_document", "read_sources", "load_scenario",
           "scenario_from_document", "INCLUDE_KEY", "parse_toml", "read_toml"]


# ----------------------------------------------------------------------------
# files, shipped scenarios, overrides


def shipped_scenarios() -> dict[str, Path]:
    """Names and paths of the scenarios that ship with the package."""
    root = resources.files("rendezvous.scenario") / "presets"
    return {Path(p.name).stem: Path(str(p)) for p in root.iterdir() if p.name.endswith(".toml")}


INCLUDE_KEY = "include"
"""A scenario's top-level key naming the files it builds on (module :func:`read_sources`)."""


def _locate(name_or_path: str | Path, *, base: Path | None = None,
            field: str | None = None) -> Path:
    """The file of a shipped scenario name or a path (relative to ``base``, an including
    file's folder)."""
    shipped = shipped_scenarios()
    text = str(name_or_path)
    path = Path(name_or_path)
    if base is not None and not path.is_absolute():
        path = base / path
    if text in shipped:
        return shipped[text]
    if not _exists(path):
        if field is not None:
            raise ScenarioError(field, f"{_shown(text)!r} is neither a file (relative to {base}) "
                                       f"nor a shipped scenario ({', '.join(sorted(shipped))})")
        raise UnknownNameError("scenario (shipped name or existing .toml path)", _shown(text),
                               shipped)
    if path.is_dir():
        raise ScenarioError(field or str(path), f"{path} is a folder; give a scenario .toml file "
                                                f"or a shipped name ({', '.join(sorted(shipped))})")
    return path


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
    return _read_toml(path, what=what)[0]


def _read_toml(path: Path, *, what: str = "a scenario") -> tuple[dict, bytes]:
    """:func:`read_toml`, and the file's bytes (what a sweep's inputs hash)."""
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
    return parse_toml(text, str(path)), data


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
    except ValueError:  # an integer of more digits than Python converts (4,300)
        raise ScenarioError(source, "holds an integer of more than 4,300 digits (no field "
                                    "takes one: a float holds at most about 1.8e308)") from None
    except RecursionError:  # tomllib recurses once per nested array or inline table
        raise ScenarioError(source, f"nested more than {MAX_DEPTH} levels deep (tables and "
                                    "arrays; rendezvous.limits.MAX_DEPTH)") from None
    check_depth(doc, "")
    return doc


def _merge(base: dict, over: dict) -> dict:
    """``over`` on top of ``base``: tables merged key by key, anything else replaced."""
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def read_sources(name_or_path: str | Path, *, _chain: tuple[Path, ...] = (),
                 _field: str | None = None) -> tuple[dict, str, tuple[tuple[Path, bytes], ...]]:
    """The TOML document of a shipped scenario name or a file path, its includes merged,
    where it came from, and every file read: ``(doc, source, ((path, bytes), ...))``.

    ``include = "base.toml"`` (or a list of them; paths relative to the including file,
    or shipped scenario names) at the top of a scenario: the included documents, in
    order, then this one on top (tables merged key by key, other values replaced).
    Includes may include; a file that includes itself is refused.

    Raises:
      ScenarioError: an unreadable file, bad TOML, a bad or circular include.
      UnknownNameError: neither a shipped scenario nor an existing file.
    """
    base = _chain[-1].parent if _chain else None
    path = _locate(name_or_path, base=base, field=_field)
    real = path.resolve()
    if real in _chain:
        raise ScenarioError(_field or INCLUDE_KEY, "includes itself: " + " -> ".join(
            str(p) for p in (*_chain, real)))
    doc, data = _read_toml(path)
    files: list[tuple[Path, bytes]] = [(path, data)]
    names = doc.pop(INCLUDE_KEY, None)
    if names is None:
        return doc, str(path), tuple(files)
    field = f"{path}: {INCLUDE_KEY}"
    if isinstance(names, str):
        names = [names]
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise ScenarioError(field, f"must be a file name or a list of file names, got {names!r}")
    merged: dict = {}
    for name in names:
        sub, _, more = read_sources(name, _chain=(*_chain, real), _field=field)
        merged = _merge(merged, sub)
        files.extend(more)
    return _merge(merged, doc), str(path), tuple(files)


def read_document(name_or_path: str | Path) -> tuple[dict, str]:
    """The raw TOML document of a shipped scenario name or a file path (its includes
    merged: :func:`read_sources`)."""
    doc, source, _ = read_sources(name_or_path)
    return doc, source


def scenario_from_document(doc: dict, *, source: str, overrides: list[str] | None = None,
                           seed: int | None = None) -> Scenario:
    """Override (``key=value`` strings) and validate a scenario document."""
    user = list(overrides or [])
    if seed is not None:
        user.append(f"seed={int(seed)}")
    sc = parse_scenario(apply_overrides(doc, user), source=source)
    return dataclasses.replace(sc, source=doc, overrides=tuple(user))


def load_scenario(name_or_path: str | Path, *, overrides: list[str] | None = None,
                  seed: int | None = None) -> Scenario:
    """Load, override (``key=value`` strings) and validate a scenario."""
    doc, source = read_document(name_or_path)
    return scenario_from_document(doc, source=source, overrides=overrides, seed=seed)
