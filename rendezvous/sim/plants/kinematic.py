"""The ideal-unicycle plant: the paper's kinematics (eq. ``eq:dynamics``),
integrated exactly with the command held over each control period."""

from __future__ import annotations

import numpy as np

from ...core.kinematics import unicycle_step, wrap_angle
from ...errors import SimulationError
from .base import arena_exit

__all__ = ["KinematicPlant"]


class KinematicPlant:
    """N ideal unicycles.

    Args:
      initial_pose: (N, 3) x (m), y (m), theta (rad).
      control_dt_s: control period, s; each ``step`` advances exactly this.
      workspace_radius_m: R_w, m: a step that takes a robot's centre beyond it
        raises SimulationError (:func:`rendezvous.sim.plants.base.arena_exit`);
        None: no arena.
      names: (N,) robot names for messages.
    """

    def __init__(self, *, initial_pose, control_dt_s: float,
                 workspace_radius_m: float | None = None, names=None):
        self._initial = np.array(initial_pose, dtype=float)
        if self._initial.ndim != 2 or self._initial.shape[1] != 3:
            raise ValueError(f"initial_pose must have shape (N, 3), got {self._initial.shape}")
        if not control_dt_s > 0:
            raise ValueError(f"control_dt_s must be > 0, got {control_dt_s}")
        self.n_robots = len(self._initial)
        self.control_dt_s = float(control_dt_s)
        self.workspace_radius_m = None if workspace_radius_m is None else float(workspace_radius_m)
        self.names = None if names is None else tuple(names)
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
        left = arena_exit(new, self.workspace_radius_m, self.names)
        if left is not None:
            raise SimulationError(f"{left} (in the control step from this time)",
                                  time_s=self.time_s)
        self._pose = new
        self._steps += 1

    def record(self) -> dict[str, np.ndarray]:
        return {}
