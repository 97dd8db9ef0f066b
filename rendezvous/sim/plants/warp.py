"""The team's MuJoCo model on MuJoCo Warp (optional: ``pip install 'rendezvous[gpu]'``).

MuJoCo Warp (``mujoco-warp`` 4.0.0 with ``warp-lang``) runs many worlds of one
model as Warp kernels, on a GPU or, slowly (about 10-20 ms a ``paper`` step
here), on Warp's CPU device, which is enough to test it. :func:`rollout` steps
worlds of a model with given motor torques and returns their positions; the
test (tests/test_warp.py) holds it to the MuJoCo C trajectory of ``paper``.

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

__all__ = ["unavailable", "rollout"]


def unavailable() -> str | None:
    """Why MuJoCo Warp cannot be used here, or None when it can."""
    try:
        import mujoco_warp  # noqa: F401
        import warp  # noqa: F401
    except ImportError as e:  # the optional extra is not installed
        return f"MuJoCo Warp is not installed (pip install 'rendezvous[gpu]'): {e}"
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
