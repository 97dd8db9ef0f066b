"""The controller pipeline of one world in compiled code (the twin of ``Pipeline.step``).

:func:`pipeline_step` is :meth:`rendezvous.run.pipeline.Pipeline.step` for the
paper's law (policy ``nf``, compiled) on exact sensing (no position noise, no
dropout, no heading noise): the avoidance switch on the true positions, the
sensing delay, :func:`~rendezvous.core.kernels.sense_kernel` with its
hysteresis memory, :func:`~rendezvous.core.kernels.control_kernel`, the robots'
limits (:func:`~rendezvous.core.kernels.limit_kernel`) and the actuation delay,
with the same operations on the same operands as the pipeline's fast path, so
the two agree to the last bit (tests/test_batch.py). The numpy reference is the
pipeline itself (``Pipeline(..., fast_path=False)``, equal to about 1e-13).

A loop over many worlds (:mod:`rendezvous.run.batch`) calls it once per world
and control step, from compiled code, without the per-step Python of the
pipeline. :meth:`rendezvous.run.pipeline.Pipeline.kernel_args` packs one
world's arguments: ``(cfg, state, out)``:

- ``cfg``: (informed (N,) bool, sense_informed (N,) bool, switch_radius_m,
  goal_x_m, goal_y_m, radius_m, hysteresis_m, tree_keys (T,) int64, use_tree,
  col_all, k_v (N,), k_w (N,), law (the 14 scalars of ``control_kernel`` after
  the gains), has_limits, v_max (N,), omega_max (N,), wheel_max (N,),
  wheel_radius (N,), track (N,), sense_delay D, act_delay A, heading_noise_rad,
  faults: (reach_m, position_noise_m, dropout_probability, hold) as
  :func:`~rendezvous.core.batch_sensing.batch_sense_kernel` takes them);
- ``state``: (seen (D+1, N, 3), seen_count (1,) int64, switch_on (1,) bool,
  active (N*N,) int64 hysteresis memory, active_len (1,) int64,
  queue (max(A, 1), N, 2), queue_count (1,) int64, streams (1, 5, 4) uint64 the
  run's heading, position and dropout streams (rows of
  :data:`~rendezvous.core.batch_sensing.STREAMS`), and for faulty sensing its dense
  memory: active (1, N, N) bool, held (1, N, N) bool, held_rel (1, N, N, 2)),
  updated in place;
- ``out``: (cmd (N, 2), phi (N,), cmd_limited (N, 2), cmd_applied (N, 2),
  adjacency (N, N) bool (j in N_i), grad (N, 2), theta_d, theta_err,
  theta_d_dot (N,)), written.
"""

from __future__ import annotations

import math

import numpy as np

from .batch_kernels import neighbour_row_buffers, wrap_kernel
from .batch_sensing import sense_pairs
from .kernels import control_kernel, limit_kernel, njit, sense_kernel
from .streams import normal

__all__ = ["pipeline_step", "pipeline_worlds"]


@njit
def _faulty_law(seen_pose, on, informed, sense_informed, radius, hysteresis, reach, noise,
                dropout, hold, tree_keys, use_tree, col_all, k_v, k_w, law, streams, dense,
                held, held_rel, adjacency, cmd, phi, grad, theta_d, theta_err, theta_d_dot):
    """Steps 3-4 of :func:`pipeline_step` with position noise or dropout: the run's faulty
    sensing, then the law on the measured poses or, where offsets are measured, on the
    neighbour rows of ``NavigationFunction.law_output`` (each sensed robot a virtual row
    at p_i + m_ij; the rows :N are the law's, whatever the other rows hold)."""
    n = seen_pose.shape[0]
    rows = np.empty(n, dtype=np.bool_)
    every = np.ones(n, dtype=np.bool_)
    for i in range(n):
        rows[i] = not sense_informed[i]
    d2m = np.empty((n, n))
    cnt1 = np.zeros((1, n), dtype=np.int64)
    js1 = np.empty((1, n, max(n, 1)), dtype=np.int64)
    mx1 = np.empty((1, n, max(n, 1)))
    my1 = np.empty((1, n, max(n, 1)))
    exact1 = np.empty(1, dtype=np.bool_)
    sense_pairs(0, 1, np.ones(1, dtype=np.bool_), seen_pose.reshape(1, n, 3), rows, every,
                radius, hysteresis, reach, noise, dropout, hold, streams, dense, held, held_rel,
                d2m, cnt1, js1, mx1, my1, exact1)  # one world: the run's
    cnt, js, mx, my, exact = cnt1[0], js1[0], mx1[0], my1[0], exact1[0]
    width = 1
    for i in range(n):
        width = max(width, cnt[i])
    idx = np.empty((n, width), dtype=np.intp)
    nbr_mask = np.zeros((n, width), dtype=np.bool_)
    col_mask = np.zeros((n, width), dtype=np.bool_)
    adjacency[:] = False
    for i in range(n):
        for s in range(width):
            idx[i, s] = i
        t = np.searchsorted(tree_keys, i * n)
        for q in range(cnt[i]):
            j = js[i, q]
            nb = True
            if use_tree:
                key = i * n + j
                while t < tree_keys.shape[0] and tree_keys[t] < key:
                    t += 1
                nb = t < tree_keys.shape[0] and tree_keys[t] == key
            idx[i, q] = j
            nbr_mask[i, q] = nb
            col_mask[i, q] = (col_all or nb) and on
            adjacency[i, j] = nb
    (gx, gy, gt, r_sense, delta1, delta2, alpha, eps_nh, r_work, k1, k2, dipole_side, step_dt,
     deadband) = law
    if exact:
        control_kernel(seen_pose, informed, idx, nbr_mask, col_mask, k_v, k_w, gx, gy, gt,
                       r_sense, delta1, delta2, alpha, eps_nh, r_work, k1, k2, dipole_side,
                       step_dt, deadband, cmd, phi, grad, theta_d, theta_err, theta_d_dot)
        return
    vpose, vinf, vidx, vnm, vcm, kv, kw = neighbour_row_buffers(n, width, informed)
    for i in range(n):
        ox = seen_pose[i, 0]
        oy = seen_pose[i, 1]
        vpose[i, 0] = ox
        vpose[i, 1] = oy
        vpose[i, 2] = seen_pose[i, 2]
        kv[i] = k_v[i]
        kw[i] = k_w[i]
        for s in range(width):
            v = n + i * width + s
            vnm[i, s] = nbr_mask[i, s]
            vcm[i, s] = col_mask[i, s]
            if s < cnt[i]:
                vpose[v, 0] = ox + mx[i, s]
                vpose[v, 1] = oy + my[i, s]
            else:
                vpose[v, 0] = ox + 0.0
                vpose[v, 1] = oy + 0.0
    control_kernel(vpose, vinf, vidx, vnm, vcm, kv, kw, gx, gy, gt, r_sense, delta1, delta2,
                   alpha, eps_nh, r_work, k1, k2, dipole_side, step_dt, deadband, cmd, phi,
                   grad, theta_d, theta_err, theta_d_dot)  # the rows :N


@njit
def pipeline_step(pose, cfg, state, out):
    """One control step of one world from its true poses ``pose`` (N, 3).

    Returns:
      The avoidance bit of this step (``PipelineStep.avoidance_on``); the commands
      are in ``out`` (module docstring).
    """
    (informed, sense_informed, switch_radius, goal_x, goal_y, radius, hysteresis, tree_keys,
     use_tree, col_all, k_v, k_w, law, has_limits, v_max, omega_max, wheel_max, lim_r,
     lim_track, d_sense, d_act, heading_noise, faults) = cfg
    (seen, seen_count, switch_on, active, active_len, queue, queue_count, streams, dense,
     held, held_rel) = state
    cmd, phi, cmd_lim, applied, adjacency, grad, theta_d, theta_err, theta_d_dot = out
    n = pose.shape[0]
    # 1. the avoidance switch (AvoidanceSwitch.update, true positions)
    if switch_on[0] and switch_radius > 0.0:
        inside = True
        for i in range(n):
            if informed[i]:
                dx = pose[i, 0] - goal_x
                dy = pose[i, 1] - goal_y
                if not math.sqrt(dx * dx + dy * dy) < switch_radius:
                    inside = False
        if inside:
            switch_on[0] = False
    on = switch_on[0]
    # 2. the measurement of d_sense periods ago (a deque of maxlen d_sense + 1), the
    # heading noise
    c = seen_count[0]
    seen[c % (d_sense + 1)] = pose
    seen_count[0] = c + 1
    old = seen[max(0, c - d_sense) % (d_sense + 1)]
    seen_pose = np.empty((n, 3))
    seen_pose[:] = old
    if heading_noise > 0.0:
        st = streams[0, 0]
        for i in range(n):
            seen_pose[i, 2] = wrap_kernel(old[i, 2] + normal(st, heading_noise))
    (gx, gy, gt, r_sense, delta1, delta2, alpha, eps_nh, r_work, k1, k2, dipole_side, step_dt,
     deadband) = law
    reach, noise, dropout, hold = faults
    if noise > 0.0 or dropout > 0.0:
        _faulty_law(seen_pose, on, informed, sense_informed, radius, hysteresis, reach, noise,
                    dropout, hold, tree_keys, use_tree, col_all, k_v, k_w, law, streams, dense,
                    held, held_rel, adjacency, cmd, phi, grad, theta_d, theta_err, theta_d_dot)
    else:
        # 3. the sensed graph (Sensing.update), its memory kept in a fixed buffer
        p = np.empty((n, 2))
        for i in range(n):
            p[i, 0] = old[i, 0]
            p[i, 1] = old[i, 1]
        m = active_len[0]
        pairs, in_nbr, _in_col, idx, nbr_mask, col_mask, keys = sense_kernel(
            p, radius, hysteresis, sense_informed, active[:m], tree_keys, use_tree, col_all)
        active[:keys.shape[0]] = keys
        active_len[0] = keys.shape[0]
        adjacency[:] = False
        for q in range(pairs.shape[0]):
            if in_nbr[q]:
                adjacency[pairs[q, 0], pairs[q, 1]] = True
        # 4. the law (NavigationFunction on the observation)
        if not on:
            col_mask[:] = False
        control_kernel(seen_pose, informed, idx, nbr_mask, col_mask, k_v, k_w, gx, gy, gt,
                       r_sense, delta1, delta2, alpha, eps_nh, r_work, k1, k2, dipole_side,
                       step_dt, deadband, cmd, phi, grad, theta_d, theta_err, theta_d_dot)
    # 5. the robots' limits
    if has_limits:
        limit_kernel(cmd, v_max, omega_max, wheel_max, lim_r, lim_track, cmd_lim)
    else:
        cmd_lim[:] = cmd
    # 6. the actuation delay (a queue of d_act commands; zero until it fills)
    if d_act == 0:
        applied[:] = cmd_lim
    else:
        c = queue_count[0]
        slot = c % d_act
        if c >= d_act:
            applied[:] = queue[slot]
        else:
            applied[:] = 0.0
        queue[slot] = cmd_lim
        queue_count[0] = c + 1
    return on


@njit(nogil=True)
def pipeline_worlds(lo, hi, row, active, poses, worlds, records, cmds, finite):
    """:func:`pipeline_step` for every active world ``b`` in [lo, hi), without the GIL.

    Args:
      lo, hi: the worlds of this call. row: the record index of this step, or -1.
      active: (B,) bool. poses: (B, N, 3) the worlds' true poses.
      worlds: per world ``(cfg, state, out)`` (module docstring).
      records: per world (pose (T, N, 3), cmd, cmd_limited, cmd_applied (T, N, 2),
        phi (T, N), collision_avoidance (T,) bool, adjacency (T, N, N) bool), the
        loop's record (``rendezvous.run.loop.Recorder``), row ``row`` written.
      cmds: (B, N, 2) the commands applied now, written. finite: (B,) whether they
        are finite, written.
    """
    for b in range(lo, hi):
        if not active[b]:
            continue
        cfg, state, out = worlds[b]
        on = pipeline_step(poses[b], cfg, state, out)
        cmds[b] = out[3]
        ok = True
        for x in out[3].flat:
            if not math.isfinite(x):
                ok = False
        finite[b] = ok
        if row >= 0:
            r_pose, r_cmd, r_lim, r_app, r_phi, r_on, r_adj = records[b]
            r_pose[row] = poses[b]
            r_cmd[row] = out[0]
            r_lim[row] = out[2]
            r_app[row] = out[3]
            r_phi[row] = out[1]
            r_on[row] = on
            r_adj[row] = out[4]
