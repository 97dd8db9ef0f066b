"""rendezvous: a MuJoCo reproduction and robustness lab for the decentralized
rendezvous controller of Kan et al. (arXiv 1402.5639).

Layers, each importing only the ones above it in this list:

- :mod:`rendezvous.core`: the pure math (navigation functions, control law,
  kinematics, graphs, sensing, metrics, compiled kernels); never MuJoCo.
- :mod:`rendezvous.scenario`: TOML scenarios, perturbations, robot figures, swarms.
- :mod:`rendezvous.sim`: the MuJoCo model builder, the motor driver, the plants.
- :mod:`rendezvous.run`: the closed loop and the run directory.
- :mod:`rendezvous.env`: the dm_control environment and the policies.
- :mod:`rendezvous.lab`: sweeps and comparisons.
- :mod:`rendezvous.viz`: rendering, videos, figures.
- :mod:`rendezvous.cli`: the ``rendezvous`` command.

Modules that moved keep their old import path for a while
(``import rendezvous.runner`` still works, with a DeprecationWarning naming the
new place): see :data:`MOVED`.
"""

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

__version__ = "0.1.0"

MOVED = {
    "navigation": "core.navigation", "control": "core.control", "kinematics": "core.kinematics",
    "graph": "core.graph", "sensing": "core.sensing", "metrics": "core.metrics",
    "diagnostics": "core.diagnostics", "kernels": "core.kernels",
    "perturb": "scenario.perturb", "robot": "scenario.robot", "swarm": "scenario.swarm",
    "model": "sim.model", "motor": "sim.motor", "plants": "sim.plants",
    "plants.base": "sim.plants.base", "plants.kinematic": "sim.plants.kinematic",
    "plants.mujoco": "sim.plants.mujoco",
    "runner": "run.loop",
    "harness": "lab.compare", "compare": "lab.backends", "sweep": "lab.sweep",
    "render": "viz.render", "video": "viz.video", "figures": "viz.figures",
}
"""Old module path (under ``rendezvous.``) -> the new one, for the deprecation aliases."""


class _MovedFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Imports ``rendezvous.<old>`` as the module at its new place, with a warning."""

    def find_spec(self, fullname, path=None, target=None):
        head, _, rest = fullname.partition(".")
        if head != __name__ or rest not in MOVED:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec):
        new = f"{__name__}.{MOVED[spec.name.partition('.')[2]]}"
        warnings.warn(f"{spec.name} moved to {new}; import it from there", DeprecationWarning,
                      stacklevel=2)
        return importlib.import_module(new)

    def exec_module(self, module):
        pass


if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
    sys.meta_path.insert(0, _MovedFinder())
