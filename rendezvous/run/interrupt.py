"""Signals during a run: SIGINT and SIGTERM end the loop cleanly instead of killing it.

Inside :func:`catch_stop_signals` (entered by :func:`rendezvous.run.loop.run`
around building the plant, the loop and writing the run directory) the first
SIGINT or SIGTERM only sets a flag; :func:`rendezvous.run.loop.simulate` reads
it once per control step (:func:`stop_requested`) and ends the loop there, so
what was recorded is written and ``run.json`` says ``status: "interrupted"``. A
second signal abandons the run at once (:class:`rendezvous.errors.Interrupted`
is raised where the program is; the run directory is then not written and the
previous content of the folder stays as it was).

:func:`signals_held` holds every signal back (its handlers only note them) for
the few system calls that swap a finished folder into place
(:mod:`rendezvous.run.outdir`); the folder is then whole, and the command says so
(:attr:`rendezvous.errors.Interrupted.committed`).

Outside both, the process's own handlers apply (the CLI turns SIGTERM into
:class:`~rendezvous.errors.Interrupted` too, so it ends like Ctrl-C). Signal
handlers can only be installed from the main thread; elsewhere these contexts
do nothing.

A signal's exception can be lost on its way up. Python runs a handler at the next
bytecode of the main thread, and inside a compiled kernel that is Python called from
the kernel: numba boxes each returned array through ``_numba_unpickle``. An
exception raised there comes out of the kernel as ``SystemError: ... returned a
result with an exception set``, with the Interrupted as its ``__cause__``; code that
turns errors into results (a sweep's error row) would swallow it and go on.
:func:`raise_on_signal` therefore also notes the signal (:func:`raised_signal`), and
:func:`interrupt_in` finds the interrupt inside such an exception.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

from ..errors import Interrupted

__all__ = ["STOP_SIGNALS", "catch_stop_signals", "signals_held", "stop_requested",
           "raise_on_signal", "raised_signal", "clear_raised_signal", "check_raised_signal",
           "interrupt_in", "StopGuard"]

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)

_state = {"signum": None, "active": 0, "raised": None}


def stop_requested() -> int | None:
    """The signal number that asked the current run to stop, or None."""
    return _state["signum"]


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def raise_on_signal(signum, frame) -> None:
    """A handler that raises :class:`~rendezvous.errors.Interrupted` (the CLI's SIGTERM).

    It notes the signal first (:func:`raised_signal`), for code that must not go on
    when the exception was lost on the way (module docstring).
    """
    _state["raised"] = signum
    raise Interrupted(signum)


def raised_signal() -> int | None:
    """The signal :func:`raise_on_signal` last handled (until :func:`clear_raised_signal`)."""
    return _state["raised"]


def clear_raised_signal() -> None:
    """Forget the signal :func:`raise_on_signal` noted (the CLI, when a command starts and ends)."""
    _state["raised"] = None


def check_raised_signal() -> None:
    """Raise :class:`~rendezvous.errors.Interrupted` if :func:`raise_on_signal` handled a
    signal: between a sweep's runs, where a lost interrupt would let it go on."""
    if _state["raised"] is not None:
        raise Interrupted(_state["raised"])


def interrupt_in(exc: BaseException | None) -> KeyboardInterrupt | None:
    """The KeyboardInterrupt ``exc`` is, or carries in its ``__cause__``/``__context__``
    chain (a signal's exception turned into SystemError by compiled code), or None."""
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ if exc.__cause__ is not None else exc.__context__
    return None


class StopGuard:
    """What :func:`catch_stop_signals` yields: ``signum``, the first stop signal (or None)."""

    @property
    def signum(self) -> int | None:
        return _state["signum"]


@contextlib.contextmanager
def catch_stop_signals() -> Iterator[StopGuard]:
    """The first SIGINT/SIGTERM sets :func:`stop_requested`; a second raises Interrupted.

    Nested uses share the flag; the outermost restores the previous handlers and
    clears it. Yields a :class:`StopGuard` (read ``signum`` inside the block).
    """
    if not _main_thread():
        yield StopGuard()
        return

    def handler(signum, frame):
        if _state["signum"] is None:
            _state["signum"] = signum
            return
        raise Interrupted(signum)

    old = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    outer = _state["active"] == 0
    if outer:
        _state["signum"] = None
    _state["active"] += 1
    for s in STOP_SIGNALS:
        signal.signal(s, handler)
    try:
        yield StopGuard()
    finally:
        _state["active"] -= 1
        for s, h in old.items():
            signal.signal(s, h)
        if outer:
            _state["signum"] = None


@contextlib.contextmanager
def signals_held() -> Iterator[list[int]]:
    """Hold SIGINT/SIGTERM back for the block; yields the list of those that came.

    Inside :func:`catch_stop_signals` a signal held here also sets the stop flag (the
    run in progress ends as if it had come a moment later); the caller decides what
    the others mean.
    """
    noted: list[int] = []
    if not _main_thread():
        yield noted
        return

    def handler(signum, frame):
        noted.append(signum)

    old = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    for s in STOP_SIGNALS:
        signal.signal(s, handler)
    try:
        yield noted
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if noted and _state["active"] and _state["signum"] is None:
            _state["signum"] = noted[0]
    if _state["active"]:
        noted.clear()  # the run's guard has it
