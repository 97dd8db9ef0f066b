"""The `paper` scenario on wheeled robots in MuJoCo (acceptance of the physics
issue), and the kinematic-vs-physics report."""

import json

import numpy as np
import pytest

from rendezvous.cli import main
from rendezvous.lab.backends import rms_path_deviation
from rendezvous.run.loop import run
from rendezvous.scenario import load_scenario


@pytest.fixture
def mujoco_paper(mujoco_paper_run):
    """The full 120 s `paper` run on MuJoCo, shared by the session (tests/conftest.py)."""
    return mujoco_paper_run


def test_paper_in_mujoco_gathers_safely(mujoco_paper):
    m = mujoco_paper.metrics
    assert m["connectivity_preserved"] and m["max_edge_length_m"] < 2.0
    assert m["collisions"] == 0 and m["min_pair_distance_collision_phase_m"] > 0.2
    assert m["converged"], m  # within the physical tolerance of 0.6 m
    assert m["time_to_rendezvous_s"] < 110.0
    assert m["leader_final_heading_error_rad"] < 0.05
    assert not m["nan_detected"]


def test_mujoco_run_directory_adds_plant_signals(mujoco_paper):
    d = mujoco_paper.run_dir
    a = np.load(d / "trajectory.npz")
    T, N = len(a["t"]), 6
    for key, shape in (("wheel_ref", (T, N, 2)), ("wheel_speed", (T, N, 2)),
                       ("torque", (T, N, 2)), ("slip", (T, N, 2)),
                       ("contact_force", (T, N, N))):
        assert a[key].shape == shape, key
        assert np.all(np.isfinite(a[key]))
    assert (d / "model.xml").read_text().startswith("<mujoco")
    sc = load_scenario(d / "scenario.toml")
    assert sc.constants.switch_radius_m == 0.0 and sc.rendezvous_tolerance_m == 0.6
    info = json.loads((d / "run.json").read_text())
    assert info["backend"] == "mujoco" and info["status"] == "ok"


def test_kinematic_and_mujoco_paths_differ_by_centimetres(mujoco_paper, tmp_path):
    """README (Kinematic vs physics): run with the MuJoCo adaptations on both backends,
    the paths differ by 5 cm (informed robot) to 16.5 cm (RMS over the run) and the
    wheeled robots arrive about 5 s later (measured 92.2 s and 97.5 s)."""
    sc = load_scenario("paper", overrides=["constants.switch_radius_m=0.0",
                                           "rendezvous_tolerance_m=0.6",
                                           "controller.goal_deadband_m=0.02"])
    kin = run(sc, backend="kinematic", out=tmp_path / "k")
    a, b = kin.trajectory.arrays, mujoco_paper.trajectory.arrays
    rms = rms_path_deviation(a["t"], a["pose"], b["t"], b["pose"])
    assert 0.04 < rms[0] < 0.07  # the informed robot (README: 0.051)
    assert np.all((rms[1:] > 0.05) & (rms[1:] < 0.2))  # followers (README: 0.065-0.165)
    late = mujoco_paper.metrics["time_to_rendezvous_s"] - kin.metrics["time_to_rendezvous_s"]
    assert 3.0 < late < 8.0 and kin.metrics["converged"]


def test_rms_path_deviation():
    t = np.linspace(0, 1, 11)
    a = np.zeros((11, 2, 3))
    b = a.copy()
    b[:, 1, 0] = 0.3
    assert np.allclose(rms_path_deviation(t, a, t, b), [0.0, 0.3])


def test_compare_backends_cli(tmp_path, capsys):
    rc = main(["compare-backends", "paper", "--set", "duration_s=4.0", "--out",
               str(tmp_path), "--quiet"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "RMS path deviation" in out and "| converged |" in out
    rep = json.loads((tmp_path / "report.json").read_text())
    assert set(rep["rms_path_deviation_m"]) == {r.name for r in load_scenario("paper").robots}
    # in the first 4 s the two plants part by 1-2 cm (measured 0.012-0.020 m per robot):
    # acceleration from rest and the wheel-speed cap
    assert all(0.005 < v < 0.03 for v in rep["rms_path_deviation_m"].values())
    assert (tmp_path / "kinematic" / "metrics.json").exists()
    assert (tmp_path / "mujoco" / "model.xml").exists()
