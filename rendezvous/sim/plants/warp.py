"""The team's MuJoCo model on MuJoCo Warp (optional: the ``gpu`` extra).

MuJoCo Warp (``mujoco-warp`` 4.0.0 with ``warp-lang``) runs many worlds of one
model as Warp kernels, on a GPU or, slowly (about 10-20 ms a ``paper`` step
here), on Warp's CPU device, which is enough to test it. :func:`rollout` steps
worlds of a model with given motor torques and returns their positions;
:func:`rollout_driven` runs the MuJoCo plant's multi-rate step with its motor driver
as a Warp kernel, from commands. The tests (tests/test_warp.py) hold both to the
MuJoCo C trajectory of ``paper``.

What MuJoCo Warp does differently from the C library (mujoco-warp 4.0.0):

- **float32**: the state and every kernel are single precision, so a trajectory
  leaves the C one's (float64) from the first step and the closed loop's chaotic
  outcomes differ world by world; compare success rates, never trajectories.
- **contact forces** are read with ``mujoco_warp.contact_force`` on the device,
  for contact ids of the batch's pooled contact arrays (``d.contact.worldid``
  says whose), not ``mj_contactForce`` on one ``MjData``; the contact arrays have
  a fixed capacity (``nconmax`` / ``naconmax`` of ``put_data``).
- **unsupported**: ``put_model`` raises NotImplementedError for options it lacks
  (the plugin kinds, the noslip solver with some integrators, some flex
  features); the ``paper`` model (implicitfast, elliptic cones, Newton) loads.
  There is no ``data.warning`` to read after a step: a NaN state stays NaN.
- **compilation**: the first step compiles the kernels (30-100 s on 2 CPU cores),
  cached on disk in Warp's kernel cache (``warp.config.kernel_cache_dir``,
  ``~/.cache/warp``): a clean machine pays it once, later processes load in a
  few seconds.
"""

from __future__ import annotations

import numpy as np

from ...errors import install_hint

__all__ = ["unavailable", "rollout", "rollout_driven"]


def unavailable() -> str | None:
    """Why MuJoCo Warp cannot be used here, or None when it can."""
    try:
        import mujoco_warp  # noqa: F401
        import warp  # noqa: F401
    except ImportError as e:  # the optional extra is not installed
        return f"MuJoCo Warp is not installed ({install_hint('gpu')}): {e}"
    return None


def rollout(model, data, ctrl, *, every: int = 1, device: str | None = None) -> np.ndarray:
    """Step MuJoCo Warp from ``data``'s state with the torques ``ctrl``; return positions.

    Args:
      model: the ``mujoco.MjModel``. data: the ``MjData`` to start from (its state).
      ctrl: (S, nu) or (S, W, nu) the controls of every physics step (W worlds; all
        start from ``data``).
      every: return the positions after every ``every``-th step.
      device: a Warp device (``"cpu"``, ``"cuda:0"``); default Warp's.

    Returns:
      (S // every, W, nq) float64 ``qpos`` after steps every, 2 every, ... (W = 1 for
      a 2-D ``ctrl``).
    """
    import warp as wp

    wp.config.quiet = True  # no banner and no compile log on stdout
    wp.config.log_level = max(wp.config.log_level, wp.LOG_WARNING)
    import mujoco_warp as mjw

    ctrl = np.asarray(ctrl, dtype=np.float32)
    if ctrl.ndim == 2:
        ctrl = ctrl[:, None, :]
    steps, nworld, nu = ctrl.shape
    if nu != model.nu:
        raise ValueError(f"ctrl must have {model.nu} controls per step, got {nu}")
    out = []
    with wp.ScopedDevice(device):
        m = mjw.put_model(model)
        d = mjw.put_data(model, data, nworld=nworld)
        buf = wp.empty((nworld, nu), dtype=wp.float32)
        for s in range(steps):
            buf.assign(ctrl[s])
            wp.copy(d.ctrl, buf)
            mjw.step(m, d)
            if (s + 1) % every == 0:
                out.append(d.qpos.numpy().astype(np.float64))
    return np.asarray(out).reshape(-1, nworld, model.nq)


_KERNELS: dict = {}


def _driver_kernel():
    """The motor driver's tick (``rendezvous.core.kernels.driver_tick``) as a Warp kernel
    over (world, robot), float32: reads the wheels of ``qpos`` / ``qvel``, writes
    ``ctrl``, on the device (no host round trip per physics step)."""
    if "tick" in _KERNELS:
        return _KERNELS["tick"]
    import warp as wp

    @wp.kernel
    def tick_kernel(qpos: wp.array2d(dtype=wp.float32), qvel: wp.array2d(dtype=wp.float32),
                    ctrl: wp.array2d(dtype=wp.float32), wq: wp.array2d(dtype=wp.int32),
                    wv: wp.array2d(dtype=wp.int32), wa: wp.array2d(dtype=wp.int32),
                    target: wp.array3d(dtype=wp.float32),
                    state: wp.array4d(dtype=wp.float32), hist: wp.array4d(dtype=wp.float32),
                    prm: wp.array2d(dtype=wp.float32), tick: int, has_accel: int,
                    any_quantized: int, all_quantized: int, has_cap: int, dt: float):
        w, i = wp.tid()
        hlen = hist.shape[1]
        if has_accel != 0:
            d0 = target[w, i, 0] - state[w, 1, i, 0]
            d1 = target[w, i, 1] - state[w, 1, i, 1]
            peak = wp.max(wp.abs(d0), wp.abs(d1))
            f = wp.min(1.0, prm[i, 0] / wp.max(peak, 1e-30))
            state[w, 1, i, 0] = state[w, 1, i, 0] + f * d0
            state[w, 1, i, 1] = state[w, 1, i, 1] + f * d1
        else:
            state[w, 1, i, 0] = target[w, i, 0]
            state[w, 1, i, 1] = target[w, i, 1]
        win = int(prm[i, 4])
        for k in range(2):
            speed = qvel[w, wv[i, k]]
            meas = speed
            if any_quantized != 0:
                counts = wp.floor(qpos[w, wq[i, k]] * prm[i, 2])
                hist[w, tick % hlen, i, k] = counts
                est = float(0.0)  # noqa: UP018 - a Warp local assigned in branches
                if tick >= hlen - 1:
                    est = (counts - hist[w, (tick - win) % hlen, i, k]) * prm[i, 5]
                else:
                    wi = wp.min(win, tick)
                    est = ((counts - hist[w, (tick - wi) % hlen, i, k]) * prm[i, 3]
                           / (float(wp.max(wi, 1)) * dt))
                if all_quantized != 0 or prm[i, 1] != 0.0:
                    meas = est
            tau_s = prm[i, 6]
            ratio = speed * prm[i, 7]
            hi = wp.min(wp.max(tau_s - tau_s * ratio, -tau_s), tau_s)
            lo = wp.min(wp.max(-tau_s - tau_s * ratio, -tau_s), tau_s)
            if has_cap != 0:
                cap = prm[i, 8]
                hi = wp.min(wp.max(hi, -cap), cap)
                lo = wp.min(wp.max(lo, -cap), cap)
            err = state[w, 1, i, k] - meas
            integral = state[w, 2, i, k] + err * dt
            p_term = prm[i, 9] * err
            raw = p_term + prm[i, 10] * integral
            if (raw > hi and err > 0.0) or (raw < lo and err < 0.0):
                integral = state[w, 2, i, k]
            state[w, 2, i, k] = integral
            out = p_term + prm[i, 10] * integral
            tau = wp.min(wp.max(out, lo), hi)
            state[w, 4, i, k] = meas
            state[w, 5, i, k] = lo
            state[w, 6, i, k] = hi
            state[w, 3, i, k] = tau
            ctrl[w, wa[i, k]] = tau

    _KERNELS["tick"] = tick_kernel
    return tick_kernel


def rollout_driven(plant, cmds, *, device: str | None = None) -> np.ndarray:
    """The MuJoCo plant's multi-rate step on MuJoCo Warp, its motor driver a Warp kernel.

    Every control period, the commands (v, omega) of each world are mapped to wheel
    references on the host (:func:`rendezvous.core.kernels.driver_command`, once a
    period); every motor tick the driver kernel (:func:`_driver_kernel`) and every
    physics step ``mujoco_warp.step`` run on the device, with no host round trip
    between them. Floor patches, stuck wheels, contact-force signals and the
    warning checks of :class:`~rendezvous.sim.plants.mujoco.MujocoPlant` are not
    ported (the plant's own figures, mismatch and torque clamp are).

    Args:
      plant: a reset :class:`~rendezvous.sim.plants.mujoco.MujocoPlant` (its model, its
        state as the start of every world, its driver's figures and rates).
      cmds: (K, N, 2) or (K, W, N, 2) v (m/s), omega (rad/s) per control period.
      device: a Warp device; default Warp's.

    Returns:
      (K, W, nq) float64 ``qpos`` at the end of every control period.
    """
    import warp as wp

    wp.config.quiet = True
    wp.config.log_level = max(wp.config.log_level, wp.LOG_WARNING)
    import mujoco_warp as mjw

    from ...core.kernels import driver_command

    cmds = np.asarray(cmds, dtype=float)
    if cmds.ndim == 3:
        cmds = cmds[:, None]
    steps, nworld, n, _ = cmds.shape
    drv = plant.driver
    state0, _sat, hist0, _tick, prm, has_accel, any_q, all_q, has_cap, dt = drv.kernel_args()
    r, track, wmax, _target, _saturation = drv.command_kernel_args()
    built = plant.built
    idx = [np.ascontiguousarray(a, dtype=np.int32) for a in (
        built.wheel_qpos_adr, built.wheel_qvel_adr, built.actuator_ids)]
    ticks, m = plant._k, plant._m
    kernel = _driver_kernel()
    out = []
    with wp.ScopedDevice(device):
        mw = mjw.put_model(plant.model)
        dw = mjw.put_data(plant.model, plant.data, nworld=nworld)
        wq, wv, wa = (wp.array(a, dtype=wp.int32) for a in idx)
        state = wp.zeros((nworld, *state0.shape), dtype=wp.float32)
        hist = wp.zeros((nworld, *hist0.shape), dtype=wp.float32)
        prm_d = wp.array(prm.astype(np.float32), dtype=wp.float32)
        target_h = np.zeros((nworld, n, 2))
        target_d = wp.zeros((nworld, n, 2), dtype=wp.float32)
        sat = np.zeros(n)
        tick = 0
        for k in range(steps):
            for w in range(nworld):  # the period's wheel references (host, once a period)
                driver_command(np.ascontiguousarray(cmds[k, w]), r, track, wmax, target_h[w], sat)
            target_d.assign(target_h.astype(np.float32))
            for _ in range(ticks):
                wp.launch(kernel, dim=(nworld, n),
                          inputs=[dw.qpos, dw.qvel, dw.ctrl, wq, wv, wa, target_d, state, hist,
                                  prm_d, tick, int(has_accel), int(any_q), int(all_q),
                                  int(has_cap), float(dt)])
                tick += 1
                for _ in range(m):
                    mjw.step(mw, dw)
            out.append(dw.qpos.numpy().astype(np.float64))
    return np.asarray(out)
