"""The environments' camera helpers: the ``overview`` camera's framing and frame, and
freeing a physics' rendering contexts (used by the dm_control, Gymnasium and
PettingZoo environments)."""

from __future__ import annotations

import math

import mujoco
import numpy as np
from dm_control import mujoco as dm_mujoco

from ..errors import ScenarioError
from ..scenario import Scenario
from ..sim.model import CAMERAS

__all__ = ["free_rendering", "render_overview", "overview_position", "check_render_size"]

MAX_RENDER_SIDE = 8192
"""The largest height or width of a rendered frame, px."""


def check_render_size(size) -> tuple[int, int]:
    """``size`` as (height, width), two integers in [1, :data:`MAX_RENDER_SIDE`].

    Raises:
      ScenarioError: naming ``render_size``.
    """
    try:
        h, w = size
    except (TypeError, ValueError):
        raise ScenarioError("render_size", f"must be (height, width) in pixels, got {size!r}"
                            ) from None
    for v in (h, w):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or not (
                1 <= v <= MAX_RENDER_SIDE):
            raise ScenarioError("render_size", f"must be (height, width), integers in [1, "
                                               f"{MAX_RENDER_SIDE}], got {size!r}")
    return int(h), int(w)


def free_rendering(physics: dm_mujoco.Physics) -> None:
    """Free ``physics``' rendering contexts now (before interpreter exit tears EGL down);
    the physics stays usable and a later ``render()`` makes a new context."""
    with physics._contexts_lock:  # dm_control has no public call for the contexts alone
        if physics._contexts:
            physics._free_rendering_contexts()


def render_overview(physics: dm_mujoco.Physics, render_mode: str | None,
                    size: tuple[int, int]) -> np.ndarray | None:
    """The ``overview`` camera's frame (H, W, 3) uint8 at ``size`` (H, W); None (with
    Gymnasium's warning) when ``render_mode`` is None."""
    if render_mode is None:
        import gymnasium

        gymnasium.logger.warn("render() called without render_mode='rgb_array'")
        return None
    h, w = size
    return physics.render(height=h, width=w, camera_id=CAMERAS[0])


def overview_position(physics, poses: np.ndarray, scenario: Scenario) -> np.ndarray:
    """Position of the top-down ``overview`` camera framing ``poses``, p* and the R_r ring.

    The framing rule of :func:`rendezvous.sim.model.build_model` (bounding box plus
    body radius + 0.3 m, fovy of the camera, aspect of the offscreen buffer).
    """
    model = physics.model.ptr
    goal = np.array([scenario.goal.x_m, scenario.goal.y_m])
    ring = scenario.constants.rendezvous_radius_m
    pts = np.concatenate([poses[:, :2], goal[None, :],
                          goal[None, :] + ring * np.array([[1, 0], [-1, 0], [0, 1], [0, -1]])])
    pad = float(scenario.body_radii().max()) + 0.3
    lo, hi = pts.min(axis=0) - pad, pts.max(axis=0) + pad
    centre, half = (lo + hi) / 2.0, (hi - lo) / 2.0
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERAS[0])
    tan_half = math.tan(math.radians(float(model.cam_fovy[cam])) / 2.0)
    aspect = model.vis.global_.offwidth / model.vis.global_.offheight
    height = max(half[1] / tan_half, half[0] / (tan_half * aspect), 1.0)
    return np.array([centre[0], centre[1], height])
