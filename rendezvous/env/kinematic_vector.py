"""The vector environment on the ideal-unicycle backend: B worlds in a few compiled calls.

One :meth:`KinematicVectorEnv.step` of B worlds of N robots is::

    actions (B, N, 2) -> (v, omega) (action mode) -> the robots' command limits
      (batch_limit_kernel; a command within 1e-12 of its limits passes as it is) ->
      the actuation delay (batch_delay_kernel) -> the exact unicycle over one control
      period (KinematicBatchPlant: batch_unicycle_kernel) -> the sensors (sensing
      delay and heading noise: batch_measure_kernel) -> the avoidance switch, sensing
      with hysteresis, position noise and dropout, and the local view
      (batch_sense_kernel) -> rewards and termination (batch_reward_kernel) ->
      per-world auto-reset

with the kernels of :mod:`rendezvous.core.batch_kernels` and
:mod:`rendezvous.core.batch_sensing`, each the twin of the numpy code a run uses
(``rendezvous run --backend kinematic``: the same sensing, faults, delays, limits
and kinematics; the reward of :mod:`rendezvous.env.reward`). The worlds are split
into chunks stepped side by side on ``num_threads`` threads
(:class:`rendezvous.core.parallel.WorldPool`); every world's bits are the same for
any thread count. The scenario is the kinematic-adapted one
(``Scenario.for_backend("kinematic")``). Observations, actions, rewards,
auto-reset and seeds: :mod:`rendezvous.env.vector`. The wheel speeds observed are
the ideal ones of the command applied, (v -+ omega L / 2) / r.

Perturbations: as on the run's kinematic backend, the plant-only ones (friction,
motor, mismatch, body, stuck wheel) do not apply to ideal unicycles; the sensing
faults (position and heading noise, dropout ``"absent"`` / ``"hold"``, sensing
delay) and the actuation delay do. World b draws them from the sub-streams of a run
seeded with its seed s_b (``reset(seed=s)``: s_b = s + b): its first episode after
that reset is ``rendezvous run --backend kinematic`` with seed s_b, bit for bit,
when the batched nf law drives it with ``action="command"``. The informed robots'
rows, which the paper's law does not sense, draw from streams of their own
(``sensing.position.informed``, ``sensing.dropout.informed``). With inexact
measurements (position noise, or a held value) ``neighbour_rel`` holds
(p_i + m_ij) - p_i, p_i the measured own position and m_ij the measured offset:
what the run's law computes with (within an ulp of m_ij). Later episodes (after an
auto-reset) continue each world's streams.
"""

from __future__ import annotations

import numpy as np

from ..core.batch_env import batch_env_step
from ..core.batch_kernels import ACTION_MODES, batch_action_kernel
from ..core.parallel import MIN_CHUNK, WorldPool
from ..errors import ScenarioError
from ..scenario import Scenario
from ..sim.plants.kinematic_batch import KinematicBatchPlant
from .checks import check_action_array, check_real
from .dmc import _check_reward_config
from .init import InitConfig, _check_init_config, initial_edges, sample_initial_poses
from .reward import RewardConfig
from .vector_base import OBS_KEYS, VectorEnv, check_max_neighbours, check_num_envs, seeds_of
from .vector_sensing import VectorSensing

__all__ = ["KinematicVectorEnv"]

_LIMIT_TOL = 1e-12
_TWIN_KEYS = ("wheel_speeds", "heading", "neighbour_rel", "neighbour_mask", "neighbour_in_set",
              "goal_rel", "informed", "collision_avoidance")  # batch_env_step's twin order


class KinematicVectorEnv(VectorEnv):
    """B worlds of ideal unicycles (module docstring; arguments as :func:`vector_env`).

    Attributes:
      plant: the :class:`~rendezvous.sim.plants.kinematic_batch.KinematicBatchPlant`.
      sensing: the worlds' sensing stage and actuation delay
        (:class:`~rendezvous.env.vector_sensing.VectorSensing`).
      edges: (B, N, N) bool, each world's initial edges (child, parent).
      num_threads: the threads stepping chunks of worlds.
    """

    backend = "kinematic"

    def __init__(self, scenario: Scenario, *, num_envs: int, seed=None, action="unicycle",
                 time_limit=None, random_init=False, init: InitConfig | None = None,
                 reward: RewardConfig | None = None, reward_sharing="team",
                 max_neighbours=None, num_threads=None, _min_chunk: int = MIN_CHUNK):
        sc = scenario.for_backend("kinematic")
        max_neighbours = check_max_neighbours(max_neighbours, sc.n)
        num_envs = check_num_envs(num_envs, n=sc.n, k=max_neighbours, backend="kinematic")
        dt = sc.timing.control_dt_s
        limit = sc.duration_s if time_limit is None else check_real(time_limit, "time_limit")
        if not (np.isfinite(limit) and limit > 0.0):
            raise ScenarioError("time_limit", f"must be a finite number > 0, got {time_limit!r}")
        steps = round(limit / dt)
        if steps < 1:
            raise ScenarioError("time_limit", f"= {limit!r} s is shorter than one control "
                                              f"period {dt!r} s")
        n = sc.n
        self._pool = WorldPool(num_envs, num_threads, min_chunk=_min_chunk)
        self.num_threads = self._pool.num_threads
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
        self._scale = (np.stack([self.v_max, self.omega_max], axis=1) if action == "unicycle"
                       else np.ones((n, 2)))  # actions * scale = commands (not "wheels")
        self._no_box = (np.full((n, 2), -np.inf), np.full((n, 2), np.inf))  # clipped before
        lim = sc.command_limits()
        self._limits = None if lim is None else tuple(
            np.ascontiguousarray(np.broadcast_to(np.asarray(x, dtype=float), (n,)))
            for x in (lim.v_max_mps, lim.omega_max_radps, lim.wheel_speed_max_radps,
                      lim.wheel_radius_m, lim.track_m))
        self.plant = KinematicBatchPlant(initial_pose=sc.poses(), num_worlds=num_envs,
                                         control_dt_s=dt)
        self._informed = np.ascontiguousarray(sc.informed())
        self._radii = np.ascontiguousarray(sc.body_radii())
        # the run senses from the followers' rows only (the paper's law): theirs draw from
        # the run's streams, the informed robots' from streams of their own
        self.sensing = VectorSensing(sc, num_envs, rows_a=~self._informed, round_trip=True)
        c, g = sc.constants, sc.goal
        cfg = self.reward_config
        margin = c.rendezvous_radius_m if cfg.goal_margin_m is None else cfg.goal_margin_m
        self._reward_args = (self._informed, self._radii, float(g.x_m), float(g.y_m),
                             float(g.theta_rad), float(sc.rendezvous_tolerance_m),
                             float(margin), float(cfg.value_at_margin),
                             float(cfg.heading_weight), float(c.sensing_radius_m),
                             float(cfg.connectivity_margin_m), float(cfg.collision_margin_m),
                             reward_sharing == "individual")
        b = num_envs
        self.edges = np.zeros((b, n, n), dtype=bool)
        self._every = np.ones(b, dtype=bool)
        seeds = seeds_of(seed, b, sc.seed)
        self._rngs = [np.random.RandomState(s) for s in seeds] if self.random_init else None
        self.sensing.seed(range(b), seeds)
        e0 = sc.initial_edges()
        self._edges0 = np.zeros((n, n), dtype=bool)
        if len(e0):
            self._edges0[e0[:, 0], e0[:, 1]] = True
        self._obs: dict | None = None
        self._resets = False  # worlds ended at the last step

    # -- worlds

    def _new_obs(self) -> dict:
        b, n, k = self.num_envs, self.n_agents, self.max_neighbours
        return {"heading": np.empty((b, n)), "wheel_speeds": np.empty((b, n, 2)),
                "neighbour_rel": np.empty((b, n, k, 2)), "neighbour_mask": np.empty((b, n, k)),
                "neighbour_in_set": np.empty((b, n, k)), "informed": np.empty((b, n)),
                "goal_rel": np.empty((b, n, 3)), "collision_avoidance": np.empty((b, n))}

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
        self.sensing.reset(sel)

    def _sense_reset(self, lo: int, hi: int, worlds: np.ndarray, final: dict | None,
                     out: dict) -> None:
        """Worlds [lo, hi): ``out`` holds ``final``'s rows (None: it does already), the reset
        ``worlds`` sensed anew."""
        if final is not None:
            for key in OBS_KEYS:
                out[key][lo:hi] = final[key][lo:hi]
        out["wheel_speeds"][lo:hi][worlds[lo:hi]] = 0.0
        self.sensing.sense(lo, hi, self.plant.pose_view(), worlds, out)

    def reset(self, seed=None, options=None):
        """Reset every world (``seed``: :mod:`rendezvous.env.vector`). Returns (obs, info)."""
        if seed is not None:
            seeds = seeds_of(seed, self.num_envs, 0)
            if self.random_init:
                for rng, s in zip(self._rngs, seeds, strict=True):
                    rng.seed(s)
            self.sensing.seed(range(self.num_envs), seeds)
        every = self._every
        self._reset_worlds(every)
        obs = self._new_obs()
        obs["wheel_speeds"][:] = 0.0
        self._pool.run(self.sensing.sense, self.plant.pose_view(), every, obs)
        self._length[:] = 0
        self._return[:] = 0.0
        self._obs = obs
        return {k: v.copy() for k, v in obs.items()}, {}

    # -- step

    def actions_to_commands(self, actions) -> np.ndarray:
        """(B, N, 2) (v, omega) of actions in the box (clipped), before the limits."""
        a = self._check_actions(actions)
        if self.action_mode == "wheels":
            return self._wheel_commands(a)
        return a * self._scale[None]

    def _wheel_commands(self, a: np.ndarray) -> np.ndarray:
        wl, wr = a[..., 0] * self.wheel_max, a[..., 1] * self.wheel_max
        r, track = self._r, self._track
        return np.stack([0.5 * r * (wl + wr), r * (wr - wl) / track], axis=-1)

    def _box(self) -> tuple[np.ndarray, np.ndarray]:
        """The action box (low, high), (N, 2) contiguous float64, as the compiled kernels
        take it."""
        return (np.ascontiguousarray(self.action_low, dtype=float),
                np.ascontiguousarray(self.action_high, dtype=float))

    def _chunk_actions(self, lo: int, hi: int, cmd: np.ndarray, out: np.ndarray) -> None:
        """:meth:`commands_to_actions` of worlds [lo, hi) of ``cmd`` into ``out`` (B, N, 2),
        compiled (the same bits), for a batched policy's chunks on the env's threads."""
        batch_action_kernel(lo, hi, cmd, ACTION_MODES.index(self.action_mode), self._scale,
                            self._r, self._track,
                            np.ascontiguousarray(self.wheel_max, dtype=float), *self._box(), out)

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
        a = check_action_array(actions, (self.num_envs, self.n_agents, 2), "actions")
        low, high = self._box()  # the step kernel clips the actions to it, on its threads
        if self.action_mode == "wheels":  # the commands of the clipped actions
            a = self._wheel_commands(np.clip(a, low, high))
            low, high = self._no_box
        b_n = (self.num_envs, self.n_agents)
        cmd = np.empty(b_n + (2,))
        new, finite = self.plant.new_state()
        obs = self._new_obs()
        # after a step in which worlds ended, the next one likely ends some too: the kernel
        # writes the auto-reset's copy of the observation as it goes (same bits either way)
        twin = self._new_obs() if self._resets else None
        reward = np.empty(b_n)
        code = np.empty(self.num_envs, dtype=np.int64)
        (queue, qcount), sense = self.sensing.kernel_args()
        lims = (True, *self._limits) if self._limits is not None else (False,) + (self._r,) * 5
        self._pool.run(batch_env_step, np.ascontiguousarray(a), low, high, self._scale, *lims,
                       _LIMIT_TOL, cmd, np.empty_like(cmd), queue, qcount, np.empty_like(cmd),
                       self.plant.pose_view(), self.control_dt_s, new, finite, self._r,
                       self._track, obs["wheel_speeds"], self._every, *sense, obs["heading"],
                       obs["neighbour_rel"], obs["neighbour_mask"], obs["neighbour_in_set"],
                       obs["goal_rel"], obs["informed"], obs["collision_avoidance"],
                       self._reward_args, self.edges, reward, code, twin is not None,
                       tuple((obs if twin is None else twin)[k] for k in _TWIN_KEYS))
        self.plant.accept(new, finite)
        terminated, truncated, done, info = self._book(reward, code, obs)
        self._resets = bool(done.any())
        if self._resets:
            out = self._new_obs() if twin is None else twin
            self._reset_worlds(done)
            self._pool.run(self._sense_reset, done, obs if twin is None else None, out)
            obs = out
        self._obs = obs
        return obs, reward, terminated, truncated, info

    def poses(self) -> np.ndarray:
        """(B, N, 3) the true poses."""
        return self.plant.pose()

    def close(self) -> None:
        """Stop the threads (the env steps on the caller's thread afterwards)."""
        self._pool.close()
