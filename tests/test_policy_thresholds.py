"""Geometric thresholds inside the baseline policies, on hand-made local views at, just
inside and just outside each threshold (values exact in binary, so "at" is exact)."""

from __future__ import annotations

import numpy as np
import pytest

from rendezvous.policies.base import LocalView, Observation, Team
from rendezvous.policies.baselines import Barrier, BarrierConfig, Consensus, ConsensusConfig
from rendezvous.policies.ji_egerstedt import JiEgerstedt, JiEgerstedtConfig
from rendezvous.scenario import load_scenario

TWO = ("robots=[{name='leader', x_m=1.0, y_m=0.0, theta_rad=0.0, informed=true}, "
       "{name='f1', x_m=1.5, y_m=0.0, theta_rad=0.0}]")
STOP = 0.0625


@pytest.fixture(scope="module")
def team():
    return Team.of(load_scenario("paper", overrides=[TWO]))


def observe(team, *, goal_x: float, rel_x: float | None) -> Observation:
    """The leader (heading 0) with p* at (goal_x, 0) from it and no neighbour; f1
    (heading 0) sensing the leader at (rel_x, 0), or nobody."""
    rel = np.zeros((2, 1, 2))
    mask = np.zeros((2, 1), dtype=bool)
    if rel_x is not None:
        rel[1, 0] = [rel_x, 0.0]
        mask[1, 0] = True
    goal = np.zeros((2, 3))
    goal[0, 0] = goal_x
    view = LocalView(heading=np.zeros(2), rel=rel, mask=mask, in_set=mask.copy(),
                     goal_rel=goal, avoidance=np.ones(2, bool), informed=team.informed,
                     nbr_heading=np.zeros((2, 1)))
    return Observation(t_s=0.0, pose=np.full((2, 3), np.nan), graph=None, avoidance_on=True,
                       team=team, view=view)


@pytest.mark.parametrize("d, moving", [(STOP, False), (0.0624, False), (0.0626, True)])
def test_consensus_stops_within_its_stop_radius(team, d, moving):
    """v = k_v |e| cos(alpha) with alpha = 0: k_v d when d > the stop radius, else 0."""
    pol = Consensus(team, config=ConsensusConfig(k_v=0.75, k_w=1.25, stop_radius_m=STOP))
    cmd = pol(observe(team, goal_x=d, rel_x=d)).cmd
    want = 0.75 * d if moving else 0.0
    np.testing.assert_allclose(cmd, [[want, 0.0], [want, 0.0]], rtol=1e-12, atol=0)


def test_consensus_follower_that_senses_nobody_stands(team):
    cmd = Consensus(team)(observe(team, goal_x=3.0, rel_x=None)).cmd
    assert cmd[1].tolist() == [0.0, 0.0] and cmd[0, 0] > 0.0


@pytest.mark.parametrize("x, moving", [(0.25 + STOP, False), (0.25 + 0.0624, False),
                                       (0.25 + 0.0626, True)])
def test_ji_egerstedt_leader_stops_within_its_stop_radius_of_the_offset_point(team, x, moving):
    """The offset point sits 0.25 m ahead: p* at x m ahead is x - 0.25 m from it."""
    cfg = JiEgerstedtConfig(offset_m=0.25, stop_radius_m=STOP, k_goal=0.5,
                            leader_speed_mps=0.15)
    cmd = JiEgerstedt(team, config=cfg)(observe(team, goal_x=x, rel_x=None)).cmd
    gd = x - 0.25
    # u = k_goal e, capped at the leader speed; offset map with heading 0: v = u_x
    want = min(0.5 * gd, 0.15) if moving else 0.0
    assert cmd[0, 0] == pytest.approx(want, rel=1e-12, abs=0)


@pytest.mark.parametrize("x, moving", [(0.25 + STOP, False), (0.25 + 0.0626, True)])
def test_barrier_leader_stops_within_its_stop_radius_of_the_offset_point(team, x, moving):
    cfg = BarrierConfig(offset_m=0.25, stop_radius_m=STOP, safety_distance_m=0.5)
    cmd = Barrier(team, config=cfg)(observe(team, goal_x=x, rel_x=None)).cmd
    assert bool(abs(cmd[0, 0]) > 0.0) is moving


JI_FIELDS = ("offset_m", "k_tension", "k_goal", "leader_speed_mps", "stop_radius_m")


@pytest.mark.parametrize("field", JI_FIELDS)
@pytest.mark.parametrize("value", [0.0, -0.25, float("inf"), float("nan")])
def test_ji_egerstedt_constants_must_be_finite_and_positive(field, value):
    """Each constant is refused at 0, below 0, infinite and NaN, with its name and range."""
    import dataclasses

    from rendezvous.errors import ScenarioError

    cfg = dataclasses.replace(JiEgerstedtConfig(), **{field: value})
    with pytest.raises(ScenarioError, match=rf"config\.{field}.*finite number > 0"):
        cfg.check()
    dataclasses.replace(JiEgerstedtConfig(), **{field: 0.0625}).check()  # a positive value passes
    for bad, what in ((10**400, "must be finite"), ("1", "must be a number"),
                      (None, "must be a number")):  # not OverflowError or TypeError
        with pytest.raises(ScenarioError, match=rf"^config\.{field}: {what}"):
            dataclasses.replace(JiEgerstedtConfig(), **{field: bad}).check()
