"""Off-screen rendering of a recorded run: MuJoCo scene, overlays and a HUD.

OpenGL backend: ``MUJOCO_GL`` is read by MuJoCo when it is first imported, so
this module sets it to ``egl`` *before* importing mujoco, unless the user has
set it already (then it is kept). EGL renders headless on NVIDIA GPUs and on
the CPU through Mesa's llvmpipe; OSMesa is used only when asked for
(``MUJOCO_GL=osmesa`` in the environment, or ``rendezvous video --gl osmesa``,
which sets it before anything imports mujoco). A missing EGL device or a GL
context that cannot be created raises :class:`~rendezvous.errors.RenderError`
with the backend and what to install or set.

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

A HUD is drawn on the uint8 frame with Pillow: simulated time and speed-up,
the phase (collision avoidance on / off), the smallest centre distance of any
pair, the longest edge in use (with R), and a colour key of b_ij.

Cameras
-------
* ``overview`` (default): a top-down free camera (``mujoco.MjvCamera``, type
  FREE) that follows the team: it looks at the centre of the robots' bounding
  box and zooms to fit the box plus a margin (at least
  ``Style.min_view_half_m``), smoothed over ``Style.camera_smooth_s`` of
  simulated time (moving max of the zoom, then a centred moving average).
* ``arena``: the model's fixed top-down camera (named ``overview`` in the
  MJCF), framed by the builder on the start poses, p* and the rendezvous ring.
* ``tracking``: the model's oblique camera that tracks the team's centre of
  mass from the south.
* any other camera of the model, by name.

Cost on the CPU (Mesa llvmpipe keeps both cores of a 2-core machine busy)
-------------------------------------------------------------------------
Shadows and floor reflections are off by default (together they make a frame
about 3.5x slower). Every overlay is made of flat triangles (a triangle costs
about 2-5 us of render time, a line geom 15 us, a 3-D arrow 0.3-0.7 ms), written
into the scene in bulk through a checked numpy view of ``scene.geoms``; only
the disk fill is translucent, and it covers the union of the disks once
(MuJoCo draws translucent geoms twice). Overlay geoms wholly outside the
top-down view are culled. ``scripts/bench_video.py`` measures the result.

Replay
------
:class:`RunReplay` reads a run directory (see :mod:`rendezvous.run.loop`). When
``trajectory.npz`` holds ``qpos`` (T, nq) and ``nq`` matches the model, each
sample's full MuJoCo state is used. Otherwise (kinematic-backend runs) each
robot's free joint is set from ``pose`` (x, y, yaw; z from the model's initial
qpos) and its wheel angles are integrated from the path (no slip). The model is
``DIR/model.xml`` when present, else rebuilt from ``DIR/scenario.toml`` with
:func:`rendezvous.sim.model.build_model`. Rendering never simulates, so the same
run renders to the same pixels every time.
"""

from __future__ import annotations

import contextlib
import copy
import math
import os
import queue
import sys
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from ..errors import RenderError, UnknownNameError

GL_BACKENDS = ("egl", "osmesa", "glfw")
"""Values of MUJOCO_GL this module knows how to use headless (glfw needs a display)."""

_MUJOCO_WAS_IMPORTED = "mujoco" in sys.modules
os.environ.setdefault("MUJOCO_GL", "egl")


def _gl_hint(backend: str) -> str:
    if backend == "egl":
        return ("EGL needs libEGL and a driver: an NVIDIA driver, or Mesa's llvmpipe on the CPU "
                "(Debian/Ubuntu: apt install libegl1 libgl1-mesa-dri); without EGL, try "
                "MUJOCO_GL=osmesa (apt install libosmesa6) or `rendezvous video --gl osmesa`")
    if backend == "osmesa":
        return ("OSMesa needs libOSMesa (Debian/Ubuntu: apt install libosmesa6) and "
                "PYOPENGL_PLATFORM unset or 'osmesa'")
    hint = "glfw needs a display; headless machines need MUJOCO_GL=egl or MUJOCO_GL=osmesa"
    if _MUJOCO_WAS_IMPORTED:
        hint += (" (mujoco was imported before rendezvous.viz.render could set MUJOCO_GL: set it "
                 "in the environment)")
    return hint


try:
    import mujoco  # (MUJOCO_GL must be set first)
except Exception as _e:  # e.g. MUJOCO_GL=osmesa without libOSMesa: PyOpenGL fails in import
    _gl = os.environ.get("MUJOCO_GL", "").lower()
    raise RenderError(f"cannot import mujoco with MUJOCO_GL={_gl!r} ({type(_e).__name__}: "
                      f"{_e}). {_gl_hint(_gl)}") from _e
import numpy as np  # noqa: E402

from ..core.navigation import connectivity_weight  # noqa: E402
from ..scenario.files import load_scenario  # noqa: E402
from ..scenario.spec import Scenario  # noqa: E402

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

CAMERA_ALIASES = {
    "overview": "top-down view following the team (free camera, zooms to fit the team)",
    "arena": "the model's fixed top-down camera framing start poses, p* and R_r",
}
"""Camera names this module provides besides the model's own cameras."""

_MODEL_OVERVIEW = "overview"  # the MJCF camera that the `arena` alias shows
_MARKER_GROUP = 1  # the builder's goal / ring markers; replaced by overlays
_FOVY_FREE_DEG = 45.0


def active_gl_backend() -> str:
    """The OpenGL backend MuJoCo was imported with (lower-case MUJOCO_GL value)."""
    try:
        from mujoco.rendering.classic import gl_context
    except ImportError:  # older layouts
        from mujoco import gl_context
    value = getattr(gl_context, "_MUJOCO_GL", None)
    if value is None:
        value = os.environ.get("MUJOCO_GL", "")
    return str(value).lower().strip() or "glfw"


def check_gl(requested: str | None) -> str:
    """Check that ``requested`` (None: any) is the backend mujoco runs with; return it.

    Raises:
      RenderError: ``requested`` is not one of :data:`GL_BACKENDS`, or mujoco was
        imported with another backend (MUJOCO_GL is read once, at import).
    """
    active = active_gl_backend()
    if requested is None:
        return active
    req = str(requested).lower().strip()
    if req not in GL_BACKENDS:
        raise RenderError(f"gl: unknown OpenGL backend {requested!r}; valid: "
                          f"{', '.join(GL_BACKENDS)}")
    if req != active:
        raise RenderError(
            f"gl: {req!r} was requested but mujoco was imported with MUJOCO_GL={active!r} "
            f"(MuJoCo reads MUJOCO_GL once, when it is imported); start Python with "
            f"MUJOCO_GL={req} in the environment")
    return active


def probe_gl(gl: str | None = None) -> str:
    """Create a tiny off-screen context and render once; return the backend used.

    Raises:
      RenderError: no GL context can be created (the message says what to install).
    """
    backend = check_gl(gl)
    model = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><geom type='sphere' size='0.1'/></worldbody></mujoco>")
    data = mujoco.MjData(model)
    try:
        with mujoco.Renderer(model, height=16, width=16) as r:
            r.update_scene(data)
            r.render()
    except Exception as e:  # the GL backends raise several types
        raise RenderError(f"cannot create an OpenGL context with MUJOCO_GL={backend!r} "
                          f"({type(e).__name__}: {e}). {_gl_hint(backend)}") from e
    return backend


# ----------------------------------------------------------------------------- style


def _hex(colour: str, alpha: float = 1.0) -> tuple[float, float, float, float]:
    c = colour.lstrip("#")
    return (int(c[0:2], 16) / 255, int(c[2:4], 16) / 255, int(c[4:6], 16) / 255, float(alpha))


# Okabe-Ito, as rendezvous.viz.figures.PALETTE (copied: figures imports matplotlib).
_OKABE_ITO = {
    "black": "#000000", "blue": "#0072B2", "vermillion": "#D55E00", "green": "#009E73",
    "purple": "#CC79A7", "orange": "#E69F00", "sky": "#56B4E9", "yellow": "#F0E442",
}
_FOLLOWER_CYCLE = ("blue", "vermillion", "green", "purple", "orange", "sky")
_NAMED_FOLLOWERS = len(_FOLLOWER_CYCLE)
# The arena floor's mean tone as an overlay colour (lit with lighting="soft", which
# renders an rgb of c at about 1.1 c): trails and rims fade into it without blending.
_FLOOR_TONE = np.array([0.705, 0.705, 0.69])
# b_ij key: red (epsilon) -> yellow -> green (1), ColorBrewer RdYlGn ends and middle.
_EDGE_RAMP = np.array([_hex("#d73027")[:3], _hex("#fdd835")[:3], _hex("#1a9850")[:3]])


@dataclass(frozen=True)
class Style:
    """Look of the overlays and the HUD. Widths in pixels, times in simulated seconds.

    Attributes:
      trail_s: length of the fading trails, s (0: none).
      trail_dt_s: spacing of trail points on a fixed time grid, s.
      trail_px: trail line width, px.
      edge_px: edge arrow shaft width, px.
      disk_alpha: opacity of the sensing-disk fill (0: none). MuJoCo draws translucent
        geoms twice, so the tint is about 1 - (1 - a)^2. The fill covers the union
        of the disks once (see :func:`union_of_disks`; N <= 64).
      rim_alpha: strength of the sensing-disk rim over the floor tone (0: none; drawn
        opaque, blended in colour, because opaque triangles render faster).
      disk_segments: segments of each sensing-disk rim; None: as few as keep the
        polygon within half a pixel of the circle (16 .. 72).
      ring_segments: segments of the rendezvous circle (every other one drawn: dashed).
      ring_px: rendezvous circle line width, px.
      goal_arrow_px: length of the theta* arrow, px (at least 0.5 m).
      min_view_half_m: the overview camera shows at least this half-height, m.
      view_margin_m: margin around the team's bounding box in the overview camera, m
        (None: the sensing radius R).
      camera_smooth_s: smoothing window of the overview camera, s.
      camera_elevation_deg: elevation of the overview camera (-90 = straight down).
      hud: draw the HUD.
      key: draw the colour key (b_ij, informed robot, rendezvous region) bottom left;
        None: only when the panel is at least 300 px high.
      labels: draw robot names next to the robots (only when N <= 8).
      shadows: render shadows (slow on the CPU: about 2.5x the frame time).
      reflections: render floor reflections (slow on the CPU).
      lighting: "soft" tones the arena's lights down so the floor is not washed out;
        "model" keeps the model's lights as they are.
      floor_contrast: contrast of the floor's checker texture, 0 (flat) .. 1 (as
        modelled), so that the overlays stand out.
    """

    trail_s: float = 20.0
    trail_dt_s: float = 1.0
    trail_px: float = 2.5
    edge_px: float = 3.0
    disk_alpha: float = 0.07
    rim_alpha: float = 0.5
    disk_segments: int | None = None
    ring_segments: int = 144
    ring_px: float = 2.5
    goal_arrow_px: float = 60.0
    min_view_half_m: float = 2.5
    view_margin_m: float | None = None
    camera_smooth_s: float = 3.0
    camera_elevation_deg: float = -90.0
    hud: bool = True
    key: bool | None = None
    labels: bool = True
    shadows: bool = False
    reflections: bool = False
    lighting: str = "soft"
    floor_contrast: float = 0.4


# ----------------------------------------------------------------------------- frame plan


@dataclass(frozen=True)
class FramePlan:
    """Which recorded sample each video frame shows.

    Frame k shows simulated time ``times[k] = t0 + k * speed / fps`` for
    k = 0 .. n - 1 with ``n = max(1, floor(duration * fps / speed + 1e-6))``,
    ``duration = t[-1] - t[0]`` (the recorded span); the state is the last
    recorded sample at or before that time (``sample[k]``). The video then lasts
    ``n / fps`` s = duration / speed (to within one frame).

    Attributes:
      fps: frames per second of the video.
      speed: simulated seconds per video second.
      times: (n,) simulated time of each frame, s.
      sample: (n,) index into the run's arrays.
    """

    fps: float
    speed: float
    times: np.ndarray
    sample: np.ndarray

    @property
    def n_frames(self) -> int:
        return len(self.times)

    @property
    def dt_s(self) -> float:
        """Simulated time between two frames, s."""
        return self.speed / self.fps


def _check_positive(field: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise RenderError(f"{field}: must be a number > 0, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise RenderError(f"{field}: must be a finite number > 0, got {value!r}")
    return v


def plan_frames(t: np.ndarray, *, fps: float, speed: float) -> FramePlan:
    """The :class:`FramePlan` of recorded times ``t`` (T,) s at ``fps`` and ``speed``."""
    fps = _check_positive("fps", fps)
    speed = _check_positive("speed", speed)
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or len(t) == 0:
        raise RenderError(f"t: must be a non-empty 1-D array of times, got shape {t.shape}")
    duration = float(t[-1] - t[0])
    n = max(1, math.floor(duration * fps / speed + 1e-6))
    times = t[0] + np.arange(n) * (speed / fps)
    tol = 1e-9 * max(1.0, abs(float(t[-1])))
    sample = np.clip(np.searchsorted(t, times + tol, side="right") - 1, 0, len(t) - 1)
    return FramePlan(fps=fps, speed=speed, times=times, sample=sample.astype(np.int64))


# ----------------------------------------------------------------------------- replay


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


class RunReplay:
    """The recorded states of a run directory, ready to be rendered.

    Args:
      run_dir: a directory written by :func:`rendezvous.run.loop.run`.

    Attributes:
      run_dir: the directory.
      scenario: the resolved :class:`~rendezvous.scenario.Scenario`.
      backend: backend of the run ("kinematic", "mujoco", or "unknown").
      model: the ``MjModel`` rendered (from model.xml, or rebuilt).
      names: (N,) robot names.
      t: (T,) time, s. pose: (T, N, 3) x m, y m, theta rad.
      informed: (N,) bool. body_radius: (N,) m. goal: (3,) x m, y m, theta* rad.
      collision_avoidance: (T,) bool.
      adjacency: (T, N, N) bool, j in N_i, or None (runs with N > 64).
      edges: (E, 2) initial edges (child, parent).
      uses_qpos: the full MuJoCo state of each sample is replayed.
      duration_s: recorded span t[-1] - t[0], s.
    """

    def __init__(self, run_dir: str | Path):
        run_dir = Path(run_dir)
        self.run_dir = run_dir
        traj_path = run_dir / "trajectory.npz"
        if not run_dir.is_dir() or not traj_path.is_file():
            raise RenderError(f"{run_dir}: not a run directory (no trajectory.npz); write one "
                              f"with `rendezvous run`")
        self.scenario: Scenario = load_scenario(run_dir / "scenario.toml")
        with np.load(traj_path) as npz:
            arrays = {k: npz[k] for k in npz.files}
        for key in ("t", "pose"):
            if key not in arrays:
                raise RenderError(f"{traj_path}: has no array {key!r}")
        self.t = np.asarray(arrays["t"], dtype=float)
        self.pose = np.asarray(arrays["pose"], dtype=float)
        n = self.pose.shape[1]
        sc = self.scenario
        if sc.n != n:
            raise RenderError(f"{run_dir}: scenario.toml has {sc.n} robots, trajectory.npz {n}")
        self.names = tuple(r.name for r in sc.robots)
        self.informed = np.asarray(arrays.get("informed", sc.informed()), dtype=bool)
        self.body_radius = np.asarray(arrays.get("body_radius", sc.body_radii()), dtype=float)
        self.goal = np.asarray(arrays.get("goal", [sc.goal.x_m, sc.goal.y_m, sc.goal.theta_rad]),
                               dtype=float)
        ca = arrays.get("collision_avoidance")
        self.collision_avoidance = (np.ones(len(self.t), dtype=bool) if ca is None
                                    else np.asarray(ca, dtype=bool))
        adj = arrays.get("adjacency")
        self.adjacency = None if adj is None else np.asarray(adj, dtype=bool)
        self.edges = np.asarray(arrays.get("edges", sc.initial_edges()),
                                dtype=np.int64).reshape(-1, 2)
        self.nav = sc.nav_params()
        self.backend = self._backend()
        self.model, self.model_source = self._model()
        self._handles()
        qpos = arrays.get("qpos")
        self.uses_qpos = (qpos is not None and qpos.ndim == 2 and qpos.shape[0] == len(self.t)
                          and qpos.shape[1] == self.model.nq)
        self._qpos = np.asarray(qpos, dtype=float) if self.uses_qpos else None
        self._wheel_angle = None if self.uses_qpos else self._integrate_wheels()

    # -- loading

    def _backend(self) -> str:
        import json

        try:
            return str(json.loads((self.run_dir / "run.json").read_text())["backend"])
        except (OSError, ValueError, KeyError, TypeError):
            return "unknown"

    def _model(self) -> tuple[mujoco.MjModel, str]:
        xml_path = self.run_dir / "model.xml"
        if xml_path.is_file():
            self.model_xml = xml_path.read_text()
            try:
                return mujoco.MjModel.from_xml_string(self.model_xml), str(xml_path)
            except ValueError as e:
                raise RenderError(f"{xml_path}: MuJoCo cannot load it: {e}") from None
        from ..run.loop import build_scenario_model

        built = build_scenario_model(self.scenario)
        self.model_xml = built.xml
        return built.model, "rebuilt from scenario.toml"

    def _handles(self) -> None:
        m = self.model
        free, wheels = [], []
        for name in self.names:
            jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{name}/root")
            if jid < 0:
                raise RenderError(f"{self.model_source}: no free joint {name}/root for robot "
                                  f"{name!r}")
            free.append(int(m.jnt_qposadr[jid]))
            adr = []
            for wheel in ("left_wheel", "right_wheel"):
                wid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{name}/{wheel}")
                adr.append(int(m.jnt_qposadr[wid]) if wid >= 0 else -1)
            wheels.append(adr)
        self._free_adr = np.array(free, dtype=np.int64)
        self._wheel_adr = np.array(wheels, dtype=np.int64)
        self._z0 = m.qpos0[self._free_adr + 2].copy()

    def _integrate_wheels(self) -> np.ndarray:
        """(T, N, 2) wheel angles (left, right), rad, of rolling without slip along the path."""
        phys = self.scenario.physics()
        r = np.array([p.wheel_radius_m for p in phys])
        half_track = 0.5 * np.array([p.track_m for p in phys])
        p = self.pose
        d = np.diff(p, axis=0)
        ds = d[..., 0] * np.cos(p[:-1, :, 2]) + d[..., 1] * np.sin(p[:-1, :, 2])
        dth = _wrap(d[..., 2])
        step = np.stack([(ds - dth * half_track) / r, (ds + dth * half_track) / r], axis=-1)
        out = np.zeros((len(self.t), p.shape[1], 2))
        np.cumsum(step, axis=0, out=out[1:])
        out += self.model.qpos0[np.maximum(self._wheel_adr, 0)][None]
        return out

    # -- state

    @property
    def n(self) -> int:
        return len(self.names)

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0])

    def plan(self, *, fps: float, speed: float) -> FramePlan:
        return plan_frames(self.t, fps=fps, speed=speed)

    def set_state(self, data: mujoco.MjData, i: int) -> None:
        """Write sample ``i`` into ``data`` and compute what rendering reads (no dynamics)."""
        m = self.model
        if self._qpos is not None:
            data.qpos[:] = self._qpos[i]
        else:
            data.qpos[:] = m.qpos0
            x, y, th = self.pose[i, :, 0], self.pose[i, :, 1], self.pose[i, :, 2]
            a = self._free_adr
            data.qpos[a] = x
            data.qpos[a + 1] = y
            data.qpos[a + 2] = self._z0
            data.qpos[a + 3] = np.cos(th / 2.0)
            data.qpos[a + 4] = 0.0
            data.qpos[a + 5] = 0.0
            data.qpos[a + 6] = np.sin(th / 2.0)
            ok = self._wheel_adr >= 0
            data.qpos[self._wheel_adr[ok]] = self._wheel_angle[i][ok]
        data.time = float(self.t[i])
        mujoco.mj_kinematics(m, data)
        mujoco.mj_comPos(m, data)
        mujoco.mj_camlight(m, data)

    # -- what the HUD and the overlays read

    def edges_at(self, i: int) -> np.ndarray:
        """(E', 2) directed edges (child, parent) in use at sample ``i``.

        The recorded neighbour sets when there are any (N <= 64), else the
        initial edges that are shorter than R.
        """
        if self.adjacency is not None:
            return np.argwhere(self.adjacency[i])
        if len(self.edges) == 0:
            return self.edges
        xy = self.pose[i, :, :2]
        d = np.linalg.norm(xy[self.edges[:, 0]] - xy[self.edges[:, 1]], axis=1)
        return self.edges[d < self.nav.sensing_radius_m]

    def stats(self, i: int) -> dict:
        """HUD figures of sample ``i``: t_s, avoidance (bool), min_pair_m, longest_edge_m.

        ``min_pair_m`` is the smallest centre distance of any pair (None for N = 1);
        ``longest_edge_m`` the longest edge in use (None without edges).
        """
        xy = self.pose[i, :, :2]
        n = len(xy)
        min_pair = None
        if 1 < n <= 1000:
            iu = np.triu_indices(n, 1)
            min_pair = float(np.linalg.norm(xy[iu[0]] - xy[iu[1]], axis=1).min())
        elif n > 1000:  # O(N log N) instead of N^2 / 2 pairs
            from scipy.spatial import cKDTree

            min_pair = float(cKDTree(xy).query(xy, k=2)[0][:, 1].min())
        e = self.edges_at(i)
        longest = None
        if len(e):
            longest = float(np.linalg.norm(xy[e[:, 0]] - xy[e[:, 1]], axis=1).max())
        return {"t_s": float(self.t[i]), "avoidance": bool(self.collision_avoidance[i]),
                "min_pair_m": min_pair, "longest_edge_m": longest}

    def robot_colours(self) -> np.ndarray:
        """(N, 4) RGBA of each robot's trail: as rendezvous.viz.figures."""
        out, k = [], 0
        many = int(np.sum(~self.informed)) > _NAMED_FOLLOWERS
        for i in range(self.n):
            if self.informed[i]:
                out.append(_hex("#1f1f1f"))
            elif many:
                out.append(_hex(_OKABE_ITO["blue"]))
            else:
                out.append(_hex(_OKABE_ITO[_FOLLOWER_CYCLE[k % len(_FOLLOWER_CYCLE)]]))
                k += 1
        return np.array(out, dtype=np.float32)


# ----------------------------------------------------------------------------- geoms


def _decor(g) -> None:
    """The fields ``mjv_initGeom`` leaves alone, set for an overlay (a decor geom)."""
    g.category = int(mujoco.mjtCatBit.mjCAT_DECOR)
    g.objtype = int(mujoco.mjtObj.mjOBJ_UNKNOWN)
    g.objid = -1
    g.segid = -1  # not in segmentation images
    g.castshadow = 0
    g.specular = 0.0  # Gouraud specular would light a bright wedge in each fan


def _address(a: np.ndarray) -> int:
    return int(a.__array_interface__["data"][0])


class _SceneArray:
    """A numpy view of ``scene.geoms`` (the C array of mjvGeom) for writing many geoms at once.

    The offsets of ``size``, ``pos``, ``mat``, ``rgba`` and the record size come
    from the addresses of the bindings' array views; the offsets of ``type``,
    ``segid`` and ``emission`` (mjvisualize.h: ten ints before ``size``, emission
    right after ``rgba``) are checked by writing through the bindings and reading
    back. :meth:`build` returns None when anything does not match (another MuJoCo
    layout): the caller then falls back to one ``mjv_initGeom`` per geom.
    """

    def __init__(self, scene: mujoco.MjvScene, raw: np.ndarray, stride: int, off: dict):
        self.scene, self.raw, self.stride, self.off = scene, raw, stride, off
        self._templates: dict[tuple[bool, float], np.ndarray] = {}

    @classmethod
    def build(cls, scene: mujoco.MjvScene) -> _SceneArray | None:
        import ctypes

        try:
            if scene.maxgeom < 2:
                return None
            g0, g1 = scene.geoms[0], scene.geoms[1]
            size0 = _address(g0.size)
            stride = _address(g1.size) - size0
            base = size0 - 10 * 4
            off = {"size": 40, "pos": _address(g0.pos) - base, "mat": _address(g0.mat) - base,
                   "rgba": _address(g0.rgba) - base}
            off["emission"] = off["rgba"] + 16
            if (stride < off["emission"] + 4 or off["pos"] != 52 or off["mat"] != 64
                    or off["rgba"] != 100):
                return None
            raw = np.frombuffer((ctypes.c_char * (stride * scene.maxgeom)).from_address(base),
                                dtype=np.uint8).reshape(scene.maxgeom, stride)
            g0.type, g0.segid, g0.emission = 7, 42, 0.125
            ok = (int(raw[0, 0:4].view(np.int32)[0]) == 7
                  and int(raw[0, 36:40].view(np.int32)[0]) == 42
                  and float(raw[0, off["emission"]:off["emission"] + 4].view(np.float32)[0])
                  == 0.125)
            g0.pos[:] = (1.0, 2.0, 3.0)
            ok = ok and np.array_equal(raw[0, 52:64].view(np.float32), [1.0, 2.0, 3.0])
            return cls(scene, raw, stride, off) if ok else None
        except Exception:  # noqa: BLE001 - any surprise: use the bindings instead
            return None

    def _template(self, transparent: bool, emission: float) -> np.ndarray:
        key = (transparent, float(emission))
        t = self._templates.get(key)
        if t is None:
            g = self.scene.geoms[self.scene.maxgeom - 1]
            rgba = np.float32([1, 1, 1, 0.5 if transparent else 1.0])
            mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_TRIANGLE, np.ones(3), np.zeros(3),
                                np.eye(3).ravel(), rgba)
            g.emission = float(emission)
            _decor(g)
            t = self.raw[self.scene.maxgeom - 1].copy()
            self._templates[key] = t
        return t

    def write(self, start: int, size, pos, mat, rgba, emission: np.ndarray) -> None:
        """Write triangles into records start .. start + M - 1 (arrays (M, 3/3/9/4), (M,))."""
        m = len(size)
        rows = self.raw[start:start + m]
        transparent = rgba[:, 3] < 1.0
        for tr in (False, True):
            for em in np.unique(emission):
                sel = (transparent == tr) & (emission == em)
                if sel.any():
                    rows[sel] = self._template(tr, float(em))
        o = self.off
        rows[:, o["size"]:o["size"] + 12] = np.ascontiguousarray(size, np.float32).view(np.uint8)
        rows[:, o["pos"]:o["pos"] + 12] = np.ascontiguousarray(pos, np.float32).view(np.uint8)
        rows[:, o["mat"]:o["mat"] + 36] = np.ascontiguousarray(mat, np.float32).view(np.uint8)
        rows[:, o["rgba"]:o["rgba"] + 16] = np.ascontiguousarray(rgba, np.float32).view(np.uint8)


class _Geoms:
    """Collects flat overlay geoms (triangles) and appends them to an ``MjvScene``.

    Every overlay is made of triangles (``mjGEOM_TRIANGLE``: vertices at pos,
    pos + size[0] * mat[:, 0], pos + size[1] * mat[:, 1]): on the CPU (llvmpipe)
    a triangle costs about 2 us of render time, against about 15 us for a line
    (``mjGEOM_LINE``) and 0.3-0.7 ms for a 3-D arrow or cylinder. :meth:`flush`
    writes them after the model's geoms, never past ``scene.maxgeom`` (the rest
    are counted in ``dropped``), in bulk through :class:`_SceneArray` when the
    layout checks pass, else with one ``mjv_initGeom`` each.
    """

    def __init__(self, scene: mujoco.MjvScene, bulk: _SceneArray | None,
                 view: tuple[float, float, float, float] | None = None):
        self.scene = scene
        self.bulk = bulk
        self.view = view  # (x0, x1, y0, y1): triangles wholly outside are culled
        self.dropped = 0
        self._parts: list[tuple[np.ndarray, ...]] = []
        self._meshes: list[tuple] = []

    def meshes(self, dataid: int, pos: np.ndarray, rot: np.ndarray, rgba,
               emission: float = 0.0) -> None:
        """Copies of the model mesh ``dataid`` (2 x mesh id) at (M, 3) ``pos``, rotated by
        ``rot`` (9,), coloured ``rgba`` (4,)."""
        pos = np.asarray(pos, dtype=float).reshape(-1, 3)
        self._meshes.append((int(dataid), pos, np.asarray(rot, dtype=float),
                             np.asarray(rgba, dtype=np.float32), float(emission)))

    def triangles(self, p0: np.ndarray, p1: np.ndarray, p2: np.ndarray, rgba,
                  emission: float = 0.0) -> None:
        """Flat triangles (p0[k], p1[k], p2[k]) of (M, 3) points, facing up (+z)."""
        p0, p1, p2 = (np.asarray(p, dtype=float).reshape(-1, 3) for p in (p0, p1, p2))
        m = len(p0)
        if m == 0:
            return
        rgba = np.broadcast_to(np.asarray(rgba, dtype=np.float32), (m, 4))
        self._parts.append((p0, p1, p2, rgba, np.full(m, emission, dtype=np.float32)))

    def flush(self) -> None:
        """Append the collected triangles to the scene."""
        self.commit(self.prepare())

    def prepare(self) -> tuple:
        """The collected triangles as geom records (sizes, pos, mats, rgba, emission),
        culled to the view, and the meshes; numpy only (no scene access: may run on
        another thread)."""
        meshes, self._meshes = self._meshes, []
        return self._prepare_triangles(), meshes

    def _prepare_triangles(self) -> tuple[np.ndarray, ...] | None:
        if not self._parts:
            return None
        p0, p1, p2, rgba, em = (np.concatenate(x) for x in zip(*self._parts, strict=True))
        self._parts = []
        if self.view is not None:
            x0, x1, y0, y1 = self.view
            xs = np.stack([p0[:, 0], p1[:, 0], p2[:, 0]])
            ys = np.stack([p0[:, 1], p1[:, 1], p2[:, 1]])
            seen = ((xs.max(axis=0) >= x0) & (xs.min(axis=0) <= x1)
                    & (ys.max(axis=0) >= y0) & (ys.min(axis=0) <= y1))
            if not seen.all():
                p0, p1, p2, rgba, em = p0[seen], p1[seen], p2[seen], rgba[seen], em[seen]
        e1, e2 = p1 - p0, p2 - p0
        n = np.cross(e1, e2)
        flip = n[:, 2] < 0
        e1[flip], e2[flip] = e2[flip].copy(), e1[flip].copy()
        n[flip] *= -1.0
        l1 = np.linalg.norm(e1, axis=1)
        l2 = np.linalg.norm(e2, axis=1)
        ln = np.linalg.norm(n, axis=1)
        ok = (l1 > 1e-12) & (l2 > 1e-12) & (ln > 1e-24)
        if not ok.all():
            p0, e1, e2, n, l1, l2, ln, rgba, em = (a[ok] for a in
                                                   (p0, e1, e2, n, l1, l2, ln, rgba, em))
        mats = np.stack([e1 / l1[:, None], e2 / l2[:, None], n / ln[:, None]],
                        axis=2).reshape(-1, 9)
        sizes = np.column_stack([l1, l2, np.zeros(len(l1))])
        return sizes, p0, mats, rgba, em

    def commit(self, prepared: tuple) -> None:
        """Append records from :meth:`prepare` to the scene (on the GL thread)."""
        triangles, meshes = prepared
        s = self.scene
        for dataid, pos, rot, rgba, emission in meshes:
            for p in pos:
                if s.ngeom >= s.maxgeom - 1:
                    self.dropped += 1
                    continue
                g = s.geoms[s.ngeom]
                s.ngeom += 1
                mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_MESH, np.ones(3), p, rot, rgba)
                g.dataid = dataid
                _decor(g)
                g.emission = emission
        if triangles is None:
            return
        sizes, p0, mats, rgba, em = triangles
        free = s.maxgeom - 1 - s.ngeom  # the last record is the bulk writer's scratch slot
        m = len(sizes)
        if m > free:
            self.dropped += m - max(free, 0)
            m = max(free, 0)
        if m == 0:
            return
        if self.bulk is not None:
            self.bulk.write(s.ngeom, sizes[:m], p0[:m], mats[:m], rgba[:m], em[:m])
            s.ngeom += m
            return
        tri = mujoco.mjtGeom.mjGEOM_TRIANGLE
        for k in range(m):
            g = s.geoms[s.ngeom]
            s.ngeom += 1
            mujoco.mjv_initGeom(g, tri, sizes[k], p0[k], mats[k], rgba[k])
            _decor(g)
            if em[k]:
                g.emission = float(em[k])

    def segments(self, a: np.ndarray, b: np.ndarray, width_m: float, rgba,
                 emission: float = 0.0) -> None:
        """Flat strips a[k] -> b[k] (M, 3) of ``width_m`` (2 triangles each), rgba (M, 4) or (4,).

        Lines (``mjGEOM_LINE``) would be simpler, but each costs about 15 us of
        render time on llvmpipe against about 2 us for a triangle.
        """
        if len(a) == 0:
            return
        vec = b - a
        length = np.linalg.norm(vec[:, :2], axis=1)
        u = vec[:, :2] / np.maximum(length, 1e-12)[:, None]
        side = np.column_stack([-u[:, 1], u[:, 0], np.zeros(len(u))]) * (0.5 * width_m)
        rgba = np.broadcast_to(np.asarray(rgba, dtype=np.float32), (len(a), 4))
        p0 = np.concatenate([a - side, a + side])
        p1 = np.concatenate([b - side, b - side])
        p2 = np.concatenate([a + side, b + side])
        self.triangles(p0, p1, p2, np.concatenate([rgba, rgba]), emission)

    def polyline(self, pts: np.ndarray, width_m: float, rgba, emission: float = 0.0) -> None:
        """Strips pts[k] -> pts[k + 1] of (K + 1, 3) points, rgba (K, 4) or (4,)."""
        self.segments(pts[:-1], pts[1:], width_m, rgba, emission)

    def disks(self, centres: np.ndarray, z: float, radius, rgba, unit: np.ndarray,
              emission: float = 0.0) -> None:
        """Filled disks (triangle fans) at (M, 2) centres; ``unit`` (S+1, 2) a unit circle."""
        m, s = len(centres), len(unit) - 1
        radius = np.broadcast_to(np.asarray(radius, dtype=float), (m,))
        c = np.column_stack([centres, np.full(m, z)])
        rim = c[:, None, :2] + radius[:, None, None] * unit[None]  # (M, S+1, 2)
        rim3 = np.concatenate([rim, np.full((m, s + 1, 1), z)], axis=2)
        p0 = np.repeat(c, s, axis=0)
        p1 = rim3[:, :-1].reshape(-1, 3)
        p2 = rim3[:, 1:].reshape(-1, 3)
        rgba = np.asarray(rgba, dtype=np.float32)
        if rgba.ndim == 2:
            rgba = np.repeat(rgba, s, axis=0)
        self.triangles(p0, p1, p2, rgba, emission)

    def arrows(self, a: np.ndarray, b: np.ndarray, width_m: float, head_m: float,
               rgba, emission: float = 0.3) -> None:
        """Flat arrows a[k] -> b[k] (M, 3): a strip shaft and a triangle head of length head_m."""
        if len(a) == 0:
            return
        vec = b - a
        length = np.linalg.norm(vec[:, :2], axis=1)
        u = vec / np.maximum(length, 1e-12)[:, None]
        side = np.column_stack([-u[:, 1], u[:, 0], np.zeros(len(u))])
        head = np.minimum(head_m, 0.6 * length)[:, None]
        base = b - u * head
        self.segments(a, base + u * head * 0.2, width_m, rgba, emission)
        self.triangles(b, base + side * head * 0.5, base - side * head * 0.5,
                       np.asarray(rgba, dtype=np.float32), emission)


_RIM_PX = 1.5  # sensing-disk rim width, px
_RIM_WIDTH_STEP = 1.25  # ratio of successive rim-mesh widths
_RIM_MESH_SEGMENTS = 64


def _ring_mesh(radius: float, width: float, segments: int,
               dashed: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """A flat ring (annulus of ``width`` around ``radius`` in the z = 0 plane, facing
    +z; an open surface, compiled with shell inertia): vertices (2 S, 3) and
    triangles (2 S, 3), or (S, 3) with ``dashed`` (every other segment)."""
    a = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    vert = np.concatenate([np.column_stack([r * np.cos(a), r * np.sin(a), np.zeros(segments)])
                           for r in (radius - width / 2, radius + width / 2)])
    k = np.arange(0, segments, 2 if dashed else 1)
    k1 = (k + 1) % segments
    inner, outer, inner1, outer1 = k, k + segments, k1, k1 + segments
    face = np.concatenate([np.column_stack([inner, outer, outer1]),
                           np.column_stack([inner, outer1, inner1])])
    return vert, face


_UNION_MAX_N = 64  # above this the fill is one disk per robot (overlaps blend twice)
_VORONOI_VERTEX_MAX_N = 16


def union_of_disks(xy: np.ndarray, radius: float, *, segments: int = 32):
    """Triangles tiling the union of the disks of ``radius`` around ``xy`` (N, 2), no overlap.

    Robot i's piece is its disk cut by the bisectors with every other robot (its
    Voronoi cell, convex), traced from the centre by the radial distance to the
    nearer of the rim and the bisectors at a regular ``segments``-gon of angles plus
    the angles of the corners (bisector meets rim; two bisectors meet, N <= 16);
    points inside a straight bisector run are dropped. Each pixel of the union is
    then blended once, however many disks cover it. Coincident robots split their
    disk between the lowest and the highest index.

    Returns:
      (p0, p1, p2): (M, 2) arrays, triangle k = (p0[k], p1[k], p2[k]) (fans from the
      centres; degenerate ones have zero area).
    """
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    n, R, eps = len(xy), float(radius), 1e-9
    d = xy[None, :, :] - xy[:, None, :]  # (n, n, 2): i -> j
    dist = np.hypot(d[..., 0], d[..., 1])
    phi = np.arctan2(d[..., 1], d[..., 0])
    same = dist < eps
    upper = np.triu(np.ones((n, n), dtype=bool), 1)
    phi = np.where(same & upper, 0.0, np.where(same & ~upper, np.pi, phi))
    h = dist / 2.0  # distance from p_i to the bisector with j
    active = (h < R) & ~np.eye(n, dtype=bool)
    angles = [np.broadcast_to(np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False),
                              (n, segments))]
    half = np.arccos(np.clip(h / R, 0.0, 1.0))
    for sign in (-1.0, 1.0):  # where each bisector meets the rim
        angles.append(np.where(active, phi + sign * half, np.nan))
    if 2 < n <= _VORONOI_VERTEX_MAX_N:  # where two bisectors meet (Voronoi vertices)
        u = np.stack([np.cos(phi), np.sin(phi)], axis=2)  # (n, n, 2) unit normals
        a11, a12 = u[:, :, None, 0], u[:, :, None, 1]
        a21, a22 = u[:, None, :, 0], u[:, None, :, 1]
        det = a11 * a22 - a12 * a21  # (n, j, k)
        with np.errstate(divide="ignore", invalid="ignore"):
            x = (h[:, :, None] * a22 - a12 * h[:, None, :]) / det
            y = (a11 * h[:, None, :] - h[:, :, None] * a21) / det
        pair = active[:, :, None] & active[:, None, :] & (np.abs(det) > 1e-9)
        pair &= np.triu(np.ones((n, n), dtype=bool), 1)[None]
        pair &= x * x + y * y < R * R
        angles.append(np.where(pair, np.arctan2(y, x), np.nan).reshape(n, -1))
    ang = np.concatenate(angles, axis=1) % (2.0 * np.pi)
    ang = np.sort(ang, axis=1)  # NaN (unused) last
    valid = ~np.isnan(ang)
    ang = np.where(valid, ang, 0.0)
    c = np.cos(ang[:, :, None] - phi[:, None, :])  # (n, A, n)
    with np.errstate(divide="ignore", invalid="ignore"):
        rj = np.where(active[:, None, :] & (c > 1e-12), h[:, None, :] / c, np.inf)
    which = np.argmin(rj, axis=2)
    r_line = np.take_along_axis(rj, which[..., None], axis=2)[..., 0]
    rho = np.minimum(R, r_line)
    on_line = r_line < R
    pts = xy[:, None, :] + rho[..., None] * np.stack([np.cos(ang), np.sin(ang)], axis=2)
    same_prev = np.roll(on_line, 1, axis=1) & (np.roll(which, 1, axis=1) == which)
    same_next = np.roll(on_line, -1, axis=1) & (np.roll(which, -1, axis=1) == which)
    keep = valid & (rho > eps) & ~(on_line & same_prev & same_next)
    p0, p1, p2 = [], [], []
    for i in range(n):
        k = np.flatnonzero(keep[i])
        if len(k) < 2:
            continue
        v = pts[i, k]
        p0.append(np.repeat(xy[i][None], len(v), axis=0))
        p1.append(v)
        p2.append(np.roll(v, -1, axis=0))
    if not p0:
        empty = np.zeros((0, 2))
        return empty, empty, empty
    return np.concatenate(p0), np.concatenate(p1), np.concatenate(p2)


def edge_colour(b: np.ndarray, epsilon: float) -> np.ndarray:
    """(..., 3) RGB of connectivity weights ``b`` in [epsilon, 1]: red -> yellow -> green."""
    s = np.clip((np.asarray(b, dtype=float) - epsilon) / (1.0 - epsilon), 0.0, 1.0)
    lo = s < 0.5
    u = np.where(lo, 2.0 * s, 2.0 * s - 1.0)[..., None]
    return np.where(lo[..., None], (1 - u) * _EDGE_RAMP[0] + u * _EDGE_RAMP[1],
                    (1 - u) * _EDGE_RAMP[1] + u * _EDGE_RAMP[2])


# ----------------------------------------------------------------------------- renderer


def _moving(x: np.ndarray, w: int, how: str) -> np.ndarray:
    """Centred moving max / mean over +-w samples along axis 0 (edges padded)."""
    if w <= 0 or len(x) < 2:
        return x.copy()
    pad = np.concatenate([np.repeat(x[:1], w, axis=0), x, np.repeat(x[-1:], w, axis=0)])
    win = np.lib.stride_tricks.sliding_window_view(pad, 2 * w + 1, axis=0)
    return win.max(axis=-1) if how == "max" else win.mean(axis=-1)


def _check_size(width, height) -> tuple[int, int]:
    for field, v in (("width", width), ("height", height)):
        if not isinstance(v, int | np.integer) or isinstance(v, bool) or v < 16:
            raise RenderError(f"size: {field} must be an integer >= 16 pixels, got {v!r}")
    return int(width), int(height)


@dataclass
class Panels:
    """What :meth:`SceneRenderer.render_panels` returns for frame ``k``.

    Attributes:
      k: frame index.
      images: one (height, width, 3) uint8 image per camera.
      labels: per camera, (N, 2) pixel positions of the robots (for name labels), or None.
    """

    k: int
    images: list[np.ndarray]
    labels: list[np.ndarray | None]


@dataclass
class _Camera:
    name: str
    free: mujoco.MjvCamera | None  # the overview follow camera
    cam_id: int  # model camera id (-1 for free)
    centre: np.ndarray | None = None  # (K, 2) overview track
    half: np.ndarray | None = None  # (K,) overview half-height at the team, m


class SceneRenderer:
    """Renders the frames of a :class:`FramePlan` of a :class:`RunReplay`.

    One ``mujoco.Renderer`` of ``width`` x ``height`` serves every camera; a
    frame is the cameras' panels side by side (``len(cameras) * width`` wide).
    GL calls (:meth:`render_panels`) must stay on the thread that created the
    renderer; :meth:`compose` (HUD, no GL) may run on another thread.

    Args:
      replay: the run.
      plan: which sample each frame shows (:func:`plan_frames`).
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
        self._cameras = [self._camera(c) for c in cameras]
        self._colours = replay.robot_colours()
        self._prepare_overlays()
        self.dropped_geoms = 0
        self._prefetched: queue.Queue | None = None
        self._hud = _Hud(self) if self.style.hud else None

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
            if nm and nm not in names and nm != _MODEL_OVERVIEW:
                names.append(nm)
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, _MODEL_OVERVIEW) < 0:
            names.remove("arena")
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

    def _camera(self, name: str) -> _Camera:
        if name == "overview":
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FREE
            cam.azimuth = 90.0
            cam.elevation = float(self.style.camera_elevation_deg)
            c = _Camera(name, cam, -1)
            c.centre, c.half = self._overview_track()
            return c
        model_name = _MODEL_OVERVIEW if name == "arena" else name
        return _Camera(name, None, mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA,
                                                     model_name))

    def _overview_track(self) -> tuple[np.ndarray, np.ndarray]:
        """(K, 2) look-at points and (K,) half-heights of the overview camera, smoothed."""
        s, r = self.style, self.replay
        xy = r.pose[self.plan.sample, :, :2]  # (K, N, 2)
        lo, hi = xy.min(axis=1), xy.max(axis=1)
        margin = r.nav.sensing_radius_m if s.view_margin_m is None else s.view_margin_m
        margin += float(r.body_radius.max())
        aspect = self.width / self.height
        half = np.maximum((hi[:, 1] - lo[:, 1]) / 2.0, (hi[:, 0] - lo[:, 0]) / (2.0 * aspect))
        half = np.maximum(half + margin, s.min_view_half_m)
        w = int(round(s.camera_smooth_s / 2.0 / self.plan.dt_s))
        half = _moving(_moving(half, w, "max"), w, "mean")
        centre = _moving((lo + hi) / 2.0, w, "mean")
        return centre, half

    def _prepare_overlays(self) -> None:
        s, r = self.style, self.replay
        self._circles: dict[int, np.ndarray] = {}
        a = np.linspace(0.0, 2.0 * np.pi, s.ring_segments + 1)
        self._ring = np.stack([np.cos(a), np.sin(a)], axis=1)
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

    def _view(self, cam: _Camera, k: int) -> tuple[mujoco.MjvCamera | int, float]:
        """The camera for frame k and the metres per pixel at the team."""
        if cam.free is not None:
            half = float(cam.half[k])
            tan = math.tan(math.radians(_FOVY_FREE_DEG) / 2.0)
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
                mpp = 2.0 * float(cam.half[k]) / self.height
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
            from .video import lower_priority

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
        """World rectangle seen by the top-down overview camera (None: no culling)."""
        if cam.free is None or self.style.camera_elevation_deg > -89.0:
            return None
        h = float(cam.half[k]) * 1.05
        w = h * self.width / self.height
        cx, cy = cam.centre[k]
        return (cx - w, cx + w, cy - h, cy + h)

    def render_panels(self, k: int) -> Panels:
        """Frame ``k``'s panels before the HUD (call on the GL thread)."""
        i = int(self.plan.sample[k])
        self.replay.set_state(self.data, i)
        images, labels = [], []
        r = self._renderer
        want_labels = self._hud is not None and self.style.labels and self.replay.n <= 8
        records = self._records(k)
        for cam, rec in zip(self._cameras, records, strict=True):
            view, _ = self._view(cam, k)
            r.update_scene(self.data, camera=view, scene_option=self._option)
            g = _Geoms(r.scene, self._bulk)
            g.commit(rec)
            self.dropped_geoms = max(self.dropped_geoms, g.dropped)
            images.append(r.render())
            if want_labels:
                pts = np.column_stack([self.replay.pose[i, :, :2],
                                       np.full(self.replay.n, 0.2)])
                labels.append(self.project(pts))
            else:
                labels.append(None)
        return Panels(k=k, images=images, labels=labels)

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
        ring = np.column_stack([np.array([gx, gy]) + self._ring_radius * self._ring,
                                np.full(len(self._ring), 0.003)])
        mesh = self._ring_mesh_for("ring", mpp)
        if mesh is not None:
            dataid, offset, rot = mesh
            g.meshes(dataid, np.array([[gx, gy, 0.003]]) + offset, rot, (0.10, 0.60, 0.30, 1.0),
                     emission=0.3)
        else:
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


# ----------------------------------------------------------------------------- HUD


def _font(size: int, bold: bool = False):
    from PIL import ImageFont

    names = (("DejaVuSans-Bold.ttf", "Arial Bold.ttf") if bold else
             ("DejaVuSans.ttf", "Arial.ttf"))
    for name in names:
        try:
            return ImageFont.truetype(name, size)
        except OSError:
            continue
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1
        return ImageFont.load_default()


_SLATE = np.float32([22, 27, 34])


def _shade(frame: np.ndarray, box: tuple[int, int, int, int], alpha: float = 0.62) -> None:
    """Darken frame[y0:y1, x0:x1] in place towards a dark slate (a translucent panel)."""
    x0, y0, x1, y1 = (int(v) for v in box)
    h, w = frame.shape[:2]
    x0, x1, y0, y1 = max(0, x0), min(w, x1), max(0, y0), min(h, y1)
    if x1 <= x0 or y1 <= y0:
        return
    keep = int(round(256 * (1.0 - alpha)))
    add = (_SLATE * alpha).astype(np.uint16)
    region = frame[y0:y1, x0:x1].astype(np.uint16)
    frame[y0:y1, x0:x1] = ((region * keep >> 8) + add).astype(np.uint8)


@dataclass(frozen=True)
class _Sprite:
    """A pre-rendered RGBA picture: premultiplied rgb (h, w, 3) and alpha (h, w, 1), float32."""

    rgb: np.ndarray  # (h, w, 3) uint16: rgb * alpha, alpha in 0 .. 256
    keep: np.ndarray  # (h, w, 1) uint16: 256 - alpha
    offset: tuple[int, int] = (0, 0)  # of the top-left corner from the text's anchor, px

    @classmethod
    def from_image(cls, img, offset: tuple[int, int] = (0, 0)) -> _Sprite:
        a = np.asarray(img, dtype=np.uint16)
        alpha = (a[..., 3:4] * 256 + 127) // 255
        return cls(rgb=a[..., :3] * alpha, keep=256 - alpha, offset=offset)

    @property
    def width(self) -> int:
        return self.keep.shape[1]

    def blit(self, frame: np.ndarray, x: int, y: int) -> None:
        """Composite onto ``frame`` with the top-left corner at (x, y), clipped."""
        h, w = self.keep.shape[:2]
        H, W = frame.shape[:2]
        x0, y0, x1, y1 = max(0, x), max(0, y), min(W, x + w), min(H, y + h)
        if x1 <= x0 or y1 <= y0:
            return
        sx, sy = x0 - x, y0 - y
        keep = self.keep[sy:sy + y1 - y0, sx:sx + x1 - x0]
        c = self.rgb[sy:sy + y1 - y0, sx:sx + x1 - x0]
        dst = frame[y0:y1, x0:x1]
        dst[...] = ((dst * keep + c) >> 8).astype(np.uint8)


class _Hud:
    """The HUD, drawn on each frame (no GL; :meth:`draw` may run on any thread).

    Static parts (labels, the key, the titles) are rendered with Pillow once
    into sprites; per frame only the boxes are shaded (numpy), the changing
    values are rendered (cached by text) and everything is composited.
    """

    _WHITE = (245, 245, 245, 255)
    _DIM = (185, 192, 200, 255)
    _ON = (255, 183, 77, 255)
    _OFF = (129, 199, 132, 255)
    _GOLD = (242, 176, 30, 255)
    _RING = (40, 170, 90, 255)
    _ROWS = ("t", "collision avoidance", "closest pair", "longest edge")

    def __init__(self, sr: SceneRenderer):
        from PIL import Image, ImageDraw

        self.sr = sr
        r = sr.replay
        H = sr.height
        self.size = size = max(10, round(7 + H / 60))
        self.font, self.bold = _font(size), _font(size, bold=True)
        self.small = _font(max(9, round(size * 0.8)))
        self.tiny = _font(max(8, round(size * 0.62)))
        self.R = r.nav.sensing_radius_m
        self.names = r.names
        self.pad = pad = max(4, size // 2)
        self.lh = lh = round(size * 1.3)
        self._cache: dict[tuple, _Sprite] = {}
        # stats box, top left: labels | values | notes
        self.col1 = round(max(self.font.getlength(t) for t in self._ROWS) + size)
        self.col2 = round(max(self.bold.getlength(t) for t in ("OFF", "00.00 m", "000.0 s"))
                          + size * 0.6)
        notes = (self._speed(sr.plan.speed) + " speed", "", "", f"R = {self.R:g} m")
        self.col3 = round(max(self.small.getlength(t) for t in notes))
        bw, bh = self.col1 + self.col2 + self.col3 + 3 * pad, len(self._ROWS) * lh + pad
        self.stats_box = (pad, pad, pad + bw, pad + bh)
        img = Image.new("RGBA", (bw, bh), (0, 0, 0, 0))
        d = ImageDraw.Draw(img)
        for j, (label, note) in enumerate(zip(self._ROWS, notes, strict=True)):
            y = pad // 2 + j * lh + lh // 2
            d.text((pad, y), label, font=self.font, fill=self._WHITE, anchor="lm")
            if note:
                d.text((pad + self.col1 + self.col2, y), note, font=self.small, fill=self._DIM,
                       anchor="lm")
        self.stats_static = _Sprite.from_image(img)
        # key, bottom left: b_ij colour bar, informed halo, rendezvous region
        key_w, key_h = round(size * 6), max(5, size // 2)
        texts = ("edge weight b", "informed robot", "rendezvous region")
        tw = max(self.small.getlength(t) for t in texts) + self.tiny.getlength("ij")
        kw, kh = round(size * 2.2 + tw + key_w + 4 * pad), 3 * lh + pad
        self.key_box = (pad, H - pad - kh, pad + kw, H - pad)
        img = Image.new("RGBA", (kw, kh), (0, 0, 0, 0))
        d = ImageDraw.Draw(img)
        ky = [pad // 2 + j * lh + lh // 2 for j in range(3)]
        bx = round(pad + size * 0.9)
        eps = r.nav.epsilon
        ramp = (edge_colour(np.linspace(eps, 1.0, key_w), eps) * 255).astype(np.uint8)
        bar = np.concatenate([np.repeat(ramp[None], key_h, axis=0),
                              np.full((key_h, key_w, 1), 255, np.uint8)], axis=2)
        img.paste(Image.fromarray(bar, "RGBA"), (bx, ky[0] - key_h // 2))
        d.text((bx - 3, ky[0]), "\u03b5", font=self.small, fill=self._WHITE, anchor="rm")
        d.text((bx + key_w + 3, ky[0]), "1", font=self.small, fill=self._WHITE, anchor="lm")
        tx = bx + key_w + size * 1.2
        d.text((tx, ky[0]), texts[0], font=self.small, fill=self._WHITE, anchor="lm")
        d.text((tx + self.small.getlength(texts[0]), ky[0] + size * 0.25), "ij",
               font=self.tiny, fill=self._WHITE, anchor="lm")
        r0, cx = size * 0.42, bx + key_w / 2
        d.ellipse((cx - r0, ky[1] - r0, cx + r0, ky[1] + r0), fill=self._GOLD)
        d.text((tx, ky[1]), texts[1], font=self.small, fill=self._WHITE, anchor="lm")
        for j in range(4):
            xa = bx + j * key_w / 4
            d.line((xa, ky[2], xa + key_w / 8, ky[2]), fill=self._RING, width=max(2, pad // 2))
        d.text((tx, ky[2]), texts[2], font=self.small, fill=self._WHITE, anchor="lm")
        self.key_static = _Sprite.from_image(img)
        key = sr.style.key
        self.show_key = H >= 300 if key is None else bool(key)
        # titles, top right of each panel
        self.title = f"{r.scenario.name} \u00b7 {r.backend} \u00b7 N = {r.n}"

    @staticmethod
    def _speed(x: float) -> str:
        return f"{x:g}\u00d7" if x >= 1 else f"1/{1 / x:g}\u00d7"

    def _text(self, text: str, font, fill, stroke: bool = False) -> _Sprite:
        """A cached sprite of ``text`` (anchored at its left-middle: see :meth:`_put`)."""
        key = (text, id(font), fill, stroke)
        sp = self._cache.get(key)
        if sp is None:
            from PIL import Image, ImageDraw

            sw = 2 if stroke else 0
            l, t, rgt, b = font.getbbox(text, anchor="lm", stroke_width=sw)
            img = Image.new("RGBA", (max(1, rgt - l + 2), max(1, b - t + 2)), (0, 0, 0, 0))
            ImageDraw.Draw(img).text((1 - l, 1 - t), text, font=font, fill=fill, anchor="lm",
                                     stroke_width=sw, stroke_fill=(248, 248, 248, 255))
            sp = _Sprite.from_image(img, offset=(l - 1, t - 1))
            if len(self._cache) > 2048:
                self._cache.clear()
            self._cache[key] = sp
        return sp

    def _put(self, frame, text: str, font, fill, x: float, y: float, stroke=False) -> None:
        sp = self._text(text, font, fill, stroke)
        sp.blit(frame, round(x + sp.offset[0]), round(y + sp.offset[1]))

    def _values(self, st: dict) -> list[tuple[str, tuple]]:
        on = st["avoidance"]
        mp = "\u2013" if st["min_pair_m"] is None else f"{st['min_pair_m']:.2f} m"
        le = st["longest_edge_m"]
        le_txt = "\u2013" if le is None else f"{le:.2f} m"
        return [
            (f"{st['t_s']:.1f} s", self._WHITE),
            ("ON" if on else "OFF", self._ON if on else self._OFF),
            (mp, self._WHITE),
            (le_txt, self._WHITE if le is None or le < 0.9 * self.R else self._ON),
        ]

    def draw(self, frame: np.ndarray, panels: Panels, cameras: list[str]) -> np.ndarray:
        """Draw the HUD on ``frame`` (in place; returned)."""
        sr, pad, lh = self.sr, self.pad, self.lh
        W = sr.width
        st = sr.replay.stats(int(sr.plan.sample[panels.k]))
        x0, y0 = self.stats_box[:2]
        _shade(frame, self.stats_box)
        self.stats_static.blit(frame, x0, y0)
        for j, (value, colour) in enumerate(self._values(st)):
            y = y0 + pad // 2 + j * lh + lh // 2
            self._put(frame, value, self.bold, colour, x0 + pad + self.col1, y)
        if self.show_key:
            _shade(frame, self.key_box)
            self.key_static.blit(frame, *self.key_box[:2])
        for c, cam in enumerate(cameras):
            x1 = (c + 1) * W - pad
            label = self.title if len(cameras) == 1 else f"{cam}  \u00b7  {self.title}"
            sp = self._text(label, self.small, self._WHITE)
            tw = sp.width + 2 * pad
            _shade(frame, (x1 - tw, pad, x1, pad + lh))
            self._put(frame, label, self.small, self._WHITE, x1 - tw + pad, pad + lh / 2)
            pos = panels.labels[c] if c < len(panels.labels) else None
            if pos is not None:
                self._labels(frame, pos, c)
        return frame

    def _labels(self, frame: np.ndarray, pos: np.ndarray, c: int) -> None:
        W, H, size = self.sr.width, self.sr.height, self.size
        taken: list[tuple[float, float, float, float]] = []
        for j, (u, v) in enumerate(pos):
            if not (np.isfinite(u) and np.isfinite(v)):
                continue
            u += c * W
            if not (c * W <= u < (c + 1) * W - size and size <= v < H):
                continue
            sp = self._text(self.names[j], self.small, (30, 30, 30, 255), stroke=True)
            x, y = u + size * 0.5, v - size * 1.1
            box = (x, y - size / 2, x + sp.width, y + size / 2)
            if any(box[0] < b[2] and b[0] < box[2] and box[1] < b[3] and b[1] < box[3]
                   for b in taken):
                continue  # would overlap a label already drawn
            taken.append(box)
            sp.blit(frame, round(x + sp.offset[0]), round(y + sp.offset[1]))
