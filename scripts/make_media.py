#!/usr/bin/env python3
"""Regenerate the README's media (`make media`): a short GIF of the `paper`
scenario in MuJoCo and the paper's figures, into media/.

    .venv/bin/python scripts/make_media.py [--run-dir DIR]

The sweep figures in media/ come from `rendezvous sweep` (see README).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

MEDIA = Path(__file__).resolve().parent.parent / "media"
FIGURES = ("trajectories.png", "distances.png", "graph.png", "dipolar.png", "weights.png")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run-dir", help="an existing MuJoCo run of `paper` (default: run it)")
    args = ap.parse_args(argv)
    from rendezvous.run.loop import run
    from rendezvous.scenario import load_scenario
    from rendezvous.viz.figures import make_figures
    from rendezvous.viz.video import render_video

    MEDIA.mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(args.run_dir) if args.run_dir else Path(tmp) / "paper"
        if not args.run_dir:
            run(load_scenario("paper"), backend="mujoco", out=run_dir, progress=True)
        for p in make_figures(run_dir, out_dir=Path(tmp) / "figures"):
            shutil.copy(p, MEDIA / p.name)
            print(MEDIA / p.name)
        # 120 s at 12x and 8 fps: a 10 s loop, small enough for a README
        render_video(run_dir, out=MEDIA / "paper.gif", size=(400, 224), fps=8, speed=12,
                     progress=True)
        print(MEDIA / "paper.gif", f"{(MEDIA / 'paper.gif').stat().st_size / 1e6:.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
