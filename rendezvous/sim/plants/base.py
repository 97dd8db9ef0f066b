"""The contract every plant (backend) implements, and the pairwise signals it records."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

__all__ = ["Plant", "PairValues", "DENSE_PAIRS_MAX_N", "arena_exit"]

DENSE_PAIRS_MAX_N = 64
"""Pairwise signals are (N, N) arrays for teams up to this size, :class:`PairValues` above."""


@dataclass(frozen=True, eq=False)
class PairValues:
    """A pairwise quantity stored sparse: the pairs where it is not zero (or False).

    Attributes:
      n: team size N.
      pairs: (K, 2) int32 robot indices (i, j); for a symmetric quantity each pair
        once, i < j, sorted.
      values: (K,) float64, the value of each pair; None for a boolean relation
        (every listed pair is True).
      symmetric: the value of (i, j) holds for (j, i) as well.
    """

    n: int
    pairs: np.ndarray
    values: np.ndarray | None = None
    symmetric: bool = True

    def directed(self) -> tuple[np.ndarray, np.ndarray | None]:
        """((K', 2) int32 pairs, (K',) values or None) with both directions of a
        symmetric pair, (i, j) then (j, i)."""
        pairs = np.asarray(self.pairs, dtype=np.int32).reshape(-1, 2)
        values = None if self.values is None else np.asarray(self.values, dtype=float)
        if not self.symmetric:
            return pairs, values
        both = np.stack([pairs, pairs[:, ::-1]], axis=1).reshape(-1, 2)
        return both, None if values is None else np.repeat(values, 2)

    def dense(self) -> np.ndarray:
        """(N, N): float64 values (0 elsewhere), or bool for a boolean relation."""
        pairs, values = self.directed()
        if values is None:
            out = np.zeros((self.n, self.n), dtype=bool)
            out[pairs[:, 0], pairs[:, 1]] = True
        else:
            out = np.zeros((self.n, self.n))
            out[pairs[:, 0], pairs[:, 1]] = values
        return out


class Plant(Protocol):
    """A simulated team of N unicycle-like robots.

    The runner calls ``reset`` once, then, every control period, reads
    ``pose()``, computes commands and calls ``step(cmd)``, which advances the
    plant by exactly one control period with the command held.

    Attributes:
      n_robots: N.
      time_s: simulated time, s.
      control_dt_s: control period, s.
    """

    n_robots: int
    time_s: float
    control_dt_s: float

    def reset(self) -> None:
        """Return to the scenario's initial state (time 0)."""

    def pose(self) -> np.ndarray:
        """(N, 3) float array of x (m), y (m), theta (rad, wrapped to (-pi, pi])."""

    def step(self, cmd: np.ndarray) -> None:
        """Advance one control period holding ``cmd`` (N, 2): v (m/s), omega (rad/s).

        Raises SimulationError (with the simulated time) on a NaN/inf state or a
        physics warning; the state before the failing step stays readable.

        A plant with ``selective_signals = True`` also takes ``record=False``: the
        period's signals will not be recorded, so what only :meth:`record` reports
        (e.g. the MuJoCo plant's period-mean contact forces and slip) is not computed.
        """

    def record(self) -> dict[str, np.ndarray]:
        """Plant-specific signals for this control step (e.g. wheel speeds).

        Keys and per-step shapes must not change during a run; the runner stacks
        them into ``trajectory.npz`` with a leading time axis. The arrays must be
        new on every call (the runner keeps them without copying). A symmetric
        pairwise quantity is an (N, N) array for N <= :data:`DENSE_PAIRS_MAX_N`, a
        :class:`PairValues` above (the runner stores it sparse).
        """


def arena_exit(pose, workspace_radius_m: float | None, names=None) -> str | None:
    """Why the team has left the arena, or None.

    A robot has left the arena when its centre lies beyond the wall's inner face,
    ``|p| > R_w`` (the arena is centred on the origin). Every plant checks it
    after each step and raises :class:`~rendezvous.errors.SimulationError` (a
    fault) with this message.

    Args:
      pose: (N, 3) x (m), y (m), theta (rad).
      workspace_radius_m: R_w, m; None: no arena (never left).
      names: (N,) robot names for the message (default r0, r1, ...).
    """
    if workspace_radius_m is None:
        return None
    p = np.asarray(pose, dtype=float)
    r2 = p[:, 0] * p[:, 0] + p[:, 1] * p[:, 1]
    out = np.flatnonzero(~(r2 <= float(workspace_radius_m) ** 2))  # NaN counts as out
    if not out.size:
        return None
    i = int(out[np.argmax(r2[out])]) if np.all(np.isfinite(r2[out])) else int(out[0])
    name = names[i] if names is not None else f"r{i}"
    more = f" (and {out.size - 1} more)" if out.size > 1 else ""
    return (f"robot {name} left the arena{more}: |p| = {math.sqrt(r2[i]):.3f} m > "
            f"R_w = {float(workspace_radius_m):g} m")
