"""The ``rendezvous`` command line.

Exit status: 0 success; 1 a fault during a run (what was recorded is kept),
sweep runs that failed for a reason outside their scenario (rerun to retry them),
or a Ray cluster that stopped answering (a sweep's finished rows are kept);
2 a user error (bad scenario, unknown name, an output folder that cannot be
used), one line without a traceback; 130 / 143 interrupted by SIGINT / SIGTERM
(what was recorded is kept).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

from . import __version__
from .errors import ClusterLost, Interrupted, RendezvousError, ScenarioError, SimulationError
from .limits import MAX_JOBS, WORKERS_PER_CPU, check_path_length, cpu_count, max_workers

BACKEND_CHOICES = ("mujoco", "kinematic")
POLICY_CHOICES = ("nf", "consensus", "barrier", "random", "ji_egerstedt",
                  "nf_robust")  # rendezvous.policies.POLICIES
ENGINE_CHOICES = ("process", "batch", "ray")  # rendezvous.lab.executor.ENGINES


def _policy_name(text: str) -> str:
    """argparse type of --policy: a policy name or an ablation nf_robust-INGREDIENT[-...]."""
    if text in POLICY_CHOICES:
        return text
    from .policies import check_policy_names

    try:
        check_policy_names([text])
    except RendezvousError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit 2): ``rendezvous COMMAND: error: ... (see --help)``."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {value}")
    return value


def _bounded_int(most: int, why: str):
    """argparse type: an integer in [1, most] (``why``: where the limit comes from)."""
    def parse(text: str) -> int:
        value = _positive_int(text)
        if value > most:
            raise argparse.ArgumentTypeError(f"must be an integer in [1, {most:,}] ({why}), "
                                             f"got {value:,}")
        return value
    return parse


def _worker_count(text: str) -> int:
    """argparse type of --workers / --jobs: [1, WORKERS_PER_CPU x the CPUs]."""
    return _bounded_int(max_workers(), f"{WORKERS_PER_CPU} x the {cpu_count()} CPUs of this "
                                       "machine")(text)


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number of seconds, got {text!r}") from None
    if not 1.0 <= value <= 86_400.0:  # rendezvous.lab.ray_engine.MAX_TIMEOUT_S
        raise argparse.ArgumentTypeError(f"must be in [1, 86400] s, got {text!r}")
    return value


def _out_path(args, default: Path, *, source: str, flag: str = "--out") -> Path:
    """``args.out`` or ``default``, refused up front when the file system cannot hold the
    name (rendezvous.limits.check_path_length)."""
    if getattr(args, "out", None):
        return check_path_length(args.out, flag)
    return check_path_length(default, flag, source=source)


def _until(text: str):
    if text in ("rendezvous", "end"):
        return text
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be 'rendezvous', 'end' or a time in s, got "
                                         f"{text!r}") from None
    if not value > 0 or value != value or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a time > 0 s, got {text!r}")
    return value


def _default_out(kind: str, name: str, backend: str | None = None) -> Path:
    """runs/KIND/NAME[-BACKEND]-TIMESTAMP, NAME (a scenario's) made a safe file name."""
    from .run.outdir import path_name

    stamp = time.strftime("%Y%m%d-%H%M%S")
    stem = name[:-5] if name.endswith(".toml") else name
    parts = [path_name(Path(stem).name if "/" in stem else stem)] + (
        [backend] if backend else []) + [stamp]
    return Path("runs") / kind / "-".join(parts)


def _add_scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="a shipped scenario name (see `rendezvous scenarios`) "
                                    "or a path to a scenario .toml file")
    p.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario field, e.g. --set gains.k_v=2 "
                        "--set robots[0].x_m=-10 (repeatable; values are TOML literals)")


def _add_engine_args(p: argparse.ArgumentParser, workers: str) -> None:
    p.add_argument("--engine", choices=ENGINE_CHOICES, default="process",
                   help="where the jobs run: 'process' (worker processes on this machine, "
                        "default), 'batch' (runs that step in lockstep as batches of worlds in "
                        "this process, on N threads; docs: Batch engine and GPU) or 'ray' "
                        "(Ray tasks on a cluster; the 'ray' extra: pip install -e '.[ray]' "
                        "in the clone)")
    p.add_argument("--address", metavar="ADDR", default=None,
                   help="with --engine ray: the cluster's head, HOST:PORT as `ray start "
                        "--head` prints it, or 'local' to start a local Ray (default: the "
                        "cluster named by RAY_ADDRESS or started here with `ray start`, "
                        f"else a local Ray with {workers} CPUs)")
    p.add_argument("--ray-timeout", type=_seconds, default=None, metavar="S",
                   help="with --engine ray: how long joining the cluster, or a cluster that "
                        "stopped answering, is waited for (default: $RENDEZVOUS_RAY_TIMEOUT_S, "
                        "else 60 s); a cluster lost while jobs run ends the command with exit "
                        "1 (a sweep keeps every finished row)")


def _cmd_scenarios(args) -> int:
    from .scenario.files import load_scenario, shipped_scenarios

    shipped = shipped_scenarios()
    for name, path in sorted(shipped.items()):
        sc = load_scenario(path)
        print(f"{name:16s} N={sc.n:<4d} {sc.topology:9s} {sc.description}")
    folder = next(iter(shipped.values())).parent
    print(f"(installed in {folder}: copy one to start your own, then `rendezvous run FILE`)")
    return 0


def _cmd_sweeps(args) -> int:
    from .lab.sweep import expand_runs, load_sweep, shipped_sweeps

    shipped = shipped_sweeps()
    for name, path in sorted(shipped.items()):
        spec = load_sweep(path)
        runs = expand_runs(spec)
        # the flip check runs the first flip_seeds seeds of each cell twice more
        flips = 2 * sum(1 for r in runs if r.seed in spec.seeds[:spec.flip_seeds])
        more = f" + {flips} flip-check runs" if flips else ""
        print(f"{name:22s} {len(runs):5d} runs{more:23s} {spec.backend:7s} {spec.description}")
    folder = next(iter(shipped.values())).parent
    print(f"(installed in {folder}: copy one to start your own, then `rendezvous sweep FILE`)")
    return 0


def _cmd_sweep(args) -> int:
    from concurrent.futures.process import BrokenProcessPool

    from .lab.summary import summarize
    from .lab.sweep import load_sweep, run_sweep

    spec = load_sweep(args.spec)
    if args.target_ci is not None or args.max_seeds is not None:
        import dataclasses

        from .lab.sweep import check_adaptive, check_count

        target, most = check_adaptive(args.target_ci if args.target_ci is not None
                                      else spec.target_ci,
                                      args.max_seeds if args.max_seeds is not None
                                      else spec.max_seeds)
        spec = dataclasses.replace(spec, target_ci=target, max_seeds=most)
        check_count(spec)  # every run the adaptive seeding may add, counted
    if args.overrides:
        import dataclasses

        bad = [o for o in args.overrides if "=" not in o]
        if bad:
            raise ScenarioError("--set", f"must be KEY=VALUE, got {bad[0]!r}")
        spec = dataclasses.replace(spec, fixed=spec.fixed + tuple(args.overrides))
    from .run.outdir import path_name

    out = _out_path(args, Path("runs") / "sweep" / path_name(spec.name),
                    source="the spec's name")
    media = Path(args.media) / path_name(spec.name) if args.media and not args.no_summary \
        else None
    if media is not None:  # a file of the user's in the way is found before anything runs
        from .lab.summary import media_slots

        check_path_length(Path(args.media) / f"{path_name(spec.name)}_distributions.png",
                          "--media")  # the longest name media_slots gives
        media_slots(media)
    report = None
    if not args.summary_only:
        try:
            report = run_sweep(spec, out=out, workers=args.workers, keep_runs=args.keep_runs,
                               progress=not args.quiet, engine=args.engine,
                               address=args.address, max_runs=args.max_runs,
                               ray_timeout_s=args.ray_timeout)
        except BrokenProcessPool as e:
            print(f"rendezvous: a sweep worker died ({e}); finished rows are kept in {out}, "
                  "rerun to go on (the unfinished runs are run again)", file=sys.stderr)
            return 1
        except ClusterLost as e:
            from .lab.sweep import read_results

            rows = len(read_results(out)) if (out / "results.jsonl").exists() else 0
            print(f"rendezvous: {e}; the sweep stopped: {rows} finished rows are kept in "
                  f"{out}; rerun the same command to go on (on this machine: --engine process)",
                  file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            from .lab.sweep import read_results

            rows = len(read_results(out)) if (out / "results.jsonl").exists() else 0
            print(f"rendezvous: sweep {spec.name} stopped; {rows} finished rows are kept in "
                  f"{out}; rerun the same command to go on", file=sys.stderr)
            raise
        print(f"sweep {spec.name}: {report.ran} runs in {report.wall_s:.1f} s wall, "
              f"{report.skipped} already done, {report.finished} of {report.total} in the table"
              + (f" ({len(report.rows)} rows in all)" if len(report.rows) != report.finished
                 else "")
              + (f", {report.retried} retried" if report.retried else ""))
    if not args.no_summary:
        path = summarize(spec, out, report=report, media_prefix=media)
        print(f"summary: {path}")
    if report is not None and report.failed:
        first = next(r for r in report.rows if r["status"] == "error")
        print(f"rendezvous: {report.failed} runs failed for a reason outside their scenario "
              f"(status error; first: {first['message']}); they are not counted in the summary; "
              "rerun the same command to retry them", file=sys.stderr)
        return 1
    return 0


def _cmd_run(args) -> int:
    from .run.loop import run
    from .scenario.files import load_scenario

    sc = load_scenario(args.scenario, overrides=args.overrides, seed=args.seed)
    out = _out_path(args, _default_out("run", sc.name, args.backend),
                    source="the scenario's name")
    try:
        res = run(sc, backend=args.backend, out=out, log_every=args.log_every,
                  progress=not args.quiet, fast_path=not args.reference, policy=args.policy)
    except SimulationError as e:
        print(f"rendezvous: fault during the run: {e}", file=sys.stderr)
        if e.run_dir is not None:
            print(f"rendezvous: what was recorded is in {e.run_dir}", file=sys.stderr)
        return 1
    except Interrupted as e:
        if e.committed is None or not args.figures:
            raise
        _interrupted(e)  # the run is whole, the figures were not drawn: still interrupted
        print(f"rendezvous: the figures were not drawn (`rendezvous figures {out}` draws "
              "them)", file=sys.stderr)
        return e.exit_code
    _say_dropped(out, res.dropped)
    if args.figures:
        from .viz.figures import make_figures

        make_figures(res.run_dir)
    print(json.dumps(res.metrics, indent=2))
    print(f"run directory: {res.run_dir}")
    return 0


def _say_dropped(out: Path, dropped) -> None:
    """Name what the previous run in ``out`` held that was drawn from it (now removed)."""
    if dropped:
        print(f"rendezvous: {out} held a previous run, now replaced; removed with it, as "
              f"drawn from it: {', '.join(dropped)}", file=sys.stderr)


def _cmd_figures(args) -> int:
    from .viz.figures import make_figures

    out = check_path_length(args.out, "--out") if args.out else None
    paths = make_figures(Path(args.run_dir), out_dir=out)
    for p in paths:
        print(p)
    return 0


def _cmd_report(args) -> int:
    from .viz.report import write_report

    page = write_report(Path(args.dir), out=Path(args.out) if args.out else None,
                        clips=args.clips, spec=args.spec, overrides=args.overrides,
                        progress=not args.quiet)
    print(f"report: {page} (open it in a browser; it fetches nothing)")
    return 0


def _cmd_compare_backends(args) -> int:
    from .lab.backends import compare_backends, format_report
    from .scenario.files import load_scenario

    sc = load_scenario(args.scenario, overrides=args.overrides, seed=args.seed)
    out = _out_path(args, _default_out("compare", sc.name), source="the scenario's name")
    report = compare_backends(sc, out=out, progress=not args.quiet)
    print(format_report(report))
    print(f"report: {out / 'report.json'}")
    return 0


def _cmd_compare(args) -> int:
    from .env.policies import check_policy_names
    from .lab.compare import HarnessConfig, compare, format_markdown

    names = check_policy_names([x.strip() for x in args.policies.split(",") if x.strip()])
    cfg = HarnessConfig(
        policies=tuple(names), episodes=args.episodes, seed=args.seed, scenario=args.scenario,
        overrides=tuple(args.overrides), time_limit_s=args.time_limit,
        random_init=not args.fixed_init, followers_behind=args.init == "behind", jobs=args.jobs,
    )
    out = _out_path(args, _default_out("compare-policies", args.scenario),
                    source="--scenario")
    try:
        res = compare(cfg, out=out, progress=not args.quiet, keep_runs=args.keep_runs,
                      engine=args.engine, address=args.address, ray_timeout_s=args.ray_timeout)
    except ClusterLost as e:
        print(f"rendezvous: {e}; the comparison stopped, nothing written to {out}; rerun the "
              "same command (on this machine: --engine process)", file=sys.stderr)
        return 1
    print(format_markdown(res.summary), end="")
    print(f"tables and figure: {out} (wall time {res.wall_time_s:.0f} s)")
    return 0


def _cmd_video(args) -> int:
    import os

    if args.gl:
        # MuJoCo reads MUJOCO_GL once, at import: set it before anything imports mujoco
        os.environ["MUJOCO_GL"] = args.gl
    from .errors import RenderError
    from .run.outdir import check_output_file
    from .viz.render import Style
    from .viz.video import check_video_options, check_video_out, parse_size, render_video

    target = Path(args.target)
    is_run = target.is_dir() and (target / "trajectory.npz").is_file()
    if target.is_dir() and not is_run:
        raise RenderError(f"{target}: not a run directory (no trajectory.npz) and not a "
                          f"scenario file")
    fault = None
    if is_run:
        given = [flag for flag, val in (("--set", args.overrides), ("--seed", args.seed),
                                        ("--backend", args.backend), ("--run-dir", args.run_dir))
                 if val]
        if given:
            raise RenderError(f"{', '.join(given)}: apply to a SCENARIO; {target} is a run "
                              f"directory, rendered as recorded")
        run_dir = target
    else:
        from .run.loop import run
        from .run.manifest import check_location, check_owned
        from .scenario.files import load_scenario

        if args.out:  # found before the run, not after it
            check_path_length(args.out, "--out")
        sc = load_scenario(args.target, overrides=args.overrides, seed=args.seed)
        backend = args.backend or "mujoco"
        run_dir = (check_path_length(args.run_dir, "--run-dir") if args.run_dir else
                   check_path_length(_default_out("run", sc.name, backend), "--run-dir",
                                     source="the scenario's name"))
        # both places are checked before the run, not after it
        check_owned(check_location(run_dir, "run", flag="--run-dir"), ("run",), flag="--run-dir")
        if args.out:
            check_output_file(check_video_out(args.out, run_dir, replaced=True).path)
        check_video_options(fps=args.fps, speed=args.speed, size=args.size,
                            cameras=args.cameras or [args.camera or "overview"],
                            out=args.out or run_dir / "video.mp4", until=args.until,
                            duration_s=sc.duration_s)
        print(f"rendezvous: running {sc.name} on {backend} into {run_dir}", file=sys.stderr)
        try:
            _say_dropped(run_dir, run(sc, backend=backend, out=run_dir,
                                      progress=not args.quiet).dropped)
        except SimulationError as e:
            fault = e
            print(f"rendezvous: fault during the run: {e}; rendering what was recorded",
                  file=sys.stderr)
        except Interrupted as e:
            if e.committed is None:
                raise
            _interrupted(e)  # the run is whole; the video was not rendered
            print(f"rendezvous: no video was rendered (`rendezvous video {run_dir}` renders "
                  "it)", file=sys.stderr)
            return e.exit_code
        print(f"run directory: {run_dir}")
    out = check_path_length(args.out, "--out") if args.out else run_dir / "video.mp4"
    check_output_file(check_video_out(out, run_dir).path)
    cameras = args.cameras if args.cameras else [args.camera or "overview"]
    try:
        res = render_video(run_dir, out, cameras=cameras,
                           size=parse_size(args.size) if args.size else None,
                           fps=args.fps, speed=args.speed, gl=args.gl, until=args.until,
                           style=Style(shadows=args.shadows), progress=not args.quiet)
    except (KeyboardInterrupt, RendezvousError) as e:
        for note in getattr(e, "__notes__", []):
            print(f"rendezvous: {note}", file=sys.stderr)
        raise
    w, h = res.size
    print(f"video: {res.path} ({res.frames} frames, {w}x{h}, {res.fps:g} fps, {res.speed:g}x "
          f"speed, rendered in {res.wall_s:.1f} s)")
    return 1 if fault is not None else 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="rendezvous",
        description="Decentralized rendezvous of nonholonomic robots (Kan et al.) on an ideal "
                    "unicycle backend and on wheeled robots in MuJoCo.",
    )
    parser.add_argument("--version", action="version", version=f"rendezvous {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                parser_class=_Parser)

    p = sub.add_parser("scenarios", help="list the shipped scenarios",
                       description="List the shipped scenarios (name, team size, topology, "
                                   "description) and the folder they are installed in.")
    p.set_defaults(func=_cmd_scenarios)

    p = sub.add_parser("sweeps", help="list the shipped sweep specs",
                       description="List the shipped sweep specs (name, runs, backend, "
                                   "description) and the folder they are installed in.")
    p.set_defaults(func=_cmd_sweeps)

    p = sub.add_parser(
        "sweep", help="run a perturbation sweep (grid or random x seeds) in parallel",
        description="Run every run of SPEC (a shipped sweep: `rendezvous sweeps` lists them and "
                    "the folder they are installed in; or a TOML path) not yet in "
                    "DIR/results.jsonl, in parallel worker processes, one row "
                    "per finished run (resumable: rerun to continue after an interruption), "
                    "then write DIR/summary.md with success-rate heatmaps and distributions.")
    p.add_argument("spec", help="a shipped sweep name (`rendezvous sweeps`: slip_vs_torque, "
                                "sensing_faults, beyond_paper, beyond_paper_ablation) or a "
                                "sweep .toml path")
    p.add_argument("--out", help="results directory (default runs/sweep/NAME)")
    p.add_argument("--workers", type=_worker_count, default=None, metavar="N",
                   help="worker processes, or threads with --engine batch (default: the CPU "
                        f"count; 1 = in this process; at most {WORKERS_PER_CPU} x the CPUs, a "
                        "warning above the CPUs); with --engine ray, the CPUs of a local Ray "
                        "it starts")
    p.add_argument("--target-ci", type=float, default=None, metavar="W",
                   help="adaptive seeding: add seeds to each cell until its 95 %% Wilson "
                        "interval is at most W wide (e.g. 0.15), widest cells first")
    p.add_argument("--max-seeds", type=int, default=None, metavar="M",
                   help="with --target-ci: at most M seeds per cell (default 64)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="an override for every run, after the spec's `set` (repeatable; part "
                        "of each run's id), e.g. --set duration_s=30 for a quick look")
    p.add_argument("--max-runs", type=_positive_int, default=None, metavar="N",
                   help="stop after N new runs (rerun to go on)")
    p.add_argument("--summary-only", action="store_true",
                   help="only (re)write the summary of DIR's table")
    p.add_argument("--no-summary", action="store_true", help="skip the summary step")
    p.add_argument("--keep-runs", action="store_true",
                   help="also keep each run directory in DIR/runs/RUN_ID (off: saves disk; "
                        "with --engine ray DIR must be a path every node can write)")
    p.add_argument("--media", metavar="FOLDER",
                   help="also copy the summary figures to FOLDER/NAME_heatmap.png and "
                        "FOLDER/NAME_distributions.png")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_engine_args(p, "--workers")
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser("run", help="run a scenario and write a run directory",
                       description="Run SCENARIO and write DIR/scenario.toml, trajectory.npz, "
                                   "metrics.json, run.json (and model.xml for MuJoCo).")
    _add_scenario_args(p)
    p.add_argument("--backend", choices=BACKEND_CHOICES, default="mujoco",
                   help="plant: 'mujoco' (wheeled robots, default) or 'kinematic' (the paper's "
                        "ideal unicycles)")
    p.add_argument("--policy", type=_policy_name, default="nf", metavar="NAME",
                   help="the controller: 'nf' (the paper's navigation-function law, default), "
                        "'consensus', 'barrier', 'random', 'ji_egerstedt', 'nf_robust', or "
                        "'nf_robust-INGREDIENT[-INGREDIENT...]' (nf_robust with those "
                        "ingredients off, e.g. nf_robust-leader_yield; rendezvous.policies)")
    p.add_argument("--out", help="run directory (default: runs/run/NAME-BACKEND-TIMESTAMP)")
    p.add_argument("--log-every", type=_positive_int, default=1, metavar="K",
                   help="record every K-th control step (default 1); a run whose recording "
                        "would not fit this machine is refused before it starts, naming the "
                        "K that fits")
    p.add_argument("--figures", action="store_true", help="also write the paper's figures")
    p.add_argument("--reference", action="store_true",
                   help="run the plain numpy reference of the control law, sensing and MuJoCo "
                        "loop instead of their compiled twins (3-4x slower for small teams; "
                        "run.json records which ran)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("figures", help="write the paper's figures for a run directory",
                       description="Write the paper's five figures of a run as PNG (dpi 150): "
                                   "trajectories.png, distances.png, graph.png, dipolar.png "
                                   "and weights.png, drawn with the run's own constants, into "
                                   "RUN_DIR/figures (or --out), replaced as a whole.")
    p.add_argument("run_dir", help="a run directory written by `rendezvous run`")
    p.add_argument("--out", help="output folder (default RUN_DIR/figures)")
    p.set_defaults(func=_cmd_figures)

    p = sub.add_parser(
        "report", help="one HTML page of a sweep or comparison: where and how it broke",
        description="Write DIR/report/index.html (or --out): the success-rate heatmaps of a "
                    "sweep (or the policies of a comparison), every cell clickable for its "
                    "runs, and for the worst failing runs of each cell a clip of a few seconds "
                    "around the first broken guarantee, made by running the run again from "
                    "its seed and overrides, and its figures. Clips are cached: a report made "
                    "again renders only new ones. The page opens from disk and fetches nothing.")
    p.add_argument("dir", help="a results folder of `rendezvous sweep` or `rendezvous compare`")
    p.add_argument("--clips", type=int, default=1, metavar="K",
                   help="clips per failing cell, the worst runs first (the earliest broken "
                        "guarantee), 0 to 100 (default 1; 0: the page only)")
    p.add_argument("--spec", help="the sweep's spec, a shipped name or a .toml path (default: "
                                  "the shipped spec DIR/sweep.json names)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="a --set override the sweep ran with (repeatable; part of its run ids)")
    p.add_argument("--out", help="the report folder (default DIR/report)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser("compare-backends",
                       help="run a scenario on both backends and compare them",
                       description="Run SCENARIO on the kinematic and the MuJoCo backend; report "
                                   "per-robot RMS path deviation and every metric side by side.")
    _add_scenario_args(p)
    p.add_argument("--out", help="output folder (default runs/compare/NAME-TIMESTAMP)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_compare_backends)

    p = sub.add_parser(
        "compare", help="compare policies on the MuJoCo robots over the same episodes",
        description="Run each policy (rendezvous.policies) for K episodes on the MuJoCo robots; "
                    "an episode is a run of the closed loop with every perturbation of the "
                    "scenario, and episode e of every policy starts from the same initial "
                    "configuration (seed e spawned from --seed). Writes episodes.csv, "
                    "summary.csv, summary.md and compare.png to --out.")
    p.add_argument("--policies", default="nf,consensus,barrier,random", metavar="A,B",
                   help="comma-separated policy names (default nf,consensus,barrier,random)")
    p.add_argument("--episodes", type=_bounded_int(MAX_JOBS, "rendezvous.limits.MAX_JOBS"),
                   default=20, metavar="K",
                   help=f"episodes per policy (default 20; at most {MAX_JOBS:,} episodes of "
                        "all policies)")
    p.add_argument("--seed", type=int, default=0, help="base seed of the episodes (default 0)")
    p.add_argument("--scenario", default="paper",
                   help="shipped scenario name or .toml path (default paper)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario field, as for `rendezvous run` (repeatable)")
    p.add_argument("--time-limit", type=float, default=None, metavar="S",
                   help="episode length in simulated s (default the scenario's duration_s)")
    p.add_argument("--fixed-init", action="store_true",
                   help="start every episode from the scenario's poses (default: random "
                        "initial configurations that satisfy Assumption 1)")
    p.add_argument("--init", choices=("anywhere", "behind"), default="anywhere",
                   help="random layouts: followers anywhere around the informed robot, or all "
                        "behind it as seen from the goal (the paper's layout)")
    p.add_argument("--jobs", type=_worker_count, default=1,
                   help="worker processes, or threads with --engine batch (default 1; at most "
                        f"{WORKERS_PER_CPU} x the CPUs, a warning above the CPUs); with "
                        "--engine ray, the CPUs of a local Ray it starts")
    p.add_argument("--keep-runs", action="store_true",
                   help="also keep each episode's run directory in OUT/runs/POLICY-EPISODE "
                        "(figures and videos work on them)")
    p.add_argument("--out", help="output folder (default runs/compare-policies/NAME-TIMESTAMP)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_engine_args(p, "--jobs")
    p.set_defaults(func=_cmd_compare)

    p = sub.add_parser(
        "video", help="render a video (MP4, or GIF) of a run directory or a scenario",
        description="Render SCENARIO|RUN_DIR to an H.264 MP4 (or a GIF when --out ends in "
                    ".gif). A run directory is replayed as recorded (no simulation: two "
                    "videos of one run are identical); a SCENARIO is run first (--backend, "
                    "default mujoco) into a run directory, then rendered. Frame k shows "
                    "simulated time k*SPEED/FPS, k = 0 .. floor(duration*FPS/SPEED)-1, up to "
                    "5 s after the team gathered (--until). "
                    "Cameras: overview (top-down, follows the team), arena (fixed, frames "
                    "start, goal and rendezvous region), tracking (oblique, follows the team), "
                    "or any camera of the model.")
    p.add_argument("target", metavar="SCENARIO|RUN_DIR",
                   help="a run directory written by `rendezvous run`, a shipped scenario name "
                        "or a scenario .toml file")
    p.add_argument("--out", metavar="FILE",
                   help="video file, .mp4 or .gif (default RUN_DIR/video.mp4)")
    cams = p.add_mutually_exclusive_group()
    cams.add_argument("--camera", metavar="NAME", help="camera (default overview)")
    cams.add_argument("--cameras", metavar="A,B", type=lambda s: [c for c in s.split(",") if c],
                      help="several cameras side by side, e.g. overview,tracking")
    p.add_argument("--size", metavar="WxH",
                   help="size of each panel in pixels (default 640x360; GIF 400x224)")
    p.add_argument("--fps", type=float, help="frames per second (default 30; GIF 10)")
    p.add_argument("--speed", type=float, metavar="X",
                   help="simulated seconds per video second (default 4; GIF 12)")
    p.add_argument("--until", type=_until, default="rendezvous", metavar="rendezvous|end|S",
                   help="where the video ends: 'rendezvous' (default: 5 s of simulated time "
                        "after the team gathered, the whole run if it never did), 'end' "
                        "(the whole run) or a simulated time in s")
    p.add_argument("--backend", choices=BACKEND_CHOICES, default=None,
                   help="plant for a SCENARIO (default mujoco)")
    p.add_argument("--seed", type=int, default=None, help="override a SCENARIO's seed")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a SCENARIO field, as for `rendezvous run` (repeatable)")
    p.add_argument("--run-dir", metavar="DIR",
                   help="where a SCENARIO's run goes (default runs/run/NAME-BACKEND-TIMESTAMP)")
    p.add_argument("--gl", choices=("egl", "osmesa"), default=None,
                   help="OpenGL backend (default: $MUJOCO_GL, else egl)")
    p.add_argument("--shadows", action="store_true", help="render shadows (slower on the CPU)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_cmd_video)
    return parser


def _interrupted(e: KeyboardInterrupt) -> int:
    if not isinstance(e, Interrupted):
        import signal

        e = Interrupted(signal.SIGINT)  # a plain KeyboardInterrupt
    if e.committed is not None:  # too late to stop it: what was asked for is complete
        status = f" (run.json: status \"{e.status}\")" if e.status else ""
        print(f"rendezvous: {e.signal_name} came as {e.committed} was being written; it was "
              f"written whole{status}", file=sys.stderr)
        return 0
    print(f"rendezvous: {e}", file=sys.stderr)
    if e.run_dir is not None:
        print(f"rendezvous: what was recorded is in {e.run_dir} (run.json: status "
              f"\"interrupted\")", file=sys.stderr)
    return e.exit_code


def main(argv: list[str] | None = None) -> int:
    import os

    # off-screen rendering unless asked otherwise, before anything imports mujoco (else
    # dm_control's import tries GLFW and warns about a missing X11 DISPLAY)
    os.environ.setdefault("MUJOCO_GL", "egl")
    parser = build_parser()
    args = parser.parse_args(argv)
    status = _main(args)
    if argv is None and _ray_abandoned():
        # the program's own exit would run Ray's core worker down against a cluster that
        # does not answer (it crashed with SIGSEGV, measured): end here, status kept
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    return status


def _ray_abandoned() -> bool:
    """Whether this process gave up a Ray connection (rendezvous.lab.ray_engine.abandon)."""
    engine = sys.modules.get("rendezvous.lab.ray_engine")
    return engine is not None and engine.abandoned()


def _main(args) -> int:
    import signal

    from .run.interrupt import clear_raised_signal, interrupt_in, raise_on_signal

    previous = None
    clear_raised_signal()
    if threading.current_thread() is threading.main_thread():  # SIGTERM ends like Ctrl-C
        previous = signal.signal(signal.SIGTERM, raise_on_signal)
    try:
        return args.func(args)
    except ClusterLost as e:  # not the input's fault: what finished is kept (exit 1)
        print(f"rendezvous: {e}", file=sys.stderr)
        return 1
    except RendezvousError as e:
        print(f"rendezvous: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        return _interrupted(e)
    except BrokenPipeError:  # `rendezvous ... | head`: the reader left; no traceback
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except Exception as e:  # after BrokenPipeError, which is one
        stop = interrupt_in(e)  # a signal inside a compiled kernel comes out as SystemError
        if stop is None:
            raise
        return _interrupted(stop)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        clear_raised_signal()  # the command is over (in-process callers go on)


if __name__ == "__main__":
    sys.exit(main())
