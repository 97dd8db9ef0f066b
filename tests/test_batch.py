"""Many worlds at once (rendezvous.run.batch): each world of a batch is its single run.

- (The pipeline's compiled twin for one world, core/pipeline_kernel.py, against the
  pipeline: tests/test_fast_path.py.)
- A MuJoCo batch of worlds with their own seeds, perturbations (random friction
  spread, patch and a jamming wheel, mismatch and torque limit, delays) and one
  world whose wheel pumps energy in (it faults at t = 0.512 s) gives, world by
  world, the trajectory arrays, metrics and fault of the single runs; the faulted
  world stops, the others go on.
- Worlds with faulty sensing (noise, held values, heading noise: on the compiled
  pipeline; with a policy without a twin, in Python) and a world whose policy
  emits NaN (a loop fault), and the ideal-unicycle backend, the same.
"""

from __future__ import annotations

import numpy as np
import pytest

from rendezvous.errors import ScenarioError
from rendezvous.policies import make
from rendezvous.policies.base import PolicyOutput
from rendezvous.run.backends import make_plant, make_plants
from rendezvous.run.batch import simulate_batch
from rendezvous.run.loop import metrics_of, simulate
from rendezvous.scenario import load_scenario

# ----------------------------------------------------------------------------- worlds

T = 1.2  # s: past the jam (0.5 s) and the pumping wheel's fault (0.512 s)
WORLDS = {
    "nominal": (0, []),
    "spread": (1, ["perturbations.friction.wheel_mu_spread=0.4"]),
    "patch_jam": (2, ["perturbations.friction.patches=[{x_m=-13.0, y_m=5.5, radius_m=1.0, "
                      "mu=0.05}]", 'perturbations.stuck_wheel.robot="f2"',
                      "perturbations.stuck_wheel.time_s=0.5"]),
    "patch_jam_again": (6, []),  # the same model as patch_jam: each its own copy
    "mismatch": (3, ["perturbations.mismatch.wheel_radius_scale=1.2",
                     "perturbations.motor.torque_limit_scale=0.3"]),
    "delays": (4, ["perturbations.sensing.delay_steps=3",
                   "perturbations.actuation.delay_steps=2"]),
    "pumping": (5, []),  # its wheel's damping is made negative below
    "faults": (7, ["perturbations.sensing.position_noise_m=0.02",
                   "perturbations.sensing.heading_noise_rad=0.02",
                   "perturbations.sensing.dropout_probability=0.3",
                   'perturbations.sensing.dropout_mode="hold"']),
}


def _pump(plant) -> None:
    """A wheel joint with negative damping: energy flows in until MuJoCo gives up."""
    plant.model.dof_damping[plant.built.wheel_dof_adr[2, 0]] = -0.5


def _sets(name: str) -> list[str]:
    return WORLDS["patch_jam"][1] if name == "patch_jam_again" else WORLDS[name][1]


def _scenarios(names, backend, extra=()):
    return [load_scenario("paper", overrides=[f"duration_s={T!r}", *_sets(w), *extra],
                          seed=WORLDS[w][0]).for_backend(backend) for w in names]


def _single(sc, backend, *, policy="nf", pump=False):
    rng = np.random.default_rng(sc.seed)
    plant = make_plant(sc, backend, rng=rng)
    if pump:
        _pump(plant)
    return simulate(sc, plant, rng=rng, policy=policy)


def _assert_same_run(sc, got, want) -> None:
    assert list(got.arrays) == list(want.arrays)
    for key, a in want.arrays.items():
        b = got.arrays[key]
        assert a.dtype == b.dtype and a.shape == b.shape, key
        np.testing.assert_array_equal(b, a, err_msg=key)
    assert (got.fault is None) == (want.fault is None)
    if want.fault is not None:
        assert str(got.fault) == str(want.fault) and got.fault.time_s == want.fault.time_s
    m_got, m_want = metrics_of(sc, got), metrics_of(sc, want)
    m_got.pop("wall_time_s")
    m_want.pop("wall_time_s")
    assert m_got == m_want


def test_mujoco_worlds_are_their_single_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warning to ./MUJOCO_LOG.TXT
    names = list(WORLDS)
    scs = _scenarios(names, "mujoco")
    rngs = [np.random.default_rng(sc.seed) for sc in scs]
    plants = make_plants(scs, "mujoco", rngs=rngs)
    b_pump = names.index("pumping")
    # the pumping world's model must be its own (the nominal world shares its model)
    rngs[b_pump] = np.random.default_rng(scs[b_pump].seed)
    plants[b_pump] = make_plant(scs[b_pump], "mujoco", rng=rngs[b_pump])
    _pump(plants[b_pump])
    assert plants[b_pump].model is not plants[names.index("nominal")].model
    trajs = simulate_batch(scs, plants, rngs, threads=2)
    for name, sc, traj in zip(names, scs, trajs, strict=True):
        want = _single(sc, "mujoco", pump=name == "pumping")
        _assert_same_run(sc, traj, want)
    assert "mjWARN_BADQACC" in str(trajs[b_pump].fault)
    assert len(trajs[b_pump].arrays["t"]) == 26  # stopped at t = 0.5 s (0.512 s)
    steps = int(round(T / scs[0].timing.control_dt_s))
    assert all(len(t.arrays["t"]) == steps + 1 for i, t in enumerate(trajs) if i != b_pump)
    jam = trajs[names.index("patch_jam")].arrays
    assert jam["wheel_mu"].min() == pytest.approx(0.05)
    assert np.abs(jam["wheel_speed"][-1, 2, 0]) < 1e-3  # the jammed wheel


class _NanAfter:
    """The paper's law, then NaN for robot 3 from ``t_s`` on (a controller fault)."""

    name = "nan-after"
    senses_informed = False

    def __init__(self, scenario, t_s: float):
        self.law, self.t_s = make("nf", scenario), t_s

    def reset(self) -> None:
        pass

    def __call__(self, obs) -> PolicyOutput:
        out = self.law(obs)
        cmd = out.cmd.copy()
        if obs.t_s >= self.t_s:
            cmd[3] = np.nan
        return PolicyOutput(cmd, out.phi)


@pytest.mark.parametrize("backend", ["mujoco", "kinematic"])
def test_python_pipelines_and_a_loop_fault(backend):
    names = ["nominal", "spread", "delays"]
    scs = _scenarios(names, backend, extra=["perturbations.sensing.position_noise_m=0.02",
                                            "perturbations.sensing.dropout_probability=0.2"])
    rngs = [np.random.default_rng(sc.seed) for sc in scs]
    plants = make_plants(scs, backend, rngs=rngs)
    policies = [make("nf", scs[0]), _NanAfter(scs[1], 0.3), make("nf", scs[2])]
    trajs = simulate_batch(scs, plants, rngs, policy=policies, threads=2)
    for sc, pol, traj in zip(scs, policies, trajs, strict=True):
        if isinstance(pol, _NanAfter):
            pol = _NanAfter(sc, 0.3)
        _assert_same_run(sc, traj, _single(sc, backend, policy=pol))
    assert "non-finite command for robots [3]" in str(trajs[1].fault)
    assert trajs[1].fault.time_s == pytest.approx(0.3)
    assert trajs[0].fault is None and trajs[2].fault is None


def test_kinematic_worlds_with_the_compiled_pipeline():
    scs = _scenarios(["nominal", "delays", "faults"], "kinematic")
    rngs = [np.random.default_rng(sc.seed) for sc in scs]
    trajs = simulate_batch(scs, make_plants(scs, "kinematic", rngs=rngs), rngs, threads=1)
    for sc, traj in zip(scs, trajs, strict=True):
        _assert_same_run(sc, traj, _single(sc, "kinematic"))


def test_worlds_must_step_in_lockstep():
    a = load_scenario("paper", overrides=["duration_s=1.0"]).for_backend("kinematic")
    b = load_scenario("paper", overrides=["duration_s=2.0"]).for_backend("kinematic")
    rngs = [np.random.default_rng(0), np.random.default_rng(1)]
    with pytest.raises(ScenarioError, match=r"scenarios\[1\].*lockstep"):
        simulate_batch([a, b], make_plants([a, b], "kinematic", rngs=rngs), rngs)


# ----------------------------------------------------------------------------- sweep engine

SWEEP = """
name = "batch-vs-process"
description = "test sweep"
scenario = "paper"
backend = "mujoco"
set = ["duration_s=1.0"]
seeds = [0, 1]
flip_seeds = 1
mode = "grid"

[parameters]
"perturbations.friction.wheel_mu_spread" = [0.0, 0.3]
"perturbations.motor.torque_limit_scale" = [1.0, 0.3]
"perturbations.sensing.position_noise_m" = [0.0, 0.02]
"perturbations.actuation.delay_steps" = [0, 3]
"""


def test_sweep_engine_batch_writes_the_process_engine_rows(tmp_path):
    """32 MuJoCo runs (some on the compiled pipeline, some with noisy sensing, some with
    their own models), seed 0's flip-checked (its shifted twin in the batch, its
    reference-loop twin on a thread beside it): the batch engine, stopped after 10 rows
    and resumed, writes the rows the process engine writes (but wall time)."""
    from rendezvous.cli import main
    from rendezvous.lab.sweep import load_sweep, read_results, run_sweep

    spec = tmp_path / "spec.toml"
    spec.write_text(SWEEP)
    rep = run_sweep(load_sweep(spec), out=tmp_path / "batch", engine="batch", workers=2,
                    max_runs=10, progress=False)
    assert rep.ran == 10 and len(read_results(tmp_path / "batch")) == 10
    rows = {}
    for engine in ("process", "batch"):
        out = tmp_path / engine
        assert main(["sweep", str(spec), "--out", str(out), "--engine", engine, "--workers", "2",
                     "--no-summary", "--quiet"]) == 0
        rows[engine] = {r["run_id"]: {k: v for k, v in r.items() if k != "wall_time_s"}
                        for r in read_results(out)}
    assert len(rows["batch"]) == 32
    assert rows["batch"] == rows["process"]
    assert {r["status"] for r in rows["batch"].values()} == {"ok"}
    checked = [r for r in rows["batch"].values() if r["seed"] == 0]
    assert len(checked) == 16 and all(r["success_reference"] is not None for r in checked)


FLIP = """
name = "flip"
description = "one flip-checked run"
scenario = "paper"
backend = "kinematic"
set = ["duration_s=0.5"]
seeds = [3]
flip_seeds = 1
flip_shift_m = 0.0078125
mode = "grid"

[parameters]
"perturbations.sensing.position_noise_m" = [0.01]
"""


def test_batch_engine_flip_check_steps_the_shifted_twin_and_the_reference_loop(
        tmp_path, monkeypatch):
    """A flip-checked run on the batch engine: the batch steps the run and its twin with
    every initial x moved by flip_shift_m (2**-7 m: exact in binary), and the reference run is the
    run's own scenario on the numpy reference loop (fast_path False), whose outcome the
    row reports."""
    import rendezvous.lab.batch as lab_batch
    import rendezvous.lab.sweep_run as sweep_run
    from rendezvous.lab.sweep import load_sweep, read_results, run_sweep

    stepped, reference = [], []
    real_jobs, real_outcome = lab_batch.simulate_jobs, sweep_run._outcome

    def jobs(js, **kw):
        stepped.extend(js)
        yield from real_jobs(js, **kw)

    def outcome(task, sc, *, fast_path):
        reference.append((sc.poses().copy(), fast_path))
        return real_outcome(task, sc, fast_path=fast_path)

    monkeypatch.setattr(lab_batch, "simulate_jobs", jobs)
    monkeypatch.setattr(sweep_run, "_outcome", outcome)
    spec = tmp_path / "flip.toml"
    spec.write_text(FLIP)
    run_sweep(load_sweep(spec), out=tmp_path / "out", engine="batch", workers=2,
              progress=False)
    assert len(stepped) == 2
    run, twin = (j.scenario.poses() for j in stepped)
    np.testing.assert_array_equal(twin[:, 0], run[:, 0] + 0.0078125)
    np.testing.assert_array_equal(twin[:, 1:], run[:, 1:])
    assert len(reference) == 1 and reference[0][1] is False
    np.testing.assert_array_equal(reference[0][0], run)
    (row,) = read_results(tmp_path / "out")
    assert row["success_shifted"] is not None and row["success_reference"] is not None


def test_compare_engine_batch_gives_the_process_episodes(tmp_path):
    from rendezvous.lab.compare import HarnessConfig, compare

    cfg = HarnessConfig(policies=("nf", "consensus"), episodes=3, seed=2, scenario="paper",
                        time_limit_s=1.0, random_init=True, jobs=2)
    got = {e: compare(cfg, progress=False, engine=e).episodes for e in ("process", "batch")}
    assert len(got["batch"]) == 6
    for a, b in zip(got["process"], got["batch"], strict=True):
        assert (a.policy, a.episode, a.seed) == (b.policy, b.episode, b.seed)
        ma, mb = dict(a.metrics), dict(b.metrics)
        ma.pop("wall_time_s")
        mb.pop("wall_time_s")
        assert ma == mb
        assert (a.episode_return, a.effort_torque_sq, a.min_separation_m, a.termination) == \
            (b.episode_return, b.effort_torque_sq, b.min_separation_m, b.termination)
        np.testing.assert_array_equal(a.initial_poses, b.initial_poses)


def test_run_batch_writes_the_run_directories_of_run(tmp_path):
    from rendezvous.run.batch import run_batch
    from rendezvous.run.loop import run
    from rendezvous.run.rundir import read_run

    scs = [load_scenario("paper", overrides=["duration_s=2.0"], seed=s) for s in (0, 1)]
    run_batch(scs, backend="mujoco", outs=[tmp_path / f"b{s}" for s in (0, 1)], threads=2)
    for s, sc in zip((0, 1), scs, strict=True):
        run(sc, backend="mujoco", out=tmp_path / f"r{s}")
        a, b = read_run(tmp_path / f"b{s}"), read_run(tmp_path / f"r{s}")
        assert sorted(a.arrays) == sorted(b.arrays)
        for key in b.arrays:
            np.testing.assert_array_equal(a.arrays[key], b.arrays[key], err_msg=key)
        ma, mb = dict(a.metrics), dict(b.metrics)
        assert ma.pop("wall_time_s") > 0 and mb.pop("wall_time_s") > 0
        assert ma == mb
        assert (tmp_path / f"b{s}" / "model.xml").read_text() == \
            (tmp_path / f"r{s}" / "model.xml").read_text()


def test_cli_engine_choices_are_the_executor_engines():
    from rendezvous.cli import ENGINE_CHOICES
    from rendezvous.lab.executor import ENGINES

    assert tuple(ENGINE_CHOICES) == tuple(ENGINES)


def test_simulate_jobs_gives_every_world_its_own_single_run():
    """Five kinematic worlds of the random policy with noisy sensing, seeds 0..4, in batches
    of 2 (the last one short): each job comes back once, and its trajectory is the single
    run of its own scenario and seed (its own policy and noise streams) bit for bit."""
    from rendezvous.lab.batch import WorldJob, simulate_jobs

    scs = [load_scenario("paper", overrides=["duration_s=0.4",
                                             "perturbations.sensing.position_noise_m=0.03"],
                         seed=s).for_backend("kinematic") for s in range(5)]
    got = {}
    for i, _plant, traj, err in simulate_jobs([WorldJob(sc, "kinematic", "random") for sc in scs],
                                             batch_size=2):
        assert err is None and i not in got
        got[i] = traj
    assert sorted(got) == [0, 1, 2, 3, 4]
    for i, sc in enumerate(scs):
        rng = np.random.default_rng(sc.seed)
        ref = simulate(sc, make_plant(sc, "kinematic", rng=rng), rng=rng, policy="random")
        for key in ("pose", "cmd", "adjacency"):
            np.testing.assert_array_equal(got[i].arrays[key], ref.arrays[key], err_msg=key)
    assert not np.array_equal(got[0].arrays["cmd"], got[1].arrays["cmd"])
