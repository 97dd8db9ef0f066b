"""Loop rates: whether one period is a whole multiple of another (numpy-free).

The multi-rate loop (control period = k motor periods = k m physics steps) needs
each period to be an exact whole multiple of the next; the scenario checks it
when it is loaded and the MuJoCo plant when it is built, with this one rule.
"""

from __future__ import annotations

import math

__all__ = ["RATE_TOLERANCE", "whole_multiple"]

RATE_TOLERANCE = 1e-9
"""Relative tolerance of the whole-multiple checks between the loop periods."""


def whole_multiple(value: float, base: float) -> int | None:
    """k if ``value`` = k ``base`` for a whole k >= 1 (relative tolerance
    :data:`RATE_TOLERANCE` of ``value``), else None (also for non-finite or
    non-positive input)."""
    try:
        value, base = float(value), float(base)
    except OverflowError:  # an int beyond the largest float: not finite
        return None
    if not (math.isfinite(value) and math.isfinite(base) and value > 0.0 and base > 0.0):
        return None
    k = round(value / base)
    if k < 1 or abs(k * base - value) > RATE_TOLERANCE * value:
        return None
    return int(k)
