"""The compiled fast paths against their plain numpy references.

Bit-identical where the kernels promise it (driver tick, command mapping, limits,
sensing, the whole MuJoCo control period and its signals), to ~1e-13 for the
control law. The pipeline's compiled twin for one world (core/pipeline_kernel.py, what
the batch engine steps) is the pipeline's fast path to the last bit and its numpy
reference to 1e-12, over pose sequences that switch avoidance off, sense through
hysteresis, faults and delays.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from rendezvous.core import kernels
from rendezvous.core.control import ControlParams, batch_law, control_batch
from rendezvous.core.kinematics import CommandLimits, limit_commands
from rendezvous.core.navigation import NavParams
from rendezvous.core.pipeline_kernel import pipeline_step
from rendezvous.core.sensing import Sensing
from rendezvous.run.loop import make_plant, run, simulate
from rendezvous.run.pipeline import Pipeline
from rendezvous.scenario import load_scenario
from rendezvous.scenario.robot import RobotPhysics
from rendezvous.sim.motor import MotorDriver


def test_all_finite():
    assert kernels.all_finite(np.zeros((3, 2)))
    for bad in (np.nan, np.inf, -np.inf):
        a = np.zeros((3, 2))
        a[2, 1] = bad
        assert not kernels.all_finite(a)


# ----------------------------------------------------------------------------- motor driver


@pytest.mark.parametrize("cap", [None, 0.8])
def test_driver_twin_is_bit_identical(cap):
    robots = [RobotPhysics(), RobotPhysics().with_overrides(encoder_counts=0),
              RobotPhysics().with_overrides(wheel_accel_max_radps2=20.0),
              RobotPhysics().with_overrides(encoder_window_s=0.004)]
    ref = MotorDriver(robots, dt_s=0.002, torque_limit_nm=cap)
    fast = MotorDriver(robots, dt_s=0.002, torque_limit_nm=cap)
    rng = np.random.default_rng(1)
    angle = np.zeros((4, 2))
    saturated = 0
    for k in range(2000):
        if k % 10 == 0:
            cmd = rng.normal(0.0, [0.3, 2.0], (4, 2))
            ref.set_command(cmd)
            target, saturation = fast.wheel_target.copy(), fast.saturation.copy()
            fast.set_command(cmd)
            r, track, wmax, tgt, sat = fast.command_kernel_args()
            tgt[:] = target
            sat[:] = saturation
            kernels.driver_command(cmd, r, track, wmax, tgt, sat)  # the command twin
            np.testing.assert_array_equal(fast.wheel_target, ref.wheel_target)
            np.testing.assert_array_equal(fast.saturation, ref.saturation)
        speed = rng.normal(0.0, 5.0, (4, 2))
        angle = angle + speed * 0.002
        a = ref.step(wheel_angle_rad=angle, wheel_speed_radps=speed)
        b = fast.step(wheel_angle_rad=angle, wheel_speed_radps=speed, compiled=True)
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(ref.saturated, fast.saturated)
        saturated += int(ref.saturated.sum())
    for name in ("wheel_ref", "measured_speed", "torque", "torque_low", "torque_high"):
        np.testing.assert_array_equal(getattr(ref, name), getattr(fast, name))
    assert saturated > 0  # the clamp and the anti-windup were exercised


def test_driver_compiled_step_checks_shapes():
    drv = MotorDriver([RobotPhysics()], dt_s=0.002)
    with pytest.raises(Exception, match="wheel_angle_rad"):
        drv.step(wheel_angle_rad=np.zeros((2, 2)), wheel_speed_radps=np.zeros((1, 2)),
                 compiled=True)


# ----------------------------------------------------------------------------- control law


def _random_team(rng, n):
    pose = np.column_stack([rng.uniform(-4, 4, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    informed = np.zeros(n, bool)
    informed[: max(1, n // 8)] = True
    return pose, informed


@pytest.mark.parametrize("mode", ["paper", "dipole_side"])
@pytest.mark.parametrize("cap", [None, 0.02])
@pytest.mark.parametrize("deadband", [0.0, 0.5])
def test_control_twin_matches_reference(mode, cap, deadband):
    rng = np.random.default_rng(2)
    params = ControlParams(nav=NavParams(), goal_xy=(1.0, -2.0), goal_theta_rad=0.7,
                           heading_mode=mode, step_dt_s=cap, goal_deadband_m=deadband)
    worst = 0.0
    for trial in range(15):
        n = int(rng.integers(2, 30))
        pose, informed = _random_team(rng, n)
        if trial == 0:
            pose[0, :2] = params.goal_xy  # the informed robot exactly at p*
        if trial == 1:
            pose[n - 1, :2] = pose[n - 2, :2]  # two robots on top of each other
        g = Sensing(n=n, informed=informed, topology="proximity", radius_m=2.0).update(
            pose[:, :2])
        col = g.col_mask & (rng.random(g.col_mask.shape) < 0.8)
        kv, kw = rng.uniform(1, 60, n), rng.uniform(1, 3, n)
        args = dict(informed=informed, nbr_idx=g.nbr_idx, nbr_mask=g.nbr_mask, col_mask=col,
                    k_v=kv, k_w=kw, params=params)
        a = control_batch(pose, **args)
        b = control_batch(pose, **args, compiled=True)
        c = batch_law(params, informed=informed, k_v=kv, k_w=kw, compiled=True)(
            pose, g.nbr_idx, g.nbr_mask, col)
        for field in ("cmd", "phi", "grad", "theta_d", "theta_err", "theta_d_dot"):
            x, y = getattr(a, field), getattr(b, field)
            np.testing.assert_array_equal(y, getattr(c, field))
            np.testing.assert_array_equal(np.isfinite(x), np.isfinite(y))
            ok = np.isfinite(x)
            diff = np.abs(x[ok] - y[ok])
            if field in ("theta_d", "theta_err"):
                diff = np.abs(np.angle(np.exp(1j * (x[ok] - y[ok]))))
            rel = diff / np.maximum(np.abs(x[ok]), 1.0)
            worst = max(worst, float(rel.max(initial=0.0)))
    assert worst < 1e-9


def test_batch_law_numpy_is_control_batch():
    rng = np.random.default_rng(4)
    pose, informed = _random_team(rng, 12)
    params = ControlParams(goal_xy=(0.5, 0.5))
    g = Sensing(n=12, informed=informed, topology="proximity", radius_m=2.0).update(pose[:, :2])
    a = control_batch(pose, informed=informed, nbr_idx=g.nbr_idx, nbr_mask=g.nbr_mask,
                      col_mask=g.col_mask, k_v=3.0, k_w=2.0, params=params)
    b = batch_law(params, informed=informed, k_v=3.0, k_w=2.0)(pose, g.nbr_idx, g.nbr_mask,
                                                               g.col_mask)
    np.testing.assert_array_equal(a.cmd, b.cmd)
    with pytest.raises(ValueError, match="pose must have shape"):
        batch_law(params, informed=informed, k_v=3.0, k_w=2.0, compiled=True)(
            pose[:5], g.nbr_idx, g.nbr_mask, g.col_mask)


# ----------------------------------------------------------------------------- limits, sensing


def test_limit_twin_is_bit_identical():
    rng = np.random.default_rng(5)
    n = 50
    limits = CommandLimits(v_max_mps=np.where(rng.random(n) < 0.2, np.inf, 0.22),
                           omega_max_radps=2.84, wheel_speed_max_radps=6.0,
                           wheel_radius_m=0.033, track_m=0.16)
    cmd = rng.normal(0.0, [0.5, 4.0], (n, 2))
    cmd[0] = 0.0
    out = np.empty((n, 2))
    arrs = [np.ascontiguousarray(np.broadcast_to(np.asarray(a, float), (n,)))
            for a in (limits.v_max_mps, limits.omega_max_radps, limits.wheel_speed_max_radps,
                      limits.wheel_radius_m, limits.track_m)]
    kernels.limit_kernel(cmd, *arrs, out)
    np.testing.assert_array_equal(out, limit_commands(cmd, limits))


@pytest.mark.parametrize("n", [1, 2, 6, 50, 150])
@pytest.mark.parametrize("topology", ["proximity", "tree"])
@pytest.mark.parametrize("scope", ["neighbours", "sensed"])
@pytest.mark.parametrize("hysteresis", [0.0, 0.05])
def test_sensing_twin_is_bit_identical(n, topology, scope, hysteresis):
    rng = np.random.default_rng(n)
    informed = np.zeros(n, bool)
    informed[0] = True
    tree = (np.column_stack([np.arange(1, n), rng.integers(0, np.maximum(1, np.arange(1, n)))])
            if n > 1 else None)
    kw = dict(n=n, informed=informed, topology=topology, tree_pairs=tree, collision_scope=scope,
              radius_m=2.0, hysteresis_m=hysteresis)
    ref, fast = Sensing(**kw), Sensing(**kw, compiled=True)
    p = rng.uniform(-1.0, 1.0, (n, 2)) * np.sqrt(n) * 1.5
    sizes = set()
    for _ in range(25):
        p = p + rng.normal(0.0, 0.05, (n, 2))
        a, b = ref.update(p), fast.update(p)
        for field in ("pairs", "in_nbr", "in_col", "nbr_idx", "nbr_mask", "col_mask"):
            x, y = getattr(a, field), getattr(b, field)
            assert x.shape == y.shape and np.array_equal(x, y), field
        np.testing.assert_array_equal(ref._active, fast._active)
        sizes.add(len(a.pairs))
    if n >= 6:
        assert max(sizes) > 0


def test_faulty_sensing_stays_on_the_reference():
    s = Sensing(n=3, informed=[True, False, False], topology="proximity", radius_m=2.0,
                position_noise_m=0.01, noise_rng=np.random.default_rng(0), compiled=True)
    assert not s._compiled


# ----------------------------------------------------------------------------- MuJoCo plant


def _drive(sc, fast: bool, cmds):
    plant = make_plant(sc, "mujoco", rng=np.random.default_rng(0), fast_path=fast)
    plant.reset()
    out = []
    for c in cmds:
        plant.step(c)
        rec = plant.record()
        rec["pose"] = plant.pose()
        rec["qvel"] = plant.data.qvel.copy()
        rec["time"] = np.array(plant.time_s)
        out.append(rec)
    return plant, out


def _assert_same(a_recs, b_recs):
    for a, b in zip(a_recs, b_recs, strict=True):
        assert a.keys() == b.keys()
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def _commands(rng, steps, n):
    return np.stack([rng.uniform(-0.05, 0.25, (steps, n)), rng.normal(0.0, 1.5, (steps, n))],
                    axis=-1)


def test_plant_fast_path_is_bit_identical_with_contacts():
    sc = load_scenario("swarm", overrides=["swarm.n=12"]).for_backend("mujoco")
    cmds = _commands(np.random.default_rng(5), 150, sc.n)
    fast_plant, fast = _drive(sc, True, cmds)
    _, ref = _drive(sc, False, cmds)
    _assert_same(fast, ref)
    assert max(r["contact_force"].max() for r in fast) > 0.5  # robots did collide
    np.testing.assert_array_equal(fast_plant.last_good_state.qpos, fast_plant.data.qpos)


def test_plant_fast_path_is_bit_identical_with_perturbations():
    sc = load_scenario("paper", overrides=[
        "perturbations.friction.patches=[{x_m=-13.0, y_m=5.5, radius_m=0.5, mu=0.05}]",
        'perturbations.stuck_wheel.robot="f2"', "perturbations.stuck_wheel.time_s=0.5",
        "perturbations.motor.torque_limit_scale=0.3"]).for_backend("mujoco")
    cmds = _commands(np.random.default_rng(6), 60, sc.n)
    _, fast = _drive(sc, True, cmds)
    _, ref = _drive(sc, False, cmds)
    _assert_same(fast, ref)
    assert min(r["wheel_mu"].min() for r in fast) == pytest.approx(0.05)
    assert max(r["torque_saturated"].max() for r in fast) > 0.0


def test_fast_path_fault_matches_the_reference(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warning to ./MUJOCO_LOG.TXT
    sc = load_scenario("paper").for_backend("mujoco")
    cmds = _commands(np.random.default_rng(7), 10, sc.n)
    errors, states = [], []
    for fast in (True, False):
        plant, _ = _drive(sc, fast, cmds)
        plant.data.qvel[plant.built.wheel_qvel_adr[1, 0]] = np.nan
        with pytest.raises(Exception, match="mjWARN_BADQVEL") as info:
            plant.step(cmds[0])
        errors.append((str(info.value), info.value.time_s))
        states.append(plant.last_good_state)
        assert np.all(np.isfinite(plant.data.qvel)) and plant.time_s == pytest.approx(0.2)
    assert errors[0] == errors[1]
    np.testing.assert_array_equal(states[0].qpos, states[1].qpos)
    assert states[0].time_s == states[1].time_s


def test_layout_reads_back_the_bindings():
    from rendezvous.sim.plants import _fastloop

    sc = load_scenario("swarm", overrides=["swarm.n=6"]).for_backend("mujoco")
    plant = make_plant(sc, "mujoco", rng=np.random.default_rng(0))
    d = plant.data
    import ctypes

    lay = _fastloop.LAYOUT
    assert ctypes.c_int.from_address(d._address + lay["ncon"]).value == d.ncon > 0
    assert ctypes.c_uint64.from_address(d._address + lay["contact"]).value == \
        d.contact.dist.ctypes.data
    assert lay["contact_size"] == d.contact.geom.strides[0]
    assert _fastloop.libmujoco_path().name.startswith(("libmujoco", "mujoco"))
    assert mujoco.__version__.startswith("4.")


def test_closed_loop_fast_and_reference_agree_over_a_short_run(tmp_path):
    sc = load_scenario("paper", overrides=["duration_s=2.0"])
    for backend in ("kinematic", "mujoco"):
        a = run(sc, backend=backend, out=tmp_path / f"{backend}-fast")
        b = run(sc, backend=backend, out=tmp_path / f"{backend}-ref", fast_path=False)
        np.testing.assert_allclose(a.trajectory.arrays["pose"], b.trajectory.arrays["pose"],
                                   rtol=0, atol=1e-9)
        assert '"fast_path": true' in (tmp_path / f"{backend}-fast" / "run.json").read_text()
        assert '"fast_path": false' in (tmp_path / f"{backend}-ref" / "run.json").read_text()


def test_simulate_is_deterministic_on_the_fast_path():
    sc = load_scenario("paper", overrides=["duration_s=1.0"]).for_backend("mujoco")
    runs = []
    for _ in range(2):
        rng = np.random.default_rng(0)
        plant = make_plant(sc, "mujoco", rng=rng)
        runs.append(simulate(sc, plant, rng=rng).arrays)
    for key in runs[0]:
        np.testing.assert_array_equal(runs[0][key], runs[1][key], err_msg=key)


# ----------------------------------------------------------------------------- pipeline twin


def _poses(n: int, steps: int, seed: int) -> np.ndarray:
    """A team walking from about 14 m out onto p* = 0, jittering (sensed pairs come and
    go through R and R + h; the informed robot 0 ends inside the switch radius)."""
    rng = np.random.default_rng(seed)
    start = np.column_stack([rng.uniform(-15.0, -12.0, n), rng.uniform(4.0, 7.0, n),
                             rng.uniform(-np.pi, np.pi, n)])
    end = np.column_stack([rng.uniform(-1.0, 1.0, n), rng.uniform(-1.0, 1.0, n),
                           rng.uniform(-np.pi, np.pi, n)])
    end[0] = (0.3, -0.2, 0.1)
    s = np.linspace(0.0, 1.0, steps)[:, None, None]
    out = (1.0 - s) * start + s * end + rng.normal(0.0, 0.05, (steps, n, 3))
    out[..., 2] = np.angle(np.exp(1j * out[..., 2]))
    return out


@pytest.mark.parametrize("name, sets", [
    ("paper", []),
    ("paper", ["perturbations.sensing.delay_steps=3", "perturbations.actuation.delay_steps=4"]),
    ("paper-tree", ['collision_scope="sensed"', "perturbations.actuation.delay_steps=1"]),
    ("paper", ["controller.limit_commands=false", "constants.hysteresis_m=0.0"]),
    ("paper", ["perturbations.sensing.position_noise_m=0.05",
               "perturbations.sensing.dropout_probability=0.3",
               'perturbations.sensing.dropout_mode="hold"',
               "perturbations.sensing.heading_noise_rad=0.03",
               "perturbations.sensing.delay_steps=2", "perturbations.actuation.delay_steps=1"]),
    ("paper", ["perturbations.sensing.dropout_probability=0.3"]),  # exact offsets, losses
    ("paper", ["perturbations.sensing.dropout_probability=0.3",  # held values only
               'perturbations.sensing.dropout_mode="hold"', "constants.hysteresis_m=0.0"]),
    ("paper-tree", ['collision_scope="sensed"', "perturbations.sensing.position_noise_m=0.03",
                    "perturbations.sensing.heading_noise_rad=0.01"]),
    ("paper", ["goal.x_m=0.75", "goal.y_m=-0.5"]),  # p* off the origin, x != y
])
def test_pipeline_twin_is_the_pipeline(name, sets):
    sc = load_scenario(name, overrides=sets).for_backend("kinematic")
    poses = _poses(sc.n, 400, seed=len(sets))
    fast = Pipeline(sc, rng=np.random.default_rng(0))
    ref = Pipeline(sc, rng=np.random.default_rng(0), fast_path=False)
    cfg, state, out = fast.kernel_args()
    switched = False
    for k, pose in enumerate(poses):
        a = fast.step(pose, 0.02 * k)
        r = ref.step(pose, 0.02 * k)
        on = pipeline_step(np.ascontiguousarray(pose), cfg, state, out)
        assert on == a.avoidance_on == r.avoidance_on
        switched |= not on
        adj = np.zeros((sc.n, sc.n), bool)
        nb = a.graph.neighbour_pairs()
        adj[nb[:, 0], nb[:, 1]] = True
        np.testing.assert_array_equal(out[4], adj)
        for got, want, alt in ((out[0], a.cmd, r.cmd), (out[1], a.phi, r.phi),
                               (out[2], a.cmd_limited, r.cmd_limited),
                               (out[3], a.cmd_applied, r.cmd_applied)):
            np.testing.assert_array_equal(got, want)
            np.testing.assert_allclose(got, alt, rtol=1e-12, atol=1e-12)
    assert switched  # the switch radius of the paper (1.5 m) was reached


def test_pipeline_twin_without_limits_leaves_the_commands_alone():
    """Pipeline(limits=False) (the env's: the action box and the motor driver limit) on a
    scenario whose limit_commands is on: the twin does not limit either, and the walk
    gives commands beyond the robots' limits, so a twin that limited would differ."""
    sc = load_scenario("paper").for_backend("kinematic")
    assert sc.command_limits() is not None
    poses = _poses(sc.n, 200, seed=5)
    fast = Pipeline(sc, rng=np.random.default_rng(0), limits=False)
    cfg, state, out = fast.kernel_args()
    lim = sc.command_limits()
    beyond = False
    for k, pose in enumerate(poses):
        a = fast.step(pose, 0.02 * k)
        pipeline_step(np.ascontiguousarray(pose), cfg, state, out)
        np.testing.assert_array_equal(a.cmd_limited, a.cmd)
        for got, want in ((out[0], a.cmd), (out[2], a.cmd_limited), (out[3], a.cmd_applied)):
            np.testing.assert_array_equal(got, want)
        beyond |= bool((np.abs(a.cmd[:, 0]) > lim.v_max_mps).any()
                       or (np.abs(a.cmd[:, 1]) > lim.omega_max_radps).any())
    assert beyond


def test_pipeline_twin_only_where_it_exists():
    sc = load_scenario("paper", overrides=["perturbations.sensing.position_noise_m=0.01"])
    assert Pipeline(sc, rng=np.random.default_rng(0)).has_compiled_twin  # faults too
    pipe = Pipeline(sc, rng=np.random.default_rng(0), fast_path=False)
    assert not pipe.has_compiled_twin
    with pytest.raises(ValueError, match="no compiled twin"):
        pipe.kernel_args()
    assert not Pipeline(load_scenario("paper"), rng=np.random.default_rng(0),
                        policy="consensus").has_compiled_twin


def test_a_pipeline_step_gives_the_policy_its_time_and_nan_phi_without_one():
    """Pipeline.step observes at the time of the step (the observation the policy gets:
    its t_s, which nf_robust's timers read) and, for a policy without a navigation
    function (consensus), records phi as N NaNs."""
    sc = load_scenario("paper").for_backend("kinematic")
    pipe = Pipeline(sc, rng=np.random.default_rng(0), policy="consensus")
    step = pipe.step(sc.poses(), 2.375)
    assert step.obs.t_s == 2.375
    assert step.phi.shape == (sc.n,) and np.isnan(step.phi).all()


def test_the_pipeline_senses_from_the_informed_rows_only_for_policies_that_ask():
    """barrier (senses_informed) gets graph rows for the informed robot 0; nf does not:
    at the paper's start, robot 0 has sensed pairs only with barrier."""
    sc = load_scenario("paper").for_backend("kinematic")
    rows = {}
    for name in ("nf", "barrier"):
        obs = Pipeline(sc, rng=np.random.default_rng(0), policy=name).sense(sc.poses(), 0.0)
        rows[name] = set(obs.graph.pairs[:, 0].tolist())
    informed = set(np.flatnonzero(sc.informed()).tolist())
    assert informed and not rows["nf"] & informed and informed <= rows["barrier"]


def test_the_random_policy_draws_from_its_named_sub_stream():
    """The random policy of a run seeded s draws from substream(default_rng(s),
    "policy.random") (the name is part of a run's reproducibility): its first command is
    that stream's uniform draw scaled to each robot's limits."""
    from rendezvous.policies import make
    from rendezvous.scenario.perturb import substream

    sc = load_scenario("paper").for_backend("kinematic")
    pipe = Pipeline(sc, rng=np.random.default_rng(7), policy="random")
    got = pipe.step(sc.poses(), 0.0).cmd
    want = make("random", sc, rng=substream(np.random.default_rng(7), "policy.random"))(
        pipe.sense(sc.poses(), 0.0)).cmd
    np.testing.assert_array_equal(got, want)
    other = make("random", sc, rng=substream(np.random.default_rng(7), "policy.other"))(
        pipe.sense(sc.poses(), 0.0)).cmd
    assert not np.array_equal(got, other)


def test_the_reference_pipeline_evaluates_the_numpy_law():
    """fast_path=False is the plain reference all the way: the nf policy it builds runs the
    numpy law (compiled False); the fast path's runs the compiled twin."""
    sc = load_scenario("paper").for_backend("kinematic")
    assert Pipeline(sc, rng=np.random.default_rng(0)).policy.compiled is True
    assert Pipeline(sc, rng=np.random.default_rng(0), fast_path=False).policy.compiled is False


def test_pipeline_reset_resets_the_policy_and_limits_false_passes_commands_through():
    """Pipeline.reset() resets its policy (a stateful policy starts again), and with
    limits=False the command applied is the policy's own, beyond the robots' limits."""
    from rendezvous.policies.base import PolicyOutput

    sc = load_scenario("paper").for_backend("kinematic")

    class Fast:
        """Drives every robot at 3.5 m/s (far beyond the TurtleBot3's 0.22), counts resets."""
        name = "fast"
        resets = 0

        def reset(self):
            self.resets += 1

        def __call__(self, obs):
            return PolicyOutput(cmd=np.tile([3.5, 0.25], (sc.n, 1)))

    pol = Fast()
    for limits in (True, False):
        pipe = Pipeline(sc, rng=np.random.default_rng(0), policy=pol, limits=limits)
        before = pol.resets
        pipe.reset()
        assert pol.resets == before + 1
        step = pipe.step(sc.poses(), 0.0)
        if limits:
            assert np.all(step.cmd_limited[:, 0] < 3.5)
        else:
            np.testing.assert_array_equal(step.cmd_limited, np.tile([3.5, 0.25], (sc.n, 1)))
