"""Intervals of reported rates and medians, against published values."""

import math

import numpy as np
import pytest

from rendezvous.core.stats import (
    clopper_pearson_interval,
    format_rate,
    median_interval,
    wilson_interval,
)

# 95 % intervals for 0/10, 5/10, 10/10: Wilson (score) and Clopper-Pearson (exact),
# as tabulated by Newcombe, "Two-sided confidence intervals for the single
# proportion", Statistics in Medicine 17 (1998), Table I (methods 3 and 5), and
# by R's binom.test / prop.test(correct = FALSE).
PUBLISHED = {
    (0, 10): ((0.0, 0.2775), (0.0, 0.3085)),
    (5, 10): ((0.2366, 0.7634), (0.1871, 0.8129)),
    (10, 10): ((0.7225, 1.0), (0.6915, 1.0)),
    (81, 263): ((0.2553, 0.3662), (0.2527, 0.3676)),  # Newcombe's example 81/263
}


@pytest.mark.parametrize("counts", sorted(PUBLISHED))
def test_wilson_and_clopper_pearson_match_published_values(counts):
    wilson, exact = PUBLISHED[counts]
    np.testing.assert_allclose(wilson_interval(*counts), wilson, atol=6e-5)
    np.testing.assert_allclose(clopper_pearson_interval(*counts), exact, atol=6e-5)


def test_wilson_covers_at_about_the_nominal_rate():
    """Coverage over p for n = 20, computed exactly from the binomial distribution."""
    from scipy.stats import binom

    n = 20
    covers = []
    for p in np.linspace(0.05, 0.95, 19):
        pk = binom.pmf(np.arange(n + 1), n, p)
        inside = [lo <= p <= hi for lo, hi in (wilson_interval(k, n) for k in range(n + 1))]
        covers.append(float(np.sum(pk[inside])))
    assert 0.93 < np.mean(covers) < 0.97  # Wilson: close to 95 % on average
    assert min(covers) > 0.85


def test_bad_counts_are_refused():
    for k, n in ((-1, 3), (4, 3), (True, 3)):
        with pytest.raises(ValueError, match="k"):
            wilson_interval(k, n)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_median_interval_by_order_statistics():
    # n = 10 at 95 %: ranks 2 and 9 (coverage 1 - 2 P(B <= 1) = 0.9785; ranks 3, 8: 0.891)
    x = list(range(1, 11))
    med, lo, hi = median_interval(x[::-1])
    assert (med, lo, hi) == (5.5, 2.0, 9.0)
    # n = 20: ranks 6 and 15 (coverage 0.9586)
    med, lo, hi = median_interval(np.arange(20.0))
    assert (lo, hi) == (5.0, 14.0)
    assert median_interval([]) is None
    assert median_interval([3.0, math.nan, None]) == (3.0, 3.0, 3.0)


def test_format_rate():
    assert format_rate(5, 10) == "5/10 = 50 % [24, 76]"
    assert format_rate(0, 10) == "0/10 = 0 % [0, 28]"
    assert format_rate(0, 0) == "0/0"


def test_sweep_summary_reports_each_rate_with_n_and_its_interval(tmp_path):
    """A hand-made results table: cell A 5/10, cell B 0/10, cell C 10/10 (known Wilson values)."""
    import json

    from conftest import owned_table

    from rendezvous.lab.summary import summarize
    from rendezvous.lab.sweep import expand_runs, load_sweep

    spec_path = tmp_path / "s.toml"
    spec_path.write_text('name = "known"\nscenario = "paper"\nbackend = "kinematic"\n'
                         'seeds = {start = 0, count = 10}\n[parameters]\n'
                         '"perturbations.sensing.position_noise_m" = [0.0, 0.01, 0.02]\n'
                         '"perturbations.sensing.dropout_probability" = [0.0]\n')
    spec = load_sweep(spec_path)
    wins = {0.0: 5, 0.01: 0, 0.02: 10}
    rows = []
    for r in expand_runs(spec):
        noise = dict(r.values)["perturbations.sensing.position_noise_m"]
        ok = r.seed < wins[noise]
        rows.append({"run_id": r.run_id, "seed": r.seed, **dict(r.values), "status": "ok",
                     "message": "", "success": ok,
                     "first_broken_guarantee": None if ok else "connectivity",
                     "max_edge_length_m": 1.5, "wall_time_s": 1.0})
    out = owned_table(spec, tmp_path / "out", rows)
    text = summarize(spec, out).read_text()
    assert "15/30 = 50 % [33, 67]" in text  # overall (Wilson 15/30: 0.3315-0.6685)
    for cell in ("5/10 = 50 % [24, 76]", "0/10 = 0 % [0, 28] (connectivity)",
                 "10/10 = 100 % [72, 100]"):
        assert cell in text
    summary = json.loads((out / "summary.json").read_text())
    by_x = {c["x"]: c for c in summary["cells"]}
    np.testing.assert_allclose(by_x[0.0]["success_ci95"], [0.2366, 0.7634], atol=6e-5)
    assert by_x[0.01]["successes"] == 0 and by_x[0.02]["successes"] == 10


ADAPTIVE_SPEC = """
name = "adaptive"
scenario = "paper"
backend = "kinematic"
set = ["duration_s=4.0"]
seeds = {{start = 0, count = 2}}
target_ci = {target}
max_seeds = {most}

[parameters]
"perturbations.sensing.position_noise_m" = [0.0, 0.01]
"""


def _rows_by_cell(rows):
    out = {}
    for r in rows:
        out.setdefault(r["perturbations.sensing.position_noise_m"], []).append(r["seed"])
    return {k: sorted(v) for k, v in out.items()}


def test_plan_round_spends_seeds_on_the_widest_cells_first():
    from rendezvous.lab.adaptive import plan_round
    from rendezvous.lab.sweep import SweepRun

    universe = [SweepRun(f"{c}{s}", s, (("x", c),), ()) for c in "AB" for s in range(30)]
    rows = ([{"run_id": f"A{s}", "seed": s, "success": s < 5} for s in range(10)]
            + [{"run_id": f"B{s}", "seed": s, "success": False} for s in range(10)])
    todo = plan_round(universe, rows, target_ci=0.3, max_seeds=25, initial=2)
    # A (5/10, width 0.53) grows to the next size of 2, 4, 8, 16, ...; B (0/10, width
    # 0.28 <= 0.3) is done
    assert [r.run_id for r in todo] == [f"A{s}" for s in range(10, 16)]
    todo = plan_round(universe, rows, target_ci=0.1, max_seeds=12, initial=2)
    assert [r.run_id for r in todo] == ["A10", "A11", "B10", "B11"]  # widest first, capped


def test_target_ci_sweep_stops_when_narrow_enough_and_resumes_after_a_kill(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    from rendezvous.lab.sweep import RESULTS_JSONL, load_sweep, read_results, run_sweep

    # every run fails (4 s is too short to gather): width(0, n) = z^2 / (n + z^2) <= 0.35
    # from n = 8 on (0.354 at n = 7), so each cell stops at 8 runs: 2 -> 4 -> 8
    spec_path = tmp_path / "a.toml"
    spec_path.write_text(ADAPTIVE_SPEC.format(target=0.35, most=16))
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "rendezvous.cli", "sweep", str(spec_path), "--out", str(out),
           "--workers", "1", "--quiet", "--no-summary"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    jsonl = out / RESULTS_JSONL
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if jsonl.exists() and len(jsonl.read_bytes().splitlines()) >= 3:
            break
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert 3 <= len(read_results(out)) < 16
    rep = run_sweep(load_sweep(spec_path), out=out, workers=1, progress=False)
    rows = read_results(out)
    assert _rows_by_cell(rows) == {0.0: list(range(8)), 0.01: list(range(8))}
    assert len(jsonl.read_text().splitlines()) == 16 and rep.total == 16
    assert not any(r["success"] for r in rows)
    clean = tmp_path / "clean"
    run_sweep(load_sweep(spec_path), out=clean, workers=1, progress=False)
    strip = lambda rs: {r["run_id"]: {k: v for k, v in r.items() if k != "wall_time_s"}  # noqa: E731
                        for r in rs}
    assert strip(rows) == strip(read_results(clean))
    # the cap: a target no cell can reach stops every cell at max_seeds
    spec_path.write_text(ADAPTIVE_SPEC.format(target=0.01, most=6))
    capped = tmp_path / "capped"
    run_sweep(load_sweep(spec_path), out=capped, workers=1, progress=False)
    assert _rows_by_cell(read_results(capped)) == {0.0: list(range(6)), 0.01: list(range(6))}
    from rendezvous.lab.summary import summarize

    text = summarize(load_sweep(spec_path), capped).read_text()
    assert "0/12 = 0 % [0, 24]" in text and "adaptive" in text


def test_flip_check_reruns_shifted_and_reference_twins(tmp_path):
    from rendezvous.lab.summary import summarize
    from rendezvous.lab.sweep import expand_runs, load_sweep, read_results, run_sweep
    from rendezvous.run.loop import run
    from rendezvous.scenario import load_scenario

    spec_path = tmp_path / "f.toml"
    spec_path.write_text('name = "flip"\nscenario = "paper"\nbackend = "kinematic"\n'
                         'set = ["duration_s=30.0"]\nseeds = [0, 1, 2]\nflip_seeds = 2\n'
                         '[parameters]\n"gains.k_v" = [3.0]\n')
    spec = load_sweep(spec_path)
    out = tmp_path / "out"
    run_sweep(spec, out=out, workers=1, progress=False)
    rows = {r["seed"]: r for r in read_results(out)}
    assert rows[2].get("outcome_flipped") is None  # only the first 2 seeds are checked
    by_seed = {r.seed: r for r in expand_runs(spec)}
    for seed in (0, 1):
        row = rows[seed]
        sc = load_scenario("paper", overrides=list(by_seed[seed].overrides), seed=seed)
        moved = [f"robots[{i}].x_m={float(x) + 1e-9!r}" for i, x in enumerate(sc.poses()[:, 0])]
        shifted = load_scenario("paper", overrides=list(by_seed[seed].overrides) + moved,
                                seed=seed)
        a = run(shifted, backend="kinematic", out=tmp_path / f"s{seed}").metrics
        b = run(sc, backend="kinematic", out=tmp_path / f"r{seed}", fast_path=False).metrics
        assert row["success_shifted"] == (a["first_broken_guarantee"] is None)
        assert row["success_reference"] == (b["first_broken_guarantee"] is None)
        assert row["outcome_flipped"] == (row["success_shifted"] != row["success"]
                                          or row["success_reference"] != row["success"])
    text = summarize(spec, out).read_text()
    assert "### How chaotic each outcome is" in text and "| k_v = 3 |" in text
