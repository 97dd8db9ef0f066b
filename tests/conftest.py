import hashlib
import os
from pathlib import Path

import numpy as np
import pytest

# Rendering tests use EGL (Mesa on the CPU here); must be set before mujoco is imported.
os.environ.setdefault("MUJOCO_GL", "egl")


def _kernel_cache_dir() -> Path:
    """numba's cache for this suite: a folder named by a hash of every source file of the
    package that holds compiled kernels. numba checks a kernel's cache against its own
    file only, so a kernel calling one of another file (``batch_env_step`` calls the
    sensing kernels) would keep its old machine code after an edit of the callee's file
    alone, and the suite would test the old code (docs: Development). Any edit of such a
    file gives a new folder: everything compiles anew, once."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for f in sorted((root / "rendezvous").rglob("*.py")):
        text = f.read_bytes()
        if b"njit" in text:
            h.update(f.relative_to(root).as_posix().encode() + b"\0" + text + b"\0")
    return root / ".pytest_cache" / "numba" / h.hexdigest()[:16]


# before numba is imported (it reads the variable then); subprocesses inherit it
if "NUMBA_CACHE_DIR" not in os.environ:
    os.environ["NUMBA_CACHE_DIR"] = str(_kernel_cache_dir())

# Hypothesis (tests/test_fuzz.py): `make test` runs the "rendezvous" profile, a few hundred
# examples per target from a fixed seed and no example database (the same examples every
# run, nothing written); HYPOTHESIS_PROFILE=fuzz runs many more, randomly seeded, keeping
# failures in .hypothesis/ to replay them (README, Development).
try:
    from hypothesis import settings as _hypothesis

    _hypothesis.register_profile("rendezvous", max_examples=200, derandomize=True,
                                 database=None, deadline=None, print_blob=True)
    _hypothesis.register_profile("fuzz", max_examples=20_000, derandomize=False,
                                 deadline=None, print_blob=True)
    _hypothesis.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "rendezvous"))
except ImportError:  # pragma: no cover - the test extra installs it
    pass


def owned_table(spec, out, rows=()):
    """A sweep folder rendezvous owns (its manifest and ``sweep.json``) holding ``spec``'s
    table, written by rendezvous empty, then ``rows`` appended by hand (as a sweep appends
    them; metrics an ``ok`` or ``fault`` row does not set are null). Returns the folder."""
    import json

    from rendezvous.core.diagnostics import DIAGNOSTIC_KEYS
    from rendezvous.core.metrics import METRIC_KEYS
    from rendezvous.lab.inputs import sweep_inputs
    from rendezvous.lab.sweep import check_table_spec, columns
    from rendezvous.lab.table import RESULTS_JSONL, open_sweep_folder, rewrite_table

    out = open_sweep_folder(out)
    check_table_spec(out, spec, sweep_inputs(spec.scenario, spec.backend))
    rewrite_table(out, [], columns(spec))
    with open(out / RESULTS_JSONL, "a") as f:
        for row in rows:
            if row.get("status") in ("ok", "fault"):
                row = {**dict.fromkeys((*METRIC_KEYS, *DIAGNOSTIC_KEYS)), **row}
            f.write(json.dumps(row) + "\n")
    return out


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def mujoco_paper_run(tmp_path_factory):
    """`rendezvous run paper --backend mujoco`, the full 120 s, once per session (about
    5-10 s wall here): the acceptance tests and the env's replay read the same run."""
    from rendezvous.run.loop import run
    from rendezvous.scenario import load_scenario

    return run(load_scenario("paper"), backend="mujoco", out=tmp_path_factory.mktemp("mj"))


# A CLI sweep in a child process that stops, deterministically, while its run number
# `after + 1` is in progress: `after` rows are in the table, none half-written. The
# parent then SIGKILLs it (no timing involved: the child waits on the parent).
_GATED_SWEEP = """
import pathlib, sys, time
import rendezvous.lab.sweep as sweep
from rendezvous.cli import main

after, marker = int(sys.argv[1]), pathlib.Path(sys.argv[2])
real, calls = sweep.run_one, [0]

def gated(task):
    calls[0] += 1
    if calls[0] > after:
        part = marker.with_name(marker.name + ".part")
        part.write_text(str(calls[0] - 1))
        part.replace(marker)  # atomic: the parent never reads a half-written marker
        while True:  # killed here, by the parent
            time.sleep(1.0)
    return real(task)

sweep.run_one = gated
sys.exit(main(sys.argv[3:]))
"""


def _kill_cli_sweep(spec_path, out, *, after: int, timeout_s: float = 300.0) -> None:
    """Run ``rendezvous sweep SPEC --out OUT --workers 1`` in a child process, let it
    finish ``after`` runs, SIGKILL it while the next one runs, and return.

    Raises AssertionError when the child exits or ``timeout_s`` passes first (the
    timeout only guards a broken child; it never decides the outcome).
    """
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    marker = Path(out).parent / f".{Path(out).name}.gate"
    marker.unlink(missing_ok=True)
    cmd = [sys.executable, "-c", _GATED_SWEEP, str(after), str(marker), "sweep", str(spec_path),
           "--out", str(out), "--workers", "1", "--quiet", "--no-summary"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    deadline = time.monotonic() + timeout_s
    try:
        while not marker.exists():
            if proc.poll() is not None:
                raise AssertionError(f"the sweep exited ({proc.returncode}) before run "
                                     f"{after + 1}: {proc.stderr.read().decode()[-2000:]}")
            if time.monotonic() > deadline:
                raise AssertionError(f"the sweep did not reach run {after + 1} in {timeout_s} s")
            time.sleep(0.02)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stderr.close()
    assert marker.read_text() == str(after)
    marker.unlink()


@pytest.fixture
def kill_cli_sweep():
    """``kill_cli_sweep(spec_path, out, after=k)``: a CLI sweep SIGKILLed with exactly k
    finished rows (see :func:`_kill_cli_sweep`)."""
    return _kill_cli_sweep
