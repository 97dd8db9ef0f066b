"""The guard of every restructuring: today's runs reproduce the recorded arrays bit for bit.

``tests/data/trajectory_digests.json`` holds sha256 digests (dtype, shape, bytes)
of every array of ``trajectory.npz`` for ``paper`` and ``paper-tree`` on both
backends, fast path and ``--reference``, recorded on main before the code
moved (``scripts/record_digests.py --record``). A change that alters any bit of
these runs fails here; a deliberate change of behaviour re-records them in its
own commit and says why.
"""

import importlib.util
import json
from pathlib import Path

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
        assert {"t", "pose", "cmd", "cmd_limited", "phi"} <= set(table), case
        if "/mujoco/" in case:
            assert {"qpos", "torque", "wheel_speed", "slip", "contact_force"} <= set(table), case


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
