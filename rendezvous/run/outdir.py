"""Output folders: one kind of output per folder, written as a whole.

The one convention of every command that writes a folder (``run``, ``figures``,
``compare``, ``compare-backends``, ``sweep``; ``video`` writes a file):

* a folder that does not exist, or is empty, is used;
* a folder that holds output of the same kind is **replaced as a whole**
  (``run``, ``figures``, ``compare``, ``compare-backends``): the new output is
  built in a hidden sibling (``.NAME.staging-PID-XXXX``) and swapped in with one
  rename (``renameat2(RENAME_EXCHANGE)`` on Linux, else two renames), so at
  every instant the folder holds the previous output or the new one, never a
  mix; a ``sweep`` folder is **resumed** instead (rendezvous.lab.sweep);
* a folder that holds anything else (another kind of output, or files that
  rendezvous did not write) is **refused** with an :class:`OutputError` (exit
  2) and left untouched.

The kind of a folder is read from the file that marks it (:data:`KIND_MARKERS`);
a figures folder is one that holds only the figure files (rendezvous.viz.figures).
The staging sibling is made before any work starts, so an output location that
cannot be written is reported at once, not after the simulation. A staging
sibling left by a killed process is removed by the next writer of that folder.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import re
import shutil
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from ..errors import OutputError
from .interrupt import signals_deferred

__all__ = ["UMASK", "KIND_MARKERS", "OutputError", "output_kind", "check_output_dir", "staged_dir",
           "StagedDir", "check_output_file"]

KIND_MARKERS: dict[str, tuple[str, ...]] = {
    "run": ("run.json", "trajectory.npz"),
    "sweep": ("sweep.json", "results.jsonl", ".lock"),
    "compare": ("episodes.csv",),
    "compare-backends": ("report.json",),
}
"""Output kinds and the files that mark a folder as one (any of them)."""

UMASK = os.umask(0o022)
os.umask(UMASK)
"""The process's umask (read once at import): staged folders and atomic files get the
usual modes (mkdtemp and mkstemp make 0700 / 0600)."""

_STAGING = re.compile(r"^\.(?P<name>.+)\.(?:staging|old)-(?P<pid>\d+)-[A-Za-z0-9_]+$")


def _describe(path: Path) -> str:
    entries = sorted(p.name for p in path.iterdir())
    shown = ", ".join(entries[:4]) + (", ..." if len(entries) > 4 else "")
    return f"{len(entries)} entries: {shown}"


def output_kind(path: Path | str) -> str | None:
    """The kind of output ``path`` holds: a key of :data:`KIND_MARKERS`, ``"other"``
    (files rendezvous did not write, or a file), or None (missing or empty)."""
    path = Path(path)
    if not path.exists():
        return None
    if not path.is_dir():
        return "other"
    names = {p.name for p in path.iterdir()}
    if not names:
        return None
    for kind, markers in KIND_MARKERS.items():
        if names.intersection(markers):
            return kind
    return "other"


def check_output_dir(path: Path | str, kind: str, *, flag: str = "--out",
                     owned: bool = False) -> Path:
    """Check that ``path`` may receive output of ``kind`` (module docstring).

    Args:
      path: the folder.
      kind: a key of :data:`KIND_MARKERS`.
      flag: how the user named the folder (for the message).
      owned: the folder belongs to this output whatever it holds (a run's own
        ``figures/``): only "not a folder" is refused.

    Raises:
      OutputError: a file, or a folder of another kind (the message names what it holds).
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{flag} {path}: is a file, not a folder")
    if path.is_dir() and os.path.ismount(path):
        raise OutputError(f"{flag} {path}: is a mount point, which cannot be swapped out as a "
                          "whole; give a folder inside it")
    found = output_kind(path)
    if found is None or found == kind or owned:
        return path
    what = (f"the output of `rendezvous {found}`" if found != "other"
            else f"files rendezvous did not write ({_describe(path)})")
    raise OutputError(f"{flag} {path}: holds {what}, not a {kind} folder; give a new or "
                      f"empty folder (nothing was changed)")


def _why_not_writable(path: Path, e: OSError) -> str:
    """A short reason why ``path`` (or its folder) cannot be written."""
    for up in [path, *path.parents]:
        if up.exists():
            if not up.is_dir():
                return f"cannot be written ({up} is a file, not a folder)"
            break
    return f"cannot be written ({e.strerror or type(e).__name__}: {e.filename or path})"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _remove_stale_siblings(out: Path) -> None:
    """Remove staging siblings of ``out`` left by processes that no longer exist."""
    try:
        siblings = list(out.parent.iterdir())
    except OSError:
        return
    for p in siblings:
        m = _STAGING.match(p.name)
        if m and m["name"] == out.name and not _pid_alive(int(m["pid"])):
            shutil.rmtree(p, ignore_errors=True)


def _libc_renameat2():
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError, TypeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


_RENAMEAT2 = _libc_renameat2()
_AT_FDCWD = -100
_RENAME_EXCHANGE = 2


def _exchange(a: Path, b: Path) -> bool:
    """Swap two existing paths in one system call; False where the system cannot."""
    if _RENAMEAT2 is None:
        return False
    if _RENAMEAT2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _swap_in(stage: Path, out: Path) -> None:
    """Put the folder ``stage`` at ``out`` (replacing a folder there); remove the old one."""
    with signals_deferred():
        if out.is_dir():
            if _exchange(stage, out):
                old = stage  # now holds the previous folder
            else:
                old = stage.with_name(stage.name.replace(".staging-", ".old-", 1))
                os.rename(out, old)
                os.rename(stage, out)
        else:
            os.rename(stage, out)
            old = None
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


class StagedDir:
    """A folder built beside its destination and swapped in as a whole.

    Attributes:
      out: the destination. path: the staging folder (write the output here).
    """

    def __init__(self, out: Path | str, *, kind: str, flag: str = "--out", owned: bool = False):
        out = Path(out)
        if out.is_symlink():
            out = out.resolve()
        check_output_dir(out, kind, flag=flag, owned=owned)
        self.out = out
        self.kind = kind
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            _remove_stale_siblings(out)
            self.path = Path(tempfile.mkdtemp(prefix=f".{out.name}.staging-{os.getpid()}-",
                                              dir=out.parent))
            os.chmod(self.path, 0o777 & ~UMASK)  # mkdtemp makes 0700
        except OSError as e:
            raise OutputError(f"{flag} {out}: {_why_not_writable(out, e)}") from None
        self.done = False

    def commit(self) -> Path:
        """Swap the staging folder in at ``out``; returns ``out``."""
        if not self.done:
            check_output_dir(self.out, self.kind, owned=True)
            try:
                _swap_in(self.path, self.out)
            except OSError as e:
                self.done = True  # keep the new output, under a name no cleanup removes
                kept = self.out.with_name(f"{self.out.name}.new-{time.strftime('%Y%m%d-%H%M%S')}")
                try:
                    os.rename(self.path, kept)
                except OSError:
                    kept = self.path
                raise OutputError(f"{self.out}: cannot be replaced ({e.strerror}); the "
                                  f"previous content is unchanged and the new output is in "
                                  f"{kept}") from None
            self.done = True
        return self.out

    def discard(self) -> None:
        """Remove the staging folder (``out`` is left as it was)."""
        if not self.done:
            shutil.rmtree(self.path, ignore_errors=True)
            self.done = True


@contextlib.contextmanager
def staged_dir(out: Path | str, *, kind: str, flag: str = "--out",
               owned: bool = False) -> Iterator[StagedDir]:
    """Build output of ``kind`` for the folder ``out`` (see :class:`StagedDir`).

    The staging folder is made on entry (so an unusable ``out`` raises
    :class:`OutputError` before any work); leaving the block normally swaps it
    in, an exception (KeyboardInterrupt included) removes it and leaves ``out``
    as it was.
    """
    stage = StagedDir(out, kind=kind, flag=flag, owned=owned)
    try:
        yield stage
    except BaseException:
        stage.discard()
        raise
    stage.commit()


def check_output_file(path: Path | str, *, flag: str = "--out") -> Path:
    """Check that the file ``path`` can be written (its folder is made, a probe file
    is created and removed) and is not a folder; raises :class:`OutputError`."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{flag} {path}: is a folder; give a file name")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".probe", dir=path.parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise OutputError(f"{flag} {path}: {_why_not_writable(path, e)}") from None
    return path
