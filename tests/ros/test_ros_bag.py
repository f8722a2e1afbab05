"""rlks_ros.bag: ros2-profile MCAP writing, reading, crash safety and info()."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rlks_msgs.msg import GaitFeatures, ImpedanceCommand, TunerStatus

from rlks_ros import bag


def gait(cycle: int) -> GaitFeatures:
    msg = GaitFeatures(
        cycle=cycle,
        peak_angle=[-0.30 - cycle * 1e-3, -0.04, -1.02, -0.05],
        duration=[0.11, 0.27, 0.31, 0.26],
        peak_angle_error=[0.01, -0.02, 0.03, -0.04],
        duration_error=[0.001, 0.002, -0.003, 0.004],
        fell=cycle % 7 == 6,
        failure_reason="fall" if cycle % 7 == 6 else "",
        body_weight=0.10,
    )
    msg.header.stamp.sec = 100 + cycle
    msg.header.stamp.nanosec = 250_000_000
    msg.header.frame_id = "walker"
    return msg


def command(cycle: int) -> ImpedanceCommand:
    return ImpedanceCommand(
        cycle=cycle, stiffness=[3.3, 0.27, 0.08, 0.045], damping=[0.08, 0.078, 0.0088, 0.0058],
        equilibrium_angle=[-0.43, -0.0495, -1.077, -0.2798],
    )


def status(cycle: int) -> TunerStatus:
    return TunerStatus(
        cycle=cycle, iteration=cycle // 2, trial=1, alpha=0.5 ** (cycle // 2),
        cost=[0.1, 0.2, 0.3, 0.4], events=TunerStatus.EVENT_PAUSED if cycle == 2 else 0,
        in_tolerance=[True, False, True, False],
        clipped=[i % 5 == 0 for i in range(12)], success=False, knowledge_available=True,
        paused=False, awaiting_approval=cycle == 3, message=f"cycle {cycle}",
    )


def write_sample(path: Path, cycles: int = 5) -> list[tuple[str, object]]:
    """A bag of the three tuner topics; returns the (topic, message) list in write order."""
    written = []
    offered = [QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)]
    with bag.McapBagWriter(path) as writer:
        writer.add_topic("/tuner/status", TunerStatus, qos_profiles=offered)
        for c in range(cycles):
            for topic, msg in (("/gait_features", gait(c)), ("/impedance_command", command(c)),
                               ("/tuner/status", status(c))):
                writer.write(topic, msg)
                written.append((topic, msg))
    return written


def test_round_trip_decodes_equal(tmp_path):
    path = tmp_path / "run.mcap"
    written = write_sample(path)
    read = list(bag.read_messages(path))
    assert [(m.topic, m.message) for m in read] == written
    assert {m.type_name for m in read} == {
        "rlks_msgs/msg/GaitFeatures", "rlks_msgs/msg/ImpedanceCommand",
        "rlks_msgs/msg/TunerStatus",
    }
    for m in read:
        assert m.to_ros() == m.message
    # publish time is the header stamp when set, else the log time
    first_gait = read[0]
    assert first_gait.publish_time_ns == 100 * 10**9 + 250_000_000
    assert read[1].publish_time_ns == read[1].log_time_ns
    times = [m.log_time_ns for m in read]
    assert times == sorted(times)
    only_cmd = list(bag.read_messages(path, topics="/impedance_command", decode="none"))
    assert len(only_cmd) == 5 and all(m.message is None and m.data for m in only_cmd)


def test_nan_and_large_values_round_trip(tmp_path):
    path = tmp_path / "nan.mcap"
    msg = TunerStatus(alpha=math.nan, cost=[math.nan, math.inf, -1e300, 0.0])
    with bag.McapBagWriter(path, flush_period=None) as writer:
        writer.write("status", msg)
    (got,) = [m.message for m in bag.read_messages(path)]
    assert math.isnan(got.alpha) and math.isnan(got.cost[0])
    assert list(got.cost[1:]) == [math.inf, -1e300, 0.0]


def test_ros2_profile_schema_and_channel_metadata(tmp_path):
    path = tmp_path / "run.mcap"
    write_sample(path, cycles=1)
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
    schemas = {s.name: s for s in summary.schemas.values()}
    assert set(schemas) == {
        "rlks_msgs/msg/GaitFeatures", "rlks_msgs/msg/ImpedanceCommand",
        "rlks_msgs/msg/TunerStatus",
    }
    text = schemas["rlks_msgs/msg/GaitFeatures"].data.decode()
    assert all(s.encoding == "ros2msg" for s in schemas.values())
    assert text.startswith("# Features of one gait cycle")
    assert "float64[4] peak_angle" in text
    sep = "\n" + "=" * 80 + "\n"
    assert f"{sep}MSG: std_msgs/Header\n" in text
    assert f"{sep}MSG: builtin_interfaces/Time\n" in text
    assert "builtin_interfaces/Time stamp" in text and "uint32 nanosec" in text
    assert text.count(sep) == 2  # each dependency once
    assert text == bag.message_definition("rlks_msgs/msg/GaitFeatures")
    channels = {c.topic: c for c in summary.channels.values()}
    assert set(channels) == {"/gait_features", "/impedance_command", "/tuner/status"}
    for c in channels.values():
        assert c.message_encoding == "cdr"
        assert c.metadata["topic_type_hash"].startswith("RIHS01_")
        assert "offered_qos_profiles" in c.metadata
    qos = channels["/tuner/status"].metadata["offered_qos_profiles"]
    assert qos.startswith("- history: keep_last\n  depth: 10\n  reliability: reliable\n")
    assert "durability: transient_local" in qos and "deadline:\n    sec: 0\n    nsec: 0" in qos
    assert channels["/gait_features"].metadata["offered_qos_profiles"] == "[]"
    assert channels["/gait_features"].metadata["topic_type_hash"] == bag.type_hash(
        "rlks_msgs/msg/GaitFeatures")


def test_definition_of_a_common_interface_and_type_names():
    text = bag.message_definition("geometry_msgs/msg/PoseStamped")
    for dep in ("std_msgs/Header", "builtin_interfaces/Time", "geometry_msgs/Pose",
                "geometry_msgs/Point", "geometry_msgs/Quaternion"):
        assert f"\nMSG: {dep}\n" in text
    assert bag.type_name_of(GaitFeatures) == "rlks_msgs/msg/GaitFeatures"
    assert bag.type_name_of(GaitFeatures()) == "rlks_msgs/msg/GaitFeatures"
    assert bag.type_name_of("rlks_msgs/GaitFeatures") == "rlks_msgs/msg/GaitFeatures"
    assert bag.get_message_class("rlks_msgs/msg/TunerStatus") is TunerStatus
    with pytest.raises(ValueError, match="pkg/msg/Type"):
        bag.type_name_of("not a type")
    with pytest.raises(ImportError, match="no_such_pkg"):
        bag.get_message_class("no_such_pkg/msg/X")
    with pytest.raises(FileNotFoundError, match="Nope"):
        bag.message_definition("rlks_msgs/msg/Nope")


def test_opens_with_mcap_ros2_decoder(tmp_path):
    """What Foxglove-style readers do: decode from the schema text alone."""
    path = tmp_path / "run.mcap"
    written = write_sample(path, cycles=3)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        decoded = list(reader.iter_decoded_messages(log_time_order=False))
    assert len(decoded) == len(written)
    for (topic, msg), item in zip(written, decoded, strict=True):
        assert item.channel.topic == topic
        _assert_same_fields(item.decoded_message, msg)
    # and through bag.read_messages(decode="dynamic")
    for (_topic, msg), item in zip(written, bag.read_messages(path, decode="dynamic"),
                                   strict=True):
        _assert_same_fields(item.message, msg)


def _assert_same_fields(dynamic, ros_msg):
    for name in ros_msg.get_fields_and_field_types():
        want, got = getattr(ros_msg, name), getattr(dynamic, name)
        if name == "header":
            assert (got.stamp.sec, got.stamp.nanosec, got.frame_id) == (
                want.stamp.sec, want.stamp.nanosec, want.frame_id)
        elif isinstance(want, (str, bool, int, float)):
            assert got == want, name
        else:
            assert list(got) == list(want), name


def test_info_counts_and_text(tmp_path):
    path = tmp_path / "run.mcap"
    write_sample(path, cycles=4)
    summary = bag.info(path)
    assert summary["complete"] and not summary["truncated"]
    assert summary["profile"] == "ros2"
    assert summary["message_count"] == 12
    counts = {t["topic"]: (t["type"], t["message_count"]) for t in summary["topics"]}
    assert counts == {
        "/gait_features": ("rlks_msgs/msg/GaitFeatures", 4),
        "/impedance_command": ("rlks_msgs/msg/ImpedanceCommand", 4),
        "/tuner/status": ("rlks_msgs/msg/TunerStatus", 4),
    }
    assert summary["start_time_ns"] <= summary["end_time_ns"]
    assert summary["duration_s"] == pytest.approx(
        (summary["end_time_ns"] - summary["start_time_ns"]) / 1e9)
    text = bag.format_info(summary)
    assert "Messages:          12" in text and "State:             complete" in text
    assert "/tuner/status" in text and "Count: 4" in text and "reliable/transient_local" in text

    empty = tmp_path / "empty.mcap"
    bag.McapBagWriter(empty).close()
    e = bag.info(empty)
    assert e["complete"] and e["message_count"] == 0 and e["start_time_ns"] is None
    assert "Messages:          0" in bag.format_info(e)


def test_unclosed_writer_file_reads_and_counts(tmp_path):
    path = tmp_path / "open.mcap"
    writer = bag.McapBagWriter(path, flush_period=None)
    for c in range(3):
        writer.write("/gait_features", gait(c))
    writer.add_metadata("run", {"seed": "7"})
    writer.flush()  # the file now lacks only its summary
    try:
        assert [m.message.cycle for m in bag.read_messages(path)] == [0, 1, 2]
        summary = bag.info(path)
        assert not summary["complete"] and summary["message_count"] == 3
        assert summary["metadata"] == ["run"]
        assert "incomplete" in bag.format_info(summary)
    finally:
        writer.close()
    assert bag.info(path)["complete"]
    assert bag.info(path)["metadata"] == ["run"]


def test_truncated_file_reads_a_prefix_at_every_cut(tmp_path):
    path = tmp_path / "full.mcap"
    with bag.McapBagWriter(path, flush_period=None) as writer:
        for c in range(8):
            writer.write("/gait_features", gait(c))
            writer.flush()  # one chunk per message
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    seen = set()
    for size in range(16, len(data), max(1, len(data) // 97)):
        cut.write_bytes(data[:size])
        cycles = [m.message.cycle for m in bag.read_messages(cut)]
        assert cycles == list(range(len(cycles))), size
        assert bag.info(cut)["message_count"] == len(cycles)
        seen.add(len(cycles))
    assert len(seen) >= 5  # the cuts landed across many chunks
    not_mcap = tmp_path / "x.mcap"
    not_mcap.write_bytes(b"hello, not an mcap file")
    with pytest.raises(Exception, match="not an MCAP file"):
        list(bag.read_messages(not_mcap))


_CHILD = textwrap.dedent(
    """
    import sys, time
    from rlks_msgs.msg import GaitFeatures
    from rlks_ros.bag import McapBagWriter
    writer = McapBagWriter(sys.argv[1], flush_period=0.25)
    mode = sys.argv[2]
    i = 0
    while True:
        if mode == "burst" and i == 5:
            print("idle", flush=True)
            time.sleep(60)
        writer.write("/gait_features", GaitFeatures(cycle=i))
        print(i, flush=True)
        i += 1
        time.sleep(0.02)
    """
)


def _start_child(path: Path, mode: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-c", _CHILD, str(path), mode], stdout=subprocess.PIPE, text=True,
        cwd=Path(__file__).resolve().parents[2],
    )


def test_sigkilled_writer_leaves_a_readable_file(tmp_path):
    """Writing continuously and killed with SIGKILL: every message written more than a
    second before the kill is in the file."""
    path = tmp_path / "killed.mcap"
    child = _start_child(path, "continuous")
    seen_at: dict[int, float] = {}
    try:
        while len(seen_at) < 60:
            line = child.stdout.readline()
            assert line, "the writer process died"
            seen_at[int(line)] = time.monotonic()
        os.kill(child.pid, signal.SIGKILL)
        killed_at = time.monotonic()
    finally:
        child.kill()
        child.wait(timeout=10)
    assert child.returncode == -signal.SIGKILL
    must_have = {i for i, t in seen_at.items() if t < killed_at - 1.0}
    assert must_have
    cycles = [m.message.cycle for m in bag.read_messages(path)]
    assert cycles == list(range(len(cycles)))
    assert must_have <= set(cycles)
    summary = bag.info(path)
    assert not summary["complete"] and summary["message_count"] == len(cycles)


def test_sigkilled_idle_writer_flushed_its_last_messages(tmp_path):
    """The flush thread, not the next write, gets the last messages to the file."""
    path = tmp_path / "idle.mcap"
    child = _start_child(path, "burst")
    try:
        lines = [child.stdout.readline().strip() for _ in range(6)]
        assert lines[-1] == "idle", lines
        time.sleep(1.0)
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.kill()
        child.wait(timeout=10)
    assert [m.message.cycle for m in bag.read_messages(path)] == [0, 1, 2, 3, 4]


def test_writer_rejects_bad_use(tmp_path):
    with pytest.raises(ValueError, match="compression"):
        bag.McapBagWriter(tmp_path / "a.mcap", compression="gzip")
    with bag.McapBagWriter(tmp_path / "b.mcap", compression="none") as writer:
        writer.add_topic("/x", GaitFeatures)
        assert writer.add_topic("/x", "rlks_msgs/msg/GaitFeatures") == writer.add_topic(
            "/x", GaitFeatures)
        with pytest.raises(ValueError, match="already recorded"):
            writer.add_topic("/x", TunerStatus)
        with pytest.raises(KeyError, match="add_topic"):
            writer.write_serialized("/y", b"\x00\x01\x00\x00")
        writer.write("/x", gait(1))
        assert writer.message_counts == {"/x": 1}
    assert writer.closed
    with pytest.raises(ValueError, match="closed"):
        writer.write("/x", gait(2))
    writer.close()  # idempotent
    assert [m.message for m in bag.read_messages(tmp_path / "b.mcap")] == [gait(1)]
