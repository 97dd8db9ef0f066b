"""The ideal-unicycle plant: the paper's kinematics (eq. ``eq:dynamics``),
integrated exactly with the command held over each control period."""

from __future__ import annotations

import numpy as np

from ...core.kinematics import unicycle_step, wrap_angle
from ...errors import SimulationError

__all__ = ["KinematicPlant"]


class KinematicPlant:
    """N ideal unicycles.

    Args:
      initial_pose: (N, 3) x (m), y (m), theta (rad).
      control_dt_s: control period, s; each ``step`` advances exactly this.
    """

    def __init__(self, *, initial_pose, control_dt_s: float):
        self._initial = np.array(initial_pose, dtype=float)
        if self._initial.ndim != 2 or self._initial.shape[1] != 3:
            raise ValueError(f"initial_pose must have shape (N, 3), got {self._initial.shape}")
        if not control_dt_s > 0:
            raise ValueError(f"control_dt_s must be > 0, got {control_dt_s}")
        self.n_robots = len(self._initial)
        self.control_dt_s = float(control_dt_s)
        self._steps = 0
        self.reset()

    @property
    def time_s(self) -> float:
        return self._steps * self.control_dt_s

    def reset(self) -> None:
        self._pose = self._initial.copy()
        self._pose[:, 2] = wrap_angle(self._pose[:, 2])
        self._steps = 0

    def pose(self) -> np.ndarray:
        return self._pose.copy()

    def step(self, cmd) -> None:
        cmd = np.asarray(cmd, dtype=float)
        if cmd.shape != (self.n_robots, 2):
            raise ValueError(f"cmd must have shape ({self.n_robots}, 2), got {cmd.shape}")
        new = unicycle_step(self._pose, cmd[:, 0], cmd[:, 1], self.control_dt_s)
        if not np.all(np.isfinite(new)):
            bad = np.flatnonzero(~np.all(np.isfinite(new), axis=1))
            raise SimulationError(
                f"non-finite pose for robots {bad.tolist()}", time_s=self.time_s
            )
        self._pose = new
        self._steps += 1

    def record(self) -> dict[str, np.ndarray]:
        return {}
