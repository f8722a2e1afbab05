"""`rlks bench ros`'s latency measurement: every cycle answered, the knowledge in use when asked for."""

from __future__ import annotations

import numpy as np
import pytest

from rlks_ros.app.bench_ros import measure_latency, measure_loopback


@pytest.mark.parametrize("learner, alpha0", [("paper", 0.8), ("paper", 0.0)])
def test_latency_counts_every_cycle_and_the_knowledge_use(ros_context, learner: str, alpha0: float) -> None:
    res = measure_latency(cycles=30, warmup=5, context=ros_context, alpha0=alpha0, learner=learner,
                          period_s=0.02)
    assert res["cycles"] == 30
    assert res["knowledge_used_fraction"] == (1.0 if alpha0 else 0.0)
    assert np.isfinite(res["median_ms"]) and 0 < res["median_ms"] <= res["p99_ms"] <= res["max_ms"]


def test_loopback_echoes_every_cycle_without_a_tuner(ros_context) -> None:
    res = measure_loopback(cycles=30, warmup=5, context=ros_context, period_s=0.02)
    assert res["cycles"] == 30
    assert res["knowledge_used_fraction"] == 0.0  # no tuner: no status at all
    assert np.isfinite(res["median_ms"]) and 0 < res["median_ms"] <= res["p99_ms"] <= res["max_ms"]


def test_the_product_tuners_latency_needs_its_coupled_knowledge_and_a_known_mode(ros_context) -> None:
    from rlks_ros.app.knowledge import build_source_knowledge

    res = measure_latency(cycles=20, warmup=3, context=ros_context, mode="model",
                          knowledge=build_source_knowledge(0.10, 16, 0, coupled=True), period_s=0.02)
    assert res["cycles"] == 20 and 0 < res["median_ms"] <= res["p99_ms"]
    with pytest.raises(ValueError, match="needs the coupled F_s"):
        measure_latency(cycles=1, context=ros_context, mode="model")
    with pytest.raises(ValueError, match="mode = 'naive' is not allowed"):
        measure_latency(cycles=1, context=ros_context, mode="naive")


def test_a_command_is_stamped_when_it_arrives_not_when_the_callback_returns(ros_context) -> None:
    """The stub plant is a process of its own, as a device is: work a responder does after it has
    sent the command (a learner that acts first, then learns) is not in the latency, and the next
    cycle's features wait for the period, not for that work."""
    import time

    import rclpy
    from rlks_msgs.msg import GaitFeatures, ImpedanceCommand

    from rlks_ros.app.bench_ros import _round_trips
    from rlks_ros.contract import prescribed_impedance
    from rlks_ros.rosutil import COMMAND, FEATURES, STREAM_QOS, decode, fill_impedance, subscribe_device_topic

    def slow_after_sending(context):
        node = rclpy.create_node("bench_slow_echo", context=context)
        pub = node.create_publisher(ImpedanceCommand, COMMAND, STREAM_QOS)

        def on_features(data: bytes) -> None:
            msg = fill_impedance(ImpedanceCommand(), prescribed_impedance())
            msg.cycle = int(decode(data, GaitFeatures).cycle)
            pub.publish(msg)
            time.sleep(0.15)  # "learning", after the command has left

        subscribe_device_topic(node, GaitFeatures, FEATURES, on_features)
        return [node], lambda: True

    res = _round_trips(slow_after_sending, cycles=8, warmup=2, seed=0, context=ros_context, domain_id=None,
                       period_s=0.3)
    assert res["cycles"] == 8 and res["lost"] == 0
    # the 150 ms after the publish are not counted: counted, every cycle would take longer than
    # them; one cycle of a machine busy with other work can (169 ms once, beside the test suite's
    # other worker), so the median is held, not the maximum
    assert res["median_ms"] < 100.0, res
