"""Compiled fast paths of the hot loops (numba, numpy only, no MuJoCo).

Each kernel here is a scalar-loop twin of a plain numpy reference that stays the
specification; tests hold the two together:

* :func:`driver_tick`: one motor tick of :class:`rendezvous.sim.motor.MotorDriver`
  (``MotorDriver.step``). Bit-identical to the reference: the same IEEE
  operations on the same operands, in the same order.
* :func:`control_kernel`: the law of :func:`rendezvous.core.control.control_batch`
  (navigation functions, gradients, Hessians, eqs ``theta_d`` .. ``thetad_dot``).
  Agrees with the reference to about 1e-13 relative (sums run in another order,
  and libm's ``exp`` / ``pow`` / ``atan2`` may differ from numpy's in the last bit).

Kernels are compiled on first use (about 2 s, then cached on disk next to this
file in ``__pycache__``, so later processes load them in milliseconds).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["njit", "typed_list", "typed_list_set", "all_finite", "chassis_poses", "tilt_kernel",
           "driver_tick", "driver_command", "limit_kernel", "sense_kernel", "control_kernel",
           "control_rows", "control_scratch", "wrap_kernel", "clip_value",
           "DRIVER_PARAM_COLUMNS", "DRIVER_STATE_ROWS"]


def njit(fn=None, *, nogil: bool = False, inline: bool = False):
    """``numba.njit`` with the project's options: cached, no fastmath (exact IEEE).

    ``@njit``, ``@njit(nogil=True)`` (the call releases the GIL: loops over many
    worlds run on several threads) or ``@njit(inline=True)`` (numba inlines the
    function into its compiled callers: a helper called once per world of a hot loop).
    """
    if fn is None:
        return lambda f: njit(f, nogil=nogil, inline=inline)
    return numba.njit(cache=True, fastmath=False, error_model="numpy", nogil=nogil,
                      inline="always" if inline else "never")(fn)


@njit
def _new_list(item):
    out = numba.typed.List()
    out.append(item)
    return out


@njit
def _push(items, item):
    items.append(item)


@njit
def _set(items, i, item):
    items[i] = item


def typed_list(items):
    """A ``numba.typed.List`` of ``items`` (one numba type, e.g. tuples of arrays), built
    by cached kernels (``typed.List(items)`` compiles its methods anew in every process:
    seconds for a tuple of many arrays)."""
    items = list(items)
    if not items:
        raise ValueError("typed_list needs at least one item")
    out = _new_list(items[0])
    for item in items[1:]:
        _push(out, item)
    return out


def typed_list_set(items, i: int, item) -> None:
    """``items[i] = item`` for a list of :func:`typed_list`, by a cached kernel (the list's
    own ``__setitem__`` compiles anew in every process)."""
    _set(items, i, item)


@njit
def all_finite(a):
    """``bool(np.all(np.isfinite(a)))`` for a float array of any shape."""
    for x in a.flat:
        if not math.isfinite(x):
            return False
    return True


@njit
def free_quat(qpos, adr):
    """(w, x, y, z) of the free joint whose qpos starts at ``adr``."""
    return qpos[adr + 3], qpos[adr + 4], qpos[adr + 5], qpos[adr + 6]


@njit
def tilt_kernel(quat, out):
    """Tilt from upright, rad, of each (w, x, y, z) row of the (M, 4) array ``quat``
    into ``out`` (M,): ``acos`` of the body z-axis's world z component
    ``(w^2 - x^2 - y^2 + z^2) / |q|^2``, clipped to [-1, 1] (NaN stays NaN).

    Scalar libm ``acos``, so the bits do not depend on numpy's SIMD dispatch (its
    AVX-512 ``arccos`` differs from the scalar one in the last bit).
    """
    for k in range(quat.shape[0]):
        w = quat[k, 0]
        x = quat[k, 1]
        y = quat[k, 2]
        z = quat[k, 3]
        up = (w * w - x * x - y * y + z * z) / (w * w + x * x + y * y + z * z)
        if up > 1.0:
            up = 1.0
        elif up < -1.0:
            up = -1.0
        out[k] = math.acos(up)


@njit
def chassis_poses(qpos, free_qpos, pose):
    """(N, 3) x (m), y (m), yaw (rad, wrapped to (-pi, pi]) of free-joint bodies.

    The one pose extraction of the package (the MuJoCo plant on both its paths and
    the dm_control environment call it, so their poses agree to the bit).

    Args:
      qpos: (nq,) positions; free_qpos: (N,) qpos address of each free joint
        (x y z qw qx qy qz); pose: (N, 3) output, written.
    """
    for i in range(free_qpos.shape[0]):
        a = free_qpos[i]
        w, x, y, z = free_quat(qpos, a)
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        if yaw <= -math.pi:
            yaw += 2.0 * math.pi
        pose[i, 0] = qpos[a]
        pose[i, 1] = qpos[a + 1]
        pose[i, 2] = yaw


# ----------------------------------------------------------------------------- motor driver

DRIVER_STATE_ROWS = ("target", "ref", "integral", "torque", "measured", "low", "high")
"""Rows of the driver's (7, N, 2) state block (rad/s, rad/s, rad, N m, rad/s, N m, N m)."""

DRIVER_PARAM_COLUMNS = ("step_max", "quantized", "counts_per_rad", "rad_per_count", "window",
                        "speed_scale", "tau_s", "inv_w_nl", "tau_cap", "kp", "ki")
"""Columns of the driver's (N, 11) parameter block (``tau_cap`` is inf where none)."""

_TARGET, _REF, _INTEGRAL, _TORQUE, _MEASURED, _LOW, _HIGH = range(7)
(_STEP_MAX, _QUANT, _CPR, _RPC, _WINDOW, _SCALE, _TAU_S, _INV_WNL, _TAU_CAP, _KP,
 _KI) = range(11)


@njit
def driver_tick(angle, speed, state, saturated, hist, tick, prm, has_accel, any_quantized,
                all_quantized, has_cap, dt, torque_out):
    """One motor tick of N drivers, in place (the twin of ``MotorDriver.step``).

    Args:
      angle, speed: (N, 2) wheel angles (rad) and speeds (rad/s).
      state: (7, N, 2) float state block (:data:`DRIVER_STATE_ROWS`), updated.
      saturated: (N, 2) bool, updated.
      hist: (H, N, 2) encoder-count history, updated.
      tick: (1,) int64 tick counter, incremented.
      prm: (N, 11) parameters (:data:`DRIVER_PARAM_COLUMNS`).
      has_accel, any_quantized, all_quantized, has_cap: the driver's flags.
      dt: motor period, s.
      torque_out: (N, 2) the torque to apply, N m (written).
    """
    n = angle.shape[0]
    hlen = hist.shape[0]
    ticks = tick[0]
    for i in range(n):
        # 3. acceleration limit (one common factor per robot)
        if has_accel:
            d0 = state[_TARGET, i, 0] - state[_REF, i, 0]
            d1 = state[_TARGET, i, 1] - state[_REF, i, 1]
            peak = max(abs(d0), abs(d1))
            f = min(1.0, prm[i, _STEP_MAX] / max(peak, 1e-300))
            state[_REF, i, 0] = state[_REF, i, 0] + f * d0
            state[_REF, i, 1] = state[_REF, i, 1] + f * d1
        else:
            state[_REF, i, 0] = state[_TARGET, i, 0]
            state[_REF, i, 1] = state[_TARGET, i, 1]
        # 4. measurement
        win = np.int64(prm[i, _WINDOW])
        for w in range(2):
            if any_quantized:
                counts = math.floor(angle[i, w] * prm[i, _CPR])
                hist[ticks % hlen, i, w] = counts
                if ticks >= hlen - 1:
                    old = hist[(ticks - win) % hlen, i, w]
                    est = (counts - old) * prm[i, _SCALE]
                else:
                    wi = min(win, ticks)
                    old = hist[(ticks - wi) % hlen, i, w]
                    est = (counts - old) * prm[i, _RPC] / (max(wi, 1) * dt)
                if all_quantized or prm[i, _QUANT] != 0.0:
                    meas = est
                else:
                    meas = speed[i, w]
            else:
                meas = speed[i, w]
            # 6. torque-speed line, within +-stall torque (and the optional cap)
            tau_s = prm[i, _TAU_S]
            ratio = speed[i, w] * prm[i, _INV_WNL]
            hi = min(max(tau_s - tau_s * ratio, -tau_s), tau_s)
            lo = min(max(-tau_s - tau_s * ratio, -tau_s), tau_s)
            if has_cap:
                cap = prm[i, _TAU_CAP]
                hi = min(max(hi, -cap), cap)
                lo = min(max(lo, -cap), cap)
            # 5., 7. PI with anti-windup
            err = state[_REF, i, w] - meas
            integral = state[_INTEGRAL, i, w] + err * dt
            p_term = prm[i, _KP] * err
            raw = p_term + prm[i, _KI] * integral
            if (raw > hi and err > 0.0) or (raw < lo and err < 0.0):
                integral = state[_INTEGRAL, i, w]
            state[_INTEGRAL, i, w] = integral
            out = p_term + prm[i, _KI] * integral
            tau = min(max(out, lo), hi)
            saturated[i, w] = out > hi or out < lo
            state[_MEASURED, i, w] = meas
            state[_LOW, i, w] = lo
            state[_HIGH, i, w] = hi
            state[_TORQUE, i, w] = tau
            torque_out[i, w] = tau
    tick[0] = ticks + 1


# ----------------------------------------------------------------------------- control law


@njit(inline=True)
def _sigmoids(z):
    """(log sigmoid(z), sigmoid(-z), sigmoid(z)) from one exp(-|z|): log sigmoid(z) =
    -(max(-z, 0) + log1p(exp(-|z|))), sigmoid(z) = 1 / (1 + exp(-|z|)) for z >= 0, else
    exp(-|z|) / (1 + exp(-|z|)) (the stable forms the law has always computed)."""
    ez = math.exp(-abs(z))
    pos = 1.0 / (1.0 + ez)
    neg = ez / (1.0 + ez)
    return -(max(-z, 0.0) + math.log1p(ez)), (pos if -z >= 0 else neg), (pos if z >= 0 else neg)


@njit(inline=True)
def clip_value(x, lo, hi):
    """``np.clip`` of one float64 as numpy clips arrays, bit for bit (its ``_NPY_CLIP``):
    ``max(x, lo)`` is x when x is NaN or x > lo, else lo; then ``min(., hi)`` keeps it when
    NaN or < hi, else hi. NaN stays NaN; a value equal to a bound becomes the bound
    (-0.0 against a bound of 0.0 gives 0.0)."""
    x = x if (math.isnan(x) or x > lo) else lo
    return x if (math.isnan(x) or x < hi) else hi


_TWO_PI = 2.0 * math.pi


@njit
def wrap_kernel(a):
    """``rendezvous.core.kinematics.wrap_angle`` of one angle (rad), bit for bit.

    wrap(a) = pi - mod(pi - a, 2 pi); for |pi - a| < 2 pi the remainder is exact
    (``fmod`` returns its argument), so it is taken without the call."""
    x = math.pi - a
    if 0.0 <= x < _TWO_PI:
        return math.pi - x
    if -_TWO_PI < x < 0.0:
        return math.pi - (x + _TWO_PI)
    return math.pi - np.mod(x, _TWO_PI)


@njit(inline=True)
def _ratio(gamma, gg, hg, c, gc, hc, alpha, out_grad, out_hess):
    """phi = gamma / (gamma^alpha + c)^(1/alpha); gradient and Hessian (2,), (2, 2)."""
    if gamma > 0.0:
        ga = gamma ** alpha
        ga1 = gamma ** (alpha - 1.0)
        ga2 = gamma ** (alpha - 2.0)
    else:
        ga = 0.0
        ga1 = 0.0
        ga2 = 0.0
    big_d = ga + c
    dinv = big_d ** (-1.0 / alpha)
    phi = gamma * dinv
    gd0 = alpha * ga1 * gg[0] + gc[0]
    gd1 = alpha * ga1 * gg[1] + gc[1]
    a1 = dinv
    a2 = gamma * dinv / (alpha * big_d)
    out_grad[0] = a1 * gg[0] - a2 * gd0
    out_grad[1] = a1 * gg[1] - a2 * gd1
    b = dinv / (alpha * big_d)
    cdd = gamma * b * (1.0 / alpha + 1.0) / big_d
    gd = (gd0, gd1)
    for r in range(2):
        for s in range(2):
            h_d = (alpha * (alpha - 1.0) * ga2 * (gg[r] * gg[s]) + alpha * ga1 * hg[r, s]
                   + hc[r, s])
            out_hess[r, s] = (a1 * hg[r, s] - b * (gd[r] * gg[s] + gg[r] * gd[s])
                              + cdd * (gd[r] * gd[s]) - a2 * h_d)
    return phi


@njit
def control_kernel(pose, informed, nbr_idx, nbr_mask, col_mask, k_v, k_w, goal_x, goal_y,
                   goal_theta, r_sense, delta1, delta2, alpha, eps_nh, r_work, k1, k2,
                   dipole_side, step_dt, deadband, cmd, phi, grad, theta_d, theta_err,
                   theta_d_dot):
    """The law of ``control_batch`` for N robots (outputs written in place).

    Args:
      pose: (N, 3); informed: (N,) bool; nbr_idx, nbr_mask, col_mask: (N, M);
      k_v, k_w: (N,); goal_x, goal_y, goal_theta: p* (m) and theta* (rad);
      r_sense .. r_work: NavParams fields; k1, k2: logistic slopes (1/m);
      dipole_side: heading_mode == "dipole_side"; step_dt: gain-cap period, s
      (<= 0 = off); deadband: goal deadband, m (0 = off).
      cmd (N, 2), phi (N,), grad (N, 2), theta_d, theta_err, theta_d_dot (N,): outputs.

    The law runs for the rows of ``cmd``: with fewer rows than ``pose`` (the first ones),
    the other rows of ``pose`` are only neighbours (virtual rows of measured offsets).
    """
    gg, hg, gc, hc, g, hs = control_scratch()
    control_rows(pose, informed, nbr_idx, nbr_mask, col_mask, k_v, k_w, goal_x, goal_y,
                 goal_theta, r_sense, delta1, delta2, alpha, eps_nh, r_work, k1, k2, dipole_side,
                 step_dt, deadband, cmd, phi, grad, theta_d, theta_err, theta_d_dot, gg, hg, gc,
                 hc, g, hs)


@njit
def control_scratch():
    """The work arrays of :func:`control_rows`: (2,), (2, 2), (2,), (2, 2), (2,), (2, 2)."""
    return (np.empty(2), np.empty((2, 2)), np.empty(2), np.empty((2, 2)), np.empty(2),
            np.empty((2, 2)))


@njit
def control_rows(pose, informed, nbr_idx, nbr_mask, col_mask, k_v, k_w, goal_x, goal_y,
                 goal_theta, r_sense, delta1, delta2, alpha, eps_nh, r_work, k1, k2, dipole_side,
                 step_dt, deadband, cmd, phi, grad, theta_d, theta_err, theta_d_dot, gg, hg, gc,
                 hc, g, hs):
    """:func:`control_kernel` with its work arrays given (:func:`control_scratch`; their
    contents on entry do not matter): a loop over many worlds makes them once, not once
    a world (numba's allocations do not scale over threads: two threads that allocate
    take turns)."""
    n = cmd.shape[0]
    m = nbr_idx.shape[1]
    cth = math.cos(goal_theta)
    sth = math.sin(goal_theta)
    for i in range(n):
        px = pose[i, 0]
        py = pose[i, 1]
        theta = pose[i, 2]
        sign = 1.0
        if informed[i]:
            ex = px - goal_x
            ey = py - goal_y
            gamma = ex * ex + ey * ey
            gg[0] = 2.0 * ex
            gg[1] = 2.0 * ey
            hg[0, 0] = 2.0
            hg[0, 1] = 0.0
            hg[1, 0] = 0.0
            hg[1, 1] = 2.0
            s = ex * cth + ey * sth
            big_h = eps_nh + s * s
            gh0 = 2.0 * s * cth
            gh1 = 2.0 * s * sth
            r = math.sqrt(px * px + py * py)
            if r > 0.0:
                u0 = px / r
                u1 = py / r
            else:
                u0 = 0.0
                u1 = 0.0
            z = k1 * (r_work - r - 0.5 * delta1)
            ls, dls, sz = _sigmoids(z)
            ddls = -sz * dls
            beta = math.exp(ls)
            db_dr = -k1 * beta * dls
            d2b = k1 * k1 * beta * (dls * dls + ddls)
            gb0 = db_dr * u0
            gb1 = db_dr * u1
            c = big_h * beta
            gc[0] = beta * gh0 + big_h * gb0
            gc[1] = beta * gh1 + big_h * gb1
            uu = ((u0 * u0, u0 * u1), (u1 * u0, u1 * u1))
            nn = ((cth * cth, cth * sth), (sth * cth, sth * sth))
            ghv = (gh0, gh1)
            gbv = (gb0, gb1)
            for a in range(2):
                for b in range(2):
                    eye = 1.0 if a == b else 0.0
                    curv = (eye - uu[a][b]) / r if r > 0.0 else 0.0
                    h_beta = d2b * uu[a][b] + db_dr * curv
                    hc[a, b] = (beta * (2.0 * nn[a][b]) + big_h * h_beta
                                + ghv[a] * gbv[b] + ghv[b] * gbv[a])
            ph = _ratio(gamma, gg, hg, c, gc, hc, alpha, g, hs)
            if deadband > 0.0 and math.sqrt(ex * ex + ey * ey) < deadband:
                g[0] = 0.0
                g[1] = 0.0
                hs[:, :] = 0.0
            if dipole_side and ex * cth + ey * sth > 0.0:
                sign = -1.0
        else:
            gamma = 0.0
            gsum0 = 0.0
            gsum1 = 0.0
            cnt = 0.0
            log_beta = 0.0
            gl0 = 0.0
            gl1 = 0.0
            hl00 = 0.0
            hl01 = 0.0
            hl11 = 0.0
            for jj in range(m):
                nm = nbr_mask[i, jj]
                cm = col_mask[i, jj]
                if not (nm or cm):
                    continue
                j = nbr_idx[i, jj]
                dx = px - pose[j, 0]
                dy = py - pose[j, 1]
                d = math.sqrt(dx * dx + dy * dy)
                if d > 0.0:
                    u0 = dx / d
                    u1 = dy / d
                    c00 = (1.0 - u0 * u0) / d
                    c01 = (0.0 - u0 * u1) / d
                    c11 = (1.0 - u1 * u1) / d
                else:
                    u0 = 0.0
                    u1 = 0.0
                    c00 = 0.0
                    c01 = 0.0
                    c11 = 0.0
                ld = 0.0
                ldd = 0.0
                if nm:
                    cnt += 1.0
                    gamma += dx * dx + dy * dy
                    gsum0 += dx
                    gsum1 += dy
                    z = k2 * (r_sense - 0.5 * delta2 - d)
                    lz, sn, sz = _sigmoids(z)
                    log_beta += lz
                    ld += -k2 * sn
                    ldd += k2 * k2 * (-sz * sn)
                if cm:
                    z = k1 * (d - 0.5 * delta1)
                    lz, sn, sz = _sigmoids(z)
                    log_beta += lz
                    ld += k1 * sn
                    ldd += k1 * k1 * (-sz * sn)
                gl0 += ld * u0
                gl1 += ld * u1
                hl00 += ldd * u0 * u0 + ld * c00
                hl01 += ldd * u0 * u1 + ld * c01
                hl11 += ldd * u1 * u1 + ld * c11
            if cnt == 0.0:
                ph = 0.0
                g[0] = 0.0
                g[1] = 0.0
                hs[:, :] = 0.0
            else:
                gg[0] = 2.0 * gsum0
                gg[1] = 2.0 * gsum1
                hg[0, 0] = 2.0 * cnt
                hg[0, 1] = 0.0
                hg[1, 0] = 0.0
                hg[1, 1] = 2.0 * cnt
                beta = math.exp(log_beta)
                gc[0] = beta * gl0
                gc[1] = beta * gl1
                hc[0, 0] = beta * (hl00 + gl0 * gl0)
                hc[0, 1] = beta * (hl01 + gl0 * gl1)
                hc[1, 0] = beta * (hl01 + gl1 * gl0)
                hc[1, 1] = beta * (hl11 + gl1 * gl1)
                ph = _ratio(gamma, gg, hg, beta, gc, hc, alpha, g, hs)
        # the law
        kv = k_v[i]
        h0 = math.cos(theta)
        h1 = math.sin(theta)
        if step_dt > 0.0:
            curv = (h0 * (hs[0, 0] * h0 + hs[0, 1] * h1) + h1 * (hs[1, 0] * h0 + hs[1, 1] * h1))
            kv = kv / max(1.0, kv * max(curv, 0.0) * step_dt)
        gnorm = math.sqrt(g[0] * g[0] + g[1] * g[1])
        zero = gnorm == 0.0
        if zero:
            td = theta
        else:
            td = math.atan2(-sign * g[1], -sign * g[0])
        err = wrap_kernel(theta - td)
        cos_e = math.cos(err)
        v = sign * kv * gnorm * cos_e
        a0 = math.sin(td)
        a1 = -math.cos(td)
        quad = a0 * (hs[0, 0] * h0 + hs[0, 1] * h1) + a1 * (hs[1, 0] * h0 + hs[1, 1] * h1)
        tdd = 0.0 if zero else kv * cos_e * quad
        cmd[i, 0] = v
        cmd[i, 1] = -k_w[i] * err + tdd
        phi[i] = ph
        grad[i, 0] = g[0]
        grad[i, 1] = g[1]
        theta_d[i] = td
        theta_err[i] = err
        theta_d_dot[i] = tdd


# ----------------------------------------------------------------------------- commands

_DBL_MAX = np.finfo(np.float64).max


@njit
def driver_command(cmd, r, track, wmax, target, saturation):
    """The twin of ``MotorDriver.set_command`` (bit-identical), in place.

    Args:
      cmd: (N, 2) v (m/s), omega (rad/s), finite.
      r, track, wmax: (N,) wheel radius (m), track (m), wheel-speed limit (rad/s).
      target: (N, 2) wheel references after common-factor saturation, written.
      saturation: (N,) the common factor, written.
    """
    for i in range(cmd.shape[0]):
        half = 0.5 * track[i] * cmd[i, 1]
        wl = (cmd[i, 0] - half) / r[i]
        wr = (cmd[i, 0] + half) / r[i]
        peak = max(abs(wl), abs(wr))
        f = wmax[i] / peak if peak > wmax[i] else 1.0
        target[i, 0] = wl * f
        target[i, 1] = wr * f
        saturation[i] = f


@njit
def _nan_to_num(x):
    if math.isnan(x):
        return 0.0
    if math.isinf(x):
        return _DBL_MAX if x > 0 else -_DBL_MAX
    return x


@njit
def limit_kernel(cmd, v_max, omega_max, wheel_max, r, track, out):
    """The twin of :func:`rendezvous.core.kinematics.limit_commands` (bit-identical).

    Args:
      cmd: (N, 2) v (m/s), omega (rad/s).
      v_max, omega_max, wheel_max, r, track: (N,) the limits (inf = none).
      out: (N, 2) the limited commands, written.
    """
    for i in range(cmd.shape[0]):
        v = cmd[i, 0]
        w = cmd[i, 1]
        half = 0.5 * track[i] * w
        wl = (v - half) / r[i]
        wr = (v + half) / r[i]
        if abs(v) <= v_max[i] and abs(w) <= omega_max[i] and max(abs(wl), abs(wr)) <= wheel_max[i]:
            out[i, 0] = v  # every ratio below is <= 1: the common factor is 1 (x / 1 = x)
            out[i, 1] = w
            continue
        a = _nan_to_num(abs(v) / v_max[i])
        b = _nan_to_num(abs(w) / omega_max[i])
        c = _nan_to_num(max(abs(wl), abs(wr)) / wheel_max[i])
        scale = max(1.0, max(max(a, b), c))
        out[i, 0] = v / scale
        out[i, 1] = w / scale


# ----------------------------------------------------------------------------- sensing


@njit
def sense_kernel(p, radius, hysteresis, informed, active_keys, tree_keys, use_tree, col_all):
    """The twin of ``Sensing.update`` without measurement faults.

    Candidates come from a hashed cell grid (cells of R + h, O(N log N)); the pairs,
    their order and the hysteresis memory are the reference's (bit-identical for
    N <= 64, where the reference is brute force too; above, up to pairs whose
    distance is R + h to the last bit, which the reference's KD-tree may decide
    the other way).

    Args:
      p: (N, 2) positions, m.
      radius, hysteresis: R and h, m.
      informed: (N,) bool (informed robots sense nobody).
      active_keys: (K,) sorted int64 keys i * N + j the hysteresis memory keeps.
      tree_keys: (T,) sorted int64 keys child * N + parent of the tree.
      use_tree: topology == "tree". col_all: collision_scope == "sensed".

    Returns:
      pairs (E, 2), in_nbr (E,), in_col (E,), nbr_idx (N, M), nbr_mask (N, M),
      col_mask (N, M), as ``SensedGraph``; and the new memory keys (E,) (sorted).
    """
    n = p.shape[0]
    rc = radius + hysteresis
    rc2 = rc * rc
    cell = rc if rc > 0.0 else 1.0
    cx = np.zeros(n, dtype=np.int64)
    cy = np.zeros(n, dtype=np.int64)
    if n > 0:
        x0 = p[:, 0].min()
        y0 = p[:, 1].min()
        for i in range(n):
            cx[i] = np.int64(math.floor((p[i, 0] - x0) / cell)) + 1
            cy[i] = np.int64(math.floor((p[i, 1] - y0) / cell)) + 1
    width_y = (cy.max() + 2) if n > 0 else 1
    ckey = cx * width_y + cy
    order = np.argsort(ckey, kind="mergesort")
    skey = ckey[order]
    cap = max(16, 8 * n)
    pi = np.empty(cap, dtype=np.int64)
    pj = np.empty(cap, dtype=np.int64)
    e = 0
    counts = np.zeros(n, dtype=np.int64)
    cand = np.empty(max(n, 1), dtype=np.int64)
    for i in range(n):
        if informed[i]:
            continue
        nc = 0
        for ox in range(-1, 2):
            for oy in range(-1, 2):
                k = (cx[i] + ox) * width_y + (cy[i] + oy)
                lo = np.searchsorted(skey, k)
                hi = np.searchsorted(skey, k, side="right")
                for q in range(lo, hi):
                    j = order[q]
                    if j == i:
                        continue
                    dx = p[i, 0] - p[j, 0]
                    dy = p[i, 1] - p[j, 1]
                    if dx * dx + dy * dy < rc2:
                        cand[nc] = j
                        nc += 1
        cand[:nc].sort()
        # this robot's keys form one sorted run of the memory: walk it alongside
        a_lo = np.searchsorted(active_keys, i * n)
        a_hi = np.searchsorted(active_keys, (i + 1) * n)
        a = a_lo
        for q in range(nc):
            j = cand[q]
            dx = p[i, 0] - p[j, 0]
            dy = p[i, 1] - p[j, 1]
            keep = math.sqrt(dx * dx + dy * dy) < radius
            if not keep and hysteresis > 0.0:
                key = i * n + j
                while a < a_hi and active_keys[a] < key:
                    a += 1
                keep = a < a_hi and active_keys[a] == key
            if keep:
                if e == cap:
                    cap *= 2
                    pi2 = np.empty(cap, dtype=np.int64)
                    pj2 = np.empty(cap, dtype=np.int64)
                    pi2[:e] = pi[:e]
                    pj2[:e] = pj[:e]
                    pi, pj = pi2, pj2
                pi[e] = i
                pj[e] = j
                e += 1
                counts[i] += 1
    width = 1
    for i in range(n):
        width = max(width, counts[i])
    pairs = np.empty((e, 2), dtype=np.intp)
    keys = np.empty(e, dtype=np.int64)
    in_nbr = np.empty(e, dtype=np.bool_)
    in_col = np.empty(e, dtype=np.bool_)
    idx = np.empty((n, width), dtype=np.intp)
    nbr_mask = np.zeros((n, width), dtype=np.bool_)
    col_mask = np.zeros((n, width), dtype=np.bool_)
    for i in range(n):
        for s in range(width):
            idx[i, s] = i
    slot = 0
    prev = -1
    t = 0
    t_hi = 0
    for q in range(e):
        i = pi[q]
        j = pj[q]
        if i != prev:
            slot = 0
            prev = i
            if use_tree:
                t = np.searchsorted(tree_keys, i * n)
                t_hi = np.searchsorted(tree_keys, (i + 1) * n)
        key = i * n + j
        nb = True
        if use_tree:
            while t < t_hi and tree_keys[t] < key:
                t += 1
            nb = t < t_hi and tree_keys[t] == key
        cl = True if col_all else nb
        pairs[q, 0] = i
        pairs[q, 1] = j
        keys[q] = key
        in_nbr[q] = nb
        in_col[q] = cl
        idx[i, slot] = j
        nbr_mask[i, slot] = nb
        col_mask[i, slot] = cl
        slot += 1
    return pairs, in_nbr, in_col, idx, nbr_mask, col_mask, keys
