"""The simulation: the MuJoCo model builder, the motor driver and the plants.

- :mod:`.model`: the one MJCF model builder (MjSpec), used by runs, the env and videos.
- :mod:`.motor`: the motor driver (numpy only): wheel references, PI, torque limits.
- :mod:`.plants`: what (v, omega) commands drive: ideal unicycles and MuJoCo robots
  (numpy reference loop and its compiled twin).
"""
