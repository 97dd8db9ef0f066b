"""``rendezvous report DIR``: one page that shows where the guarantees break, and how.

``DIR`` is a sweep's results folder or a ``rendezvous compare`` folder. The report,
``DIR/report/index.html`` (or ``--out``), is one HTML page with its CSS and script
inline: it opens from disk and fetches nothing. It holds

* a sweep: per facet value, the success-rate heatmap of the spec's two heatmap
  parameters; every cell (k/n, rate and its 95 % Wilson interval) is clickable and
  lists that cell's runs: seed, status, the first broken guarantee and its time,
  the main metrics;
* a comparison: the same per policy, its episodes side by side;
* for the worst failing runs of each cell (``clips`` of them, the earliest broken
  guarantee first), a short clip of the failure, :data:`CLIP_BEFORE_S` before to
  :data:`CLIP_AFTER_S` after the first broken guarantee, and the run's trajectory
  and distance figures. A clip is made by running the run again from its own seed
  and overrides (the sweep's worker, the comparison's episode: the same code path
  as the table's row, which the rerun is checked against) and rendering it (VP9
  WebM, :data:`CLIP_SIZE`, one encoding thread): the same run gives the same bytes.

Clips are cached: the report's ``clips.json`` keys each clip by what it depends on
(the run, the window, the size, the code's result version and this package's
version), and a report made again reuses the previous report's clips whose key is
unchanged, so ``--clips 3`` after ``--clips 1`` renders only the new ones.

The report folder follows the ownership rule of output folders
(:mod:`rendezvous.run.manifest`): kind ``report``, written whole beside and swapped
in; a folder holding anything rendezvous cannot prove it wrote is refused.
"""

from __future__ import annotations

import dataclasses
import hashlib
import html
import json
import math
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from .. import __version__
from ..core.stats import wilson_interval
from ..errors import OutputError, RendezvousError, ScenarioError

__all__ = ["CLIP_BEFORE_S", "CLIP_AFTER_S", "CLIP_SIZE", "CLIP_FPS", "REPORT_PAGE",
           "ReportItem", "ReportCell", "write_report"]

CLIP_BEFORE_S = 3.0
"""Simulated seconds a clip shows before the first broken guarantee."""
CLIP_AFTER_S = 2.0
"""Simulated seconds a clip shows after it."""
CLIP_SIZE = (480, 270)
"""A clip's size, px (one overview panel, HUD included)."""
CLIP_FPS = 10.0
"""A clip's frames per second (played at the speed of the simulation)."""
REPORT_PAGE = "index.html"
_CACHE = "clips.json"
_METRICS = ("time_to_rendezvous_s", "final_max_distance_to_goal_m",
            "min_pair_distance_collision_phase_m", "max_edge_length_m")
_SHORT = {"time_to_rendezvous_s": "t gathered (s)", "final_max_distance_to_goal_m":
          "final dist. to p* (m)", "min_pair_distance_collision_phase_m": "closest pair (m)",
          "max_edge_length_m": "longest edge (m)"}


@dataclass
class ReportItem:
    """One run of the table (a sweep's row, or an episode of a comparison)."""

    id: str
    seed: int
    status: str
    success: bool
    broken: str | None
    broken_t: float | None
    metrics: dict
    rerun: dict = field(repr=False)  # how to run it again (kind-specific)
    clip: str | None = None
    figures: tuple[str, ...] = ()
    note: str = ""
    window: tuple[float, float] | None = None  # the clip's first and last simulated time, s

    def severity(self) -> tuple:
        """Sort key of failing runs, worst first: the earliest broken guarantee."""
        t = self.broken_t if self.broken_t is not None else math.inf
        return (t, self.seed, self.id)


@dataclass
class ReportCell:
    """A heatmap cell (a sweep's parameter point) or a policy (a comparison)."""

    key: str
    label: str
    items: list[ReportItem]
    x: object = None
    y: object = None
    facet: object = None

    @property
    def k(self) -> int:
        return sum(it.success for it in self.items)

    @property
    def n(self) -> int:
        return len(self.items)

    def failing(self) -> list[ReportItem]:
        return sorted((it for it in self.items if not it.success), key=ReportItem.severity)


# ----------------------------------------------------------------------------- reading


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _short(key: str) -> str:
    return key.split(".")[-1]


def _sweep_cells(folder: Path, spec_arg, overrides=()) -> tuple[dict, list[ReportCell]]:
    """The cells of a sweep folder's table, and what the page says of the sweep."""
    from ..lab.inputs import sweep_inputs
    from ..lab.summary import run_settings
    from ..lab.sweep import expand_runs, load_sweep, run_task, shipped_sweeps
    from ..lab.table import RETRY_STATUSES, SWEEP_META, read_results

    try:
        meta = json.loads((folder / SWEEP_META).read_text())
    except (OSError, ValueError) as e:
        raise OutputError(f"report: {folder} holds no readable {SWEEP_META} ({e})") from None
    name = spec_arg if spec_arg is not None else meta.get("name")
    if spec_arg is None and name not in shipped_sweeps():
        raise ScenarioError("--spec", f"the sweep {name!r} is not a shipped one; give its "
                                      "spec file (rendezvous report DIR --spec SPEC.toml)")
    spec = load_sweep(name)
    if overrides:
        spec = dataclasses.replace(spec, fixed=spec.fixed + tuple(overrides))
    inputs = sweep_inputs(spec.scenario, spec.backend)
    rows = [r for r in read_results(folder) if r.get("status") not in RETRY_STATUSES]
    seeds = sorted(set(spec.seed_universe) | {int(r["seed"]) for r in rows})
    runs = {r.run_id: r for r in expand_runs(spec, seeds=seeds, inputs=inputs)}
    foreign = [r["run_id"] for r in rows if r["run_id"] not in runs]
    if foreign:
        raise ScenarioError("--spec", f"{len(foreign)} rows of {folder} are not runs of the "
                                      f"spec {spec.name!r} (first {foreign[0]}): give the spec "
                                      "and the --set overrides the sweep ran with")
    keys = list(spec.heatmap) if len(spec.heatmap) == 2 else list(spec.keys[:2])
    facet = spec.facet
    cells: dict[tuple, ReportCell] = {}
    for row in rows:
        values = tuple((k, row.get(k)) for k in spec.keys)
        pos = tuple(row.get(k) for k in keys) + (row.get(facet) if facet else None,)
        cell = cells.get(values)
        if cell is None:
            label = ", ".join(f"{_short(k)} = {_fmt(v)}" for k, v in values)
            cell = cells[values] = ReportCell(
                f"c{len(cells)}", label, [], x=pos[0] if keys else None,
                y=pos[1] if len(keys) > 1 else None, facet=pos[-1])
        task = run_task(spec, inputs, runs[row["run_id"]])
        cell.items.append(_item(row["run_id"], row, {"kind": "sweep", "task": task}))
    about = {"kind": "sweep", "name": spec.name, "settings": run_settings(spec, runs.values()),
             "x": keys[0] if keys else None, "y": keys[1] if len(keys) > 1 else None,
             "facet": facet, "total": len(expand_runs(spec, inputs=inputs))}
    return about, list(cells.values())


def _item(item_id: str, row: dict, rerun: dict) -> ReportItem:
    broken = row.get("first_broken_guarantee")
    t = row.get("first_broken_time_s")
    return ReportItem(id=item_id, seed=int(row.get("seed", 0)), status=str(row.get("status", "")),
                      success=row.get("success") is True,
                      broken=broken or None, broken_t=None if t in (None, "") else float(t),
                      metrics={m: row.get(m) for m in _METRICS}, rerun=rerun)


def _compare_cells(folder: Path) -> tuple[dict, list[ReportCell]]:
    """The cells (one a policy) of a comparison folder, and what the page says of it."""
    import csv

    from ..lab.compare import HarnessConfig

    try:
        info = json.loads((folder / "config.json").read_text())
        with open(folder / "episodes.csv", newline="") as f:
            rows = list(csv.DictReader(f))
    except (OSError, ValueError) as e:
        raise OutputError(f"report: {folder} holds no readable config.json and episodes.csv "
                          f"({e})") from None
    names = {f.name for f in dataclasses.fields(HarnessConfig)}
    cfg = HarnessConfig(**{k: (tuple(v) if isinstance(v, list) else v)
                           for k, v in info.items() if k in names})

    def num(v):
        try:
            return float(v)
        except (TypeError, ValueError):
            return None

    cells: dict[str, ReportCell] = {}
    for row in rows:
        pol = row["policy"]
        cell = cells.setdefault(pol, ReportCell(f"c{len(cells)}", pol, [], x=pol))
        parsed = {"seed": int(row["seed"]), "success": row.get("success") == "True",
                  "status": "fault" if row.get("fault") else "ok",
                  "first_broken_guarantee": row.get("first_broken_guarantee") or None,
                  "first_broken_time_s": num(row.get("first_broken_time_s")),
                  **{m: num(row.get(m)) for m in _METRICS}}
        if parsed["success"] is False and parsed["first_broken_guarantee"] is None:
            parsed["first_broken_guarantee"] = "convergence"
        episode = int(row["episode"])
        cell.items.append(_item(f"{pol}-{episode:03d}", parsed,
                                {"kind": "compare", "config": cfg, "policy": pol,
                                 "episode": episode, "seed": parsed["seed"]}))
    about = {"kind": "compare", "name": f"{cfg.scenario}: {', '.join(cfg.policies)}",
             "settings": f"mujoco, {cfg.episodes} episodes per policy, seed {cfg.seed}",
             "x": "policy", "y": None, "facet": None, "total": len(rows)}
    return about, list(cells.values())


# ----------------------------------------------------------------------------- clips


def _clip_key(item: ReportItem) -> str:
    from ..run.rundir import RESULT_VERSION

    what = (item.rerun["task"] if item.rerun["kind"] == "sweep" else
            {"config": dataclasses.asdict(item.rerun["config"]), "policy": item.rerun["policy"],
             "seed": item.rerun["seed"], "episode": item.rerun["episode"]})
    key = {"run": what, "broken_t": item.broken_t, "before": CLIP_BEFORE_S, "after":
           CLIP_AFTER_S, "size": CLIP_SIZE, "fps": CLIP_FPS, "result": RESULT_VERSION,
           "version": __version__}
    return hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()


def _rerun(item: ReportItem, run_dir: Path) -> dict:
    """Run ``item`` again into ``run_dir``; the row (or episode fields) it gives."""
    if item.rerun["kind"] == "sweep":
        from ..lab.sweep_run import run_one

        task = dict(item.rerun["task"], run_dir=str(run_dir), flip_shift_m=None)
        return run_one(task)
    from ..lab.compare import run_episode_dir

    res = run_episode_dir(item.rerun["config"], item.rerun["policy"], item.rerun["episode"],
                          item.rerun["seed"], run_dir)
    return {"success": res.success, **res.metrics}


def _make_clip(item: ReportItem, stage: Path, tmp: Path) -> None:
    """Rerun ``item`` and write its clip and figures into ``stage`` (``clip-ID.webm``,
    ``fig-ID-trajectories.png``, ``fig-ID-distances.png``)."""
    from .figures import figure_axes
    from .video import render_video

    run_dir = tmp / item.id
    row = _rerun(item, run_dir)
    if bool(row.get("success")) != item.success or (
            item.broken_t is not None and row.get("first_broken_time_s") is not None
            and abs(float(row["first_broken_time_s"]) - item.broken_t) > 1e-9):
        item.note = ("the run made again differs from the table's row (the code or the "
                     "inputs changed since): the clip shows the run as it is now")
    end = float(json.loads((run_dir / "run.json").read_text())["simulated_time_s"])
    t_b = item.broken_t if item.broken_t is not None else end
    start = max(0.0, t_b - CLIP_BEFORE_S)
    made = run_dir / "clip.webm"  # the run's own video, then copied into the report
    render_video(run_dir, out=made, cameras="overview", size=CLIP_SIZE, fps=CLIP_FPS,
                 speed=1.0, start=start,
                 until=max(start + 1.0 / CLIP_FPS + 1e-9, t_b + CLIP_AFTER_S))
    clip = stage / f"clip-{item.id}.webm"  # flat: a subfolder would need a manifest of its own
    shutil.copyfile(made, clip)
    figs = []
    for key in ("trajectories", "distances"):
        fig = figure_axes(run_dir, key).figure
        path = stage / f"fig-{item.id}-{key}.png"
        fig.savefig(path, format="png", dpi=60, facecolor="white")
        fig.clear()
        figs.append(path.name)
    item.clip = clip.name
    item.figures = tuple(figs)
    item.window = (start, min(end, t_b + CLIP_AFTER_S))
    shutil.rmtree(run_dir, ignore_errors=True)


def _reuse(previous: Path, cache: dict, item: ReportItem, key: str, stage: Path) -> bool:
    """Copy ``item``'s clip and figures from the previous report when its key matches."""
    entry = cache.get(item.id)
    if not entry or entry.get("key") != key:
        return False
    files = [entry["clip"], *entry.get("figures", [])]
    if not all((previous / f).is_file() and not (previous / f).is_symlink() for f in files):
        return False
    for f in files:
        shutil.copyfile(previous / f, stage / f)
    item.clip, item.figures, item.note = entry["clip"], tuple(entry.get("figures", [])), \
        entry.get("note", "")
    item.window = tuple(entry["window"]) if entry.get("window") else None
    return True


# ----------------------------------------------------------------------------- the page


def _colour(rate: float) -> tuple[str, str]:
    """Background (matplotlib's RdYlGn at ``rate``) and a readable text colour."""
    from matplotlib import colormaps

    r, g, b, _ = colormaps["RdYlGn"](float(rate))
    text = "#ffffff" if rate < 0.25 else "#111111"
    return f"#{round(255 * r):02x}{round(255 * g):02x}{round(255 * b):02x}", text


def _cell_html(cell: ReportCell) -> str:
    lo, hi = wilson_interval(cell.k, cell.n)
    bg, fg = _colour(cell.k / cell.n if cell.n else 0.0)
    failing = " failing" if cell.k < cell.n else ""
    return (f'<td class="cell{failing}" data-cell="{cell.key}" style="background:{bg};'
            f'color:{fg}" title="{html.escape(cell.label)}"><b>{cell.k}/{cell.n}</b><br>'
            f"{100 * lo:.0f}&ndash;{100 * hi:.0f} %</td>")


def _heatmaps_html(about: dict, cells: list[ReportCell]) -> str:
    if about["kind"] == "compare" or about["y"] is None:
        head = f"<tr><th>{html.escape(about['x'] or '')}</th><th>success, 95 % interval</th></tr>"
        body = "".join(f"<tr><th>{html.escape(_fmt(c.x))}</th>{_cell_html(c)}</tr>"
                       for c in cells)
        return f'<table class="grid">{head}{body}</table>'
    out = []
    facets = sorted({c.facet for c in cells}, key=lambda v: (v is None, v))
    for fv in facets:
        sub = [c for c in cells if c.facet == fv]
        xs = sorted({c.x for c in sub})
        ys = sorted({c.y for c in sub}, reverse=True)
        at = {(c.x, c.y): c for c in sub}
        title = (f"<h3>{html.escape(_short(about['facet']))} = {html.escape(_fmt(fv))}</h3>"
                 if about["facet"] else "")
        head = (f"<tr><th>{html.escape(_short(about['y']))} \\ "
                f"{html.escape(_short(about['x']))}</th>"
                + "".join(f"<th>{html.escape(_fmt(x))}</th>" for x in xs) + "</tr>")
        body = "".join(
            f"<tr><th>{html.escape(_fmt(y))}</th>"
            + "".join(_cell_html(at[(x, y)]) if (x, y) in at else "<td></td>" for x in xs)
            + "</tr>" for y in ys)
        out.append(f'{title}<table class="grid">{head}{body}</table>')
    return "\n".join(out)


_CSS = """
body{font-family:system-ui,-apple-system,'DejaVu Sans',sans-serif;margin:1.5em;color:#222;
max-width:1200px}
h1{font-size:1.4em}h2{font-size:1.15em;margin-top:1.6em}h3{font-size:1em;margin:1em 0 .3em}
table.grid{border-collapse:collapse;margin:.4em 0}
table.grid th,table.grid td{border:1px solid #fff;padding:.35em .6em;text-align:center;
font-size:.85em}
td.cell{cursor:pointer;min-width:4.5em}td.cell:hover{outline:2px solid #222}
td.cell.selected{outline:3px solid #1f4e99}
table.runs{border-collapse:collapse;font-size:.85em}
table.runs th,table.runs td{border-bottom:1px solid #ddd;padding:.25em .6em;text-align:right}
table.runs td.l,table.runs th.l{text-align:left}tr.fail td{background:#fdeaea}
.clips{display:flex;flex-wrap:wrap;gap:1em;margin-top:1em}
.clip{border:1px solid #ccc;padding:.5em;max-width:500px}.clip img{width:230px}
.muted{color:#666;font-size:.85em}
"""

_JS = """
const DATA = JSON.parse(document.getElementById('report-data').textContent);
function fmt(v, d) {
  if (v === null || v === undefined) return '\\u2013';
  return typeof v === 'number' ? (Number.isInteger(v) ? String(v) : v.toFixed(d)) : String(v);
}
function el(tag, attrs, text) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (text !== undefined) e.textContent = text;
  return e;
}
function show(key) {
  const cell = DATA.cells[key];
  document.querySelectorAll('td.cell').forEach(td =>
    td.classList.toggle('selected', td.dataset.cell === key));
  const box = document.getElementById('details');
  box.replaceChildren();
  box.appendChild(el('h2', {}, cell.label));
  box.appendChild(el('p', {}, cell.k + '/' + cell.n + ' succeeded (' + fmt(100 * cell.k /
    cell.n, 0) + ' %, 95 % Wilson interval ' + fmt(cell.lo, 0) + '\\u2013' + fmt(cell.hi, 0) +
    ' %)'));
  const t = el('table', {class: 'runs', id: 'runs'});
  const head = el('tr');
  for (const h of DATA.columns) head.appendChild(el('th', {class: h.left ? 'l' : ''}, h.title));
  t.appendChild(head);
  for (const it of cell.items) {
    const tr = el('tr', {class: it.success ? '' : 'fail', 'data-run': it.id});
    const vals = [it.seed, it.status, it.success ? 'yes' : 'no', it.broken || '\\u2013',
                  fmt(it.broken_t, 2), ...DATA.metrics.map(m => fmt(it.metrics[m], 3)),
                  it.clip ? 'below' : ''];
    vals.forEach((v, i) => tr.appendChild(el('td', {class: DATA.columns[i].left ? 'l' : ''},
                                            String(v))));
    t.appendChild(tr);
  }
  box.appendChild(t);
  const clips = el('div', {class: 'clips'});
  for (const it of cell.items.filter(it => it.clip)) {
    const c = el('div', {class: 'clip', 'data-run': it.id});
    c.appendChild(el('div', {}, 'seed ' + it.seed + ': ' + (it.broken || 'no guarantee') +
      ' broke at ' + fmt(it.broken_t, 2) + ' s (the clip: ' + fmt(it.clip_from, 1) + '\\u2013' +
      fmt(it.clip_to, 1) + ' s, real time)'));
    const v = el('video', {src: it.clip, controls: '', muted: '', loop: '', playsinline: '',
                           preload: 'auto', width: '480'});
    v.muted = true;
    c.appendChild(v);
    const figs = el('div');
    for (const f of it.figures) {
      const a = el('a', {href: f});
      a.appendChild(el('img', {src: f, alt: f}));
      figs.appendChild(a);
    }
    c.appendChild(figs);
    if (it.note) c.appendChild(el('div', {class: 'muted'}, it.note));
    clips.appendChild(c);
  }
  box.appendChild(clips);
}
document.querySelectorAll('td.cell').forEach(td =>
  td.addEventListener('click', () => show(td.dataset.cell)));
"""


def _page(about: dict, cells: list[ReportCell], clips: int) -> str:
    k = sum(c.k for c in cells)
    n = sum(c.n for c in cells)
    lo, hi = wilson_interval(k, n) if n else (0.0, 1.0)
    data = {"metrics": list(_METRICS),
            "columns": [{"title": t, "left": left} for t, left in (
                ("seed", False), ("status", True), ("success", True),
                ("first broken", True), ("at (s)", False),
                *((_SHORT[m], False) for m in _METRICS), ("clip", True))],
            "cells": {}}
    for c in cells:
        clo, chi = wilson_interval(c.k, c.n)
        data["cells"][c.key] = {
            "label": c.label, "k": c.k, "n": c.n, "lo": 100 * clo, "hi": 100 * chi,
            "items": [{"id": it.id, "seed": it.seed, "status": it.status,
                       "success": it.success, "broken": it.broken, "broken_t": it.broken_t,
                       "metrics": {m: it.metrics.get(m) for m in _METRICS}, "clip": it.clip,
                       "figures": list(it.figures), "note": it.note,
                       "clip_from": None if it.window is None else it.window[0],
                       "clip_to": None if it.window is None else it.window[1]}
                      for it in sorted(c.items, key=lambda it: (it.success, it.seed))]}
    blob = json.dumps(data, allow_nan=False, default=str).replace("</", "<\\/")
    what = "cell" if about["kind"] == "sweep" else "policy"
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{html.escape(about['name'])}: where and how the guarantees break</title>
<style>{_CSS}</style></head>
<body>
<h1>{html.escape(about['name'])} <span class="muted">({html.escape(about['settings'])})</span></h1>
<p>{k}/{n} runs kept every guarantee ({100 * k / max(n, 1):.0f} %, 95 % Wilson interval
{100 * lo:.0f}&ndash;{100 * hi:.0f} %); {n} of {about['total']} runs in the table. Click a
{what} for its runs; the {clips} worst failing run(s) of each {what} (the earliest broken
guarantee first) have a clip from {CLIP_BEFORE_S:g} s before to {CLIP_AFTER_S:g} s after
it, and their figures.</p>
{_heatmaps_html(about, cells)}
<div id="details"><p class="muted">No {what} selected.</p></div>
<p class="muted">rendezvous {html.escape(__version__)}: <code>rendezvous report</code>. Each
run can be made again with its seed and overrides; its row in the table is the record.</p>
<script type="application/json" id="report-data">{blob}</script>
<script>{_JS}</script>
</body></html>
"""


def write_report(folder: Path | str, *, out: Path | str | None = None, clips: int = 1,
                 spec: str | None = None, overrides=(), progress: bool = True) -> Path:
    """Write the report of a sweep or comparison folder (module docstring).

    Args:
      folder: the folder of ``rendezvous sweep`` or ``rendezvous compare``.
      out: the report folder (default ``folder/report``).
      clips: clips per failing cell, the worst runs first, >= 0 (0: the page only).
      spec: the sweep's spec (a shipped name or a path); default the shipped spec the
        folder's ``sweep.json`` names.
      overrides: the ``--set`` overrides the sweep ran with (part of its run ids).
      progress: a progress bar while clips render.

    Returns:
      the page, ``out/index.html``.

    Raises:
      OutputError, OwnershipError: ``folder`` is not a sweep or comparison folder, or
        ``out`` cannot be written or holds what rendezvous did not write.
      ScenarioError: ``clips`` out of range, or the spec is not the folder's.
    """
    from ..run.manifest import check_owned
    from ..run.outdir import staged_dir

    if isinstance(clips, bool) or not isinstance(clips, int) or not 0 <= clips <= 100:
        raise ScenarioError("--clips", f"must be an integer in [0, 100], got {clips!r}")
    folder = Path(folder)
    man = check_owned(folder, ("sweep", "compare"), flag="DIR")
    if man is None:
        raise OutputError(f"DIR {folder}: holds no sweep or comparison (missing or empty)")
    kind = man.kind
    about, cells = (_sweep_cells(folder, spec, tuple(overrides)) if kind == "sweep"
                    else _compare_cells(folder))
    if not cells:
        raise RendezvousError(f"report: {folder} holds no finished run yet")
    out = Path(out) if out is not None else folder / "report"
    previous = out if (out / _CACHE).is_file() else None
    cache = {}
    if previous is not None:
        check_owned(out, ("report",), flag="--out")
        try:
            cache = json.loads((out / _CACHE).read_text())
        except (OSError, ValueError):
            cache = {}
    chosen = [it for c in cells for it in c.failing()[:clips]]
    with staged_dir(out, kind="report") as stage, \
            tempfile.TemporaryDirectory(prefix="rendezvous-report-") as tmp:
        index, todo = {}, []
        for it in chosen:
            key = _clip_key(it)
            index[it.id] = key
            if previous is None or not _reuse(previous, cache, it, key, stage.path):
                todo.append(it)
        bar = None
        if progress and todo:
            from ..run.progress import progress_bar

            bar = progress_bar(total=len(todo), unit="clip", desc="report")
        try:
            for it in todo:
                _make_clip(it, stage.path, Path(tmp))
                if bar is not None:
                    bar.update(1)
        finally:
            if bar is not None:
                bar.close()
        (stage.path / _CACHE).write_text(json.dumps(
            {it.id: {"key": index[it.id], "clip": it.clip, "figures": list(it.figures),
                     "note": it.note, "window": it.window} for it in chosen},
            indent=1, sort_keys=True) + "\n")
        (stage.path / REPORT_PAGE).write_text(_page(about, cells, clips))
    return out / REPORT_PAGE
