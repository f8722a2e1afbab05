"""The gait-cycle node: a knee's JointState and load streams in, one checked GaitFeatures per cycle
out, computed as the simulator computes its own (`rlks_ros.gait`)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from rlks_msgs.msg import GaitFeatures
from sensor_msgs.msg import JointState

from rlks_ros.contract import FeatureSpec, prescribed_impedance
from rlks_ros.nodes.gait_cycles import GaitCycleConfig, GaitCycles
from rlks_ros.rosutil import (
    FEATURES,
    KNEE_LOAD,
    KNEE_STATE,
    KNEE_STREAM_QOS,
    LATCHED_SUB_QOS,
    start_lifecycle,
)
from sim_nodes.prosthesis.plant import GaitPlant


@pytest.fixture(scope="module")
def walked():
    """Eight cycles of a subject at a typical variability: the walker's features and its stream."""
    internal, stream = [], []
    with GaitPlant(0.10, prescribed_impedance(), variability=1.0, seed=2) as plant:
        streamer = plant.streamer(with_phase=False)
        weight = plant.weight_n
        for _ in range(8):
            start = streamer.next_start_ns
            c = plant.run(prescribed_impedance())
            internal.append((start, c.features, c.fell))
            stream += streamer.cycle(plant.last_result)
    return internal, stream, weight


class Device:
    """Publishes a stream as a knee does: a JointState and a WrenchStamped per sample."""

    def __init__(self, context):
        self.node = Node("knee", context=context)
        self.state = self.node.create_publisher(JointState, KNEE_STATE, KNEE_STREAM_QOS)
        self.load = self.node.create_publisher(WrenchStamped, KNEE_LOAD, KNEE_STREAM_QOS)
        self.features: list[GaitFeatures] = []
        self.node.create_subscription(GaitFeatures, FEATURES, self.features.append, LATCHED_SUB_QOS)

    def send(self, sample, weight, load_first=False):
        sec, nsec = divmod(sample.stamp_ns, 1_000_000_000)
        js = JointState(name=["hip", "knee"], position=[0.0, sample.theta], velocity=[0.0, sample.omega])
        js.header.stamp.sec, js.header.stamp.nanosec = sec, nsec
        w = WrenchStamped()
        w.header.stamp.sec, w.header.stamp.nanosec = sec, nsec
        w.wrench.force.z = sample.load * weight
        order = ((self.load, w), (self.state, js))
        for pub, msg in order if load_first else order[::-1]:
            pub.publish(msg)


def _run(ros_context, executor, spin, stream, weight):
    node = start_lifecycle(GaitCycles(GaitCycleConfig(weight_n=weight, body_weight=0.1), context=ros_context))
    dev = Device(ros_context)
    executor.add_node(node)
    executor.add_node(dev.node)
    assert spin(lambda: dev.node.count_subscribers(KNEE_STATE) and dev.node.count_subscribers(KNEE_LOAD)
                and dev.node.count_publishers(FEATURES))
    for k, s in enumerate(stream):
        dev.send(s, weight, load_first=k % 3 == 0)  # the two topics interleave either way
        if k % 20 == 19 or k == len(stream) - 1:  # within the queues' depth
            assert spin(lambda k=k: node.received[:2] == [k + 1, k + 1])
    assert spin(lambda: len(dev.features) >= len(node.published))
    return node, dev


def test_the_node_publishes_the_walkers_features_from_its_stream(ros_context, executor, spin, walked):
    internal, stream, weight = walked
    node, dev = _run(ros_context, executor, spin, stream, weight)
    assert node.pairing.dropped == 0 and node.segmenter.dropped == 0
    assert len(dev.features) == len(node.published) >= len(internal) - 4  # the phase rules' sync
    targets = FeatureSpec().targets
    for msg, c in zip(dev.features, node.published, strict=True):
        assert msg.cycle == c.index and not msg.invalid and not msg.fell
        assert msg.body_weight == pytest.approx(0.1)
        start, features, fell = next(x for x in internal if x[0] == c.start_ns)
        assert not fell
        got = np.stack([msg.peak_angle, msg.duration], axis=1)
        assert np.allclose(got, features, atol=1e-9, rtol=0)  # the walker's own rate: the same samples
        assert np.allclose(np.stack([msg.peak_angle_error, msg.duration_error], axis=1), got - targets)


def test_a_damaged_cycle_is_published_invalid_with_zero_features(ros_context, executor, spin, walked):
    internal, stream, weight = walked
    s = list(stream)
    bad = len(s) // 2
    for k in range(bad, bad + 10):
        s[k] = type(s[k])(s[k].stamp_ns, math.nan, s[k].omega, s[k].load, s[k].phase)
    node, dev = _run(ros_context, executor, spin, s, weight)
    hit = [m for m, c in zip(dev.features, node.published, strict=True)
           if c.start_ns <= s[bad].stamp_ns < c.end_ns]
    assert len(hit) == 1 and hit[0].invalid and "non-finite" in hit[0].invalid_reason
    assert not any(hit[0].peak_angle) and not any(hit[0].duration_error)
    assert sum(not m.invalid for m in dev.features) >= 2


def test_the_weight_must_be_given(ros_context):
    with pytest.raises(ValueError, match="weight_n"):
        GaitCycles(GaitCycleConfig(), context=ros_context)


@pytest.mark.serial  # the sim streams in real time: on a busy machine samples go missing (seen once)
@pytest.mark.parametrize("rate, device_phase", [(500.0, False), (250.0, True)],
                         ids=["500Hz-phase-rules", "250Hz-device-phase"])
def test_the_gait_sim_streams_and_the_node_gives_its_features(ros_context, executor, spin, rate,
                                                              device_phase):
    """The gait sim's stream (parameter stream) through the gait-cycle node: every cycle the node
    publishes is one the sim walked, with its features to 1e-9 at the walker's rate with the phase
    rules, within 0.1 deg and 4 ms at 250 Hz with the device's phase (knee_phase, no load); cycles
    without a command (the node's first ones, while it gets in step) are walked on after
    stream_wait."""
    from rlks_msgs.msg import ImpedanceCommand

    from rlks_ros.rosutil import COMMAND, STREAM_QOS, fill_impedance
    from sim_nodes.gait_node import GaitSim, GaitSimConfig

    sim = GaitSim(GaitSimConfig(body_weight=0.1, seed=3, variability=1.0, stream=True, features=True,
                                stream_rate_hz=rate, stream_phase=device_phase, stream_wait=0.5,
                                max_cycles=0, wait_for_tuner=True), context=ros_context)
    start_lifecycle(sim)
    node = GaitCycles(GaitCycleConfig(weight_n=sim.plant.weight_n, rate_hz=rate, load=not device_phase,
                                      phase=device_phase), context=ros_context,
                      cli_args=["--ros-args", "-r", f"{FEATURES}:=stream_features"])
    start_lifecycle(node)
    tuner = Node("stub_tuner", context=ros_context)
    sim_features: list[GaitFeatures] = []
    stream_features: list[GaitFeatures] = []
    tuner.create_subscription(GaitFeatures, FEATURES, sim_features.append, LATCHED_SUB_QOS)
    cmd = tuner.create_publisher(ImpedanceCommand, COMMAND, STREAM_QOS)

    def answer(msg):
        stream_features.append(msg)
        out = ImpedanceCommand(cycle=msg.cycle)
        fill_impedance(out, sim.initial)
        cmd.publish(out)

    tuner.create_subscription(GaitFeatures, "stream_features", answer, LATCHED_SUB_QOS)
    for n in (sim, node, tuner):
        executor.add_node(n)
    assert spin(lambda: len(stream_features) >= 4, timeout=20.0)
    sim.stop()
    walked = [np.stack([m.peak_angle, m.duration], axis=1) for m in sim_features]
    tol = np.array([1e-9, 1e-9]) if not device_phase else np.array([np.radians(0.1), 0.004 + 1e-9])
    at = []
    for m in stream_features:
        assert not m.invalid and not m.fell
        got = np.stack([m.peak_angle, m.duration], axis=1)
        same = [k for k, w in enumerate(walked) if np.all(np.abs(got - w) <= tol)]
        assert len(same) == 1, "a cycle the sim did not walk"
        at.append(same[0])
    assert at == list(range(at[0], at[0] + len(at)))  # one after the other, none lost
    assert sim.walked_on == list(range(1, at[0] + 1))  # the node's first cycles, walked on
