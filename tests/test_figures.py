"""Figures of a run directory (rendezvous.viz.figures): files, content, errors."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from matplotlib import image as mpimg
from matplotlib.figure import Figure
from matplotlib.patches import FancyArrowPatch

from rendezvous.errors import RendezvousError
from rendezvous.run.loop import run
from rendezvous.scenario import load_scenario, parse_scenario, read_document
from rendezvous.viz import figures

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
EXPECTED = ["trajectories.png", "distances.png", "graph.png", "dipolar.png", "weights.png"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("figrun") / "run"
    run(load_scenario("paper", overrides=["duration_s=5.0"]), backend="kinematic", out=out)
    return out


def _check_png(path):
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, f"{path.name} is not a PNG"
    assert len(data) > 10_000, f"{path.name} is suspiciously small ({len(data)} bytes)"
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 300
    rgb = img[..., :3]
    assert float(rgb.std()) > 0.02, f"{path.name} looks blank"
    # more than a handful of distinct colours: something was drawn
    q = np.round(rgb * 255).astype(np.int64)
    packed = (q[..., 0] << 16) | (q[..., 1] << 8) | q[..., 2]
    assert len(np.unique(packed)) > 50


def test_make_figures_writes_five_pngs(run_dir):
    import matplotlib.pyplot as plt

    before = plt.get_fignums()
    paths = figures.make_figures(run_dir)
    assert [p.name for p in paths] == EXPECTED
    assert all(p.parent == run_dir / "figures" for p in paths)
    for p in paths:
        _check_png(p)
    # atomic writes leave no temporary files; no figure registered with pyplot
    assert sorted(f.name for f in (run_dir / "figures").iterdir()) == sorted(
        [".rendezvous-manifest.json", *EXPECTED])
    assert plt.get_fignums() == before


def test_make_figures_out_dir_and_rewrite(run_dir, tmp_path):
    out = tmp_path / "a" / "b"
    first = figures.make_figures(run_dir, out_dir=out)
    again = figures.make_figures(run_dir, out_dir=out)
    assert first == again and all(p.parent == out for p in again)
    assert sorted(f.name for f in out.iterdir()) == sorted([".rendezvous-manifest.json",
                                                            *EXPECTED])


def _line(ax, gid):
    (line,) = [ln for ln in ax.get_lines() if ln.get_gid() == gid]
    return np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)


def test_weights_curves_reach_epsilon_at_the_constraints():
    ax = figures.weights()
    p = figures.WEIGHT_FIGURE_PARAMS
    # the paper's caption: delta1 = 0.5, delta2 = 1, R = 2, epsilon = 0.01
    assert (p.delta1_m, p.delta2_m, p.sensing_radius_m, p.epsilon) == (0.5, 1.0, 2.0, 0.01)
    d, b = _line(ax, "b_ij")
    d2, big_b = _line(ax, "B_ij")
    np.testing.assert_array_equal(d, d2)
    eps = 0.01
    at = {x: int(np.flatnonzero(d == x)[0]) for x in (0.0, 0.5, 1.0, 2.0)}
    assert b[at[2.0]] == pytest.approx(eps, rel=1e-9)  # b_ij = eps at d = R
    assert big_b[at[0.0]] == pytest.approx(eps, rel=1e-9)  # B_ij = eps at d = 0
    assert b[at[1.0]] == pytest.approx(1 - eps, rel=1e-9)  # 1 - eps at R - delta2
    assert big_b[at[0.5]] == pytest.approx(1 - eps, rel=1e-9)  # 1 - eps at delta1
    assert np.all(np.diff(b) <= 0) and np.all(np.diff(big_b) >= 0)
    ax.figure.clear()


def test_distances_plot_the_edge_lengths(run_dir):
    fig = Figure()
    ax = fig.add_subplot()
    assert figures.distances(run_dir, ax=ax) is ax
    z = np.load(run_dir / "trajectory.npz")
    scen = load_scenario(run_dir / "scenario.toml")
    names = [r.name for r in scen.robots]
    pairs = np.unique(np.sort(z["edges"], axis=1), axis=0)
    assert len(pairs)
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    for i, j in pairs:
        ln = lines[f"{names[i]}–{names[j]}"]
        want = np.linalg.norm(z["pose"][:, i, :2] - z["pose"][:, j, :2], axis=1)
        np.testing.assert_allclose(ln.get_ydata(), want)
        np.testing.assert_allclose(ln.get_xdata(), z["t"])
    # R and delta1 drawn as horizontal lines
    levels = {float(ln.get_ydata()[0]) for ln in ax.get_lines()
              if len(ln.get_ydata()) == 2 and ln.get_ydata()[0] == ln.get_ydata()[1]}
    assert {scen.constants.sensing_radius_m, scen.constants.delta1_m} <= levels


def test_graph_draws_one_arrow_per_pair(run_dir):
    ax = figures.interaction_graph(run_dir)
    z = np.load(run_dir / "trajectory.npz")
    pairs = np.unique(np.sort(z["edges"], axis=1), axis=0)
    arrows = [p for p in ax.patches if isinstance(p, FancyArrowPatch)]
    assert len(arrows) == len(pairs)
    texts = {t.get_text() for t in ax.texts}
    assert {"f1", "f2", "f3", "f4", "f5", "leader"} <= texts
    ax.figure.clear()


def test_trajectories_and_dipolar_on_given_axes(run_dir):
    fig = Figure(figsize=(8, 4))
    a1, a2 = fig.subplots(1, 2)
    assert figures.trajectories(run_dir, ax=a1) is a1
    assert figures.dipolar_field(ax=a2, grid=61) is a2
    assert a1.get_aspect() == 1.0 and a2.get_aspect() == 1.0
    assert "R_w" in a2.get_title() and "5 m" in a2.get_title()
    assert a1.get_xlabel() == "x (m)" and a1.get_ylabel() == "y (m)"


@pytest.mark.parametrize("missing", ["trajectory.npz", "scenario.toml"])
def test_missing_file_is_named(run_dir, tmp_path, missing):
    d = tmp_path / "partial"
    d.mkdir()
    for name in ("trajectory.npz", "scenario.toml"):
        if name != missing:
            (d / name).write_bytes((run_dir / name).read_bytes())
    with pytest.raises(RendezvousError, match=missing.replace(".", r"\.")):
        figures.make_figures(d)
    with pytest.raises(RendezvousError, match="trajectory.npz and scenario.toml"):
        figures.trajectories(tmp_path / "nowhere")


def _doc_with(robots, **top):
    doc, _ = read_document("paper")
    doc = copy.deepcopy(doc)
    doc["robots"] = robots
    doc.update(top)
    return doc


def test_single_robot_and_no_edges(tmp_path):
    doc, _ = read_document("paper")
    one = _doc_with([doc["robots"][0]], duration_s=1.0)
    out = tmp_path / "one"
    run(parse_scenario(one), backend="kinematic", out=out)
    for p in figures.make_figures(out):
        _check_png(p)


def test_many_robots(tmp_path):
    robots = [{"name": f"r{k}", "x_m": -20 + 1.5 * (k % 15), "y_m": 8 + 1.5 * (k // 15),
               "informed": k == 0} for k in range(120)]
    doc = _doc_with(robots, duration_s=0.2)
    doc["constants"] = dict(doc["constants"], rendezvous_radius_m=250.0,
                            workspace_radius_m=300.0)
    out = tmp_path / "many"
    run(parse_scenario(doc), backend="kinematic", out=out)
    paths = figures.make_figures(out)
    for p in paths:
        _check_png(p)
    ax = figures.interaction_graph(out)
    assert not ax.texts or all(t.get_text() in ("no edges",) for t in ax.texts)
    ax.figure.clear()
