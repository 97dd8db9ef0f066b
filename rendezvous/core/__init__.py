"""The pure math: numpy (and numba) only, never MuJoCo.

- :mod:`.navigation`: the navigation functions (dipolar, follower), gradients, Hessians.
- :mod:`.control`: the control law, per robot and batched.
- :mod:`.kinematics`: unicycle, wheel mapping, command limits.
- :mod:`.graph`: disk graphs, spanning trees, algebraic connectivity.
- :mod:`.sensing`: neighbour sets with hysteresis and faults, the avoidance switch.
- :mod:`.metrics`, :mod:`.diagnostics`: what a recorded trajectory says.
- :mod:`.kernels`: compiled twins of the hot loops, each tested against its numpy reference.
"""
