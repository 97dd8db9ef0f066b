"""OpenGL set-up of the off-screen renderer: MUJOCO_GL, the import of mujoco, checks.

OpenGL backend: ``MUJOCO_GL`` is read by MuJoCo when it is first imported, so
this module sets it to ``egl`` *before* importing mujoco, unless the user has
set it already (then it is kept). EGL renders headless on NVIDIA GPUs and on
the CPU through Mesa's llvmpipe; OSMesa is used only when asked for
(``MUJOCO_GL=osmesa`` in the environment, or ``rendezvous video --gl osmesa``,
which sets it before anything imports mujoco). A missing EGL device or a GL
context that cannot be created raises :class:`~rendezvous.errors.RenderError`
with the backend and what to install or set.

Every module of :mod:`rendezvous.viz` that uses mujoco imports this one before
``import mujoco``.
"""

from __future__ import annotations

import os
import sys

from ..errors import RenderError

__all__ = ["GL_BACKENDS", "active_gl_backend", "check_gl", "probe_gl"]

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
