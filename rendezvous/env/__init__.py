"""Environments for comparing and learning controllers.

:func:`load` gives the dm_control environment of the rendezvous task
(:mod:`.dmc`); :mod:`.policies` holds the baselines (``nf``, the paper's law;
``consensus``; ``barrier``; ``random``). The ``rl`` extra
(PettingZoo, Gymnasium: ``pip install -e '.[rl]'`` in the clone) adds
:func:`parallel_env` (a PettingZoo ``ParallelEnv``, one agent per robot,
:mod:`.parallel`) and the Gymnasium ids of :mod:`.gym` (registered on import of
this package when Gymnasium is installed). :func:`vector_env` (:mod:`.vector`,
numpy only) steps B worlds per call on the MuJoCo or the ideal-unicycle backend.
"""

from .dmc import (  # noqa: F401
    ACTIONS,
    COMMAND_ACTION,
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
from .extras import MissingExtraError, available, require
from .init import initial_edges as _initial_edges  # noqa: F401
from .vector import VECTOR_BACKENDS, vector_env, vector_policy  # noqa: F401

__all__ = ["ACTIONS", "COMMAND_ACTION", "OBSERVATIONS", "InitConfig", "RewardConfig",
           "PhysicsFault", "RendezvousPhysics", "RendezvousTask", "load", "build_scenario_model",
           "sample_initial_poses", "parallel_env", "agent_policy", "vector_env", "vector_policy",
           "VECTOR_BACKENDS", "MissingExtraError", "GYM_IDS"]


def parallel_env(scenario="paper", **kwargs):
    """The PettingZoo ``ParallelEnv`` (:func:`rendezvous.env.parallel.parallel_env`).

    Raises:
      MissingExtraError: PettingZoo is not installed (the ``rl`` extra).
    """
    require("pettingzoo", what="rendezvous.env.parallel_env")
    from .parallel import parallel_env as make

    return make(scenario, **kwargs)


def agent_policy(env, name: str = "nf"):
    """Per-agent policy of a ParallelEnv (:func:`rendezvous.env.parallel.agent_policy`)."""
    require("pettingzoo", what="rendezvous.env.agent_policy")
    from .parallel import agent_policy as make

    return make(env, name)


GYM_IDS: tuple[str, ...] = ()
if available("gymnasium"):
    from .gym import GYM_IDS, register  # noqa: F811

    register()
