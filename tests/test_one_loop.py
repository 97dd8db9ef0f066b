"""One closed loop for every consumer (run, env, compare, sweep): acceptance of the spine.

- ``compare`` applies the scenario's perturbations, and its nf episode with the
  scenario's poses is bit for bit ``rendezvous run`` with the same values, for
  every perturbation kind.
- Every policy runs as a run (a full run directory; figures work on it).
- The dm_control env steps the same plant: perturbations reach it.
- A sweep over ``policy`` x a torque limit resumes after a kill and reports by policy.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from rendezvous import env as renv
from rendezvous.cli import POLICY_CHOICES, main
from rendezvous.lab.compare import HarnessConfig, compare, episode_scenario, episode_seeds
from rendezvous.policies import POLICIES
from rendezvous.run.loop import run
from rendezvous.run.rundir import read_run
from rendezvous.scenario import load_scenario

T = 8.0  # simulated s per episode: long enough for every perturbation to act

PERTURBATIONS = {
    "patch": ["perturbations.friction.patches=[{x_m=-11.5, y_m=6.0, radius_m=1.5, mu=0.02}]"],
    "stuck_wheel": ["perturbations.stuck_wheel.robot=1", "perturbations.stuck_wheel.time_s=2.0"],
    "mismatch": ["perturbations.mismatch.wheel_radius_scale=1.2",
                 "perturbations.mismatch.track_scale=0.9"],
    "torque_limit": ["perturbations.motor.torque_limit_scale=0.02",
                     "perturbations.friction.wheel_mu_scale=0.02"],
    "sensing": ["perturbations.sensing.position_noise_m=0.02",
                "perturbations.sensing.dropout_probability=0.3",
                "perturbations.sensing.delay_steps=5"],
    "actuation": ["perturbations.actuation.delay_steps=10"],
}


def _episode(tmp_path, sets, name="nf"):
    cfg = HarnessConfig(policies=(name,), episodes=1, seed=0, scenario="paper",
                        overrides=tuple(sets), time_limit_s=T, random_init=False)
    res = compare(cfg, out=tmp_path / "cmp", progress=False, keep_runs=True)
    return cfg, res, read_run(tmp_path / "cmp" / "runs" / f"{name}-000")


@pytest.mark.parametrize("kind", sorted(PERTURBATIONS))
def test_compare_episode_is_the_run_bit_for_bit(tmp_path, kind):
    sets = PERTURBATIONS[kind]
    cfg, res, ep = _episode(tmp_path, sets)
    seed = episode_seeds(0, 1)[0]
    argv = ["run", "paper", "--seed", str(seed), "--out", str(tmp_path / "run"), "--quiet",
            "--set", f"duration_s={T!r}"]
    for s in sets:
        argv += ["--set", s]
    assert main(argv) == 0  # no fault: the comparison is of two whole runs
    ref = read_run(tmp_path / "run")
    assert ref.info["status"] == "ok" and res.episodes[0].fault is None
    assert ref.info["perturbations"] == ep.info["perturbations"] != []
    assert sorted(ref.arrays) == sorted(ep.arrays)
    for key, a in ref.arrays.items():
        np.testing.assert_array_equal(ep.arrays[key], a, err_msg=key)
    assert res.episodes[0].metrics["final_time_s"] == ref.metrics["final_time_s"]
    # the episode's success, worked out by hand from the run's own arrays (not compare's code)
    assert res.episodes[0].success is _kept_every_guarantee(ref)


def _kept_every_guarantee(run) -> bool:
    """Rendezvous (every robot within the tolerance of p* at the end), every initial edge
    below R at every sample, no two bodies overlapping while avoidance is on."""
    sc, p = run.scenario, run.pose[..., :2]
    goal = np.array([sc.goal.x_m, sc.goal.y_m])
    converged = bool(np.all(np.linalg.norm(p[-1] - goal, axis=1) <= sc.rendezvous_tolerance_m))
    e = run.edges
    edges = bool(np.all(np.linalg.norm(p[:, e[:, 0]] - p[:, e[:, 1]], axis=-1)
                        < sc.constants.sensing_radius_m))
    r = run.body_radius
    d = np.linalg.norm(p[:, :, None] - p[:, None, :], axis=-1)
    touch = (d < r[:, None] + r[None, :]) & ~np.eye(len(r), dtype=bool)
    collided = bool(np.any(touch[run.collision_avoidance]))
    return converged and edges and not collided


def test_perturbations_change_the_comparison(tmp_path):
    _, nominal, a = _episode(tmp_path / "a", [])
    _, pert, b = _episode(tmp_path / "b", PERTURBATIONS["torque_limit"])
    assert not np.array_equal(a.pose, b.pose)
    m0, m1 = nominal.episodes[0].metrics, pert.episodes[0].metrics
    # at 2 % of the stall torque the drivers sit at their clamp (measured: 0.97 of the
    # ticks, against 0.08 nominal, in the first 8 s)
    assert m1["torque_saturation_fraction"] > 0.9 and m0["torque_saturation_fraction"] < 0.2
    assert m0["min_pair_distance_collision_phase_m"] != m1["min_pair_distance_collision_phase_m"]


def test_random_starts_are_written_into_the_episode_scenario():
    cfg = HarnessConfig(policies=("nf",), episodes=2, seed=3, random_init=True)
    s0, s1 = episode_seeds(3, 2)
    a, b = episode_scenario(cfg, s0), episode_scenario(cfg, s1)
    assert a.seed == s0 and b.seed == s1
    assert not np.array_equal(a.poses(), b.poses())
    # the layout is the environment's: the task re-seeded with the episode seed
    want = renv.sample_initial_poses(load_scenario("paper").for_backend("mujoco"),
                                     rng=np.random.RandomState(s0))
    np.testing.assert_array_equal(a.poses(), want)


def test_cli_policy_choices_are_the_registry():
    assert tuple(POLICY_CHOICES) == tuple(POLICIES)


@pytest.mark.parametrize("policy", ["barrier", "consensus", "random", "ji_egerstedt",
                                    "nf_robust"])
def test_every_policy_writes_a_full_run_directory(tmp_path, policy):
    sc = load_scenario("paper", overrides=["duration_s=3.0"])
    out = tmp_path / policy
    res = run(sc, backend="mujoco", out=out, policy=policy)
    for f in ("scenario.toml", "trajectory.npz", "metrics.json", "run.json", "model.xml"):
        assert (out / f).is_file(), f
    info = json.loads((out / "run.json").read_text())
    assert info["policy"] == policy and info["status"] == "ok"
    d = read_run(out)
    assert d.pose.shape == (151, 6, 3)
    if policy == "nf_robust":  # the paper's functions
        assert np.all(np.isfinite(d.arrays["phi"]))
    else:
        assert np.all(np.isnan(d.arrays["phi"]))  # no navigation function
    assert np.any(d.arrays["cmd_applied"] != 0.0)
    assert res.metrics["final_time_s"] == pytest.approx(3.0)
    assert main(["figures", str(out)]) == 0
    assert (out / "figures" / "trajectories.png").is_file()
    video = tmp_path / f"{policy}.mp4"
    assert main(["video", str(out), "--size", "96x64", "--fps", "2", "--speed", "3",
                 "--out", str(video), "--quiet"]) == 0
    assert video.stat().st_size > 1000


def test_policies_differ_and_random_is_seeded(tmp_path):
    sc = load_scenario("paper", overrides=["duration_s=1.0"])
    cmds = {}
    for p in ("nf", "barrier", "consensus", "random"):
        cmds[p] = run(sc, backend="kinematic", out=tmp_path / p, policy=p).trajectory.arrays["cmd"]
    again = run(sc, backend="kinematic", out=tmp_path / "r2", policy="random")
    np.testing.assert_array_equal(again.trajectory.arrays["cmd"], cmds["random"])
    names = list(cmds)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            assert not np.allclose(cmds[a], cmds[b]), (a, b)


def test_env_applies_plant_and_sensing_perturbations():
    def first_steps(overrides):
        env = renv.load("paper", overrides=overrides, time_limit=1.0)
        ts = env.reset()
        obs = [ts.observation["neighbour_rel"].copy()]
        for _ in range(20):
            ts = env.step(np.full((6, 2), 0.8))
            obs.append(ts.observation["neighbour_rel"].copy())
        return env.physics.poses(), np.array(obs)

    base_pose, base_obs = first_steps([])
    slow_pose, _ = first_steps(["perturbations.motor.torque_limit_scale=0.02"])
    noisy_pose, noisy_obs = first_steps(["perturbations.sensing.position_noise_m=0.05"])
    delayed_pose, _ = first_steps(["perturbations.actuation.delay_steps=10"])
    moved = lambda p: np.linalg.norm(p[:, :2] - base_pose[:, :2], axis=1).max()  # noqa: E731
    assert moved(slow_pose) > 0.01  # the torque limit reaches the wheels
    assert moved(delayed_pose) > 0.01  # the commands arrive 0.2 s late
    np.testing.assert_array_equal(noisy_pose, base_pose)  # noise on what is sensed only
    err = np.abs(noisy_obs - base_obs)[base_obs != 0.0]
    assert 0.01 < err.mean() < 0.1  # std 5 cm per axis: mean |error| about 4 cm


POLICY_SPEC = """
name = "policy_x_torque"
scenario = "paper"
backend = "mujoco"
set = ["duration_s=3.0"]
seeds = [0, 1]

[parameters]
policy = ["nf", "barrier"]
"perturbations.motor.torque_limit_scale" = [0.05, 1.0]
"""


def test_policy_sweep_resumes_after_a_kill_and_reports_by_policy(tmp_path, kill_cli_sweep):
    from rendezvous.lab.sweep import RESULTS_JSONL, expand_runs, load_sweep, read_results

    spec_path = tmp_path / "spec.toml"
    spec_path.write_text(POLICY_SPEC)
    spec = load_sweep(spec_path)
    runs = expand_runs(spec)
    assert len(runs) == 8 and {r.policy for r in runs} == {"nf", "barrier"}
    assert all("policy" not in o for r in runs for o in r.overrides)
    out = tmp_path / "out"
    kill_cli_sweep(spec_path, out, after=3)
    jsonl = out / RESULTS_JSONL
    assert len(read_results(out)) == 3
    assert main(["sweep", str(spec_path), "--out", str(out), "--workers", "2", "--quiet"]) == 0
    rows = read_results(out)
    assert sorted(r["run_id"] for r in rows) == sorted(r.run_id for r in runs)
    assert len(jsonl.read_text().splitlines()) == 8
    by_id = {r.run_id: r for r in runs}
    for row in rows:  # each row ran its own policy: barrier has no navigation function
        assert row["policy"] == by_id[row["run_id"]].policy
    text = (out / "summary.md").read_text()
    assert "### Success by policy" in text
    assert "| nf | 4 |" in text and "| barrier | 4 |" in text
    summary = json.loads((out / "summary.json").read_text())
    assert {k: v["runs"] for k, v in summary["by_policy"].items()} == {"nf": 4, "barrier": 4}
    # the same rows as a run of the policy by hand
    r0 = next(r for r in rows if r["policy"] == "barrier" and r["seed"] == 1)
    sc = load_scenario("paper", overrides=list(by_id[r0["run_id"]].overrides), seed=1)
    ref = run(sc, backend="mujoco", out=tmp_path / "by_hand", policy="barrier").metrics
    for key in ("max_edge_length_m", "final_max_distance_to_goal_m", "torque_saturation_fraction"):
        assert r0[key] == ref[key], key
