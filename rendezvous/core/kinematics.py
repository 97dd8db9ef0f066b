"""Unicycle kinematics (eq. ``eq:dynamics``), wheel mapping and command limits.

numpy, with the CPU-independent math of :mod:`.portable`. Shapes: ``N`` robots; a pose
is ``(x, y, theta)`` in m, m, rad.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import portable as pm

__all__ = [
    "wrap_angle",
    "unicycle_step",
    "unicycle_to_wheels",
    "wheels_to_unicycle",
    "saturate_wheels",
    "CommandLimits",
    "limit_commands",
]


def wrap_angle(a):
    """Wrap angles (rad) to (-pi, pi]."""
    a = np.asarray(a, dtype=float)
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def unicycle_step(pose, v, omega, dt):
    """Exact solution of the unicycle over ``dt`` with (v, omega) held.

    Args:
      pose: (N, 3) x, y, theta.
      v: (N,) linear speed, m/s.
      omega: (N,) angular speed, rad/s.
      dt: step, s.

    Returns:
      (N, 3) pose after ``dt``, theta wrapped to (-pi, pi].
    """
    pose = np.asarray(pose, dtype=float)
    th = pose[:, 2]
    a = np.asarray(omega, dtype=float) * dt
    # sin(a)/a and (1 - cos a)/a, both smooth at a = 0
    s = pm.sinc(a / np.pi)
    c = 0.5 * a * pm.sinc(a / (2.0 * np.pi)) ** 2
    ds = np.asarray(v, dtype=float) * dt
    out = np.empty_like(pose)
    cos_th, sin_th = pm.cos(th), pm.sin(th)
    out[:, 0] = pose[:, 0] + ds * (cos_th * s - sin_th * c)
    out[:, 1] = pose[:, 1] + ds * (sin_th * s + cos_th * c)
    out[:, 2] = wrap_angle(th + a)
    return out


def unicycle_to_wheels(v, omega, wheel_radius_m, track_m):
    """Wheel speeds (rad/s) ``(w_left, w_right)`` for (v, omega)."""
    v = np.asarray(v, dtype=float)
    omega = np.asarray(omega, dtype=float)
    half = 0.5 * np.asarray(track_m, dtype=float) * omega
    return (v - half) / wheel_radius_m, (v + half) / wheel_radius_m


def wheels_to_unicycle(w_left, w_right, wheel_radius_m, track_m):
    """(v, omega) of wheel speeds ``w_left``, ``w_right`` (rad/s)."""
    wl = np.asarray(w_left, dtype=float) * wheel_radius_m
    wr = np.asarray(w_right, dtype=float) * wheel_radius_m
    return 0.5 * (wl + wr), (wr - wl) / track_m


def saturate_wheels(w_left, w_right, w_max):
    """Scale both wheel speeds by one common factor so neither exceeds ``w_max``.

    Keeps the ratio of the wheels, hence the path curvature (clipping each wheel
    alone bends the path).
    """
    wl = np.asarray(w_left, dtype=float)
    wr = np.asarray(w_right, dtype=float)
    scale = np.maximum(1.0, np.maximum(np.abs(wl), np.abs(wr)) / w_max)
    return wl / scale, wr / scale


@dataclass(frozen=True)
class CommandLimits:
    """The robot's command limits, shared by every backend.

    Attributes (each (N,) or scalar; ``inf`` disables a limit):
      v_max_mps: linear speed limit, m/s.
      omega_max_radps: angular speed limit, rad/s.
      wheel_speed_max_radps: wheel speed limit, rad/s.
      wheel_radius_m: wheel radius used for the wheel-speed limit, m.
      track_m: track used for the wheel-speed limit, m.
    """

    v_max_mps: np.ndarray | float = np.inf
    omega_max_radps: np.ndarray | float = np.inf
    wheel_speed_max_radps: np.ndarray | float = np.inf
    wheel_radius_m: np.ndarray | float = 0.033
    track_m: np.ndarray | float = 0.160


def limit_commands(cmd, limits: CommandLimits | None):
    """Scale each robot's (v, omega) by one factor so every limit holds.

    One common factor per robot (not a clip of each component) keeps the
    commanded curvature v/omega, so a limited robot still follows the path the
    law asks for, only slower.

    Args:
      cmd: (N, 2) v (m/s), omega (rad/s).
      limits: the limits, or None for none.

    Returns:
      (N, 2) limited commands (a new array).
    """
    cmd = np.asarray(cmd, dtype=float)
    if limits is None:
        return cmd.copy()
    v = cmd[:, 0]
    w = cmd[:, 1]
    wl, wr = unicycle_to_wheels(v, w, limits.wheel_radius_m, limits.track_m)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = np.stack(
            [
                np.abs(v) / limits.v_max_mps,
                np.abs(w) / limits.omega_max_radps,
                np.maximum(np.abs(wl), np.abs(wr)) / limits.wheel_speed_max_radps,
            ]
        )
    ratios = np.nan_to_num(ratios, nan=0.0)
    scale = np.maximum(1.0, ratios.max(axis=0))
    return cmd / scale[:, None]
