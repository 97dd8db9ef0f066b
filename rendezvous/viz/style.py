"""Look of the overlays and the HUD: :class:`Style`, and the colours they use.

The robots' trail colours (as :mod:`rendezvous.viz.figures`), the floor tone the
trails and rims fade into, and the colour ramp of the connectivity weight b_ij
(:func:`edge_colour`). numpy only (no GL).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Style", "edge_colour"]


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
        of the disks once (see :func:`~rendezvous.viz.geometry.union_of_disks`; N <= 64).
      rim_alpha: strength of the sensing-disk rim over the floor tone (0: none; drawn
        opaque, blended in colour, because opaque triangles render faster).
      disk_segments: segments of each sensing-disk rim; None: as few as keep the
        polygon within half a pixel of the circle (16 .. 72).
      ring_segments: segments of the rendezvous circle (every other one drawn: dashed).
      ring_px: rendezvous circle line width, px.
      goal_arrow_px: length of the theta* arrow, px (at least 0.5 m).
      min_view_half_m: the overview camera shows at least this half-height, m.
      view_margin_m: margin around the team's bounding box in the overview camera, m
        (None: 0.2 R, rendezvous.viz.renderer.VIEW_MARGIN_OF_R).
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
    min_view_half_m: float = 1.2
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


def edge_colour(b: np.ndarray, epsilon: float) -> np.ndarray:
    """(..., 3) RGB of connectivity weights ``b`` in [epsilon, 1]: red -> yellow -> green."""
    s = np.clip((np.asarray(b, dtype=float) - epsilon) / (1.0 - epsilon), 0.0, 1.0)
    lo = s < 0.5
    u = np.where(lo, 2.0 * s, 2.0 * s - 1.0)[..., None]
    return np.where(lo[..., None], (1 - u) * _EDGE_RAMP[0] + u * _EDGE_RAMP[1],
                    (1 - u) * _EDGE_RAMP[1] + u * _EDGE_RAMP[2])
