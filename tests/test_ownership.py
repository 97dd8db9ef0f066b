"""rendezvous deletes or replaces only what it can prove it wrote (issue 27).

Each writing command meets user files, symbolic links to user folders and forged
markers (``{}`` in run.json, a bare ``.lock``, a fake manifest) in its way: it exits 2
with one line naming what is in the way, and every byte of the user's is unchanged
(the whole tree is hashed before and after, following no link). Before the manifest
(measured on the code before this change): ``run --out`` deleted a thesis.tex next to
``{}`` in run.json, ``figures`` deleted through a symlinked ``RUN/figures``, a ``.lock``
made a user folder a sweep folder, ``--summary-only`` overwrote a user's summary.md, a
sweep served rows of a scenario file since edited, names from a spec escaped
``runs/sweep/``, a hand-edited row crashed the summary, and a Ctrl-C during the final
write of a complete run exited 130 saying "interrupted".
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
from pathlib import Path

import pytest
from test_failures import cli

from rendezvous.cli import main

MANIFEST = ".rendezvous-manifest.json"
QUICK = ["--backend", "kinematic", "--set", "duration_s=2", "--quiet"]
LONG = "duration_s=100000"  # a run of most of an hour: only a refusal at the start passes
TINY_SPEC = """name = "tiny"
scenario = "paper"
backend = "kinematic"
set = ["duration_s=1"]
seeds = [0]
[parameters]
"gains.k_v" = [1.0]
"gains.k_w" = [1.0]
"""


def snapshot(root: Path) -> dict:
    """Every entry under ``root``, no link followed: path -> kind and content hash."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            rel = str(p.relative_to(root))
            if p.is_symlink():
                out[rel] = ("link", os.readlink(p))
            elif p.is_dir():
                out[rel] = ("dir",)
            else:
                out[rel] = ("file", hashlib.sha256(p.read_bytes()).hexdigest())
    return out


def one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "Traceback" not in err and len(lines) == 1, err
    return lines[0]


def refused(capsys, tmp_path: Path, argv: list[str], *names: str, lock: str = "") -> str:
    """Run ``rendezvous ARGV``: exit 2, one line naming ``names``, nothing under
    ``tmp_path`` changed (but the note in the sweep folder ``lock``'s own ``.lock``)."""
    def now():
        return {k: v for k, v in snapshot(tmp_path).items() if k != f"{lock}/.lock"}

    before = now()
    rc = main(argv)
    line = one_line(capsys.readouterr().err)
    assert rc == 2, line
    for name in names:
        assert name in line, line
    assert now() == before
    return line


def user_folder(path: Path, **files: str) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    for name, text in (files or {"thesis.tex": "\\section{mine}"}).items():
        (path / name).write_text(text)
    return path


def a_run(tmp_path: Path, name: str = "r") -> Path:
    d = tmp_path / name
    assert main(["run", "paper", *QUICK, "--out", str(d)]) == 0
    return d


def forged_manifest(folder: Path, kind: str, entries: list) -> None:
    """A manifest with a valid checksum (what a careful forger writes)."""
    from rendezvous.run.manifest import write_manifest

    write_manifest(folder, kind, entries)


# ----------------------------------------------------------------------------- run


def test_run_refuses_user_files_symlinks_and_forged_markers(tmp_path, capsys):
    out = ["run", "paper", *QUICK, "--out"]
    u = user_folder(tmp_path / "u")
    (u / "run.json").write_text("{}")  # a marker proves nothing
    refused(capsys, tmp_path, [*out, str(u)], "run.json", "nothing was changed")
    (u / "run.json").unlink()
    (u / MANIFEST).write_text("{}")
    refused(capsys, tmp_path, [*out, str(u)], MANIFEST, "not a valid manifest")
    forged_manifest(u, "run", [{"path": "thesis.tex", "kind": "scenario", "size": 14,
                                "sha256": "0" * 64}])
    refused(capsys, tmp_path, [*out, str(u)], "thesis.tex", "changed since rendezvous wrote")
    r = a_run(tmp_path)
    capsys.readouterr()
    (tmp_path / "link").symlink_to(u)  # --out a link to a user folder
    refused(capsys, tmp_path, [*out, str(tmp_path / "link")], "symbolic link")
    (r / "notes.txt").write_text("my notes on this run")  # notes next to a run's files
    refused(capsys, tmp_path, [*out, str(r)], "notes.txt", "not in its manifest")
    (r / "notes.txt").unlink()
    (r / "figures").symlink_to(u)  # RUN/figures a link to the user's folder
    refused(capsys, tmp_path, [*out, str(r)], "figures", "symbolic link")
    (r / "figures").unlink()
    m = json.loads((r / MANIFEST).read_text())  # a manifest edited by hand
    m["entries"].append({"path": "notes.txt", "kind": "data", "size": 1, "sha256": "0" * 64})
    (r / MANIFEST).write_text(json.dumps(m))
    (r / "notes.txt").write_text("x")
    refused(capsys, tmp_path, [*out, str(r)], "checksum")
    (r / "notes.txt").unlink()
    r2 = a_run(tmp_path, "r2")
    capsys.readouterr()
    (r2 / "metrics.json").write_text("{}")  # a file of the run, replaced by the user
    refused(capsys, tmp_path, [*out, str(r2)], "metrics.json", "changed since")
    refused(capsys, tmp_path, [*out, str(r2 / "inner")], "inside", "rendezvous run")


def test_a_rerun_replaces_its_own_run_and_names_what_was_drawn_from_it(tmp_path, capsys):
    r = a_run(tmp_path)
    assert main(["figures", str(r)]) == 0
    capsys.readouterr()
    assert main(["run", "paper", *QUICK, "--out", str(r)]) == 0
    err = capsys.readouterr().err
    assert "figures/" in err and "removed" in err
    assert sorted(p.name for p in r.iterdir()) == [MANIFEST, "metrics.json", "run.json",
                                                   "scenario.toml", "trajectory.npz"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]


# ----------------------------------------------------------------------------- figures


def test_figures_refuses_user_files_symlinks_and_forged_markers(tmp_path, capsys,
                                                                monkeypatch):
    r = a_run(tmp_path)
    capsys.readouterr()
    u = user_folder(tmp_path / "u")
    (r / "figures").symlink_to(u)  # before: the user's files were deleted through it
    refused(capsys, tmp_path, ["figures", str(r)], "symbolic link")
    (r / "figures").unlink()
    user_folder(r / "figures", **{"trajectories.png": "mine", "notes.txt": "mine"})
    refused(capsys, tmp_path, ["figures", str(r)], "notes.txt")
    shutil.rmtree(r / "figures")
    (u / MANIFEST).write_text(json.dumps({"format": "rendezvous-manifest", "version": 1,
                                          "kind": "figures", "entries": []}))
    refused(capsys, tmp_path, ["figures", str(r), "--out", str(u)], "checksum")
    (u / MANIFEST).unlink()
    refused(capsys, tmp_path, ["figures", str(r), "--out", str(u)], "thesis.tex")
    (tmp_path / "link").symlink_to(u)
    refused(capsys, tmp_path, ["figures", str(r), "--out", str(tmp_path / "link")],
            "symbolic link")
    refused(capsys, tmp_path, ["figures", str(r), "--out", str(r / "mine")], "inside")
    refused(capsys, tmp_path, ["figures", str(r), "--out", str(r)], "holds the run")
    monkeypatch.chdir(r)
    refused(capsys, tmp_path, ["figures", ".", "--out", "."], "holds the run")
    assert main(["figures", "."]) == 0  # the run's own figures/ is its slot
    capsys.readouterr()
    monkeypatch.chdir(r / "figures")
    refused(capsys, tmp_path, ["figures", "..", "--out", "."], "current folder")
    refused(capsys, tmp_path, ["figures", "..", "--out", ".."], "holds the run")


# ----------------------------------------------------------------------------- video


def test_video_refuses_user_files_symlinks_and_forged_markers(tmp_path, capsys):
    r = a_run(tmp_path)
    capsys.readouterr()
    mine = tmp_path / "mine.mp4"
    mine.write_text("my own video")
    refused(capsys, tmp_path, ["video", str(r), "--out", str(mine)], "mine.mp4",
            "cannot prove it wrote")
    (tmp_path / MANIFEST).write_text("{}")  # a forged manifest beside it
    refused(capsys, tmp_path, ["video", str(r), "--out", str(mine)], "mine.mp4")
    (tmp_path / MANIFEST).unlink()
    (tmp_path / "link.mp4").symlink_to(mine)
    refused(capsys, tmp_path, ["video", str(r), "--out", str(tmp_path / "link.mp4")],
            "symbolic link")
    (r / "video.mp4").symlink_to(mine)  # the default, RUN/video.mp4, a link
    refused(capsys, tmp_path, ["video", str(r)], "symbolic link")
    (r / "video.mp4").unlink()
    u = user_folder(tmp_path / "u")
    refused(capsys, tmp_path, ["video", "paper", *QUICK, "--run-dir", str(u)], "thesis.tex")
    refused(capsys, tmp_path, ["video", str(r), "--out", str(r / "sub" / "v.mp4")],
            "inside the run directory")


def test_video_paths_are_never_read_as_ffmpeg_options(tmp_path, capsys, monkeypatch):
    """Before: ffmpeg said "Unrecognized option" and the note claimed a playable video."""
    from rendezvous.errors import RenderError
    from rendezvous.viz import render

    try:
        render.probe_gl()
    except RenderError as e:
        pytest.skip(f"no OpenGL context for off-screen rendering: {e}")
    r = a_run(tmp_path)
    monkeypatch.chdir(tmp_path)
    argv = ["video", "r", "--out=-y.mp4", "--size", "64x48", "--fps", "4", "--speed", "4",
            "--quiet"]
    assert main(argv) == 0, capsys.readouterr().err
    assert (tmp_path / "-y.mp4").stat().st_size > 100
    assert main(argv) == 0  # its own file: replaced
    names = {p.name for p in tmp_path.iterdir()}
    assert names == {MANIFEST, "-y.mp4", "r"}  # the folder's manifest lists the video
    assert r.is_dir()


# ----------------------------------------------------------------------------- comparisons


def test_compare_and_compare_backends_refuse_user_files_symlinks_and_forged_markers(
        tmp_path, capsys):
    u = user_folder(tmp_path / "u", **{"episodes.csv": "mine", "report.json": "{}",
                                       "thesis.tex": "mine"})
    (tmp_path / "link").symlink_to(u)
    compare = ["compare", "--policies", "nf", "--episodes", "1", "--time-limit", "1",
               "--quiet", "--out"]
    backends = ["compare-backends", "paper", "--set", "duration_s=1", "--quiet", "--out"]
    for argv in (compare, backends):
        refused(capsys, tmp_path, [*argv, str(u)], "episodes.csv")
        refused(capsys, tmp_path, [*argv, str(tmp_path / "link")], "symbolic link")
    v = user_folder(tmp_path / "v", **{"report.json": "{}"})
    forged_manifest(v, "compare-backends", [])  # valid, but report.json is not listed
    refused(capsys, tmp_path, [*backends, str(v)], "report.json", "not in its manifest")
    refused(capsys, tmp_path, [*compare, str(v)], "compare-backends")
    r = a_run(tmp_path)
    capsys.readouterr()
    refused(capsys, tmp_path, [*backends, str(r / "cmp")], "inside")


# ----------------------------------------------------------------------------- sweeps


def _spec(tmp_path: Path, text: str = TINY_SPEC, name: str = "tiny.toml") -> Path:
    p = tmp_path / "specs" / name
    p.parent.mkdir(exist_ok=True)
    p.write_text(text)
    return p


def test_sweep_refuses_user_files_symlinks_and_forged_markers(tmp_path, capsys):
    spec = str(_spec(tmp_path))
    sweep = ["sweep", spec, "--workers", "1", "--quiet", "--out"]
    u = tmp_path / "u"
    u.mkdir()
    (u / ".lock").write_text("")  # before: a .lock made the folder a sweep folder
    refused(capsys, tmp_path, [*sweep, str(u)], ".lock")
    user_folder(u, **{"results.jsonl": "", "thesis.tex": "mine"})
    refused(capsys, tmp_path, [*sweep, str(u)], ".lock")
    (tmp_path / "link").symlink_to(u)
    refused(capsys, tmp_path, [*sweep, str(tmp_path / "link")], "symbolic link")
    forged_manifest(u, "sweep", [{"path": ".lock", "kind": "lock"}])
    refused(capsys, tmp_path, [*sweep, str(u)], "results.jsonl", "not in its manifest")
    r = a_run(tmp_path)
    capsys.readouterr()
    refused(capsys, tmp_path, [*sweep, str(r)], "rendezvous run")
    refused(capsys, tmp_path, [*sweep, str(r / "s")], "inside")
    s = tmp_path / "s"
    assert main([*sweep, str(s)]) == 0
    capsys.readouterr()
    csv = (s / "results.csv").read_text()
    (s / "results.csv").write_text("mine," + csv)  # the user's edit of the table's copy
    refused(capsys, tmp_path, [*sweep, str(s)], "results.csv", "changed since")


def test_summary_only_writes_only_into_a_sweep_folder_of_its_own(tmp_path, capsys):
    spec = str(_spec(tmp_path))
    summary = ["sweep", spec, "--summary-only", "--out"]
    u = user_folder(tmp_path / "u", **{"summary.md": "# my summary"})
    refused(capsys, tmp_path, [*summary, str(u)], "summary.md")  # before: overwritten
    r = a_run(tmp_path)
    capsys.readouterr()
    refused(capsys, tmp_path, [*summary, str(r)], "rendezvous run")  # before: written into
    s = tmp_path / "s"
    assert main(["sweep", spec, "--workers", "1", "--quiet", "--out", str(s)]) == 0
    capsys.readouterr()
    assert main([*summary, str(s)]) == 0  # its own summary: rewritten
    capsys.readouterr()
    (s / "summary.md").write_text("# my notes")
    refused(capsys, tmp_path, [*summary, str(s)], "summary.md", "changed since")
    (s / "summary.md").unlink()
    media = user_folder(tmp_path / "media", **{"tiny_heatmap.png": "mine"})
    # found before anything runs: the table is unchanged too
    refused(capsys, tmp_path, ["sweep", spec, "--workers", "1", "--quiet", "--out",
                               str(tmp_path / "s2"), "--media", str(media)],
            "tiny_heatmap.png")
    assert not (tmp_path / "s2").exists()
    (media / "tiny_heatmap.png").unlink()
    assert main([*summary, str(s), "--media", str(media)]) == 0
    assert main([*summary, str(s), "--media", str(media)]) == 0  # its own copies: replaced
    assert sorted(p.name for p in media.iterdir()) == [MANIFEST, "tiny_distributions.png",
                                                       "tiny_heatmap.png"]


def test_names_from_a_spec_stay_in_their_folders(tmp_path, capsys, monkeypatch):
    """Before: a name with ../ (or an absolute one) wrote outside runs/sweep/ and the
    media folder."""
    monkeypatch.chdir(tmp_path)
    for name, safe in (("../../escaped", "escaped"), (str(tmp_path / "abs"), "tmp")):
        spec = _spec(tmp_path, TINY_SPEC.replace('name = "tiny"', f'name = "{name}"'))
        before = set(os.listdir(tmp_path))
        media = tmp_path / "media"
        assert main(["sweep", str(spec), "--workers", "1", "--quiet", "--media",
                     str(media)]) == 0
        capsys.readouterr()
        assert set(os.listdir(tmp_path)) - before <= {"runs", "media"}
        made = os.listdir(tmp_path / "runs" / "sweep")
        assert len(made) == 1 and safe in made[0] and not made[0].startswith(".")
        assert all(p.parent == media for p in media.iterdir())
        shutil.rmtree(tmp_path / "runs")
        shutil.rmtree(media)


def test_a_sweep_never_mixes_rows_of_an_edited_scenario_or_an_included_file(tmp_path,
                                                                            capsys):
    """Before: "0 runs ... already done" after my.toml was edited, and the table kept
    the old metrics. Now the sweep refuses the table (naming the file) and leaves it as
    it was; a new table holds rows of the edited content, the same as a fresh run."""
    from rendezvous.scenario import shipped_scenarios

    (tmp_path / "base.toml").write_text(shipped_scenarios()["paper"].read_text())
    scen = tmp_path / "my.toml"
    scen.write_text('include = "base.toml"\nname = "mine"\nduration_s = 5.0\n')
    spec = _spec(tmp_path, TINY_SPEC.replace('scenario = "paper"', f'scenario = "{scen}"')
                 .replace('set = ["duration_s=1"]\n', ""))

    def sweep(out: Path) -> int:
        return main(["sweep", str(spec), "--workers", "1", "--quiet", "--no-summary",
                     "--out", str(out)])

    def row(out: Path) -> dict:
        rows = [json.loads(x) for x in (out / "results.jsonl").read_text().splitlines()]
        assert len(rows) == 1
        return rows[0]

    def fresh() -> float:
        d = tmp_path / f"fresh{len(os.listdir(tmp_path))}"
        assert main(["run", str(scen), "--backend", "kinematic", "--seed", "0", "--set",
                     "gains.k_v=1.0", "--set", "gains.k_w=1.0", "--quiet", "--out",
                     str(d)]) == 0
        capsys.readouterr()
        return json.loads((d / "metrics.json").read_text())["final_max_distance_to_goal_m"]

    a = tmp_path / "a"
    assert sweep(a) == 0
    first = row(a)
    assert first["final_max_distance_to_goal_m"] == fresh()
    capsys.readouterr()
    scen.write_text(scen.read_text() + "[goal]\nx_m = -10.0\n")  # the scenario file
    table = (a / "results.jsonl").read_bytes()
    assert sweep(a) == 2
    line = one_line(capsys.readouterr().err)
    assert "my.toml changed" in line and "--out NEW_DIR" in line
    assert (a / "results.jsonl").read_bytes() == table
    b = tmp_path / "b"
    assert sweep(b) == 0
    assert row(b)["final_max_distance_to_goal_m"] == fresh()
    assert row(b)["final_max_distance_to_goal_m"] != first["final_max_distance_to_goal_m"]
    assert row(b)["run_id"] != first["run_id"]
    capsys.readouterr()
    base = tmp_path / "base.toml"  # the file it includes
    base.write_text(base.read_text().replace("y_m = 0.0", "y_m = 3.0", 1))  # the goal's y
    assert sweep(b) == 2
    assert "base.toml changed" in one_line(capsys.readouterr().err)
    c = tmp_path / "c"
    assert sweep(c) == 0
    assert row(c)["final_max_distance_to_goal_m"] == fresh()
    assert row(c)["final_max_distance_to_goal_m"] != row(b)["final_max_distance_to_goal_m"]


def test_a_row_that_does_not_fit_the_table_is_refused_with_its_line(tmp_path, capsys):
    """Before: {"run_id": ID} crashed the summary (KeyError: 'status'), and
    "success": "yes" counted as a success."""
    spec = str(_spec(tmp_path))
    s = tmp_path / "s"
    assert main(["sweep", spec, "--workers", "1", "--quiet", "--out", str(s)]) == 0
    capsys.readouterr()
    good = (s / "results.jsonl").read_text()
    row = json.loads(good)
    for bad, why in (({"run_id": row["run_id"]}, "no seed"),
                     (dict(row, success="yes"), "success must be true or false"),
                     (dict(row, status="ok", first_broken_guarantee="collision",
                           success=True), "success is true"),
                     (dict(row, max_edge_length_m="1.0"), "max_edge_length_m")):
        with open(s / "results.jsonl", "a") as f:
            f.write(json.dumps(bad) + "\n")
        for argv in (["--summary-only"], ["--workers", "1", "--quiet"]):
            line = refused(capsys, tmp_path, ["sweep", spec, "--out", str(s), *argv],
                           "line 2", why, lock="s")
            assert "results.jsonl" in line
        (s / "results.jsonl").write_text(good)


# ----------------------------------------------------------------------------- failure paths


@pytest.mark.parametrize("cwd, where", [
    ("empty", "."), ("empty", "x/.."), ("empty", ".."), ("empty", "../run/figures"),
    ("empty", "../run/x"), ("run/figures", ".."), ("run/figures", ".")])
def test_a_bad_location_is_refused_before_anything_is_simulated(tmp_path, cwd, where):
    """Before: `--out .` in an empty folder simulated the whole run, then a traceback,
    and left `./..staging-PID-*`; `--out ..` from RUN/figures replaced RUN. The run asked
    for here takes most of an hour: only a refusal at the start passes."""
    here = tmp_path / "here"
    (here / "empty").mkdir(parents=True)
    assert main(["run", "paper", *QUICK, "--out", str(here / "run")]) == 0
    assert main(["figures", str(here / "run")]) == 0
    before = snapshot(tmp_path)
    rc, _, err = cli("run", "paper", "--backend", "kinematic", "--set", LONG, "--quiet",
                     "--out", where, cwd=here / cwd)
    assert rc == 2 and where in one_line(err)
    assert snapshot(tmp_path) == before  # no staging folder, nothing else


def test_after_a_fault_the_folder_is_alone(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "paper", *QUICK, "--out", str(out)]) == 0
    assert main(["run", "paper", *QUICK, "--set", "constants.alpha=1000.0", "--out",
                 str(out)]) == 1
    assert "fault" in capsys.readouterr().err
    assert os.listdir(tmp_path) == ["run"]
    assert json.loads((out / "run.json").read_text())["status"] == "fault"


def _signal_in(monkeypatch, module, name: str, signals: int = 1) -> None:
    """Send this process SIGINT (``signals`` times) as ``module.name`` starts."""
    real = getattr(module, name)

    def wrapped(*args, **kwargs):
        for _ in range(signals):
            os.kill(os.getpid(), signal.SIGINT)
        return real(*args, **kwargs)

    monkeypatch.setattr(module, name, wrapped)


def test_a_signal_during_the_final_write_of_a_complete_run(tmp_path, capsys, monkeypatch):
    """Before: the complete run was committed with status "ok", yet the exit was 130 and
    the message said `status "interrupted"`."""
    import rendezvous.run.loop as loop

    out = tmp_path / "run"
    _signal_in(monkeypatch, loop, "write_run_files")
    assert main(["run", "paper", *QUICK, "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "written whole" in err and '"ok"' in err and '"interrupted"' not in err
    assert json.loads((out / "run.json").read_text())["status"] == "ok"
    assert os.listdir(tmp_path) == ["run"]
    # with --figures the command did not finish what it was asked: 130, and it says so
    assert main(["run", "paper", *QUICK, "--out", str(out), "--figures"]) == 130
    err = capsys.readouterr().err
    assert "written whole" in err and "figures were not drawn" in err
    assert not (out / "figures").exists() and os.listdir(tmp_path) == ["run"]
    # a second signal abandons the run at once: the folder keeps the previous run
    before = snapshot(tmp_path)
    _signal_in(monkeypatch, loop, "write_run_files", signals=2)
    assert main(["run", "paper", *QUICK, "--out", str(out)]) == 130
    capsys.readouterr()
    assert snapshot(tmp_path) == before


def test_a_signal_while_a_folder_is_swapped_in(tmp_path, capsys, monkeypatch):
    """Before: the signal was raised before the previous figures were removed, so their
    staging folder stayed in the run directory, and the exit said "interrupted"."""
    import rendezvous.run.outdir as outdir

    r = a_run(tmp_path)
    assert main(["figures", str(r)]) == 0
    capsys.readouterr()
    _signal_in(monkeypatch, outdir, "_swap_in" if not hasattr(outdir, "_exchange")
               else "_exchange")
    assert main(["figures", str(r)]) == 0
    assert "written whole" in capsys.readouterr().err
    assert sorted(os.listdir(r)) == [MANIFEST, "figures", "metrics.json", "run.json",
                                     "scenario.toml", "trajectory.npz"]
    assert len(os.listdir(r / "figures")) == 6
