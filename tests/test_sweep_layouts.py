"""Sweeps over random layouts (``init``) and named bundles of overrides (``condition``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rendezvous.errors import ScenarioError
from rendezvous.lab.compare import HarnessConfig, episode_scenario
from rendezvous.lab.sweep import expand_runs, load_sweep, read_results, run_sweep
from rendezvous.lab.sweep_run import _task_row

SPEC = """
name = "layouts"
scenario = "paper"
backend = "kinematic"
set = ["duration_s=1.0"]
seeds = [3, 4]

[parameters]
policy = ["nf_robust", "ji_egerstedt"]
init = ["behind", "anywhere"]
condition = ["nominal", "noisy"]

[conditions]
nominal = []
noisy = ["perturbations.sensing.position_noise_m=0.01", "perturbations.sensing.delay_steps=5"]
{extra}
"""


def _spec(tmp_path: Path, text: str = SPEC, extra: str = "") -> Path:
    p = tmp_path / "s.toml"
    p.write_text(text.replace("{extra}", extra))
    return p


def test_the_study_spec_loads():
    spec = load_sweep("beyond_paper")
    runs = expand_runs(spec)
    assert len(runs) == 5 * 2 * 3 * 100 == len({r.run_id for r in runs})
    assert {r.init for r in runs} == {"behind", "anywhere"}
    slip = next(r for r in runs if dict(r.values)["condition"] == "slip_torque")
    assert slip.overrides == ("duration_s=240.0", "perturbations.friction.wheel_mu_scale=0.1",
                              "perturbations.motor.torque_limit_scale=0.2")


def test_conditions_expand_and_ids_name_the_layout(tmp_path):
    runs = expand_runs(load_sweep(_spec(tmp_path)))
    assert len(runs) == 2 * 2 * 2 * 2 == len({r.run_id for r in runs})
    noisy = [r for r in runs if dict(r.values)["condition"] == "noisy"]
    assert all(r.overrides == ("duration_s=1.0", "perturbations.sensing.position_noise_m=0.01",
                               "perturbations.sensing.delay_steps=5") for r in noisy)
    # same overrides, seed and policy, another layout: another run
    a = next(r for r in runs if r.init == "behind" and r.seed == 3)
    b = next(r for r in runs if r.init == "anywhere" and r.seed == 3 and r.policy == a.policy
             and r.overrides == a.overrides)
    assert a.run_id != b.run_id


@pytest.mark.parametrize("extra,text", [
    ("", SPEC.replace('"nominal", "noisy"]', '"nominal", "windy"]')),
    ("", SPEC.split("[conditions]")[0]),
    ("", SPEC.replace('init = ["behind", "anywhere"]', 'init = ["sideways"]')),
])
def test_bad_layouts_and_conditions_are_refused(tmp_path, extra, text):
    with pytest.raises(ScenarioError):
        load_sweep(_spec(tmp_path, text, extra))


@pytest.mark.parametrize("init", ["behind", "anywhere"])
def test_a_layout_is_the_start_compare_draws_from_the_seed(init):
    task = dict(scenario="paper", backend="mujoco", overrides=["duration_s=5.0"], seed=11,
                run_id="x", values=[], init=init)
    _, sc = _task_row(task)
    want = episode_scenario(HarnessConfig(policies=("nf",), episodes=1,
                                          followers_behind=init == "behind",
                                          time_limit_s=5.0), 11)
    np.testing.assert_array_equal(sc.poses(), want.for_backend("mujoco").poses())
    assert not np.array_equal(sc.poses(), episode_scenario(
        HarnessConfig(policies=("nf",), episodes=1, random_init=False), 11).poses())


def test_the_sweep_runs_and_resumes(tmp_path):
    spec = load_sweep(_spec(tmp_path))
    out = tmp_path / "out"
    first = run_sweep(spec, out=out, workers=1, progress=False, max_runs=3)
    rows = read_results(out)
    assert len(rows) == 3 and {r["condition"] for r in rows} <= {"nominal", "noisy"}
    assert all(r["status"] == "ok" for r in rows) and first is not None
    run_sweep(spec, out=out, workers=1, progress=False, max_runs=2)
    rows = read_results(out)
    assert len(rows) == 5 and len({r["run_id"] for r in rows}) == 5
