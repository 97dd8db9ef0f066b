"""The summary of a sweep's table: the report, success-rate heatmaps, distributions.

:func:`summarize` (run at the end of ``rendezvous sweep`` or with
``--summary-only``) writes into the results folder: ``summary.md`` (the report:
status counts, first broken guarantees, success by policy when the sweep names
policies, the success-rate table over the two heatmap parameters, metric
distributions), ``summary.json``, ``heatmap_success.png`` (one panel per facet
value, cells annotated with the guarantee that broke first most often) and
``distributions.png``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..core.stats import format_rate, median_interval, wilson_interval
from ..errors import ScenarioError
from ..run.manifest import FileSlot, check_file_slot, write_file, write_owned
from ..run.outdir import path_name
from ..run.rundir import dumps_json
from .inputs import sweep_inputs
from .sweep import (
    POLICY_KEY,
    RETRY_STATUSES,
    STATUSES,
    SweepReport,
    SweepSpec,
    check_table_spec,
    expand_runs,
    read_results,
)
from .table import open_sweep_folder

__all__ = ["summarize", "media_slots", "heatmap_figure", "distributions_figure", "run_settings"]

_FIGURES = ("heatmap_success.png", "distributions.png")


def media_slots(media_prefix: Path | str) -> dict[str, FileSlot]:
    """Where ``--media`` copies the summary figures: ``<prefix>_heatmap.png`` and
    ``<prefix>_distributions.png`` (the prefix's name made a safe file name), checked
    (rendezvous.run.manifest.check_file_slot: a file of the user's there is refused)."""
    prefix = Path(media_prefix)
    name = path_name(prefix.name)
    return {f: check_file_slot(prefix.parent / f"{name}_{f.split('_')[0]}.png"
                               if f.startswith("heatmap") else prefix.parent / f"{name}_{f}",
                               kind="figure", flag="--media") for f in _FIGURES}


def _png(fig) -> bytes:
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def _values_of(rows, key):
    vals = sorted({r[key] for r in rows if key in r}, key=lambda v: (isinstance(v, str), v))
    return vals


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _stats(xs):
    xs = np.asarray([x for x in xs if x is not None], dtype=float)
    if not xs.size:
        return None
    _, mlo, mhi = median_interval(xs)
    return {"n": int(xs.size), "median": float(np.median(xs)), "median_ci95": [mlo, mhi],
            "p10": float(np.percentile(xs, 10)), "p90": float(np.percentile(xs, 90)),
            "min": float(xs.min()), "max": float(xs.max())}


def _cell_table(rows, xk, yk):
    """{(x, y): (success rate, n, most frequent first broken guarantee)}."""
    cells: dict = {}
    for r in rows:
        cells.setdefault((r[xk], r[yk]), []).append(r)
    out = {}
    for key, rs in cells.items():
        k = sum(bool(r.get("success")) for r in rs)
        rate = k / len(rs)
        broke = [r.get("first_broken_guarantee") or ("fault" if r["status"] != "ok" else None)
                 for r in rs]
        broke = [b for b in broke if b]
        order = ("connectivity", "collision", "convergence", "fault")
        common = (min(set(broke), key=lambda b: (-broke.count(b), order.index(b)))
                  if broke else None)  # ties: in the order of `order`
        out[key] = (rate, len(rs), common)
    return out


_ABBREV = {"connectivity": "conn", "collision": "coll", "convergence": "conv", "fault": "fault"}


def _short(key: str) -> str:
    return key.split(".")[-1]


def _heatmaps(spec: SweepSpec, rows: list[dict], settings: str = "") -> bytes | None:
    fig = heatmap_figure(spec, rows, settings=settings)
    return None if fig is None else _png(fig)


def heatmap_figure(spec: SweepSpec, rows: list[dict], *, settings: str = ""):
    """The success-rate heatmaps of a sweep's rows as a Matplotlib Figure (one panel per
    facet value; each cell: rate %, its 95 % Wilson interval, n and the guarantee that
    broke first most often), or None when the spec has no heatmap. A random-mode sweep
    with many distinct values gets scatter plots instead. ``settings``: what the runs
    used (backend, duration), for the title."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if len(spec.heatmap) != 2:
        return None
    xk, yk = spec.heatmap
    facets = _values_of(rows, spec.facet) if spec.facet else [None]
    xs, ys = _values_of(rows, xk), _values_of(rows, yk)
    if spec.mode == "random" and (len(xs) > 12 or len(ys) > 12):
        fig = Figure(figsize=(4.2 * len(facets), 3.6), dpi=100)
        FigureCanvasAgg(fig)
        for k, fv in enumerate(facets):
            ax = fig.add_subplot(1, len(facets), k + 1)
            rs = [r for r in rows if fv is None or r[spec.facet] == fv]
            ok = np.array([bool(r.get("success")) for r in rs])
            x = np.array([r[xk] for r in rs], float)
            y = np.array([r[yk] for r in rs], float)
            ax.scatter(x[ok], y[ok], s=14, c="#009E73", label="success")
            ax.scatter(x[~ok], y[~ok], s=14, c="#D55E00", marker="x", label="broken")
            ax.set_xlabel(_short(xk))
            ax.set_ylabel(_short(yk))
            if fv is not None:
                ax.set_title(f"{_short(spec.facet)} = {_fmt(fv)}", fontsize=9)
            ax.legend(fontsize=7)
        fig.suptitle(f"{spec.name}{settings}: success (o) and broken guarantees (x)",
                     fontsize=9)
        fig.tight_layout()
        return fig
    title = (f"{spec.name}{settings}: success rate % with its 95 % Wilson interval and n\n"
             "(below: the guarantee that broke first most often)")
    fig = Figure(figsize=(max(1.6 + 0.62 * len(xs) * len(facets) + 0.5 * len(facets),
                              _title_width_in(title, 8)),
                          1.5 + 0.45 * len(ys)), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(facets), squeeze=False)[0]
    im = None
    for ax, fv in zip(axes, facets, strict=True):
        rs = [r for r in rows if fv is None or r[spec.facet] == fv]
        cells = _cell_table(rs, xk, yk)
        grid = np.full((len(ys), len(xs)), np.nan)
        for (x, y), (rate, _, common) in cells.items():
            i, j = ys.index(y), xs.index(x)
            grid[i, j] = rate
            n_cell = cells[(x, y)][1]
            lo, hi = wilson_interval(round(rate * n_cell), n_cell)
            label = (f"{100 * rate:.0f}\n[{100 * lo:.0f},{100 * hi:.0f}]\nn={n_cell}"
                     + ("" if common is None else f"\n{_ABBREV[common]}"))
            ax.text(j, i, label, ha="center", va="center", fontsize=6.5, linespacing=0.9,
                    color="white" if rate < 0.25 else "black")
        im = ax.imshow(grid, origin="lower", cmap="RdYlGn", vmin=0.0, vmax=1.0, aspect="auto")
        ax.set_xticks(range(len(xs)), [_fmt(v) for v in xs], fontsize=7, rotation=45)
        ax.set_yticks(range(len(ys)), [_fmt(v) for v in ys], fontsize=7)
        ax.set_xlabel(_short(xk), fontsize=8)
        if ax is axes[0]:
            ax.set_ylabel(_short(yk), fontsize=8)
        if fv is not None:
            ax.set_title(f"{_short(spec.facet)} = {_fmt(fv)}", fontsize=8)
    cb = fig.colorbar(im, ax=list(axes), fraction=0.05, pad=0.02)
    cb.set_label("success rate", fontsize=8)
    cb.ax.tick_params(labelsize=7)
    fig.suptitle(title, fontsize=8)
    return fig


def _title_width_in(text: str, fontsize: float) -> float:
    """Width (in) a figure needs for its title ``text`` at ``fontsize`` pt, a margin
    included (about 0.55 em a character in DejaVu Sans)."""
    longest = max(len(line) for line in text.splitlines())
    return 0.4 + longest * 0.55 * fontsize / 72.0


def _distributions(spec: SweepSpec, rows: list[dict]) -> bytes | None:
    fig = distributions_figure(spec, rows)
    return None if fig is None else _png(fig)


def distributions_figure(spec: SweepSpec, rows: list[dict]):
    """Box plots of the spec's metrics over the rows, grouped by the first heatmap key,
    as a Matplotlib Figure, or None when no metric has a value."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    metrics = [m for m in spec.metrics if any(r.get(m) is not None for r in rows)]
    if not metrics:
        return None
    group = spec.heatmap[0] if spec.heatmap else spec.keys[0]
    gvals = _values_of(rows, group)
    cols = min(3, len(metrics))
    nrow = math.ceil(len(metrics) / cols)
    fig = Figure(figsize=(3.4 * cols, 2.5 * nrow), dpi=90)
    FigureCanvasAgg(fig)
    for k, m in enumerate(metrics):
        ax = fig.add_subplot(nrow, cols, k + 1)
        data = [[float(r[m]) for r in rows if r.get(group) == g and r.get(m) is not None]
                for g in gvals]
        pos = [i for i, d in enumerate(data) if d]
        if pos:
            ax.boxplot([data[i] for i in pos], positions=pos, widths=0.6, showfliers=True,
                       flierprops={"markersize": 2})
        ax.set_xticks(range(len(gvals)), [_fmt(v) for v in gvals], fontsize=7, rotation=45)
        ax.tick_params(axis="y", labelsize=7)
        ax.set_title(m, fontsize=8)
        ax.set_xlabel(_short(group), fontsize=7)
    fig.tight_layout()
    return fig


def _flip_section(spec: SweepSpec, rows: list[dict], summary: dict) -> list[str]:
    """How often each cell's outcome flips under a 1e-9 m shift or the reference loop."""
    checked = [r for r in rows if r.get("outcome_flipped") is not None]
    k_all = sum(bool(r["outcome_flipped"]) for r in checked)
    lines = ["### How chaotic each outcome is", "",
             f"The first {spec.flip_seeds} seed(s) of each cell were run twice more: every "
             f"initial x moved by {spec.flip_shift_m:g} m, and on the numpy reference loop. "
             f"An outcome flips when either twin's success differs. Overall: "
             f"{format_rate(k_all, len(checked))} of the checked runs flip "
             "(95 % Wilson interval). A cell whose outcome flips is a rate, not a verdict.",
             "", "| cell | flips | shifted differs | reference differs |", "|---|---|---|---|"]
    cells: dict = {}
    for r in checked:
        cells.setdefault(tuple((k, r.get(k)) for k in spec.keys), []).append(r)
    summary["flips"] = []
    for key, rs in cells.items():
        k = sum(bool(r["outcome_flipped"]) for r in rs)
        ks = sum(bool(r["success_shifted"] != r["success"]) for r in rs)
        kr = sum(bool(r["success_reference"] != r["success"]) for r in rs)
        name = ", ".join(f"{_short(a)} = {_fmt(b)}" for a, b in key)
        lines.append(f"| {name} | {format_rate(k, len(rs))} | {ks}/{len(rs)} | {kr}/{len(rs)} |")
        summary["flips"].append({"cell": dict(key), "checked": len(rs), "flipped": k,
                                 "flip_ci95": list(wilson_interval(k, len(rs)))})
    summary["flip_rate"] = k_all / len(checked) if checked else None
    return lines + [""]


def run_settings(spec: SweepSpec, runs) -> str:
    """What the runs of ``runs`` (:class:`~rendezvous.lab.sweep.SweepRun`) used, as the
    summary's titles say it: ``"mujoco, 20 s"``; a duration the sweep varies is
    ``"20-120 s"``. Read from the resolved scenarios (the spec's ``set`` and the
    ``--set`` overrides applied), not from the spec's description."""
    from ..scenario import load_scenario

    durations = set()
    for r in {r.overrides: r for r in runs}.values():
        try:
            durations.add(load_scenario(spec.scenario, overrides=list(r.overrides),
                                        seed=r.seed).for_backend(spec.backend).duration_s)
        except ScenarioError:
            continue
    if not durations:
        return spec.backend
    lo, hi = min(durations), max(durations)
    return f"{spec.backend}, {lo:g} s" if lo == hi else f"{spec.backend}, {lo:g}-{hi:g} s"


def summarize(spec: SweepSpec, out: Path | str, *, report: SweepReport | None = None,
              media_prefix: Path | None = None) -> Path:
    """Write the summary of ``out``'s table (report, heatmaps, distributions).

    Only into a sweep folder rendezvous owns (rendezvous.run.manifest), whose table is
    this spec's, of the inputs the spec reads now (rendezvous.lab.inputs): a folder of
    anything else, a table of other inputs, a row that is not valid, or a ``--media``
    file of the user's in the way are refused before anything is written.

    Args:
      spec: the sweep.
      out: its results directory.
      report: timings of the call that just ran (added to the report).
      media_prefix: also copy the figures to ``<prefix>_heatmap.png`` and
        ``<prefix>_distributions.png`` (e.g. ``media/slip_vs_torque``; :func:`media_slots`).

    Returns:
      the path of ``summary.md``.
    """
    given = Path(out)
    out = open_sweep_folder(given, create=False)
    inputs = sweep_inputs(spec.scenario, spec.backend)
    check_table_spec(out, spec, inputs, create=False)
    media = media_slots(media_prefix) if media_prefix is not None else {}
    table = read_results(out)
    # the spec's points with its seeds and any seed the table holds (adaptive seeding)
    seeds = sorted(set(spec.seed_universe) | {int(r["seed"]) for r in table if "seed" in r})
    runs = expand_runs(spec, seeds=seeds, inputs=inputs)
    ids = {r.run_id for r in runs}
    table = [r for r in table if r["run_id"] in ids]
    rows = [r for r in table if r.get("status") not in RETRY_STATUSES]
    failed = len(table) - len(rows)
    runs = expand_runs(spec, seeds=spec.seed_universe, inputs=inputs)
    n = len(rows)
    settings = run_settings(spec, runs)
    lines = [f"# Sweep `{spec.name}` ({settings} runs)", "",
             f"The spec's description: {spec.description}", "",
             f"- scenario: `{Path(spec.scenario).name}`, backend: `{spec.backend}`, "
             f"duration: {settings.partition(', ')[2] or 'as the scenario'}",
             f"- fixed overrides: {', '.join(f'`{s}`' for s in spec.fixed) or 'none'}",
             f"- parameters ({spec.mode}): " + "; ".join(
                 f"`{k}` in {[_fmt(v) for v in _values_of(rows, k)]}" for k in spec.keys),
             f"- seeds: {list(spec.seeds)}" + (
                 f", then more per cell until its 95 % interval is at most {spec.target_ci:g} "
                 f"wide, at most {spec.max_seeds} (adaptive)" if spec.target_ci else ""),
             f"- runs in the table: {n} of {len(runs)}"]
    if failed:
        lines.append(f"- not counted: {failed} runs that failed for a reason outside their "
                     f"scenario (status {', '.join(RETRY_STATUSES)}); rerun the sweep to retry "
                     "them")
    if report is not None and report.ran:
        lines.append(f"- this call: {report.ran} runs in {report.wall_s:.1f} s wall "
                     f"({report.wall_s / report.ran:.2f} s per run)")
    summary: dict = {"name": spec.name, "runs": n, "total": len(runs), "to_retry": failed}
    if n:
        status = {s: sum(r["status"] == s for r in rows) for s in STATUSES}
        n_ok = sum(bool(r.get("success")) for r in rows)
        succ = n_ok / n
        broke: dict = {}
        for r in rows:
            b = r.get("first_broken_guarantee") or ("fault" if r["status"] != "ok" else "none")
            broke[b] = broke.get(b, 0) + 1
        walls = [r.get("wall_time_s") for r in rows if r.get("wall_time_s") is not None]
        lines += [f"- success rate (no guarantee broken): {format_rate(n_ok, n)} "
                  "(95 % Wilson interval)",
                  "- status: " + ", ".join(f"{k} {v}" for k, v in status.items() if v),
                  "- first broken guarantee: " + ", ".join(
                      f"{k} {v}" for k, v in sorted(broke.items())),
                  f"- simulation wall time per run: median {np.median(walls):.2f} s"
                  if walls else "", ""]
        summary.update(success_rate=succ, successes=n_ok,
                       success_ci95=list(wilson_interval(n_ok, n)), status=status,
                       first_broken=broke)
        if POLICY_KEY in spec.keys:
            lines += ["### Success by policy", "", "| policy | runs | success | first broken "
                      "guarantee |", "|---|---|---|---|"]
            summary["by_policy"] = {}
            for name in _values_of(rows, POLICY_KEY):
                rs = [r for r in rows if r.get(POLICY_KEY) == name]
                ok = sum(bool(r.get("success")) for r in rs)
                why: dict = {}
                for r in rs:
                    b = r.get("first_broken_guarantee") or (
                        "fault" if r["status"] != "ok" else None)
                    if b:
                        why[b] = why.get(b, 0) + 1
                lines.append(f"| {name} | {len(rs)} | {format_rate(ok, len(rs))} | "
                             + (", ".join(f"{k} {v}" for k, v in sorted(why.items())) or "none")
                             + " |")
                summary["by_policy"][name] = {"runs": len(rs), "success": ok,
                                              "success_rate": ok / len(rs),
                                              "success_ci95": list(wilson_interval(ok, len(rs))),
                                              "first_broken": why}
            lines.append("")
        if len(spec.heatmap) == 2:
            xk, yk = spec.heatmap
            facets = _values_of(rows, spec.facet) if spec.facet else [None]
            xs, ys = _values_of(rows, xk), _values_of(rows, yk)
            summary["cells"] = []
            for fv in facets:
                rs = [r for r in rows if fv is None or r[spec.facet] == fv]
                cells = _cell_table(rs, xk, yk)
                title = f"Success rate, `{_short(yk)}` (rows) x `{_short(xk)}` (columns)"
                if fv is not None:
                    title += f", `{_short(spec.facet)}` = {_fmt(fv)}"
                lines += [f"### {title}", "",
                          "| " + _short(yk) + " \\ " + _short(xk) + " | "
                          + " | ".join(_fmt(x) for x in xs) + " |",
                          "|---" * (len(xs) + 1) + "|"]
                for y in reversed(ys):
                    cells_txt = []
                    for x in xs:
                        c = cells.get((x, y))
                        if c is None:
                            cells_txt.append("")
                            continue
                        rate, cnt, common = c
                        k_ok = round(rate * cnt)
                        cells_txt.append(format_rate(k_ok, cnt)
                                         + (f" ({common})" if common else ""))
                        summary["cells"].append({"facet": fv, "x": x, "y": y, "success_rate": rate,
                                                 "successes": k_ok,
                                                 "success_ci95": list(wilson_interval(k_ok, cnt)),
                                                 "n": cnt, "first_broken": common})
                    lines.append(f"| {_fmt(y)} | " + " | ".join(cells_txt) + " |")
                lines.append("")
            lines += ["Cells: successes/runs = rate % [95 % Wilson interval in %], and in "
                      "brackets the guarantee that broke "
                      "first most often.", ""]
        if spec.flip_seeds:
            lines += _flip_section(spec, rows, summary)
        lines += ["### Metric distributions", "",
                  "| metric | n | median [95 % CI] | p10 | p90 | min | max |",
                  "|---|---|---|---|---|---|---|"]
        summary["metrics"] = {}
        for m in spec.metrics:
            st = _stats(r.get(m) for r in rows)
            summary["metrics"][m] = st
            if st is None:
                lines.append(f"| {m} | 0 | | | | | |")
            else:
                lo, hi = st["median_ci95"]
                lines.append(f"| {m} | {st['n']} | {st['median']:.4g} [{lo:.4g}, {hi:.4g}] | "
                             f"{st['p10']:.4g} | "
                             f"{st['p90']:.4g} | {st['min']:.4g} | {st['max']:.4g} |")
        lines.append("")
        figs = {f: png for f, png in zip(_FIGURES, (_heatmaps(spec, rows, f" ({settings})"),
                                                     _distributions(spec, rows)), strict=True)
                if png is not None}
        for f, png in figs.items():
            write_owned(out, f, png, kind="sweep")
            if f in media:
                write_file(media[f], png)
        lines += [f"![{f}]({f})" for f in figs] + [""]
    write_owned(out, "summary.json",
                dumps_json(json.loads(json.dumps(summary, default=str))).encode(), kind="sweep")
    path = given / "summary.md"
    write_owned(out, "summary.md", ("\n".join(lines) + "\n").encode(), kind="sweep")
    return path
