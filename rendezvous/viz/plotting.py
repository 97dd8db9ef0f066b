"""The figures' shared look: the colour-blind-safe palette, rc settings, axes helpers.

Matplotlib only; imported by :mod:`rendezvous.viz.figures` and :mod:`rendezvous.viz.fields`.
"""

from __future__ import annotations

import matplotlib
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

PALETTE = {
    "black": "#000000",
    "blue": "#0072B2",
    "vermillion": "#D55E00",
    "green": "#009E73",
    "purple": "#CC79A7",
    "orange": "#E69F00",
    "sky": "#56B4E9",
    "yellow": "#F0E442",
}
_CYCLE = ("blue", "vermillion", "green", "purple", "orange", "sky")
_GREY = "#7F7F7F"
_LIGHT = "#D9D9D9"
_IR_COLOUR = PALETTE["black"]
_FR_STYLE = (0, (6, 2, 1.2, 2))  # dash-dot
DPI = 150

#: Above this many robots: no per-robot colours, heading arrows or labels.
MANY_ROBOTS = 30
#: Above this many followers (or edges) the legend names no individual robot (edge).
_NAMED = len(_CYCLE)

#: File name of each figure written by :func:`make_figures`.
FIGURE_FILES = {
    "trajectories": "trajectories.png",
    "distances": "distances.png",
    "graph": "graph.png",
    "dipolar": "dipolar.png",
    "weights": "weights.png",
}

_RC = {
    "font.size": 9,
    "axes.titlesize": 9,
    "axes.labelsize": 9,
    "legend.fontsize": 7.5,
    "xtick.labelsize": 8,
    "ytick.labelsize": 8,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "axes.grid": True,
    "grid.color": "#E6E6E6",
    "grid.linewidth": 0.6,
    "legend.frameon": True,
    "legend.framealpha": 0.9,
    "legend.edgecolor": "#CCCCCC",
    "mathtext.fontset": "dejavusans",
    "savefig.dpi": DPI,
}


def _style():
    return matplotlib.rc_context(_RC)


def _new_axes(ax: Axes | None, size: tuple[float, float]) -> Axes:
    """``ax`` itself, or the Axes of a new figure on an Agg canvas (no pyplot)."""
    if ax is not None:
        return ax
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig.add_subplot()
