"""The live view: a session's topics streamed to Foxglove over a WebSocket (foxglove-sdk).

`rlks session --live [PORT]` starts a Foxglove WebSocket server (default 127.0.0.1:8765) and
forwards every message the session's recorder takes: the same ros2msg schemas (the full
``.msg`` definitions) and the same CDR bytes as the bag, on the same topic names, so one layout
(`rlks_ros/foxglove_layout.json`) opens both the live stream and the recorded bag. In Foxglove:
"Open connection" -> "Foxglove WebSocket" -> ws://localhost:8765.

The server offers no capability (no client publish, no service calls, no parameters): a viewer
can watch and cannot command. It binds to localhost unless another host is given.
"""

from __future__ import annotations

from pathlib import Path

import foxglove

from rlks_ros.bag import message_definition

__all__ = ["LiveView", "DEFAULT_PORT", "LAYOUT_PATH"]

DEFAULT_PORT = 8765


LAYOUT_PATH = Path(__file__).resolve().parent / "foxglove_layout.json"
"""The Foxglove layout shipped with the package (per-phase errors with tolerance bands, impedance
per phase, success)."""


class LiveView:
    """A Foxglove WebSocket server with one channel per recorded topic (`log` adds them)."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1", name: str = "rlks session") -> None:
        if not 0 <= port <= 65535:
            raise ValueError(f"live port = {port!r} is not allowed: 0 .. 65535 (0: any free port)")
        self._context = foxglove.Context()
        self._server = foxglove.start_server(name=name, host=host, port=port, capabilities=[],
                                             context=self._context)
        self._channels: dict[str, foxglove.Channel] = {}
        self.host = host
        self.messages = 0

    @property
    def port(self) -> int:
        """The port the server listens on (the one asked for, or the free one chosen for 0)."""
        return int(self._server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def log(self, topic: str, type_name: str, data: bytes, log_time_ns: int) -> None:
        """Forward one recorded message (raw CDR of ``type_name``, e.g. rlks_msgs/msg/GaitFeatures)."""
        ch = self._channels.get(topic)
        if ch is None:
            schema = foxglove.Schema(name=type_name, encoding="ros2msg",
                                     data=message_definition(type_name).encode())
            ch = self._channels[topic] = foxglove.Channel(topic, schema=schema, message_encoding="cdr",
                                                         context=self._context)
        ch.log(bytes(data), log_time=int(log_time_ns))
        self.messages += 1

    def close(self) -> None:
        for ch in self._channels.values():
            ch.close()
        self._server.stop()
