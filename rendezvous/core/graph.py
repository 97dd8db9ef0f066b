"""Sensing graphs: disk graphs, directed spanning trees, connectivity. numpy/scipy (and
the compiled lambda_2 of :mod:`.spectral`).

Edges are directed pairs ``(i, j)``: robot ``i`` senses robot ``j`` (``j`` is a
parent / neighbour of ``i``), stored as ``(E, 2)`` int arrays. Information
about the goal flows from ``j`` to ``i``.
"""

from __future__ import annotations

import numpy as np

from .spectral import lambda2_of_adjacency

__all__ = [
    "disk_pairs",
    "unreachable_from",
    "find_cycle",
    "padded_neighbours",
    "adjacency_matrix",
    "algebraic_connectivity",
]

_BRUTE_FORCE_MAX = 64


def disk_pairs(points, radius: float):
    """All ordered pairs (i, j), i != j, with ``|p_i - p_j| < radius``.

    Brute force for small N, a KD-tree (sub-quadratic) above 64 points.

    Args:
      points: (N, 2) positions, m.
      radius: disk radius, m.

    Returns:
      (E, 2) int array of ordered pairs, sorted by (i, j).
    """
    pts = np.asarray(points, dtype=float)
    n = len(pts)
    if n < 2:
        return np.zeros((0, 2), dtype=np.intp)
    if n <= _BRUTE_FORCE_MAX:
        with np.errstate(invalid="ignore"):  # non-finite points: NaN differences
            diff = pts[:, None, :] - pts[None, :, :]
        d2 = np.einsum("ijk,ijk->ij", diff, diff)
        close = d2 < radius * radius
        np.fill_diagonal(close, False)
        i, j = np.nonzero(close)
        return np.stack([i, j], axis=1).astype(np.intp)
    from scipy.spatial import cKDTree

    # a point with a non-finite coordinate is close to none (its differences are inf or
    # NaN, as in the brute force); the tree takes the finite ones only
    finite = np.flatnonzero(np.isfinite(pts).all(axis=1))
    if len(finite) < 2:
        return np.zeros((0, 2), dtype=np.intp)
    half = cKDTree(pts[finite]).query_pairs(np.nextafter(radius, 0.0), output_type="ndarray")
    if len(half) == 0:
        return np.zeros((0, 2), dtype=np.intp)
    half = finite[half]
    pairs = np.concatenate([half, half[:, ::-1]]).astype(np.intp)
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    return pairs[order]


def unreachable_from(n: int, edges, roots):
    """Robots that no directed path reaches from ``roots``.

    Args:
      n: number of robots.
      edges: (E, 2) directed pairs (child, parent): child senses parent, so the
        goal information flows parent -> child.
      roots: indices of the informed robots.

    Returns:
      Sorted list of robot indices not reachable (empty when the graph has a
      directed spanning tree rooted at the informed set; Assumption 1).
    """
    edges = np.asarray(edges, dtype=np.intp).reshape(-1, 2)
    children: list[list[int]] = [[] for _ in range(n)]
    for c, p in edges:
        children[p].append(c)
    seen = np.zeros(n, dtype=bool)
    stack = [int(r) for r in roots]
    seen[stack] = True
    while stack:
        k = stack.pop()
        for c in children[k]:
            if not seen[c]:
                seen[c] = True
                stack.append(c)
    return [int(k) for k in np.flatnonzero(~seen)]


def find_cycle(parents: list[list[int]]):
    """A directed cycle in the child -> parent graph, or None.

    Args:
      parents: ``parents[i]`` lists the parents of robot ``i``.

    Returns:
      The cycle as a list of robot indices ``[a, b, ..., a]``, or None.
    """
    n = len(parents)
    state = [0] * n  # 0 new, 1 on stack, 2 done
    for start in range(n):
        if state[start]:
            continue
        path = [start]
        iters = [iter(parents[start])]
        state[start] = 1
        while path:
            nxt = next(iters[-1], None)
            if nxt is None:
                state[path.pop()] = 2
                iters.pop()
                continue
            if state[nxt] == 1:
                k = path.index(nxt)
                return path[k:] + [nxt]
            if state[nxt] == 0:
                state[nxt] = 1
                path.append(nxt)
                iters.append(iter(parents[nxt]))
    return None


def padded_neighbours(n: int, pairs, *, min_width: int = 1):
    """Dense padded neighbour lists from ordered pairs sorted by ``i``.

    Args:
      n: number of robots.
      pairs: (E, 2) pairs (i, j) sorted by i.
      min_width: smallest M returned.

    Returns:
      (idx (N, M) int, mask (N, M) bool, slot (E,) int): ``idx[i, slot[e]] = j``
      for each pair e. Padding entries point at the robot itself and are masked.
    """
    pairs = np.asarray(pairs, dtype=np.intp).reshape(-1, 2)
    counts = np.bincount(pairs[:, 0], minlength=n)
    m = max(int(counts.max(initial=0)), min_width)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    slot = np.arange(len(pairs)) - starts[pairs[:, 0]]
    idx = np.repeat(np.arange(n)[:, None], m, axis=1)
    mask = np.zeros((n, m), dtype=bool)
    idx[pairs[:, 0], slot] = pairs[:, 1]
    mask[pairs[:, 0], slot] = True
    return idx, mask, slot


def adjacency_matrix(n: int, pairs):
    """(N, N) bool matrix A with ``A[i, j]`` True for each pair (i, j)."""
    a = np.zeros((n, n), dtype=bool)
    pairs = np.asarray(pairs, dtype=np.intp).reshape(-1, 2)
    a[pairs[:, 0], pairs[:, 1]] = True
    return a


_DENSE_LAMBDA2_MAX_N = 400


def algebraic_connectivity(n: int, pairs) -> float:
    """lambda_2 of the Laplacian of the undirected version of the graph (0 if disconnected).

    Up to 400 robots: :func:`rendezvous.core.spectral.laplacian_lambda2`, without BLAS,
    the same bits on every CPU (exactly 0 for a disconnected graph). Above: 0 for a
    disconnected graph (scipy's connected components) and otherwise the
    second-smallest eigenvalue of the sparse Laplacian by shift-invert Lanczos
    (``eigsh`` about a small negative shift), which agrees with the dense value to
    about 1e-10 relative and costs milliseconds instead of seconds at N = 5000; its
    last bits depend on the BLAS kernels the CPU gets (not bit-portable).
    """
    if n < 2:
        return 0.0
    pairs = np.asarray(pairs, dtype=np.intp).reshape(-1, 2)
    if n <= _DENSE_LAMBDA2_MAX_N:
        return lambda2_of_adjacency(adjacency_matrix(n, pairs))
    from scipy.sparse import coo_matrix, diags
    from scipy.sparse.csgraph import connected_components
    from scipy.sparse.linalg import eigsh

    i = np.concatenate([pairs[:, 0], pairs[:, 1]])
    j = np.concatenate([pairs[:, 1], pairs[:, 0]])
    a = coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n)).tocsr()
    a.data[:] = 1.0  # duplicates (both directions of a pair) count once
    ncomp, _ = connected_components(a, directed=False)
    if ncomp > 1:
        return 0.0
    lap = (diags(np.asarray(a.sum(axis=1)).ravel()) - a).tocsc()
    ev = eigsh(lap, k=2, sigma=-1e-3, which="LM", return_eigenvectors=False)
    return float(max(np.sort(ev)[1], 0.0))
