"""A sweep's results table: ``results.jsonl`` (the record) and ``results.csv`` (its copy).

One JSON object per line, appended with a single ``write`` on a file opened for
appending, then flushed and fsync'd: a kill leaves at most one truncated last
line, which the next start drops. A run id may appear on several lines only when
a run was retried (a row whose status is in :data:`RETRY_STATUSES` failed for a
reason outside its scenario); the last line of an id is its row. When a sweep
starts, the table is compacted (both files rewritten atomically, one row per id,
the rows to retry left out), so ``results.csv`` never holds a run id twice.

Only one process writes a table at a time (rendezvous.lab.lock).

The folder is rendezvous's by its manifest (rendezvous.run.manifest), kept in place:
:func:`open_sweep_folder` makes a new one (or checks an old one) before anything runs;
every file is listed as pending before it is rewritten and with its hash after; the
two tables are listed as growing by lines (``append``), so the rows appended since
the manifest was last written are fine, and are checked as rows. ``sweep.json`` is
the table's identity (name, scenario, backend, columns and the inputs of
rendezvous.lab.inputs) and its schema: every row read is checked against it
(:func:`row_problem`), and a row that does not fit is refused with its line number,
never counted.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from pathlib import Path

import numpy as np

from ..core.diagnostics import DIAGNOSTIC_KEYS, ENDS, GUARANTEES, TIP_KEYS
from ..core.metrics import METRIC_KEYS
from ..errors import OutputError, RendezvousError, ScenarioError
from ..run.manifest import (
    check_location,
    check_owned,
    record_owned,
    update_manifest,
    write_manifest,
    write_owned,
)
from ..run.rundir import RESULT_VERSION, dumps_json
from .lock import LOCK_FILE

__all__ = ["RESULTS_JSONL", "RESULTS_CSV", "SWEEP_META", "RETRY_STATUSES", "STATUSES",
           "FLIP_COLUMNS", "read_results", "read_table", "append_row", "rewrite_table",
           "csv_line", "check_table_meta", "row_problem", "open_sweep_folder",
           "record_tables", "check_runs_folder", "TableError", "sanitize_row"]

RESULTS_JSONL = "results.jsonl"
RESULTS_CSV = "results.csv"
SWEEP_META = "sweep.json"
STATUSES = ("ok", "fault", "invalid", "error")
RETRY_STATUSES = ("error",)
"""Row statuses that say nothing about the scenario (an I/O error, an exception in the
worker): the next run of the sweep runs these rows again."""


FLIP_COLUMNS = ("success_shifted", "success_reference", "outcome_flipped")
"""Row fields of the flip check (``flip_seeds``): the outcome with the initial poses
shifted, on the numpy reference loop, and whether either differs from ``success``."""
_FLAGS = {"converged", "connectivity_preserved", "nan_detected", *FLIP_COLUMNS}
_NUMBERS = (set(METRIC_KEYS) | set(DIAGNOSTIC_KEYS) | set(TIP_KEYS)
            | {"effort_torque_sq"}) - _FLAGS - {"first_broken_guarantee"}
_HEAD = ("run_id", "seed", "status", "message", "success")


class TableError(RendezvousError):
    """A results table that cannot be read (the message names the file and line)."""


def _is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def row_problem(row: dict, columns: list[str]) -> str | None:
    """What makes ``row`` not a row of a table with ``columns`` (its ``sweep.json``), or
    None. The head (run_id: 16 hex digits, seed: an integer, status: one of
    :data:`STATUSES`, message: text, success: true/false, true only for an ``ok`` run
    that broke no guarantee) and every parameter must be there; an ``ok`` or ``fault``
    row holds every metric and diagnostic; a value is of its column's type (flags
    true/false, numbers, ``first_broken_guarantee`` a guarantee or an end) or null."""
    rid = row.get("run_id")
    if not isinstance(rid, str) or len(rid) != 16 or any(c not in "0123456789abcdef"
                                                         for c in rid):
        return f"run_id must be 16 hexadecimal digits, got {rid!r}"
    missing = [c for c in _HEAD if c not in row]
    if missing:
        return f"no {missing[0]}"
    if isinstance(row["seed"], bool) or not isinstance(row["seed"], int):
        return f"seed must be an integer, got {row['seed']!r}"
    if row["status"] not in STATUSES:
        return f"status must be one of {', '.join(STATUSES)}, got {row['status']!r}"
    if not isinstance(row["message"], str):
        return f"message must be text, got {row['message']!r}"
    if not isinstance(row["success"], bool):
        return f"success must be true or false, got {row['success']!r}"
    params = [c for c in columns if c not in _HEAD and c not in _FLAGS and c not in _NUMBERS
              and c != "first_broken_guarantee"]
    for c in params:
        if c not in row:
            return f"no {c} (a parameter of the sweep)"
        if not isinstance(row[c], str | int | float | bool):
            return f"{c} must be a number, text or true/false, got {row[c]!r}"
    if row["status"] in ("ok", "fault"):
        gone = [k for k in (*METRIC_KEYS, *DIAGNOSTIC_KEYS) if k not in row]
        if gone:
            return f"status {row['status']} but no {gone[0]}"
    for k, v in row.items():
        if v is None:
            continue
        if k in _FLAGS and not isinstance(v, bool):
            return f"{k} must be true, false or null, got {v!r}"
        if k in _NUMBERS and not _is_number(v):
            return f"{k} must be a number or null, got {v!r}"
        if k == "first_broken_guarantee" and v not in (*GUARANTEES, *ENDS):
            return f"{k} must be one of {', '.join(GUARANTEES + ENDS)} or null, got {v!r}"
    ok = row["status"] == "ok" and row.get("first_broken_guarantee") is None
    if row["success"] and not ok:
        return (f"success is true, but status is {row['status']} and first_broken_guarantee "
                f"{row.get('first_broken_guarantee')!r}")
    return None


def _schema(out: Path) -> list[str] | None:
    """The columns ``sweep.json`` gives the table (None: no sweep.json, or none readable)."""
    try:
        meta = json.loads((out / SWEEP_META).read_text())
    except (OSError, ValueError):
        return None
    cols = meta.get("columns") if isinstance(meta, dict) else None
    return cols if isinstance(cols, list) and all(isinstance(c, str) for c in cols) else None


def read_table(out: Path | str) -> tuple[list[dict], bool, int]:
    """The rows of ``DIR/results.jsonl`` (the last line of each run id), whether the
    file needs compacting (a cut last line, or an id on several lines), and the byte
    offset after its last complete line.

    Raises:
      TableError: a complete line that is not a JSON object with a ``run_id`` (only
        the last line can be cut by a kill), or, where ``sweep.json`` gives the table's
        columns, a row that does not fit them (:func:`row_problem`).
    """
    path = Path(out) / RESULTS_JSONL
    columns = _schema(Path(out))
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
        why = None if columns is None else row_problem(row, columns)
        if why:
            raise TableError(f"{path}: line {lines} is not a valid row of this table ({why}); "
                             "fix or remove the line (rendezvous does not change it)")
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
    """Append ``row`` (strict JSON) to both files (the manifest lists them as growing)."""
    _fsync_append(out / RESULTS_JSONL, dumps_json(row, indent=None) + "\n")
    _fsync_append(out / RESULTS_CSV, csv_line(row, cols))


def rewrite_table(out: Path, rows: list[dict], cols: list[str], *, jsonl: bool = True) -> None:
    """Rewrite ``results.csv`` (and with ``jsonl`` ``results.jsonl``) atomically to ``rows``,
    listed in the folder's manifest (rendezvous.run.manifest.write_owned)."""
    if jsonl or not (out / RESULTS_JSONL).exists():
        write_owned(out, RESULTS_JSONL, "".join(dumps_json(r, indent=None) + "\n"
                                                for r in rows).encode(), kind="sweep",
                    append=True)
    write_owned(out, RESULTS_CSV, (csv_line(dict(zip(cols, cols, strict=True)), cols)
                                   + "".join(csv_line(r, cols) for r in rows)).encode(),
                kind="sweep", append=True)


def record_tables(out: Path) -> None:
    """List both tables in the manifest as they are now (the rows appended since)."""
    record_owned(out, (RESULTS_JSONL, RESULTS_CSV), kind="sweep", append=True)


def check_runs_folder(out: Path) -> None:
    """Check that ``out/runs`` (``--keep-runs``) is a folder that can be written."""
    from ..run.outdir import check_output_file

    runs = out / "runs"
    if os.path.islink(runs) or runs.exists() and not runs.is_dir():
        raise OutputError(f"--keep-runs: {runs} is not a folder")
    check_output_file(runs / ".probe", flag="--keep-runs")


def open_sweep_folder(out: Path | str, *, flag: str = "--out", keep_runs: bool = False,
                      create: bool = True) -> Path:
    """Resolve and check a sweep's results folder before anything runs; make it, with its
    manifest, when it is new (``create``). Returns the resolved folder.

    Raises:
      OwnershipError: the folder holds anything rendezvous cannot prove it wrote, or
        another kind of output, or is inside another output (rendezvous.run.manifest).
      OutputError: it cannot be written.
      TableError: (not ``create``) there is no table.
    """
    path = check_location(out, "sweep", flag=flag, swapped=False)
    m = check_owned(path, ("sweep",), flag=flag, shown=out)
    if m is None and not create:
        raise TableError(f"{flag} {out}: holds no sweep table (nothing to summarize); run the "
                         "sweep first")
    try:
        path.mkdir(parents=True, exist_ok=True)
        if m is None:
            write_manifest(path, "sweep", [{"path": LOCK_FILE, "kind": "lock"}], fsync=True)
        if keep_runs and (m is None or "runs" not in m.entries):
            update_manifest(path, lambda entries: entries.__setitem__(
                "runs", {"path": "runs", "kind": "runs", "holds": "run"}), kind="sweep")
    except OSError as e:
        if isinstance(e, OutputError):
            raise
        raise OutputError(f"{flag} {out}: cannot be written ({e.strerror})") from None
    return path


def check_table_meta(out: Path, *, name: str, scenario: str, backend: str, columns: list[str],
                     row_keys: tuple[str, ...], inputs: dict, create: bool = True) -> None:
    """Write ``out/sweep.json`` (the sweep's name, scenario, backend, columns and inputs:
    rendezvous.lab.inputs), or check that the one there is this sweep's.

    A table written before some of ``row_keys`` were added (its columns are these less
    those keys) is extended: it resumes with the new columns, its older rows null.

    Raises:
      ScenarioError: ``out`` holds the results of another sweep (``--out``), or of other
        inputs (a scenario file, a file it includes, a model file or the code's result
        version changed since the table was started: its rows are not mixed with new
        ones), or of an older rendezvous.
      OutputError: ``sweep.json`` cannot be read.
      TableError: (not ``create``) there is none.
    """
    meta = out / SWEEP_META
    info = {"name": name, "scenario": scenario, "backend": backend, "columns": columns,
            "inputs": inputs}
    if not meta.exists():
        if not create:
            raise TableError(f"{out}: holds no {SWEEP_META} (no table yet); run the sweep first")
        write_owned(out, SWEEP_META, dumps_json(info).encode(), kind="sweep")
        return
    try:
        old = json.loads(meta.read_text())
    except (OSError, ValueError) as e:
        raise OutputError(f"{meta}: cannot be read ({e}); fix or remove it") from None
    if isinstance(old, dict) and _extends(old.get("columns"), columns, row_keys) \
            and old.get("backend") == backend and create:
        old = {**old, "columns": columns}  # written before some row keys: extended
        write_owned(out, SWEEP_META, dumps_json(old).encode(), kind="sweep")
    if not isinstance(old, dict) or old.get("columns") != columns or old.get("backend") != backend:
        other = old.get("name") if isinstance(old, dict) else None
        raise ScenarioError("--out", f"{out} holds the results of another sweep "
                                     f"({other!r}, other parameters or backend); "
                                     "use a new directory")
    was = old.get("inputs")
    if not isinstance(was, dict) or not isinstance(was.get("files"), dict):
        raise ScenarioError("--out", f"{out} holds a table of an older rendezvous, whose run ids "
                                     "did not hash the scenario's content (before result "
                                     f"version {RESULT_VERSION}), so its rows cannot be told "
                                     "current: start a new table with --out NEW_DIR (this one "
                                     "is left as it is)")
    if was.get("digest") != inputs["digest"]:
        now, then = inputs["files"], was["files"]
        changed = ([f for f in now if then.get(f) != now[f]]
                   + [f"{f} (no longer read)" for f in then if f not in now])
        if was.get("result_version") != inputs["result_version"]:
            changed.append(f"the code's result version ({was.get('result_version')} -> "
                           f"{inputs['result_version']})")
        raise ScenarioError("--out", f"{out} holds rows of other inputs: "
                                     f"{', '.join(changed) or 'the scenario'} changed since its "
                                     "table was started; old and new rows are not mixed: start "
                                     "a new table with --out NEW_DIR, or move this one away "
                                     "(it is left as it is)")


def _extends(old, new: list[str], row_keys: tuple[str, ...]) -> bool:
    """``new`` is ``old`` with some of ``row_keys`` added (in any place)."""
    if not isinstance(old, list) or old == new:
        return False
    added = [c for c in new if c not in old]
    return [c for c in new if c in old] == old and all(c in row_keys for c in added)


def sanitize_row(row: dict) -> dict:
    """JSON-safe row: numpy scalars to Python, non-finite floats to None."""
    out = {}
    for k, v in row.items():
        if isinstance(v, np.generic):
            v = v.item()
        if isinstance(v, float) and not math.isfinite(v):
            v = None
        out[k] = v
    return out
