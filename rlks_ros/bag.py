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

import datetime as _dt
import functools
import importlib
import importlib.util
import io
import json
import os
import re
import struct
import sys
import threading
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Literal

from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

__all__ = [
    "BagMessage",
    "McapBagWriter",
    "format_info",
    "get_message_class",
    "has_leading_header",
    "header_stamp_ns",
    "info",
    "message_definition",
    "qos_profiles_yaml",
    "read_channels",
    "read_messages",
    "read_metadata",
    "type_hash",
    "type_name_of",
]

PROFILE = "ros2"
MESSAGE_ENCODING = "cdr"
SCHEMA_ENCODING = "ros2msg"
DEFINITION_SEPARATOR = "=" * 80
MCAP_MAGIC = b"\x89MCAP0\r\n"

_PRIMITIVE_TYPES = frozenset(
    "bool byte char float32 float64 int8 uint8 int16 uint16 int32 uint32 int64 uint64 "
    "string wstring".split()
)
_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_MAX_DEFINITION_DEPTH = 50

Decode = Literal["ros", "dynamic", "none"]


# --------------------------------------------------------------------------------------------
# Type names, classes and definitions


def _split_type_name(type_name: str) -> tuple[str, str, str]:
    """``pkg/msg/Type`` or ``pkg/Type`` -> (pkg, namespace, Type); ValueError otherwise."""
    parts = type_name.strip().split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(_NAME_RE.match(p) for p in parts):
        raise ValueError(
            f"type name {type_name!r} is not of the form 'pkg/msg/Type' (or 'pkg/Type')"
        )
    return parts[0], parts[1], parts[2]


def type_name_of(msg_type: Any) -> str:
    """The ROS type name ``pkg/msg/Type`` of an rclpy message class or instance, or of a name."""
    if isinstance(msg_type, str):
        return "/".join(_split_type_name(msg_type))
    cls = msg_type if isinstance(msg_type, type) else type(msg_type)
    module = cls.__module__.split(".")
    if len(module) < 2 or not hasattr(cls, "_TYPE_SUPPORT"):
        raise TypeError(f"{cls!r} is not a generated ROS 2 interface class")
    return f"{module[0]}/{module[1]}/{cls.__name__}"


@functools.cache
def get_message_class(type_name: str) -> type:
    """Import the rclpy class of ``pkg/msg/Type``; ImportError with the name if it is missing."""
    pkg, ns, name = _split_type_name(type_name)
    try:
        module = importlib.import_module(f"{pkg}.{ns}")
        return getattr(module, name)
    except (ImportError, AttributeError) as exc:
        raise ImportError(
            f"cannot import the ROS type {type_name!r} ({exc}); is its interface package "
            "installed in this environment?"
        ) from exc


def _share_prefixes(pkg: str) -> list[Path]:
    """Install prefixes to look for ``share/<pkg>`` in: AMENT_PREFIX_PATH, the prefix the
    package's Python module is installed in, and this interpreter's prefix."""
    prefixes = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    try:
        spec = importlib.util.find_spec(pkg)
    except (ImportError, ValueError):
        spec = None
    if spec is not None and spec.origin:
        # <prefix>/lib/pythonX.Y/site-packages/<pkg>/__init__.py
        origin = Path(spec.origin).resolve()
        if len(origin.parents) > 4:
            prefixes.append(origin.parents[4])
    prefixes.append(Path(sys.prefix))
    unique: list[Path] = []
    for p in prefixes:
        if p not in unique:
            unique.append(p)
    return unique


def _interface_file(type_name: str, extension: str) -> Path:
    pkg, ns, name = _split_type_name(type_name)
    tried = []
    for prefix in _share_prefixes(pkg):
        path = prefix / "share" / pkg / ns / f"{name}{extension}"
        if path.is_file():
            return path
        tried.append(str(path))
    raise FileNotFoundError(
        f"no {extension} file for {type_name!r}; looked in: {', '.join(tried)}"
    )


def _msg_dependencies(text: str, package: str) -> set[str]:
    """Non-primitive field types of a .msg text, as ``pkg/Type``."""
    deps = set()
    for raw_line in text.splitlines():
        line = raw_line.split("#", 1)[0].strip()
        if not line:
            continue
        token = line.split()[0]
        token = token.split("[", 1)[0].split("<=", 1)[0]
        if token in _PRIMITIVE_TYPES:
            continue
        if "/" in token:
            pkg, _ns, name = _split_type_name(token)
        elif token == "Header":
            pkg, name = "std_msgs", "Header"
        else:
            pkg, name = package, token
        deps.add(f"{pkg}/{name}")
    return deps


@functools.cache
def message_definition(type_name: str) -> str:
    """The complete ``ros2msg`` definition of ``pkg/msg/Type``: its .msg text, then every type
    it uses, recursively, each after a line of 80 ``=`` and a line ``MSG: pkg/Type``.

    Built the way rosbag2 builds it: dependencies sorted by name, depth first, each once.
    The .msg files come from ``share/<pkg>/msg`` of the install prefixes (AMENT_PREFIX_PATH,
    then the prefix the package is installed in, then ``sys.prefix``).
    """
    seen: set[str] = set()

    def expand(name: str, depth: int) -> str:
        if depth > _MAX_DEFINITION_DEPTH:
            raise RecursionError(f"definition of {type_name!r} nests too deep at {name!r}")
        pkg = _split_type_name(name)[0]
        text = _interface_file(name, ".msg").read_text()
        out = text
        for dep in sorted(_msg_dependencies(text, pkg)):
            if dep not in seen:
                seen.add(dep)
                out += f"\n{DEFINITION_SEPARATOR}\nMSG: {dep}\n" + expand(dep, depth + 1)
        return out

    return expand(type_name_of(type_name), 0)


@functools.cache
def type_hash(type_name: str) -> str | None:
    """The ``RIHS01_...`` type hash rosidl generated for ``pkg/msg/Type``, or None."""
    full = type_name_of(type_name)
    try:
        data = json.loads(_interface_file(full, ".json").read_text())
    except (FileNotFoundError, ValueError):
        return None
    for entry in data.get("type_hashes", []):
        if entry.get("type_name") == full:
            return entry.get("hash_string")
    return None


def has_leading_header(type_name: str) -> bool:
    """True when the first field of ``pkg/msg/Type`` is a ``std_msgs/Header``."""
    try:
        fields = get_message_class(type_name).get_fields_and_field_types()
    except (ImportError, AttributeError):
        return False
    first = next(iter(fields.values()), None)
    return first == "std_msgs/Header"


def header_stamp_ns(data: bytes) -> int | None:
    """``header.stamp`` in ns of a CDR message whose first field is a ``std_msgs/Header``.

    Reads the two integers after the 4-byte encapsulation header without deserializing;
    None when the data is too short or the stamp is zero (not set).
    """
    if len(data) < 12:
        return None
    little = data[1] & 1  # encapsulation kind: 0x0001 CDR_LE, 0x0000 CDR_BE
    sec, nanosec = struct.unpack("<iI" if little else ">iI", data[4:12])
    stamp = sec * 1_000_000_000 + nanosec
    return stamp if stamp > 0 else None


# --------------------------------------------------------------------------------------------
# QoS as rosbag2 stores it


def _duration_yaml(value: Any, indent: str) -> str:
    ns = int(getattr(value, "nanoseconds", value))
    return f"\n{indent}  sec: {ns // 1_000_000_000}\n{indent}  nsec: {ns % 1_000_000_000}"


def _policy_key(value: Any) -> str:
    try:
        return value.short_key
    except AttributeError:
        return "unknown"


def qos_profiles_yaml(profiles: Iterable[Any]) -> str:
    """``offered_qos_profiles`` text for a list of rclpy QoSProfiles, laid out as rosbag2
    (Jazzy, metadata version 9) writes it: policies by name, durations as sec/nsec."""
    items = []
    for p in profiles:
        items.append(
            f"- history: {_policy_key(p.history)}\n"
            f"  depth: {int(p.depth)}\n"
            f"  reliability: {_policy_key(p.reliability)}\n"
            f"  durability: {_policy_key(p.durability)}\n"
            f"  deadline:{_duration_yaml(p.deadline, '  ')}\n"
            f"  lifespan:{_duration_yaml(p.lifespan, '  ')}\n"
            f"  liveliness: {_policy_key(p.liveliness)}\n"
            f"  liveliness_lease_duration:{_duration_yaml(p.liveliness_lease_duration, '  ')}\n"
            f"  avoid_ros_namespace_conventions: "
            f"{'true' if p.avoid_ros_namespace_conventions else 'false'}"
        )
    return "\n".join(items) if items else "[]"


# --------------------------------------------------------------------------------------------
# Writing


def _library_id() -> str:
    try:
        from rlks_ros import __version__
    except ImportError:  # pragma: no cover
        __version__ = "unknown"
    import mcap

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
        from rclpy.serialization import serialize_message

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
        from rclpy.serialization import deserialize_message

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
        from mcap_ros2.decoder import DecoderFactory

        factory = DecoderFactory()
    ros_deserialize = None
    if decode == "ros":
        from rclpy.serialization import deserialize_message as ros_deserialize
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


def _qos_summary(yaml_text: str) -> str:
    """``reliable/volatile x2`` style one-liner of an offered_qos_profiles text."""
    if not yaml_text or yaml_text.strip() == "[]":
        return ""
    profiles = yaml_text.count("- history:")
    rel = re.search(r"reliability: (\w+)", yaml_text)
    dur = re.search(r"durability: (\w+)", yaml_text)
    text = "/".join(m.group(1) for m in (rel, dur) if m)
    return f"{text} x{profiles}" if profiles > 1 else text


def info(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Summary of an MCAP file, as a plain (JSON-serializable) dict::

        {"path", "size_bytes", "profile", "library", "complete", "truncated",
         "message_count", "start_time_ns", "end_time_ns", "duration_s",
         "topics": [{"topic", "type", "message_count", "encoding", "qos"}], "metadata": [names]}

    ``complete`` is False for a file whose writer did not finish (no summary); its counts
    come from a full scan. Times are log times (ns); both None when there are no messages.
    """
    path = Path(path)
    result: dict[str, Any] = {
        "path": str(path),
        "size_bytes": path.stat().st_size,
        "profile": None,
        "library": None,
        "complete": False,
        "truncated": False,
        "message_count": 0,
        "start_time_ns": None,
        "end_time_ns": None,
        "duration_s": 0.0,
        "topics": [],
        "metadata": [],
    }
    summary = None
    if _ends_with_magic(path):
        try:
            with open(path, "rb") as f:
                reader = SeekingReader(f)
                header = reader.get_header()
                summary = reader.get_summary()
                metadata_names = [m.name for m in reader.iter_metadata()] if summary else []
        except (McapError, struct.error, ValueError, OSError):
            summary = None
    if summary is not None and summary.statistics is not None:
        stats = summary.statistics
        result.update(profile=header.profile, library=header.library, complete=True)
        counts = dict(stats.channel_message_counts)
        channels = summary.channels
        schemas = summary.schemas
        n = stats.message_count
        start, end = (stats.message_start_time, stats.message_end_time) if n else (None, None)
        result["metadata"] = metadata_names
    else:
        scan = _RecordScan(path)
        counts = {}
        start = end = None
        n = 0
        names = []
        for record in scan.records():
            if isinstance(record, Message):
                counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
                n += 1
                start = record.log_time if start is None else min(start, record.log_time)
                end = record.log_time if end is None else max(end, record.log_time)
            elif isinstance(record, Metadata):
                names.append(record.name)
        channels, schemas = scan.channels, scan.schemas
        if scan.header is not None:
            result.update(profile=scan.header.profile, library=scan.header.library)
        result.update(complete=scan.complete, truncated=scan.truncated, metadata=names)
    result["message_count"] = n
    result["start_time_ns"] = start
    result["end_time_ns"] = end
    result["duration_s"] = (end - start) / 1e9 if n else 0.0
    for cid in sorted(channels):
        ch = channels[cid]
        schema = schemas.get(ch.schema_id)
        result["topics"].append(
            {
                "topic": ch.topic,
                "type": schema.name if schema is not None else "",
                "message_count": counts.get(cid, 0),
                "encoding": ch.message_encoding,
                "qos": _qos_summary(ch.metadata.get("offered_qos_profiles", "")),
            }
        )
    return result


def _ends_with_magic(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            f.seek(0, io.SEEK_END)
            if f.tell() < 2 * len(MCAP_MAGIC):
                return False
            f.seek(-len(MCAP_MAGIC), io.SEEK_END)
            return f.read() == MCAP_MAGIC
    except OSError:
        return False


def _format_time(ns: int | None) -> str:
    if ns is None:
        return "-"
    stamp = _dt.datetime.fromtimestamp(ns / 1e9, tz=_dt.UTC)
    return f"{stamp.isoformat(timespec='milliseconds')} ({ns / 1e9:.9f})"


def _format_size(n: int) -> str:
    size = float(n)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if size < 1024 or unit == "GiB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1024
    return f"{n} B"  # pragma: no cover


def format_info(summary: Mapping[str, Any]) -> str:
    """Text for ``rlks bag info``, laid out like ``ros2 bag info``."""
    if summary["complete"]:
        state = "complete"
    elif summary.get("truncated"):
        state = "incomplete (writer did not finish; cut-off tail skipped)"
    else:
        state = "incomplete (writer did not finish)"
    lines = [
        f"Files:             {summary['path']}",
        f"Bag size:          {_format_size(summary['size_bytes'])}",
        f"Storage id:        mcap (profile {summary['profile'] or '-'})",
        f"State:             {state}",
        f"Duration:          {summary['duration_s']:.3f} s",
        f"Start:             {_format_time(summary['start_time_ns'])}",
        f"End:               {_format_time(summary['end_time_ns'])}",
        f"Messages:          {summary['message_count']}",
        f"Topic information: {len(summary['topics'])} topic(s)",
    ]
    width = max((len(t["topic"]) for t in summary["topics"]), default=0)
    type_width = max((len(t["type"]) for t in summary["topics"]), default=0)
    for t in summary["topics"]:
        qos = f" | QoS: {t['qos']}" if t.get("qos") else ""
        lines.append(
            f"  {t['topic']:<{width}} | Type: {t['type']:<{type_width}} | "
            f"Count: {t['message_count']} | Serialization Format: {t['encoding']}{qos}"
        )
    if summary.get("metadata"):
        lines.append(f"Metadata:          {', '.join(summary['metadata'])}")
    return "\n".join(lines)
