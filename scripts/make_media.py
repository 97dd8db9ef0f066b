#!/usr/bin/env python3
"""Regenerate the README's media (`make media`): a short GIF of the `paper`
scenario in MuJoCo and the paper's figures, into media/, and media/MANIFEST.json.

    .venv/bin/python scripts/make_media.py [--run-dir DIR]

MANIFEST.json records what drew the media: the digests of the run's arrays (the
same digests as tests/data/trajectory_digests.json), the parameters below, a
hash of the drawing code and the sha256 of every file written;
``tests/test_media.py`` checks it against the code, so media/ that no longer
matches what `make media` would draw fails the tests. The sweep figures in media/
come from `rendezvous sweep ... --media media` (see README) and are not listed.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

ROOT = Path(__file__).resolve().parent.parent
MEDIA = ROOT / "media"
MANIFEST = MEDIA / "MANIFEST.json"
FIGURES = ("trajectories.png", "distances.png", "graph.png", "dipolar.png", "weights.png")
RUN = {"scenario": "paper", "backend": "mujoco"}
GIF = {"file": "paper.gif", "size": [400, 224], "fps": 8, "speed": 12, "until": "rendezvous"}
"""The README's GIF: the run up to 5 s after rendezvous at 12x and 8 fps (a loop of
about 9 s, small enough for a README)."""
DRAWING_CODE = {
    "figures": ("figures.py", "fields.py", "plotting.py", "style.py"),
    "video": ("video.py", "renderer.py", "hud.py", "geometry.py", "plan.py", "replay.py",
              "style.py", "gl.py"),
}
"""The modules of rendezvous/viz that draw each kind of media file."""


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def code_hash(kind: str) -> str:
    """sha256 over the drawing modules of ``kind`` (DRAWING_CODE), names included."""
    h = hashlib.sha256()
    for name in DRAWING_CODE[kind]:
        h.update(name.encode() + b"\0" + (ROOT / "rendezvous" / "viz" / name).read_bytes())
    return h.hexdigest()


def run_digests(run_dir: Path) -> dict[str, str]:
    sys.path.insert(0, str(ROOT / "scripts"))
    from record_digests import digests_of

    d = digests_of(run_dir)
    return {k: d[k] for k in ("t", "pose", "qpos")}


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
            run(load_scenario(RUN["scenario"]), backend=RUN["backend"], out=run_dir,
                progress=True)
        files = {}
        for p in make_figures(run_dir, out_dir=Path(tmp) / "figures"):
            shutil.copy(p, MEDIA / p.name)
            files[p.name] = sha256(MEDIA / p.name)
            print(MEDIA / p.name)
        gif = MEDIA / GIF["file"]
        drawn = Path(tmp) / GIF["file"]  # media/ is no output folder: the GIF is copied in
        render_video(run_dir, out=drawn, size=tuple(GIF["size"]), fps=GIF["fps"],
                     speed=GIF["speed"], until=GIF["until"], progress=True)
        shutil.copy(drawn, gif)
        files[gif.name] = sha256(gif)
        print(gif, f"{gif.stat().st_size / 1e6:.1f} MB")
        manifest = {
            "run": dict(RUN, digests=run_digests(run_dir)),
            "gif": GIF,
            "figures": list(FIGURES),
            "code": {kind: code_hash(kind) for kind in DRAWING_CODE},
            "files": files,
        }
    MANIFEST.write_text(json.dumps(manifest, indent=2) + "\n")
    print(MANIFEST)
    return 0


if __name__ == "__main__":
    sys.exit(main())
