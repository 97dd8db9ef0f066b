"""Scenarios: shipped files load, round-trip, and every bad input is refused
with a message that names the field (issue: core, item 5)."""

import copy
import subprocess
import sys

import pytest

from rendezvous.errors import AssumptionError, ScenarioError, UnknownNameError
from rendezvous.scenario import (
    apply_overrides,
    load_scenario,
    parse_scenario,
    read_document,
    shipped_scenarios,
)

SHIPPED = sorted(shipped_scenarios())


@pytest.fixture
def doc():
    d, _ = read_document("paper")
    return copy.deepcopy(d)


@pytest.fixture
def tree_doc():
    d, _ = read_document("paper-tree")
    return copy.deepcopy(d)


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenarios_load_and_round_trip(name, tmp_path):
    sc = load_scenario(name)
    assert sc.n >= 1 and sc.informed().any()
    path = tmp_path / "resolved.toml"
    path.write_text(sc.to_toml())
    again = load_scenario(path)
    assert again == sc


def test_paper_constants():
    for name in ("paper", "paper-tree"):
        sc = load_scenario(name)
        c = sc.constants
        assert sc.n == 6 and (sc.goal.x_m, sc.goal.y_m, sc.goal.theta_rad) == (0, 0, 0)
        assert (c.sensing_radius_m, c.delta1_m, c.delta2_m, c.alpha) == (2.0, 0.4, 0.4, 1.2)
        assert (c.workspace_radius_m, c.rendezvous_radius_m, c.switch_radius_m) == (50, 11.5, 1.5)
    assert load_scenario("paper").topology == "proximity"
    assert load_scenario("paper-tree").topology == "tree"


def test_overrides_and_seed():
    sc = load_scenario("paper", overrides=["gains.k_w=4", "robots[1].x_m=-13.0",
                                           "robots.2.theta_rad=1", 'topology="proximity"'],
                       seed=7)
    assert sc.seed == 7 and sc.robots[1].x_m == -13.0 and sc.robots[2].theta_rad == 1.0
    assert sc.robots[1].k_w == 4.0


def _refused(doc, field, match=None, exc=ScenarioError):
    with pytest.raises(exc) as info:
        parse_scenario(doc)
    assert info.value.field == field, str(info.value)
    assert str(info.value).startswith(field)
    if match:
        assert match in str(info.value)
    return str(info.value)


def test_missing_field(doc):
    del doc["duration_s"]
    _refused(doc, "duration_s", "missing required field")
    d2 = copy.deepcopy(doc)
    d2["duration_s"] = 1.0
    del d2["robots"][2]["x_m"]
    _refused(d2, "robots[2].x_m", "missing required field")


def test_unknown_field(doc):
    doc["constants"]["sensing_radius"] = 2.0
    msg = _refused(doc, "constants.sensing_radius", "unknown field")
    assert "sensing_radius_m" in msg  # lists the valid names


def test_unknown_top_level_and_robot_field(doc):
    d = copy.deepcopy(doc)
    d["extra"] = 1
    _refused(d, "extra", "unknown field")
    doc["robots"][0]["colour"] = "red"
    _refused(doc, "robots[0].colour", "unknown field")


def test_wrong_type(doc):
    doc["constants"]["alpha"] = "1.2"
    _refused(doc, "constants.alpha", "must be a number")


def test_wrong_type_bool(doc):
    doc["robots"][0]["informed"] = 1
    _refused(doc, "robots[0].informed", "true or false")


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_nan_and_inf(doc, value):
    doc["constants"]["delta2_m"] = value
    _refused(doc, "constants.delta2_m", "finite")


@pytest.mark.parametrize("field", ["sensing_radius_m", "delta1_m", "workspace_radius_m"])
@pytest.mark.parametrize("value", [0.0, -1.0])
def test_zero_or_negative_radius(doc, field, value):
    doc["constants"][field] = value
    _refused(doc, f"constants.{field}", "must be in (0")


def test_negative_body_radius(doc):
    doc["robots"][3]["body_radius_m"] = -0.1
    _refused(doc, "robots[3].body_radius_m", "must be in (0")


def test_delta1_not_below_R(doc):
    doc["constants"]["delta1_m"] = 2.0
    _refused(doc, "constants.delta1_m", "must be in (0, 2)")


def test_robot_outside_arena(doc):
    doc["robots"][4]["x_m"] = 60.0
    _refused(doc, "robots[4]", "outside the arena")


def test_overlapping_robots(doc):
    doc["robots"][2]["x_m"] = doc["robots"][1]["x_m"] + 0.05
    doc["robots"][2]["y_m"] = doc["robots"][1]["y_m"]
    _refused(doc, "robots[2]", "overlaps robot 'f1'")


def test_unknown_parent(tree_doc):
    tree_doc["robots"][3]["parents"] = ["nobody"]
    _refused(tree_doc, "robots[3].parents", "unknown parent 'nobody'")


def test_self_parent(tree_doc):
    tree_doc["robots"][3]["parents"] = ["f3"]
    _refused(tree_doc, "robots[3].parents", "own parent")


def test_parent_index_out_of_range(tree_doc):
    tree_doc["robots"][3]["parents"] = [17]
    _refused(tree_doc, "robots[3].parents", "valid: 0 .. 5")


def test_cycle_in_tree(tree_doc):
    tree_doc["robots"][1]["parents"] = ["f3"]  # f1 -> f3 -> f1
    msg = _refused(tree_doc, "robots.parents", "cycle")
    assert "f1" in msg and "f3" in msg


def test_no_informed_robot(doc):
    doc["robots"][0]["informed"] = False
    _refused(doc, "robots", "no informed robot")


def test_rendezvous_radius_not_above_spread(doc):
    doc["constants"]["rendezvous_radius_m"] = 10.0  # R (N-1) = 10
    _refused(doc, "constants.rendezvous_radius_m", "R (N - 1)")


def test_assumption_1_names_unreachable_robots(doc):
    doc["robots"][5]["x_m"] = -30.0  # f5 far from everyone
    msg = _refused(doc, "robots", exc=AssumptionError)
    assert "Assumption 1" in msg and "f5" in msg


def test_tree_edge_longer_than_R(tree_doc):
    tree_doc["robots"][5]["parents"] = ["leader"]  # f5 is 3.4 m from the leader
    _refused(tree_doc, "robots[5].parents", ">= R", exc=AssumptionError)


def test_parents_need_tree_topology(doc):
    doc["robots"][2]["parents"] = ["leader"]
    _refused(doc, "robots[2].parents", "topology = 'tree'")


def test_timing_must_be_multiples(doc):
    doc["timing"]["motor_dt_s"] = 0.003
    _refused(doc, "timing.control_dt_s", "whole multiple")


def test_choice_fields(doc):
    doc["topology"] = "ring"
    _refused(doc, "topology", "proximity, tree")


def test_unknown_scenario_lists_shipped():
    with pytest.raises(UnknownNameError, match="paper-tree"):
        load_scenario("no-such-scenario")


def test_bad_override_key():
    with pytest.raises(ScenarioError, match="unknown field"):
        load_scenario("paper", overrides=["constants.nope=1"])
    with pytest.raises(ScenarioError, match="out of range"):
        apply_overrides({"robots": [{}]}, ["robots[3].x_m=1"])


def test_cli_user_error_has_no_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nduration_s = 1.0\n[[robots]]\nx_m = 0.0\ny_m = 0.0\n')
    res = subprocess.run([sys.executable, "-m", "rendezvous.cli", "run", str(bad),
                          "--backend", "kinematic", "--out", str(tmp_path / "o")],
                         capture_output=True, text=True)
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    assert "robots: no informed robot" in res.stderr


def test_backend_adaptations_apply_before_user_overrides():
    sc = load_scenario("paper")
    kin = sc.for_backend("kinematic")
    assert kin.constants.switch_radius_m == 1.5  # the paper's value
    mj = sc.for_backend("mujoco")
    assert mj.constants.switch_radius_m == 0.0 and mj.rendezvous_tolerance_m == 0.6
    assert mj.controller.goal_deadband_m == 0.02 and "backends" not in mj.raw
    user = load_scenario("paper", overrides=["constants.switch_radius_m=1.5"]).for_backend("mujoco")
    assert user.constants.switch_radius_m == 1.5 and user.rendezvous_tolerance_m == 0.6


def test_bad_backend_table(doc):
    doc["backends"] = {"gazebo": {"set": []}}
    _refused(doc, "backends.gazebo", "valid: kinematic, mujoco")
    doc["backends"] = {"mujoco": {"set": ["novalue"]}}
    _refused(doc, "backends.mujoco.set", "key=value")


def test_backend_names_match_the_run_registry():
    from rendezvous.run.loop import BACKENDS
    from rendezvous.scenario import BACKEND_NAMES

    assert set(BACKENDS) == set(BACKEND_NAMES)


def test_a_scenario_builds_on_the_files_it_includes(tmp_path):
    """include = a file (relative to the including one) or a shipped name; tables merge
    key by key, the including file on top; every file read is listed (what a sweep's run
    ids hash, rendezvous.lab.inputs)."""
    from rendezvous.scenario.files import read_sources

    base = tmp_path / "base.toml"
    base.write_text('include = "paper"\nduration_s = 7.0\n[goal]\ny_m = 2.0\n')
    top = tmp_path / "sub" / "top.toml"
    top.parent.mkdir()
    top.write_text('include = ["../base.toml"]\n[goal]\nx_m = -1.0\n')
    sc = load_scenario(top)
    assert sc.duration_s == 7.0 and (sc.goal.x_m, sc.goal.y_m) == (-1.0, 2.0)
    assert [r.x_m for r in sc.robots] == [r.x_m for r in load_scenario("paper").robots]
    assert [p.name for p, _ in read_sources(top)[2]] == ["top.toml", "base.toml", "paper.toml"]
    base.write_text('include = "sub/top.toml"\n')
    with pytest.raises(ScenarioError, match="includes itself"):
        load_scenario(top)
    for bad, match in (('include = "nowhere.toml"\n', "nowhere.toml"),
                       ("include = 3\n", "must be a file name")):
        base.write_text(bad)
        with pytest.raises(ScenarioError, match=match):
            load_scenario(top)
