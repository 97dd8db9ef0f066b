"""Sweeps and comparisons on a Ray cluster (`--engine ray`), on this machine only.

One two-node cluster (``ray.cluster_utils.Cluster``, one CPU per node, no dashboard,
small object stores) serves the module; this process is its driver. Ray binds to the
loopback interface: a single-machine setting (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``,
also passed to the CLI subprocesses) makes it use 127.0.0.1 instead of the machine's
address. Tests that remove a node add their own first.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest

os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"  # before ray reads it (subprocesses)

import ray  # noqa: E402
import ray._private.ray_constants as ray_constants  # noqa: E402
from ray.cluster_utils import Cluster  # noqa: E402

from rendezvous.cli import main  # noqa: E402
from rendezvous.core.metrics import METRIC_KEYS  # noqa: E402
from rendezvous.lab import ray_engine  # noqa: E402
from rendezvous.lab.ray_engine import RayExecutor  # noqa: E402
from rendezvous.lab.sweep import (  # noqa: E402
    RESULTS_JSONL,
    expand_runs,
    load_sweep,
    lost_row,
    read_results,
    run_one,
    run_sweep,
)

ray_constants.ENABLE_RAY_CLUSTER = False  # in case ray was imported before: loopback here too
NODE = dict(num_cpus=1, object_store_memory=80 * 2**20)

SPEC = """
name = "ray_{name}"
scenario = "paper"
backend = "mujoco"
set = ["perturbations.friction.wheel_mu_spread=0.1"]
seeds = {seeds}

[parameters]
"duration_s" = {duration}
"perturbations.friction.wheel_mu_scale" = [0.03, 1.0]
"perturbations.motor.torque_limit_scale" = [0.1, 1.0]
"""


def write_spec(tmp_path: Path, name: str, *, duration="[4.0]", seeds="[0, 1]") -> Path:
    p = tmp_path / f"{name}.toml"
    p.write_text(SPEC.format(name=name, duration=duration, seeds=seeds))
    return p


def strip(row: dict) -> dict:
    return {k: v for k, v in row.items() if k != "wall_time_s"}


def by_id(rows) -> dict:
    return {r["run_id"]: strip(r) for r in rows}


@pytest.fixture(scope="module")
def cluster():
    c = Cluster(initialize_head=True, head_node_args=dict(NODE, include_dashboard=False))
    c.add_node(**NODE)
    owned, how = ray_engine.connect(c.address)
    assert owned and c.address in how
    yield c
    ray.shutdown()
    c.shutdown()


def when(poll, action, timeout_s: float = 120.0, every_s: float = 0.05) -> threading.Thread:
    """Run ``action(value)`` in a thread once ``poll()`` returns a value other than None
    (asked every ``every_s``, for ``timeout_s`` at most)."""
    def watch():
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            value = poll()
            if value is not None:
                action(value)
                return
            time.sleep(every_s)
    t = threading.Thread(target=watch, daemon=True)
    t.start()
    return t


def when_rows(out: Path, n: int, action, timeout_s: float = 120.0) -> threading.Thread:
    """Run ``action(rows_seen)`` in a thread once ``out``'s table has ``n`` lines."""
    path = out / RESULTS_JSONL

    def rows():
        seen = len(path.read_bytes().splitlines()) if path.exists() else 0
        return seen if seen >= n else None

    return when(rows, action, timeout_s)


def sweep_tasks(spec):
    return [dict(scenario=spec.scenario, backend=spec.backend, overrides=list(r.overrides),
                 seed=r.seed, run_id=r.run_id, values=[list(kv) for kv in r.values],
                 policy=r.policy, run_dir=None) for r in expand_runs(spec)]


def add_warm_node(cluster):
    """A new node whose worker has already imported the sweep, registered and leased once.

    Without this the node's first run waits for a Python worker to start (seconds here),
    and the short runs elsewhere come back first: removing the node then drops a lease
    that never started, which Ray moves to another node without counting a retry, and
    nothing is lost. The removal tests need a node that is running a job.
    """
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    node = cluster.add_node(**NODE)
    cluster.wait_for_nodes()  # registered before the map sizes its window

    @ray.remote(num_cpus=1)
    def imported() -> str:
        import rendezvous.lab.sweep  # noqa: F401 - what the map's runs import
        return ray.get_runtime_context().get_node_id()

    here = NodeAffinitySchedulingStrategy(node.node_id, soft=False)
    assert ray.get(imported.options(scheduling_strategy=here).remote(), timeout=120) \
        == node.node_id
    return node


def running_on(node) -> list[tuple[int, float]]:
    """(pid, CPU s) of each worker of ``node`` executing a map's task now.

    The workers are the children of the node's raylet; one that executes a task has
    the process name ``ray::<function>`` (``ray::_call``: :class:`RayExecutor`'s),
    an idle one ``ray::IDLE``. Read from ``/proc`` (this machine's nodes only).
    """
    raylet = node.all_processes[ray_constants.PROCESS_TYPE_RAYLET][0].process.pid
    tick = os.sysconf("SC_CLK_TCK")
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            stat = Path(f"/proc/{d}/stat").read_text()
        except OSError:  # it ended meanwhile
            continue
        name = stat[stat.index("(") + 1:stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2:].split()
        if int(fields[1]) == raylet and name == "ray::_call":
            out.append((int(d), (int(fields[11]) + int(fields[12])) / tick))
    return out


def when_running(node, cpu_s: float, action, timeout_s: float = 120.0) -> threading.Thread:
    """Run ``action()`` in a thread once a worker of ``node`` has computed ``cpu_s`` CPU
    seconds of a task (its CPU time counted from when it was first seen executing one)."""
    first: dict[int, float] = {}

    def busy():
        for pid, cpu in running_on(node):
            if cpu - first.setdefault(pid, cpu) >= cpu_s:
                return pid
        return None

    return when(busy, lambda _pid: action(), timeout_s, every_s=0.02)


def test_same_rows_on_process_and_ray_and_run_dirs_on_every_node(cluster, tmp_path,
                                                                  monkeypatch):
    spec_path = write_spec(tmp_path, "eight")
    proc = run_sweep(load_sweep(spec_path), out=tmp_path / "process", workers=2,
                     progress=False)
    assert proc.ran == 8
    monkeypatch.chdir(tmp_path)  # a relative --out: workers write where the driver means
    assert main(["sweep", str(spec_path), "--out", "ray", "--engine", "ray", "--address",
                 cluster.address, "--keep-runs", "--quiet", "--no-summary"]) == 0
    rows = read_results(tmp_path / "ray")
    assert len(rows) == 8 and all(r["status"] == "ok" for r in rows)
    assert set(rows[0]) >= set(METRIC_KEYS)
    assert by_id(rows) == by_id(read_results(tmp_path / "process"))
    for r in rows:  # written by the workers, the metrics the row carries
        metrics = json.loads((tmp_path / "ray" / "runs" / r["run_id"] / "metrics.json")
                             .read_text())
        assert metrics["final_max_distance_to_goal_m"] == r["final_max_distance_to_goal_m"]
    assert sorted(p.name for p in (tmp_path / "ray" / "runs").iterdir()) == \
        sorted(r["run_id"] for r in rows)  # the check of the directory left nothing behind


def test_node_removed_mid_sweep_every_run_exactly_once(cluster, tmp_path):
    spec = load_sweep(write_spec(tmp_path, "removed", duration="[12.0]", seeds="[0, 1]"))
    node = add_warm_node(cluster)
    out = tmp_path / "out"
    seen = []
    watcher = when_rows(out, 2, lambda n: (seen.append(n), cluster.remove_node(node)))
    rep = run_sweep(spec, out=out, engine="ray", progress=False)
    watcher.join(5)
    assert seen and seen[0] < 8  # the node went while runs were left
    rows = read_results(out)
    assert rep.ran == 8 and len(rows) == 8
    assert len((out / RESULTS_JSONL).read_text().splitlines()) == 8
    assert sorted(r["run_id"] for r in rows) == sorted(r.run_id for r in expand_runs(spec))
    assert all(r["status"] == "ok" for r in rows), [r["message"] for r in rows]


def test_a_run_lost_past_the_retries_is_a_retryable_error_row(cluster, tmp_path):
    """Without retries, the runs on a removed node come back as status-error rows (which
    the next run of the sweep runs again); every other run is ok; none twice.

    The node goes while it executes a run: once its worker has computed 0.3 CPU s of one,
    of the 2 to 4 CPU s a 60 s run takes here (CPU time, so a loaded machine moves
    neither side: removing it after a number of rows came back lost no run under load).
    """
    spec = load_sweep(write_spec(tmp_path, "lost", duration="[60.0]", seeds="[0, 1]"))
    tasks = sweep_tasks(spec)
    node = add_warm_node(cluster)  # the last test removed one
    removed = []
    watcher = when_running(node, 0.3, lambda: (cluster.remove_node(node),
                                                removed.append(True)))
    rows = list(RayExecutor(max_retries=0).map_unordered(run_one, tasks, on_lost=lost_row))
    watcher.join(5)
    assert removed, "no run executed on the new node"
    assert sorted(r["run_id"] for r in rows) == sorted(t["run_id"] for t in tasks)
    lost = [r for r in rows if r["status"] == "error"]
    assert lost and all("lost on the Ray cluster after 0 retries" in r["message"] for r in lost)
    assert all(r["status"] == "ok" for r in rows if r not in lost)
    t = next(t for t in tasks if t["run_id"] == lost[0]["run_id"])
    assert set(lost[0]) == {"run_id", "seed", *dict(t["values"]), "status", "message",
                            "success"} and lost[0]["success"] is False


def test_killed_driver_resumes(cluster, tmp_path):
    """SIGKILL a CLI sweep that joined the cluster through RAY_ADDRESS, after some rows;
    rerunning the command finishes the table, every run once."""
    spec_path = write_spec(tmp_path, "killed", duration="[12.0]", seeds="[0, 1]")
    out = tmp_path / "out"
    err = open(tmp_path / "stderr.txt", "wb")
    env = dict(os.environ, RAY_ADDRESS=cluster.address)
    proc = subprocess.Popen([sys.executable, "-m", "rendezvous.cli", "sweep", str(spec_path),
                             "--out", str(out), "--engine", "ray", "--quiet", "--no-summary"],
                            stdout=subprocess.DEVNULL, stderr=err, env=env,
                            start_new_session=True)
    jsonl = out / RESULTS_JSONL
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if jsonl.exists() and len(jsonl.read_bytes().splitlines()) >= 2:
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    err.close()
    assert f"joined the Ray cluster at {cluster.address}" in (tmp_path / "stderr.txt").read_text()
    n_before = len(read_results(out))
    assert 2 <= n_before < 8
    assert main(["sweep", str(spec_path), "--out", str(out), "--engine", "ray", "--address",
                 cluster.address, "--quiet", "--no-summary"]) == 0
    rows = read_results(out)
    assert len(rows) == 8 and len(jsonl.read_text().splitlines()) == 8
    assert sorted(r["run_id"] for r in rows) == \
        sorted(r.run_id for r in expand_runs(load_sweep(spec_path)))
    assert all(r["status"] == "ok" for r in rows)


def gone(pid: int) -> bool:
    """Whether process ``pid`` has ended (a zombie not yet reaped counts as ended)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat[stat.rindex(")") + 2] in "ZX"


def test_ctrl_c_cancels_the_tasks_and_keeps_the_rows(cluster, tmp_path):
    """Ctrl-C once the 4 short runs are back and the long ones execute: the workers
    executing them are killed (``ray.cancel(force=True)``; a run that ended would leave its
    worker idle, alive), the cluster's CPUs come back, the rows stay."""
    spec = load_sweep(write_spec(tmp_path, "interrupted", duration="[2.0, 1200.0]",
                                 seeds="[0]"))  # 4 short runs, then 4 of 1200 s
    out = tmp_path / "out"
    busy: list[int] = []

    def interrupt(_rows):
        deadline = time.monotonic() + 60
        while not busy and time.monotonic() < deadline:
            busy.extend(pid for node in cluster.list_all_nodes() for pid, _ in running_on(node))
            time.sleep(0.02)
        os.kill(os.getpid(), signal.SIGINT)

    when_rows(out, 4, interrupt)
    # Python's own Ctrl-C handler: a process started as a background job has SIGINT ignored
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            run_sweep(spec, out=out, engine="ray", progress=False)
    finally:
        signal.signal(signal.SIGINT, previous)
    t0 = time.monotonic()
    rows = read_results(out)
    assert len(rows) >= 4 and all(r["status"] == "ok" for r in rows)
    assert busy, "no long run executed at the Ctrl-C"
    # bounds for a loaded machine (the release took more than 20 s beside a wheel build);
    # what tells a cancel from a run that ends is its worker's death, not the time
    while not all(gone(pid) for pid in busy) and time.monotonic() - t0 < 60:
        time.sleep(0.1)
    assert all(gone(pid) for pid in busy), busy
    total = ray.cluster_resources()["CPU"]
    while ray.available_resources().get("CPU", 0) < total and time.monotonic() - t0 < 60:
        time.sleep(0.1)
    assert ray.available_resources().get("CPU", 0) == total
    assert len(read_results(out)) == len(rows)


def test_compare_on_ray_gives_the_process_summary(cluster, tmp_path):
    args = ["compare", "--policies", "nf,consensus", "--episodes", "2", "--seed", "5",
            "--time-limit", "5", "--quiet"]
    assert main(args + ["--out", str(tmp_path / "process")]) == 0  # --jobs 1: inline
    assert main(args + ["--engine", "ray", "--address", cluster.address,
                        "--out", str(tmp_path / "ray")]) == 0

    def table(engine, name):
        with open(tmp_path / engine / name, newline="") as f:
            return [{k: v for k, v in r.items() if k not in ("wall_time_s_mean", "wall_time_s")}
                    for r in csv.DictReader(f)]

    assert table("ray", "summary.csv") == table("process", "summary.csv")
    assert table("ray", "episodes.csv") == table("process", "episodes.csv")
    assert len(table("ray", "episodes.csv")) == 4


def test_without_a_cluster_a_local_ray_with_the_workers_cpus(cluster, tmp_path):
    """``--address local`` (what no address means when no cluster is named or recorded,
    test_engines.py): the CLI starts its own Ray with --workers CPUs, same rows."""
    spec_path = write_spec(tmp_path, "local", seeds="[1]")
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    done = subprocess.run([sys.executable, "-m", "rendezvous.cli", "sweep", str(spec_path),
                           "--out", str(tmp_path / "ray"), "--engine", "ray", "--address",
                           "local", "--workers", "1", "--quiet", "--no-summary"],
                          capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "started a local Ray with 1 CPU in" in done.stderr
    ref = run_sweep(load_sweep(spec_path), out=tmp_path / "inline", workers=1, progress=False)
    assert ref.ran == 4
    assert by_id(read_results(tmp_path / "ray")) == by_id(read_results(tmp_path / "inline"))


# ----------------------------------------------------------------------------- a lost head

# A Ray head of its own (ray.cluster_utils, one CPU, its own temp folder), in a child
# process that prints its address and the PIDs of the head's processes, then waits.
_HEAD = """
import json, os, sys
import ray._private.ray_constants as rc
rc.ENABLE_RAY_CLUSTER = False
from ray.cluster_utils import Cluster
c = Cluster(initialize_head=True, head_node_args=dict(num_cpus=1, include_dashboard=False,
                                                      object_store_memory=80 * 2**20))
pids = [p.process.pid for procs in c.head_node.all_processes.values() for p in procs]
print(json.dumps({"address": c.address, "pids": pids}), flush=True)
sys.stdin.read()
"""

LOST_SPEC = """
name = "lost_head"
scenario = "paper"
backend = "kinematic"
seeds = [0, 1, 2, 3]

[parameters]
"duration_s" = [30.0]
"gains.k_v" = [2.0, 3.0]
"""


def _children(pids) -> set[int]:
    """Every live descendant of ``pids`` (read from /proc)."""
    parent = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            parent[int(entry)] = int(stat.rsplit(")", 1)[1].split()[1])
    found, frontier = set(), set(pids)
    while frontier:
        frontier = {p for p, pp in parent.items() if pp in frontier} - found
        found |= frontier
    return found


def _kill(pids) -> None:
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


@pytest.mark.parametrize("how", [signal.SIGKILL, signal.SIGSTOP], ids=["killed", "hung"])
def test_a_lost_head_ends_the_sweep_within_the_bound_and_the_process_engine_finishes_it(
        tmp_path, how):
    """A CLI sweep on a head of its own; once 2 rows are in, the head's processes are
    killed (or stopped: a hung head, which Ray retries for ever), by PID. The driver ends
    within --ray-timeout (plus one poll of the cluster) with exit 1 and a message naming
    the address, every row it wrote intact; then (once: how the head went does not
    matter there) the same command on the process engine completes the table, no run
    twice. Before: the hung case never ended (13 minutes seen), the killed one was ended
    by Ray after 60 s without a word."""
    bound = 5.0
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    # its own temp folder (ray_current_cluster, sessions), short: Ray's socket paths in it
    # must fit AF_UNIX's 107 bytes
    ray_tmp = tempfile.mkdtemp(prefix="rz-", dir="/tmp" if os.path.isdir("/tmp") else None)
    env["RAY_TMPDIR"] = ray_tmp
    head = subprocess.Popen([sys.executable, "-c", _HEAD], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=open(tmp_path / "head.txt", "w"),
                            env=env, text=True)
    driver = None
    started = [head.pid]
    try:
        line = head.stdout.readline()
        while line and not line.startswith("{"):  # (Ray may print a line of its own)
            line = head.stdout.readline()
        info = json.loads(line)
        spec = tmp_path / "lost.toml"
        spec.write_text(LOST_SPEC)
        out = tmp_path / "out"
        err = tmp_path / "stderr.txt"
        with open(err, "wb") as f:
            driver = subprocess.Popen(
                [sys.executable, "-m", "rendezvous.cli", "sweep", str(spec), "--out", str(out),
                 "--engine", "ray", "--address", info["address"], "--ray-timeout", str(bound),
                 "--quiet", "--no-summary"], stdout=subprocess.DEVNULL, stderr=f, env=env,
                start_new_session=True)
        started.append(driver.pid)
        jsonl = out / RESULTS_JSONL
        deadline = time.monotonic() + 240
        while driver.poll() is None and time.monotonic() < deadline:
            if jsonl.exists() and len(jsonl.read_bytes().splitlines()) >= 2:
                break
            time.sleep(0.05)
        assert driver.poll() is None, err.read_text()
        doomed = set(info["pids"]) | _children(info["pids"])  # the head's own, and workers
        started.extend(doomed)
        for pid in doomed:
            try:
                os.kill(pid, how)
            except ProcessLookupError:
                pass
        t0 = time.monotonic()
        rc = driver.wait(timeout=bound + 60)
        took = time.monotonic() - t0
        text = err.read_text()
        assert rc == 1, text
        assert took < bound + 6, (took, text)  # the bound, one poll (bound / 4) and slack
        assert "Traceback" not in text
        assert f"the Ray cluster at {info['address']} has not answered" in text
        rows = read_results(out)
        lines = jsonl.read_text().splitlines()
        assert 2 <= len(rows) < 8 and len(lines) == len(rows)  # no half-written row
        assert all(r["status"] == "ok" for r in rows)
        kept = by_id(rows)
        if how == signal.SIGSTOP:  # joining the hung head is bounded too
            t0 = time.monotonic()
            done = subprocess.run(
                [sys.executable, "-m", "rendezvous.cli", "sweep", str(spec), "--out",
                 str(tmp_path / "again"), "--engine", "ray", "--address", info["address"],
                 "--quiet", "--no-summary"], capture_output=True, text=True,
                env=dict(env, RENDEZVOUS_RAY_TIMEOUT_S=str(bound)), timeout=bound + 60)
            assert done.returncode == 2 and time.monotonic() - t0 < bound + 20, done.stderr
            assert f"did not answer within {bound:g} s" in done.stderr.splitlines()[-1]
    finally:
        _kill(started[1:])
        if driver is not None and driver.poll() is None:
            os.killpg(driver.pid, signal.SIGKILL)
        head.stdin.close()
        head.kill()
        head.wait()
        shutil.rmtree(ray_tmp, ignore_errors=True)
    if how == signal.SIGSTOP:
        return
    assert main(["sweep", str(spec), "--out", str(out), "--engine", "process", "--workers", "1",
                 "--quiet", "--no-summary"]) == 0
    rows = read_results(out)
    assert sorted(r["run_id"] for r in rows) == sorted(r.run_id for r in
                                                       expand_runs(load_sweep(spec)))
    assert len(jsonl.read_text().splitlines()) == 8
    assert all(by_id(rows)[k] == v for k, v in kept.items())  # the Ray rows as they were
