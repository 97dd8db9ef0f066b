"""What the vector environments share: the observation keys, seeds, the auto-reset book-keeping.

The environments themselves: :mod:`rendezvous.env.vector` (its docstring describes the
arrays, auto-reset and seeds).
"""

from __future__ import annotations

import numpy as np

from ..errors import ScenarioError, UnknownNameError
from ..scenario import Scenario, load_scenario
from .checks import check_action_array, check_max_neighbours, check_seeds
from .reward import REWARD_SHARING

__all__ = ["VectorEnv", "VECTOR_ACTIONS", "VECTOR_LIMITS", "OBS_KEYS", "obs_shapes", "seeds_of",
           "check_num_envs", "check_max_neighbours"]

VECTOR_ACTIONS = ("unicycle", "wheels", "command")
OBS_KEYS = ("heading", "wheel_speeds", "neighbour_rel", "neighbour_mask", "neighbour_in_set",
            "informed", "goal_rel", "collision_avoidance")
"""The keys of the local observation (:mod:`rendezvous.env.dmc`), in this order."""


def obs_shapes(n: int, k: int) -> dict[str, tuple[int, ...]]:
    """The shape of each key of one world's local observation (N robots, K slots)."""
    return {"heading": (n,), "wheel_speeds": (n, 2), "neighbour_rel": (n, k, 2),
            "neighbour_mask": (n, k), "neighbour_in_set": (n, k), "informed": (n,),
            "goal_rel": (n, 3), "collision_avoidance": (n,)}


seeds_of = check_seeds
"""One seed per world (:func:`rendezvous.env.checks.check_seeds`)."""

VECTOR_LIMITS = {
    "kinematic_entries": 50_000_000,
    "mujoco_robots": 2_000,
}
"""The largest vector envs: on the kinematic backend B x N x (N + K) entries (the pairwise
and slot arrays of every world, about 40 bytes an entry: 2 GB), on MuJoCo B x N robots
(a world of 6 robots takes about 12 MB and 0.3 s to build)."""


def check_num_envs(num_envs, *, n: int | None = None, k: int | None = None,
                   backend: str = "kinematic") -> int:
    """B, an integer >= 1, and with the team size ``n`` (and slots ``k``) within
    :data:`VECTOR_LIMITS` for ``backend``.

    Raises:
      ScenarioError: naming ``num_envs`` and the limit.
    """
    if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
        raise ScenarioError("num_envs", f"must be an integer >= 1, got {num_envs!r}")
    b = int(num_envs)
    if n is None:
        return b
    if backend == "mujoco":
        most = VECTOR_LIMITS["mujoco_robots"]
        if b * n > most:
            raise ScenarioError("num_envs", f"{b:,} worlds x {n} robots = {b * n:,} MuJoCo robots; "
                                            f"at most {most:,} (VECTOR_LIMITS): at most "
                                            f"{max(1, most // n):,} worlds of this scenario")
        return b
    entries = b * n * (n + (k if k is not None else max(1, n - 1)))
    most = VECTOR_LIMITS["kinematic_entries"]
    if entries > most:
        raise ScenarioError("num_envs", f"{b:,} worlds x {n} robots x (N + K) = {entries:,} "
                                        f"entries of the worlds' arrays; at most {most:,} "
                                        f"(VECTOR_LIMITS, about 2 GB)")
    return b


class VectorEnv:
    """What both backends share (module docstring): sizes, spaces, the auto-reset book-keeping.

    Attributes:
      num_envs: B. n_agents: N. agents: robot names. scenario: the backend-adapted scenario.
      action_mode; action_low, action_high: (N, 2) the action box.
      max_neighbours: K. control_dt_s: s. max_episode_steps: control steps per episode.
      observation_shapes: key -> per-world shape (without B).
    """

    backend = ""

    def _setup(self, scenario: Scenario, num_envs: int, action: str, reward_sharing: str,
               max_neighbours: int, steps: int, v_max, omega_max, wheel_max) -> None:
        if action not in VECTOR_ACTIONS:
            raise UnknownNameError("action", action, VECTOR_ACTIONS)
        if reward_sharing not in REWARD_SHARING:
            raise UnknownNameError("reward_sharing", reward_sharing, REWARD_SHARING)
        self.scenario = scenario
        self.num_envs = num_envs
        self.n_agents = scenario.n
        self.agents = [r.name for r in scenario.robots]
        self.action_mode = action
        self.reward_sharing = reward_sharing
        self.max_neighbours = max_neighbours
        self.control_dt_s = scenario.timing.control_dt_s
        self.max_episode_steps = steps
        self.v_max, self.omega_max, self.wheel_max = v_max, omega_max, wheel_max
        hi = np.stack([v_max, omega_max], axis=1) if action == "command" \
            else np.ones((scenario.n, 2))
        self.action_high = hi
        self.action_low = -hi
        self.observation_shapes = obs_shapes(scenario.n, max_neighbours)
        self._length = np.zeros(num_envs, dtype=np.int64)
        self._return = np.zeros((num_envs, scenario.n))

    def sample_actions(self, rng: np.random.Generator) -> np.ndarray:
        """(B, N, 2) uniform actions in the box, from ``rng``."""
        return rng.uniform(self.action_low, self.action_high, size=(self.num_envs,) +
                           self.action_low.shape)

    def _check_actions(self, actions) -> np.ndarray:
        a = check_action_array(actions, (self.num_envs, self.n_agents, 2), "actions")
        return np.clip(a, self.action_low, self.action_high)

    def _book(self, reward: np.ndarray, code: np.ndarray, final_obs: dict) -> tuple:
        """Episode counters after a step; (terminated, truncated, done, info)."""
        self._length += 1
        self._return += reward
        code = code.copy()
        code[(code == 0) & (self._length >= self.max_episode_steps)] = 3
        terminated = (code == 1) | (code == 2)
        truncated = code == 3
        done = terminated | truncated
        info = {"final_observation": final_obs, "termination_code": code,
                "episode_length": self._length.copy(), "episode_return": self._return.copy()}
        self._length[done] = 0
        self._return[done] = 0.0
        return terminated, truncated, done, info

    def close(self) -> None:
        pass


def scenario_of(scenario, overrides) -> Scenario:
    """The :class:`Scenario` of a name, a path (with ``overrides``) or a Scenario."""
    if not isinstance(scenario, Scenario):
        return load_scenario(scenario, overrides=overrides)
    if overrides:
        raise ScenarioError("overrides", "apply overrides when loading the Scenario "
                                         "(load_scenario(..., overrides=...))")
    return scenario
