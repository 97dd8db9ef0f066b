"""Figures of the navigation functions themselves (no run needed).

* :func:`dipolar_field` (Fig. ``fig:dipolar``): phi_d over a disk workspace with its
  flow lines, as the formula draws it.
* :func:`weights` (Fig. ``fig:weight``): the connectivity and collision weights b_ij
  and B_ij over distance.

Called alone they draw the paper's constants and say so in the title; a run's
figures (:func:`rendezvous.viz.figures.make_figures`) pass the run's constants and
name the run.
"""

from __future__ import annotations

import math

import numpy as np
from matplotlib.axes import Axes
from matplotlib.patches import Circle, FancyArrowPatch

from ..core.navigation import NavParams, collision_weight, connectivity_weight, dipolar
from .plotting import _GREY, PALETTE, _new_axes, _style

__all__ = ["dipolar_field", "weights", "WEIGHT_FIGURE_PARAMS"]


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
    window_m: tuple[float, float, float] | None = None,
    path_xy: np.ndarray | None = None,
    source: str | None = None,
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
      window_m: (x centre, y centre, half width) of the square shown, m; default the
        whole disk. A run's figure shows the part its informed robots cross.
      path_xy: (T, 2) or (K, T, 2) paths of informed robots to draw over the field, m.
      source: what the constants are, for the title: ``"paper"`` (the paper's example,
        the default without ``params``) or a run's name.

    Returns:
      the Axes.
    """
    import dataclasses

    base = params if params is not None else NavParams()
    nav = dataclasses.replace(base, workspace_radius_m=float(workspace_radius_m))
    rw = nav.workspace_radius_m
    gx, gy = (float(v) for v in goal_xy)
    cx, cy, hw = (0.0, 0.0, rw) if window_m is None else (float(v) for v in window_m)
    if source is None:
        source = "paper" if params is None else "given constants"
    with _style():
        ax = _new_axes(ax, (5.6, 4.9))
        ax.grid(False)
        s = np.linspace(-hw, hw, int(grid))
        x, y = np.meshgrid(cx + s, cy + s)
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
            ax.streamplot(cx + s, cy + s, u, v, density=1.1, color="#1A1A1A", linewidth=0.5,
                          arrowsize=0.7, zorder=3)
        th = float(goal_theta_rad)
        nx, ny = -math.sin(th), math.cos(th)
        ax.plot([gx - 2 * rw * nx, gx + 2 * rw * nx], [gy - 2 * rw * ny, gy + 2 * rw * ny],
                color="black", ls="--", lw=0.9, zorder=4,
                label=r"dipole line $(p - p^*)\cdot n_d = 0$")
        ax.add_patch(Circle((0.0, 0.0), rw, fill=False, ec="black", lw=1.2, zorder=5))
        ax.scatter([gx], [gy], marker="*", s=110, fc=PALETTE["vermillion"], ec="black",
                   lw=0.6, zorder=6, label=r"$p^*$")
        if path_xy is not None:
            paths = np.asarray(path_xy, dtype=float)
            for k, path in enumerate(paths.reshape(-1, *paths.shape[-2:])):
                ax.plot(path[:, 0], path[:, 1], color=PALETTE["sky"], lw=1.8, zorder=5,
                        label="informed robot's path" if k == 0 else None)
        alen = 0.18 * hw
        ax.add_patch(FancyArrowPatch((gx, gy), (gx + alen * math.cos(th), gy + alen * math.sin(th)),
                                     arrowstyle="-|>", mutation_scale=12, lw=1.6,
                                     color=PALETTE["vermillion"], zorder=6))
        ax.plot([], [], color="#1A1A1A", lw=0.6, marker=">", ms=3,
                label=r"flow of $-\nabla\varphi_d$ (direction)")
        ax.set_xlim(cx - 1.04 * hw, cx + 1.04 * hw)
        ax.set_ylim(cy - 1.04 * hw, cy + 1.04 * hw)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_facecolor("white")
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3, fontsize=7)
        whose = ("the paper's example" if source == "paper" else source)
        ax.set_title(
            rf"Dipolar function $\varphi_d$ ({whose}): $R_w$ = {rw:g} m, "
            rf"$p^*$ = ({gx:g}, {gy:g}) m," "\n"
            rf"$\theta^*$ = {math.degrees(th):g}°, $\alpha$ = {nav.alpha:g}, "
            rf"$\delta_1$ = {nav.delta1_m:g} m, "
            rf"$\epsilon$ = {nav.epsilon:g}, $\epsilon_{{nh}}$ = {nav.epsilon_nh:g}"
        )
    return ax


# ----------------------------------------------------------------------------
# weights (fig:weight)

#: The constants of the paper's Fig. ``fig:weight`` caption.
WEIGHT_FIGURE_PARAMS = NavParams(sensing_radius_m=2.0, delta1_m=0.5, delta2_m=1.0,
                                 epsilon=0.01)


def weights(*, ax: Axes | None = None, params: NavParams = WEIGHT_FIGURE_PARAMS,
            d_max_m: float | None = None, samples: int = 601,
            source: str | None = None) -> Axes:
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
      source: what the constants are, for the title (a run's name); default "the
        paper's Fig. 3 caption" for :data:`WEIGHT_FIGURE_PARAMS`.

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
        if source is None:
            source = ("the paper's caption" if params == WEIGHT_FIGURE_PARAMS
                      else "given constants")
        ax.set_title(rf"Weights $b_{{ij}}$, $B_{{ij}}$ ({source}):" "\n"
                     rf"$\delta_1$ = {d1:g} m, $\delta_2$ = {d2:g} m, $R$ = {r:g} m, "
                     rf"$\epsilon$ = {eps:g}")
        pts = np.array([[0.0, eps], [d1, 1 - eps], [r - d2, 1 - eps], [r, eps]])
        ax.plot(pts[:, 0], pts[:, 1], ls="", marker="o", ms=3.5, mfc="white", mec="black",
                mew=0.8, zorder=4, label=r"$\epsilon$ and $1-\epsilon$")
        ax.legend(loc="center right", bbox_to_anchor=(1.0, 0.62))
    return ax
