"""The package's one atomic file writer: a temporary file beside the target, then a rename.

A crash leaves the last complete file, never a truncated one. Files get the usual
modes (0666 less the process's umask; ``mkstemp`` alone makes 0600).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

__all__ = ["UMASK", "atomic_write", "atomic_write_bytes", "atomic_write_text"]

UMASK = os.umask(0o022)
os.umask(UMASK)
"""The process's umask (read once at import): staged folders and atomic files get the
usual modes (mkdtemp and mkstemp make 0700 / 0600)."""


def atomic_write(path: Path | str, write: Callable, *, fsync: bool = False) -> None:
    """Write ``path`` atomically: ``write(f)`` fills a temporary binary file beside it,
    which is then renamed over ``path`` (with ``fsync``, flushed to disk first)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            if fsync:
                f.flush()
                os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~UMASK)  # mkstemp makes 0600; a file gets the usual mode
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: Path | str, data: bytes, *, fsync: bool = False) -> None:
    """Write ``data`` to ``path`` atomically (temporary file in the same folder, then rename)."""
    atomic_write(path, lambda f: f.write(data), fsync=fsync)


def atomic_write_text(path: Path | str, text: str, *, fsync: bool = False) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"), fsync=fsync)
