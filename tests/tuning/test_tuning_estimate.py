"""The mean-gait estimate and the success rule about it, on synthetic strides of known spread."""

from __future__ import annotations

import numpy as np
import pytest

from rlks_ros.contract import FeatureSpec
from rlks_ros.tuning.estimate import EstimateConfig, GaitEstimate, MeanGaitRule

SD = np.tile([np.deg2rad(1.0), 0.010], (4, 1))


def _strides(rng, mean, n, sd=SD):
    return [mean + sd * rng.standard_normal((4, 2)) for _ in range(n)]


def test_the_pooled_stride_sd_and_the_mean_come_out_of_the_data():
    """200 segments of 4 strides (sd 1 deg / 10 ms): the pooled SD within 10 % (exactly: a sample
    estimate); each segment's mean within its 99.99 % Student-t bound of the truth (a segment's own
    spread of 4 strides, 3.5 degrees of freedom); the 95 % one-sided bound covers the truth in at least
    90 % of the 1,600 features (a sample: 95 % expected)."""
    rng = np.random.default_rng(0)
    est = GaitEstimate(EstimateConfig(prior_sd=(np.deg2rad(3.0), 0.05)))  # a wrong prior, outweighed
    covered = []
    for _ in range(200):
        truth = rng.normal(0, 0.02, (4, 2))
        for e in _strides(rng, truth, 4):
            est.add(e)
        assert est.dof == 3.5
        assert np.all(np.abs(est.mean() - truth) < est.quantile(0.99995) * est.se())
        covered.append(est.mean() - truth < est.quantile(0.95) * est.se())
        est.new_segment()
    assert np.allclose(est.sd(), SD, rtol=0.1) and np.allclose(est.pooled_sd(), SD, rtol=0.1)
    assert np.mean(covered) >= 0.90


def test_a_segments_spread_is_its_own_not_the_pooled_one():
    """Strides that switch between gait patterns far from the target (SD 5 deg) do not widen the
    spread at a good impedance (SD 1 deg): after 10 strides there, the segment's SD is within 40 % of
    1 deg, the pooled one over 3 deg."""
    rng = np.random.default_rng(4)
    est = GaitEstimate()
    for _ in range(10):
        for e in _strides(rng, np.zeros((4, 2)), 4, sd=5 * SD):
            est.add(e)
        est.new_segment()
    for e in _strides(rng, np.zeros((4, 2)), 10):
        est.add(e)
    assert np.all(np.abs(est.sd() / SD - 1) < 0.4) and np.all(est.pooled_sd() > 3 * SD)


def test_the_odd_stride_moves_the_robust_mean_less_than_a_plain_mean():
    """With ``clip`` (a Huber mean); by default the mean is the plain one, odd strides and all."""
    rng = np.random.default_rng(1)
    est = GaitEstimate(EstimateConfig(clip=2.5))
    strides = _strides(rng, np.zeros((4, 2)), 5)
    strides[2] = strides[2] + np.array([0.0, 0.15])  # a late STF -> STE switch: +150 ms everywhere
    for e in strides:
        est.add(e)
    plain = np.mean(strides, axis=0)
    assert np.all(np.abs(est.mean()[:, 1]) < np.abs(plain[:, 1]) / 2)  # the outlier's pull halved at least
    assert np.allclose(est.mean()[:, 0], plain[:, 0], atol=0.6 * np.deg2rad(1.0))  # the peaks had none
    default = GaitEstimate()
    for e in strides:
        default.add(e)
    np.testing.assert_array_equal(default.mean(), np.mean(np.stack(strides), axis=0))


def test_deterministic_cycles_shrink_the_spread_toward_zero():
    """Identical cycles (the plant at variability 0): the SD falls as prior_sd / sqrt(1 + dof)."""
    est = GaitEstimate(EstimateConfig(prior_dof=1.0))
    for _ in range(11):
        est.add(np.full((4, 2), 0.001))
    assert est.n == 11
    assert np.allclose(est.sd(), np.tile(EstimateConfig().prior_sd, (4, 1)) / np.sqrt(11.0))


def test_the_mean_gait_rule_wants_confidence_not_one_lucky_stride():
    """Fewer than min_cycles: never. Three identical cycles (a deterministic plant): their zero
    spread, pooled with the 1-deg prior, already gives the confidence. Three strides of a person
    (SD 1 deg, mean 0.5 deg): not yet; 40 more: yes. A feature 1.1 deg off: never."""
    spec = FeatureSpec()
    rule = MeanGaitRule(spec, EstimateConfig(guard_band=0.0))  # the tolerance itself as the limit
    est = GaitEstimate()
    est.add(np.zeros((4, 2)))
    assert not rule.success(est)
    for _ in range(2):
        est.add(np.zeros((4, 2)))
    assert rule.success(est)
    rng = np.random.default_rng(3)
    person = GaitEstimate()
    mean = np.tile([np.deg2rad(0.5), 0.005], (4, 1))
    for e in _strides(rng, mean, 3):
        person.add(e)
    assert not rule.success(person)
    for e in _strides(rng, mean, 40):
        person.add(e)
    assert rule.success(person)
    person.new_segment()
    off = mean.copy()
    off[2, 0] = np.deg2rad(1.1)  # SWF peak outside the band: never a success however long
    for e in _strides(rng, off, 60):
        person.add(e)
    assert not rule.success(person) and rule.margin(person)[2, 0] < 0
    # the whole guard band keeps 30 % of each tolerance clear: a mean at 0.9 of a tolerance, however
    # well known, is inside the tolerance and outside the acceptance limit (by default the band
    # scales with the strides' spread, and these strides do not vary: the next test)
    whole = MeanGaitRule(spec, EstimateConfig(guard_spread=None))
    near = GaitEstimate()
    for _ in range(40):
        near.add(0.9 * spec.tolerances)
    assert rule.success(near) and not whole.success(near)
    assert np.allclose(MeanGaitRule(spec).limit, 0.7 * spec.tolerances)
    assert np.array_equal(whole.limit_for(near), whole.limit)


def test_the_guard_band_can_scale_with_the_spread_the_strides_show():
    """guard_spread: the whole band before any spread is seen and where the observed SD reaches
    guard_spread x prior_sd; none where repeated strides are identical (exact: the observed SD is 0);
    in proportion between (to rounding)."""
    spec = FeatureSpec()
    config = EstimateConfig(guard_spread=0.5)
    rule = MeanGaitRule(spec, config)
    same = GaitEstimate(config)
    near = 0.8 * spec.tolerances  # on the whole band's limit; its SE, with the prior's, is small
    same.add(near)
    assert np.array_equal(rule.limit_for(same), rule.limit)  # one cycle: no spread seen yet
    for _ in range(9):
        same.add(near)
    assert np.array_equal(same.observed_sd(), np.zeros((4, 2)))
    assert np.array_equal(rule.limit_for(same), spec.tolerances)
    assert rule.success(same) and not MeanGaitRule(spec, EstimateConfig(guard_spread=None)).success(same)
    assert EstimateConfig().guard_spread == 0.5  # the default
    prior = np.tile(config.prior_sd, (4, 1))
    whole = config.guard_band  # the default's, 0.3
    for factor, band in ((0.25, whole / 2), (0.5, whole), (2.0, whole)):
        est = GaitEstimate(config)
        for sign in (1.0, -1.0):  # two cycles +-d about 0: observed SD d sqrt(2)
            est.add(sign * factor * prior / np.sqrt(2.0))
        assert np.allclose(est.observed_sd(), factor * prior)
        assert np.allclose(rule.limit_for(est), (1 - band) * spec.tolerances)
    with pytest.raises(ValueError, match="guard_spread"):
        EstimateConfig(guard_spread=0.0)


def test_the_guard_band_can_differ_between_peaks_and_durations():
    """duration_band: the band on the durations, guard_band then on the peaks alone; None (the
    default) is guard_band on both, the same limits to the bit as before the field."""
    spec = FeatureSpec()
    split = MeanGaitRule(spec, EstimateConfig(guard_band=0.2, duration_band=0.3, guard_spread=None))
    assert np.allclose(split.limit[:, 0], 0.8 * spec.tolerances[:, 0])
    assert np.allclose(split.limit[:, 1], 0.7 * spec.tolerances[:, 1])
    one = MeanGaitRule(spec, EstimateConfig(guard_band=0.3))
    assert np.array_equal(one.limit, spec.tolerances * (1.0 - 0.3))
    assert "20% on peaks, 30% on durations" in split.describe() and "on peaks" not in one.describe()
    est = GaitEstimate()
    for _ in range(40):  # peaks at 0.6 of their tolerance, durations at 0.75: only the peaks inside
        est.add(spec.tolerances * np.array([0.6, 0.75]))
    assert (split.margin(est)[:, 0] > 0).all() and (split.margin(est)[:, 1] < 0).all()
    with pytest.raises(ValueError, match="duration_band = 1.0 is not allowed"):
        EstimateConfig(duration_band=1.0)


def test_bad_settings_are_refused_with_the_field_named():
    with pytest.raises(ValueError, match="confidence"):
        EstimateConfig(confidence=1.0)
    with pytest.raises(ValueError, match="min_cycles"):
        EstimateConfig(min_cycles=0)
    with pytest.raises(ValueError, match="no cycle"):
        GaitEstimate().mean()


def test_the_remembered_statistics_are_the_ones_computed_afresh() -> None:
    """Exact: the mean, SD, SE and pooled SD a decision reads (remembered per cycle added, the
    cycles kept in a growing buffer) are bit for bit those of an estimate given the same cycles
    afresh, and the plain mean is numpy's mean of the stacked cycles; the snapshot is read-only and
    holds the same values; the Student-t quantile is scipy's ``t.ppf``."""
    from scipy.stats import t as student_t

    from rlks_ros.tuning.estimate import _t_quantile

    rng = np.random.default_rng(3)
    for clip in (None, 2.5):
        cfg = EstimateConfig(clip=clip)
        est = GaitEstimate(cfg)
        est.warm_up(0.95, 8)
        cycles: list[np.ndarray] = []
        for k in range(40):  # segments of 7 and of 20 cycles (past the buffer's first 16 rows)
            e = rng.normal(0.0, 0.01, size=(4, 2))
            est.add(e)
            cycles.append(e)
            snap = est.snapshot()
            assert est.snapshot() is snap and not snap.mean.flags.writeable and snap.cycles == len(cycles)
            fresh = GaitEstimate(cfg)
            fresh._ss, fresh._dof = est._ss, est._dof  # the pooled spread of the segments before
            for c in cycles:
                fresh.add(c)
            assert np.array_equal(est.mean(), fresh.mean()) and np.array_equal(est.sd(), fresh.sd())
            assert np.array_equal(est.se(), fresh.se()) and np.array_equal(est.pooled_sd(), fresh.pooled_sd())
            assert np.array_equal(snap.mean, est.mean()) and np.array_equal(snap.se, est.se())
            if clip is None:
                assert np.array_equal(est.mean(), np.stack(cycles).mean(axis=0))
            assert est.quantile(0.95) == float(student_t.ppf(0.95, est.dof))
            if k in (6, 26):
                version = est.version
                est.new_segment()
                assert est.version == version + 1 and est.snapshot() is None
                cycles = []
    for dof in (0.5, 1.5, 2.0, 7.25, 300.0):
        assert _t_quantile(0.9, dof) == float(student_t.ppf(0.9, dof))


def test_the_feature_specs_arrays_are_read_only() -> None:
    spec = FeatureSpec()
    with pytest.raises(ValueError, match="read-only"):
        spec.tolerances[0, 0] = 1.0
    assert spec.failure_bounds is spec.failure_bounds  # computed once
