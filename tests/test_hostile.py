"""Every bad input a clear error, every resource bounded, no hang (issue 28).

Each case is an input a hostile user tried, measured on the code before the change
(in brackets: what it did then). Run in this process through ``rendezvous.cli.main``:
each must exit 2 with one line on stderr that names the field as the user wrote it,
within 10 s, without allocating 1 GB (the allocations numpy makes are traced). The
Ray cases (a cluster lost mid-sweep) are in tests/test_ray.py.
"""

from __future__ import annotations

import math
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from rendezvous.cli import main

ROOT = Path(__file__).resolve().parents[1]
PAPER = (ROOT / "rendezvous" / "scenario" / "presets" / "paper.toml").read_text()
DEEP = "[" * 3000 + "]" * 3000  # an array nested 3000 levels deep
SPEC = """
name = "hostile"
scenario = "paper"
backend = "kinematic"
[parameters]
"""


def _files(tmp: Path) -> dict[str, Path]:
    """The hostile files of the cases, written into ``tmp``."""
    files = {
        "deep.toml": PAPER.replace("seed = 0\n", f"seed = 0\nx = {DEEP}\n", 1),
        "dotted.toml": PAPER.replace("seed = 0\n", "seed = 0\n" + ".".join(["a"] * 3000)
                                     + " = 1\n", 1),
        "long_name.toml": PAPER.replace('name = "paper"', 'name = "' + "n" * 100_000 + '"'),
        "backend_set.toml": PAPER.replace('set = ["constants.switch_radius_m=0.0"',
                                          'set = ["robots.foo.x=1", '
                                          '"constants.switch_radius_m=0.0"'),
        "grid.toml": SPEC + '"duration_s" = {range = [1.0, 2.0], num = 1000}\n'
                            '"gains.k_v" = {range = [1.0, 2.0], num = 1000}\n'
                            '"gains.k_w" = {range = [1.0, 2.0], num = 1000}\n',
        "int_range.toml": SPEC + '"seed" = {int_range = [0, 1000000000000]}\n',
        "huge_int.toml": PAPER.replace("duration_s = 120.0", "duration_s = 1" + "0" * 5000),
        "list_key.toml": SPEC + '"robots.foo.x" = [1.0, 2.0]\n',
        "deep_spec.toml": SPEC + '"duration_s" = [1.0]\n' + f"x = {DEEP}\n",
        "huge_range.toml": SPEC + '"duration_s" = {range = [1.0, 1' + "0" * 400 + '], num = 2}\n',
        "huge_ci.toml": SPEC.replace("[parameters]", "target_ci = 1" + "0" * 400
                                     + "\n[parameters]") + '"duration_s" = [1.0]\n',
        "huge_shift.toml": SPEC.replace("[parameters]", "flip_shift_m = 1" + "0" * 400
                                        + "\n[parameters]") + '"duration_s" = [1.0]\n',
    }
    for name, text in files.items():
        (tmp / name).write_text(text)
    return {name: tmp / name for name in files}


def _set(*overrides: str) -> list[str]:
    return [w for o in overrides for w in ("--set", o)]


KIN = ["--backend", "kinematic", "--quiet"]
# (id, argv with {F} for the files' folder and {T} for a fresh folder, what the line names,
#  whether it is a resource case: the allocations are traced)
CASES = [
    # hangs and unbounded resources
    ("swarm body radius -1 [looped for ever]", ["run", "swarm", *KIN, *_set(
        "robot.body_radius_m=-1")], "robot.body_radius_m", True),
    ("swarm body radius -0.005 [ZeroDivisionError]", ["run", "swarm", *KIN, *_set(
        "robot.body_radius_m=-0.005")], "robot.body_radius_m", True),
    ("video --fps 1e9 [22 GB]", ["video", "paper", *KIN, *_set("duration_s=1"), "--fps", "1e9",
                                 "--size", "64x48", "--run-dir", "{T}/run"], "--fps", True),
    ("video --until 1e308 --speed 1e-300 [ValueError]", [
        "video", "paper", *KIN, *_set("duration_s=1"), "--until", "1e308", "--speed", "1e-300",
        "--size", "64x48", "--run-dir", "{T}/run"], "--speed", True),
    ("video 8192x8190 [3 GB]", ["video", "paper", *KIN, *_set("duration_s=1"), "--size",
                                "8192x8190", "--run-dir", "{T}/run"], "size", True),
    ("grid of 1000^3 [60 s, 3.5 GB]", ["sweep", "{F}/grid.toml", "--quiet", "--no-summary",
                                       "--out", "{T}/sweep"], "sweep.parameters", True),
    ("grid int_range of 1e12 [MemoryError]", ["sweep", "{F}/int_range.toml", "--quiet",
                                              "--no-summary", "--out", "{T}/sweep"],
     "sweep.parameters.seed.int_range", True),
    ("adaptive seeds of 100,000 a cell [over 60 s, 1.1 GB]", [
        "sweep", "beyond_paper", "--target-ci", "0.1", "--max-seeds", "100000", "--quiet",
        "--out", "{T}/sweep"], "(max_seeds) = 3,000,000 runs; at most 100,000", True),
    ("compare --episodes 1e8 [40 s, 1.6 GB]", ["compare", "--episodes", "100000000", "--quiet",
                                               "--out", "{T}/cmp"], "--episodes", True),
    ("sweep --workers 1000 [1000 processes]", ["sweep", "slip_vs_torque", "--workers", "1000",
                                               "--quiet", "--out", "{T}/sweep"], "--workers",
     True),
    ("compare --jobs 1000 [1000 processes]", ["compare", "--jobs", "1000", "--quiet", "--out",
                                              "{T}/cmp"], "--jobs", True),
    # integers too large for a float [OverflowError], or for Python's int() [ValueError]
    ("run --set R of 401 digits [OverflowError]", ["run", "paper", *KIN, *_set(
        "constants.sensing_radius_m=1" + "0" * 400)],
     "constants.sensing_radius_m: must be finite (at most about 1.8e308), got an integer of "
     "401 digits", False),
    ("run --set a perturbation of 401 digits [OverflowError]", ["run", "paper", *KIN, *_set(
        "perturbations.motor.torque_limit_scale=1" + "0" * 400)],
     "perturbations.motor.torque_limit_scale: must be finite", False),
    ("swarm --set a body radius of 401 digits [OverflowError]", ["run", "swarm", *KIN, *_set(
        "robot.body_radius_m=1" + "0" * 400)], "robot.body_radius_m: must be finite", False),
    ("run --set 5001 digits [ValueError]", ["run", "paper", *KIN, *_set(
        "duration_s=1" + "0" * 5000)], "duration_s: must be finite", False),
    ("a scenario file with 5001 digits [ValueError]", ["run", "{F}/huge_int.toml", *KIN],
     "huge_int.toml: holds an integer of more than 4,300 digits", False),
    ("a sweep range bound of 401 digits [OverflowError]", [
        "sweep", "{F}/huge_range.toml", "--quiet", "--no-summary", "--out", "{T}/sweep"],
     "sweep.parameters.duration_s.range: must be finite (at most about 1.8e308), got an "
     "integer of 401 digits", False),
    ("a sweep target_ci of 401 digits [OverflowError]", [
        "sweep", "{F}/huge_ci.toml", "--quiet", "--no-summary", "--out", "{T}/sweep"],
     "sweep.target_ci: must be a number in (0, 1]", False),
    ("a sweep flip_shift_m of 401 digits [OverflowError]", [
        "sweep", "{F}/huge_shift.toml", "--quiet", "--no-summary", "--out", "{T}/sweep"],
     "sweep.flip_shift_m: must be a number in (0, 0.01] (m)", False),
    # a value just past a bound is shown as it is, not rounded onto the bound
    ("run --set position noise 10 + 1 ulp", ["run", "paper", *KIN, *_set(
        "perturbations.sensing.position_noise_m=10.000000000000002")],
     "must be in [0, 10], got 10.000000000000002", False),
    ("run --set heading noise pi + 4e-8", ["run", "paper", *KIN, *_set(
        "perturbations.sensing.heading_noise_rad=3.1415927")],
     "must be in [0, 3.141592653589793], got 3.1415927", False),
    # --set key paths through an array or a scalar [TypeError]
    ("run --set robots.foo.x", ["run", "paper", *KIN, *_set("robots.foo.x=1")],
     "robots.foo.x: robots is an array", False),
    ("run --set name.x.y", ["run", "paper", *KIN, *_set("name.x.y=1")],
     "name.x.y: name is a string", False),
    ("[backends.mujoco] set", ["run", "{F}/backend_set.toml", "--quiet", "--out", "{T}/run"],
     "backends.mujoco.set: robots.foo.x", False),
    ("compare --set", ["compare", "--episodes", "1", "--quiet", "--out", "{T}/cmp",
                       *_set("robots.foo.x=1")], "robots.foo.x", False),
    ("compare-backends --set", ["compare-backends", "paper", "--quiet", "--out", "{T}/cmp",
                                *_set("name.x.y=1")], "name.x.y", False),
    ("sweep parameter key", ["sweep", "{F}/list_key.toml", "--quiet", "--no-summary", "--out",
                             "{T}/sweep"], "robots.foo.x", False),
    ("sweep --set", ["sweep", "slip_vs_torque", "--quiet", "--no-summary", "--out", "{T}/sweep",
                     *_set("name.x.y=1")], "name.x.y", False),
    # the swarm read its fields before validating them [ValueError, AttributeError]
    ('swarm constants.sensing_radius_m="x"', ["run", "swarm", *KIN, *_set(
        'constants.sensing_radius_m="x"')], "constants.sensing_radius_m", False),
    ("swarm goal=[1]", ["run", "swarm", *KIN, *_set("goal=[1]")], "goal: must be a table",
     False),
    ('swarm goal.x_m="a"', ["run", "swarm", *KIN, *_set('goal.x_m="a"')], "goal.x_m", False),
    ("swarm swarm.seed=-1", ["run", "swarm", *KIN, *_set("swarm.seed=-1")], "swarm.seed",
     False),
    ("swarm robot=1", ["run", "swarm", *KIN, *_set("robot=1")], "robot: must be a table",
     False),
    # nesting 3000 levels deep [RecursionError]
    ("scenario nested 3000 deep", ["run", "{F}/deep.toml", *KIN], "nested more than 32",
     False),
    ("scenario of 3000 dotted keys", ["run", "{F}/dotted.toml", *KIN], "nested more than 32",
     False),
    ("spec nested 3000 deep", ["sweep", "{F}/deep_spec.toml", "--quiet", "--out", "{T}/s"],
     "nested more than 32", False),
    ("--set value nested 3000 deep", ["run", "paper", *KIN, *_set(f"x={DEEP}")],
     "x: the value is nested more than 32", False),
    ("--set key of 3000 parts", ["run", "paper", *KIN, *_set(".".join(["a"] * 3000) + "=1")],
     "a key path of 3,000 parts", False),
    # names the file system cannot hold [OSError 36]
    ("run --out of 300 characters", ["run", "paper", *KIN, *_set("duration_s=0.1"), "--out",
                                     "{T}/" + "o" * 300], "--out: the name", False),
    ("a scenario name of 100k characters", ["run", "{F}/long_name.toml", *KIN],
     "name: must be at most 128 characters", False),
    ("figures --out of 300 characters", ["figures", "{T}/nothing", "--out", "{T}/" + "f" * 300],
     "--out: the name", False),
    ("video --out of 300 characters", ["video", "paper", *KIN, "--out",
                                       "{T}/" + "v" * 300 + ".mp4"], "--out: the name", False),
    # the field as the user wrote it [MuJoCo's 'size 0 must be positive'; rolling_radius_m]
    ("patch radius 1e-300", ["run", "paper", "--quiet", "--out", "{T}/run", *_set(
        "perturbations.friction.patches=[{x_m=-8.0, y_m=4.0, radius_m=1e-300, mu=0.05}]")],
     "perturbations.friction.patches[0].radius_m", False),
    ("robot.wheel_radius_m=1e-6", ["run", "paper", "--quiet", "--out", "{T}/run", *_set(
        "robot.wheel_radius_m=1e-6")], "robot.wheel_radius_m", False),
    ("timing.physics_dt_s=0.5", ["run", "paper", "--quiet", "--out", "{T}/run", *_set(
        "timing.physics_dt_s=0.5", "timing.motor_dt_s=0.5", "timing.control_dt_s=0.5",
        "duration_s=10")], "timing.physics_dt_s", False),
]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    return _files(tmp_path_factory.mktemp("hostile"))


def one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "Traceback" not in err, err
    assert len(lines) == 1, err
    return lines[0]


@pytest.mark.parametrize("case, argv, named, traced", CASES, ids=[c[0] for c in CASES])
def test_a_bad_input_exits_2_with_one_line_naming_the_field(case, argv, named, traced, files,
                                                            tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # default output folders land here
    folder = str(next(iter(files.values())).parent)
    argv = [a.replace("{F}", folder).replace("{T}", str(tmp_path)) for a in argv]
    if traced:
        tracemalloc.start()
    t0 = time.perf_counter()
    try:
        rc = _main(argv)
    finally:
        took = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1] if traced else 0
        if traced:
            tracemalloc.stop()
    line = one_line(capsys.readouterr().err)
    assert rc == 2, line
    assert named in line, line
    assert took < 10.0, took
    assert peak < 2**30, f"{peak / 2**30:.1f} GiB"
    assert not (tmp_path / "runs").exists()  # nothing was written


def _main(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as e:  # argparse refuses a bounded flag itself, exit 2
        return e.code


# ----------------------------------------------------------------------------- run folders

def _t(z):
    return len(z["t"])


# (id, arrays changed in a good kinematic run's trajectory.npz, what the line names)
BAD_TRAJECTORIES = [
    ("pose (T, N, 2)", lambda z: {"pose": z["pose"][..., :2]}, "pose: must have shape (T, N, 3)"),
    ("pose (T, N)", lambda z: {"pose": z["pose"][..., 0]}, "pose: must have shape"),
    ("t shorter than pose", lambda z: {"t": z["t"][: _t(z) // 2]},
     "(the samples of t) and N >= 1, got (3, 6, 3)"),
    ("t (T, 1)", lambda z: {"t": z["t"][:, None]}, "t: must have shape (T,)"),
    ("zero-length arrays", lambda z: {k: v[:0] for k, v in z.items()
                                      if v.ndim and v.shape[0] == _t(z)}, "T >= 1"),
    ("an edge index of 99", lambda z: {"edges": np.array([[0, 99]])}, "edges: must hold robot"),
    ("edges (E, 3)", lambda z: {"edges": np.zeros((4, 3), dtype=int)}, "edges: must have shape"),
    ("pose of strings", lambda z: {"pose": np.full(z["pose"].shape, "a")}, "pose: must hold real"),
    ("complex pose", lambda z: {"pose": z["pose"] + 1j}, "pose: must hold real numbers"),
    ("t decreasing", lambda z: {"t": z["t"][::-1].copy()}, "t: must be finite and non-decr"),
    ("informed of 2 robots", lambda z: {"informed": z["informed"][:2]}, "informed: must have"),
    ("adjacency (T, 2, 2)", lambda z: {"adjacency": z["adjacency"][:, :2, :2]}, "adjacency"),
    ("goal of 1 number", lambda z: {"goal": np.zeros(1)}, "goal: must be 3 finite numbers"),
]


@pytest.fixture(scope="module")
def good_run(tmp_path_factory):
    from rendezvous.run.loop import run
    from rendezvous.scenario import load_scenario

    out = tmp_path_factory.mktemp("good") / "run"
    run(load_scenario("paper", overrides=["duration_s=0.04"]), backend="kinematic", out=out,
        progress=False)
    return out


@pytest.mark.parametrize("command", ["figures", "video"])
@pytest.mark.parametrize("case, change, named", BAD_TRAJECTORIES,
                         ids=[c[0] for c in BAD_TRAJECTORIES])
def test_a_malformed_trajectory_is_named_by_figures_and_video(case, change, named, command,
                                                              good_run, tmp_path, capsys):
    """Before: ValueError, IndexError and TypeError tracebacks, or figures drawn from
    arrays that disagree (an edge to robot 99 gave an IndexError, (E, 3) edges a figure)."""
    import shutil

    run_dir = tmp_path / "run"
    shutil.copytree(good_run, run_dir)
    with np.load(run_dir / "trajectory.npz") as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(change(arrays))
    np.savez(run_dir / "trajectory.npz", **arrays)
    argv = ([command, str(run_dir), "--out", str(tmp_path / "figs")] if command == "figures"
            else [command, str(run_dir), "--out", str(tmp_path / "v.mp4"), "--quiet"])
    rc = _main(argv)
    line = one_line(capsys.readouterr().err)
    assert rc == 2 and "trajectory.npz" in line and named in line, line
    assert not (tmp_path / "figs").exists() and not (tmp_path / "v.mp4").exists()


# ----------------------------------------------------------------------------- env APIs

BAD_ACTIONS = [  # (id, the action of robot/agent rows (K, 2) or (2,), what the message says)
    ("strings", lambda shape: np.full(shape, "a"), "dtype <U1"),
    ("complex", lambda shape: np.full(shape, 0.5 + 1j), "dtype complex128"),
    ("objects", lambda shape: np.full(shape, object()), "dtype object"),
    ("ragged", lambda shape: [[1.0, 2.0], [3.0]] if len(shape) == 2 else [[1.0], 2.0],
     "must be an array of numbers"),
    ("inf", lambda shape: np.full(shape, np.inf), "must be finite"),
]
BAD_SEEDS = [1.5, -1, 2**40, "1", True]


@pytest.fixture(scope="module")
def dmc_env():
    import rendezvous.env as renv

    env = renv.load("paper", time_limit=1.0)
    env.reset()
    return env


@pytest.mark.parametrize("case, action, said", BAD_ACTIONS, ids=[c[0] for c in BAD_ACTIONS])
def test_a_dm_control_action_that_is_not_real_numbers_is_refused(case, action, said, dmc_env):
    """Before: complex actions were cut to their real part without a word, strings and
    objects gave numpy's ValueError / TypeError."""
    from rendezvous.errors import ScenarioError

    with pytest.raises(ScenarioError, match="^action: ") as e:
        dmc_env.step(action((6, 2)))
    assert said in str(e.value)


@pytest.mark.parametrize("seed", BAD_SEEDS, ids=repr)
def test_a_seed_that_is_not_an_integer_in_range_is_refused_not_converted(seed, dmc_env):
    """Before: reset(seed=1.5) seeded with 1, a negative or too large seed gave numpy's
    ValueError, a bool was seed 1."""
    import rendezvous.env as renv
    from rendezvous.errors import ScenarioError

    with pytest.raises(ScenarioError, match=r"^seed: must be an integer in \[0, 2\*\*32 - 1\]"):
        dmc_env.task.reseed(seed)
    with pytest.raises(ScenarioError, match="^seed: "):
        renv.load("paper", seed=seed)  # refused before the model is built
    with pytest.raises(ScenarioError, match="^seed: "):
        renv.vector_env("paper", num_envs=1).reset(seed=seed)
    with pytest.raises(ScenarioError, match=r"^seed\[1\]: "):
        renv.vector_env("paper", num_envs=2).reset(seed=[0, seed])


def test_the_arguments_of_load_are_checked_before_the_model_is_built():
    """Before: max_neighbours=10**6 allocated a (6, 10**6, 2) observation; action="bogus"
    listed unicycle and wheels only."""
    import rendezvous.env as renv
    from rendezvous.errors import ScenarioError, UnknownNameError

    t0 = time.perf_counter()
    with pytest.raises(ScenarioError, match=r"^max_neighbours: must be an integer in \[1, 5\]"):
        renv.load("paper", max_neighbours=10**6)
    with pytest.raises(UnknownNameError, match="valid: command, unicycle, wheels$"):
        renv.load("paper", action="bogus")
    with pytest.raises(ScenarioError, match="^time_limit: must be a number"):
        renv.load("paper", time_limit="a")
    with pytest.raises(ScenarioError, match="^robots.foo.x: robots is an array"):
        renv.load("paper", overrides=["robots.foo.x=1"])
    with pytest.raises(ScenarioError, match="^max_neighbours: "):
        renv.vector_env("paper", num_envs=2, max_neighbours=10**6)
    with pytest.raises(ScenarioError, match="^num_envs: .* at most 50,000,000"):
        renv.vector_env("paper", num_envs=10**9)
    with pytest.raises(ScenarioError, match="^num_envs: .* at most 333 worlds"):
        renv.vector_env("paper", num_envs=10**6, backend="mujoco")
    assert time.perf_counter() - t0 < 10  # nothing was built


def test_a_pettingzoo_action_dict_with_an_unknown_agent_or_bad_values_is_refused():
    """Before: an extra or misspelled agent key was ignored without a word; complex rows
    were cut to their real part."""
    import rendezvous.env as renv
    from rendezvous.errors import ScenarioError

    env = renv.parallel_env("paper", time_limit=1.0)
    env.reset(seed=0)
    good = {a: np.zeros(2) for a in env.agents}
    with pytest.raises(ScenarioError, match="^actions: unknown agent 'leadr'; the agents: leader"):
        env.step({**{k: v for k, v in good.items() if k != "leader"}, "leadr": np.zeros(2)})
    with pytest.raises(ScenarioError, match="^actions: unknown agent 'ghost'"):
        env.step({**good, "ghost": np.zeros(2)})
    for _, action, said in BAD_ACTIONS:
        with pytest.raises(ScenarioError, match=r"^actions\['leader'\]: ") as e:
            env.step({**good, "leader": action((2,))})
        assert said in str(e.value)
    with pytest.raises(ScenarioError, match="^seed: "):
        env.reset(seed=1.5)
    env.step(good)  # the env is still usable


@pytest.mark.parametrize("case, action, said", BAD_ACTIONS, ids=[c[0] for c in BAD_ACTIONS])
def test_a_vector_env_action_that_is_not_real_numbers_is_refused(case, action, said):
    import rendezvous.env as renv
    from rendezvous.errors import ScenarioError

    venv = renv.vector_env("paper", num_envs=2)
    venv.reset(seed=0)
    bad = action((2, 6, 2)) if case != "ragged" else [[[1.0, 2.0]] * 6, [[1.0]] * 6]
    with pytest.raises(ScenarioError, match="^actions: ") as e:
        venv.step(bad)
    assert said in str(e.value)


def test_the_gymnasium_env_refuses_a_float_seed_and_a_complex_action_with_its_own_error():
    """Before: gymnasium's own error for reset(seed=1.5); complex actions cut to real."""
    gymnasium = pytest.importorskip("gymnasium")
    import rendezvous.env  # noqa: F401 - registers the ids
    from rendezvous.errors import ScenarioError

    env = gymnasium.make("rendezvous/Paper-v0", time_limit=1.0)
    with pytest.raises(ScenarioError, match="^seed: "):
        env.reset(seed=1.5)
    env.reset(seed=0)
    with pytest.raises(ScenarioError, match="^action: .*complex128"):
        env.step(np.full((6, 2), 0.5 + 1j))
    env.close()


def test_number_text_reads_back_and_counts_digits_without_printing():
    """number_text: the short form where it is exact, repr where it is not; an integer too
    large for a float by its digit count, computed without str() (which Python refuses
    beyond 4,300 digits), right at every power of ten and one below it."""
    from rendezvous.errors import _digits, number_text

    assert [number_text(x) for x in (12, 0.1, 1e-07, 2.5, 10.000000000000002, 0.1 + 0.2)] == [
        "12", "0.1", "1e-07", "2.5", "10.000000000000002", "0.30000000000000004"]
    for k in range(1, 600, 7):
        assert _digits(10 ** k) == k + 1 and _digits(10 ** k - 1) == k
        assert _digits(-(10 ** k)) == k + 1
    assert _digits(10 ** 9000) == 9001
    assert number_text(10 ** 400) == "an integer of 401 digits"


def test_the_python_api_refuses_a_huge_int_or_a_non_number_by_its_field():
    """The configurations a user builds in Python, given an integer too large for a float
    (10**400), a string or None: a ScenarioError (or the video's RenderError) naming the
    field [before: OverflowError or TypeError from math.isfinite or float()]. The policies',
    the motor driver's, the MuJoCo plant's and compare's own checks are tested beside them
    (tests/test_robust.py, test_baselines_worked.py, test_policy_thresholds.py,
    test_motor.py, test_mujoco_plant.py, test_compare_rule.py)."""
    from rendezvous.env.dmc import InitConfig, load
    from rendezvous.errors import RenderError, ScenarioError, real_number
    from rendezvous.lab.ray_engine import ray_timeout_s
    from rendezvous.lab.sweep import check_adaptive
    from rendezvous.scenario.robot import RobotPhysics
    from rendezvous.scenario.swarm import generate_swarm
    from rendezvous.sim.model import build_model
    from rendezvous.viz.plan import check_frames

    big = 10**400
    assert real_number("f", 3) == 3.0 and type(real_number("f", np.int64(3))) is float
    assert real_number("f", np.float32(0.5)) == 0.5 and real_number("f", math.inf) == math.inf
    for bad in ("1", None, True, np.True_, 1 + 0j, [1.0]):
        with pytest.raises(ScenarioError, match=r"^f: must be a number, got "):
            real_number("f", bad)
    with pytest.raises(ScenarioError, match=r"^f: must be finite \(at most about 1.8e308\), "
                                            r"got an integer of 401 digits$"):
        real_number("f", big)
    cases = [
        ("init.leader_jitter_m", lambda v: load("paper", init=InitConfig(leader_jitter_m=v),
                                                random_init=True)),
        ("init.min_separation_m", lambda v: load("paper", init=InitConfig(min_separation_m=v),
                                                 random_init=True)),
        ("robot.body_radius_m", lambda v: generate_swarm(
            n=3, rng=np.random.default_rng(0), sensing_radius_m=1.5, body_radius_m=v,
            spacing_min_m=0.3, spacing_max_m=0.9)),
        ("workspace_radius_m", lambda v: build_model(
            poses=np.zeros((1, 3)), informed=[True], robots=[RobotPhysics()],
            workspace_radius_m=v)),
        ("robots[0].mass_kg", lambda v: build_model(
            poses=np.zeros((1, 3)), informed=[True],
            robots=[RobotPhysics().with_overrides(mass_kg=v)], workspace_radius_m=20.0)),
        ("--ray-timeout", lambda v: ray_timeout_s(v, environ={})),
        ("sweep.target_ci", lambda v: check_adaptive(v, None)),
    ]
    for field, make in cases:
        for bad in (big, "1"):
            with pytest.raises(ScenarioError) as err:
                make(bad)
            assert err.value.field == field, (field, bad, err.value)
    for field, kwargs in (("fps", {"speed": 1.0}), ("speed", {"fps": 30.0})):
        for bad, what in ((big, "an integer of 401 digits"), ("x", "'x'")):
            with pytest.raises(RenderError, match=rf"^{field}: must be a .*number > 0, got {what}"):
                check_frames(10.0, **{field: bad}, **kwargs)
