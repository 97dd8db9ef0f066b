"""scripts/beyond_table.py: the README's study table, counted by hand on four rows."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "beyond_table.py"


def _load():
    spec = importlib.util.spec_from_file_location("beyond_table", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _row(rid, success, converged, kept, collisions, ttr, dist, fol, lead, broke, status="ok"):
    return {"run_id": rid, "policy": "nf_robust", "init": "behind", "condition": "nominal",
            "status": status, "success": success, "converged": converged,
            "connectivity_preserved": kept, "collisions": collisions,
            "time_to_rendezvous_s": ttr, "final_max_distance_to_goal_m": dist,
            "follower_final_heading_error_rad": fol, "leader_final_heading_error_rad": lead,
            "effort_torque_sq": 2.0, "first_broken_guarantee": broke}


def test_one_cell_by_hand(tmp_path, capsys):
    rows = [_row("a", True, True, True, 0, 90.0, 0.5, 0.01, 0.001, None),
            _row("b", False, True, True, 1, 95.0, 0.4, 0.2, 0.002, "collision"),
            _row("c", False, False, False, 0, None, 3.0, 2.5, 0.3, "connectivity"),
            _row("d", False, False, True, 0, None, None, None, None, None, status="fault")]
    (tmp_path / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert _load().main([str(tmp_path)]) == 0
    out = capsys.readouterr().out
    line = out.splitlines()[2].split(" | ")
    # n = 4 (the fault counts as a failure); success 1/4, rendezvous 2/4, kept 2/4 of the
    # ok rows (c broke one), collision-free 2/4; median of 90 and 95; worst distance 3.0;
    # followers' worst over the two that gathered 0.2; leader's worst 0.3; effort 2.0
    assert line[0] == "| behind" and line[1:4] == ["nominal", "nf_robust", "4"]
    assert line[4].startswith("1/4 = 25 %") and line[5].startswith("2/4 = 50 %")
    assert line[6].startswith("2/4 = 50 %") and line[7].startswith("2/4 = 50 %")
    assert line[8].startswith("92.5 [") and line[8].endswith("(n=2)")
    assert line[9:13] == ["3.00", "0.2000", "0.3000", "2.00"]
    assert line[13] == "collision 1, connectivity 1, fault 1 |"
    assert "tipped over" not in out  # no tip-over counts: no column


def test_tip_over_column_when_the_rows_count_them(tmp_path, capsys):
    rows = [_row("a", True, True, True, 0, 90.0, 0.5, 0.01, 0.001, None),
            _row("b", False, True, True, 1, 95.0, 0.4, 0.2, 0.002, "collision"),
            _row("c", False, False, False, 0, None, 3.0, 2.5, 0.3, "connectivity")]
    rows[1]["tip_overs"], rows[2]["tip_overs"] = 2, 0  # a: written before the key
    (tmp_path / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert _load().main([str(tmp_path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].endswith("| failures: first broken | tipped over (runs) |")
    assert lines[2].endswith("| collision 1, connectivity 1 | 1/2 |")
