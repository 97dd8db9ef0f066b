"""The control law of Kan et al. (eqs ``theta_d``, ``error``, ``v_linear``,
``v_angular``, ``thetad_dot``). Pure numpy.

Two entry points that agree to 1e-12:

* :func:`control_local` — one robot, given only what that robot measures: its
  own heading, the relative positions of the robots it senses, whether it is
  informed (then also its own position and the goal), and whether collision
  avoidance is on.
* :func:`control_batch` — all N robots at once, vectorized (no Python loop over
  robots), from padded neighbour index arrays. ``compiled=True`` runs its compiled
  twin (:func:`rendezvous.core.kernels.control_kernel`, agrees to about 1e-13); the
  closed loop uses that, this numpy code is the reference.

Heading modes (``heading_mode``):

* ``"paper"`` (default): theta_d = atan2(-dphi/dy, -dphi/dx) for every robot,
  as printed.
* ``"dipole_side"``: a documented variant for the informed robot only, after
  Tanner and Loizou: on the side of the dipole line where approaching along
  -grad(phi) would arrive facing theta* + pi, the robot drives backwards
  (theta_d is the direction of +grad(phi) and v changes sign), so it arrives
  facing theta* from both sides. The path (p_dot = -k_v grad(phi)) is the same.

Sampled-data gain cap (``step_dt_s``, off by default = the law as printed): the
paper's law is continuous-time; held over a control period dt it overshoots
wherever k_v c dt > 2, c = h^T (grad^2 phi) h the curvature of phi along the
heading h (at p*, c = 13.6 1/m^2 for the paper's constants, so k_v = 60 needs
dt < 2.5 ms). With ``step_dt_s = dt`` the gain is capped at
k_v / max(1, k_v c dt) in v and in theta_d_dot alike, so no period steps past the
minimum of phi along the heading. Far from p* (c tiny) nothing changes.

Goal deadband (``goal_deadband_m``, 0 by default = as printed): theta_d is
undefined at p* (the paper sets theta_d := theta there). A sampled robot can
land within micrometres of p*, where the direction of grad(phi) is noise, and
then turns on the spot chasing it. Within the deadband an informed robot treats
grad(phi) as 0, which is the paper's own rule at p* widened to a small disk.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .kinematics import wrap_angle
from .navigation import NavParams, dipolar, follower

__all__ = ["ControlParams", "ControlOutput", "HEADING_MODES", "control_batch", "control_local",
           "batch_law", "law_kernel_constants"]

HEADING_MODES = ("paper", "dipole_side")


@dataclass(frozen=True)
class ControlParams:
    """What every robot's controller is configured with.

    Attributes:
      nav: navigation-function constants.
      goal_xy: p* (m), known to informed robots only.
      goal_theta_rad: theta* (rad), known to informed robots only.
      heading_mode: ``"paper"`` or ``"dipole_side"`` (see module docstring).
      step_dt_s: control period for the sampled-data gain cap, s; None = off.
      goal_deadband_m: radius around p* where informed robots stop, m; 0 = off.
    """

    nav: NavParams = NavParams()
    goal_xy: tuple[float, float] = (0.0, 0.0)
    goal_theta_rad: float = 0.0
    heading_mode: Literal["paper", "dipole_side"] = "paper"
    step_dt_s: float | None = None
    goal_deadband_m: float = 0.0

    def __post_init__(self):
        if self.heading_mode not in HEADING_MODES:
            from ..errors import UnknownNameError

            raise UnknownNameError("heading_mode", self.heading_mode, HEADING_MODES)


@dataclass(frozen=True)
class ControlOutput:
    """Output of the law for N robots (shapes (N,) unless noted).

    Attributes:
      cmd: (N, 2) v (m/s), omega (rad/s), before any limit.
      phi: navigation-function value.
      grad: (N, 2) its gradient, 1/m.
      theta_d: desired heading, rad.
      theta_err: wrapped heading error theta - theta_d, rad.
      theta_d_dot: feed-forward term, rad/s.
    """

    cmd: np.ndarray
    phi: np.ndarray
    grad: np.ndarray
    theta_d: np.ndarray
    theta_err: np.ndarray
    theta_d_dot: np.ndarray


def _law(theta, grad, hess, k_v, k_w, sign, step_dt_s=None):
    """Eqs theta_d .. thetad_dot for stacked robots; ``sign`` = +1 or -1 (dipole side)."""
    gnorm = np.sqrt(np.sum(grad * grad, axis=1))
    h = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    if step_dt_s is not None:
        curv = np.einsum("bi,bij,bj->b", h, hess, h)
        k_v = k_v / np.maximum(1.0, k_v * np.maximum(curv, 0.0) * step_dt_s)
    zero = gnorm == 0.0
    theta_d = np.arctan2(-sign * grad[:, 1], -sign * grad[:, 0])
    theta_d = np.where(zero, theta, theta_d)  # DESIGN: where grad phi = 0, theta_d := theta
    err = wrap_angle(theta - theta_d)
    cos_e = np.cos(err)
    v = sign * k_v * gnorm * cos_e
    a = np.stack([np.sin(theta_d), -np.cos(theta_d)], axis=1)
    quad = np.einsum("bi,bij,bj->b", a, hess, h)
    theta_d_dot = np.where(zero, 0.0, k_v * cos_e * quad)
    omega = -k_w * err + theta_d_dot
    return np.stack([v, omega], axis=1), theta_d, err, theta_d_dot


def _deadband(p, grad, hess, params: ControlParams):
    if params.goal_deadband_m <= 0.0:
        return grad, hess
    near = np.linalg.norm(p - np.asarray(params.goal_xy)[None, :], axis=1) < params.goal_deadband_m
    return np.where(near[:, None], 0.0, grad), np.where(near[:, None, None], 0.0, hess)


def _dipole_sign(p, params: ControlParams):
    """+1 where approaching along -grad(phi) arrives facing theta*; -1 on the other side."""
    if params.heading_mode == "paper":
        return np.ones(len(p))
    n = np.array([np.cos(params.goal_theta_rad), np.sin(params.goal_theta_rad)])
    s = (p - np.asarray(params.goal_xy)[None, :]) @ n
    return np.where(s > 0.0, -1.0, 1.0)


def control_batch(
    pose,
    *,
    informed,
    nbr_idx,
    nbr_mask,
    col_mask,
    k_v,
    k_w,
    params: ControlParams,
    compiled: bool = False,
) -> ControlOutput:
    """The law for all N robots at once.

    Args:
      pose: (N, 3) x (m), y (m), theta (rad).
      informed: (N,) bool.
      nbr_idx: (N, M) int indices of sensed robots (padding: any valid index).
      nbr_mask: (N, M) bool, entry is in N_i (gamma_i and b_ij).
      col_mask: (N, M) bool, entry enters B_ij (all False when avoidance is off).
      k_v: (N,) linear gains. k_w: (N,) angular gains.
      params: controller configuration.
      compiled: run the compiled twin (:func:`rendezvous.core.kernels.control_kernel`)
        instead of this numpy reference; same outputs to about 1e-13 relative.

    Returns:
      ControlOutput for the N robots; informed robots ignore their neighbours.
    """
    pose = np.asarray(pose, dtype=float)
    n = pose.shape[0]
    if pose.shape != (n, 3):
        raise ValueError(f"pose must have shape (N, 3), got {pose.shape}")
    informed = np.asarray(informed, dtype=bool)
    nbr_idx = np.asarray(nbr_idx, dtype=np.intp)
    if nbr_idx.ndim != 2 or nbr_idx.shape[0] != n:
        raise ValueError(f"nbr_idx must have shape ({n}, M), got {nbr_idx.shape}")
    k_v = np.broadcast_to(np.asarray(k_v, dtype=float), (n,))
    k_w = np.broadcast_to(np.asarray(k_w, dtype=float), (n,))
    if compiled:
        return _control_compiled(pose, informed, nbr_idx, nbr_mask, col_mask, k_v, k_w, params)
    p = pose[:, :2]
    theta = pose[:, 2]

    phi = np.zeros(n)
    grad = np.zeros((n, 2))
    hess = np.zeros((n, 2, 2))
    sign = np.ones(n)
    li = np.flatnonzero(informed)
    fi = np.flatnonzero(~informed)
    if li.size:
        phi[li], grad[li], hess[li] = dipolar(
            p[li], params.goal_xy, params.goal_theta_rad, params.nav
        )
        grad[li], hess[li] = _deadband(p[li], grad[li], hess[li], params)
        sign[li] = _dipole_sign(p[li], params)
    if fi.size:
        nbr = p[nbr_idx[fi]]
        phi[fi], grad[fi], hess[fi] = follower(
            p[fi], nbr, nbr_mask[fi], col_mask[fi], params.nav
        )
    cmd, theta_d, err, tdd = _law(theta, grad, hess, k_v, k_w, sign, params.step_dt_s)
    return ControlOutput(cmd, phi, grad, theta_d, err, tdd)


@functools.lru_cache(maxsize=64)
def _kernel_constants(params: ControlParams) -> tuple:
    """The scalar arguments of rendezvous.core.kernels.control_kernel for ``params``."""
    from .navigation import barrier_gains

    nav = params.nav
    k1, k2 = barrier_gains(nav)
    return (float(params.goal_xy[0]), float(params.goal_xy[1]), float(params.goal_theta_rad),
            float(nav.sensing_radius_m), float(nav.delta1_m), float(nav.delta2_m),
            float(nav.alpha), float(nav.epsilon_nh), float(nav.workspace_radius_m), float(k1),
            float(k2), params.heading_mode == "dipole_side",
            -1.0 if params.step_dt_s is None else float(params.step_dt_s),
            float(params.goal_deadband_m))


def law_kernel_constants(params: ControlParams) -> tuple:
    """The 14 scalar arguments of :func:`rendezvous.core.kernels.control_kernel` after the
    gains, for ``params`` (what :func:`batch_law` binds)."""
    return _kernel_constants(params)


def _control_compiled(pose, informed, nbr_idx, nbr_mask, col_mask, k_v, k_w,
                      params: ControlParams) -> ControlOutput:
    n = pose.shape[0]
    nbr_mask = np.ascontiguousarray(nbr_mask, dtype=bool)
    col_mask = np.ascontiguousarray(col_mask, dtype=bool)
    if nbr_mask.shape != nbr_idx.shape or col_mask.shape != nbr_idx.shape:
        raise ValueError(f"nbr_mask and col_mask must have shape {nbr_idx.shape}, "
                         f"got {nbr_mask.shape} and {col_mask.shape}")
    if nbr_idx.size and (nbr_idx.min() < 0 or nbr_idx.max() >= n):
        raise ValueError(f"nbr_idx must hold indices in [0, {n - 1}]")
    return _run_kernel(np.ascontiguousarray(pose), np.ascontiguousarray(informed), nbr_idx,
                       nbr_mask, col_mask, np.ascontiguousarray(k_v), np.ascontiguousarray(k_w),
                       _kernel_constants(params))


def _run_kernel(pose, informed, nbr_idx, nbr_mask, col_mask, k_v, k_w,
                consts: tuple) -> ControlOutput:
    """Call rendezvous.core.kernels.control_kernel (inputs contiguous, shapes checked)."""
    from .kernels import control_kernel

    n = pose.shape[0]
    out = np.empty((4, n))
    cmd = np.empty((n, 2))
    grad = np.empty((n, 2))
    control_kernel(pose, informed, np.ascontiguousarray(nbr_idx),
                   np.ascontiguousarray(nbr_mask), np.ascontiguousarray(col_mask), k_v, k_w,
                   *consts, cmd, out[0], grad, out[1], out[2], out[3])
    return ControlOutput(cmd, out[0], grad, out[1], out[2], out[3])


def batch_law(params: ControlParams, *, informed, k_v, k_w, compiled: bool = False):
    """:func:`control_batch` with the team's fixed arguments bound, for a closed loop.

    Args:
      params: controller configuration.
      informed: (N,) bool. k_v, k_w: (N,) gains.
      compiled: bind the compiled twin (checked once here, not per call).

    Returns:
      ``law(pose, nbr_idx, nbr_mask, col_mask) -> ControlOutput`` (shapes as in
      :func:`control_batch`).
    """
    informed = np.ascontiguousarray(informed, dtype=bool)
    n = informed.shape[0]
    k_v = np.ascontiguousarray(np.broadcast_to(np.asarray(k_v, dtype=float), (n,)))
    k_w = np.ascontiguousarray(np.broadcast_to(np.asarray(k_w, dtype=float), (n,)))
    if not compiled:
        def law(pose, nbr_idx, nbr_mask, col_mask) -> ControlOutput:
            return control_batch(pose, informed=informed, nbr_idx=nbr_idx, nbr_mask=nbr_mask,
                                 col_mask=col_mask, k_v=k_v, k_w=k_w, params=params)

        return law
    consts = _kernel_constants(params)

    def law(pose, nbr_idx, nbr_mask, col_mask) -> ControlOutput:
        pose = np.ascontiguousarray(pose, dtype=float)
        if pose.shape != (n, 3) or nbr_idx.shape[0] != n or nbr_mask.shape != nbr_idx.shape \
                or col_mask.shape != nbr_idx.shape:
            raise ValueError(f"pose must have shape ({n}, 3) and nbr_idx, nbr_mask, col_mask "
                             f"({n}, M); got {pose.shape}, {nbr_idx.shape}, {nbr_mask.shape}, "
                             f"{col_mask.shape}")
        return _run_kernel(pose, informed, nbr_idx, nbr_mask, col_mask, k_v, k_w, consts)

    return law


def control_local(
    *,
    heading,
    informed: bool,
    rel_positions=None,
    in_neighbour_set=None,
    in_collision_set=None,
    position=None,
    k_v: float,
    k_w: float,
    params: ControlParams,
) -> ControlOutput:
    """The law for one robot from its local measurements only.

    Args:
      heading: own absolute heading theta_i, rad.
      informed: whether this robot knows p* and theta*.
      rel_positions: (M, 2) positions of the sensed robots relative to this one,
        p_j - p_i, m (followers).
      in_neighbour_set: (M,) bool, entry is in N_i.
      in_collision_set: (M,) bool, entry enters B_ij (all False when avoidance
        is off).
      position: (2,) own absolute position, m (informed robots only).
      k_v, k_w: this robot's gains.
      params: controller configuration.

    Returns:
      ControlOutput with N = 1.
    """
    theta = np.array([float(heading)])
    kv = np.array([float(k_v)])
    kw = np.array([float(k_w)])
    if informed:
        if position is None:
            raise ValueError("an informed robot needs its own position")
        p = np.asarray(position, dtype=float).reshape(1, 2)
        phi, grad, hess = dipolar(p, params.goal_xy, params.goal_theta_rad, params.nav)
        grad, hess = _deadband(p, grad, hess, params)
        sign = _dipole_sign(p, params)
    else:
        rel = np.zeros((0, 2)) if rel_positions is None else np.asarray(rel_positions, float)
        m = rel.shape[0]
        nm = np.ones(m, bool) if in_neighbour_set is None else np.asarray(in_neighbour_set, bool)
        cm = np.zeros(m, bool) if in_collision_set is None else np.asarray(in_collision_set, bool)
        phi, grad, hess = follower(
            np.zeros((1, 2)), rel.reshape(1, m, 2), nm.reshape(1, m), cm.reshape(1, m), params.nav
        )
        sign = np.ones(1)
    cmd, theta_d, err, tdd = _law(theta, grad, hess, kv, kw, sign, params.step_dt_s)
    return ControlOutput(cmd, phi, grad, theta_d, err, tdd)
