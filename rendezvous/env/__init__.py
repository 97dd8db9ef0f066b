"""Environments for comparing and learning controllers.

:func:`load` gives the dm_control environment of the rendezvous task
(:mod:`.dmc`); :mod:`.policies` holds the baselines (``nf``, the paper's law;
``consensus``; ``barrier``; ``random``).
"""

from .dmc import (  # noqa: F401
    ACTIONS,
    OBSERVATIONS,
    InitConfig,
    PhysicsFault,
    RendezvousPhysics,
    RendezvousTask,
    RewardConfig,
    build_scenario_model,
    load,
    sample_initial_poses,
)
from .init import initial_edges as _initial_edges  # noqa: F401

__all__ = ["ACTIONS", "OBSERVATIONS", "InitConfig", "RewardConfig", "PhysicsFault",
           "RendezvousPhysics", "RendezvousTask", "load", "build_scenario_model",
           "sample_initial_poses"]
