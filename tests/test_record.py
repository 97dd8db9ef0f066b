"""Recording large teams (rendezvous.run.record): bounded memory, sparse pairwise arrays,
the recording streamed to disk, runs refused before they start when it would not fit."""

from __future__ import annotations

import numpy as np
import pytest

import rendezvous.run.loop as loop
import rendezvous.run.record as record
import rendezvous.sim.plants.mujoco as plant_module
from rendezvous.cli import main
from rendezvous.run.backends import make_plant
from rendezvous.run.record import PairValues, Recorder, RecordingTooLarge, samples_of
from rendezvous.run.rundir import atomic_savez, read_run
from rendezvous.scenario import load_scenario


def _swarm(n: int, duration_s: float):
    return load_scenario("swarm", overrides=[f"swarm.n={n}", f"duration_s={duration_s}"])


def _recorded(n: int, duration_s: float, backend: str = "mujoco") -> dict:
    sc = _swarm(n, duration_s).for_backend(backend)
    rng = np.random.default_rng(sc.seed)
    traj = loop.simulate(sc, make_plant(sc, backend, rng=rng), rng=rng)
    return traj.arrays


def _nbytes(arrays) -> dict[str, int]:
    return {k: int(np.asarray(v).nbytes) for k, v in arrays.items()}


# ----------------------------------------------------------------------------- T x N


def test_recorded_arrays_grow_no_faster_than_T_times_N():
    """Above the dense threshold (N > 64) no recorded array grows faster than T N:
    doubling N or T at most doubles each array (plus one sample), and every array is
    below 80 bytes per robot and sample (qpos, 9 floats a robot, is the largest)."""
    n, dur = 70, 0.2  # 11 samples
    base = _recorded(n, dur)
    wide = _recorded(2 * n, dur)
    long = _recorded(n, 2 * dur)
    assert "contact_force" not in base and "adjacency" not in base
    assert {"contact_force_pairs", "contact_force_values", "contact_force_offsets",
            "adjacency_pairs", "adjacency_offsets"} <= set(base)
    t_base, t_long = len(base["t"]), len(long["t"])
    assert t_long == 2 * t_base - 1
    sizes = {k: _nbytes(a) for k, a in (("base", base), ("wide", wide), ("long", long))}
    for key, b in sizes["base"].items():
        timed = np.ndim(base[key]) >= 1 and len(base[key]) in (t_base, t_base + 1)
        per_row = max(1, b // max(1, len(base[key])))
        if not timed and not key.endswith("_pairs") and not key.endswith("_values"):
            continue  # per-robot constants (informed, k_v, ...), edges, goal
        for other, factor in (("wide", 2), ("long", 2)):
            grown = sizes[other][key]
            # sparse arrays: pairs per sample can grow with the team, never beyond O(N)
            limit = factor * b + 2 * per_row + (6 * 2 * n * t_long * 12 if key.endswith(
                ("_pairs", "_values")) else 0)
            assert grown <= limit, (key, other, b, grown)
        assert b <= 80 * (t_base + 1) * (n + 8), (key, b)


def test_dense_pairwise_arrays_below_the_threshold():
    arrays = _recorded(12, 0.1)
    t = len(arrays["t"])
    assert arrays["contact_force"].shape == (t, 12, 12)
    assert arrays["adjacency"].shape == (t, 12, 12) and arrays["adjacency"].dtype == bool
    assert not any(k.endswith(("_pairs", "_offsets")) for k in arrays)


# ----------------------------------------------------------------------------- sparse = dense


def test_sparse_recording_reads_back_as_the_dense_one(tmp_path, monkeypatch):
    """The same colliding run recorded dense and, with the threshold lowered, sparse:
    every array, and the pairwise ones densified by the reader, equal bit for bit."""
    sc = _swarm(30, 3.0)
    loop.run(sc, backend="mujoco", out=tmp_path / "dense")
    monkeypatch.setattr(loop, "ADJACENCY_MAX_N", 10)
    monkeypatch.setattr(plant_module, "DENSE_PAIRS_MAX_N", 10)
    monkeypatch.setattr(record, "IN_MEMORY_MAX_BYTES", 0)  # and streamed to disk
    loop.run(sc, backend="mujoco", out=tmp_path / "sparse")
    dense, sparse = read_run(tmp_path / "dense"), read_run(tmp_path / "sparse")
    assert sorted(set(sparse.arrays) - set(dense.arrays)) == [
        "adjacency_offsets", "adjacency_pairs", "contact_force_offsets", "contact_force_pairs",
        "contact_force_values"]
    for key, a in dense.arrays.items():
        if key in ("adjacency", "contact_force", "lambda2"):  # lambda2: sampled above N = 10
            continue
        assert a.tobytes() == sparse.arrays[key].tobytes(), key
    force = dense.arrays["contact_force"]
    assert force.max() > 1.0  # the robots did push each other
    assert sparse.dense_pairs("contact_force").tobytes() == force.tobytes()
    assert sparse.dense_pairs("adjacency").tobytes() == dense.arrays["adjacency"].tobytes()
    k = int(np.argmax(force.max(axis=(1, 2))))
    pairs, values = sparse.pairs_at("contact_force", k)
    dpairs, dvalues = dense.pairs_at("contact_force", k)
    order = np.lexsort(pairs.T[::-1])
    np.testing.assert_array_equal(pairs[order], dpairs)
    np.testing.assert_array_equal(values[order], dvalues)
    lam = sparse.arrays["lambda2"]
    ok = np.isfinite(lam)
    np.testing.assert_allclose(lam[ok], dense.arrays["lambda2"][ok], rtol=1e-9, atol=1e-12)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # spool removed


def test_densifying_refuses_what_would_not_fit(tmp_path, monkeypatch):
    monkeypatch.setattr(loop, "ADJACENCY_MAX_N", 2)
    monkeypatch.setattr(plant_module, "DENSE_PAIRS_MAX_N", 2)
    loop.run(_swarm(6, 0.1), backend="mujoco", out=tmp_path)
    data = read_run(tmp_path)
    assert data.dense_pairs("adjacency").shape == (6, 6, 6)
    with pytest.raises(Exception, match="pair_series"):
        data.dense_pairs("contact_force", max_bytes=100)


# ----------------------------------------------------------------------------- the recorder


def _samples(rng, count: int, n: int):
    for k in range(count):
        m = int(rng.integers(0, 3 * n))
        pairs = np.sort(rng.integers(0, n, (m, 2)), axis=1)
        yield {"t": 0.02 * k, "pose": rng.normal(size=(n, 3)), "flag": bool(k % 3),
               "count": np.int32(k), "force": PairValues(n, pairs.astype(np.int32),
                                                         rng.uniform(size=m)),
               "adj": PairValues(n, rng.integers(0, n, (m, 2)), symmetric=False)}


@pytest.mark.parametrize("stop", [0, 1, 37, 50])
def test_streamed_recording_equals_the_one_in_memory(tmp_path, monkeypatch, stop):
    monkeypatch.setattr(record, "CHUNK_BYTES", 3000)  # many chunks
    n, total = 80, 50
    results = []
    for spool in (False, True):
        rec = Recorder(n=n, samples=total, spool=spool, spool_dir=tmp_path / "spool")
        for sample in _samples(np.random.default_rng(4), stop, n):
            rec.add_sample(sample)
        assert rec.spooled == (spool and stop > 0)
        results.append(rec.arrays())
    mem, disk = results
    assert list(mem) == list(disk)
    for key in mem:
        assert mem[key].dtype == disk[key].dtype and mem[key].shape == disk[key].shape, key
        assert mem[key].tobytes() == disk[key].tobytes(), key
    if stop:
        assert len(mem["t"]) == stop and mem["flag"].dtype == bool
        assert isinstance(disk["pose"], np.memmap) and disk.spooled_file("pose")
        assert mem["force_offsets"][-1] == 2 * len(mem["force_values"]) // 2
        assert len(mem["force_pairs"]) == len(mem["force_values"])
    atomic_savez(tmp_path / "mem.npz", mem)
    atomic_savez(tmp_path / "disk.npz", disk)
    with np.load(tmp_path / "mem.npz") as a, np.load(tmp_path / "disk.npz") as b:
        assert a.files == b.files
        for key in a.files:
            assert a[key].tobytes() == b[key].tobytes() and a[key].shape == b[key].shape, key
    spool_dir = disk.spool_dir
    disk.close()
    assert spool_dir is None or not spool_dir.exists()


def test_recorder_refuses_a_changing_sample():
    rec = Recorder(n=2, samples=3, spool=False)
    rec.add_sample({"a": np.zeros(2)})
    with pytest.raises(ValueError, match="shape"):
        rec.add_sample({"a": np.zeros(3)})
    with pytest.raises(ValueError, match="appeared"):
        rec.add_sample({"a": np.zeros(2), "b": 1.0})


# ----------------------------------------------------------------------------- estimate


@pytest.mark.parametrize("backend", ["mujoco", "kinematic"])
def test_estimate_matches_what_is_recorded(backend):
    sc = load_scenario("paper", overrides=["duration_s=1"]).for_backend(backend)
    rng = np.random.default_rng(0)
    plant = make_plant(sc, backend, rng=rng)
    arrays = loop.simulate(sc, plant, rng=rng, log_every=5).arrays
    t = len(arrays["t"])
    assert t == samples_of(50, 5) == 11
    timed = sum(np.asarray(v).nbytes for v in arrays.values()
                if np.ndim(v) >= 1 and len(v) == t)
    est = record.estimate_recording(n=sc.n, samples=t, backend=backend,
                                    nq=getattr(getattr(plant, "model", None), "nq", None))
    assert abs(est.total_bytes - timed) <= 0.05 * timed, (est.total_bytes, timed)


def test_a_recording_that_does_not_fit_is_refused_before_anything_is_built(tmp_path,
                                                                           monkeypatch):
    built = []
    monkeypatch.setitem(loop.BACKENDS, "kinematic",
                        lambda sc, rng: built.append(1))  # would fail if reached
    monkeypatch.setattr(record, "_available_memory", lambda: 10**8)  # a small machine
    sc = load_scenario("swarm", overrides=["swarm.n=200", "duration_s=1000"])  # in RUN_LIMITS
    with pytest.raises(RecordingTooLarge, match=r"--log-every \d+ records every") as info:
        loop.run(sc, backend="kinematic", out=tmp_path / "x")
    assert "log_every" in str(info.value) and "GB" in str(info.value)
    assert not built and not (tmp_path / "x").exists()


def test_cli_says_so_in_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(record, "_available_memory", lambda: 10**8)  # a small machine
    rc = main(["run", "swarm", "--set", "swarm.n=200", "--set", "duration_s=1000",
               "--backend", "kinematic", "--out", str(tmp_path / "x"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "--log-every" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


# ----------------------------------------------------------------------------- plant


@pytest.mark.parametrize("fast", [True, False])
def test_unrecorded_periods_keep_the_state_and_skip_the_signals(fast):
    sc = _swarm(12, 1.0).for_backend("mujoco")
    rng = np.random.default_rng(5)
    cmds = np.stack([rng.uniform(-0.05, 0.25, (150, sc.n)), rng.normal(0, 1.5, (150, sc.n))],
                    -1)
    plants = [make_plant(sc, "mujoco", rng=np.random.default_rng(0), fast_path=fast)
              for _ in range(2)]
    recs = [[], []]
    for k, c in enumerate(cmds):
        for j, plant in enumerate(plants):
            keep = j == 0 or k % 3 == 2
            plant.step(c, record=keep)
            if keep:
                recs[j].append((k, plant.record()))
            else:
                with pytest.raises(RuntimeError, match="record=False"):
                    plant.record()
    a, b = plants
    assert a.data.qpos.tobytes() == b.data.qpos.tobytes()
    assert a.data.qvel.tobytes() == b.data.qvel.tobytes()
    every = dict(recs[0])
    for k, rec in recs[1]:
        for key, value in rec.items():
            assert np.asarray(value).tobytes() == np.asarray(every[k][key]).tobytes(), key
    assert max(r["contact_force"].max() for _, r in recs[0]) > 0.5  # they touched


def test_the_first_sample_is_checked_before_the_first_step(monkeypatch):
    """A dense neighbour graph holds many more pairs than the N the estimate assumes:
    the recorder measures its first sample and refuses before the plant moves."""
    sc = load_scenario("swarm", overrides=["swarm.n=120", "duration_s=40",
                                           "topology=\"proximity\""])
    rng = np.random.default_rng(sc.seed)
    plant = make_plant(sc, "kinematic", rng=rng)
    from scipy.spatial import cKDTree

    directed = 2 * len(cKDTree(sc.poses()[:, :2]).query_pairs(sc.constants.sensing_radius_m))
    assert directed > 3 * sc.n  # a dense graph: the estimate's N rows are far too few
    steps = int(round(sc.duration_s / sc.timing.control_dt_s))
    formula = record.estimate_recording(n=sc.n, samples=samples_of(steps, 1),
                                        backend="kinematic").total_bytes
    monkeypatch.setattr(record, "IN_MEMORY_MAX_BYTES", 0)
    free = 2 * formula + 1  # what the estimate from N alone needs: it would pass
    monkeypatch.setattr(record.shutil, "disk_usage",
                        lambda path: type("U", (), {"free": free})())
    record.check_recording(n=sc.n, steps=steps, log_every=1, backend="kinematic")
    with pytest.raises(RecordingTooLarge, match="--log-every"):
        loop.simulate(sc, plant, rng=rng)
    assert plant.time_s == 0.0


def test_an_interrupt_after_an_unrecorded_period_records_one_more_period(monkeypatch):
    """With --log-every K on MuJoCo the periods between records skip the contact forces
    (record=False); a stop signal seen after such a period steps one more, recorded,
    period and records it (the plant refuses record() after an unrecorded period)."""
    sc = load_scenario("paper", overrides=["duration_s=1"]).for_backend("mujoco")
    rng = np.random.default_rng(sc.seed)
    plant = make_plant(sc, "mujoco", rng=rng)
    calls = {"n": 0}

    def stop():  # the signal arrives before control step 7 (not a recorded one)
        calls["n"] += 1
        return 15 if calls["n"] > 7 else None

    monkeypatch.setattr(loop, "stop_requested", stop)
    traj = loop.simulate(sc, plant, rng=rng, log_every=5)
    assert traj.interrupted == 15 and traj.fault is None
    dt = sc.timing.control_dt_s
    np.testing.assert_allclose(traj.arrays["t"], [0.0, 5 * dt, 8 * dt])  # k = 0, 5, then 8
    assert traj.arrays["contact_force"].shape[0] == 3
