"""rendezvous: a MuJoCo reproduction and robustness lab for the decentralized
rendezvous controller of Kan et al. (arXiv 1402.5639).

Layers, each importing only the ones above it in this list:

- :mod:`rendezvous.core`: the pure math (navigation functions, control law,
  kinematics, graphs, sensing, metrics, compiled kernels); never MuJoCo.
- :mod:`rendezvous.scenario`: TOML scenarios, perturbations, robot figures, swarms.
- :mod:`rendezvous.policies`: the controllers (the paper's law and the baselines).
- :mod:`rendezvous.sim`: the MuJoCo model builder, the motor driver, the plants.
- :mod:`rendezvous.run`: the closed loop and the run directory.
- :mod:`rendezvous.env`: the dm_control, PettingZoo, Gymnasium and vector environments.
- :mod:`rendezvous.lab`: sweeps and comparisons.
- :mod:`rendezvous.viz`: rendering, videos, figures.
- :mod:`rendezvous.cli`: the ``rendezvous`` command.

Importing the package sets two environment defaults, each only where the user has
not set it: ``NUMBA_DISABLE_INTEL_SVML=1`` (numba would otherwise vectorize the
kernels' math with Intel's SVML where it is installed, whose last bits depend on
the CPU), and, on a machine without a display, ``MUJOCO_GL=egl`` (dm_control and
MuJoCo would otherwise try GLFW first and print a display error).
"""

import os as _os

__version__ = "0.1.0"

_os.environ.setdefault("NUMBA_DISABLE_INTEL_SVML", "1")
if not (_os.environ.get("DISPLAY") or _os.environ.get("WAYLAND_DISPLAY")):
    _os.environ.setdefault("MUJOCO_GL", "egl")
