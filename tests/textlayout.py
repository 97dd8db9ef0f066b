"""Text that a figure draws: every piece inside the figure, no two on top of each other.

:func:`text_problems` draws a Matplotlib figure, recording each text it actually draws
(ticks outside the view and empty strings are not drawn), takes each text's extent from
Matplotlib itself (``Text.get_window_extent``) and reports texts that reach outside the
figure (clipped in the PNG) and pairs whose boxes overlap.
"""

from __future__ import annotations

from matplotlib.backends.backend_agg import FigureCanvasAgg


def drawn_texts(fig) -> tuple[list, object]:
    """The Text artists ``fig`` draws (each once, in drawing order), and the renderer.

    ``Text.draw`` is wrapped for one draw of the figure: a text counts when its draw
    runs while it is visible and not blank (Matplotlib skips ticks outside the view)."""
    from matplotlib.text import Text

    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    renderer = canvas.get_renderer()
    seen: dict[int, object] = {}
    real = Text.draw

    def record(self, r):
        if self.get_visible() and self.get_text().strip():
            seen.setdefault(id(self), self)
        return real(self, r)

    Text.draw = record
    try:
        fig.draw(renderer)
    finally:
        Text.draw = real
    return list(seen.values()), renderer


def text_problems(fig, *, tolerance_px: float = 0.5) -> list[str]:
    """What is clipped or overlaps among the texts ``fig`` draws, as readable strings."""
    texts, renderer = drawn_texts(fig)
    w, h = fig.bbox.width, fig.bbox.height
    boxes = [(t, t.get_window_extent(renderer)) for t in texts]
    out = []
    for t, b in boxes:
        if b.x0 < -tolerance_px or b.y0 < -tolerance_px or b.x1 > w + tolerance_px \
                or b.y1 > h + tolerance_px:
            out.append(f"clipped: {t.get_text()!r} at {tuple(round(v) for v in b.extents)} "
                       f"in a {w:.0f} x {h:.0f} figure")
    for i, (t, a) in enumerate(boxes):
        for s, b in boxes[i + 1:]:
            dx = min(a.x1, b.x1) - max(a.x0, b.x0)
            dy = min(a.y1, b.y1) - max(a.y0, b.y0)
            if dx > tolerance_px and dy > tolerance_px:
                out.append(f"overlap: {t.get_text()!r} and {s.get_text()!r}")
    return out
