"""Framing of the top-down overview camera: the team inside the part of the frame the HUD
leaves free.

The HUD's panels (the stats box top left, the colour key bottom left, the title top
right) are drawn over the scene. The overview camera therefore frames the team, with
its labels, inside the largest rectangle of the panel that no HUD box covers
(:func:`best_free_rect`), not the whole panel: :func:`overview_track` chooses, frame by
frame, the camera's look-at point and height so that every robot's body and every
label place lies inside that rectangle. No GL here: pixel geometry and numpy only.

Pixel coordinates: u to the right, v down, origin at the panel's top-left corner. The
camera looks straight down with the world's +x to the right and +y up in the image.
A rectangle is ``(u0, v0, u1, v1)``.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

__all__ = ["Rect", "free_rects", "best_free_rect", "overview_track", "oblique_track",
           "project_free", "moving"]

Rect = tuple[float, float, float, float]


def moving(x: np.ndarray, w: int, how: str) -> np.ndarray:
    """Centred moving max / mean over +-w samples along axis 0 (edges padded)."""
    if w <= 0 or len(x) < 2:
        return x.copy()
    pad = np.concatenate([np.repeat(x[:1], w, axis=0), x, np.repeat(x[-1:], w, axis=0)])
    win = np.lib.stride_tricks.sliding_window_view(pad, 2 * w + 1, axis=0)
    return win.max(axis=-1) if how == "max" else win.mean(axis=-1)


def _overlaps(a: Rect, b: Rect) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def free_rects(width: float, height: float, boxes) -> list[Rect]:
    """Every rectangle of the panel with edges on the panel's or the boxes' edges that
    overlaps no box (the maximal free rectangles are among them)."""
    boxes = [tuple(float(v) for v in b) for b in boxes]
    us = sorted({0.0, float(width), *(min(max(b[i], 0.0), width) for b in boxes for i in (0, 2))})
    vs = sorted({0.0, float(height), *(min(max(b[i], 0.0), height)
                                       for b in boxes for i in (1, 3))})
    out = []
    for (u0, u1), (v0, v1) in itertools.product(itertools.combinations(us, 2),
                                                itertools.combinations(vs, 2)):
        r = (u0, v0, u1, v1)
        if not any(_overlaps(r, b) for b in boxes):
            out.append(r)
    return out


def best_free_rect(width: float, height: float, boxes, *, extent_m: tuple[float, float],
                   margin_px: tuple[float, float], centred: bool = False) -> Rect:
    """The free rectangle (:func:`free_rects`) that shows a team of half extents
    ``extent_m`` (x, y) largest, with ``margin_px`` (u, v) kept free inside it on every
    side (room for labels); the whole panel when no box is given. Ties: the larger one.
    ``centred``: only rectangles that hold the panel's centre (an oblique camera looks
    at the team through it).
    """
    best, key = (0.0, 0.0, float(width), float(height)), None
    ex, ey = (max(float(e), 1e-9) for e in extent_m)
    mx, my = margin_px
    for r in free_rects(width, height, boxes):
        ax, ay = (r[2] - r[0]) / 2.0 - mx, (r[3] - r[1]) / 2.0 - my
        if ax <= 0 or ay <= 0:
            continue
        if centred and not (r[0] < width / 2.0 < r[2] and r[1] < height / 2.0 < r[3]):
            continue
        k = (max(ex / ax, ey / ay), -(r[2] - r[0]) * (r[3] - r[1]))  # metres per pixel
        if key is None or k < key:
            best, key = r, k
    return best


def overview_track(xy: np.ndarray, *, width: int, height: int, rect: Rect, margin_m: float,
                   margin_px: tuple[float, float], min_half_m: float, smooth: int,
                   fovy_deg: float, label_z_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Look-at points and heights of the overview camera that keep the team in ``rect``.

    Args:
      xy: (K, N, 2) the robots' positions at each frame, m.
      width, height: the panel, px.
      rect: the free rectangle of the panel (:func:`best_free_rect`), px.
      margin_m: kept around the team's bounding box, m (bodies and some context).
      margin_px: (u, v) kept free inside ``rect`` beyond that, px (labels).
      min_half_m: the smallest half-height shown at the robots' height, m.
      smooth: half-width of the smoothing window, frames (zoom: a moving max then a
        moving mean; centre: a moving mean). The zoom is never below what a frame
        needs, so the smoothing cannot push a robot out of ``rect``.
      fovy_deg: the camera's vertical field of view.
      label_z_m: height of the points that must stay in ``rect`` (labels, body tops),
        m: they sit nearer the camera than the floor, so they spread a little wider.

    Returns:
      (K, 2) look-at points on the floor (z = 0), m, and (K,) half-heights of the view
      at the floor, m (the camera's distance is half / tan(fovy / 2)).
    """
    lo = xy.min(axis=1) - margin_m
    hi = xy.max(axis=1) + margin_m
    q = moving((lo + hi) / 2.0, smooth, "mean")  # the world point shown at rect's centre
    ext = np.maximum(hi - q, q - lo)  # (K, 2) half extents about q
    ax = (rect[2] - rect[0]) / 2.0 - margin_px[0]
    ay = (rect[3] - rect[1]) / 2.0 - margin_px[1]
    if ax <= 0 or ay <= 0:  # the rectangle is too small for the labels' room: use it all
        ax, ay = (rect[2] - rect[0]) / 2.0, (rect[3] - rect[1]) / 2.0
    # metres per pixel at the labels' height
    need = np.maximum(np.maximum(ext[:, 0] / ax, ext[:, 1] / ay), 2.0 * min_half_m / height)
    mpp = np.maximum(moving(moving(need, smooth, "max"), smooth, "mean"), need)
    cu, cv = (rect[0] + rect[2]) / 2.0, (rect[1] + rect[3]) / 2.0
    look = np.column_stack([q[:, 0] - (cu - width / 2.0) * mpp,
                            q[:, 1] + (cv - height / 2.0) * mpp])
    tan = math.tan(math.radians(fovy_deg) / 2.0)
    half_at_floor = mpp * height / 2.0 + label_z_m * tan
    return look, half_at_floor


def _oblique_frame(elevation_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """forward, up and right of MuJoCo's free camera at azimuth 90 (looking along +y)."""
    el = math.radians(elevation_deg)
    forward = np.array([0.0, math.cos(el), math.sin(el)])
    up = np.array([0.0, -math.sin(el), math.cos(el)])
    return forward, up, np.cross(forward, up)


def project_free(points: np.ndarray, lookat: np.ndarray, distance: np.ndarray, *,
                 elevation_deg: float, fovy_deg: float, width: int, height: int) -> np.ndarray:
    """Pixels (K, M, 2) of world points (K, M, 3) seen by MuJoCo's free camera (azimuth 90)
    at ``lookat`` (K, 3) from ``distance`` (K,); NaN behind the camera."""
    forward, up, right = _oblique_frame(elevation_deg)
    pos = lookat - distance[:, None] * forward  # (K, 3)
    rel = points - pos[:, None, :]
    zc = rel @ forward
    f = (height / 2.0) / math.tan(math.radians(fovy_deg) / 2.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = width / 2.0 + f * (rel @ right) / zc
        v = height / 2.0 - f * (rel @ up) / zc
    out = np.stack([u, v], axis=-1)
    out[zc <= 0] = np.nan
    return out


def oblique_track(xy: np.ndarray, *, width: int, height: int, rect: Rect, margin_m: float,
                  margin_px: tuple[float, float], elevation_deg: float, fovy_deg: float,
                  top_z_m: float, smooth: int) -> tuple[np.ndarray, np.ndarray]:
    """Look-at points and distances of an oblique free camera (looking north, down at
    ``elevation_deg``) that follows the team and keeps it in ``rect``.

    The camera looks at the centre of the team's bounding box (smoothed); its distance
    is the smallest for which the eight corners of the box (grown by ``margin_m``, from
    the floor to ``top_z_m``) project inside ``rect`` shrunk by ``margin_px``, found by
    bisection (the projections move towards the image centre as the camera backs off);
    then smoothed like :func:`overview_track`'s zoom, never below what a frame needs.
    ``rect`` must contain the image centre.

    Returns:
      (K, 3) look-at points, m, and (K,) distances, m.
    """
    lo = xy.min(axis=1) - margin_m
    hi = xy.max(axis=1) + margin_m
    centre = moving((lo + hi) / 2.0, smooth, "mean")
    look = np.column_stack([centre, np.zeros(len(centre))])
    corners = np.stack([np.column_stack([x, y, np.full(len(xy), z)])
                        for x in (lo[:, 0], hi[:, 0]) for y in (lo[:, 1], hi[:, 1])
                        for z in (0.0, top_z_m)], axis=1)  # (K, 8, 3)
    u0, v0 = rect[0] + margin_px[0], rect[1] + margin_px[1]
    u1, v1 = rect[2] - margin_px[0], rect[3] - margin_px[1]

    def inside(d: np.ndarray) -> np.ndarray:
        uv = project_free(corners, look, d, elevation_deg=elevation_deg, fovy_deg=fovy_deg,
                          width=width, height=height)
        with np.errstate(invalid="ignore"):
            ok = (uv[..., 0] >= u0) & (uv[..., 0] <= u1) & (uv[..., 1] >= v0) & (uv[..., 1] <= v1)
        return ok.all(axis=1)

    near = np.full(len(xy), 0.05)
    far = np.full(len(xy), 1.0)
    for _ in range(60):  # grow until every frame fits
        bad = ~inside(far)
        if not bad.any():
            break
        far[bad] *= 2.0
    for _ in range(40):
        mid = 0.5 * (near + far)
        ok = inside(mid)
        far = np.where(ok, mid, far)
        near = np.where(ok, near, mid)
    need = far
    dist = np.maximum(moving(moving(need, smooth, "max"), smooth, "mean"), need)
    return look, dist
