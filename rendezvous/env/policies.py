"""Policies for the dm_control environment: ``policy(time_step) -> action``.

Adapters of the policies of :mod:`rendezvous.policies` (the objects every run
uses) to the environment of :func:`rendezvous.env.load`: each factory reads the
task's scenario, limits and action mode (never the simulator state) and returns
a callable that maps a ``dm_env.TimeStep`` to an (N, 2) action: the observation
is turned into an :class:`~rendezvous.policies.base.Observation`, the policy
gives (v, omega), the robots' limits apply, and the task normalizes it into the
action box. A policy is reset by a FIRST time step. The decentralized ones read,
for robot i, row i of the ``"local"`` observation only.

================  ===============================================================
``nf``            the paper's navigation-function law (Kan et al.) with the
                  scenario's gains, sensing and command limits, as ``rendezvous run``
                  (decentralized on ``"local"``; on ``"global"`` the run's own
                  sensing and switch on the observed poses).
``consensus``     informed robots go to p*; followers to the centroid of what they
                  sense; no connectivity or collision terms (decentralized).
``barrier``       single-integrator consensus with safety and connectivity barrier
                  certificates (Wang, Ames, Egerstedt 2017) on a near-identity
                  offset point (decentralized).
``ji_egerstedt``  tension-weighted rendezvous (Ji and Egerstedt 2007) with a leader
                  term, on the offset point (decentralized).
``nf_robust``     the paper's law with the ingredients of
                  :mod:`rendezvous.policies.robust` (decentralized; its follower
                  heading alignment needs the neighbours' headings,
                  ``load(neighbour_headings=True)``, and is skipped without them).
``random``        seeded uniform actions in [-1, 1].
================  ===============================================================
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import dm_env
import numpy as np

from ..core.kinematics import limit_commands
from ..errors import ScenarioError
from ..policies import POLICIES, check_policy_names
from ..policies import make as make_core
from ..policies.base import LocalView, Observation, Team
from ..policies.baselines import Barrier, BarrierConfig, Consensus, ConsensusConfig
from ..run.pipeline import Pipeline
from ..scenario.perturb import ActuationPerturbation, SensingPerturbation

__all__ = ["Policy", "POLICIES", "make_policy", "nf_policy", "consensus_policy",
           "barrier_policy", "random_policy", "ConsensusConfig", "BarrierConfig",
           "check_policy_names", "observation_of"]

Policy = Callable[[dm_env.TimeStep], np.ndarray]


def _task(env):
    task = getattr(env, "task", None)
    if task is None or not hasattr(task, "command_to_action"):
        raise ScenarioError("env", "must be an environment from rendezvous.env.load")
    return task


def _check_local(env, name: str):
    task = _task(env)
    if task.observation_mode != "local":
        raise ScenarioError("observation", f"the {name!r} policy is decentralized and reads the "
                                           f"'local' observation; load(observation='local')")
    return task


def observation_of(time_step: dm_env.TimeStep, team: Team, *,
                   t_s: float = math.nan) -> Observation:
    """The :class:`Observation` of the environment's ``"local"`` observation (a ready view).

    Args:
      time_step: a time step of an environment with ``observation="local"``; its
        ``neighbour_heading`` (present with ``load(neighbour_headings=True)``) becomes
        the view's ``nbr_heading``.
      team: the team's fixed facts.
      t_s: the robots' clock, s (the adapters count control periods from the FIRST
        step); NaN if unknown.
    """
    obs = time_step.observation
    n = team.n
    heads = obs.get("neighbour_heading")
    view = LocalView(
        heading=np.asarray(obs["heading"], dtype=float),
        rel=np.asarray(obs["neighbour_rel"], dtype=float),
        mask=np.asarray(obs["neighbour_mask"]) > 0.5,
        in_set=np.asarray(obs["neighbour_in_set"]) > 0.5,
        goal_rel=np.asarray(obs["goal_rel"], dtype=float),
        avoidance=np.asarray(obs["collision_avoidance"]) > 0.5,
        informed=team.informed,
        nbr_heading=None if heads is None else np.asarray(heads, dtype=float),
    )
    return Observation(t_s=float(t_s), pose=np.full((n, 3), np.nan), graph=None,
                       avoidance_on=bool(view.avoidance.any()), team=team, view=view)


def _adapter(env, core) -> Policy:
    task = _task(env)
    limits = task.scenario.command_limits()
    team = Team.of(task.scenario)
    dt = task.scenario.timing.control_dt_s
    k = [0]  # control periods since the FIRST step: the robots' clock

    def policy(time_step: dm_env.TimeStep) -> np.ndarray:
        if time_step.first():
            core.reset()
            k[0] = 0
        cmd = core(observation_of(time_step, team, t_s=k[0] * dt)).cmd
        k[0] += 1
        return task.command_to_action(limit_commands(cmd, limits), env.physics)

    return policy


def nf_policy(env) -> Policy:
    """The paper's navigation-function controller (as ``rendezvous run``).

    With the ``"local"`` observation (decentralized): each follower's law is
    evaluated in its own frame, at the origin, with its sensed robots at
    ``neighbour_rel`` (N_i = ``neighbour_in_set``; B_ij over N_i or over every
    sensed robot by the scenario's ``collision_scope``, and only while the
    broadcast ``collision_avoidance`` bit is 1); each informed robot's from its
    position p* - ``goal_rel`` (:class:`rendezvous.policies.NavigationFunction`).
    Then the scenario's command limits and the normalization of the action mode.

    With the ``"global"`` observation: the run's pipeline
    (:class:`rendezvous.run.pipeline.Pipeline`: sensing with hysteresis, the
    switch, the law, the limits) on the observed ``poses``, a centralized
    simulation of the decentralized law (the environment has applied the
    scenario's sensing and actuation faults already, so the pipeline does not
    apply them again).
    """
    task = _task(env)
    sc = task.scenario
    if task.observation_mode == "local":
        return _adapter(env, make_core("nf", sc))
    clean = dataclasses.replace(sc, perturbations=dataclasses.replace(
        sc.perturbations, sensing=SensingPerturbation(), actuation=ActuationPerturbation()))
    pipe = Pipeline(clean, rng=np.random.default_rng(0), policy="nf")
    dt = sc.timing.control_dt_s
    k = [0]

    def policy_global(time_step: dm_env.TimeStep) -> np.ndarray:
        if time_step.first():
            pipe.reset()
            k[0] = 0
        pose = np.asarray(time_step.observation["poses"], dtype=float)
        step = pipe.step(pose, k[0] * dt)
        k[0] += 1
        return task.command_to_action(step.cmd_limited, env.physics)

    return policy_global


def consensus_policy(env, *, config: ConsensusConfig | None = None) -> Policy:
    """:class:`rendezvous.policies.Consensus` on the ``"local"`` observation."""
    task = _check_local(env, "consensus")
    return _adapter(env, Consensus(Team.of(task.scenario), config=config))


def barrier_policy(env, *, config: BarrierConfig | None = None) -> Policy:
    """:class:`rendezvous.policies.Barrier` on the ``"local"`` observation."""
    task = _check_local(env, "barrier")
    return _adapter(env, Barrier(Team.of(task.scenario), config=config))


def random_policy(env, *, seed: int | None = 0) -> Policy:
    """Uniform actions in [-1, 1] from ``numpy.random.default_rng(seed)``.

    The stream runs on across episodes; make a new policy for a repeatable episode.
    """
    spec = env.action_spec()
    rng = np.random.default_rng(seed)

    def policy(time_step: dm_env.TimeStep) -> np.ndarray:
        return rng.uniform(spec.minimum, spec.maximum, size=spec.shape)

    return policy


def _local_factory(name: str):
    def factory(env) -> Policy:
        task = _check_local(env, name)
        return _adapter(env, make_core(name, task.scenario))

    factory.__doc__ = f"The {name!r} policy (rendezvous.policies) on the ``\"local\"`` observation."
    return factory


_FACTORIES = {"nf": nf_policy, "consensus": consensus_policy, "barrier": barrier_policy,
              "random": random_policy, "ji_egerstedt": _local_factory("ji_egerstedt"),
              "nf_robust": _local_factory("nf_robust")}


def make_policy(name: str, env, *, seed: int | None = 0) -> Policy:
    """The policy ``name`` for ``env``; ``seed`` is used by ``random`` only.

    Raises:
      UnknownNameError: ``name`` is not one of :data:`rendezvous.policies.POLICIES`.
    """
    check_policy_names([name])
    if name == "random":
        return random_policy(env, seed=seed)
    return _FACTORIES[name](env)
