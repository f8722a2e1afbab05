"""Statistics and the report tables, on small hand-made records with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rlks_ros.core.stats import (
    MIN_N,
    bootstrap_ci,
    geometric_mean_ci,
    paired_ratio_ci,
    rank_correlation_ci,
    rate_ci,
)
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


def test_an_interval_asked_twice_is_computed_once_and_is_scipys() -> None:
    """Exact: the remembered intervals are scipy's percentile bootstrap (and the pair resampling of
    the rank correlation) of the same sample, seed and settings, bit for bit."""
    from scipy import stats as st

    from rlks_ros.core import stats

    x = np.random.default_rng(5).normal(size=12)
    first = bootstrap_ci(x, n_boot=999, seed=3)
    hits = stats._bootstrap_interval.cache_info().hits
    assert bootstrap_ci(list(x), n_boot=999, seed=3) == first
    assert stats._bootstrap_interval.cache_info().hits == hits + 1
    ci = st.bootstrap((x,), np.mean, n_resamples=999, method="percentile", vectorized=True,
                      random_state=np.random.default_rng(3)).confidence_interval
    assert (first.low, first.high) == (float(ci.low), float(ci.high))
    assert bootstrap_ci(x, n_boot=999, seed=4) != first  # another seed is another entry
    y = x + np.random.default_rng(6).normal(size=12)
    rho = rank_correlation_ci(x, y, n_boot=999)
    hits = stats._rank_correlation_interval.cache_info().hits
    assert rank_correlation_ci(x, y, n_boot=999) == rho
    assert stats._rank_correlation_interval.cache_info().hits == hits + 1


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


def test_rank_correlation_is_spearmans_with_an_interval_over_the_pairs() -> None:
    from scipy.stats import spearmanr

    rng = np.random.default_rng(3)
    x = np.arange(12.0)
    y = x + rng.normal(0.0, 4.0, 12)
    est = rank_correlation_ci(x, y)
    assert est.value == pytest.approx(spearmanr(x, y).statistic) and est.n == 12
    assert est.low < est.value < est.high <= 1.0
    assert rank_correlation_ci(x, y) == est  # seeded
    assert rank_correlation_ci(x, -x**3).fmt(2) == "-1.00 [-1.00, -1.00] (12 pairs)"
    few = rank_correlation_ci([1.0, 2.0, 3.0, 4.0], [2.0, 1.0, 4.0, 3.0])
    assert few.value == pytest.approx(0.6) and not few.has_interval
    assert math.isnan(rank_correlation_ci([1.0] * 6, x[:6]).value)  # no variation: no correlation
    assert rank_correlation_ci(np.r_[x, np.nan], np.r_[y, 1.0]).n == 12
    with pytest.raises(ValueError, match="rank_correlation_ci"):
        rank_correlation_ci([1.0, 2.0], [1.0])


def test_geometric_mean_interval_comes_from_the_logs() -> None:
    est = geometric_mean_ci([0.5, 2.0, 1.0, 4.0, 0.25, float("nan"), 0.0])
    assert est.value == pytest.approx(1.0) and est.n == 5 and est.low < 1.0 < est.high


def test_gridworld_source_rows_over_sources_with_d_rank_and_check() -> None:
    from rlks_ros.experiments.report import gridworld_source_rows, markdown_gridworld_sources

    recs, sources = [], {"wind": []}
    factors = [0.25, 0.5, 1.0, 2.0, 4.0, 8.0]
    for k in range(len(factors)):
        sources["wind"].append({"D_rank": k + 1, "benefit_C": 1.0 - k, "greedy": {"reached": k < 3}})
    for run in range(6):
        base = {"experiment": "gridworld", "alpha0": None, "target": "wind", "run": run,
                "knowledge": "source"}
        naive = 20 + run
        recs.append(dict(base, method="naive", source=None, success=True, episodes=naive,
                         success_near=True, episodes_near=2 * naive, samples_near=0))
        for k, f in enumerate(factors):
            failed = k == 5 and run == 0  # counted at the budget (200), which is all it says
            recs.append(dict(base, method="ks-init", source=k, success=True, episodes=f * naive,
                             success_near=not failed, episodes_near=200 if failed else f * 2 * naive,
                             samples_near=0))
    rows = gridworld_source_rows(recs, sources, "return")
    assert len(rows) == 1
    row = rows[0]
    assert [it["ratio"].value for it in row["per_source"]] == pytest.approx(factors)
    assert row["geo"].value == pytest.approx(np.exp(np.mean(np.log(factors)))) and row["geo"].n == 6
    assert row["rho_D"].value == pytest.approx(1.0) and row["rho_C"].value == pytest.approx(-1.0)
    assert (row["better"], row["worse"], row["reaching"]) == (2, 3, 3)
    assert row["geo_reaching"].value == pytest.approx(0.5) and not row["geo_reaching"].has_interval
    near = gridworld_source_rows(recs, sources, "near")[0]
    assert near["successes"] == 35 and near["per_source"][5]["ratio"].value < 8.0
    table = markdown_gridworld_sources(rows)
    assert "| wind | ks-init | 36/36 | 1.50 [0.25, 8.00] |" in table and "2/3 of 6" in table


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


def test_person_table_counts_declared_true_and_worse() -> None:
    """Declared success, truth at the end (every run), the declared ones that are true, the runs that
    ended worse than they started, the median cycles of the declared ones; the figures' runs left out."""
    from rlks_ros.experiments.report import markdown_person

    def rec(method, target, success, samples, true, worse, experiment="prosthesis"):
        return {"experiment": experiment, "method": method, "alpha0": None, "target": target,
                "success": success, "samples": samples, "truly_in_tolerance": true, "worse_than_start": worse}

    records = [rec("model", 0.1, True, 10, True, False), rec("model", 0.1, True, 20, False, False),
               rec("model", 0.1, False, 200, False, True), rec("model", 0.105, True, 30, True, False),
               rec("naive", 0.1, False, 200, True, False),
               rec("model", 0.08, True, 5, True, False, experiment="prosthesis_trajectories")]
    assert markdown_person(records, pooled_only=True).splitlines()[2:] == [
        "| all | naive | 0/1 | 1/1 | 0/0 | 0/1 | - |", "| all | model | 3/4 | 2/4 | 2/3 | 1/4 | 20 |"]
    rows = markdown_person(records).splitlines()[2:]
    assert rows == ["| 0.1 | naive | 0/1 | 1/1 | 0/0 | 0/1 | - |",
                    "| 0.1 | model | 2/3 | 1/3 | 1/2 | 1/3 | 15 |",
                    "| 0.105 | model | 1/1 | 1/1 | 1/1 | 0/1 | 30 |",
                    "| all | naive | 0/1 | 1/1 | 0/0 | 0/1 | - |",
                    "| all | model | 3/4 | 2/4 | 2/3 | 1/4 | 20 |"]


def test_person_table_judges_by_the_persons_mean_where_records_have_it() -> None:
    """With the person's long-run mean in the records, "declared and true" and the first truth
    column are the person's; the noise-free gait is its own column, and both worse counts show."""
    from rlks_ros.experiments.report import markdown_person

    def rec(success, samples, nf_true, p_true, nf_worse, p_worse):
        return {"experiment": "prosthesis", "method": "model", "alpha0": None, "target": 0.1,
                "success": success, "samples": samples, "truly_in_tolerance": nf_true,
                "worse_than_start": nf_worse, "person_in_tolerance": p_true,
                "person_worse_than_start": p_worse}

    records = [rec(True, 10, False, True, False, False), rec(True, 30, True, False, False, False),
               rec(False, 200, False, False, True, False)]
    rows = markdown_person(records).splitlines()
    assert "the person's mean in tolerance" in rows[0] and rows[1].count("|") == 9
    assert rows[2] == "| 0.1 | model | 2/3 | 1/3 | 1/3 | 1/2 | 0/3 / 1/3 | 20 |"
