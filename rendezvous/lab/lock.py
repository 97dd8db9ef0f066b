"""One writer per results folder: an exclusive lock held for the whole sweep.

``DIR/.lock`` is locked with ``fcntl.flock`` (exclusive, non-blocking) and holds
the holder's pid, host and start time. The kernel releases the lock when the
holder dies, however it dies, so a lock file left by a dead process is simply
taken over; a live holder makes a second sweep on the folder fail at once with
:class:`FolderLockedError` (exit 2) naming its pid. Where ``fcntl`` does not
exist (Windows) the file is created exclusively instead, and a file whose pid
no longer runs on this host is taken over.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import time
from collections.abc import Iterator
from pathlib import Path

from ..errors import RendezvousError

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None

__all__ = ["LOCK_FILE", "FolderLockedError", "folder_lock", "lock_holder"]

LOCK_FILE = ".lock"


class FolderLockedError(RendezvousError):
    """Another live process writes to this results folder (the message names it)."""


def lock_holder(folder: Path | str) -> dict | None:
    """What the lock file of ``folder`` says (pid, host, since), or None."""
    try:
        info = json.loads((Path(folder) / LOCK_FILE).read_text())
    except (OSError, ValueError):
        return None
    return info if isinstance(info, dict) else None


def _describe(info: dict | None) -> str:
    if not info:
        return "another process"
    since = info.get("since")
    when = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(since)) if since else "?"
    return f"pid {info.get('pid')} on {info.get('host')} (since {when}: {info.get('command')})"


def _alive(pid) -> bool:
    try:
        os.kill(int(pid), 0)
    except (ProcessLookupError, ValueError, TypeError):
        return False
    except PermissionError:
        return True
    return True


@contextlib.contextmanager
def folder_lock(folder: Path | str, *, command: str = "sweep") -> Iterator[None]:
    """Hold the exclusive lock of ``folder`` for the block.

    Raises:
      FolderLockedError: a live process holds it (the message names its pid and host).
    """
    folder = Path(folder)
    path = folder / LOCK_FILE
    me = json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "since": time.time(),
                     "command": command}) + "\n"
    if fcntl is None:  # pragma: no cover - not POSIX
        info = lock_holder(folder)
        if info and info.get("host") == socket.gethostname() and _alive(info.get("pid")):
            raise FolderLockedError(f"{folder}: {_describe(info)} writes to this results "
                                    "folder; wait for it or stop it (one sweep per folder)")
        path.write_text(me)
        try:
            yield
        finally:
            with contextlib.suppress(OSError):
                path.unlink()
        return
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise FolderLockedError(
                f"{folder}: {_describe(lock_holder(folder))} writes to this results folder; "
                "wait for it or stop it (one sweep per folder)") from None
        os.ftruncate(fd, 0)
        os.write(fd, me.encode())
        os.fsync(fd)
        yield
    finally:
        os.close(fd)  # releases the lock; the file stays (its content is only a note)
