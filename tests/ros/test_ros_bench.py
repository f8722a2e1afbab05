"""`rlks bench ros`'s latency measurement: every cycle answered, the knowledge in use when asked for."""

from __future__ import annotations

import numpy as np
import pytest

from rlks_ros.app.bench_ros import measure_latency, measure_loopback


@pytest.mark.parametrize("learner, alpha0", [("paper", 0.8), ("paper", 0.0)])
def test_latency_counts_every_cycle_and_the_knowledge_use(ros_context, learner: str, alpha0: float) -> None:
    res = measure_latency(cycles=30, warmup=5, context=ros_context, alpha0=alpha0, learner=learner)
    assert res["cycles"] == 30
    assert res["knowledge_used_fraction"] == (1.0 if alpha0 else 0.0)
    assert np.isfinite(res["median_ms"]) and 0 < res["median_ms"] <= res["p99_ms"] <= res["max_ms"]


def test_loopback_echoes_every_cycle_without_a_tuner(ros_context) -> None:
    res = measure_loopback(cycles=30, warmup=5, context=ros_context)
    assert res["cycles"] == 30
    assert res["knowledge_used_fraction"] == 0.0  # no tuner: no status at all
    assert np.isfinite(res["median_ms"]) and 0 < res["median_ms"] <= res["p99_ms"] <= res["max_ms"]


def test_the_product_tuners_latency_needs_its_coupled_knowledge_and_a_known_mode(ros_context) -> None:
    from rlks_ros.app.knowledge import build_source_knowledge

    res = measure_latency(cycles=20, warmup=3, context=ros_context, mode="model",
                          knowledge=build_source_knowledge(0.10, 16, 0, coupled=True))
    assert res["cycles"] == 20 and 0 < res["median_ms"] <= res["p99_ms"]
    with pytest.raises(ValueError, match="needs the coupled F_s"):
        measure_latency(cycles=1, context=ros_context, mode="model")
    with pytest.raises(ValueError, match="mode = 'naive' is not allowed"):
        measure_latency(cycles=1, context=ros_context, mode="naive")
