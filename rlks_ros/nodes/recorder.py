"""Recorder node: writes every message of a list of topics into an MCAP file (ros2 profile).

Subscribes with ``raw=True``, so the CDR bytes go straight into the file with no
deserialize/serialize round trip. Per message: log time = receive time on the node's clock
(so ``use_sim_time`` gives sim-time bags, as with rosbag2); publish time = ``header.stamp``
when the type starts with a ``std_msgs/Header`` whose stamp is set, else the publisher's
source timestamp, else the receive time. A topic's channel is created at its first message,
when its publishers are known, so the channel carries their offered QoS profiles as rosbag2
does. The file is flushed every ``flush_period`` seconds and closed (summary written) by
``destroy_node``.

Topic names are relative by default (``gait_features``), so a namespace on the node moves
the whole recording. Run alone as::

    python -m rlks_ros.nodes.recorder --ros-args -p output_path:=run.mcap \\
        -p "topics:=['gait_features:rlks_msgs/msg/GaitFeatures']"
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from rlks_ros.bag import (
    McapBagWriter,
    get_message_class,
    has_leading_header,
    header_stamp_ns,
    type_name_of,
)
from rlks_ros.rosutil import spin_node

__all__ = ["Recorder", "RecorderConfig", "main"]


def _param(doc: str, **descriptor: Any) -> dict[str, Any]:
    return {"doc": doc, "descriptor": descriptor}


@dataclass(frozen=True)
class RecorderConfig:
    """Defaults of the recorder; each field is a read-only ROS parameter of the same name."""

    output_path: str = field(default="", metadata=_param(
        "MCAP file to write; empty: rlks_<UTC time>.mcap in the working directory"))
    topics: tuple[str, ...] = field(default=(), metadata=_param(
        "topics to record, each 'name:pkg/msg/Type'; relative names resolve in the node's "
        "namespace"))
    flush_period: float = field(default=0.5, metadata=_param(
        "longest time recorded data waits before it reaches the file, i.e. what a killed "
        "recorder can lose (s)",
        floating_point_range=[FloatingPointRange(from_value=0.01, to_value=10.0)]))
    qos_depth: int = field(default=100, metadata=_param(
        "history depth of each subscription (messages)",
        integer_range=[IntegerRange(from_value=1, to_value=100000, step=1)]))
    best_effort: bool = field(default=False, metadata=_param(
        "subscribe best-effort (matches every publisher, may drop) instead of reliable"))
    compression: str = field(default="zstd", metadata=_param(
        "chunk compression", additional_constraints="one of: zstd, lz4, none"))
    transient_local_topics: tuple[str, ...] = field(default=(), metadata=_param(
        "topics (names as in 'topics') subscribed with durability transient_local, so the last "
        "message of a latched publisher that was sent before the recorder matched is recorded "
        "too; they only match transient_local publishers"))


TopicSpec = tuple[str, Any]
"""(topic name, message class or ``pkg/msg/Type``)."""


@dataclass
class _Topic:
    """One recorded topic: the name as configured and as resolved by the node."""

    name: str
    type_name: str
    has_header: bool = False
    registered: bool = False
    resolved: str = ""


def _topic_string(spec: TopicSpec | str) -> str:
    if isinstance(spec, str):
        return spec
    name, msg_type = spec
    return f"{name}:{type_name_of(msg_type)}"


def _parse_topic(text: str) -> _Topic:
    name, sep, type_name = text.partition(":")
    if not sep or not name.strip() or not type_name.strip():
        raise ValueError(
            f"parameter 'topics': entry {text!r} is not of the form 'name:pkg/msg/Type'"
        )
    type_name = type_name_of(type_name.strip())
    return _Topic(name.strip(), type_name, has_header=has_leading_header(type_name))


class Recorder(Node):
    """Records topics into one MCAP file until the node is destroyed.

    ``output_path`` and ``topics`` given here (topics as ``(name, type)`` pairs, the type a
    message class or ``pkg/msg/Type``, or as ``'name:pkg/msg/Type'`` strings) become the
    defaults of the parameters of the same name; parameter overrides still win.
    """

    def __init__(
        self,
        output_path: str | os.PathLike[str] | None = None,
        topics: Sequence[TopicSpec | str] | None = None,
        *,
        config: RecorderConfig | None = None,
        node_name: str = "recorder",
        tap: Callable[[str, str, bytes, int], None] | None = None,
        **node_kwargs: Any,
    ) -> None:
        """``tap(topic, type_name, cdr_bytes, log_time_ns)``: also called with every message
        recorded (the session's live view)."""
        super().__init__(node_name, **node_kwargs)
        self._tap = tap
        cfg = config or RecorderConfig()
        if output_path is not None:
            cfg = dataclasses.replace(cfg, output_path=os.fspath(output_path))
        if topics is not None:
            cfg = dataclasses.replace(cfg, topics=tuple(_topic_string(t) for t in topics))
        self._writer: McapBagWriter | None = None
        try:
            self._setup(cfg)
        except Exception:
            self.destroy_node()  # a half-built node must not linger in the context
            raise
        self.get_logger().info(
            f"recording to {self._writer.path}: "
            + ", ".join(f"{t.resolved} [{t.type_name}]" for t in self._topics)
        )

    def _setup(self, cfg: RecorderConfig) -> None:
        p = self._declare_parameters(cfg)

        if not p["topics"]:
            raise ValueError(
                "parameter 'topics' is empty: give at least one 'name:pkg/msg/Type'"
            )
        if p["compression"] not in ("zstd", "lz4", "none"):
            raise ValueError(
                f"parameter 'compression' is {p['compression']!r}: allowed zstd, lz4, none"
            )
        self._topics = [_parse_topic(entry) for entry in p["topics"]]
        self._qos = QoSProfile(
            depth=p["qos_depth"],
            reliability=(
                ReliabilityPolicy.BEST_EFFORT if p["best_effort"] else ReliabilityPolicy.RELIABLE
            ),
        )
        path = p["output_path"] or (
            f"rlks_{_dt.datetime.now(_dt.UTC).strftime('%Y%m%dT%H%M%SZ')}.mcap"
        )
        # Classes first: an unknown type fails here, before a file is created.
        classes = [get_message_class(t.type_name) for t in self._topics]
        self._writer = McapBagWriter(
            path, flush_period=p["flush_period"], compression=p["compression"]
        )
        latched = set(p["transient_local_topics"] or ())
        unknown = latched - {t.name for t in self._topics}
        if unknown:
            raise ValueError(
                f"parameter 'transient_local_topics': {sorted(unknown)} are not in 'topics'"
            )
        latched_qos = QoSProfile(
            depth=self._qos.depth, reliability=self._qos.reliability,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        for topic, cls in zip(self._topics, classes, strict=True):
            qos = latched_qos if topic.name in latched else self._qos
            sub = self.create_subscription(
                cls, topic.name, partial(self._on_message, topic), qos, raw=True
            )
            topic.resolved = sub.topic_name

    def _declare_parameters(self, cfg: RecorderConfig) -> dict[str, Any]:
        values = {}
        for f in dataclasses.fields(cfg):
            default = getattr(cfg, f.name)
            if isinstance(default, tuple):
                # An empty list has no parameter type of its own: declare the type instead.
                default = list(default) if default else Parameter.Type.STRING_ARRAY
            descriptor = ParameterDescriptor(
                description=f.metadata["doc"], read_only=True, **f.metadata["descriptor"]
            )
            self.declare_parameter(f.name, default, descriptor)
            param = self.get_parameter_or(f.name, None)
            values[f.name] = param.value if param is not None else None
        return values

    def _on_message(self, topic: _Topic, data: bytes, info: dict[str, Any]) -> None:
        log_time = self.get_clock().now().nanoseconds
        if not topic.registered:
            offered = [i.qos_profile for i in self.get_publishers_info_by_topic(topic.resolved)]
            # The publisher of the first message is normally discovered by now; should
            # discovery lag, store the subscription's own profile instead.
            self._writer.add_topic(
                topic.resolved, topic.type_name, qos_profiles=offered or [self._qos]
            )
            topic.registered = True
        stamp = header_stamp_ns(data) if topic.has_header else None
        self._writer.write_serialized(
            topic.resolved, data, log_time_ns=log_time,
            publish_time_ns=stamp or info.get("source_timestamp") or log_time,
            sequence=info.get("publication_sequence_number") or 0,
        )
        if self._tap is not None:
            self._tap(topic.resolved, topic.type_name, data, log_time)

    @property
    def path(self) -> Path:
        """The MCAP file being written."""
        return self._writer.path

    @property
    def message_count(self) -> int:
        """Messages recorded so far."""
        return self._writer.message_count

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages recorded so far, per fully qualified topic."""
        return self._writer.message_counts

    def flush(self) -> None:
        """Hand everything recorded so far to the file now."""
        self._writer.flush()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Write a key-value metadata record into the file (e.g. the run's configuration)."""
        self._writer.add_metadata(name, data)

    def add_attachment(self, name: str, data: bytes, media_type: str = "application/octet-stream") -> None:
        """Write a file into the bag as an MCAP attachment (e.g. the session's knowledge)."""
        self._writer.add_attachment(name, data, media_type)

    def destroy_node(self) -> None:
        """Close the file (summary written), then destroy the node."""
        if self._writer is not None:
            self._writer.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """``rlks-recorder --ros-args --params-file rlks_ros/params/recorder.yaml -p output_path:=b.mcap``"""
    spin_node(Recorder, args)


if __name__ == "__main__":
    main()
