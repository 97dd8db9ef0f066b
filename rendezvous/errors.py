"""One exception family for the whole package.

Every error a user can cause derives from :class:`RendezvousError`; the CLI
prints its message without a traceback. Messages name the offending field and
the valid range or the valid names.
"""

from __future__ import annotations

import numbers
from collections.abc import Iterable

DISTRIBUTION = "rendezvous-lab"
"""The distribution's name (the package index's ``rendezvous`` is an unrelated project)."""


def install_hint(extra: str) -> str:
    """How to install the optional ``extra``, from the clone or a built wheel (never the
    bare name ``rendezvous`` from the package index, which is someone else's)."""
    return (f"install the '{extra}' extra of {DISTRIBUTION}: pip install -e '.[{extra}]' in "
            f"the clone, or pip install 'WHEEL[{extra}]' with the wheel built from it")


class RendezvousError(Exception):
    """Base class of every error raised on purpose by ``rendezvous``."""


class ScenarioError(RendezvousError, ValueError):
    """A scenario file or override is invalid.

    Attributes:
      field: dotted path of the offending field, e.g. ``"robots[2].x_m"``.
      message: what is wrong with it (the text after the field's name and a colon).
    """

    def __init__(self, field: str, message: str):
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}")


class UnknownNameError(RendezvousError, KeyError):
    """A name (scenario, backend, camera, policy, ...) is not one of the valid ones."""

    def __init__(self, kind: str, name: str, valid: Iterable[str]):
        self.kind = kind
        self.name = name
        self.valid = sorted(valid)
        super().__init__(f"unknown {kind} {name!r}; valid: {', '.join(self.valid)}")

    def __str__(self) -> str:  # KeyError would quote the message
        return self.args[0]


class AssumptionError(ScenarioError):
    """A precondition of the paper's analysis does not hold (e.g. Assumption 1)."""


class SimulationError(RendezvousError, RuntimeError):
    """A fault during a run (NaN state, MuJoCo warning).

    Attributes:
      time_s: simulated time at which the fault was detected.
      run_dir: directory holding what was recorded up to the fault, if any.
    """

    def __init__(self, message: str, *, time_s: float, run_dir=None):
        self.time_s = float(time_s)
        self.run_dir = run_dir
        super().__init__(f"t = {self.time_s:.4f} s: {message}")


class RenderError(RendezvousError, RuntimeError):
    """Off-screen rendering is not available or failed."""


class OutputError(RendezvousError, OSError):
    """An output location that cannot be used: not writable, a file where a folder is
    wanted, or a folder that holds another kind of output (the message names it)."""


class OwnershipError(OutputError):
    """An output location holding something rendezvous cannot prove it wrote: a file
    its folder's manifest does not list, a file changed since, a symbolic link, a
    manifest that is not valid, or a folder with no manifest that is not empty
    (rendezvous.run.manifest). Nothing was changed; the message names the first one."""


class ClusterLost(RendezvousError, RuntimeError):
    """The cluster that jobs ran on stopped answering, or failed, while they were in flight.

    Not a fault of the input: the CLI exits 1 (what finished is kept: a sweep's rows),
    and the same command, on this cluster or another engine, goes on.

    Attributes:
      address: the cluster's address.
    """

    def __init__(self, address: str, message: str):
        self.address = str(address)
        super().__init__(message)


class Interrupted(KeyboardInterrupt):
    """A run or a command ended by a signal (SIGINT, SIGTERM).

    A subclass of KeyboardInterrupt, so code that cleans up on Ctrl-C cleans up
    on SIGTERM too. The CLI exits with ``exit_code`` (128 + the signal number:
    130 for SIGINT, 143 for SIGTERM).

    Attributes:
      signum: the signal number.
      time_s: simulated time the run reached, s (None outside a run).
      run_dir: the directory holding what was recorded, if any.
      committed: the output folder the signal came too late to stop: it holds the
        complete new output (the signal arrived while it was being committed).
      status: with ``committed`` a run's, its ``run.json`` status (``ok``, ``fault``).
    """

    def __init__(self, signum: int, *, time_s: float | None = None, run_dir=None,
                 committed=None, status: str | None = None):
        self.signum = int(signum)
        self.time_s = None if time_s is None else float(time_s)
        self.run_dir = run_dir
        self.committed = committed
        self.status = status
        super().__init__(self.message)

    @property
    def signal_name(self) -> str:
        import signal

        try:
            return signal.Signals(self.signum).name
        except ValueError:
            return f"signal {self.signum}"

    @property
    def exit_code(self) -> int:
        return 128 + self.signum

    @property
    def message(self) -> str:
        at = "" if self.time_s is None else f" at t = {self.time_s:.4f} s"
        return f"interrupted by {self.signal_name}{at}"

    def __str__(self) -> str:
        return self.message


def number_text(x) -> str:
    """``x`` as an error message shows it: ``f"{x:g}"`` where that reads back as the same
    number, else the shortest text that does (``repr``), so that "got 10" never stands for
    10.000000000000002 beside a bound of 10; an integer too large for a float is shown by
    its length."""
    try:
        f = float(x)
    except OverflowError:  # an int beyond the largest float
        return f"an integer of {_digits(x)} digits"
    s = f"{x:g}"
    return s if float(s) == x else repr(f)


def _digits(x: int) -> int:
    """The decimal digits of ``x`` without printing it (Python refuses to print integers
    of more than 4,300 digits): bit_length() log10(2), corrected by one comparison."""
    n = abs(x)
    d = max(1, int(n.bit_length() * 0.30102999566398120))
    return d + 1 if n >= 10 ** d else d


def finite_float(field: str, value) -> float:
    """``value`` (an int or a float, already type-checked) as a float, refusing an integer
    too large for one (which ``float()`` would raise OverflowError on) by its field.

    Raises:
      ScenarioError: naming ``field``: "must be finite (at most about 1.8e308)".
    """
    try:
        return float(value)
    except OverflowError:
        raise ScenarioError(field, f"must be finite (at most about 1.8e308), got "
                                   f"{number_text(value)}") from None


def real_number(field: str, value) -> float:
    """``value``, a real number (a Python or numpy integer or float; not a bool, a string,
    None or a complex), as a float: what a configuration given in Python is checked with
    before its range, so that a wrong type or an integer too large for a float is refused
    by its field instead of raising TypeError or OverflowError from ``math.isfinite``.
    Infinity and NaN pass (the caller's range decides).

    Raises:
      ScenarioError: naming ``field``: "must be a number, got 'a'", or
        :func:`finite_float`'s.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ScenarioError(field, f"must be a number, got {value!r}")
    return finite_float(field, value)
