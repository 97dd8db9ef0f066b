"""Sensing over a world axis, with the lab's faults: delay, noise, dropout, hysteresis, view.

The sensing stage of :class:`rendezvous.run.pipeline.Pipeline` (``Pipeline.sense``)
and the actuation delay (``Pipeline.act``) for B worlds, as compiled kernels over
the worlds ``[lo, hi)`` of a call (they release the GIL: chunks of worlds run on
several threads, :class:`rendezvous.core.parallel.WorldPool`). Per world and step:

1. :func:`batch_measure_kernel`: the poses the sensors report are those of
   ``delay_steps`` control periods ago (``perturbations.sensing.delay_steps``), with
   Gaussian heading noise (``heading_noise_rad``) drawn from the world's
   ``sensing.heading`` stream.
2. :func:`batch_sense_kernel`: the avoidance switch (true positions of the informed
   robots); who each robot senses (R, hysteresis h), on the exact distance or, with
   measurement faults, as :meth:`Sensing._update_faulty
   <rendezvous.core.sensing.Sensing>` decides it: relative-position noise
   (``sensing.position`` stream), then dropout (``sensing.dropout`` stream), modes
   ``"absent"`` and ``"hold"``; then the local view
   (:func:`rendezvous.policies.base.local_view`: K slots, the K nearest of more).
3. :func:`batch_delay_kernel`: the command reaches the plant ``delay_steps``
   periods later (``perturbations.actuation.delay_steps``), zero before.

A world's draws are the run's: per step, each robot's heading noise, then every
candidate pair (i, j) of a sensing row i (increasing i, then j; candidates are the
pairs closer than R + h + 6 sigma) draws its x and y noise and its loss, from the
streams of its row: ``rows_a`` rows from the run's streams, the others from
streams of their own (:data:`STREAMS`; states of :mod:`rendezvous.core.streams`, drawn
as numpy draws). So a world whose ``rows_a`` are the rows a run senses (the
followers, for the paper's law) draws exactly the run's numbers.

State per world: the hysteresis memory ``active`` (N, N) (j sensed by i at the last
update), the held measurements of ``"hold"`` (``held`` (N, N), ``held_rel`` (N, N,
2)), the switch bit, the measurement ring (D + 1 poses) and the command queue.
Compared with the numpy code world by world, bit for bit
(``tests/test_batch_kernels.py``); teams of N <= 64 (above, the run's sensing finds
candidates with a KD-tree, which may decide a pair at R + h to the last bit the
other way).
"""

from __future__ import annotations

import math

import numpy as np

from .batch_kernels import wrap_kernel
from .kernels import njit
from .streams import next_double_words, normal, normal_words

__all__ = ["batch_measure_kernel", "batch_sense_kernel", "batch_delay_kernel", "sense_pairs",
           "sqrt_below", "STREAMS", "SENSE_BLOCK"]

SENSE_BLOCK = 64
"""Worlds of one :func:`sense_pairs` call in :func:`batch_sense_kernel`."""

STREAMS = ("sensing.heading", "sensing.position", "sensing.dropout",
           "sensing.position.informed", "sensing.dropout.informed")
"""The sub-streams of a world's ``streams`` rows (:mod:`rendezvous.core.streams` states):
the run's heading noise, position noise and dropout, then position noise and dropout of
the rows a run does not sense (the informed robots', for the paper's law)."""


@njit(nogil=True)
def batch_measure_kernel(lo, hi, pose, worlds, ring, count, heading_noise, streams, seen):
    """What the sensors of each world in ``worlds`` report now (``Pipeline.sense``'s start).

    Args:
      lo, hi: the worlds of this call. pose: (B, N, 3) true poses now.
      worlds: (B,) bool, the worlds that sense now.
      ring: (B, D + 1, N, 3) the last D + 1 poses, D = the sensing delay; count: (B,)
        int, poses pushed since the world's reset (0 after a reset); both updated.
      heading_noise: std of the heading noise, rad (0 = none).
      streams: (B, S, 4) uint64 the worlds' stream states (:data:`STREAMS`; row 0,
        ``sensing.heading``, read when ``heading_noise`` > 0), advanced.
      seen: (B, N, 3) the measured poses: those of D periods ago (or of the reset),
        headings with noise, wrapped to (-pi, pi]; written.
    """
    d1 = ring.shape[1]
    n = pose.shape[1]
    for b in range(lo, hi):
        if not worlds[b]:
            continue
        c = count[b]
        slot = c % d1
        for i in range(n):
            for k in range(3):
                ring[b, slot, i, k] = pose[b, i, k]
        count[b] = c + 1
        old = max(0, c - (d1 - 1)) % d1
        for i in range(n):
            for k in range(3):
                seen[b, i, k] = ring[b, old, i, k]
        if heading_noise > 0.0:
            st = streams[b, 0]
            for i in range(n):
                seen[b, i, 2] = wrap_kernel(seen[b, i, 2] + normal(st, heading_noise))


@njit(inline=True)
def sqrt_below(d2, r):
    """``math.sqrt(d2) < r``, exactly, mostly without the square root: d2 clearly below or
    above r^2 (a 1e-9 relative margin, far beyond the roundings of r^2 and of the root)
    decides it; only the d2 near r^2 take the root."""
    r2 = r * r
    if d2 < r2 * (1.0 - 1e-9):
        return True
    if d2 > r2 * (1.0 + 1e-9):
        return False
    return math.sqrt(d2) < r


@njit
def sense_pairs(b0, b1, worlds, p, rows, rows_a, radius, hysteresis, reach, noise, dropout, hold,
                streams, active, held, held_rel, d2m, cnt, js, mx, my, exact):
    """Who each sensing row of the worlds ``[b0, b1)`` senses now, and where it measures them.

    Row i (``rows[i]``) senses j (increasing j) as :class:`~rendezvous.core.sensing.Sensing`
    decides: exact, d_ij < R or d_ij < R + h with j sensed at the last update; with faults
    (``noise`` or ``dropout`` > 0), as the module docstring says, row i drawing from the
    ``*_a`` states (``rows_a[i]``) or the ``*_b`` ones. One call takes a block of worlds,
    not one (a call's fixed cost, its arrays' reference counts, is paid once for them).

    Args:
      b0, b1: the worlds; worlds: (B,) bool, those of them that sense now (the others are
        not touched). p: (B, N, >= 2) measured positions, m. rows, rows_a: (N,) bool.
      radius, hysteresis, reach, noise, dropout, hold: as :func:`batch_sense_kernel`.
      streams: (B', S, 4) uint64 stream states (:data:`STREAMS`): world b's row b, or row 0
        when B' = 1; advanced when drawn.
      active: (B, N, N) bool memory; held (B', N, N) bool, held_rel (B', N, N, 2), world
        b's row b (``hold``; else not read): updated.
      d2m: (N, N) scratch. cnt: (W, N) int, js: (W, N, N) int, mx, my: (W, N, N), W >=
        b1 - b0: written, world b's row b - b0: its row i's ``cnt[b - b0, i]`` sensed
        robots ``js[b - b0, i, :cnt[b - b0, i]]`` at measured offsets (mx, my), m.
      exact: (W,) bool, written: whether every ``rows_a`` row of world b measured
        exactly (no noise, no held value).
    """
    n = p.shape[1]
    faulty = noise > 0.0 or dropout > 0.0
    big = radius + hysteresis
    reach2 = reach * reach
    for b in range(b0, b1):
        if not worlds[b]:
            continue
        w = b - b0
        sb = b if streams.shape[0] > 1 else 0
        hb = b if hold else 0
        for i in range(n):  # squared distances, each pair once (they are symmetric)
            for j in range(i + 1, n):
                dx = p[b, i, 0] - p[b, j, 0]
                dy = p[b, i, 1] - p[b, j, 1]
                d2 = dx * dx + dy * dy
                d2m[i, j] = d2
                d2m[j, i] = d2
        if not faulty:  # the exact rule: the common case, kept tight
            for i in range(n):
                c = 0
                if rows[i]:
                    for j in range(n):
                        if j == i:
                            continue
                        d2 = d2m[i, j]
                        keep = d2 < reach2 and ((hysteresis > 0.0 and active[b, i, j])
                                                or sqrt_below(d2, radius))
                        active[b, i, j] = keep
                        if keep:
                            js[w, i, c] = j
                            mx[w, i, c] = p[b, j, 0] - p[b, i, 0]
                            my[w, i, c] = p[b, j, 1] - p[b, i, 1]
                            c += 1
                cnt[w, i] = c
            exact[w] = True
            continue
        exact_w = noise == 0.0
        for i in range(n):
            c = 0
            if not rows[i]:
                cnt[w, i] = 0
                continue
            g = 1 if rows_a[i] else 3  # row i's position noise state
            gd = g + 1  # and its dropout state
            # the states' words in locals for the row (registers), written back after it
            g_hi, g_lo, g_ih, g_il = streams[sb, g, 0], streams[sb, g, 1], streams[sb, g, 2], \
                streams[sb, g, 3]
            d_hi, d_lo, d_ih, d_il = streams[sb, gd, 0], streams[sb, gd, 1], streams[sb, gd, 2], \
                streams[sb, gd, 3]
            for j in range(n):
                if j == i:
                    continue
                d2 = d2m[i, j]
                if not d2 < reach2:
                    active[b, i, j] = False
                    if hold:
                        held[hb, i, j] = False
                    continue
                rx = p[b, j, 0] - p[b, i, 0]
                ry = p[b, j, 1] - p[b, i, 1]
                if noise > 0.0:
                    ex, g_hi, g_lo = normal_words(g_hi, g_lo, g_ih, g_il, noise)
                    ey, g_hi, g_lo = normal_words(g_hi, g_lo, g_ih, g_il, noise)
                    rx = rx + ex
                    ry = ry + ey
                m2 = rx * rx + ry * ry  # the measured distance: sqrt(m2)
                was = active[b, i, j]
                keep = sqrt_below(m2, radius) or (hysteresis > 0.0 and was
                                                  and sqrt_below(m2, big))
                seen_now = keep
                memory = keep
                if dropout > 0.0:
                    u, d_hi, d_lo = next_double_words(d_hi, d_lo, d_ih, d_il)
                    lost = u < dropout
                    if lost:
                        memory = was
                    seen_now = keep and not lost
                    if hold and lost and was and held[hb, i, j]:
                        rx = held_rel[hb, i, j, 0]
                        ry = held_rel[hb, i, j, 1]
                        seen_now = True
                        if rows_a[i]:
                            exact_w = False
                active[b, i, j] = memory
                if hold:
                    held[hb, i, j] = seen_now
                    if seen_now:
                        held_rel[hb, i, j, 0] = rx
                        held_rel[hb, i, j, 1] = ry
                if seen_now:
                    js[w, i, c] = j
                    mx[w, i, c] = rx
                    my[w, i, c] = ry
                    c += 1
            streams[sb, g, 0], streams[sb, g, 1] = g_hi, g_lo
            streams[sb, gd, 0], streams[sb, gd, 1] = d_hi, d_lo
            cnt[w, i] = c
        exact[w] = exact_w


@njit(nogil=True)
def batch_sense_kernel(lo, hi, pose, seen, worlds, radius, hysteresis, reach, noise, dropout,
                       hold, informed, rows_a, tree, use_tree, round_trip, goal_x, goal_y,
                       goal_theta, switch_radius, streams, active, held, held_rel, avoidance,
                       heading, rel, mask, in_set, goal_rel, informed_out, avoid_out):
    """Sense every world in ``worlds``: the switch, the sensed robots (faults), the local view.

    Every robot senses (informed rows too, as the environments observe). Exact
    sensing: i senses j when d_ij < R, or d_ij < R + h and it sensed j at the last
    update. With faults (``noise`` > 0 or ``dropout`` > 0), as the run's faulty
    sensing: candidates closer than ``reach``; the measured offset p_j - p_i + noise
    decides (d < R, or d < R + h and sensed before); a lost measurement keeps the
    memory as it was and, with ``hold``, the robot at its last value received.
    Slots in increasing j; the view keeps the K nearest (measured distance; ties:
    lower j) of more than K.

    Args:
      lo, hi: the worlds of this call.
      pose: (B, N, 3) true poses (the switch). seen: (B, N, 3) measured poses
        (:func:`batch_measure_kernel`; may be ``pose``).
      worlds: (B,) bool, the worlds to sense now.
      radius, hysteresis: R and h, m. reach: the candidates' radius, m: R + h, plus
        6 sigma with position noise (as the run computes it).
      noise: std of the position noise per axis, m. dropout: loss probability.
      hold: dropout mode ``"hold"`` (else ``"absent"``).
      informed: (N,) bool. rows_a: (N,) bool, rows drawing from the ``*_a`` streams.
      tree: (N, N) bool, tree[i, j]: j is a parent of i. use_tree: topology == "tree".
      round_trip: when a world's step measures inexactly (noise on, or an ``rows_a``
        row holds a value), every slot holds (p_i + m_ij) - p_i (p_i measured, m_ij
        the measured offset: what the run's law computes with, within an ulp of m_ij);
        else m_ij itself.
      goal_x, goal_y, goal_theta: p* (m), theta* (rad). switch_radius: m (0 = stays on).
      streams: (B, S, 4) uint64 the worlds' stream states (:data:`STREAMS`: rows 1, 2
        for ``rows_a`` rows, 3, 4 for the others; read when on), advanced.
      active: (B, N, N) bool hysteresis memory, updated. held: (B, N, N) bool, held_rel:
        (B, N, N, 2) the last measurements received (``hold``; else any shape), updated.
      avoidance: (B,) bool the switch (once off, stays off), updated.
      heading: (B, N) measured headings, rel: (B, N, K, 2), mask, in_set: (B, N, K)
        (float 0/1), goal_rel: (B, N, 3), informed_out, avoid_out: (B, N) (float 0/1):
        the local observation, written.
    """
    n = pose.shape[1]
    every = np.ones(n, dtype=np.bool_)
    d2m = np.empty((n, n))
    w_max = max(1, min(SENSE_BLOCK, hi - lo))
    cnt = np.zeros((w_max, n), dtype=np.int64)
    js = np.empty((w_max, n, max(n, 1)), dtype=np.int64)
    mx = np.empty((w_max, n, max(n, 1)))
    my = np.empty((w_max, n, max(n, 1)))
    exact = np.empty(w_max, dtype=np.bool_)
    k = rel.shape[2]
    for b0 in range(lo, hi, w_max):
        b1 = min(b0 + w_max, hi)
        for b in range(b0, b1):
            # the switch reads the true positions of the informed robots
            if worlds[b] and avoidance[b] and switch_radius > 0.0:
                inside = True
                for i in range(n):
                    if informed[i]:
                        ex = pose[b, i, 0] - goal_x
                        ey = pose[b, i, 1] - goal_y
                        if not math.sqrt(ex * ex + ey * ey) < switch_radius:
                            inside = False
                if inside:
                    avoidance[b] = False
        sense_pairs(b0, b1, worlds, seen, every, rows_a, radius, hysteresis, reach, noise,
                    dropout, hold, streams, active, held, held_rel, d2m, cnt, js, mx, my,
                    exact)
        for b in range(b0, b1):
            if not worlds[b]:
                continue
            w = b - b0
            on = avoidance[b]
            trip = round_trip and not exact[w]
            # the local view: the K nearest, in increasing j
            for i in range(n):
                c = cnt[w, i]
                slot = 0
                for q in range(c):
                    if c > k:
                        dq = math.sqrt(mx[w, i, q] * mx[w, i, q] + my[w, i, q] * my[w, i, q])
                        rank = 0
                        for p in range(c):
                            dp = math.sqrt(mx[w, i, p] * mx[w, i, p] + my[w, i, p] * my[w, i, p])
                            if dp < dq or (dp == dq and p < q):
                                rank += 1
                        if rank >= k:
                            continue
                    j = js[w, i, q]
                    if trip:
                        px = seen[b, i, 0]
                        py = seen[b, i, 1]
                        rel[b, i, slot, 0] = (px + mx[w, i, q]) - px
                        rel[b, i, slot, 1] = (py + my[w, i, q]) - py
                    else:
                        rel[b, i, slot, 0] = mx[w, i, q]
                        rel[b, i, slot, 1] = my[w, i, q]
                    mask[b, i, slot] = 1.0
                    nb = (not informed[i]) and ((not use_tree) or tree[i, j])
                    in_set[b, i, slot] = 1.0 if nb else 0.0
                    slot += 1
                for s in range(slot, k):  # zero padding
                    rel[b, i, s, 0] = 0.0
                    rel[b, i, s, 1] = 0.0
                    mask[b, i, s] = 0.0
                    in_set[b, i, s] = 0.0
                if informed[i]:
                    goal_rel[b, i, 0] = goal_x - seen[b, i, 0]
                    goal_rel[b, i, 1] = goal_y - seen[b, i, 1]
                    goal_rel[b, i, 2] = wrap_kernel(goal_theta - seen[b, i, 2])
                else:
                    goal_rel[b, i, 0] = 0.0
                    goal_rel[b, i, 1] = 0.0
                    goal_rel[b, i, 2] = 0.0
                heading[b, i] = seen[b, i, 2]
                informed_out[b, i] = 1.0 if informed[i] else 0.0
                avoid_out[b, i] = 1.0 if on else 0.0


@njit(nogil=True)
def batch_delay_kernel(lo, hi, cmd, queue, count, out):
    """The command each world's robots receive now (``Pipeline.act``), worlds [lo, hi).

    Args:
      cmd: (B, N, 2) the commands given now. queue: (B, A, N, 2) the last A commands,
        A = the actuation delay (0: none); count: (B,) int, commands given since the
        world's reset; both updated.
      out: (B, N, 2) the command of A periods ago, zero before the queue fills; written.
    """
    a = queue.shape[1]
    for b in range(lo, hi):
        if a == 0:
            out[b] = cmd[b]
            continue
        c = count[b]
        slot = c % a
        for i in range(cmd.shape[1]):
            for k in range(2):
                out[b, i, k] = queue[b, slot, i, k] if c >= a else 0.0
                queue[b, slot, i, k] = cmd[b, i, k]
        count[b] = c + 1
