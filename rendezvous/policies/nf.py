"""The paper's navigation-function law (Kan et al.) as a policy.

On the closed loop's observation (:class:`~rendezvous.policies.base.Observation`
built by :class:`rendezvous.run.pipeline.Pipeline`) it is exactly what
``rendezvous run`` has always computed: the batched law
(:func:`rendezvous.core.control.batch_law`) on the measured poses and the sensed
graph; when the relative positions are measured (noise, held values) every
sensed pair becomes a virtual neighbour row (:func:`~.base.neighbour_rows`), so
follower i's law runs on its own measurements. On a ready local view (the
environment's ``"local"`` observation) each follower's law is evaluated in its
own frame, at the origin, with its sensed robots at their relative positions,
and each informed robot's at p* - ``goal_rel``.
"""

from __future__ import annotations

import numpy as np

from ..core.control import ControlOutput, batch_law, control_batch
from .base import Observation, PolicyOutput, local_view, neighbour_rows

__all__ = ["NavigationFunction"]


class NavigationFunction:
    """The paper's law with the scenario's gains and controller options.

    Args:
      scenario: the scenario (gains, :meth:`control_params`, informed robots).
      compiled: evaluate the law with its compiled twin (equal to the numpy
        reference to about 1e-13 relative).
      params: the law's :class:`~rendezvous.core.control.ControlParams` (default the
        scenario's :meth:`control_params`; ``nf_robust`` changes the heading mode).
    """

    name = "nf"
    senses_informed = False  # the informed robot's function has no robot terms

    def __init__(self, scenario, *, compiled: bool = True, params=None):
        from .base import Team

        self.team = Team.of(scenario)
        self.params = scenario.control_params() if params is None else params
        self.k_v, self.k_w = scenario.k_v(), scenario.k_w()
        self.compiled = bool(compiled)
        self._law = batch_law(self.params, informed=self.team.informed, k_v=self.k_v,
                              k_w=self.k_w, compiled=self.compiled)

    def reset(self) -> None:
        pass

    def __call__(self, obs: Observation) -> PolicyOutput:
        out = self.law_output(obs)
        return PolicyOutput(out.cmd, out.phi)

    def law_output(self, obs: Observation, *, always_avoid: bool = False) -> ControlOutput:
        """The law's full output (commands, phi, gradient, heading error) for the N robots.

        ``always_avoid``: B_ij enters whatever the broadcast avoidance bit says
        (``nf_robust``); False = the law as printed (avoidance follows the bit).
        """
        n = self.team.n
        informed = self.team.informed
        g = obs.graph
        if obs.view is None:
            on = obs.avoidance_on or always_avoid
            col = g.col_mask if on else np.zeros_like(g.col_mask)
            if g.rel is None:
                return self._law(obs.pose, g.nbr_idx, g.nbr_mask, col)
            # the sensed graph's own slot layout, so each row sums what it always summed
            view = local_view(obs.pose, g, obs.avoidance_on, self.team,
                              max_neighbours=g.nbr_idx.shape[1])
            own, in_set = obs.pose[:, :2], g.nbr_mask
        else:
            view = obs.view
            own = np.zeros((n, 2))  # each follower at the origin of its own frame
            own[informed] = self.team.goal[None, :2] - view.goal_rel[informed, :2]
            in_set = view.in_set
            sensed = view.mask if self.team.collision_scope == "sensed" else view.in_set
            col = sensed & (view.avoidance[:, None] | always_avoid)
        rows = neighbour_rows(own, view.heading, view.rel, in_set, col, informed=informed,
                              k_v=self.k_v, k_w=self.k_w)
        out = control_batch(**rows, params=self.params, compiled=self.compiled)
        return ControlOutput(*(a[:n] for a in (out.cmd, out.phi, out.grad, out.theta_d,
                                                out.theta_err, out.theta_d_dot)))
