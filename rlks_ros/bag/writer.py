"""Writing MCAP bags (ros2 profile): `McapBagWriter`, and QoS profiles as rosbag2 stores them."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import mcap
import yaml
from mcap.writer import CompressionType, Writer
from rclpy.serialization import serialize_message

from rlks_ros import __version__
from rlks_ros.bag.types import (
    MESSAGE_ENCODING,
    PROFILE,
    SCHEMA_ENCODING,
    has_leading_header,
    header_stamp_ns,
    message_definition,
    type_hash,
    type_name_of,
)

# --------------------------------------------------------------------------------------------
# QoS as rosbag2 stores it


def _duration(value: Any) -> dict[str, int]:
    ns = int(getattr(value, "nanoseconds", value))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _policy_key(value: Any) -> str:
    try:
        return value.short_key
    except AttributeError:
        return "unknown"


def qos_profiles_yaml(profiles: Iterable[Any]) -> str:
    """``offered_qos_profiles`` text for a list of rclpy QoSProfiles, laid out as rosbag2
    (Jazzy, metadata version 9) writes it: policies by name, durations as sec/nsec."""
    items = [{"history": _policy_key(p.history), "depth": int(p.depth),
              "reliability": _policy_key(p.reliability), "durability": _policy_key(p.durability),
              "deadline": _duration(p.deadline), "lifespan": _duration(p.lifespan),
              "liveliness": _policy_key(p.liveliness),
              "liveliness_lease_duration": _duration(p.liveliness_lease_duration),
              "avoid_ros_namespace_conventions": bool(p.avoid_ros_namespace_conventions)}
             for p in profiles]
    return yaml.safe_dump(items, sort_keys=False, default_flow_style=False).rstrip() if items else "[]"


def offered_qos(text: str) -> list[dict[str, Any]]:
    """The profiles of an ``offered_qos_profiles`` text (inverse of `qos_profiles_yaml`)."""
    data = yaml.safe_load(text or "[]")
    return list(data) if isinstance(data, list) else []


# --------------------------------------------------------------------------------------------
# Writing


def _library_id() -> str:
    return f"rlks_ros {__version__}; mcap-python {getattr(mcap, '__version__', '?')}"


_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
    "": CompressionType.NONE,
}


class McapBagWriter:
    """Writes ROS 2 messages to an MCAP file with the ros2 profile, incrementally.

    ``flush_period`` (s): a background thread ends the open chunk and hands it to the OS at
    this period whenever something was written, so a killed process loses at most that much
    (None: flush only on :meth:`flush` and :meth:`close`). Thread-safe: every method takes a
    lock, so an executor callback and the flush thread can share one writer.

    Use as a context manager, or call :meth:`close`; an unclosed file is still readable but
    has no summary (no index, no statistics).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        flush_period: float | None = 0.5,
        chunk_size: int = 1024 * 1024,
        compression: str = "zstd",
        fsync: bool = False,
    ) -> None:
        if compression not in _COMPRESSION:
            raise ValueError(
                f"compression={compression!r}: allowed values are 'zstd', 'lz4', 'none'"
            )
        if flush_period is not None and not flush_period > 0:
            raise ValueError(f"flush_period={flush_period!r}: must be > 0 s, or None")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[bytes] = open(self.path, "wb")  # closed in close()
        self._mcap = Writer(
            self._file, chunk_size=chunk_size, compression=_COMPRESSION[compression]
        )
        self._mcap.start(profile=PROFILE, library=_library_id())
        self._file.flush()
        self._lock = threading.RLock()
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str, bool]] = {}  # topic -> (id, type, has header)
        self._counts: dict[str, int] = {}
        self._dirty = False
        self._closed = False
        self._fsync = fsync
        self._stop = threading.Event()
        self._flusher: threading.Thread | None = None
        if flush_period is not None:
            self._flusher = threading.Thread(
                target=self._flush_loop, args=(flush_period,), name="mcap-flush", daemon=True
            )
            self._flusher.start()

    # -- channels

    def add_topic(
        self,
        topic: str,
        msg_type: Any,
        *,
        qos_profiles: Sequence[Any] = (),
        metadata: Mapping[str, str] | None = None,
    ) -> int:
        """Register ``topic`` with its type (class, instance or ``pkg/msg/Type``); returns the
        channel id. Registering a topic again with the same type returns the same id.

        ``qos_profiles``: the QoS profiles offered by the topic's publishers (rclpy
        QoSProfile), stored as channel metadata ``offered_qos_profiles``.
        """
        type_name = type_name_of(msg_type)
        with self._lock:
            self._check_open()
            if topic in self._channels:
                channel_id, known, _ = self._channels[topic]
                if known != type_name:
                    raise ValueError(
                        f"topic {topic!r} is already recorded as {known}, not {type_name}"
                    )
                return channel_id
            schema_id = self._schemas.get(type_name)
            if schema_id is None:
                schema_id = self._mcap.register_schema(
                    name=type_name,
                    encoding=SCHEMA_ENCODING,
                    data=message_definition(type_name).encode(),
                )
                self._schemas[type_name] = schema_id
            meta = {"offered_qos_profiles": qos_profiles_yaml(qos_profiles)}
            digest = type_hash(type_name)
            if digest:
                meta["topic_type_hash"] = digest
            meta.update(metadata or {})
            channel_id = self._mcap.register_channel(
                topic=topic, message_encoding=MESSAGE_ENCODING, schema_id=schema_id,
                metadata=meta,
            )
            self._channels[topic] = (channel_id, type_name, has_leading_header(type_name))
            self._counts[topic] = 0
            return channel_id

    def has_topic(self, topic: str) -> bool:
        with self._lock:
            return topic in self._channels

    # -- messages

    def write(
        self,
        topic: str,
        msg: Any,
        *,
        log_time_ns: int | None = None,
        publish_time_ns: int | None = None,
    ) -> None:
        """Serialize an rclpy message and write it; registers the topic on first use.

        ``log_time_ns`` defaults to now (system clock); ``publish_time_ns`` to the message's
        ``header.stamp`` when it has a set one, else to ``log_time_ns``.
        """
        if not self.has_topic(topic):
            self.add_topic(topic, msg)
        self.write_serialized(
            topic, serialize_message(msg), log_time_ns=log_time_ns,
            publish_time_ns=publish_time_ns,
        )

    def write_serialized(
        self,
        topic: str,
        data: bytes,
        *,
        log_time_ns: int | None = None,
        publish_time_ns: int | None = None,
        sequence: int = 0,
    ) -> None:
        """Write one CDR-serialized message on a registered topic (see :meth:`write`)."""
        if log_time_ns is None:
            log_time_ns = time.time_ns()
        with self._lock:
            self._check_open()
            try:
                channel_id, _type, has_header = self._channels[topic]
            except KeyError:
                raise KeyError(
                    f"topic {topic!r} is not registered; call add_topic() first"
                ) from None
            if publish_time_ns is None:
                publish_time_ns = (header_stamp_ns(data) if has_header else None) or log_time_ns
            self._mcap.add_message(
                channel_id=channel_id, log_time=int(log_time_ns), data=bytes(data),
                publish_time=int(publish_time_ns), sequence=int(sequence) & 0xFFFFFFFF,
            )
            self._counts[topic] += 1
            self._dirty = True

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write a key-value metadata record (e.g. the run's configuration and seed)."""
        with self._lock:
            self._check_open()
            self._mcap.add_metadata(name, {str(k): str(v) for k, v in data.items()})
            self._dirty = True

    def add_attachment(self, name: str, data: bytes, media_type: str = "application/octet-stream") -> None:
        """Write a file into the bag as an MCAP attachment (e.g. the session's knowledge npz)."""
        with self._lock:
            self._check_open()
            now = time.time_ns()
            self._mcap.add_attachment(create_time=now, log_time=now, name=name, media_type=media_type,
                                      data=bytes(data))
            self._dirty = True

    # -- flushing and closing

    def flush(self) -> None:
        """End the open chunk and hand everything written so far to the OS."""
        with self._lock:
            if self._closed:
                return
            self._mcap.flush()
            if self._fsync:
                os.fsync(self._file.fileno())
            self._dirty = False

    def _flush_loop(self, period: float) -> None:
        while not self._stop.wait(period):
            if self._dirty:
                try:
                    self.flush()
                except (OSError, ValueError):  # file closed under us: nothing left to do
                    return

    def close(self) -> None:
        """Write the summary (index, statistics) and close the file. Idempotent."""
        self._stop.set()
        if self._flusher is not None and self._flusher is not threading.current_thread():
            self._flusher.join()
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._mcap.finish()
                self._file.flush()
                if self._fsync:
                    os.fsync(self._file.fileno())
            finally:
                self._file.close()

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"the bag {self.path} is closed")

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages written so far, per topic."""
        with self._lock:
            return dict(self._counts)

    @property
    def message_count(self) -> int:
        with self._lock:
            return sum(self._counts.values())

    def __enter__(self) -> McapBagWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


