#!/usr/bin/env python3
"""The main job (`make demo`): the `paper` scenario on wheeled robots in MuJoCo,
its metrics, the paper's figures and a video, all in one output directory.

    .venv/bin/python scripts/demo.py [--out DIR] [--backend mujoco|kinematic] [--no-video]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/demo", help="output directory (default runs/demo)")
    ap.add_argument("--scenario", default="paper", help="scenario name or path (default paper)")
    ap.add_argument("--backend", default="mujoco", choices=("mujoco", "kinematic"))
    ap.add_argument("--no-video", action="store_true", help="skip the MP4")
    args = ap.parse_args(argv)

    import signal

    from rendezvous.errors import RendezvousError, SimulationError
    from rendezvous.run.interrupt import raise_on_signal
    from rendezvous.run.loop import run

    signal.signal(signal.SIGTERM, raise_on_signal)  # SIGTERM ends the demo like Ctrl-C
    from rendezvous.scenario import load_scenario
    from rendezvous.viz.figures import make_figures

    out = Path(args.out)
    t0 = time.perf_counter()
    try:
        sc = load_scenario(args.scenario)
        print(f"[demo] running {sc.name!r} ({sc.n} robots, {sc.duration_s:g} s simulated) "
              f"on the {args.backend} backend ...", flush=True)
        res = run(sc, backend=args.backend, out=out, progress=True)
        t_run = time.perf_counter() - t0
        print(f"[demo] simulated in {t_run:.1f} s wall", flush=True)
        figs = make_figures(out)
        print(f"[demo] figures: {', '.join(p.name for p in figs)}", flush=True)
        video = None
        if not args.no_video:
            try:
                from rendezvous.viz.video import render_video
            except ImportError:
                print("[demo] video: not available in this build", flush=True)
            else:
                video = out / "paper.mp4"
                t1 = time.perf_counter()
                render_video(out, out=video, progress=True)
                print(f"[demo] video {video} in {time.perf_counter() - t1:.1f} s", flush=True)
    except SimulationError as e:
        print(f"[demo] fault during the run: {e}; recorded data in {e.run_dir}", file=sys.stderr)
        return 1
    except RendezvousError as e:
        print(f"[demo] error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:  # Ctrl-C, or SIGTERM (below): what was recorded is kept
        where = getattr(e, "run_dir", None)
        print(f"[demo] {e or 'interrupted'}" + (f"; recorded data in {where}" if where else ""),
              file=sys.stderr)
        return getattr(e, "exit_code", 130)
    m = res.metrics
    keys = ("converged", "time_to_rendezvous_s", "final_max_distance_to_goal_m",
            "connectivity_preserved", "max_edge_length_m", "collisions",
            "min_pair_distance_collision_phase_m", "leader_final_heading_error_rad")
    print(json.dumps({k: m[k] for k in keys}, indent=2))
    print(f"[demo] total wall time {time.perf_counter() - t0:.1f} s")
    print(f"[demo] output directory: {out.resolve()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
