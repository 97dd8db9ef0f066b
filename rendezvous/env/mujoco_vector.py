"""The vector environment on MuJoCo: B dm_control tasks stepped as one lockstep batch.

World b is the dm_control task of :func:`rendezvous.env.load` (the run's
:class:`~rendezvous.sim.plants.mujoco.MujocoPlant`, its model and perturbations,
the task's sensing, reward and termination), and steps as that environment
steps, bit for bit (``tests/test_vector_env.py``). One :meth:`MujocoVectorEnv.step`:

1. actions -> (v, omega) of every world (the task's mapping, batched), the
   actuation delay (:func:`rendezvous.core.batch_sensing.batch_delay_kernel`);
2. the plant: every world's compiled control period in one compiled loop over the
   worlds (:func:`rendezvous.sim.plants._fastloop.env_periods`: each world's own
   ``run_period`` on its own ``MjData``, as the batch engine's lockstep plant,
   :mod:`rendezvous.run.batch`), on ``num_threads`` threads (the loop releases the
   GIL); a period in which a wheel jams runs the plant's numpy loop, in Python;
3. the sensors, sensing with its faults and the local view
   (:class:`~rendezvous.env.vector_sensing.VectorSensing`: every robot senses, one
   stream per fault as the task's pipeline draws), rewards and termination
   (:func:`rendezvous.core.batch_kernels.batch_reward_kernel`), in the same chunks;
4. per-world auto-reset through the world's own dm_control ``reset`` (its random
   start, its new sensing-fault streams), whose state the batch takes over.

The tasks' per-step attributes (``last_command``, the sensed graph of the last
step) are not updated by a vector step; the physics is. A MuJoCo fault (a warning,
a non-finite state, a robot through the wall) raises
:class:`~rendezvous.env.dmc.PhysicsFault` naming the world, once every other world
has finished its step; reset the environment after it.
"""

from __future__ import annotations

import numpy as np

from ..core.batch_kernels import batch_reward_kernel
from ..core.kernels import typed_list, typed_list_set
from ..core.parallel import WorldPool
from ..core.streams import generator_state
from ..errors import ScenarioError, SimulationError, UnknownNameError
from ..sim.plants import _fastloop
from ..sim.plants.base import arena_exit
from .reward import REWARD_SHARING
from .vector_base import OBS_KEYS, VECTOR_ACTIONS, VectorEnv, check_num_envs, scenario_of, seeds_of
from .vector_sensing import VectorSensing

__all__ = ["MujocoVectorEnv"]

MIN_CHUNK = 2
"""Fewest MuJoCo worlds a thread steps (a world's control period is 10 physics steps)."""


class MujocoVectorEnv(VectorEnv):
    """B MuJoCo worlds, each the dm_control task of :func:`rendezvous.env.load` (module docstring).

    Args: as :func:`rendezvous.env.vector.vector_env` (``init``, ``reward``, ``fast_path``,
    ``overrides`` as :func:`rendezvous.env.load`); ``fast_path=False`` steps every
    world's numpy reference period in Python.

    Attributes:
      envs: the B dm_control environments (their ``physics`` and ``task``).
      num_threads: the threads stepping chunks of worlds.
    """

    backend = "mujoco"

    def __init__(self, scenario, *, num_envs: int, seed=None, action="unicycle", time_limit=None,
                 random_init=False, overrides=None, init=None, reward=None,
                 reward_sharing="team", max_neighbours=None, fast_path=True, num_threads=None):
        from .dmc import load

        check_num_envs(num_envs)
        if action not in VECTOR_ACTIONS:
            raise UnknownNameError("action", action, VECTOR_ACTIONS)
        if reward_sharing not in REWARD_SHARING:
            raise UnknownNameError("reward_sharing", reward_sharing, REWARD_SHARING)
        scenario = scenario_of(scenario, overrides)  # its size is checked before any world
        num_envs = check_num_envs(num_envs, n=scenario.n, backend="mujoco")
        pool = WorldPool(num_envs, num_threads, min_chunk=MIN_CHUNK)
        self.envs = [load(scenario, action=action, observation="local", time_limit=time_limit,
                          random_init=random_init, init=init, reward=reward,
                          max_neighbours=max_neighbours, fast_path=fast_path)
                     for _ in range(num_envs)]
        task = self.envs[0].task
        sc = task.scenario
        self._setup(sc, num_envs, action, reward_sharing, task.max_neighbours,
                    task.n_steps, task.v_max, task.omega_max, task.wheel_max)
        self._pool = pool
        self.num_threads = pool.num_threads
        self._seeds = seeds_of(seed, num_envs, sc.seed)
        self.plants = [env.physics.plant for env in self.envs]
        self._fast = all(p.fast_path for p in self.plants)
        n = sc.n
        self._r_eff = np.stack([env.physics.rolling_radius_m for env in self.envs])
        self._track = task.track
        self.sensing = VectorSensing(sc, num_envs, rows_a=np.ones(n, bool), round_trip=False)
        self.edges = np.zeros((num_envs, n, n), dtype=bool)
        cfg, c, g = task.reward_config, sc.constants, sc.goal
        margin = c.rendezvous_radius_m if cfg.goal_margin_m is None else cfg.goal_margin_m
        self._reward_args = (np.ascontiguousarray(sc.informed()),
                             np.ascontiguousarray(sc.body_radii()), float(g.x_m), float(g.y_m),
                             float(g.theta_rad), float(sc.rendezvous_tolerance_m),
                             float(margin), float(cfg.value_at_margin),
                             float(cfg.heading_weight), float(c.sensing_radius_m),
                             float(cfg.connectivity_margin_m), float(cfg.collision_margin_m),
                             reward_sharing == "individual")
        self._step1 = np.array([bool(env.physics.legacy_step) for env in self.envs])
        self._poses = np.zeros((num_envs, n, 3))
        self._wheels = np.zeros((num_envs, n, 2))
        if self._fast:
            args = [p.batch_args() for p in self.plants]
            self._periods = typed_list([a[0] for a in args])
            self._signals = typed_list([a[1] for a in args])
        self._every = np.ones(num_envs, dtype=bool)
        self._obs: dict | None = None

    # -- worlds

    def _take_over(self, b: int, first: dict, out: dict) -> None:
        """World ``b`` was reset by its dm_control env (first observation ``first``): the
        batch takes over its plant's arrays, its pipeline's state and streams."""
        env = self.envs[b]
        task, plant = env.task, self.plants[b]
        if self._fast:
            period, signals = plant.batch_args()
            typed_list_set(self._periods, b, period)
            typed_list_set(self._signals, b, signals)
        pipe = task._pipeline
        sens, n = pipe.sensing, self.n_agents
        active = np.zeros((n, n), dtype=bool)
        active.flat[sens._active] = True
        held = np.zeros((n, n), dtype=bool)
        held_rel = np.zeros((n, n, 2))
        held.flat[sens._held_keys] = True
        held_rel.reshape(n * n, 2)[sens._held_keys] = sens._held_rel
        streams = np.zeros((len(self.sensing.streams[0]), 4), dtype=np.uint64)
        for row, rng in ((0, pipe._heading_rng), (1, sens._noise_rng), (2, sens._drop_rng)):
            if rng is not None:
                streams[row] = generator_state(rng)
        self.sensing.load(b, active=active, avoidance=pipe.switch.on, held=held,
                          held_rel=held_rel, seen=list(pipe._seen), streams=streams)
        self.edges[b] = False
        e = task._edges
        self.edges[b, e[:, 0], e[:, 1]] = True
        self._poses[b] = plant.pose()
        for key in OBS_KEYS:
            out[key][b] = first[key]

    def _stack(self, observations: list[dict]) -> dict:
        return {k: np.stack([o[k] for o in observations]) for k in OBS_KEYS}

    def reset(self, seed=None, options=None):
        """Reset every world (``seed``: :mod:`rendezvous.env.vector`). Returns (obs, info)."""
        seeds = self._seeds if seed is None else seeds_of(seed, self.num_envs, 0)
        self._seeds = None  # later resets continue each world's stream
        first = []
        for b, env in enumerate(self.envs):
            if seeds is not None:
                env.task.reseed(seeds[b])
            first.append(env.reset().observation)
        obs = self._stack(first)
        for b in range(self.num_envs):
            self._take_over(b, first[b], obs)
        self._length[:] = 0
        self._return[:] = 0.0
        self._obs = obs
        return {k: v.copy() for k, v in obs.items()}, {}

    # -- step

    def _commands(self, a: np.ndarray) -> np.ndarray:
        """(B, N, 2) (v, omega) of checked actions (``RendezvousTask.action_to_command``)."""
        if self.action_mode == "command":
            return a
        if self.action_mode == "unicycle":
            return np.stack([a[..., 0] * self.v_max, a[..., 1] * self.omega_max], axis=-1)
        r = self._r_eff
        wl, wr = a[..., 0] * self.wheel_max, a[..., 1] * self.wheel_max
        return np.stack([0.5 * r * (wl + wr), r * (wr - wl) / self._track], axis=-1)

    def _chunk(self, lo: int, hi: int, go, cmd, status, steps, obs, reward, code) -> None:
        """Worlds [lo, hi): the compiled periods of ``go``, then sensing and the reward."""
        if self._fast:
            _fastloop.env_periods(lo, hi, go, cmd, self._periods, self._signals, self._step1,
                                  self._poses, self._wheels, status, steps)
        self.sensing.sense(lo, hi, self._poses, self._every, obs)
        batch_reward_kernel(lo, hi, self._poses, self.sensing.avoidance, self.edges,
                            *self._reward_args, reward, code)

    def step(self, actions):
        """One control period of every world (:mod:`rendezvous.env.vector`)."""
        if self._obs is None:
            raise ScenarioError("step", "call reset() first")
        a = self._check_actions(actions)
        nb, b_n = self.num_envs, (self.num_envs, self.n_agents)
        cmd = np.ascontiguousarray(self._commands(a))
        applied = self.sensing.delay(0, nb, cmd, np.empty_like(cmd))
        for b, plant in enumerate(self.plants):
            if plant._fault is not None:
                raise self._fault(b, SimulationError(
                    f"the physics stopped at a fault: {plant._fault}; call reset()",
                    time_s=plant.time_s))
        before = [(p.time_s, p.last_good_state) for p in self.plants]
        go = np.array([self._fast and not p.jam_ahead() for p in self.plants])
        faults: dict[int, SimulationError] = {}
        for b in np.flatnonzero(~go):  # the numpy loop (a wheel jams, or no fast path)
            try:
                self._python_period(b, applied[b])
            except SimulationError as e:
                faults[b] = e
        status = np.zeros(nb, dtype=np.int64)
        steps = np.zeros(nb, dtype=np.int64)
        obs = {k: np.empty((nb,) + s) for k, s in self.observation_shapes.items()}
        reward = np.empty(b_n)
        code = np.empty(nb, dtype=np.int64)
        self._pool.run(self._chunk, go, applied, status, steps, obs, reward, code)
        for b in np.flatnonzero(go):
            plant = self.plants[b]
            try:
                plant._after_fast(int(status[b]), int(steps[b]), before[b][0], record=False)
                left = arena_exit(self._poses[b], plant.built.workspace_radius_m,
                                  plant.built.names)
                if left is not None:  # through the wall: as MujocoPlant.step
                    plant._good = before[b][1]
                    plant._fail(f"{left} in the control step from t = {before[b][0]:.6f} s",
                                before[b][0])
            except SimulationError as e:
                faults[b] = e
        if faults:
            b = min(faults)
            raise self._fault(b, faults[b])
        obs["wheel_speeds"] = self._wheels.copy()
        terminated, truncated, done, info = self._book(reward, code, obs)
        out = obs
        if done.any():
            out = {k: v.copy() for k, v in obs.items()}
            for b in np.flatnonzero(done):
                self._take_over(b, self.envs[b].reset().observation, out)
        self._obs = out
        return out, reward, terminated, truncated, info

    def _python_period(self, b: int, cmd: np.ndarray) -> None:
        """World ``b``'s period through its plant's own ``step`` (numpy loop), as the task."""
        import mujoco

        plant = self.plants[b]
        plant.step(cmd.copy(), record=False)
        phys = self.envs[b].physics
        if self._step1[b]:
            mujoco.mj_step1(phys.model.ptr, phys.data.ptr)
        self._poses[b] = plant.pose()
        self._wheels[b] = plant.driver.measured_speed

    def _fault(self, b: int, e: SimulationError) -> Exception:
        from .dmc import PhysicsFault

        return PhysicsFault(f"world {b}: {e}", time_s=e.time_s)

    def commands_to_actions(self, cmd) -> np.ndarray:
        """(B, N, 2) actions of (B, N, 2) (v, omega) commands (each world's task mapping)."""
        cmd = np.asarray(cmd, dtype=float)
        return np.stack([env.task.command_to_action(cmd[b], env.physics)
                         for b, env in enumerate(self.envs)])

    def poses(self) -> np.ndarray:
        """(B, N, 3) the true poses."""
        return np.stack([env.physics.poses() for env in self.envs])

    def close(self) -> None:
        """Stop the threads."""
        self._pool.close()
