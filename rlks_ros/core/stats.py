"""Summary statistics of the results tables: bootstrap intervals, success rates, paired ratios.

Every estimate carries the number of runs or pairs it rests on, and no interval is given from
fewer than `MIN_N` (5) of them: `Estimate.low`/`high` are NaN then, and `Estimate.fmt` prints
"n/a (3 pairs)". Intervals come from `scipy.stats.bootstrap` (percentile method, a fixed seed, so
a table is reproducible) and `scipy.stats.binomtest(...).proportion_ci` (Wilson score); rank
correlations are Spearman's (`scipy.stats.rankdata`, ties at their average rank) with a
percentile bootstrap over the pairs.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats as _st

__all__ = ["MIN_N", "Estimate", "bootstrap_ci", "rate_ci", "paired_ratio_ci", "geometric_mean_ci",
           "rank_correlation_ci"]

MIN_N = 5
"""Fewest runs or pairs an interval is computed from."""


@dataclass(frozen=True)
class Estimate:
    """A point estimate, its interval (NaN when n < MIN_N), and what it rests on."""

    value: float
    low: float
    high: float
    n: int
    """Runs or pairs behind the estimate."""
    unit: str = "runs"
    """'runs' or 'pairs'."""

    @property
    def has_interval(self) -> bool:
        return math.isfinite(self.low) and math.isfinite(self.high)

    def counted(self) -> str:
        return f"{self.n} {self.unit[:-1] if self.n == 1 else self.unit}"

    def fmt(self, digits: int = 2, sign: bool = False, pct: bool = False, count: bool = True) -> str:
        """'0.87 [0.68, 1.09] (50 pairs)', 'n/a (3 pairs)' below MIN_N, '-' without data."""
        if self.n == 0 or not math.isfinite(self.value):
            return "-" if self.n == 0 else f"n/a ({self.counted()})"

        def f(v: float) -> str:
            if pct:
                return f"{v:+.0%}" if sign else f"{v:.0%}"
            return f"{v:+,.{digits}f}" if sign else f"{v:,.{digits}f}"

        tail = f" ({self.counted()})" if count else ""
        if not self.has_interval:
            return f"{f(self.value)}, interval n/a ({self.counted()})"
        return f"{f(self.value)} [{f(self.low)}, {f(self.high)}]{tail}"


def bootstrap_ci(values: Sequence[float], level: float = 0.95, n_boot: int = 5000,
                 seed: int = 0, statistic: str = "mean", unit: str = "runs") -> Estimate:
    """The mean (or median) of the finite values with a percentile bootstrap interval."""
    if statistic not in ("mean", "median"):
        raise ValueError(f"statistic = {statistic!r} is not allowed: 'mean' or 'median'")
    x = np.asarray(values, dtype=np.float64)
    x = x[np.isfinite(x)]
    nan = float("nan")
    if x.size == 0:
        return Estimate(nan, nan, nan, 0, unit)
    f = np.mean if statistic == "mean" else np.median
    est = float(f(x))
    if x.size < MIN_N:
        return Estimate(est, nan, nan, int(x.size), unit)
    if np.all(x == x[0]):  # no spread: the interval is the point
        return Estimate(est, est, est, int(x.size), unit)
    low, high = _bootstrap_interval(x.tobytes(), level, n_boot, seed, statistic)
    return Estimate(est, low, high, int(x.size), unit)


@functools.lru_cache(maxsize=16384)
def _bootstrap_interval(data: bytes, level: float, n_boot: int, seed: int,
                        statistic: str) -> tuple[float, float]:
    """`bootstrap_ci`'s interval, computed once per sample and settings (the reports ask for many
    intervals twice: a study's table and the tables that pool it)."""
    x = np.frombuffer(data, dtype=np.float64)
    f = np.mean if statistic == "mean" else np.median
    res = _st.bootstrap((x,), f, confidence_level=level, n_resamples=n_boot, method="percentile",
                        vectorized=True, random_state=np.random.default_rng(seed))
    ci = res.confidence_interval
    return float(ci.low), float(ci.high)


def rate_ci(successes: int, n: int, level: float = 0.95) -> Estimate:
    """Success rate with a Wilson score interval (`scipy.stats.binomtest`)."""
    nan = float("nan")
    if n == 0:
        return Estimate(nan, nan, nan, 0)
    p = successes / n
    if n < MIN_N:
        return Estimate(p, nan, nan, n)
    ci = _st.binomtest(int(successes), int(n)).proportion_ci(confidence_level=level, method="wilson")
    return Estimate(p, float(ci.low), float(ci.high), n)


def paired_ratio_ci(a: Sequence[float], b: Sequence[float], level: float = 0.95, n_boot: int = 5000,
                    seed: int = 0) -> Estimate:
    """Geometric-mean ratio a/b over paired runs (same run seed), with a bootstrap interval.

    Pairs where either value is missing (a failed run, NaN) or not positive are dropped; the
    estimate says how many pairs remained.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape != b.shape:
        raise ValueError(f"paired samples have {a.size} and {b.size} values")
    ok = np.isfinite(a) & np.isfinite(b) & (a > 0) & (b > 0)
    d = bootstrap_ci(np.log(a[ok]) - np.log(b[ok]), level, n_boot, seed, unit="pairs")
    return Estimate(float(np.exp(d.value)), float(np.exp(d.low)), float(np.exp(d.high)), d.n, "pairs")


def geometric_mean_ci(values: Sequence[float], level: float = 0.95, n_boot: int = 5000, seed: int = 0,
                      unit: str = "pairs") -> Estimate:
    """Geometric mean of positive values (ratios) with a bootstrap interval, from their logs.
    Missing or non-positive values are dropped."""
    x = np.asarray(values, dtype=np.float64)
    x = x[np.isfinite(x) & (x > 0)]
    d = bootstrap_ci(np.log(x), level, n_boot, seed, unit=unit)
    return Estimate(float(np.exp(d.value)), float(np.exp(d.low)), float(np.exp(d.high)), d.n, unit)


def _spearman_rows(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Spearman's rho of each row pair of x and y (NaN where a row is constant)."""
    rx = _st.rankdata(x, axis=-1)
    ry = _st.rankdata(y, axis=-1)
    rx = rx - rx.mean(axis=-1, keepdims=True)
    ry = ry - ry.mean(axis=-1, keepdims=True)
    den = np.sqrt((rx**2).sum(axis=-1) * (ry**2).sum(axis=-1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, (rx * ry).sum(axis=-1) / np.where(den > 0, den, 1.0), np.nan)


def rank_correlation_ci(x: Sequence[float], y: Sequence[float], level: float = 0.95, n_boot: int = 5000,
                        seed: int = 0) -> Estimate:
    """Spearman's rank correlation of paired values, with a percentile bootstrap interval that
    resamples the pairs (a resample in which x or y is constant has no correlation and is left
    out). Pairs with a missing value are dropped; NaN without variation in x or y."""
    a = np.asarray(x, dtype=np.float64)
    b = np.asarray(y, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"rank_correlation_ci: x and y must be 1-D of one length, got shapes "
                         f"{a.shape} and {b.shape}")
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = a[ok], b[ok]
    n = int(a.size)
    nan = float("nan")
    if n < 2:
        return Estimate(nan, nan, nan, n, "pairs")
    rho = float(_spearman_rows(a, b))
    if n < MIN_N or not math.isfinite(rho):
        return Estimate(rho, nan, nan, n, "pairs")
    low, high = _rank_correlation_interval(a.tobytes(), b.tobytes(), level, n_boot, seed)
    return Estimate(rho, low, high, n, "pairs")


@functools.lru_cache(maxsize=4096)
def _rank_correlation_interval(xa: bytes, xb: bytes, level: float, n_boot: int,
                               seed: int) -> tuple[float, float]:
    """`rank_correlation_ci`'s interval, computed once per pair of samples and settings."""
    a, b = np.frombuffer(xa, dtype=np.float64), np.frombuffer(xb, dtype=np.float64)
    idx = np.random.default_rng(seed).integers(0, a.size, size=(n_boot, a.size))
    boot = _spearman_rows(a[idx], b[idx])
    boot = boot[np.isfinite(boot)]
    alpha = (1.0 - level) / 2.0
    low, high = np.quantile(boot, [alpha, 1.0 - alpha])
    return float(low), float(high)
