"""The safety envelope (ROS-free): bounds, rate limit, non-finite proposals."""

from __future__ import annotations

import numpy as np
import pytest

from rlks_ros.tuning.safety import SafetyEnvelope, SafetyLimits

P = np.array([[800.0, 5.0, 0.18], [800.0, 10.0, 0.17], [100.0, 3.0, 0.87], [110.0, 11.0, -0.17]])


def test_defaults_are_prescribed_band_and_ten_percent_per_cycle() -> None:
    env = SafetyEnvelope(P)
    assert np.allclose(env.lower, P - 0.5 * np.abs(P))
    assert np.allclose(env.upper, P + 0.5 * np.abs(P))
    assert np.allclose(env.max_delta, 0.1 * np.abs(P))
    assert env.contains(P) and not env.contains(P * 2) and not env.contains(np.full(12, np.nan))


def test_rate_limit_and_bounds_clip_and_flag() -> None:
    env = SafetyEnvelope(P)
    proposal = P.copy()
    proposal[0, 0] += 0.3 * 800  # 30 % in one cycle: limited to 10 %
    proposal[3, 2] -= 0.01  # small change passes
    r = env.apply(P, proposal)
    assert r.ok
    assert r.command[0, 0] == pytest.approx(880.0)
    assert r.command[3, 2] == pytest.approx(P[3, 2] - 0.01)
    assert r.clipped[0, 0] and r.clipped.sum() == 1
    assert r.clipped_flat[0] and len(r.clipped_flat) == 12
    assert "rate limit" in r.reason and "STF.K" in r.reason
    # at the upper bound already: cannot go further
    cur = env.upper.copy()
    r = env.apply(cur, cur + 0.05 * np.abs(P))
    assert np.array_equal(r.command, env.upper)
    assert "bounds" in r.reason


def test_k_and_b_never_negative_with_a_wide_band() -> None:
    env = SafetyEnvelope(P, SafetyLimits(band=2.0, max_step=5.0))
    r = env.apply(P, -P)
    assert np.all(r.command[:, :2] >= 0.0)
    assert r.command[3, 2] == pytest.approx(0.17)  # theta_e may change sign


def test_non_finite_or_wrong_size_proposal_holds_the_current_impedance() -> None:
    env = SafetyEnvelope(P)
    cur = P * 1.02
    for bad in (np.where(np.eye(4, 3, dtype=bool), np.nan, P), np.full((4, 3), np.inf), np.zeros(7)):
        r = env.apply(cur, bad)
        assert not r.ok
        assert np.array_equal(r.command, cur)
        assert np.all(np.isfinite(r.command))
        assert r.clipped.all()
    with pytest.raises(ValueError, match="non-finite"):
        env.apply(np.full((4, 3), np.nan), P)


def test_step_toward_reaches_the_target_in_limited_steps() -> None:
    env = SafetyEnvelope(P)
    cur = env.upper.copy()  # +50 %: five 10 % steps back to P
    steps = 0
    while not env.reached(cur, P):
        r = env.step_toward(cur, P)
        assert np.all(np.abs(r.command - cur) <= env.max_delta + 1e-9)
        cur = r.command
        steps += 1
        assert steps < 20
    assert 5 <= steps <= 6  # 50 % in 10 % steps (a last tiny one from rounding)


def test_out_of_bounds_device_is_brought_inside_at_once() -> None:
    env = SafetyEnvelope(P)
    cur = P * 3.0
    r = env.apply(cur, cur)
    assert env.contains(r.command) and r.rate_exceeded


def test_limits_are_checked() -> None:
    with pytest.raises(ValueError, match="max_step"):
        SafetyLimits(max_step=0.0)
    with pytest.raises(ValueError, match="band"):
        SafetyLimits(band=-1.0)
    with pytest.raises(ValueError, match="12|4 phases"):
        SafetyEnvelope(np.zeros(5))
