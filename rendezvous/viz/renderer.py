"""The renderer: :class:`SceneRenderer` draws a :class:`FramePlan` of a :class:`RunReplay`.

What a frame shows
------------------
The MuJoCo scene of the run's state (the robots as built by
:mod:`rendezvous.sim.model`), plus overlays added to ``renderer.scene.geoms`` after
``update_scene`` (user geoms, never more than ``scene.maxgeom``):

* the sensing disks of radius R: their union as one translucent fill, and the
  rim of each disk;
* the neighbour edges in use, child -> parent, as arrows from body edge to body
  edge, coloured by the connectivity weight b_ij(d) of eq. ``eq:b_ij``: green
  near 1, yellow, red near epsilon (at d = R). Both arrows of a mutual pair are
  drawn, side by side;
* the informed robot(s), on a gold halo;
* the goal p* with an arrow along theta*, and the rendezvous-region circle of
  radius R_r (dashed green);
* a fading trail of each robot's last ``Style.trail_s`` seconds, in the colours
  of :mod:`rendezvous.viz.figures` (informed robot dark, followers Okabe-Ito).

Overlay widths are given in pixels and converted to metres at the team's
distance from the camera, so the arena-wide views stay readable.

The HUD (:mod:`rendezvous.viz.hud`) is drawn on the frame after the panels.

Cameras
-------
The cameras of this module are free cameras (``mujoco.MjvCamera``, type FREE) that
frame the team inside the part of the panel the HUD leaves free
(:mod:`rendezvous.viz.framing`): no robot and no label is ever under the stats box,
the key or the title (``tests/test_framing.py`` checks every frame).

* ``overview`` (default): top down, following the team: it zooms to fit the
  robots' bounding box plus a margin (0.2 R plus a body radius, at least
  ``Style.min_view_half_m``) and the labels' room, smoothed over
  ``Style.camera_smooth_s`` of simulated time (moving max of the zoom, then a
  centred moving average, never below what a frame needs).
* ``arena``: top down and fixed: every place the team goes, p* and the
  rendezvous ring.
* ``tracking``: oblique, from the south (38.7 deg down, as the MJCF's
  ``tracking`` camera), following the team, as close as keeps it in view.
* any other camera of the model, by name (the MJCF's ``overview`` and
  ``tracking`` are shadowed by the aliases; their framing is the builder's).

Cost on the CPU (Mesa llvmpipe keeps both cores of a 2-core machine busy)
-------------------------------------------------------------------------
Shadows and floor reflections are off by default (together they make a frame
about 3.5x slower). Every overlay is made of flat triangles (a triangle costs
about 2-5 us of render time, a line geom 15 us, a 3-D arrow 0.3-0.7 ms), written
into the scene in bulk through a checked numpy view of ``scene.geoms``; only
the disk fill is translucent, and it covers the union of the disks once
(MuJoCo draws translucent geoms twice). Overlay geoms wholly outside the
top-down view are culled. ``scripts/bench_video.py`` measures the result.
"""

from __future__ import annotations

import contextlib
import copy
import math
import queue
import sys
import threading
from collections.abc import Sequence
from dataclasses import dataclass

from .gl import _gl_hint, check_gl  # first: gl sets MUJOCO_GL before mujoco is imported

# isort: split
import mujoco
import numpy as np

from ..core.navigation import connectivity_weight
from ..errors import RenderError, UnknownNameError
from .framing import best_free_rect, oblique_track, overview_track
from .geometry import (
    _RIM_MESH_SEGMENTS,
    _RIM_PX,
    _RIM_WIDTH_STEP,
    _UNION_MAX_N,
    _Geoms,
    _ring_mesh,
    _SceneArray,
    union_of_disks,
)
from .hud import Panels, _Hud
from .plan import FramePlan
from .priority import lower_priority
from .replay import RunReplay
from .style import _FLOOR_TONE, Style, _hex, edge_colour

__all__ = ["CAMERA_ALIASES", "SceneRenderer", "Panels"]

CAMERA_ALIASES = {
    "overview": "top-down view following the team (free camera, zooms to fit the team)",
    "arena": "a fixed top-down view of everywhere the team goes, p* and R_r",
    "tracking": "an oblique view from the south following the team (free camera)",
}
"""Camera names this module provides besides the model's own cameras."""

VIEW_MARGIN_OF_R = 0.2
"""Default margin of the overview camera around the team, as a fraction of R: close
enough that bodies and headings read (the paper team at its widest: ~16 px bodies at
360 px, the team in the part of the panel the HUD leaves free), the sensing disks
partly in view."""
_MARKER_GROUP = 1  # the builder's goal / ring markers; replaced by overlays
_FOVY_FREE_DEG = 45.0
_DASH_PX = 12.0  # length of a dash of the rendezvous circle (and of the gap after it), px
_DASH_MAX = 4096  # segments of the dashed ring at most
_TRACKING_ELEVATION_DEG = -38.66  # the MJCF tracking camera's (arena.xml: xyaxes)
_LABEL_MAX_N = 8  # robots are named only in teams this small
_LABEL_Z_M = 0.2  # labels are placed at the robots' projected positions at this height, m


def _dash_segments(radius_m: float, mpp: float, least: int) -> int:
    """Segments (even: dash, gap, dash, ...) of a dashed circle whose dashes are
    :data:`_DASH_PX` long at ``mpp`` m per pixel within a factor of 1.4: ``least``
    (even) times a power of 2, at most :data:`_DASH_MAX`. A fixed count drew metre-long
    strokes across a zoomed-in view; powers of 2 keep the dashes where they were when
    the zoom changes a little."""
    least = max(2, 2 * (int(least) // 2))
    per = 2.0 * math.pi * radius_m / (_DASH_PX * mpp)  # segments of _DASH_PX
    k = max(0, round(math.log2(max(per, 1.0) / least)))
    return int(min(least * 2 ** k, _DASH_MAX))


def _check_size(width, height) -> tuple[int, int]:
    for field, v in (("width", width), ("height", height)):
        if not isinstance(v, int | np.integer) or isinstance(v, bool) or v < 16:
            raise RenderError(f"size: {field} must be an integer >= 16 pixels, got {v!r}")
    return int(width), int(height)


@dataclass
class _Camera:
    name: str
    free: mujoco.MjvCamera | None  # a free camera of this module (the aliases)
    cam_id: int  # model camera id (-1 for free)
    centre: np.ndarray | None = None  # (K, 2) look-at track (K, 3 when oblique)
    half: np.ndarray | None = None  # (K,) top-down: half-height of the view at the floor, m
    distance: np.ndarray | None = None  # (K,) oblique: distance from the look-at point, m


class SceneRenderer:
    """Renders the frames of a :class:`FramePlan` of a :class:`RunReplay`.

    One ``mujoco.Renderer`` of ``width`` x ``height`` serves every camera; a
    frame is the cameras' panels side by side (``len(cameras) * width`` wide).
    GL calls (:meth:`render_panels`) must stay on the thread that created the
    renderer; :meth:`compose` (HUD, no GL) may run on another thread.

    Args:
      replay: the run.
      plan: which sample each frame shows (:func:`~rendezvous.viz.plan.plan_frames`).
      width, height: size of one panel, px (>= 16). The model's offscreen buffer
        is enlarged to fit when needed (``model.vis.global_.offwidth/offheight``).
      cameras: camera names (see the module doc); unknown names raise
        :class:`~rendezvous.errors.UnknownNameError` listing the valid ones.
      style: look of overlays and HUD.
      gl: required OpenGL backend, or None for the active one (see :func:`check_gl`).
      bulk_geoms: write overlay geoms through a checked numpy view of the scene
        (fast); False uses one ``mjv_initGeom`` per geom (same pixels, slower).

    Raises:
      RenderError: no GL context (the message names the backend and what to install).
    """

    def __init__(self, replay: RunReplay, plan: FramePlan, *, width: int = 640,
                 height: int = 360, cameras: Sequence[str] = ("overview",),
                 style: Style | None = None, gl: str | None = None,
                 bulk_geoms: bool = True):
        self.replay = replay
        self.plan = plan
        self.style = style or Style()
        self.width, self.height = _check_size(width, height)
        self.backend = check_gl(gl)
        cameras = [cameras] if isinstance(cameras, str) else list(cameras)
        if not cameras:
            raise RenderError("cameras: give at least one camera name")
        # a copy: the lighting and buffer changes below stay with this renderer; with
        # the rings (sensing-disk rims, rendezvous circle) as meshes: one draw each
        self._ring_meshes: dict = {}
        self.model = self._model_with_rings()
        if self.model is None:
            self.model = copy.copy(replay.model)
        self._valid_cameras = self.camera_names(self.model)
        for c in cameras:
            if c not in self._valid_cameras:
                raise UnknownNameError("camera", c, self._valid_cameras)
        self._prepare_model()
        self.data = mujoco.MjData(self.model)
        self._renderer = self._make_renderer()
        self._option = mujoco.MjvOption()
        self._option.geomgroup[_MARKER_GROUP] = 0
        flags = self._renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = bool(self.style.shadows)
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = bool(self.style.reflections)
        # The first render after the context is made differs from later ones by a
        # grey level here and there (Mesa finishes the textures then): render once, so
        # that equal states give equal pixels from the first frame on.
        mujoco.mj_forward(self.model, self.data)
        self._renderer.update_scene(self.data, scene_option=self._option)
        self._renderer.render()
        self._bulk = _SceneArray.build(self._renderer.scene) if bulk_geoms else None
        self._hud = _Hud(self) if self.style.hud else None  # first: the framing avoids it
        self.camera_list = list(cameras)
        self._cameras = [self._camera(c, i) for i, c in enumerate(cameras)]
        self._colours = replay.robot_colours()
        self._prepare_overlays()
        self.dropped_geoms = 0
        self._prefetched: queue.Queue | None = None

    # -- setup

    def _model_with_rings(self) -> mujoco.MjModel | None:
        """The replay's model plus flat ring meshes: the sensing-disk rim (radius R)
        and the dashed rendezvous circle, each at a series of line widths.

        Widths run in steps of :data:`_RIM_WIDTH_STEP` over every zoom a camera can
        plausibly have (the ring from 5 to 4000 pixels across); a frame takes the
        one nearest to the style's width in pixels (within 12 %). A ring is then one
        draw per robot instead of about 70 triangles. None if the model cannot be
        rebuilt (then rings are triangle strips).
        """
        xml = getattr(self.replay, "model_xml", None)
        if xml is None:
            return None
        try:
            spec = mujoco.MjSpec.from_string(xml)
        except ValueError:
            return None
        s = self.style
        rings = {"rim": (float(self.replay.nav.sensing_radius_m), _RIM_PX, _RIM_MESH_SEGMENTS,
                         False)}
        ring_r = float(self.replay.scenario.constants.rendezvous_radius_m)
        if ring_r > 0 and s.ring_segments >= 2:
            rings["ring"] = (ring_r, float(s.ring_px), 2 * (int(s.ring_segments) // 2), True)
        names = {}
        for key, (radius, px, segments, dashed) in rings.items():
            lo, hi = px * radius / 4000.0, px * radius / 5.0
            count = int(math.ceil(math.log(hi / lo) / math.log(_RIM_WIDTH_STEP))) + 1
            widths = lo * _RIM_WIDTH_STEP ** np.arange(count)
            names[key] = (widths, px, [])
            for k, w in enumerate(widths):
                if dashed:  # at this zoom (w / px m per pixel)
                    segments = _dash_segments(radius, w / px, s.ring_segments)
                vert, face = _ring_mesh(radius, float(min(w, 0.5 * radius)), segments, dashed)
                name = f"rendezvous_{key}_{k:02d}"
                mesh = spec.add_mesh(name=name, uservert=vert.ravel().tolist(),
                                     userface=face.ravel().tolist())
                mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
                names[key][2].append(name)
        try:
            model = spec.compile()
        except ValueError:
            return None
        if model.nq != self.replay.model.nq or model.ngeom != self.replay.model.ngeom:
            return None
        self._ring_meshes = {}
        for key, (widths, px, mesh_names) in names.items():
            placed = []
            for name in mesh_names:
                mid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MESH, name)
                rot = np.zeros(9)
                mujoco.mju_quat2Mat(rot, model.mesh_quat[mid])
                # the compiler moved the mesh to its inertial frame: undo it when placing
                placed.append((2 * mid, model.mesh_pos[mid].copy(), rot))
            self._ring_meshes[key] = (widths, px, placed)
        return model

    def _ring_mesh_for(self, key: str, mpp: float):
        """(dataid, offset (3,), rot (9,)) of the ``key`` ring mesh for ``mpp`` m/px, or None."""
        entry = self._ring_meshes.get(key)
        if entry is None:
            return None
        widths, px, placed = entry
        return placed[int(np.argmin(np.abs(np.log(widths / (px * mpp)))))]

    @staticmethod
    def camera_names(model: mujoco.MjModel) -> tuple[str, ...]:
        """Valid camera names for ``model``: the aliases, then the model's other cameras."""
        names = list(CAMERA_ALIASES)
        for i in range(model.ncam):
            nm = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i)
            if nm and nm not in names:
                names.append(nm)
        return tuple(names)

    def _prepare_model(self) -> None:
        m = self.model
        vis = m.vis
        if vis.global_.offwidth < self.width:
            vis.global_.offwidth = self.width
        if vis.global_.offheight < self.height:
            vis.global_.offheight = self.height
        if self.style.lighting == "soft":
            # The arena's headlight, sun and fill add up past 1 on the light floor
            # (it renders white); tone them down here, for this render only.
            vis.headlight.ambient[:] = [0.30, 0.30, 0.30]
            vis.headlight.diffuse[:] = [0.30, 0.30, 0.30]
            vis.headlight.specular[:] = [0.05, 0.05, 0.05]
            if m.nlight:
                m.light_diffuse[:] *= 0.55
                m.light_specular[:] *= 0.3
        elif self.style.lighting != "model":
            raise RenderError(f"style.lighting: must be 'soft' or 'model', got "
                              f"{self.style.lighting!r}")
        self._soften_floor(float(self.style.floor_contrast))

    def _soften_floor(self, contrast: float) -> None:
        """Blend the floor material's textures towards their mean (1: as they are)."""
        if not 0.0 <= contrast <= 1.0:
            raise RenderError(f"style.floor_contrast: must be in [0, 1], got {contrast!r}")
        m = self.model
        mid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_MATERIAL, "floor")
        if mid < 0 or contrast == 1.0:
            return
        for tid in np.atleast_1d(m.mat_texid[mid]):
            if tid < 0:
                continue
            adr = int(m.tex_adr[tid])
            size = int(m.tex_width[tid] * m.tex_height[tid] * m.tex_nchannel[tid])
            tex = m.tex_data[adr:adr + size].astype(np.float32)
            mean = tex.reshape(-1, int(m.tex_nchannel[tid])).mean(axis=0)
            tex = tex.reshape(-1, int(m.tex_nchannel[tid]))
            m.tex_data[adr:adr + size] = np.clip(mean + contrast * (tex - mean), 0, 255) \
                .astype(np.uint8).ravel()

    def _max_geom(self) -> int:
        s, n = self.style, self.replay.n
        edges = n * (n - 1) if self.replay.adjacency is not None else len(self.replay.edges)
        trail = int(math.ceil(s.trail_s / s.trail_dt_s)) + 2 if s.trail_s > 0 else 0
        per_frame = 2 * (n * (2 * (s.disk_segments or 72) + 24 + trail) + 3 * edges
                         + s.ring_segments + 24 + 3)
        return int(min(self.model.ngeom + per_frame + 100, 200_000))

    def _make_renderer(self) -> mujoco.Renderer:
        try:
            return mujoco.Renderer(self.model, height=self.height, width=self.width,
                                   max_geom=self._max_geom())
        except Exception as e:  # the GL backends raise several types
            raise RenderError(
                f"cannot create an OpenGL context with MUJOCO_GL={self.backend!r} "
                f"({type(e).__name__}: {e}). {_gl_hint(self.backend)}") from e

    def _camera(self, name: str, index: int) -> _Camera:
        if name in CAMERA_ALIASES:
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FREE
            cam.azimuth = 90.0
            cam.elevation = (_TRACKING_ELEVATION_DEG if name == "tracking"
                             else float(self.style.camera_elevation_deg))
            c = _Camera(name, cam, -1)
            if name == "tracking":
                c.centre, c.distance = self._tracking_track(index)
            else:
                c.centre, c.half = self._overview_track(index, fixed=name == "arena")
            return c
        return _Camera(name, None, mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA,
                                                     name))

    def hud_boxes(self, index: int) -> list[tuple[int, int, int, int]]:
        """The HUD's boxes on panel ``index``, in that panel's pixels (none without a HUD)."""
        return [] if self._hud is None else self._hud.boxes(index, self.camera_list)

    def _framing(self, index: int, xy: np.ndarray, margin: float, centred: bool = False):
        """The free rectangle of panel ``index`` for a team of positions ``xy`` (K, N, 2)
        with ``margin`` (m), and the labels' room (u, v) px."""
        s, r = self.style, self.replay
        labelled = self._hud is not None and s.labels and r.n <= _LABEL_MAX_N
        room = self._hud.label_margin_px() if labelled else (2.0, 2.0)
        extent = ((xy.max(axis=1) - xy.min(axis=1)).max(axis=0) / 2.0 + margin)
        rect = best_free_rect(self.width, self.height, [
            (b[0] - 2, b[1] - 2, b[2] + 2, b[3] + 2) for b in self.hud_boxes(index)],
            extent_m=tuple(extent), margin_px=room, centred=centred)
        return rect, room

    def _overview_track(self, index: int, fixed: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(K, 2) look-at points and (K,) half-heights of the top-down camera of panel
        ``index``: the team, its labels' room and a margin inside the largest part of the
        panel that the HUD leaves free (:mod:`rendezvous.viz.framing`), smoothed.
        ``fixed`` (the ``arena`` camera): one view of every place the team goes, p* and
        the rendezvous circle."""
        s, r = self.style, self.replay
        xy = r.pose[self.plan.sample, :, :2]  # (K, N, 2)
        margin = (VIEW_MARGIN_OF_R * r.nav.sensing_radius_m if s.view_margin_m is None
                  else s.view_margin_m)
        margin += float(r.body_radius.max())
        if fixed:
            gx, gy = r.goal[:2]
            ring = float(r.scenario.constants.rendezvous_radius_m)
            marks = np.array([[gx - ring, gy], [gx + ring, gy], [gx, gy - ring], [gx, gy + ring]])
            xy = np.concatenate([xy.reshape(-1, 2), marks])[None]
        rect, room = self._framing(index, xy, margin)
        w = 0 if fixed else int(round(s.camera_smooth_s / 2.0 / self.plan.dt_s))
        look, half = overview_track(xy, width=self.width, height=self.height, rect=rect,
                                    margin_m=margin, margin_px=room,
                                    min_half_m=s.min_view_half_m, smooth=w,
                                    fovy_deg=_FOVY_FREE_DEG, label_z_m=_LABEL_Z_M)
        k = len(self.plan.sample)
        return (np.repeat(look, k, axis=0), np.repeat(half, k)) if fixed else (look, half)

    def _tracking_track(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """(K, 3) look-at points and (K,) distances of the oblique ``tracking`` camera of
        panel ``index``: the team's bounding box, from the floor to the top of the
        bodies, inside the part of the panel the HUD leaves free, smoothed."""
        s, r = self.style, self.replay
        xy = r.pose[self.plan.sample, :, :2]
        margin = float(r.body_radius.max()) + 0.1
        rect, room = self._framing(index, xy, margin, centred=True)
        w = int(round(s.camera_smooth_s / 2.0 / self.plan.dt_s))
        return oblique_track(xy, width=self.width, height=self.height, rect=rect,
                             margin_m=margin, margin_px=room,
                             elevation_deg=_TRACKING_ELEVATION_DEG, fovy_deg=_FOVY_FREE_DEG,
                             top_z_m=_LABEL_Z_M, smooth=w)

    def _prepare_overlays(self) -> None:
        r = self.replay
        self._circles: dict[int, np.ndarray] = {}
        a = np.linspace(0.0, 2.0 * np.pi, 25)
        self._disk24 = np.stack([np.cos(a), np.sin(a)], axis=1)
        self._ring_radius = float(r.scenario.constants.rendezvous_radius_m)

    # -- per frame

    def _circle(self, radius_px: float) -> np.ndarray:
        """(S + 1, 2) unit circle with the style's (or an automatic) number of segments."""
        n = self.style.disk_segments
        if n is None:
            # chords sag r (1 - cos(pi / n)) ~ r pi^2 / (2 n^2): under half a pixel
            n = int(np.clip(math.ceil(math.pi * math.sqrt(max(radius_px, 1.0))), 16, 72))
        c = self._circles.get(n)
        if c is None:
            a = np.linspace(0.0, 2.0 * np.pi, n + 1)
            c = self._circles[n] = np.stack([np.cos(a), np.sin(a)], axis=1)
        return c

    def _free_mpp(self, cam: _Camera, k: int) -> float:
        """Metres per pixel at the look-at point of a free camera of this module."""
        if cam.distance is not None:  # oblique
            tan = math.tan(math.radians(_FOVY_FREE_DEG) / 2.0)
            return 2.0 * float(cam.distance[k]) * tan / self.height
        return 2.0 * float(cam.half[k]) / self.height

    def _view(self, cam: _Camera, k: int) -> tuple[mujoco.MjvCamera | int, float]:
        """The camera for frame k and the metres per pixel at the team."""
        if cam.distance is not None:  # oblique
            cam.free.lookat[:] = cam.centre[k]
            cam.free.distance = float(cam.distance[k])
            return cam.free, self._free_mpp(cam, k)
        if cam.free is not None:
            tan = math.tan(math.radians(_FOVY_FREE_DEG) / 2.0)
            half = float(cam.half[k])
            cam.free.lookat[:] = [cam.centre[k, 0], cam.centre[k, 1], 0.0]
            el = math.radians(abs(self.style.camera_elevation_deg))
            cam.free.distance = half / tan * (1.0 if el >= math.radians(89.0) else
                                              1.0 / max(math.sin(el), 0.3))
            return cam.free, 2.0 * half / self.height
        return cam.cam_id, self._model_camera_mpp(cam, k, self.data)

    def _model_camera_mpp(self, cam: _Camera, k: int, d: mujoco.MjData) -> float:
        """Metres per pixel at the team of a model camera (``d`` holds frame k's state)."""
        team = np.array([*self.replay.pose[self.plan.sample[k], :, :2].mean(axis=0), 0.0])
        dist = float(np.linalg.norm(d.cam_xpos[cam.cam_id] - team))
        fovy = float(self.model.cam_fovy[cam.cam_id])
        return 2.0 * dist * math.tan(math.radians(fovy) / 2.0) / self.height

    def _overlay_records(self, k: int, data: mujoco.MjData, state_set: bool = False) -> list:
        """Frame k's overlay geom records per camera (numpy only, no GL and no shared
        state: the prefetch thread calls it with its own ``data``; ``state_set``:
        ``data`` already holds frame k's state)."""
        i = int(self.plan.sample[k])
        out = []
        for cam in self._cameras:
            if cam.free is not None:
                mpp = self._free_mpp(cam, k)
            else:
                if not state_set:
                    self.replay.set_state(data, i)
                    state_set = True
                mpp = self._model_camera_mpp(cam, k, data)
            g = _Geoms(None, None, self._cull_rect(cam, k))
            self._overlays(g, k, i, mpp)
            out.append(g.prepare())
        return out

    @contextlib.contextmanager
    def prefetch(self, n_frames: int, depth: int = 3):
        """Compute the overlays of frames 0 .. n_frames - 1 ahead, on a helper thread.

        The overlays' numpy work (about 2 ms a frame) then overlaps with rendering
        (on llvmpipe, about a third of a 2-core machine is idle while a frame
        renders); :meth:`render_panels` takes frame k's records from it while the
        frames are asked in order, and computes them itself otherwise. The
        interpreter's switch interval is lowered meanwhile so that the rendering
        thread gets the GIL back promptly after each GL call.
        """
        q: queue.Queue = queue.Queue(maxsize=max(1, int(depth)))
        stop = threading.Event()
        data = mujoco.MjData(self.model)

        def work() -> None:
            lower_priority()
            try:
                for k in range(n_frames):
                    item = (k, self._overlay_records(k, data), None)
                    while not stop.is_set():
                        try:
                            q.put(item, timeout=0.1)
                            break
                        except queue.Full:
                            continue
                    if stop.is_set():
                        return
            except BaseException as e:  # noqa: BLE001 - handed to the GL thread
                q.put((-1, None, e))

        interval = sys.getswitchinterval()
        thread = threading.Thread(target=work, name="rendezvous-overlays", daemon=True)
        self._prefetched = q
        sys.setswitchinterval(min(interval, 0.0005))
        thread.start()
        try:
            yield self
        finally:
            stop.set()
            self._prefetched = None
            thread.join()
            sys.setswitchinterval(interval)

    def _records(self, k: int) -> list:
        q = self._prefetched
        if q is not None:
            kk, records, error = q.get()
            if error is not None:
                raise error
            if kk == k:
                return records
            self._prefetched = None  # out of order: stop using it
        return self._overlay_records(k, self.data, state_set=True)

    def _cull_rect(self, cam: _Camera, k: int) -> tuple[float, float, float, float] | None:
        """World rectangle seen by a top-down camera of this module (None: no culling)."""
        if cam.free is None or cam.distance is not None \
                or self.style.camera_elevation_deg > -89.0:
            return None
        h = float(cam.half[k]) * 1.05
        w = h * self.width / self.height
        cx, cy = cam.centre[k]
        return (cx - w, cx + w, cy - h, cy + h)

    def render_panels(self, k: int) -> Panels:
        """Frame ``k``'s panels before the HUD (call on the GL thread)."""
        i = int(self.plan.sample[k])
        self.replay.set_state(self.data, i)
        images, labels, body_px = [], [], []
        r = self._renderer
        want_labels = (self._hud is not None and self.style.labels
                       and self.replay.n <= _LABEL_MAX_N)
        records = self._records(k)
        for cam, rec in zip(self._cameras, records, strict=True):
            view, mpp = self._view(cam, k)
            r.update_scene(self.data, camera=view, scene_option=self._option)
            g = _Geoms(r.scene, self._bulk)
            g.commit(rec)
            self.dropped_geoms = max(self.dropped_geoms, g.dropped)
            images.append(r.render())
            if want_labels:
                pts = np.column_stack([self.replay.pose[i, :, :2],
                                       np.full(self.replay.n, _LABEL_Z_M)])
                labels.append(self.project(pts))
                body_px.append(np.asarray(self.replay.body_radius, dtype=float) / mpp)
            else:
                labels.append(None)
                body_px.append(None)
        return Panels(k=k, images=images, labels=labels, body_px=body_px)

    def layout(self, k: int) -> list[dict]:
        """Where frame ``k`` puts the robots, their labels and the HUD, per panel, in that
        panel's pixels, without rendering (call on the GL thread): ``centres`` (N, 2)
        and ``radii`` (N,) of the bodies (at the labels' height, through the panel's
        camera), ``labels`` [(u0, v0, u1, v1), ...] and ``hud`` [(u0, v0, u1, v1), ...].
        What the framing guarantees can be checked on it (tests/test_framing.py)."""
        i = int(self.plan.sample[k])
        self.replay.set_state(self.data, i)
        xy = self.replay.pose[i, :, :2]
        z = np.full(self.replay.n, _LABEL_Z_M)
        rim = np.column_stack([xy[:, 0] + self.replay.body_radius, xy[:, 1], z])
        out = []
        for c, cam in enumerate(self._cameras):
            view, mpp = self._view(cam, k)
            self._renderer.update_scene(self.data, camera=view, scene_option=self._option)
            centres = self.project(np.column_stack([xy, z]))
            body_px = np.asarray(self.replay.body_radius, dtype=float) / mpp  # as drawn
            radii = np.maximum(np.hypot(*(self.project(rim) - centres).T), body_px)
            labels = []
            if self._hud is not None and self.style.labels and self.replay.n <= _LABEL_MAX_N:
                labels = [(b[0] - c * self.width, b[1], b[2] - c * self.width, b[3]) for _, b in
                          self._hud.place_labels(centres, c, body_px, self.camera_list)]
            out.append({"centres": centres, "radii": radii, "labels": labels,
                        "hud": self.hud_boxes(c)})
        return out

    def compose(self, panels: Panels) -> np.ndarray:
        """The frame: panels side by side, HUD drawn; (height, n * width, 3) uint8.

        No GL: may run on another thread than :meth:`render_panels`.
        """
        images = panels.images
        frame = images[0] if len(images) == 1 else np.concatenate(images, axis=1)
        if self._hud is not None:
            frame = self._hud.draw(frame, panels, [c.name for c in self._cameras])
        return frame

    def render(self, k: int) -> np.ndarray:
        """Frame ``k`` of the plan, HUD included: (height, n_cameras * width, 3) uint8."""
        return self.compose(self.render_panels(k))

    def project(self, xyz: np.ndarray) -> np.ndarray | None:
        """(M, 2) pixel coordinates of world points (M, 3) in the last rendered panel.

        None where the scene camera is not set; points behind the camera get NaN.
        """
        cams = self._renderer.scene.camera
        pos = (np.array(cams[0].pos) + np.array(cams[1].pos)) / 2.0
        fwd = np.array(cams[0].forward, dtype=float)
        up = np.array(cams[0].up, dtype=float)
        right = np.cross(fwd, up)
        c0 = cams[0]
        near = float(c0.frustum_near)
        top, bottom = float(c0.frustum_top), float(c0.frustum_bottom)
        if near <= 0 or top == bottom:
            return None
        halfw = (top - bottom) / 2.0 * self.width / self.height
        rel = np.asarray(xyz, dtype=float) - pos
        z = rel @ fwd
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = (rel @ right) * near / z
            yn = (rel @ up) * near / z
        u = (xn - (float(c0.frustum_center) - halfw)) / (2.0 * halfw) * self.width
        v = (top - yn) / (top - bottom) * self.height
        out = np.stack([u, v], axis=1)
        out[z <= 0] = np.nan
        return out

    def _overlays(self, g: _Geoms, k: int, i: int, mpp: float) -> None:
        s, r = self.style, self.replay
        xy = r.pose[i, :, :2]
        n = len(xy)
        R = r.nav.sensing_radius_m
        circle = self._circle(R / mpp)
        # sensing disks: one translucent fill of their union (MuJoCo blends translucent
        # geoms twice, front-to-back then back-to-front, and llvmpipe pays per pixel:
        # overlapping disks would cost up to N times more and darken where they
        # overlap), then an opaque rim per disk.
        if s.disk_alpha > 0:
            fill = (0.25, 0.45, 0.85, s.disk_alpha)
            if n <= _UNION_MAX_N:
                p0, p1, p2 = union_of_disks(xy, R, segments=len(circle) - 1)
                z = np.full((len(p0), 1), 0.0012)
                g.triangles(np.hstack([p0, z]), np.hstack([p1, z]), np.hstack([p2, z]), fill)
            else:
                g.disks(xy, 0.0012, R, fill, circle)
        if s.rim_alpha > 0:
            rim_rgb = (1 - s.rim_alpha) * _FLOOR_TONE + s.rim_alpha * np.array([0.15, 0.33, 0.66])
            mesh = self._ring_mesh_for("rim", mpp)
            if mesh is not None:
                dataid, offset, rot = mesh
                pos = np.column_stack([xy, np.full(n, 0.002)]) + offset
                g.meshes(dataid, pos, rot, (*rim_rgb, 1.0))
            else:
                rim = xy[:, None, :] + R * circle[None]  # (N, S+1, 2)
                rim = np.concatenate([rim, np.full((*rim.shape[:2], 1), 0.002)], axis=2)
                g.segments(rim[:, :-1].reshape(-1, 3), rim[:, 1:].reshape(-1, 3),
                           _RIM_PX * mpp, (*rim_rgb, 1.0))
        # rendezvous circle, dashed
        gx, gy, gth = r.goal
        mesh = self._ring_mesh_for("ring", mpp)
        if mesh is not None:
            dataid, offset, rot = mesh
            g.meshes(dataid, np.array([[gx, gy, 0.003]]) + offset, rot, (0.10, 0.60, 0.30, 1.0),
                     emission=0.3)
        else:
            n_seg = _dash_segments(self._ring_radius, mpp, s.ring_segments)
            a = np.linspace(0.0, 2.0 * np.pi, n_seg + 1)
            ring = np.column_stack([gx + self._ring_radius * np.cos(a),
                                    gy + self._ring_radius * np.sin(a), np.full(n_seg + 1, 0.003)])
            g.segments(ring[0:-1:2], ring[1::2], s.ring_px * mpp, (0.10, 0.60, 0.30, 1.0),
                       emission=0.3)
        # goal and theta* arrow
        g.disks(np.array([[gx, gy]]), 0.004, max(0.06, 7 * mpp), _hex("#c62828"),
                self._disk24, emission=0.3)
        length = max(0.5, s.goal_arrow_px * mpp)
        tip = np.array([[gx + length * math.cos(gth), gy + length * math.sin(gth), 0.006]])
        g.arrows(np.array([[gx, gy, 0.006]]), tip, max(0.015, 4.0 * mpp), max(0.1, 14 * mpp),
                 _hex("#f2b01e", 1.0))
        # informed halo
        inf = np.flatnonzero(r.informed)
        if len(inf):
            g.disks(xy[inf], 0.0028, r.body_radius[inf] + max(0.05, 5 * mpp),
                    _hex("#f2b01e"), self._disk24, emission=0.3)
        # trails
        if s.trail_s > 0 and n:
            self._trails(g, i, mpp)
        # edges
        e = r.edges_at(i)
        if len(e):
            self._edges(g, e, xy, mpp)

    def _trails(self, g: _Geoms, i: int, mpp: float) -> None:
        s, r = self.style, self.replay
        t_now = float(r.t[i])
        t0 = float(r.t[0])
        grid_end = t0 + math.floor((t_now - t0) / s.trail_dt_s + 1e-9) * s.trail_dt_s
        m = int(math.ceil(s.trail_s / s.trail_dt_s))
        times = grid_end - np.arange(m + 1) * s.trail_dt_s
        times = times[times >= t0 - 1e-9]
        idx = np.clip(np.searchsorted(r.t, times + 1e-9, side="right") - 1, 0, i)
        idx = np.concatenate([[i], idx])
        if len(idx) < 2:
            return
        age = np.concatenate([[0.0], t_now - times])
        # fade towards the floor's tone: opaque triangles render faster than blended ones
        w = (np.clip(1.0 - age[1:] / s.trail_s, 0.0, 1.0) ** 1.2)[:, None]
        pts = np.concatenate([r.pose[idx, :, :2], np.full((len(idx), r.n, 1), 0.005)], axis=2)
        a = pts[:-1].reshape(-1, 3)
        b = pts[1:].reshape(-1, 3)
        col = self._colours[None, :, :3] * w[:, :, None] + _FLOOR_TONE * (1.0 - w[:, :, None])
        rgba = np.concatenate([col, np.ones((*col.shape[:2], 1))], axis=2).reshape(-1, 4)
        g.segments(a, b, s.trail_px * mpp, rgba.astype(np.float32))

    def _edges(self, g: _Geoms, e: np.ndarray, xy: np.ndarray, mpp: float) -> None:
        r, s = self.replay, self.style
        a, b = xy[e[:, 0]], xy[e[:, 1]]
        vec = b - a
        d = np.linalg.norm(vec, axis=1)
        colour = edge_colour(connectivity_weight(d, r.nav), r.nav.epsilon)
        rgba = np.column_stack([colour, np.ones(len(e))]).astype(np.float32)
        head = max(0.05, 3.5 * s.edge_px * mpp)
        gap0 = r.body_radius[e[:, 0]] + 2 * mpp
        gap1 = r.body_radius[e[:, 1]] + 2 * mpp
        keep = d > gap0 + gap1 + head
        u = vec / np.maximum(d, 1e-12)[:, None]
        side = np.column_stack([u[:, 1], -u[:, 0]])  # right of the direction of travel
        code = e[:, 0] * r.n + e[:, 1]
        mutual = np.isin(e[:, 1] * r.n + e[:, 0], code)
        off = side * (np.where(mutual, 1.6 * s.edge_px * mpp, 0.0))[:, None]
        p0 = a + u * gap0[:, None] + off
        p1 = b - u * gap1[:, None] + off
        z = np.full((len(e), 1), 0.03)
        g.arrows(np.hstack([p0, z])[keep], np.hstack([p1, z])[keep], s.edge_px * mpp, head,
                 rgba[keep])

    # -- lifetime

    def close(self) -> None:
        if getattr(self, "_renderer", None) is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> SceneRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
