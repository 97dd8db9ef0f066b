"""What the run folder's reader derives (rendezvous.run.rundir.RunData) and what the
recorder stores (rendezvous.run.record), on hand-made samples with hand-worked answers."""

from __future__ import annotations

import numpy as np
import pytest

from rendezvous.run.record import Recorder, samples_of
from rendezvous.run.rundir import RunData
from rendezvous.scenario import load_scenario
from rendezvous.sim.plants.base import PairValues

T = np.array([0.0, 0.3, 0.7, 1.6, 2.0])  # uneven, so an index is not a time


@pytest.fixture(scope="module")
def paper():
    return load_scenario("paper")


def data(sc, **arrays) -> RunData:
    base = {"t": T, "pose": np.zeros((len(T), sc.n, 3))}
    return RunData(path=None, scenario=sc, arrays=base | arrays)


@pytest.mark.parametrize("on, off", [
    ([True, True, True, False, False], 1.6),   # the first sample that is off
    ([True, False, False, False, False], 0.3),
    ([False, False, False, False, False], 0.0),
    ([True, True, True, True, False], 2.0),
    ([True] * 5, None),
])
def test_avoidance_off_time_is_the_first_sample_that_is_off(paper, on, off):
    assert data(paper, collision_avoidance=np.array(on)).avoidance_off_time() == off


def test_avoidance_off_time_of_a_run_without_the_bit_is_none(paper):
    d = data(paper)
    assert d.collision_avoidance.tolist() == [True] * 5 and d.avoidance_off_time() is None


def test_defaults_and_names_come_from_the_scenario(paper):
    d = data(paper)
    assert d.informed.tolist() == [True, False, False, False, False, False]
    assert d.body_radius.tolist() == [0.1] * 6
    assert d.goal.tolist() == [0.0, 0.0, 0.0]
    assert d.names == ("leader", "f1", "f2", "f3", "f4", "f5")
    other = RunData(path=None, scenario=paper, arrays={"t": T, "pose": np.zeros((5, 3, 3))})
    assert other.n == 3 and other.names == ("r0", "r1", "r2")


def test_sparse_pairs_are_read_back_sample_by_sample(paper):
    """A recorder told to store teams above 2 robots sparse: sample 0 has the pair (0, 2)
    with 1.5 N, sample 1 none, sample 2 (1, 2) with 0.25 N and (0, 1) with 2.0 N; the
    adjacency 0 -> 1 at sample 0 and 2 -> 0 at sample 2."""
    rec = Recorder(n=3, samples=3, dense_max_n=2, spool=False)
    force = [([[0, 2]], [1.5]), ([], []), ([[0, 1], [1, 2]], [2.0, 0.25])]
    adj = [[[0, 1]], [], [[2, 0]]]
    for k in range(3):
        f_pairs, f_vals = force[k]
        rec.add_sample({
            "t": 0.5 * k, "pose": np.zeros((3, 3)),
            "contact_force": PairValues(3, np.array(f_pairs, np.int32).reshape(-1, 2),
                                        np.array(f_vals, float)),
            "adjacency": PairValues(3, np.array(adj[k], np.int32).reshape(-1, 2),
                                    symmetric=False)})
    arrays = dict(rec.arrays())
    assert arrays["contact_force_offsets"].tolist() == [0, 2, 2, 6]  # both directions
    assert arrays["adjacency_offsets"].tolist() == [0, 1, 1, 2]
    sc = load_scenario("paper", overrides=[
        "robots=[{name='a', x_m=1.0, y_m=0.0, theta_rad=0.0, informed=true}, "
        "{name='b', x_m=2.0, y_m=0.0, theta_rad=0.0}, {name='c', x_m=3.0, y_m=0.0, "
        "theta_rad=0.0}]"])
    d = RunData(path=None, scenario=sc, arrays=arrays)
    dense = d.dense_pairs("contact_force")
    want = np.zeros((3, 3, 3))
    want[0, 0, 2] = want[0, 2, 0] = 1.5
    want[2, 0, 1] = want[2, 1, 0] = 2.0
    want[2, 1, 2] = want[2, 2, 1] = 0.25
    np.testing.assert_array_equal(dense, want)
    a = d.dense_pairs("adjacency")
    assert a.dtype == bool and np.argwhere(a).tolist() == [[0, 0, 1], [2, 2, 0]]
    pairs, values = d.pairs_at("contact_force", 2)
    got = sorted(zip(map(tuple, pairs.tolist()), values.tolist(), strict=True))
    assert got == [((0, 1), 2.0), ((1, 0), 2.0), ((1, 2), 0.25), ((2, 1), 0.25)]
    pairs, values = d.pairs_at("adjacency", 1)
    assert len(pairs) == 0 and values is None


@pytest.mark.parametrize("steps, every, want", [(10, 3, [0, 3, 6, 9, 10]), (9, 3, [0, 3, 6, 9]),
                                                (4, 1, [0, 1, 2, 3, 4]), (5, 7, [0, 5])])
def test_recorded_steps_are_every_log_every_th_and_the_last(steps, every, want):
    assert samples_of(steps, every) == len(want)
    rec = Recorder(n=2, steps=steps, log_every=every)
    assert [k for k in range(steps + 1) if rec.due(k)] == want


def test_recorded_per_robot_arrays_win_over_the_scenario_and_get_their_dtype(paper):
    """informed given as 0/1 integers reads back as bools; radii and the goal recorded
    (another team size, another goal) are what the reader gives, not the scenario's."""
    d = data(paper, informed=np.array([0, 1, 0, 0, 0, 1]),
             body_radius=np.array([0.1, 0.12, 0.1, 0.1, 0.1, 0.15], dtype=np.float32),
             goal=np.array([1, -2, 0]), edges=np.array([[2, 1], [3, 2]], dtype=np.int32))
    assert d.informed.dtype == bool and d.informed.tolist() == [False, True, False, False,
                                                                 False, True]
    assert d.body_radius.dtype == np.float64
    np.testing.assert_allclose(d.body_radius, [0.1, 0.12, 0.1, 0.1, 0.1, 0.15], rtol=1e-7)
    assert d.goal.dtype == np.float64 and d.goal.tolist() == [1.0, -2.0, 0.0]
    assert d.edges.dtype == np.intp and d.edges.tolist() == [[2, 1], [3, 2]]


def test_dense_pairs_of_a_small_team(paper):
    adj = np.zeros((5, 6, 6), dtype=bool)
    adj[2, 1, 0] = adj[2, 3, 1] = True
    force = np.zeros((5, 6, 6))
    force[3, 0, 4] = force[3, 4, 0] = 0.75
    d = data(paper, adjacency=adj, contact_force=force)
    pairs, values = d.pairs_at("adjacency", 2)
    assert pairs.tolist() == [[1, 0], [3, 1]] and values is None
    pairs, values = d.pairs_at("contact_force", 3)
    assert pairs.tolist() == [[0, 4], [4, 0]] and values.tolist() == [0.75, 0.75]
    assert d.pairs_at("slip", 0) is None and d.pair_series("adjacency") is None
    assert d.dense_pairs("adjacency") is adj or np.array_equal(d.dense_pairs("adjacency"), adj)


def test_run_status_of_a_trajectory():
    from rendezvous.errors import SimulationError
    from rendezvous.run.loop import Trajectory
    from rendezvous.run.rundir import _status

    assert _status(Trajectory(arrays={}, fault=None, wall_time_s=0.0)) == "ok"
    fault = SimulationError("boom", time_s=1.0)
    assert _status(Trajectory(arrays={}, fault=fault, wall_time_s=0.0)) == "fault"
    assert _status(Trajectory(arrays={}, fault=fault, wall_time_s=0.0, interrupted=2)) \
        == "interrupted"


def test_dense_pairs_refuse_above_max_bytes_exactly(paper):
    """3 samples of 6 x 6: 108 entries, 108 bytes as bools, 864 as floats."""
    from rendezvous.run.rundir import RunDirError

    pairs = np.array([[0, 1], [1, 0]], dtype=np.int32)
    offsets = np.array([0, 2, 2, 2], dtype=np.int32)  # stored int32: read as int64
    t3 = {"t": T[:3], "pose": np.zeros((3, 6, 3))}
    d = RunData(path=None, scenario=paper, arrays=t3 | {
        "adjacency_pairs": pairs, "adjacency_offsets": offsets, "contact_force_pairs": pairs,
        "contact_force_values": np.array([0.5, 0.5]), "contact_force_offsets": offsets})
    assert d.pair_series("adjacency")[2].dtype == np.int64
    assert d.dense_pairs("adjacency", max_bytes=108).sum() == 2
    with pytest.raises(RunDirError):
        d.dense_pairs("adjacency", max_bytes=107)
    assert d.dense_pairs("contact_force", max_bytes=864).sum() == 1.0
    with pytest.raises(RunDirError):
        d.dense_pairs("contact_force", max_bytes=863)
    assert d.dense_pairs("slip") is None
    half = RunData(path=None, scenario=paper, arrays=t3 | {"adjacency_pairs": pairs})
    assert half.pair_series("adjacency") is None  # pairs without offsets: not a series
    half = RunData(path=None, scenario=paper, arrays=t3 | {"adjacency_offsets": offsets})
    assert half.pair_series("adjacency") is None


def test_a_sparse_series_with_no_pair_at_all_keeps_its_dtypes_and_shapes():
    rec = Recorder(n=3, samples=2, dense_max_n=2, spool=False)
    for k in range(2):
        rec.add_sample({"t": 0.5 * k, "contact_force": PairValues(
            3, np.zeros((0, 2), np.int32), np.zeros(0, np.float32))})
    a = rec.arrays()
    assert a["contact_force_pairs"].shape == (0, 2) and a["contact_force_pairs"].dtype == np.int32
    assert a["contact_force_values"].shape == (0,)
    assert a["contact_force_values"].dtype == np.float64
    assert a["contact_force_offsets"].tolist() == [0, 0, 0]


THREE = ("robots=[{name='a', x_m=1.0, y_m=0.0, theta_rad=0.0, informed=true}, "
         "{name='b', x_m=1.5, y_m=0.0, theta_rad=0.0}, {name='c', x_m=1.5, y_m=0.6, "
         "theta_rad=0.0}]")


def _record_three(steps: int):
    """The arrays of ``steps`` + 1 control steps of THREE's pipeline (kinematic) recorded
    every step, stored sparse (teams above 2), the poses held at the start."""
    from rendezvous.run.pipeline import Pipeline

    sc = load_scenario("paper", overrides=[THREE]).for_backend("kinematic")
    pipe = Pipeline(sc, rng=np.random.default_rng(0))
    pose = sc.poses()
    rec = Recorder(n=3, steps=steps, log_every=1, dense_max_n=2)
    for k in range(steps + 1):
        rec.add(k, 0.02 * k, pose, pipe.step(pose, 0.02 * k), {})
    return rec.arrays()


def test_recorder_add_stores_the_step_under_its_names_and_the_directed_graph():
    """Three robots within R: followers b and c sense everyone, a senses nobody, so the
    sensed graph is (b, a), (b, c), (c, a), (c, b) and its undirected version a triangle,
    lambda2 = 3. Stored sparse (teams above 2): the adjacency keeps its direction."""
    a = _record_three(2)
    for key in ("t", "pose", "cmd", "cmd_limited", "cmd_applied", "phi",
                "collision_avoidance", "lambda2"):
        assert key in a, key
    assert a["phi"].shape == (3, 3) and np.all(np.isfinite(a["phi"]))
    np.testing.assert_allclose(a["lambda2"], 3.0, rtol=1e-12)
    got = a["adjacency_pairs"][a["adjacency_offsets"][0]:a["adjacency_offsets"][1]]
    assert sorted(map(tuple, got.tolist())) == [(1, 0), (1, 2), (2, 0), (2, 1)]


def test_lambda2_of_a_sparse_team_is_computed_on_its_schedule():
    """121 steps logged every step (122 records): about 50 lambda2 values a run, so every
    3rd record (ceil(122 / 50) = 3) and the last; NaN in between."""
    lam = _record_three(121)["lambda2"]
    want = [k for k in range(122) if k % 3 == 0 or k == 121]
    assert np.flatnonzero(np.isfinite(lam)).tolist() == want
    np.testing.assert_allclose(lam[want], 3.0, rtol=1e-12)
