"""The recorder node records what another node publishes, on a SingleThreadedExecutor."""

from __future__ import annotations

import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rlks_msgs.msg import GaitFeatures, ImpedanceCommand, TunerStatus

from rlks_ros import bag
from rlks_ros.nodes.recorder import Recorder, RecorderConfig

TOPICS = [
    ("gait_features", GaitFeatures),
    ("impedance_command", "rlks_msgs/msg/ImpedanceCommand"),
    ("tuner/status", TunerStatus),
]


def test_records_messages_published_by_another_node(tmp_path, ros_context, executor, spin):
    ns = "/walker1"
    path = tmp_path / "run.mcap"
    recorder = Recorder(path, TOPICS, namespace=ns, context=ros_context)
    source = Node("gait_sim", namespace=ns, context=ros_context)
    status_qos = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pubs = {
        "gait": source.create_publisher(GaitFeatures, "gait_features", 10),
        "cmd": source.create_publisher(ImpedanceCommand, "impedance_command", 10),
        "status": source.create_publisher(TunerStatus, "tuner/status", status_qos),
    }
    # Outside the namespace: must not be recorded.
    stray = source.create_publisher(GaitFeatures, "/gait_features", 10)
    executor.add_node(recorder)
    executor.add_node(source)

    # Publish until the first message arrives (discovery), then a known sequence.
    first = GaitFeatures(cycle=999)
    assert spin(lambda: recorder.message_count > 0, timeout=10.0,
                step=lambda: pubs["gait"].publish(first))
    spin(lambda: False, timeout=0.1)
    warmup = recorder.message_count
    sent = []
    for cycle in range(10):
        msg = GaitFeatures(cycle=cycle, peak_angle=[0.1 * cycle, 0.0, -1.0, 0.0], fell=False)
        msg.header.stamp.sec = 1000 + cycle
        pubs["gait"].publish(msg)
        stray.publish(GaitFeatures(cycle=cycle + 500))
        pubs["cmd"].publish(ImpedanceCommand(cycle=cycle, stiffness=[1.0, 2.0, 3.0, 4.0]))
        pubs["status"].publish(TunerStatus(cycle=cycle, alpha=0.5, message="ok"))
        sent.append(msg)
        spin(lambda: False, timeout=0.01)
    assert spin(lambda: recorder.message_count >= warmup + 30, timeout=10.0)
    counts = recorder.message_counts
    assert counts["/walker1/gait_features"] == warmup + 10
    assert counts["/walker1/impedance_command"] == 10
    assert counts["/walker1/tuner/status"] == 10
    assert "/gait_features" not in counts
    assert recorder.path == path

    executor.remove_node(recorder)
    recorder.destroy_node()  # closes the file: summary written

    summary = bag.info(path)
    assert summary["complete"]
    assert summary["message_count"] == warmup + 30
    by_topic = {t["topic"]: t for t in summary["topics"]}
    assert by_topic["/walker1/tuner/status"]["type"] == "rlks_msgs/msg/TunerStatus"
    assert by_topic["/walker1/impedance_command"]["message_count"] == 10

    gait_msgs = [m for m in bag.read_messages(path, "/walker1/gait_features")
                 if m.message.cycle != 999]
    assert [m.message for m in gait_msgs] == sent
    for m, msg in zip(gait_msgs, sent, strict=True):
        assert m.publish_time_ns == msg.header.stamp.sec * 10**9  # header stamp
        assert m.log_time_ns > 0
    cmds = list(bag.read_messages(path, "/walker1/impedance_command"))
    assert [m.message.cycle for m in cmds] == list(range(10))
    assert all(m.publish_time_ns > 0 for m in cmds)  # source timestamp, no header stamp set
    assert [list(m.message.stiffness) for m in cmds] == [[1.0, 2.0, 3.0, 4.0]] * 10

    # The channel carries the publisher's offered QoS, as rosbag2 records it.
    with open(path, "rb") as f:
        from mcap.reader import make_reader

        channels = {c.topic: c for c in make_reader(f).get_summary().channels.values()}
    offered = channels["/walker1/tuner/status"].metadata["offered_qos_profiles"]
    assert "reliability: reliable" in offered and "durability: transient_local" in offered
    assert channels["/walker1/gait_features"].metadata["topic_type_hash"].startswith("RIHS01_")


def test_parameters_declared_with_descriptors(tmp_path, ros_context):
    path = tmp_path / "p.mcap"
    recorder = Recorder(
        context=ros_context,
        config=RecorderConfig(flush_period=0.2),
        parameter_overrides=[
            Parameter("output_path", value=str(path)),
            Parameter("topics", value=["gait_features:rlks_msgs/msg/GaitFeatures"]),
            Parameter("best_effort", value=True),
        ],
    )
    try:
        assert recorder.get_parameter("flush_period").value == 0.2
        assert recorder.get_parameter("best_effort").value is True
        assert recorder.path == path
        descriptor = recorder.describe_parameter("flush_period")
        assert descriptor.read_only and "(s)" in descriptor.description
        assert descriptor.floating_point_range[0].to_value == 10.0
        assert recorder.describe_parameter("qos_depth").integer_range[0].from_value == 1
        assert not recorder.set_parameters([Parameter("flush_period", value=1.0)])[0].successful
    finally:
        recorder.destroy_node()
    assert bag.info(path)["complete"]


def test_bad_configuration_is_rejected(tmp_path, ros_context):
    with pytest.raises(ValueError, match="topics"):
        Recorder(tmp_path / "a.mcap", [], context=ros_context)
    with pytest.raises(ValueError, match="name:pkg/msg/Type"):
        Recorder(tmp_path / "b.mcap", ["gait_features"], context=ros_context)
    with pytest.raises(ImportError, match="nope_msgs"):
        Recorder(tmp_path / "c.mcap", [("x", "nope_msgs/msg/X")], context=ros_context)
    assert not (tmp_path / "c.mcap").exists()
