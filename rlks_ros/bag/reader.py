"""Reading MCAP bags, finished or not: messages, metadata, channels, attachments."""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import deserialize_message

from rlks_ros.bag.types import MCAP_MAGIC, get_message_class

Decode = Literal["ros", "dynamic", "none"]
"""How `read_messages` decodes: rclpy classes, mcap_ros2 dynamic objects, or raw CDR."""

# --------------------------------------------------------------------------------------------
# Reading


@dataclass(frozen=True)
class BagMessage:
    """One recorded message. Times are ns since the epoch of the recording clock."""

    topic: str
    type_name: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes = field(repr=False)
    message: Any = None
    """The decoded message (rclpy object, mcap_ros2 object), None with ``decode="none"``."""

    def to_ros(self) -> Any:
        """Deserialize ``data`` into the rclpy message class of ``type_name``."""
        return deserialize_message(self.data, get_message_class(self.type_name))


class _RecordScan:
    """Streams the records of an MCAP file, tolerating a truncated or summary-less tail."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.complete = False  # a footer was reached: the writer finished
        self.truncated = False  # the file ends inside a record (writer killed mid-write)
        self.error: str | None = None
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.header: Any = None

    def records(self) -> Iterator[Any]:
        with open(self.path, "rb") as f:
            magic = f.read(len(MCAP_MAGIC))
            if magic != MCAP_MAGIC:
                raise McapError(f"{self.path} is not an MCAP file (starts with {magic[:8]!r})")
            f.seek(0)
            it = StreamReader(f, validate_crcs=True).records
            while True:
                try:
                    record = next(it)
                except StopIteration:
                    return
                except Exception as exc:
                    # A record cut short (EndOfFile, struct.error, a zstd/lz4 error or a CRC
                    # mismatch on a cut chunk): everything before it was complete and its
                    # chunks CRC-checked, so stop there.
                    self.truncated = True
                    self.error = f"{type(exc).__name__}: {exc}".rstrip(": ")
                    return
                if isinstance(record, Schema):
                    self.schemas[record.id] = record
                elif isinstance(record, Channel):
                    self.channels[record.id] = record
                elif isinstance(record, Footer):
                    self.complete = True
                elif self.header is None and type(record).__name__ == "Header":
                    self.header = record
                yield record


def read_metadata(path: str | os.PathLike[str]) -> dict[str, dict[str, str]]:
    """The metadata records of an MCAP file (finished or not), by name."""
    return {r.name: dict(r.metadata) for r in _RecordScan(path).records() if isinstance(r, Metadata)}


def read_attachments(path: str | os.PathLike[str]) -> dict[str, bytes]:
    """The attachments of an MCAP file (finished or not), by name: their data."""
    return {r.name: bytes(r.data) for r in _RecordScan(path).records() if isinstance(r, Attachment)}


def read_channels(path: str | os.PathLike[str]) -> dict[str, dict[str, str]]:
    """Channel metadata by topic (offered_qos_profiles, topic_type_hash), finished or not."""
    return {r.topic: dict(r.metadata) for r in _RecordScan(path).records() if isinstance(r, Channel)}


def read_messages(
    path: str | os.PathLike[str],
    topics: Iterable[str] | str | None = None,
    *,
    decode: Decode = "ros",
) -> Iterator[BagMessage]:
    """Iterate the messages of an MCAP file in file order (for files this module writes, that
    is receive order), decoded as asked:

    - ``"ros"``: :attr:`BagMessage.message` is the rclpy message (the type must be installed);
    - ``"dynamic"``: an mcap_ros2 object built from the schema text alone;
    - ``"none"``: no decoding, only :attr:`BagMessage.data`.

    Works on files without a summary (writer killed): it stops silently at a cut-off tail.
    """
    if decode not in ("ros", "dynamic", "none"):
        raise ValueError(f"decode={decode!r}: allowed values are 'ros', 'dynamic', 'none'")
    wanted = {topics} if isinstance(topics, str) else (set(topics) if topics is not None else None)
    scan = _RecordScan(path)
    factory = None
    if decode == "dynamic":
        factory = DecoderFactory()
    ros_deserialize = deserialize_message if decode == "ros" else None
    for record in scan.records():
        if not isinstance(record, Message):
            continue
        channel = scan.channels.get(record.channel_id)
        if channel is None:
            raise McapError(f"{path}: message on unknown channel {record.channel_id}")
        if wanted is not None and channel.topic not in wanted:
            continue
        schema = scan.schemas.get(channel.schema_id)
        type_name = schema.name if schema is not None else ""
        message = None
        if ros_deserialize is not None:
            message = ros_deserialize(record.data, get_message_class(type_name))
        elif factory is not None:
            decoder = factory.decoder_for(channel.message_encoding, schema)
            if decoder is None:
                raise McapError(
                    f"{path}: cannot decode topic {channel.topic!r} "
                    f"(encoding {channel.message_encoding!r}, schema {type_name!r})"
                )
            message = decoder(record.data)
        yield BagMessage(
            topic=channel.topic, type_name=type_name, log_time_ns=record.log_time,
            publish_time_ns=record.publish_time, sequence=record.sequence,
            data=record.data, message=message,
        )


