#!/usr/bin/env python3
"""Process pool vs Ray for one sweep on this machine; prints times and ratios.

    nice -n 10 .venv/bin/python scripts/bench_engines.py [--sweep slip_vs_torque]
        [--workers 2] [--order process,ray] [--max-runs N]

Runs the whole sweep (or its first ``--max-runs`` runs) once per entry of
``--order``, back to back, each into a fresh results folder, with ``--workers``
worker processes or a local Ray with ``--workers`` CPUs:

* process: the wall time of :func:`rendezvous.lab.sweep.run_sweep` (it spawns
  the pool, so the pool's start-up is in it);
* ray: Ray's start-up (``ray.init`` of a local Ray, timed on its own:
  :func:`rendezvous.lab.ray_engine.connect`), then the sweep's wall time on
  that Ray (its workers' start-up and imports are in it, as for the pool), then
  ``ray.shutdown``.

Throughput is runs per second of sweep wall time ("after start-up" for Ray);
the ratios are Ray / process (> 1: Ray is faster), without and with Ray's
start-up. The rows of every pass are checked equal (every metric per run id,
except wall_time_s). The load average of the machine (other users' jobs) is
printed before and after each pass: other load only ever adds time, and moves
the ratio when it changes between passes, so an order like
``process,ray,ray,process`` shows the drift. So does the mean wall time of one
run's closed loop inside its worker (``wall_time_s`` of the rows), which leaves
out what an engine adds around the runs.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path


def _load() -> str:
    return "/".join(f"{x:.1f}" for x in os.getloadavg())


def _rows(out: Path) -> tuple[dict, float]:
    """The rows by run id (wall_time_s aside) and the mean wall time of a run's loop, s."""
    from rendezvous.lab.sweep import read_results

    rows = read_results(out)
    walls = [r["wall_time_s"] for r in rows if r.get("wall_time_s") is not None]
    return ({r["run_id"]: {k: v for k, v in r.items() if k != "wall_time_s"} for r in rows},
            sum(walls) / max(1, len(walls)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sweep", default="slip_vs_torque")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--order", default="process,ray",
                    help="comma-separated engines, run in this order (default process,ray)")
    ap.add_argument("--max-runs", type=int, default=None)
    args = ap.parse_args(argv)
    order = [e.strip() for e in args.order.split(",") if e.strip()]
    if not order or any(e not in ("process", "ray") for e in order):
        ap.error("--order lists process and ray")

    from rendezvous.lab.sweep import expand_runs, load_sweep, run_sweep

    spec = load_sweep(args.sweep)
    n_runs = len(expand_runs(spec)) if args.max_runs is None else args.max_runs
    print(f"sweep {spec.name}: {n_runs} runs, {args.workers} workers, "
          f"{os.cpu_count()} CPUs on this machine, order {','.join(order)}")
    results = []
    tables = []
    with tempfile.TemporaryDirectory(prefix="bench_engines_") as tmp:
        for i, engine in enumerate(order):
            out = Path(tmp) / f"{i}-{engine}"
            before = _load()
            startup = shutdown = 0.0
            if engine == "ray":
                import ray

                from rendezvous.lab.ray_engine import connect

                t0 = time.perf_counter()
                connect("local", workers=args.workers)
                startup = time.perf_counter() - t0
            rep = run_sweep(spec, out=out, workers=args.workers, progress=False,
                            max_runs=args.max_runs, engine=engine)
            if engine == "ray":
                t0 = time.perf_counter()
                ray.shutdown()
                shutdown = time.perf_counter() - t0
            results.append((engine, startup, rep.wall_s, rep.ran, shutdown))
            table, per_run = _rows(out)
            tables.append(table)
            extra = f", start-up {startup:.1f} s, shutdown {shutdown:.1f} s" if engine == "ray" \
                else ""
            print(f"  {engine:8s} {rep.ran} runs in {rep.wall_s:7.1f} s "
                  f"({rep.ran / rep.wall_s:.3f} runs/s, {per_run:.1f} s per run in its "
                  f"worker){extra}; load {before} -> {_load()}", flush=True)
    same = all(t == tables[0] for t in tables[1:])
    print(f"rows identical across passes (every metric per run id, wall_time_s aside): {same}")
    proc = [r for r in results if r[0] == "process"]
    rays = [r for r in results if r[0] == "ray"]
    if proc and rays:
        p_rate = sum(r[3] for r in proc) / sum(r[2] for r in proc)
        r_rate = sum(r[3] for r in rays) / sum(r[2] for r in rays)
        r_total = sum(r[3] for r in rays) / sum(r[1] + r[2] for r in rays)
        start = sum(r[1] for r in rays) / len(rays)
        print(f"throughput ray / process, after Ray's start-up: {r_rate / p_rate:.3f}")
        print(f"throughput ray / process, with Ray's start-up:  {r_total / p_rate:.3f}")
        print(f"Ray start-up (local, {args.workers} CPUs): {start:.1f} s on average")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
