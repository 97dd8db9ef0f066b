"""Scene geometry of the overlays: flat triangles and meshes written into an ``MjvScene``.

:class:`_Geoms` collects the overlay triangles (strips, fans, arrows) and ring
meshes of a frame and appends them after the model's geoms, in bulk through
:class:`_SceneArray` (a checked numpy view of ``scene.geoms``) when the layout
checks pass; :func:`_ring_mesh` makes the flat ring meshes of the sensing-disk
rims and the rendezvous circle; :func:`union_of_disks` tiles the union of the
sensing disks so that the translucent fill covers each pixel once.
"""

from __future__ import annotations

from . import gl as _gl  # noqa: F401 - sets MUJOCO_GL: must run before mujoco is imported

# isort: split
import mujoco
import numpy as np

__all__ = ["union_of_disks"]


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
