"""The sensitivity report and the speed benchmark."""

from __future__ import annotations

import pytest

from sim_nodes.prosthesis.sensitivity import benchmark_speed, sensitivity_report


def test_benchmark_reports_rate():
    r = benchmark_speed(n_cycles=2)
    assert r["cycles_per_second"] > 0 and r["failed_cycles"] == 0


def test_swing_flexion_report_smooth_and_responding():
    r = sensitivity_report(n_points=3, n_cycles=2, phases=(2,), body_weights=(0.12,))
    swf = r["phases"]["SWF"]
    assert swf["peak_responds"]
    for p in swf["params"].values():
        assert p["regular"] and all(p["smooth"])
    assert not r["body_weight_transfer"]["0.12"]["source_in_tolerance"]
    assert r["body_weight_transfer"]["0.12"]["scaled_in_tolerance"]


@pytest.mark.slow
def test_full_report_every_phase_regular_and_peaks_respond():
    r = sensitivity_report()
    for entry in r["phases"].values():
        assert entry["peak_responds"]
        for p in entry["params"].values():
            assert p["regular"] and all(p["smooth"])
