"""The paper's figures from a run directory (and two from the functions alone).

* :func:`trajectories` (paper Fig. ``fig:trajectory``): paths in the plane,
  headings at start and end, p* with theta*, the rendezvous region R_r.
* :func:`distances` (Fig. ``fig:dis``): distance of every initial edge over
  time, R and delta1 marked, the phase with collision avoidance on shaded.
* :func:`interaction_graph` (Fig. ``fig:graph``): the initial directed graph,
  child -> parent.
* :func:`dipolar_field` (Fig. ``fig:dipolar``): phi_d over a disk workspace of
  R_w = 5 m with the flow of -grad phi_d.
* :func:`weights` (Fig. ``fig:weight``): b_ij and B_ij against distance with
  the caption's delta1 = 0.5 m, delta2 = 1 m, R = 2 m, epsilon = 0.01.

:func:`make_figures` writes all five as PNG files (``trajectories.png``,
``distances.png``, ``graph.png``, ``dipolar.png``, ``weights.png``) into
``RUN_DIR/figures`` (or ``out_dir``), each atomically.

Matplotlib is used through its object API with the Agg canvas: no pyplot, no
global backend switch, no figure registry, so nothing accumulates across calls.
Each plotting function takes an optional ``ax`` (any Matplotlib Axes, pyplot's
included) and returns the Axes it drew on; without one it creates a new
figure on an Agg canvas (``ax.figure``). Styling is applied with
``matplotlib.rc_context`` for the duration of a call only.

Colours are the Okabe-Ito palette (colour-blind safe); the informed robot (IR)
is drawn black with a solid line, the followers (FR) dash-dot, as in the
paper's Fig. ``fig:trajectory``. Large groups (more than
:data:`MANY_ROBOTS` robots) drop per-robot colours, arrows and labels.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, FancyArrowPatch

from ..core.navigation import NavParams, collision_weight, connectivity_weight, dipolar
from ..errors import RendezvousError
from ..scenario.files import load_scenario
from ..scenario.spec import Scenario

__all__ = [
    "FIGURE_FILES",
    "MANY_ROBOTS",
    "PALETTE",
    "WEIGHT_FIGURE_PARAMS",
    "dipolar_field",
    "distances",
    "interaction_graph",
    "make_figures",
    "trajectories",
    "weights",
]

#: Okabe-Ito colours, informed robot first (black), then the followers' cycle.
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


# ----------------------------------------------------------------------------
# run directory


@dataclass(frozen=True)
class _Run:
    """What the figures read from a run directory (units: s, m, rad)."""

    path: Path
    scenario: Scenario
    t: np.ndarray  # (T,)
    pose: np.ndarray  # (T, N, 3)
    informed: np.ndarray  # (N,) bool
    edges: np.ndarray  # (E, 2) (child, parent)
    collision_avoidance: np.ndarray  # (T,) bool
    body_radius: np.ndarray  # (N,)
    goal: np.ndarray  # (3,) x, y, theta
    names: tuple[str, ...]

    @property
    def n(self) -> int:
        return self.pose.shape[1]

    def avoidance_off_time(self) -> float | None:
        """First time collision avoidance is off after being on (s); None if it never is."""
        on = self.collision_avoidance
        if not len(on) or np.all(on):
            return None
        return float(self.t[int(np.argmax(~on))])


def _load(run_dir: Path | str) -> _Run:
    """Read a run directory; RendezvousError naming the missing file(s)."""
    path = Path(run_dir)
    missing = [f for f in ("trajectory.npz", "scenario.toml") if not (path / f).is_file()]
    if missing:
        what = " and ".join(missing)
        hint = "" if path.is_dir() else " (the directory does not exist)"
        raise RendezvousError(
            f"{path}: missing {what}{hint}; a run directory holds trajectory.npz and "
            "scenario.toml (see rendezvous.run.loop)"
        )
    scenario = load_scenario(path / "scenario.toml")
    with np.load(path / "trajectory.npz") as z:
        need = ("t", "pose")
        absent = [k for k in need if k not in z.files]
        if absent:
            raise RendezvousError(
                f"{path / 'trajectory.npz'}: missing array(s) {', '.join(absent)}"
            )
        t = np.asarray(z["t"], dtype=float)
        pose = np.asarray(z["pose"], dtype=float)
        n = pose.shape[1]
        informed = (np.asarray(z["informed"], dtype=bool) if "informed" in z.files
                    else scenario.informed())
        edges = (np.asarray(z["edges"], dtype=np.intp) if "edges" in z.files
                 else scenario.initial_edges())
        ca = (np.asarray(z["collision_avoidance"], dtype=bool)
              if "collision_avoidance" in z.files else np.ones(len(t), dtype=bool))
        radius = (np.asarray(z["body_radius"], dtype=float) if "body_radius" in z.files
                  else scenario.body_radii())
        goal = (np.asarray(z["goal"], dtype=float) if "goal" in z.files else
                np.array([scenario.goal.x_m, scenario.goal.y_m, scenario.goal.theta_rad]))
    names = tuple(r.name for r in scenario.robots) if scenario.n == n else tuple(
        f"r{i}" for i in range(n))
    return _Run(path=path, scenario=scenario, t=t, pose=pose, informed=informed,
                edges=edges.reshape(-1, 2), collision_avoidance=ca, body_radius=radius,
                goal=goal, names=names)


def _as_run(run) -> _Run:
    return run if isinstance(run, _Run) else _load(run)


def _robot_colours(run: _Run) -> list[str]:
    """Colour of each robot: IR black, followers through the palette (grey when many)."""
    out, k = [], 0
    many = int(np.sum(~run.informed)) > _NAMED
    for i in range(run.n):
        if run.informed[i]:
            out.append(_IR_COLOUR)
        elif many:
            out.append(PALETTE["blue"])
        else:
            out.append(PALETTE[_CYCLE[k % len(_CYCLE)]])
            k += 1
    return out


def _avoid_marker(run: _Run):
    """Index of the sample at which avoidance switched off, or None."""
    t_off = run.avoidance_off_time()
    if t_off is None:
        return None
    return int(np.searchsorted(run.t, t_off))


# ----------------------------------------------------------------------------
# trajectories (fig:trajectory)


def trajectories(run_dir, ax: Axes | None = None, *, inset: bool | None = None) -> Axes:
    """Paths of the robots in the plane (paper Fig. ``fig:trajectory``).

    Draws each robot's path (x, y in m), the informed robot (IR) with a solid
    black line and the followers (FR) dash-dot; heading arrows at the start
    (hollow) and the end (filled); p* with an arrow along theta*; the
    rendezvous region (disk of radius R_r about p*, dashed) and the disk in which
    collision avoidance is switched off (dotted, radius ``switch_radius_m``),
    each drawn where it is not far larger than the paths; and the point of the
    informed robot's path at which collision avoidance switched off.

    Args:
      run_dir: a run directory (see :mod:`rendezvous.run.loop`).
      ax: Axes to draw on; a new figure when None.
      inset: add a zoomed inset around p* showing the final poses. Default:
        when the group is small (at most MANY_ROBOTS robots) and the robots end
        too close together to tell apart at the scale of the paths, yet not on
        top of one another (final spread between 0.4 % and 10 % of the extent).

    Returns:
      the Axes.
    """
    run = _as_run(run_dir)
    with _style():
        ax = _new_axes(ax, (6.0, 5.2))
        _draw_trajectories(ax, run)
        c = run.scenario.constants
        xy = run.pose[..., :2].reshape(-1, 2)
        span = float(np.max(np.ptp(xy, axis=0))) if len(xy) else 0.0
        spread = (float(np.max(np.linalg.norm(run.pose[-1, :, :2] - run.goal[:2], axis=1)))
                  if len(run.pose) else 0.0)
        zoom = max(1.6 * spread, 0.05 * c.switch_radius_m)
        if inset is None:
            # the end poses overlap at this scale but are apart in a zoom
            inset = run.n <= MANY_ROBOTS and 0.004 * span < spread < 0.1 * span
        if inset:
            _trajectory_inset(ax, run, zoom)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(
            f"Robot trajectories ({run.scenario.name}, N = {run.n}, "
            f"t = {run.t[0]:g} to {run.t[-1]:g} s)" if len(run.t) else "Robot trajectories"
        )
    return ax


def _draw_trajectories(ax: Axes, run: _Run) -> None:
    c = run.scenario.constants
    colours = _robot_colours(run)
    pose = run.pose
    n = run.n
    gx, gy, gth = (float(v) for v in run.goal)
    xy = pose[..., :2]
    lo = np.min(xy.reshape(-1, 2), axis=0) if xy.size else np.array([gx, gy])
    hi = np.max(xy.reshape(-1, 2), axis=0) if xy.size else np.array([gx, gy])
    lo = np.minimum(lo, [gx, gy])
    hi = np.maximum(hi, [gx, gy])
    span = max(float(np.max(hi - lo)), 1.0)
    arrow_len = 0.045 * span
    named = int(np.sum(~run.informed)) <= _NAMED

    # regions first (below the paths); a disk far larger than the paths is left out
    extra_handles: list = []
    extra_labels: list[str] = []
    if c.rendezvous_radius_m <= 1.5 * span:
        ax.add_patch(Circle((gx, gy), c.rendezvous_radius_m, fill=False, ls="--", lw=0.9,
                            ec=_GREY, zorder=1))
        extra_handles.append(Line2D([], [], ls="--", color=_GREY, lw=0.9))
        extra_labels.append(rf"rendezvous region $R_r$ = {c.rendezvous_radius_m:g} m")
    if c.workspace_radius_m <= 1.5 * span:  # the workspace is the disk R_w about the origin
        ax.add_patch(Circle((0.0, 0.0), c.workspace_radius_m, fill=False, lw=1.2,
                            ec="#444444", zorder=1))
        extra_handles.append(Line2D([], [], color="#444444", lw=1.2))
        extra_labels.append(rf"workspace boundary $R_w$ = {c.workspace_radius_m:g} m")
    extra_handles.append(Line2D([], [], ls=":", color=_GREY, lw=0.9, marker="o", mfc="#F2F2F2",
                                ms=7, mec=_GREY))
    extra_labels.append(f"avoidance-off disk ({c.switch_radius_m:g} m)")
    ax.add_patch(Circle((gx, gy), c.switch_radius_m, fill=True, fc="#F2F2F2", ls=":",
                        lw=0.9, ec=_GREY, zorder=1))

    # paths
    order = np.argsort(run.informed)  # followers first, informed on top
    if n <= MANY_ROBOTS:
        for i in order:
            ax.plot(xy[:, i, 0], xy[:, i, 1], color=colours[i],
                    lw=1.6 if run.informed[i] else 1.1,
                    ls="-" if run.informed[i] else _FR_STYLE, zorder=3 if run.informed[i] else 2,
                    label=(f"{run.names[i]} (IR)" if run.informed[i] else f"{run.names[i]} (FR)")
                    if named else None)
    else:
        segs = [xy[:, i] for i in range(n) if not run.informed[i]]
        ax.add_collection(LineCollection(segs, colors=PALETTE["blue"], linewidths=0.5,
                                         linestyles=[_FR_STYLE], alpha=0.5, zorder=2))
        for i in np.flatnonzero(run.informed):
            ax.plot(xy[:, i, 0], xy[:, i, 1], color=_IR_COLOUR, lw=1.6, zorder=3)
        ax.autoscale_view()

    # start / end markers and heading arrows
    if len(pose):
        start, end = pose[0], pose[-1]
        if n <= MANY_ROBOTS:
            for i in range(n):
                _heading_arrow(ax, start[i], arrow_len, colours[i], hollow=True)
                _heading_arrow(ax, end[i], arrow_len, colours[i], hollow=False)
        ax.scatter(start[:, 0], start[:, 1], s=10 if n <= MANY_ROBOTS else 5,
                   facecolors="white", edgecolors=colours, linewidths=0.8, zorder=5)

    # avoidance switch point on the informed robots' paths
    k_off = _avoid_marker(run)
    if k_off is not None and np.any(run.informed):
        p = xy[k_off, run.informed]
        ax.scatter(p[:, 0], p[:, 1], marker="D", s=22, fc=PALETTE["yellow"], ec="black",
                   lw=0.7, zorder=6,
                   label=f"avoidance off (t = {run.t[k_off]:.1f} s)")

    # goal
    ax.scatter([gx], [gy], marker="*", s=120, fc=PALETTE["vermillion"], ec="black", lw=0.6,
               zorder=7, label=r"goal $p^*$, $\theta^*$")
    ax.add_patch(FancyArrowPatch((gx, gy), (gx + 1.8 * arrow_len * math.cos(gth),
                                            gy + 1.8 * arrow_len * math.sin(gth)),
                                 arrowstyle="-|>", mutation_scale=10, lw=1.4,
                                 color=PALETTE["vermillion"], zorder=7))

    handles, labels = ax.get_legend_handles_labels()
    if not named:
        handles = [Line2D([], [], color=_IR_COLOUR, lw=1.6),
                   Line2D([], [], color=PALETTE["blue"], lw=1.0, ls=_FR_STYLE)] + handles
        labels = ["informed robot (IR)", "followers (FR)"] + labels
    handles += extra_handles
    labels += extra_labels
    handles += [Line2D([], [], marker="o", ls="", mfc="white", mec="black", ms=4)]
    labels += ["start" + (" (hollow arrow: initial heading)" if n <= MANY_ROBOTS else "")]
    ax.legend(handles, labels, loc="lower left", ncol=1)


def _heading_arrow(ax: Axes, pose, length: float, colour: str, *, hollow: bool) -> None:
    x, y, th = (float(v) for v in pose)
    if not all(map(math.isfinite, (x, y, th))):
        return
    ax.add_patch(FancyArrowPatch(
        (x, y), (x + length * math.cos(th), y + length * math.sin(th)),
        arrowstyle="-|>", mutation_scale=9, lw=1.0, shrinkA=0, shrinkB=0,
        fc="white" if hollow else colour, ec=colour, zorder=6))


def _trajectory_inset(ax: Axes, run: _Run, half_width: float) -> None:
    gx, gy = float(run.goal[0]), float(run.goal[1])
    ins = ax.inset_axes([0.62, 0.03, 0.36, 0.36])
    ins.grid(False)
    for s in ("top", "right"):
        ins.spines[s].set_visible(True)
    colours = _robot_colours(run)
    xy = run.pose[..., :2]
    for i in np.argsort(run.informed):
        ins.plot(xy[:, i, 0], xy[:, i, 1], color=colours[i],
                 lw=1.4 if run.informed[i] else 1.0, ls="-" if run.informed[i] else _FR_STYLE)
    ins.add_patch(Circle((gx, gy), run.scenario.constants.switch_radius_m, fill=True,
                         fc="#F2F2F2", ls=":", lw=0.9, ec=_GREY, zorder=0))
    alen = 0.12 * half_width
    for i in range(run.n):
        _heading_arrow(ins, run.pose[-1, i], alen, colours[i], hollow=False)
    k_off = _avoid_marker(run)
    if k_off is not None:
        p = xy[k_off, run.informed]
        ins.scatter(p[:, 0], p[:, 1], marker="D", s=16, fc=PALETTE["yellow"], ec="black",
                    lw=0.6, zorder=6)
    ins.scatter([gx], [gy], marker="*", s=70, fc=PALETTE["vermillion"], ec="black", lw=0.5,
                zorder=7)
    th = float(run.goal[2])
    ins.add_patch(FancyArrowPatch((gx, gy), (gx + 1.8 * alen * math.cos(th),
                                             gy + 1.8 * alen * math.sin(th)),
                                  arrowstyle="-|>", mutation_scale=8, lw=1.2,
                                  color=PALETTE["vermillion"], zorder=7))
    ins.set_xlim(gx - half_width, gx + half_width)
    ins.set_ylim(gy - half_width, gy + half_width)
    ins.set_aspect("equal")
    ins.tick_params(labelsize=6, length=2, pad=1)
    ins.set_title(f"final poses near $p^*$ (±{half_width:.2g} m)", fontsize=7, pad=2)
    ax.indicate_inset_zoom(ins, edgecolor=_GREY, alpha=0.8)


# ----------------------------------------------------------------------------
# distances (fig:dis)


def _undirected(edges: np.ndarray) -> np.ndarray:
    """(P, 2) unique unordered pairs (i < j) of directed edges."""
    e = np.asarray(edges, dtype=np.intp).reshape(-1, 2)
    e = e[e[:, 0] != e[:, 1]]
    if not len(e):
        return e
    return np.unique(np.sort(e, axis=1), axis=0)


def distances(run_dir, ax: Axes | None = None, *, all_pairs: bool | None = None) -> Axes:
    """Inter-robot distances over time (paper Fig. ``fig:dis``).

    One curve (m against s) per initial edge (unordered pair of the recorded
    ``edges``); with ``all_pairs`` the other pairs as faint grey curves.
    Horizontal lines mark R (connectivity radius), delta1 (collision region)
    and the body-contact distance (sum of the two largest body radii); the
    phase in which collision avoidance is on is shaded and its end marked by
    a vertical line. More than :data:`MANY_ROBOTS` edges are drawn as the
    min / median / max envelope over the edges instead.

    Args:
      run_dir: a run directory.
      ax: Axes to draw on; a new figure when None.
      all_pairs: also draw the non-edge pairs. Default: when N <= 12.

    Returns:
      the Axes.
    """
    run = _as_run(run_dir)
    c = run.scenario.constants
    with _style():
        ax = _new_axes(ax, (7.0, 4.0))
        t = run.t
        xy = run.pose[..., :2]
        pairs = _undirected(run.edges)
        if all_pairs is None:
            all_pairs = run.n <= 12
        dmax = 0.0
        # shading of the avoidance-on phase
        on = run.collision_avoidance
        t_off = run.avoidance_off_time()
        if len(t) and np.any(on):
            t_end = t_off if t_off is not None else t[-1]
            ax.axvspan(t[0], t_end, color="#EEF4FA", zorder=0, lw=0,
                       label="collision avoidance on")
        if t_off is not None:
            ax.axvline(t_off, color="#555555", lw=1.1, ls="-.", zorder=1,
                       label=f"avoidance switched off (t = {t_off:.1f} s)")

        if all_pairs and run.n >= 2:
            iu, ju = np.triu_indices(run.n, 1)
            edge_set = {tuple(p) for p in pairs.tolist()}
            others = [(i, j) for i, j in zip(iu.tolist(), ju.tolist(), strict=True)
                      if (i, j) not in edge_set]
            if others:
                o = np.array(others)
                d_o = np.linalg.norm(xy[:, o[:, 0]] - xy[:, o[:, 1]], axis=-1)
                segs = [np.column_stack([t, d_o[:, k]]) for k in range(len(o))]
                ax.add_collection(LineCollection(segs, colors=_LIGHT, linewidths=0.7, zorder=2))
                ax.plot([], [], color=_LIGHT, lw=0.7, label="other pairs")
                dmax = max(dmax, float(np.nanmax(d_o)))

        if len(pairs):
            d = np.linalg.norm(xy[:, pairs[:, 0]] - xy[:, pairs[:, 1]], axis=-1)  # (T, P)
            dmax = max(dmax, float(np.nanmax(d)))
            marker = "o" if len(t) < 2 else None
            if len(pairs) <= MANY_ROBOTS:
                styles = ("-", "--", "-.", ":")
                named = len(pairs) <= 2 * len(_CYCLE)
                for k, (i, j) in enumerate(pairs.tolist()):
                    if named:
                        colour = PALETTE[_CYCLE[k % len(_CYCLE)]]
                        ls = styles[(k // len(_CYCLE)) % len(styles)]
                    else:
                        colour, ls = PALETTE["blue"], "-"
                    ax.plot(t, d[:, k], color=colour, ls=ls, lw=1.1 if named else 0.8,
                            marker=marker, zorder=3,
                            label=f"{run.names[i]}–{run.names[j]}" if named else None)
                if not named:
                    ax.plot([], [], color=PALETTE["blue"], lw=1.1,
                            label=f"initial edges ({len(pairs)})")
                above = d >= c.sensing_radius_m
                first = [int(np.argmax(above[:, k])) for k in range(len(pairs))
                         if np.any(above[:, k])]
                if first:
                    ax.scatter(t[first], np.full(len(first), c.sensing_radius_m), marker="X",
                               s=40, fc=PALETTE["vermillion"], ec="black", lw=0.5, zorder=5,
                               label=r"edge first reaches $R$")
            else:
                lo, med, hi = (np.nanmin(d, axis=1), np.nanmedian(d, axis=1),
                               np.nanmax(d, axis=1))
                ax.fill_between(t, lo, hi, color=PALETTE["sky"], alpha=0.35, lw=0, zorder=2,
                                label=f"initial edges, min–max ({len(pairs)} pairs)")
                ax.plot(t, med, color=PALETTE["blue"], lw=1.2, zorder=3, label="median edge")
                ax.plot(t, hi, color=PALETTE["blue"], lw=0.6, zorder=3)
                above = hi >= c.sensing_radius_m
                if np.any(above):
                    ax.scatter([t[int(np.argmax(above))]], [c.sensing_radius_m], marker="X",
                               s=40, fc=PALETTE["vermillion"], ec="black", lw=0.5, zorder=5,
                               label=r"an edge first reaches $R$")
        else:
            ax.text(0.5, 0.5, "no initial edges", transform=ax.transAxes, ha="center",
                    va="center", color=_GREY)

        contact = float(np.sum(np.sort(run.body_radius)[-2:])) if run.n >= 2 else 0.0
        refs = [(c.sensing_radius_m, rf"$R$ = {c.sensing_radius_m:g} m", "#222222", "-", 1.3),
                (c.delta1_m, rf"$\delta_1$ = {c.delta1_m:g} m", "#222222", "--", 1.1)]
        if contact > 0:
            refs.append((contact, f"contact {contact:g} m", _GREY, ":", 1.0))
        top = max(dmax, c.sensing_radius_m) * 1.08
        if not math.isfinite(top):
            top = 1.0
        labelled: list[float] = []
        for k, (y, text, colour, ls, lw) in enumerate(refs):
            below = k == 2  # the contact line sits just under delta1: label it below
            # a label that would run into another one (or off the axes) goes to the legend
            crowded = any(abs(y - z) < 0.05 * top for z in labelled) or (
                below and y < 0.05 * top)
            ax.axhline(y, color=colour, lw=lw, ls=ls, zorder=2.5,
                       label=text if crowded else None)
            if not crowded:
                labelled.append(y)
                ax.annotate(text, (1.0, y), xycoords=("axes fraction", "data"),
                            xytext=(-3, -2 if below else 2), textcoords="offset points",
                            ha="right", va="top" if below else "bottom", fontsize=7.5,
                            color=colour)
        ax.set_ylim(0.0, top)
        if len(t) >= 2:
            ax.set_xlim(t[0], t[-1])
        ax.set_xlabel("time t (s)")
        ax.set_ylabel(r"inter-robot distance $d_{ij}$ (m)")
        ax.set_title(f"Inter-robot distances, initial edges ({run.scenario.name})")
        handles, labels = ax.get_legend_handles_labels()
        if handles:
            ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.01, 1.0),
                      borderaxespad=0.0)
    return ax


# ----------------------------------------------------------------------------
# interaction graph (fig:graph)


def interaction_graph(run_dir, ax: Axes | None = None, *, layout: str = "initial") -> Axes:
    """The initial directed interaction graph (paper Fig. ``fig:graph``).

    Nodes are the robots, the informed one dark and the followers light, with
    their names; an arrow i -> j means that follower i has robot j in its
    neighbour set N_i (i is the child, j the parent, as in ``edges``). A pair
    that senses each other is one double-headed arrow.

    Args:
      run_dir: a run directory.
      ax: Axes to draw on; a new figure when None.
      layout: ``"initial"`` places the nodes at the initial positions (axes in
        m, equal aspect); ``"circle"`` on a circle (no units, as in the paper).

    Returns:
      the Axes.
    """
    if layout not in ("initial", "circle"):
        raise RendezvousError(f"layout must be 'initial' or 'circle', got {layout!r}")
    run = _as_run(run_dir)
    n = run.n
    with _style():
        ax = _new_axes(ax, (5.2, 4.6))
        ax.grid(layout == "initial")
        if layout == "initial":
            pos = run.pose[0, :, :2] if len(run.pose) else np.zeros((n, 2))
        else:
            ang = np.pi / 2 - 2 * np.pi * np.arange(n) / max(n, 1)
            pos = np.column_stack([np.cos(ang), np.sin(ang)])
        directed = {tuple(e) for e in np.asarray(run.edges).reshape(-1, 2).tolist()
                    if e[0] != e[1]}
        pairs = _undirected(run.edges)
        small = n <= MANY_ROBOTS
        node_size = 420 if small else max(6.0, 2000.0 / n)
        shrink = math.sqrt(node_size) / 2 + 1.5  # points
        if small:
            for i, j in pairs.tolist():
                fwd, back = (i, j) in directed, (j, i) in directed
                a, b = (i, j) if fwd else (j, i)
                style = "<|-|>" if (fwd and back) else "-|>"
                ax.add_patch(FancyArrowPatch(
                    tuple(pos[a]), tuple(pos[b]), arrowstyle=style, mutation_scale=11,
                    lw=1.0, color="#333333", shrinkA=shrink, shrinkB=shrink, zorder=2))
        elif len(pairs):
            segs = np.stack([pos[pairs[:, 0]], pos[pairs[:, 1]]], axis=1)
            ax.add_collection(LineCollection(segs, colors="#555555", linewidths=0.4,
                                             alpha=0.6, zorder=2))
        fr, ir = ~run.informed, run.informed
        ax.scatter(pos[fr, 0], pos[fr, 1], s=node_size, c="#DCE9F5", edgecolors="#1A1A1A",
                   linewidths=0.9 if small else 0.3, zorder=3)
        ax.scatter(pos[ir, 0], pos[ir, 1], s=node_size if small else max(4 * node_size, 40.0),
                   c="#1A1A1A", edgecolors="#1A1A1A", linewidths=0.9, zorder=3.5)
        if small:
            for i in range(n):
                name = run.names[i]
                if len(name) <= 3:
                    ax.text(pos[i, 0], pos[i, 1], name, ha="center", va="center", fontsize=7.5,
                            color="white" if run.informed[i] else "black", zorder=4)
                else:
                    ax.annotate(name, tuple(pos[i]), xytext=(0, shrink + 1),
                                textcoords="offset points", ha="center", va="bottom",
                                fontsize=7.5, zorder=4)
        # limits with room for the node discs
        lo, hi = pos.min(axis=0), pos.max(axis=0)
        half = 0.5 * float(np.max(hi - lo)) + max(0.12 * float(np.max(hi - lo)),
                                                   0.5 if layout == "initial" else 0.25)
        mid = 0.5 * (lo + hi)
        ax.set_xlim(mid[0] - half, mid[0] + half)
        ax.set_ylim(mid[1] - half, mid[1] + half)
        ax.set_aspect("equal", adjustable="box")
        if layout == "initial":
            ax.set_xlabel("x (m), initial position")
            ax.set_ylabel("y (m), initial position")
        else:
            ax.set_xticks([])
            ax.set_yticks([])
            for s in ("left", "bottom"):
                ax.spines[s].set_visible(False)
        handles = [
            Line2D([], [], marker="o", ls="", ms=8, mfc="#1A1A1A", mec="#1A1A1A",
                   label="informed node"),
            Line2D([], [], marker="o", ls="", ms=8, mfc="#DCE9F5", mec="#1A1A1A",
                   label="follower node"),
        ]
        if small and len(pairs):
            handles.append(Line2D([], [], color="#333333", lw=1.0, marker=">", ms=4,
                                  label=r"$i \to j$: $j \in \mathcal{N}_i$"))
        ax.legend(handles=handles, loc="best")
        n_mut = sum(1 for i, j in pairs.tolist() if (i, j) in directed and (j, i) in directed)
        ax.set_title(f"Initial interaction graph: {n} node{'s' * (n != 1)}, "
                     f"{len(directed)} directed edge{'s' * (len(directed) != 1)}"
                     + (f" ({n_mut} mutual)" if n_mut else ""))
        if not len(pairs):
            ax.text(0.5, 0.92, "no edges", transform=ax.transAxes, ha="center", color=_GREY)
    return ax


# ----------------------------------------------------------------------------
# dipolar function (fig:dipolar)


def dipolar_field(
    *,
    ax: Axes | None = None,
    workspace_radius_m: float = 5.0,
    goal_xy: tuple[float, float] = (0.0, 0.0),
    goal_theta_rad: float = 0.0,
    params: NavParams | None = None,
    grid: int = 301,
    streamlines: bool = True,
) -> Axes:
    """The informed robot's dipolar function over a disk (paper Fig. ``fig:dipolar``).

    Filled contours of phi_d (dimensionless, in [0, 1]) over the disk of radius
    ``workspace_radius_m`` centred at the origin, masked outside it, with the
    streamlines of -grad phi_d (from :func:`rendezvous.core.navigation.dipolar`,
    evaluated in one batch), p* with theta*, and the dipole line (the line
    through p* perpendicular to theta*, where H_d is smallest).

    The paper's example gives R_w = 5 m, p* = 0, theta* = 0 only; the other
    constants are the :class:`~rendezvous.core.navigation.NavParams` defaults (the
    paper's simulation values R = 2 m, delta1 = 0.4 m, alpha = 1.2, with
    epsilon = 0.01 and epsilon_nh = 0.1), stated in the title.

    Args:
      ax: Axes to draw on; a new figure when None.
      workspace_radius_m: R_w, m.
      goal_xy: p*, m. goal_theta_rad: theta*, rad.
      params: navigation constants (``workspace_radius_m`` is replaced).
      grid: samples per axis.
      streamlines: draw the flow of -grad phi_d.

    Returns:
      the Axes.
    """
    import dataclasses

    base = params if params is not None else NavParams()
    nav = dataclasses.replace(base, workspace_radius_m=float(workspace_radius_m))
    rw = nav.workspace_radius_m
    gx, gy = (float(v) for v in goal_xy)
    with _style():
        ax = _new_axes(ax, (5.6, 4.9))
        ax.grid(False)
        s = np.linspace(-rw, rw, int(grid))
        x, y = np.meshgrid(s, s)
        p = np.column_stack([x.ravel(), y.ravel()])
        phi, grad, _ = dipolar(p, (gx, gy), float(goal_theta_rad), nav)
        outside = np.hypot(x, y) > rw
        phi = np.ma.masked_where(outside, phi.reshape(x.shape))
        levels = np.linspace(0.0, 1.0, 21)
        cf = ax.contourf(x, y, phi, levels=levels, cmap="cividis", extend="neither", zorder=1)
        ax.contour(x, y, phi, levels=levels[::2], colors="white", linewidths=0.35, alpha=0.7,
                   zorder=2)
        cb = ax.figure.colorbar(cf, ax=ax, shrink=0.85, pad=0.02)
        cb.set_label(r"$\varphi_d$ (dimensionless)")
        cb.set_ticks(np.linspace(0.0, 1.0, 6))
        if streamlines:
            u = -grad[:, 0].reshape(x.shape)
            v = -grad[:, 1].reshape(x.shape)
            u = np.where(outside, np.nan, u)
            v = np.where(outside, np.nan, v)
            # direction only: |grad| spans orders of magnitude across the disk
            mag = np.hypot(u, v)
            with np.errstate(invalid="ignore", divide="ignore"):
                u, v = u / mag, v / mag
            ax.streamplot(s, s, u, v, density=1.1, color="#1A1A1A", linewidth=0.5,
                          arrowsize=0.7, zorder=3)
        th = float(goal_theta_rad)
        nx, ny = -math.sin(th), math.cos(th)
        ax.plot([gx - 2 * rw * nx, gx + 2 * rw * nx], [gy - 2 * rw * ny, gy + 2 * rw * ny],
                color="black", ls="--", lw=0.9, zorder=4,
                label=r"dipole line $(p - p^*)\cdot n_d = 0$")
        ax.add_patch(Circle((0.0, 0.0), rw, fill=False, ec="black", lw=1.2, zorder=5))
        ax.scatter([gx], [gy], marker="*", s=110, fc=PALETTE["vermillion"], ec="black",
                   lw=0.6, zorder=6, label=r"$p^*$")
        alen = 0.18 * rw
        ax.add_patch(FancyArrowPatch((gx, gy), (gx + alen * math.cos(th), gy + alen * math.sin(th)),
                                     arrowstyle="-|>", mutation_scale=12, lw=1.6,
                                     color=PALETTE["vermillion"], zorder=6))
        ax.plot([], [], color="#1A1A1A", lw=0.6, marker=">", ms=3,
                label=r"flow of $-\nabla\varphi_d$ (direction)")
        ax.set_xlim(-1.04 * rw, 1.04 * rw)
        ax.set_ylim(-1.04 * rw, 1.04 * rw)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_facecolor("white")
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3, fontsize=7)
        ax.set_title(
            rf"Dipolar function $\varphi_d$: $R_w$ = {rw:g} m, $p^*$ = ({gx:g}, {gy:g}) m, "
            rf"$\theta^*$ = {math.degrees(th):g}°" "\n"
            rf"$\alpha$ = {nav.alpha:g}, $\delta_1$ = {nav.delta1_m:g} m, "
            rf"$\epsilon$ = {nav.epsilon:g}, $\epsilon_{{nh}}$ = {nav.epsilon_nh:g}"
        )
    return ax


# ----------------------------------------------------------------------------
# weights (fig:weight)

#: The constants of the paper's Fig. ``fig:weight`` caption.
WEIGHT_FIGURE_PARAMS = NavParams(sensing_radius_m=2.0, delta1_m=0.5, delta2_m=1.0,
                                 epsilon=0.01)


def weights(*, ax: Axes | None = None, params: NavParams = WEIGHT_FIGURE_PARAMS,
            d_max_m: float | None = None, samples: int = 601) -> Axes:
    """The connectivity weight b_ij and the collision weight B_ij (paper Fig. ``fig:weight``).

    Both against the inter-robot distance d (m), with the caption's constants
    by default (delta1 = 0.5 m, delta2 = 1 m, R = 2 m, epsilon = 0.01).
    Vertical lines mark delta1, R - delta2 and R; a horizontal line marks
    epsilon, the level of b_ij at d = R and of B_ij at d = 0 (the barriers are
    soft). The sample grid contains d = 0, delta1, R - delta2 and R exactly.
    The two curves carry the gids ``"b_ij"`` and ``"B_ij"``.

    Args:
      ax: Axes to draw on; a new figure when None.
      params: the constants (R, delta1, delta2, epsilon are used).
      d_max_m: right end of the distance axis, m; default R + delta2 / 2.
      samples: number of distances.

    Returns:
      the Axes.
    """
    r, d1, d2, eps = params.sensing_radius_m, params.delta1_m, params.delta2_m, params.epsilon
    d_hi = d_max_m if d_max_m is not None else r + 0.5 * d2
    d = np.union1d(np.linspace(0.0, d_hi, int(samples)), [0.0, d1, r - d2, r])
    d = d[(d >= 0.0) & (d <= d_hi)]
    b = connectivity_weight(d, params)
    big_b = collision_weight(d, params)
    with _style():
        ax = _new_axes(ax, (5.6, 3.5))
        (lb,) = ax.plot(d, b, color=PALETTE["blue"], lw=1.6,
                        label=r"$b_{ij}$ (connectivity)")
        lb.set_gid("b_ij")
        (lB,) = ax.plot(d, big_b, color=PALETTE["vermillion"], lw=1.6, ls="--",
                        label=r"$B_{ij}$ (collision)")
        lB.set_gid("B_ij")
        for x, text, colour in ((d1, r"$\delta_1$", PALETTE["vermillion"]),
                                (r - d2, r"$R-\delta_2$", PALETTE["blue"]),
                                (r, r"$R$", PALETTE["blue"])):
            ax.axvline(x, color=colour, lw=0.8, ls=":", zorder=1)
            ax.annotate(f"{text} = {x:g} m", (x, 0.3), xycoords=("data", "axes fraction"),
                        xytext=(3, 0), textcoords="offset points", rotation=90, fontsize=7.5,
                        va="center", ha="left", color=colour)
        ax.axhline(eps, color=_GREY, lw=0.7, ls="-.", zorder=1)
        ax.annotate(rf"$\epsilon$ = {eps:g}", (0.5, eps), xycoords=("axes fraction", "data"),
                    xytext=(0, 2), textcoords="offset points", fontsize=7.5, color=_GREY,
                    ha="center", va="bottom")
        ax.set_xlim(0.0, d_hi)
        ax.set_ylim(-0.03, 1.05)
        ax.set_xlabel(r"inter-robot distance $d_{ij}$ (m)")
        ax.set_ylabel("weight (dimensionless)")
        ax.set_title(rf"Weights $b_{{ij}}$, $B_{{ij}}$: $\delta_1$ = {d1:g} m, "
                     rf"$\delta_2$ = {d2:g} m, $R$ = {r:g} m, $\epsilon$ = {eps:g}")
        pts = np.array([[0.0, eps], [d1, 1 - eps], [r - d2, 1 - eps], [r, eps]])
        ax.plot(pts[:, 0], pts[:, 1], ls="", marker="o", ms=3.5, mfc="white", mec="black",
                mew=0.8, zorder=4, label=r"$\epsilon$ and $1-\epsilon$")
        ax.legend(loc="center right", bbox_to_anchor=(1.0, 0.62))
    return ax


# ----------------------------------------------------------------------------
# all of them


def _save_atomic(fig: Figure, path: Path) -> None:
    """PNG at DPI into ``path`` via a temporary file in the same directory."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            fig.savefig(f, format="png", dpi=DPI, facecolor="white")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def make_figures(run_dir, *, out_dir: Path | str | None = None) -> list[Path]:
    """Write the five figures of a run as PNG (dpi 150) and return their paths.

    Files (see :data:`FIGURE_FILES`): ``trajectories.png``, ``distances.png``,
    ``graph.png``, ``dipolar.png``, ``weights.png``, in ``out_dir`` (default
    ``run_dir/figures``, created if needed). Each is written to a temporary
    file in the same directory and renamed, so a crash never leaves a
    truncated PNG. Every figure is released after saving.

    Raises:
      RendezvousError: ``run_dir`` lacks trajectory.npz or scenario.toml (the
        message names the missing file).
    """
    run = _load(run_dir)
    out = Path(out_dir) if out_dir is not None else run.path / "figures"
    out.mkdir(parents=True, exist_ok=True)
    makers: dict[str, Callable[[], Axes]] = {
        "trajectories": lambda: trajectories(run),
        "distances": lambda: distances(run),
        "graph": lambda: interaction_graph(run),
        "dipolar": lambda: dipolar_field(),
        "weights": lambda: weights(),
    }
    paths = []
    for key, maker in makers.items():
        with _style():
            ax = maker()
            fig = ax.figure
            try:
                _save_atomic(fig, out / FIGURE_FILES[key])
            finally:
                fig.clear()
        paths.append(out / FIGURE_FILES[key])
    return paths

