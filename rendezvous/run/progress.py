"""The progress bar of a run, honest from its first step.

The first control step of a process compiles the numba kernels unless numba's
disk cache holds them (about 10 s, once per machine and version). A bar started
before that step would show 0 % with an ETA of hours; so the bar appears after
the first step, and when numba starts compiling before it (numba's
``numba:compile`` event: a real compile, not a load from the cache) one line
says so (:data:`COMPILE_NOTICE`).
"""

from __future__ import annotations

import sys

__all__ = ["RunProgress", "COMPILE_NOTICE"]

COMPILE_NOTICE = "rendezvous: compiling kernels (once per machine, about 10 s) ..."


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
    """A tqdm bar over ``total`` control steps, created at the first :meth:`update`.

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
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, unit="step", desc=self.desc, leave=False)
        self.bar.update(n)

    def close(self) -> None:
        self._stop_notice()
        if self.bar is not None:
            self.bar.close()
