"""The wheel is the product: built, installed into a fresh venv, run from outside the repository.

The suite's own imports come from the editable install, which hides a module or a
data file that the wheel leaves out (``rendezvous.policies`` was left out once:
every simulation failed from the wheel). Here the wheel is built offline from the
tracked files, checked against the source tree (every module and data file), and
installed with ``--no-deps`` into a new virtual environment that sees ``.venv``'s
dependencies through a ``.pth`` file. Then, from a folder outside the repository,
the user's commands run on it: a kinematic run, a MuJoCo run, ``--policy
nf_robust``, a two-run sweep, ``figures``, ``video`` of a short run,
``rendezvous.env.load()``, and the listings of the shipped scenarios and sweeps,
which must point into the installed package. The first command compiles the
kernels for the new installation (numba's cache is kept per install location).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA_GLOBS = {"rendezvous/scenario/presets": "*.toml", "rendezvous/lab/sweeps": "*.toml",
              "models": "*.xml"}


def _source_files() -> list[str]:
    """The files of the checkout as git sees them (tracked and untracked-but-not-ignored),
    or every file but the ignored folders outside a git checkout."""
    try:
        out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"],
                             cwd=ROOT, capture_output=True, text=True, check=True, timeout=60)
        return [f for f in out.stdout.splitlines() if (ROOT / f).is_file()]
    except (OSError, subprocess.CalledProcessError):
        skip = {".venv", "runs", "build", ".git", "mutants"}
        return [str(p.relative_to(ROOT)) for p in ROOT.rglob("*")
                if p.is_file() and not skip & set(p.relative_to(ROOT).parts)
                and "__pycache__" not in p.parts]


def expected_members() -> set[str]:
    """What the wheel must carry: every module of rendezvous/, and its data files."""
    files = _source_files()
    want = {f for f in files if f.startswith("rendezvous/") and f.endswith(".py")}
    for folder, pattern in DATA_GLOBS.items():
        for f in files:
            p = Path(f)
            if str(p.parent) == folder and p.match(pattern):
                want.add(f"rendezvous/_models/{p.name}" if folder == "models" else f)
    return want


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel built offline from a copy of the checkout's files."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    for f in _source_files():
        (src / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, src / f)
    out = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-index",
                          "--no-build-isolation", "-q", "-w", str(tmp / "dist"), str(src)],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    (tmp / "build.log").write_text(out.stdout + out.stderr)
    (whl,) = (tmp / "dist").glob("*.whl")
    return whl


def test_the_wheel_builds_without_a_packaging_warning(wheel):
    """A user who builds or installs from the clone sees no setuptools warning: with
    ``include-package-data`` the data folders (``lab/sweeps``, ``scenario/presets``) were
    reported as packages "absent from the packages configuration" that "would be
    ignored", though the wheel carried their files."""
    log = (wheel.parent.parent / "build.log").read_text()
    assert "Warning" not in log and "would be ignored" not in log, log[:2000]


def test_the_wheel_carries_every_module_and_data_file(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    want = expected_members()
    assert any(n.startswith("rendezvous/policies/") for n in want)  # the one once left out
    missing = sorted(want - names)
    assert not missing, f"the wheel lacks {missing}"
    assert wheel.name.startswith("rendezvous_lab-")  # our distribution name, not the index's
    meta = next(n for n in names if n.endswith(".dist-info/METADATA"))
    text = zipfile.ZipFile(wheel).read(meta).decode()
    assert "Name: rendezvous-lab" in text


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory):
    """A fresh venv holding only the wheel (``--no-deps``), seeing .venv's dependencies
    through a .pth file; returns (bin folder, a working folder outside the repository)."""
    tmp = tmp_path_factory.mktemp("venv")
    venv = tmp / "v"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True,
                   timeout=120)
    py = venv / "bin" / "python"
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()"
                                          "['purelib'])"], capture_output=True, text=True,
                          check=True).stdout.strip()
    Path(site, "dot-venv-deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    out = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q",
                          "--no-deps", "--no-index", str(wheel)], capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    work = tmp / "work"
    work.mkdir()
    return venv / "bin", work, Path(site)


def _env(bin_dir: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"
    return env


def _sh(installed, *args, timeout=400) -> subprocess.CompletedProcess:
    bin_dir, work, _ = installed
    res = subprocess.run([str(bin_dir / args[0]), *args[1:]], cwd=work, env=_env(bin_dir),
                         capture_output=True, text=True, timeout=timeout)
    assert res.returncode == 0, f"{' '.join(args)} exited {res.returncode}:\n" \
                                f"{res.stdout[-2000:]}\n{res.stderr[-3000:]}"
    return res


@pytest.mark.slow
def test_the_installed_wheel_runs_the_users_commands(installed):
    bin_dir, work, site = installed
    where = _sh(installed, "python", "-c", "import rendezvous; print(rendezvous.__file__)")
    assert Path(where.stdout.strip()).is_relative_to(site)  # the wheel's, not the checkout's
    _sh(installed, "rendezvous", "run", "paper", "--backend", "kinematic", "--set",
        "duration_s=3", "--out", "kin", "--quiet")
    _sh(installed, "rendezvous", "run", "paper", "--set", "duration_s=1", "--out", "mj",
        "--quiet")
    _sh(installed, "rendezvous", "run", "paper", "--backend", "kinematic", "--policy",
        "nf_robust", "--set", "duration_s=3", "--out", "robust", "--quiet")
    for run in ("kin", "mj", "robust"):
        meta = json.loads((work / run / "run.json").read_text())
        assert meta["status"] == "ok" and meta["simulated_time_s"] > 0.9, run
    assert (work / "mj" / "model.xml").is_file()
    _sh(installed, "rendezvous", "figures", "kin")
    assert len(list((work / "kin" / "figures").glob("*.png"))) >= 5
    _sh(installed, "rendezvous", "video", "mj", "--out", "mj.mp4", "--size", "160x96",
        "--speed", "4")
    assert (work / "mj.mp4").stat().st_size > 1000
    _sh(installed, "rendezvous", "sweep", "slip_vs_torque", "--max-runs", "2", "--set",
        "duration_s=0.5", "--out", "sweep", "--workers", "1", "--quiet")
    rows = (work / "sweep" / "results.jsonl").read_text().splitlines()
    assert len(rows) == 2 and all(json.loads(r)["status"] == "ok" for r in rows)
    env = _sh(installed, "python", "-c",
              "import rendezvous.env as e, numpy as np; env = e.load('paper', time_limit=0.2); "
              "ts = env.reset(); n = env.action_spec().shape; ts = env.step(np.zeros(n)); "
              "print(sorted(ts.observation))")
    assert "neighbour_rel" in env.stdout
    for cmd, folder in (("scenarios", "scenario/presets"), ("sweeps", "lab/sweeps")):
        listing = _sh(installed, "rendezvous", cmd).stdout
        line = listing.strip().splitlines()[-1]
        assert f"installed in {site / 'rendezvous' / folder}" in line, listing


BARE_NAME = re.compile(r"""pip3?\s+install\s+(?:-[-\w]+(?:[ =]\S+)?\s+)*["']?"""
                       r"""rendezvous(?![-_\w./])""")
"""``pip install rendezvous``, ``pip install 'rendezvous[ray]'``, with or without options:
the package index's ``rendezvous`` is an unrelated project (version 9999.9999, the
shape of a dependency-confusion package)."""


def test_no_file_tells_anyone_to_install_the_bare_name_from_the_index():
    assert BARE_NAME.search("pip install 'rendezvous[ray]'")  # the pattern sees the old text
    assert BARE_NAME.search("python -m pip install -U rendezvous")
    assert not BARE_NAME.search("pip install -e '.[ray]'")
    assert not BARE_NAME.search("pip install 'dist/rendezvous_lab-0.1.0-py3-none-any.whl'")
    found = []
    for f in _source_files():
        try:
            text = (ROOT / f).read_text()
        except (UnicodeDecodeError, OSError):
            continue  # media
        found += [f"{f}:{text[:m.start()].count(chr(10)) + 1}: {m.group(0)}"
                  for m in BARE_NAME.finditer(text)]
    found = [x for x in found if not x.startswith("tests/test_wheel.py:")]
    assert not found, found
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert meta["name"] == "rendezvous-lab"  # checked free on the index (closing note)
