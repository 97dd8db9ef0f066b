"""Sweeps (rendezvous.lab.sweep): specs, parallel runs, a resumable table, the summary."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rendezvous.cli import main
from rendezvous.core.diagnostics import DIAGNOSTIC_KEYS, TIP_KEYS
from rendezvous.core.metrics import METRIC_KEYS
from rendezvous.errors import ScenarioError
from rendezvous.lab.summary import summarize
from rendezvous.lab.sweep import (
    RESULTS_CSV,
    RESULTS_JSONL,
    ROW_KEYS,
    expand_runs,
    load_sweep,
    read_results,
    run_one,
    run_sweep,
)

SPEC = """
name = "tiny"
description = "test sweep"
scenario = "paper"
backend = "kinematic"
set = ["duration_s={duration}"]
seeds = {seeds}
mode = "{mode}"
samples = 5
sample_seed = 3

[parameters]
"perturbations.sensing.position_noise_m" = {noise}
"perturbations.sensing.dropout_probability" = [0.0, 0.3]

[summary]
metrics = ["max_edge_length_m", "lambda2_min"]
"""


def write_spec(tmp_path: Path, *, duration=2.0, seeds="[0, 1]", mode="grid",
               noise="[0.0, 0.05]", name="spec.toml") -> Path:
    p = tmp_path / name
    p.write_text(SPEC.format(duration=duration, seeds=seeds, mode=mode, noise=noise))
    return p


def strip(row: dict) -> dict:
    return {k: v for k, v in row.items() if k != "wall_time_s"}


# ----------------------------------------------------------------------------- specs


def test_shipped_sweeps_load():
    slip = load_sweep("slip_vs_torque")
    assert slip.backend == "mujoco" and len(expand_runs(slip)) >= 50
    assert slip.heatmap == ("perturbations.friction.wheel_mu_scale",
                            "perturbations.motor.torque_limit_scale")
    sens = load_sweep("sensing_faults")
    assert sens.facet == "perturbations.sensing.delay_steps" and len(expand_runs(sens)) == 480
    assert sens.flip_seeds == 2 and slip.flip_seeds == 3 and len(expand_runs(slip)) == 500


@pytest.mark.parametrize("text, field", [
    ('mode = "sobol"', "sweep.mode"),
    ('colour = 1', "sweep.colour"),
    ('seeds = [0, 0]', "sweep.seeds"),
    ('seeds = {start = 0, count = 0}', "sweep.seeds.count"),
])
def test_spec_errors_name_the_field(tmp_path, text, field):
    p = write_spec(tmp_path)
    p.write_text(p.read_text().replace('mode = "grid"', text) if "mode" in text
                 else p.read_text().replace("seeds = [0, 1]", text))
    with pytest.raises(ScenarioError) as e:
        load_sweep(p)
    assert e.value.field == field


def test_parameter_ranges_and_random_sampling(tmp_path):
    p = write_spec(tmp_path, noise="{log_range = [0.01, 1.0], num = 3}")
    spec = load_sweep(p)
    assert dict(spec.parameters)["perturbations.sensing.position_noise_m"] == (0.01, 0.1, 1.0)
    assert len(expand_runs(spec)) == 3 * 2 * 2
    bad = write_spec(tmp_path, noise="{log_range = [0.0, 1.0], num = 3}", name="bad.toml")
    with pytest.raises(ScenarioError, match="must be > 0 for a log range"):
        load_sweep(bad)
    r = write_spec(tmp_path, mode="random", noise="{range = [0.0, 0.1]}", name="r.toml")
    a, b = expand_runs(load_sweep(r)), expand_runs(load_sweep(r))
    assert [x.run_id for x in a] == [x.run_id for x in b] and len(a) == 10
    assert all(0.0 <= dict(x.values)["perturbations.sensing.position_noise_m"] <= 0.1 for x in a)


def test_run_ids_are_stable_and_unique(tmp_path):
    runs = expand_runs(load_sweep(write_spec(tmp_path)))
    ids = [r.run_id for r in runs]
    assert len(set(ids)) == len(ids) == 8
    (tmp_path / "sub").mkdir()
    again = expand_runs(load_sweep(write_spec(tmp_path / "sub", name="copy.toml")))
    assert [r.run_id for r in again] == ids  # the same runs from another file


# ----------------------------------------------------------------------------- runs


def test_parallel_sweep_then_rerun_skips_everything(tmp_path):
    spec = load_sweep(write_spec(tmp_path))
    out = tmp_path / "out"
    rep = run_sweep(spec, out=out, workers=2, progress=False)
    assert (rep.total, rep.ran, rep.skipped) == (8, 8, 0)
    rows = read_results(out)
    assert len(rows) == 8 and len({r["run_id"] for r in rows}) == 8
    assert all(r["status"] == "ok" for r in rows)
    assert set(rows[0]) >= set(METRIC_KEYS) | set(DIAGNOSTIC_KEYS)
    rep2 = run_sweep(spec, out=out, workers=2, progress=False)
    assert (rep2.ran, rep2.skipped) == (0, 8)
    assert len((out / RESULTS_JSONL).read_text().splitlines()) == 8
    assert len((out / RESULTS_CSV).read_text().splitlines()) == 9  # header + 8
    # one seed gives one row, bit for bit: rerunning a row in this process
    runs = {r.run_id: r for r in expand_runs(spec)}
    row = rows[5]
    r = runs[row["run_id"]]
    again = run_one(dict(scenario=spec.scenario, backend=spec.backend,
                         overrides=list(r.overrides), seed=r.seed, run_id=r.run_id,
                         values=[list(kv) for kv in r.values], run_dir=None))
    assert strip(json.loads(json.dumps(again))) == strip(row)


def test_part_specs_share_a_folder_and_the_report_counts_only_its_own_runs(tmp_path, capsys):
    """Two parts of one sweep (each one noise level) written into one folder: the second
    part runs only its own 4 runs, and its report line counts its runs in the table (4 of
    4), not every row of the folder (8)."""
    out = tmp_path / "out"
    first = write_spec(tmp_path, noise="[0.0]", name="a.toml")
    second = write_spec(tmp_path, noise="[0.05]", name="b.toml")
    argv = ["--out", str(out), "--workers", "1", "--quiet", "--no-summary"]
    assert main(["sweep", str(first), *argv]) == 0
    assert "4 runs in" in capsys.readouterr().out
    assert main(["sweep", str(second), *argv]) == 0
    line = capsys.readouterr().out
    assert "4 runs in" in line and ", 0 already done, 4 of 4 in the table (8 rows in all)" in line
    assert main(["sweep", str(second), *argv]) == 0
    assert ", 4 already done, 4 of 4 in the table (8 rows in all)" in capsys.readouterr().out
    rep = run_sweep(load_sweep(first), out=out, workers=1, progress=False)
    assert (rep.ran, rep.skipped, rep.finished, len(rep.rows)) == (0, 4, 4, 8)


def test_interrupt_keeps_finished_rows_and_resume_completes(tmp_path, monkeypatch):
    spec = load_sweep(write_spec(tmp_path))
    out = tmp_path / "out"
    import rendezvous.lab.sweep as sw

    calls = {"n": 0}
    real = sw.run_one

    def flaky(task):
        calls["n"] += 1
        if calls["n"] == 4:
            raise KeyboardInterrupt
        return real(task)

    monkeypatch.setattr(sw, "run_one", flaky)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, out=out, workers=1, progress=False)
    assert len(read_results(out)) == 3
    monkeypatch.setattr(sw, "run_one", real)
    rep = run_sweep(spec, out=out, workers=1, progress=False)
    assert (rep.ran, rep.skipped) == (5, 3)
    ids = [r["run_id"] for r in read_results(out)]
    assert sorted(ids) == sorted(r.run_id for r in expand_runs(spec))


def test_killed_sweep_resumes_with_no_lost_and_no_duplicate_rows(tmp_path, kill_cli_sweep):
    """SIGKILL a CLI sweep after 5 rows (while its 6th run is in progress), cut its last
    line in half as a kill mid-write would, rerun: the full table, each run once, the same
    values as an uninterrupted sweep (except wall time)."""
    spec_path = write_spec(tmp_path, duration=2.0, seeds="[0, 1, 2]")
    out = tmp_path / "killed"
    kill_cli_sweep(spec_path, out, after=5)
    jsonl = out / RESULTS_JSONL
    n_before = len(read_results(out))
    assert n_before == 5
    with open(jsonl, "ab") as f:  # a half-written row
        f.write(b'{"run_id": "deadbeef", "seed": 0, "status": "o')
    assert len(read_results(out)) == n_before  # the cut line is dropped
    assert main(["sweep", str(spec_path), "--out", str(out), "--workers", "2", "--quiet"]) == 0
    rows = read_results(out)
    assert len(rows) == 12 and len({r["run_id"] for r in rows}) == 12
    assert len(jsonl.read_text().splitlines()) == 12  # no duplicate, the cut line is gone
    assert (out / "summary.md").is_file() and (out / "heatmap_success.png").is_file()
    import csv

    with open(out / RESULTS_CSV, newline="") as f:
        table = list(csv.DictReader(f))
    assert len(table) == 12 and {r["run_id"] for r in table} == {r["run_id"] for r in rows}
    clean = tmp_path / "clean"
    run_sweep(load_sweep(spec_path), out=clean, workers=1, progress=False)  # in-process
    ref = {r["run_id"]: strip(r) for r in read_results(clean)}
    assert {r["run_id"]: strip(r) for r in rows} == ref


def test_summary_report_and_figures(tmp_path):
    spec = load_sweep(write_spec(tmp_path))
    out = tmp_path / "out"
    rep = run_sweep(spec, out=out, workers=1, progress=False, keep_runs=True)
    path = summarize(spec, out, report=rep, media_prefix=tmp_path / "media" / "tiny")
    text = path.read_text()
    assert "Success rate" in text and "| max_edge_length_m |" in text
    for f in ("heatmap_success.png", "distributions.png", "summary.json"):
        assert (out / f).stat().st_size > 0
    assert (tmp_path / "media" / "tiny_heatmap.png").stat().st_size < 300_000
    first = expand_runs(spec)[0].run_id
    assert (out / "runs" / first / "metrics.json").is_file()
    assert main(["sweep", str(write_spec(tmp_path)), "--out", str(out), "--summary-only"]) == 0
    assert main(["sweep", "no_such_sweep", "--out", str(out)]) == 2


def test_effort_column_is_the_integral_of_the_wheel_torques_and_old_tables_resume(tmp_path):
    """effort_torque_sq = mean over robots of int (tau_L^2 + tau_R^2) dt over the motor
    ticks: with a control period of one motor tick (2 ms) the recorded torques are every
    tick's, so the sum of their squares times dt is that integral exactly (at 20 ms
    the last tick's torque of each period is recorded: the driver's torque moves tick to
    tick and the sampled sum is 28 % lower on the paper's first 20 s). A table written
    before the column existed is resumed, its old rows null."""
    import numpy as np

    spec = tmp_path / "effort.toml"
    spec.write_text('name = "effort"\nscenario = "paper"\nbackend = "mujoco"\n'
                    'set = ["duration_s=0.5", "timing.control_dt_s=0.002"]\n'
                    'seeds = [0, 1]\nmode = "grid"\n'
                    '[parameters]\npolicy = ["nf"]\n')
    out = tmp_path / "out"
    run_sweep(load_sweep(str(spec)), out=out, workers=1, progress=False, keep_runs=True)
    rows = read_results(out)
    assert len(rows) == 2
    for r in rows:
        z = np.load(out / "runs" / r["run_id"] / "trajectory.npz")
        tau2 = (z["torque"] ** 2).sum(axis=2)  # (T, N)
        approx = float(np.mean((tau2[1:] * np.diff(z["t"])[:, None]).sum(axis=0)))
        assert approx > 0.01 and r["effort_torque_sq"] == pytest.approx(approx, rel=1e-9)
    assert all(r["tip_overs"] == 0 for r in rows)  # MuJoCo: the tip-over columns too
    # the same table as older versions wrote it: no effort column and no tip-over columns
    # (before effort_torque_sq), or effort but no tip-over columns (before TIP_KEYS)
    from rendezvous.run.manifest import record_owned

    def as_written(*names):  # as an older rendezvous wrote them: listed in the manifest
        record_owned(out, names, kind="sweep", append=names[0] == RESULTS_JSONL)

    first = json.loads((out / RESULTS_JSONL).read_text().splitlines()[0])
    for dropped in (ROW_KEYS, TIP_KEYS):
        meta = json.loads((out / "sweep.json").read_text())
        meta["columns"] = [c for c in meta["columns"] if c not in dropped]
        (out / "sweep.json").write_text(json.dumps(meta))
        old = {k: v for k, v in first.items() if k not in dropped}
        (out / RESULTS_JSONL).write_text(json.dumps(old) + "\n")  # the other seed runs again
        as_written("sweep.json")
        as_written(RESULTS_JSONL)
        run_sweep(load_sweep(str(spec)), out=out, workers=1, progress=False)
        rows = {r["seed"]: r for r in read_results(out)}
        assert len(rows) == 2 and all(rows[old["seed"]].get(k) is None for k in dropped)
        assert rows[1 - old["seed"]]["effort_torque_sq"] > 0.01
        assert rows[1 - old["seed"]]["tip_overs"] == 0
        assert json.loads((out / "sweep.json").read_text())["columns"][-len(ROW_KEYS):] == \
            list(ROW_KEYS)
        header = (out / RESULTS_CSV).read_text().splitlines()[0].split(",")
        assert header[-len(ROW_KEYS):] == list(ROW_KEYS)
    # a table with other columns is still refused
    meta["columns"] = meta["columns"][:-1] + ["something_else"]
    (out / "sweep.json").write_text(json.dumps(meta))
    as_written("sweep.json")
    with pytest.raises(ScenarioError, match="holds the results of another sweep"):
        run_sweep(load_sweep(str(spec)), out=out, workers=1, progress=False)
