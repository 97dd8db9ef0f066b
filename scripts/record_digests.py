"""Record (or check) sha256 digests of every array of trajectory.npz for the guard runs.

The guard of every behaviour-preserving restructuring: ``paper`` and ``paper-tree``
on both backends, on the compiled fast path and on the numpy reference
(``--reference``), through the public CLI (``rendezvous run``), so the script
works whatever the package layout is.

    .venv/bin/python scripts/record_digests.py            # check against tests/data
    .venv/bin/python scripts/record_digests.py --record   # (re)write tests/data

A digest covers dtype, shape and bytes. ``tests/test_digests.py`` checks the
same table in ``make test``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "trajectory_digests.json"
CASES = [(sc, backend, ref) for sc in ("paper", "paper-tree") for backend in ("kinematic", "mujoco")
         for ref in (False, True)]


def case_name(scenario: str, backend: str, reference: bool) -> str:
    return f"{scenario}/{backend}/{'reference' if reference else 'fast'}"


def array_digest(a: np.ndarray) -> str:
    a = np.ascontiguousarray(a)
    h = hashlib.sha256()
    h.update(f"{a.dtype.str}|{a.shape}|".encode())
    h.update(a.tobytes())
    return h.hexdigest()[:32]


def digests_of(run_dir: Path) -> dict[str, str]:
    with np.load(run_dir / "trajectory.npz") as z:
        return {k: array_digest(z[k]) for k in sorted(z.files)}


def run_case(scenario: str, backend: str, reference: bool, out: Path) -> dict[str, str]:
    from rendezvous.cli import main

    argv = ["run", scenario, "--backend", backend, "--out", str(out), "--quiet"]
    if reference:
        argv.append("--reference")
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()):
        rc = main(argv)
    if rc != 0:
        raise RuntimeError(f"rendezvous {' '.join(argv)} exited {rc}")
    return digests_of(out)


def compute(cases=CASES) -> dict[str, dict[str, str]]:
    table = {}
    with tempfile.TemporaryDirectory() as tmp:
        for sc, backend, ref in cases:
            name = case_name(sc, backend, ref)
            table[name] = run_case(sc, backend, ref, Path(tmp) / name.replace("/", "-"))
    return table


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--record", action="store_true", help="write tests/data/trajectory_digests.json")
    args = p.parse_args(argv)
    table = compute()
    if args.record:
        DATA.parent.mkdir(parents=True, exist_ok=True)
        DATA.write_text(json.dumps(table, indent=1, sort_keys=True) + "\n")
        print(f"wrote {DATA} ({len(table)} runs)")
        return 0
    want = json.loads(DATA.read_text())
    bad = [(case, k) for case, d in want.items() for k, v in d.items()
           if table.get(case, {}).get(k) != v]
    missing = [(case, k) for case, d in table.items() for k in d if k not in want.get(case, {})]
    for case, k in bad:
        print(f"DIFFERS: {case} {k}")
    for case, k in missing:
        print(f"not recorded: {case} {k}")
    print("all digests reproduce" if not bad else f"{len(bad)} arrays differ")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
