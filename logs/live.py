"""A flight's channels served live to Foxglove (`groundstation fly --live`).

foxglove-sdk's WebSocket server (the Foxglove WebSocket protocol; its subprotocol is
`foxglove.sdk.v1` in foxglove-sdk 0.30) advertises the same topics, schemas and JSON
messages that the MCAP log holds (`SCHEMAS`), so the layout that opens a log
(`logs/foxglove-layout.json`) shows the live flight too: in Foxglove, "Open connection",
"Foxglove WebSocket", `ws://127.0.0.1:8765`. Messages come from the recorder's writer
thread, never from the control loop; the server runs on threads of its own. The world's
scene is sent again every second, for a viewer that connects mid-flight. Bound to
127.0.0.1 unless told otherwise: it has no authentication.
"""

from __future__ import annotations

import json
from typing import Any

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765


class LiveError(OSError):
    """The live server cannot start (the message names the address and why)."""


def parse_address(text: str) -> tuple[str, int]:
    """`--live [HOST:]PORT` (PORT 0: any free port) as (host, port); ValueError naming it."""
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = DEFAULT_HOST, text
    host = host.strip("[]") or DEFAULT_HOST
    try:
        value = int(port)
    except ValueError:
        raise ValueError(f"--live {text!r}: give [HOST:]PORT, e.g. 127.0.0.1:8765") from None
    if not 0 <= value <= 65535:
        raise ValueError(f"--live {text!r}: the port must be 0-65535")
    return host, value


class LiveServer:
    """Foxglove's WebSocket server for one flight, on its own foxglove Context (nothing
    else that uses the SDK in the process sees its channels)."""

    def __init__(
        self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, name: str = "groundstation"
    ) -> None:
        self.host = host
        self.requested_port = port
        self.name = name
        self.published = 0
        self._server: Any = None
        self._context: Any = None
        self._channels: dict[str, Any] = {}

    def start(self, schemas: dict[str, tuple[str, dict[str, object]]]) -> None:
        """Bind and advertise a channel per topic of `schemas` (topic: (name, JSON Schema))."""
        try:
            import foxglove
        except ImportError:  # (a dependency; only a broken install lacks it)
            raise LiveError("--live needs foxglove-sdk: pip install foxglove-sdk") from None
        ctx = foxglove.Context()
        self._context = ctx  # (the channels close when their context is dropped)
        try:
            self._server = foxglove.start_server(
                name=self.name, host=self.host, port=self.requested_port, context=ctx
            )
        except Exception as exc:  # the SDK raises its own error types (a port in use, ...)
            raise LiveError(
                f"cannot serve Foxglove on {self.host}:{self.requested_port}: {exc}"
            ) from None
        for topic, (name, schema) in schemas.items():
            self._channels[topic] = foxglove.Channel(
                topic,
                schema=foxglove.Schema(
                    name=name, encoding="jsonschema", data=json.dumps(schema).encode()
                ),
                message_encoding="json",
                context=ctx,
            )

    @property
    def port(self) -> int:
        """The port bound (the one asked for, or the free one given for 0)."""
        return int(self._server.port) if self._server is not None else self.requested_port

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    def publish(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """One JSON message on a topic (from the writer thread)."""
        channel = self._channels.get(topic)
        if channel is not None:
            channel.log(data, log_time=log_time_ns)
            self.published += 1

    def stop(self) -> None:
        if self._server is not None:
            self._server.stop()
            self._server = None
