"""Sweep bookkeeping against known answers: the success rule and every row status from
real runs, the summary of hand-made result tables (status counts, heatmap cells, success
by policy, distributions), ``max_runs``, the random mode and the spec's checks.

The summary's text is checked by what it must say (counts, rates, guarantees), not
letter by letter, so that richer cells (an interval, n) keep these tests."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import owned_table

from rendezvous.core.diagnostics import DIAGNOSTIC_KEYS
from rendezvous.core.metrics import METRIC_KEYS
from rendezvous.errors import ScenarioError
from rendezvous.lab.summary import summarize
from rendezvous.lab.sweep import (
    RESULTS_CSV,
    RESULTS_JSONL,
    _sanitize,
    columns,
    expand_runs,
    load_sweep,
    read_results,
    run_one,
    run_sweep,
)

NOISE = "perturbations.sensing.position_noise_m"
DROP = "perturbations.sensing.dropout_probability"


def _spec(tmp_path: Path, body: str, name: str = "spec.toml"):
    p = tmp_path / name
    p.write_text(body)
    return load_sweep(p)


def _task(overrides, *, seed=0, run_dir=None, values=()):
    return dict(scenario="paper", backend="kinematic", overrides=list(overrides), seed=seed,
                run_id="r", values=[list(v) for v in values], run_dir=run_dir)


# ----------------------------------------------------------------------------- real rows


def test_every_row_status_from_real_runs(tmp_path):
    """ok and successful (the paper gathers at 92.8 s), ok but not successful (2 s is too
    short), invalid (an out-of-range override), fault (alpha = 1000 overflows the law to
    NaN at t = 0), error (the run directory cannot be written)."""
    ok = run_one(_task(["duration_s=100.0"], values=[("k", 1)]))
    assert ok["status"] == "ok" and ok["success"] is True and ok["message"] == ""
    assert ok["first_broken_guarantee"] is None and ok["converged"] is True
    assert ok["k"] == 1 and ok["run_id"] == "r" and ok["seed"] == 0
    assert set(ok) >= set(METRIC_KEYS) | set(DIAGNOSTIC_KEYS)
    short = run_one(_task(["duration_s=2.0"]))
    assert short["status"] == "ok" and short["success"] is False
    assert short["first_broken_guarantee"] == "convergence"
    bad = run_one(_task(["duration_s=2.0", "constants.sensing_radius_m=-1.0"]))
    assert bad["status"] == "invalid" and bad["success"] is False
    assert "constants.sensing_radius_m" in bad["message"]
    assert "converged" not in bad  # nothing ran
    nan = run_one(_task(["duration_s=2.0", "constants.alpha=1000.0"]))
    assert nan["status"] == "fault" and nan["success"] is False
    assert "non-finite" in nan["message"] and nan["nan_detected"] is True
    assert nan["final_time_s"] == 0.0
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    err = run_one(_task(["duration_s=0.2"], run_dir=str(blocker / "run")))
    assert err["status"] == "error" and err["success"] is False  # retried next time
    assert err["message"].startswith(("OutputError", "NotADirectoryError", "FileExistsError"))
    kept = run_one(_task(["duration_s=0.2"], run_dir=str(tmp_path / "run")))
    assert kept["status"] == "ok" and (tmp_path / "run" / "metrics.json").is_file()


STATUS_SPEC = """
name = "statuses"
scenario = "paper"
backend = "kinematic"
set = ["duration_s=0.4"]
seeds = [0]

[parameters]
"constants.alpha" = [1.2, 1000.0]
"constants.sensing_radius_m" = [2.0, -1.0]
"""


def test_a_sweep_table_holds_each_status_and_summarizes_them(tmp_path):
    from rendezvous.errors import ScenarioError

    spec = _spec(tmp_path, STATUS_SPEC)
    out = tmp_path / "out"
    # a combination the scenario refuses is found before anything runs, naming the run
    with pytest.raises(ScenarioError, match=r"constants.sensing_radius_m=-1.0, seed 0\): "
                                            r"constants.sensing_radius_m: must be in"):
        run_sweep(spec, out=out, workers=1, progress=False)
    assert read_results(out) == []
    spec = _spec(tmp_path, STATUS_SPEC.replace("[2.0, -1.0]", "[2.0]"))
    rep = run_sweep(spec, out=out, workers=1, progress=False)
    assert (rep.total, rep.ran, rep.skipped) == (2, 2, 0)
    rows = {(r["constants.alpha"], r["constants.sensing_radius_m"]): r for r in read_results(out)}
    assert {k: r["status"] for k, r in rows.items()} == {(1.2, 2.0): "ok", (1000.0, 2.0): "fault"}
    fault = rows[(1000.0, 2.0)]  # the metrics of what was recorded up to the fault
    assert fault["nan_detected"] is True and fault["final_time_s"] == 0.0
    assert "non-finite command" in fault["message"] and fault["success"] is False
    text = (out / RESULTS_CSV).read_text().splitlines()
    assert text[0].split(",") == columns(spec) and len(text) == 3
    summarize(spec, out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == {"ok": 1, "fault": 1, "invalid": 0, "error": 0}
    # the faulted run stopped at t = 0 ungathered: its first broken guarantee is the fault
    assert summary["first_broken"] == {"convergence": 1, "fault": 1}
    assert summary["success_rate"] == 0.0
    md = (out / "summary.md").read_text()
    assert "- status: ok 1, fault 1\n" in md
    assert "- first broken guarantee: convergence 1, fault 1\n" in md
    assert _line(md, "- success rate (no guarantee broken): ").startswith("0")


def test_rows_are_written_as_plain_json():
    """numpy scalars become Python numbers, non-finite floats null (JSON has no NaN)."""
    row = _sanitize({"a": np.float64(1.5), "b": float("nan"), "c": np.int64(3),
                     "d": -math.inf, "e": "x", "f": np.bool_(True), "g": None, "h": 2.0})
    assert row == {"a": 1.5, "b": None, "c": 3, "d": None, "e": "x", "f": True, "g": None,
                   "h": 2.0}
    assert type(row["a"]) is float and type(row["c"]) is int and type(row["f"]) is bool
    json.dumps(row, allow_nan=False)


# ----------------------------------------------------------------------------- hand-made tables


TABLE_SPEC = f"""
name = "table"
scenario = "paper"
backend = "kinematic"
seeds = [0, 1, 2]

[parameters]
"{NOISE}" = [0.0, 0.05]
"{DROP}" = [0.0, 0.3]

[summary]
metrics = ["max_edge_length_m", "time_to_rendezvous_s"]
"""

# (noise, dropout) -> per seed: (status, first broken guarantee or None, success)
TABLE = {
    (0.0, 0.0): [("ok", None, True), ("ok", None, True), ("ok", None, True)],
    (0.05, 0.0): [("ok", "collision", False), ("ok", None, True), ("ok", "connectivity", False)],
    (0.0, 0.3): [("ok", "convergence", False), ("fault", None, False),
                 ("ok", "convergence", False)],
    (0.05, 0.3): [("fault", None, False), ("invalid", None, False), ("error", None, False)],
}


def _line(md: str, start: str) -> str:
    """The rest of the one line of ``md`` that starts with ``start``."""
    found = [ln[len(start):] for ln in md.splitlines() if ln.startswith(start)]
    assert len(found) == 1, (start, found)
    return found[0]


def _cells(row: str) -> list:
    """A markdown table row: its first cell, then (rate in %, guarantee) per cell."""
    cells = [c.strip() for c in row.strip().strip("|").split("|")]
    out = [cells[0]]
    for c in cells[1:]:
        guarantee = c[c.index("("):] if "(" in c else ""
        rate = next(w for w in c.replace(" %", "%").split() if w.endswith("%"))
        out.append((rate, guarantee))
    return out


def _write_table(spec, out: Path, table, *, extra=None) -> list[dict]:
    """results.jsonl with one hand-made row per run of ``spec`` (metrics it does not set
    null), in a folder rendezvous owns."""
    rows = []
    for k, run in enumerate(expand_runs(spec)):
        vals = dict(run.values)
        status, broke, success = table[tuple(vals[key] for key in spec.heatmap)][
            spec.seeds.index(run.seed)]
        row = {"run_id": run.run_id, "seed": run.seed, **vals, "status": status,
               "message": "", "success": success, "first_broken_guarantee": broke,
               "wall_time_s": 0.5 + k, "max_edge_length_m": 1.0 + 0.1 * k,
               "time_to_rendezvous_s": None if broke else 90.0 + k}
        if extra:
            row.update(extra(run))
        rows.append(row)
    owned_table(spec, out, rows)
    return rows


def test_summary_of_a_hand_made_table(tmp_path):
    spec = _spec(tmp_path, TABLE_SPEC)
    out = tmp_path / "out"
    rows = _write_table(spec, out, TABLE)
    summarize(spec, out)
    summary = json.loads((out / "summary.json").read_text())
    # the error row failed for a reason outside its scenario: it is retried by the next
    # run of the sweep, so the summary leaves it out (and says so)
    assert (summary["runs"], summary["total"]) == (11, 12) and summary["to_retry"] == 1
    assert summary["success_rate"] == pytest.approx(4 / 11)
    assert summary["status"] == {"ok": 8, "fault": 2, "invalid": 1, "error": 0}
    assert summary["first_broken"] == {"none": 4, "collision": 1, "connectivity": 1,
                                       "convergence": 2, "fault": 3}
    cells = {(c["x"], c["y"]): c for c in summary["cells"]}
    assert {k: (c["success_rate"], c["n"], c["first_broken"]) for k, c in cells.items()} == {
        (0.0, 0.0): (1.0, 3, None),
        (0.05, 0.0): (pytest.approx(1 / 3), 3, "connectivity"),  # tie: connectivity first
        (0.0, 0.3): (0.0, 3, "convergence"),  # 2 convergence beat 1 fault
        (0.05, 0.3): (0.0, 2, "fault"),  # fault and invalid rows count as fault
    }
    assert len(summary["cells"]) == 4 and {c["facet"] for c in summary["cells"]} == {None}
    md = (out / "summary.md").read_text()
    table = md[md.index("### Success rate"):].splitlines()
    assert table[:4] == [
        "### Success rate, `dropout_probability` (rows) x `position_noise_m` (columns)",
        "",
        "| dropout_probability \\ position_noise_m | 0 | 0.05 |",
        "|---|---|---|"]
    # rows from the largest dropout down; each cell: its rate and the common guarantee
    assert _cells(table[4]) == ["0.3", ("0%", "(convergence)"), ("0%", "(fault)")]
    assert _cells(table[5]) == ["0", ("100%", ""), ("33%", "(connectivity)")]
    assert "first most often" in table[7]
    assert "4/11 = 36 %" in _line(md, "- success rate (no guarantee broken): ")
    assert "- status: ok 8, fault 2, invalid 1\n" in md
    assert ("- first broken guarantee: collision 1, connectivity 1, convergence 2, fault 3, "
            "none 4\n") in md
    kept = [r for r in rows if r["status"] != "error"]  # the 11 rows the summary counts
    walls = [r["wall_time_s"] for r in kept]
    assert f"- simulation wall time per run: median {np.median(walls):.2f} s" in md
    # distributions: max_edge_length_m over the kept rows; time_to_rendezvous_s where set
    edges = np.array([r["max_edge_length_m"] for r in kept])
    st = dict(summary["metrics"]["max_edge_length_m"])
    srt = np.sort(edges)  # n = 11 at 95 %: order statistics 2 and 10 (coverage 0.988;
    # ranks 3 and 9 cover only 0.935)
    assert st.pop("median_ci95") == pytest.approx([srt[1], srt[9]])
    assert st == pytest.approx({"n": 11, "median": np.median(edges), "min": edges.min(),
                                "max": edges.max(), "p10": np.percentile(edges, 10),
                                "p90": np.percentile(edges, 90)})
    ttr = [r["time_to_rendezvous_s"] for r in kept if r["time_to_rendezvous_s"] is not None]
    assert summary["metrics"]["time_to_rendezvous_s"]["n"] == len(ttr)
    assert (f"| max_edge_length_m | 11 | {np.median(edges):.4g} [{srt[1]:.4g}, {srt[9]:.4g}] |"
            in md)
    for f in ("heatmap_success.png", "distributions.png"):
        assert (out / f).stat().st_size > 1000


def test_summary_counts_only_this_specs_runs_and_reports_partial_tables(tmp_path):
    spec = _spec(tmp_path, TABLE_SPEC)
    out = tmp_path / "out"
    rows = _write_table(spec, out, TABLE)
    stranger = dict(rows[0], run_id="0123456789abcdef", success=False)  # not of this spec
    out = owned_table(spec, tmp_path / "out2", [*rows[:9], stranger])  # the last three gone
    summarize(spec, out)
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["runs"], summary["total"]) == (9, 12)
    md = (out / "summary.md").read_text()
    assert "- runs in the table: 9 of 12" in md


def test_an_empty_table_gives_a_summary_without_rates(tmp_path):
    spec = _spec(tmp_path, TABLE_SPEC)
    owned_table(spec, tmp_path / "out")
    summarize(spec, tmp_path / "out")
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary == {"name": "table", "runs": 0, "total": 12, "to_retry": 0}


FACET_SPEC = f"""
name = "facets"
scenario = "paper"
backend = "kinematic"
seeds = [0, 1]

[parameters]
policy = ["nf", "barrier"]
"{NOISE}" = [0.0, 0.05]
"{DROP}" = [0.0, 0.3]

[summary]
heatmap = ["{NOISE}", "{DROP}"]
facet = "policy"
"""


def test_facets_and_success_by_policy(tmp_path):
    spec = _spec(tmp_path, FACET_SPEC)
    out = tmp_path / "out"

    def outcome(run):
        vals = dict(run.values)
        win = vals["policy"] == "nf" and (vals[NOISE] == 0.0 or run.seed == 0)
        return {"success": win, "first_broken_guarantee": None if win else "collision"}

    table = {k: [("ok", None, False)] * 2 for k in
             ((0.0, 0.0), (0.05, 0.0), (0.0, 0.3), (0.05, 0.3))}
    _write_table(spec, out, table, extra=outcome)
    summarize(spec, out)
    summary = json.loads((out / "summary.json").read_text())
    by = summary["by_policy"]
    assert {k: (v["runs"], v["success"]) for k, v in by.items()} == {"nf": (8, 6),
                                                                    "barrier": (8, 0)}
    assert by["nf"]["success_rate"] == 0.75 and by["barrier"]["success_rate"] == 0.0
    assert by["barrier"]["first_broken"] == {"collision": 8}
    assert by["nf"]["first_broken"] == {"collision": 2}
    cells = {(c["facet"], c["x"], c["y"]): (c["success_rate"], c["n"]) for c in summary["cells"]}
    assert cells == {("barrier", x, y): (0.0, 2) for x in (0.0, 0.05) for y in (0.0, 0.3)} | {
        ("nf", 0.0, 0.0): (1.0, 2), ("nf", 0.0, 0.3): (1.0, 2),
        ("nf", 0.05, 0.0): (0.5, 2), ("nf", 0.05, 0.3): (0.5, 2)}
    md = (out / "summary.md").read_text()
    nf, barrier = _line(md, "| nf | 8 | "), _line(md, "| barrier | 8 | ")
    assert nf.startswith("6/8") and "75" in nf and nf.endswith(" | collision 2 |")
    assert barrier.startswith("0/8") and barrier.endswith(" | collision 8 |")
    assert md.index("### Success by policy") < md.index("| barrier | 8 |") < md.index(
        "| nf | 8 |")  # policies in sorted order
    assert "### Success rate, `dropout_probability` (rows) x `position_noise_m` (columns), " \
           "`policy` = nf" in md


# ----------------------------------------------------------------------------- max_runs


def test_max_runs_runs_exactly_that_many_new_runs(tmp_path):
    spec = _spec(tmp_path, TABLE_SPEC.replace("seeds = [0, 1, 2]",
                                              'seeds = [0, 1]\nset = ["duration_s=0.1"]'))
    out = tmp_path / "out"
    cell_major = [r.run_id for r in expand_runs(spec)]  # 4 cells x seeds 0, 1
    # seed by seed: seed 0 of the four cells, then seed 1 (a quick look fills the grid)
    order = cell_major[0::2] + cell_major[1::2]
    rep = run_sweep(spec, out=out, workers=1, progress=False, max_runs=3)
    assert (rep.total, rep.ran, rep.skipped) == (8, 3, 0)
    assert [r["run_id"] for r in read_results(out)] == order[:3]
    rep = run_sweep(spec, out=out, workers=1, progress=False, max_runs=0)
    assert (rep.ran, rep.skipped) == (0, 3) and len(read_results(out)) == 3
    rep = run_sweep(spec, out=out, workers=1, progress=False, max_runs=1)
    assert (rep.ran, rep.skipped) == (1, 3)
    assert [r["run_id"] for r in read_results(out)] == order[:4]
    rep = run_sweep(spec, out=out, workers=1, progress=False, max_runs=100)
    assert (rep.ran, rep.skipped, len(rep.rows)) == (4, 4, 8)
    assert [r["run_id"] for r in read_results(out)] == order
    assert len((out / RESULTS_CSV).read_text().splitlines()) == 9


def test_workers_must_be_a_positive_integer(tmp_path):
    spec = _spec(tmp_path, TABLE_SPEC)
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ScenarioError, match="workers: must be an integer >= 1"):
            run_sweep(spec, out=tmp_path / "o", workers=bad, progress=False)


def test_a_table_of_another_sweep_is_refused(tmp_path):
    out = tmp_path / "out"
    a = _spec(tmp_path, TABLE_SPEC.replace("seeds = [0, 1, 2]",
                                           'seeds = [0]\nset = ["duration_s=0.1"]'))
    run_sweep(a, out=out, workers=1, progress=False, max_runs=1)
    b = _spec(tmp_path, TABLE_SPEC.replace(DROP, "perturbations.sensing.delay_steps")
              .replace("[0.0, 0.3]", "[0, 2]"), name="b.toml")
    with pytest.raises(ScenarioError, match="holds the results of another sweep"):
        run_sweep(b, out=out, workers=1, progress=False)


# ----------------------------------------------------------------------------- random mode


RANDOM_SPEC = """
name = "random"
scenario = "paper"
backend = "kinematic"
seeds = [0]
mode = "random"
samples = {samples}
sample_seed = {seed}

[parameters]
"perturbations.sensing.position_noise_m" = {{range = [0.01, 0.05]}}
"perturbations.motor.torque_limit_scale" = {{log_range = [0.01, 1.0]}}
"perturbations.sensing.delay_steps" = {{int_range = [2, 5]}}
"perturbations.sensing.dropout_mode" = ["hold", "absent"]
"""


def _draws(tmp_path, seed=0, samples=4000):
    spec = _spec(tmp_path, RANDOM_SPEC.format(seed=seed, samples=samples), name=f"r{seed}.toml")
    runs = expand_runs(spec)
    cols = {k: np.array([dict(r.values)[k] for r in runs]) for k in spec.keys}
    return spec, runs, cols


def test_random_mode_draws_from_each_distribution(tmp_path):
    spec, runs, v = _draws(tmp_path)
    assert len(runs) == 4000  # distinct points (continuous draws never repeat)
    noise = v["perturbations.sensing.position_noise_m"].astype(float)
    torque = v["perturbations.motor.torque_limit_scale"].astype(float)
    delay = v["perturbations.sensing.delay_steps"]
    mode = v["perturbations.sensing.dropout_mode"]
    n = len(runs)
    sd = 0.5 / math.sqrt(n)  # of a fraction near 1/2
    # uniform on [0.01, 0.05]: inside, half below the midpoint, a quarter in each quarter
    assert noise.min() >= 0.01 and noise.max() <= 0.05
    assert abs(np.mean(noise < 0.03) - 0.5) < 4 * sd
    assert abs(np.mean(noise < 0.02) - 0.25) < 4 * sd
    # log-uniform on [0.01, 1]: half below the geometric mean 0.1, not the midpoint 0.505
    assert torque.min() >= 0.01 and torque.max() <= 1.0
    assert abs(np.mean(torque < 0.1) - 0.5) < 4 * sd
    assert abs(np.mean(torque < 0.505) - math.log(50.5) / math.log(100)) < 4 * sd
    # integers 2..5, both ends included, each about a quarter
    assert delay.dtype.kind == "i" and set(delay.tolist()) == {2, 3, 4, 5}
    for k in (2, 3, 4, 5):
        assert abs(np.mean(delay == k) - 0.25) < 4 * sd
    # a list: a uniform choice
    assert set(mode.tolist()) == {"hold", "absent"}
    assert abs(np.mean(mode == "hold") - 0.5) < 4 * sd
    # floats are rounded to 6 significant digits (stable override strings and ids)
    for x in np.concatenate([noise[:50], torque[:50]]):
        assert float(f"{x:.6g}") == x
    r = runs[0]
    vals = dict(r.values)
    assert r.overrides == tuple(f"{k}={json.dumps(x) if isinstance(x, str) else repr(x)}"
                                for k, x in vals.items())


def test_random_mode_is_seeded_and_drops_repeated_points(tmp_path):
    _, a, _ = _draws(tmp_path, samples=300)
    _, b, _ = _draws(tmp_path, samples=300)
    _, c, _ = _draws(tmp_path, seed=1, samples=300)
    assert [r.run_id for r in a] == [r.run_id for r in b]
    assert not {r.run_id for r in a} & {r.run_id for r in c}
    few = _spec(tmp_path, """
name = "few"
scenario = "paper"
backend = "kinematic"
seeds = [0, 1]
mode = "random"
samples = 50
[parameters]
"perturbations.sensing.delay_steps" = {int_range = [0, 1]}
""", name="few.toml")
    runs = expand_runs(few)  # 50 draws of 2 points x 2 seeds: 4 distinct runs
    assert sorted((dict(r.values)["perturbations.sensing.delay_steps"], r.seed)
                  for r in runs) == [(0, 0), (0, 1), (1, 0), (1, 1)]


@pytest.mark.parametrize("mode, table, field, message", [
    ("random", "{range = [0.0, 0.1], num = 3}", f"sweep.parameters.{NOISE}.num",
     "only in grid mode"),
    ("grid", "{range = [0.0, 0.1]}", f"sweep.parameters.{NOISE}.num", "missing required field"),
    ("grid", "{int_range = [3, 1]}", f"sweep.parameters.{NOISE}.int_range", "lo <= hi"),
    ("grid", "{range = [0.1, 0.1], num = 2}", f"sweep.parameters.{NOISE}.range", "lo < hi"),
    ("grid", "{range = [0.0, 0.1], num = 0}", f"sweep.parameters.{NOISE}.num", "[1, 10000]"),
    ("grid", "{range = [0.0, 0.1], step = 3}", f"sweep.parameters.{NOISE}.step",
     "unknown field"),
    ("grid", "[0.1, 0.1]", f"sweep.parameters.{NOISE}", "lists a value twice"),
    ("grid", "[]", f"sweep.parameters.{NOISE}", "at least one value"),
])
def test_parameter_tables_are_checked(tmp_path, mode, table, field, message):
    p = tmp_path / "bad.toml"
    p.write_text(f'name = "bad"\nscenario = "paper"\nmode = "{mode}"\n[parameters]\n'
                 f'"{NOISE}" = {table}\n')
    with pytest.raises(ScenarioError) as e:
        load_sweep(p)
    assert e.value.field == field and message in str(e.value)


def test_grid_ranges_are_linspace_and_geomspace_and_int_ranges_inclusive(tmp_path):
    spec = _spec(tmp_path, f"""
name = "g"
scenario = "paper"
[parameters]
"{NOISE}" = {{range = [0.0, 0.1], num = 5}}
"perturbations.motor.torque_limit_scale" = {{log_range = [0.001, 1.0], num = 4}}
"perturbations.sensing.delay_steps" = {{int_range = [1, 3]}}
""")
    p = dict(spec.parameters)
    assert p[NOISE] == (0.0, 0.025, 0.05, 0.075, 0.1)
    assert p["perturbations.motor.torque_limit_scale"] == (0.001, 0.01, 0.1, 1.0)
    assert p["perturbations.sensing.delay_steps"] == (1, 2, 3)
    assert len(expand_runs(spec)) == 5 * 4 * 3
    assert spec.backend == "mujoco" and spec.seeds == (0,) and spec.heatmap == spec.keys[:2]


# ----------------------------------------------------------------------------- spec checks

BASE = {"name": '"v"', "scenario": '"paper"',
        "parameters": f'{{"{NOISE}" = [0.0, 0.05]}}'}


def _load(tmp_path, **fields):
    """Load a spec of BASE with ``fields`` replaced (None removes one); values are TOML."""
    doc = {**BASE, **fields}
    text = "\n".join(f"{k} = {v}" for k, v in doc.items() if v is not None
                     and k not in ("parameters", "summary"))
    for table in ("parameters", "summary"):
        if doc.get(table) is not None:
            text += f"\n{table} = {doc[table]}"
    p = tmp_path / "v.toml"
    p.write_text(text + "\n")
    return load_sweep(p)


@pytest.mark.parametrize("fields, field, message", [
    ({"colour": "1"}, "sweep.colour", "unknown field"),
    ({"name": None}, "sweep.name", "missing required field"),
    ({"name": '""'}, "sweep.name", "missing required field"),
    ({"name": "3"}, "sweep.name", "missing required field"),
    ({"scenario": '""'}, "sweep.scenario", "missing required field"),
    ({"scenario": '"no_such_scenario"'}, "sweep.scenario", "neither a shipped scenario"),
    ({"backend": '"physx"'}, "sweep.backend", "must be one of kinematic, mujoco"),
    ({"set": '"duration_s=1"'}, "sweep.set", "key=value"),
    ({"set": '["duration_s"]'}, "sweep.set", "key=value"),
    ({"set": '[3]'}, "sweep.set", "key=value"),
    ({"seeds": "[]"}, "sweep.seeds", "non-empty list of integers"),
    ({"seeds": "3"}, "sweep.seeds", "non-empty list of integers"),
    ({"seeds": "[0, 1.5]"}, "sweep.seeds", "must be a list of integers"),
    ({"seeds": "[true]"}, "sweep.seeds", "must be a list of integers"),
    ({"seeds": "[2, 2]"}, "sweep.seeds", "lists a seed twice"),
    ({"seeds": "{start = 0, stop = 3}"}, "sweep.seeds.stop", "unknown field"),
    ({"seeds": "{start = -1, count = 2}"}, "sweep.seeds.start", "[0, 2147483647]"),
    ({"seeds": "{start = 0, count = 0}"}, "sweep.seeds.count", "[1, 100000]"),
    ({"seeds": "{start = 0, count = true}"}, "sweep.seeds.count", "[1, 100000]"),
    ({"mode": '"sobol"'}, "sweep.mode", "must be one of grid, random"),
    ({"samples": "0"}, "sweep.samples", "[1, 100000]"),
    ({"samples": "100001"}, "sweep.samples", "[1, 100000]"),
    ({"sample_seed": "-1"}, "sweep.sample_seed", "[0, 9223372036854775807]"),
    ({"parameters": "{}"}, "sweep.parameters", "at least one"),
    ({"parameters": '{"policy" = ["nf", "bogus"]}'}, "sweep.parameters.policy",
     "must list policy names"),
    ({"parameters": '{"policy" = []}'}, "sweep.parameters.policy", "must list policy names"),
    ({"parameters": '{"policy" = "nf"}'}, "sweep.parameters.policy", "must list policy names"),
    ({"parameters": '{"policy" = ["nf", "nf"]}'}, "sweep.parameters.policy",
     "lists a value twice"),
    ({"parameters": f'{{"{NOISE}" = [[0.1]]}}'}, f"sweep.parameters.{NOISE}",
     "values must be numbers"),
    ({"parameters": f'{{"{NOISE}" = [{{a = 1}}]}}'}, f"sweep.parameters.{NOISE}",
     "values must be numbers"),
    ({"parameters": f'{{"{NOISE}" = [1, 1]}}'}, f"sweep.parameters.{NOISE}",
     "lists a value twice"),
    ({"parameters": f'{{"{NOISE}" = 0.1}}'}, f"sweep.parameters.{NOISE}",
     "must be a list of values or a"),
    ({"parameters": f'{{"{NOISE}" = {{range = [0, 1], log_range = [1, 2], num = 2}}}}'},
     f"sweep.parameters.{NOISE}", "exactly one of range, log_range, int_range"),
    ({"parameters": f'{{"{NOISE}" = {{num = 2}}}}'}, f"sweep.parameters.{NOISE}",
     "exactly one of"),
    ({"parameters": f'{{"{NOISE}" = {{int_range = [0, 1.5]}}}}'},
     f"sweep.parameters.{NOISE}.int_range", "integers with lo <= hi"),
    ({"parameters": f'{{"{NOISE}" = {{int_range = [0]}}}}'},
     f"sweep.parameters.{NOISE}.int_range", "integers with lo <= hi"),
    ({"parameters": f'{{"{NOISE}" = {{int_range = 3}}}}'},
     f"sweep.parameters.{NOISE}.int_range", "integers with lo <= hi"),
    ({"parameters": f'{{"{NOISE}" = {{int_range = [true, 2]}}}}'},
     f"sweep.parameters.{NOISE}.int_range", "integers with lo <= hi"),
    ({"parameters": f'{{"{NOISE}" = {{range = [0, 1, 2], num = 2}}}}'},
     f"sweep.parameters.{NOISE}.range", "two numbers"),
    ({"parameters": f'{{"{NOISE}" = {{range = [0, "1"], num = 2}}}}'},
     f"sweep.parameters.{NOISE}.range", "two numbers"),
    ({"parameters": f'{{"{NOISE}" = {{range = [false, 1], num = 2}}}}'},
     f"sweep.parameters.{NOISE}.range", "two numbers"),
    ({"parameters": f'{{"{NOISE}" = {{range = 1, num = 2}}}}'},
     f"sweep.parameters.{NOISE}.range", "two numbers"),
    ({"parameters": f'{{"{NOISE}" = {{range = [0, inf], num = 2}}}}'},
     f"sweep.parameters.{NOISE}.range", "finite with lo < hi"),
    ({"parameters": f'{{"{NOISE}" = {{range = [nan, 1], num = 2}}}}'},
     f"sweep.parameters.{NOISE}.range", "finite with lo < hi"),
    ({"parameters": f'{{"{NOISE}" = {{range = [2, 1], num = 2}}}}'},
     f"sweep.parameters.{NOISE}.range", "finite with lo < hi"),
    ({"parameters": f'{{"{NOISE}" = {{log_range = [-1, 1], num = 2}}}}'},
     f"sweep.parameters.{NOISE}.log_range", "> 0 for a log range"),
    ({"parameters": f'{{"{NOISE}" = {{range = [0, 1], num = 10001}}}}'},
     f"sweep.parameters.{NOISE}.num", "[1, 10000]"),
    ({"parameters": f'{{"{NOISE}" = {{range = [0, 1], num = 1.5}}}}'},
     f"sweep.parameters.{NOISE}.num", "[1, 10000]"),
    ({"summary": "3"}, "sweep.summary", "must be a table"),
    ({"summary": "{colour = 1}"}, "sweep.summary.colour", "unknown field"),
    ({"summary": '{heatmap = ["nope", "nope2"]}'}, "sweep.summary.heatmap",
     "must list two parameter keys"),
    ({"summary": f'{{heatmap = ["{NOISE}", "{NOISE}", "{NOISE}"]}}'},
     "sweep.summary.heatmap", "must list two parameter keys"),
    ({"summary": '{heatmap = "x"}'}, "sweep.summary.heatmap", "must list two"),
    ({"summary": '{facet = "nope"}'}, "sweep.summary.facet", "must be a parameter key"),
    ({"summary": '{metrics = ["nope"]}'}, "sweep.summary.metrics", "unknown metric ['nope']"),
    ({"summary": '{metrics = "max_edge_length_m"}'}, "sweep.summary.metrics",
     "unknown metric []"),
])
def test_spec_checks_name_the_field(tmp_path, fields, field, message):
    with pytest.raises(ScenarioError) as e:
        _load(tmp_path, **fields)
    assert e.value.field == field
    assert message in str(e.value), str(e.value)


def test_spec_defaults_and_accepted_forms(tmp_path):
    spec = _load(tmp_path)
    assert (spec.backend, spec.fixed, spec.seeds, spec.mode, spec.samples) == (
        "mujoco", (), (0,), "grid", 1)
    assert spec.sample_seed == 0 and spec.description == "" and spec.facet is None
    assert spec.heatmap == (NOISE,) and spec.metrics == (
        "time_to_rendezvous_s", "final_max_distance_to_goal_m", "max_edge_length_m",
        "slip_p95_abs", "torque_saturation_fraction", "tracking_v_rms_mps")
    assert spec.keys == (NOISE,) and spec.source == str(tmp_path / "v.toml")
    spec = _load(tmp_path, seeds="{start = 5, count = 3}", backend='"kinematic"',
                 description='"d"', set='["duration_s=1.0"]', samples="100000",
                 sample_seed="9223372036854775807")
    assert spec.seeds == (5, 6, 7) and spec.description == "d"
    assert spec.fixed == ("duration_s=1.0",) and spec.backend == "kinematic"
    assert _load(tmp_path, seeds="{count = 2}").seeds == (0, 1)
    assert _load(tmp_path, seeds="{start = 4}").seeds == (4,)
    assert _load(tmp_path, seeds="{start = 2147483647, count = 1}").seeds == (2147483647,)
    assert _load(tmp_path, summary='{heatmap = []}').heatmap == ()
    two = _load(tmp_path, parameters=f'{{"{NOISE}" = [0.0], "{DROP}" = [0.1], '
                                     '"perturbations.sensing.delay_steps" = [0, 1]}')
    assert two.heatmap == (NOISE, DROP)  # the first two parameters
    assert _load(tmp_path, parameters=f'{{"{NOISE}" = {{range = [0, 1], num = 10000}}}}') \
        .parameters[0][1][-1] == 1.0
    assert dict(_load(tmp_path, parameters='{"policy" = ["barrier", "nf"]}').parameters) == {
        "policy": ("barrier", "nf")}
    rnd = _load(tmp_path, mode='"random"', samples="7",
                parameters=f'{{"{NOISE}" = {{log_range = [0.5, 2.0]}}, '
                           f'"{DROP}" = {{int_range = [1, 3]}}}}')
    assert dict(rnd.parameters) == {NOISE: {"log_range": (0.5, 2.0)},
                                    DROP: {"int_range": (1, 3)}}
    assert len(expand_runs(rnd)) <= 7
    # 1 and 1.0 are different override values (written "1" and "1.0")
    assert dict(_load(tmp_path, parameters=f'{{"{NOISE}" = [1, 1.0]}}').parameters)[NOISE] \
        == (1, 1.0)


def test_the_number_of_runs_is_limited(tmp_path, monkeypatch):
    import rendezvous.lab.sweep as sweep
    import rendezvous.lab.sweep_size as sweep_size

    monkeypatch.setattr(sweep, "_MAX_RUNS", 12)  # (100000: too many to expand in a test)
    monkeypatch.setattr(sweep_size, "MAX_JOBS", 12)  # counted before any run is listed
    grid = f'{{"{NOISE}" = [0.0, 0.1, 0.2], "{DROP}" = [0.0, 0.5]}}'
    assert len(expand_runs(_load(tmp_path, parameters=grid, seeds="[0, 1]"))) == 12
    with pytest.raises(ScenarioError, match=r"sweep.parameters: 3 x 2 values x 3 seeds = 18 "
                                            r"runs; at most 12"):
        _load(tmp_path, parameters=grid, seeds="[0, 1, 2]")
    with pytest.raises(ScenarioError, match=r"sweep.samples: must be an integer in \[1, 12\]"):
        _load(tmp_path, samples="13")


def test_spec_scenario_paths_are_relative_to_the_spec(tmp_path):
    (tmp_path / "sub").mkdir()
    scen = tmp_path / "sub" / "mine.toml"
    from rendezvous.scenario.files import shipped_scenarios

    scen.write_text(Path(shipped_scenarios()["paper"]).read_text())
    spec = _load(tmp_path, scenario='"sub/mine.toml"')
    assert spec.scenario == str(scen.resolve())
    # run ids name the scenario file, not its folder: the same sweep elsewhere has the
    # same ids; a shipped name is used as it is
    runs = expand_runs(spec)
    assert runs[0].run_id == expand_runs(_load(tmp_path, scenario=f'"{scen}"'))[0].run_id
    assert runs[0].run_id != expand_runs(_load(tmp_path))[0].run_id
    with pytest.raises(ScenarioError, match="neither a shipped scenario"):
        _load(tmp_path, scenario='"mine.toml"')  # not next to the spec
    with pytest.raises(ScenarioError, match="not valid TOML"):
        p = tmp_path / "broken.toml"
        p.write_text("name = ")
        load_sweep(p)


def test_run_ids_hash_every_input():
    from rendezvous.lab.sweep import run_id

    base = dict(scenario="paper", backend="mujoco", overrides=["a=1", "b=2"], seed=0,
                inputs="d0")
    ids = {run_id(**base),
           run_id(**(base | {"inputs": "d1"})),  # the scenario's content, the result version
           run_id(**(base | {"scenario": "paper-tree"})),
           run_id(**(base | {"backend": "kinematic"})),
           run_id(**(base | {"overrides": ["b=2", "a=1"]})),  # order matters
           run_id(**(base | {"overrides": ["a=1"]})),
           run_id(**(base | {"seed": 1})),
           run_id(**base, policy="nf"),  # naming the policy changes the id
           run_id(**base, policy="barrier")}
    assert len(ids) == 9 and all(len(i) == 16 and int(i, 16) >= 0 for i in ids)
    assert run_id(**base) == run_id(**base, policy=None)  # ids of sweeps without policies
    # the id is sha256 of the sorted JSON document (stable across versions)
    import hashlib

    doc = json.dumps({"scenario": "paper", "backend": "mujoco", "overrides": ["a=1", "b=2"],
                      "seed": 0, "inputs": "d0"}, sort_keys=True)
    assert run_id(**base) == hashlib.sha256(doc.encode()).hexdigest()[:16]
    doc = json.dumps({"scenario": "paper", "backend": "mujoco", "overrides": ["a=1", "b=2"],
                      "seed": 0, "inputs": "d0", "policy": "barrier", "init": "behind"},
                     sort_keys=True)  # a sweep over policies and layouts names both
    assert run_id(**base, policy="barrier", init="behind") == \
        hashlib.sha256(doc.encode()).hexdigest()[:16]


def test_override_literals():
    from rendezvous.lab.sweep import _literal

    assert [_literal(v) for v in (True, False, 3, -2, 0.1, 1e-7, "hold", 'a"b')] == [
        "true", "false", "3", "-2", "0.1", "1e-07", '"hold"', '"a\\"b"']
    with pytest.raises(TypeError, match="cannot write list"):
        _literal([1])


def test_grid_runs_are_every_combination_in_file_order(tmp_path):
    spec = _load(tmp_path, seeds="[3, 4]", set='["duration_s=1.0"]',
                 parameters=f'{{"{NOISE}" = [0.0, 0.05], "perturbations.sensing.dropout_mode"'
                            ' = ["hold", "absent"], "policy" = ["nf", "barrier"]}')
    runs = expand_runs(spec)
    assert len(runs) == 16
    assert [(dict(r.values)[NOISE], dict(r.values)["perturbations.sensing.dropout_mode"],
             r.policy, r.seed) for r in runs[:6]] == [
        (0.0, "hold", "nf", 3), (0.0, "hold", "nf", 4), (0.0, "hold", "barrier", 3),
        (0.0, "hold", "barrier", 4), (0.0, "absent", "nf", 3), (0.0, "absent", "nf", 4)]
    assert runs[0].overrides == ("duration_s=1.0", f"{NOISE}=0.0",
                                 'perturbations.sensing.dropout_mode="hold"')
    assert columns(spec)[:7] == ["run_id", "seed", NOISE, "perturbations.sensing.dropout_mode",
                                 "policy", "status", "message"]
    assert columns(spec)[7:] == ["success", *METRIC_KEYS, *DIAGNOSTIC_KEYS, "effort_torque_sq",
                                 "max_tilt_rad", "tip_overs", "first_tip_over_time_s"]
    plain = expand_runs(_load(tmp_path))
    assert {r.policy for r in plain} == {"nf"}


# ----------------------------------------------------------------------------- the table


def test_a_figure_the_driver_refuses_is_an_invalid_row():
    """The scenario accepts kp = 100 N m s/rad, the motor driver refuses it (the sampled
    wheel loop would diverge): the combination is invalid, not a fault."""
    row = run_one(dict(_task(["duration_s=0.2", "robot.kp_nm_per_radps=100.0"]),
                       backend="mujoco"))
    assert row["status"] == "invalid" and "ring or diverge" in row["message"]
    assert row["success"] is False and "converged" not in row


def test_each_row_runs_its_policy_and_keeps_its_run_directory(tmp_path):
    nf = run_one(_task(["duration_s=1.0"], run_dir=str(tmp_path / "nf")))
    cons = run_one(dict(_task(["duration_s=1.0"], run_dir=str(tmp_path / "c")),
                        policy="consensus"))
    assert nf["status"] == cons["status"] == "ok"
    assert nf["final_mean_distance_to_goal_m"] != cons["final_mean_distance_to_goal_m"]
    info = json.loads((tmp_path / "c" / "run.json").read_text())
    assert info["policy"] == "consensus" and info["backend"] == "kinematic"
    assert json.loads((tmp_path / "nf" / "run.json").read_text())["policy"] == "nf"
    assert not (tmp_path / "c" / "model.xml").exists()  # the kinematic backend has none


def test_reading_a_table_drops_a_cut_line_repairs_it_and_keeps_first_rows(tmp_path):
    from rendezvous.errors import RendezvousError

    path = tmp_path / RESULTS_JSONL
    rows = [{"run_id": "a", "v": 1}, {"run_id": "b", "v": 2}, {"run_id": "a", "v": 3}]
    good = "".join(json.dumps(r) + "\n" for r in rows)
    path.write_text(good + '{"run_id": "c", "v"')
    assert read_results(tmp_path) == [rows[2], rows[1]]  # a repeated id: its last row
    assert path.read_text().endswith('"v"')  # reading alone does not touch the file
    assert read_results(tmp_path, repair=True) == [rows[2], rows[1]]
    assert path.read_text() == good
    path.write_text(good + "not json\n")  # a complete last line that does not parse
    assert read_results(tmp_path) == [rows[2], rows[1]]
    path.write_text('{"run_id": "a"}\nnot json\n{"run_id": "b"}\n')
    with pytest.raises(RendezvousError, match="line 2 is not valid JSON"):
        read_results(tmp_path)
    assert read_results(tmp_path / "nowhere") == []


def test_the_table_files_and_a_resumed_progress_bar(tmp_path, capsys, monkeypatch):
    import csv
    import os
    import stat
    import sys

    spec = _spec(tmp_path, TABLE_SPEC.replace("seeds = [0, 1, 2]",
                                              'seeds = [0, 1]\nset = ["duration_s=0.1"]'))
    out = tmp_path / "out"
    run_sweep(spec, out=out, workers=1, progress=False, max_runs=5)
    from rendezvous.lab.inputs import sweep_inputs

    meta = json.loads((out / "sweep.json").read_text())
    assert meta == {"name": "table", "scenario": "paper", "backend": "kinematic",
                    "columns": columns(spec),
                    "inputs": sweep_inputs("paper", "kinematic").as_meta()}
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE((out / RESULTS_JSONL).stat().st_mode) == 0o644 & ~umask
    (out / RESULTS_CSV).unlink()  # rebuilt from the JSON lines at the next start
    capsys.readouterr()
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)  # a terminal: the tqdm bar
    rep = run_sweep(spec, out=out, workers=1, progress=True, max_runs=1)
    err = capsys.readouterr().err
    assert "table [1 CPUs]:" in err and "5/8" in err and "6/8" in err and "run" in err
    assert rep.wall_s > 0.0 and len(rep.rows) == 6
    with open(out / RESULTS_CSV, newline="") as f:
        table = list(csv.reader(f))
    assert table[0] == columns(spec) and len(table) == 7
    by_id = {r["run_id"]: r for r in read_results(out)}
    for line in table[1:]:
        row = by_id[line[0]]
        for col, text in zip(table[0], line, strict=True):
            value = row.get(col)
            assert text == ("" if value is None else str(value)), col
    assert "" in table[1]  # null metrics are empty cells
    other = _spec(tmp_path, TABLE_SPEC.replace('backend = "kinematic"', 'backend = "mujoco"'),
                  name="m.toml")
    with pytest.raises(ScenarioError, match="holds the results of another sweep"):
        run_sweep(other, out=out, workers=1, progress=False)  # same columns, other backend


def test_spec_as_plain_data_and_shipped_sweeps():
    from rendezvous.lab.sweep import shipped_sweeps, spec_as_dict

    ships = shipped_sweeps()
    assert set(ships) >= {"slip_vs_torque", "sensing_faults", "beyond_paper",
                          "beyond_paper_ablation"}
    assert all(p.suffix == ".toml" and p.is_file() for p in ships.values())
    import rendezvous.cli as cli

    sub = next(a for a in cli.build_parser()._actions if a.dest == "command" or
               getattr(a, "choices", None) and "sweep" in (a.choices or {}))
    sweep_help = next(a.help for a in sub.choices["sweep"]._actions if a.dest == "spec")
    for name in ships:  # the --help text names every shipped sweep
        assert name in sweep_help
    d = spec_as_dict(load_sweep("sensing_faults"))
    assert d["name"] == "sensing_faults" and d["backend"] == "mujoco"
    assert json.loads(json.dumps(d))["seeds"] == list(range(20))


def test_the_heatmap_figure_colours_each_cell_by_its_success_rate(tmp_path):
    """Read the PNG back: the 100 % cell (noise 0, dropout 0: bottom left, rows from the
    smallest dropout up) is green, the two 0 % cells (dropout 0.3: the top row) are red."""
    import imageio.v3 as iio

    spec = _spec(tmp_path, TABLE_SPEC)
    out = tmp_path / "out"
    _write_table(spec, out, TABLE)
    summarize(spec, out)
    img = iio.imread(out / "heatmap_success.png")[..., :3].astype(int)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    green = (g > 90) & (r < 40) & (b < 90)  # RdYlGn at 1: (0, 104, 55)
    red = (r > 140) & (g < 30) & (b < 60)  # RdYlGn at 0: (165, 0, 38)
    assert green.sum() > 500 and red.sum() > 1000  # two red cells, one green
    gy, gx = np.argwhere(green).mean(axis=0)
    ry, rx = np.argwhere(red).mean(axis=0)
    assert gy > ry + 20  # green below red (image rows grow downwards)
    red_cols = np.argwhere(red)[:, 1]
    assert red_cols.min() < gx < red_cols.max()  # the red row spans both columns


def test_summary_header_timings_and_media_copies(tmp_path):
    from rendezvous.lab.sweep import SweepReport

    spec = _spec(tmp_path, TABLE_SPEC.replace('backend = "kinematic"',
                                              'backend = "kinematic"\nset = ["duration_s=1.0"]\n'
                                              'description = "what it asks"'))
    out = tmp_path / "out"
    _write_table(spec, out, TABLE)
    rep = SweepReport(total=12, skipped=8, ran=4, wall_s=10.0, rows=[])
    path = summarize(spec, out, report=rep, media_prefix=tmp_path / "media" / "t")
    assert path == out / "summary.md"
    md = path.read_text()
    lines = md.splitlines()
    # the title says what the runs used (the spec's description may say otherwise)
    assert lines[:4] == ["# Sweep `table` (kinematic, 1 s runs)", "",
                         "The spec's description: what it asks", ""]
    assert _line(md, "- scenario: ") == "`paper`, backend: `kinematic`, duration: 1 s"
    assert _line(md, "- fixed overrides: ") == "`duration_s=1.0`"
    assert _line(md, "- parameters (grid): ") == (
        f"`{NOISE}` in ['0', '0.05']; `{DROP}` in ['0', '0.3']")
    assert _line(md, "- seeds: ").startswith("[0, 1, 2]")
    assert _line(md, "- runs in the table: ") == "11 of 12"  # the error row is retried
    assert _line(md, "- this call: ") == "4 runs in 10.0 s wall (2.50 s per run)"
    assert "### Metric distributions" in lines
    assert _line(md, "| metric | n | median").endswith("| p10 | p90 | min | max |")
    assert lines[-3:] == ["![heatmap_success.png](heatmap_success.png)",
                          "![distributions.png](distributions.png)", ""]
    for name in ("t_heatmap.png", "t_distributions.png"):
        assert (tmp_path / "media" / name).stat().st_size > 1000, name
    assert (out / "summary.json").read_text().endswith("}\n")
    summarize(spec, out, report=SweepReport(total=12, skipped=12, ran=0, wall_s=0.0, rows=[]))
    assert "- this call:" not in (out / "summary.md").read_text()
    plain = _spec(tmp_path, TABLE_SPEC, name="plain.toml")
    summarize(plain, out)
    assert _line((out / "summary.md").read_text(), "- fixed overrides: ") == "none"


def test_run_sweep_defaults_nested_folders_and_a_repaired_table(tmp_path, capsys,
                                                                 monkeypatch):
    """Defaults: a progress bar, no run directories kept; the results folder may be
    nested; a table whose last line a kill cut is repaired before new rows follow."""
    import sys

    spec = _spec(tmp_path, TABLE_SPEC.replace("seeds = [0, 1, 2]",
                                              'seeds = [0]\nset = ["duration_s=0.1"]'))
    out = tmp_path / "a" / "b" / "out"
    capsys.readouterr()
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)  # a terminal: the tqdm bar
    run_sweep(spec, out=out, workers=1, max_runs=2)
    assert "table" in capsys.readouterr().err  # the bar
    assert not (out / "runs").exists()
    with open(out / RESULTS_JSONL, "ab") as f:
        f.write(b'{"run_id": "cut", "se')
    rep = run_sweep(spec, out=out, workers=1, progress=False)
    assert (rep.ran, rep.skipped) == (2, 2)
    lines = (out / RESULTS_JSONL).read_bytes().splitlines()
    assert len(lines) == 4 and all(json.loads(x)["run_id"] != "cut" for x in lines)
    assert b"\r" not in (out / RESULTS_CSV).read_bytes()  # one line ending, as the JSON lines


def test_a_refused_argument_leaves_nothing_behind(tmp_path):
    spec = _spec(tmp_path, TABLE_SPEC)
    out = tmp_path / "never"
    for bad in (0, 2.0, False):
        with pytest.raises(ScenarioError, match="workers: must be an integer >= 1"):
            run_sweep(spec, out=out, workers=bad, progress=False)
        assert not out.exists()


def test_bookkeeping_details_against_hand_worked_answers(tmp_path):
    """The policy enters the hashed document under "policy"; a spec with flip seeds has
    the three flip columns last; a cell's most frequent first broken guarantee wins over
    the order (ties only go by the order); parameter values sort numbers before text."""
    import dataclasses
    import hashlib

    from rendezvous.lab.summary import _cell_table, _values_of
    from rendezvous.lab.sweep import run_id

    doc = json.dumps({"scenario": "paper", "backend": "kinematic", "overrides": ["a=1"],
                      "seed": 3, "inputs": "d", "policy": "barrier"}, sort_keys=True)
    assert run_id(scenario="paper", backend="kinematic", overrides=["a=1"], seed=3, inputs="d",
                  policy="barrier") == hashlib.sha256(doc.encode()).hexdigest()[:16]
    spec = _spec(tmp_path, 'name = "f"\nscenario = "paper"\nbackend = "kinematic"\n'
                           'seeds = [0]\n[parameters]\n"gains.k_v" = [3.0]\n')
    flip = dataclasses.replace(spec, flip_seeds=1)
    assert columns(flip) == columns(spec) + ["success_shifted", "success_reference",
                                             "outcome_flipped"]
    assert "success_shifted" not in columns(spec)
    rows = [dict(x=1, y=2, status="ok", success=False, first_broken_guarantee=g)
            for g in ("convergence", "convergence", "connectivity")]
    assert _cell_table(rows, "x", "y") == {(1, 2): (0.0, 3, "convergence")}
    tie = rows[1:] + [dict(x=1, y=2, status="fault", success=False)]
    assert _cell_table(tie, "x", "y") == {(1, 2): (0.0, 3, "connectivity")}
    assert _values_of([{"k": "b"}, {"k": 2}, {"j": 0}, {"k": 1.5}, {"k": "a"}, {"k": 2}],
                      "k") == [1.5, 2, "a", "b"]


def test_a_lost_run_is_an_error_row_with_its_values_and_no_metrics():
    from rendezvous.lab.sweep import lost_row

    task = _task(["gains.k_v=2.0"], seed=7, values=[("gains.k_v", 2.0), ("policy", "nf")])
    assert lost_row(task, "worker died twice") == {
        "run_id": "r", "seed": 7, "gains.k_v": 2.0, "policy": "nf", "status": "error",
        "message": "worker died twice", "success": False}


def test_read_table_reports_rows_whether_to_compact_and_the_end_of_the_good_lines(tmp_path):
    """(rows, dirty, offset after the last complete line) of hand-written tables."""
    from rendezvous.lab.table import TableError, read_table

    path = tmp_path / RESULTS_JSONL
    assert read_table(tmp_path) == ([], False, 0)  # no table yet
    a, b = '{"run_id": "a", "x": 1}\n', '{"run_id": "b", "x": 2}\n'
    path.write_text(a + b)
    assert read_table(tmp_path) == ([{"run_id": "a", "x": 1}, {"run_id": "b", "x": 2}],
                                    False, len(a + b))
    path.write_text('{"run_id": "a"')  # only a cut line
    assert read_table(tmp_path) == ([], True, 0)
    path.write_text(a + '{"run_id": "b", "x\n')  # a last line that ends but does not parse
    assert read_table(tmp_path) == ([{"run_id": "a", "x": 1}], True, len(a))
    a2 = '{"run_id": "a", "x": 3}\n'
    path.write_text(a + b + a2)  # a retried run: its last line is its row
    assert read_table(tmp_path) == ([{"run_id": "a", "x": 3}, {"run_id": "b", "x": 2}],
                                    True, len(a + b + a2))
    for bad in ("[1, 2]\n", '{"x": 1}\n', '{"run_id": 3}\n'):
        path.write_text(bad + a)
        with pytest.raises(TableError, match="line 1 is not a row"):
            read_table(tmp_path)


def test_metric_distributions_of_flags_and_integers():
    """A flag metric (converged) counts as 0 / 1, an integer one as its floats."""
    from rendezvous.lab.summary import _stats

    st = _stats([True, False, True, None])
    assert {k: st[k] for k in ("n", "median", "p10", "p90", "min", "max")} == {
        "n": 3, "median": 1.0, "p10": 0.2, "p90": 1.0, "min": 0.0, "max": 1.0}
    st = _stats([4, None, 1, 3, 2])
    assert (st["n"], st["median"], st["min"], st["max"]) == (4, 2.5, 1.0, 4.0)
    assert _stats([None, None]) is None


def test_expand_runs_ids_seeds_and_a_scenario_file(tmp_path):
    """Each run's id is run_id of (scenario, backend, fixed overrides + the point's,
    seed), computed here by hand; seeds= replaces the spec's (a repeated seed is one run,
    the seeds after it still run); a scenario file is named by its file name."""
    import shutil

    from rendezvous.lab.inputs import sweep_inputs
    from rendezvous.lab.sweep import run_id
    from rendezvous.scenario import shipped_scenarios

    paper = sweep_inputs("paper", "kinematic").digest

    spec = _spec(tmp_path, 'name = "e"\nscenario = "paper"\nbackend = "kinematic"\n'
                           'set = ["duration_s=2.0"]\nseeds = [0, 1]\n'
                           '[parameters]\n"gains.k_v" = [3.0, 4.0]\n')
    runs = expand_runs(spec)
    want = [(run_id(scenario="paper", backend="kinematic",
                    overrides=["duration_s=2.0", f"gains.k_v={kv}"], seed=s, inputs=paper), s)
            for kv in ("3.0", "4.0") for s in (0, 1)]
    assert [(r.run_id, r.seed) for r in runs] == want
    assert [r.overrides for r in runs] == [("duration_s=2.0", "gains.k_v=3.0")] * 2 + [
        ("duration_s=2.0", "gains.k_v=4.0")] * 2
    assert [(r.seed, dict(r.values)["gains.k_v"]) for r in expand_runs(spec, seeds=[5, 5, 6])
            ] == [(5, 3.0), (6, 3.0), (5, 4.0), (6, 4.0)]
    assert {(r.policy, r.init) for r in runs} == {("nf", "scenario")}  # neither is a parameter
    mj = _spec(tmp_path, 'name = "m"\nscenario = "paper"\nbackend = "mujoco"\nseeds = [0]\n'
                         '[parameters]\n"gains.k_v" = [3.0]\n', name="m.toml")
    assert [r.run_id for r in expand_runs(mj)] == [  # the MuJoCo models are inputs too
        run_id(scenario="paper", backend="mujoco", overrides=["gains.k_v=3.0"], seed=0,
               inputs=sweep_inputs("paper", "mujoco").digest)]
    assert sweep_inputs("paper", "mujoco").digest != paper
    layouts = _spec(tmp_path, 'name = "g"\nscenario = "paper"\nbackend = "kinematic"\n'
                              'seeds = [0]\n[parameters]\ninit = ["behind", "anywhere"]\n',
                    name="g.toml")
    assert [(r.init, r.run_id) for r in expand_runs(layouts)] == [
        (lay, run_id(scenario="paper", backend="kinematic", overrides=[], seed=0,
                     inputs=paper, init=lay)) for lay in ("behind", "anywhere")]
    shutil.copy(shipped_scenarios()["paper"], tmp_path / "mine.toml")
    own = _spec(tmp_path, 'name = "f"\nscenario = "mine.toml"\nbackend = "kinematic"\n'
                          'seeds = [0]\n[parameters]\n"gains.k_v" = [3.0]\n', name="f.toml")
    assert Path(own.scenario).is_absolute()
    assert [r.run_id for r in expand_runs(own)] == [
        run_id(scenario="mine.toml", backend="kinematic", overrides=["gains.k_v=3.0"],
               seed=0, inputs=paper)]  # the same content: the same inputs


def test_rewrite_table_writes_both_files_by_default_and_the_csv_alone_on_request(tmp_path):
    from rendezvous.lab.table import open_sweep_folder, read_table, rewrite_table

    tmp_path = open_sweep_folder(tmp_path / "t")  # a sweep folder of rendezvous's
    rows = [{"run_id": "a", "seed": 0, "x": None}, {"run_id": "b", "seed": 1, "x": 2.5}]
    rewrite_table(tmp_path, rows, ["run_id", "seed", "x"])
    assert (tmp_path / RESULTS_CSV).read_text() == "run_id,seed,x\na,0,\nb,1,2.5\n"
    assert read_table(tmp_path)[0] == rows
    rewrite_table(tmp_path, rows[::-1], ["run_id", "seed", "x"])  # the record exists now
    assert read_table(tmp_path)[0] == rows[::-1]  # and is rewritten too by default
    rewrite_table(tmp_path, rows[:1], ["run_id", "x"], jsonl=False)
    assert (tmp_path / RESULTS_CSV).read_text() == "run_id,x\na,\n"
    assert read_table(tmp_path)[0] == rows[::-1]  # the record is left alone
    # both are listed as tables that grow: lines appended later keep the folder ours
    from rendezvous.run.manifest import check_owned

    for name, line in ((RESULTS_JSONL, '{"run_id": "c", "seed": 2, "x": 1.0}\n'),
                       (RESULTS_CSV, "c,1.0\n")):
        with open(tmp_path / name, "a") as f:
            f.write(line)
    assert check_owned(tmp_path, ("sweep",)) is not None


def test_read_table_checks_each_row_against_the_columns_of_sweep_json(tmp_path):
    """Where sweep.json gives the table's columns, a complete row that does not fit them is
    refused naming its line and what is wrong; without sweep.json any row is taken."""
    from rendezvous.lab.table import TableError, read_table

    good = {"run_id": "0123456789abcdef", "seed": 3, "status": "error", "message": "m",
            "success": False, "x": 1.5}
    bad = dict(good, run_id="fedcba9876543210", seed="3")
    (tmp_path / RESULTS_JSONL).write_text(json.dumps(good) + "\n" + json.dumps(bad) + "\n")
    assert [r["seed"] for r in read_table(tmp_path)[0]] == [3, "3"]  # no sweep.json
    (tmp_path / "sweep.json").write_text(json.dumps({"columns": list(good)}))
    with pytest.raises(TableError, match=r"line 2 is not a valid row of this table \(seed "
                                         r"must be an integer, got '3'\)"):
        read_table(tmp_path)

