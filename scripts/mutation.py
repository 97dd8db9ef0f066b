"""Mutation testing of the core, the sweep's bookkeeping and the env's action mapping.

    .venv/bin/python scripts/mutation.py                  # every module of the scope
    .venv/bin/python scripts/mutation.py control motor    # some modules (names below)
    .venv/bin/python scripts/mutation.py --report         # the score of what has run
    .venv/bin/python scripts/mutation.py --survivors      # rerun the unexplained survivors

Runs ``mutmut run`` (mutmut 3, configured in pyproject.toml ``[tool.mutmut]``: which
files, which fast tests) on the function patterns of the scope, one module after
another, then prints the score per module over the non-equivalent mutants: killed
(a test failed, or timed out) / (all mutants - those listed as equivalent in
``scripts/mutation_equivalent.toml``, each with its reason). A survivor that is not
listed is printed: kill it with a test, or list it with the reason it cannot be
killed. ``make mutation`` runs this under ``nice -n 10``; it is not part of
``make test`` (a full pass takes a long time on 2 cores: README "Mutation testing").
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import os
import subprocess
import sys
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EQUIVALENT = ROOT / "scripts" / "mutation_equivalent.toml"

# module name -> (file, mutant-name patterns of the functions in scope)
SCOPE: dict[str, tuple[str, tuple[str, ...]]] = {
    "navigation": ("rendezvous/core/navigation.py", ("rendezvous.core.navigation.*",)),
    "control": ("rendezvous/core/control.py", ("rendezvous.core.control.*",)),
    "kinematics": ("rendezvous/core/kinematics.py", ("rendezvous.core.kinematics.*",)),
    "motor": ("rendezvous/sim/motor.py", ("rendezvous.sim.motor.*",)),
    "metrics": ("rendezvous/core/metrics.py", ("rendezvous.core.metrics.*",)),
    "diagnostics": ("rendezvous/core/diagnostics.py", ("rendezvous.core.diagnostics.*",)),
    "sweep": ("rendezvous/lab/sweep.py", ("rendezvous.lab.sweep.*",)),
    # the summary's bookkeeping; its two figures (_heatmaps, _distributions) draw the
    # same cells and columns with matplotlib and are left out
    "summary": ("rendezvous/lab/summary.py", tuple(
        f"rendezvous.lab.summary.x_{f}__mutmut_*" for f in (
            "summarize", "_cell_table", "_stats", "_values_of", "_fmt", "_short",
            "wilson_interval", "_rate_text", "_atomic_write"))),
    "env_actions": ("rendezvous/env/dmc.py", (
        "rendezvous.env.dmc.xǁRendezvousTaskǁaction_to_command__mutmut_*",
        "rendezvous.env.dmc.xǁRendezvousTaskǁcommand_to_action__mutmut_*")),
    "local_view": ("rendezvous/policies/base.py",
                   ("rendezvous.policies.base.x_local_view__mutmut_*",)),
}

SURVIVED = {0}
NO_TESTS = {5, 33}  # no selected test runs the function: counted as survived
NOT_RUN = {None, 2, 34}  # not checked yet, interrupted, skipped


def detected(code) -> bool:
    """A test failed (1), pytest stopped on an error (3), the tests timed out (24, 36,
    152, 255) or the mutant crashed the process (a negative signal number)."""
    return code not in SURVIVED | NO_TESTS | NOT_RUN


def _mutmut() -> list[str]:
    """mutmut's command line, on this interpreter (whatever its name)."""
    return [sys.executable, "-c", "import sys; from mutmut.__main__ import cli; sys.exit(cli())"]


def survivors(modules: list[str]) -> list[str]:
    """The survivors of the last runs that mutation_equivalent.toml does not explain."""
    eq = equivalent()
    out = []
    for name in modules:
        path, patterns = SCOPE[name]
        out += sorted(k for k, v in _results(path).items()
                      if v in SURVIVED | NO_TESTS and k not in eq
                      and any(fnmatch.fnmatch(k, p) for p in patterns))
    return out


def run(modules: list[str], max_children: int, *, only_survivors: bool = False
        ) -> dict[str, float]:
    walls = {}
    for name in modules:
        _, patterns = SCOPE[name]
        if only_survivors:
            patterns = tuple(survivors([name]))
            if not patterns:
                continue
        t0 = time.monotonic()
        print(f"== mutmut run: {name}", flush=True)
        subprocess.run([*_mutmut(), "run", "--max-children", str(max_children), *patterns],
                       cwd=ROOT, check=False, stdout=subprocess.DEVNULL)
        walls[name] = time.monotonic() - t0
        print(f"   {walls[name]:.0f} s wall", flush=True)
    return walls


def _results(path: str) -> dict[str, int | None]:
    meta = ROOT / "mutants" / (path + ".meta")
    if not meta.exists():
        return {}
    return json.loads(meta.read_text())["exit_code_by_key"]


def equivalent() -> dict[str, str]:
    """{mutant name: why no test can tell it from the code} (mutation_equivalent.toml)."""
    if not EQUIVALENT.exists():
        return {}
    out = {}
    for group in tomllib.loads(EQUIVALENT.read_text()).get("equivalent", []):
        for name in group["mutants"]:
            out[name] = group["reason"]
    return out


def report(modules: list[str]) -> bool:
    eq = equivalent()
    rows, survivors, stale = [], [], []
    tot = {"mutants": 0, "equivalent": 0, "killed": 0, "unchecked": 0}
    for name in modules:
        path, patterns = SCOPE[name]
        res = {k: v for k, v in _results(path).items()
               if any(fnmatch.fnmatch(k, p) for p in patterns)}
        n = len(res)
        killed = sum(detected(v) for v in res.values())
        unchecked = sum(v in NOT_RUN for v in res.values())
        equiv = [k for k, v in res.items() if k in eq and v in SURVIVED | NO_TESTS]
        stale += [k for k, v in res.items() if k in eq and detected(v)]
        survivors += sorted(k for k, v in res.items()
                            if k not in eq and v in SURVIVED | NO_TESTS)
        denom = n - len(equiv) - unchecked
        score = killed / denom if denom else float("nan")
        rows.append((name, n, len(equiv), killed, denom - killed, unchecked, score))
        tot["mutants"] += n
        tot["equivalent"] += len(equiv)
        tot["killed"] += killed
        tot["unchecked"] += unchecked
    print("| module | mutants | equivalent | killed | survived | not run | score |")
    print("|---|---|---|---|---|---|---|")
    for name, n, e, k, s, u, score in rows:
        print(f"| {name} | {n} | {e} | {k} | {s} | {u} | {100 * score:.1f} % |")
    denom = tot["mutants"] - tot["equivalent"] - tot["unchecked"]
    total = tot["killed"] / denom if denom else float("nan")
    print(f"| all | {tot['mutants']} | {tot['equivalent']} | {tot['killed']} | "
          f"{denom - tot['killed']} | {tot['unchecked']} | **{100 * total:.1f} %** |")
    kept: dict[str, int] = {}
    for name in modules:
        path, patterns = SCOPE[name]
        for k, v in _results(path).items():
            if k in eq and v in SURVIVED | NO_TESTS and any(fnmatch.fnmatch(k, p)
                                                             for p in patterns):
                kept[eq[k]] = kept.get(eq[k], 0) + 1
    if kept:
        print("\n| equivalent survivors kept | why |\n|---|---|")
        for reason, count in sorted(kept.items(), key=lambda kv: -kv[1]):
            print(f"| {count} | {reason} |")
    if survivors:
        print(f"\n{len(survivors)} survivors not listed in {EQUIVALENT.name} "
              "(`mutmut show NAME` gives the change):")
        for k in survivors:
            print("  ", k)
    if stale:
        print(f"\nlisted as equivalent but killed (remove from {EQUIVALENT.name}):")
        for k in stale:
            print("  ", k)
    return not survivors and not stale


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("modules", nargs="*", help=f"of: {', '.join(SCOPE)} (default: all)")
    ap.add_argument("--report", action="store_true", help="only print the score")
    ap.add_argument("--survivors", action="store_true",
                    help="rerun only the survivors not listed as equivalent (after new tests)")
    ap.add_argument("--max-children", type=int, default=os.cpu_count() or 2)
    args = ap.parse_args(argv)
    bad = [m for m in args.modules if m not in SCOPE]
    if bad:
        ap.error(f"unknown module {bad[0]!r}; valid: {', '.join(SCOPE)}")
    modules = args.modules or list(SCOPE)
    if not args.report:
        t0 = time.monotonic()
        run(modules, args.max_children, only_survivors=args.survivors)
        print(f"== {time.monotonic() - t0:.0f} s wall in all")
    return 0 if report(modules) else 1


if __name__ == "__main__":
    sys.exit(main())
