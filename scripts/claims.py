#!/usr/bin/env python3
"""Measure DESIGN.md's "claims to measure" on the ideal-unicycle backend and
print the README's tables (markdown).

    .venv/bin/python scripts/claims.py [--backend kinematic|mujoco]

1. The informed robot started on each side of the dipole line (its final
   heading error), under the paper's law and the ``dipole_side`` variant.
2. The followers' final headings.
3. The smallest follower gain k_v at which connectivity still holds while the
   informed robot sprints to p* at the robots' top speed.
4. ``paper-tree``: robots that are not each other's parents are not kept apart.
5. Sample-and-hold of the stiff law near p*.
"""

from __future__ import annotations

import argparse
import copy
import sys
import time

import numpy as np

from rendezvous.run.loop import make_plant, metrics_of, simulate
from rendezvous.scenario import apply_overrides, parse_scenario, read_document


def _run(doc, backend, overrides=()):
    sc = parse_scenario(apply_overrides(doc, list(overrides)))
    rng = np.random.default_rng(sc.seed)
    tr = simulate(sc, make_plant(sc, backend, rng=rng), rng=rng)
    return sc, tr, metrics_of(sc, tr)


def _mirror(doc):
    """The team mirrored across the dipole line x = 0 (theta* = 0)."""
    d = copy.deepcopy(doc)
    for r in d["robots"]:
        r["x_m"] = -r["x_m"]
        r["theta_rad"] = float(np.pi - r.get("theta_rad", 0.0))
    return d


def _f(x, nd=3):
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    return f"{x:.{nd}f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--backend", default="kinematic", choices=("kinematic", "mujoco"))
    args = ap.parse_args(argv)
    b = args.backend
    t0 = time.perf_counter()
    base, _ = read_document("paper")
    print(f"# Claims, measured on the {b} backend (scenario `paper`, seed 0)\n")

    print("## 1-2. Final headings from each side of the dipole line\n")
    print("| start side | heading mode | converged | t_rendezvous (s) | leader heading error "
          "(rad) | largest follower heading error (rad) | follower errors (rad) |")
    print("|---|---|---|---|---|---|---|")
    for side, doc in (("x < 0 (behind p*)", base), ("x > 0 (ahead of p*)", _mirror(base))):
        for mode in ("paper", "dipole_side"):
            sc, tr, m = _run(doc, b, [f'controller.heading_mode="{mode}"'])
            th = tr.arrays["pose"][-1, :, 2]
            err = np.abs(np.angle(np.exp(1j * (th - sc.goal.theta_rad))))
            foll = ", ".join(f"{e:.2f}" for e in err[~sc.informed()])
            print(f"| {side} | {mode} | {_f(m['converged'])} | {_f(m['time_to_rendezvous_s'], 1)}"
                  f" | {_f(m['leader_final_heading_error_rad'])} | "
                  f"{_f(m['follower_final_heading_error_rad'])} | {foll} |")

    print("\n## 3. Follower gain while the informed robot sprints (k_v = 60, at v_max)\n")
    print("| follower k_v | connectivity preserved | longest initial edge (m) | collisions |"
          " converged |")
    print("|---|---|---|---|---|")
    for kv in (0.5, 1.0, 1.25, 1.5, 2.0, 3.0, 5.0, 8.0, 12.0):
        _, _, m = _run(base, b, [f"gains.k_v={kv}"])
        print(f"| {kv:g} | {_f(m['connectivity_preserved'])} | {_f(m['max_edge_length_m'])} | "
              f"{m['collisions']} | {_f(m['converged'])} |")
    lo, hi = 0.5, 3.0
    for _ in range(7):
        mid = 0.5 * (lo + hi)
        _, _, m = _run(base, b, [f"gains.k_v={mid}"])
        lo, hi = (lo, mid) if m["connectivity_preserved"] else (mid, hi)
    print(f"\nSmallest follower k_v that keeps every initial edge below R: {hi:.3f} "
          f"(bisection, +-{hi - lo:.3f}).")

    print("\n## 4. paper-tree: who keeps whom apart\n")
    tree, _ = read_document("paper-tree")
    print("| scenario | collision_scope | connectivity | min pair distance while avoidance on (m) |"
          " collisions | converged |")
    print("|---|---|---|---|---|---|")
    for name, doc, ov in (("paper", base, []), ("paper-tree", tree, []),
                          ("paper-tree", tree, ['collision_scope="sensed"'])):
        sc, _, m = _run(doc, b, ov)
        print(f"| {name} | {sc.collision_scope} | {_f(m['connectivity_preserved'])} | "
              f"{_f(m['min_pair_distance_collision_phase_m'])} | {m['collisions']} | "
              f"{_f(m['converged'])} |")

    print("\n## 5. Sample-and-hold near p* (informed robot)\n")
    print("| control period (s) | gain cap | goal deadband (m) | phi_d increases | largest "
          "increase | distance to p* at the end (m) | leader heading error (rad) |")
    print("|---|---|---|---|---|---|---|")
    for dt, cap, db in ((0.02, "false", 0.0), (0.01, "false", 0.0), (0.002, "false", 0.0),
                        (0.02, "true", 0.0), (0.02, "true", 0.002), (0.01, "true", 0.002)):
        sc, tr, m = _run(base, b, [f"timing.control_dt_s={dt}",
                                   f"controller.sampled_gain_cap={cap}",
                                   f"controller.goal_deadband_m={db}"])
        lead = int(np.flatnonzero(sc.informed())[0])
        dphi = np.diff(tr.arrays["phi"][:, lead])
        dist = float(np.linalg.norm(tr.arrays["pose"][-1, lead, :2]))
        print(f"| {dt:g} | {cap} | {db:g} | {int((dphi > 0).sum())} | {max(dphi.max(), 0):.1e} |"
              f" {dist:.1e} | {_f(m['leader_final_heading_error_rad'])} |")
    print(f"\n(wall time {time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
