"""Kinematic vs physics: one scenario on both backends, side by side.

The "kinematic vs physical gap": the ideal unicycles of the paper against
wheeled robots in MuJoCo driven through the motor drivers, same controller,
same scenario, same seed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import Interrupted, SimulationError
from ..run.loop import atomic_write_text, run
from ..run.outdir import staged_dir
from ..run.rundir import dumps_json
from ..scenario.spec import Scenario

__all__ = ["compare_backends", "format_report", "rms_path_deviation"]

BACKENDS = ("kinematic", "mujoco")


def rms_path_deviation(t_a, pose_a, t_b, pose_b) -> np.ndarray:
    """Per-robot RMS distance (m) between two recorded paths over their common times.

    Args:
      t_a, t_b: (T_a,), (T_b,) sample times, s.
      pose_a, pose_b: (T_a, N, 3), (T_b, N, 3).

    Returns:
      (N,) RMS of |p_a(t) - p_b(t)| over the samples of ``a`` within both runs,
      with ``b`` linearly interpolated at those times.
    """
    t_a = np.asarray(t_a)
    t_b = np.asarray(t_b)
    keep = t_a <= t_b[-1] + 1e-12
    ta = t_a[keep]
    pa = np.asarray(pose_a)[keep, :, :2]
    pb = np.asarray(pose_b)[..., :2]
    n = pa.shape[1]
    out = np.empty(n)
    for i in range(n):
        bx = np.interp(ta, t_b, pb[:, i, 0])
        by = np.interp(ta, t_b, pb[:, i, 1])
        out[i] = np.sqrt(np.mean((pa[:, i, 0] - bx) ** 2 + (pa[:, i, 1] - by) ** 2))
    return out


def compare_backends(scenario: Scenario, *, out: Path | str, progress: bool = False) -> dict:
    """Run ``scenario`` on both backends under ``out/<backend>`` and compare.

    Returns the report (also written to ``out/report.json``): per-robot RMS path
    deviation (m) and each metric of both runs. ``out`` is written as a whole
    (rendezvous.run.outdir): a previous comparison there is replaced once both runs
    are done; an interrupted comparison leaves it as it was.
    """
    with staged_dir(out, kind="compare-backends") as stage:
        report = _compare(scenario, stage.path, progress=progress)
    return report


def _compare(scenario: Scenario, out: Path, *, progress: bool) -> dict:
    results = {}
    faults = {}
    for b in BACKENDS:
        try:
            results[b] = run(scenario, backend=b, out=out / b, progress=progress)
        except SimulationError as e:
            faults[b] = str(e)
            results[b] = None
        except Interrupted as e:  # the comparison is abandoned: nothing of it is kept
            raise Interrupted(e.signum, time_s=e.time_s) from None
    report: dict = {"scenario": scenario.name, "robots": [r.name for r in scenario.robots],
                    "faults": faults}
    if all(results.values()):
        ta = results["kinematic"].trajectory.arrays
        tb = results["mujoco"].trajectory.arrays
        rms = rms_path_deviation(ta["t"], ta["pose"], tb["t"], tb["pose"])
        report["rms_path_deviation_m"] = dict(zip(report["robots"], rms.tolist(), strict=True))
    report["metrics"] = {b: (r.metrics if r else None) for b, r in results.items()}
    atomic_write_text(out / "report.json", dumps_json(report))
    return report


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def format_report(report: dict) -> str:
    """The report as a markdown table."""
    lines = [f"### {report['scenario']}: kinematic vs MuJoCo", ""]
    if "rms_path_deviation_m" in report:
        lines += ["| robot | RMS path deviation (m) |", "|---|---|"]
        lines += [f"| {k} | {v:.4f} |" for k, v in report["rms_path_deviation_m"].items()]
        lines.append("")
    m = report["metrics"]
    keys = next((list(v) for v in m.values() if v), [])
    lines += ["| metric | kinematic | mujoco |", "|---|---|---|"]
    for k in keys:
        row = [_fmt((m[b] or {}).get(k)) for b in BACKENDS]
        lines.append(f"| {k} | {row[0]} | {row[1]} |")
    for b, f in report.get("faults", {}).items():
        lines.append(f"\n{b}: fault: {f}")
    return "\n".join(lines)
