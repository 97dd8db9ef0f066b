"""The vector environment on the ideal-unicycle backend: B worlds in a few compiled calls.

One :meth:`KinematicVectorEnv.step` of B worlds of N robots is::

    actions (B, N, 2) -> (v, omega) (action mode) -> the robots' command limits
      (batch_limit_kernel; a command within 1e-12 of its limits passes as it is) ->
      the exact unicycle over one control period
      (KinematicBatchPlant: batch_unicycle_kernel) -> the avoidance switch, sensing
      with hysteresis and the local view (batch_sense_kernel) -> rewards and
      termination (batch_reward_kernel) -> per-world auto-reset

with the kernels of :mod:`rendezvous.core.batch_kernels`, each the twin of the numpy
code a run uses (``rendezvous run --backend kinematic``: the same sensing, limits
and kinematics; the reward of :mod:`rendezvous.env.reward`). The scenario is the
kinematic-adapted one (``Scenario.for_backend("kinematic")``). Observations,
actions, rewards, auto-reset and seeds: :mod:`rendezvous.env.vector`. The wheel
speeds observed are the ideal ones of the command applied, (v -+ omega L / 2) / r.

Perturbations: as on the run's kinematic backend, the plant-only ones (friction,
motor, mismatch, body, stuck wheel) do not apply to ideal unicycles; the sensing
and actuation faults are not implemented here yet and are refused (ScenarioError:
use ``backend="mujoco"``, which applies every perturbation).
"""

from __future__ import annotations

import numpy as np

from ..core.batch_kernels import batch_limit_kernel, batch_reward_kernel, batch_sense_kernel
from ..errors import ScenarioError
from ..scenario import Scenario
from ..sim.plants.kinematic_batch import KinematicBatchPlant
from .checks import check_real
from .dmc import _check_reward_config
from .init import InitConfig, _check_init_config, initial_edges, sample_initial_poses
from .reward import RewardConfig
from .vector_base import OBS_KEYS, VectorEnv, check_max_neighbours, check_num_envs, seeds_of

__all__ = ["KinematicVectorEnv"]

_LIMIT_TOL = 1e-12


class KinematicVectorEnv(VectorEnv):
    """B worlds of ideal unicycles (module docstring; arguments as :func:`vector_env`).

    Attributes:
      plant: the :class:`~rendezvous.sim.plants.kinematic_batch.KinematicBatchPlant`.
      edges: (B, N, N) bool, each world's initial edges (child, parent).
    """

    backend = "kinematic"

    def __init__(self, scenario: Scenario, *, num_envs: int, seed=None, action="unicycle",
                 time_limit=None, random_init=False, init: InitConfig | None = None,
                 reward: RewardConfig | None = None, reward_sharing="team",
                 max_neighbours=None):
        sc = scenario.for_backend("kinematic")
        max_neighbours = check_max_neighbours(max_neighbours, sc.n)
        num_envs = check_num_envs(num_envs, n=sc.n, k=max_neighbours, backend="kinematic")
        loop = [k for k in sc.perturbations.active() if k in ("sensing", "actuation")]
        if loop:
            raise ScenarioError(f"perturbations.{loop[0]}",
                                "the kinematic vector env does not apply sensing or actuation "
                                "faults yet; use backend='mujoco' (every perturbation applies)")
        dt = sc.timing.control_dt_s
        limit = sc.duration_s if time_limit is None else check_real(time_limit, "time_limit")
        if not (np.isfinite(limit) and limit > 0.0):
            raise ScenarioError("time_limit", f"must be a finite number > 0, got {time_limit!r}")
        steps = round(limit / dt)
        if steps < 1:
            raise ScenarioError("time_limit", f"= {limit!r} s is shorter than one control "
                                              f"period {dt!r} s")
        n = sc.n
        ph = sc.physics()
        arr = np.array
        self._setup(sc, num_envs, action, reward_sharing, max_neighbours, steps,
                    arr([p.v_max_mps for p in ph]), arr([p.omega_max_radps for p in ph]),
                    arr([p.wheel_speed_max_radps for p in ph]))
        self.random_init = bool(random_init)
        self.init_config = _check_init_config(InitConfig() if init is None else init, sc)
        self.reward_config = _check_reward_config(RewardConfig() if reward is None else reward)
        self._r = arr([p.wheel_radius_m for p in ph])
        self._track = arr([p.track_m for p in ph])
        lim = sc.command_limits()
        self._limits = None if lim is None else tuple(
            np.ascontiguousarray(np.broadcast_to(np.asarray(x, dtype=float), (n,)))
            for x in (lim.v_max_mps, lim.omega_max_radps, lim.wheel_speed_max_radps,
                      lim.wheel_radius_m, lim.track_m))
        self.plant = KinematicBatchPlant(initial_pose=sc.poses(), num_worlds=num_envs,
                                         control_dt_s=dt)
        self._informed = np.ascontiguousarray(sc.informed())
        self._radii = np.ascontiguousarray(sc.body_radii())
        tree = np.zeros((n, n), dtype=bool)
        tp = sc.tree_pairs()
        if len(tp):
            tree[tp[:, 0], tp[:, 1]] = True
        self._tree = tree
        c, g = sc.constants, sc.goal
        self._sense_args = (float(c.sensing_radius_m), float(c.hysteresis_m), self._informed,
                            tree, sc.topology == "tree", sc.collision_scope == "sensed",
                            float(g.x_m), float(g.y_m), float(g.theta_rad),
                            float(c.switch_radius_m))
        cfg = self.reward_config
        margin = c.rendezvous_radius_m if cfg.goal_margin_m is None else cfg.goal_margin_m
        self._reward_args = (self._informed, self._radii, float(g.x_m), float(g.y_m),
                             float(g.theta_rad), float(sc.rendezvous_tolerance_m),
                             float(margin), float(cfg.value_at_margin),
                             float(cfg.heading_weight), float(c.sensing_radius_m),
                             float(cfg.connectivity_margin_m), float(cfg.collision_margin_m),
                             reward_sharing == "individual")
        b = num_envs
        self._active = np.zeros((b, n, n), dtype=bool)
        self._avoidance = np.ones(b, dtype=bool)
        self.edges = np.zeros((b, n, n), dtype=bool)
        self._nbr = (np.empty((b, n, max(1, n - 1)), dtype=np.intp),
                     np.empty((b, n, max(1, n - 1)), dtype=bool),
                     np.empty((b, n, max(1, n - 1)), dtype=bool))
        self._wheels = np.zeros((b, n, 2))
        self._rngs = [np.random.RandomState(s) for s in seeds_of(seed, b, sc.seed)]
        e0 = sc.initial_edges()
        self._edges0 = np.zeros((n, n), dtype=bool)
        if len(e0):
            self._edges0[e0[:, 0], e0[:, 1]] = True
        self._obs: dict | None = None

    # -- worlds

    def _new_obs(self) -> dict:
        b, n, k = self.num_envs, self.n_agents, self.max_neighbours
        return {"heading": None, "wheel_speeds": None,
                "neighbour_rel": np.empty((b, n, k, 2)), "neighbour_mask": np.empty((b, n, k)),
                "neighbour_in_set": np.empty((b, n, k)),
                "informed": np.broadcast_to(self._informed.astype(float), (b, n)).copy(),
                "goal_rel": np.empty((b, n, 3)), "collision_avoidance": None}

    def _sense(self, worlds: np.ndarray, obs: dict) -> None:
        pose = self.plant.pose_view()
        batch_sense_kernel(pose, worlds, *self._sense_args, self._active, self._avoidance,
                           *self._nbr, obs["neighbour_rel"], obs["neighbour_mask"],
                           obs["neighbour_in_set"], obs["goal_rel"])
        obs["heading"] = pose[:, :, 2].copy()
        obs["wheel_speeds"] = self._wheels.copy()
        obs["collision_avoidance"] = np.broadcast_to(
            self._avoidance.astype(float)[:, None], (self.num_envs, self.n_agents)).copy()

    def _reset_worlds(self, worlds: np.ndarray) -> None:
        sc = self.scenario
        sel = np.flatnonzero(worlds)
        if self.random_init:
            poses = np.stack([sample_initial_poses(sc, rng=self._rngs[b], config=self.init_config)
                              for b in sel])
            for b, p in zip(sel, poses, strict=True):
                e = initial_edges(sc, p)
                self.edges[b] = False
                self.edges[b, e[:, 0], e[:, 1]] = True
            self.plant.reset(sel, poses)
        else:
            self.edges[sel] = self._edges0
            self.plant.reset(sel)
        self._active[sel] = False
        self._avoidance[sel] = True
        self._wheels[sel] = 0.0

    def reset(self, seed=None, options=None):
        """Reset every world (``seed``: :mod:`rendezvous.env.vector`). Returns (obs, info)."""
        if seed is not None:
            for rng, s in zip(self._rngs, seeds_of(seed, self.num_envs, 0), strict=True):
                rng.seed(s)
        every = np.ones(self.num_envs, dtype=bool)
        self._reset_worlds(every)
        obs = self._new_obs()
        self._sense(every, obs)
        self._length[:] = 0
        self._return[:] = 0.0
        self._obs = obs
        return {k: v.copy() for k, v in obs.items()}, {}

    # -- step

    def actions_to_commands(self, actions) -> np.ndarray:
        """(B, N, 2) (v, omega) of actions in the box (clipped), before the limits."""
        a = self._check_actions(actions)
        if self.action_mode == "command":
            return a
        if self.action_mode == "unicycle":
            return a * np.stack([self.v_max, self.omega_max], axis=1)[None]
        wl, wr = a[..., 0] * self.wheel_max, a[..., 1] * self.wheel_max
        r, track = self._r, self._track
        return np.stack([0.5 * r * (wl + wr), r * (wr - wl) / track], axis=-1)

    def commands_to_actions(self, cmd) -> np.ndarray:
        """(B, N, 2) actions of (B, N, 2) (v, omega) commands, clipped to the box."""
        cmd = np.asarray(cmd, dtype=float)
        if self.action_mode == "command":
            a = cmd
        elif self.action_mode == "unicycle":
            a = cmd / np.stack([self.v_max, self.omega_max], axis=1)[None]
        else:
            half = 0.5 * cmd[..., 1] * self._track
            a = np.stack([(cmd[..., 0] - half) / self._r, (cmd[..., 0] + half) / self._r],
                         axis=-1) / self.wheel_max[:, None]
        return np.clip(a, self.action_low, self.action_high)

    def step(self, actions):
        """One control period of every world (:mod:`rendezvous.env.vector`)."""
        if self._obs is None:
            raise ScenarioError("step", "call reset() first")
        cmd = np.ascontiguousarray(self.actions_to_commands(actions))
        if self._limits is not None:
            lim = np.empty_like(cmd)
            batch_limit_kernel(cmd, *self._limits, lim)
            # a command already within its limits (to 1e-12) passes unchanged: limiting is
            # not idempotent in the last bit, and a policy's limited commands must arrive
            # as they are (so (v, omega) actions reproduce a run bit for bit)
            cmd = np.where(np.abs(lim - cmd) <= _LIMIT_TOL * np.abs(cmd), cmd, lim)
        self.plant.step(cmd)
        half = 0.5 * self._track * cmd[..., 1]
        self._wheels = np.stack([(cmd[..., 0] - half) / self._r,
                                 (cmd[..., 0] + half) / self._r], axis=-1)
        every = np.ones(self.num_envs, dtype=bool)
        obs = self._new_obs()
        self._sense(every, obs)
        reward = np.empty((self.num_envs, self.n_agents))
        code = np.empty(self.num_envs, dtype=np.int64)
        batch_reward_kernel(self.plant.pose_view(), self._avoidance, self.edges,
                            *self._reward_args, reward, code)
        terminated, truncated, done, info = self._book(reward, code, obs)
        if done.any():
            out = {k: v.copy() for k, v in obs.items()}
            self._reset_worlds(done)
            fresh = self._new_obs()
            self._sense(done, fresh)
            for key in OBS_KEYS:
                out[key][done] = fresh[key][done]
            obs = out
        self._obs = obs
        return obs, reward, terminated, truncated, info

    def poses(self) -> np.ndarray:
        """(B, N, 3) the true poses."""
        return self.plant.pose()
