"""Reapply, one at a time in a scratch copy, the wrong implementations of issue 18's
table and run the fast tests on each: every one must be caught.

    .venv/bin/python scripts/reapply_changes.py            # every change
    .venv/bin/python scripts/reapply_changes.py 3 5        # some (numbers below)
    .venv/bin/python scripts/reapply_changes.py --list

Each change is a literal replacement in one or two source files (the script checks it
applies exactly once). The tests run are the fast tier (``-m "not slow"``) of the files
that test the changed code, with ``-x`` (the first failure is enough); the output gives,
per change, caught or not, the first failing test and the wall time.
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# (what, [(file, old, new), ...], test files)
CHANGES = [
    ("follower gradient sign (navigation.py)",
     [("rendezvous/core/navigation.py",
       "        hess = np.where(empty[:, None, None], 0.0, hess)\n    return phi, grad, hess",
       "        hess = np.where(empty[:, None, None], 0.0, hess)\n    return phi, -grad, hess")],
     ["tests/test_navigation.py", "tests/test_control.py"]),
    ("each wheel clipped alone instead of the common factor (motor.py)",
     [("rendezvous/sim/motor.py",
       "    return wl * factor, wr * factor, factor",
       "    return np.clip(wl, -wmax, wmax), np.clip(wr, -wmax, wmax), factor")],
     ["tests/test_motor.py"]),
    ("theta_d_dot dropped from omega in control.py alone",
     [("rendezvous/core/control.py",
       "    omega = -k_w * err + theta_d_dot", "    omega = -k_w * err")],
     ["tests/test_control.py"]),
    ("theta_d_dot dropped in control.py and its compiled twin",
     [("rendezvous/core/control.py",
       "    omega = -k_w * err + theta_d_dot", "    omega = -k_w * err"),
      ("rendezvous/core/kernels.py",
       "        cmd[i, 1] = -k_w[i] * err + tdd", "        cmd[i, 1] = -k_w[i] * err")],
     ["tests/test_control.py"]),
    ('sweep row success = status == "ok" (guarantees ignored)',
     [("rendezvous/lab/sweep.py",
       'row["success"] = bool(row["status"] == "ok" and metrics["first_broken_guarantee"] '
       'is None)',
       'row["success"] = bool(row["status"] == "ok")')],
     ["tests/test_sweep_report.py", "tests/test_sweep.py"]),
    ("heatmap success rate inverted (the summary's cells)",
     [("rendezvous/lab/summary.py",
       'rate = float(np.mean([bool(r.get("success")) for r in rs]))',
       'rate = float(np.mean([not bool(r.get("success")) for r in rs]))')],
     ["tests/test_sweep_report.py", "tests/test_sweep.py"]),
    ("heatmap success rate inverted (the figure only)",
     [("rendezvous/lab/summary.py", "            grid[i, j] = rate\n",
       "            grid[i, j] = 1.0 - rate\n")],
     ["tests/test_sweep_report.py", "tests/test_sweep.py"]),
    ("off-by-one in max_runs",
     [("rendezvous/lab/sweep.py", "        todo = todo[:max_runs]",
       "        todo = todo[:max_runs + 1]")],
     ["tests/test_sweep_report.py", "tests/test_sweep.py"]),
    ("off-by-one in max_runs (one short)",
     [("rendezvous/lab/sweep.py", "        todo = todo[:max_runs]",
       "        todo = todo[:max_runs - 1]")],
     ["tests/test_sweep_report.py", "tests/test_sweep.py"]),
    ("env action mapped through abs() before the motor (the command)",
     [("rendezvous/env/dmc.py", "        physics.set_command(applied)",
       "        physics.set_command(np.abs(applied))")],
     ["tests/test_env_actions.py"]),
    ("env action mapped through abs() before the motor (the action)",
     [("rendezvous/env/dmc.py", "        a = np.clip(a, -1.0, 1.0)\n        if self.action_mode",
       "        a = np.abs(np.clip(a, -1.0, 1.0))\n        if self.action_mode")],
     ["tests/test_env_actions.py"]),
]


def scratch_copy() -> Path:
    dst = Path(tempfile.mkdtemp(prefix="rendezvous-reapply-"))
    keep = ("rendezvous", "tests", "models", "scripts", "pyproject.toml")
    for name in keep:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, dst / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(src, dst / name)
    return dst


def apply(copy: Path, edits) -> None:
    for rel, old, new in edits:
        path = copy / rel
        text = path.read_text()
        if text.count(old) != 1:
            raise SystemExit(f"{rel}: the change does not apply once (found {text.count(old)})")
        path.write_text(text.replace(old, new))


def run_change(k: int) -> tuple[bool, str, float]:
    what, edits, tests = CHANGES[k - 1]
    copy = scratch_copy()
    try:
        apply(copy, edits)
        t0 = time.monotonic()
        proc = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
                               "-m", "not slow", *tests], cwd=copy, capture_output=True,
                              text=True)
        wall = time.monotonic() - t0
        failed = re.findall(r"^FAILED (\S+)", proc.stdout, flags=re.M)
        return proc.returncode != 0, failed[0] if failed else proc.stdout.strip()[-200:], wall
    finally:
        shutil.rmtree(copy, ignore_errors=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("changes", nargs="*", type=int, help="numbers of --list (default: all)")
    ap.add_argument("--list", action="store_true")
    args = ap.parse_args(argv)
    if args.list:
        for k, (what, _, tests) in enumerate(CHANGES, 1):
            print(f"{k:2d}. {what}  [{', '.join(tests)}]")
        return 0
    picks = args.changes or list(range(1, len(CHANGES) + 1))
    print("| change | caught by the fast tests | first failing test | wall s |")
    print("|---|---|---|---|")
    missed = 0
    for k in picks:
        caught, first, wall = run_change(k)
        missed += not caught
        print(f"| {CHANGES[k - 1][0]} | {'yes' if caught else '**no**'} | "
              f"`{first if caught else '-'}` | {wall:.0f} |", flush=True)
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
