"""The HUD, drawn with Pillow on the composed frame, and :class:`Panels` (what it draws on).

A HUD is drawn on the uint8 frame with Pillow: simulated time and speed-up,
the phase (collision avoidance on / off), the smallest centre distance of any
pair, the longest edge in use (with R), and a colour key of b_ij.

No GL and no import of the renderer: :class:`_Hud` reads the
:class:`~rendezvous.viz.renderer.SceneRenderer` it is given (its replay, plan,
style and panel size), and :class:`Panels` is defined here so that
:mod:`rendezvous.viz.renderer` imports this module, not the other way round.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .style import edge_colour

__all__ = ["Panels"]


@dataclass
class Panels:
    """What :meth:`rendezvous.viz.renderer.SceneRenderer.render_panels` returns for frame ``k``.

    Attributes:
      k: frame index.
      images: one (height, width, 3) uint8 image per camera.
      labels: per camera, (N, 2) pixel positions of the robots (for name labels), or None.
      body_px: per camera, (N,) body radii in pixels (labels keep clear of every
        body), or None (a default clearance).
    """

    k: int
    images: list[np.ndarray]
    labels: list[np.ndarray | None]
    body_px: list[np.ndarray | None] | None = None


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
    _ROWS = ("t", "avoidance", "closest pair", "longest edge")

    def __init__(self, sr):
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

    def _title(self, c: int, cameras: list[str]) -> str:
        return self.title if len(cameras) == 1 else f"{cameras[c]}  \u00b7  {self.title}"

    def _title_box(self, c: int, cameras: list[str]) -> tuple[int, int, int, int]:
        """Panel ``c``'s title box, in the panel's pixels: top right, or, where the first
        panel's stats box or key would overlap it (a narrow panel), bottom right, or
        under the stats box."""
        W, H, pad, lh = self.sr.width, self.sr.height, self.pad, self.lh
        tw = self._text(self._title(c, cameras), self.small, self._WHITE).width + 2 * pad
        own = [self.stats_box, *([self.key_box] if self.show_key else [])] if c == 0 else []
        below = self.stats_box[3] + pad
        for box in ((W - pad - tw, pad, W - pad, pad + lh),
                    (W - pad - tw, H - pad - lh, W - pad, H - pad),
                    (pad, below, pad + tw, below + lh)):
            if not any(box[0] < b[2] and b[0] < box[2] and box[1] < b[3] and b[1] < box[3]
                       for b in own):
                return box
        return box

    def boxes(self, c: int, cameras: list[str]) -> list[tuple[int, int, int, int]]:
        """The HUD's boxes on panel ``c`` in that panel's pixels, (u0, v0, u1, v1): the
        stats box and the key (first panel), the title (every panel). What the overview
        camera keeps the team out of (:mod:`rendezvous.viz.framing`)."""
        out = [self._title_box(c, cameras)]
        if c == 0:
            out.append(self.stats_box)
            if self.show_key:
                out.append(self.key_box)
        return out

    def label_margin_px(self) -> tuple[float, float]:
        """(u, v) room kept beside the team for its labels, px: half the widest label and
        half a line, so a robot at the edge of the free area still has a free corner on
        its inner side (a label takes the first free one of four)."""
        w = max((self._text(nm, self.small, (30, 30, 30, 255), stroke=True).width
                 for nm in self.names), default=0)
        return 0.5 * w + 2.0, 0.5 * self.size + 2.0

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
        for c in range(len(cameras)):
            u0, v0, u1, v1 = self._title_box(c, cameras)
            _shade(frame, (u0 + c * W, v0, u1 + c * W, v1))
            self._put(frame, self._title(c, cameras), self.small, self._WHITE,
                      u0 + c * W + pad, v0 + lh / 2)
            pos = panels.labels[c] if c < len(panels.labels) else None
            if pos is not None:
                radii = panels.body_px[c] if panels.body_px and c < len(panels.body_px) else None
                for sp, box in self.place_labels(pos, c, radii, cameras):
                    sp.blit(frame, round(box[0] + sp.offset[0]),
                            round((box[1] + box[3]) / 2 + sp.offset[1]))
        return frame

    def place_labels(self, pos: np.ndarray, c: int, radii, cameras: list[str]) -> list:
        """Robot names beside the robots, as (sprite, box in frame pixels) pairs: each
        label takes the first of four places around its robot (upper right, upper
        left, lower right, lower left, just clear of the body) that covers no robot,
        no other label and no HUD box and stays in the panel; a robot with no such
        place goes unlabelled."""
        W, H, size = self.sr.width, self.sr.height, self.size
        pos = np.asarray(pos, dtype=float)
        r = (np.full(len(pos), 0.5 * size) if radii is None
             else np.maximum(np.asarray(radii, dtype=float), 2.0))
        ok = np.isfinite(pos).all(axis=1)
        bodies = [(u + c * W, v, rj) for (u, v), rj, good in zip(pos, r, ok, strict=True)
                  if good]
        taken: list[tuple[float, float, float, float]] = [
            (b[0] + c * W, b[1], b[2] + c * W, b[3]) for b in self.boxes(c, cameras)]
        placed = []

        def free(box) -> bool:
            if not (c * W <= box[0] and box[2] < (c + 1) * W and 0 <= box[1] and box[3] < H):
                return False
            for bu, bv, br in bodies:  # the box's nearest point to the body's centre
                nu, nv = min(max(bu, box[0]), box[2]), min(max(bv, box[1]), box[3])
                if (nu - bu) ** 2 + (nv - bv) ** 2 < br * br:
                    return False
            return not any(box[0] < b[2] and b[0] < box[2] and box[1] < b[3] and b[1] < box[3]
                           for b in taken)

        gap = 2.0
        for j, (u, v) in enumerate(pos):
            if not ok[j]:
                continue
            u += c * W
            sp = self._text(self.names[j], self.small, (30, 30, 30, 255), stroke=True)
            w, h = sp.width, size
            d = r[j] * 0.75 + gap  # corner of the body's bounding square, nearly
            for dx, dy in ((1, -1), (-1, -1), (1, 1), (-1, 1)):
                x0 = u + d if dx > 0 else u - d - w
                y0 = v - d - h if dy < 0 else v + d
                box = (x0, y0, x0 + w, y0 + h)
                if free(box):
                    taken.append(box)
                    placed.append((sp, box))
                    break
        return placed
