"""The limits every long or large input is checked against before anything is built.

Sizes that the other layers check with their own figures (a run's steps and
recording: ``rendezvous.run.backends.RUN_LIMITS``; a sweep's runs, a video's
frames) name their limit in their own messages; this module holds the limits
that several layers share, and the checks of them. Every check raises an error
of the package's family (:mod:`rendezvous.errors`) naming the field as the user
wrote it, the size found and the limit (docs/reference/run-contract.md, Sizes).
No numpy, no MuJoCo: any layer may import it.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from .errors import OutputError, ScenarioError

__all__ = ["MAX_DEPTH", "MAX_DOCUMENT_BYTES", "MAX_NAME_CHARS", "MAX_FILE_NAME_BYTES",
           "MAX_PATH_BYTES", "WORKERS_PER_CPU", "MAX_JOBS", "check_depth", "check_name",
           "check_path_length", "check_workers", "max_workers", "cpu_count", "read_at_most",
           "warn_above_cpus"]

MAX_DEPTH = 32
"""How deep tables and arrays may nest in a scenario, a sweep spec or a ``--set`` value,
and how many parts a ``--set`` key path may have (the shipped files nest 4 deep)."""

MAX_DOCUMENT_BYTES = 256 * 2**20
"""The largest scenario or sweep spec file read, bytes (a resolved 100,000-robot scenario
is about 15 MB)."""

MAX_NAME_CHARS = 128
"""The longest ``name`` of a scenario or a sweep (it names the default output folder)."""

MAX_FILE_NAME_BYTES = 200
"""The longest last part of an output path, bytes (UTF-8): Linux allows 255 for a file
name, and the staging folder of an output (``.NAME.staging-PID-XXXXXXXX``) adds 26."""

MAX_PATH_BYTES = 4000
"""The longest output path, bytes (Linux's PATH_MAX is 4096)."""

WORKERS_PER_CPU = 4
"""``--workers`` / ``--jobs`` at most this many times the CPUs of this machine (a
warning above the CPU count: the jobs share the cores)."""

MAX_JOBS = 100_000
"""The most runs of a sweep, and episodes x policies of a comparison."""


def check_depth(value, field: str, *, limit: int = MAX_DEPTH) -> None:
    """Refuse a document (dicts and lists) nested deeper than ``limit`` (no recursion:
    a document of any depth is measured in constant stack).

    Raises:
      ScenarioError: naming ``field`` (and the dotted path of the first deep part).
    """
    stack = [(value, 0, None)]  # (node, depth, (parent's chain, key) or None)
    while stack:
        node, depth, chain = stack.pop()
        if depth > limit:
            keys = []
            while chain is not None:
                chain, key = chain
                keys.append(key)
            path = "".join(k if k.startswith("[") else f".{k}" for k in reversed(keys))
            where = f"{field}{path}" if field else path.lstrip(".")
            shown = where if len(where) <= 80 else where[:77] + "..."
            raise ScenarioError(shown, f"nested more than {limit} levels deep (tables and "
                                       f"arrays; the limit is rendezvous.limits.MAX_DEPTH)")
        if isinstance(node, dict):
            stack.extend((v, depth + 1, (chain, str(k))) for k, v in node.items())
        elif isinstance(node, list | tuple):
            stack.extend((v, depth + 1, (chain, f"[{i}]")) for i, v in enumerate(node))


def read_at_most(path, limit: int) -> bytes | None:
    """The bytes of the file ``path``, or None when it holds more than ``limit`` (read in
    pieces: a FIFO or ``/dev/zero`` stops at the limit, and nothing of ``limit``'s size is
    allocated up front).

    Raises:
      OSError: the file cannot be opened or read.
    """
    with open(path, "rb") as f:
        if os.fstat(f.fileno()).st_size > limit:  # (0 for a FIFO or a device)
            return None
        chunks, total = [], 0
        while total <= limit:
            chunk = f.read(min(2**20, limit + 1 - total))
            if not chunk:
                return b"".join(chunks)
            chunks.append(chunk)
            total += len(chunk)
    return None


def check_name(value: str, field: str) -> str:
    """A ``name`` of at most :data:`MAX_NAME_CHARS` characters."""
    if len(value) > MAX_NAME_CHARS:
        raise ScenarioError(field, f"must be at most {MAX_NAME_CHARS} characters (it names "
                                   f"the default output folder), got {len(value):,}")
    return value


def check_path_length(path, flag: str, *, source: str | None = None) -> Path:
    """Refuse an output path the file system cannot hold: a last part longer than
    :data:`MAX_FILE_NAME_BYTES`, any part longer than 255 bytes, or more than
    :data:`MAX_PATH_BYTES` in all (UTF-8).

    Args:
      path: the output path.
      flag: what the user wrote it as (``--out``).
      source: where a default path's name came from (``"the scenario's name"``).

    Raises:
      OutputError: naming ``flag`` (and ``source``) and the limit.
    """
    path = Path(path)
    text = os.fsencode(path)
    what = flag if source is None else f"{flag} (default, from {source})"
    if len(text) > MAX_PATH_BYTES:
        raise OutputError(f"{what}: the path is {len(text):,} bytes; at most {MAX_PATH_BYTES:,}")
    parts = path.parts
    for k, part in enumerate(parts):
        size = len(os.fsencode(part))
        most = MAX_FILE_NAME_BYTES if k == len(parts) - 1 else 255
        if size > most:
            shown = part if len(part) <= 40 else part[:37] + "..."
            raise OutputError(f"{what}: the name {shown!r} is {size:,} bytes; at most {most} "
                              f"for {'the last part' if most != 255 else 'a folder'} of the path")
    return path


def cpu_count() -> int:
    """The CPUs of this machine (``os.cpu_count()``, the default number of workers)."""
    return max(1, os.cpu_count() or 1)


def max_workers() -> int:
    """The most worker processes (or threads) a command may start: :data:`WORKERS_PER_CPU`
    x :func:`cpu_count`."""
    return WORKERS_PER_CPU * cpu_count()


def warn_above_cpus(workers: int, what: str = "workers") -> None:
    """One line on stderr when ``workers`` exceeds this machine's CPUs (they share them)."""
    cpus = cpu_count()
    if workers > cpus:
        print(f"rendezvous: warning: {workers} {what} on {cpus} CPU{'s' if cpus != 1 else ''}: "
              f"they share the cores (each job runs about {workers / cpus:.1f}x slower)",
              file=sys.stderr)


def check_workers(value, field: str = "workers") -> int:
    """An integer in [1, :func:`max_workers`].

    Raises:
      ScenarioError: naming ``field`` and the range (with the CPU count it comes from).
    """
    most = max_workers()
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= most:
        raise ScenarioError(field, f"must be an integer in [1, {most}] ({WORKERS_PER_CPU} x "
                                   f"the {cpu_count()} CPUs of this machine), got {value!r}")
    return value
