"""MCAP recording and reading with the ros2 profile (the format rosbag2 and Foxglove read).

Writing (:class:`McapBagWriter`): header profile ``ros2``; one channel per topic with message
encoding ``cdr``; one schema per type, named ``pkg/msg/Type``, encoding ``ros2msg``, whose data
is the type's ``.msg`` text with every nested definition appended (each after a line of 80
``=`` and a line ``MSG: pkg/Type``, as rosbag2's local message-definition source does); channel
metadata ``offered_qos_profiles`` (YAML, as rosbag2 Jazzy writes it) and ``topic_type_hash``
(the RIHS01 hash rosidl generated). The file is written incrementally: a background thread
finishes the open chunk and flushes it to the OS every ``flush_period`` seconds, so a writer
killed with SIGKILL leaves a file readable up to its last flush.

Reading (:func:`read_messages`, :class:`BagMessage`): streams every record in file order, so
files without a summary (a writer that never called ``close``) read the same as finished ones;
a truncated tail is skipped. Messages decode to rclpy message objects (``decode="ros"``, needs
the type installed), to mcap_ros2's dynamic objects built from the schema text
(``decode="dynamic"``, what Foxglove-style readers do), or stay raw CDR bytes
(``decode="none"``).

Summary (:func:`info`, :func:`format_info`): topics, types, message counts, start/end time and
duration, for ``rlks bag info BAG``.

Note: rclpy leaves CDR padding bytes uninitialised, so compare decoded messages, not bytes.
"""

from __future__ import annotations

from rlks_ros.bag.info import format_info, info
from rlks_ros.bag.reader import BagMessage, read_attachments, read_channels, read_messages, read_metadata
from rlks_ros.bag.types import (
    get_message_class,
    has_leading_header,
    header_stamp_ns,
    message_definition,
    type_hash,
    type_name_of,
)
from rlks_ros.bag.writer import McapBagWriter, offered_qos, qos_profiles_yaml

__all__ = [
    "BagMessage",
    "McapBagWriter",
    "format_info",
    "get_message_class",
    "has_leading_header",
    "header_stamp_ns",
    "info",
    "message_definition",
    "offered_qos",
    "qos_profiles_yaml",
    "read_attachments",
    "read_channels",
    "read_messages",
    "read_metadata",
    "type_hash",
    "type_name_of",
]
