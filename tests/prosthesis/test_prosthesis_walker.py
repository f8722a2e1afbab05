"""Behaviour of the PyBullet knee-prosthesis walker (a few gait cycles per test)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rlks_ros.contract import PHASE_NAMES, FeatureSpec, Phase, load_prescribed, prescribed_impedance
from sim_nodes.prosthesis.calibrate import BODY_WEIGHT_PATH, evaluate
from sim_nodes.prosthesis.walker import ProsthesisWalker

SPEC = FeatureSpec()
K, B, TH = 0, 1, 2
PEAK, DUR = 0, 1


@pytest.fixture(scope="module")
def prescribed() -> np.ndarray:
    return prescribed_impedance()


@pytest.fixture(scope="module")
def walker():
    w = ProsthesisWalker(0.10)
    yield w
    w.close()


def _features(walker, imp, n_cycles=2):
    walker.reset(imp)
    res = walker.run_cycles(imp, n_cycles)
    return np.mean([r.features for r in res], axis=0), [r for r in res if r.failed]


def test_deterministic_across_walkers_and_resets(prescribed, walker):
    walker.reset(prescribed)
    a = walker.run_cycles(prescribed, 2)
    walker.reset(prescribed)
    b = walker.run_cycles(prescribed, 2)
    other = ProsthesisWalker(0.10)
    try:
        other.reset(prescribed)
        c = other.run_cycles(prescribed, 2)
    finally:
        other.close()
    for x, y, z in zip(a, b, c, strict=True):
        assert np.array_equal(x.knee_angle_rad, y.knee_angle_rad)
        assert np.array_equal(x.knee_angle_rad, z.knee_angle_rad)
        assert np.array_equal(x.features, z.features)


def test_cycle_result_is_one_regular_gait_cycle(prescribed, walker):
    walker.reset(prescribed)
    (r,) = walker.run_cycles(prescribed, 1)
    assert not r.failed, r.reason
    assert [s[0] for s in r.phase_sequence] == list(PHASE_NAMES)
    assert 0.95 < r.duration_s < 1.05
    assert r.time_s.shape == r.knee_angle_rad.shape == r.phase.shape == r.intact_load_bw.shape
    assert np.all(np.isfinite(r.features))
    # Cycles continue walking: the next one starts at the next heel strike.
    r2 = walker.run_cycle(prescribed)
    assert not r2.failed and r2.phase[0] == Phase.STF


def test_single_stance_is_carried_by_the_prosthesis(prescribed, walker):
    walker.reset(prescribed)
    r = walker.run_cycle(prescribed)
    single = (r.time_s > 0.12) & (r.time_s < 0.35)
    assert np.all(r.intact_load_bw[single] < 0.05)  # intact leg in swing
    assert r.foot_load_bw[single].mean() > 0.6  # the body rests on the prosthetic leg
    knee_torque = r.knee_torque_nm[single]
    assert knee_torque.mean() > 10.0  # and the knee holds it (extension torque)


def test_calibrated_impedance_meets_target_at_source_weight(prescribed):
    feats, failed = evaluate(prescribed, 0.10, n_cycles=3)
    assert not failed
    err = feats - SPEC.targets
    assert np.all(np.abs(err) < SPEC.tolerances), err


def test_prescribed_file_has_provenance():
    p = load_prescribed()
    assert p.body_weight == pytest.approx(0.10)
    assert "calibrate" in p.provenance["script"]
    assert p.provenance["date"]
    assert np.allclose(p.target_features, SPEC.targets)


def test_target_profile_is_normative():
    pk = np.rad2deg(SPEC.targets[:, 0])
    t_end = np.cumsum(SPEC.targets[:, 1])
    assert 15 <= pk[0] <= 20 and 0.12 <= t_end[0] <= 0.15
    assert pk[1] <= 8
    assert 60 <= pk[2] <= 65 and 0.70 <= t_end[2] <= 0.74
    assert pk[3] <= 8 and t_end[3] == pytest.approx(1.0, abs=0.05)


def test_swing_foot_clears_ground(prescribed, walker):
    walker.reset(prescribed)
    for r in walker.run_cycles(prescribed, 2):
        assert r.min_swing_clearance_m > 0.01


def test_stance_knee_is_load_bearing(prescribed, walker):
    # Zero stance impedance: the knee cannot hold the body and buckles (a failure, not a
    # crash); zero stance stiffness alone does too.
    for limp in ([Phase.STF, Phase.STE], [Phase.STF]):
        imp = prescribed.copy()
        imp[limp] = 0.0
        walker.reset(imp)
        r = walker.run_cycle(imp)
        assert r.failed and "buckle" in r.reason, r.reason
        assert np.all(np.isfinite(r.features))
    imp = prescribed.copy()
    imp[Phase.STF, K] = 0.0
    walker.reset(imp)
    r = walker.run_cycle(imp)
    assert r.failed and "buckle" in r.reason, r.reason


def test_stance_flexion_depends_on_stance_stiffness(prescribed, walker):
    lo, hi = prescribed.copy(), prescribed.copy()
    lo[Phase.STF, K] *= 0.8
    hi[Phase.STF, K] *= 1.2
    f_lo, fail_lo = _features(walker, lo)
    f_hi, fail_hi = _features(walker, hi)
    assert not fail_lo and not fail_hi
    assert f_lo[Phase.STF, PEAK] - f_hi[Phase.STF, PEAK] > np.deg2rad(2.0)


def test_stance_flexion_grows_with_body_weight(prescribed):
    f_light, fail_light = evaluate(prescribed, 0.08, n_cycles=2)
    f_heavy, fail_heavy = evaluate(prescribed, 0.12, n_cycles=2)
    assert not fail_light and not fail_heavy
    # Same impedance, more load: more stance flexion (several degrees).
    assert f_heavy[Phase.STF, PEAK] - f_light[Phase.STF, PEAK] > np.deg2rad(3.0)


# One own-phase parameter per feature that moves it by more than its tolerance
# (the slow test in test_prosthesis_sensitivity sweeps all of them).
@pytest.mark.parametrize(
    ("phase", "param", "feature"),
    [
        (Phase.STF, K, PEAK), (Phase.STF, K, DUR),
        (Phase.STE, K, PEAK), (Phase.STE, B, DUR),
        (Phase.SWF, TH, PEAK), (Phase.SWF, TH, DUR),
        (Phase.SWE, B, PEAK), (Phase.SWE, B, DUR),
    ],
)
def test_feature_responds_to_own_parameter(prescribed, walker, phase, param, feature):
    lo, hi = prescribed.copy(), prescribed.copy()
    lo[phase, param] *= 0.8
    hi[phase, param] *= 1.2
    f_lo, fail_lo = _features(walker, lo)
    f_hi, fail_hi = _features(walker, hi)
    assert not fail_lo and not fail_hi
    assert abs(f_hi[phase, feature] - f_lo[phase, feature]) > SPEC.tolerances[phase, feature]


def test_best_impedance_moves_with_body_weight(prescribed):
    """The 0.10 set misses the targets at 0.08 and 0.12; the calibrated sets stored for
    those weights meet them and differ from the 0.10 set."""
    data = json.loads(BODY_WEIGHT_PATH.read_text())
    assert np.allclose(data["source_impedance"], prescribed)
    for bw in (0.08, 0.12):
        f_src, _ = evaluate(prescribed, bw, n_cycles=2)
        assert np.any(np.abs(f_src - SPEC.targets) >= SPEC.tolerances)
        imp = np.asarray(data["body_weights"][f"{bw:.2f}"]["impedance"])
        f_cal, failed = evaluate(imp, bw, n_cycles=3)
        assert not failed
        assert np.all(np.abs(f_cal - SPEC.targets) < SPEC.tolerances)
        assert np.max(np.abs(imp / prescribed - 1.0)) > 0.1


def test_unstable_impedance_reports_failure_without_nan(prescribed, walker):
    bad = prescribed.copy()
    bad[Phase.STE] = [0.0, 0.0, 0.0]  # nothing holds the knee in late stance
    walker.reset(bad)
    results = walker.run_cycles(bad, 3)
    assert any(r.failed for r in results)
    for r in results:
        assert np.all(np.isfinite(r.features))
        if r.failed:
            assert r.reason
    # After a failure, reset restores a walking plant.
    walker.reset(prescribed)
    assert not walker.run_cycle(prescribed).failed


@pytest.mark.parametrize(
    ("value", "match"),
    [
        (np.zeros((3, 3)), "shape"),
        (np.full((4, 3), np.nan), "STF, K"),
        (np.array([[1.0, -1.0, 0.0]] * 4), "B"),
    ],
)
def test_bad_impedance_rejected(walker, value, match):
    with pytest.raises(ValueError, match=match):
        walker.run_cycle(value)


def test_bad_body_weight_rejected():
    with pytest.raises(ValueError, match="body_weight"):
        ProsthesisWalker(0.5)


def _strides(level: float, seed: int, n: int, noise: float = 0.0) -> np.ndarray:
    from sim_nodes.prosthesis.walker import StrideVariability, WalkerConfig

    w = ProsthesisWalker(0.10, WalkerConfig(variability=StrideVariability(level=level, seed=seed,
                                                                          knee_noise_rad=noise)))
    try:
        imp = prescribed_impedance()
        w.reset(imp)
        return np.array([r.features for r in w.run_cycles(imp, n)])
    finally:
        w.close()


def test_a_subject_whose_strides_vary_is_seeded_and_level_zero_is_the_deterministic_plant(walker):
    """Level 0 gives the plant's cycles bit for bit; level 1 strides differ from stride to stride,
    the same seed gives the same strides, another seed others."""
    imp = prescribed_impedance()
    walker.reset(imp)
    plain = np.array([r.features for r in walker.run_cycles(imp, 3)])
    assert np.array_equal(_strides(0.0, 5, 3), plain)
    a, b, c = _strides(1.0, 5, 6), _strides(1.0, 5, 6), _strides(1.0, 6, 6)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert np.all(np.ptp(a[:, :, PEAK], axis=0) > np.deg2rad(0.05))  # every peak varies
    noisy = _strides(0.0, 5, 3, noise=np.deg2rad(0.5))  # measurement noise alone moves the peaks
    assert not np.array_equal(noisy, plain) and np.allclose(noisy[:, :, PEAK], plain[:, :, PEAK], atol=0.05)


def test_typical_variability_is_about_the_width_of_the_tolerance_band():
    """At the prescribed impedance (30 strides, level 1): the peak angles vary by 0.2-2 deg (SD),
    the durations by 3-60 ms; twice the level varies more (the README reports 200-stride SDs)."""
    one, two = _strides(1.0, 11, 30), _strides(2.0, 11, 30)
    sd1 = one.std(axis=0, ddof=1)
    assert np.all((np.deg2rad(0.2) < sd1[:, PEAK]) & (sd1[:, PEAK] < np.deg2rad(2.0))), np.rad2deg(sd1)
    assert np.all((0.003 < sd1[:, DUR]) & (sd1[:, DUR] < 0.06)), sd1
    assert np.mean(two.std(axis=0, ddof=1)[:, PEAK]) > np.mean(sd1[:, PEAK])
