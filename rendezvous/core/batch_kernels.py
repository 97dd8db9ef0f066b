"""Compiled kernels over a leading world axis: B worlds of N robots per call (numba).

The batched ideal-unicycle backend of the vector environments
(:mod:`rendezvous.sim.plants.kinematic_batch`, :mod:`rendezvous.env.kinematic_vector`)
runs one call of each kernel per control step for all worlds. Each kernel is the
twin of numpy code that stays the specification, applied world by world; the
tests (``tests/test_batch_kernels.py``) hold them together:

=============================  ==========================================================
:func:`batch_limit_kernel`     :func:`rendezvous.core.kinematics.limit_commands` (bit for bit)
:func:`batch_unicycle_kernel`  :func:`rendezvous.core.kinematics.unicycle_step` (bit for bit
                               here; ``sin`` / ``cos`` come from libm, numpy may use its own
                               SIMD routines: tested to 1 ulp)
:func:`batch_sense_kernel`     :class:`rendezvous.core.sensing.Sensing` (no measurement
                               faults) + :class:`~rendezvous.core.sensing.AvoidanceSwitch`
                               + :func:`rendezvous.policies.base.local_view` (bit for bit)
:func:`batch_local_law_kernel` :class:`rendezvous.policies.NavigationFunction` on a local
                               view (bit for bit with its compiled law, which
                               agrees with the numpy law to about 1e-13)
:func:`batch_reward_kernel`    :mod:`rendezvous.env.reward` terms and termination (to 1 ulp)
=============================  ==========================================================

Shapes: B worlds, N robots, K observation slots; poses (B, N, 3) x (m), y (m),
theta (rad); commands (B, N, 2) v (m/s), omega (rad/s).
"""

from __future__ import annotations

import math

import numpy as np

from .kernels import control_kernel, limit_kernel, njit

__all__ = ["batch_limit_kernel", "batch_unicycle_kernel", "batch_sense_kernel",
           "batch_local_law_kernel", "batch_reward_kernel", "TERMINATION_CODES"]

TERMINATION_CODES = ("", "edge", "collision", "time_limit")
"""Termination reason by code (0: none, 1: an initial edge reached R, 2: two bodies overlap
while avoidance is on, 3: the time limit)."""


@njit
def batch_limit_kernel(cmd, v_max, omega_max, wheel_max, r, track, out):
    """``limit_commands`` of each world's (N, 2) commands (in ``out``, (B, N, 2)).

    Args: cmd (B, N, 2); v_max, omega_max, wheel_max, r, track (N,) the limits (inf = none).
    """
    for b in range(cmd.shape[0]):
        limit_kernel(cmd[b], v_max, omega_max, wheel_max, r, track, out[b])


_EPS = float(np.finfo(np.float64).eps)


@njit
def _sinc(x):
    # numpy.sinc (2.x) for float64: y = pi x, or eps where that is 0; sin(y) / y
    y = math.pi * x
    if y == 0.0:
        y = _EPS
    return math.sin(y) / y


@njit
def _wrap(a):
    return math.pi - np.mod(math.pi - a, 2.0 * math.pi)


@njit
def batch_unicycle_kernel(pose, cmd, dt, out):
    """The exact unicycle over ``dt`` with (v, omega) held, each world (``unicycle_step``).

    Args: pose (B, N, 3); cmd (B, N, 2); dt (s); out (B, N, 3), written (may be ``pose``).
    """
    for b in range(pose.shape[0]):
        for i in range(pose.shape[1]):
            th = pose[b, i, 2]
            a = cmd[b, i, 1] * dt
            s = _sinc(a / math.pi)
            h = _sinc(a / (2.0 * math.pi))
            c = 0.5 * a * (h * h)
            ds = cmd[b, i, 0] * dt
            ct = math.cos(th)
            st = math.sin(th)
            x = pose[b, i, 0] + ds * (ct * s - st * c)
            y = pose[b, i, 1] + ds * (st * s + ct * c)
            out[b, i, 0] = x
            out[b, i, 1] = y
            out[b, i, 2] = _wrap(th + a)


@njit
def batch_sense_kernel(pose, worlds, radius, hysteresis, informed, tree, use_tree, col_all,
                       goal_x, goal_y, goal_theta, switch_radius, active, avoidance,
                       nbr_idx, nbr_mask, col_mask, rel, mask, in_set, goal_rel):
    """Sense every world in ``worlds``: the hysteresis graph, the switch, the local view.

    Every robot senses (informed rows too, as the environments observe); for the law,
    informed rows are ignored. Robot i senses j when d_ij < R, or d_ij < R + h and it
    sensed j at the last update (``active``). Slots in increasing j; the view keeps
    the K nearest (ties: lower j) of more than K.

    Args:
      pose: (B, N, 3) true poses; worlds: (B,) bool, the worlds to sense now.
      radius, hysteresis: R and h, m. informed: (N,) bool.
      tree: (N, N) bool, tree[i, j]: j is a parent of i (tree topology).
      use_tree: topology == "tree". col_all: collision_scope == "sensed".
      goal_x, goal_y, goal_theta: p* (m), theta* (rad). switch_radius: m (0 = stays on).
      active: (B, N, N) bool hysteresis memory, updated.
      avoidance: (B,) bool avoidance switch, updated (once off, stays off).
      nbr_idx, nbr_mask, col_mask: (B, N, N - 1) the law's neighbour rows (every
        sensed robot, increasing j; padding: index i, masks False), written.
      rel: (B, N, K, 2), mask, in_set: (B, N, K) (float 0/1), goal_rel: (B, N, 3):
        the local view (``LocalView``), written.
    """
    nb, n = pose.shape[0], pose.shape[1]
    k = rel.shape[2]
    m = nbr_idx.shape[2]
    big = radius + hysteresis
    js = np.empty(max(n, 1), dtype=np.int64)
    ds = np.empty(max(n, 1))
    for b in range(nb):
        if not worlds[b]:
            continue
        # the switch reads the true positions of the informed robots
        if avoidance[b] and switch_radius > 0.0:
            inside = True
            for i in range(n):
                if informed[i]:
                    ex = pose[b, i, 0] - goal_x
                    ey = pose[b, i, 1] - goal_y
                    if not math.sqrt(ex * ex + ey * ey) < switch_radius:
                        inside = False
            if inside:
                avoidance[b] = False
        on = avoidance[b]
        for i in range(n):
            cnt = 0
            for j in range(n):
                if j == i:
                    continue
                dx = pose[b, i, 0] - pose[b, j, 0]
                dy = pose[b, i, 1] - pose[b, j, 1]
                d2 = dx * dx + dy * dy
                keep = False
                if d2 < big * big:
                    d = math.sqrt(d2)
                    keep = d < radius or (hysteresis > 0.0 and active[b, i, j])
                active[b, i, j] = keep
                if keep:
                    js[cnt] = j
                    rx = pose[b, j, 0] - pose[b, i, 0]
                    ry = pose[b, j, 1] - pose[b, i, 1]
                    ds[cnt] = math.sqrt(rx * rx + ry * ry)
                    cnt += 1
            # the law's rows: every sensed robot
            for s in range(m):
                nbr_idx[b, i, s] = i
                nbr_mask[b, i, s] = False
                col_mask[b, i, s] = False
            for q in range(cnt):
                j = js[q]
                nbi = (not informed[i]) and ((not use_tree) or tree[i, j])
                nbr_idx[b, i, q] = j
                nbr_mask[b, i, q] = nbi
                col_mask[b, i, q] = (col_all or nbi) and on
            # the view: the K nearest, in increasing j
            for s in range(k):
                rel[b, i, s, 0] = 0.0
                rel[b, i, s, 1] = 0.0
                mask[b, i, s] = 0.0
                in_set[b, i, s] = 0.0
            slot = 0
            for q in range(cnt):
                if cnt > k:
                    rank = 0
                    for p in range(cnt):
                        if ds[p] < ds[q] or (ds[p] == ds[q] and p < q):
                            rank += 1
                    if rank >= k:
                        continue
                j = js[q]
                rel[b, i, slot, 0] = pose[b, j, 0] - pose[b, i, 0]
                rel[b, i, slot, 1] = pose[b, j, 1] - pose[b, i, 1]
                mask[b, i, slot] = 1.0
                if (not informed[i]) and ((not use_tree) or tree[i, j]):
                    in_set[b, i, slot] = 1.0
                slot += 1
            if informed[i]:
                goal_rel[b, i, 0] = goal_x - pose[b, i, 0]
                goal_rel[b, i, 1] = goal_y - pose[b, i, 1]
                goal_rel[b, i, 2] = _wrap(goal_theta - pose[b, i, 2])
            else:
                goal_rel[b, i, 0] = 0.0
                goal_rel[b, i, 1] = 0.0
                goal_rel[b, i, 2] = 0.0


@njit
def batch_local_law_kernel(heading, rel, in_set, col, goal_rel, informed, k_v, k_w, goal_x,
                           goal_y, goal_theta, r_sense, delta1, delta2, alpha, eps_nh, r_work,
                           k1, k2, dipole_side, step_dt, deadband, cmd, phi):
    """The paper's law of each robot on its own local view (``NavigationFunction``).

    A follower's law runs in its own frame, at the origin, with its sensed robots at
    ``rel`` (virtual rows that sense nobody); an informed robot's at p* - ``goal_rel``.
    One :func:`rendezvous.core.kernels.control_kernel` call per world.

    Args:
      heading: (B, N) rad. rel: (B, N, K, 2) m. in_set, col: (B, N, K) bool (slot in N_i;
        slot enters B_ij: already masked by the avoidance bit). goal_rel: (B, N, 3).
      informed: (N,) bool. k_v, k_w: (B, N) gains (per world, e.g. a search over gains).
      goal_x .. deadband: the scalar arguments of ``control_kernel``.
      cmd: (B, N, 2) (v, omega) before any limit, written. phi: (B, N), written.
    """
    nb, n, k = rel.shape[0], rel.shape[1], rel.shape[2]
    rows = n + n * k
    pose = np.zeros((rows, 3))
    inf_v = np.zeros(rows, dtype=np.bool_)
    idx = np.empty((rows, k), dtype=np.intp)
    nm = np.zeros((rows, k), dtype=np.bool_)
    cm = np.zeros((rows, k), dtype=np.bool_)
    kv = np.zeros(rows)
    kw = np.zeros(rows)
    out_cmd = np.empty((rows, 2))
    out_phi = np.empty(rows)
    grad = np.empty((rows, 2))
    td = np.empty(rows)
    te = np.empty(rows)
    tdd = np.empty(rows)
    for r in range(rows):
        for s in range(k):
            idx[r, s] = r
    for i in range(n):
        inf_v[i] = informed[i]
        for s in range(k):
            idx[i, s] = n + i * k + s
    for b in range(nb):
        for i in range(n):
            if informed[i]:
                ox = goal_x - goal_rel[b, i, 0]
                oy = goal_y - goal_rel[b, i, 1]
            else:
                ox = 0.0
                oy = 0.0
            pose[i, 0] = ox
            pose[i, 1] = oy
            pose[i, 2] = heading[b, i]
            kv[i] = k_v[b, i]
            kw[i] = k_w[b, i]
            for s in range(k):
                v = n + i * k + s
                pose[v, 0] = ox + rel[b, i, s, 0]
                pose[v, 1] = oy + rel[b, i, s, 1]
                nm[i, s] = in_set[b, i, s]
                cm[i, s] = col[b, i, s]
        control_kernel(pose, inf_v, idx, nm, cm, kv, kw, goal_x, goal_y, goal_theta, r_sense,
                       delta1, delta2, alpha, eps_nh, r_work, k1, k2, dipole_side, step_dt,
                       deadband, out_cmd, out_phi, grad, td, te, tdd)
        for i in range(n):
            cmd[b, i, 0] = out_cmd[i, 0]
            cmd[b, i, 1] = out_cmd[i, 1]
            phi[b, i] = out_phi[i]


@njit
def batch_reward_kernel(pose, avoidance, edges, informed, radii, goal_x, goal_y, goal_theta,
                        tol, margin, value_at_margin, heading_weight, big_r, m_c, m_s,
                        individual, reward, code):
    """Rewards (B, N) and termination codes (B,) of each world (:mod:`rendezvous.env.reward`).

    Args:
      pose: (B, N, 3) true poses. avoidance: (B,) bool. edges: (B, N, N) bool, the
        initial edges (child, parent). informed: (N,) bool. radii: (N,) body radii, m.
      goal_x, goal_y, goal_theta: p*, theta*. tol: the rendezvous tolerance, m.
      margin: the goal term's margin, m. value_at_margin, heading_weight: RewardConfig.
      big_r: R, m. m_c, m_s: connectivity and collision margins, m.
      individual: each robot its own product (else every robot the team reward).
      reward: (B, N), written. code: (B,) int, :data:`TERMINATION_CODES` (0, 1, 2), written.
    """
    nb, n = pose.shape[0], pose.shape[1]
    scale = 1.0 / value_at_margin - 1.0
    g = np.empty(n)
    hd = np.empty(n)
    lon = np.empty(n)
    gap = np.empty(n)
    for b in range(nb):
        gsum = 0.0
        asum = 0.0
        ninf = 0
        for i in range(n):
            ex = pose[b, i, 0] - goal_x
            ey = pose[b, i, 1] - goal_y
            d = math.sqrt(ex * ex + ey * ey)
            if d <= tol:
                g[i] = 1.0
            else:
                g[i] = 1.0 / (abs((d - tol) / margin) * scale + 1.0)
            gsum += g[i]
            hd[i] = 1.0
            if informed[i]:
                al = (1.0 + math.cos(pose[b, i, 2] - goal_theta)) / 2.0
                asum += al
                ninf += 1
                hd[i] = 1.0 - heading_weight * (1.0 - al)
            lon[i] = 0.0
            gap[i] = np.inf
        longest = 0.0
        clear = np.inf
        for i in range(n):
            for j in range(n):
                if j == i:
                    continue
                dx = pose[b, i, 0] - pose[b, j, 0]
                dy = pose[b, i, 1] - pose[b, j, 1]
                d = math.sqrt(dx * dx + dy * dy)
                if edges[b, i, j]:
                    longest = max(longest, d)
                    lon[i] = max(lon[i], d)
                    lon[j] = max(lon[j], d)
                c = d - (radii[i] + radii[j])
                gap[i] = min(gap[i], c)
                clear = min(clear, c)
        goal = gsum / n
        heading = 1.0 - heading_weight * (1.0 - asum / ninf) if ninf > 0 else np.nan
        connect = min(max((big_r - longest) / m_c, 0.0), 1.0)
        safe = min(max(clear / m_s, 0.0), 1.0) if avoidance[b] else 1.0
        team = goal * heading * connect * safe
        for i in range(n):
            if individual:
                ci = min(max((big_r - lon[i]) / m_c, 0.0), 1.0)
                si = min(max(gap[i] / m_s, 0.0), 1.0) if avoidance[b] else 1.0
                reward[b, i] = g[i] * hd[i] * ci * si
            else:
                reward[b, i] = team
        if longest >= big_r:
            code[b] = 1
        elif avoidance[b] and clear < 0.0:
            code[b] = 2
        else:
            code[b] = 0
