"""The sensitivity report, the start-difficulty measure and the speed benchmark."""

from __future__ import annotations

import pytest

from rlks_ros.contract import PHASE_NAMES
from sim_nodes.prosthesis.sensitivity import (
    benchmark_speed,
    initial_tolerance_fraction,
    sensitivity_report,
)


def test_benchmark_reports_rate_and_its_bare_reference():
    # the replay of the recorded Bullet calls must end in the plant's own state (it raises if not),
    # so the reference is the same cycles without their controller. Which of the two is faster is a
    # timing, measured by `rlks bench gait`, not asserted here (2 cycles on a shared core can go
    # either way)
    r = benchmark_speed(n_cycles=2, repeats=1)
    assert r["cycles_per_second"] > 0 and r["failed_cycles"] == 0
    assert r["bare_seconds_per_cycle"] > 0 and r["seconds_per_cycle"] > 0
    assert r["steps_per_cycle"] > 400


def test_initial_tolerance_fraction_reports_every_phase():
    r = initial_tolerance_fraction(n_starts=2, noise=0.1)
    assert set(r["in_tolerance_fraction"]) == set(PHASE_NAMES)
    assert 0.0 <= r["all_phases_in_tolerance_fraction"] <= 1.0
    assert r["failed_starts"] == 0


def test_swing_flexion_report_smooth_and_responding():
    r = sensitivity_report(n_points=3, n_cycles=2, phases=(2,), body_weights=(0.12,))
    swf = r["phases"]["SWF"]
    assert swf["peak_responds"] and swf["duration_responds"]
    for p in swf["params"].values():
        assert p["regular"] and all(p["smooth"])
    transfer = r["body_weight_transfer"]["0.12"]
    assert not transfer["source_in_tolerance"]
    assert transfer["calibrated_in_tolerance"]


@pytest.mark.slow
def test_full_report_every_feature_responds_smoothly():
    """+-20 % of every parameter: regular gait (one STF-STE-SWF-SWE cycle per gait cycle,
    no failure), smooth monotone responses, and each phase's peak and duration move by
    more than their tolerances under at least one of the phase's own parameters."""
    r = sensitivity_report(n_points=5)
    for name, entry in r["phases"].items():
        assert entry["peak_responds"], name
        assert entry["duration_responds"], name
        for pname, p in entry["params"].items():
            assert p["regular"], (name, pname, p["failures"])
            assert all(p["smooth"]) and all(p["monotone"]), (name, pname)
    assert r["all_requirements_met"]
    for bw in ("0.08", "0.12"):
        t = r["body_weight_transfer"][bw]
        assert not t["source_in_tolerance"] and t["calibrated_in_tolerance"]
