"""The controller pipeline: sense (with faults) -> switch -> policy -> limits -> delay.

One control step of every consumer goes through here: ``rendezvous run`` (the
closed loop, :func:`rendezvous.run.loop.simulate`), the sweeps and comparisons
(which are runs), and the dm_control environment (which uses the sensing and
the actuation stages around the agent's action). Stages, in order:

1. **sense** (:meth:`Pipeline.sense`): the poses the sensors report are those of
   ``delay_steps`` control periods ago (``perturbations.sensing.delay_steps``),
   with Gaussian heading noise; :class:`~rendezvous.core.sensing.Sensing` turns
   the positions into the sensed graph (hysteresis, topology, collision scope,
   relative-position noise and dropout). The avoidance switch
   (:class:`~rendezvous.core.sensing.AvoidanceSwitch`, the one broadcast bit) reads
   the true positions of the informed robots.
2. **policy**: any policy of :mod:`rendezvous.policies` maps the
   :class:`~rendezvous.policies.base.Observation` to (v, omega) and phi.
3. **limits**: the robots' command limits (one common factor per robot,
   :func:`rendezvous.core.kinematics.limit_commands`, or its compiled twin).
4. **delay** (:meth:`Pipeline.act`): the command reaches the plant
   ``perturbations.actuation.delay_steps`` periods later (zero before that).

Random draws come from named sub-streams of the run's generator
(:func:`rendezvous.scenario.perturb.substream`: ``sensing.position``,
``sensing.dropout``, ``sensing.heading``, ``policy.random``), so one seed gives
one run whatever the policy.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..core.kinematics import limit_commands, wrap_angle
from ..core.sensing import AvoidanceSwitch, SensedGraph, Sensing
from ..policies import DEFAULT_POLICY, make
from ..policies.base import Observation, Team
from ..scenario.perturb import substream

__all__ = ["Pipeline", "PipelineStep", "command_limiter"]


def command_limiter(limits, n: int, *, compiled: bool) -> Callable[[np.ndarray], np.ndarray]:
    """``limit_commands(cmd, limits)`` for N robots, or its compiled twin (bit-identical)."""
    if not compiled or limits is None:
        return lambda cmd: limit_commands(cmd, limits)
    from ..core.kernels import limit_kernel

    arrs = tuple(np.ascontiguousarray(np.broadcast_to(np.asarray(a, dtype=float), (n,)))
                 for a in (limits.v_max_mps, limits.omega_max_radps,
                           limits.wheel_speed_max_radps, limits.wheel_radius_m, limits.track_m))

    def limit(cmd: np.ndarray) -> np.ndarray:
        out = np.empty((n, 2))
        limit_kernel(np.ascontiguousarray(cmd, dtype=float), *arrs, out)
        return out

    return limit


@dataclass(frozen=True)
class PipelineStep:
    """One control step through the pipeline (shapes for N robots).

    Attributes:
      obs: what the policy saw.
      cmd: (N, 2) the policy's (v, omega) before any limit.
      phi: (N,) navigation-function values (NaN for policies without one).
      cmd_limited: (N, 2) after the robots' limits.
      cmd_applied: (N, 2) what reaches the plant now (after the actuation delay).
    """

    obs: Observation
    cmd: np.ndarray
    phi: np.ndarray
    cmd_limited: np.ndarray
    cmd_applied: np.ndarray

    @property
    def graph(self) -> SensedGraph:
        return self.obs.graph

    @property
    def avoidance_on(self) -> bool:
        return self.obs.avoidance_on


class Pipeline:
    """The controller pipeline of one run (module docstring).

    Args:
      scenario: the backend-adapted scenario (sensing, switch, limits, perturbations).
      rng: the run's generator (sub-streams are derived from it, it is not advanced).
      policy: a name of :data:`rendezvous.policies.POLICIES` (default ``"nf"``, the
        paper's law), a policy object (``__call__(obs) -> PolicyOutput``,
        ``senses_informed``, ``reset()``), or None: no policy stage (the
        environment's agent acts between :meth:`sense` and :meth:`act`).
      fast_path: the compiled twins of sensing, the law and the limits.
      sense_informed: informed robots sense too (their rows of the graph); default
        the policy's ``senses_informed`` (the paper's informed robot senses nobody).
      limits: apply the robots' command limits (the environment leaves them to the
        action box and the motor driver).
    """

    def __init__(self, scenario, *, rng: np.random.Generator, policy=DEFAULT_POLICY,
                 fast_path: bool = True, sense_informed: bool | None = None,
                 limits: bool = True):
        self.scenario = scenario
        n = scenario.n
        self.n = n
        self.team = Team.of(scenario)
        if isinstance(policy, str):
            policy = make(policy, scenario, rng=substream(rng, "policy.random"),
                          compiled=fast_path)
        self.policy = policy
        if sense_informed is None:
            sense_informed = bool(getattr(policy, "senses_informed", False))
        sp = scenario.perturbations.sensing
        self._sp = sp
        informed = scenario.informed()
        self.sensing = Sensing(
            n=n,
            informed=np.zeros(n, dtype=bool) if sense_informed else informed,
            topology=scenario.topology,
            tree_pairs=scenario.tree_pairs(),
            collision_scope=scenario.collision_scope,
            radius_m=scenario.constants.sensing_radius_m,
            hysteresis_m=scenario.constants.hysteresis_m,
            position_noise_m=sp.position_noise_m,
            dropout_probability=sp.dropout_probability,
            dropout_mode=sp.dropout_mode,
            noise_rng=substream(rng, "sensing.position") if sp.position_noise_m > 0 else None,
            dropout_rng=substream(rng, "sensing.dropout") if sp.dropout_probability > 0 else None,
            compiled=fast_path,
        )
        self._heading_rng = (substream(rng, "sensing.heading") if sp.heading_noise_rad > 0
                             else None)
        self._fast = bool(fast_path)
        self.switch = AvoidanceSwitch(
            goal_xy=(scenario.goal.x_m, scenario.goal.y_m),
            switch_radius_m=scenario.constants.switch_radius_m,
            informed=informed,
        )
        self._limits = bool(limits)
        self._limit = (command_limiter(scenario.command_limits(), n, compiled=fast_path)
                       if limits else (lambda cmd: cmd))
        self.actuation_delay_steps = scenario.perturbations.actuation.delay_steps
        self._zero = np.zeros((n, 2))
        self._nan_phi = np.full(n, np.nan)
        self.reset()

    def reset(self) -> None:
        """Back to the start of a run (histories, hysteresis, switch; not the random streams)."""
        self._seen: deque = deque(maxlen=self._sp.delay_steps + 1)
        self._queue: deque = deque()
        self.sensing.reset()
        self.switch.reset()
        if self.policy is not None and hasattr(self.policy, "reset"):
            self.policy.reset()

    def sense(self, pose: np.ndarray, t_s: float) -> Observation:
        """Stage 1: the observation of true poses ``pose`` (N, 3) at time ``t_s``."""
        on = self.switch.update(pose[:, :2])
        self._seen.append(pose)
        seen = self._seen[0]  # the measurement of delay_steps periods ago (or t = 0)
        if self._heading_rng is not None:
            seen = seen.copy()
            seen[:, 2] = wrap_angle(seen[:, 2] + self._heading_rng.normal(
                0.0, self._sp.heading_noise_rad, self.n))
        graph = self.sensing.update(seen[:, :2])
        return Observation(t_s=t_s, pose=seen, graph=graph, avoidance_on=on, team=self.team)

    def act(self, cmd_limited: np.ndarray) -> np.ndarray:
        """Stage 4: the command that reaches the plant now (actuation delay)."""
        self._queue.append(cmd_limited)
        return self._queue.popleft() if len(self._queue) > self.actuation_delay_steps \
            else self._zero

    @property
    def has_compiled_twin(self) -> bool:
        """Whether :meth:`kernel_args` exists: the compiled law of the paper (policy
        ``nf``) on the fast path (sensing exact or with its faults)."""
        from ..policies.nf import NavigationFunction

        return (type(self.policy) is NavigationFunction and self.policy.compiled
                and self._fast)

    def kernel_args(self) -> tuple[tuple, tuple, tuple]:
        """``(cfg, state, out)`` of :func:`rendezvous.core.pipeline_kernel.pipeline_step`
        for this pipeline, from its start (the state is fresh: call after :meth:`reset`,
        before any step: the fault streams are taken as they are).

        Raises:
          ValueError: no compiled twin (:attr:`has_compiled_twin`).
        """
        if not self.has_compiled_twin:
            raise ValueError("this pipeline has no compiled twin (it needs the compiled nf "
                             "policy on the fast path)")
        from ..core.batch_sensing import STREAMS
        from ..core.control import law_kernel_constants
        from ..core.streams import generator_state

        n, law, sens, sw = self.n, self.policy, self.sensing, self.switch
        lim = self.scenario.command_limits() if self._limits else None

        def vec(a, dtype=float):
            return np.ascontiguousarray(np.broadcast_to(np.asarray(a, dtype=dtype), (n,)))

        lims = tuple(vec(1.0 if lim is None else a) for a in (
            (None,) * 5 if lim is None else (lim.v_max_mps, lim.omega_max_radps,
                                             lim.wheel_speed_max_radps, lim.wheel_radius_m,
                                             lim.track_m)))
        sp = self._sp
        d_sense, d_act = sp.delay_steps, self.actuation_delay_steps
        reach = sens.radius + sens.hysteresis + 6.0 * sens.noise if sens.noise > 0.0 \
            else sens.radius + sens.hysteresis  # as Sensing finds its candidates
        faults = (float(reach), sens.noise, sens.dropout, sens.dropout_mode == "hold")
        cfg = (vec(law.team.informed, bool), vec(sens.informed, bool), float(sw.radius),
               float(sw.goal[0]), float(sw.goal[1]), sens.radius, sens.hysteresis,
               sens._tree_keys, sens.topology == "tree", sens.collision_scope == "sensed",
               vec(law.k_v), vec(law.k_w), law_kernel_constants(law.params), lim is not None,
               *lims, int(d_sense), int(d_act), float(sp.heading_noise_rad), faults)
        streams = np.zeros((1, len(STREAMS), 4), np.uint64)
        for row, rng in ((0, self._heading_rng), (1, sens._noise_rng), (2, sens._drop_rng)):
            if rng is not None:
                streams[0, row] = generator_state(rng)
        state = (np.zeros((d_sense + 1, n, 3)), np.zeros(1, np.int64), np.ones(1, bool),
                 np.zeros(n * n, np.int64), np.zeros(1, np.int64),
                 np.zeros((max(d_act, 1), n, 2)), np.zeros(1, np.int64), streams,
                 np.zeros((1, n, n), bool), np.zeros((1, n, n), bool), np.zeros((1, n, n, 2)))
        out = (np.zeros((n, 2)), np.zeros(n), np.zeros((n, 2)), np.zeros((n, 2)),
               np.zeros((n, n), bool), np.zeros((n, 2)), np.zeros(n), np.zeros(n), np.zeros(n))
        return cfg, state, out

    def step(self, pose: np.ndarray, t_s: float) -> PipelineStep:
        """One control step from the true poses (N, 3) to the command applied now."""
        if self.policy is None:
            raise ValueError("this pipeline has no policy stage (policy=None)")
        obs = self.sense(pose, t_s)
        out = self.policy(obs)
        cmd = out.cmd
        phi = self._nan_phi if out.phi is None else out.phi
        cmd_lim = self._limit(cmd)
        return PipelineStep(obs=obs, cmd=cmd, phi=phi, cmd_limited=cmd_lim,
                            cmd_applied=self.act(cmd_lim))
