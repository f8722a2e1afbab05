"""`rlks bag info`: a bag's topics, types, counts and times, as data and as text."""

from __future__ import annotations

import datetime as _dt
import io
import os
import struct
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Attachment, Message, Metadata

from rlks_ros.bag.reader import _RecordScan
from rlks_ros.bag.types import MCAP_MAGIC
from rlks_ros.bag.writer import offered_qos


def _qos_summary(yaml_text: str) -> str:
    """``reliable/volatile x2`` style one-liner of an offered_qos_profiles text."""
    profiles = offered_qos(yaml_text)
    if not profiles:
        return ""
    text = "/".join(str(profiles[0][k]) for k in ("reliability", "durability") if k in profiles[0])
    return f"{text} x{len(profiles)}" if len(profiles) > 1 else text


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
        "attachments": [],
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
        result["attachments"] = [a.name for a in summary.attachment_indexes]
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
            elif isinstance(record, Attachment):
                result["attachments"].append(record.name)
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
    if summary.get("attachments"):
        lines.append(f"Attachments:       {', '.join(summary['attachments'])}")
    return "\n".join(lines)

