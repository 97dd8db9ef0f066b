"""Perturbations (rendezvous.scenario.perturb): each does what it says, measured on the plant."""

from __future__ import annotations

import json
import math
import re

import mujoco
import numpy as np
import pytest

from rendezvous.core.control import control_batch
from rendezvous.core.graph import padded_neighbours
from rendezvous.core.sensing import Sensing
from rendezvous.errors import ScenarioError
from rendezvous.run.loop import make_plant, metrics_of, run, simulate
from rendezvous.scenario import load_scenario, parse_scenario
from rendezvous.scenario.perturb import Perturbations, substream

ONE_ROBOT = ("robots=[{name='leader', x_m=-2.0, y_m=1.0, theta_rad=0.3, informed=true, "
             "k_v=60.0}]")


def scenario(*overrides, backend="mujoco", duration=2.0, seed=None):
    sc = load_scenario("paper", overrides=[f"duration_s={duration}", *overrides], seed=seed)
    return sc.for_backend(backend)


def simulated(sc, backend="mujoco"):
    rng = np.random.default_rng(sc.seed)
    plant = make_plant(sc, backend, rng=rng)
    traj = simulate(sc, plant, rng=rng)
    return plant, traj, metrics_of(sc, traj)


def wheel_floor_mu(plant) -> dict[tuple[int, int], float]:
    """{(robot, wheel): contact mu} of every wheel-floor contact now."""
    b, d = plant.built, plant.data
    of = {int(g): (i, k) for (i, k), g in np.ndenumerate(b.wheel_geom_ids)}
    out = {}
    for c in d.contact[: d.ncon]:
        g1, g2 = int(c.geom1), int(c.geom2)
        if b.floor_geom_id in (g1, g2):
            hit = of.get(g2 if g1 == b.floor_geom_id else g1)
            if hit is not None:
                out[hit] = float(c.friction[0])
    return out


# ----------------------------------------------------------------------------- schema


def test_defaults_perturb_nothing_and_are_not_written():
    sc = load_scenario("paper")
    assert sc.perturbations == Perturbations()
    assert sc.perturbations.active() == ()
    assert "perturbations" not in sc.raw


@pytest.mark.parametrize("override, field, message", [
    ("perturbations.motor.torque_limit_scale=0", "perturbations.motor.torque_limit_scale",
     "must be in (0, 1], got 0"),
    ("perturbations.motor.torque_limit_scale=1.5", "perturbations.motor.torque_limit_scale",
     "must be in (0, 1], got 1.5"),
    ("perturbations.friction.wheel_mu_scale=-1", "perturbations.friction.wheel_mu_scale",
     "must be in (0, 10], got -1"),
    ("perturbations.sensing.dropout_probability=1.0",
     "perturbations.sensing.dropout_probability", "must be in [0, 1), got 1"),
    ("perturbations.sensing.delay_steps=-1", "perturbations.sensing.delay_steps",
     "must be in [0, 100000], got -1"),
    ("perturbations.sensing.delay_steps=1.5", "perturbations.sensing.delay_steps",
     "must be an integer"),
    ("perturbations.sensing.dropout_mode='skip'", "perturbations.sensing.dropout_mode",
     "must be one of absent, hold"),
    ("perturbations.mismatch.wheel_radius_scale=3", "perturbations.mismatch.wheel_radius_scale",
     "must be in [0.5, 2], got 3"),
    ("perturbations.stuck_wheel.robot='f9'", "perturbations.stuck_wheel.robot",
     "unknown robot 'f9'"),
    ("perturbations.stuck_wheel.wheel='middle'", "perturbations.stuck_wheel.wheel",
     "must be one of left, right"),
    ("perturbations.motor.torque_limt_scale=0.5", "perturbations.motor.torque_limt_scale",
     "unknown field"),
    ("perturbations.wind.speed=1", "perturbations.wind", "unknown field"),
    ("perturbations.friction.patches=[{x_m=0.0, y_m=0.0, radius_m=1.0}]",
     "perturbations.friction.patches[0].mu", "missing required field"),
    ("perturbations.body.mass_scale=0.1", "perturbations.body.mass_scale",
     "must be in [0.2, 10], got 0.1"),
])
def test_invalid_perturbations_name_the_field_and_range(override, field, message):
    with pytest.raises(ScenarioError) as e:
        load_scenario("paper", overrides=[override])
    assert e.value.field == field
    assert message in str(e.value)


def test_resolved_scenario_round_trips_through_toml():
    sc = load_scenario("paper", overrides=[
        "perturbations.friction.patches=[{x_m=-8.0, y_m=4.0, radius_m=1.5, mu=0.05}]",
        "perturbations.friction.robots=['f2', 3]", "perturbations.stuck_wheel.robot=2",
        "perturbations.sensing.position_noise_m=0.02"])
    assert sc.perturbations.friction.robots == (2, 3)
    assert sc.perturbations.stuck_wheel.robot == 2
    import tomllib

    again = parse_scenario(tomllib.loads(sc.to_toml()))
    assert again.perturbations == sc.perturbations
    assert again.raw["perturbations"]["stuck_wheel"]["robot"] == "f2"


def test_substreams_are_seeded_and_independent_of_call_order():
    a = np.random.default_rng(7)
    x1 = substream(a, "sensing.position").random(3)
    y1 = substream(a, "sensing.dropout").random(3)
    b = np.random.default_rng(7)
    y2 = substream(b, "sensing.dropout").random(3)
    x2 = substream(b, "sensing.position").random(3)
    assert np.array_equal(x1, x2) and np.array_equal(y1, y2) and not np.array_equal(x1, y1)
    assert not np.array_equal(x1, substream(np.random.default_rng(8), "sensing.position")
                              .random(3))
    assert np.array_equal(a.random(2), np.random.default_rng(7).random(2))  # not advanced


# ----------------------------------------------------------------------------- friction


def test_configured_mu_is_the_wheel_floor_contact_friction_and_patches_lower_it():
    """mu x 0.3 for every robot, spread off; f1 starts on a patch of mu 0.05: the
    contact friction (data.contact.friction) is 0.3 under every wheel but f1's, and
    0.05 under f1's (a floor geom of low mu alone would change nothing: max rule)."""
    sc = scenario("perturbations.friction.wheel_mu_scale=0.3",
                  "perturbations.friction.patches=[{x_m=-13.2, y_m=6.8, radius_m=0.4, mu=0.05}]")
    plant = make_plant(sc, "mujoco", rng=np.random.default_rng(0))
    for _ in range(5):
        plant.step(np.zeros((sc.n, 2)))
    mu = wheel_floor_mu(plant)
    assert len(mu) == 2 * sc.n
    for (i, _), m in mu.items():
        assert m == pytest.approx(0.05 if sc.robots[i].name == "f1" else 0.3, abs=1e-12)
    assert plant.model.geom_friction[plant.built.floor_geom_id, 0] <= 0.05
    rec = plant.record()
    assert rec["wheel_mu"][1].tolist() == [0.05, 0.05] and rec["wheel_mu"][0, 0] == 0.3
    plant.reset()  # the runtime friction is restored
    assert plant.model.geom_friction[plant.built.wheel_geom_ids[1], 0].tolist() == [0.3, 0.3]


def test_a_wheel_that_drives_onto_a_patch_gets_its_mu_and_slips_more():
    """The leader drives straight into a patch of mu 0.02 and accelerates on it."""
    base = [ONE_ROBOT, "perturbations.friction.wheel_mu_scale=1.0"]
    patch = "perturbations.friction.patches=[{x_m=-1.85, y_m=1.05, radius_m=0.08, mu=0.02}]"
    sc = scenario(*base, patch, duration=2.0)
    plant = make_plant(sc, "mujoco", rng=np.random.default_rng(0))
    mus, slips = [], []
    for k in range(100):
        plant.step(np.array([[0.2 if k < 50 else -0.2, 0.0]]))
        mus.append(wheel_floor_mu(plant).get((0, 0)))
        slips.append(np.abs(plant.slip()[0]).max())
    assert 0.02 in mus and 1.0 in mus  # on and off the patch
    on = [s for m, s in zip(mus, slips, strict=True) if m == 0.02]
    assert max(on) > 0.1  # braking on mu 0.02 slides


def test_friction_spread_is_per_robot_and_seeded():
    def mus(seed):
        sc = scenario("perturbations.friction.wheel_mu_spread=0.5", seed=seed)
        plant = make_plant(sc, "mujoco", rng=np.random.default_rng(sc.seed))
        return plant.model.geom_friction[plant.built.wheel_geom_ids[:, 0], 0]

    a, b, c = mus(0), mus(0), mus(1)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert np.all((a >= 0.5) & (a <= 1.5)) and np.ptp(a) > 0.05


# ----------------------------------------------------------------------------- actuators


def test_stuck_wheel_stays_at_zero_speed():
    sc = scenario("perturbations.stuck_wheel.robot='f1'", "perturbations.stuck_wheel.time_s=1.0",
                  duration=3.0)
    plant, tr, m = simulated(sc)
    t, ws = tr.arrays["t"], tr.arrays["wheel_speed"][:, 1, 0]  # f1, left wheel
    assert np.abs(ws[(t > 0.3) & (t < 1.0)]).max() > 1.0  # it was turning
    assert np.abs(ws[t >= 1.02]).max() < 1e-3  # measured 4.5e-6 rad/s
    assert np.abs(tr.arrays["wheel_speed"][t >= 1.02, 1, 1]).max() > 1.0  # the other one turns
    assert not m["nan_detected"] and tr.fault is None
    plant.reset()  # the jam is undone on reset
    assert plant.model.dof_armature[plant.built.wheel_dof_adr[1, 0]] == pytest.approx(0.024)


def test_ten_percent_torque_limit_saturates_and_is_reported():
    _, tr, m = simulated(scenario("perturbations.motor.torque_limit_scale=0.1", duration=3.0))
    _, tr0, m0 = simulated(scenario(duration=3.0))
    assert np.abs(tr.arrays["torque"]).max() <= 0.15 + 1e-12  # 0.1 x 1.5 N m
    assert np.abs(tr0.arrays["torque"]).max() > 1.0
    # measured: 0.53 with the clamp, 0.11 without (acceleration from rest)
    assert m["torque_saturation_fraction"] > 0.4 and m0["torque_saturation_fraction"] < 0.2
    assert m["torque_saturation_time_s"] == pytest.approx(m["torque_saturation_fraction"] * 3.0)
    assert m["torque_saturation_max_wheel_fraction"] >= m["torque_saturation_fraction"]


def test_motor_curve_and_speed_limit_scales_reach_the_driver_and_the_model():
    sc = scenario("perturbations.motor.stall_torque_scale=0.5",
                  "perturbations.motor.no_load_speed_scale=2.0",
                  "perturbations.motor.wheel_speed_limit_scale=0.5",
                  "perturbations.motor.robots=[1]")
    plant = make_plant(sc, "mujoco", rng=np.random.default_rng(0))
    _, rng_hi = plant.model.actuator_ctrlrange[plant.built.actuator_ids[:2, 0]].T
    assert rng_hi.tolist() == [1.5, 0.75]
    plant.driver.set_command(np.tile([10.0, 0.0], (sc.n, 1)))
    assert plant.driver.wheel_target[0].max() == pytest.approx(6.0)
    assert plant.driver.wheel_target[1].max() == pytest.approx(3.0)
    assert plant.driver._w_nl[1, 0] == pytest.approx(2 * plant.driver._w_nl[0, 0])
    # the controller's belief (command limits) is the scenario's, not the driver's
    assert sc.command_limits().wheel_speed_max_radps.tolist() == [6.0] * sc.n


@pytest.mark.parametrize("field, scale, check", [
    ("wheel_radius_scale", 0.9, "v"), ("track_scale", 1.25, "omega")])
def test_geometry_mismatch_scales_what_the_plant_does(field, scale, check):
    """The plant's wheel radius (track) is scale x what the driver believes: a
    straight command moves at 0.9 v; a spin turns at omega / 1.25."""
    sc = scenario(ONE_ROBOT, f"perturbations.mismatch.{field}={scale}")
    plant = make_plant(sc, "mujoco", rng=np.random.default_rng(0))
    cmd = np.array([[0.1, 0.0]]) if check == "v" else np.array([[0.0, 1.0]])
    for _ in range(50):  # 1 s to settle
        plant.step(cmd)
    p0, t0 = plant.pose(), plant.time_s
    for _ in range(50):
        plant.step(cmd)
    p1, t1 = plant.pose(), plant.time_s
    if check == "v":
        achieved = np.hypot(*(p1[0, :2] - p0[0, :2])) / (t1 - t0)
        assert achieved == pytest.approx(0.1 * scale, rel=0.01)
    else:
        achieved = np.unwrap([p0[0, 2], p1[0, 2]])[1] - p0[0, 2]
        assert achieved / (t1 - t0) == pytest.approx(1.0 / scale, rel=0.02)


def test_mass_and_inertia_scales_reach_the_model():
    sc = scenario("perturbations.body.mass_scale=2.0", "perturbations.body.inertia_scale=3.0",
                  "perturbations.body.robots=['f2']")
    plant = make_plant(sc, "mujoco", rng=np.random.default_rng(0))
    m = plant.model
    mass = [m.body_subtreemass[b] for b in plant.built.chassis_body_ids[:3]]
    assert mass[2] == pytest.approx(2.0 * mass[1]) and mass[0] == pytest.approx(mass[1])
    inertia = m.body_inertia[plant.built.chassis_body_ids[:3]]
    ratio = inertia[2] / inertia[1]
    assert ratio == pytest.approx(np.full(3, 3.0 * (2.0 - 0.055) / (1.0 - 0.055)), rel=0.02)


# ----------------------------------------------------------------------------- delays


def test_actuation_delay_shifts_the_commands_by_k_periods():
    k = 3
    _, tr, _ = simulated(scenario(f"perturbations.actuation.delay_steps={k}",
                                  backend="kinematic", duration=5.0), "kinematic")
    _, tr0, _ = simulated(scenario(backend="kinematic", duration=5.0), "kinematic")
    a, a0 = tr.arrays, tr0.arrays
    assert np.array_equal(a["cmd_applied"][k:], a["cmd_limited"][:-k])
    assert np.all(a["cmd_applied"][:k] == 0.0)
    assert np.array_equal(a0["cmd_applied"], a0["cmd_limited"])  # no delay: applied at once
    # the robots stand still until step k, so the first command they get is the
    # undelayed run's first command, k periods later
    assert np.array_equal(a["cmd_applied"][k], a0["cmd_limited"][0])
    assert np.array_equal(a["pose"][: k + 1], np.repeat(a0["pose"][:1], k + 1, axis=0))


def test_sensing_delay_makes_the_law_act_on_k_periods_old_poses():
    k = 4
    sc = scenario(f"perturbations.sensing.delay_steps={k}", backend="kinematic", duration=3.0)
    _, tr, _ = simulated(sc, "kinematic")
    a = tr.arrays
    for step in (k, 37, len(a["t"]) - 1):
        adj = a["adjacency"][step]
        pairs = np.argwhere(adj)
        idx, mask, _ = padded_neighbours(sc.n, pairs)
        col = mask if a["collision_avoidance"][step] else np.zeros_like(mask)
        out = control_batch(a["pose"][step - k], informed=a["informed"], nbr_idx=idx,
                            nbr_mask=mask, col_mask=col, k_v=a["k_v"], k_w=a["k_w"],
                            params=sc.control_params())
        np.testing.assert_allclose(a["cmd"][step], out.cmd, rtol=0, atol=1e-12)
    assert np.array_equal(a["cmd"][:k + 1], np.repeat(a["cmd"][:1], k + 1, axis=0))


def test_delays_run_on_the_mujoco_plant():
    _, tr, m = simulated(scenario("perturbations.sensing.delay_steps=5",
                                  "perturbations.actuation.delay_steps=5", duration=2.0))
    assert tr.fault is None and not m["nan_detected"]
    assert np.array_equal(tr.arrays["cmd_applied"][5:], tr.arrays["cmd_limited"][:-5])


# ----------------------------------------------------------------------------- sensing


def _pair_sensing(**kw):
    """Robot 1 (follower) and robot 0 (informed) 1.0 m apart; 2 at 1.99 m from 1."""
    pos = np.array([[0.0, 0.0], [1.0, 0.0], [2.99, 0.0]])
    s = Sensing(n=3, informed=[True, False, False], topology="proximity", radius_m=2.0,
                hysteresis_m=0.05, **kw)
    return s, pos


def test_dropout_removes_each_measurement_with_its_probability_and_is_seeded():
    s, pos = _pair_sensing(dropout_probability=0.3, dropout_rng=np.random.default_rng(1))
    seen = [{tuple(p) for p in s.update(pos).pairs.tolist()} for _ in range(4000)]
    for pair in ((1, 0), (1, 2), (2, 1)):
        freq = np.mean([pair in x for x in seen])
        assert freq == pytest.approx(0.7, abs=0.03)
    s2, _ = _pair_sensing(dropout_probability=0.3, dropout_rng=np.random.default_rng(1))
    assert [{tuple(p) for p in s2.update(pos).pairs.tolist()} for _ in range(50)] == seen[:50]
    s3, _ = _pair_sensing(dropout_probability=0.3, dropout_rng=np.random.default_rng(2))
    assert [{tuple(p) for p in s3.update(pos).pairs.tolist()} for _ in range(50)] != seen[:50]


def test_dropout_keeps_the_hysteresis_memory_and_hold_keeps_the_last_value():
    s, pos = _pair_sensing(dropout_probability=0.5, dropout_rng=np.random.default_rng(3))
    for _ in range(20):  # sensed at least once: in the memory
        s.update(pos)
    far = pos.copy()
    far[2, 0] = 3.03  # 2.03 m from robot 1: only held by hysteresis
    got = [s.update(far) for _ in range(400)]
    freq = np.mean([(1, 2) in {tuple(p) for p in g.pairs.tolist()} for g in got])
    assert freq == pytest.approx(0.5, abs=0.08)  # never forgotten, lost half the time
    h, _ = _pair_sensing(dropout_probability=0.5, dropout_mode="hold",
                         dropout_rng=np.random.default_rng(3))
    for _ in range(20):
        h.update(pos)
    truth, held = [1.99], 0
    for k in range(100):  # robot 2 creeps away 0.1 mm per update
        moved = pos.copy()
        moved[2, 0] = 2.99 + 1e-4 * (k + 1)
        g = h.update(moved)
        rows = g.pairs.tolist()
        assert [1, 2] in rows  # never absent in hold mode
        r = 1.99 + 1e-4 * (k + 1) if g.rel is None else g.rel[rows.index([1, 2]), 0]
        if not np.isclose(r, 1.99 + 1e-4 * (k + 1)):  # lost: the last value it received
            assert np.isclose(r, truth[-1])
            held += 1
        else:
            truth.append(r)
    assert held == pytest.approx(50, abs=15)


def test_position_noise_has_its_std_decides_membership_and_is_seeded():
    s, pos = _pair_sensing(position_noise_m=0.05, noise_rng=np.random.default_rng(4))
    errs, member = [], []
    for _ in range(3000):
        g = s.update(pos)
        k = g.pairs.tolist().index([1, 0])
        errs.append(g.rel[k] - (pos[0] - pos[1]))
        member.append((1, 2) in {tuple(p) for p in g.pairs.tolist()})
    assert np.std(errs, axis=0) == pytest.approx([0.05, 0.05], rel=0.05)
    assert abs(np.mean(errs)) < 0.005
    assert 0.5 < np.mean(member) < 1.0  # 1.99 m: inside R, kept by hysteresis once in
    t1 = [simulated(scenario("perturbations.sensing.position_noise_m=0.05",
                             "perturbations.sensing.heading_noise_rad=0.02",
                             backend="kinematic", duration=2.0, seed=seed), "kinematic")[1]
          for seed in (0, 0, 1)]
    assert np.array_equal(t1[0].arrays["cmd"], t1[1].arrays["cmd"])
    assert not np.array_equal(t1[0].arrays["cmd"], t1[2].arrays["cmd"])


# ----------------------------------------------------------------------------- degradation


def test_degradation_is_graceful_and_reported(tmp_path):
    """Everything at once: no NaN, no crash; the broken guarantee and its time are reported."""
    over = ["perturbations.friction.wheel_mu_scale=0.01",
            "perturbations.motor.torque_limit_scale=0.05",
            "perturbations.sensing.position_noise_m=0.5",
            "perturbations.sensing.dropout_probability=0.5",
            "perturbations.sensing.heading_noise_rad=0.3", "perturbations.sensing.delay_steps=5",
            "perturbations.actuation.delay_steps=5", "perturbations.stuck_wheel.robot=0",
            "perturbations.mismatch.track_scale=1.3", "perturbations.body.mass_scale=3.0"]
    for backend in ("mujoco", "kinematic"):
        sc = load_scenario("paper", overrides=["duration_s=4.0", *over])
        res = run(sc, backend=backend, out=tmp_path / backend)
        m = res.metrics
        assert not m["nan_detected"]
        assert m["first_broken_guarantee"] in ("connectivity", "collision", "convergence")
        assert 0.0 < m["first_broken_time_s"] <= m["final_time_s"] == 4.0
        info = json.loads((tmp_path / backend / "run.json").read_text())
        assert info["status"] == "ok"
        assert set(info["perturbations"]) >= {"friction", "motor", "sensing", "actuation"}
        ignored = set(info["ignored_perturbations"])
        assert ignored == ({"friction", "motor", "mismatch", "body", "stuck_wheel"}
                           if backend == "kinematic" else set())
    assert mujoco.__version__.startswith("4.")


# ----------------------------------------------------------------------------- schema: edges
# The paper scenario: 6 robots (leader, f1 .. f5, indices 0 .. 5), R_w = 50 m. Each bound is
# tried at its edge (accepted when closed), just inside and just outside (math.nextafter).

_UP, _DOWN = math.inf, -math.inf
_PATCH = "perturbations.friction.patches"


def _patch(x_m=-8.25, y_m=4.75, radius_m=1.5, mu=0.35, **extra) -> str:
    """A patch as an inline TOML table (repr writes floats exactly; TOML's bools are lower case)."""
    fields = {"x_m": x_m, "y_m": y_m, "radius_m": radius_m, "mu": mu, **extra}
    toml = {True: "true", False: "false"}
    return "{" + ", ".join(f"{k}={toml[v] if isinstance(v, bool) else repr(v)}"
                           for k, v in fields.items()) + "}"


def _perturbations(*overrides) -> Perturbations:
    return load_scenario("paper", overrides=list(overrides)).perturbations


@pytest.mark.parametrize("override, table, name, want", [
    # delay_steps: [0, 100000], an integer
    ("perturbations.sensing.delay_steps=100000", "sensing", "delay_steps", 100_000),
    ("perturbations.sensing.delay_steps=99999", "sensing", "delay_steps", 99_999),
    ("perturbations.actuation.delay_steps=100000", "actuation", "delay_steps", 100_000),
    # position_noise_m [0, 10], heading_noise_rad [0, pi], dropout_probability [0, 1)
    ("perturbations.sensing.position_noise_m=10.0", "sensing", "position_noise_m", 10.0),
    (f"perturbations.sensing.position_noise_m={math.nextafter(10.0, _DOWN)!r}", "sensing",
     "position_noise_m", math.nextafter(10.0, _DOWN)),
    (f"perturbations.sensing.heading_noise_rad={math.pi!r}", "sensing", "heading_noise_rad",
     math.pi),
    (f"perturbations.sensing.dropout_probability={math.nextafter(1.0, _DOWN)!r}", "sensing",
     "dropout_probability", math.nextafter(1.0, _DOWN)),
    ("perturbations.sensing.dropout_probability=0.0", "sensing", "dropout_probability", 0.0),
    # wheel_mu_spread [0, 1)
    (f"perturbations.friction.wheel_mu_spread={math.nextafter(1.0, _DOWN)!r}", "friction",
     "wheel_mu_spread", math.nextafter(1.0, _DOWN)),
    # time_s [0, inf)
    ("perturbations.stuck_wheel.time_s=0.0", "stuck_wheel", "time_s", 0.0),
    ("perturbations.stuck_wheel.time_s=5e-324", "stuck_wheel", "time_s", 5e-324),
    # robot indices: [0, 5] in a list, [-1, 5] for the stuck wheel (-1 = none)
    ("perturbations.friction.robots=[0]", "friction", "robots", (0,)),
    ("perturbations.motor.robots=[5, 0]", "motor", "robots", (0, 5)),
    ("perturbations.body.robots=['f4', 1]", "body", "robots", (1, 4)),
    ("perturbations.stuck_wheel.robot=0", "stuck_wheel", "robot", 0),
    ("perturbations.stuck_wheel.robot=1", "stuck_wheel", "robot", 1),
    ("perturbations.stuck_wheel.robot=5", "stuck_wheel", "robot", 5),
    ("perturbations.stuck_wheel.robot='f3'", "stuck_wheel", "robot", 3),
    ("perturbations.stuck_wheel.robot=-1", "stuck_wheel", "robot", -1),
])
def test_perturbation_values_at_the_edge_of_their_range_are_accepted(override, table, name,
                                                                     want):
    """The closed end of each range (and the last value inside an open one) is valid and
    is kept exactly as written; robot names become indices, listed robots are sorted."""
    got = getattr(getattr(_perturbations(override), table), name)
    assert got == want and type(got) is type(want)


@pytest.mark.parametrize("patch, want", [
    (_patch(radius_m=0.001), (-8.25, 4.75, 0.001, 0.35)),  # the smallest patch, 1 mm
    (_patch(radius_m=50.0, x_m=0.3, y_m=-0.2), (0.3, -0.2, 50.0, 0.35)),  # radius R_w
    (_patch(mu=10.0), (-8.25, 4.75, 1.5, 10.0)),  # mu in (0, 10]
    (_patch(mu=5e-324), (-8.25, 4.75, 1.5, 5e-324)),  # the smallest positive mu
    (_patch(x_m=29.9, y_m=-40.0), (29.9, -40.0, 1.5, 0.35)),  # |c| = 49.92 m < R_w
    (_patch(x_m=-49, y_m=7), (-49.0, 7.0, 1.5, 0.35)),  # integers are numbers too
])
def test_floor_patch_edges_are_accepted(patch, want):
    """A patch's radius is in [1 mm, R_w], its mu in (0, 10], its centre strictly inside
    the workspace; the values come back as floats, in a second patch (index 1) as well."""
    got = _perturbations(f"{_PATCH}=[{_patch()}, {patch}]").friction.patches
    assert len(got) == 2
    assert (got[1].x_m, got[1].y_m, got[1].radius_m, got[1].mu) == want
    assert all(type(v) is float for v in (got[1].x_m, got[1].y_m, got[1].radius_m, got[1].mu))


@pytest.mark.parametrize("override, field, message", [
    # integers: [0, 100000]; no bool, float or string
    ("perturbations.sensing.delay_steps=100001", "perturbations.sensing.delay_steps",
     r"^must be in \[0, 100000\], got 100001$"),
    ("perturbations.actuation.delay_steps=100001", "perturbations.actuation.delay_steps",
     r"^must be in \[0, 100000\], got 100001$"),
    ("perturbations.actuation.delay_steps=true", "perturbations.actuation.delay_steps",
     r"^must be an integer, got True$"),
    ("perturbations.sensing.delay_steps=3.0", "perturbations.sensing.delay_steps",
     r"^must be an integer, got 3\.0$"),
    ("perturbations.sensing.delay_steps='3'", "perturbations.sensing.delay_steps",
     r"^must be an integer, got '3'$"),
    # numbers: no bool, no string
    ("perturbations.motor.torque_limit_scale=true", "perturbations.motor.torque_limit_scale",
     r"^must be a number, got True$"),
    ("perturbations.motor.torque_limit_scale='0.5'", "perturbations.motor.torque_limit_scale",
     r"^must be a number, got '0\.5'$"),
    ("perturbations.body.inertia_scale=[2.5]", "perturbations.body.inertia_scale",
     r"^must be a number"),
    # the open upper end of a scale
    ("perturbations.friction.wheel_mu_spread=1.0", "perturbations.friction.wheel_mu_spread",
     r"^must be in \[0, 1\), got 1$"),
    # time_s: [0, inf)
    ("perturbations.stuck_wheel.time_s=-0.5", "perturbations.stuck_wheel.time_s",
     r"^must be in \[0, inf\), got -0\.5$"),
    ("perturbations.stuck_wheel.time_s=-5e-324", "perturbations.stuck_wheel.time_s",
     r"^must be in \[0, inf\), got "),
    ("perturbations.stuck_wheel.time_s='1.5'", "perturbations.stuck_wheel.time_s",
     r"^must be a number, got '1\.5'$"),
    # sensing
    (f"perturbations.sensing.position_noise_m={math.nextafter(10.0, _UP)!r}",
     "perturbations.sensing.position_noise_m", r"^must be in \[0, 10\], got "),
    ("perturbations.sensing.position_noise_m=-0.25", "perturbations.sensing.position_noise_m",
     r"^must be in \[0, 10\], got -0\.25$"),
    (f"perturbations.sensing.heading_noise_rad={math.nextafter(math.pi, _UP)!r}",
     "perturbations.sensing.heading_noise_rad",
     r"^must be in \[0, 3\.141592653589793\], got 3\.1415926535897936$"),
    ("perturbations.sensing.heading_noise_rad=-0.02", "perturbations.sensing.heading_noise_rad",
     r"^must be in \[0, 3\.141592653589793\], got -0\.02$"),
    ("perturbations.sensing.dropout_probability=-0.1",
     "perturbations.sensing.dropout_probability", r"^must be in \[0, 1\), got -0\.1$"),
    # robot lists: names or indices in [0, 5], no -1, no bool or float, each once
    ("perturbations.friction.robots=[-1]", "perturbations.friction.robots",
     r"^must be a robot index in \[0, 5\], got -1$"),
    ("perturbations.motor.robots=[2, 6]", "perturbations.motor.robots",
     r"^must be a robot index in \[0, 5\], got 6$"),
    ("perturbations.mismatch.robots=[true]", "perturbations.mismatch.robots",
     r"^must be a robot name or index, got True$"),
    ("perturbations.body.robots=[1.0]", "perturbations.body.robots",
     r"^must be a robot name or index, got 1\.0$"),
    ("perturbations.friction.robots=['f2', 2]", "perturbations.friction.robots",
     r"^robot 'f2' listed twice$"),
    ("perturbations.friction.robots=['f6']", "perturbations.friction.robots",
     r"^unknown robot 'f6'; robots: leader, f1, f2, f3, f4, f5$"),
    ("perturbations.friction.robots='f2'", "perturbations.friction.robots",
     r"^must be a list of robot names or indices"),
    # the stuck wheel's robot: [-1, 5], -1 = none
    ("perturbations.stuck_wheel.robot=-2", "perturbations.stuck_wheel.robot",
     r"^must be a robot index in \[-1, 5\] \(-1 = none\), got -2$"),
    ("perturbations.stuck_wheel.robot=6", "perturbations.stuck_wheel.robot",
     r"^must be a robot index in \[-1, 5\] \(-1 = none\), got 6$"),
    ("perturbations.stuck_wheel.robot=true", "perturbations.stuck_wheel.robot",
     r"^must be a robot name or index, got True$"),
    ("perturbations.stuck_wheel.robot=1.0", "perturbations.stuck_wheel.robot",
     r"^must be a robot name or index, got 1\.0$"),
    # tables
    ("perturbations=5", "perturbations", r"^must be a table, got int$"),
    ("perturbations.motor=5", "perturbations.motor", r"^must be a table, got int$"),
    ("perturbations.sensing='noisy'", "perturbations.sensing", r"^must be a table, got str$"),
    # floor patches (the second one, index 1, is the bad one)
    (f"{_PATCH}=[{_patch()}, {_patch(radius_m=math.nextafter(0.001, _DOWN))}]",
     f"{_PATCH}[1].radius_m", r"^must be in \[0\.001, 50\], got "),
    (f"{_PATCH}=[{_patch()}, {_patch(radius_m=math.nextafter(50.0, _UP), x_m=0.3)}]",
     f"{_PATCH}[1].radius_m", r"^must be in \[0\.001, 50\], got "),
    (f"{_PATCH}=[{_patch()}, {_patch(mu=0.0)}]", f"{_PATCH}[1].mu",
     r"^must be in \(0, 10\], got 0$"),
    (f"{_PATCH}=[{_patch()}, {_patch(mu=-0.05)}]", f"{_PATCH}[1].mu",
     r"^must be in \(0, 10\], got -0\.05$"),
    (f"{_PATCH}=[{_patch()}, {_patch(mu=math.nextafter(10.0, _UP))}]", f"{_PATCH}[1].mu",
     r"^must be in \(0, 10\], got "),
    (f"{_PATCH}=[{_patch()}, {_patch(x_m='west')}]", f"{_PATCH}[1].x_m",
     r"^must be a number, got 'west'$"),
    (f"{_PATCH}=[{_patch()}, {_patch(mu=True)}]", f"{_PATCH}[1].mu",
     r"^must be a number, got True$"),
    (f"{_PATCH}=[{_patch()}, 5]", f"{_PATCH}[1]", r"^must be a table, got int$"),
    (f"{_PATCH}=[{_patch()}, {_patch(z_m=0.5)}]", f"{_PATCH}[1].z_m",
     r"^unknown field; valid fields: mu, radius_m, x_m, y_m$"),
    (f"{_PATCH}={_patch()}", _PATCH, r"^must be a list of \{x_m, y_m, radius_m, mu\} tables$"),
    # the centre strictly inside R_w = 50 m: |(30, -40)| = 50 exactly (3-4-5) is out, and
    # (40, -35) is out (53.15 m) though each coordinate alone is inside
    (f"{_PATCH}=[{_patch()}, {_patch(x_m=30.0, y_m=-40.0)}]", f"{_PATCH}[1]",
     r"^centre \(30, -40\) must lie inside the workspace \(radius 50 m\)$"),
    (f"{_PATCH}=[{_patch()}, {_patch(x_m=40.0, y_m=-35.0)}]", f"{_PATCH}[1]",
     r"^centre \(40, -35\) must lie inside the workspace \(radius 50 m\)$"),
    (f"{_PATCH}=[{_patch()}, {_patch(x_m=-35.0, y_m=40.0)}]", f"{_PATCH}[1]",
     r"^centre \(-35, 40\) must lie inside the workspace \(radius 50 m\)$"),
])
def test_perturbation_values_just_outside_their_range_name_the_field_and_range(
        override, field, message):
    """Each value just past a bound, or of the wrong type, is a ScenarioError whose field is
    the path as the user wrote it (list items by index) and whose message gives the range."""
    with pytest.raises(ScenarioError) as err:
        load_scenario("paper", overrides=[override])
    assert err.value.field == field
    assert re.search(message, err.value.message), err.value.message


def test_resolved_perturbations_write_robots_by_name_and_none_as_minus_one():
    """The resolved document (what to_toml writes) names robots: the sorted list of the
    robots given by index or name, the stuck wheel's robot by name, and -1 (none) stays -1
    whether written or left out (a name there would jam a wheel of the last robot)."""
    sc = load_scenario("paper", overrides=["perturbations.friction.robots=[3, 'f1']",
                                           "perturbations.motor.robots=['leader']",
                                           "perturbations.stuck_wheel.robot=0"])
    raw = sc.raw["perturbations"]
    assert raw["friction"]["robots"] == ["f1", "f3"]
    assert raw["motor"]["robots"] == ["leader"]
    assert raw["body"]["robots"] == []
    assert raw["stuck_wheel"]["robot"] == "leader"
    assert load_scenario("paper", overrides=["perturbations.stuck_wheel.robot=4"]).raw[
        "perturbations"]["stuck_wheel"]["robot"] == "f4"
    for over in ("perturbations.stuck_wheel.wheel='right'", "perturbations.stuck_wheel.robot=-1"):
        sc = load_scenario("paper", overrides=[over])
        assert sc.raw["perturbations"]["stuck_wheel"]["robot"] == -1
        assert sc.perturbations.stuck_wheel.robot == -1
    assert sc.perturbations == Perturbations() and sc.perturbations.active() == ()



def test_a_perturbation_too_large_for_a_float_or_just_past_a_bound_is_named_exactly():
    """An integer of 401 digits is refused by its field (float() would overflow), and a
    value one ulp past a bound is shown as written, not rounded onto the bound."""
    with pytest.raises(ScenarioError) as err:
        load_scenario("paper", overrides=["perturbations.motor.torque_limit_scale=1"
                                          + "0" * 400])
    assert err.value.field == "perturbations.motor.torque_limit_scale"
    assert err.value.message == ("must be finite (at most about 1.8e308), got an integer of "
                                 "401 digits")
    with pytest.raises(ScenarioError) as err:
        load_scenario("paper", overrides=["perturbations.sensing.position_noise_m="
                                          "10.000000000000002"])
    assert err.value.message == "must be in [0, 10], got 10.000000000000002"
