"""Failure behaviour of a run: nothing lost, nothing mixed, no traceback.

Each test reproduces a failure measured on the code before the change (issue 12):
a reused folder that mixed two runs, an interrupt that kept nothing, an output
found unwritable only after the simulation, tracebacks for bad input, a robot
that left the arena in an ``ok`` run, a fault reported as ``convergence``,
absurd sizes that ran forever. Interrupts are real signals sent to a real
``rendezvous`` process.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rendezvous.cli import main
from rendezvous.errors import SimulationError
from rendezvous.run.loop import run
from rendezvous.run.rundir import read_run, write_run_dir
from rendezvous.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, PYTHONPATH=str(ROOT), MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
LONG = "duration_s=100000"  # a run that would take most of an hour: the tests never wait for it


def start(*args: str, cwd=None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "rendezvous.cli", *args], env=ENV, cwd=cwd,
                            start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def cli(*args: str, timeout: float = 120, cwd=None) -> tuple[int, str, str]:
    """Run the CLI in a process of its own; kill it if it outlives ``timeout``."""
    p = start(*args, cwd=cwd)
    try:
        out, err = p.communicate(timeout=timeout)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    return p.returncode, out, err


def strict_json(path: Path):
    def refuse(name):
        raise ValueError(f"{path.name} holds {name}, which is not JSON")

    return json.loads(path.read_text(), parse_constant=refuse)


def one_line_error(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "Traceback" not in err, err
    assert len(lines) == 1, err
    return lines[0]


# ----------------------------------------------------------------------------- run directory


def test_a_reused_folder_holds_only_the_new_run(tmp_path):
    """MuJoCo run + figures, then a kinematic run into the same folder: nothing of the
    first run is left beside the second (before: model.xml and figures/ stayed)."""
    from rendezvous.viz.figures import make_figures

    d = tmp_path / "x"
    sc = load_scenario("paper", overrides=["duration_s=0.5"])
    run(sc, backend="mujoco", out=d)
    make_figures(d)
    assert (d / "model.xml").is_file() and (d / "figures").is_dir()
    run(sc, backend="kinematic", out=d)
    assert sorted(p.name for p in d.iterdir()) == [".rendezvous-manifest.json", "metrics.json",
                                                   "run.json", "scenario.toml", "trajectory.npz"]
    data = read_run(d)
    assert data.backend == "kinematic" and data.model_xml is None
    assert [p.name for p in tmp_path.iterdir()] == ["x"]  # no staging folder left behind


def test_an_interrupt_while_writing_leaves_the_previous_run_whole(tmp_path, monkeypatch):
    """Ctrl-C while trajectory.npz is written: before, a new scenario.toml sat beside
    the previous run's trajectory and a run.json saying ok."""
    d = tmp_path / "x"
    run(load_scenario("paper", overrides=["duration_s=0.5"]), backend="kinematic", out=d)
    before = {p.name: p.read_bytes() for p in d.iterdir()}

    def ctrl_c(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez_compressed", ctrl_c)
    with pytest.raises(KeyboardInterrupt):
        run(load_scenario("paper", overrides=["duration_s=1.0", "seed=5"]), backend="kinematic",
            out=d)
    monkeypatch.undo()
    assert {p.name: p.read_bytes() for p in d.iterdir()} == before
    assert [p.name for p in tmp_path.iterdir()] == ["x"]


def test_a_folder_holding_other_files_is_refused_and_left_alone(tmp_path, capsys):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    rc = main(["run", "paper", "--backend", "kinematic", "--set", "duration_s=0.2", "--quiet",
               "--out", str(mine)])
    line = one_line_error(capsys.readouterr().err)
    assert rc == 2 and "notes.txt" in line and "nothing was changed" in line
    assert [p.name for p in mine.iterdir()] == ["notes.txt"]
    # one kind of output per folder: a run folder is no sweep folder, and the reverse
    runs = tmp_path / "r"
    assert main(["run", "paper", "--backend", "kinematic", "--set", "duration_s=0.2", "--quiet",
                 "--out", str(runs)]) == 0
    capsys.readouterr()
    assert main(["sweep", "slip_vs_torque", "--out", str(runs), "--quiet"]) == 2
    assert "output of `rendezvous run`" in one_line_error(capsys.readouterr().err)


@pytest.mark.parametrize("where", ["in /proc", "under a file", "a file"])
def test_an_unusable_output_is_refused_before_anything_is_simulated(tmp_path, where):
    """Before: the whole simulation ran, then a traceback. The run asked for here
    would take most of an hour, so only a refusal at the start passes."""
    if where == "in /proc" and not Path("/proc/self").exists():
        pytest.skip("no /proc")
    f = tmp_path / "file"
    f.write_text("x")
    out = {"in /proc": "/proc/rendezvous-out", "under a file": str(f / "x"), "a file": str(f)}
    rc, _, err = cli("run", "paper", "--backend", "kinematic", "--set", LONG, "--quiet",
                     "--out", out[where])
    line = one_line_error(err)
    assert rc == 2 and out[where] in line
    assert f.read_text() == "x"


# ----------------------------------------------------------------------------- interrupts


def _wait_for(cond, proc: subprocess.Popen, what: str, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert proc.poll() is None, f"the process ended before {what}: {proc.communicate()}"
        assert time.monotonic() < deadline, f"no {what} within {timeout} s"
        time.sleep(0.05)


def _cpu_s(pid: int) -> float:
    """CPU time (user + system) of process ``pid``, s."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_ends_the_run_and_keeps_what_was_recorded(tmp_path, sig, code):
    """SIGINT / SIGTERM a few seconds into a run: the run directory holds what was
    recorded and says so; exit 130 / 143 (before: no directory at all). The folder held
    a run: nothing of it, and no staging folder, is left beside the new one."""
    d = tmp_path / "run"
    assert main(["run", "paper", "--backend", "kinematic", "--set", "duration_s=0.2",
                 "--quiet", "--out", str(d)]) == 0
    p = start("run", "paper", "--backend", "kinematic", "--set", LONG, "--quiet",
              "--out", str(d))
    try:
        # into the loop: 3 s of CPU are past the imports (any moment after them would do)
        _wait_for(lambda: _cpu_s(p.pid) >= 3.0, p, "3 s of CPU time")
        os.killpg(p.pid, sig)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    assert p.returncode == code, err
    assert "Traceback" not in err and f"interrupted by {sig.name}" in err and str(d) in err
    info = strict_json(d / "run.json")
    assert info["status"] == "interrupted" and info["interrupted_by"] == sig.name
    t = read_run(d).t
    dt = load_scenario("paper").timing.control_dt_s
    assert np.allclose(t, np.arange(len(t)) * dt)  # every step up to the signal, in order
    assert info["simulated_time_s"] == pytest.approx(t[-1]) and t[-1] < 100000
    m = strict_json(d / "metrics.json")
    assert m["final_time_s"] == pytest.approx(t[-1])
    assert m["first_broken_guarantee"] in ("interrupted", "connectivity", "collision")
    assert [q.name for q in tmp_path.iterdir()] == ["run"]


# ----------------------------------------------------------------------------- faults


SOLO_NEAR_THE_WALL = [
    "robots=[{name='solo', x_m=16.0, y_m=0.0, theta_rad=0.0, informed=true}]",
    "constants.workspace_radius_m=16.2", "constants.rendezvous_radius_m=11.5",
    "robot.v_max_mps=5.0", "robot.wheel_speed_max_radps=1000.0", "duration_s=20.0",
]


def test_leaving_the_arena_is_a_fault_reported_as_the_first_broken_guarantee(tmp_path, capsys):
    """A robot 0.2 m from the wall under random commands of up to 5 m/s: on the
    ideal unicycles it used to leave the arena and the run ended ok."""
    d = tmp_path / "solo"
    args = ["run", "paper", "--backend", "kinematic", "--policy", "random", "--quiet",
            "--out", str(d)]
    for s in SOLO_NEAR_THE_WALL:
        args += ["--set", s]
    assert main(args) == 1
    assert "left the arena" in capsys.readouterr().err
    info = strict_json(d / "run.json")
    assert info["status"] == "fault" and "left the arena" in info["fault"]
    pose = read_run(d).pose
    assert np.all(np.hypot(pose[..., 0], pose[..., 1]) <= 16.2)  # the record stops inside
    m = strict_json(d / "metrics.json")
    # one robot: no edge, no pair; nothing broke before the fault
    assert m["first_broken_guarantee"] == "fault"
    assert m["first_broken_time_s"] == pytest.approx(info["fault_time_s"])
    assert info["fault_time_s"] == pytest.approx(info["simulated_time_s"])
    assert info["fault_time_s"] < 20.0


def test_a_robot_through_the_wall_is_a_fault_on_mujoco():
    from rendezvous.run.backends import make_plant

    sc = load_scenario("paper").for_backend("mujoco")
    plant = make_plant(sc, "mujoco", rng=np.random.default_rng(0))
    plant.reset()
    plant.step(np.zeros((sc.n, 2)))
    adr = int(plant.built.free_qpos_adr[0])
    plant.data.qpos[adr] = sc.constants.workspace_radius_m + 1.0  # past the wall ring
    with pytest.raises(SimulationError, match="left the arena"):
        plant.step(np.zeros((sc.n, 2)))


def test_metrics_and_run_json_are_strict_json(tmp_path):
    """Non-finite metrics (a distance that overflowed, say) are written as null."""
    sc = load_scenario("paper", overrides=["duration_s=0.2"])
    res = run(sc, backend="kinematic", out=tmp_path / "a")
    metrics = dict(res.metrics, final_max_distance_to_goal_m=float("inf"),
                   max_edge_length_m=float("nan"), min_pair_distance_collision_phase_m=np.inf)
    write_run_dir(tmp_path / "b", sc, res.trajectory, metrics, backend="kinematic")
    m = strict_json(tmp_path / "b" / "metrics.json")
    assert m["final_max_distance_to_goal_m"] is None and m["max_edge_length_m"] is None
    assert m["min_pair_distance_collision_phase_m"] is None
    assert m["time_to_rendezvous_s"] == res.metrics["time_to_rendezvous_s"]
    strict_json(tmp_path / "b" / "run.json")


# ----------------------------------------------------------------------------- sizes


@pytest.mark.parametrize("sets, named", [
    (["duration_s=1e300"], "duration_s"),
    (["timing.control_dt_s=1e-7", "timing.motor_dt_s=1e-7", "timing.physics_dt_s=1e-7"],
     "duration_s"),
    (["timing.motor_dt_s=1e-7", "timing.physics_dt_s=1e-7"], "timing.physics_dt_s"),
    (["swarm.n=1000000"], "swarm.n"),
])
def test_absurd_sizes_are_refused_with_the_limit_named(sets, named):
    """Before: accepted, then running for hours to forever without a word."""
    scenario = "swarm" if sets[0].startswith("swarm") else "paper"
    args = ["run", scenario, "--quiet", "--out", "/nonexistent-never-written"]
    for s in sets:
        args += ["--set", s]
    rc, _, err = cli(*args, timeout=120)
    line = one_line_error(err)
    assert rc == 2 and named in line and "at most" in line


def test_a_swarm_of_100000_is_placed_in_seconds_and_its_record_size_checked():
    """The generator used to rescan every placed robot for each new one."""
    rc, _, err = cli("run", "swarm", "--set", "swarm.n=100000", "--backend", "kinematic",
                     "--quiet", "--out", "/nonexistent-never-written", timeout=300)
    line = one_line_error(err)
    assert rc == 2 and "--log-every" in line and "100000 robots" in line


# ----------------------------------------------------------------------------- user errors


def _error_of(capsys, argv) -> str:
    try:
        rc = main(argv)
    except SystemExit as e:  # argparse
        rc = e.code
    assert rc == 2
    return one_line_error(capsys.readouterr().err)


def test_bad_inputs_give_one_line_and_exit_2(tmp_path, capsys):
    latin = tmp_path / "latin1.toml"
    latin.write_bytes('name = "caf\xe9"\n'.encode("latin-1"))
    assert "UTF-8" in _error_of(capsys, ["run", str(latin)])
    assert "folder" in _error_of(capsys, ["run", str(tmp_path)])
    assert "--log-every" in _error_of(capsys, ["run", "paper", "--log-every", "0"])
    assert "--workers" in _error_of(capsys, ["sweep", "slip_vs_torque", "--workers", "0"])
    d = tmp_path / "r"
    assert main(["run", "paper", "--backend", "kinematic", "--set", "duration_s=0.2", "--quiet",
                 "--out", str(d)]) == 0
    capsys.readouterr()
    npz = d / "trajectory.npz"
    npz.write_bytes(npz.read_bytes()[: npz.stat().st_size // 2])  # a copy cut short
    assert "trajectory.npz" in _error_of(capsys, ["figures", str(d)])
    table = tmp_path / "sweep"
    table.mkdir()
    (table / "results.jsonl").write_text('{"run_id": "a", "status": "ok"}\n[1, 2]\n{}\n')
    line = _error_of(capsys, ["sweep", "slip_vs_torque", "--out", str(table), "--summary-only"])
    assert "holds results.jsonl, which rendezvous did not write" in line  # a hand-made table
    assert main(["sweep", "slip_vs_torque", "--out", str(table.with_name("t")), "--quiet",
                 "--workers", "1", "--max-runs", "1", "--set", "duration_s=0.1",
                 "--no-summary"]) == 0
    capsys.readouterr()
    with open(table.with_name("t") / "results.jsonl", "a") as f:
        f.write("[1, 2]\n{}\n")  # lines added by hand to a table rendezvous wrote
    line = _error_of(capsys, ["sweep", "slip_vs_torque", "--out", str(table.with_name("t")),
                              "--summary-only"])
    assert "results.jsonl: line 2 is not a row" in line
