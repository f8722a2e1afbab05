"""Statistics and the report tables, on small hand-made records with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rlks_ros.core.stats import MIN_N, bootstrap_ci, paired_ratio_ci, rate_ci
from rlks_ros.experiments.common import summary_rows
from rlks_ros.experiments.report import markdown_pooled, markdown_summary, markdown_transfer, pooled_rows
from rlks_ros.experiments.transfer_report import transfer_rows


def test_bootstrap_gives_no_interval_below_five_values() -> None:
    few = bootstrap_ci([1.0, 2.0, 3.0, 4.0])
    assert few.value == 2.5 and few.n == 4 and not few.has_interval
    assert few.fmt(1) == "2.5, interval n/a (4 runs)"
    enough = bootstrap_ci([1.0, 2.0, 3.0, 4.0, 5.0, float("nan")])  # NaN dropped
    assert enough.n == MIN_N and enough.value == 3.0 and enough.has_interval
    assert 1.0 <= enough.low < 3.0 < enough.high <= 5.0
    assert bootstrap_ci([1.0, 2.0, 3.0, 4.0, 5.0]) == enough  # seeded: reproducible
    flat = bootstrap_ci([7.0] * 6)
    assert (flat.low, flat.high) == (7.0, 7.0)
    med = bootstrap_ci([1.0, 1.0, 2.0, 9.0, 100.0], statistic="median")
    assert med.value == 2.0
    assert bootstrap_ci([]).fmt() == "-"
    with pytest.raises(ValueError, match="statistic"):
        bootstrap_ci([1.0] * 5, statistic="mode")


def test_rate_interval_is_wilsons() -> None:
    est = rate_ci(7, 10)
    z = 1.959963984540054
    p, n = 0.7, 10
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    assert est.value == 0.7 and est.n == 10
    assert est.low == pytest.approx(centre - half, abs=1e-9)
    assert est.high == pytest.approx(centre + half, abs=1e-9)
    assert not rate_ci(2, 3).has_interval
    top = rate_ci(10, 10)
    assert top.high == pytest.approx(1.0) and top.low < 1.0


def test_paired_ratio_counts_only_pairs_where_both_succeeded() -> None:
    b = np.array([10.0, 20.0, 40.0, 80.0, 160.0, 50.0])
    a = b / 2
    est = paired_ratio_ci(a, b)
    assert est.value == pytest.approx(0.5) and est.low == pytest.approx(0.5) and est.n == 6
    assert est.fmt(2) == "0.50 [0.50, 0.50] (6 pairs)"
    a[:3] = np.nan  # three failed runs
    est = paired_ratio_ci(a, b)
    assert est.n == 3 and est.value == pytest.approx(0.5) and not est.has_interval
    assert est.fmt(2) == "0.50, interval n/a (3 pairs)"
    with pytest.raises(ValueError, match="paired"):
        paired_ratio_ci([1.0], [1.0, 2.0])


def records(n: int = 6) -> list[dict]:
    """naive needs 10 * (run + 1) samples; 'pbrs' exactly half, succeeding in every run; 'qinit'
    succeeds in two runs only, at twice naive's samples."""
    out = []
    for run in range(n):
        base = 10.0 * (run + 1)
        curve = [0] * 3 + [4] * 7
        out.append({"experiment": "toy", "method": "naive", "alpha0": None, "target": 0.1, "run": run,
                    "success": True, "samples": base, "in_tolerance_phases": curve})
        out.append({"experiment": "toy", "method": "pbrs", "alpha0": 0.8, "target": 0.1, "run": run,
                    "success": True, "samples": base / 2, "in_tolerance_phases": [4] * 10})
        out.append({"experiment": "toy", "method": "qinit", "alpha0": None, "target": 0.1, "run": run,
                    "success": run < 2, "samples": 2 * base if run < 2 else 200.0,
                    "in_tolerance_phases": [1] * 10})
    return out


def test_summary_rows_and_table() -> None:
    rows = {r["method"]: r for r in summary_rows(records(), "toy")}
    assert rows["naive"]["successes"] == 6 and rows["naive"]["samples"].value == pytest.approx(35.0)
    assert rows["pbrs"]["ratio_to_naive"].value == pytest.approx(0.5)
    assert rows["pbrs"]["ratio_to_naive"].n == 6
    assert rows["qinit"]["ratio_to_naive"].n == 2 and not rows["qinit"]["ratio_to_naive"].has_interval
    table = markdown_summary(records(), "toy")
    assert "| 0.1 | pbrs | 6/6 | 18 [" in table and "0.50 [0.50, 0.50] (6 pairs)" in table
    assert "2.00, interval n/a (2 pairs)" in table and "| 0.1 | qinit | 2/6 |" in table


def test_pooled_table_counts_failures_at_the_budget() -> None:
    rows = {r["method"]: r for r in pooled_rows(records(), "toy", budget=200.0)}
    # qinit: 20, 40, then four failures counted at 200
    assert rows["qinit"]["mean_budgeted"].value == pytest.approx((20 + 40 + 4 * 200) / 6)
    assert rows["qinit"]["better"] == (0, 6) and rows["pbrs"]["better"] == (6, 6)
    table = markdown_pooled(records(), "toy", budget=200.0, label="cycles")
    assert "mean cycles (failures = 200) [95% CI] (runs)" in table
    assert "interval n/a (2 pairs)" in table


def test_transfer_rows_jump_start() -> None:
    rows = {r["method"]: r for r in transfer_rows(records(), "toy", tau=6.0, k=10)}
    # pbrs: 4 phases from the start; naive: 0 for 3 cycles then 4 -> mean 2.8; difference 1.2
    assert rows["pbrs"]["jump_start"].value == pytest.approx(1.2) and rows["pbrs"]["pairs"] == 6
    assert rows["qinit"]["jump_start"].value == pytest.approx(1.0 - 2.8)
    table = markdown_transfer(records(), "toy", 6.0, "phases in tolerance")
    assert "+1.20 [+1.20, +1.20] (6 pairs)" in table
