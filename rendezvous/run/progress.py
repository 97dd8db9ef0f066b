"""Progress bars: a tqdm bar on a terminal, a line now and then in a log.

:func:`progress_bar` is the one maker of the bars of ``run``, ``video``, ``sweep``
and ``compare``. On a terminal it is a tqdm bar; when stderr is not a terminal (a
log file, CI, a pipe) carriage-return updates would fill the log (68 KB in the
demo's), so it writes one plain line at most every :data:`LOG_EVERY_S` seconds,
and nothing for a task shorter than that.

The first control step of a process compiles the numba kernels unless numba's
disk cache holds them: once per installation and version (the cache lives next
to the package's files, or in ``NUMBA_CACHE_DIR``), measured at about 35 s on 2
idle cores and 50-60 s on a busy or fresh machine. A bar started before that step
would show 0 % with an ETA of hours; so the bar of a run appears after the first
step, and when numba starts compiling before it (numba's ``numba:compile`` event:
a real compile, not a load from the cache) one line says so
(:data:`COMPILE_NOTICE`).
"""

from __future__ import annotations

import sys
import time

__all__ = ["RunProgress", "COMPILE_NOTICE", "LOG_EVERY_S", "LineProgress", "progress_bar"]

COMPILE_NOTICE = ("rendezvous: compiling kernels, once per installation (about 35 s on 2 idle "
                  "cores, up to a minute on a busy machine) ...")
LOG_EVERY_S = 30.0
"""Seconds between the lines of a bar whose stderr is not a terminal."""


class LineProgress:
    """The bar of a log: ``desc: k/total unit (p %), t s`` at most every ``every_s``
    seconds, and a last line at :meth:`close` when any line was written (and the count
    moved since).

    The subset of tqdm's interface the package uses: :meth:`update`,
    :meth:`set_description`, :meth:`close`, ``n``, ``total``.
    """

    def __init__(self, *, total: int, desc: str, unit: str, initial: int = 0,
                 every_s: float = LOG_EVERY_S, file=None):
        self.total = int(total)
        self.n = int(initial)
        self.desc = desc
        self.unit = unit
        self.every_s = float(every_s)
        self.file = file
        self._t0 = self._last = time.monotonic()
        self._wrote: int | None = None
        self._closed = False

    def _line(self, now: float) -> None:
        pct = f" ({100.0 * self.n / self.total:.0f} %)" if self.total else ""
        print(f"{self.desc}: {self.n}/{self.total} {self.unit}s{pct}, {now - self._t0:.0f} s",
              file=self.file or sys.stderr, flush=True)
        self._last = now
        self._wrote = self.n  # what the last line said

    def update(self, n: int = 1) -> None:
        self.n += int(n)
        now = time.monotonic()
        if now - self._last >= self.every_s:
            self._line(now)

    def set_description(self, desc: str, refresh: bool = True) -> None:
        self.desc = desc

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            if self._wrote is not None and self._wrote != self.n:
                self._line(time.monotonic())


def progress_bar(*, total: int, desc: str, unit: str, initial: int = 0, leave: bool = True,
                 dynamic_ncols: bool = False):
    """A tqdm bar when stderr is a terminal, else a :class:`LineProgress`."""
    stream = sys.stderr
    if getattr(stream, "isatty", lambda: False)():
        from tqdm import tqdm

        return tqdm(total=total, initial=initial, unit=unit, desc=desc, leave=leave,
                    dynamic_ncols=dynamic_ncols)
    return LineProgress(total=total, desc=desc, unit=unit, initial=initial)


def _compile_notice():
    """A numba event listener that prints :data:`COMPILE_NOTICE` at the first compile."""
    from numba.core import event

    class CompileNotice(event.Listener):
        said = False

        def on_start(self, ev) -> None:
            if not self.said:
                self.said = True
                print(COMPILE_NOTICE, file=sys.stderr, flush=True)

        def on_end(self, ev) -> None:
            pass

    return CompileNotice()


class RunProgress:
    """A bar (:func:`progress_bar`) over ``total`` control steps, made at the first
    :meth:`update`.

    Args:
      total: control steps of the run.
      desc: the bar's label.
    """

    def __init__(self, *, total: int, desc: str):
        self.total = int(total)
        self.desc = desc
        self.bar = None
        self._notice = None
        try:
            from numba.core import event

            self._notice = _compile_notice()
            event.register("numba:compile", self._notice)
        except (ImportError, AttributeError, ValueError):  # pragma: no cover - other numba
            self._notice = None

    def _stop_notice(self) -> None:
        if self._notice is not None:
            from numba.core import event

            event.unregister("numba:compile", self._notice)
            self._notice = None

    def update(self, n: int = 1) -> None:
        if self.bar is None:
            self._stop_notice()
            self.bar = progress_bar(total=self.total, unit="step", desc=self.desc, leave=False)
        self.bar.update(n)

    def close(self) -> None:
        self._stop_notice()
        if self.bar is not None:
            self.bar.close()
