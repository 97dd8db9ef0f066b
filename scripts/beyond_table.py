#!/usr/bin/env python3
"""The README's "Beyond the paper" tables from a sweep's results table.

    .venv/bin/python scripts/beyond_table.py runs/sweep/beyond
    .venv/bin/python scripts/beyond_table.py runs/sweep/ablation --by policy,condition

One markdown row per cell (default: layout x condition x policy) with the outcomes the
study reports: success (every robot within the tolerance at the end, no initial edge
broken, no collision), each guarantee on its own, the median time to rendezvous with its
95 % interval, the worst final distance to p*, the worst final heading errors (followers:
over the runs that gathered), the mean effort and, for failures, which guarantee broke
first. Rates are k/n = % [95 % Wilson interval]. Rows with status other than ``ok`` are
counted as failures and listed. When the table holds tip-over counts (``tip_overs``,
rows written since the key was added), a last column gives the runs in which a robot
tipped over, k/m of the ok rows that have the count.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import defaultdict
from pathlib import Path

ORDER = {"policy": ["nf", "nf_robust", "ji_egerstedt", "barrier", "consensus"],
         "init": ["behind", "anywhere"],
         "condition": ["nominal", "slip_torque", "noise_delay", "ahead"]}


def _rank(key: str, value) -> tuple:
    order = ORDER.get(key, [])
    return (order.index(value), "") if value in order else (len(order), str(value))


def _fmt(x, spec=".3f") -> str:
    return "–" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def table(rows: list[dict], by: list[str]) -> str:
    from rendezvous.core.stats import format_rate, median_interval

    cells: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        cells[tuple(r.get(k) for k in by)].append(r)
    head = (by + ["n", "success", "rendezvous", "connectivity kept", "collision-free",
                  "time to rendezvous (s), median [95 %]", "final max distance to p* (m), worst",
                  "follower heading error (rad), worst", "leader heading error (rad), worst",
                  "effort ∫|τ|² (N² m² s), mean", "failures: first broken"])
    tips = any(r.get("tip_overs") is not None for r in rows)
    if tips:
        head.append("tipped over (runs)")
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for key in sorted(cells, key=lambda k: tuple(_rank(b, v) for b, v in zip(by, k, strict=True))):
        rs = cells[key]
        n = len(rs)
        ok = [r for r in rs if r.get("status") == "ok"]

        def rate(pred, rs=rs, n=n):
            return format_rate(sum(1 for r in rs if r.get("status") == "ok" and pred(r)), n)

        ttr = [r["time_to_rendezvous_s"] for r in ok if r.get("time_to_rendezvous_s") is not None]
        med = median_interval(ttr) if ttr else None
        med_s = (f"{med[0]:.1f} [{med[1]:.1f}, {med[2]:.1f}] (n={len(ttr)})" if med else "–")
        conv = [r for r in ok if r.get("converged")]
        fol = [r["follower_final_heading_error_rad"] for r in conv
               if r.get("follower_final_heading_error_rad") is not None]
        lead = [r["leader_final_heading_error_rad"] for r in ok
                if r.get("leader_final_heading_error_rad") is not None]
        dist = [r["final_max_distance_to_goal_m"] for r in ok
                if r.get("final_max_distance_to_goal_m") is not None]
        eff = [r["effort_torque_sq"] for r in ok if r.get("effort_torque_sq") is not None]
        broke: dict[str, int] = defaultdict(int)
        for r in rs:
            if r.get("status") != "ok":
                broke[r.get("status", "?")] += 1
            elif not r.get("success"):
                broke[r.get("first_broken_guarantee") or "?"] += 1
        broke_s = ", ".join(f"{k} {v}" for k, v in sorted(broke.items())) or "–"
        counted = [r["tip_overs"] for r in ok if r.get("tip_overs") is not None]
        tip_s = [f"{sum(1 for c in counted if c > 0)}/{len(counted)}" if counted else "–"]
        out.append("| " + " | ".join([
            *(str(v) for v in key), str(n),
            rate(lambda r: r.get("success")),
            rate(lambda r: r.get("converged")),
            rate(lambda r: r.get("connectivity_preserved")),
            rate(lambda r: r.get("collisions") == 0),
            med_s,
            _fmt(max(dist) if dist else None, ".2f"),
            _fmt(max(fol) if fol else None, ".4f"),
            _fmt(max(lead) if lead else None, ".4f"),
            _fmt(sum(eff) / len(eff) if eff else None, ".2f"),
            broke_s, *(tip_s if tips else [])]) + " |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir", help="a sweep's results directory (DIR/results.jsonl)")
    ap.add_argument("--by", default="init,condition,policy",
                    help="comma-separated row keys (default init,condition,policy)")
    ap.add_argument("--policies", default=None,
                    help="comma-separated policies to keep (default all in the table)")
    args = ap.parse_args(argv)
    path = Path(args.dir) / "results.jsonl"
    if not path.is_file():
        print(f"{path}: no such results table", file=sys.stderr)
        return 2
    last: dict[str, dict] = {}
    for line in path.read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            last[r["run_id"]] = r
    rows = list(last.values())
    if args.policies:
        keep = set(args.policies.split(","))
        rows = [r for r in rows if r.get("policy") in keep]
    print(table(rows, [b for b in args.by.split(",") if b]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
