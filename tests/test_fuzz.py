"""Property tests (Hypothesis) of everything a user hands the package (issue 28).

Targets: the TOML scenario loader, the ``--set`` parser, sweep specs, the run-folder
reader (random keys, shapes and dtypes in trajectory.npz, random JSON) and the env
actions. The property is the same for each: the call returns a valid object or raises
the package's own error (:class:`~rendezvous.errors.RendezvousError`), never another
exception, within a time bound (a hang fails: a timer interrupts the call) and without
allocating more than a memory bound (numpy's and Python's allocations are traced).

``make test`` runs a few hundred examples per target with a fixed seed (the
``rendezvous`` profile, tests/conftest.py); ``HYPOTHESIS_PROFILE=fuzz`` runs many more,
randomly seeded (README, Development).
"""

from __future__ import annotations

import contextlib
import json
import signal
import string
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from rendezvous.errors import RendezvousError
from rendezvous.scenario import Scenario, apply_overrides, load_scenario, read_document
from rendezvous.scenario.document import _toml_value

BOUND_S = 10.0
"""Seconds one call may take (a loaded 2-core machine parses a scenario in ~10 ms)."""
BOUND_BYTES = 256 * 2**20
"""Bytes one call may allocate at its peak."""
SLOW = [HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much]


class _Hang(Exception):
    """A call ran past BOUND_S (raised by the timer; never the package's error)."""


@contextlib.contextmanager
def bounded():
    """Fail a call that runs past :data:`BOUND_S` or allocates more than :data:`BOUND_BYTES`."""
    def ring(*_):
        raise _Hang(f"ran past {BOUND_S} s")

    previous = signal.signal(signal.SIGALRM, ring)
    signal.setitimer(signal.ITIMER_REAL, BOUND_S)
    tracemalloc.start()
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert peak < BOUND_BYTES, f"allocated {peak / 2**20:.0f} MiB at the peak"


def valid_or_own_error(call):
    """``call()``'s result, or None when it raised the package's own error."""
    with bounded():
        try:
            return call()
        except RendezvousError:
            return None


# ----------------------------------------------------------------------------- values

NAMES = st.sampled_from(["x_m", "y_m", "name", "seed", "n", "robots", "constants", "goal",
                         "swarm", "timing", "gains", "robot", "perturbations", "friction",
                         "patches", "radius_m", "set", "backends", "mujoco", "k_v"])
KEYS = st.one_of(NAMES, st.text(string.ascii_letters + "_.[]0123456789 -", max_size=12))
SCALARS = st.one_of(
    st.booleans(),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-300, 1e300, -1.0, 0.5, 2.0, 1e9, 120.0]),
    st.text(max_size=12),
)
VALUES = st.recursive(SCALARS, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(KEYS, inner, max_size=4)), max_leaves=12)


class Deep:
    """A value nested ``depth`` levels deep, arrays or tables (written as TOML text by
    :func:`toml_value` without recursion: the test itself must not hit the stack limit)."""

    def __init__(self, depth: int, table: bool):
        self.depth, self.table = depth, table

    def __repr__(self) -> str:
        return f"Deep({self.depth}, table={self.table})"

    def toml(self) -> str:
        if self.table:
            return "{k = " * self.depth + "1" + "}" * self.depth
        return "[" * self.depth + "1" + "]" * self.depth


DEEP = st.builds(Deep, st.sampled_from([31, 33, 40, 500, 3000]), st.booleans())
VALUES_OR_DEEP = st.one_of(VALUES, VALUES, VALUES, DEEP)


def toml_value(v) -> str:
    """``v`` as an inline TOML value (keys quoted, tables inline; booleans and numbers as
    the package writes them)."""
    if isinstance(v, Deep):
        return v.toml()
    if isinstance(v, str):
        return json.dumps(v)  # every control character escaped
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {toml_value(x)}"
                               for k, x in v.items()) + "}"
    return _toml_value(v)


def toml_doc(doc: dict) -> str:
    return "".join(f"{json.dumps(str(k))} = {toml_value(v)}\n" for k, v in doc.items())


def paths(doc, prefix=()):
    """Every path (tuple of keys and indices) into ``doc``."""
    out = []
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(
        doc, list) else ()
    for k, v in items:
        out.append((*prefix, k))
        out.extend(paths(v, (*prefix, k)))
    return out


def edit(doc, path, value):
    """``doc`` with the value at ``path`` replaced (or a key added) by ``value``."""
    node = doc
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return doc


@st.composite
def mutated(draw, base: dict, edits: int = 3):
    """``base`` with a few values replaced, keys added or removed."""
    import copy

    doc = copy.deepcopy(base)
    for _ in range(draw(st.integers(0, edits))):
        where = paths(doc)
        if not where:
            break
        path = draw(st.sampled_from(where))
        kind = draw(st.sampled_from(["replace", "replace", "add", "drop"]))
        parent_path, last = path[:-1], path[-1]
        parent = doc
        for k in parent_path:
            parent = parent[k]
        if kind == "drop":
            del parent[last]
        elif kind == "add" and isinstance(parent, dict):
            parent[draw(KEYS)] = draw(VALUES_OR_DEEP)
        else:
            edit(doc, path, draw(VALUES_OR_DEEP))
    return doc


PAPER, _ = read_document("paper")
SWARM, _ = read_document("swarm")
SWARM = edit(SWARM, ("swarm", "n"), 12)  # a small team: the generator is not what is timed


# ----------------------------------------------------------------------------- targets


def _small_swarm(doc) -> bool:
    n = doc.get("swarm", {}).get("n") if isinstance(doc.get("swarm"), dict) else None
    return not (isinstance(n, int) and n > 200)  # a large valid team takes seconds by design


def _write(tmp_path_factory, text: str) -> Path:
    path = tmp_path_factory.mktemp("doc", numbered=True) / "doc.toml"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    return path


@settings(suppress_health_check=SLOW, max_examples=max(1, settings().max_examples // 4))
@given(text=st.text(max_size=300))
def test_any_text_is_a_scenario_or_its_own_error(text, tmp_path_factory):
    valid_or_own_error(lambda: load_scenario(_write(tmp_path_factory, text)))


@settings(suppress_health_check=SLOW)
@given(doc=st.one_of(mutated(PAPER), mutated(SWARM), mutated(SWARM),
                     st.dictionaries(KEYS, VALUES, max_size=6)))
def test_the_scenario_loader_gives_a_scenario_or_its_own_error(doc, tmp_path_factory):
    assume(_small_swarm(doc))
    path = _write(tmp_path_factory, toml_doc(doc))
    sc = valid_or_own_error(lambda: load_scenario(path))
    if sc is not None:
        assert isinstance(sc, Scenario) and sc.n >= 1
        from rendezvous.run.backends import check_run_size

        for backend in ("kinematic", "mujoco"):  # what a run checks before it builds
            valid_or_own_error(lambda b=backend: check_run_size(sc.for_backend(b), b))


PARTS = st.one_of(NAMES, st.sampled_from(["robots[0]", "robots[99]", "0", "7", "[1]", "", "a b",
                                          "x_m.y", "__class__"]),
                  st.text(string.printable, max_size=8))
OVERRIDE = st.builds(lambda parts, value, raw: ".".join(parts) + "=" + (raw if raw is not None
                                                                        else toml_value(value)),
                     st.lists(PARTS, min_size=1, max_size=5), VALUES,
                     st.one_of(st.none(), st.text(max_size=30)))


@settings(suppress_health_check=SLOW)
@given(overrides=st.lists(st.one_of(OVERRIDE, st.text(max_size=40)), min_size=1, max_size=4))
def test_the_set_parser_gives_a_scenario_or_its_own_error(overrides):
    doc = valid_or_own_error(lambda: apply_overrides(PAPER, overrides))
    assert doc is None or isinstance(doc, dict)
    sc = valid_or_own_error(lambda: load_scenario("paper", overrides=overrides))
    assert sc is None or isinstance(sc, Scenario)


SPEC = {"name": "fuzz", "scenario": "paper", "backend": "kinematic", "set": ["duration_s=1"],
        "seeds": [0, 1], "mode": "grid", "samples": 3,
        "parameters": {"gains.k_v": [1.0, 2.0],
                       "perturbations.sensing.position_noise_m": {"range": [0.0, 0.1], "num": 3},
                       "policy": ["nf", "consensus"]},
        "summary": {"metrics": ["time_to_rendezvous_s"]}}


@settings(suppress_health_check=SLOW)
@given(doc=mutated(SPEC, edits=4))
def test_a_sweep_spec_gives_a_spec_or_its_own_error(doc, tmp_path_factory):
    from rendezvous.lab.sweep import _MAX_RUNS, expand_runs, load_sweep, validate_runs

    path = _write(tmp_path_factory, toml_doc(doc))
    spec = valid_or_own_error(lambda: load_sweep(path))
    if spec is not None:
        runs = valid_or_own_error(lambda: expand_runs(spec))
        assert runs is not None and 1 <= len(runs) <= _MAX_RUNS
        valid_or_own_error(lambda: validate_runs(spec, runs[:2]))  # their scenarios


# -- run folders

CONTRACT = ["t", "pose", "cmd", "phi", "collision_avoidance", "adjacency", "informed",
            "body_radius", "goal", "edges", "qpos", "adjacency_pairs", "adjacency_offsets",
            "contact_force_pairs", "contact_force_values", "contact_force_offsets", "k_v"]
DTYPES = st.sampled_from([np.float64, np.float32, np.int64, np.int32, np.uint8, np.bool_,
                          np.complex128, np.dtype("<U3"), np.float16])
ARRAYS = hnp.arrays(DTYPES, hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=7))
JSON = st.recursive(st.one_of(st.none(), st.booleans(), st.integers(), st.floats(),
                              st.text(max_size=10)),
                    lambda inner: st.one_of(st.lists(inner, max_size=3),
                                            st.dictionaries(st.text(max_size=25), inner,
                                                            max_size=3)), max_leaves=8)


@pytest.fixture(scope="module")
def good_run(tmp_path_factory):
    from rendezvous.run.loop import run

    out = tmp_path_factory.mktemp("fuzz_run") / "run"
    run(load_scenario("paper", overrides=["duration_s=0.1"]), backend="kinematic", out=out,
        progress=False)
    with np.load(out / "trajectory.npz") as z:
        return out, {k: z[k] for k in z.files}


@settings(suppress_health_check=[*SLOW, HealthCheck.function_scoped_fixture])
@given(keep=st.sets(st.sampled_from(CONTRACT)),
       changed=st.dictionaries(st.one_of(st.sampled_from(CONTRACT), st.text(
           string.ascii_letters, min_size=1, max_size=6)), ARRAYS, max_size=4),
       offsets=st.lists(st.integers(-3, 30), max_size=8),
       run_json=st.one_of(JSON, st.binary(max_size=30)),
       metrics_json=st.one_of(JSON, st.builds(lambda v: {"time_to_rendezvous_s": v}, JSON)))
def test_the_run_folder_reader_gives_a_run_or_its_own_error(keep, changed, offsets, run_json,
                                                            metrics_json, good_run,
                                                            tmp_path_factory):
    import shutil

    from rendezvous.run.rundir import read_run
    from rendezvous.viz.plan import plan_frames, video_end_time

    base, arrays = good_run
    d = tmp_path_factory.mktemp("rundir", numbered=True) / "run"
    shutil.copytree(base, d)
    new = {k: v for k, v in arrays.items() if k in keep}
    new.update(changed)
    if offsets:
        new["adjacency_offsets"] = np.array(offsets, dtype=np.int64)
    np.savez(d / "trajectory.npz", **new)
    (d / "run.json").write_bytes(run_json if isinstance(run_json, bytes)
                                 else json.dumps(run_json).encode())
    (d / "metrics.json").write_text(json.dumps(metrics_json))
    data = valid_or_own_error(lambda: read_run(d))
    if data is None:
        return
    with bounded():  # what figures and video read, on a run the reader let through
        assert data.pose.shape == (len(data.t), data.n, 3)
        for value in (data.informed, data.body_radius, data.collision_avoidance):
            assert len(value) in (data.n, len(data.t))
        assert data.goal.shape == (3,) and data.edges.shape[1] == 2
        assert np.all((data.edges >= 0) & (data.edges < data.n))
        data.avoidance_off_time()
        assert len(data.names) == data.n and isinstance(data.backend, str)
        for index in (0, len(data.t) - 1):
            data.pairs_at("adjacency", index)
        m = data.metrics or {}
        ttr = m.get("time_to_rendezvous_s")
        end = video_end_time(data.t, "rendezvous",
                             rendezvous_s=ttr if isinstance(ttr, int | float) else None)
        plan_frames(data.t, fps=30.0, speed=4.0, end_s=end)


def test_an_npz_that_declares_a_huge_array_is_refused_before_it_is_loaded(good_run, tmp_path):
    """A few bytes of zip can declare 8 TB of zeros: the headers are read first."""
    import shutil
    import zipfile

    from rendezvous.run.rundir import RunDirError, read_run

    base, arrays = good_run
    d = tmp_path / "run"
    shutil.copytree(base, d)
    np.savez(d / "trajectory.npz", **arrays)
    header = {"descr": "<f8", "fortran_order": False, "shape": (10**12,)}
    with zipfile.ZipFile(d / "trajectory.npz", "a", compression=zipfile.ZIP_DEFLATED) as zf:
        with zf.open("bomb.npy", "w") as f:
            np.lib.format.write_array_header_1_0(f, header)
    with bounded(), pytest.raises(RunDirError, match="would take 8e\\+03 GB"):
        read_run(d)


# -- env actions

ACTION_ARRAYS = st.one_of(
    hnp.arrays(DTYPES, hnp.array_shapes(min_dims=0, max_dims=4, min_side=0, max_side=7),
               elements=None),
    hnp.arrays(np.float64, st.sampled_from([(6, 2), (2, 6, 2), (2,)]),
               elements=st.floats(allow_nan=True, allow_infinity=True, width=64)),
    st.recursive(SCALARS, lambda inner: st.lists(inner, max_size=6), max_leaves=16),
)


@pytest.fixture(scope="module")
def envs():
    import rendezvous.env as renv

    dm = renv.load("paper", time_limit=1.0)
    dm.reset()
    vec = renv.vector_env("paper", num_envs=2, time_limit=1.0)
    vec.reset(seed=0)
    vec.step(np.zeros((2, 6, 2)))  # its kernels compiled (on a cold cache) outside the bound
    vec.reset(seed=0)
    return dm, vec


@settings(suppress_health_check=[*SLOW, HealthCheck.function_scoped_fixture])
@given(action=ACTION_ARRAYS)
def test_an_env_action_is_applied_or_refused_with_its_own_error(action, envs):
    dm, vec = envs
    cmd = valid_or_own_error(lambda: dm.task.action_to_command(action, dm.physics))
    if cmd is not None:  # the same box, whatever came in: (v, omega) within the limits
        assert cmd.shape == (6, 2) and cmd.dtype == np.float64 and np.all(np.isfinite(cmd))
        assert np.all(np.abs(cmd[:, 0]) <= dm.task.v_max + 1e-12)
    out = valid_or_own_error(lambda: vec.step(action))
    if out is not None:
        assert out[1].shape == (2, 6)
