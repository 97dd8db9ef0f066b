"""The contract every plant (backend) implements."""

from __future__ import annotations

from typing import Protocol

import numpy as np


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
