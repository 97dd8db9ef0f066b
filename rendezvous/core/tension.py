"""Edge tension of Ji and Egerstedt (2007): the energy of an edge that keeps it shorter than Delta.

M. Ji and M. Egerstedt, "Distributed coordination control of multiagent systems
while preserving connectedness", IEEE Transactions on Robotics 23(4), 693-703,
2007, Section IV: the tension of edge (i, j) with l_ij = x_i - x_j is

    V_ij(l) = |l|^2 / (Delta - |l|),      0 <= |l| < Delta,

which grows without bound as |l| -> Delta, and its gradient in x_i is

    dV_ij/dx_i = (2 Delta - |l|) / (Delta - |l|)^2 * l_ij = w(|l|) l_ij,

so the descent of sum V is the weighted consensus x_i_dot = -sum_j w_ij (x_i - x_j)
with the weight w(d) = (2 Delta - d) / (Delta - d)^2 (1/m). Pure numpy.
"""

from __future__ import annotations

import numpy as np

__all__ = ["tension_energy", "tension_weight"]


def tension_energy(d, delta_m: float):
    """V(d) = d^2 / (Delta - d), m (d the edge length, m, 0 <= d < Delta)."""
    d = np.asarray(d, dtype=float)
    return d * d / (delta_m - d)


def tension_weight(d, delta_m: float):
    """w(d) = (2 Delta - d) / (Delta - d)^2, 1/m: dV/dx_i = w(|l|) l (0 <= d < Delta)."""
    d = np.asarray(d, dtype=float)
    return (2.0 * delta_m - d) / (delta_m - d) ** 2
