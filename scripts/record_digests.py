"""Record (or check) sha256 digests of every array of trajectory.npz for the guard runs.

The guard of every behaviour-preserving restructuring, and of bit-portability:
``paper`` and ``paper-tree`` on both backends, on the compiled fast path (the
default), through the public CLI (``rendezvous run``), so the script works whatever
the package layout is. The same seed gives these bits on every x86-64 CPU with FMA:
``tests/test_portability.py`` runs this script under emulated CPUs (other OpenBLAS
kernels, numpy without its AVX2 / AVX-512 loops, numba's generic target) and
compares with the table.

The numpy reference path (``--reference``) is not in the table: numpy picks its
SIMD loops and OpenBLAS its kernels by CPU, so its last bits depend on the machine.
``tests/test_digests.py`` guards it by its agreement with the fast path instead
(:data:`REFERENCE_TOLERANCE`).

    .venv/bin/python scripts/record_digests.py              # check against tests/data
    .venv/bin/python scripts/record_digests.py --record     # (re)write tests/data
    .venv/bin/python scripts/record_digests.py --json F     # write what this machine gives to F
    .venv/bin/python scripts/record_digests.py --json F --extra   # and the EXTRA_CASES
    .venv/bin/python scripts/record_digests.py --json F --only-extra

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
SCENARIOS = ("paper", "paper-tree")
BACKENDS = ("kinematic", "mujoco")
CASES = [(sc, backend, False) for sc in SCENARIOS for backend in BACKENDS]
"""The recorded runs: (scenario, backend, reference) on the fast path."""

FAULTS = ("--set", "perturbations.sensing.position_noise_m=0.02",
          "--set", "perturbations.sensing.heading_noise_rad=0.03",
          "--set", "perturbations.sensing.dropout_probability=0.3",
          "--set", "perturbations.sensing.delay_steps=3")
EXTRA_CASES = {
    # nf_robust to its end: its arrival-phase ingredients (packing, alignment) start at ~75 s
    "paper/kinematic/nf_robust": ("paper", "kinematic", ("--policy", "nf_robust")),
    **{f"paper/kinematic/{pol}": ("paper", "kinematic", ("--policy", pol, "--set", "duration_s=40"))
       for pol in ("consensus", "barrier", "ji_egerstedt", "random")},
    "paper/mujoco/nf_robust": ("paper", "mujoco", ("--policy", "nf_robust", "--set",
                                                   "duration_s=20")),
    "paper/kinematic/faults": ("paper", "kinematic", ("--set", "duration_s=60", *FAULTS)),
    "paper/mujoco/faults": ("paper", "mujoco", ("--set", "duration_s=15", *FAULTS)),
    "swarm/kinematic/nf": ("swarm", "kinematic", ("--set", "swarm.n=40", "--set",
                                                  "duration_s=20")),
}
"""Runs beyond the recorded table that bit-portability covers too (every policy, sensing
faults, a generated swarm): short, and compared with this machine's own bits in the same
test (``--extra``), not recorded."""

REFERENCE_TOLERANCE = {
    # backend: (duration_s, max |xy| difference from the fast path, m)
    "kinematic": (120.0, 1e-3),
    "mujoco": (5.0, 1e-5),
}
"""How close the numpy reference path stays to the fast path (guard of ``--reference``).

The two paths agree to about 1e-13 per step (sums in another order, numpy's vector
``exp`` against libm's). Measured on the AVX2 machine of the README: kinematic
``paper`` 3.5e-5 m at worst over 120 s (the stiff arrival near p* amplifies the
last bits), ``paper-tree`` 4e-15 m; on MuJoCo contacts amplify a difference about
tenfold a second (1e-15 m at 1 s, 8e-8 m at 5 s, 3e-5 m at 10 s), so the MuJoCo
reference runs are compared over their first 5 s."""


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


def run_dir_of(scenario: str, backend: str, reference: bool, out: Path,
               extra: tuple[str, ...] = ()) -> Path:
    """Run one case with ``rendezvous run`` into ``out``; returns ``out``."""
    from rendezvous.cli import main

    argv = ["run", scenario, "--backend", backend, "--out", str(out), "--quiet", *extra]
    if reference:
        argv.append("--reference")
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()):
        rc = main(argv)
    if rc != 0:
        raise RuntimeError(f"rendezvous {' '.join(argv)} exited {rc}")
    return out


def run_case(scenario: str, backend: str, reference: bool, out: Path) -> dict[str, str]:
    return digests_of(run_dir_of(scenario, backend, reference, out))


def compute(cases=CASES) -> dict[str, dict[str, str]]:
    table = {}
    with tempfile.TemporaryDirectory() as tmp:
        for sc, backend, ref in cases:
            name = case_name(sc, backend, ref)
            table[name] = run_case(sc, backend, ref, Path(tmp) / name.replace("/", "-"))
    return table


def compute_extra() -> dict[str, dict[str, str]]:
    table = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, (sc, backend, extra) in EXTRA_CASES.items():
            out = run_dir_of(sc, backend, False, Path(tmp) / name.replace("/", "-"), extra)
            table[name] = digests_of(out)
    return table


def differences(table: dict, want: dict) -> list[tuple[str, str]]:
    """(case, array) pairs whose digest differs from ``want`` or is missing on one side."""
    out = [(case, k) for case, d in want.items() for k, v in d.items()
           if table.get(case, {}).get(k) != v]
    out += [(case, k) for case, d in table.items() for k in d if k not in want.get(case, {})]
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--record", action="store_true", help="write tests/data/trajectory_digests.json")
    p.add_argument("--json", metavar="FILE", help="write the digests this machine gives to FILE "
                   "(no check)")
    p.add_argument("--extra", action="store_true", help="with --json: add EXTRA_CASES (every "
                   "policy, sensing faults, a swarm)")
    p.add_argument("--only-extra", action="store_true", help="with --json: EXTRA_CASES only")
    args = p.parse_args(argv)
    table = {} if args.only_extra else compute()
    if args.json and (args.extra or args.only_extra):
        table.update(compute_extra())
    if args.json:
        Path(args.json).write_text(json.dumps(table, indent=1, sort_keys=True) + "\n")
        return 0
    if args.record:
        DATA.parent.mkdir(parents=True, exist_ok=True)
        DATA.write_text(json.dumps(table, indent=1, sort_keys=True) + "\n")
        print(f"wrote {DATA} ({len(table)} runs)")
        return 0
    bad = differences(table, json.loads(DATA.read_text()))
    for case, k in bad:
        print(f"DIFFERS: {case} {k}")
    print("all digests reproduce" if not bad else f"{len(bad)} arrays differ")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
