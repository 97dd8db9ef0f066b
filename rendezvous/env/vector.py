"""Vectorized environments: B worlds of the rendezvous task per call (numpy only).

:func:`vector_env` returns a world-batched, multi-agent environment for a plain
training loop::

    venv = vector_env("paper", num_envs=1024, backend="kinematic")
    obs, info = venv.reset(seed=0)                 # world b seeded with 0 + b
    while True:
        obs, reward, terminated, truncated, info = venv.step(actions)   # (B, N, 2)

Backends (``backend=``):

* ``"kinematic"``: the ideal unicycle
  (:class:`~rendezvous.env.kinematic_vector.KinematicVectorEnv`): limits, unicycle
  step, sensing, observation, reward and termination of all B worlds in a few
  compiled calls (:mod:`rendezvous.core.batch_kernels`).
* ``"mujoco"``: B MuJoCo worlds (:class:`~rendezvous.env.mujoco_vector.MujocoVectorEnv`),
  each the dm_control task of :func:`rendezvous.env.load` (the run's plant, sensing and
  perturbations) and equal to it bit for bit, stepped as one lockstep batch: every
  world's compiled control period in one compiled loop over the worlds, then the
  batched sensing, rewards and termination.

Both step chunks of worlds side by side on ``num_threads`` threads; a world's bits do
not depend on the thread count.

Arrays (B worlds, N robots = agents, K slots): ``obs`` is the ``"local"`` observation
of :mod:`rendezvous.env.dmc` with a leading world axis (``heading`` (B, N),
``wheel_speeds`` (B, N, 2), ``neighbour_rel`` (B, N, K, 2), ``neighbour_mask``,
``neighbour_in_set`` (B, N, K), ``informed`` (B, N), ``goal_rel`` (B, N, 3),
``collision_avoidance`` (B, N)); actions (B, N, 2) in the box ``action_low`` ..
``action_high`` ((N, 2), modes as :func:`rendezvous.env.parallel_env`: ``"unicycle"``,
``"wheels"``, ``"command"``); ``reward`` (B, N) (``reward_sharing`` ``"team"`` or
``"individual"``, :mod:`rendezvous.env.reward`); ``terminated`` (B,) a broken
initial edge or a collision while avoidance is on; ``truncated`` (B,) the time limit.

Auto-reset (per world, in the same step): a world whose episode ended is reset at
once and ``obs`` holds its first observation; ``info["final_observation"]`` holds
every world's observation before any reset (read the rows where
``terminated | truncated``; the very arrays of ``obs`` when no world ended),
``info["termination_code"]`` (B,) int (0 running, 1 edge, 2 collision, 3 time limit:
``TERMINATION_CODES``),
``info["episode_length"]`` (B,) steps of the episode that ended (else the running
count) and ``info["episode_return"]`` (B, N) its summed reward.

Seeds: one per world. ``reset(seed=s)`` seeds world b with s + b; ``reset(seed=[...])``
one each; each world's stream then draws its later random starts (``random_init``).
The sensing faults: on the kinematic backend from the sub-streams of a run seeded
s + b (its first episode is that run's, bit for bit, under the nf law); on the MuJoCo
backend from streams each episode's start draws from the world's stream (as the
dm_control task does).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.batch_kernels import (
    TERMINATION_CODES,
    batch_consensus_kernel,
    batch_limit_kernel,
    batch_local_law_kernel,
)
from ..core.control import _kernel_constants
from ..errors import UnknownNameError
from ..scenario import Scenario
from .mujoco_vector import MujocoVectorEnv
from .vector_base import OBS_KEYS, VectorEnv, obs_shapes, scenario_of, seeds_of

__all__ = ["VECTOR_BACKENDS", "VectorEnv", "MujocoVectorEnv", "vector_env", "VectorNF",
           "VectorConsensus", "VECTOR_POLICIES", "vector_policy", "TERMINATION_CODES", "OBS_KEYS",
           "obs_shapes", "seeds_of"]

VECTOR_BACKENDS = ("kinematic", "mujoco")


# ----------------------------------------------------------------------------- factory


def vector_env(
    scenario: str | Path | Scenario = "paper",
    *,
    num_envs: int = 64,
    backend: str = "kinematic",
    seed=None,
    action: str = "unicycle",
    time_limit: float | None = None,
    random_init: bool = False,
    overrides: list[str] | None = None,
    init=None,
    reward=None,
    reward_sharing: str = "team",
    max_neighbours: int | None = None,
    fast_path: bool = True,
    num_threads: int | None = None,
) -> VectorEnv:
    """B worlds of ``scenario`` on ``backend`` (module docstring).

    Args:
      scenario: a shipped scenario name, a .toml path, or a :class:`Scenario`; its
        ``backend`` adaptations are applied (``Scenario.for_backend``).
      num_envs: B >= 1 (default 64).
      backend: ``"kinematic"`` (default) or ``"mujoco"``.
      seed: None (the scenario's seed + b), an int s (s + b) or B seeds.
      action: ``"unicycle"``, ``"wheels"`` or ``"command"``.
      time_limit: episode length, s; default the scenario's ``duration_s``.
      random_init: seeded random starts that satisfy Assumption 1 (:class:`InitConfig`).
      overrides: ``key=value`` scenario overrides (with a name or a path).
      init, reward: :class:`InitConfig`, :class:`RewardConfig`.
      reward_sharing: ``"team"`` or ``"individual"``.
      max_neighbours: K; default N - 1.
      fast_path: the MuJoCo plant's compiled period (``"mujoco"`` only).
      num_threads: threads stepping chunks of worlds side by side (>= 1; default the
        CPUs this process may use). Every world's bits are the same for any count; a
        batch below 256 worlds steps on the calling thread.

    Raises:
      ScenarioError, UnknownNameError: a bad argument (the message names it).
    """
    if backend not in VECTOR_BACKENDS:
        raise UnknownNameError("backend", backend, VECTOR_BACKENDS)
    if backend == "mujoco":
        return MujocoVectorEnv(scenario, num_envs=num_envs, seed=seed, action=action,
                               time_limit=time_limit, random_init=random_init,
                               overrides=overrides, init=init, reward=reward,
                               reward_sharing=reward_sharing, max_neighbours=max_neighbours,
                               fast_path=fast_path, num_threads=num_threads)
    from .kinematic_vector import KinematicVectorEnv

    scenario = scenario_of(scenario, overrides)
    return KinematicVectorEnv(scenario, num_envs=num_envs, seed=seed, action=action,
                              time_limit=time_limit, random_init=random_init, init=init,
                              reward=reward, reward_sharing=reward_sharing,
                              max_neighbours=max_neighbours, num_threads=num_threads)


# ----------------------------------------------------------------------------- batched nf


class _VectorPolicy:
    """What the batched policies share: the robots' limits, the env's threads and mapping."""

    def __init__(self, env: VectorEnv):
        sc, n = env.scenario, env.n_agents
        self.env = env
        self._informed = np.ascontiguousarray(sc.informed())
        lim = sc.command_limits()
        self._limits = None if lim is None else tuple(
            np.ascontiguousarray(np.broadcast_to(np.asarray(x, dtype=float), (n,)))
            for x in (lim.v_max_mps, lim.omega_max_radps, lim.wheel_speed_max_radps,
                      lim.wheel_radius_m, lim.track_m))

    def _law(self, obs: dict):
        """``law(lo, hi, cmd)``: the policy's (v, omega) of worlds [lo, hi) of ``obs`` into
        ``cmd`` (B, N, 2), before the limits."""
        raise NotImplementedError

    def _run(self, law, actions=None) -> np.ndarray:
        """``law`` on the env's chunks, then the limits, then (``actions(lo, hi, cmd, out)``
        given) the env's action mapping, each chunk on its thread: (B, N, 2)."""
        cmd = np.empty((self.env.num_envs, self.env.n_agents, 2))
        out = cmd if self._limits is None else np.empty_like(cmd)
        act = None if actions is None else np.empty_like(cmd)

        def chunk(lo, hi):
            law(lo, hi, cmd)
            if self._limits is not None:
                batch_limit_kernel(lo, hi, cmd, *self._limits, -1.0, out)
            if actions is not None:
                actions(lo, hi, out, act)

        pool = getattr(self.env, "_pool", None)
        if pool is None:
            chunk(0, self.env.num_envs)
        else:
            pool.run(chunk)
        return out if act is None else act

    def commands(self, obs: dict) -> np.ndarray:
        """(B, N, 2) limited (v, omega) of the observation ``obs``."""
        raise NotImplementedError

    def __call__(self, obs: dict) -> np.ndarray:
        """(B, N, 2) actions (the env's action mode) of the observation ``obs``: the env's
        ``commands_to_actions`` of :meth:`commands` (the kinematic env maps them on its
        threads, the same bits)."""
        actions = getattr(self.env, "_chunk_actions", None)
        if actions is None:
            return self.env.commands_to_actions(self.commands(obs))
        return self._run(self._law(obs), actions)


def _floats(obs: dict, key: str) -> np.ndarray:
    return np.ascontiguousarray(obs[key], dtype=float)


class VectorNF(_VectorPolicy):
    """The paper's law per robot, on each world's local observation, for a vector env.

    Each robot's (v, omega) comes from its own row of the observation only
    (:func:`rendezvous.core.batch_kernels.batch_local_law_kernel`: follower i's law in
    its own frame on ``neighbour_rel``, N_i = ``neighbour_in_set``, B_ij over N_i or
    every sensed robot by the scenario's ``collision_scope`` while
    ``collision_avoidance`` is 1; informed i's at p* - ``goal_rel``), then the
    robots' command limits and the env's action mapping: what
    :class:`rendezvous.policies.NavigationFunction` gives, world by world. Chunks of
    worlds run on the env's threads (its ``num_threads``).

    Args:
      env: a :class:`VectorEnv`.
      k_v, k_w: gains, (N,) or (B, N); default the scenario's. Set :attr:`k_v` /
        :attr:`k_w` ((B, N) arrays) between calls to search over gains.
    """

    def __init__(self, env: VectorEnv, *, k_v=None, k_w=None):
        super().__init__(env)
        sc = env.scenario
        b, n = env.num_envs, env.n_agents
        self.k_v = np.ascontiguousarray(np.broadcast_to(
            sc.k_v() if k_v is None else np.asarray(k_v, dtype=float), (b, n)), dtype=float)
        self.k_w = np.ascontiguousarray(np.broadcast_to(
            sc.k_w() if k_w is None else np.asarray(k_w, dtype=float), (b, n)), dtype=float)
        self._consts = _kernel_constants(sc.control_params())
        self._sensed_scope = sc.collision_scope == "sensed"

    def commands(self, obs: dict) -> np.ndarray:
        """(B, N, 2) limited (v, omega) of the observation ``obs``."""
        return self._run(self._law(obs))

    def _law(self, obs: dict):
        b, n = self.env.num_envs, self.env.n_agents
        heading, rel, goal_rel = (_floats(obs, k) for k in ("heading", "neighbour_rel",
                                                            "goal_rel"))
        obs_in, obs_mask = obs["neighbour_in_set"], obs["neighbour_mask"]
        obs_avoid = obs["collision_avoidance"]
        in_set = np.empty(np.shape(obs_in), dtype=bool)
        col = np.empty_like(in_set)
        phi = np.empty((b, n))

        def law(lo, hi, cmd):
            # the masks of this chunk's worlds, on its thread (numpy frees the GIL)
            np.greater(obs_in[lo:hi], 0.5, out=in_set[lo:hi])
            sensed = np.greater(obs_mask[lo:hi], 0.5) if self._sensed_scope else in_set[lo:hi]
            np.logical_and(sensed, np.greater(obs_avoid[lo:hi], 0.5)[:, :, None],
                           out=col[lo:hi])
            batch_local_law_kernel(lo, hi, heading, rel, in_set, col, goal_rel, self._informed,
                                   self.k_v, self.k_w, *self._consts, cmd, phi)

        return law


class VectorConsensus(_VectorPolicy):
    """The consensus baseline per robot on each world's local observation
    (:func:`rendezvous.core.batch_kernels.batch_consensus_kernel`), then the robots'
    limits and the env's action mapping: what :class:`rendezvous.policies.Consensus`
    gives, world by world.

    Args:
      env: a :class:`VectorEnv`. config: :class:`rendezvous.policies.ConsensusConfig`.
    """

    def __init__(self, env: VectorEnv, *, config=None):
        from ..policies import ConsensusConfig

        super().__init__(env)
        self.config = ConsensusConfig() if config is None else config

    def commands(self, obs: dict) -> np.ndarray:
        """(B, N, 2) limited (v, omega) of the observation ``obs``."""
        return self._run(self._law(obs))

    def _law(self, obs: dict):
        c = self.config
        args = (_floats(obs, "heading"), _floats(obs, "neighbour_rel"),
                _floats(obs, "neighbour_mask"), _floats(obs, "goal_rel"), self._informed,
                float(c.k_v), float(c.k_w), float(c.stop_radius_m))

        def law(lo, hi, cmd):
            batch_consensus_kernel(lo, hi, *args, cmd)

        return law


VECTOR_POLICIES = {"nf": VectorNF, "consensus": VectorConsensus}
"""The batched policies by name: the policies of :data:`rendezvous.policies.POLICIES` whose
law is a closed form of a robot's local view (``barrier`` solves a QP per robot,
``ji_egerstedt`` and ``nf_robust`` are not batched; ``random`` draws per world)."""


def vector_policy(env: VectorEnv, name: str = "nf", **kwargs) -> _VectorPolicy:
    """The batched policy ``name`` (:data:`VECTOR_POLICIES`) for ``env``; kwargs: its
    class's (:class:`VectorNF`: ``k_v``, ``k_w``; :class:`VectorConsensus`: ``config``)."""
    if name not in VECTOR_POLICIES:
        raise UnknownNameError("vector policy", name, tuple(VECTOR_POLICIES))
    return VECTOR_POLICIES[name](env, **kwargs)
