"""The world-batched kernels (rendezvous.core.batch_kernels) against the numpy code a run uses,
applied world by world: limits, unicycle, sensing + switch + local view, the law on a local
view, rewards and termination."""

from __future__ import annotations

import numpy as np
import pytest

from rendezvous.core.batch_kernels import (
    batch_limit_kernel,
    batch_local_law_kernel,
    batch_reward_kernel,
    batch_sense_kernel,
    batch_unicycle_kernel,
)
from rendezvous.core.control import _kernel_constants
from rendezvous.core.kinematics import limit_commands, unicycle_step
from rendezvous.core.sensing import AvoidanceSwitch, Sensing
from rendezvous.env.reward import RewardConfig, agent_reward_terms, reward_terms, termination
from rendezvous.policies import NavigationFunction
from rendezvous.policies.base import LocalView, Observation, Team, local_view
from rendezvous.scenario import load_scenario


def _limits_args(sc):
    lim = sc.command_limits()
    n = sc.n
    return tuple(np.ascontiguousarray(np.broadcast_to(np.asarray(x, float), (n,)))
                 for x in (lim.v_max_mps, lim.omega_max_radps, lim.wheel_speed_max_radps,
                           lim.wheel_radius_m, lim.track_m)), lim


def test_limits_and_unicycle_match_numpy_world_by_world():
    sc = load_scenario("paper")
    rng = np.random.default_rng(0)
    b, n = 40, sc.n
    pose = np.concatenate([rng.uniform(-20, 20, (b, n, 2)), rng.uniform(-np.pi, np.pi, (b, n, 1))],
                          axis=2)
    cmd = rng.normal(0.0, 1.0, (b, n, 2)) * np.array([0.5, 5.0])
    cmd[0, :, 1] = 0.0  # straight lines (sinc at 0)
    cmd[1, :, 0] = 0.0  # turning in place
    cmd[2, 0] = [1e-300, -1e-300]
    args, lim = _limits_args(sc)
    out = np.empty_like(cmd)
    batch_limit_kernel(cmd, *args, out)
    new = np.empty_like(pose)
    batch_unicycle_kernel(pose, out, 0.02, new)
    for w in range(b):
        ref = limit_commands(cmd[w], lim)
        np.testing.assert_array_equal(out[w], ref)
        step = unicycle_step(pose[w], ref[:, 0], ref[:, 1], 0.02)
        # libm's sin/cos against numpy's: equal here, allowed 1 ulp
        np.testing.assert_array_max_ulp(new[w], step, maxulp=1)
    assert np.any(out != cmd)  # some commands were limited


def _random_walk(rng, b, n, steps, spread):
    """(steps, B, N, 3) poses drifting so that pairs cross R and R + h often."""
    start = np.concatenate([rng.uniform(-spread, spread, (b, n, 2)),
                            rng.uniform(-np.pi, np.pi, (b, n, 1))], axis=2)
    moves = rng.normal(0.0, 0.03, (steps, b, n, 3))
    out = start[None] + np.cumsum(moves, axis=0)
    out[..., 2] = np.pi - np.mod(np.pi - out[..., 2], 2 * np.pi)
    return out


@pytest.mark.parametrize("topology,scope,k", [("proximity", "neighbours", 5),
                                               ("proximity", "sensed", 2),
                                               ("tree", "neighbours", 5),
                                               ("tree", "sensed", 3)])
def test_sense_kernel_matches_sensing_switch_and_local_view(topology, scope, k):
    name = "paper-tree" if topology == "tree" else "paper"
    sc = load_scenario(name, overrides=[f"collision_scope={scope}"])
    n = sc.n
    b, steps = 6, 120
    rng = np.random.default_rng(1)
    traj = _random_walk(rng, b, n, steps, spread=2.0)
    traj[:, 0, 0, :2] = np.linspace([4.0, 0.0], [0.5, 0.0], steps)  # world 0: switch goes off
    team = Team.of(sc)
    informed = sc.informed()
    c, g = sc.constants, sc.goal
    tree = np.zeros((n, n), dtype=bool)
    tp = sc.tree_pairs()
    if len(tp):
        tree[tp[:, 0], tp[:, 1]] = True
    refs = [(Sensing(n=n, informed=np.zeros(n, bool), topology=sc.topology, tree_pairs=tp,
                     collision_scope=scope, radius_m=c.sensing_radius_m,
                     hysteresis_m=c.hysteresis_m),
             AvoidanceSwitch(goal_xy=(g.x_m, g.y_m), switch_radius_m=c.switch_radius_m,
                             informed=informed)) for _ in range(b)]
    active = np.zeros((b, n, n), dtype=bool)
    avoid = np.ones(b, dtype=bool)
    m = n - 1
    nbr = (np.empty((b, n, m), np.intp), np.empty((b, n, m), bool), np.empty((b, n, m), bool))
    rel, mask, in_set = np.empty((b, n, k, 2)), np.empty((b, n, k)), np.empty((b, n, k))
    goal_rel = np.empty((b, n, 3))
    hyst_kept = switched = truncated = 0
    for t in range(steps):
        pose = np.ascontiguousarray(traj[t])
        batch_sense_kernel(pose, np.ones(b, bool), c.sensing_radius_m, c.hysteresis_m,
                           informed, tree, topology == "tree", scope == "sensed", g.x_m, g.y_m,
                           g.theta_rad, c.switch_radius_m, active, avoid, *nbr, rel, mask,
                           in_set, goal_rel)
        for w, (sensing, switch) in enumerate(refs):
            on = switch.update(pose[w, :, :2])
            graph = sensing.update(pose[w, :, :2])
            view = local_view(pose[w], graph, on, team, max_neighbours=k)
            assert avoid[w] == on
            np.testing.assert_array_equal(rel[w], view.rel)
            np.testing.assert_array_equal(mask[w] > 0.5, view.mask)
            np.testing.assert_array_equal(in_set[w] > 0.5, view.in_set)
            np.testing.assert_array_equal(goal_rel[w], view.goal_rel)
            # the law's rows: every sensed robot, in increasing j
            for i in range(n):
                sel = graph.pairs[:, 0] == i
                js = graph.pairs[sel, 1]
                np.testing.assert_array_equal(nbr[0][w, i, :len(js)], js)
                want = graph.in_nbr[sel] & ~informed[i]
                np.testing.assert_array_equal(nbr[1][w, i, :len(js)], want)
                wcol = (graph.in_col[sel] & on) if scope == "sensed" else (want & on)
                np.testing.assert_array_equal(nbr[2][w, i, :len(js)], wcol)
                assert not nbr[1][w, i, len(js):].any()
            d = np.linalg.norm(pose[w, :, None, :2] - pose[w, None, :, :2], axis=-1)
            hyst_kept += int(np.sum(graph_d := d[graph.pairs[:, 0], graph.pairs[:, 1]]
                                    >= c.sensing_radius_m))
            assert np.all(graph_d < c.sensing_radius_m + c.hysteresis_m)
            truncated += int(np.any(np.bincount(graph.pairs[:, 0], minlength=n) > k))
        switched += int(not avoid[0])
    assert hyst_kept > 0  # the hysteresis band was exercised
    assert switched > 0
    if k < n - 1:
        assert truncated > 0  # the K-nearest rule was exercised


def _views(sc, rng, b, k):
    """Local views of B random layouts (the sensing kernel's output) and the avoidance bits."""
    n = sc.n
    c, g = sc.constants, sc.goal
    pose = np.concatenate([rng.uniform(-1.5, 1.5, (b, n, 2)) + np.array([-6.0, 2.0]),
                           rng.uniform(-np.pi, np.pi, (b, n, 1))], axis=2)
    pose[1, 0, :2] = [0.3, -0.1]  # an informed robot near p*
    tree = np.zeros((n, n), dtype=bool)
    tp = sc.tree_pairs()
    if len(tp):
        tree[tp[:, 0], tp[:, 1]] = True
    avoid = np.ones(b, dtype=bool)
    avoid[2] = False
    rel, mask, in_set = np.empty((b, n, k, 2)), np.empty((b, n, k)), np.empty((b, n, k))
    goal_rel = np.empty((b, n, 3))
    m = n - 1
    batch_sense_kernel(pose, np.ones(b, bool), c.sensing_radius_m, c.hysteresis_m,
                       sc.informed(), tree, sc.topology == "tree",
                       sc.collision_scope == "sensed", g.x_m, g.y_m, g.theta_rad, 0.0,
                       np.zeros((b, n, n), bool), avoid, np.empty((b, n, m), np.intp),
                       np.empty((b, n, m), bool), np.empty((b, n, m), bool), rel, mask, in_set,
                       goal_rel)
    return pose, rel, mask > 0.5, in_set > 0.5, goal_rel, avoid


@pytest.mark.parametrize("name,overrides", [
    ("paper", []),
    ("paper-tree", ["collision_scope=sensed", "controller.heading_mode=dipole_side"]),
    ("paper", ["goal.x_m=1.5", "goal.y_m=-0.5", "goal.theta_rad=0.7",
               "controller.sampled_gain_cap=true", "controller.goal_deadband_m=0.5"]),
])
def test_local_law_kernel_matches_navigation_function(name, overrides):
    sc = load_scenario(name, overrides=overrides)
    n, k, b = sc.n, sc.n - 1, 8
    rng = np.random.default_rng(2)
    pose, rel, mask, in_set, goal_rel, avoid = _views(sc, rng, b, k)
    heading = np.ascontiguousarray(pose[:, :, 2])
    sensed = mask if sc.collision_scope == "sensed" else in_set
    col = np.ascontiguousarray(sensed & avoid[:, None, None])
    k_v = np.broadcast_to(sc.k_v(), (b, n)) * rng.uniform(0.5, 2.0, (b, n))
    k_w = np.broadcast_to(sc.k_w(), (b, n)) * rng.uniform(0.5, 2.0, (b, n))
    cmd, phi = np.empty((b, n, 2)), np.empty((b, n))
    batch_local_law_kernel(heading, rel, np.ascontiguousarray(in_set), col, goal_rel,
                           sc.informed(), np.ascontiguousarray(k_v), np.ascontiguousarray(k_w),
                           *_kernel_constants(sc.control_params()), cmd, phi)
    team = Team.of(sc)
    for w in range(b):
        for compiled in (True, False):
            nf = NavigationFunction(sc, compiled=compiled)
            nf.k_v, nf.k_w = k_v[w].copy(), k_w[w].copy()
            view = LocalView(heading=heading[w], rel=rel[w], mask=mask[w], in_set=in_set[w],
                             goal_rel=goal_rel[w], avoidance=np.full(n, avoid[w]),
                             informed=team.informed)
            out = nf(Observation(t_s=0.0, pose=np.full((n, 3), np.nan), graph=None,
                                 avoidance_on=bool(avoid[w]), team=team, view=view))
            if compiled:  # the same compiled law on the same rows
                np.testing.assert_array_equal(cmd[w], out.cmd)
                np.testing.assert_array_equal(phi[w], out.phi)
            else:  # the numpy reference
                np.testing.assert_allclose(cmd[w], out.cmd, rtol=1e-9, atol=1e-12)
    assert np.all(np.isfinite(cmd)) and np.any(cmd != 0.0)


@pytest.mark.parametrize("individual", [False, True])
def test_reward_kernel_matches_reward_module(individual):
    sc = load_scenario("paper", overrides=["rendezvous_tolerance_m=0.6"])
    cfg = RewardConfig()
    n, b = sc.n, 30
    rng = np.random.default_rng(3)
    pose = np.concatenate([rng.uniform(-2.0, 2.0, (b, n, 2)),
                           rng.uniform(-np.pi, np.pi, (b, n, 1))], axis=2)
    pose[0, :, :2] = 0.25 * np.arange(n)[:, None] * np.array([1.0, 0.0])  # inside tol, touching
    pose[1] = pose[1] * 0.05  # overlapping bodies
    pose[2, :, :2] *= 3.0  # long edges
    avoid = rng.uniform(size=b) < 0.7
    avoid[1] = True
    edges = rng.uniform(size=(b, n, n)) < 0.3
    edges[:, np.arange(n), np.arange(n)] = False
    edges[3] = False  # no edges
    reward, code = np.empty((b, n)), np.empty(b, dtype=np.int64)
    c, g = sc.constants, sc.goal
    batch_reward_kernel(pose, avoid, edges, sc.informed(), sc.body_radii(), g.x_m, g.y_m,
                        g.theta_rad, sc.rendezvous_tolerance_m, c.rendezvous_radius_m,
                        cfg.value_at_margin, cfg.heading_weight, c.sensing_radius_m,
                        cfg.connectivity_margin_m, cfg.collision_margin_m, individual, reward,
                        code)
    reasons = set()
    for w in range(b):
        e = np.argwhere(edges[w])
        if individual:
            t = agent_reward_terms(pose[w], bool(avoid[w]), edges=e, scenario=sc, config=cfg)
            want = t["goal"] * t["heading"] * t["connectivity"] * t["safety"]
        else:
            t = reward_terms(pose[w], bool(avoid[w]), edges=e, scenario=sc, config=cfg)
            want = np.full(n, t["goal"] * t["heading"] * t["connectivity"] * t["safety"])
        np.testing.assert_array_max_ulp(reward[w], want, maxulp=1)
        reason = termination(pose[w], bool(avoid[w]), edges=e, scenario=sc)
        assert code[w] == {None: 0, "edge": 1, "collision": 2}[reason]
        reasons.add(reason)
    assert reasons == {None, "edge", "collision"}
    assert np.any(reward == 1.0) or np.any(reward > 0.5)
