"""Policies: what maps the sensed state of the team to (v, omega) per robot.

Numpy only (no MuJoCo, no dm_control). Every policy runs in the one closed loop
(:class:`rendezvous.run.pipeline.Pipeline`: sense -> switch -> policy -> limits
-> delay), so ``rendezvous run SCENARIO --policy NAME`` writes a full run
directory for each; the dm_control environment's adapters
(:mod:`rendezvous.env.policies`) drive the same objects from its observations.

================  ===============================================================
``nf``            the paper's navigation-function law (Kan et al.), the default
                  (:class:`~.nf.NavigationFunction`).
``consensus``     informed robots go to p*; followers to the centroid of what they
                  sense; no connectivity or collision terms (:class:`~.baselines.Consensus`).
``barrier``       consensus with safety and connectivity barrier certificates
                  (Wang, Ames, Egerstedt 2017) on a near-identity offset point
                  (:class:`~.baselines.Barrier`).
``ji_egerstedt``  tension-weighted rendezvous that keeps every edge (Ji and Egerstedt
                  2007) with a leader term toward p*, on the offset point
                  (:class:`~.ji_egerstedt.JiEgerstedt`).
``nf_robust``     the paper's law with ingredients from its measured failures, each one
                  an option (:class:`~.robust.RobustNavigationFunction`).
``random``        seeded uniform commands within the robots' limits.
================  ===============================================================

An ablation of ``nf_robust`` is named ``nf_robust-INGREDIENT[-INGREDIENT...]``
(``nf_robust-leader_yield``: every ingredient but ``leader_yield``;
:data:`~.robust.INGREDIENTS`), wherever a policy name is taken (``--policy``, a
sweep's ``policy`` parameter): :func:`ablation_names` lists the single-ingredient ones.
"""

from __future__ import annotations

from ..errors import UnknownNameError
from .base import LocalView, Observation, PolicyOutput, Team, local_view, neighbour_rows
from .baselines import Barrier, BarrierConfig, Consensus, ConsensusConfig, UniformRandom
from .ji_egerstedt import JiEgerstedt, JiEgerstedtConfig
from .nf import NavigationFunction
from .robust import INGREDIENTS, RobustConfig, RobustNavigationFunction

__all__ = ["POLICIES", "DEFAULT_POLICY", "make", "check_policy_names", "Observation",
           "PolicyOutput", "LocalView", "Team", "local_view", "neighbour_rows",
           "NavigationFunction", "Consensus", "ConsensusConfig", "Barrier", "BarrierConfig",
           "UniformRandom", "JiEgerstedt", "JiEgerstedtConfig",
           "RobustNavigationFunction", "RobustConfig", "INGREDIENTS", "ablation_names",
           "is_policy_name"]

POLICIES = {"nf": NavigationFunction, "consensus": Consensus, "barrier": Barrier,
            "random": UniformRandom, "ji_egerstedt": JiEgerstedt,
            "nf_robust": RobustNavigationFunction}
"""Policy classes by name (``--policy``, ``--policies``, a sweep's ``policy`` parameter)."""

DEFAULT_POLICY = "nf"


ABLATION_PREFIX = "nf_robust-"


def ablation_names() -> list[str]:
    """``nf_robust`` with one ingredient off, each: ``["nf_robust-leader_yield", ...]``."""
    return [ABLATION_PREFIX + n for n in INGREDIENTS]


def _ablated(name: str) -> tuple[str, ...] | None:
    """The ingredients an ablation name turns off, None if ``name`` is not one."""
    if not name.startswith(ABLATION_PREFIX):
        return None
    off = tuple(name[len(ABLATION_PREFIX):].split("-"))
    if not all(off) or len(set(off)) != len(off):
        return None
    return off


def is_policy_name(name) -> bool:
    """Whether ``name`` is a policy of :data:`POLICIES` or an ablation name."""
    if not isinstance(name, str):
        return False
    off = () if name in POLICIES else _ablated(name)
    return off is not None and all(i in INGREDIENTS for i in off)


def check_policy_names(names) -> list[str]:
    """The names, each checked against :data:`POLICIES` or an ablation name
    ``nf_robust-INGREDIENT[-INGREDIENT...]`` (raises UnknownNameError)."""
    names = list(names)
    for name in names:
        if is_policy_name(name):
            continue
        off = _ablated(name) if isinstance(name, str) else None
        if off is None:
            raise UnknownNameError("policy", name, [*POLICIES, "nf_robust-INGREDIENT"])
        bad = next(i for i in off if i not in INGREDIENTS)
        raise UnknownNameError(f"ingredient of policy {name!r}", bad, INGREDIENTS)
    return names


def make(name: str, scenario, *, rng=None, compiled: bool = True):
    """The policy ``name`` for ``scenario``.

    Args:
      name: one of :data:`POLICIES`, or an ablation ``nf_robust-INGREDIENT[-...]``.
      scenario: the (backend-adapted) scenario.
      rng: ``numpy.random.Generator`` for ``random`` (the run's ``policy.random`` stream).
      compiled: ``nf`` and ``nf_robust`` evaluate the law's compiled twin.

    Raises:
      UnknownNameError: ``name`` is not a policy (the message lists them).
    """
    check_policy_names([name])
    if name == "nf":
        return NavigationFunction(scenario, compiled=compiled)
    if name == "nf_robust":
        return RobustNavigationFunction(scenario, compiled=compiled)
    off = _ablated(name)
    if off is not None:
        return RobustNavigationFunction(scenario, compiled=compiled,
                                        config=RobustConfig().without(*off))
    team = Team.of(scenario)
    if name == "random":
        if rng is None:
            raise ValueError("the random policy needs rng (a numpy Generator)")
        return UniformRandom(team, rng=rng)
    return POLICIES[name](team)
