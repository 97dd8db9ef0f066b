"""What rendezvous wrote: the manifest of every output folder, and the ownership checks.

The rule: **rendezvous deletes or replaces only what it can prove it wrote.** The
proof is a manifest, ``.rendezvous-manifest.json`` (:data:`MANIFEST`), in every
folder a command writes (run, figures, compare, compare-backends, sweep), written
last: after every file it lists. A folder is replaced (or resumed) only when

* it does not exist, or is empty; or
* its manifest is valid (format, version, checksum) and of the kind the command
  writes, every entry in the folder is listed, and every listed file is unchanged.

Anything else is refused with :class:`~rendezvous.errors.OwnershipError` (exit 2),
naming the first entry that is not provably rendezvous's, and nothing is changed:
a file not in the manifest, a folder with no manifest that is not empty (the
output of an older rendezvous included), a file whose size or hash changed, a
symbolic link (no link is ever followed out of an output folder), a manifest that
is not valid. A marker file (``run.json``, ``.lock``) proves nothing by itself.

The manifest (strict JSON; ``version`` 1)::

    {"format": "rendezvous-manifest", "version": 1, "kind": "run",
     "written_by": "rendezvous 0.1.0",
     "hash": "sha256 of each file up to 67108864 bytes; above, its size and mtime_ns",
     "entries": [
       {"path": "run.json", "kind": "run", "size": 812, "sha256": "9f2c..."},
       {"path": "trajectory.npz", "kind": "trajectory", "size": 90000000,
        "mtime_ns": 1700000000000000000},
       {"path": "figures", "kind": "dir", "holds": "figures"},
       {"path": "video.mp4", "kind": "video", "size": 123456, "sha256": "..."}],
     "checksum": "sha256 of the canonical JSON of every other key"}

Entries (``path`` is a name in the folder; a subfolder has a manifest of its own):

* a file: its ``size`` and ``sha256`` (files up to :data:`HASH_MAX_BYTES`; larger
  ones, such as a long run's ``trajectory.npz``, its ``size`` and ``mtime_ns``, which
  costs nothing to check). ``append``: a table that grows by whole lines (a sweep's
  ``results.jsonl``): its first ``size`` bytes hash to ``sha256``; the lines after
  them are checked as rows by their reader. ``pending``: a file being written in
  place (the entry is made before the write and completed after it, so a kill
  between the two leaves a folder that is still provably rendezvous's): ``true``,
  or the ``size``/``sha256`` it will have; ``temp``: the temporary file it is
  written to.
* ``"kind": "dir"``: a folder holding the output ``holds`` (a run's ``figures/``,
  compare-backends' runs), checked in turn.
* ``"kind": "runs"``: a folder of outputs ``holds`` (a sweep's or a comparison's
  kept runs): each entry a folder with a manifest of that kind (read, not hashed:
  it is checked in full when rendezvous replaces it).
* ``"kind": "lock"``: a sweep's ``.lock`` (its content is only a note).

A listed entry that is absent is fine. Where one output may sit inside another is
:data:`FOLDER_KINDS` (a run's ``figures/`` and videos, a sweep's ``runs/ID``); an
output location inside another output anywhere else is refused. Single files
written into a folder rendezvous does not own (``video --out FILE``, ``sweep
--media``) are listed in a manifest of kind ``files`` in that folder, which owns
nothing else there: such a file is replaced only when listed and unchanged.

A new command that writes a folder adds its kind to :data:`FOLDER_KINDS` and uses
:class:`rendezvous.run.outdir.StagedDir` (a folder written as a whole) or
:func:`update_manifest` / :func:`write_owned` (a folder written in place).
"""

from __future__ import annotations

import contextlib
import fnmatch
import hashlib
import json
import os
import re
import stat
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from .. import __version__
from ..errors import OutputError, OwnershipError
from .atomic import atomic_write_bytes

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None

__all__ = ["MANIFEST", "FORMAT", "VERSION", "HASH_MAX_BYTES", "FOLDER_KINDS", "DERIVED",
           "Manifest", "InvalidManifest", "read_manifest", "write_manifest", "file_entry",
           "scan_entries", "check_owned", "resolve_out", "check_location", "nearest_owner",
           "update_manifest", "write_owned", "record_owned", "FileSlot", "check_file_slot",
           "write_file", "STAGING", "STAGING_NOTE", "is_our_staging"]

MANIFEST = ".rendezvous-manifest.json"
FORMAT = "rendezvous-manifest"
VERSION = 1
HASH_MAX_BYTES = 64 * 2**20
"""Files up to this size are listed with their sha256 (about 45 ms for the largest);
larger ones with their size and mtime_ns."""
HASH_RULE = f"sha256 of each file up to {HASH_MAX_BYTES} bytes; above, its size and mtime_ns"

FOLDER_KINDS: dict[str, tuple[tuple[str, str], ...]] = {
    "run": (("figures", "figures"), ("*.mp4", "video"), ("*.gif", "video"),
            ("*.webm", "video")),
    "figures": (),
    "compare": (("runs/*", "run"), ("report", "report")),
    "compare-backends": (("kinematic", "run"), ("mujoco", "run")),
    "sweep": (("runs/*", "run"), ("report", "report")),
    "report": (),
    "files": (),
}
"""Each kind of folder and its slots: ``(path pattern, kind)`` of the outputs that may
be written inside one (a run's ``figures/`` and videos, the runs a sweep or a comparison
keeps, their ``report/``). ``files``: a folder of the user's holding single files
rendezvous wrote."""
DERIVED = ("figures", "video")
"""Kinds drawn from a run: a new run that replaces the folder removes them (they show
the previous run), and says so."""

STAGING = re.compile(r"^\.(?P<name>.+)\.(?:staging|old)-(?P<pid>\d+)-[A-Za-z0-9_]+$")
"""Names of the hidden sibling a folder is built in (rendezvous.run.outdir)."""
STAGING_NOTE = ".rendezvous-staging"
"""The note inside a staging folder (its pid): a folder with this name pattern but no
note is not rendezvous's."""

_FILE_KINDS = {"scenario.toml": "scenario", "trajectory.npz": "trajectory",
               "metrics.json": "metrics", "run.json": "run", "model.xml": "model",
               "report.json": "report", "sweep.json": "table-identity",
               "results.jsonl": "table", "results.csv": "table", "episodes.csv": "table",
               "summary.csv": "table", "summary.md": "summary", "summary.json": "summary",
               "config.json": "config", ".lock": "lock"}
_SUFFIX_KINDS = {".png": "figure", ".mp4": "video", ".gif": "video", ".webm": "video",
                 ".html": "page"}
_FILE_ENTRY_KINDS = ("dir", "runs", "lock")
_HEX64 = re.compile(r"^[0-9a-f]{64}$")
_OLD_MARKERS = ("run.json", "trajectory.npz", "sweep.json", "results.jsonl", "episodes.csv",
                "report.json")


def file_kind(name: str) -> str:
    """The kind a manifest gives the file ``name`` (``data`` when not a known one)."""
    return _FILE_KINDS.get(name) or _SUFFIX_KINDS.get(Path(name).suffix.lower(), "data")


# ----------------------------------------------------------------------------- the file


class InvalidManifest(Exception):
    """A manifest that cannot be trusted (``str(e)`` says why)."""


@dataclass(frozen=True)
class Manifest:
    """A folder's manifest, read and checked (:func:`read_manifest`).

    Attributes:
      folder: the folder. kind: a key of :data:`FOLDER_KINDS`.
      entries: the entries (dicts, module docstring), by ``path``.
    """

    folder: Path
    kind: str
    entries: dict

    def derived(self) -> list[str]:
        """Names of the entries drawn from the run (:data:`DERIVED`), sorted."""
        return sorted(n + ("/" if e["kind"] == "dir" else "") for n, e in self.entries.items()
                      if e.get("holds", e["kind"]) in DERIVED)


def _canonical(doc: dict) -> bytes:
    return json.dumps({k: v for k, v in doc.items() if k != "checksum"}, sort_keys=True,
                      separators=(",", ":"), allow_nan=False).encode()


def _sha256(path: Path, size: int | None = None) -> str:
    """sha256 of ``path`` (of its first ``size`` bytes), read without following a link."""
    h = hashlib.sha256()
    left = size
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    with os.fdopen(fd, "rb") as f:
        while left is None or left > 0:
            block = f.read(2**20 if left is None else min(2**20, left))
            if not block:
                break
            h.update(block)
            if left is not None:
                left -= len(block)
    return h.hexdigest()


def file_entry(path: Path, name: str | None = None, *, kind: str | None = None,
               append: bool = False) -> dict:
    """The manifest entry of the file ``path`` as it is now (module docstring)."""
    path = Path(path)
    name = name or path.name
    st = os.lstat(path)
    entry = {"path": name, "kind": kind or file_kind(name), "size": st.st_size}
    if append or st.st_size <= HASH_MAX_BYTES:
        entry["sha256"] = _sha256(path)
    else:
        entry["mtime_ns"] = st.st_mtime_ns
    if append:
        entry["append"] = True
    return entry


def _valid_hash(d, *, append: bool) -> bool:
    if not isinstance(d, dict) or isinstance(d.get("size"), bool) \
            or not isinstance(d.get("size"), int) or d["size"] < 0:
        return False
    if isinstance(d.get("sha256"), str) and _HEX64.match(d["sha256"]):
        return True
    return not append and isinstance(d.get("mtime_ns"), int) \
        and not isinstance(d["mtime_ns"], bool)


def _check_entry_shape(e) -> str | None:
    """Why the manifest entry ``e`` is malformed, or None."""
    if not isinstance(e, dict) or not isinstance(e.get("path"), str) \
            or not isinstance(e.get("kind"), str):
        return "an entry is not an object with a path and a kind"
    name = e["path"]
    if name in ("", ".", "..", MANIFEST) or "/" in name or "\\" in name or "\0" in name:
        return f"entry {name!r} is not a name in the folder"
    if e["kind"] in ("dir", "runs"):
        return None if e.get("holds") in FOLDER_KINDS else f"entry {name!r}: holds no known kind"
    if e["kind"] == "lock":
        return None
    append = bool(e.get("append"))
    if "size" not in e and "pending" not in e:
        return f"entry {name!r}: no size"
    if "size" in e and not _valid_hash(e, append=append):
        return f"entry {name!r}: no valid size and sha256 (or mtime_ns)"
    pending = e.get("pending")
    if pending is not None and pending is not True and not _valid_hash(pending, append=append):
        return f"entry {name!r}: a pending write without a valid size and sha256"
    return None


def read_manifest(folder: Path | str) -> Manifest:
    """Read and check the manifest of ``folder`` (never through a symbolic link).

    Raises:
      FileNotFoundError: there is none.
      InvalidManifest: it is not a valid manifest (not JSON, another format, a newer
        version, a checksum that does not match: written or edited by hand, ...).
    """
    folder = Path(folder)
    path = folder / MANIFEST
    if stat.S_ISLNK(os.lstat(path).st_mode):
        raise InvalidManifest("it is a symbolic link")
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
        with os.fdopen(fd, "rb") as f:
            doc = json.loads(f.read(16 * 2**20).decode("utf-8"))
    except (OSError, ValueError) as e:
        raise InvalidManifest(f"it cannot be read as JSON ({type(e).__name__})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise InvalidManifest(f"its format is not {FORMAT!r}")
    if doc.get("version") != VERSION:
        raise InvalidManifest(f"version {doc.get('version')!r}, this rendezvous reads "
                              f"version {VERSION}")
    if doc.get("kind") not in FOLDER_KINDS:
        raise InvalidManifest(f"kind {doc.get('kind')!r} is not one of "
                              f"{', '.join(FOLDER_KINDS)}")
    if doc.get("checksum") != hashlib.sha256(_canonical(doc)).hexdigest():
        raise InvalidManifest("its checksum does not match its content (written or edited "
                              "by hand?)")
    entries = doc.get("entries")
    if not isinstance(entries, list):
        raise InvalidManifest("it has no list of entries")
    for e in entries:
        why = _check_entry_shape(e)
        if why:
            raise InvalidManifest(why)
    by_name = {e["path"]: e for e in entries}
    if len(by_name) != len(entries):
        raise InvalidManifest("it lists a name twice")
    return Manifest(folder, doc["kind"], by_name)


def write_manifest(folder: Path | str, kind: str, entries, *, fsync: bool = False) -> None:
    """Write the manifest of ``folder`` (atomically): ``kind`` and ``entries`` (dicts)."""
    if kind not in FOLDER_KINDS:
        raise ValueError(f"unknown folder kind {kind!r}")
    doc = {"format": FORMAT, "version": VERSION, "kind": kind,
           "written_by": f"rendezvous {__version__}", "hash": HASH_RULE,
           "entries": sorted(entries, key=lambda e: e["path"])}
    doc["checksum"] = hashlib.sha256(_canonical(doc)).hexdigest()
    atomic_write_bytes(Path(folder) / MANIFEST, (json.dumps(doc, indent=1) + "\n").encode(),
                       fsync=fsync)


def scan_entries(folder: Path | str) -> list[dict]:
    """The entries of everything in ``folder`` (a staged output, before its manifest is
    written): files as they are, subfolders by their own manifests.

    Raises:
      OutputError: a symbolic link, or a subfolder that holds no output (a bug).
    """
    folder = Path(folder)
    entries = []
    for name in sorted(os.listdir(folder)):
        p = folder / name
        mode = os.lstat(p).st_mode
        if name == MANIFEST:
            continue
        if stat.S_ISLNK(mode):
            raise OutputError(f"{p}: a symbolic link in an output being written")
        if not stat.S_ISDIR(mode):
            entries.append(file_entry(p, name))
        elif os.path.lexists(p / MANIFEST):
            entries.append({"path": name, "kind": "dir", "holds": _kind_of(p)})
        else:  # a folder of outputs (kept runs)
            kinds = {_kind_of(p / c) for c in os.listdir(p) if not is_our_staging(p / c)}
            if len(kinds) > 1:
                raise OutputError(f"{p}: holds outputs of several kinds ({sorted(kinds)})")
            entries.append({"path": name, "kind": "runs", "holds": kinds.pop() if kinds
                            else "run"})
    return entries


def _kind_of(folder: Path) -> str:
    try:
        return read_manifest(folder).kind
    except (OSError, InvalidManifest) as e:
        raise OutputError(f"{folder}: an output being written holds a folder without a "
                          f"valid manifest ({e})") from None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def is_our_staging(path: Path, *, dead_only: bool = False) -> bool:
    """Whether ``path`` is a staging folder rendezvous made (its name and its note agree;
    with ``dead_only``, and its process is gone)."""
    m = STAGING.match(path.name)
    if m is None:
        return False
    try:
        if not stat.S_ISDIR(os.lstat(path).st_mode):
            return False
        note = json.loads((path / STAGING_NOTE).read_text())
    except (OSError, ValueError):
        return False
    if not isinstance(note, dict) or note.get("pid") != int(m["pid"]):
        return False
    return not dead_only or not _pid_alive(int(m["pid"]))


# ----------------------------------------------------------------------------- checking


class _Foreign(Exception):
    def __init__(self, rel: str, why: str):
        self.rel, self.why = rel, why
        super().__init__(f"{rel}: {why}")


class _WrongKind(Exception):
    def __init__(self, kind: str):
        self.kind = kind
        super().__init__(kind)


def _matches(e: dict, path: Path, st: os.stat_result) -> bool:
    if "sha256" not in e:
        return st.st_size == e["size"] and st.st_mtime_ns == e["mtime_ns"]
    if e.get("append"):
        return st.st_size >= e["size"] and _sha256(path, e["size"]) == e["sha256"]
    return st.st_size == e["size"] and _sha256(path) == e["sha256"]


def _check_entry(folder: Path, name: str, e: dict) -> None:
    """Check one listed entry of ``folder``; raises _Foreign."""
    p = folder / name
    st = os.lstat(p)
    if stat.S_ISLNK(st.st_mode):
        raise _Foreign(name, "a symbolic link (rendezvous follows no link out of an output "
                             "folder)")
    kind = e["kind"]
    if kind in ("dir", "runs"):
        if not stat.S_ISDIR(st.st_mode):
            raise _Foreign(name, "which is not the folder its manifest lists")
        children = ([(name, p)] if kind == "dir"
                    else [(f"{name}/{c}", p / c) for c in sorted(os.listdir(p))
                          if not is_our_staging(p / c)])
        for rel, sub in children:
            try:
                if not stat.S_ISDIR(os.lstat(sub).st_mode):
                    raise _Foreign("", "which is not a folder rendezvous wrote")
                # a folder of kept runs: each one's names are checked, its files are hashed
                # when rendezvous replaces it
                _verify(sub, (e["holds"],), shallow=kind == "runs", empty_ok=kind == "dir")
            except _Foreign as f:
                raise _Foreign(f"{rel}/{f.rel}".rstrip("/"), f.why) from None
            except _WrongKind as w:
                raise _Foreign(rel, f"the output of `rendezvous {w.kind}`, where its manifest "
                                    f"lists a {e['holds']} folder") from None
        return
    if not stat.S_ISREG(st.st_mode):
        raise _Foreign(name, "which is not a file")
    pending = e.get("pending")
    if kind == "lock" or pending is True:
        return
    if "size" in e and _matches(e, p, st):
        return
    if isinstance(pending, dict) and _matches({**pending, "append": e.get("append")}, p, st):
        return
    raise _Foreign(name, "which changed since rendezvous wrote it (its size or sha256 is not "
                         "the one in the manifest)")


def _verify(folder: Path, kinds, *, shallow: bool = False, empty_ok: bool = True):
    """The folder's Manifest (None: empty); raises _Foreign / _WrongKind. ``shallow``:
    names and links only, no hashes."""
    names = sorted(os.listdir(folder))
    if not names and empty_ok:
        return None
    if MANIFEST not in names:
        first = names[0] if names else ""
        old = [n for n in names if n in _OLD_MARKERS]
        hint = ("; an output of an older rendezvous, which wrote none, is not replaced or "
                "resumed either: move it away or remove it yourself" if old else "")
        raise _Foreign(first, f"which rendezvous did not write (the folder has no {MANIFEST}"
                              f"{hint})")
    try:
        m = read_manifest(folder)
    except InvalidManifest as e:
        raise _Foreign(MANIFEST, f"which is not a valid manifest: {e}") from None
    if kinds is not None and m.kind not in kinds:
        raise _WrongKind(m.kind)
    temps = {e["temp"] for e in m.entries.values() if isinstance(e.get("temp"), str)}
    for name in names:
        if name == MANIFEST or name in temps:
            continue
        e = m.entries.get(name)
        if e is None:
            if is_our_staging(folder / name):
                continue
            if os.path.islink(folder / name):
                raise _Foreign(name, "a symbolic link, which rendezvous did not make (it "
                                     "follows no link out of an output folder)")
            raise _Foreign(name, f"which is not in its manifest ({MANIFEST}), so rendezvous "
                                 "did not write it")
        if not shallow:
            _check_entry(folder, name, e)
        elif stat.S_ISLNK(os.lstat(folder / name).st_mode):
            raise _Foreign(name, "a symbolic link (rendezvous follows no link out of an "
                                 "output folder)")
    return m


def check_owned(folder: Path | str, kinds: tuple[str, ...], *, flag: str = "--out",
                shown: Path | str | None = None) -> Manifest | None:
    """Check that rendezvous may replace (or resume) ``folder`` as an output of ``kinds``
    (``shown``: the folder as the user wrote it, for the message).

    Returns:
      its Manifest, or None when the folder does not exist or is empty.

    Raises:
      OwnershipError: a symbolic link, a folder of another kind, or one holding
        something rendezvous cannot prove it wrote (module docstring; the message names
        the first such entry).
      OutputError: a file, not a folder.
    """
    folder = Path(folder)
    where = f"{flag} {folder if shown is None else shown}"
    try:
        st = os.lstat(folder)
    except FileNotFoundError:
        return None
    except NotADirectoryError:
        up = next(p for p in folder.parents if os.path.lexists(p))
        raise OutputError(f"{where}: cannot be written ({up} is a file, not a folder)") from None
    except OSError as e:
        raise OutputError(f"{where}: cannot be read ({e.strerror})") from None
    if stat.S_ISLNK(st.st_mode):
        raise OwnershipError(f"{where}: is a symbolic link (to {os.readlink(folder)}); "
                             "rendezvous writes through no link: give the folder itself "
                             "(nothing was changed)")
    if not stat.S_ISDIR(st.st_mode):
        raise OutputError(f"{where}: is a file, not a folder")
    try:
        return _verify(folder, kinds)
    except _WrongKind as w:
        what = ("single files rendezvous wrote among files of yours" if w.kind == "files"
                else f"the output of `rendezvous {w.kind}`")
        raise OwnershipError(f"{where}: holds {what}, not a {' or '.join(kinds)} folder; give "
                             "a new or empty folder (nothing was changed)") from None
    except _Foreign as f:
        raise OwnershipError(f"{where}: holds {f.rel}, {f.why}; rendezvous replaces only what "
                             "it can prove it wrote: give a new or empty folder (nothing was "
                             "changed)") from None


# ----------------------------------------------------------------------------- locations


def resolve_out(path: Path | str) -> Path:
    """``path`` made absolute with its folder resolved (``.``, ``..`` and links above the
    last name; the last name itself is kept, so a link there is seen, not followed)."""
    p = Path(path)
    if p.name in ("", ".", ".."):
        return Path(os.path.realpath(p))
    return Path(os.path.realpath(p.parent)) / p.name


def _slot_matches(pattern: str, rel: str) -> bool:
    a, b = pattern.split("/"), rel.split("/")
    return len(a) == len(b) and all(fnmatch.fnmatchcase(y, x) for x, y in zip(a, b, strict=True))


def nearest_owner(path: Path) -> Manifest | None:
    """The manifest of the nearest folder above ``path`` (resolved) that is an output
    (``files`` manifests own nothing and are passed over).

    Raises:
      OwnershipError: a folder above holds a manifest that is not valid.
    """
    for up in path.parents:
        if not os.path.lexists(up / MANIFEST):
            continue
        try:
            m = read_manifest(up)
        except (OSError, InvalidManifest) as e:
            raise OwnershipError(f"{path}: is inside {up}, whose {MANIFEST} is not valid ({e});"
                                 " give a place outside it (nothing was changed)") from None
        if m.kind != "files":
            return m
    return None


def check_location(path: Path | str, kind: str, *, flag: str = "--out",
                   swapped: bool = True) -> Path:
    """Resolve the output folder ``path`` for an output of ``kind`` and check where it is,
    before anything is made or run.

    Refused (:class:`~rendezvous.errors.OutputError`, exit 2): a symbolic link; with
    ``swapped`` (a folder replaced as a whole by a rename), the current folder or one
    holding it, a mount point, the root; a place inside another output, unless a slot
    of :data:`FOLDER_KINDS` (a run's ``figures``, a sweep's ``runs/ID``).

    Returns:
      the resolved path.
    """
    out = resolve_out(path)
    if os.path.islink(out):
        raise OwnershipError(f"{flag} {path}: is a symbolic link (to {os.readlink(out)}); "
                             "rendezvous writes through no link: give the folder itself "
                             "(nothing was changed)")
    if out == Path(out.anchor):
        raise OutputError(f"{flag} {path}: is the root of the file system; give a folder")
    if swapped:
        cwd = Path(os.path.realpath(os.getcwd()))
        if out == cwd or out in cwd.parents:
            what = "the current folder" if out == cwd else "a folder holding the current folder"
            raise OutputError(f"{flag} {path}: is {what} ({out}), which would be replaced as a "
                              f"whole; give a folder below it, e.g. {flag} "
                              f"{Path(path) / kind}")
        if out.is_dir() and os.path.ismount(out):
            raise OutputError(f"{flag} {path}: is a mount point, which cannot be swapped out as "
                              "a whole; give a folder inside it")
    owner = nearest_owner(out)
    if owner is not None:
        rel = out.relative_to(owner.folder).as_posix()
        if not any(_slot_matches(pat, rel) and k == kind for pat, k in FOLDER_KINDS[owner.kind]):
            raise OwnershipError(f"{flag} {path}: is inside {owner.folder}, the output of "
                                 f"`rendezvous {owner.kind}`, which holds no {kind} output "
                                 f"there; give a folder outside it (nothing was changed)")
    return out


# ----------------------------------------------------------------------------- in place


@contextlib.contextmanager
def _folder_locked(folder: Path) -> Iterator[None]:
    """An exclusive lock on the folder itself (flock on its descriptor) for the block."""
    if fcntl is None:  # pragma: no cover - not POSIX
        yield
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def update_manifest(folder: Path | str, change: Callable[[dict], None], *, kind: str,
                    create: bool = False) -> None:
    """Read, change and rewrite the manifest of ``folder`` under a lock on the folder.

    ``change(entries)`` edits the entries (by name) in place. With ``create`` a folder
    without one gets a new manifest of ``kind``.

    Raises:
      OwnershipError: the manifest is not valid, or of another kind.
    """
    folder = Path(folder)
    with _folder_locked(folder):
        try:
            m = read_manifest(folder)
            entries = dict(m.entries)
        except FileNotFoundError:
            if not create:
                raise OwnershipError(f"{folder}: has no {MANIFEST}") from None
            m, entries = None, {}
        except InvalidManifest as e:
            raise OwnershipError(f"{folder}: its {MANIFEST} is not valid ({e}); nothing was "
                                 "changed") from None
        if m is not None and m.kind != kind:
            raise OwnershipError(f"{folder}: holds the output of `rendezvous {m.kind}`, not "
                                 f"a {kind} folder")
        change(entries)
        write_manifest(folder, kind, entries.values(), fsync=True)


def write_owned(folder: Path | str, name: str, data: bytes, *, kind: str,
                file_kind_: str | None = None, append: bool = False) -> None:
    """Write the file ``folder/name`` of an output written in place (a sweep's folder),
    atomically: listed as pending (with its hash) before the write, listed as written
    after it. ``append``: a table that later grows by lines (module docstring)."""
    folder = Path(folder)
    h = hashlib.sha256(data).hexdigest()
    fk = file_kind_ or file_kind(name)

    def pending(entries: dict) -> None:
        old = entries.get(name)
        entry = dict(old) if old and old.get("kind") == fk and "size" in old else {
            "path": name, "kind": fk}
        entry.pop("temp", None)
        entry["pending"] = {"size": len(data), "sha256": h}
        if append:
            entry["append"] = True
        entries[name] = entry

    update_manifest(folder, pending, kind=kind)
    atomic_write_bytes(folder / name, data, fsync=True)
    entry = {"path": name, "kind": fk, "size": len(data), "sha256": h}
    if append:
        entry["append"] = True
    update_manifest(folder, lambda entries: entries.__setitem__(name, entry), kind=kind)


def record_owned(folder: Path | str, names, *, kind: str, append: bool = False) -> None:
    """List the files ``names`` of ``folder`` as they are now (after appends)."""
    folder = Path(folder)

    def change(entries: dict) -> None:
        for name in names:
            if os.path.lexists(folder / name):
                entries[name] = file_entry(folder / name, name, append=append)

    update_manifest(folder, change, kind=kind)


# ----------------------------------------------------------------------------- single files


@dataclass(frozen=True)
class FileSlot:
    """Where a single file (a video, a copied figure) goes, checked (:func:`check_file_slot`).

    Attributes:
      path: the file (resolved folder). owner: the folder whose manifest lists it.
      owner_kind: ``run`` (a video in a run directory) or ``files``.
      kind: the file's entry kind (``video``, ``figure``).
    """

    path: Path
    owner_kind: str
    kind: str

    @property
    def owner(self) -> Path:
        return self.path.parent


def check_file_slot(path: Path | str, *, kind: str, flag: str = "--out",
                    replaced: Path | None = None) -> FileSlot:
    """Check that rendezvous may write the single file ``path`` (before anything runs).

    The file goes into a run directory (a video: listed in the run's manifest) or into a
    folder that is no output (listed in that folder's manifest of kind ``files``). An
    existing file is replaced only when such a manifest lists it, unchanged.
    ``replaced``: a run directory about to be written, into which ``path`` goes.

    Raises:
      OwnershipError: a symbolic link, a file rendezvous cannot prove it wrote, a place
        inside another output.
      OutputError: a folder.
    """
    out = resolve_out(path)
    if out.name in ("", ".", ".."):
        raise OutputError(f"{flag} {path}: is a folder; give a file name")
    if os.path.islink(out):
        raise OwnershipError(f"{flag} {path}: is a symbolic link (to {os.readlink(out)}); "
                             "rendezvous writes through no link (nothing was changed)")
    if out.is_dir():
        raise OutputError(f"{flag} {path}: is a folder; give a file name")
    if replaced is not None and resolve_out(replaced) == out.parent:
        return FileSlot(out, "run", kind)
    owner = nearest_owner(out)
    owner_kind = "files"
    if owner is not None:
        if owner.folder != out.parent or not any(
                _slot_matches(pat, out.name) and k == kind for pat, k in FOLDER_KINDS[owner.kind]):
            raise OwnershipError(f"{flag} {path}: is inside {owner.folder}, the output of "
                                 f"`rendezvous {owner.kind}`, which holds no {kind} there; "
                                 "give a place outside it (nothing was changed)")
        owner_kind = owner.kind
    if os.path.lexists(out):
        try:
            m = read_manifest(out.parent) if os.path.lexists(out.parent / MANIFEST) else None
        except InvalidManifest:
            m = None
        e = None if m is None else m.entries.get(out.name)
        try:
            if e is None or e["kind"] != kind:
                raise _Foreign(out.name, "")
            _check_entry(out.parent, out.name, e)
        except _Foreign:
            raise OwnershipError(f"{flag} {path}: exists, and rendezvous cannot prove it wrote "
                                 f"it (no unchanged entry in {out.parent / MANIFEST}); nothing "
                                 "was changed: give another name, or remove it yourself") from None
    return FileSlot(out, owner_kind, kind)


def begin_file(slot: FileSlot, temp: Path | None = None) -> None:
    """List ``slot``'s file as being written (to ``temp`` beside it), before the write."""
    name = slot.path.name
    entry = {"path": name, "kind": slot.kind, "pending": True}
    if temp is not None:
        entry["temp"] = temp.name
    slot.owner.mkdir(parents=True, exist_ok=True)
    update_manifest(slot.owner, lambda entries: entries.__setitem__(name, entry),
                    kind=slot.owner_kind, create=slot.owner_kind == "files")


def end_file(slot: FileSlot, temp: Path | None = None, *, keep: bool = True) -> None:
    """After a write begun by :func:`begin_file`: move ``temp`` onto the file (``keep``)
    or remove it, then list the file as it is (the new one, or the previous one, which
    rendezvous wrote too), or no entry when there is none."""
    name = slot.path.name
    if temp is not None and os.path.lexists(temp):
        if keep:
            os.replace(temp, slot.path)
        else:
            os.unlink(temp)

    def change(entries: dict) -> None:
        entries.pop(name, None)
        if os.path.lexists(slot.path) and stat.S_ISREG(os.lstat(slot.path).st_mode):
            entries[name] = file_entry(slot.path, name, kind=slot.kind)

    update_manifest(slot.owner, change, kind=slot.owner_kind)


def write_file(slot: FileSlot, data: bytes) -> Path:
    """Write ``data`` to ``slot``'s file (atomically) and list it; returns its path."""
    begin_file(slot)
    try:
        atomic_write_bytes(slot.path, data, fsync=True)
    finally:
        end_file(slot)
    return slot.path
