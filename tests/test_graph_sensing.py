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


def _faulty(**kw):
    """A two-robot Sensing on the faulty path (robot 1 the follower), R = 2.5 m."""
    base = dict(n=2, informed=[True, False], topology="proximity", radius_m=2.5,
                noise_rng=np.random.default_rng(11), dropout_rng=np.random.default_rng(12))
    return Sensing(**(base | kw))


def _at(x):
    """Robot 0 at the origin, robot 1 at (x, 0): the offset, hence the distance, is exact."""
    return np.array([[0.0, 0.0], [x, 0.0]])


def test_faulty_sensing_is_strict_at_r_and_at_r_plus_h():
    """The faulty path keeps the exact rule's strict bounds: a robot exactly at R is not
    sensed (unless it was, within R + h), one exactly at R + h is dropped. Offsets along x
    make the distances exact; a noise of 1e-16 m (below half an ulp of 2.5 m and 3 m)
    leaves the measured distance exact while it makes the pair a candidate at R + h (6
    sigma above): the draws of the noise stream, replayed here, show that it does."""
    s = _faulty(hysteresis_m=0.5, dropout_probability=1e-12)  # never lost: exact offsets
    assert len(s.update(_at(2.5)).pairs) == 0  # exactly R: not sensed
    assert len(s.update(_at(2.0)).pairs) == 1  # joins below R
    assert len(s.update(_at(2.5)).pairs) == 1  # held within R + h

    def measured(zs, x):  # the measured distance of robot 0 from robot 1 at (x, 0)
        z = next(zs)
        return np.sqrt((-x + z[0]) ** 2 + z[1] ** 2)

    sigma = 1e-16
    zs = iter(np.random.default_rng(11).normal(0.0, sigma, (3, 2)))
    n = _faulty(hysteresis_m=0.5, position_noise_m=sigma)
    assert measured(zs, 2.0) < 2.5 and len(n.update(_at(2.0)).pairs) == 1
    assert measured(zs, 3.0) == 3.0  # exactly R + h, measured
    assert len(n.update(_at(3.0)).pairs) == 0  # dropped
    zs = iter(np.random.default_rng(11).normal(0.0, sigma, (3, 2)))
    h0 = _faulty(position_noise_m=sigma)  # h = 0: only d < R
    assert measured(zs, 2.5) == 2.5 and len(h0.update(_at(2.5)).pairs) == 0
    assert measured(zs, 2.4375) == 2.4375 and len(h0.update(_at(2.4375)).pairs) == 1


def test_faulty_hysteresis_remembers_only_the_robots_it_kept():
    """A robot between R and R + h that was never sensed is not sensed, update after update
    (the memory holds the kept pairs, not every candidate)."""
    s = _faulty(hysteresis_m=0.5, position_noise_m=1e-3)
    for _ in range(3):
        assert len(s.update(_at(2.8)).pairs) == 0


def test_faulty_graph_carries_measured_offsets_only_when_inexact():
    """``SensedGraph.rel`` is None when every measurement is exact (dropout alone), and the
    measured offsets with noise: p_j - p_i plus the noise drawn from the run's stream."""
    s = _faulty(dropout_probability=1e-12)
    g = s.update(_at(2.0))
    assert len(g.pairs) == 1 and g.rel is None
    sigma = 0.015
    n = _faulty(position_noise_m=sigma)
    g = n.update(_at(2.0))
    want = np.array([[-2.0, 0.0]]) + np.random.default_rng(11).normal(0.0, sigma, (1, 2))
    np.testing.assert_array_equal(g.rel, want)


def test_faulty_sensing_on_the_tree_keeps_n_i_to_the_parents():
    """With faults on the tree, N_i is the sensed parents, as on the exact path."""
    pos = np.array([[0.0, 0.0], [1.0, 0.0], [1.5, 0.5]])
    s = Sensing(n=3, informed=[True, False, False], topology="tree",
                tree_pairs=np.array([[1, 0], [2, 1]]), radius_m=2.5,
                dropout_probability=1e-12, dropout_rng=np.random.default_rng(5))
    g = s.update(pos)
    assert {tuple(x) for x in g.pairs} == {(1, 0), (1, 2), (2, 0), (2, 1)}
    assert {tuple(x) for x in g.neighbour_pairs()} == {(1, 0), (2, 1)}


def test_avoidance_switch_measures_each_informed_robot_from_p_star():
    """Off when every informed robot is within the switch radius (0.6 m) of p* = (1.25,
    -0.75), each by its own distance (0.5 and 0.55 m: within, although together they are
    0.74 m from it); a follower far away does not matter."""
    goal = np.array([1.25, -0.75])
    sw = AvoidanceSwitch(goal_xy=goal, switch_radius_m=0.6, informed=[True, False, True])
    far = goal + [[0.5, 0.0], [9.0, 9.0], [0.0, 0.7]]
    assert sw.update(far)  # the second informed robot is 0.7 m away
    near = goal + [[0.5, 0.0], [9.0, 9.0], [0.0, -0.55]]
    assert sw.update(near) is False and sw.on is False


def test_the_switch_radius_is_strict():
    """An informed robot exactly on the switch radius (0.75 m, an exact offset) keeps
    avoidance on; one ulp inside turns it off."""
    sw = AvoidanceSwitch(goal_xy=(0.5, 0.25), switch_radius_m=0.75, informed=[True, False])
    assert sw.update(np.array([[1.25, 0.25], [3.0, 0.0]])) is True
    inside = np.nextafter(1.25, 0.0)
    assert sw.update(np.array([[inside, 0.25], [3.0, 0.0]])) is False


def test_a_switch_radius_of_zero_keeps_avoidance_on():
    """Radius 0 keeps avoidance on: with an informed robot exactly at p*, and with no
    informed robot at all (where every informed robot is trivially within any radius)."""
    sw = AvoidanceSwitch(goal_xy=(0.5, 0.25), switch_radius_m=0.0, informed=[True, False])
    assert sw.update(np.array([[0.5, 0.25], [3.0, 0.0]]))
    none = AvoidanceSwitch(goal_xy=(0.5, 0.25), switch_radius_m=0.0, informed=[False, False])
    assert none.update(np.array([[0.5, 0.25], [3.0, 0.0]]))
    some = AvoidanceSwitch(goal_xy=(0.5, 0.25), switch_radius_m=0.3, informed=[False, False])
    assert not some.update(np.array([[0.5, 0.25], [3.0, 0.0]]))  # vacuously within


def test_a_measurement_is_lost_when_its_draw_is_below_p():
    """Loss with probability p is u < p for the draw u in [0, 1): with p set to the stream's
    first draw exactly, that measurement arrives (u = p); with p one ulp above, it is lost."""
    u = np.random.default_rng(12).random()
    for p, lost in ((u, False), (np.nextafter(u, 1.0), True)):
        s = _faulty(dropout_probability=float(p))
        assert len(s.update(_at(2.0)).pairs) == (0 if lost else 1)


def test_exact_sensing_is_strict_at_r_and_has_no_hysteresis_by_default():
    """On the exact path a robot exactly at R (an exact offset) is not sensed, one ulp
    inside is; without ``hysteresis_m`` a sensed robot that moves past R is dropped."""
    s = Sensing(n=2, informed=[True, False], topology="proximity", radius_m=2.5)
    assert len(s.update(_at(2.5)).pairs) == 0
    assert len(s.update(_at(np.nextafter(2.5, 0.0))).pairs) == 1
    assert len(s.update(_at(2.5)).pairs) == 0  # no hysteresis unless asked
    h = Sensing(n=2, informed=[True, False], topology="proximity", radius_m=2.5,
                hysteresis_m=0.5)  # a candidate at R now (within R + h): still not sensed
    assert len(h.update(_at(2.5)).pairs) == 0


def test_float32_positions_are_measured_in_double():
    """float32 positions 1e-8 m and 2.5 m apart along x: in double the distance is below R =
    2.5 m, so the follower senses the other robot (in float32 it would round to R)."""
    p = np.array([[1e-8, 0.0], [2.5, 0.0]], dtype=np.float32)
    assert np.float32(p[1, 0]) - np.float32(p[0, 0]) == np.float32(2.5)  # float32 rounds
    for faults in ({}, {"dropout_probability": 1e-12,
                        "dropout_rng": np.random.default_rng(2)}):
        s = Sensing(n=2, informed=[False, True], topology="proximity", radius_m=2.5, **faults)
        assert [tuple(x) for x in s.update(p).pairs] == [(0, 1)]


def test_the_switch_takes_informed_flags_given_as_numbers():
    """``informed`` given as 0/1 numbers marks robots, it does not index them: with
    [0, 0, 1] the informed robot is robot 2 (near p*), not robots 0 and 1."""
    sw = AvoidanceSwitch(goal_xy=(0.5, 0.25), switch_radius_m=0.3, informed=[0, 0, 1])
    assert sw.update(np.array([[4.0, 0.0], [5.0, 0.0], [0.5, 0.375]])) is False


@pytest.mark.parametrize("kw, field", [
    ({"position_noise_m": -0.01}, "position_noise_m"),
    ({"position_noise_m": np.inf}, "position_noise_m"),
    ({"position_noise_m": np.nan}, "position_noise_m"),
    ({"dropout_probability": -0.01}, "dropout_probability"),
    ({"dropout_probability": 1.0}, "dropout_probability"),
    ({"dropout_probability": 1.5}, "dropout_probability"),
    ({"position_noise_m": 0.02}, "noise_rng"),  # a noise needs its stream
    ({"dropout_probability": 0.25}, "dropout_rng"),
])
def test_sensing_refuses_faults_out_of_range_or_without_their_stream(kw, field):
    """Noise finite and >= 0, dropout in [0, 1), and each fault with its generator."""
    rngs = {} if field.endswith("_rng") else {"noise_rng": np.random.default_rng(0),
                                              "dropout_rng": np.random.default_rng(1)}
    with pytest.raises(ValueError, match=field if rngs == {} else f"^{field}"):
        Sensing(n=2, informed=[True, False], topology="proximity", radius_m=2.5, **kw, **rngs)
    ok = {"position_noise_m": 0.0, "dropout_probability": np.nextafter(1.0, 0.0),
          "noise_rng": np.random.default_rng(0), "dropout_rng": np.random.default_rng(1)}
    Sensing(n=2, informed=[True, False], topology="proximity", radius_m=2.5, **ok)


@pytest.mark.parametrize("faults", [{}, {"dropout_probability": 1e-12,
                                         "dropout_rng": np.random.default_rng(4)}])
def test_sensing_takes_informed_flags_given_as_numbers(faults):
    """``informed`` as 0/1 numbers marks robots (only followers sense), on both paths: with
    [0, 1, 0] robot 1 senses nobody, robots 0 and 2 sense each other and robot 1."""
    p = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    s = Sensing(n=3, informed=[0, 1, 0], topology="proximity", radius_m=2.5, **faults)
    assert {tuple(x) for x in s.update(p).pairs} == {(0, 1), (0, 2), (2, 0), (2, 1)}
