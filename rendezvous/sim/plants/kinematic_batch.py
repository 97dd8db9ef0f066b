"""B worlds of N ideal unicycles, stepped in one compiled call.

The batched twin of :class:`~rendezvous.sim.plants.kinematic.KinematicPlant` (the
paper's kinematics, eq. ``eq:dynamics``, integrated exactly with the command held
over each control period) for the vector environments: state (B, N, 3), one
:func:`rendezvous.core.batch_kernels.batch_unicycle_kernel` call per step (per chunk
of worlds on several threads: :meth:`KinematicBatchPlant.advance`, or ``step(cmd,
pool=...)``), worlds reset one by one.
"""

from __future__ import annotations

import numpy as np

from ...core.batch_kernels import batch_unicycle_kernel
from ...core.kinematics import wrap_angle
from ...errors import SimulationError

__all__ = ["KinematicBatchPlant"]


class KinematicBatchPlant:
    """B worlds of N ideal unicycles.

    Args:
      initial_pose: (N, 3) or (B, N, 3) x (m), y (m), theta (rad): every world's start.
      num_worlds: B (>= 1); with an (N, 3) ``initial_pose`` every world starts there.
      control_dt_s: control period, s; each :meth:`step` advances exactly this.

    Attributes:
      num_worlds, n_robots, control_dt_s; steps: (B,) control periods since each
      world's reset.
    """

    def __init__(self, *, initial_pose, num_worlds: int, control_dt_s: float):
        if int(num_worlds) < 1:
            raise ValueError(f"num_worlds must be >= 1, got {num_worlds}")
        init = np.array(initial_pose, dtype=float)
        if init.ndim == 2:
            init = np.broadcast_to(init, (int(num_worlds),) + init.shape).copy()
        if init.ndim != 3 or init.shape[0] != int(num_worlds) or init.shape[2] != 3:
            raise ValueError(f"initial_pose must have shape (N, 3) or ({num_worlds}, N, 3), "
                             f"got {np.shape(initial_pose)}")
        if not control_dt_s > 0:
            raise ValueError(f"control_dt_s must be > 0, got {control_dt_s}")
        self.num_worlds, self.n_robots = init.shape[0], init.shape[1]
        self.control_dt_s = float(control_dt_s)
        self._initial = init
        self._pose = np.empty_like(init)
        self.steps = np.zeros(self.num_worlds, dtype=np.int64)
        self.reset()

    @property
    def time_s(self) -> np.ndarray:
        """(B,) simulated time of each world since its reset, s."""
        return self.steps * self.control_dt_s

    def reset(self, worlds=None, poses=None) -> None:
        """Reset ``worlds`` ((B,) bool or indices; None = all) to ``poses`` (their starts
        by default: (W, N, 3) for the W worlds selected)."""
        sel = np.arange(self.num_worlds) if worlds is None else np.asarray(worlds)
        if sel.dtype == bool:
            sel = np.flatnonzero(sel)
        if poses is not None:
            p = np.array(poses, dtype=float).reshape(len(sel), self.n_robots, 3)
            self._initial[sel] = p
        self._pose[sel] = self._initial[sel]
        self._pose[sel, :, 2] = wrap_angle(self._pose[sel, :, 2])
        self.steps[sel] = 0

    def pose(self) -> np.ndarray:
        """(B, N, 3) poses (a copy)."""
        return self._pose.copy()

    def pose_view(self) -> np.ndarray:
        """(B, N, 3) the live poses (read only: do not write)."""
        return self._pose

    def step(self, cmd, *, pool=None) -> None:
        """Advance every world one period holding ``cmd`` (B, N, 2) v (m/s), omega (rad/s).

        ``pool``: a :class:`rendezvous.core.parallel.WorldPool` over the B worlds (its
        chunks on its threads); None: this thread.

        Raises:
          SimulationError: a non-finite pose (the worlds are named; the state is kept).
        """
        cmd = np.ascontiguousarray(cmd, dtype=float)
        if cmd.shape != (self.num_worlds, self.n_robots, 2):
            raise ValueError(f"cmd must have shape ({self.num_worlds}, {self.n_robots}, 2), "
                             f"got {cmd.shape}")
        new, finite = self.new_state()
        if pool is None:
            self.advance(0, self.num_worlds, cmd, new, finite)
        else:
            pool.run(self.advance, cmd, new, finite)
        self.accept(new, finite)

    def new_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Buffers of a step in parts: the next poses (B, N, 3), whether finite (B,)."""
        return np.empty_like(self._pose), np.empty(self.num_worlds, dtype=bool)

    def advance(self, lo: int, hi: int, cmd: np.ndarray, new: np.ndarray,
                finite: np.ndarray) -> None:
        """Worlds ``[lo, hi)`` one period ahead with ``cmd`` (B, N, 2) (contiguous, float)
        into ``new`` and ``finite`` (:meth:`new_state`); :meth:`accept` makes them the state."""
        batch_unicycle_kernel(lo, hi, self._pose, cmd, self.control_dt_s, new, finite)

    def accept(self, new: np.ndarray, finite: np.ndarray) -> None:
        """The poses :meth:`advance` computed for every world become the state.

        Raises:
          SimulationError: a non-finite pose (the worlds are named; the state is kept).
        """
        if not finite.all():
            bad = np.flatnonzero(~finite)
            raise SimulationError(f"non-finite pose in worlds {bad.tolist()}",
                                  time_s=float(self.time_s[bad[0]]))
        self._pose = new
        self.steps += 1
