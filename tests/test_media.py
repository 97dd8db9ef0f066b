"""media/ still shows what `make media` draws (no simulation, no rendering).

``scripts/make_media.py`` writes media/MANIFEST.json with the digests of the run
it drew, its parameters, a hash of the drawing code and the sha256 of each file.
The run's digests are held against tests/data/trajectory_digests.json (which
``tests/test_digests.py`` holds against the code), so a change of behaviour, of the
drawing code, of the parameters or a hand-edited file makes this fail until
`make media` is run again. Before issue 12, media/trajectories.png and
distances.png showed other pairs and end positions than `make demo` drew.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MANIFEST = ROOT / "media" / "MANIFEST.json"
HINT = "media/ no longer matches the code: run `make media` and commit media/"


def _make_media():
    spec = importlib.util.spec_from_file_location("make_media", ROOT / "scripts" / "make_media.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_media_files_are_the_ones_the_manifest_lists():
    m = json.loads(MANIFEST.read_text())
    mm = _make_media()
    assert sorted(m["files"]) == sorted([*mm.FIGURES, mm.GIF["file"]]), HINT
    for name, digest in m["files"].items():
        assert hashlib.sha256((ROOT / "media" / name).read_bytes()).hexdigest() == digest, \
            f"media/{name} was changed by hand or by another script; {HINT}"


def test_media_were_drawn_by_this_code_from_this_run():
    m = json.loads(MANIFEST.read_text())
    mm = _make_media()
    assert m["gif"] == mm.GIF and m["figures"] == list(mm.FIGURES), HINT
    assert {k: v for k, v in m["run"].items() if k != "digests"} == mm.RUN, HINT
    recorded = json.loads((ROOT / "tests" / "data" / "trajectory_digests.json").read_text())
    case = recorded[f"{mm.RUN['scenario']}/{mm.RUN['backend']}/fast"]
    assert m["run"]["digests"] == {k: case[k] for k in m["run"]["digests"]}, \
        f"the run behind media/ is not the run the code makes now; {HINT}"
    for kind in mm.DRAWING_CODE:
        assert m["code"][kind] == mm.code_hash(kind), \
            f"rendezvous/viz ({kind}) changed since media/ was drawn; {HINT}"
