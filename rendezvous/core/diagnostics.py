"""Per-run diagnostics over a recorded trajectory: where the guarantees get thin.

Pure numpy/scipy. The runner adds these keys to ``metrics.json`` next to the
keys of :func:`rendezvous.core.metrics.compute_metrics` (which stay as they are);
plant-only diagnostics are null on the kinematic backend.

==========================================  ================================================
``slip_mean_abs``                           mean |slip ratio| over wheels and steps (null:
                                            no wheels)
``slip_p95_abs``                            95th percentile of |slip ratio|
``slip_fraction_above_0_1``                 fraction of (wheel, step) samples with |s| > 0.1
``torque_saturation_time_s``                time a wheel spends with its torque clamped at
                                            the driver's limit, mean over wheels, s (null)
``torque_saturation_fraction``              that time / run time, mean over wheels
``torque_saturation_max_wheel_fraction``    the same for the most saturated wheel
``tracking_v_rms_mps``                      RMS of v commanded (applied) - v achieved, m/s
``tracking_omega_rms_radps``                RMS of omega commanded - omega achieved, rad/s
``connectivity_margin_m``                   min over time and initial edges of R - d_ij, m
                                            (< 0: an edge broke; null: no edges)
``collision_margin_m``                      min of d_ij - r_i - r_j over pairs while
                                            avoidance is on, m (< 0: bodies overlap)
``lambda2_min``                             smallest algebraic connectivity of the sensed
                                            graph (undirected version) over the run
``lambda2_final``                           its value at the end
``first_broken_guarantee``                  null, "connectivity", "collision",
                                            "convergence", "fault" or "interrupted":
                                            which broke first (a run that ended
                                            early reports why instead of
                                            "convergence", which it cannot judge)
``first_broken_time_s``                     when (convergence: the end of the run), s
==========================================  ================================================

Tip-overs (:data:`TIP_KEYS`, after these keys; plant only, null on the kinematic
backend): a robot has tipped over when its chassis tilts more than
:data:`TIP_OVER_RAD` (45 deg) from upright; the TurtleBot3 Burger's static tipping
angles are 19-22 deg (docs/design.md, "The physical robot"), so a robot past 45 deg is on
its way down, not on a wheelie; a tipped robot drives wherever its wheels push it.

==========================================  ================================================
``max_tilt_rad``                            largest tilt of any chassis from upright, rad
``tip_overs``                               robots that tipped over during the run
``first_tip_over_time_s``                   first time a robot tipped over, s (null: none)
==========================================  ================================================

Achieved (v, omega) come from the pose over each control period: omega =
wrap(delta theta) / dt, v = (delta p . heading at mid-period) / dt (exact for an
arc), compared with the command applied over that period (after the robot's
limits and any actuation delay). Slip statistics use the plant's longitudinal
slip ratio (rendezvous.sim.plants.mujoco). lambda2 is that of the graph in use (the
neighbour sets after measurement faults), symmetrized: > 0 iff it is connected.
"""

from __future__ import annotations

import numpy as np

from . import portable as pm
from .kernels import tilt_kernel
from .kinematics import wrap_angle
from .metrics import edge_lengths, lost_positions
from .spectral import lambda2_stack

__all__ = ["DIAGNOSTIC_KEYS", "TIP_KEYS", "TIP_OVER_RAD", "GUARANTEES", "ENDS",
           "compute_diagnostics", "lambda2_series", "first_broken_guarantee",
           "tilt_from_quaternion"]

DIAGNOSTIC_KEYS = (
    "slip_mean_abs",
    "slip_p95_abs",
    "slip_fraction_above_0_1",
    "torque_saturation_time_s",
    "torque_saturation_fraction",
    "torque_saturation_max_wheel_fraction",
    "tracking_v_rms_mps",
    "tracking_omega_rms_radps",
    "connectivity_margin_m",
    "collision_margin_m",
    "lambda2_min",
    "lambda2_final",
    "first_broken_guarantee",
    "first_broken_time_s",
)

TIP_KEYS = ("max_tilt_rad", "tip_overs", "first_tip_over_time_s")
"""Keys of :func:`compute_diagnostics` after :data:`DIAGNOSTIC_KEYS` (added later: a
sweep table holds them after its other columns, so older tables resume)."""
TIP_OVER_RAD = float(np.pi / 4.0)
"""Tilt from upright beyond which a robot counts as tipped over, rad (45 deg)."""

GUARANTEES = ("connectivity", "collision", "convergence")
ENDS = ("fault", "interrupted")
"""How a run can end before its duration (``first_broken_guarantee`` values besides
:data:`GUARANTEES`)."""
SLIP_THRESHOLD = 0.1
_CHUNK = 512


def tilt_from_quaternion(quat) -> np.ndarray:
    """Angle between a body's z-axis and the world's z-axis, rad, in [0, pi].

    Args:
      quat: (..., 4) orientation quaternions (w, x, y, z), MuJoCo's order; need not
        be normalized.

    Returns:
      (...,) tilt, rad: 0 upright, pi/2 on its side, pi upside down. A rotation
      about the world z-axis (the heading) does not tilt: the body z-axis's world
      z component is (w^2 - x^2 - y^2 + z^2) / |q|^2.
    """
    q = np.asarray(quat, dtype=float)
    if q.shape[-1:] != (4,):
        raise ValueError(f"quat must have shape (..., 4), got {q.shape}")
    flat = np.ascontiguousarray(q.reshape(-1, 4))
    out = np.empty(flat.shape[0])
    tilt_kernel(flat, out)  # scalar acos: the same bits on every CPU
    return out.reshape(q.shape[:-1])


def lambda2_series(adjacency) -> np.ndarray:
    """Algebraic connectivity of each graph of a (T, N, N) bool adjacency stack.

    The graphs are symmetrized (an edge where either robot senses the other);
    lambda2 is the second-smallest eigenvalue of the Laplacian, exactly 0 for a
    disconnected graph. Computed without BLAS (:mod:`rendezvous.core.spectral`), so
    the same graphs give the same bits on every CPU.

    Returns:
      (T,) float; all 0 for N < 2.
    """
    a = np.ascontiguousarray(adjacency, dtype=bool)
    if a.ndim != 3 or a.shape[1] != a.shape[2]:
        raise ValueError(f"adjacency must have shape (T, N, N), got {a.shape}")
    if a.shape[1] < 2:
        return np.zeros(a.shape[0])
    return lambda2_stack(a)


def first_broken_guarantee(*, connectivity_lost_time_s, first_collision_time_s, converged: bool,
                           final_time_s: float, end: str | None = None,
                           end_time_s: float | None = None) -> tuple[str | None, float | None]:
    """Which guarantee broke first, and when.

    Connectivity (an initial edge reached R) and collision (bodies closer than
    the sum of their radii while avoidance is on) break at an instant;
    convergence can only be judged at the end, so it counts as broken at
    ``final_time_s`` when the run ends without the team gathered. Ties go in the
    order connectivity, collision.

    A run that ended early (``end`` = ``"fault"`` or ``"interrupted"``, at
    ``end_time_s``, default ``final_time_s``) reports ``end`` at that time unless
    connectivity or collision broke strictly before it: its convergence is not
    judged.

    Returns:
      (name or None, time in s or None).
    """
    if end is not None and end not in ENDS:
        raise ValueError(f"end must be one of {ENDS} or None, got {end!r}")
    events = [(t, k) for k, (name, t) in enumerate(
        (("connectivity", connectivity_lost_time_s), ("collision", first_collision_time_s)))
        if t is not None]
    if end is not None:
        t_end = float(final_time_s if end_time_s is None else end_time_s)
        early = [(t, k) for t, k in events if t < t_end]
        if early:
            t, k = min(early)
            return GUARANTEES[k], float(t)
        return end, t_end
    if events:
        t, k = min(events)
        return GUARANTEES[k], float(t)
    if not converged:
        return "convergence", float(final_time_s)
    return None, None


def _finite(x):
    """float(x), or None for None / NaN / inf (JSON has no infinities)."""
    return None if x is None or not np.isfinite(x) else float(x)


def _tracking(t, pose, cmd, control_dt_s):
    if len(t) < 2 or cmd is None:
        return None, None
    dt = np.diff(t)
    if not np.allclose(dt, control_dt_s, rtol=1e-6, atol=1e-12):
        return None, None  # recorded every k-th step: the command changed in between
    dth = wrap_angle(pose[1:, :, 2] - pose[:-1, :, 2])
    mid = pose[:-1, :, 2] + 0.5 * dth
    dp = pose[1:, :, :2] - pose[:-1, :, :2]
    v = (dp[..., 0] * pm.cos(mid) + dp[..., 1] * pm.sin(mid)) / dt[:, None]
    w = dth / dt[:, None]
    ev = cmd[:-1, :, 0] - v
    ew = cmd[:-1, :, 1] - w
    ok = np.isfinite(ev) & np.isfinite(ew)
    if not ok.any():
        return None, None
    return float(np.sqrt(np.mean(ev[ok] ** 2))), float(np.sqrt(np.mean(ew[ok] ** 2)))


def _collision_margin(p, lost, radii, on):
    """Smallest gap between two bodies over the samples ``on``; a lost robot (``lost``,
    :func:`rendezvous.core.metrics.lost_positions`) is infinitely far from the others."""
    idx = np.flatnonzero(on)
    n = p.shape[1]
    if not idx.size or n < 2:
        return None
    best = np.inf
    if n <= 64:
        rsum = radii[:, None] + radii[None, :]
        iu = np.triu_indices(n, 1)
        for s in range(0, idx.size, _CHUNK):
            q = p[idx[s:s + _CHUNK]]
            gone = lost[idx[s:s + _CHUNK]]
            with np.errstate(invalid="ignore"):  # the lost robots' rows (inf - inf)
                d = np.sqrt(np.sum((q[:, :, None] - q[:, None]) ** 2, axis=-1))
            d[gone[:, :, None] | gone[:, None]] = np.inf
            best = min(best, float(np.min((d - rsum)[:, iu[0], iu[1]])))
        return best
    from scipy.spatial import cKDTree  # exact for equal radii: nearest centre = nearest body

    for k in idx:
        keep = np.flatnonzero(~lost[k])
        if keep.size < 2:
            continue
        q, r = p[k][keep], radii[keep]
        dist, j = cKDTree(q).query(q, k=2)
        best = min(best, float(np.min(dist[:, 1] - r - r[j[:, 1]])))
    return best


def compute_diagnostics(
    *,
    t,
    pose,
    cmd_applied,
    collision_avoidance,
    edges,
    body_radii,
    sensing_radius_m: float,
    control_dt_s: float,
    connectivity_lost_time_s=None,
    first_collision_time_s=None,
    converged: bool,
    lambda2=None,
    slip=None,
    torque_saturated=None,
    tilt=None,
    end: str | None = None,
    end_time_s: float | None = None,
) -> dict:
    """Diagnostics of one run (keys in the module docstring: DIAGNOSTIC_KEYS, TIP_KEYS).

    Args:
      t: (T,) recorded times, s.
      pose: (T, N, 3) true poses x (m), y (m), theta (rad).
      cmd_applied: (T, N, 2) the (v m/s, omega rad/s) applied over the period that
        starts at each record; None skips tracking.
      collision_avoidance: (T,) bool.
      edges: (E, 2) initial edges (child, parent).
      body_radii: (N,) m.
      sensing_radius_m: R, m.
      control_dt_s: control period, s (tracking needs records one period apart).
      connectivity_lost_time_s, first_collision_time_s, converged: from
        :func:`rendezvous.core.metrics.compute_metrics` (for the first broken guarantee).
      lambda2: (T,) algebraic connectivity of the graph in use (NaN where not
        computed); None gives null.
      slip: (T, N, 2) slip ratios (plant only); None gives null.
      torque_saturated: (T, N, 2) fraction of each control period a wheel's torque
        sat at its limit (plant only; record k covers the period ending at t[k]).
      tilt: (T, N) each chassis's tilt from upright, rad (plant only:
        :func:`tilt_from_quaternion`); None gives null.
      end, end_time_s: how the run ended early (``"fault"``, ``"interrupted"``) and
        when, s; None: it reached its duration (:func:`first_broken_guarantee`).
    """
    t = np.asarray(t, dtype=float)
    pose = np.asarray(pose, dtype=float)
    radii = np.asarray(body_radii, dtype=float)
    edges = np.asarray(edges, dtype=np.intp).reshape(-1, 2)
    p, lost = lost_positions(pose)
    out: dict = {k: None for k in DIAGNOSTIC_KEYS + TIP_KEYS}

    if slip is not None:
        s = np.abs(np.asarray(slip, dtype=float)).ravel()
        s = s[np.isfinite(s)]
        if s.size:
            out["slip_mean_abs"] = float(s.mean())
            out["slip_p95_abs"] = float(np.percentile(s, 95))
            out["slip_fraction_above_0_1"] = float(np.mean(s > SLIP_THRESHOLD))
    if torque_saturated is not None and len(t) > 1:
        frac = np.asarray(torque_saturated, dtype=float)[1:]  # (T-1, N, 2)
        dt = np.diff(t)
        per_wheel = np.einsum("k,kij->ij", dt, frac)  # s
        total = float(t[-1] - t[0])
        out["torque_saturation_time_s"] = float(per_wheel.mean())
        out["torque_saturation_fraction"] = float(per_wheel.mean() / total) if total else 0.0
        out["torque_saturation_max_wheel_fraction"] = (float(per_wheel.max() / total)
                                                       if total else 0.0)
    cmd = None if cmd_applied is None else np.asarray(cmd_applied, dtype=float)
    out["tracking_v_rms_mps"], out["tracking_omega_rms_radps"] = _tracking(
        t, pose, cmd, control_dt_s)
    if len(edges):
        el = edge_lengths(p, lost, edges)
        out["connectivity_margin_m"] = _finite(sensing_radius_m - el.max())
    out["collision_margin_m"] = _finite(_collision_margin(
        p, lost, radii, np.asarray(collision_avoidance, dtype=bool)))
    if lambda2 is not None:
        lam = np.asarray(lambda2, dtype=float)
        fin = lam[np.isfinite(lam)]
        if fin.size:
            out["lambda2_min"] = float(fin.min())
            out["lambda2_final"] = float(fin[-1])
    if tilt is not None:
        out.update(_tip_overs(t, np.asarray(tilt, dtype=float)))
    name, when = first_broken_guarantee(
        connectivity_lost_time_s=connectivity_lost_time_s,
        first_collision_time_s=first_collision_time_s, converged=converged,
        final_time_s=float(t[-1]), end=end, end_time_s=end_time_s)
    out["first_broken_guarantee"], out["first_broken_time_s"] = name, when
    return out


def _tip_overs(t: np.ndarray, tilt: np.ndarray) -> dict:
    """``TIP_KEYS`` of a (T, N) tilt series (rad); non-finite samples are ignored."""
    if tilt.ndim != 2 or tilt.shape[0] != t.shape[0]:
        raise ValueError(f"tilt must have shape (T, N) = ({t.shape[0]}, N), got {tilt.shape}")
    fin = np.isfinite(tilt)
    if not fin.any():
        return {}
    over = fin & (tilt > TIP_OVER_RAD)  # (T, N)
    rows = np.flatnonzero(over.any(axis=1))
    return {"max_tilt_rad": float(tilt[fin].max()), "tip_overs": int(over.any(axis=0).sum()),
            "first_tip_over_time_s": float(t[rows[0]]) if rows.size else None}
