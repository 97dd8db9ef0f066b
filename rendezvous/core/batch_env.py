"""One step of the kinematic vector environment, world by world, in one compiled call.

:func:`batch_env_step` runs, for each block of :data:`BLOCK` worlds of ``[lo, hi)`` in
turn, the batched kernels in the order of a step (:mod:`rendezvous.env.kinematic_vector`):
actions clipped to the box and scaled to commands, the robots' limits
(:func:`~rendezvous.core.batch_kernels.batch_limit_kernel`), the actuation delay
(:func:`~rendezvous.core.batch_sensing.batch_delay_kernel`), the unicycle
(:func:`~rendezvous.core.batch_kernels.batch_unicycle_kernel`), the ideal wheel speeds
(:func:`~rendezvous.core.batch_kernels.batch_wheel_kernel`), the sensors
(:func:`~rendezvous.core.batch_sensing.batch_measure_kernel`), sensing and the local view
(:func:`~rendezvous.core.batch_sensing.batch_sense_kernel`), the reward and termination
(:func:`~rendezvous.core.batch_kernels.batch_reward_kernel`). Each block's data stay in
the cache from one stage to the next, and one call (releasing the GIL) does a chunk's
whole step; the stages are the kernels the env used to call one by one, so the result is
theirs bit for bit.
"""

from __future__ import annotations

from .batch_kernels import (
    batch_limit_kernel,
    batch_reward_kernel,
    batch_unicycle_kernel,
    batch_wheel_kernel,
)
from .batch_sensing import batch_delay_kernel, batch_measure_kernel, batch_sense_kernel
from .kernels import clip_value, njit

__all__ = ["batch_env_step", "clip_value", "BLOCK"]

BLOCK = 256
"""Worlds a block of :func:`batch_env_step` takes through every stage (about 400 KB of
state: the caches keep it from one stage to the next)."""


@njit(nogil=True)
def batch_env_step(lo, hi, actions, low, high, scale, has_limits, v_max, omega_max, wheel_max,
                   lim_r, lim_track, tol, cmd, lim, queue, qcount, applied, pose, dt, new, finite,
                   r, track, wheels, every, measured, ring, rcount, heading_noise, seen, sense_args,
                   streams, active, held, held_rel, avoidance, heading, rel, mask, in_set,
                   goal_rel, informed_out, avoid_out, reward_args, edges, reward, code, dual,
                   twin):
    """One control step of worlds [lo, hi).

    Args:
      actions: (B, N, 2) actions; low, high: (N, 2) the action box (+-inf: none), as
        ``np.clip(actions, low, high)`` clips; scale: (N, 2): the commands are the clipped
        actions times ``scale`` (the ``"unicycle"`` mode's (v_max, omega_max); ones when
        ``actions`` are commands already), into ``cmd`` (B, N, 2).
      has_limits, v_max .. lim_track, tol: :func:`~.batch_kernels.batch_limit_kernel`
        into ``lim``. queue, qcount: the actuation delay (A >= 1, else ``queue.shape[1]``
        is 0: none) into ``applied``.
      pose: (B, N, 3) the poses; dt: the control period, s; new, finite: the next poses
        and whether finite (:meth:`KinematicBatchPlant.advance
        <rendezvous.sim.plants.kinematic_batch.KinematicBatchPlant.advance>`).
      r, track: (N,) m; wheels: (B, N, 2) the ideal wheel speeds of the command applied.
      every: (B,) bool, all True (every world senses).
      measured: a sensing delay or heading noise: ``ring``, ``rcount``,
        ``heading_noise`` into ``seen`` (:func:`~.batch_sensing.batch_measure_kernel`).
      sense_args: the 15 scalars and arrays of
        :func:`~.batch_sensing.batch_sense_kernel` from ``radius`` to ``switch_radius``;
        streams .. avoid_out: its state and outputs.
      reward_args: the 13 arguments of :func:`~.batch_kernels.batch_reward_kernel` from
        ``informed`` to ``individual``; edges: (B, N, N) bool; reward (B, N), code (B,):
        written.
      dual, twin: with ``dual``, the 8 arrays of ``twin`` (``wheels``, ``heading`` ..
        ``avoid_out``'s shapes, in that order) get the same rows, block by block while they
        are in the cache (the auto-reset's copy); else ``twin`` is not touched.
    """
    n = pose.shape[1]
    delayed = queue.shape[1] > 0
    for b0 in range(lo, hi, BLOCK):
        b1 = min(b0 + BLOCK, hi)
        for b in range(b0, b1):
            for i in range(n):
                for k in range(2):
                    cmd[b, i, k] = clip_value(actions[b, i, k], low[i, k], high[i, k]) \
                        * scale[i, k]
        src = cmd
        if has_limits:
            batch_limit_kernel(b0, b1, cmd, v_max, omega_max, wheel_max, lim_r, lim_track, tol,
                               lim)
            src = lim
        if delayed:
            batch_delay_kernel(b0, b1, src, queue, qcount, applied)
            src = applied
        batch_unicycle_kernel(b0, b1, pose, src, dt, new, finite)
        batch_wheel_kernel(b0, b1, src, r, track, wheels)
        sp = new
        if measured:
            batch_measure_kernel(b0, b1, new, every, ring, rcount, heading_noise, streams, seen)
            sp = seen
        batch_sense_kernel(b0, b1, new, sp, every, *sense_args, streams, active, held, held_rel,
                           avoidance, heading, rel, mask, in_set, goal_rel, informed_out,
                           avoid_out)
        batch_reward_kernel(b0, b1, new, avoidance, edges, *reward_args, reward, code)
        if dual:
            twin[0][b0:b1] = wheels[b0:b1]
            twin[1][b0:b1] = heading[b0:b1]
            twin[2][b0:b1] = rel[b0:b1]
            twin[3][b0:b1] = mask[b0:b1]
            twin[4][b0:b1] = in_set[b0:b1]
            twin[5][b0:b1] = goal_rel[b0:b1]
            twin[6][b0:b1] = informed_out[b0:b1]
            twin[7][b0:b1] = avoid_out[b0:b1]
