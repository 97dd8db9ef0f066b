"""Output folders: one kind of output per folder, written as a whole, owned by its manifest.

The one convention of every command that writes a folder (``run``, ``figures``,
``compare``, ``compare-backends``; ``sweep`` resumes its folder in place,
rendezvous.lab.table):

* the output location is resolved and checked before any work starts
  (:func:`rendezvous.run.manifest.check_location`: no symbolic link, not the
  current folder or one holding it, not inside another output but in its slots);
* a folder that does not exist, or is empty, is used;
* a folder whose manifest proves it holds output of the same kind, and nothing
  else, is **replaced as a whole**: the new output is built in a hidden sibling
  (``.NAME.staging-PID-XXXX``), its manifest is written last, and it is swapped in
  with one rename (``renameat2(RENAME_EXCHANGE)`` on Linux, else two renames), so
  at every instant the folder holds the previous output or the new one, never a
  mix. What the previous output held that was drawn from it (a run's ``figures/``
  and videos) goes with it: :attr:`StagedDir.dropped` names it;
* anything else is **refused** (:class:`~rendezvous.errors.OwnershipError`, exit 2)
  and left untouched (rendezvous.run.manifest: what rendezvous can prove it wrote).

The staging sibling is made before any work starts, so an output location that
cannot be written is reported at once, not after the simulation; every failure
(an error, a fault, Ctrl-C, SIGTERM) removes it. A staging sibling left by a
killed process (its note names a pid that is gone) is removed by the next writer
of that folder.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import json
import os
import re
import shutil
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from ..errors import Interrupted, OutputError, OwnershipError
from .atomic import UMASK
from .interrupt import signals_held
from .manifest import (
    STAGING_NOTE,
    check_location,
    check_owned,
    is_our_staging,
    scan_entries,
    update_manifest,
    write_manifest,
)

__all__ = ["UMASK", "OutputError", "staged_dir", "StagedDir", "check_output_file",
           "path_name"]


def path_name(text: str, *, default: str = "unnamed") -> str:
    """``text`` (a name from a spec or a scenario) as one safe file name: every run of
    characters outside ``A-Z a-z 0-9 . _ -`` becomes ``_``, leading dots and dashes go
    (no ``..``, no hidden name, no option), at most 100 characters."""
    name = re.sub(r"[^A-Za-z0-9._-]+", "_", str(text)).lstrip(".-_")[:100].rstrip(".")
    return name or default


def _why_not_writable(path: Path, e: OSError) -> str:
    """A short reason why ``path`` (or its folder) cannot be written."""
    for up in [path, *path.parents]:
        if up.exists():
            if not up.is_dir():
                return f"cannot be written ({up} is a file, not a folder)"
            break
    return f"cannot be written ({e.strerror or type(e).__name__}: {e.filename or path})"


def _remove_stale_siblings(out: Path) -> None:
    """Remove staging siblings of ``out`` left by processes that no longer exist."""
    try:
        siblings = list(out.parent.iterdir())
    except OSError:
        return
    for p in siblings:
        if p.name.startswith(f".{out.name}.") and is_our_staging(p, dead_only=True):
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


def _swap_in(stage: Path, out: Path) -> int | None:
    """Put the folder ``stage`` at ``out`` (replacing a folder there); remove the old one.

    SIGINT/SIGTERM are held back meanwhile; returns the first one that came (None)."""
    with signals_held() as noted:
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
    return noted[0] if noted else None


class StagedDir:
    """A folder built beside its destination and swapped in as a whole.

    Attributes:
      out: the destination (resolved). path: the staging folder (write the output here).
      previous: the manifest of what ``out`` held (None: nothing).
      dropped: after :meth:`commit`, the entries of the previous output drawn from it
        (``figures/``, videos) that the new one replaced, by name.
    """

    def __init__(self, out: Path | str, *, kind: str, flag: str = "--out"):
        self.out = check_location(out, kind, flag=flag)
        self.previous = check_owned(self.out, (kind,), flag=flag, shown=out)
        self.kind, self.flag, self.given = kind, flag, out
        self.dropped: tuple[str, ...] = ()
        self.path = None
        try:
            self.out.parent.mkdir(parents=True, exist_ok=True)
            _remove_stale_siblings(self.out)
            self.path = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.staging-{os.getpid()}-",
                                              dir=self.out.parent))
            os.chmod(self.path, 0o777 & ~UMASK)  # mkdtemp makes 0700
            (self.path / STAGING_NOTE).write_text(json.dumps({"pid": os.getpid()}) + "\n")
        except OSError as e:
            if self.path is not None:
                shutil.rmtree(self.path, ignore_errors=True)
            raise OutputError(f"{flag} {out}: {_why_not_writable(self.out, e)}") from None
        self.done = False

    def register_in_owner(self) -> None:
        """List this output in the manifest of the output it is a slot of (a run's
        ``figures/``), before it is swapped in, so the owner stays provably whole."""
        from .manifest import nearest_owner

        owner = nearest_owner(self.out)
        if owner is None or owner.folder != self.out.parent:
            return
        name = self.out.name
        update_manifest(owner.folder, lambda entries: entries.__setitem__(
            name, {"path": name, "kind": "dir", "holds": self.kind}), kind=owner.kind)

    def commit(self) -> Path:
        """Write the manifest, then swap the staging folder in at ``out``; returns ``out``.

        Raises:
          Interrupted: SIGINT/SIGTERM came while it was swapped in; it was, whole
            (``committed`` is ``out``).
          OutputError: ``out`` changed meanwhile (the new output is kept beside it,
            named in the message) or cannot be replaced.
        """
        if self.done:
            return self.out
        try:  # before the swap, a failure leaves nothing behind
            os.unlink(self.path / STAGING_NOTE)
            write_manifest(self.path, self.kind, scan_entries(self.path))
        except BaseException:
            self.discard()
            raise
        try:
            current = check_owned(self.out, (self.kind,), flag=self.flag, shown=self.given)
            self.register_in_owner()
            signum = _swap_in(self.path, self.out)
        except OSError as e:
            self.done = True  # keep the new output, under a name no cleanup removes
            kept = self.out.with_name(f"{self.out.name}.new-{time.strftime('%Y%m%d-%H%M%S')}")
            try:
                os.rename(self.path, kept)
            except OSError:
                kept = self.path
            if isinstance(e, OwnershipError):
                raise OwnershipError(f"{e} (it changed while the output was made; the new "
                                     f"output is in {kept})") from None
            raise OutputError(f"{self.out}: cannot be replaced ({e.strerror}); the "
                              f"previous content is unchanged and the new output is in "
                              f"{kept}") from None
        self.done = True
        if current is not None:
            new = set(os.listdir(self.out))
            self.dropped = tuple(n for n in current.derived() if n.rstrip("/") not in new)
        if signum is not None:
            raise Interrupted(signum, committed=self.out)
        return self.out

    def discard(self) -> None:
        """Remove the staging folder (``out`` is left as it was)."""
        if not self.done:
            shutil.rmtree(self.path, ignore_errors=True)
            self.done = True


@contextlib.contextmanager
def staged_dir(out: Path | str, *, kind: str, flag: str = "--out") -> Iterator[StagedDir]:
    """Build output of ``kind`` for the folder ``out`` (see :class:`StagedDir`).

    The staging folder is made on entry (so an unusable ``out`` raises
    :class:`OutputError` before any work); leaving the block normally swaps it
    in, an exception (KeyboardInterrupt included) removes it and leaves ``out``
    as it was.
    """
    stage = StagedDir(out, kind=kind, flag=flag)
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
