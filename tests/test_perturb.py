"""Perturbations (rendezvous.scenario.perturb): each does what it says, measured on the plant."""

from __future__ import annotations

import json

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
