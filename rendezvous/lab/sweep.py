"""Parameter sweeps: a grid or a seeded random sample of overrides x seeds, run in
parallel processes, one row per run in a resumable results table, then a summary.

A sweep SPEC is a TOML file (shipped ones in ``rendezvous/lab/sweeps/``)::

    name = "slip_vs_torque"
    description = "..."
    scenario = "paper"            # a shipped scenario or a .toml path (relative to SPEC)
    backend = "mujoco"            # or "kinematic"
    set = ["duration_s=120"]      # overrides applied to every run (before the parameters)
    seeds = [0, 1]                # or {start = 0, count = 2}
    mode = "grid"                 # "grid": every combination; "random": `samples` draws
    samples = 40                  # random mode: number of parameter points
    sample_seed = 0               # random mode: seed of the sampler

    [parameters]                  # override key = values
    "perturbations.friction.wheel_mu_scale" = [0.05, 0.1, 0.3, 1.0]       # a list
    "perturbations.motor.torque_limit_scale" = {log_range = [0.01, 1.0], num = 5}
    # grid: {range = [lo, hi], num = k} (linspace), {log_range = [lo, hi], num = k}
    # random: a list (uniform choice), {range = [lo, hi]} (uniform),
    #         {log_range = [lo, hi]} (log-uniform), {int_range = [lo, hi]} (integers)
    policy = ["nf", "barrier"]    # not a field: the policy (rendezvous.policies)
    init = ["behind", "anywhere"] # not a field: random starts drawn from the seed, as
                                  # `rendezvous compare --init`; "scenario": its poses
    condition = ["nominal", "slip"]  # not a field: a bundle of the [conditions] table
    [conditions]
    nominal = []
    slip = ["perturbations.friction.wheel_mu_scale=0.1"]

    [summary]
    heatmap = ["perturbations.friction.wheel_mu_scale",
               "perturbations.motor.torque_limit_scale"]     # x, y of the heatmaps
    facet = "perturbations.sensing.delay_steps"              # optional: one panel per value
    metrics = ["time_to_rendezvous_s", "slip_p95_abs"]       # distributions to plot

Each run has a stable id: a hash of the scenario's content (its file and every
file it includes, the code's result version: rendezvous.lab.inputs), the backend,
every override and the seed. The table (``DIR/results.jsonl``, one JSON object per line, and
``DIR/results.csv``) gets one line per finished run, written with a single
``write`` on a file opened for appending, then flushed and fsync'd: a kill leaves
at most one truncated last line, which the next start drops (the CSV is rebuilt
from the JSON lines; rendezvous.lab.table). Rerunning the same SPEC into the same
DIR skips every id already in the table, except rows whose status is ``error``
(a failure outside the scenario), which are run again; so an interrupted sweep
loses nothing that finished and never duplicates a row. A run is a pure function
of its overrides and seed: rerunning a row reproduces its metrics exactly (except
``wall_time_s``).

Before the first run starts, DIR is locked (one sweep per folder: a second one
is refused with exit 2 naming the holder; rendezvous.lab.lock), and every run's
scenario is resolved and validated (a bad combination is refused with exit 2,
naming its values and seed, before anything runs).

A row: ``run_id``, ``seed``, one column per parameter, ``status`` (``ok``;
``fault``: the plant stopped, the metrics cover what was recorded; ``invalid``:
the scenario refused the combination; ``error``: a failure outside the scenario,
an I/O error or an unexpected exception, which the next run of the sweep
retries),
``message``, ``success`` (status ok and no guarantee broken), then every key of
``metrics.json``.

The summary (:func:`summarize`, run at the end or with ``--summary-only``) writes
into DIR: ``summary.md`` (the report), ``summary.json``, ``heatmap_success.png``
(success rate over the two heatmap parameters, one panel per facet value, cells
annotated with the guarantee that broke first most often), and
``distributions.png``.

Workers are separate processes (``concurrent.futures.ProcessPoolExecutor``,
spawn start method: nothing of the parent's MuJoCo state is inherited; no
rendering, ``MUJOCO_GL`` is left as set or defaults to ``egl``); BLAS threads are
limited to one per worker; they end with the parent however it ends
(rendezvous.lab.executor). ``--workers 1`` runs in the calling process.
``engine="ray"`` runs every run as a Ray task on a cluster (or a local Ray;
:mod:`rendezvous.lab.ray_engine`) with the same rows: the driver stays the one
writer of the table; a run whose worker or node is lost past Ray's retries gets
a row with status ``error`` (:func:`lost_row`).
``--engine batch`` runs the runs that step in lockstep as batches of worlds in
the calling process instead, on ``--workers`` threads (:mod:`rendezvous.lab.batch`):
the same rows, written a batch at a time.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from ..core.diagnostics import DIAGNOSTIC_KEYS
from ..core.metrics import METRIC_KEYS
from ..errors import ScenarioError, UnknownNameError, finite_float
from ..limits import MAX_JOBS, check_name
from ..run.interrupt import check_raised_signal
from ..run.manifest import check_owned
from ..scenario.files import read_toml
from .adaptive import plan_round, seed_major
from .executor import make_executor
from .inputs import SweepInputs, sweep_inputs
from .lock import folder_lock
from .sweep_run import ROW_KEYS, run_one
from .sweep_size import MAX_VALUES as _MAX_VALUES
from .sweep_size import check_count
from .table import (
    FLIP_COLUMNS,
    RESULTS_CSV,
    RESULTS_JSONL,
    RETRY_STATUSES,
    STATUSES,
    append_row,
    check_runs_folder,
    check_table_meta,
    open_sweep_folder,
    read_results,
    read_table,
    record_tables,
    rewrite_table,
)
from .table import sanitize_row as _sanitize

__all__ = ["ROW_KEYS", "SweepSpec", "SweepRun", "load_sweep", "shipped_sweeps", "expand_runs",
           "run_sweep", "run_one", "lost_row", "read_results", "validate_runs", "check_count",
           "RESULTS_JSONL", "STATUSES", "FLIP_COLUMNS", "run_id", "check_table_spec",
           "RESULTS_CSV", "RETRY_STATUSES"]

MODES = ("grid", "random")
_SPEC_KEYS = ("name", "description", "scenario", "backend", "set", "seeds", "target_ci",
              "max_seeds", "flip_seeds", "flip_shift_m", "mode", "samples",
              "sample_seed", "parameters", "summary", "conditions")
_SUMMARY_KEYS = ("heatmap", "facet", "metrics")
_DEFAULT_METRICS = ("time_to_rendezvous_s", "final_max_distance_to_goal_m", "max_edge_length_m",
                    "slip_p95_abs", "torque_saturation_fraction", "tracking_v_rms_mps")
_MAX_RUNS = MAX_JOBS
POLICY_KEY = "policy"
"""The parameter that names the policy (rendezvous.policies) instead of a scenario field."""
LAYOUT_KEY = "init"
"""The parameter that names the start: ``"scenario"`` (its poses) or a random layout,
``"behind"`` or ``"anywhere"``, drawn from the run's seed as ``rendezvous compare --init``
draws episode starts (:func:`rendezvous.lab.compare.episode_scenario`)."""
LAYOUTS = ("scenario", "behind", "anywhere")
CONDITION_KEY = "condition"
"""The parameter that names a bundle of overrides of the spec's ``[conditions]`` table."""
_SIG_DIGITS = 6


# ----------------------------------------------------------------------------- spec


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep specification (see the module docstring).

    Attributes:
      name, description: labels.
      scenario: shipped scenario name or an absolute path.
      backend: ``"mujoco"`` or ``"kinematic"``.
      fixed: overrides applied to every run, before the parameters.
      seeds: (S,) scenario seeds.
      mode: ``"grid"`` or ``"random"``.
      samples: number of random parameter points (random mode).
      sample_seed: seed of the random sampler.
      parameters: ((key, values or distribution dict), ...) in file order.
      heatmap: (x key, y key) or () (then the first two parameters).
      facet: key of the facet parameter or None.
      metrics: metric names for the distribution plot.
      source: the spec file.
      target_ci: adaptive seeding (:mod:`rendezvous.lab.adaptive`): add seeds to a
        cell until its 95 % Wilson interval is at most this wide, in (0, 1]; None = off.
      max_seeds: the most seeds per cell with ``target_ci`` (``seeds`` are the first).
      flip_seeds: how chaotic each outcome is: the first ``flip_seeds`` seeds of each
        cell are run twice more, with every initial x moved by ``flip_shift_m`` and on
        the numpy reference loop, and the row says whether the outcome flipped; 0 = off.
      flip_shift_m: the shift of the initial poses, m (default 1e-9).
    """

    name: str
    description: str
    scenario: str
    backend: str
    fixed: tuple[str, ...]
    seeds: tuple[int, ...]
    mode: str
    samples: int
    sample_seed: int
    parameters: tuple[tuple[str, object], ...]
    heatmap: tuple[str, ...]
    facet: str | None
    metrics: tuple[str, ...]
    source: str
    target_ci: float | None = None
    max_seeds: int | None = None
    flip_seeds: int = 0
    flip_shift_m: float = 1e-9
    conditions: tuple[tuple[str, tuple[str, ...]], ...] = ()

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(k for k, _ in self.parameters)

    @property
    def seed_universe(self) -> tuple[int, ...]:
        """Every seed a cell may use: ``seeds``, then (adaptive seeding) the integers
        after the largest of them, up to ``max_seeds`` in all."""
        if self.target_ci is None or self.max_seeds is None:
            return self.seeds
        extra = range(max(self.seeds) + 1, max(self.seeds) + 1 + self.max_seeds)
        return (self.seeds + tuple(extra))[: max(self.max_seeds, len(self.seeds))]


@dataclass(frozen=True)
class SweepRun:
    """One run of a sweep: the parameter values, the seed and the stable id."""

    run_id: str
    seed: int
    values: tuple[tuple[str, object], ...]
    overrides: tuple[str, ...]
    policy: str = "nf"
    init: str = "scenario"


def shipped_sweeps() -> dict[str, Path]:
    """Names and paths of the sweep specs that ship with the package."""
    root = resources.files("rendezvous.lab") / "sweeps"
    return {Path(p.name).stem: Path(str(p)) for p in root.iterdir() if p.name.endswith(".toml")}


def _where(key: str) -> str:
    return f"sweep.{key}"


def _check_list(field: str, value, kind, what: str) -> list:
    if not isinstance(value, list) or not value:
        raise ScenarioError(field, f"must be a non-empty list of {what}, got {value!r}")
    for v in value:
        if isinstance(v, bool) and kind is not bool or not isinstance(v, kind):
            raise ScenarioError(field, f"must be a list of {what}, got {v!r}")
    return value


def _check_int(field: str, value, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ScenarioError(field, f"must be an integer in [{lo}, {hi}], got {value!r}")
    return value


def _check_bounds(field: str, value, *, positive: bool) -> tuple[float, float]:
    if (not isinstance(value, list) or len(value) != 2
            or any(isinstance(v, bool) or not isinstance(v, int | float) for v in value)):
        raise ScenarioError(field, f"must be [lo, hi] (two numbers), got {value!r}")
    lo, hi = finite_float(field, value[0]), finite_float(field, value[1])
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ScenarioError(field, f"must be finite with lo < hi, got {value!r}")
    if positive and lo <= 0.0:
        raise ScenarioError(field, f"must be > 0 for a log range, got {value!r}")
    return lo, hi


def _check_parameter(key: str, value, mode: str):
    field = _where(f"parameters.{key}")
    if key in (POLICY_KEY, LAYOUT_KEY, CONDITION_KEY):
        from ..policies import POLICIES, is_policy_name

        valid = {POLICY_KEY: [*POLICIES, "nf_robust-INGREDIENT"], LAYOUT_KEY: LAYOUTS}.get(key)
        known = is_policy_name if key == POLICY_KEY else (lambda v: valid is None or v in valid)
        if not isinstance(value, list) or not value or any(
                not isinstance(v, str) or not known(v) for v in value):
            what = "condition names" if valid is None else f"{key} names (valid: " \
                f"{', '.join(valid)})"
            raise ScenarioError(field, f"must list {what}, got {value!r}")
        if len(set(value)) != len(value):
            raise ScenarioError(field, f"lists a value twice: {value!r}")
        return tuple(value)
    if isinstance(value, list):
        if not value:
            raise ScenarioError(field, "must list at least one value")
        for v in value:
            if isinstance(v, dict | list):
                raise ScenarioError(field, f"values must be numbers, strings or booleans, "
                                           f"got {v!r}")
        if len({_literal(v) for v in value}) != len(value):
            raise ScenarioError(field, f"lists a value twice: {value!r}")
        return tuple(value)
    if not isinstance(value, dict):
        raise ScenarioError(field, "must be a list of values or a {range | log_range | "
                                   "int_range = [lo, hi], num = k} table")
    kinds = [k for k in ("range", "log_range", "int_range") if k in value]
    if len(kinds) != 1:
        raise ScenarioError(field, "must have exactly one of range, log_range, int_range")
    kind = kinds[0]
    extra = sorted(set(value) - {kind, "num"})
    if extra:
        raise ScenarioError(f"{field}.{extra[0]}", "unknown field; valid fields: "
                                                   f"{kind}, num")
    if kind == "int_range":
        b = value[kind]
        if (not isinstance(b, list) or len(b) != 2
                or any(isinstance(v, bool) or not isinstance(v, int) for v in b) or b[0] > b[1]):
            raise ScenarioError(f"{field}.int_range", f"must be [lo, hi] integers with lo <= hi, "
                                                      f"got {b!r}")
        if mode == "grid":
            if b[1] - b[0] + 1 > _MAX_VALUES:
                raise ScenarioError(f"{field}.int_range", f"gives {b[1] - b[0] + 1:,} values in "
                                                          f"grid mode; at most {_MAX_VALUES:,}")
            return tuple(range(b[0], b[1] + 1))
        return {"int_range": (b[0], b[1])}
    lo, hi = _check_bounds(f"{field}.{kind}", value[kind], positive=kind == "log_range")
    if mode == "grid":
        if "num" not in value:
            raise ScenarioError(f"{field}.num", "missing required field (grid mode: the number "
                                                "of points)")
        num = _check_int(f"{field}.num", value["num"], 1, _MAX_VALUES)
        pts = (np.geomspace(lo, hi, num) if kind == "log_range" else np.linspace(lo, hi, num))
        return tuple(_round(float(x)) for x in pts)
    if "num" in value:
        raise ScenarioError(f"{field}.num", "only in grid mode (random mode draws `samples` "
                                            "points)")
    return {kind: (lo, hi)}


def _round(x: float) -> float:
    """x to 6 significant digits (stable override strings and run ids)."""
    return float(f"{x:.{_SIG_DIGITS}g}")


def load_sweep(name_or_path: str | Path) -> SweepSpec:
    """Load and validate a sweep spec (a shipped name or a TOML path).

    Raises:
      ScenarioError: naming the field (``sweep.<field>``) and the valid range.
      UnknownNameError: neither a shipped sweep nor an existing file.
    """
    shipped = shipped_sweeps()
    path = Path(name_or_path)
    if str(name_or_path) in shipped:
        path = shipped[str(name_or_path)]
    elif not path.is_file():
        raise UnknownNameError("sweep (shipped name or existing .toml path)", str(name_or_path),
                               shipped)
    doc = read_toml(path, what="a sweep spec")
    unknown = sorted(set(doc) - set(_SPEC_KEYS))
    if unknown:
        raise ScenarioError(_where(str(unknown[0])[:80]),
                            f"unknown field; valid fields: {', '.join(_SPEC_KEYS)}")
    for k in ("name", "scenario"):
        if not isinstance(doc.get(k), str) or not doc.get(k):
            raise ScenarioError(_where(k), "missing required field (a non-empty string)")
    check_name(doc["name"], _where("name"))
    from ..run.loop import BACKENDS
    from ..scenario import shipped_scenarios

    backend = doc.get("backend", "mujoco")
    if not isinstance(backend, str) or backend not in BACKENDS:
        raise ScenarioError(_where("backend"), f"must be one of {', '.join(sorted(BACKENDS))}; "
                                               f"got {backend!r}")
    scenario = doc["scenario"]
    if scenario not in shipped_scenarios():
        sp = Path(scenario)
        if not sp.is_absolute():
            sp = (path.parent / sp).resolve()
        if not sp.is_file():
            raise ScenarioError(_where("scenario"), f"{scenario!r} is neither a shipped scenario "
                                f"({', '.join(sorted(shipped_scenarios()))}) nor a file")
        scenario = str(sp)
    fixed = doc.get("set", [])
    if not isinstance(fixed, list) or not all(isinstance(x, str) and "=" in x for x in fixed):
        raise ScenarioError(_where("set"), 'must be a list of "key=value" strings')
    seeds = doc.get("seeds", [0])
    if isinstance(seeds, dict):
        extra = sorted(set(seeds) - {"start", "count"})
        if extra:
            raise ScenarioError(_where(f"seeds.{extra[0]}"), "unknown field; valid: start, count")
        start = _check_int(_where("seeds.start"), seeds.get("start", 0), 0, 2**31 - 1)
        count = _check_int(_where("seeds.count"), seeds.get("count", 1), 1, _MAX_RUNS)
        seeds = list(range(start, start + count))
    seeds = _check_list(_where("seeds"), seeds, int, "integers")
    if len(set(seeds)) != len(seeds):
        raise ScenarioError(_where("seeds"), f"lists a seed twice: {seeds!r}")
    mode = doc.get("mode", "grid")
    if mode not in MODES:
        raise ScenarioError(_where("mode"), f"must be one of {', '.join(MODES)}; got {mode!r}")
    samples = _check_int(_where("samples"), doc.get("samples", 1), 1, _MAX_RUNS)
    sample_seed = _check_int(_where("sample_seed"), doc.get("sample_seed", 0), 0, 2**63 - 1)
    params = doc.get("parameters", {})
    if not isinstance(params, dict) or not params:
        raise ScenarioError(_where("parameters"), "must be a table of at least one "
                                                  "override key = values")
    parameters = tuple((k, _check_parameter(k, v, mode)) for k, v in params.items())
    keys = [k for k, _ in parameters]
    conditions = _check_conditions(doc.get("conditions"), dict(parameters).get(CONDITION_KEY))
    summ = doc.get("summary", {})
    if not isinstance(summ, dict):
        raise ScenarioError(_where("summary"), "must be a table")
    extra = sorted(set(summ) - set(_SUMMARY_KEYS))
    if extra:
        raise ScenarioError(_where(f"summary.{extra[0]}"),
                            f"unknown field; valid fields: {', '.join(_SUMMARY_KEYS)}")
    heat = summ.get("heatmap", keys[:2])
    if not isinstance(heat, list | tuple) or len(heat) not in (0, 1, 2) or any(
            h not in keys for h in heat):
        raise ScenarioError(_where("summary.heatmap"), f"must list two parameter keys "
                                                       f"(of {', '.join(keys)}), got {heat!r}")
    facet = summ.get("facet")
    if facet is not None and facet not in keys:
        raise ScenarioError(_where("summary.facet"), f"must be a parameter key "
                                                     f"(of {', '.join(keys)}), got {facet!r}")
    valid_metrics = set(METRIC_KEYS) | set(DIAGNOSTIC_KEYS) | set(ROW_KEYS)
    metrics = summ.get("metrics", list(_DEFAULT_METRICS))
    if not isinstance(metrics, list) or any(not isinstance(m, str) or m not in valid_metrics
                                            for m in metrics):
        bad = [m for m in metrics if not isinstance(m, str) or m not in valid_metrics
               ] if isinstance(metrics, list) else []
        raise ScenarioError(_where("summary.metrics"), f"unknown metric {bad[:1]!r}; valid: "
                                                       f"{', '.join(sorted(valid_metrics))}")
    target_ci, max_seeds = check_adaptive(doc.get("target_ci"), doc.get("max_seeds"))
    flip_seeds = _check_int(_where("flip_seeds"), doc.get("flip_seeds", 0), 0, _MAX_RUNS)
    flip_shift = doc.get("flip_shift_m", 1e-9)
    if isinstance(flip_shift, bool) or not isinstance(flip_shift, int | float) or not (
            0.0 < flip_shift <= 0.01):  # (no float(): an int of 400 digits overflows it)
        raise ScenarioError(_where("flip_shift_m"), f"must be a number in (0, 0.01] (m), "
                                                    f"got {flip_shift!r}")
    spec = SweepSpec(
        name=doc["name"], description=str(doc.get("description", "")), scenario=scenario,
        backend=backend, fixed=tuple(fixed), seeds=tuple(seeds), mode=mode, samples=samples,
        sample_seed=sample_seed, parameters=parameters, heatmap=tuple(heat), facet=facet,
        metrics=tuple(metrics), source=str(path), target_ci=target_ci, max_seeds=max_seeds,
        flip_seeds=flip_seeds, flip_shift_m=float(flip_shift), conditions=conditions)
    check_count(spec)
    n = len(expand_runs(spec, inputs=""))  # the count: the same for any inputs
    if n > _MAX_RUNS:  # (the count above bounds it; a random sample may draw a point twice)
        raise ScenarioError(_where("parameters"), f"gives {n} runs, more than {_MAX_RUNS}")
    return spec


def _check_conditions(table, names) -> tuple[tuple[str, tuple[str, ...]], ...]:
    """The ``[conditions]`` table (name = ["key=value", ...]) and the names the
    ``condition`` parameter lists (each must be in it)."""
    if table is None and names is None:
        return ()
    if not isinstance(table, dict) or not table or any(
            not isinstance(v, list) or not all(isinstance(x, str) and "=" in x for x in v)
            for v in table.values()):
        raise ScenarioError(_where("conditions"), 'must be a table of name = ["key=value", '
                                                  '...] (the condition parameter needs it)')
    missing = [n for n in names or () if n not in table]
    if missing:
        raise ScenarioError(_where(f"parameters.{CONDITION_KEY}"), f"names {missing[0]!r}, "
                            f"not in [conditions] ({', '.join(table)})")
    return tuple((k, tuple(v)) for k, v in table.items())


def check_adaptive(target_ci, max_seeds) -> tuple[float | None, int | None]:
    """Validated (target_ci, max_seeds) of adaptive seeding (both None: off)."""
    if target_ci is None:
        if max_seeds is not None:
            raise ScenarioError(_where("max_seeds"), "needs target_ci (the interval width "
                                                     "that stops adding seeds)")
        return None, None
    if isinstance(target_ci, bool) or not isinstance(target_ci, int | float) or not (
            0.0 < target_ci <= 1.0):
        raise ScenarioError(_where("target_ci"), f"must be a number in (0, 1] (the width of a "
                                                 f"cell's 95 % interval), got {target_ci!r}")
    if max_seeds is None:
        max_seeds = 64
    max_seeds = _check_int(_where("max_seeds"), max_seeds, 1, 100_000)
    return float(target_ci), max_seeds


# ----------------------------------------------------------------------------- runs


def _literal(v) -> str:
    """A TOML literal for an override value."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    raise TypeError(f"cannot write {type(v).__name__} as an override value")


def _points(spec: SweepSpec) -> list[tuple[tuple[str, object], ...]]:
    if spec.mode == "grid":
        combos = itertools.product(*(vals for _, vals in spec.parameters))
        return [tuple(zip(spec.keys, c, strict=True)) for c in combos]
    rng = np.random.default_rng(spec.sample_seed)
    pts = []
    for _ in range(spec.samples):
        row = []
        for key, dist in spec.parameters:
            if isinstance(dist, tuple):
                v = dist[int(rng.integers(len(dist)))]
            elif "int_range" in dist:
                lo, hi = dist["int_range"]
                v = int(rng.integers(lo, hi + 1))
            elif "log_range" in dist:
                lo, hi = dist["log_range"]
                v = _round(float(math.exp(rng.uniform(math.log(lo), math.log(hi)))))
            else:
                lo, hi = dist["range"]
                v = _round(float(rng.uniform(lo, hi)))
            row.append((key, v))
        pts.append(tuple(row))
    return pts


def run_id(*, scenario: str, backend: str, overrides, seed: int, inputs: str,
           policy: str | None = None, init: str | None = None) -> str:
    """Stable id of one run: sha256 of scenario, backend, overrides (in order), seed, the
    digest of the inputs every run of the sweep shares (the scenario's content, the
    files it includes, the code's result version: rendezvous.lab.inputs) and, when the
    sweep names them, the policy and the layout."""
    doc = {"scenario": scenario, "backend": backend, "overrides": list(overrides),
           "seed": int(seed), "inputs": inputs}
    if policy is not None:
        doc["policy"] = policy
    if init is not None:
        doc["init"] = init
    key = json.dumps(doc, sort_keys=True)
    return hashlib.sha256(key.encode()).hexdigest()[:16]


def expand_runs(spec: SweepSpec, *, seeds=None, inputs: SweepInputs | str | None = None
                ) -> list[SweepRun]:
    """Every run of the sweep (parameter points x ``seeds``, default the spec's), without
    duplicate ids. ``seeds=spec.seed_universe`` gives every run adaptive seeding may add.
    ``inputs``: :func:`rendezvous.lab.inputs.sweep_inputs` of the spec (read when None)."""
    seeds = spec.seeds if seeds is None else tuple(seeds)
    if inputs is None:
        inputs = sweep_inputs(spec.scenario, spec.backend)
    digest = inputs if isinstance(inputs, str) else inputs.digest
    out, seen = [], set()
    scen = Path(spec.scenario).name if Path(spec.scenario).is_absolute() else spec.scenario
    bundles = dict(spec.conditions)
    for pt in _points(spec):
        named = dict(pt)
        overrides = (tuple(spec.fixed) + bundles.get(named.get(CONDITION_KEY), ())
                     + tuple(f"{k}={_literal(v)}" for k, v in pt
                             if k not in (POLICY_KEY, LAYOUT_KEY, CONDITION_KEY)))
        policy, init = named.get(POLICY_KEY), named.get(LAYOUT_KEY)
        for seed in seeds:
            rid = run_id(scenario=scen, backend=spec.backend, overrides=overrides, seed=seed,
                         inputs=digest, policy=policy, init=init)
            if rid in seen:  # a random sample may draw one point twice
                continue
            seen.add(rid)
            out.append(SweepRun(rid, int(seed), pt, overrides, policy or "nf",
                                init or "scenario"))
    return out


def columns(spec: SweepSpec) -> list[str]:
    """The CSV columns of the results table."""
    return (["run_id", "seed", *spec.keys, "status", "message", "success"]
            + list(METRIC_KEYS) + list(DIAGNOSTIC_KEYS) + list(ROW_KEYS)
            + (list(FLIP_COLUMNS) if spec.flip_seeds else []))


def lost_row(task: dict, message: str) -> dict:
    """The row of a run the engine lost (its worker or node died past the retries):
    status ``error`` with ``message``, no metrics; the same row as :func:`run_one`
    gives for an unexpected exception."""
    row: dict = {"run_id": task["run_id"], "seed": task["seed"]}
    row.update({k: v for k, v in task["values"]})
    row.update(status="error", message=message, success=False)
    return row


# ----------------------------------------------------------------------------- driver


def check_table_spec(out: Path, spec: SweepSpec, inputs: SweepInputs, *,
                     create: bool = True) -> None:
    """Write or check ``out``'s table identity (:func:`rendezvous.lab.table.check_table_meta`)."""
    check_table_meta(out, name=spec.name, scenario=Path(spec.scenario).name,
                     backend=spec.backend, columns=columns(spec), row_keys=ROW_KEYS,
                     inputs=inputs.as_meta(), create=create)


def run_task(spec: SweepSpec, inputs: SweepInputs, r: SweepRun, *,
             run_dir: Path | None = None) -> dict:
    """The task a worker runs for ``r`` (:func:`rendezvous.lab.sweep_run.run_one`): the
    run's row, and with ``run_dir`` its run directory there."""
    return dict(scenario=spec.scenario, document=inputs.document, source=inputs.source,
                backend=spec.backend, overrides=list(r.overrides), seed=r.seed,
                run_id=r.run_id, values=[list(kv) for kv in r.values], policy=r.policy,
                init=r.init,
                flip_shift_m=(spec.flip_shift_m if spec.flip_seeds
                              and spec.seed_universe.index(r.seed) < spec.flip_seeds else None),
                run_dir=None if run_dir is None else str(run_dir))


def _run_label(r: SweepRun) -> str:
    vals = ", ".join(f"{k}={_literal(v)}" for k, v in r.values)
    return f"run {r.run_id} ({vals}, seed {r.seed})"


def validate_runs(spec: SweepSpec, runs: list[SweepRun], inputs: SweepInputs | None = None
                  ) -> None:
    """Resolve and validate the scenario of every run (from ``inputs``, read when None)
    before any of them starts.

    Raises:
      ScenarioError: the first run whose scenario is refused (the message names the
        run's parameter values and seed, then the field and its valid range), or
        whose size is above the run limits (rendezvous.run.backends.check_run_size).
    """
    from ..run.backends import check_run_size
    from ..scenario.files import scenario_from_document

    inputs = inputs or sweep_inputs(spec.scenario, spec.backend)
    for r in runs:
        try:
            sc = scenario_from_document(inputs.document, source=inputs.source,
                                        overrides=list(r.overrides),
                                        seed=r.seed).for_backend(spec.backend)
            check_run_size(sc, spec.backend)
        except ScenarioError as e:
            message = str(e)[len(e.field) + 2:] if str(e).startswith(f"{e.field}: ") else str(e)
            raise ScenarioError(f"sweep {_run_label(r)}: {e.field}", message) from None


@dataclass(frozen=True)
class SweepReport:
    """What :func:`run_sweep` did.

    Attributes:
      total: runs in the spec. skipped: already in the table. ran: finished now.
      wall_s: wall-clock time of this call (runs only), s. rows: the whole table.
      retried: rows of the table that were run again (status in RETRY_STATUSES).
      failed: rows of this call whose status is in RETRY_STATUSES (the next run
        retries them).
      finished: the spec's runs with a finished row in the table (``rows`` may also
        hold rows of other runs written into the same folder); None: not counted.
    """

    total: int
    skipped: int
    ran: int
    wall_s: float
    rows: list
    retried: int = 0
    failed: int = 0
    finished: int | None = None


def run_sweep(spec: SweepSpec, *, out: Path | str, workers: int | None = None,
              keep_runs: bool = False, progress: bool = True,
              max_runs: int | None = None, runs: list[SweepRun] | None = None,
              engine: str = "process", address: str | None = None,
              ray_timeout_s: float | None = None) -> SweepReport:
    """Run every run of ``spec`` not yet in ``out``'s table and append its row.

    Before any run starts: ``out`` is checked (a folder holding another kind of
    output is refused) and locked (one writer per folder: rendezvous.lab.lock),
    the table is read and compacted (rows that failed for a reason outside their
    scenario, status in :data:`RETRY_STATUSES`, are dropped to be run again), and
    the scenario of every run left is resolved and validated (:func:`validate_runs`).

    Args:
      spec: the sweep.
      out: results directory (created).
      workers: worker processes (default: the CPU count, at most the runs left);
        1 runs in this process.
      keep_runs: also write each run directory to ``out/runs/<run_id>``.
      progress: a progress bar with ETA (rendezvous.run.progress.progress_bar).
      max_runs: stop after this many new runs (None = all).
      runs: the runs to do (default every run of the spec; with ``spec.target_ci``
        the rounds of adaptive seeding, :func:`rendezvous.lab.adaptive.plan_round`).
      engine: ``"process"`` (a process pool), ``"batch"`` (batches of worlds on
        ``workers`` threads, :mod:`rendezvous.lab.batch`; the same rows) or ``"ray"``
        (:func:`rendezvous.lab.executor.make_executor`).
      address: the Ray cluster (engine ray; None: ``RAY_ADDRESS``, ``ray start``
        or a local Ray with ``workers`` CPUs).
      ray_timeout_s: engine ray: the bound on joining the cluster and on a cluster that
        stopped answering (:func:`rendezvous.lab.ray_engine.ray_timeout_s`).

    Raises:
      FolderLockedError: another live process writes to ``out``.
      OutputError: ``out`` (or ``out/runs`` with ``keep_runs``) cannot be written or
        holds another kind of output.
      ScenarioError: a run's scenario is invalid (nothing has run).
      KeyboardInterrupt: after stopping the workers; every finished row is in the table.
      ClusterLost: the Ray cluster stopped answering; every finished row is in the table.
    """
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise ScenarioError("workers", f"must be an integer >= 1, got {workers!r}")
    inputs = sweep_inputs(spec.scenario, spec.backend)
    out = open_sweep_folder(out, keep_runs=keep_runs)
    with folder_lock(out, command=f"rendezvous sweep {spec.name}"):
        check_owned(out, ("sweep",))  # again, now that it is ours alone
        if runs is None and spec.target_ci is not None:
            return _run_adaptive(spec, out=out, workers=workers, keep_runs=keep_runs,
                                 progress=progress, max_runs=max_runs, engine=engine,
                                 address=address, inputs=inputs,
                                 ray_timeout_s=ray_timeout_s)
        return _run_locked(spec, out, workers=workers, keep_runs=keep_runs,
                           progress=progress, max_runs=max_runs, runs=runs, engine=engine,
                           address=address, inputs=inputs, ray_timeout_s=ray_timeout_s)


def _run_locked(spec: SweepSpec, out: Path, *, workers, keep_runs, progress, max_runs,
                runs=None, engine="process", address=None, inputs: SweepInputs,
                ray_timeout_s=None) -> SweepReport:
    check_table_spec(out, spec, inputs)
    cols = columns(spec)
    table, dirty, _ = read_table(out)
    done_rows = [r for r in table if r.get("status") not in RETRY_STATUSES]
    retry = {r["run_id"] for r in table} - {r["run_id"] for r in done_rows}
    rewrite_table(out, done_rows, cols, jsonl=dirty or bool(retry))
    done = {r["run_id"] for r in done_rows}
    runs = expand_runs(spec, inputs=inputs) if runs is None else list(runs)
    todo = [r for r in runs if r.run_id not in done]
    if max_runs is not None:  # a quick look: one seed of every cell before the next seed
        todo = seed_major(todo, runs)[:max_runs]
    validate_runs(spec, todo, inputs)
    if keep_runs and todo:
        check_runs_folder(out)
    skipped = len(runs) - len([r for r in runs if r.run_id not in done])
    tasks = [run_task(spec, inputs, r, run_dir=out / "runs" / r.run_id if keep_runs else None)
             for r in todo]
    executor = make_executor(engine, workers=workers, jobs=len(tasks) or 1, address=address,
                             timeout_s=ray_timeout_s)
    if keep_runs and tasks:
        executor.check_shared_dir(out / "runs")
    bar = None
    if progress:
        from ..run.progress import progress_bar

        bar = progress_bar(total=len(runs), initial=skipped, unit="run", dynamic_ncols=True,
                           desc=f"{spec.name} [{executor.workers} CPUs]")
    rows = list(done_rows)
    failed = []

    def finish(row: dict) -> None:
        append_row(out, row, cols)
        rows.append(row)
        if row["status"] in RETRY_STATUSES:
            failed.append(row)
        if bar is not None:
            bar.set_description(f"{spec.name} [{executor.workers} CPUs]", refresh=False)
            bar.update(1)

    t0 = time.perf_counter()
    try:
        for row in executor.map_unordered(run_one, tasks, on_lost=lost_row):
            check_raised_signal()  # a stop signal whose exception was lost in the run:
            finish(_sanitize(row))  # end here, the row unwritten (the run is run again)
    finally:
        if bar is not None:
            bar.close()
        if tasks:  # the rows appended: listed in the manifest
            record_tables(out)
    wall = time.perf_counter() - t0
    return SweepReport(total=len(runs), skipped=skipped, ran=len(tasks), wall_s=wall, rows=rows,
                       retried=len(retry & {r.run_id for r in todo}), failed=len(failed),
                       finished=_finished(rows, runs))


def _run_adaptive(spec: SweepSpec, *, out: Path, max_runs: int | None, **kw) -> SweepReport:
    """Rounds of :func:`rendezvous.lab.adaptive.plan_round` until every cell is done."""
    universe = expand_runs(spec, seeds=spec.seed_universe, inputs=kw["inputs"])
    skipped = len({r["run_id"] for r in read_results(out)} & {r.run_id for r in universe})
    ran, wall, rows = 0, 0.0, []
    while max_runs is None or ran < max_runs:
        kept = [r for r in read_results(out) if r.get("status") not in RETRY_STATUSES]
        todo = plan_round(universe, kept, target_ci=spec.target_ci,
                          max_seeds=spec.max_seeds, initial=len(spec.seeds))
        if max_runs is not None:
            todo = todo[: max_runs - ran]
        if not todo:
            break
        rep = _run_locked(spec, out, max_runs=None, runs=todo, **kw)
        ran, wall, rows = ran + rep.ran, wall + rep.wall_s, rep.rows
    rows = rows or read_results(out)
    return SweepReport(total=skipped + ran, skipped=skipped, ran=ran, wall_s=wall,
                       rows=rows, finished=_finished(rows, universe))


def _finished(rows: list[dict], runs: list[SweepRun]) -> int:
    """How many of ``runs`` have a row in ``rows`` whose status is not retried."""
    ids = {r.run_id for r in runs}
    return len({r["run_id"] for r in rows if r.get("status") not in RETRY_STATUSES} & ids)


def spec_as_dict(spec: SweepSpec) -> dict:
    """The spec as plain data (for logs)."""
    return dataclasses.asdict(spec)
