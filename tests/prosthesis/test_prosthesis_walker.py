"""Behaviour of the PyBullet knee-prosthesis walker (a few gait cycles per test)."""

from __future__ import annotations

import numpy as np
import pytest

from sim_nodes.prosthesis.calibrate import evaluate
from sim_nodes.prosthesis.features import FeatureSpec
from sim_nodes.prosthesis.phases import PHASE_NAMES, Phase
from sim_nodes.prosthesis.prescribed import load_prescribed, prescribed_impedance
from sim_nodes.prosthesis.walker import ProsthesisWalker

SPEC = FeatureSpec()


@pytest.fixture(scope="module")
def prescribed() -> np.ndarray:
    return prescribed_impedance()


@pytest.fixture(scope="module")
def walker():
    w = ProsthesisWalker(0.10)
    yield w
    w.close()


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
    assert 0.9 < r.duration_s < 1.1
    assert r.time_s.shape == r.knee_angle_rad.shape == r.phase.shape
    assert np.all(np.isfinite(r.features))
    # Cycles continue walking: the next one starts at the next heel strike.
    r2 = walker.run_cycle(prescribed)
    assert not r2.failed and r2.phase[0] == Phase.STF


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


@pytest.mark.parametrize(
    ("phase", "param"),
    [(Phase.STF, 2), (Phase.STE, 2), (Phase.SWF, 2), (Phase.SWF, 1), (Phase.SWE, 1)],
)
def test_peak_responds_to_own_parameter(prescribed, phase, param):
    lo, hi = prescribed.copy(), prescribed.copy()
    lo[phase, param] *= 0.8
    hi[phase, param] *= 1.2
    f_lo, fail_lo = evaluate(lo, 0.10, n_cycles=2)
    f_hi, fail_hi = evaluate(hi, 0.10, n_cycles=2)
    assert not fail_lo and not fail_hi
    assert abs(f_hi[phase, 0] - f_lo[phase, 0]) > SPEC.tol_peak_rad


def test_best_impedance_moves_with_body_weight(prescribed):
    # The source set misses the target at 0.12; the mass-scaled set (K, B x 1.2) meets it.
    f_src, _ = evaluate(prescribed, 0.12, n_cycles=2)
    assert np.any(np.abs(f_src - SPEC.targets) >= SPEC.tolerances)
    scaled = prescribed.copy()
    scaled[:, :2] *= 1.2
    f_sc, failed = evaluate(scaled, 0.12, n_cycles=2)
    assert not failed
    assert np.all(np.abs(f_sc - SPEC.targets) < SPEC.tolerances)


def test_unstable_impedance_reports_failure_without_nan(prescribed, walker):
    bad = prescribed.copy()
    bad[Phase.SWF] = [0.0, 0.0, 0.0]  # a limp swing knee: the toe catches, SWE goes missing
    bad[Phase.SWE] = [0.0, 0.0, 0.0]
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


@pytest.mark.xfail(
    strict=True,
    reason="known limitation: with the thigh angle prescribed, stance knee flexion is set by "
    "the pelvis progression, not by body weight on the knee; zero stance impedance still "
    "walks with a near-normal stance profile",
)
def test_stance_knee_is_load_bearing(prescribed):
    limp = prescribed.copy()
    limp[Phase.STF] = [0.0, 0.0, 0.0]
    limp[Phase.STE] = [0.0, 0.0, 0.0]
    f_limp, failed = evaluate(limp, 0.10, n_cycles=2)
    f_ok, _ = evaluate(prescribed, 0.10, n_cycles=2)
    assert failed or abs(f_limp[Phase.STF, 0] - f_ok[Phase.STF, 0]) > np.deg2rad(10.0)
