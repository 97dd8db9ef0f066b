"""The recorder's stores, sample by sample (rendezvous.run.record): what a run folder's
arrays are made of, in memory and streamed to disk.

Each test records hand-made samples through :meth:`Recorder.add_sample` (no plant) and
checks the arrays against what was put in: shapes and dtypes of empty relations, the
dense/sparse boundary at exactly ``dense_max_n``, which arrays are spooled (read-only
maps of their files), who owns the spool, the memory a streamed sparse relation holds,
and the count. The last test runs a real kinematic swarm above DENSE_PAIRS_MAX_N and
recomputes each recorded lambda2 from the recorded adjacency (the Laplacian's second
eigenvalue by numpy), at the cadence the recorder promises.
"""

from __future__ import annotations

import numpy as np
import pytest

import rendezvous.run.loop as loop
import rendezvous.run.record as record
from rendezvous.run.backends import make_plant
from rendezvous.run.record import PairValues, Recorder
from rendezvous.scenario import load_scenario

N = 5  # above dense_max_n = 3 below: sparse; not a power of two, not the team of any test


def _sample(k: int, pairs, values=None, *, n: int = N) -> dict:
    return {"t": 0.25 * k, "pose": np.full((n, 3), float(k)),
            "contact": PairValues(n, np.asarray(pairs, dtype=np.int32).reshape(-1, 2),
                                  values, symmetric=True)}


@pytest.mark.parametrize("spool", [False, True])
def test_a_relation_that_never_holds_keeps_its_shapes_and_dtypes(tmp_path, spool):
    """No pair in any of 3 samples: (0, 2) int32 pairs, (0,) float64 values, offsets
    0, 0, 0, 0 (int64), in memory and streamed; nothing empty is listed as spooled."""
    rec = Recorder(n=N, samples=3, spool=spool, spool_dir=tmp_path, dense_max_n=3)
    for k in range(3):
        rec.add_sample(_sample(k, np.empty((0, 2)), np.empty(0)))
    a = rec.arrays()
    assert a["contact_pairs"].shape == (0, 2) and a["contact_pairs"].dtype == np.int32
    assert a["contact_values"].shape == (0,) and a["contact_values"].dtype == np.float64
    np.testing.assert_array_equal(a["contact_offsets"], [0, 0, 0, 0])
    assert a["contact_offsets"].dtype == np.int64
    assert "contact_pairs" not in a.spooled and "contact_values" not in a.spooled
    assert ("pose" in a.spooled) is spool
    a.close()


@pytest.mark.parametrize("spool", [False, True])
def test_a_single_row_reads_back(tmp_path, spool):
    """One symmetric pair (1, 3) with value 2.5 at sample 1 only: two directed rows."""
    rec = Recorder(n=N, samples=3, spool=spool, spool_dir=tmp_path, dense_max_n=3)
    rec.add_sample(_sample(0, np.empty((0, 2)), np.empty(0)))
    rec.add_sample(_sample(1, [[1, 3]], [2.5]))
    rec.add_sample(_sample(2, np.empty((0, 2)), np.empty(0)))
    a = rec.arrays()
    np.testing.assert_array_equal(a["contact_pairs"], [[1, 3], [3, 1]])
    np.testing.assert_array_equal(a["contact_values"], [2.5, 2.5])
    np.testing.assert_array_equal(a["contact_offsets"], [0, 0, 2, 2])
    a.close()


def test_streamed_arrays_are_read_only_maps_of_the_files_listed(tmp_path):
    rec = Recorder(n=N, samples=4, spool=True, spool_dir=tmp_path, dense_max_n=3)
    for k in range(4):
        rec.add_sample(_sample(k, [[0, 4], [2, 1]], [0.5 * k, 1.5]))
    a = rec.arrays()
    for key, shape, dtype in (("pose", (4, N, 3), np.float64), ("t", (4,), np.float64),
                              ("contact_pairs", (16, 2), np.int32),
                              ("contact_values", (16,), np.float64)):
        path, dt, sh = a.spooled[key]
        assert (np.dtype(dt), sh) == (np.dtype(dtype), shape), key
        assert path.is_file() and path.stat().st_size == np.dtype(dtype).itemsize * np.prod(shape)
        assert isinstance(a[key], np.memmap) and not a[key].flags.writeable, key
        assert a.spooled_file(key) == a.spooled[key]
    np.testing.assert_array_equal(a["pose"][:, 0, 0], [0.0, 1.0, 2.0, 3.0])
    np.testing.assert_array_equal(a["contact_values"][8:12], [1.0, 1.0, 1.5, 1.5])
    np.testing.assert_array_equal(a["contact_offsets"], [0, 4, 8, 12, 16])
    a.close()


def test_in_memory_arrays_list_no_spool(tmp_path):
    rec = Recorder(n=N, samples=2, spool=False, spool_dir=tmp_path, dense_max_n=3)
    for k in range(2):
        rec.add_sample(_sample(k, [[0, 1]], [3.0]))
    a = rec.arrays()
    assert a.spooled == {} and a.spool_dir is None
    assert not any(isinstance(v, np.memmap) for v in a.values())
    assert list(tmp_path.iterdir()) == []


def test_the_arrays_own_the_spool_after_they_are_taken(tmp_path):
    """Closing the recorder after :meth:`arrays` leaves the files to the arrays; closing
    the arrays removes them."""
    rec = Recorder(n=N, samples=2, spool=True, spool_dir=tmp_path, dense_max_n=3)
    for k in range(2):
        rec.add_sample(_sample(k, [[0, 1]], [3.0]))
    a = rec.arrays()
    rec.close()
    assert a.spool_dir.is_dir() and a.spooled["contact_pairs"][0].is_file()
    np.testing.assert_array_equal(a["contact_pairs"], [[0, 1], [1, 0], [0, 1], [1, 0]])
    a.close()
    assert not a.spool_dir.exists()


def test_a_recorder_closed_before_its_arrays_removes_its_spool(tmp_path):
    rec = Recorder(n=N, samples=2, spool=True, spool_dir=tmp_path, dense_max_n=3)
    rec.add_sample(_sample(0, [[0, 1]], [3.0]))
    (spool,) = list(tmp_path.iterdir())
    rec.close()
    assert not spool.exists()


def test_a_streamed_relation_holds_at_most_a_quarter_chunk_in_memory(tmp_path, monkeypatch):
    """With CHUNK_BYTES = 4096, 40 samples of 30 directed rows (240 bytes of pairs and 240
    of values each): the pieces waiting for the file never reach 1024 bytes, and the
    files hold every row."""
    monkeypatch.setattr(record, "CHUNK_BYTES", 4096)
    rec = Recorder(n=N, samples=40, spool=True, spool_dir=tmp_path, dense_max_n=3)
    pairs = [[i, j] for i in range(N) for j in range(i + 1, N)] + [[0, 1]] * 5  # 15 rows
    for k in range(40):
        rec.add_sample(_sample(k, pairs, np.arange(15.0) + k))
        for part in rec._sparse["contact"].parts():
            assert sum(p.nbytes for p in part.pieces) < 1024, (k, part.key)
    a = rec.arrays()
    assert a["contact_pairs"].shape == (1200, 2)
    np.testing.assert_array_equal(a["contact_values"][-30:], np.repeat(np.arange(15.0) + 39, 2))
    a.close()


def test_a_streamed_relation_flushes_when_it_reaches_a_quarter_chunk(tmp_path, monkeypatch):
    """Samples of 64 symmetric pairs: 128 directed rows, 1024 bytes of int32 pairs and
    1024 of float64 values, exactly CHUNK_BYTES / 4 = 1024: each is written at once."""
    monkeypatch.setattr(record, "CHUNK_BYTES", 4096)
    n = 20
    pairs = [[i, j] for i in range(n) for j in range(i + 1, n)][:64]
    rec = Recorder(n=n, samples=3, spool=True, spool_dir=tmp_path, dense_max_n=3)
    for k in range(3):
        rec.add_sample(_sample(k, pairs, np.full(64, 0.5 + k), n=n))
        for part in rec._sparse["contact"].parts():
            assert part.pieces == [] and part.file.tell() == 1024 * (k + 1), part.key
    a = rec.arrays()
    np.testing.assert_array_equal(a["contact_values"][256:], 2.5)
    a.close()


def test_dense_up_to_and_including_dense_max_n():
    """A team of exactly dense_max_n robots records (T, N, N); one more robot, sparse."""
    rec = Recorder(n=N, samples=1, dense_max_n=N)
    rec.add_sample(_sample(0, [[1, 2]], [4.0]))
    a = rec.arrays()
    assert a["contact"].shape == (1, N, N) and "contact_pairs" not in a
    assert a["contact"][0, 2, 1] == a["contact"][0, 1, 2] == 4.0
    rec = Recorder(n=N, samples=1, dense_max_n=N - 1)
    rec.add_sample(_sample(0, [[1, 2]], [4.0]))
    assert "contact" not in rec.arrays() and "contact_pairs" in rec.arrays()


def test_the_count_and_the_refusal_of_one_sample_too_many():
    rec = Recorder(n=N, samples=3, spool=False, dense_max_n=3)
    for k in range(3):
        assert rec.count == k
        rec.add_sample(_sample(k, [[0, 1]], [1.0]))
    assert rec.count == 3
    with pytest.raises(ValueError, match="holds 3 samples; one more was added"):
        rec.add_sample(_sample(3, [[0, 1]], [1.0]))
    assert rec.count == 3 and len(rec.arrays()["t"]) == 3


def _lambda2(n: int, pairs: np.ndarray) -> float:
    adj = np.zeros((n, n))
    adj[pairs[:, 0], pairs[:, 1]] = 1.0
    adj = np.maximum(adj, adj.T)
    return float(np.linalg.eigvalsh(np.diag(adj.sum(1)) - adj)[1])


def test_lambda2_of_a_large_team_at_its_cadence_from_the_recorded_graph():
    """65 robots (sparse) for 1.5 s at 0.02 s: 76 samples, so lambda2 is computed every
    2nd sample (ceil(76 / 50)) and at the last, NaN between; each computed value is the
    second eigenvalue of the Laplacian of that sample's recorded adjacency."""
    n = record.DENSE_PAIRS_MAX_N + 1
    sc = load_scenario("swarm", overrides=[f"swarm.n={n}", "duration_s=1.5"]
                       ).for_backend("kinematic")
    rng = np.random.default_rng(sc.seed)
    a = loop.simulate(sc, make_plant(sc, "kinematic", rng=rng), rng=rng).arrays
    lam, off = np.asarray(a["lambda2"]), np.asarray(a["adjacency_offsets"])
    assert len(lam) == 76
    want = np.zeros(76, dtype=bool)
    want[::2] = True
    want[-1] = True
    np.testing.assert_array_equal(np.isfinite(lam), want)
    pairs = np.asarray(a["adjacency_pairs"])
    for s in np.flatnonzero(want):
        assert lam[s] == pytest.approx(_lambda2(n, pairs[off[s]:off[s + 1]]), abs=1e-9), s
