"""A sweep's results table: ``results.jsonl`` (the record) and ``results.csv`` (its copy).

One JSON object per line, appended with a single ``write`` on a file opened for
appending, then flushed and fsync'd: a kill leaves at most one truncated last
line, which the next start drops. A run id may appear on several lines only when
a run was retried (a row whose status is in :data:`RETRY_STATUSES` failed for a
reason outside its scenario); the last line of an id is its row. When a sweep
starts, the table is compacted (both files rewritten atomically, one row per id,
the rows to retry left out), so ``results.csv`` never holds a run id twice.

Only one process writes a table at a time (rendezvous.lab.lock).
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

from ..errors import OutputError, RendezvousError, ScenarioError
from ..run.rundir import atomic_write_text, dumps_json

__all__ = ["RESULTS_JSONL", "RESULTS_CSV", "RETRY_STATUSES", "read_results", "read_table",
           "append_row", "rewrite_table", "csv_line", "check_table_meta"]

RESULTS_JSONL = "results.jsonl"
RESULTS_CSV = "results.csv"
RETRY_STATUSES = ("error",)
"""Row statuses that say nothing about the scenario (an I/O error, an exception in the
worker): the next run of the sweep runs these rows again."""


class TableError(RendezvousError):
    """A results table that cannot be read (the message names the file and line)."""


def read_table(out: Path | str) -> tuple[list[dict], bool, int]:
    """The rows of ``DIR/results.jsonl`` (the last line of each run id), whether the
    file needs compacting (a cut last line, or an id on several lines), and the byte
    offset after its last complete line.

    Raises:
      TableError: a complete line that is not a JSON object with a ``run_id`` (only
        the last line can be cut by a kill).
    """
    path = Path(out) / RESULTS_JSONL
    if not path.exists():
        return [], False, 0
    try:
        data = path.read_bytes()
    except OSError as e:
        raise TableError(f"{path}: cannot be read ({e.strerror})") from None
    rows: dict[str, dict] = {}
    dirty, pos, lines, good_end = False, 0, 0, 0
    for line in data.splitlines(keepends=True):
        pos += len(line)
        lines += 1
        last = pos == len(data)
        if not line.endswith(b"\n"):
            dirty = True  # truncated last line
            break
        try:
            row = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError):
            if last:
                dirty = True
                break
            raise TableError(f"{path}: line {lines} is not valid JSON (only the last line "
                             "can be cut by a kill); fix or remove it") from None
        if not isinstance(row, dict) or not isinstance(row.get("run_id"), str):
            raise TableError(f"{path}: line {lines} is not a row (a JSON object with a "
                             f"run_id), got {line[:60].decode(errors='replace').strip()!r}; "
                             "fix or remove it")
        if row["run_id"] in rows:
            dirty = True
        rows[row["run_id"]] = row
        good_end = pos
    return list(rows.values()), dirty, good_end


def read_results(out: Path | str, *, repair: bool = False) -> list[dict]:
    """The rows of ``DIR/results.jsonl``: the last line of each run id.

    A last line that does not parse (a write cut by a kill) is dropped; with
    ``repair`` the file is truncated after the last complete line.

    Raises:
      TableError: a complete line that is not a JSON object with a ``run_id``.
    """
    rows, _, good_end = read_table(out)
    path = Path(out) / RESULTS_JSONL
    if repair and path.exists() and good_end < path.stat().st_size:
        with open(path, "r+b") as f:
            f.truncate(good_end)
            f.flush()
            os.fsync(f.fileno())
    return rows


def csv_line(row: dict, cols: list[str]) -> str:
    """One CSV line of ``row`` over ``cols`` (None as an empty cell)."""
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(
        ["" if row.get(c) is None else row.get(c) for c in cols])
    return buf.getvalue()


def _fsync_append(path: Path, text: str) -> None:
    """Append ``text`` with one write on an O_APPEND descriptor, then fsync."""
    data = text.encode()
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        n = os.write(fd, data)
        while n < len(data):  # a short write (rare): finish it
            n += os.write(fd, data[n:])
        os.fsync(fd)
    finally:
        os.close(fd)


def append_row(out: Path, row: dict, cols: list[str]) -> None:
    """Append ``row`` (strict JSON) to both files."""
    _fsync_append(out / RESULTS_JSONL, dumps_json(row, indent=None) + "\n")
    _fsync_append(out / RESULTS_CSV, csv_line(row, cols))


def rewrite_table(out: Path, rows: list[dict], cols: list[str], *, jsonl: bool = True) -> None:
    """Rewrite ``results.csv`` (and with ``jsonl`` ``results.jsonl``) atomically to ``rows``."""
    if jsonl:
        atomic_write_text(out / RESULTS_JSONL,
                          "".join(dumps_json(r, indent=None) + "\n" for r in rows), fsync=True)
    atomic_write_text(out / RESULTS_CSV,
                      csv_line(dict(zip(cols, cols, strict=True)), cols)
                      + "".join(csv_line(r, cols) for r in rows), fsync=True)


def check_table_meta(out: Path, *, name: str, scenario: str, backend: str, columns: list[str],
                     row_keys: tuple[str, ...]) -> None:
    """Write ``out/sweep.json`` (the sweep's name, scenario, backend and columns), or
    check that the one there is this sweep's.

    A table written before some of ``row_keys`` were added (its columns are these less
    those keys) is extended: it resumes with the new columns, its older rows null.

    Raises:
      ScenarioError: ``out`` holds the results of another sweep (``--out``).
      OutputError: ``sweep.json`` cannot be read.
    """
    meta = out / "sweep.json"
    info = {"name": name, "scenario": scenario, "backend": backend, "columns": columns}
    if not meta.exists():
        atomic_write_text(meta, dumps_json(info), fsync=True)
        return
    try:
        old = json.loads(meta.read_text())
    except (OSError, ValueError) as e:
        raise OutputError(f"{meta}: cannot be read ({e}); fix or remove it") from None
    if isinstance(old, dict) and _extends(old.get("columns"), columns, row_keys) \
            and old.get("backend") == backend:
        old = {**old, "columns": columns}  # written before some row keys: extended
        atomic_write_text(meta, dumps_json(old), fsync=True)
    if not isinstance(old, dict) or old.get("columns") != columns or old.get("backend") != backend:
        other = old.get("name") if isinstance(old, dict) else None
        raise ScenarioError("--out", f"{out} holds the results of another sweep "
                                     f"({other!r}, other parameters or backend); "
                                     "use a new directory")


def _extends(old, new: list[str], row_keys: tuple[str, ...]) -> bool:
    """``new`` is ``old`` with some of ``row_keys`` added (in any place)."""
    if not isinstance(old, list) or old == new:
        return False
    added = [c for c in new if c not in old]
    return [c for c in new if c in old] == old and all(c in row_keys for c in added)
