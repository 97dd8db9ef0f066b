"""The world-batched kernels (rendezvous.core.batch_kernels, batch_sensing) against the numpy code
a run uses, applied world by world: limits, unicycle, sensing + switch + local view (exact, and
with the sensing faults and delays against the run's pipeline), the actuation delay, the law on a
local view, rewards and termination."""

from __future__ import annotations

import numpy as np
import pytest

from rendezvous.core.batch_env import clip_value
from rendezvous.core.batch_kernels import (
    LAW_BLOCK,
    batch_consensus_kernel,
    batch_limit_kernel,
    batch_local_law_kernel,
    batch_reward_kernel,
    batch_unicycle_kernel,
    wrap_kernel,
)
from rendezvous.core.batch_sensing import (
    SENSE_BLOCK,
    STREAMS,
    batch_delay_kernel,
    batch_measure_kernel,
    batch_sense_kernel,
    sqrt_below,
)
from rendezvous.core.control import _kernel_constants
from rendezvous.core.kinematics import limit_commands, unicycle_step, wrap_angle
from rendezvous.core.sensing import AvoidanceSwitch, SensedGraph, Sensing
from rendezvous.core.streams import seed_states
from rendezvous.env.reward import RewardConfig, agent_reward_terms, reward_terms, termination
from rendezvous.policies import Consensus, ConsensusConfig, NavigationFunction
from rendezvous.policies.base import LocalView, Observation, Team, local_view
from rendezvous.run.pipeline import Pipeline
from rendezvous.scenario import load_scenario
from rendezvous.scenario.perturb import substream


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
    cmd[3] = limit_commands(cmd[3], _limits_args(sc)[1])  # already limited
    args, lim = _limits_args(sc)
    out, passed = np.empty_like(cmd), np.empty_like(cmd)
    batch_limit_kernel(0, b, cmd, *args, -1.0, out)
    batch_limit_kernel(0, b, cmd, *args, 1e-12, passed)
    new, finite = np.empty_like(pose), np.empty(b, bool)
    batch_unicycle_kernel(0, b, pose, out, 0.02, new, finite)
    for w in range(b):
        ref = limit_commands(cmd[w], lim)
        np.testing.assert_array_equal(out[w], ref)
        np.testing.assert_array_equal(  # what the env passes on: a limited command as it is
            passed[w], np.where(np.abs(ref - cmd[w]) <= 1e-12 * np.abs(cmd[w]), cmd[w], ref))
        step = unicycle_step(pose[w], ref[:, 0], ref[:, 1], 0.02)
        # libm's sin/cos against numpy's: equal here, allowed 1 ulp
        np.testing.assert_array_max_ulp(new[w], step, maxulp=1)
    assert np.any(out != cmd)  # some commands were limited
    np.testing.assert_array_equal(passed[3], cmd[3])
    assert np.any(out[3] != cmd[3])  # limiting again moves some by an ulp; passing does not
    assert finite.all()
    pose[5, 2, 0] = np.nan
    batch_unicycle_kernel(4, 7, pose, out, 0.02, new, finite)
    np.testing.assert_array_equal(finite[4:7], [True, False, True])


def test_wrap_kernel_is_wrap_angle():
    rng = np.random.default_rng(9)
    a = np.concatenate([rng.uniform(-4 * np.pi, 4 * np.pi, 20000), rng.normal(0, 1e3, 2000),
                        [0.0, -0.0, np.pi, -np.pi, 3 * np.pi, -3 * np.pi, 2 * np.pi,
                         np.nextafter(np.pi, 0), np.nextafter(-np.pi, 0), 1e300, np.inf,
                         np.nan]])
    got = np.array([wrap_kernel(x) for x in a])
    with np.errstate(invalid="ignore"):  # inf: NaN
        want = wrap_angle(a)
    np.testing.assert_array_equal(got, want)
    assert np.array_equal(np.signbit(got), np.signbit(want))


def test_clip_value_is_numpys_clip():
    """The step kernel's clip against ``np.clip`` on arrays: NaN, signed zeros and
    infinities as values and as bounds, a box with lo > hi, values at the bounds."""
    import itertools

    special = [np.nan, -np.inf, np.inf, -0.0, 0.0, -2.84, 2.84, -0.22, 0.22, 5e-324]
    x, lo, hi = (np.array(v) for v in zip(*itertools.product(special, repeat=3), strict=True))
    rng = np.random.default_rng(4)
    x = np.concatenate([x, rng.uniform(-5.0, 5.0, 3000)])
    lo = np.concatenate([lo, np.full(3000, -2.84)])
    hi = np.concatenate([hi, np.full(3000, 0.22)])
    want = np.clip(x, lo, hi)
    got = np.array([clip_value(a, b, c) for a, b, c in zip(x, lo, hi, strict=True)])
    assert got.tobytes() == want.tobytes()


def test_sqrt_below_is_the_root_compared():
    """d^2 against r^2 decides only where the root surely agrees: at the last bits around
    r^2 (where sqrt(d^2) rounds to r from below) the root decides."""
    rng = np.random.default_rng(4)
    checked = flips = 0
    for r in (2.0, 2.4, 0.7, 1.0 / 3.0, *rng.uniform(0.1, 10.0, 20)):
        r2 = r * r
        near = [r2]
        for _ in range(60):
            near.append(np.nextafter(near[-1], 0.0))
        up = [r2]
        for _ in range(60):
            up.append(np.nextafter(up[-1], np.inf))
        for d2 in [*near, *up, *rng.uniform(0.0, 2.0 * r2, 50)]:
            want = np.sqrt(d2) < r
            assert sqrt_below(d2, r) == want, (r, d2)
            checked += 1
            flips += int(want != (d2 < r2))
    assert flips > 0  # squares alone would decide some of these wrongly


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
    b, steps = SENSE_BLOCK + 2, 120  # two blocks of worlds, the second partial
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
    refs = {w: (Sensing(n=n, informed=np.zeros(n, bool), topology=sc.topology, tree_pairs=tp,
                        collision_scope=scope, radius_m=c.sensing_radius_m,
                        hysteresis_m=c.hysteresis_m),
                AvoidanceSwitch(goal_xy=(g.x_m, g.y_m), switch_radius_m=c.switch_radius_m,
                                informed=informed))
            for w in (0, 1, 2, 3, 4, 5, b - 2, b - 1)}  # the worlds compared
    state = _sense_state(b, n)
    rel, mask, in_set = np.empty((b, n, k, 2)), np.empty((b, n, k)), np.empty((b, n, k))
    goal_rel, heading, inf_out, avoid_out = (np.empty((b, n, 3)), np.empty((b, n)),
                                             np.empty((b, n)), np.empty((b, n)))
    avoid = state[-1]
    hyst_kept = switched = truncated = 0
    for t in range(steps):
        pose = np.ascontiguousarray(traj[t])
        for lo, hi in ((0, 5), (5, b)):  # two chunks, as two threads take them
            batch_sense_kernel(lo, hi, pose, pose, np.ones(b, bool), *_sense_args(sc),
                               np.zeros((1, 5, 4), np.uint64), *state, heading, rel, mask,
                               in_set, goal_rel, inf_out, avoid_out)
        np.testing.assert_array_equal(heading, pose[:, :, 2])
        np.testing.assert_array_equal(inf_out, np.broadcast_to(informed, (b, n)))
        np.testing.assert_array_equal(avoid_out, np.broadcast_to(avoid[:, None], (b, n)))
        for w, (sensing, switch) in refs.items():
            on = switch.update(pose[w, :, :2])
            graph = sensing.update(pose[w, :, :2])
            view = local_view(pose[w], graph, on, team, max_neighbours=k)
            assert avoid[w] == on
            np.testing.assert_array_equal(rel[w], view.rel)
            np.testing.assert_array_equal(mask[w] > 0.5, view.mask)
            np.testing.assert_array_equal(in_set[w] > 0.5, view.in_set)
            np.testing.assert_array_equal(goal_rel[w], view.goal_rel)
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


def _sense_args(sc, *, rows_a=None, round_trip=False):
    """batch_sense_kernel's arguments from ``radius`` to ``switch_radius`` for ``sc``."""
    c, g, sp = sc.constants, sc.goal, sc.perturbations.sensing
    n = sc.n
    tree = np.zeros((n, n), dtype=bool)
    tp = sc.tree_pairs()
    if len(tp):
        tree[tp[:, 0], tp[:, 1]] = True
    noise = sp.position_noise_m
    r, h = c.sensing_radius_m, c.hysteresis_m
    return (r, h, r + h + 6.0 * noise if noise > 0 else r + h, noise, sp.dropout_probability,
            sp.dropout_mode == "hold", sc.informed(),
            np.ones(n, bool) if rows_a is None else rows_a, tree, sc.topology == "tree",
            round_trip, g.x_m, g.y_m, g.theta_rad, c.switch_radius_m)


def _sense_state(b, n):
    """Fresh (active, held, held_rel, avoidance) of B worlds."""
    return (np.zeros((b, n, n), bool), np.zeros((b, n, n), bool), np.zeros((b, n, n, 2)),
            np.ones(b, bool))


FAULTS = {
    "noise+hold+heading+delays": ["perturbations.sensing.position_noise_m=0.08",
                                  "perturbations.sensing.dropout_probability=0.3",
                                  'perturbations.sensing.dropout_mode="hold"',
                                  "perturbations.sensing.heading_noise_rad=0.05",
                                  "perturbations.sensing.delay_steps=2",
                                  "perturbations.actuation.delay_steps=3"],
    "dropout absent": ["perturbations.sensing.dropout_probability=0.3",
                       "perturbations.actuation.delay_steps=1"],
    "noise, tree": ["perturbations.sensing.position_noise_m=0.05"],
}


def _sense_step(sc, b, k, state, streams, ring, count, pose, *, rows_a=None, round_trip=False,
                worlds=None, chunks=None):
    """One measured + sensed step of the kernels (the ``worlds`` that sense, default all, in
    ``chunks`` [(lo, hi), ...], default one); the observation arrays."""
    sp = sc.perturbations.sensing
    n = sc.n
    worlds = np.ones(b, bool) if worlds is None else worlds
    seen = np.empty_like(pose)
    out = {"heading": np.empty((b, n)), "rel": np.empty((b, n, k, 2)),
           "mask": np.empty((b, n, k)), "in_set": np.empty((b, n, k)),
           "goal_rel": np.empty((b, n, 3)), "informed": np.empty((b, n)),
           "avoid": np.empty((b, n))}
    for lo, hi in chunks or [(0, b)]:
        batch_measure_kernel(lo, hi, pose, worlds, ring, count, sp.heading_noise_rad, streams,
                             seen)
        batch_sense_kernel(lo, hi, pose, seen, worlds,
                           *_sense_args(sc, rows_a=rows_a, round_trip=round_trip), streams,
                           *state, out["heading"], out["rel"], out["mask"], out["in_set"],
                           out["goal_rel"], out["informed"], out["avoid"])
    return out, seen


@pytest.mark.parametrize("faults", list(FAULTS))
def test_faulty_sensing_and_delays_match_the_pipeline(faults):
    """Every robot sensing (the environments' pipeline: ``sense_informed=True``), every row on
    the run's streams: the kernels give Pipeline.sense + local_view and Pipeline.act, world
    by world, bit for bit, through noise, loss, held values, delays and the switch. Two
    blocks of worlds (the second partial) in two chunks; each world skips one step in 9
    (it senses only at the others); the first 5 and the last 3 are compared."""
    name = "paper-tree" if "tree" in faults else "paper"
    sc = load_scenario(name, overrides=FAULTS[faults])
    sp = sc.perturbations.sensing
    n, b, steps = sc.n, SENSE_BLOCK + 5, 150
    k = 3 if "tree" in faults else n - 1  # the K-nearest rule on measured distances
    seeds = [40 + w for w in range(b)]
    checked = [0, 1, 2, 3, 4, b - 3, b - 2, b - 1]
    pipes = {w: Pipeline(sc, rng=np.random.default_rng(seeds[w]), policy=None,
                         sense_informed=True, limits=False) for w in checked}
    team = Team.of(sc)
    rng = np.random.default_rng(5)
    traj = _random_walk(rng, b, n, steps, spread=2.0)
    traj[:, 0, 0, :2] = np.linspace([4.0, 0.0], [0.5, 0.0], steps)  # world 0: switch goes off
    state = _sense_state(b, n)
    streams = seed_states(seeds, STREAMS)
    d1 = sp.delay_steps + 1
    ring, count = np.zeros((b, d1, n, 3)), np.zeros(b, np.int64)
    a = sc.perturbations.actuation.delay_steps
    queue, qcount = np.zeros((b, a, n, 2)), np.zeros(b, np.int64)
    held_used = lost = 0
    prev = [{} for _ in range(b)]
    c = sc.constants
    skipped = 0
    for t in range(steps):
        pose = np.ascontiguousarray(traj[t])
        worlds = (np.arange(b) + t) % 9 != 4
        out, seen = _sense_step(sc, b, k, state, streams, ring, count, pose, worlds=worlds,
                                chunks=[(0, 3), (3, b)])
        cmd = rng.normal(size=(b, n, 2))
        applied = np.empty_like(cmd)
        batch_delay_kernel(0, b, cmd, queue, qcount, applied)
        for w, pipe in pipes.items():
            if not worlds[w]:
                np.testing.assert_array_equal(applied[w], pipe.act(cmd[w]))
                skipped += 1
                continue
            obs = pipe.sense(pose[w].copy(), 0.02 * t)
            view = obs.local(k)
            np.testing.assert_array_equal(seen[w], obs.pose)
            np.testing.assert_array_equal(out["heading"][w], view.heading)
            np.testing.assert_array_equal(out["rel"][w], view.rel)
            np.testing.assert_array_equal(out["mask"][w] > 0.5, view.mask)
            np.testing.assert_array_equal(out["in_set"][w] > 0.5, view.in_set)
            np.testing.assert_array_equal(out["goal_rel"][w], view.goal_rel)
            assert np.all(out["avoid"][w] == float(obs.avoidance_on))
            np.testing.assert_array_equal(out["informed"][w], team.informed.astype(float))
            np.testing.assert_array_equal(applied[w], pipe.act(cmd[w]))
            g = obs.graph
            now = {} if g.rel is None else {tuple(p): tuple(r)
                                            for p, r in zip(g.pairs, g.rel, strict=True)}
            held_used += sum(now[p] == prev[w].get(p) for p in now)  # noisy: equal = held
            prev[w] = now
            d = np.linalg.norm(obs.pose[:, None, :2] - obs.pose[None, :, :2], axis=-1)
            near = (d < c.sensing_radius_m) & ~np.eye(n, dtype=bool)
            sensed = np.zeros((n, n), bool)
            sensed[g.pairs[:, 0], g.pairs[:, 1]] = True
            lost += int(np.sum(near & ~sensed))
    assert not state[3][0]  # the switch went off in world 0
    assert skipped > 0
    assert (held_used > 0) == (sp.dropout_mode == "hold" and sp.position_noise_m > 0)
    if sp.position_noise_m == 0:  # exact distances: a robot within R missing was lost
        assert (lost > 0) == (sp.dropout_probability > 0)
    assert not np.array_equal(streams, seed_states(seeds, STREAMS))  # drawn from


def test_run_rows_draw_the_run_streams_and_round_trip():
    """Followers on the run's streams (rows_a), the informed robot on its own: the
    followers' rows are what the paper's law senses in `rendezvous run` (Pipeline with the
    nf policy), the informed rows a Sensing of their own on the ``*.informed`` streams; with
    round_trip the offsets are (p_i + m_ij) - p_i."""
    sc = load_scenario("paper", overrides=FAULTS["noise+hold+heading+delays"])
    sp, c = sc.perturbations.sensing, sc.constants
    n, b, steps, k = sc.n, 3, 120, sc.n - 1
    informed = sc.informed()
    seeds = [7, 8, 9]
    pipes = [Pipeline(sc, rng=np.random.default_rng(s), policy="nf") for s in seeds]
    others = [Sensing(n=n, informed=~informed, topology=sc.topology, tree_pairs=sc.tree_pairs(),
                      collision_scope=sc.collision_scope, radius_m=c.sensing_radius_m,
                      hysteresis_m=c.hysteresis_m, position_noise_m=sp.position_noise_m,
                      dropout_probability=sp.dropout_probability, dropout_mode=sp.dropout_mode,
                      noise_rng=substream(np.random.default_rng(s), "sensing.position.informed"),
                      dropout_rng=substream(np.random.default_rng(s), "sensing.dropout.informed"))
              for s in seeds]
    team = Team.of(sc)
    rng = np.random.default_rng(6)
    traj = _random_walk(rng, b, n, steps, spread=1.5)
    state, streams = _sense_state(b, n), seed_states(seeds, STREAMS)
    ring, count = np.zeros((b, sp.delay_steps + 1, n, 3)), np.zeros(b, np.int64)
    tripped = 0
    for t in range(steps):
        pose = np.ascontiguousarray(traj[t])
        out, _ = _sense_step(sc, b, k, state, streams, ring, count, pose, rows_a=~informed,
                             round_trip=True)
        for w in range(b):
            obs = pipes[w].sense(pose[w].copy(), 0.02 * t)
            g, h = obs.graph, others[w].update(obs.pose[:, :2])
            both = np.concatenate([g.pairs, h.pairs])
            order = np.lexsort((both[:, 1], both[:, 0]))
            rel = np.concatenate([g.rel, h.rel])[order]  # noise on: measured offsets
            pairs = both[order]
            in_nbr = np.ones(len(pairs), bool)
            graph = SensedGraph(pairs, in_nbr, in_nbr, *([None] * 3), rel=rel)
            view = local_view(obs.pose, graph, obs.avoidance_on, team, max_neighbours=k)
            own = obs.pose[:, None, :2]
            want = np.where(view.mask[..., None], (own + view.rel) - own, 0.0)
            np.testing.assert_array_equal(out["rel"][w], want)
            np.testing.assert_array_equal(out["mask"][w] > 0.5, view.mask)
            np.testing.assert_array_equal(out["in_set"][w] > 0.5, view.in_set)
            np.testing.assert_array_equal(out["heading"][w], view.heading)
            tripped += int(np.any(want != view.rel))
    assert tripped > 0  # the round trip changed some offsets


def _views(sc, rng, b, k):
    """Local views of B random layouts (the sensing kernel's output) and the avoidance bits."""
    n = sc.n
    pose = np.concatenate([rng.uniform(-1.5, 1.5, (b, n, 2)) + np.array([-6.0, 2.0]),
                           rng.uniform(-np.pi, np.pi, (b, n, 1))], axis=2)
    pose[1, 0, :2] = [0.3, -0.1]  # an informed robot near p*
    active, held, held_rel, avoid = _sense_state(b, n)
    avoid[2] = False
    rel, mask, in_set = np.empty((b, n, k, 2)), np.empty((b, n, k)), np.empty((b, n, k))
    goal_rel, scratch = np.empty((b, n, 3)), np.empty((3, b, n))
    args = list(_sense_args(sc))
    args[-1] = 0.0  # no switch
    batch_sense_kernel(0, b, pose, pose, np.ones(b, bool), *args,
                       np.zeros((1, 5, 4), np.uint64), active, held, held_rel, avoid,
                       scratch[0], rel, mask, in_set, goal_rel, scratch[1], scratch[2])
    return pose, rel, mask > 0.5, in_set > 0.5, goal_rel, avoid


@pytest.mark.parametrize("name,overrides", [
    ("paper", []),
    ("paper-tree", ["collision_scope=sensed", "controller.heading_mode=dipole_side"]),
    ("paper", ["goal.x_m=1.5", "goal.y_m=-0.5", "goal.theta_rad=0.7",
               "controller.sampled_gain_cap=true", "controller.goal_deadband_m=0.5"]),
])
def test_local_law_kernel_matches_navigation_function(name, overrides):
    sc = load_scenario(name, overrides=overrides)
    # two blocks of worlds, the second partial, in two chunks (as two threads call it)
    n, k, b = sc.n, sc.n - 1, LAW_BLOCK + 7
    rng = np.random.default_rng(2)
    pose, rel, mask, in_set, goal_rel, avoid = _views(sc, rng, b, k)
    heading = np.ascontiguousarray(pose[:, :, 2])
    sensed = mask if sc.collision_scope == "sensed" else in_set
    col = np.ascontiguousarray(sensed & avoid[:, None, None])
    k_v = np.broadcast_to(sc.k_v(), (b, n)) * rng.uniform(0.5, 2.0, (b, n))
    k_w = np.broadcast_to(sc.k_w(), (b, n)) * rng.uniform(0.5, 2.0, (b, n))
    cmd, phi = np.full((b, n, 2), np.nan), np.full((b, n), np.nan)
    for lo, hi in ((0, 30), (30, b)):
        batch_local_law_kernel(lo, hi, heading, rel, np.ascontiguousarray(in_set), col,
                               goal_rel, sc.informed(), np.ascontiguousarray(k_v),
                               np.ascontiguousarray(k_w), *_kernel_constants(sc.control_params()),
                               cmd, phi)
    team = Team.of(sc)
    for w in range(b):
        for compiled in (True, False) if w % 8 == 0 else (True,):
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


def test_consensus_kernel_matches_consensus():
    sc = load_scenario("paper")
    n, k, b = sc.n, sc.n - 1, 30
    rng = np.random.default_rng(8)
    pose, rel, mask, in_set, goal_rel, avoid = _views(sc, rng, b, k)
    mask[3] = False  # world 3: nobody sensed (followers stay put)
    goal_rel[4, 0, :2] = [0.01, 0.0]  # world 4: the informed robot within its stop radius
    heading = np.ascontiguousarray(pose[:, :, 2])
    cfg = ConsensusConfig(k_v=0.8, k_w=1.7)
    cmd = np.empty((b, n, 2))
    batch_consensus_kernel(0, b, heading, rel, mask.astype(float), goal_rel, sc.informed(),
                           cfg.k_v, cfg.k_w, cfg.stop_radius_m, cmd)
    team = Team.of(sc)
    pol = Consensus(team, config=cfg)
    for w in range(b):
        view = LocalView(heading=heading[w], rel=rel[w], mask=mask[w], in_set=in_set[w],
                         goal_rel=goal_rel[w], avoidance=np.full(n, avoid[w]),
                         informed=team.informed)
        out = pol(Observation(t_s=0.0, pose=np.full((n, 3), np.nan), graph=None,
                              avoidance_on=bool(avoid[w]), team=team, view=view))
        np.testing.assert_array_equal(cmd[w], out.cmd)
    assert np.all(cmd[3, 1:] == 0.0) and np.all(cmd[4, 0] == 0.0)
    assert np.count_nonzero(cmd) > b * n  # moving, turning


@pytest.mark.parametrize("individual,radii", [(False, "equal"), (True, "equal"),
                                               (False, "unequal"), (True, "unequal")])
def test_reward_kernel_matches_reward_module(individual, radii):
    over = [] if radii == "equal" else ["robots[2].body_radius_m=0.13",
                                        "robots[4].body_radius_m=0.07"]
    sc = load_scenario("paper", overrides=["rendezvous_tolerance_m=0.6", *over])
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
    batch_reward_kernel(0, b, pose, avoid, edges, sc.informed(), sc.body_radii(), g.x_m, g.y_m,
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
