"""Off-screen rendering of a recorded run: MuJoCo scene, overlays and a HUD.

A facade: the names of this module live in the modules below (imports go one
way, top to bottom); import them from here or from there.

- :mod:`.gl`: OpenGL set-up. Sets ``MUJOCO_GL`` (default ``egl``) before mujoco
  is imported; :func:`check_gl`, :func:`probe_gl`, :func:`active_gl_backend`.
- :mod:`.style`: :class:`Style` and the colours (:func:`edge_colour`).
- :mod:`.plan`: :class:`FramePlan`, :func:`plan_frames` (which sample each frame shows).
- :mod:`.replay`: :class:`RunReplay` (the recorded states of a run directory).
- :mod:`.geometry`: the overlay geoms written into the scene (:func:`union_of_disks`).
- :mod:`.hud`: the HUD drawn with Pillow, and :class:`Panels`.
- :mod:`.priority`: background priority of helper threads and of the encoder.
- :mod:`.renderer`: :class:`SceneRenderer`; its module doc says what a frame
  shows, which cameras there are (:data:`CAMERA_ALIASES`) and what costs time.
"""

from __future__ import annotations

from .gl import GL_BACKENDS, active_gl_backend, check_gl, probe_gl  # first: sets MUJOCO_GL

# isort: split
from .geometry import union_of_disks
from .hud import Panels
from .plan import FramePlan, plan_frames
from .renderer import CAMERA_ALIASES, SceneRenderer
from .replay import RunReplay
from .style import Style, edge_colour

__all__ = [
    "GL_BACKENDS",
    "CAMERA_ALIASES",
    "Style",
    "FramePlan",
    "plan_frames",
    "RunReplay",
    "SceneRenderer",
    "Panels",
    "edge_colour",
    "union_of_disks",
    "active_gl_backend",
    "check_gl",
    "probe_gl",
]
