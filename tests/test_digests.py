"""The guard of every restructuring: today's runs reproduce the recorded arrays bit for bit.

``tests/data/trajectory_digests.json`` holds sha256 digests (dtype, shape, bytes)
of every array of ``trajectory.npz`` for ``paper`` and ``paper-tree`` on both
backends on the default fast path (``scripts/record_digests.py --record``). A
change that alters any bit of these runs fails here; a deliberate change of
behaviour re-records them in its own commit and says why. The bits do not depend
on the CPU (``tests/test_portability.py`` checks them under emulated CPUs).

The numpy reference path (``--reference``) is CPU-dependent in its last bits, so it
is guarded by its agreement with the fast path (``REFERENCE_TOLERANCE`` of
``scripts/record_digests.py``), not by bits.
"""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("record_digests", ROOT / "scripts" /
                                              "record_digests.py")
rd = importlib.util.module_from_spec(spec)
spec.loader.exec_module(rd)
WANT = json.loads(rd.DATA.read_text())


def test_every_guard_run_is_recorded():
    assert sorted(WANT) == sorted(rd.case_name(*c) for c in rd.CASES)
    for case, table in WANT.items():
        assert {"t", "pose", "cmd", "cmd_limited", "phi", "lambda2"} <= set(table), case
        if "/mujoco/" in case:
            assert {"qpos", "torque", "wheel_speed", "slip", "contact_force",
                    "tilt"} <= set(table), case


@pytest.mark.slow
@pytest.mark.parametrize("case", rd.CASES, ids=[rd.case_name(*c) for c in rd.CASES])
def test_trajectory_digests_reproduce(case, tmp_path, request):
    if case == ("paper", "mujoco", False):  # the session's run (tests/conftest.py), same call
        got = rd.digests_of(request.getfixturevalue("mujoco_paper_run").run_dir)
    else:
        got = rd.run_case(*case, tmp_path / "run")
    want = WANT[rd.case_name(*case)]
    assert sorted(got) == sorted(want)
    differ = [k for k in want if got[k] != want[k]]
    assert not differ, f"arrays that changed: {differ}"


@pytest.mark.slow
@pytest.mark.parametrize("scenario", rd.SCENARIOS)
@pytest.mark.parametrize("backend", rd.BACKENDS)
def test_the_reference_path_follows_the_fast_path(scenario, backend, tmp_path):
    duration, tol = rd.REFERENCE_TOLERANCE[backend]
    extra = ("--set", f"duration_s={duration:g}")
    dirs = {ref: rd.run_dir_of(scenario, backend, ref, tmp_path / str(ref), extra)
            for ref in (False, True)}
    for ref, d in dirs.items():  # the two paths really ran
        assert json.loads((d / "run.json").read_text())["fast_path"] is (not ref)
    fast, ref = (np.load(dirs[r] / "trajectory.npz") for r in (False, True))
    assert sorted(fast.files) == sorted(ref.files)
    np.testing.assert_array_equal(fast["t"], ref["t"])
    assert fast["t"][-1] == pytest.approx(duration)
    gap = np.abs(fast["pose"][..., :2] - ref["pose"][..., :2]).max()
    assert gap <= tol, f"the reference path is {gap:.3g} m from the fast path (tolerance {tol})"
    # the constants of the run are the same whichever path computed the loop
    for key in ("informed", "k_v", "k_w", "edges", "body_radius", "goal"):
        np.testing.assert_array_equal(fast[key], ref[key], err_msg=key)
