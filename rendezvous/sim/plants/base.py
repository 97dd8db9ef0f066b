"""The contract every plant (backend) implements."""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

__all__ = ["Plant", "arena_exit"]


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
        """

    def record(self) -> dict[str, np.ndarray]:
        """Plant-specific signals for this control step (e.g. wheel speeds).

        Keys and per-step shapes must not change during a run; the runner stacks
        them into ``trajectory.npz`` with a leading time axis. The arrays must be
        new on every call (the runner keeps them without copying).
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
