"""Navigation functions of Kan et al. with analytic gradients and Hessians.

Pure numpy, no MuJoCo. Equation labels are the paper's ``\\label{}`` names.

* informed robot, dipolar function (``phi_d``, ``dipolar``, ``eq:B_i0``)::

      phi_d = gamma_d / (gamma_d**alpha + H_d * beta_d) ** (1 / alpha)
      gamma_d = |p - p*|^2,  H_d = eps_nh + ((p - p*) . n_d)^2,
      beta_d = sigma(k1 * (d_i0 - delta1 / 2)),  d_i0 = R_w - |p|

* follower (``phi_f``, ``goal fcn``, ``beta``, ``eq:b_ij``, ``eq:B_ik``)::

      phi_f = gamma_i / (gamma_i**alpha + beta_i) ** (1 / alpha)
      gamma_i = sum_j |p_i - p_j|^2
      beta_i = prod_j b_ij * prod_k B_ik
      b_ij = sigma(k2 * (R - delta2 / 2 - d_ij)),  B_ij = sigma(k1 * (d_ij - delta1 / 2))

with ``sigma`` the logistic function, ``k1 = (2 / delta1) log((1 - eps) / eps)``
and ``k2 = (2 / delta2) log((1 - eps) / eps)``. The barriers are soft: ``b_ij``
is ``eps`` (not 0) at ``d = R`` and ``B_ij`` is ``eps`` at ``d = 0``.

Everything is evaluated in log space with a stable logistic: the exponents reach
+-1000 for R_w = 50 m and the paper's printed expression for db/dd (eq.
``eq:bij_dij``) overflows past about 33 m. Derivatives are with respect to the
robot's own position ``p_i`` only; neighbours are held fixed (the control law
is decentralized). The printed gradient of beta (eq. ``eq:beta_gd``) carries a
factor 2 that does not belong there; the gradients here are derived afresh and
tested against finite differences.

Batched functions take a leading batch axis ``B``. Neighbour sets are dense
masks ``(B, M)`` over padded neighbour arrays ``(B, M, 2)``, so the hot path has
no Python loop over robots.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "NavParams",
    "barrier_gains",
    "log_sigmoid",
    "sigmoid",
    "connectivity_weight",
    "collision_weight",
    "dipolar",
    "follower",
    "dipolar_value",
    "follower_value",
]


@dataclass(frozen=True)
class NavParams:
    """Constants of the navigation functions (paper symbols in brackets).

    Attributes:
      sensing_radius_m: [R] sensing and connectivity radius, m.
      delta1_m: [delta1] collision-region radius, m; 0 < delta1 < R.
      delta2_m: [delta2] escape-ring width, m; 0 < delta2 < R.
      alpha: [alpha] tuning exponent, >= 1 (the Hessian is unbounded at
        consensus for alpha < 1).
      epsilon: [epsilon] sigmoid level at the constraint, 0 < epsilon < 0.5.
      epsilon_nh: [epsilon_nh] dipole regularizer, > 0.
      workspace_radius_m: [R_w] radius of the disk workspace, m.
    """

    sensing_radius_m: float = 2.0
    delta1_m: float = 0.4
    delta2_m: float = 0.4
    alpha: float = 1.2
    epsilon: float = 0.01
    epsilon_nh: float = 0.1
    workspace_radius_m: float = 50.0


def barrier_gains(params: NavParams) -> tuple[float, float]:
    """Logistic slopes ``(k1, k2)`` of B_ij/beta_d and b_ij, in 1/m."""
    lg = math.log((1.0 - params.epsilon) / params.epsilon)  # libm: the same bits on any CPU
    return 2.0 / params.delta1_m * lg, 2.0 / params.delta2_m * lg


def log_sigmoid(z):
    """``log(1 / (1 + exp(-z)))`` without overflow, for any real ``z``."""
    z = np.asarray(z, dtype=float)
    return -(np.maximum(-z, 0.0) + np.log1p(np.exp(-np.abs(z))))


def sigmoid(z):
    """Logistic function ``1 / (1 + exp(-z))`` without overflow."""
    z = np.asarray(z, dtype=float)
    ez = np.exp(-np.abs(z))
    return np.where(z >= 0, 1.0 / (1.0 + ez), ez / (1.0 + ez))


def connectivity_weight(d, params: NavParams):
    """b_ij (eq. ``eq:b_ij``) at distance ``d`` (m); eps at d = R."""
    _, k2 = barrier_gains(params)
    return sigmoid(k2 * (params.sensing_radius_m - 0.5 * params.delta2_m - np.asarray(d)))


def collision_weight(d, params: NavParams):
    """B_ij (eq. ``eq:B_ik``) at distance ``d`` (m); eps at d = 0."""
    k1, _ = barrier_gains(params)
    return sigmoid(k1 * (np.asarray(d) - 0.5 * params.delta1_m))


# ----------------------------------------------------------------------------
# building blocks


def _log_sigmoid_derivs(z):
    """log sigma(z) and its first two derivatives with respect to z."""
    ls = log_sigmoid(z)
    s_pos = sigmoid(z)
    s_neg = sigmoid(-z)
    return ls, s_neg, -s_pos * s_neg


def _distance_derivs(diff):
    """Distance ``|diff|`` (..., ) with unit vector (..., 2) and ``(I - u u^T)/d`` (..., 2, 2).

    At ``d = 0`` the unit vector and the curvature term are set to 0: the
    distance is not differentiable there; every caller multiplies these terms by
    a derivative that is (numerically) zero or documents the singularity.
    """
    d = np.sqrt(np.sum(diff * diff, axis=-1))
    pos = d > 0.0
    d_safe = np.where(pos, d, 1.0)
    u = diff / d_safe[..., None]
    eye = np.eye(2)
    curv = (eye - u[..., :, None] * u[..., None, :]) / d_safe[..., None, None]
    curv = np.where(pos[..., None, None], curv, 0.0)
    return d, u, curv


def _ratio_function(gamma, g_gamma, h_gamma, c, g_c, h_c, alpha):
    """phi = gamma / (gamma**alpha + c)**(1/alpha) with gradient and Hessian.

    Args:
      gamma: (B,) goal function, >= 0.
      g_gamma: (B, 2) its gradient; must satisfy |g_gamma|^2 <= K * gamma.
      h_gamma: (B, 2, 2) its Hessian.
      c: (B,) constraint term (beta, or H_d * beta_d), >= 0.
      g_c, h_c: its gradient (B, 2) and Hessian (B, 2, 2).
      alpha: exponent, >= 1.

    Returns:
      (phi (B,), grad (B, 2), hess (B, 2, 2)).
    """
    pos = gamma > 0.0
    g_safe = np.where(pos, gamma, 1.0)
    ga = np.where(pos, g_safe**alpha, 0.0)  # gamma^alpha
    ga1 = np.where(pos, g_safe ** (alpha - 1.0), 0.0)  # gamma^(alpha-1)
    ga2 = np.where(pos, g_safe ** (alpha - 2.0), 0.0)  # gamma^(alpha-2) (x |grad|^2 -> bounded)
    big_d = ga + c
    dinv = big_d ** (-1.0 / alpha)  # D^(-1/alpha)
    phi = gamma * dinv

    g_d = alpha * ga1[:, None] * g_gamma + g_c
    outer_gg = g_gamma[:, :, None] * g_gamma[:, None, :]
    h_d = (
        alpha * (alpha - 1.0) * ga2[:, None, None] * outer_gg
        + alpha * ga1[:, None, None] * h_gamma
        + h_c
    )
    a1 = dinv  # coefficient of grad gamma
    a2 = gamma * dinv / (alpha * big_d)  # gamma/alpha D^(-1/alpha - 1)
    grad = a1[:, None] * g_gamma - a2[:, None] * g_d

    # d(a1) = -(1/alpha) D^(-1/alpha - 1) g_d ; d(a2) = (dinv/(alpha D)) g_gamma
    #         - gamma (1/alpha)(1/alpha + 1) D^(-1/alpha - 2) g_d
    b = dinv / (alpha * big_d)
    outer_gd_gg = g_d[:, :, None] * g_gamma[:, None, :]  # g_d g_gamma^T
    outer_dd = g_d[:, :, None] * g_d[:, None, :]
    hess = (
        a1[:, None, None] * h_gamma
        - b[:, None, None] * (outer_gd_gg + np.swapaxes(outer_gd_gg, 1, 2))
        + (gamma * b * (1.0 / alpha + 1.0) / big_d)[:, None, None] * outer_dd
        - a2[:, None, None] * h_d
    )
    return phi, grad, hess


# ----------------------------------------------------------------------------
# informed robot


def dipolar(p, goal, theta_goal, params: NavParams):
    """Dipolar navigation function of the informed robot (eq. ``phi_d``).

    Args:
      p: (B, 2) or (2,) robot positions, m.
      goal: (2,) p*, m.
      theta_goal: theta*, rad.
      params: navigation constants.

    Returns:
      (phi, grad, hess) with shapes (B,), (B, 2), (B, 2, 2) (or unbatched
      (), (2,), (2, 2) for an unbatched ``p``); grad in 1/m, hess in 1/m^2.
    """
    p = np.asarray(p, dtype=float)
    single = p.ndim == 1
    p = np.atleast_2d(p)
    k1, _ = barrier_gains(params)
    e = p - np.asarray(goal, dtype=float)[None, :]
    n = np.array([np.cos(theta_goal), np.sin(theta_goal)])
    gamma = np.sum(e * e, axis=1)
    g_gamma = 2.0 * e
    h_gamma = np.broadcast_to(2.0 * np.eye(2), (len(p), 2, 2))

    s = e @ n
    big_h = params.epsilon_nh + s * s
    g_h = 2.0 * s[:, None] * n[None, :]
    h_h = np.broadcast_to(2.0 * np.outer(n, n), (len(p), 2, 2))

    # beta_d = sigma(k1 (R_w - |p| - delta1/2)); d(d_i0)/dp = -p/|p|
    r, u, curv = _distance_derivs(p)
    z = k1 * (params.workspace_radius_m - r - 0.5 * params.delta1_m)
    ls, dls, ddls = _log_sigmoid_derivs(z)
    beta = np.exp(ls)
    # beta' wrt r: beta * dls * (-k1); beta'' wrt r: beta * (dls^2 + ddls) * k1^2
    db_dr = -k1 * beta * dls
    d2b_dr2 = k1 * k1 * beta * (dls * dls + ddls)
    g_beta = db_dr[:, None] * u
    h_beta = d2b_dr2[:, None, None] * (u[:, :, None] * u[:, None, :]) + db_dr[:, None, None] * curv

    c = big_h * beta
    g_c = beta[:, None] * g_h + big_h[:, None] * g_beta
    cross = g_h[:, :, None] * g_beta[:, None, :]
    h_c = (beta[:, None, None] * h_h + big_h[:, None, None] * h_beta
           + cross + np.swapaxes(cross, 1, 2))

    phi, grad, hess = _ratio_function(gamma, g_gamma, h_gamma, c, g_c, h_c, params.alpha)
    if single:
        return phi[0], grad[0], hess[0]
    return phi, grad, hess


def dipolar_value(p, goal, theta_goal, params: NavParams):
    """Value of :func:`dipolar` only, for figures: ``p`` of any shape (..., 2)."""
    p = np.asarray(p, dtype=float)
    flat = p.reshape(-1, 2)
    phi, _, _ = dipolar(flat, goal, theta_goal, params)
    return phi.reshape(p.shape[:-1])


# ----------------------------------------------------------------------------
# followers


def follower(p, nbr, nbr_mask, col_mask, params: NavParams):
    """Follower navigation function (eq. ``phi_f``), batched over robots.

    Args:
      p: (B, 2) own positions, m.
      nbr: (B, M, 2) positions of sensed robots (padded), m.
      nbr_mask: (B, M) bool, robot j is in N_i (enters gamma_i and b_ij).
      col_mask: (B, M) bool, robot j enters the collision term B_ij. All
        False when collision avoidance is off.
      params: navigation constants.

    Returns:
      (phi (B,), grad (B, 2), hess (B, 2, 2)). A robot with an empty N_i gets
      phi = 0 and zero derivatives (it has nothing to follow).
    """
    p = np.asarray(p, dtype=float)
    nbr = np.asarray(nbr, dtype=float)
    nbr_mask = np.asarray(nbr_mask, dtype=bool)
    col_mask = np.asarray(col_mask, dtype=bool)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"p must have shape (B, 2), got {p.shape}")
    bsz = p.shape[0]
    if nbr.ndim != 3 or nbr.shape[0] != bsz or nbr.shape[2] != 2:
        raise ValueError(f"nbr must have shape ({bsz}, M, 2), got {nbr.shape}")
    if nbr_mask.shape != nbr.shape[:2] or col_mask.shape != nbr.shape[:2]:
        raise ValueError(
            f"nbr_mask and col_mask must have shape {nbr.shape[:2]}, "
            f"got {nbr_mask.shape} and {col_mask.shape}"
        )
    k1, k2 = barrier_gains(params)
    diff = p[:, None, :] - nbr  # (B, M, 2)
    diff = np.where((nbr_mask | col_mask)[..., None], diff, 0.0)
    w = nbr_mask.astype(float)
    cnt = w.sum(axis=1)

    gamma = np.sum(w * np.sum(diff * diff, axis=-1), axis=1)
    g_gamma = 2.0 * np.sum(w[..., None] * diff, axis=1)
    h_gamma = 2.0 * cnt[:, None, None] * np.eye(2)[None]

    d, u, curv = _distance_derivs(diff)
    uu = u[..., :, None] * u[..., None, :]

    # log b_ij: z = k2 (R - delta2/2 - d), dz/dd = -k2
    lb, dlb, ddlb = _log_sigmoid_derivs(k2 * (params.sensing_radius_m - 0.5 * params.delta2_m - d))
    lb_d = -k2 * dlb
    lb_dd = k2 * k2 * ddlb
    # log B_ij: z = k1 (d - delta1/2), dz/dd = k1
    lc, dlc, ddlc = _log_sigmoid_derivs(k1 * (d - 0.5 * params.delta1_m))
    lc_d = k1 * dlc
    lc_dd = k1 * k1 * ddlc

    wc = col_mask.astype(float)
    lsum = w * lb + wc * lc  # (B, M)
    ld = w * lb_d + wc * lc_d
    ldd = w * lb_dd + wc * lc_dd
    log_beta = lsum.sum(axis=1)
    g_lbeta = np.sum(ld[..., None] * u, axis=1)
    h_lbeta = np.sum(ldd[..., None, None] * uu + ld[..., None, None] * curv, axis=1)
    beta = np.exp(log_beta)
    g_beta = beta[:, None] * g_lbeta
    h_beta = beta[:, None, None] * (h_lbeta + g_lbeta[:, :, None] * g_lbeta[:, None, :])

    phi, grad, hess = _ratio_function(gamma, g_gamma, h_gamma, beta, g_beta, h_beta, params.alpha)
    empty = cnt == 0
    if np.any(empty):
        phi = np.where(empty, 0.0, phi)
        grad = np.where(empty[:, None], 0.0, grad)
        hess = np.where(empty[:, None, None], 0.0, hess)
    return phi, grad, hess


def follower_value(p, nbr, nbr_mask, col_mask, params: NavParams):
    """Value of :func:`follower` only (same arguments)."""
    return follower(p, nbr, nbr_mask, col_mask, params)[0]
