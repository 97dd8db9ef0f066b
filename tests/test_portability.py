"""Same seed, same bits, on another CPU: the guard runs under emulated CPUs.

The digests of ``tests/data/trajectory_digests.json`` (``paper`` and
``paper-tree``, both backends, the default fast path) must come out of a process
that sees another CPU than this one, and so must those of short runs of every
other policy, of sensing faults and of a generated swarm (``EXTRA_CASES`` of
``scripts/record_digests.py``, compared with a plain process on this machine).
Each emulation runs ``scripts/record_digests.py --json --extra`` in a subprocess,
side by side with the others; two processes (:data:`NAMES`) set, between them:

* ``OPENBLAS_CORETYPE`` set to other OpenBLAS kernels than the host's (Prescott:
  SSE3, no AVX; Sandybridge: AVX without FMA): LAPACK's ``eigvalsh`` gives other
  last bits under them (the probe checks it), so lambda_2 computed by it again
  fails here;
* ``NPY_DISABLE_CPU_FEATURES`` naming every SIMD target numpy dispatches to on this
  host (AVX2 / AVX-512): numpy's vectorized loops fall back to its baseline;
* ``NUMBA_CPU_NAME=generic`` (its own cache folder): the kernels compiled for a
  generic x86-64, as a machine with other vector units would.

Each emulation first proves that it took effect (the OpenBLAS core it reports, the
numpy features it finds, numba's target), so a setting the libraries ignore cannot
pass silently. glibc's libm also picks its code by CPU (FMA or not), and MuJoCo
calls it too: the README says what that leaves out.
"""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "record_digests.py"
WANT = json.loads((ROOT / "tests" / "data" / "trajectory_digests.json").read_text())

PROBE = r"""
import ctypes, hashlib, json, os, sys
import numpy, scipy.linalg, numba
from numpy._core import _multiarray_umath as umath  # numpy >= 2
cores = set()
for line in open("/proc/self/maps"):
    path = line.split()[-1] if "/" in line else ""
    if "openblas" in os.path.basename(path):
        lib = ctypes.CDLL(path)
        for sym in ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename",
                    "openblas_get_corename64_", "openblas_get_corename"):
            fn = getattr(lib, sym, None)
            if fn is not None:
                fn.restype = ctypes.c_char_p
                cores.add(fn().decode())
                break
found = [f for f in umath.__cpu_dispatch__ if umath.__cpu_features__.get(f)]
rng = numpy.random.default_rng(7)  # what LAPACK gives for a few Laplacian-like matrices
mats = rng.random((20, 40, 40)) < 0.3
lap = numpy.where(mats | mats.transpose(0, 2, 1), -1.0, 0.0)
idx = numpy.arange(40)
lap[:, idx, idx] = 0.0
lap[:, idx, idx] = -lap.sum(axis=2)
eig = hashlib.sha256(numpy.linalg.eigvalsh(lap).tobytes()).hexdigest()
print(json.dumps({"openblas": sorted(cores), "numpy_dispatch": found, "eigvalsh": eig,
                  "numba_cpu": numba.config.CPU_NAME or "host"}))
"""


def _env(extra: dict[str, str]) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if k not in ("OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES", "NUMBA_CPU_NAME",
                        "NUMBA_CPU_FEATURES")}
    env.update(extra)
    env["PYTHONHASHSEED"] = "0"
    return env


def _probe(extra: dict[str, str]) -> dict:
    out = subprocess.run([sys.executable, "-c", PROBE], env=_env(extra), capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@functools.cache
def host() -> dict:
    """What this machine's process sees (:data:`PROBE`)."""
    return _probe({})


NAMES = ("prescott+numpy-baseline", "sandybridge+numba-generic")
"""Two processes cover the four emulations (run side by side, each is a minute of CPU):
OpenBLAS's Prescott kernels with numpy's baseline loops, and its Sandybridge kernels
with numba's generic target."""


def _emulation(name: str, tmp: Path) -> dict[str, str]:
    """The environment variables of the emulated CPU ``name``."""
    blas, other = name.split("+")
    env = {"OPENBLAS_CORETYPE": {"prescott": "Prescott", "sandybridge": "Sandybridge"}[blas]}
    if other == "numpy-baseline" and host()["numpy_dispatch"]:  # every target numpy has here
        env["NPY_DISABLE_CPU_FEATURES"] = " ".join(host()["numpy_dispatch"])
    if other == "numba-generic":
        env.update(NUMBA_CPU_NAME="generic", NUMBA_CACHE_DIR=str(tmp / "numba-generic"))
    return env


def _took_effect(name: str, extra: dict[str, str], probe: dict) -> str | None:
    """None when the emulation ``name`` changed what the process sees, else why not."""
    if "OPENBLAS_CORETYPE" in extra:
        if not probe["openblas"] or probe["openblas"] == host()["openblas"]:
            return f"OpenBLAS kept its kernels {probe['openblas']} (host {host()['openblas']})"
        if probe["eigvalsh"] == host()["eigvalsh"]:
            return "numpy.linalg.eigvalsh gives the host's bits under these kernels"
    if "NPY_DISABLE_CPU_FEATURES" in extra and probe["numpy_dispatch"]:
        return f"numpy still dispatches to {probe['numpy_dispatch']}"
    if "NUMBA_CPU_NAME" in extra and probe["numba_cpu"] != "generic":
        return f"numba compiles for {probe['numba_cpu']}"
    return None


@pytest.fixture(scope="module")
def emulated(tmp_path_factory):
    """Start every emulation at once (they run side by side); name -> (extra env, Popen,
    output file)."""
    tmp = tmp_path_factory.mktemp("portability")
    procs = {}
    for name in ("host", *NAMES):
        extra = {} if name == "host" else _emulation(name, tmp)
        out = tmp / f"{name}.json"
        log = open(tmp / f"{name}.log", "w")
        procs[name] = (extra, subprocess.Popen(
            # the host runs the extra cases only: tests/test_digests.py checks its guard runs
            [sys.executable, str(SCRIPT), "--json", str(out),
             "--only-extra" if name == "host" else "--extra"], env=_env(extra), cwd=tmp,
            stdout=log, stderr=subprocess.STDOUT), out, tmp / f"{name}.log")
    yield procs
    for _, proc, _, _ in procs.values():
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_the_host_is_described():
    assert host()["numba_cpu"] == "host"
    assert host()["openblas"], "no OpenBLAS found in numpy/scipy: the BLAS emulation cannot run"


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_the_guard_runs_give_the_recorded_bits_on_an_emulated_cpu(name, emulated):
    extra, proc, out, log = emulated[name]
    why = _took_effect(name, extra, _probe(extra))
    if why is not None:
        pytest.skip(f"{name}: the emulation does not take effect here: {why}")
    got = _result(name, emulated)
    want = {**WANT, **_result("host", emulated)}  # the recorded table, and the extra runs here
    assert set(got) == set(want)
    differ = {case: [k for k in want[case] if got[case].get(k) != want[case][k]]
              for case in want}
    differ = {case: ks for case, ks in differ.items() if ks}
    assert not differ, f"under {name} ({extra}) these arrays have other bits: {differ}"


def _result(name: str, emulated) -> dict:
    extra, proc, out, log = emulated[name]
    try:
        rc = proc.wait(timeout=540)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail(f"{name}: the guard runs took more than 540 s")
    assert rc == 0, f"{name} ({extra}) failed:\n{log.read_text()[-3000:]}"
    return json.loads(out.read_text())


NUMPY_REFERENCE = {"core/navigation.py", "core/control.py"}
"""The numpy reference of the law (``--reference``; not bit-portable, README)."""
DISPATCHED = {"exp", "exp2", "expm1", "log", "log2", "log10", "log1p", "sin", "cos", "tan",
              "arcsin", "arccos", "arctan", "arctan2", "sinh", "cosh", "tanh", "arcsinh",
              "arccosh", "arctanh", "power", "float_power", "hypot", "cbrt", "sinc",
              "logaddexp", "logaddexp2", "dot", "vdot", "inner", "matmul", "tensordot"}
"""numpy functions whose loops numpy (SIMD by CPU) or OpenBLAS (kernels by CPU) picks."""


def test_the_default_path_calls_no_cpu_dispatched_numpy_math():
    """What a run records or controls with goes through rendezvous.core.portable (or
    libm's scalar math), never through numpy's CPU-dispatched ufuncs or BLAS: this is
    what the emulations above cannot reach (AVX-512 loops on an AVX2 machine)."""
    import ast

    found = []
    pkg = ROOT / "rendezvous"
    for path in sorted(pkg.rglob("*.py")):
        rel = path.relative_to(pkg).as_posix()
        if rel.startswith("viz/") or rel in NUMPY_REFERENCE:
            continue  # pictures, and the reference path
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.BinOp) and isinstance(node.op, ast.MatMult):
                found.append(f"{rel}:{node.lineno}: @")
            elif (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                  and node.value.id == "np" and node.attr in DISPATCHED):
                found.append(f"{rel}:{node.lineno}: np.{node.attr}")
            elif (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Attribute)
                  and getattr(node.value.value, "id", None) == "np"
                  and node.value.attr == "linalg" and node.attr != "norm"):
                found.append(f"{rel}:{node.lineno}: np.linalg.{node.attr}")
    assert not found, "CPU-dependent numpy math on the default path (use " \
        "rendezvous.core.portable or math): " + ", ".join(found)
