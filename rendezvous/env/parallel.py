"""A PettingZoo ``ParallelEnv`` of the rendezvous task: one agent per robot.

:func:`parallel_env` (PettingZoo's naming) returns a :class:`RendezvousParallelEnv`
over the dm_control task of :func:`rendezvous.env.load` (the same
:class:`~rendezvous.env.RendezvousPhysics`, which steps the run's
:class:`~rendezvous.sim.plants.mujoco.MujocoPlant`, and the same
:class:`~rendezvous.env.RendezvousTask`, whose observations come from the run's
sensing stage): every perturbation of the scenario applies, as in a run.

Agents are named after the scenario's robots (``paper``: ``leader``, ``f1`` ..
``f5``). All agents act at once, every control period.

Observation of agent i, a ``gymnasium.spaces.Dict`` of float64 ``Box`` es, what
robot i senses and nothing else (row i of the ``"local"`` observation of
:mod:`rendezvous.env.dmc`; K = ``max_neighbours``, default N - 1):

=======================  =======  ===================================================
``heading``              (1,)     own heading, rad, in (-pi, pi]
``wheel_speeds``         (2,)     own encoder wheel speeds [left, right], rad/s
``neighbour_rel``        (K, 2)   p_j - p_i of the sensed robots (closer than R,
                                  kept up to R + h by the hysteresis), world axes, m;
                                  increasing j, zero padding; more sensed: the K nearest
``neighbour_mask``       (K,)     1 for a sensed robot, 0 for padding
``neighbour_in_set``     (K,)     1 if j is in N_i (0 for informed robots)
``informed``             (1,)     1 for a robot that knows the goal
``goal_rel``             (3,)     informed: p* - p_i (m) and wrap(theta* - theta_i)
                                  (rad); followers: 0
``collision_avoidance``  (1,)     the broadcast bit
=======================  =======  ===================================================

Action of agent i, a ``Box`` of shape (2,), float64 (clipped to the box; non-finite
refused): ``action="unicycle"`` (v_i / v_max_i, omega_i / omega_max_i) in [-1, 1];
``"wheels"`` (w_left, w_right) / wheel_speed_max_i in [-1, 1]; ``"command"``
(v_i m/s, omega_i rad/s) in [-v_max_i, v_max_i] x [-omega_max_i, omega_max_i], the
one mode whose actions reach the robots bit for bit (the normalization
(v / v_max) v_max is 1 ulp off for about 7 % of a run's commands).

Rewards (:mod:`rendezvous.env.reward`): ``reward_sharing="team"`` (default) gives
every agent the team reward of the dm_control task (the product of the four
shaped terms); ``"individual"`` gives agent i the product of its own shares
(goal_i, heading_i, connectivity_i over its initial edges, safety_i over its
pairs), whose mean / min over agents are the team terms.

Episode end: a broken initial edge, or a collision while avoidance is on,
*terminates* every agent (``terminations`` all True); the time limit *truncates*
every agent. Then ``agents`` is empty until :meth:`~RendezvousParallelEnv.reset`.
``infos[agent]`` holds ``reward_terms`` (the agent's shares) and, at the end,
``termination_reason`` (``"edge"``, ``"collision"`` or ``"time_limit"``).

Seeding: ``reset(seed=s)`` re-seeds the task's random state, which draws the
random initial layout (``random_init=True``) and the streams of the sensing
faults; the same seed gives the same episode. Plant perturbations (friction
spread, ...) are drawn once, from the scenario's seed, when the env is made (as
``rendezvous run`` does). ``render()`` (``render_mode="rgb_array"``) returns the
``overview`` camera's frame, (H, W, 3) uint8.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from ..errors import ScenarioError, UnknownNameError
from ..policies import make as make_core
from ..policies.base import LocalView, Observation, Team
from ..run.pipeline import command_limiter
from ..scenario import Scenario
from .camera import check_render_size, free_rendering, render_overview
from .checks import check_action_array
from .dmc import load
from .init import InitConfig
from .reward import REWARD_SHARING, RewardConfig
from .vector_base import OBS_KEYS

__all__ = ["RendezvousParallelEnv", "parallel_env", "AgentPolicy", "agent_policy",
           "AGENT_POLICIES", "OBS_KEYS"]

RENDER_MODES = ("rgb_array",)


class RendezvousParallelEnv(ParallelEnv):
    """The rendezvous task as a PettingZoo ``ParallelEnv`` (module docstring).

    Args: as :func:`parallel_env`.

    Attributes:
      possible_agents, agents: robot names (``agents`` empty once an episode ended).
      scenario: the MuJoCo-adapted scenario.
      dm_env: the underlying ``dm_control`` environment (its ``physics``, ``task``).
      max_neighbours: K.
    """

    metadata = {"name": "rendezvous_parallel_v0", "render_modes": list(RENDER_MODES),
                "is_parallelizable": True}

    def __init__(self, scenario="paper", *, seed=None, action="unicycle", time_limit=None,
                 random_init=False, overrides=None, init=None, reward=None,
                 reward_sharing="team", max_neighbours=None, fast_path=True,
                 render_mode=None, render_size=(360, 640)):
        if reward_sharing not in REWARD_SHARING:
            raise UnknownNameError("reward_sharing", reward_sharing, REWARD_SHARING)
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise UnknownNameError("render_mode", render_mode, RENDER_MODES)
        h, w = check_render_size(render_size)
        self.dm_env = load(scenario, seed=seed, action=action, observation="local",
                           time_limit=time_limit, random_init=random_init, overrides=overrides,
                           init=init, reward=reward, max_neighbours=max_neighbours,
                           fast_path=fast_path)
        task = self.dm_env.task
        self.task = task
        self.scenario: Scenario = task.scenario
        self.reward_sharing = reward_sharing
        self.render_mode = render_mode
        self.render_size = (h, w)
        self.max_neighbours = task.max_neighbours
        self.possible_agents = [r.name for r in self.scenario.robots]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._bounds = task.action_bounds()
        self.metadata = dict(self.metadata,
                             render_fps=round(1.0 / self.scenario.timing.control_dt_s))
        n = self.scenario.n
        self.state_space = spaces.Box(-np.inf, np.inf, (3 * n + 4,), np.float64)

    # -- spaces

    @functools.cache  # noqa: B019 (one object per agent, as PettingZoo asks)
    def observation_space(self, agent: str) -> spaces.Dict:
        self._check_agent(agent)
        k = self.max_neighbours

        def box(shape, lo=-np.inf, hi=np.inf):
            return spaces.Box(lo, hi, shape, np.float64)

        return spaces.Dict({
            "heading": box((1,), -np.pi, np.pi),
            "wheel_speeds": box((2,)),
            "neighbour_rel": box((k, 2)),
            "neighbour_mask": box((k,), 0.0, 1.0),
            "neighbour_in_set": box((k,), 0.0, 1.0),
            "informed": box((1,), 0.0, 1.0),
            "goal_rel": box((3,)),
            "collision_avoidance": box((1,), 0.0, 1.0),
        })

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Box:
        hi = self._bounds[self._check_agent(agent)]
        return spaces.Box(-hi, hi, (2,), np.float64)

    def _check_agent(self, agent: str) -> int:
        try:
            return self._index[agent]
        except KeyError:
            raise UnknownNameError("agent", str(agent), self.possible_agents) from None

    # -- episode

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start an episode; ``seed`` re-seeds the task (module docstring). ``options``: unused.

        Returns:
          (observations, infos), dicts keyed by agent.
        """
        if seed is not None:
            self.task.reseed(seed)
        ts = self.dm_env.reset()
        self.agents = list(self.possible_agents)
        return self._split(ts.observation), self._infos(None)

    def step(self, actions: dict):
        """One control period with every live agent's action.

        Returns:
          (observations, rewards, terminations, truncations, infos), dicts keyed by agent.

        Raises:
          ScenarioError: ``actions`` is not a dict of the live agents (one missing, or a
            key that is not a live agent's name), an agent's action is not real numbers,
            of the wrong shape, or not finite; or the episode has ended (call reset()).
          PhysicsFault: a MuJoCo warning or non-finite state (call reset()).
        """
        if not self.agents:
            raise ScenarioError("step", "the episode has ended; call reset()")
        if not isinstance(actions, Mapping):
            raise ScenarioError("actions", f"must be a dict of agent name -> action, got "
                                           f"{type(actions).__name__}")
        unknown = [a for a in actions if a not in self._index]
        if unknown:
            more = f" (and {len(unknown) - 1} more)" if len(unknown) > 1 else ""
            raise ScenarioError("actions", f"unknown agent {unknown[0]!r}{more}; the agents: "
                                           f"{', '.join(self.agents)}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ScenarioError("actions", f"missing an action for agents {missing}")
        act = np.zeros((len(self.possible_agents), 2))
        for a in self.agents:
            act[self._index[a]] = check_action_array(actions[a], (2,), f"actions[{a!r}]")
        ts = self.dm_env.step(act)
        agents = self.agents
        obs = self._split(ts.observation)
        if self.reward_sharing == "team":
            rew = {a: float(ts.reward) for a in agents}
        else:
            r = self.task.agent_rewards("individual")
            rew = {a: float(r[self._index[a]]) for a in agents}
        terminated = bool(ts.last() and ts.discount == 0.0)
        truncated = bool(ts.last() and not terminated)
        reason = None
        if terminated:
            reason = self.task.termination_reason
        elif truncated:
            reason = "time_limit"
        infos = self._infos(reason)
        terms = {a: terminated for a in agents}
        truncs = {a: truncated for a in agents}
        if ts.last():
            self.agents = []
        return obs, rew, terms, truncs, infos

    def _split(self, obs: dict) -> dict:
        out = {}
        for a in self.possible_agents:
            i = self._index[a]
            out[a] = {
                "heading": np.array([obs["heading"][i]]),
                "wheel_speeds": np.array(obs["wheel_speeds"][i]),
                "neighbour_rel": np.array(obs["neighbour_rel"][i]),
                "neighbour_mask": np.array(obs["neighbour_mask"][i]),
                "neighbour_in_set": np.array(obs["neighbour_in_set"][i]),
                "informed": np.array([obs["informed"][i]]),
                "goal_rel": np.array(obs["goal_rel"][i]),
                "collision_avoidance": np.array([obs["collision_avoidance"][i]]),
            }
        return out

    def _infos(self, reason: str | None) -> dict:
        terms = self.task.agent_reward_terms()
        out = {}
        for a in self.possible_agents:
            i = self._index[a]
            info = {"reward_terms": {k: float(v[i]) for k, v in terms.items()}}
            if reason is not None:
                info["termination_reason"] = reason
            out[a] = info
        return out

    # -- extras

    def state(self) -> np.ndarray:
        """The global state (for centralized critics): true poses (N, 3) flat, goal (3,),
        the avoidance bit (1,); shape ``state_space.shape``."""
        ph = self.dm_env.physics
        on = 1.0 if self.task.avoidance_on else 0.0
        return np.concatenate([ph.poses().ravel(), self.task.goal, [on]])

    def render(self):
        """The ``overview`` camera's frame (H, W, 3) uint8; None without a render mode."""
        return render_overview(self.dm_env.physics, self.render_mode, self.render_size)

    def close(self):
        """Free the rendering context (made by the first render(); a later one remakes it)."""
        free_rendering(self.dm_env.physics)


def parallel_env(
    scenario: str | Path | Scenario = "paper",
    *,
    seed: int | None = None,
    action: str = "unicycle",
    time_limit: float | None = None,
    random_init: bool = False,
    overrides: list[str] | None = None,
    init: InitConfig | None = None,
    reward: RewardConfig | None = None,
    reward_sharing: str = "team",
    max_neighbours: int | None = None,
    fast_path: bool = True,
    render_mode: str | None = None,
    render_size: tuple[int, int] = (360, 640),
) -> RendezvousParallelEnv:
    """The PettingZoo ``ParallelEnv`` of ``scenario`` on the MuJoCo robots.

    Args:
      scenario: as :func:`rendezvous.env.load`; so are seed, time_limit, random_init,
        overrides, init, reward, max_neighbours and fast_path.
      action: ``"unicycle"`` (default), ``"wheels"`` or ``"command"`` (module docstring).
      reward_sharing: ``"team"`` (default) or ``"individual"``.
      render_mode: None or ``"rgb_array"``.
      render_size: (height, width) of :meth:`~RendezvousParallelEnv.render`, px.

    Raises:
      ScenarioError, UnknownNameError: a bad argument (the message names it).
    """
    return RendezvousParallelEnv(
        scenario, seed=seed, action=action, time_limit=time_limit, random_init=random_init,
        overrides=overrides, init=init, reward=reward, reward_sharing=reward_sharing,
        max_neighbours=max_neighbours, fast_path=fast_path, render_mode=render_mode,
        render_size=render_size)


# ----------------------------------------------------------------------------- per-agent policies

AGENT_POLICIES = ("nf", "consensus", "barrier")


class AgentPolicy:
    """A decentralized policy of :mod:`rendezvous.policies` run per agent.

    Agent i's action comes from the policy object evaluated on agent i's own
    observation alone (a :class:`~rendezvous.policies.base.LocalView` whose row i is
    that observation and whose other rows are empty), then the robot's command
    limits (:meth:`Scenario.command_limits`, as the run's pipeline applies them)
    and the env's action mapping. The
    policies are row-wise, so row i is what the team policy gives robot i.

    Args:
      env: a :class:`RendezvousParallelEnv`.
      name: ``"nf"`` (the paper's law), ``"consensus"`` or ``"barrier"``.
    """

    def __init__(self, env: RendezvousParallelEnv, name: str = "nf"):
        if name not in AGENT_POLICIES:
            raise UnknownNameError("agent policy", name, AGENT_POLICIES)
        self.env = env
        sc = env.scenario
        self.core = make_core(name, sc)
        self.team = Team.of(sc)
        self._n = sc.n
        # limit_commands or its compiled twin (bit-identical)
        self._limit = command_limiter(sc.command_limits(), sc.n, compiled=True)

    def reset(self) -> None:
        self.core.reset()

    def act(self, agent: str, obs: dict) -> np.ndarray:
        """(2,) the action of ``agent`` from its observation ``obs`` only."""
        i = self.env._check_agent(agent)
        n, k = self._n, len(obs["neighbour_mask"])
        heading = np.zeros(n)
        rel = np.zeros((n, k, 2))
        mask = np.zeros((n, k), dtype=bool)
        in_set = np.zeros((n, k), dtype=bool)
        goal_rel = np.zeros((n, 3))
        heading[i] = obs["heading"][0]
        rel[i] = obs["neighbour_rel"]
        mask[i] = np.asarray(obs["neighbour_mask"]) > 0.5
        in_set[i] = np.asarray(obs["neighbour_in_set"]) > 0.5
        goal_rel[i] = obs["goal_rel"]
        avoidance = np.full(n, bool(obs["collision_avoidance"][0] > 0.5))
        view = LocalView(heading=heading, rel=rel, mask=mask, in_set=in_set, goal_rel=goal_rel,
                         avoidance=avoidance, informed=self.team.informed)
        seen = Observation(t_s=np.nan, pose=np.full((n, 3), np.nan), graph=None,
                           avoidance_on=bool(avoidance[i]), team=self.team, view=view)
        cmd = np.zeros((n, 2))
        cmd[i] = self.core(seen).cmd[i]
        cmd = self._limit(cmd)
        task = self.env.task
        return task.command_to_action(cmd, self.env.dm_env.physics)[i]

    def __call__(self, observations: dict) -> dict:
        """Actions of every agent in ``observations``, each from its own observation."""
        return {a: self.act(a, o) for a, o in observations.items()}


def agent_policy(env: RendezvousParallelEnv, name: str = "nf") -> AgentPolicy:
    """:class:`AgentPolicy` ``name`` for ``env``."""
    return AgentPolicy(env, name)
