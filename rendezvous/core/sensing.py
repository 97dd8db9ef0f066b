"""Local sensing: who each follower senses, with hysteresis, and the
collision-avoidance switch. Pure numpy.

Decisions (DESIGN.md):

* A follower senses every robot closer than R. Once sensed, a robot stays
  sensed until it is farther than R + h (hysteresis h): without it a neighbour
  that enters at d = R multiplies beta_i by about epsilon and the pair can
  toggle thousands of times at one instant.
* ``topology = "proximity"``: N_i is everyone sensed (the paper's formal N_i).
  ``topology = "tree"``: N_i is the sensed subset of the scenario's parents.
* ``collision_scope = "neighbours"``: B_ij over N_i (as printed).
  ``collision_scope = "sensed"``: B_ij over every sensed robot.
* Informed robots sense too, but their function has no robot terms.

Measurement faults (rendezvous.scenario.perturb, ``[perturbations.sensing]``), off by
default, drawn from generators the caller passes in (seeded per run):

* ``position_noise_m``: each ordered pair's relative position p_j - p_i gets
  independent zero-mean Gaussian noise (std per axis) every update; who is sensed
  (R, hysteresis) is decided on the noisy distance, and the graph carries the
  measured relative positions (``SensedGraph.rel``).
* ``dropout_probability``: each measurement (ordered pair, update) is lost with
  this probability. ``dropout_mode = "absent"``: a lost robot is not in N_i for
  that update, but the hysteresis memory keeps it; ``"hold"``: the follower keeps
  the last relative position it received from a robot it was sensing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .graph import disk_pairs, padded_neighbours

__all__ = ["SensedGraph", "Sensing", "AvoidanceSwitch", "TOPOLOGIES", "COLLISION_SCOPES",
           "DROPOUT_MODES"]

TOPOLOGIES = ("proximity", "tree")
DROPOUT_MODES = ("absent", "hold")
COLLISION_SCOPES = ("neighbours", "sensed")


@dataclass(frozen=True)
class SensedGraph:
    """What the followers sense at one instant.

    Attributes:
      pairs: (E, 2) sensed ordered pairs (i, j), i a follower, sorted.
      in_nbr: (E,) bool, pair is in N_i.
      in_col: (E,) bool, pair enters B_ij when collision avoidance is on.
      nbr_idx: (N, M) padded neighbour indices over ``pairs``.
      nbr_mask: (N, M) bool, entry is in N_i.
      col_mask: (N, M) bool, entry enters B_ij when avoidance is on.
      rel: (E, 2) measured relative positions p_j - p_i of ``pairs``, m, when they
        differ from the true ones (noise, held values); None = exact.
    """

    pairs: np.ndarray
    in_nbr: np.ndarray
    in_col: np.ndarray
    nbr_idx: np.ndarray
    nbr_mask: np.ndarray
    col_mask: np.ndarray
    rel: np.ndarray | None = None

    def neighbour_pairs(self) -> np.ndarray:
        """(E', 2) the pairs (i, j) with j in N_i."""
        return self.pairs[self.in_nbr]


class Sensing:
    """Neighbour sets with hysteresis, for one run.

    Args:
      n: number of robots.
      informed: (N,) bool.
      topology: ``"proximity"`` or ``"tree"``.
      tree_pairs: (E, 2) (child, parent) pairs of the tree (tree topology).
      collision_scope: ``"neighbours"`` or ``"sensed"``.
      radius_m: sensing radius R, m.
      hysteresis_m: h >= 0, m.
      position_noise_m: std of the noise on each axis of each relative position, m
        (>= 0; 0 = exact). Needs ``noise_rng``.
      dropout_probability: probability in [0, 1) that a measurement is lost.
        Needs ``dropout_rng``.
      dropout_mode: ``"absent"`` or ``"hold"`` (module docstring).
      noise_rng, dropout_rng: numpy Generators the faults draw from.
      compiled: without measurement faults, run the compiled twin
        (:func:`rendezvous.core.kernels.sense_kernel`: a hashed cell grid; bit-identical
        for N <= 64); with faults (and with False) this numpy code.
    """

    def __init__(
        self,
        *,
        n: int,
        informed,
        topology: str,
        tree_pairs=None,
        collision_scope: str = "neighbours",
        radius_m: float,
        hysteresis_m: float = 0.0,
        position_noise_m: float = 0.0,
        dropout_probability: float = 0.0,
        dropout_mode: str = "absent",
        noise_rng: np.random.Generator | None = None,
        dropout_rng: np.random.Generator | None = None,
        compiled: bool = False,
    ):
        if topology not in TOPOLOGIES:
            raise ValueError(f"topology must be one of {TOPOLOGIES}, got {topology!r}")
        if collision_scope not in COLLISION_SCOPES:
            raise ValueError(
                f"collision_scope must be one of {COLLISION_SCOPES}, got {collision_scope!r}"
            )
        self.n = int(n)
        self.informed = np.asarray(informed, dtype=bool)
        self.topology = topology
        self.collision_scope = collision_scope
        self.radius = float(radius_m)
        self.hysteresis = float(hysteresis_m)
        tp = np.zeros((0, 2), np.intp) if tree_pairs is None else np.asarray(tree_pairs, np.intp)
        self._tree_keys = np.unique(tp[:, 0] * self.n + tp[:, 1]) if len(tp) else tp[:, 0]
        self.noise = float(position_noise_m)
        self.dropout = float(dropout_probability)
        if not (np.isfinite(self.noise) and self.noise >= 0.0):
            raise ValueError(f"position_noise_m must be finite and >= 0, got {position_noise_m}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout_probability must be in [0, 1), got {dropout_probability}")
        if dropout_mode not in DROPOUT_MODES:
            raise ValueError(f"dropout_mode must be one of {DROPOUT_MODES}, got {dropout_mode!r}")
        if self.noise > 0.0 and noise_rng is None:
            raise ValueError("position_noise_m > 0 needs noise_rng")
        if self.dropout > 0.0 and dropout_rng is None:
            raise ValueError("dropout_probability > 0 needs dropout_rng")
        self.dropout_mode = dropout_mode
        self._noise_rng = noise_rng
        self._drop_rng = dropout_rng
        self._compiled = bool(compiled) and not self.faulty
        self._tree_keys = np.ascontiguousarray(self._tree_keys, dtype=np.int64)
        self.reset()

    @property
    def faulty(self) -> bool:
        """Measurement faults are on (noise or dropout)."""
        return self.noise > 0.0 or self.dropout > 0.0

    def reset(self) -> None:
        self._active = np.zeros(0, dtype=np.int64)
        self._held_keys = np.zeros(0, dtype=np.int64)
        self._held_rel = np.zeros((0, 2))

    def update(self, positions) -> SensedGraph:
        """Sense from positions (N, 2) and return the graph in use."""
        p = np.asarray(positions, dtype=float)
        if self._compiled:
            from .kernels import sense_kernel

            *graph, self._active = sense_kernel(
                np.ascontiguousarray(p), self.radius, self.hysteresis, self.informed,
                self._active, self._tree_keys, self.topology == "tree",
                self.collision_scope == "sensed")
            return SensedGraph(*graph)
        if self.faulty:
            return self._update_faulty(p)
        cand = disk_pairs(p, self.radius + self.hysteresis)
        cand = cand[~self.informed[cand[:, 0]]]
        diff = p[cand[:, 0]] - p[cand[:, 1]]
        d = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        keys = cand[:, 0].astype(np.int64) * self.n + cand[:, 1]
        keep = d < self.radius
        if self.hysteresis > 0.0 and len(self._active):
            keep |= np.isin(keys, self._active, assume_unique=True)
        pairs = cand[keep]
        self._active = keys[keep]
        return self._graph(pairs, self._active)

    def _update_faulty(self, p: np.ndarray) -> SensedGraph:
        """update() with noisy and/or lost measurements (module docstring)."""
        R, h = self.radius, self.hysteresis
        margin = 6.0 * self.noise  # |noise| beyond 6 sigma per axis is negligible
        cand = disk_pairs(p, R + h + margin)
        cand = cand[~self.informed[cand[:, 0]]]
        keys = cand[:, 0].astype(np.int64) * self.n + cand[:, 1]
        rel = p[cand[:, 1]] - p[cand[:, 0]]
        if self.noise > 0.0:
            rel = rel + self._noise_rng.normal(0.0, self.noise, size=rel.shape)
        d = np.sqrt(np.einsum("ij,ij->i", rel, rel))
        was = np.isin(keys, self._active, assume_unique=True)
        keep = (d < R) | (was & (d < R + h)) if h > 0.0 else d < R
        exact = self.noise == 0.0
        if self.dropout > 0.0:
            lost = self._drop_rng.random(len(cand)) < self.dropout
            memory = np.where(lost, was, keep)
            if self.dropout_mode == "hold":
                if len(self._held_keys):
                    pos = np.minimum(np.searchsorted(self._held_keys, keys),
                                     len(self._held_keys) - 1)
                    held = self._held_keys[pos] == keys
                else:
                    pos = np.zeros(len(keys), dtype=np.intp)
                    held = np.zeros(len(keys), dtype=bool)
                use_held = lost & was & held
                if use_held.any():
                    rel = rel.copy()
                    rel[use_held] = self._held_rel[pos[use_held]]
                    exact = False
                in_graph = (keep & ~lost) | use_held
            else:
                in_graph = keep & ~lost
        else:
            memory = keep
            in_graph = keep
        self._active = keys[memory]
        self._held_keys = keys[in_graph]
        self._held_rel = rel[in_graph]
        pairs = cand[in_graph]
        gkeys = keys[in_graph]
        return self._graph(pairs, gkeys, None if exact else rel[in_graph])


    def _graph(self, pairs, keys, rel=None) -> SensedGraph:
        """The graph in use over the sensed ``pairs`` (sorted, with their ``keys``)."""
        if self.topology == "tree":
            in_nbr = np.isin(keys, self._tree_keys, assume_unique=True)
        else:
            in_nbr = np.ones(len(pairs), dtype=bool)
        in_col = in_nbr.copy() if self.collision_scope == "neighbours" else np.ones_like(in_nbr)
        idx, mask, slot = padded_neighbours(self.n, pairs)
        nbr_mask = np.zeros_like(mask)
        col_mask = np.zeros_like(mask)
        nbr_mask[pairs[:, 0], slot] = in_nbr
        col_mask[pairs[:, 0], slot] = in_col
        return SensedGraph(pairs, in_nbr, in_col, idx, nbr_mask, col_mask, rel)


class AvoidanceSwitch:
    """Collision avoidance, on until every informed robot is within the switch
    radius of p*; once off it stays off.

    This is the one bit that must be broadcast: followers cannot sense the
    informed robot's distance to p*. A switch radius of 0 keeps avoidance on.
    """

    def __init__(self, *, goal_xy, switch_radius_m: float, informed):
        self.goal = np.asarray(goal_xy, dtype=float)
        self.radius = float(switch_radius_m)
        self.informed = np.asarray(informed, dtype=bool)
        self.reset()

    def reset(self) -> None:
        self.on = True

    def update(self, positions) -> bool:
        if self.on and self.radius > 0.0:
            d = np.linalg.norm(np.asarray(positions)[self.informed] - self.goal, axis=1)
            if np.all(d < self.radius):
                self.on = False
        return self.on
