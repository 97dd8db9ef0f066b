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
* ``"mujoco"``: B MuJoCo worlds (:class:`MujocoVectorEnv`), each the dm_control task
  of :func:`rendezvous.env.load` (the run's plant, sensing and perturbations), stepped
  in one call. For now a loop over the worlds; the interface is world-batched so a
  batched plant can replace the loop.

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
one each; each world's stream then draws its later random starts (``random_init``)
and, on the MuJoCo backend, its sensing-fault streams.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.batch_kernels import TERMINATION_CODES, batch_limit_kernel, batch_local_law_kernel
from ..core.control import _kernel_constants
from ..errors import ScenarioError, UnknownNameError
from ..scenario import Scenario, load_scenario
from .reward import REWARD_SHARING
from .vector_base import (
    OBS_KEYS,
    VECTOR_ACTIONS,
    VectorEnv,
    check_num_envs,
    obs_shapes,
    seeds_of,
)

__all__ = ["VECTOR_BACKENDS", "VectorEnv", "MujocoVectorEnv", "vector_env", "VectorNF",
           "vector_policy", "TERMINATION_CODES", "OBS_KEYS", "obs_shapes", "seeds_of"]

VECTOR_BACKENDS = ("kinematic", "mujoco")


# ----------------------------------------------------------------------------- MuJoCo


class MujocoVectorEnv(VectorEnv):
    """B MuJoCo worlds, each the dm_control task of :func:`rendezvous.env.load` (module docstring).

    Args: as :func:`vector_env` (``init``, ``reward``, ``fast_path``, ``overrides`` as
    :func:`rendezvous.env.load`).

    Attributes:
      envs: the B dm_control environments (their ``physics`` and ``task``).
    """

    backend = "mujoco"

    def __init__(self, scenario, *, num_envs: int, seed=None, action="unicycle", time_limit=None,
                 random_init=False, overrides=None, init=None, reward=None,
                 reward_sharing="team", max_neighbours=None, fast_path=True):
        from .dmc import load

        check_num_envs(num_envs)
        if action not in VECTOR_ACTIONS:
            raise UnknownNameError("action", action, VECTOR_ACTIONS)
        if reward_sharing not in REWARD_SHARING:
            raise UnknownNameError("reward_sharing", reward_sharing, REWARD_SHARING)
        sc = _scenario(scenario, overrides)  # its size is checked before any world is built
        num_envs = check_num_envs(num_envs, n=sc.n, backend="mujoco")
        self.envs = [load(sc, action=action, observation="local", time_limit=time_limit,
                          random_init=random_init, init=init, reward=reward,
                          max_neighbours=max_neighbours, fast_path=fast_path)
                     for _ in range(num_envs)]
        task = self.envs[0].task
        self._setup(task.scenario, num_envs, action, reward_sharing, task.max_neighbours,
                    task.n_steps, task.v_max, task.omega_max, task.wheel_max)
        self._seeds = seeds_of(seed, num_envs, task.scenario.seed)
        self._obs: dict | None = None

    def _stack(self, observations: list[dict]) -> dict:
        return {k: np.stack([o[k] for o in observations]) for k in OBS_KEYS}

    def reset(self, seed=None, options=None):
        """Reset every world (``seed``: module docstring). Returns (obs, info)."""
        seeds = self._seeds if seed is None else seeds_of(seed, self.num_envs, 0)
        self._seeds = None  # later resets continue each world's stream
        obs = []
        for b, env in enumerate(self.envs):
            if seeds is not None:
                env.task.reseed(seeds[b])
            obs.append(env.reset().observation)
        self._length[:] = 0
        self._return[:] = 0.0
        self._obs = self._stack(obs)
        return {k: v.copy() for k, v in self._obs.items()}, {}

    def step(self, actions):
        """One control period of every world (module docstring)."""
        if self._obs is None:
            raise ScenarioError("step", "call reset() first")
        a = self._check_actions(actions)
        b_n = (self.num_envs, self.n_agents)
        reward = np.empty(b_n)
        code = np.zeros(self.num_envs, dtype=np.int64)
        obs = []
        for b, env in enumerate(self.envs):
            ts = env.step(a[b])
            obs.append(ts.observation)
            reward[b] = float(ts.reward) if self.reward_sharing == "team" \
                else env.task.agent_rewards("individual")
            if ts.last() and ts.discount == 0.0:
                code[b] = TERMINATION_CODES.index(env.task.termination_reason)
            elif ts.last():
                code[b] = 3
        final = self._stack(obs)
        terminated, truncated, done, info = self._book(reward, code, final)
        out = {k: v.copy() for k, v in final.items()} if done.any() else final
        for b in np.flatnonzero(done):
            first = self.envs[b].reset().observation
            for k in OBS_KEYS:
                out[k][b] = first[k]
        self._obs = out
        return out, reward, terminated, truncated, info

    def commands_to_actions(self, cmd) -> np.ndarray:
        """(B, N, 2) actions of (B, N, 2) (v, omega) commands (each world's task mapping)."""
        cmd = np.asarray(cmd, dtype=float)
        return np.stack([env.task.command_to_action(cmd[b], env.physics)
                         for b, env in enumerate(self.envs)])

    def poses(self) -> np.ndarray:
        """(B, N, 3) the true poses."""
        return np.stack([env.physics.poses() for env in self.envs])


# ----------------------------------------------------------------------------- factory


def _scenario(scenario, overrides) -> Scenario:
    """The :class:`Scenario` of a name, a path (with ``overrides``) or a Scenario."""
    if not isinstance(scenario, Scenario):
        return load_scenario(scenario, overrides=overrides)
    if overrides:
        raise ScenarioError("overrides", "apply overrides when loading the Scenario "
                                         "(load_scenario(..., overrides=...))")
    return scenario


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
) -> VectorEnv:
    """B worlds of ``scenario`` on ``backend`` (module docstring).

    Args:
      scenario: a shipped scenario name, a .toml path, or a :class:`Scenario`; its
        ``backend`` adaptations are applied (``Scenario.for_backend``).
      num_envs: B >= 1.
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
                               fast_path=fast_path)
    from .kinematic_vector import KinematicVectorEnv

    scenario = _scenario(scenario, overrides)
    return KinematicVectorEnv(scenario, num_envs=num_envs, seed=seed, action=action,
                              time_limit=time_limit, random_init=random_init, init=init,
                              reward=reward, reward_sharing=reward_sharing,
                              max_neighbours=max_neighbours)


# ----------------------------------------------------------------------------- batched nf


class VectorNF:
    """The paper's law per robot, on each world's local observation, for a vector env.

    Each robot's (v, omega) comes from its own row of the observation only
    (:func:`rendezvous.core.batch_kernels.batch_local_law_kernel`: follower i's law in
    its own frame on ``neighbour_rel``, N_i = ``neighbour_in_set``, B_ij over N_i or
    every sensed robot by the scenario's ``collision_scope`` while
    ``collision_avoidance`` is 1; informed i's at p* - ``goal_rel``), then the
    robots' command limits and the env's action mapping: what
    :class:`rendezvous.policies.NavigationFunction` gives, world by world.

    Args:
      env: a :class:`VectorEnv`.
      k_v, k_w: gains, (N,) or (B, N); default the scenario's. Set :attr:`k_v` /
        :attr:`k_w` ((B, N) arrays) between calls to search over gains.
    """

    def __init__(self, env: VectorEnv, *, k_v=None, k_w=None):
        sc = env.scenario
        self.env = env
        b, n = env.num_envs, env.n_agents
        self.k_v = np.ascontiguousarray(np.broadcast_to(
            sc.k_v() if k_v is None else np.asarray(k_v, dtype=float), (b, n)), dtype=float)
        self.k_w = np.ascontiguousarray(np.broadcast_to(
            sc.k_w() if k_w is None else np.asarray(k_w, dtype=float), (b, n)), dtype=float)
        self._informed = np.ascontiguousarray(sc.informed())
        self._consts = _kernel_constants(sc.control_params())
        self._sensed_scope = sc.collision_scope == "sensed"
        lim = sc.command_limits()
        self._limits = None if lim is None else tuple(
            np.ascontiguousarray(np.broadcast_to(np.asarray(x, dtype=float), (n,)))
            for x in (lim.v_max_mps, lim.omega_max_radps, lim.wheel_speed_max_radps,
                      lim.wheel_radius_m, lim.track_m))

    def commands(self, obs: dict) -> np.ndarray:
        """(B, N, 2) limited (v, omega) of the observation ``obs``."""
        b, n = self.env.num_envs, self.env.n_agents
        in_set = np.ascontiguousarray(obs["neighbour_in_set"] > 0.5)
        sensed = np.asarray(obs["neighbour_mask"] > 0.5) if self._sensed_scope else in_set
        col = np.ascontiguousarray(sensed & (obs["collision_avoidance"] > 0.5)[:, :, None])
        cmd = np.empty((b, n, 2))
        phi = np.empty((b, n))
        batch_local_law_kernel(
            np.ascontiguousarray(obs["heading"], dtype=float),
            np.ascontiguousarray(obs["neighbour_rel"], dtype=float), in_set, col,
            np.ascontiguousarray(obs["goal_rel"], dtype=float), self._informed, self.k_v,
            self.k_w, *self._consts, cmd, phi)
        if self._limits is None:
            return cmd
        out = np.empty_like(cmd)
        batch_limit_kernel(cmd, *self._limits, out)
        return out

    def __call__(self, obs: dict) -> np.ndarray:
        """(B, N, 2) actions (the env's action mode) of the observation ``obs``."""
        return self.env.commands_to_actions(self.commands(obs))


def vector_policy(env: VectorEnv, name: str = "nf", **kwargs) -> VectorNF:
    """The batched policy ``name`` (``"nf"``) for ``env``; kwargs: :class:`VectorNF`'s."""
    if name != "nf":
        raise UnknownNameError("vector policy", name, ("nf",))
    return VectorNF(env, **kwargs)
