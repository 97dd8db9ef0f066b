"""Motor driver: the inner wheel-velocity loop of every robot (numpy only, no MuJoCo).

One :class:`MotorDriver` serves all N robots of a team (arrays of shape (N, 2),
columns [left, right]) and runs at the inner-loop (motor) rate. Per tick:

1. (v, omega) -> wheel references w_L,R = (v -+ omega L / 2) / r, with r the
   wheel radius the driver believes (the plant passes the calibrated rolling
   radius) and L the track (:func:`_unicycle_to_wheels`; done once per command,
   in :meth:`MotorDriver.set_command`);
2. if either reference exceeds ``wheel_speed_max_radps``, both are scaled by one
   common factor, which keeps the commanded curvature omega / v
   (:func:`_saturate_wheels`; clipping each wheel alone bends the path);
3. optional acceleration limit on the references (``wheel_accel_max_radps2``),
   again with one common factor per robot, so a ramp from rest keeps the curvature;
4. the measured wheel speed: from the encoder, i.e. the wheel angle quantized to
   ``encoder_counts`` per revolution and differenced over ``encoder_window_s``
   (``encoder_counts = 0``: the true shaft speed);
5. PI per wheel on (reference - measured speed);
6. the torque is clamped to the motor's torque-speed line
   tau in [-tau_s (1 + w / w_nl), tau_s (1 - w / w_nl)] intersected with
   [-tau_s, tau_s], where w is the shaft speed (back-EMF is physics, not a
   sensor reading, so the plant passes the true joint velocity);
7. anti-windup: the integrator is frozen only while the unclamped output pushes
   further into the active limit (output above the upper limit with a positive
   error, or below the lower limit with a negative error). The common rule
   "freeze while saturated and sign(error) == sign(output)" deadlocks against a
   speed-dependent limit: past the no-load speed the upper limit is negative, the
   rule freezes a wound-up integrator there and the wheel never brakes harder
   than that limit.

Default gains (RobotPhysics, TurtleBot3 Burger preset) were tuned on the MuJoCo
plant (tests/test_motor.py and tests/test_mujoco_plant.py measure them); see
:data:`STEP_RESPONSE_NOTE` for the measured numbers.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ..core import kernels
from ..core.kinematics import unicycle_to_wheels, wheels_to_unicycle
from ..errors import ScenarioError, real_number
from ..scenario.robot import RobotPhysics

__all__ = ["MotorDriver", "torque_limits", "STEP_RESPONSE_NOTE"]

STEP_RESPONSE_NOTE = """\
Measured on the MuJoCo plant (mujoco 4.0.1; one TurtleBot3 Burger on the floor; physics
and motor period 2 ms; 4096-count encoders, 10 ms speed window), default gains
kp = 1.5 N m s/rad, ki = 10 N m/rad, armature 0.024 kg m^2:
  wheel-speed step 0 -> 3 rad/s (v 0 -> 0.098 m/s):
    rise time 10-90 %    54 ms   (torque-limited: 1.5 N m on ~0.025 kg m^2)
    overshoot            2.3 %
    steady-state error   0.025 % (mean over 0.5-1 s; encoder noise 0.5 % rms)
  step 0 -> 1 rad/s: rise 18 ms, overshoot 7.4 %, steady-state error 0.05 %
  both wheels held 1 s at the reference, then released: overshoot 2.3 % at
    3 rad/s, 7.5 % at 1 rad/s (the integrator holds tau_s - kp ref at the stall)
See tests/test_mujoco_plant.py for the asserted bounds."""


# ----------------------------------------------------------------------------- kinematics


# one mapping for the whole package (rendezvous.core.kinematics); private names kept for callers
_unicycle_to_wheels = unicycle_to_wheels
_wheels_to_unicycle = wheels_to_unicycle


def _saturate_wheels(wl, wr, wmax):
    """Scale (wl, wr) by one common factor so that max(|wl|, |wr|) <= wmax.

    Keeps the ratio wl / wr, hence the curvature omega / v. Broadcasts; returns
    the scaled pair and the factor (<= 1).
    """
    peak = np.maximum(np.abs(wl), np.abs(wr))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        factor = np.where(peak > wmax, wmax / peak, 1.0)
    return wl * factor, wr * factor, factor


def torque_limits(speed_radps, stall_torque_nm, no_load_speed_radps):
    """Lower and upper torque limit (N m) of a DC motor at shaft speed w (rad/s).

    The torque-speed line tau in [-tau_s (1 + w/w_nl), tau_s (1 - w/w_nl)],
    intersected with [-tau_s, tau_s]; past |w| = 2 w_nl, where the two do not
    meet, both limits are the nearest end (full braking). Broadcasts.
    """
    ratio = speed_radps / no_load_speed_radps
    hi = np.clip(stall_torque_nm * (1.0 - ratio), -stall_torque_nm, stall_torque_nm)
    lo = np.clip(-stall_torque_nm * (1.0 + ratio), -stall_torque_nm, stall_torque_nm)
    return lo, hi


# ----------------------------------------------------------------------------- driver


def _read_only(a: np.ndarray) -> np.ndarray:
    view = a.view()
    view.flags.writeable = False
    return view


def _per_robot(robots: Sequence[RobotPhysics], name: str) -> np.ndarray:
    return np.array([float(getattr(r, name)) for r in robots])[:, None]


def _check_dt(dt_s: float) -> float:
    dt = real_number("dt_s", dt_s)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ScenarioError("dt_s", f"must be a finite number > 0 (s), got {dt_s!r}")
    return dt


def _check_radius_array(field: str, value, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0.0):
        raise ScenarioError(field, f"must be {n} finite numbers > 0 (m), got {value!r}")
    return arr


def _check_torque_limit(value, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0.0):
        raise ScenarioError("torque_limit_nm",
                            f"must be {n} finite numbers > 0 (N m), got {value!r}")
    return arr


def _check_driver_robots(robots) -> tuple[RobotPhysics, ...]:
    robots = tuple(robots)
    if not robots:
        raise ScenarioError("robots", "must hold at least one RobotPhysics")
    for i, rob in enumerate(robots):
        for name in ("wheel_radius_m", "track_m", "stall_torque_nm", "no_load_speed_radps",
                     "wheel_speed_max_radps", "wheel_accel_max_radps2"):
            value = real_number(f"robots[{i}].{name}", getattr(rob, name))
            if not (value > 0.0) or math.isnan(value):
                raise ScenarioError(f"robots[{i}].{name}", f"must be > 0, got {value!r}")
        for name in ("kp_nm_per_radps", "ki_nm_per_rad", "encoder_window_s"):
            value = real_number(f"robots[{i}].{name}", getattr(rob, name))
            if not (math.isfinite(value) and value >= 0.0):
                raise ScenarioError(f"robots[{i}].{name}",
                                    f"must be finite and >= 0, got {value!r}")
        if not (isinstance(rob.encoder_counts, int) and rob.encoder_counts >= 0):
            raise ScenarioError(f"robots[{i}].encoder_counts",
                                f"must be an integer >= 0 (0 = no quantization), "
                                f"got {rob.encoder_counts!r}")
    return robots


def _check_loop_stability(robots: Sequence[RobotPhysics], dt_s: float) -> None:
    """Refuse gains that make the sampled wheel loop unstable.

    The loop updates the torque once per tick, explicitly: with the wheel lifted
    or slipping, the inertia the motor sees is about the armature J, and the
    proportional part alone has the discrete pole 1 - kp dt / J, which leaves the
    unit circle for kp dt / J > 2 and rings for > 1. The check uses the armature
    only (the wheel's own inertia is ~1e-3 of it for the default robot).
    """
    for i, rob in enumerate(robots):
        ratio = (rob.kp_nm_per_radps * dt_s / rob.armature_kgm2 if rob.armature_kgm2 > 0
                 else (math.inf if rob.kp_nm_per_radps > 0 else 0.0))
        if ratio > 1.0:
            raise ScenarioError(
                f"robots[{i}].kp_nm_per_radps",
                f"= {rob.kp_nm_per_radps!r} with dt_s = {dt_s!r} s and armature_kgm2 = "
                f"{rob.armature_kgm2!r} makes the sampled wheel loop ring or diverge "
                f"(kp dt / armature = {ratio:.3g}, must be <= 1); lower kp or the motor period",
            )


class MotorDriver:
    """Wheel-velocity PI loops of N robots with torque-speed limits (numpy only).

    Usage, every control period: ``set_command(cmd)``; then every motor tick:
    ``tau = step(wheel_angle_rad=..., wheel_speed_radps=...)`` and apply ``tau``.

    Args:
      robots: (N,) physical figures; the driver reads track_m, stall_torque_nm,
        no_load_speed_radps, wheel_speed_max_radps, wheel_accel_max_radps2,
        kp_nm_per_radps, ki_nm_per_rad, encoder_counts, encoder_window_s.
      dt_s: motor (inner-loop) period, s.
      wheel_radius_m: (N,) wheel radius the driver uses to map (v, omega) to wheel
        speeds, m; default each robot's wheel_radius_m (the plant passes the
        calibrated rolling radius).
      quantize: False ignores encoder_counts (the PI sees the true shaft speed).
      torque_limit_nm: (N,) or scalar extra clamp |tau| <= limit, N m, inside the
        torque-speed line (a current limit; rendezvous.scenario.perturb's
        ``motor.torque_limit_scale``); None = none (the default).

    The attributes below are read-only views, (N, 2) [left, right] unless stated.

    Attributes:
      wheel_target: references after common-factor saturation, rad/s.
      wheel_ref: references after the acceleration limit (what the PI tracks), rad/s.
      measured_speed: the speed the PI used at the last tick, rad/s.
      torque: torque commanded at the last tick, N m.
      torque_low, torque_high: the torque limits at the last tick, N m.
      saturated: (N, 2) bool, the PI output was clamped at the last tick (the
        torque sat at torque_low or torque_high).
      saturation: (N,) common factor applied at the last set_command (1 = none).
    """

    def __init__(
        self,
        robots: Sequence[RobotPhysics],
        *,
        dt_s: float,
        wheel_radius_m=None,
        quantize: bool = True,
        torque_limit_nm=None,
    ):
        robots = _check_driver_robots(robots)
        n = len(robots)
        self.n_robots = n
        self.dt_s = _check_dt(dt_s)
        _check_loop_stability(robots, self.dt_s)
        if wheel_radius_m is None:
            wheel_radius_m = [r.wheel_radius_m for r in robots]
        self.wheel_radius_m = _check_radius_array("wheel_radius_m", wheel_radius_m, n)
        self._r = self.wheel_radius_m[:, None]
        self._track = _per_robot(robots, "track_m")
        self._wmax = _per_robot(robots, "wheel_speed_max_radps")
        self._amax = _per_robot(robots, "wheel_accel_max_radps2")
        self._kp = _per_robot(robots, "kp_nm_per_radps")
        self._ki = _per_robot(robots, "ki_nm_per_rad")
        self._tau_s = _per_robot(robots, "stall_torque_nm")
        self._w_nl = _per_robot(robots, "no_load_speed_radps")
        counts = np.array([r.encoder_counts if quantize else 0 for r in robots])
        self._quantized = (counts > 0)[:, None]  # (N, 1)
        self._any_quantized = bool(self._quantized.any())
        self._all_quantized = bool(self._quantized.all())
        self._counts_per_rad = (counts / (2.0 * math.pi))[:, None]  # 0 where not quantized
        rad_per_count = np.where(counts > 0, 2.0 * math.pi / np.maximum(counts, 1), 0.0)
        self._rad_per_count = rad_per_count[:, None]
        self._window = np.array(
            [max(1, round(r.encoder_window_s / self.dt_s)) for r in robots], dtype=np.int64)
        self._hist_len = int(self._window.max()) + 1
        self._speed_scale = self._rad_per_count / (self._window[:, None] * self.dt_s)
        self._step_max = self._amax * self.dt_s  # (N, 1), inf = no limit
        self._has_accel_limit = bool(np.isfinite(self._amax).any())
        self._inv_w_nl = 1.0 / self._w_nl
        self._tau_cap = None
        if torque_limit_nm is not None:
            cap = _check_torque_limit(torque_limit_nm, n)
            self._tau_cap = cap[:, None]
        self._rows = np.arange(n)
        # the parameter block of the compiled twin (rendezvous.core.kernels.driver_tick)
        prm = np.zeros((n, len(kernels.DRIVER_PARAM_COLUMNS)))
        cols = {name: k for k, name in enumerate(kernels.DRIVER_PARAM_COLUMNS)}
        prm[:, cols["step_max"]] = self._step_max[:, 0]
        prm[:, cols["quantized"]] = self._quantized[:, 0]
        prm[:, cols["counts_per_rad"]] = self._counts_per_rad[:, 0]
        prm[:, cols["rad_per_count"]] = self._rad_per_count[:, 0]
        prm[:, cols["window"]] = self._window
        prm[:, cols["speed_scale"]] = self._speed_scale[:, 0]
        prm[:, cols["tau_s"]] = self._tau_s[:, 0]
        prm[:, cols["inv_w_nl"]] = self._inv_w_nl[:, 0]
        prm[:, cols["tau_cap"]] = np.inf if self._tau_cap is None else self._tau_cap[:, 0]
        prm[:, cols["kp"]] = self._kp[:, 0]
        prm[:, cols["ki"]] = self._ki[:, 0]
        self._prm = prm
        self.reset()

    # -- state

    def reset(self) -> None:
        """Zero the references, integrators, torques and encoder history."""
        n = self.n_robots
        # one state block, rows kernels.DRIVER_STATE_ROWS; the attributes are its rows
        # and are only ever written in place (the compiled twin shares them)
        self._state = np.zeros((len(kernels.DRIVER_STATE_ROWS), n, 2))
        (self._target, self._ref, self._integral, self._torque, self._speed, self._lo,
         self._hi) = self._state  # integral: rad (integral of the speed error)
        self._saturated = np.zeros((n, 2), dtype=bool)
        self._saturation = np.ones(n)
        self._counts = np.zeros((self._hist_len, n, 2))
        self._tick = np.zeros(1, dtype=np.int64)

    def command_kernel_args(self) -> tuple:
        """The arguments of :func:`rendezvous.core.kernels.driver_command` after ``cmd``."""
        return (np.ascontiguousarray(self._r[:, 0]), np.ascontiguousarray(self._track[:, 0]),
                np.ascontiguousarray(self._wmax[:, 0]), self._target, self._saturation)

    def kernel_args(self) -> tuple:
        """The arguments of :func:`rendezvous.core.kernels.driver_tick` after (angle, speed).

        The arrays are the driver's own state (updated in place by the kernel);
        the compiled plant loop (rendezvous.sim.plants.mujoco) calls the kernel itself.
        """
        return (self._state, self._saturated, self._counts, self._tick, self._prm,
                self._has_accel_limit, self._any_quantized, self._all_quantized,
                self._tau_cap is not None, self.dt_s)

    @property
    def wheel_target(self) -> np.ndarray:
        return _read_only(self._target)

    @property
    def wheel_ref(self) -> np.ndarray:
        return _read_only(self._ref)

    @property
    def measured_speed(self) -> np.ndarray:
        return _read_only(self._speed)

    @property
    def torque(self) -> np.ndarray:
        return _read_only(self._torque)

    @property
    def torque_low(self) -> np.ndarray:
        return _read_only(self._lo)

    @property
    def torque_high(self) -> np.ndarray:
        return _read_only(self._hi)

    @property
    def saturated(self) -> np.ndarray:
        return _read_only(self._saturated)

    @property
    def saturation(self) -> np.ndarray:
        return _read_only(self._saturation)

    # -- commands

    def set_command(self, cmd: np.ndarray) -> None:
        """Set the (v, omega) each robot tracks until the next call.

        Args:
          cmd: (N, 2) v (m/s), omega (rad/s); must be finite.
        """
        cmd = np.asarray(cmd, dtype=float)
        if cmd.shape != (self.n_robots, 2):
            raise ScenarioError("cmd", f"must have shape ({self.n_robots}, 2) (v m/s, omega "
                                       f"rad/s), got {cmd.shape}")
        if not np.all(np.isfinite(cmd)):
            i = int(np.argwhere(~np.isfinite(cmd))[0, 0])
            raise ScenarioError("cmd", f"must be finite; robot {i} has {cmd[i].tolist()}")
        wl, wr = _unicycle_to_wheels(cmd[:, :1], cmd[:, 1:], self._r, self._track)
        wl, wr, factor = _saturate_wheels(wl, wr, self._wmax)
        self._target[:, 0] = wl[:, 0]
        self._target[:, 1] = wr[:, 0]
        self._saturation[:] = factor[:, 0]

    # -- inner loop

    def _measure(self, angle: np.ndarray, speed: np.ndarray) -> np.ndarray:
        """Encoder speed: quantized angle differenced over the window (0 on the first tick)."""
        counts = np.floor(angle * self._counts_per_rad)
        ticks = int(self._tick[0])
        self._counts[ticks % self._hist_len] = counts
        if ticks >= self._hist_len - 1:  # every window is full
            old = self._counts[(ticks - self._window) % self._hist_len, self._rows]
            est = (counts - old) * self._speed_scale
        else:
            window = np.minimum(self._window, ticks)[:, None]
            old = self._counts[(ticks - window[:, 0]) % self._hist_len, self._rows]
            est = (counts - old) * self._rad_per_count / (np.maximum(window, 1) * self.dt_s)
        if self._all_quantized:
            return est
        return np.where(self._quantized, est, speed)

    def step(self, *, wheel_angle_rad: np.ndarray, wheel_speed_radps: np.ndarray,
             compiled: bool = False) -> np.ndarray:
        """One motor tick: the torque (N m) to apply until the next tick.

        Args:
          wheel_angle_rad: (N, 2) wheel joint angles, rad (the encoder's input).
          wheel_speed_radps: (N, 2) wheel joint speeds, rad/s (used for the
            torque-speed line, and as the measurement when there is no encoder).
          compiled: run the tick in the compiled twin
            (:func:`rendezvous.core.kernels.driver_tick`, bit-identical); False runs this
            numpy reference.

        Returns:
          (N, 2) torque, N m, within the torque-speed envelope and +-stall torque.
        """
        if compiled:
            angle = np.ascontiguousarray(wheel_angle_rad, dtype=float)
            speed = np.ascontiguousarray(wheel_speed_radps, dtype=float)
            shape = (self.n_robots, 2)
            if angle.shape != shape or speed.shape != shape:
                raise ScenarioError("wheel_angle_rad, wheel_speed_radps",
                                    f"must have shape {shape}, got {angle.shape} and "
                                    f"{speed.shape}")
            tau = np.empty(shape)
            kernels.driver_tick(angle, speed, *self.kernel_args(), tau)
            return tau
        speed = np.asarray(wheel_speed_radps, dtype=float)
        # 3. acceleration limit on the references (one common factor per robot)
        if self._has_accel_limit:
            delta = self._target - self._ref
            peak = np.abs(delta).max(axis=1, keepdims=True)
            f = np.minimum(1.0, self._step_max / np.maximum(peak, 1e-300))
            self._ref[...] = self._ref + f * delta
        else:
            self._ref[...] = self._target
        # 4. measurement
        if self._any_quantized:
            measured = self._measure(np.asarray(wheel_angle_rad, dtype=float), speed)
        else:
            measured = speed.copy()
        self._tick[0] += 1
        # 6. torque-speed line at the shaft speed, within +-stall torque
        tau_s = self._tau_s
        ratio = speed * self._inv_w_nl
        hi = np.minimum(np.maximum(tau_s - tau_s * ratio, -tau_s), tau_s)
        lo = np.minimum(np.maximum(-tau_s - tau_s * ratio, -tau_s), tau_s)
        if self._tau_cap is not None:
            cap = self._tau_cap
            hi = np.minimum(np.maximum(hi, -cap), cap)
            lo = np.minimum(np.maximum(lo, -cap), cap)
        # 5., 7. PI with anti-windup: freeze only while pushing further into the limit
        err = self._ref - measured
        integral = self._integral + err * self.dt_s
        p_term = self._kp * err
        raw = p_term + self._ki * integral
        freeze = ((raw > hi) & (err > 0.0)) | ((raw < lo) & (err < 0.0))
        if freeze.any():
            integral = np.where(freeze, self._integral, integral)
        self._integral[...] = integral
        out = p_term + self._ki * integral
        tau = np.minimum(np.maximum(out, lo), hi)
        self._saturated[...] = (out > hi) | (out < lo)
        self._speed[...] = measured
        self._lo[...] = lo
        self._hi[...] = hi
        self._torque[...] = tau
        return tau.copy()
