"""Adaptive seeding: spend seeds where a cell's success rate is still uncertain.

With ``target_ci = W`` (and ``max_seeds = M``) in a sweep spec, or
``rendezvous sweep SPEC --target-ci W --max-seeds M``, every parameter point (a
cell) starts with the spec's ``seeds``; then, round after round, each cell whose
95 % Wilson interval (:func:`rendezvous.core.stats.wilson_interval`) is wider than
W and that has fewer than M runs gets more seeds (the next ones of
:attr:`SweepSpec.seed_universe <rendezvous.lab.sweep.SweepSpec.seed_universe>`, up
to the next size of the schedule s, 2s, 4s, ... capped at M, with s the initial
count), the widest cells first. The state is the results table itself and the
sizes are fixed, so an interrupted adaptive sweep resumes where it stopped and
ends with the same table as an uninterrupted one. A cell with an ``invalid`` row (the scenario
refuses the combination) gets no more seeds.
"""

from __future__ import annotations

from ..core.stats import interval_width

__all__ = ["cell_status", "next_size", "plan_round", "seed_major"]


def cell_status(universe, rows) -> list[dict]:
    """Per cell (in the spec's order): its runs (seed order), successes k, runs done n,
    the Wilson width, and whether it holds an invalid row."""
    res = {r["run_id"]: r for r in rows}
    cells: dict = {}
    for run in universe:
        cells.setdefault(run.values, []).append(run)
    out = []
    for values, runs in cells.items():
        done = [res[r.run_id] for r in runs if r.run_id in res]
        k = sum(bool(r.get("success")) for r in done)
        n = len(done)
        out.append({"values": values, "runs": runs, "k": k, "n": n,
                    "width": interval_width(k, n) if n else 1.0,
                    "invalid": any(r.get("status") == "invalid" for r in done)})
    return out


def next_size(n: int, *, initial: int, max_seeds: int) -> int:
    """The smallest size of the schedule initial, 2 initial, 4 initial, ... (capped at
    ``max_seeds``) above n."""
    size = max(1, initial)
    while size <= n:
        size *= 2
    return min(size, max_seeds)


def plan_round(universe, rows, *, target_ci: float, max_seeds: int, initial: int) -> list:
    """The runs of the next round (widest cells first); [] when every cell is done.

    Args:
      universe: every run adaptive seeding may do (``expand_runs(spec,
        seeds=spec.seed_universe)``), in seed order per cell.
      rows: the results table (:func:`rendezvous.lab.sweep.read_results`).
      target_ci: the interval width that stops a cell.
      max_seeds: the most runs per cell.
      initial: the initial seed count (the least a round adds to a cell).
    """
    todo = []
    status = cell_status(universe, rows)
    order = sorted(range(len(status)), key=lambda i: (-status[i]["width"], i))
    done_ids = {r["run_id"] for r in rows}
    for i in order:
        c = status[i]
        if c["invalid"] or c["n"] >= max_seeds or (c["n"] and c["width"] <= target_ci):
            continue
        want = next_size(c["n"], initial=initial, max_seeds=max_seeds)
        fresh = [r for r in c["runs"] if r.run_id not in done_ids]
        todo += fresh[: want - c["n"]]
    return todo


def seed_major(runs: list, every: list) -> list:
    """``runs`` (:class:`~rendezvous.lab.sweep.SweepRun`) ordered seed by seed: the first
    seed of every cell, then the second, ... (seeds and cells in the order of ``every``,
    the sweep's whole list), so that ``--max-runs N`` fills the grid rather than one cell."""
    seeds: dict[int, int] = {}
    cells: dict[tuple, int] = {}
    for r in every:
        seeds.setdefault(r.seed, len(seeds))
        cells.setdefault(r.values, len(cells))
    return sorted(runs, key=lambda r: (seeds[r.seed], cells[r.values]))
