"""The live view: foxglove-sdk's WebSocket server (protocol ``foxglove.sdk.v1``) in the
writer process, fed the same messages the log file gets, and a player of recorded logs.

Why in the writer process: the loop's process only hands its rows to the writer, as for the
file; the JSON encoding and the sending happen there, so a live run costs the loop what a
recorded run does, client or no client. The SDK's server keeps a bounded queue per client
and drops messages for a client that does not keep up (``message_backlog_size``); logging
to it never waits for a socket.

A client that subscribes after a message went out gets that topic's latest message again
(the URDF, the calibration and the target are sent once per run; ROS calls this latching).
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path
from typing import Any

DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8765  # 8765: foxglove-sdk's (and Foxglove's) default


class LiveAddressError(ValueError):
    """A bad --live HOST:PORT (one line for the user)."""


def parse_address(value: str | None) -> tuple[str, int]:
    """``HOST:PORT``, ``HOST`` or ``:PORT`` (None or "" = 127.0.0.1:8765); ports 1024-65535."""
    if not value:
        return DEFAULT_HOST, DEFAULT_PORT
    host, sep, port_s = value.rpartition(":")
    if not sep:
        host, port_s = value, str(DEFAULT_PORT)
    host = host.strip("[]") or DEFAULT_HOST
    try:
        port = int(port_s)
    except ValueError:
        raise LiveAddressError(f"--live {value}: the port {port_s!r} is not a number (HOST:PORT)") from None
    if not 0 < port < 65536:
        raise LiveAddressError(f"--live {value}: port {port} is outside 1-65535")
    if port < 1024:
        raise LiveAddressError(f"--live {value}: port {port} is privileged (below 1024); use 1024-65535")
    return host, port


def check_address(host: str, port: int, what: str) -> None:
    """Refuse an address the server could not bind (in use, not an address of this host)
    before anything starts; LiveAddressError names it."""
    import socket

    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except OSError as exc:
        raise LiveAddressError(f"{what} {host}:{port}: unknown host ({exc.strerror or exc})") from None
    fam, _, _, _, addr = infos[0]
    s = socket.socket(fam, socket.SOCK_STREAM)
    try:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server does
        s.bind(addr)
    except OSError as exc:
        raise LiveAddressError(f"{what} {host}:{port}: cannot listen there: {exc.strerror or exc}") from None
    finally:
        s.close()


class LiveServer:
    """A foxglove WebSocket server with its own context; ``log(topic, ns, payload)`` sends
    one JSON message (schemas: :data:`spjctl.record.schemas.SCHEMAS`) to subscribed clients."""

    LINGER_S = 0.3  # at stop: let the last messages (the end event) reach the clients

    def __init__(
        self,
        host: str,
        port: int,
        schemas: dict[str, tuple[str, dict[str, Any]]] | None = None,
        eager: tuple[str, ...] = (),
    ) -> None:
        import foxglove

        from spjctl.record.schemas import SCHEMAS, _dumps

        self._schemas = {t: (n, _dumps(s)) for t, (n, s) in (schemas or SCHEMAS).items()}
        self._ctx = foxglove.Context()
        self._ch: dict[str, Any] = {}
        self._last: dict[str, tuple[int, bytes]] = {}
        self._resend: set[str] = set()
        self._lock = threading.Lock()
        outer = self

        class _Listener(foxglove.ServerListener):
            def on_subscribe(self, client: Any, channel: Any) -> None:
                with outer._lock:
                    outer._resend.add(channel.topic)

        try:
            self.server = foxglove.start_server(
                name="spjctl", host=host, port=port, context=self._ctx, server_listener=_Listener()
            )
        except Exception as exc:  # the SDK's error for a port in use, a bad host...
            raise OSError(f"live server at {host}:{port} did not start: {exc}") from None
        self.port = self.server.port
        for topic in eager:  # advertised from the start: a client can subscribe before the run's first message
            self._channel(topic)

    def _channel(self, topic: str, name: str | None = None, schema: bytes | None = None) -> Any:
        import foxglove

        if name is None:
            name, schema = self._schemas[topic]
        sch = foxglove.Schema(name=name, encoding="jsonschema", data=schema or b"{}")
        ch = self._ch[topic] = foxglove.Channel(topic, schema=sch, message_encoding="json", context=self._ctx)
        return ch

    def log(self, topic: str, ns: int, payload: bytes) -> None:
        if self._resend:  # first: a topic subscribed before this message gets it once
            self._latch()
        ch = self._ch.get(topic) or self._channel(topic)
        self._last[topic] = (ns, payload)
        ch.log(payload, log_time=ns)

    def _latch(self) -> None:
        """Send the latest message of each topic a client subscribed to since the last call
        (on this thread: the SDK calls the listener on its own)."""
        with self._lock:
            topics, self._resend = self._resend, set()
        for topic in topics:
            hit = self._last.get(topic)
            if hit is not None:
                self._ch[topic].log(hit[1], log_time=hit[0])

    def stop(self) -> None:
        self._latch()
        end = time.monotonic() + self.LINGER_S
        while time.monotonic() < end:  # a client subscribing now still gets each topic's last
            time.sleep(0.02)
            self._latch()
        self.server.stop()


def play(path: Path, host: str, port: int, speed: float, announce: Any = None) -> int:
    """Send every message of a (finalized, readable) log to a live server at its recorded rate
    times ``speed``; returns the count sent. The log is checked first (spjctl.record.read_log)."""
    from mcap.reader import make_reader

    if not (math.isfinite(speed) and speed > 0):
        raise LiveAddressError(f"--speed {speed}: must be a finite number > 0")
    srv: LiveServer | None = None
    n = 0
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            srv = LiveServer(host, port, schemas={})
            for ch in summary.channels.values() if summary else ():
                sch = summary.schemas.get(ch.schema_id) if summary else None
                srv._channel(ch.topic, sch.name if sch else "", sch.data if sch else b"{}")
            if announce is not None:
                announce(srv.port)
            t0: int | None = None
            start = time.monotonic()
            for _, channel, msg in reader.iter_messages(log_time_order=True):
                if t0 is None:
                    t0 = msg.log_time
                wait = start + (msg.log_time - t0) / 1e9 / speed - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                srv.log(channel.topic, msg.log_time, msg.data)
                n += 1
    finally:
        if srv is not None:
            srv.stop()
    return n
