"""Compiled kernels over a leading world axis: B worlds of N robots per call (numba).

The batched ideal-unicycle backend of the vector environments
(:mod:`rendezvous.sim.plants.kinematic_batch`, :mod:`rendezvous.env.kinematic_vector`)
runs each kernel once per control step over the worlds. Every kernel steps the
worlds ``[lo, hi)`` it is given and releases the GIL, so chunks of worlds run on
several threads (:class:`rendezvous.core.parallel.WorldPool`); a world's result
depends on that world's inputs only. Each kernel is the twin of numpy code that
stays the specification, applied world by world; the tests
(``tests/test_batch_kernels.py``) hold them together:

=============================  ==========================================================
:func:`batch_limit_kernel`     :func:`rendezvous.core.kinematics.limit_commands` (bit for bit)
:func:`batch_wheel_kernel`     the ideal wheel speeds of a command, (v -+ omega L / 2) / r
:func:`batch_action_kernel`    ``KinematicVectorEnv.commands_to_actions`` (bit for bit)
:func:`batch_unicycle_kernel`  :func:`rendezvous.core.kinematics.unicycle_step` (bit for bit
                               here; ``sin`` / ``cos`` come from libm, numpy may use its own
                               SIMD routines: tested to 1 ulp)
:func:`batch_local_law_kernel` :class:`rendezvous.policies.NavigationFunction` on a local
                               view (bit for bit with its compiled law, which
                               agrees with the numpy law to about 1e-13)
:func:`batch_consensus_kernel` :class:`rendezvous.policies.Consensus` on a local view
                               (bit for bit)
:func:`batch_reward_kernel`    :mod:`rendezvous.env.reward` terms and termination (to 1 ulp)
=============================  ==========================================================

Sensing (delay, noise, dropout, hysteresis, the switch, the local view) and the
actuation delay: :mod:`rendezvous.core.batch_sensing`.

Shapes: B worlds, N robots, K observation slots; poses (B, N, 3) x (m), y (m),
theta (rad); commands (B, N, 2) v (m/s), omega (rad/s).
"""

from __future__ import annotations

import math

import numpy as np

from .kernels import clip_value, control_rows, control_scratch, limit_kernel, njit, wrap_kernel

__all__ = ["batch_limit_kernel", "batch_wheel_kernel", "batch_action_kernel",
           "batch_unicycle_kernel", "batch_local_law_kernel", "batch_consensus_kernel",
           "batch_reward_kernel", "TERMINATION_CODES", "ACTION_MODES", "wrap_kernel",
           "neighbour_row_buffers", "LAW_BLOCK"]

TERMINATION_CODES = ("", "edge", "collision", "time_limit")
"""Termination reason by code (0: none, 1: an initial edge reached R, 2: two bodies overlap
while avoidance is on, 3: the time limit)."""


@njit(nogil=True)
def batch_limit_kernel(lo, hi, cmd, v_max, omega_max, wheel_max, r, track, tol, out):
    """``limit_commands`` of each world's (N, 2) commands, worlds [lo, hi) (in ``out``).

    Args:
      lo, hi: the worlds of this call. cmd: (B, N, 2) v (m/s), omega (rad/s).
      v_max, omega_max, wheel_max, r, track: (N,) the limits (inf = none).
      tol: a command whose limited value is within ``tol`` x |command| of it passes as
        it is (limiting is not idempotent in the last bit); < 0: off.
      out: (B, N, 2), written.
    """
    n = cmd.shape[1]
    for b in range(lo, hi):
        limit_kernel(cmd[b], v_max, omega_max, wheel_max, r, track, out[b])
        if tol >= 0.0:
            for i in range(n):
                for k in range(2):
                    if abs(out[b, i, k] - cmd[b, i, k]) <= tol * abs(cmd[b, i, k]):
                        out[b, i, k] = cmd[b, i, k]


@njit(nogil=True)
def batch_wheel_kernel(lo, hi, cmd, r, track, out):
    """The ideal wheel speeds (v -+ omega L / 2) / r of (B, N, 2) commands, worlds [lo, hi).

    Args: cmd (B, N, 2) v (m/s), omega (rad/s); r, track (N,) m; out (B, N, 2)
    [left, right] rad/s, written.
    """
    for b in range(lo, hi):
        for i in range(cmd.shape[1]):
            half = 0.5 * track[i] * cmd[b, i, 1]
            out[b, i, 0] = (cmd[b, i, 0] - half) / r[i]
            out[b, i, 1] = (cmd[b, i, 0] + half) / r[i]


ACTION_MODES = ("command", "unicycle", "wheels")
"""The action modes of :func:`batch_action_kernel` by code (the vector envs' ``action``)."""


@njit(nogil=True)
def batch_action_kernel(lo, hi, cmd, mode, scale, r, track, wheel_max, low, high, out):
    """The actions of (v, omega) commands, worlds [lo, hi): the kinematic vector env's
    ``commands_to_actions`` (its numpy, bit for bit), clipped to the box.

    Args:
      cmd: (B, N, 2) v (m/s), omega (rad/s). mode: 0, 1, 2 (:data:`ACTION_MODES`):
        ``"command"`` the commands; ``"unicycle"`` the commands / ``scale`` (N, 2)
        (v_max, omega_max); ``"wheels"`` the ideal wheel speeds (v -+ (omega / 2) L) / r
        over ``wheel_max`` (N,), rad/s. r, track: (N,) m. low, high: (N, 2) the action
        box. out: (B, N, 2), written.
    """
    for b in range(lo, hi):
        for i in range(cmd.shape[1]):
            v = cmd[b, i, 0]
            w = cmd[b, i, 1]
            if mode == 1:
                a0 = v / scale[i, 0]
                a1 = w / scale[i, 1]
            elif mode == 2:
                half = 0.5 * w * track[i]
                a0 = (v - half) / r[i] / wheel_max[i]
                a1 = (v + half) / r[i] / wheel_max[i]
            else:
                a0 = v
                a1 = w
            out[b, i, 0] = clip_value(a0, low[i, 0], high[i, 0])
            out[b, i, 1] = clip_value(a1, low[i, 1], high[i, 1])


_EPS = float(np.finfo(np.float64).eps)


@njit
def _sinc(x):
    # numpy.sinc (2.x) for float64: y = pi x, or eps where that is 0; sin(y) / y
    y = math.pi * x
    if y == 0.0:
        y = _EPS
    return math.sin(y) / y


@njit(nogil=True)
def batch_unicycle_kernel(lo, hi, pose, cmd, dt, out, finite):
    """The exact unicycle over ``dt`` with (v, omega) held, worlds [lo, hi) (``unicycle_step``).

    Args: pose (B, N, 3); cmd (B, N, 2); dt (s); out (B, N, 3), written (may be
    ``pose``); finite (B,) bool: whether world b's new pose is finite, written.
    """
    for b in range(lo, hi):
        ok = True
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
            out[b, i, 2] = wrap_kernel(th + a)
            ok = ok and math.isfinite(x) and math.isfinite(y) and math.isfinite(out[b, i, 2])
        finite[b] = ok


@njit
def neighbour_row_buffers(n, k, informed, worlds=1):
    """The law's inputs in :func:`rendezvous.policies.base.neighbour_rows`' layout, for
    ``worlds`` W worlds side by side: the W N robots' rows (row w N + i: world w's robot
    i), then K virtual rows per robot (row W N + (w N + i) K + s: its slot s) that only
    that robot's neighbour list points at and that sense nobody. With W = 1 this is one
    world's layout: N rows, then row N + i K + s.

    Returns:
      pose (W (N + N K), 3) zeros; informed (W (N + N K),) bool (the robots' flags, then
      False); nbr_idx (W (N + N K), K) (a robot: its virtual rows; virtual rows:
      themselves); nbr_mask, col_mask (W (N + N K), K) False; k_v, k_w (W (N + N K),)
      zeros: the caller fills the robots' rows, the virtual rows' positions and the masks.
    """
    robots = worlds * n
    rows = robots + robots * k
    pose = np.zeros((rows, 3))
    inf = np.zeros(rows, dtype=np.bool_)
    idx = np.empty((rows, k), dtype=np.intp)
    for r in range(rows):
        for s in range(k):
            idx[r, s] = r
    for r in range(robots):
        inf[r] = informed[r % n]
        for s in range(k):
            idx[r, s] = robots + r * k + s
    return (pose, inf, idx, np.zeros((rows, k), dtype=np.bool_),
            np.zeros((rows, k), dtype=np.bool_), np.zeros(rows), np.zeros(rows))


LAW_BLOCK = 64
"""Worlds of one :func:`rendezvous.core.kernels.control_rows` call in
:func:`batch_local_law_kernel` (a call's fixed cost, its arrays' reference counts, is
paid once for them)."""


@njit(nogil=True)
def batch_local_law_kernel(lo, hi, heading, rel, in_set, col, goal_rel, informed, k_v, k_w,
                           goal_x, goal_y, goal_theta, r_sense, delta1, delta2, alpha, eps_nh,
                           r_work, k1, k2, dipole_side, step_dt, deadband, cmd, phi):
    """The paper's law of each robot on its own local view (``NavigationFunction``).

    A follower's law runs in its own frame, at the origin, with its sensed robots at
    ``rel`` (virtual rows that sense nobody); an informed robot's at p* - ``goal_rel``.
    One :func:`rendezvous.core.kernels.control_rows` call per :data:`LAW_BLOCK` worlds,
    side by side in :func:`neighbour_row_buffers`' layout (``control_kernel``'s law:
    each row's result depends on its own row and its neighbours' only, so on its world
    only).

    Args:
      lo, hi: the worlds of this call.
      heading: (B, N) rad. rel: (B, N, K, 2) m. in_set, col: (B, N, K) bool (slot in N_i;
        slot enters B_ij: already masked by the avoidance bit). goal_rel: (B, N, 3).
      informed: (N,) bool. k_v, k_w: (B, N) gains (per world, e.g. a search over gains).
      goal_x .. deadband: the scalar arguments of ``control_kernel``.
      cmd: (B, N, 2) (v, omega) before any limit, written. phi: (B, N), written.
    """
    n, k = rel.shape[1], rel.shape[2]
    w_max = max(1, min(LAW_BLOCK, hi - lo))
    robots = w_max * n
    pose, inf_v, idx, nm, cm, kv, kw = neighbour_row_buffers(n, k, informed, w_max)
    out_cmd = np.empty((robots, 2))  # the law of the robots' rows (the others are neighbours)
    out_phi = np.empty(robots)
    grad = np.empty((robots, 2))
    td = np.empty(robots)
    te = np.empty(robots)
    tdd = np.empty(robots)
    gg, hg, gc, hc, g, hs = control_scratch()  # once, not once a call (control_rows)
    for b0 in range(lo, hi, w_max):
        b1 = min(b0 + w_max, hi)
        for b in range(b0, b1):
            for i in range(n):
                r = (b - b0) * n + i
                if informed[i]:
                    ox = goal_x - goal_rel[b, i, 0]
                    oy = goal_y - goal_rel[b, i, 1]
                else:
                    ox = 0.0
                    oy = 0.0
                pose[r, 0] = ox
                pose[r, 1] = oy
                pose[r, 2] = heading[b, i]
                kv[r] = k_v[b, i]
                kw[r] = k_w[b, i]
                for s in range(k):
                    v = robots + r * k + s
                    pose[v, 0] = ox + rel[b, i, s, 0]
                    pose[v, 1] = oy + rel[b, i, s, 1]
                    nm[r, s] = in_set[b, i, s]
                    cm[r, s] = col[b, i, s]
        m = (b1 - b0) * n  # the rows of the block's robots (the first ones)
        control_rows(pose, inf_v, idx, nm, cm, kv, kw, goal_x, goal_y, goal_theta, r_sense,
                     delta1, delta2, alpha, eps_nh, r_work, k1, k2, dipole_side, step_dt,
                     deadband, out_cmd[:m], out_phi[:m], grad[:m], td[:m], te[:m], tdd[:m],
                     gg, hg, gc, hc, g, hs)
        for b in range(b0, b1):
            for i in range(n):
                r = (b - b0) * n + i
                cmd[b, i, 0] = out_cmd[r, 0]
                cmd[b, i, 1] = out_cmd[r, 1]
                phi[b, i] = out_phi[r]


@njit(nogil=True)
def batch_consensus_kernel(lo, hi, heading, rel, mask, goal_rel, informed, k_v, k_w, stop, cmd):
    """The consensus baseline of each robot on its own local view, worlds [lo, hi)
    (:class:`rendezvous.policies.Consensus`).

    Informed i goes to p* (``goal_rel``); follower i to the mean of the offsets it senses
    (it stays put when it senses none); then the go-to-point law v = k_v |e| cos(alpha),
    omega = k_w alpha, alpha = wrap(atan2(e) - theta_i), zero within ``stop`` of the target.

    Args:
      heading: (B, N) rad. rel: (B, N, K, 2) m. mask: (B, N, K) (0/1). goal_rel: (B, N, 3).
      informed: (N,) bool. k_v, k_w: gains, 1/s. stop: m.
      cmd: (B, N, 2) (v, omega) before any limit, written.
    """
    n, k = rel.shape[1], rel.shape[2]
    for b in range(lo, hi):
        for i in range(n):
            cnt = 0.0
            ex = 0.0
            ey = 0.0
            for s in range(k):
                cnt += mask[b, i, s]
                ex += mask[b, i, s] * rel[b, i, s, 0]
                ey += mask[b, i, s] * rel[b, i, s, 1]
            if informed[i]:
                ex = goal_rel[b, i, 0]
                ey = goal_rel[b, i, 1]
            else:
                ex = ex / max(cnt, 1.0)
                ey = ey / max(cnt, 1.0)
            dist = math.sqrt(ex * ex + ey * ey)
            alpha = wrap_kernel(math.atan2(ey, ex) - heading[b, i])
            if dist > stop and (informed[i] or cnt > 0.0):
                cmd[b, i, 0] = k_v * dist * math.cos(alpha)
                cmd[b, i, 1] = k_w * alpha
            else:
                cmd[b, i, 0] = 0.0
                cmd[b, i, 1] = 0.0


@njit(nogil=True)
def batch_reward_kernel(lo, hi, pose, avoidance, edges, informed, radii, goal_x, goal_y,
                        goal_theta, tol, margin, value_at_margin, heading_weight, big_r, m_c,
                        m_s, individual, reward, code):
    """Rewards (B, N) and termination codes (B,) of worlds [lo, hi) (:mod:`rendezvous.env.reward`).

    Args:
      lo, hi: the worlds of this call.
      pose: (B, N, 3) true poses. avoidance: (B,) bool. edges: (B, N, N) bool, the
        initial edges (child, parent). informed: (N,) bool. radii: (N,) body radii, m.
      goal_x, goal_y, goal_theta: p*, theta*. tol: the rendezvous tolerance, m.
      margin: the goal term's margin, m. value_at_margin, heading_weight: RewardConfig.
      big_r: R, m. m_c, m_s: connectivity and collision margins, m.
      individual: each robot its own product (else every robot the team reward).
      reward: (B, N), written. code: (B,) int, :data:`TERMINATION_CODES` (0, 1, 2), written.
    """
    n = pose.shape[1]
    g = np.empty(n)
    hd = np.empty(n)
    lon = np.empty(n)
    gap = np.empty(n)
    scale = 1.0 / value_at_margin - 1.0
    equal = True  # one body radius: the smallest gap is the nearest robot's
    for i in range(n):
        equal = equal and radii[i] == radii[0]
    two_r = radii[0] + radii[0] if n > 0 else 0.0
    for b in range(lo, hi):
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
        for i in range(n):  # each pair once: d, the gap and max / min are symmetric
            for j in range(i + 1, n):
                dx = pose[b, i, 0] - pose[b, j, 0]
                dy = pose[b, i, 1] - pose[b, j, 1]
                d2 = dx * dx + dy * dy
                if edges[b, i, j] or edges[b, j, i]:
                    d = math.sqrt(d2)
                    longest = max(longest, d)
                    lon[i] = max(lon[i], d)
                    lon[j] = max(lon[j], d)
                if equal:  # the nearest robot's gap, later: sqrt(d2) - 2 rho is monotone
                    gap[i] = min(gap[i], d2)
                    gap[j] = min(gap[j], d2)
                else:
                    c = math.sqrt(d2) - (radii[i] + radii[j])
                    gap[i] = min(gap[i], c)
                    gap[j] = min(gap[j], c)
                    clear = min(clear, c)
        if equal:
            for i in range(n):
                gap[i] = math.sqrt(gap[i]) - two_r
                clear = min(clear, gap[i])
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
