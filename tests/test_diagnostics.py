"""Per-run diagnostics (rendezvous.core.diagnostics) and their place in the run contract."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rendezvous.core.diagnostics import (
    DIAGNOSTIC_KEYS,
    compute_diagnostics,
    first_broken_guarantee,
    lambda2_series,
)
from rendezvous.core.graph import algebraic_connectivity
from rendezvous.core.kinematics import unicycle_step
from rendezvous.core.metrics import METRIC_KEYS
from rendezvous.run.loop import run
from rendezvous.scenario import load_scenario


def test_lambda2_series_matches_the_graph_module():
    rng = np.random.default_rng(0)
    adj = rng.random((40, 7, 7)) < 0.25
    lam = lambda2_series(adj)
    for k in range(40):
        pairs = np.argwhere(adj[k])
        assert lam[k] == pytest.approx(algebraic_connectivity(7, pairs), abs=1e-12)
    assert lambda2_series(np.zeros((3, 1, 1), bool)).tolist() == [0.0, 0.0, 0.0]
    path = np.zeros((1, 3, 3), bool)
    path[0, 0, 1] = path[0, 2, 1] = True  # directed edges, symmetrized: a path of 3
    assert lambda2_series(path)[0] == pytest.approx(1.0)


def test_first_broken_guarantee_order():
    f = first_broken_guarantee
    assert f(connectivity_lost_time_s=None, first_collision_time_s=None, converged=True,
             final_time_s=10.0) == (None, None)
    assert f(connectivity_lost_time_s=None, first_collision_time_s=None, converged=False,
             final_time_s=10.0) == ("convergence", 10.0)
    assert f(connectivity_lost_time_s=4.0, first_collision_time_s=3.0, converged=False,
             final_time_s=10.0) == ("collision", 3.0)
    assert f(connectivity_lost_time_s=3.0, first_collision_time_s=3.0, converged=True,
             final_time_s=10.0) == ("connectivity", 3.0)


def _two_robots(d0: float, d1: float, steps: int = 11, dt: float = 0.1):
    t = np.arange(steps) * dt
    x = np.linspace(d0, d1, steps)
    pose = np.zeros((steps, 2, 3))
    pose[:, 1, 0] = x
    return t, pose


def test_margins_on_a_synthetic_trajectory():
    t, pose = _two_robots(1.5, 0.15)
    d = compute_diagnostics(
        t=t, pose=pose, cmd_applied=None, collision_avoidance=t < 0.95, edges=[[1, 0]],
        body_radii=[0.1, 0.1], sensing_radius_m=2.0, control_dt_s=0.1, converged=True)
    assert d["connectivity_margin_m"] == pytest.approx(2.0 - 1.5)
    # avoidance on up to t = 0.9, where the distance is 1.5 - 0.9 * 1.35 = 0.285
    assert d["collision_margin_m"] == pytest.approx(0.285 - 0.2)
    assert d["slip_mean_abs"] is None and d["torque_saturation_time_s"] is None
    assert d["tracking_v_rms_mps"] is None and d["lambda2_min"] is None
    t2, pose2 = _two_robots(1.5, 2.5)
    d2 = compute_diagnostics(
        t=t2, pose=pose2, cmd_applied=None, collision_avoidance=np.zeros(11, bool),
        edges=[[1, 0]], body_radii=[0.1, 0.1], sensing_radius_m=2.0, control_dt_s=0.1,
        connectivity_lost_time_s=0.5, converged=False)
    assert d2["connectivity_margin_m"] == pytest.approx(-0.5)
    assert d2["collision_margin_m"] is None  # avoidance never on
    assert (d2["first_broken_guarantee"], d2["first_broken_time_s"]) == ("connectivity", 0.5)


def test_tracking_error_is_zero_for_an_ideal_unicycle_and_sees_a_slow_robot():
    dt, steps = 0.02, 200
    cmd = np.tile([[0.2, 1.5], [0.1, -0.5]], (steps, 1, 1))
    pose = [np.array([[0.0, 0.0, 0.3], [1.0, 0.0, -2.0]])]
    for k in range(steps - 1):
        pose.append(unicycle_step(pose[-1], cmd[k, :, 0], cmd[k, :, 1], dt))
    pose = np.array(pose)
    t = np.arange(steps) * dt
    kw = dict(t=t, pose=pose, collision_avoidance=np.zeros(steps, bool), edges=[],
              body_radii=[0.1, 0.1], sensing_radius_m=2.0, control_dt_s=dt, converged=True)
    d = compute_diagnostics(cmd_applied=cmd, **kw)
    assert d["tracking_v_rms_mps"] < 1e-4 and d["tracking_omega_rms_radps"] < 1e-12
    slow = cmd.copy()
    slow[:, :, 0] *= 2.0  # commanded twice what was achieved
    d = compute_diagnostics(cmd_applied=slow, **kw)
    assert d["tracking_v_rms_mps"] == pytest.approx(np.sqrt((0.2**2 + 0.1**2) / 2), rel=1e-3)
    d = compute_diagnostics(cmd_applied=cmd, **(kw | {"control_dt_s": 0.04}))
    assert d["tracking_v_rms_mps"] is None  # records are not one control period apart


@pytest.mark.parametrize("backend", ["kinematic", "mujoco"])
def test_metrics_json_gains_the_diagnostics_and_keeps_every_old_key(tmp_path, backend):
    sc = load_scenario("paper", overrides=["duration_s=3.0"])
    res = run(sc, backend=backend, out=tmp_path)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert list(m)[: len(METRIC_KEYS)] == list(METRIC_KEYS)
    assert list(m)[len(METRIC_KEYS):] == list(DIAGNOSTIC_KEYS)
    a = np.load(tmp_path / "trajectory.npz")
    assert a["lambda2"].shape == a["t"].shape
    assert m["lambda2_min"] == pytest.approx(a["lambda2"].min())
    assert m["lambda2_final"] == pytest.approx(a["lambda2"][-1])
    # the paper's cluster stays connected, and at least as well as it starts: lambda2 of
    # the initial proximity graph (everyone within R), from the Laplacian by hand
    p = sc.poses()[:, :2]
    adj = (np.linalg.norm(p[:, None] - p[None], axis=-1) < 2.0) & ~np.eye(6, dtype=bool)
    lap = np.diag(adj.sum(axis=1)) - adj
    assert m["lambda2_min"] == pytest.approx(np.linalg.eigvalsh(lap)[1], rel=1e-12)
    assert m["lambda2_min"] == pytest.approx(a["lambda2"][0])
    assert m["connectivity_margin_m"] == pytest.approx(2.0 - m["max_edge_length_m"])
    assert m["collision_margin_m"] == pytest.approx(
        m["min_pair_distance_collision_phase_m"] - 0.2)
    assert m["first_broken_guarantee"] == "convergence"  # 3 s is too short to gather
    assert m["first_broken_time_s"] == pytest.approx(3.0)
    if backend == "kinematic":
        assert m["slip_mean_abs"] is None and m["torque_saturation_fraction"] is None
        assert m["tracking_v_rms_mps"] < 1e-4 and m["tracking_omega_rms_radps"] < 1e-10
    else:
        # measured over these 3 s: slip mean 0.0043, p95 0.016, 0.6 % of samples above 0.1;
        # the wheels sit at their torque clamp 11 % of the time (acceleration from rest),
        # and the achieved v lags the command by 1.8 cm/s RMS
        assert 0.002 < m["slip_mean_abs"] < 0.01 and 0.008 < m["slip_p95_abs"] < 0.03
        assert 0.002 < m["slip_fraction_above_0_1"] < 0.015
        assert 0.05 < m["torque_saturation_fraction"] < 0.2
        assert 0.01 < m["tracking_v_rms_mps"] < 0.03
        assert 0.08 < m["tracking_omega_rms_radps"] < 0.3
        assert a["torque_saturated"].shape == a["torque"].shape
    assert res.metrics == m


def test_a_broken_guarantee_is_reported_with_its_time(tmp_path):
    """Followers with k_v = 0.5 cannot keep up (README): an edge breaks."""
    sc = load_scenario("paper", overrides=["duration_s=40.0", "gains.k_v=0.5"])
    m = run(sc, backend="kinematic", out=tmp_path).metrics
    assert m["first_broken_guarantee"] == "connectivity"
    assert m["first_broken_time_s"] == m["connectivity_lost_time_s"] < 40.0
    assert m["connectivity_margin_m"] < 0
