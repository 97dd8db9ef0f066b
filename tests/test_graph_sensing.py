"""Graphs and sensing: disk pairs (brute force vs KD-tree), reachability,
cycles, hysteresis, the collision-avoidance switch."""

import numpy as np
import pytest

from rendezvous.core.graph import (
    algebraic_connectivity,
    disk_pairs,
    find_cycle,
    padded_neighbours,
    unreachable_from,
)
from rendezvous.core.sensing import AvoidanceSwitch, Sensing


def _brute(p, r):
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    return {tuple(x) for x in np.argwhere(d < r)}


def test_disk_pairs_kdtree_matches_brute_force(rng):
    for n in (1, 5, 64, 65, 300):
        p = rng.uniform(0, 10, (n, 2))
        got = disk_pairs(p, 1.3)
        assert {tuple(x) for x in got} == _brute(p, 1.3)
        assert np.array_equal(got, got[np.lexsort((got[:, 1], got[:, 0]))])


def test_unreachable_and_cycles():
    edges = np.array([[1, 0], [2, 1], [3, 4]])  # 3 senses 4, nobody reaches 4 or 3
    assert unreachable_from(5, edges, [0]) == [3, 4]
    assert unreachable_from(5, edges, [0, 4]) == []
    assert find_cycle([[1], [2], [0]]) in ([0, 1, 2, 0], [1, 2, 0, 1], [2, 0, 1, 2])
    assert find_cycle([[], [0], [0, 1]]) is None


def test_padded_neighbours_round_trip():
    pairs = np.array([[0, 2], [0, 3], [2, 1]])
    idx, mask, slot = padded_neighbours(4, pairs)
    assert idx.shape == (4, 2) and mask.sum() == 3
    assert set(zip(*np.nonzero(mask), strict=True)) == {(0, 0), (0, 1), (2, 0)}
    assert idx[0, 0] == 2 and idx[0, 1] == 3 and idx[2, 0] == 1


def test_algebraic_connectivity():
    path = np.array([[1, 0], [2, 1]])
    assert algebraic_connectivity(3, path) > 0
    assert algebraic_connectivity(3, np.array([[1, 0]])) == 0.0


def test_hysteresis_joins_below_R_and_leaves_above_R_plus_h():
    s = Sensing(n=2, informed=[True, False], topology="proximity", radius_m=2.0,
                hysteresis_m=0.1)
    g = lambda d: s.update(np.array([[0.0, 0.0], [d, 0.0]])).neighbour_pairs()  # noqa: E731
    assert len(g(2.05)) == 0  # not yet sensed: above R
    assert len(g(1.99)) == 1  # joins below R
    assert len(g(2.05)) == 1  # held within R + h
    assert len(g(2.11)) == 0  # dropped above R + h
    assert len(g(2.05)) == 0


def test_tree_topology_uses_parents_and_sensed_scope():
    pos = np.array([[0.0, 0.0], [1.0, 0.0], [1.5, 0.5]])
    kw = dict(n=3, informed=[True, False, False], topology="tree",
              tree_pairs=np.array([[1, 0], [2, 1]]), radius_m=2.0)
    g = Sensing(**kw).update(pos)
    nbrs = {tuple(x) for x in g.neighbour_pairs()}
    assert nbrs == {(1, 0), (2, 1)}
    col = {tuple(x) for x in g.pairs[g.in_col]}
    assert col == nbrs
    g2 = Sensing(**kw, collision_scope="sensed").update(pos)
    col2 = {tuple(x) for x in g2.pairs[g2.in_col]}
    assert col2 == {(1, 0), (1, 2), (2, 0), (2, 1)}  # every sensed robot


def test_avoidance_switch_latches_off():
    sw = AvoidanceSwitch(goal_xy=(0, 0), switch_radius_m=1.5, informed=[True, False])
    assert sw.update(np.array([[3.0, 0.0], [9.0, 9.0]]))
    assert not sw.update(np.array([[1.0, 0.0], [9.0, 9.0]]))
    assert not sw.update(np.array([[5.0, 0.0], [9.0, 9.0]]))  # stays off
    sw.reset()
    assert sw.on


@pytest.mark.parametrize("spread", [9.0, 80.0])
def test_sparse_lambda2_matches_dense(monkeypatch, spread):
    import rendezvous.core.graph as graph

    rng = np.random.default_rng(7)
    n = 600
    pairs = disk_pairs(rng.uniform(0.0, spread, (n, 2)), 2.0)
    sparse = graph.algebraic_connectivity(n, pairs)
    monkeypatch.setattr(graph, "_DENSE_LAMBDA2_MAX_N", 10**9)
    dense = graph.algebraic_connectivity(n, pairs)
    assert sparse == pytest.approx(dense, rel=1e-8, abs=1e-12)
    assert (dense > 0.1) == (spread < 20.0)  # one connected blob, or many pieces
