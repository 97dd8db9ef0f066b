"""The sensing stage and the actuation delay of B worlds, for the vector environments.

:class:`VectorSensing` holds what :class:`rendezvous.run.pipeline.Pipeline` keeps
per run (the measurement history of the sensing delay, the hysteresis memory, the
held measurements, the avoidance switch, the command queue of the actuation
delay, the fault streams) for every world, and runs the compiled kernels of
:mod:`rendezvous.core.batch_sensing` on a chunk of worlds ``[lo, hi)`` at a time.
"""

from __future__ import annotations

import numpy as np

from ..core.batch_sensing import (
    STREAMS,
    batch_delay_kernel,
    batch_measure_kernel,
    batch_sense_kernel,
)
from ..core.streams import seed_states
from ..scenario import Scenario

__all__ = ["VectorSensing"]


class VectorSensing:
    """Sensing with the scenario's faults and the actuation delay, B worlds (module docstring).

    Args:
      scenario: the backend-adapted scenario (``perturbations.sensing``,
        ``perturbations.actuation``, R, h, the switch, the topology).
      num_worlds: B.
      rows_a: (N,) bool, the rows that draw from a run's streams (the others from
        streams of their own: :data:`rendezvous.core.batch_sensing.STREAMS`).
      round_trip: inexact measurements enter the view as the run's law computes with
        them (:func:`~rendezvous.core.batch_sensing.batch_sense_kernel`).

    Attributes:
      avoidance: (B,) bool, each world's switch. streams: (B, S, 4) uint64 the fault
        streams' states (rows of :data:`~rendezvous.core.batch_sensing.STREAMS`).
      sense_delay, act_delay: the delays, control periods. faulty: position noise or
        dropout on. measured: a sensing delay or heading noise (the sensors report
        other poses than the true ones). random: the sensing draws random numbers.
    """

    def __init__(self, scenario: Scenario, num_worlds: int, *, rows_a, round_trip: bool):
        sc, b, n = scenario, num_worlds, scenario.n
        sp = sc.perturbations.sensing
        c, g = sc.constants, sc.goal
        self.noise = float(sp.position_noise_m)
        self.dropout = float(sp.dropout_probability)
        self.hold = sp.dropout_mode == "hold"
        self.heading_noise = float(sp.heading_noise_rad)
        self.sense_delay = int(sp.delay_steps)
        self.act_delay = int(sc.perturbations.actuation.delay_steps)
        self.faulty = self.noise > 0.0 or self.dropout > 0.0
        radius, hyst = float(c.sensing_radius_m), float(c.hysteresis_m)
        reach = radius + hyst + 6.0 * self.noise if self.noise > 0.0 else radius + hyst
        informed = np.ascontiguousarray(sc.informed())
        tree = np.zeros((n, n), dtype=bool)
        tp = sc.tree_pairs()
        if len(tp):
            tree[tp[:, 0], tp[:, 1]] = True
        self._args = (radius, hyst, reach, self.noise, self.dropout, self.hold, informed,
                      np.ascontiguousarray(rows_a, dtype=bool), tree, sc.topology == "tree",
                      bool(round_trip), float(g.x_m), float(g.y_m), float(g.theta_rad),
                      float(c.switch_radius_m))
        self.measured = self.sense_delay > 0 or self.heading_noise > 0.0
        self.random = self.faulty or self.heading_noise > 0.0
        self.streams = np.zeros((b if self.random else 1, len(STREAMS), 4), dtype=np.uint64)
        self._active = np.zeros((b, n, n), dtype=bool)
        self._held = np.zeros((b, n, n) if self.hold else (1, 1, 1), dtype=bool)
        self._held_rel = np.zeros((b, n, n, 2) if self.hold else (1, 1, 1, 2))
        self.avoidance = np.ones(b, dtype=bool)
        d1 = self.sense_delay + 1
        self._ring = np.zeros((b, d1, n, 3) if self.measured else (1, 1, 1, 3))
        self._ring_count = np.zeros(b if self.measured else 1, dtype=np.int64)
        self._seen = np.zeros((b, n, 3) if self.measured else (1, 1, 3))
        self._queue = np.zeros((b, self.act_delay, n, 2) if self.act_delay else (1, 0, 1, 2))
        self._queue_count = np.zeros(b if self.act_delay else 1, dtype=np.int64)

    def kernel_args(self) -> tuple[tuple, tuple]:
        """The arguments of :func:`rendezvous.core.batch_env.batch_env_step` this stage
        holds: ``(queue, qcount)`` and ``(measured, ring, rcount, heading_noise, seen,
        sense_args, streams, active, held, held_rel, avoidance)``."""
        return ((self._queue, self._queue_count),
                (self.measured, self._ring, self._ring_count, self.heading_noise, self._seen,
                 self._args, self.streams, self._active, self._held, self._held_rel,
                 self.avoidance))

    def seed(self, worlds, seeds) -> None:
        """The fault streams of ``worlds`` (indices) become those of runs seeded ``seeds``."""
        if self.random and len(worlds):
            self.streams[np.asarray(worlds)] = seed_states(seeds, STREAMS)

    def reset(self, worlds) -> None:
        """``worlds`` (indices or (B,) bool) start again (not their streams)."""
        self._active[worlds] = False
        if self.hold:
            self._held[worlds] = False
        self.avoidance[worlds] = True
        if self.measured:
            self._ring_count[worlds] = 0
        if self.act_delay:
            self._queue_count[worlds] = 0

    def sense(self, lo: int, hi: int, pose: np.ndarray, worlds: np.ndarray, obs: dict) -> None:
        """Sense worlds ``[lo, hi)`` of ``worlds`` ((B,) bool) at true poses ``pose`` (B, N, 3)
        into the observation arrays ``obs`` (:data:`rendezvous.env.vector_base.OBS_KEYS`,
        ``wheel_speeds`` left alone)."""
        seen = pose
        if self.measured:
            seen = self._seen
            batch_measure_kernel(lo, hi, pose, worlds, self._ring, self._ring_count,
                                 self.heading_noise, self.streams, seen)
        batch_sense_kernel(lo, hi, pose, seen, worlds, *self._args, self.streams, self._active,
                           self._held, self._held_rel, self.avoidance, obs["heading"],
                           obs["neighbour_rel"], obs["neighbour_mask"], obs["neighbour_in_set"],
                           obs["goal_rel"], obs["informed"], obs["collision_avoidance"])

    def delay(self, lo: int, hi: int, cmd: np.ndarray, out: np.ndarray) -> np.ndarray:
        """The commands (B, N, 2) worlds ``[lo, hi)`` receive now: ``cmd`` itself without an
        actuation delay, else ``out``, rows ``[lo, hi)`` written."""
        if not self.act_delay:
            return cmd
        batch_delay_kernel(lo, hi, cmd, self._queue, self._queue_count, out)
        return out

    def state_of(self, b: int) -> dict:
        """World ``b``'s state (copies): ``active`` (N, N), ``avoidance``, and with
        ``"hold"`` ``held`` (N, N), ``held_rel`` (N, N, 2)."""
        out = {"active": self._active[b].copy(), "avoidance": bool(self.avoidance[b])}
        if self.hold:
            out.update(held=self._held[b].copy(), held_rel=self._held_rel[b].copy())
        return out

    def load(self, b: int, *, active, avoidance: bool, held=None, held_rel=None,
             seen=(), streams=None) -> None:
        """World ``b`` takes over a state (a run's pipeline just after its first sense):
        ``active`` (N, N) bool, ``avoidance``, ``held`` / ``held_rel`` (``"hold"``), the
        poses measured so far ``seen`` (oldest first, at most D + 1), ``streams`` (S, 4)."""
        self._active[b] = active
        self.avoidance[b] = avoidance
        if self.hold:
            self._held[b] = False if held is None else held
            self._held_rel[b] = 0.0 if held_rel is None else held_rel
        if self.measured:
            d1 = self._ring.shape[1]
            for k, p in enumerate(seen):
                self._ring[b, k % d1] = p
            self._ring_count[b] = len(seen)
        if self.act_delay:
            self._queue_count[b] = 0
        if streams is not None and self.random:
            self.streams[b] = streams
