"""Summary statistics for results tables: bootstrap confidence intervals, rates, paired ratios."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["bootstrap_ci", "rate_ci", "paired_ratio_ci"]


def bootstrap_ci(values: Sequence[float], level: float = 0.95, n_boot: int = 5000,
                 seed: int = 0, statistic: str = "mean") -> tuple[float, float, float]:
    """(statistic, low, high): percentile bootstrap interval of the mean (or median).

    NaN for an empty sample; a single value gives a zero-width interval.
    """
    x = np.asarray(values, dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return float("nan"), float("nan"), float("nan")
    f = np.mean if statistic == "mean" else np.median
    est = float(f(x))
    if x.size == 1:
        return est, est, est
    rng = np.random.default_rng(seed)
    boots = f(x[rng.integers(0, x.size, size=(n_boot, x.size))], axis=1)
    lo, hi = np.quantile(boots, [(1 - level) / 2, 1 - (1 - level) / 2])
    return est, float(lo), float(hi)


def rate_ci(successes: int, n: int, level: float = 0.95) -> tuple[float, float, float]:
    """Success rate with a Wilson score interval."""
    if n == 0:
        return float("nan"), float("nan"), float("nan")
    z = {0.9: 1.6449, 0.95: 1.96, 0.99: 2.5758}.get(level, 1.96)
    p = successes / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return p, float(max(0.0, centre - half)), float(min(1.0, centre + half))


def paired_ratio_ci(a: Sequence[float], b: Sequence[float], level: float = 0.95, n_boot: int = 5000,
                    seed: int = 0) -> tuple[float, float, float]:
    """Geometric-mean ratio a/b over paired runs (same run seed), with a bootstrap interval.

    Pairs where either value is missing (a failed run) are dropped.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    ok = np.isfinite(a) & np.isfinite(b) & (a > 0) & (b > 0)
    d = np.log(a[ok]) - np.log(b[ok])
    est, lo, hi = bootstrap_ci(d, level, n_boot, seed)
    return float(np.exp(est)), float(np.exp(lo)), float(np.exp(hi))
