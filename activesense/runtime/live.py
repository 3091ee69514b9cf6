"""Live Foxglove view of a session: a Foxglove WebSocket server in the recorder.

When the recorder's environment has ``ACTIVESENSE_LIVE=HOST:PORT`` (``activesense run --live
[PORT]`` sets it), the recorder serves the ``foxglove.websocket.v1`` protocol on that loopback
address (foxglove-sdk) and logs to it the same visualization channels, with the same schemas
and the same JSON bytes, as it writes to session.mcap (:mod:`activesense.runtime.mcaplog`). Open
it in Foxglove with "Open connection" -> ``ws://127.0.0.1:PORT``.

Imported only when the live view is on: foxglove-sdk is loaded by nothing else.
"""

from __future__ import annotations

import ipaddress
from typing import cast

import foxglove

from activesense.runtime.mcaplog import schema_bytes


def parse_endpoint(text: str) -> tuple[str, int]:
    """``HOST:PORT`` -> (host, port); the host must be a loopback address (the view has no
    authentication, so it is never served beyond this machine)."""
    host, sep, port = str(text).rpartition(":")
    host = host.strip("[]")
    try:
        if not sep or not host:
            raise ValueError
        p = int(port)
        loopback = host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        raise ValueError(f"live endpoint {text!r}: expected HOST:PORT") from None
    if not loopback:
        raise ValueError(f"live endpoint {text!r}: the live view serves on a loopback address only")
    if not 0 <= p <= 65535:
        raise ValueError(f"live endpoint {text!r}: port {p} out of range 0-65535")
    return host, p


class LiveView:
    """A Foxglove WebSocket server with one JSON channel per visualization topic.

    Parameters
    ----------
    host, port : str, int
        Where to listen (loopback only; port 0: any free port, see :attr:`port`).
    name : str
        Server name shown by Foxglove.
    """

    def __init__(self, host: str, port: int, name: str = "activesense"):
        parse_endpoint(f"{host}:{port}")
        self._context = foxglove.Context()  # own context: nothing else logs to this server
        self._server: foxglove.WebSocketServer | None = foxglove.start_server(
            name=name, host=host, port=int(port), context=self._context
        )
        self._channels: dict[str, foxglove.Channel] = {}
        self.sent = 0

    @property
    def port(self) -> int:
        # None once closed: an AttributeError then, as before (the cast only tells the checker)
        return cast("foxglove.WebSocketServer", self._server).port

    def log(self, topic: str, schema_name: str, data: bytes, log_time: int) -> None:
        """Send one JSON message (its channel advertised on first use)."""
        ch = self._channels.get(topic)
        if ch is None:
            schema = foxglove.Schema(
                name=schema_name, encoding="jsonschema", data=schema_bytes(schema_name)
            )
            ch = foxglove.Channel(
                topic, schema=schema, message_encoding="json", context=self._context
            )
            self._channels[topic] = ch
        ch.log(data, log_time=int(log_time))
        self.sent += 1

    def close(self) -> None:
        """Stop the server; safe twice."""
        if self._server is not None:
            for ch in self._channels.values():
                ch.close()
            self._server.stop()
            self._server = None


def open_live(endpoint: str) -> LiveView:
    """A :class:`LiveView` serving on ``endpoint`` (``HOST:PORT``)."""
    host, port = parse_endpoint(endpoint)
    return LiveView(host, port)
