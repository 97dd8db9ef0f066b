"""Sweeps under failure: one writer per folder, workers that die with their parent,
transient failures retried, every run validated before the first starts.

Each test reproduces a failure measured on the code before the change (issue 12).
Kills and signals are real, sent to a real ``rendezvous sweep`` process.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rendezvous.cli import main
from rendezvous.lab.lock import lock_holder
from rendezvous.lab.sweep import (
    RESULTS_CSV,
    RESULTS_JSONL,
    expand_runs,
    load_sweep,
    read_results,
    run_sweep,
)

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, PYTHONPATH=str(ROOT), MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))

SPEC = """
name = "tiny"
description = "test sweep"
scenario = "paper"
backend = "kinematic"
set = ["duration_s={duration}"]
seeds = [0, 1]

[parameters]
"perturbations.sensing.position_noise_m" = [0.0, 0.05]
"{second}" = {values}
"""


def write_spec(tmp_path: Path, *, duration=1.0, second="perturbations.sensing.dropout_probability",
               values="[0.0, 0.3]") -> Path:
    p = tmp_path / "spec.toml"
    p.write_text(SPEC.format(duration=duration, second=second, values=values))
    return p


def start_sweep(spec: Path, out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "rendezvous.cli", "sweep", str(spec), "--out",
                             str(out), "--quiet", "--no-summary", *extra], env=ENV,
                            start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def alive(pid: int) -> bool:
    """The process exists and is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def children(pid: int) -> set[int]:
    out: set[int] = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out |= {int(x) for x in (task / "children").read_text().split()}
        except OSError:
            pass
    return out


def wait_for(cond, what: str, timeout: float = 120, proc=None) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if proc is not None:
            assert proc.poll() is None, f"the sweep ended before {what}: {proc.communicate()}"
        assert time.monotonic() < deadline, f"no {what} within {timeout} s"
        time.sleep(0.05)


def kill_all(proc: subprocess.Popen, pids=()) -> None:
    for pid in pids:
        if alive(pid):
            os.kill(pid, signal.SIGKILL)
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def csv_ids(out: Path) -> list[str]:
    with open(out / RESULTS_CSV, newline="") as f:
        return [r["run_id"] for r in csv.DictReader(f)]


def jsonl_ids(out: Path) -> list[str]:
    return [json.loads(line)["run_id"] for line in (out / RESULTS_JSONL).read_text().splitlines()]


needs_proc = pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs /proc")


@needs_proc
def test_a_second_sweep_on_the_folder_is_refused_naming_the_holder(tmp_path):
    """Before: both ran everything, 16 rows for 8 run ids in both tables."""
    spec = write_spec(tmp_path, duration=3000.0)  # runs long enough to overlap
    out = tmp_path / "out"
    first = start_sweep(spec, out, "--workers", "1")
    try:
        wait_for(lambda: (lock_holder(out) or {}).get("pid") == first.pid, "lock", proc=first)
        second = subprocess.run([sys.executable, "-m", "rendezvous.cli", "sweep", str(spec),
                                 "--out", str(out), "--quiet", "--no-summary"], env=ENV,
                                capture_output=True, text=True, timeout=120)
        assert second.returncode == 2, second.stderr
        assert f"pid {first.pid}" in second.stderr and "Traceback" not in second.stderr
        assert len(second.stderr.strip().splitlines()) == 1
        os.killpg(first.pid, signal.SIGTERM)  # SIGTERM ends a sweep like Ctrl-C
        _, err = first.communicate(timeout=60)
        assert first.returncode == 143, err
        assert "rerun" in err and "Traceback" not in err
    finally:
        kill_all(first)
    ids = jsonl_ids(out) if (out / RESULTS_JSONL).exists() else []
    assert len(ids) == len(set(ids)) and csv_ids(out) == ids


@needs_proc
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_workers_end_within_seconds_when_the_parent_dies(tmp_path, sig):
    """Before: the workers of a killed sweep were still running 86 s later."""
    spec = write_spec(tmp_path, duration=3000.0)
    out = tmp_path / "out"
    parent = start_sweep(spec, out, "--workers", "2")
    workers: set[int] = set()
    try:
        def two_workers() -> bool:
            workers.clear()
            workers.update(p for p in children(parent.pid)
                           if "spawn_main" in Path(f"/proc/{p}/cmdline").read_text()
                           if alive(p))
            return len(workers) == 2

        wait_for(two_workers, "two workers", proc=parent)
        time.sleep(1.0)  # into their runs
        os.kill(parent.pid, sig)  # the parent alone, not its process group
        parent.wait(timeout=60)
        wait_for(lambda: not any(alive(p) for p in workers), "end of the workers", timeout=30)
        if sig == signal.SIGTERM:
            assert parent.returncode == 143
    finally:
        kill_all(parent, workers)


def test_a_run_that_failed_outside_its_scenario_is_retried(tmp_path, capsys):
    """A run directory that cannot be written (here: a kept run whose metrics.json was
    edited by hand is in its place, which rendezvous does not replace) makes an error
    row; the sweep says so (exit 1) and the next run retries it. Before: the error row
    counted as done forever, and the summary as a failure."""
    import shutil

    from rendezvous.run.loop import run
    from rendezvous.scenario import load_scenario

    spec_path = write_spec(tmp_path)
    out = tmp_path / "out"
    spec = load_sweep(spec_path)
    run_sweep(spec, out=out, workers=1, progress=False, keep_runs=True, max_runs=2)
    blocked = expand_runs(spec)[3].run_id
    run(load_scenario("paper", overrides=["duration_s=0.1"]), backend="kinematic",
        out=out / "runs" / blocked)
    (out / "runs" / blocked / "metrics.json").write_text("{}")  # edited: no longer ours
    argv = ["sweep", str(spec_path), "--out", str(out), "--workers", "1", "--quiet",
            "--keep-runs"]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "1 runs failed for a reason outside their scenario" in err and blocked in err
    rows = {r["run_id"]: r for r in read_results(out)}
    assert rows[blocked]["status"] == "error" and len(rows) == 8
    assert "not counted: 1 runs" in (out / "summary.md").read_text()
    assert json.loads((out / "summary.json").read_text())["runs"] == 7
    shutil.rmtree(out / "runs" / blocked)
    assert main(argv) == 0
    assert "1 retried" in capsys.readouterr().out
    rows = read_results(out)
    assert len(rows) == 8 and all(r["status"] == "ok" for r in rows)
    assert sorted(jsonl_ids(out)) == sorted(csv_ids(out)) == sorted(r["run_id"] for r in rows)
    assert (out / "runs" / blocked / "metrics.json").is_file()


def test_an_unwritable_runs_folder_is_refused_before_anything_runs(tmp_path, capsys):
    """Before: every run simulated, then became an error row; the sweep exited 0."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "runs").write_text("not a folder")
    rc = main(["sweep", str(write_spec(tmp_path)), "--out", str(out), "--workers", "1",
               "--quiet", "--keep-runs"])
    err = capsys.readouterr().err
    assert rc == 2 and "runs" in err and len(err.strip().splitlines()) == 1
    assert read_results(out) == []


def test_every_run_is_validated_before_the_first_starts(tmp_path, capsys):
    """A value out of range was found only when its run started (an invalid row)."""
    spec = write_spec(tmp_path, second="constants.sensing_radius_m", values="[2.0, -1.0]")
    out = tmp_path / "out"
    rc = main(["sweep", str(spec), "--out", str(out), "--workers", "1", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert "constants.sensing_radius_m=-1.0" in err and "seed 0" in err
    assert read_results(out) == []


def test_a_lock_left_by_a_dead_process_is_taken_over(tmp_path):
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    out = tmp_path / "out"
    argv = ["sweep", str(write_spec(tmp_path)), "--out", str(out), "--workers", "1", "--quiet",
            "--no-summary"]
    assert main([*argv, "--max-runs", "1"]) == 0
    (out / ".lock").write_text(json.dumps({"pid": gone.pid, "host": "here", "since": 0}))
    assert main(argv) == 0
    assert len(read_results(out)) == 8


@needs_proc
def test_a_killed_worker_ends_the_sweep_and_its_run_is_retried(tmp_path):
    spec = write_spec(tmp_path, duration=20.0)
    out = tmp_path / "out"
    parent = start_sweep(spec, out, "--workers", "2")
    workers: set[int] = set()
    try:
        def a_worker() -> bool:
            workers.update(p for p in children(parent.pid)
                           if "spawn_main" in Path(f"/proc/{p}/cmdline").read_text())
            return bool(workers)

        wait_for(a_worker, "a worker", proc=parent)
        time.sleep(0.5)
        os.kill(min(workers), signal.SIGKILL)
        _, err = parent.communicate(timeout=120)
        assert parent.returncode == 1 and "worker died" in err
    finally:
        kill_all(parent, workers)
    before = len(read_results(out))
    assert before < 8
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "2", "--quiet",
                 "--no-summary"]) == 0
    ids = jsonl_ids(out)
    assert len(ids) == 8 == len(set(ids)) and sorted(csv_ids(out)) == sorted(ids)


# A signal handled inside a compiled kernel. Python runs a handler at the next bytecode,
# and inside a numba kernel that is numba boxing a returned array: the handler's
# Interrupted comes out of the kernel as SystemError ("... returned a result with an
# exception set"). Measured before the fix: 1 in about 20 `rendezvous sweep` processes
# SIGTERMed during a kinematic run wrote that SystemError as an error row and went on
# with the next run (the test above then timed out). SIGALRM from a timer lands the
# signal inside the kernel every time; raise_on_signal is the CLI's SIGTERM handler.

@pytest.fixture(scope="module")
def spin():
    """A numba kernel that computes for about 0.5 s and returns two arrays."""
    import math

    import numba
    import numpy as np

    @numba.njit(cache=False)
    def kernel(n):
        acc = 0.0
        for i in range(n):
            acc += math.sqrt(i + acc * 1e-12)
        out = np.empty(2)
        out[0] = acc
        return out, out.copy()

    kernel(10)
    t0 = time.perf_counter()
    kernel(10_000_000)
    n = int(10_000_000 * 0.5 / max(time.perf_counter() - t0, 1e-4))
    return lambda: kernel(n)


@pytest.fixture
def alarm_raises():
    """SIGALRM handled by the CLI's raise_on_signal, 0.1 s after the test calls ``arm()``."""
    from rendezvous.run.interrupt import clear_raised_signal, raise_on_signal

    clear_raised_signal()
    old = signal.signal(signal.SIGALRM, raise_on_signal)
    try:
        yield lambda: signal.setitimer(signal.ITIMER_REAL, 0.1)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
        clear_raised_signal()


def test_a_signal_inside_a_compiled_kernel_comes_out_as_systemerror_carrying_it(spin,
                                                                              alarm_raises):
    from rendezvous.errors import Interrupted
    from rendezvous.run.interrupt import interrupt_in, raised_signal

    alarm_raises()
    with pytest.raises(SystemError, match="returned a result with an exception set") as info:
        spin()
    stop = interrupt_in(info.value)
    assert isinstance(stop, Interrupted) and stop.signum == signal.SIGALRM
    assert raised_signal() == signal.SIGALRM
    assert interrupt_in(ValueError("no signal")) is None


def test_a_run_interrupted_inside_a_compiled_kernel_is_no_error_row(spin, alarm_raises,
                                                                     tmp_path):
    """Before: the row said status "error", "SystemError: CPUDispatcher(...)"."""
    from rendezvous.errors import Interrupted
    from rendezvous.lab.sweep_run import _finish_row, _task_row

    spec = load_sweep(write_spec(tmp_path, duration=1.0))
    run = expand_runs(spec)[0]
    task = dict(scenario=spec.scenario, backend=spec.backend, overrides=list(run.overrides),
                seed=run.seed, run_id=run.run_id, values=[list(kv) for kv in run.values],
                policy=run.policy, run_dir=None)
    row, sc = _task_row(task)

    def work():
        alarm_raises()
        spin()

    with pytest.raises(Interrupted) as info:
        _finish_row(task, row, sc, work)
    assert info.value.signum == signal.SIGALRM


def test_a_sweep_stops_before_writing_a_row_when_a_stop_signal_was_lost(tmp_path):
    """raise_on_signal ran but its exception went nowhere (swallowed, as C code can): the
    sweep ends at the next row, unwritten, instead of going on to the next run."""
    from rendezvous.errors import Interrupted
    from rendezvous.run.interrupt import clear_raised_signal, raise_on_signal

    spec = load_sweep(write_spec(tmp_path, duration=1.0))
    try:
        try:
            raise_on_signal(signal.SIGTERM, None)
        except Interrupted:
            pass  # lost
        with pytest.raises(Interrupted) as info:
            run_sweep(spec, out=tmp_path / "out", workers=1, progress=False)
        assert info.value.signum == signal.SIGTERM and info.value.exit_code == 143
    finally:
        clear_raised_signal()
    assert read_results(tmp_path / "out") == []
    assert run_sweep(spec, out=tmp_path / "out", workers=1, progress=False).ran == 8


def test_a_comparison_stops_when_a_stop_signal_was_lost(tmp_path):
    """The same for `rendezvous compare`: it ends at the next episode and writes nothing."""
    from rendezvous.errors import Interrupted
    from rendezvous.lab.compare import HarnessConfig, compare
    from rendezvous.run.interrupt import clear_raised_signal, raise_on_signal

    cfg = HarnessConfig(policies=("nf", "random"), episodes=1, seed=1, time_limit_s=1.0)
    try:
        try:
            raise_on_signal(signal.SIGTERM, None)
        except Interrupted:
            pass  # lost
        with pytest.raises(Interrupted):
            compare(cfg, out=tmp_path / "cmp", progress=False)
    finally:
        clear_raised_signal()
    assert not (tmp_path / "cmp").exists()
    assert len(compare(cfg, out=tmp_path / "cmp", progress=False).episodes) == 2
