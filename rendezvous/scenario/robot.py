"""Physical parameters of one differential-drive robot (no MuJoCo import).

The default preset is a TurtleBot3-Burger-class robot with the real figures
(sources in ``models/README.md``). Scenarios select a preset and may override
any field, for all robots or per robot; the model builder and the motor driver
read these values and nothing else.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

from .schema import described

__all__ = ["RobotPhysics", "PRESETS", "preset"]


@dataclass(frozen=True)
class RobotPhysics:
    """Physical figures of one robot. Units are in the field names; each field's unit,
    valid range and meaning are in its metadata (:mod:`rendezvous.scenario.schema`)."""

    wheel_radius_m: float = described(
        0.033, "m", "(0, inf); at least 0.001 on MuJoCo",
        "wheel radius (the collider's geometry).")
    track_m: float = described(0.160, "m", "(0, inf)",
                               "distance between the wheel contact points.")
    body_radius_m: float = described(
        0.10, "m", "(0, inf)", "radius of the body disk used for robot-robot contact and "
        "for the collision metrics.")
    mass_kg: float = described(1.0, "kg", "(0, inf)", "total mass.")
    wheel_friction: float = described(
        1.0, "1", "(0, inf)", "sliding friction coefficient mu of the wheel colliders "
        "(MuJoCo takes the element-wise max of the two geoms' mu, so mu is set on the "
        "wheels; the floor has a lower one).")
    stall_torque_nm: float = described(
        1.5, "N m", "(0, inf)", "motor stall torque at the wheel (the actuator's ctrlrange; "
        "Dynamixel XL430-W250 at 12 V).")
    no_load_speed_radps: float = described(
        61.0 * 2.0 * math.pi / 60.0, "rad/s", "(0, inf)",
        "motor no-load speed at the wheel (61 rpm): with the stall torque, the driver's "
        "torque-speed line.")
    wheel_speed_max_radps: float = described(
        6.0, "rad/s", "(0, inf)", "the driver's wheel-speed reference limit (below the "
        "no-load speed, so v_max and omega_max are not all reachable).")
    v_max_mps: float = described(0.22, "m/s", "(0, inf)", "linear speed limit of the robot.")
    omega_max_radps: float = described(2.84, "rad/s", "(0, inf)",
                                       "angular speed limit of the robot.")
    kp_nm_per_radps: float = described(
        1.5, "N m s/rad", "(0, inf)", "proportional gain of the wheel-velocity PI loop "
        "(tuned on the MuJoCo plant for the default armature and a 2 ms motor period; the "
        "driver refuses kp dt / armature > 1, where the sampled loop rings or diverges).")
    ki_nm_per_rad: float = described(10.0, "N m/rad", "(0, inf)",
                                     "integral gain of the wheel-velocity PI loop.")
    encoder_counts: int = described(4096, "counts/rev", "[0, inf), an integer",
                                    "encoder counts per wheel revolution (0 = no "
                                    "quantization).")
    encoder_window_s: float = described(
        0.01, "s", "(0, 1]", "the driver's wheel speed is the difference of quantized "
        "encoder angles over this window (one motor tick at least). 10 ms keeps the speed "
        "quantum (2 pi / 4096 / 0.01 s = 0.15 rad/s) and the delay (5 ms) small next to the "
        "loop bandwidth (about 60 rad/s).")
    wheel_accel_max_radps2: float = described(
        math.inf, "rad/s²", "(0, inf], inf = none", "the wheel reference's acceleration "
        "limit.")
    armature_kgm2: float = described(
        0.024, "kg m²", "[0, inf)", "reflected rotor inertia at each wheel joint. Not "
        "published by ROBOTIS; MuJoCo Menagerie's identified armature of the XM430-W350 "
        "(0.045 kg m², gear 353.5:1) scaled by the squared gear ratio of the XL430-W250 "
        "(258.5:1). It dominates the wheel inertia and gives a mechanical time constant "
        "J w_nl / tau_s = 0.1 s.")
    wheel_damping_nms: float = described(
        1e-3, "N m s/rad", "[0, inf)", "viscous damping at each wheel joint (gear friction; "
        "the motor's back-EMF is the driver's torque-speed line).")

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
