"""The gait sim node: first cycle at start-up, one cycle per command, refusals, pacing."""

from __future__ import annotations

import time

import numpy as np
import pytest
from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rlks_msgs.msg import GaitFeatures, ImpedanceCommand, TunerStatus
from test_ros_helpers import wait

from rlks_ros.rosutil import (
    APPLIED,
    COMMAND,
    FEATURES,
    LATCHED_SUB_QOS,
    STATUS,
    STREAM_QOS,
    fill_impedance,
    start_lifecycle,
)
from sim_nodes.gait_node import GaitSim, GaitSimConfig


class Listener:
    def __init__(self, context):
        self.node = Node("listener", context=context)
        self.features: list[GaitFeatures] = []
        self.applied: list[ImpedanceCommand] = []
        self.times: list[float] = []
        self.node.create_subscription(GaitFeatures, FEATURES, self._on_features, LATCHED_SUB_QOS)
        self.node.create_subscription(ImpedanceCommand, APPLIED, self.applied.append, LATCHED_SUB_QOS)
        self.cmd = self.node.create_publisher(ImpedanceCommand, COMMAND, STREAM_QOS)

    def _on_features(self, msg):
        self.features.append(msg)
        self.times.append(time.monotonic())

    def send(self, impedance, cycle):
        msg = ImpedanceCommand(cycle=cycle)
        fill_impedance(msg, impedance)
        self.cmd.publish(msg)


def test_first_cycle_then_one_cycle_per_command(ros_context, executor, spin):
    gait = start_lifecycle(GaitSim(GaitSimConfig(body_weight=0.09, seed=4, init_noise=0.2),
                                   context=ros_context))
    lis = Listener(ros_context)
    executor.add_node(gait)
    executor.add_node(lis.node)
    assert spin(lambda: lis.features and lis.applied, timeout=5.0)
    f0, a0 = lis.features[0], lis.applied[0]
    assert f0.cycle == 0 and a0.cycle == 0 and f0.body_weight == pytest.approx(0.09)
    applied0 = np.stack([a0.stiffness, a0.damping, a0.equilibrium_angle], axis=1)
    assert np.array_equal(applied0, gait.initial)
    assert np.allclose(np.asarray(f0.peak_angle) - np.asarray(f0.peak_angle_error),
                       gait.plant.spec.targets[:, 0])
    assert f0.fell == bool(f0.failure_reason)

    imp = gait.initial * 1.01
    lis.send(imp, 0)
    assert spin(lambda: len(lis.features) == 2 and len(lis.applied) == 2)
    assert lis.features[1].cycle == 1
    assert np.allclose(lis.applied[1].stiffness, imp[:, 0])
    lis.send(imp, 7)  # answers a cycle that was never published: applied anyway (logged)
    assert spin(lambda: len(lis.features) == 3)
    bad = imp.copy()
    bad[1, 0] = -5.0  # negative stiffness: refused
    lis.send(bad, 2)
    wait(spin, 0.3)
    assert len(lis.features) == 3 and gait.refused == 1


def test_first_cycle_waits_for_the_tuner_and_the_recorder(ros_context, executor, spin):
    """No cycle until a tuner (features subscriber, command publisher) and a recorder (another
    command subscriber, a status subscriber) are there; with a short timeout it starts anyway."""
    gait = start_lifecycle(GaitSim(GaitSimConfig(wait_for_recorder=True), context=ros_context))
    executor.add_node(gait)
    wait(spin, 0.5)
    assert gait.cycle == -1 and len(gait.missing()) == 4, gait.missing()
    lis = Listener(ros_context)  # the tuner's side
    executor.add_node(lis.node)
    wait(spin, 0.8)
    assert gait.cycle == -1 and all("recorder" in m or "subscriber" in m for m in gait.missing())
    rec = Node("recorder", context=ros_context)
    rec.create_subscription(ImpedanceCommand, COMMAND, lambda m: None, STREAM_QOS)
    rec.create_subscription(GaitFeatures, FEATURES, lambda m: None, LATCHED_SUB_QOS)
    rec.create_subscription(TunerStatus, STATUS, lambda m: None, STREAM_QOS)
    executor.add_node(rec)
    assert spin(lambda: lis.features, timeout=5.0)
    assert gait.missing() == [] and lis.features[0].cycle == 0

    late = start_lifecycle(GaitSim(GaitSimConfig(wait_for_recorder=True, wait_timeout=0.3),
                                   context=ros_context, namespace="/nobody"))
    executor.add_node(late)
    assert spin(lambda: late.cycle == 0, timeout=5.0)  # started without them after 0.3 s


def test_real_time_factor_paces_the_cycles(ros_context, executor, spin):
    """A cycle starts no earlier than the previous one's simulated duration / r after the previous
    start; each is published after its plant run (tens of ms), so two publications can be closer
    than that by the earlier run's time (allowed: 0.1 s, a quarter of the pace here; unpaced they
    come one plant run apart)."""
    gait = start_lifecycle(GaitSim(GaitSimConfig(real_time_factor=2.5), context=ros_context))
    lis = Listener(ros_context)
    executor.add_node(gait)
    executor.add_node(lis.node)
    assert spin(lambda: lis.features, timeout=5.0)
    for k in range(2):
        lis.send(gait.initial, k)
        assert spin(lambda k=k: len(lis.features) == k + 2, timeout=5.0)
    gap = lis.times[2] - lis.times[1]
    pace = max(sum(lis.features[1].duration), 1.0 if lis.features[1].fell else 0.0) / 2.5
    assert gap >= pace - 0.1, (gap, pace)


def test_parameter_ranges(ros_context):
    with pytest.raises(InvalidParameterValueException):
        GaitSim(context=ros_context, parameter_overrides=[Parameter("body_weight", value=0.2)])
    with pytest.raises(ValueError, match="12"):
        GaitSim(context=ros_context, parameter_overrides=[Parameter("initial_impedance", value=[1.0, 2.0])])
    g = GaitSim(GaitSimConfig(autostart=False), context=ros_context)
    try:
        d = g.describe_parameter("real_time_factor")
        assert d.read_only and d.floating_point_range[0].to_value == 100.0
        assert g.cycle == -1
    finally:
        g.destroy_node()


def test_the_gait_sim_lifecycle_walks_again_after_cleanup(ros_context, executor, spin):
    """configure -> activate (cycle 0) -> deactivate -> cleanup (no plant, no topics) -> configure ->
    activate: a fresh plant publishes cycle 0 again."""
    gait = GaitSim(GaitSimConfig(autostart=False), context=ros_context)
    lis = Listener(ros_context)
    executor.add_node(gait)
    executor.add_node(lis.node)
    assert gait.plant is None and gait.count_publishers(gait.resolve_topic_name(FEATURES)) == 0
    start_lifecycle(gait)
    assert spin(lambda: lis.features, timeout=5.0) and lis.features[0].cycle == 0
    gait.trigger_deactivate()
    gait.trigger_cleanup()
    assert gait.plant is None
    wait(spin, 0.3)
    assert gait.count_publishers(gait.resolve_topic_name(FEATURES)) == 0
    start_lifecycle(gait)
    assert spin(lambda: len(lis.features) == 2, timeout=5.0) and lis.features[1].cycle == 0
