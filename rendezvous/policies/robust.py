"""``nf_robust``: the paper's law with ingredients designed from its measured failures.

The paper's law (:class:`~.nf.NavigationFunction`, ``nf``, the default, as
printed) breaks on wheeled robots in measured ways (docs/results/claims.md and
docs/results/beyond-the-paper.md); each ingredient here
answers one of them and can be turned off (:class:`RobustConfig`), so a study
can show what each buys:

* ``leader_yield`` — an edge breaks at 4-13 s while the followers turn in place
  and the informed robot drives off at v_max: the informed robot senses the
  robots around it (as every robot does) and scales its speed by the margin of
  its longest sensed edge, 1 at or below ``yield_full_m``, 0 at or above
  ``yield_stop_m`` (linear between).
* ``leader_clearance`` — followers anywhere around the informed robot, which
  in the paper senses nobody, are hit by it: its speed is also scaled by the
  distance to the nearest sensed robot in its path (ahead in its direction of
  travel, centre within ``clearance_width_m`` of its line of travel), 0 at
  ``clearance_stop_m``, 1 at ``clearance_free_m``; and omega is blended by the
  same ramp into a detour turn (``k_detour``) away from that robot, so that it
  goes round a follower at rest instead of waiting behind it for ever
  (measured: a team still from 20 s to 240 s, 13.8 m from p*, with the speed
  scaling alone). A law that turns at least as fast as ``k_detour`` keeps its own
  turn (the turn sweeps the corridor anyway; a detour against it cancelled it:
  measured, ringed by followers, the informed robot drove straight away from p*
  for 230 s, 12.6 m to 16.7 m from it).
* ``turn_first`` — a follower whose heading error is above pi/2 reverses
  along its heading (v = k_v |grad phi| cos e < 0) while it turns: with this
  option v is multiplied by max(cos e, 0) as well, so it turns (almost) in
  place before it drives; except within ``clearance_free_m`` of a sensed robot,
  where reversing is how the law backs away from it (measured on mu = 0.1: a
  follower turning in place at omega_max glided 0.1-0.17 m/s into a neighbour).
* ``always_avoid`` — the paper's switch (avoidance off within 1.5 m of p*)
  jams bodies about 3 m from p*: B_ij stays in whatever the broadcast bit says
  (so the policy needs no broadcast at all).
* ``dipole_side`` — the informed robot arrives facing theta* + pi from ahead of
  the dipole line: the documented heading mode ``"dipole_side"`` (after
  Tanner and Loizou; :mod:`rendezvous.core.control`).
* ``leader_final_turn`` — once within ``final_turn_radius_m`` of p* (latched)
  the informed robot stops and turns to theta* (omega = k_w wrap(theta* -
  theta)): a wheeled robot stops within the goal deadband facing wherever it was.
* ``leader_pack`` — the followers pack behind the informed robot (it arrives
  first, along theta*), so the farthest body ends 0.54 m from p* (measured,
  ``nf`` on MuJoCo, against a tolerance of 0.6 m): after its arrival the
  informed robot, heading held at theta*, drives along theta* (at most
  ``pack_speed_mps``, gain ``k_pack``) to where the farthest of itself and the
  robots it senses is nearest p* (:func:`minimax_shift`; its own offset from
  p* capped at ``pack_offset_max_m``), and the followers follow it. Needs
  ``leader_final_turn``. With ``leader_clearance`` this motion too is slowed by a
  robot in its path, forward or in reverse (measured without: packing in reverse
  into a follower, the informed robot was tipped over at 122 s and, upside down,
  pushed the team 6 m past p*).
* ``follower_align`` — followers end facing wherever they last moved (2.8 rad
  from theta* on MuJoCo), and, pressed against each other's bodies, their law
  never comes to rest (|grad phi_i| stays finite, theta_d chatters; measured:
  omega commands of 5-60 rad/s at the end). Once the informed robot has
  arrived (within ``final_turn_radius_m`` of p*: the one broadcast bit, the
  same kind of bit as the paper's avoidance switch, latched), a follower
  whose own function is at rest (k_v |grad phi_i| < ``align_speed_mps``), or
  every follower ``settle_s`` after the bit, turns toward the circular mean of
  the headings of its neighbours (the paper's followers sense their
  neighbours' states, position and orientation: Problem Formulation) at gain
  ``k_align`` while it keeps driving with the law's v = k_v |grad phi_i|
  cos(theta_i - theta_d), the descent of phi_i projected on its heading (so it
  still follows along theta*), slowed as the informed robot's is by
  ``leader_clearance`` behind a sensed robot in its path: bodies pressed together
  push each other's headings off (measured: followers ending 0.1-0.3 rad from
  theta*, all together, without it).
  The informed robot holds theta*, so over a connected graph the headings
  reach theta* (consensus with one fixed agent). Needs the neighbours'
  headings (the view's ``nbr_heading``: the measured poses in the closed loop, the
  ``neighbour_heading`` observation of the dm_control environment loaded with
  ``neighbour_headings=True``, whose adapters also keep the robots' clock) and
  the time; on a view without them it is skipped.

* ``body_margin`` — two followers driving side by side at about v_max converge
  at 3-4 cm/s and touch in the first 5-13 s (measured: 15 of 600 study runs):
  the paper's B_ij = sigma(k1 (d - delta1/2)) is written for points, and with
  delta1 = 0.4 m it is 0.5 at d = 0.2 m, where two TurtleBot3 bodies touch. Until
  the arrival bit the law is evaluated with delta1 = ``approach_delta1_m`` (0.5 m:
  B_ij = 0.5 at a 5 cm gap between the bodies, its slope k1 = 2 ln((1 - eps) / eps)
  / delta1 with it), then with the scenario's delta1, so that the followers pack as
  tightly around p* as before.

Decentralized: robot i uses its own heading, what it senses (relative
positions, its neighbours' headings), its own clock and, if informed,
p* - p_i and theta*; with ``follower_align`` the followers also receive the
one bit "the informed robot has arrived". Numpy only.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..core import portable as pm
from ..core.kinematics import wrap_angle
from ..errors import ScenarioError, real_number
from .base import Observation, PolicyOutput
from .nf import NavigationFunction

__all__ = ["RobustConfig", "RobustNavigationFunction", "INGREDIENTS"]

INGREDIENTS = ("leader_yield", "leader_clearance", "turn_first", "always_avoid",
               "dipole_side", "leader_final_turn", "leader_pack", "follower_align",
               "body_margin")
"""The boolean options of :class:`RobustConfig`, each one ingredient."""


@dataclass(frozen=True)
class RobustConfig:
    """The ingredients of ``nf_robust`` (booleans) and their constants.

    Attributes:
      leader_yield, leader_clearance, turn_first, always_avoid, dipole_side,
        leader_final_turn, follower_align, body_margin: the ingredients (module docstring).
      approach_delta1_m: with ``body_margin``, the law's delta1 until the arrival bit, m
        (the scenario's afterwards).
      yield_full_m: the informed robot drives at full speed while its longest
        sensed edge is at most this, m (0.75 R for R = 2 m).
      yield_stop_m: it stops when its longest sensed edge reaches this, m (R - 0.15 m).
      clearance_stop_m: it stops when a sensed robot in its path is this close (centres),
        m (two TurtleBot3 bodies of radius 0.1 m touch at 0.2 m).
      clearance_free_m: no slow-down beyond this, m; also the radius within which
        ``turn_first`` lets a follower reverse.
      clearance_width_m: a sensed robot is in the path when its centre is ahead and
        less than this from the line of travel, m (two body radii plus 5 cm).
      k_detour: the informed robot's turn away from a robot in its path when stopped
        by it, rad/s (blended with the law's omega by the clearance ramp; a law's omega
        of at least this magnitude is kept instead).
      final_turn_radius_m: within this distance of p* the informed robot has arrived
        (the arrival bit, latched) and turns to theta*, m.
      k_pack: gain of the informed robot's packing motion, 1/s.
      pack_speed_mps: its speed limit while packing, m/s.
      pack_offset_max_m: it moves at most this far from p* to centre the team, m.
      align_speed_mps: after the arrival bit, a follower aligns when k_v |grad phi_i| is
        below this, m/s.
      settle_s: every follower aligns this long after the arrival bit, s (10 s left
        teams 0.64 m wide across theta* under sensing noise: aligned followers move
        only along theta*).
      k_align: heading-consensus gain, 1/s (omega = k_align wrap(mean - theta)).
    """

    leader_yield: bool = True
    leader_clearance: bool = True
    turn_first: bool = True
    always_avoid: bool = True
    dipole_side: bool = True
    leader_final_turn: bool = True
    leader_pack: bool = True
    follower_align: bool = True
    body_margin: bool = True
    approach_delta1_m: float = 0.5
    yield_full_m: float = 1.5
    yield_stop_m: float = 1.85
    clearance_stop_m: float = 0.25
    clearance_free_m: float = 0.5
    clearance_width_m: float = 0.25
    k_detour: float = 1.5
    final_turn_radius_m: float = 0.03
    align_speed_mps: float = 0.01
    settle_s: float = 30.0
    k_align: float = 2.0
    k_pack: float = 0.5
    pack_speed_mps: float = 0.05
    pack_offset_max_m: float = 0.4

    def check(self, sensing_radius_m: float) -> RobustConfig:
        for name in ("approach_delta1_m", "yield_full_m", "yield_stop_m", "clearance_stop_m",
                     "clearance_free_m", "clearance_width_m", "k_detour",
                     "final_turn_radius_m", "align_speed_mps", "settle_s", "k_align", "k_pack",
                     "pack_speed_mps", "pack_offset_max_m"):
            value = real_number(f"config.{name}", getattr(self, name))
            if not (math.isfinite(value) and value > 0.0):
                raise ScenarioError(f"config.{name}", f"must be a finite number > 0, got {value!r}")
        if not self.yield_full_m < self.yield_stop_m:
            raise ScenarioError("config.yield_stop_m", "must exceed yield_full_m")
        if not self.clearance_stop_m < self.clearance_free_m:
            raise ScenarioError("config.clearance_free_m", "must exceed clearance_stop_m")
        if self.yield_stop_m > sensing_radius_m:
            raise ScenarioError("config.yield_stop_m",
                                f"must be at most R = {sensing_radius_m:g} m")
        return self

    def without(self, *names: str) -> RobustConfig:
        """This configuration with the ingredients ``names`` turned off (an ablation)."""
        for name in names:
            if name not in INGREDIENTS:
                from ..errors import UnknownNameError

                raise UnknownNameError("ingredient", name, INGREDIENTS)
        return dataclasses.replace(self, **{n: False for n in names})


def _ramp(x, lo, hi):
    """0 at or below lo, 1 at or above hi, linear between."""
    return np.clip((x - lo) / (hi - lo), 0.0, 1.0)


def _ahead(view, v, width_m):
    """(N,) distance to the nearest sensed robot in each robot's path, and (N,) the side
    it is on (+1 left of the direction of travel, -1 right; +1 if none).

    The path: the robots whose centre is ahead (in the direction of travel of v,
    along the heading for v = 0) and less than ``width_m`` to either side of the
    line of travel (the corridor the body sweeps, two body radii plus a margin)."""
    th = view.heading
    travel = np.where(v < 0.0, -1.0, 1.0)[:, None] * np.stack([pm.cos(th), pm.sin(th)], axis=1)
    fwd = np.einsum("ikj,ij->ik", view.rel, travel)
    lat = view.rel[..., 1] * travel[:, None, 0] - view.rel[..., 0] * travel[:, None, 1]
    ahead = view.mask & (fwd > 0.0) & (np.abs(lat) < width_m)
    dist = np.where(ahead, pm.hypot(fwd, lat), np.inf)
    if dist.shape[1] == 0:  # nobody sensed by anyone
        return np.full(dist.shape[0], np.inf), np.ones(dist.shape[0])
    k = np.argmin(dist, axis=1)
    side = np.where(np.take_along_axis(lat, k[:, None], axis=1)[:, 0] < 0.0, -1.0, 1.0)
    return dist.min(axis=1), side


def _path_ramp(view, v, cfg):
    """(N,) the clearance ramp of the nearest robot in each robot's path (:func:`_ahead`):
    0 at ``clearance_stop_m``, 1 at ``clearance_free_m`` and with nobody in it; and (N,)
    the side that robot is on."""
    near, side = _ahead(view, v, cfg.clearance_width_m)
    return _ramp(near, cfg.clearance_stop_m, cfg.clearance_free_m), side


def minimax_shift(a, b) -> float:
    """The shift s along a line minimising max_k (a_k - s)^2 + b_k^2: where to move a
    group of points (coordinates a along the line, b across it) so that the farthest
    ends nearest the origin. Exact: the optimum is the minimiser of one parabola or the
    crossing of two (a convex 1-D problem, max of parabolas); (K,) arrays, K >= 1."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    c = a * a + b * b
    cand = [a]
    da = a[:, None] - a[None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        cross = (c[:, None] - c[None, :]) / (2.0 * da)
    cand.append(cross[np.isfinite(cross)])
    s = np.concatenate(cand)
    f = ((a[None, :] - s[:, None]) ** 2 + (b * b)[None, :]).max(axis=1)
    return float(s[np.argmin(f)])


def _pack_speed(view, cfg, rows) -> np.ndarray:
    """(len(rows),) the packing speed along its heading of each robot in ``rows`` (the
    informed robots): move along h so that the farthest of itself and the robots it senses ends
    nearest p* (:func:`minimax_shift`), its own offset from p* capped at
    ``pack_offset_max_m``; v = clip(k_pack x error, +-pack_speed_mps)."""
    th = view.heading
    v = np.zeros(len(rows))
    for r, i in enumerate(rows):
        h = np.array([math.cos(th[i]), math.sin(th[i])])
        own = -view.goal_rel[i, :2]  # p_i - p*
        pts = np.vstack([own[None, :], own[None, :] + view.rel[i][view.mask[i]]])
        a = pts[:, 0] * h[0] + pts[:, 1] * h[1]  # not BLAS: its kernels differ by CPU
        b = pts[:, 1] * h[0] - pts[:, 0] * h[1]
        target = float(np.clip(a[0] - minimax_shift(a, b), -cfg.pack_offset_max_m,
                               cfg.pack_offset_max_m))
        v[r] = float(np.clip(cfg.k_pack * (target - a[0]), -cfg.pack_speed_mps,
                             cfg.pack_speed_mps))
    return v


class RobustNavigationFunction:
    """The paper's law (its functions, gains, limits) with the ingredients of :class:`RobustConfig`.

    Args:
      scenario: the scenario (gains, controller options, informed robots).
      config: the ingredients (default all on).
      compiled: evaluate the law with its compiled twin.
    """

    name = "nf_robust"
    senses_informed = True  # the informed robot senses its neighbours (yield, clearance)

    def __init__(self, scenario, *, config: RobustConfig | None = None, compiled: bool = True):
        params = scenario.control_params()
        self.config = (RobustConfig() if config is None else config).check(
            scenario.constants.sensing_radius_m)
        if self.config.dipole_side:
            params = dataclasses.replace(params, heading_mode="dipole_side")
        self.law = NavigationFunction(scenario, compiled=compiled, params=params)
        self.approach_law = self.law
        if self.config.body_margin:
            nav = dataclasses.replace(params.nav, delta1_m=self.config.approach_delta1_m)
            self.approach_law = NavigationFunction(
                scenario, compiled=compiled, params=dataclasses.replace(params, nav=nav))
        self.team = self.law.team
        self.reset()

    def reset(self) -> None:
        self._arrived_s = None  # when the arrival bit was set (latched)

    def __call__(self, obs: Observation) -> PolicyOutput:
        cfg, team = self.config, self.team
        law = self.law if self._arrived_s is not None else self.approach_law
        informed = team.informed
        out = law.law_output(obs, always_avoid=cfg.always_avoid)
        cmd = out.cmd.copy()
        view = obs.local()
        th = view.heading
        follower = ~informed
        dist = np.linalg.norm(view.rel, axis=-1)
        if cfg.turn_first:
            # not within clearance_free_m of a sensed robot: there reversing is how the
            # law backs away from it (and brakes a body gliding toward it)
            crowded = np.where(view.mask, dist, np.inf).min(axis=1, initial=np.inf) \
                < cfg.clearance_free_m
            gate = np.maximum(pm.cos(out.theta_err), 0.0)
            gate = np.where(crowded, 1.0, gate)
            cmd[follower, 0] *= gate[follower]
        scale = np.ones(team.n)
        if cfg.leader_yield:
            longest = np.where(view.mask, dist, 0.0).max(axis=1, initial=0.0)
            scale *= 1.0 - _ramp(longest, cfg.yield_full_m, cfg.yield_stop_m)
        if cfg.leader_clearance:
            free, side = _path_ramp(view, cmd[:, 0], cfg)
            scale *= free
            # blocked: turn away from the robot in the path (blended with the law's
            # omega by the ramp), so that it leaves the corridor and is passed
            # a law turning at least as fast as the detour keeps its turn: the turn sweeps
            # the corridor anyway, and a detour against it cancels it (measured: ringed by
            # followers, the informed robot drove straight away from p* for 230 s)
            law_w = cmd[:, 1]
            detour = np.where(np.abs(law_w) >= cfg.k_detour, law_w, -cfg.k_detour * side)
            turn = free * law_w + (1.0 - free) * detour
            cmd[informed, 1] = turn[informed]
        cmd[informed, 0] *= scale[informed]
        near = informed & (np.linalg.norm(view.goal_rel[:, :2], axis=1)
                           < cfg.final_turn_radius_m)
        if self._arrived_s is None and near.any():
            self._arrived_s = float(obs.t_s)  # the broadcast bit (latched)
        if cfg.leader_final_turn and self._arrived_s is not None:
            final = informed
            cmd[final, 0] = 0.0
            cmd[final, 1] = law.k_w[final] * view.goal_rel[final, 2]
            if cfg.leader_pack:
                v = np.zeros(team.n)
                v[final] = _pack_speed(view, cfg, np.flatnonzero(final))
                if cfg.leader_clearance:  # forward or in reverse: not into a robot
                    v *= _path_ramp(view, v, cfg)[0]
                cmd[final, 0] = v[final]
        if cfg.follower_align and self._arrived_s is not None and view.nbr_heading is not None:
            nbr = view.in_set  # N_i's slots
            sin_m = np.where(nbr, pm.sin(view.nbr_heading), 0.0).sum(axis=1)
            cos_m = np.where(nbr, pm.cos(view.nbr_heading), 0.0).sum(axis=1)
            has = nbr.any(axis=1) & (pm.hypot(sin_m, cos_m) > 1e-9)
            rest = (law.k_v * np.linalg.norm(out.grad, axis=1) < cfg.align_speed_mps) \
                | (obs.t_s - self._arrived_s >= cfg.settle_s)
            align = follower & has & rest
            target = pm.arctan2(sin_m, cos_m)
            # -k_v grad(phi_i) projected on h_i, slowed to 0 behind a sensed robot in
            # its path (bodies pressed together push each other's headings off)
            free = _path_ramp(view, out.cmd[:, 0], cfg)[0]
            cmd[align, 0] = out.cmd[align, 0] * free[align]
            cmd[align, 1] = cfg.k_align * wrap_angle(target[align] - th[align])
        return PolicyOutput(cmd, out.phi)
