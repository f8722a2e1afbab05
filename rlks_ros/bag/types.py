"""ROS type names, message classes and the ros2msg definitions a bag's schemas carry.

The ``.msg``/``.json`` files come from the package's share directory in the ament index
(`ament_index_python`; this environment's prefix is an ament prefix, so it is searched when
AMENT_PREFIX_PATH is unset), and the ``.msg`` text is parsed with rosidl's own parser
(`rosidl_adapter.parser`) to find the types it uses.
"""

from __future__ import annotations

import functools
import importlib
import json
import os
import re
import struct
import sys
from pathlib import Path
from typing import Any

from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
from rosidl_adapter.parser import parse_message_string

PROFILE = "ros2"
MESSAGE_ENCODING = "cdr"
SCHEMA_ENCODING = "ros2msg"
DEFINITION_SEPARATOR = "=" * 80
MCAP_MAGIC = b"\x89MCAP0\r\n"

_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_MAX_DEFINITION_DEPTH = 50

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


# This environment's prefix (a venv with the ROS wheels) is an ament prefix: search it when no
# workspace is sourced (children started from here inherit the same search path).
os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)


def _share_directory(pkg: str) -> Path:
    try:
        return Path(get_package_share_directory(pkg, print_warning=False))
    except (PackageNotFoundError, ValueError) as exc:
        raise FileNotFoundError(f"interface package {pkg!r} is not in the ament index "
                                f"(AMENT_PREFIX_PATH = {os.environ.get('AMENT_PREFIX_PATH')!r})") from exc


def _interface_file(type_name: str, extension: str) -> Path:
    pkg, ns, name = _split_type_name(type_name)
    path = _share_directory(pkg) / ns / f"{name}{extension}"
    if not path.is_file():
        raise FileNotFoundError(f"no {extension} file for {type_name!r}: {path} does not exist")
    return path


def _msg_dependencies(text: str, package: str, name: str) -> set[str]:
    """Non-primitive field types of a .msg text (rosidl's parser), as ``pkg/Type``."""
    spec = parse_message_string(package, name, text)
    return {f"{f.type.pkg_name}/{f.type.type}" for f in spec.fields if not f.type.is_primitive_type()}


@functools.cache
def message_definition(type_name: str) -> str:
    """The complete ``ros2msg`` definition of ``pkg/msg/Type``: its .msg text, then every type
    it uses, recursively, each after a line of 80 ``=`` and a line ``MSG: pkg/Type``.

    Built the way rosbag2 builds it: dependencies sorted by name, depth first, each once.
    The .msg files come from ``share/<pkg>/msg`` in the ament index.
    """
    seen: set[str] = set()

    def expand(name: str, depth: int) -> str:
        if depth > _MAX_DEFINITION_DEPTH:
            raise RecursionError(f"definition of {type_name!r} nests too deep at {name!r}")
        pkg, _ns, short = _split_type_name(name)
        text = _interface_file(name, ".msg").read_text()
        out = text
        for dep in sorted(_msg_dependencies(text, pkg, short)):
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


