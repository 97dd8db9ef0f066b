"""The swarm generator: connected trees, no overlaps, seeded; the run contract
holds for large N."""

import numpy as np
import pytest

from rendezvous.core.graph import unreachable_from
from rendezvous.errors import ScenarioError
from rendezvous.run.loop import run
from rendezvous.scenario import load_scenario, swarm
from rendezvous.scenario.swarm import generate_swarm, grow_compiled, grow_python


@pytest.mark.parametrize("n", [1, 2, 50, 1000])
def test_generated_swarm_is_a_connected_tree_without_overlaps(n):
    poses, parents = generate_swarm(n=n, rng=np.random.default_rng(3), sensing_radius_m=2.0,
                                    body_radius_m=0.1, spacing_min_m=0.6, spacing_max_m=1.6)
    assert poses.shape == (n, 3) and parents[0] == -1
    edges = np.array([(i, p) for i, p in enumerate(parents) if p >= 0]).reshape(-1, 2)
    assert unreachable_from(n, edges, [0]) == []
    if len(edges):
        d = np.linalg.norm(poses[edges[:, 0], :2] - poses[edges[:, 1], :2], axis=1)
        assert d.min() >= 0.6 - 1e-12 and d.max() <= 1.6 + 1e-12
    if n > 1:
        from scipy.spatial import cKDTree

        nearest = cKDTree(poses[:, :2]).query(poses[:, :2], k=2)[0][:, 1]
        assert nearest.min() >= 0.21 - 1e-12


# (n, seed, clear, spacing): one robot (no draw), two, a tight spacing whose parents fill up
# and leave the draw (2,384 tries for 300 robots), and a large team
GROWTHS = [(1, 0, 0.22, 0.6, 1.6), (2, 1, 0.22, 0.6, 1.6), (300, 2, 0.24, 0.25, 0.3),
           (6000, 3, 0.23, 0.45, 1.35)]


@pytest.mark.parametrize("n,seed,clear,lo,hi", GROWTHS)
def test_compiled_growth_places_every_robot_as_python_does(n, seed, clear, lo, hi):
    """Bit for bit, the same tries, and the generator left in the same state (the
    headings are drawn from it after)."""
    a, b = np.random.default_rng(seed), np.random.default_rng(seed)
    pos_a, par_a, placed_a, tries_a = grow_python(n, a, clear, lo, hi)
    pos_b, par_b, placed_b, tries_b = grow_compiled(n, b, clear, lo, hi)
    assert placed_a == placed_b == n and tries_a == tries_b
    assert pos_a.tobytes() == pos_b.tobytes() and np.array_equal(par_a, par_b)
    assert a.bit_generator.state == b.bit_generator.state
    if n == 300:
        assert tries_a > 5 * n  # the parents that filled up left the draw


def test_a_large_team_grows_compiled_and_as_in_python(monkeypatch):
    kw = dict(n=swarm.COMPILED_FROM, sensing_radius_m=2.5, body_radius_m=0.11,
              spacing_min_m=0.4, spacing_max_m=1.3)
    calls = []
    monkeypatch.setattr(swarm, "grow_compiled", lambda *a: calls.append(1) or grow_compiled(*a))
    fast = generate_swarm(rng=np.random.default_rng(8), **kw)
    assert calls == [1]
    monkeypatch.setattr(swarm, "COMPILED_FROM", swarm.COMPILED_FROM + 1)
    plain = generate_swarm(rng=np.random.default_rng(8), **kw)
    assert calls == [1]
    assert fast[0].tobytes() == plain[0].tobytes() and np.array_equal(fast[1], plain[1])


def test_swarm_is_seeded():
    a = load_scenario("swarm", overrides=["swarm.n=30"])
    b = load_scenario("swarm", overrides=["swarm.n=30"])
    c = load_scenario("swarm", overrides=["swarm.n=30", "swarm.seed=1"])
    assert np.array_equal(a.poses(), b.poses())
    assert not np.array_equal(a.poses(), c.poses())


def test_swarm_constants_follow_the_paper_assumptions():
    sc = load_scenario("swarm", overrides=["swarm.n=200"])
    c = sc.constants
    assert sc.n == 200
    assert c.rendezvous_radius_m > c.sensing_radius_m * (sc.n - 1)
    assert c.switch_radius_m == pytest.approx(1.5)
    assert np.all(np.linalg.norm(sc.poses()[:, :2], axis=1) < c.workspace_radius_m)
    assert np.all(sc.poses()[:, 0] < 0)  # behind p* for theta* = 0


def test_swarm_rejects_bad_spacing_and_robots_table():
    with pytest.raises(ScenarioError, match="swarm.spacing_min_m"):
        load_scenario("swarm", overrides=["swarm.spacing_max_m=2.5"])
    with pytest.raises(ScenarioError, match="either"):
        load_scenario("swarm", overrides=["robots=[{x_m=0.0, y_m=0.0}]"])


@pytest.mark.parametrize("n", [50, 100])
def test_run_contract_holds_for_large_teams(tmp_path, n):
    sc = load_scenario("swarm", overrides=[f"swarm.n={n}", "duration_s=1.0"])
    res = run(sc, backend="kinematic", out=tmp_path)
    a = np.load(tmp_path / "trajectory.npz")
    assert a["pose"].shape == (len(a["t"]), n, 3)
    assert ("adjacency" in a.files) == (n <= 64)
    assert np.all(np.isfinite(a["pose"])) and not res.metrics["nan_detected"]
    assert load_scenario(tmp_path / "scenario.toml").n == n
