"""The motor driver (rendezvous.sim.motor) against a simple numpy wheel: J dw/dt = tau + load - b w.

The acceptance tests on the MuJoCo plant are in tests/test_mujoco_plant.py.
"""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

from rendezvous.errors import ScenarioError
from rendezvous.scenario.robot import RobotPhysics
from rendezvous.sim.motor import (
    MotorDriver,
    _saturate_wheels,
    _unicycle_to_wheels,
    _wheels_to_unicycle,
    torque_limits,
)

TB3 = RobotPhysics()
J_WHEEL = TB3.armature_kgm2 + 2.07e-5 + TB3.mass_kg * TB3.wheel_radius_m**2 / 2  # kg m^2
DT = 0.002


def simulate(driver: MotorDriver, cmd, seconds, *, load=None, inertia=J_WHEEL, damping=1e-3,
             speed0=None, angle0=None):
    """Euler-integrate N x 2 independent wheels driven by `driver`; returns (w, tau, lo, hi).

    load: callable t -> (N, 2) external torque, N m. Arrays have a leading tick axis.
    """
    n = driver.n_robots
    w = np.zeros((n, 2)) if speed0 is None else np.array(speed0, float)
    q = np.zeros((n, 2)) if angle0 is None else np.array(angle0, float)
    driver.set_command(np.asarray(cmd, float))
    out_w, out_tau, out_lo, out_hi = [], [], [], []
    for k in range(round(seconds / driver.dt_s)):
        tau = driver.step(wheel_angle_rad=q, wheel_speed_radps=w)
        lo, hi = torque_limits(w, TB3.stall_torque_nm, TB3.no_load_speed_radps)
        out_lo.append(lo)
        out_hi.append(hi)
        ext = 0.0 if load is None else load(k * driver.dt_s)
        w = w + driver.dt_s * (tau + ext - damping * w) / inertia
        q = q + driver.dt_s * w
        out_w.append(w.copy())
        out_tau.append(tau)
    return np.array(out_w), np.array(out_tau), np.array(out_lo), np.array(out_hi)


# ----------------------------------------------------------------------------- kinematics


def test_unicycle_wheel_mapping_round_trip():
    rng = np.random.default_rng(0)
    v, omega = rng.normal(size=100), rng.normal(size=100)
    wl, wr = _unicycle_to_wheels(v, omega, 0.033, 0.16)
    np.testing.assert_allclose(wl, (v - omega * 0.08) / 0.033)
    np.testing.assert_allclose(wr, (v + omega * 0.08) / 0.033)
    v2, omega2 = _wheels_to_unicycle(wl, wr, 0.033, 0.16)
    np.testing.assert_allclose(v2, v)
    np.testing.assert_allclose(omega2, omega)


def test_common_factor_saturation_keeps_v_over_omega():
    rng = np.random.default_rng(1)
    v = rng.uniform(-0.5, 0.5, 1000)
    omega = rng.uniform(-6.0, 6.0, 1000)
    wl, wr = _unicycle_to_wheels(v, omega, 0.033, 0.16)
    sl, sr, factor = _saturate_wheels(wl, wr, 6.0)
    assert np.all(np.maximum(np.abs(sl), np.abs(sr)) <= 6.0 + 1e-12)
    assert np.all((factor > 0) & (factor <= 1))
    assert np.any(factor < 1) and np.any(factor == 1)
    v2, omega2 = _wheels_to_unicycle(sl, sr, 0.033, 0.16)
    # same direction in (v, omega): cross product zero, dot product positive
    np.testing.assert_allclose(v2 * omega - v * omega2, 0.0, atol=1e-12)
    assert np.all(v2 * v + omega2 * omega > 0)
    np.testing.assert_allclose(v2, v * factor)
    np.testing.assert_allclose(omega2, omega * factor)
    # clipping each wheel alone would have bent the path
    cl, cr = np.clip(wl, -6, 6), np.clip(wr, -6, 6)
    vc, oc = _wheels_to_unicycle(cl, cr, 0.033, 0.16)
    bent = factor < 0.9
    assert np.max(np.abs(vc * omega - v * oc)[bent]) > 1e-2


def test_driver_saturates_references_by_one_factor():
    robots = [TB3, TB3.with_overrides(wheel_speed_max_radps=3.0)]
    driver = MotorDriver(robots, dt_s=DT)
    driver.set_command(np.array([[0.3, 2.0], [0.3, 2.0]]))
    target = driver.wheel_target
    assert np.max(np.abs(target[0])) == pytest.approx(6.0)
    assert np.max(np.abs(target[1])) == pytest.approx(3.0)
    raw_l, raw_r = _unicycle_to_wheels(0.3, 2.0, TB3.wheel_radius_m, TB3.track_m)
    for i in range(2):
        assert target[i, 0] / target[i, 1] == pytest.approx(raw_l / raw_r)
    assert driver.saturation[0] == pytest.approx(6.0 / raw_r)


# ----------------------------------------------------------------------------- torque-speed line


def test_torque_limits_follow_the_torque_speed_line():
    ts, wnl = 1.5, 6.0
    lo, hi = torque_limits(np.array([0.0, 3.0, 6.0, -6.0, 9.0, 13.0, -13.0]), ts, wnl)
    np.testing.assert_allclose(hi, [1.5, 0.75, 0.0, 1.5, -0.75, -1.5, 1.5])
    np.testing.assert_allclose(lo, [-1.5, -1.5, -1.5, 0.0, -1.5, -1.5, 1.5])
    assert np.all(lo <= hi)


def test_torque_never_leaves_the_envelope():
    rng = np.random.default_rng(7)
    n = 8
    driver = MotorDriver([TB3] * n, dt_s=DT)
    pushes = rng.uniform(-2.5, 2.5, (n, 2))  # external torques beyond stall: overspeed, reverse

    def load(t):
        return pushes * math.sin(3.0 * t)

    taus, los, his, speeds = [], [], [], []
    w0 = None
    for _ in range(10):
        cmd = np.stack([rng.uniform(-0.3, 0.3, n), rng.uniform(-4, 4, n)], axis=1)
        w, tau, lo, hi = simulate(driver, cmd, 0.3, load=load, speed0=w0,
                                  angle0=None if w0 is None else np.zeros((n, 2)))
        w0 = w[-1]
        taus.append(tau)
        los.append(lo)
        his.append(hi)
        speeds.append(w)
    tau, lo, hi = np.concatenate(taus), np.concatenate(los), np.concatenate(his)
    speed = np.abs(np.concatenate(speeds))
    assert speed.max() > TB3.no_load_speed_radps  # the pushes did overspeed the wheels
    assert np.all(tau <= hi + 1e-12) and np.all(tau >= lo - 1e-12)
    assert np.all(np.abs(tau) <= TB3.stall_torque_nm + 1e-12)
    # the limits are active somewhere, so the test means something
    assert np.mean(np.isclose(tau, hi) | np.isclose(tau, lo)) > 0.05


# ----------------------------------------------------------------------------- anti-windup


def _naive_sign_rule_pi(robot, ref, seconds, load):
    """PI with the common 'freeze while clamped and sign(error) == sign(output)' rule."""
    w, integral, out = 0.0, 0.0, []
    for k in range(round(seconds / DT)):
        lo, hi = torque_limits(w, robot.stall_torque_nm, robot.no_load_speed_radps)
        e = ref - w
        raw = robot.kp_nm_per_radps * e + robot.ki_nm_per_rad * (integral + e * DT)
        tau = min(max(raw, lo), hi)
        if not (tau != raw and np.sign(e) == np.sign(tau)):
            integral += e * DT
        tau = min(max(robot.kp_nm_per_radps * e + robot.ki_nm_per_rad * integral, lo), hi)
        w += DT * (tau + load(k * DT) - 1e-3 * w) / J_WHEEL
        out.append(w)
    return np.array(out)


def test_anti_windup_does_not_deadlock_against_the_speed_dependent_limit():
    """Wind the integrator against a load, then let an assisting load overspeed the wheel.

    Past the no-load speed the upper torque limit is negative. The sign-of-error rule
    freezes the wound integrator there (error < 0, clamped output < 0) and the wheel
    settles far above its reference; the driver's rule lets the integrator unwind and
    the wheel brakes back to the reference.
    """
    robot = TB3.with_overrides(kp_nm_per_radps=0.05, ki_nm_per_rad=1.0, encoder_counts=0)
    ref = 5.0

    def load(t):  # N m: 1 s uphill (resisting), then downhill (assisting)
        return -1.3 if t < 1.0 else 1.45

    naive = _naive_sign_rule_pi(robot, ref, 8.0, load)
    assert naive[-1] > 1.5 * TB3.no_load_speed_radps  # deadlocked far above w_nl (measured 12.5)

    driver = MotorDriver([robot], dt_s=DT)
    w, tau, lo, hi = simulate(driver, [[ref * robot.wheel_radius_m, 0.0]], 8.0,
                              load=lambda t: np.full((1, 2), load(t)))
    assert abs(w[-500:, 0, 0].mean() / ref - 1) < 0.01
    assert np.all(tau <= hi + 1e-12) and np.all(tau >= lo - 1e-12)


def test_integrator_freezes_only_while_pushing_into_the_limit():
    robot = TB3.with_overrides(encoder_counts=0, kp_nm_per_radps=0.05, ki_nm_per_rad=1.0)
    driver = MotorDriver([robot], dt_s=DT)
    r = robot.wheel_radius_m
    zero = np.zeros((1, 2))
    # a held wheel: the integrator winds until the output reaches the stall torque, then stops
    driver.set_command(np.array([[3.0 * r, 0.0]]))
    for _ in range(1000):
        tau = driver.step(wheel_angle_rad=zero, wheel_speed_radps=zero)
    # (the last integration step that would cross the limit is not taken: <= ki e dt below)
    assert np.all(tau >= robot.stall_torque_nm - 1.0 * 3.0 * DT - 1e-12)
    wound = driver._integral.copy()
    np.testing.assert_allclose(0.05 * 3.0 + 1.0 * wound, 1.5, atol=1e-2)
    driver.step(wheel_angle_rad=zero, wheel_speed_radps=zero)
    np.testing.assert_array_equal(driver._integral, wound)  # frozen: pushing into the limit
    # the wheel now runs above its reference while the output is still clamped high:
    # the error is negative, so the integrator unwinds at once
    fast = np.full((1, 2), 4.0)
    driver.step(wheel_angle_rad=zero, wheel_speed_radps=fast)
    assert np.all(driver.torque == driver.torque_high)
    np.testing.assert_allclose(driver._integral, wound - 1.0 * DT)


# ----------------------------------------------------------------------------- step response


def test_step_response_on_the_numpy_wheel():
    """Sanity check of the default gains on a rigid wheel (the plant test has the real one)."""
    robot = TB3.with_overrides(encoder_counts=0)
    driver = MotorDriver([robot], dt_s=DT)
    w, *_ = simulate(driver, [[3.0 * robot.wheel_radius_m, 0.0]], 1.0)
    speed = w[:, 0, 0]
    t = DT * (np.arange(len(speed)) + 1)
    rise = t[np.argmax(speed >= 2.7)] - t[np.argmax(speed >= 0.3)]
    assert rise < 0.08
    assert speed.max() < 3.0 * 1.05
    assert abs(speed[-50:].mean() / 3.0 - 1) < 1e-3


# ----------------------------------------------------------------------------- encoder, accel


def test_encoder_speed_is_quantized_angle_difference():
    robot = TB3.with_overrides(encoder_counts=4096, encoder_window_s=0.01)
    driver = MotorDriver([robot], dt_s=DT)
    driver.set_command(np.zeros((1, 2)))
    res = 2 * math.pi / 4096
    true = 2.345
    est = []
    for k in range(200):
        angle = np.full((1, 2), 0.1 + true * k * DT)
        driver.step(wheel_angle_rad=angle, wheel_speed_radps=np.full((1, 2), true))
        est.append(driver.measured_speed[0, 0])
    est = np.array(est)
    assert est[0] == 0.0  # no history on the first tick
    window = 5
    quantum = res / (window * DT)
    steady = est[window:]
    assert np.all(np.abs(steady - true) <= quantum + 1e-9)
    assert np.allclose(steady / quantum, np.round(steady / quantum))  # whole counts per window
    assert abs(steady.mean() - true) < 0.2 * quantum
    # without quantization the driver sees the true speed
    exact = MotorDriver([robot], dt_s=DT, quantize=False)
    exact.set_command(np.zeros((1, 2)))
    exact.step(wheel_angle_rad=np.zeros((1, 2)), wheel_speed_radps=np.full((1, 2), true))
    assert exact.measured_speed[0, 0] == true


def test_acceleration_limit_ramps_references_with_one_factor():
    robot = TB3.with_overrides(wheel_accel_max_radps2=20.0)
    driver = MotorDriver([robot], dt_s=DT)
    driver.set_command(np.array([[0.1, 0.8]]))
    target = driver.wheel_target[0].copy()
    refs = [driver.wheel_ref[0].copy()]  # from rest: the first tick is a step too
    for _ in range(200):
        driver.step(wheel_angle_rad=np.zeros((1, 2)), wheel_speed_radps=np.zeros((1, 2)))
        refs.append(driver.wheel_ref[0].copy())
    refs = np.array(refs)
    steps = np.abs(np.diff(refs, axis=0)).max(axis=1)
    assert np.all(steps <= 20.0 * DT + 1e-12)
    assert steps[0] == pytest.approx(20.0 * DT)  # the ramp runs at the limit
    moving = np.abs(refs[:, 1]) > 1e-9
    np.testing.assert_allclose(refs[moving, 0] / refs[moving, 1], target[0] / target[1])
    np.testing.assert_allclose(refs[-1], target)


def test_reset_clears_the_state():
    driver = MotorDriver([TB3] * 2, dt_s=DT)
    simulate(driver, [[0.1, 0.5], [-0.1, 1.0]], 0.2)
    driver.reset()
    for arr in (driver.wheel_ref, driver.wheel_target, driver.torque, driver.measured_speed,
                driver._integral):
        assert not arr.any()


# ----------------------------------------------------------------------------- validation


def test_driver_validates_its_arguments():
    with pytest.raises(ScenarioError, match="dt_s"):
        MotorDriver([TB3], dt_s=0.0)
    with pytest.raises(ScenarioError, match="robots"):
        MotorDriver([], dt_s=DT)
    with pytest.raises(ScenarioError, match=r"wheel_radius_m: must be 2 finite numbers > 0"):
        MotorDriver([TB3, TB3], dt_s=DT, wheel_radius_m=[0.03, -1.0])
    with pytest.raises(ScenarioError, match=r"robots\[0\].encoder_counts"):
        MotorDriver([TB3.with_overrides(encoder_counts=-1)], dt_s=DT)
    with pytest.raises(ScenarioError, match=r"robots\[0\].kp_nm_per_radps.*ring or diverge"):
        MotorDriver([TB3.with_overrides(armature_kgm2=1e-4)], dt_s=DT)
    driver = MotorDriver([TB3], dt_s=DT)
    with pytest.raises(ScenarioError, match=r"cmd: must have shape \(1, 2\)"):
        driver.set_command(np.zeros(2))
    with pytest.raises(ScenarioError, match="cmd: must be finite"):
        driver.set_command(np.array([[np.nan, 0.0]]))


def test_motor_module_does_not_import_mujoco():
    import subprocess

    code = "import rendezvous.sim.motor, sys; print('mujoco' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# ----------------------------------------------------------------------------- checks


@pytest.mark.parametrize("name", ["wheel_radius_m", "track_m", "stall_torque_nm",
                                  "no_load_speed_radps", "wheel_speed_max_radps",
                                  "wheel_accel_max_radps2"])
def test_positive_figures_are_checked(name):
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(ScenarioError, match=rf"robots\[1\]\.{name}: must be > 0"):
            MotorDriver([TB3, TB3.with_overrides(**{name: bad})], dt_s=DT)
    for bad, what in ((10**400, "must be finite"), ("1", "must be a number")):
        with pytest.raises(ScenarioError, match=rf"^robots\[1\]\.{name}: {what}"):
            MotorDriver([TB3, TB3.with_overrides(**{name: bad})], dt_s=DT)
    MotorDriver([TB3.with_overrides(**{name: 1e-3 if name != "stall_torque_nm" else 0.5})],
                dt_s=DT)


@pytest.mark.parametrize("name", ["kp_nm_per_radps", "ki_nm_per_rad", "encoder_window_s"])
def test_gains_and_window_may_be_zero_but_not_negative(name):
    for bad in (-1e-3, math.nan, math.inf):
        with pytest.raises(ScenarioError, match=rf"robots\[0\]\.{name}: must be finite and >= 0"):
            MotorDriver([TB3.with_overrides(**{name: bad})], dt_s=DT)
    for bad, what in ((10**400, "must be finite"), ("1", "must be a number")):
        with pytest.raises(ScenarioError, match=rf"^robots\[0\]\.{name}: {what}"):
            MotorDriver([TB3.with_overrides(**{name: bad})], dt_s=DT)
    MotorDriver([TB3.with_overrides(**{name: 0.0})], dt_s=DT)


def test_encoder_counts_dt_radii_and_torque_limits_are_checked():
    for bad in (-1, 1.5, "4096"):
        with pytest.raises(ScenarioError, match=r"robots\[0\]\.encoder_counts"):
            MotorDriver([TB3.with_overrides(encoder_counts=bad)], dt_s=DT)
    MotorDriver([TB3.with_overrides(encoder_counts=0)], dt_s=DT)
    for bad in (0.0, -0.002, math.nan, math.inf):
        with pytest.raises(ScenarioError, match=r"dt_s: must be a finite number > 0"):
            MotorDriver([TB3], dt_s=bad)
    for bad, what in ((10**400, "must be finite"), ("0.01", "must be a number")):
        with pytest.raises(ScenarioError, match=rf"^dt_s: {what}"):
            MotorDriver([TB3], dt_s=bad)
    for bad in ([0.03, 0.0], [0.03, math.nan], [0.03], [[0.03, 0.03]], -0.03):
        with pytest.raises(ScenarioError, match=r"wheel_radius_m: must be 2 finite numbers > 0"):
            MotorDriver([TB3, TB3], dt_s=DT, wheel_radius_m=bad)
    assert MotorDriver([TB3, TB3], dt_s=DT, wheel_radius_m=0.031).wheel_radius_m.tolist() == [
        0.031, 0.031]
    for bad in ([1.0, 0.0], [1.0, math.inf], [1.0], -1.0):
        with pytest.raises(ScenarioError, match=r"torque_limit_nm: must be 2 finite numbers > 0"):
            MotorDriver([TB3, TB3], dt_s=DT, torque_limit_nm=bad)
    capped = MotorDriver([TB3, TB3], dt_s=DT, torque_limit_nm=0.2)
    capped.set_command(np.array([[0.2, 0.0], [-0.2, 0.0]]))
    tau = capped.step(wheel_angle_rad=np.zeros((2, 2)), wheel_speed_radps=np.zeros((2, 2)))
    np.testing.assert_array_equal(tau, [[0.2, 0.2], [-0.2, -0.2]])  # clamped at the cap


def test_loop_stability_limit_is_kp_dt_over_armature_one():
    j = TB3.kp_nm_per_radps * DT  # kp dt / J = 1 exactly: allowed
    MotorDriver([TB3.with_overrides(armature_kgm2=j)], dt_s=DT)
    with pytest.raises(ScenarioError, match=r"kp dt / armature = 1\.01"):
        MotorDriver([TB3.with_overrides(armature_kgm2=j / 1.01)], dt_s=DT)
    with pytest.raises(ScenarioError, match="ring or diverge"):
        MotorDriver([TB3.with_overrides(armature_kgm2=0.0)], dt_s=DT)  # no armature
    with pytest.raises(ScenarioError, match="ring or diverge"):  # whatever the gain
        MotorDriver([TB3.with_overrides(armature_kgm2=0.0, kp_nm_per_radps=0.5)], dt_s=DT)
    MotorDriver([TB3.with_overrides(armature_kgm2=0.0, kp_nm_per_radps=0.0)], dt_s=DT)


def test_a_zero_command_saturates_nothing_and_warns_nothing():
    import warnings

    driver = MotorDriver([TB3, TB3.with_overrides(wheel_speed_max_radps=1.0)], dt_s=DT)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        driver.set_command(np.zeros((2, 2)))
        sl, sr, factor = _saturate_wheels(np.zeros(3), np.zeros(3), 0.0)
    assert driver.saturation.tolist() == [1.0, 1.0] and not driver.wheel_target.any()
    assert factor.tolist() == [1.0] * 3 and not sl.any() and not sr.any()
    # exactly at the limit: no scaling
    driver.set_command(np.array([[6.0 * TB3.wheel_radius_m, 0.0], [0.0, 0.0]]))
    assert driver.saturation[0] == 1.0
    np.testing.assert_allclose(driver.wheel_target[0], [6.0, 6.0], rtol=1e-15)


def test_encoder_speed_in_the_first_ticks_and_per_robot_windows():
    """Before a window is full the driver differences over the ticks it has; each robot
    uses its own window; a robot without an encoder reads the true speed."""
    robots = [TB3.with_overrides(encoder_counts=4096, encoder_window_s=0.01),   # 5 ticks
              TB3.with_overrides(encoder_counts=1024, encoder_window_s=0.004),  # 2 ticks
              TB3.with_overrides(encoder_counts=0),
              TB3.with_overrides(encoder_counts=1, encoder_window_s=0.0),  # 1 tick
              TB3.with_overrides(encoder_counts=2, encoder_window_s=0.0007)]  # rounds to 0
    driver = MotorDriver(robots, dt_s=DT)
    driver.set_command(np.zeros((5, 2)))
    true = np.array([[2.3, -1.7], [4.1, 0.6], [1.25, -3.5], [400.0, -700.0], [300.0, 250.0]])
    counts_per_rad = np.array([4096, 1024, 1, 1, 2]) / (2 * math.pi)
    angles, est = [], []
    for k in range(9):
        angle = 0.3 + true * k * DT
        angles.append(angle)
        driver.step(wheel_angle_rad=angle, wheel_speed_radps=true)
        est.append(driver.measured_speed.copy())
    counts = np.floor(np.array(angles) * counts_per_rad[None, :, None])
    for k in range(9):
        for i, window in ((0, 5), (1, 2), (3, 1), (4, 1)):
            w = min(window, k)
            want = 0.0 if w == 0 else (counts[k, i] - counts[k - w, i]) / counts_per_rad[i] / (
                w * DT)
            np.testing.assert_allclose(est[k][i], want, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(est[k][2], true[2])


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_an_output_exactly_at_the_limit_is_not_clamped(sign):
    """Numbers exact in binary: kp = 1/16, ki = 1, dt = 1/256, stall torque 17/256; a
    wheel reference of +-1 rad/s at rest gives a PI output of exactly +-17/256 N m, the
    limit itself. It is within the limit: no clamp, the integrator runs, the torque is
    the output (a rule with >= would freeze the integrator and give +-1/16)."""
    robot = TB3.with_overrides(kp_nm_per_radps=1 / 16, ki_nm_per_rad=1.0, encoder_counts=0,
                               stall_torque_nm=17 / 256)
    driver = MotorDriver([robot], dt_s=1 / 256)
    r = robot.wheel_radius_m
    driver.set_command(np.array([[sign * r, 0.0]]))
    assert driver.wheel_target.tolist() == [[sign, sign]]
    tau = driver.step(wheel_angle_rad=np.zeros((1, 2)), wheel_speed_radps=np.zeros((1, 2)))
    np.testing.assert_array_equal(tau, [[sign * 17 / 256] * 2])
    assert not driver.saturated.any()
    np.testing.assert_array_equal(driver._integral, [[sign / 256] * 2])


def test_a_bad_command_names_the_robot():
    driver = MotorDriver([TB3] * 3, dt_s=DT)
    cmd = np.zeros((3, 2))
    cmd[2, 1] = np.nan
    with pytest.raises(ScenarioError, match=r"cmd: must be finite; robot 2 has \[0.0, nan\]"):
        driver.set_command(cmd)


def test_tiny_wheel_references_do_not_overflow_the_common_factor():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sl, sr, factor = _saturate_wheels(np.array([1e-310, 0.0]), np.array([0.0, 5.0]), 6.0)
    assert factor.tolist() == [1.0, 1.0] and sl[0] == 1e-310 and sr[1] == 5.0


def test_the_driver_state_is_exposed_read_only_with_its_types():
    driver = MotorDriver([TB3, TB3], dt_s=DT)
    simulate(driver, [[0.3, 2.0], [0.0, 0.0]], 0.05)
    for name in ("wheel_target", "wheel_ref", "measured_speed", "torque", "torque_low",
                 "torque_high", "saturated", "saturation"):
        view = getattr(driver, name)
        with pytest.raises(ValueError, match="read-only"):
            view[...] = 0
    assert driver.saturated.dtype == bool and driver.saturated.shape == (2, 2)
    driver.reset()
    assert driver.saturated.dtype == bool and not driver.saturated.any()


def test_driver_state_is_read_only_and_a_bad_command_names_its_robot():
    """The driver's arrays are read-only views (saturated: booleans); a non-finite command
    names the first robot that has one (row-major: robot 1's omega before robot 2's v)."""
    driver = MotorDriver([TB3, TB3, TB3], dt_s=DT)
    assert driver.saturated.dtype == bool and driver.saturated.shape == (3, 2)
    for name in ("wheel_target", "wheel_ref", "measured_speed", "torque", "torque_low",
                 "torque_high", "saturated"):
        view = getattr(driver, name)
        with pytest.raises(ValueError, match="read-only"):
            view[0, 0] = 1
    cmd = np.zeros((3, 2))
    cmd[2, 0] = np.nan
    with pytest.raises(ScenarioError, match=r"cmd: must be finite; robot 2 has \[nan, 0.0\]"):
        driver.set_command(cmd)
    cmd[1, 1] = -np.inf
    with pytest.raises(ScenarioError, match=r"robot 1 has \[0.0, -inf\]"):
        driver.set_command(cmd)


@pytest.mark.parametrize("compiled", [False, True])
def test_driver_computes_in_double_precision_whatever_the_input(compiled):
    """float32 commands, wheel angles and speeds give the float64 torques exactly."""
    robots = [TB3, TB3.with_overrides(encoder_counts=0)]
    out = []
    for dtype in (np.float32, np.float64):
        driver = MotorDriver(robots, dt_s=DT)
        driver.set_command(np.array([[0.13, 0.7], [-0.05, 1.9]], np.float32).astype(dtype))
        torques = []
        for k in range(12):
            angle = (np.array([[0.3, -0.2], [1.1, 0.4]]) + k * DT * np.array(
                [[3.3, 2.9], [-1.7, 4.1]])).astype(np.float32).astype(dtype)
            speed = np.array([[3.3, 2.9], [-1.7, 4.1]], np.float32).astype(dtype)
            torques.append(driver.step(wheel_angle_rad=angle, wheel_speed_radps=speed,
                                       compiled=compiled).copy())
        out.append(np.array(torques))
    assert out[0].dtype == np.float64
    np.testing.assert_array_equal(out[0], out[1])

