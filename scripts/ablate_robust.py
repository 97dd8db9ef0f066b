#!/usr/bin/env python3
"""What each ingredient of ``nf_robust`` buys: the episodes of ``rendezvous compare`` with
one ingredient off at a time, on MuJoCo, and a markdown table of the outcomes.

    .venv/bin/python scripts/ablate_robust.py --episodes 10 --init anywhere --jobs 2 \\
        [--without leader_yield,leader_clearance] [--time-limit 120]

Episode e starts from the same random layout as episode e of ``rendezvous compare
--seed SEED --init INIT`` (:func:`rendezvous.lab.compare.episode_scenario`), so the rows
compare with the compare table's ``nf_robust`` row. Rates: k/n = % [95 % Wilson].
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np


def _episode(job):
    from rendezvous.lab.compare import HarnessConfig, episode_scenario
    from rendezvous.policies import RobustConfig, RobustNavigationFunction
    from rendezvous.run.loop import make_plant, metrics_of, simulate

    off, seed, init, time_limit = job
    cfg = HarnessConfig(policies=("nf_robust",), episodes=1, followers_behind=init == "behind",
                        time_limit_s=time_limit)
    sc = episode_scenario(cfg, seed).for_backend("mujoco")
    rng = np.random.default_rng(sc.seed)
    plant = make_plant(sc, "mujoco", rng=rng)
    pol = RobustNavigationFunction(sc, config=RobustConfig().without(*off))
    m = metrics_of(sc, simulate(sc, plant, rng=rng, policy=pol))
    return off, seed, m


def main(argv=None) -> int:
    from rendezvous.core.stats import wilson_interval
    from rendezvous.lab.compare import episode_seeds
    from rendezvous.policies import INGREDIENTS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--init", choices=("behind", "anywhere"), default="anywhere")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--time-limit", type=float, default=None, help="default the scenario's")
    ap.add_argument("--without", default=",".join(INGREDIENTS),
                    help="comma-separated ingredients to turn off one at a time "
                         "(default all of them); the full nf_robust row is always run")
    args = ap.parse_args(argv)
    names = [n for n in args.without.split(",") if n]
    bad = [n for n in names if n not in INGREDIENTS]
    if bad:
        print(f"unknown ingredient {bad[0]!r}; valid: {', '.join(INGREDIENTS)}", file=sys.stderr)
        return 2
    variants = [()] + [(n,) for n in names]
    seeds = episode_seeds(args.seed, args.episodes)
    jobs = [(v, s, args.init, args.time_limit) for v in variants for s in seeds]
    t0 = time.time()
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        results = list(pool.map(_episode, jobs))
    print("| nf_robust | success | connectivity kept | collision-free | rendezvous "
          "| follower heading error (rad), worst of the converged | leader heading error "
          "(rad), worst |")
    print("|---|---|---|---|---|---|---|")

    def rate(k, n):
        lo, hi = wilson_interval(k, n)
        return f"{k}/{n} = {100 * k / n:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}]"

    for v in variants:
        ms = [m for off, _, m in results if off == v]
        n = len(ms)
        ok = sum(m["first_broken_guarantee"] is None for m in ms)
        conn = sum(bool(m["connectivity_preserved"]) for m in ms)
        free = sum(m["collisions"] == 0 for m in ms)
        conv = [m for m in ms if m["converged"]]
        fh = max((m["follower_final_heading_error_rad"] for m in conv), default=float("nan"))
        lh = max(m["leader_final_heading_error_rad"] for m in ms)
        label = "all on" if not v else f"without {v[0]}"
        print(f"| {label} | {rate(ok, n)} | {rate(conn, n)} | {rate(free, n)} | "
              f"{rate(len(conv), n)} | {fh:.3f} | {lh:.3f} |")
    print(f"\n{len(jobs)} episodes, init {args.init}, seed {args.seed}, "
          f"{time.time() - t0:.0f} s wall", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
