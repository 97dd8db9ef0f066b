"""The paper's figures from a run directory (and two from the functions alone).

* :func:`trajectories` (paper Fig. ``fig:trajectory``): paths in the plane,
  headings at start and end, p* with theta*, the rendezvous region R_r.
* :func:`distances` (Fig. ``fig:dis``): distance of every initial edge over
  time, R and delta1 marked, the phase with collision avoidance on shaded.
* :func:`interaction_graph` (Fig. ``fig:graph``): the initial directed graph,
  child -> parent.
* :func:`dipolar_field` (Fig. ``fig:dipolar``): phi_d over a disk workspace with
  the flow of -grad phi_d; alone, the paper's example (R_w = 5 m); in a run's
  figures, the run's constants over the square its informed robots cross, with
  their paths.
* :func:`weights` (Fig. ``fig:weight``): b_ij and B_ij against distance; alone, the
  caption's delta1 = 0.5 m, delta2 = 1 m, R = 2 m, epsilon = 0.01; in a run's
  figures, the run's.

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
from collections.abc import Callable
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, FancyArrowPatch

from ..errors import OutputError, RendezvousError
from ..run.rundir import RunData, atomic_write, read_run
from .fields import WEIGHT_FIGURE_PARAMS, dipolar_field, weights  # noqa: E402
from .plotting import (  # noqa: E402
    _CYCLE,
    _FR_STYLE,
    _GREY,
    _IR_COLOUR,
    _LIGHT,
    _NAMED,
    DPI,
    FIGURE_FILES,
    MANY_ROBOTS,
    PALETTE,
    _new_axes,
    _style,
)

__all__ = [
    "FIGURE_FILES",
    "MANY_ROBOTS",
    "PALETTE",
    "WEIGHT_FIGURE_PARAMS",
    "dipolar_field",
    "distances",
    "figure_axes",
    "interaction_graph",
    "make_figures",
    "trajectories",
    "weights",
]

#: Okabe-Ito colours, informed robot first (black), then the followers' cycle.
# ----------------------------------------------------------------------------
# run directory


_Run = RunData  # what the figures read from a run directory (rendezvous.run.rundir)


def _load(run_dir: Path | str) -> RunData:
    """Read a run directory (:func:`rendezvous.run.rundir.read_run`)."""
    return read_run(run_dir)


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
    if c.switch_radius_m > 0:  # 0: avoidance never switches off (no disk to draw)
        extra_handles.append(Line2D([], [], ls=":", color=_GREY, lw=0.9, marker="o",
                                    mfc="#F2F2F2", ms=7, mec=_GREY))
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
    if run.scenario.constants.switch_radius_m > 0:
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
# all of them


def _save_atomic(fig: Figure, path: Path) -> None:
    """PNG at DPI into ``path``, atomically (rendezvous.run.rundir.atomic_write)."""
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=DPI, facecolor="white"))


def make_figures(run_dir, *, out_dir: Path | str | None = None) -> list[Path]:
    """Write the five figures of a run as PNG (dpi 150) and return their paths.

    Files (see :data:`FIGURE_FILES`): ``trajectories.png``, ``distances.png``,
    ``graph.png``, ``dipolar.png``, ``weights.png``, in ``out_dir`` (default
    ``run_dir/figures``, listed in the run's manifest). The folder is written as a
    whole (rendezvous.run.outdir: built beside, its manifest written last, swapped
    in): a figures folder rendezvous wrote is replaced; one holding anything else, a
    symbolic link, or a place inside another output is refused before anything is
    drawn (rendezvous.run.manifest). Every figure is released after saving.

    Raises:
      RendezvousError: ``run_dir`` lacks trajectory.npz or scenario.toml (the
        message names the missing file).
      OutputError: ``out_dir`` cannot be written or holds something rendezvous cannot
        prove it wrote.
    """
    from ..run.manifest import resolve_out
    from ..run.outdir import StagedDir

    run = _load(run_dir)
    out = Path(out_dir) if out_dir is not None else run.path / "figures"
    src, where = resolve_out(run.path), resolve_out(out)
    if where == src or where in src.parents or (src in where.parents
                                                and where != src / "figures"):
        raise OutputError(f"--out {out}: {'holds' if src not in where.parents else 'is inside'} "
                          f"the run directory {run.path}; its figures go to "
                          f"{run.path / 'figures'} (the default) or to a folder outside it")
    stage = StagedDir(out, kind="figures", flag="--out" if out_dir is not None else "figures")
    try:
        _write_figures(run, stage.path)
    except BaseException:
        stage.discard()
        raise
    stage.commit()
    return [out / FIGURE_FILES[key] for key in FIGURE_FILES]


def _run_dipolar(run: _Run) -> Axes:
    """The dipolar function with the run's constants (R_w, p*, theta*, alpha, delta1,
    epsilon, epsilon_nh), over the square its informed robots cross and p*, with their
    paths."""
    nav = run.scenario.nav_params()
    gx, gy, gth = (float(v) for v in run.goal)
    paths = run.pose[:, run.informed, :2].transpose(1, 0, 2)  # (K, T, 2)
    pts = np.concatenate([paths.reshape(-1, 2), [[gx, gy]]])
    pts = pts[np.isfinite(pts).all(axis=1)]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    half = min(max(0.5 * float(np.max(hi - lo)) * 1.15, 2.0), nav.workspace_radius_m)
    mid = 0.5 * (lo + hi)
    return dipolar_field(workspace_radius_m=nav.workspace_radius_m, goal_xy=(gx, gy),
                         goal_theta_rad=gth, params=nav, window_m=(mid[0], mid[1], half),
                         path_xy=paths, source=f"run {run.scenario.name!r}")


_MAKERS: dict[str, Callable[[_Run], Axes]] = {
    "trajectories": lambda run: trajectories(run),
    "distances": lambda run: distances(run),
    "graph": lambda run: interaction_graph(run),
    "dipolar": _run_dipolar,
    "weights": lambda run: weights(params=run.scenario.nav_params(),
                                   source=f"run {run.scenario.name!r}"),
}


def figure_axes(run_dir, key: str) -> Axes:
    """The Axes of the run's figure ``key`` (a key of :data:`FIGURE_FILES`), as
    :func:`make_figures` draws it (``ax.figure`` is the whole figure)."""
    if key not in _MAKERS:
        raise RendezvousError(f"figure: unknown {key!r}; valid: {', '.join(_MAKERS)}")
    with _style():
        return _MAKERS[key](_as_run(run_dir))


def _write_figures(run: _Run, out: Path) -> None:
    for key in _MAKERS:
        fig = figure_axes(run, key).figure
        try:
            with _style():
                _save_atomic(fig, out / FIGURE_FILES[key])
        finally:
            fig.clear()

