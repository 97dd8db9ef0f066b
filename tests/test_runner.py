"""The closed loop on the ideal-unicycle backend and the run contract."""

import json

import numpy as np
import pytest

from rendezvous.cli import main
from rendezvous.core.navigation import dipolar
from rendezvous.errors import SimulationError
from rendezvous.run.loop import make_plant, run, simulate
from rendezvous.scenario import load_scenario


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    return run(load_scenario("paper"), backend="kinematic", out=out)


def test_paper_scenario_on_the_kinematic_backend(paper_run):
    m = paper_run.metrics
    assert m["connectivity_preserved"], m
    assert m["max_edge_length_m"] < 2.0
    assert m["collisions"] == 0
    assert m["min_pair_distance_collision_phase_m"] > 0.2  # two bodies of 0.1 m
    assert m["converged"] and m["time_to_rendezvous_s"] < 120
    assert m["final_max_distance_to_goal_m"] < 0.05
    assert m["leader_final_heading_error_rad"] < 0.05  # arrives facing theta* from this side
    assert not m["nan_detected"]


def test_informed_robot_phi_never_increases(paper_run):
    """phi_d along the informed robot's path, law as printed at 50 Hz: it never
    increases until p* is reached; there, sample-and-hold of the stiff law
    (k_v c dt = 16 > 2) leaves a limit cycle of about 1 mm (phi < 1e-5)."""
    a = paper_run.trajectory.arrays
    lead = np.flatnonzero(a["informed"])[0]
    phi = a["phi"][:, lead]
    dist = np.linalg.norm(a["pose"][:, lead, :2], axis=1)
    arrived = np.flatnonzero(dist < 0.01)[0]
    assert np.all(np.diff(phi[: arrived + 1]) <= 0.0)
    assert dist[arrived:].max() < 0.01 and phi[-1] < 1e-4


def test_goal_deadband_and_gain_cap_make_phi_monotone(tmp_path):
    sc = load_scenario("paper", overrides=["controller.sampled_gain_cap=true",
                                           "controller.goal_deadband_m=0.002"])
    res = run(sc, backend="kinematic", out=tmp_path)
    a = res.trajectory.arrays
    phi = a["phi"][:, 0]
    assert np.all(np.diff(phi) <= 0.0)
    assert res.metrics["leader_final_heading_error_rad"] < 1e-3
    assert res.metrics["converged"] and res.metrics["connectivity_preserved"]


def test_informed_robot_phi_is_monotone_at_500_hz():
    sc = load_scenario("paper", overrides=["timing.control_dt_s=0.002", "duration_s=20.0",
                                           "robots=[{name='leader', x_m=-2.0, y_m=1.0, "
                                           "theta_rad=0.3, informed=true, k_v=60.0}]",
                                           "constants.rendezvous_radius_m=11.5"])
    rng = np.random.default_rng(0)
    tr = simulate(sc, make_plant(sc, "kinematic", rng=rng), rng=rng)
    phi = tr.arrays["phi"][:, 0]
    pos = tr.arrays["pose"][:, 0, :2]
    again = dipolar(pos, (0, 0), 0.0, sc.nav_params())[0]
    assert np.allclose(phi, again, rtol=0, atol=1e-15)
    assert np.all(np.diff(phi) <= 1e-15)
    assert np.linalg.norm(pos[-1]) < 1e-3


def test_run_directory_contract(paper_run):
    d = paper_run.run_dir
    for f in ("scenario.toml", "trajectory.npz", "metrics.json", "run.json"):
        assert (d / f).is_file()
    a = np.load(d / "trajectory.npz")
    t = a["t"]
    T, N = len(t), 6
    assert a["pose"].shape == (T, N, 3)
    assert a["cmd"].shape == (T, N, 2) and a["cmd_limited"].shape == (T, N, 2)
    assert a["phi"].shape == (T, N)
    assert a["informed"].dtype == bool and a["informed"].shape == (N,)
    assert a["k_v"].shape == (N,) and a["k_w"].shape == (N,)
    assert a["edges"].ndim == 2 and a["edges"].shape[1] == 2
    assert a["collision_avoidance"].dtype == bool and a["collision_avoidance"].shape == (T,)
    assert a["adjacency"].shape == (T, N, N) and a["adjacency"].dtype == bool
    assert t[0] == 0.0 and t[-1] == pytest.approx(120.0)
    # limits applied: |v| <= 0.22 after, the law asks for more before
    assert np.abs(a["cmd_limited"][..., 0]).max() <= 0.22 + 1e-12
    assert np.abs(a["cmd"][..., 0]).max() > 0.22
    m = json.loads((d / "metrics.json").read_text())
    for key in ("converged", "time_to_rendezvous_s", "final_max_distance_to_goal_m",
                "leader_final_heading_error_rad", "follower_final_heading_error_rad",
                "min_pair_distance_collision_phase_m", "max_edge_length_m",
                "connectivity_preserved", "collisions", "nan_detected", "wall_time_s"):
        assert key in m
    again = load_scenario(d / "scenario.toml")
    assert again == load_scenario("paper").for_backend("kinematic")
    assert "backends" not in again.raw


def test_two_runs_are_bit_identical(tmp_path):
    sc = load_scenario("paper", overrides=["duration_s=10.0"])
    a = run(sc, backend="kinematic", out=tmp_path / "a").trajectory.arrays
    b = run(sc, backend="kinematic", out=tmp_path / "b").trajectory.arrays
    for k in a:
        assert np.array_equal(a[k], b[k]), k


def test_paper_tree_lets_non_neighbours_meet(tmp_path):
    """Tree mode: beta_i covers the parents only, so robots that are not each
    other's parents are not kept apart (DESIGN.md). Measured, not assumed."""
    m = run(load_scenario("paper-tree"), backend="kinematic", out=tmp_path).metrics
    assert m["connectivity_preserved"] and m["converged"]
    assert m["min_pair_distance_collision_phase_m"] < 0.2
    assert m["collisions"] >= 1


class _NaNPlant:
    """A plant that produces NaN after a few steps (a fault mid-run)."""

    def __init__(self, sc):
        from rendezvous.sim.plants.kinematic import KinematicPlant

        self.inner = KinematicPlant(initial_pose=sc.poses(), control_dt_s=sc.timing.control_dt_s)
        self.n_robots = self.inner.n_robots
        self.control_dt_s = self.inner.control_dt_s

    @property
    def time_s(self):
        return self.inner.time_s

    def reset(self):
        self.inner.reset()

    def pose(self):
        return self.inner.pose()

    def step(self, cmd):
        if self.inner.time_s >= 0.5:
            cmd = cmd.copy()
            cmd[2, 0] = np.nan
        self.inner.step(cmd)

    def record(self):
        return {}


def test_fault_mid_run_raises_with_time_and_keeps_the_record(tmp_path, monkeypatch):
    import rendezvous.run.loop as runner

    monkeypatch.setitem(runner.BACKENDS, "kinematic", lambda sc, rng: _NaNPlant(sc))
    sc = load_scenario("paper", overrides=["duration_s=2.0"])
    with pytest.raises(SimulationError) as info:
        run(sc, backend="kinematic", out=tmp_path)
    assert info.value.time_s == pytest.approx(0.5)
    assert "t = 0.5000 s" in str(info.value)
    assert info.value.run_dir == tmp_path
    a = np.load(tmp_path / "trajectory.npz")
    assert a["t"][-1] == pytest.approx(0.5) and np.all(np.isfinite(a["pose"]))
    info_json = json.loads((tmp_path / "run.json").read_text())
    assert info_json["status"] == "fault" and info_json["fault_time_s"] == pytest.approx(0.5)


def test_cli_run_kinematic(tmp_path, capsys):
    rc = main(["run", "paper", "--backend", "kinematic", "--out", str(tmp_path / "r"),
               "--set", "duration_s=3.0", "--quiet"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "run directory" in out and (tmp_path / "r" / "metrics.json").exists()
    assert main(["run", "paper", "--backend", "kinematic", "--set", "alpha=3"]) == 2
