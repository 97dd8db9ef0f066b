"""Physical parameters of one differential-drive robot (no MuJoCo import).

The default preset is a TurtleBot3-Burger-class robot with the real figures
(sources in ``models/README.md``). Scenarios select a preset and may override
any field, for all robots or per robot; the model builder and the motor driver
read these values and nothing else.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

__all__ = ["RobotPhysics", "PRESETS", "preset"]


@dataclass(frozen=True)
class RobotPhysics:
    """Physical figures of one robot. Units are in the field names.

    Attributes:
      wheel_radius_m: wheel radius (geometry of the collider), m.
      track_m: distance between the wheel contact points, m.
      body_radius_m: radius of the body disk used for robot-robot contact, m.
      mass_kg: total mass, kg.
      wheel_friction: sliding friction coefficient mu of the wheel colliders
        (MuJoCo takes the element-wise max of the two geoms, so mu is set on the
        wheels; the floor has a lower mu).
      stall_torque_nm: motor stall torque at the wheel, N m (actuator ctrlrange).
      no_load_speed_radps: motor no-load speed at the wheel, rad/s.
      wheel_speed_max_radps: wheel-speed reference limit of the driver, rad/s.
      v_max_mps: linear speed limit of the robot, m/s.
      omega_max_radps: angular speed limit of the robot, rad/s.
      kp_nm_per_radps: proportional gain of the wheel-velocity PI loop, N m s/rad.
      ki_nm_per_rad: integral gain of the wheel-velocity PI loop, N m/rad.
        The defaults (1.5, 10) were tuned on the MuJoCo plant for the default
        armature and a 2 ms motor period (rendezvous/motor.py gives the measured
        step response); the driver refuses kp dt / armature > 1, where the
        sampled loop rings or diverges.
      encoder_counts: encoder counts per wheel revolution (0 = no quantization).
      encoder_window_s: the driver's wheel speed is the difference of quantized
        encoder angles over this window, s (one motor tick at least). 10 ms keeps
        the speed quantum (2 pi / 4096 / 0.01 s = 0.15 rad/s) and the delay (5 ms)
        small next to the loop bandwidth (~60 rad/s).
      wheel_accel_max_radps2: wheel reference acceleration limit (inf = none).
      armature_kgm2: reflected rotor inertia at each wheel joint, kg m^2. Not
        published by ROBOTIS; estimated from MuJoCo Menagerie's identified
        armature of the XM430-W350 (0.045 kg m^2, gear 353.5:1) scaled by the
        squared gear ratio of the XL430-W250 (258.5:1): 0.045 (258.5/353.5)^2 =
        0.024. It dominates the wheel inertia (the robot adds m r^2 / 2 = 5e-4
        per wheel) and gives a mechanical time constant J w_nl / tau_s = 0.1 s.
      wheel_damping_nms: viscous damping at each wheel joint, N m s/rad (gear
        friction; the motor's back-EMF is the driver's torque-speed line).
    """

    wheel_radius_m: float = 0.033
    track_m: float = 0.160
    body_radius_m: float = 0.10
    mass_kg: float = 1.0
    wheel_friction: float = 1.0
    stall_torque_nm: float = 1.5
    no_load_speed_radps: float = 61.0 * 2.0 * math.pi / 60.0
    wheel_speed_max_radps: float = 6.0
    v_max_mps: float = 0.22
    omega_max_radps: float = 2.84
    kp_nm_per_radps: float = 1.5
    ki_nm_per_rad: float = 10.0
    encoder_counts: int = 4096
    encoder_window_s: float = 0.01
    wheel_accel_max_radps2: float = math.inf
    armature_kgm2: float = 0.024
    wheel_damping_nms: float = 1e-3

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))

    def with_overrides(self, **values) -> RobotPhysics:
        return replace(self, **values)


PRESETS: dict[str, RobotPhysics] = {
    "turtlebot3_burger": RobotPhysics(),
}


def preset(name: str) -> RobotPhysics:
    """The preset called ``name``; raises UnknownNameError listing the valid ones."""
    from ..errors import UnknownNameError

    try:
        return PRESETS[name]
    except KeyError:
        raise UnknownNameError("robot preset", name, PRESETS) from None
