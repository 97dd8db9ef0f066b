"""Figures that never hide or misstate: no clipped or overlapping text, constants of the run.

Every kind of figure the lab writes (the run's five, ``compare.png``, a sweep's
heatmaps and distributions) is drawn on a small and a large input, and
:func:`textlayout.text_problems` (Matplotlib's own text extents) must find no text
outside the figure and no two texts on top of each other. Before: ``compare.png``'s
k/n labels sat on its panel title, its time-to-rendezvous panel was an empty axis
when nothing gathered, the heatmap title was clipped on small grids, and
``weights.png`` / ``dipolar.png`` showed the paper's caption constants whatever the run.
"""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from textlayout import drawn_texts, text_problems

from rendezvous.lab.compare import CompareResult, EpisodeResult, HarnessConfig, compare_figure
from rendezvous.lab.summary import distributions_figure, heatmap_figure
from rendezvous.lab.sweep import expand_runs, load_sweep
from rendezvous.run.loop import run
from rendezvous.scenario import load_scenario
from rendezvous.viz.figures import FIGURE_FILES, figure_axes, make_figures


def test_the_checker_sees_an_overlap_and_a_clipped_text():
    fig = Figure(figsize=(3, 2))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.set_title("a title")
    ax.text(0.5, 1.02, "on the title", transform=ax.transAxes, ha="center")
    fig.text(0.98, 0.5, "beyond the right edge")
    problems = text_problems(fig)
    assert any("overlap" in p and "on the title" in p for p in problems), problems
    assert any(p.startswith("clipped: 'beyond the right edge'") for p in problems), problems


@pytest.fixture(scope="module")
def small_and_large_runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("figs")
    out = {}
    for name, sc, over in (("small", "paper", ["duration_s=2"]),
                           ("large", "swarm", ["swarm.n=50", "duration_s=30"])):
        out[name] = tmp / name
        run(load_scenario(sc, overrides=over), backend="kinematic", out=out[name])
    return out


@pytest.mark.parametrize("size", ["small", "large"])
@pytest.mark.parametrize("key", list(FIGURE_FILES))
def test_run_figures_have_no_clipped_or_overlapping_text(small_and_large_runs, key, size):
    fig = figure_axes(small_and_large_runs[size], key).figure
    assert not text_problems(fig)


def _episode(policy, k, *, success, ttr=None, collided=False):
    return EpisodeResult(policy=policy, episode=k, seed=k, success=success, steps=100,
                         termination="time_limit", fault=None,
                         metrics={"time_to_rendezvous_s": ttr, "max_edge_length_m": 1.5 + 0.01 * k,
                                  "collisions": int(collided)},
                         min_separation_m=0.25 + 0.001 * k, effort_torque_sq=0.02 + 0.001 * k,
                         mean_sq_action=0.1, episode_return=1.0,
                         initial_poses=np.zeros((6, 3)))


def _result(policies, episodes, succeed):
    eps = tuple(_episode(p, k, success=succeed(i, k), ttr=(90.0 + k) if succeed(i, k) else None)
                for i, p in enumerate(policies) for k in range(episodes))
    cfg = HarnessConfig(policies=tuple(policies), episodes=episodes)
    return CompareResult(cfg, eps, (), 1.0, 0.2, 2.0)


def test_compare_figure_small_and_large_has_no_text_problem():
    small = compare_figure(_result(["nf"], 1, lambda i, k: False))
    assert not text_problems(small)
    # nothing gathered: the time panel says so instead of an empty -0.04 .. 0.04 axis
    assert "no episode gathered" in [t.get_text() for t in drawn_texts(small)[0]]
    names = ["nf", "nf_robust", "consensus", "barrier", "ji_egerstedt", "random"]
    large = compare_figure(_result(names, 25, lambda i, k: (k + i) % (i + 2) == 0))
    assert not text_problems(large)
    texts = [t.get_text() for t in drawn_texts(large)[0]]
    assert "13/25" in texts and "5/25" in texts  # policy 0 every other episode, policy 3


SPEC = """
name = "{name}"
scenario = "paper"
backend = "kinematic"
seeds = {seeds}
set = ["duration_s=20"]

[parameters]
"perturbations.friction.mu" = {xs}
"perturbations.motor.torque_scale" = {ys}
"perturbations.sensing.delay_steps" = {facets}

[summary]
heatmap = ["perturbations.friction.mu", "perturbations.motor.torque_scale"]
facet = "perturbations.sensing.delay_steps"
metrics = ["max_edge_length_m", "time_to_rendezvous_s", "final_max_distance_to_goal_m"]
"""


def _rows(spec):
    rows = []
    for k, r in enumerate(expand_runs(spec)):
        ok = k % 3 != 0
        rows.append({"run_id": r.run_id, "seed": r.seed, **dict(r.values), "status": "ok",
                     "success": ok, "first_broken_guarantee": None if ok else "collision",
                     "max_edge_length_m": 1.0 + 0.01 * k,
                     "time_to_rendezvous_s": 80.0 + k if ok else None,
                     "final_max_distance_to_goal_m": 0.1 + 0.001 * k})
    return rows


@pytest.mark.parametrize("size", ["small", "large"])
def test_sweep_figures_have_no_text_problem(tmp_path, size):
    grid = {"small": dict(name="q", seeds="[0, 1]", xs="[0.1]", ys="[0.2, 1.0]",
                          facets="[0]"),
            "large": dict(name="slip_vs_torque_by_delay", seeds="[0, 1, 2]",
                          xs="[0.05, 0.1, 0.2, 0.4, 0.6, 0.8]",
                          ys="[0.1, 0.2, 0.3, 0.5, 0.8]", facets="[0, 5, 25]")}[size]
    path = tmp_path / "spec.toml"
    path.write_text(SPEC.format(**grid))
    spec = load_sweep(path)
    rows = _rows(spec)
    heat = heatmap_figure(spec, rows, settings=" (kinematic, 20 s)")
    assert not text_problems(heat)
    assert "(kinematic, 20 s)" in heat.get_suptitle()
    assert not text_problems(distributions_figure(spec, rows))


def test_weights_and_dipolar_figures_show_the_runs_constants(tmp_path):
    """A run with delta1 = 0.3 m (paper: 0.4) draws another weights.png whose labels read
    0.3 m, and its dipolar.png names R_w = 50 m (the figure alone: the paper's 5 m)."""
    figs = {}
    for d1 in (0.3, 0.45):
        d = tmp_path / f"d{d1}"
        run(load_scenario("paper", overrides=["duration_s=1", f"constants.delta1_m={d1}"]),
            backend="kinematic", out=d)
        make_figures(d)
        figs[d1] = (d / "figures" / "weights.png").read_bytes()
        texts = " ".join(t.get_text() for t in drawn_texts(figure_axes(d, "weights").figure)[0])
        assert f"= {d1:g} m" in texts and "run 'paper'" in texts
        assert "0.5 m" not in texts  # the caption's delta1, the old figure's
        dip = figure_axes(d, "dipolar").figure
        title = dip.axes[0].get_title()
        assert "$R_w$ = 50 m" in title and f"$\\delta_1$ = {d1:g} m" in title, title
    assert figs[0.3] != figs[0.45]
    from rendezvous.viz.fields import dipolar_field, weights

    assert "the paper's caption" in weights().get_title()  # alone: the caption, said so
    assert "the paper's example" in dipolar_field(grid=31).get_title()
