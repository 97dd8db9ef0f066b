"""Statistics for reported rates and medians: intervals, never bare verdicts.

A success rate from a closed loop that is chaotic in 1-ulp differences is a
binomial proportion: it is reported with its n and a 95 % interval.

- :func:`wilson_interval`: the Wilson score interval (E. B. Wilson, "Probable
  inference, the law of succession, and statistical inference", JASA 22(158),
  1927). The default everywhere a rate is shown: it never leaves [0, 1] and
  keeps its width at 0/n and n/n.
- :func:`clopper_pearson_interval`: the exact (conservative) interval of
  Clopper and Pearson (Biometrika 26(4), 1934), from the beta quantiles.
- :func:`median_interval`: a distribution-free interval for the median from
  order statistics (the ranks whose binomial(n, 1/2) coverage is at least the
  confidence).
- :func:`format_rate`: ``"5/10 = 50 % [24, 76]"``.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["wilson_interval", "clopper_pearson_interval", "median_interval", "format_rate",
           "interval_width", "Z95"]

Z95 = 1.959963984540054
"""The standard normal quantile of 0.975 (a two-sided 95 % interval)."""


def _check_counts(k: int, n: int) -> tuple[int, int]:
    if isinstance(k, bool) or isinstance(n, bool):
        raise ValueError(f"k and n must be integers, got {k!r}, {n!r}")
    k, n = int(k), int(n)
    if n < 0 or not 0 <= k <= max(n, 0):
        raise ValueError(f"need 0 <= k <= n, got k = {k}, n = {n}")
    return k, n


def _z(confidence: float) -> float:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    if confidence == 0.95:
        return Z95
    from scipy.stats import norm

    return float(norm.ppf(0.5 + confidence / 2.0))


def wilson_interval(k: int, n: int, *, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval (lo, hi) of k successes in n trials; (0, 1) for n = 0."""
    k, n = _check_counts(k, n)
    if n == 0:
        return 0.0, 1.0
    z = _z(confidence)
    p = k / n
    z2n = z * z / n
    centre = (p + z2n / 2.0) / (1.0 + z2n)
    half = z * math.sqrt(p * (1.0 - p) / n + z2n / (4.0 * n)) / (1.0 + z2n)
    lo, hi = centre - half, centre + half
    if k == 0:
        lo = 0.0
    if k == n:
        hi = 1.0
    return max(0.0, lo), min(1.0, hi)


def clopper_pearson_interval(k: int, n: int, *, confidence: float = 0.95
                             ) -> tuple[float, float]:
    """The exact Clopper-Pearson interval (lo, hi); (0, 1) for n = 0."""
    k, n = _check_counts(k, n)
    if n == 0:
        return 0.0, 1.0
    from scipy.stats import beta

    a = 1.0 - confidence
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2.0, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1.0 - a / 2.0, k + 1, n - k))
    return lo, hi


def interval_width(k: int, n: int, *, confidence: float = 0.95) -> float:
    """hi - lo of the Wilson interval."""
    lo, hi = wilson_interval(k, n, confidence=confidence)
    return hi - lo


def median_interval(values, *, confidence: float = 0.95) -> tuple[float, float, float] | None:
    """(median, lo, hi): a distribution-free interval for the median from order statistics.

    With the sorted sample x_(1) <= ... <= x_(n), [x_(j), x_(n+1-j)] covers the
    median with probability 1 - 2 P(B <= j - 1), B ~ binomial(n, 1/2); j is the
    largest rank whose coverage is at least ``confidence``. For samples too small
    for that (n <= 5 at 95 %) the interval is the sample's range, which covers
    less; None for an empty sample. Non-finite values are dropped.
    """
    x = np.sort(np.asarray([v for v in values if v is not None and math.isfinite(v)],
                           dtype=float))
    n = len(x)
    if n == 0:
        return None
    from scipy.stats import binom

    med = float(np.median(x))
    j = 1
    for cand in range(1, n // 2 + 1):
        if 1.0 - 2.0 * float(binom.cdf(cand - 1, n, 0.5)) >= confidence:
            j = cand
        else:
            break
    return med, float(x[j - 1]), float(x[n - j])


def format_rate(k: int, n: int, *, confidence: float = 0.95) -> str:
    """``"k/n = p % [lo, hi]"`` with the Wilson interval in %, e.g. ``"5/10 = 50 % [24, 76]"``."""
    if n == 0:
        return "0/0"
    lo, hi = wilson_interval(k, n, confidence=confidence)
    return f"{k}/{n} = {100 * k / n:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}]"
