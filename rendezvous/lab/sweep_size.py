"""How big a sweep is, counted before any run is listed (rendezvous.lab.sweep).

A grid of three parameters of 1,000 values each is 10^9 runs: listing them took more
than 60 s and 3.5 GB before anything said so. :func:`check_count` multiplies the sizes.
"""

from __future__ import annotations

import math

from ..errors import ScenarioError
from ..limits import MAX_JOBS

__all__ = ["MAX_VALUES", "check_count"]

MAX_VALUES = 10_000
"""The most values of one grid parameter (``num``, an ``int_range``)."""


def check_count(spec) -> None:
    """Refuse a sweep (a :class:`~rendezvous.lab.sweep.SweepSpec`) of more than
    :data:`~rendezvous.limits.MAX_JOBS` runs (with adaptive seeding: every run it may
    add), counted as a product of sizes before any run is listed.

    Raises:
      ScenarioError: naming ``sweep.parameters``, the sizes and the limit.
    """
    seeds = len(spec.seed_universe)
    if spec.mode == "grid":
        sizes = [len(v) for _, v in spec.parameters]
        points = math.prod(sizes)
        what = " x ".join(f"{k:,}" for k in sizes) + " values"
    else:
        points = spec.samples
        what = f"{points:,} samples"
    total = points * seeds
    if total > MAX_JOBS:
        seeds_what = f"{seeds:,} seed{'s' if seeds != 1 else ''}" + (
            " (max_seeds)" if spec.target_ci is not None else "")
        raise ScenarioError("sweep.parameters",
                            f"{what} x {seeds_what} = {total:,} runs; at most {MAX_JOBS:,} "
                            "(rendezvous.limits.MAX_JOBS)")
