"""A live Foxglove view: the SDK's WebSocket server (subprotocol ``foxglove.sdk.v1``) on a
``Context`` of its own, so nothing logged to it lands in a record and nothing recorded is sent
unless asked.

``LiveServer.publish`` sends a Foxglove SDK message (protobuf, the official schema) or ``send``
raw bytes with a given schema; a channel is made on a topic's first use. Messages that a client
joining late must still see (the map, the zones, the current routes) are ``latch``ed: kept per
(topic, key) and sent again whenever a client subscribes to the topic; a log's ``recent`` lines
likewise. ``play`` plays recorded
messages to a server in (scaled) time. Listens on 127.0.0.1 unless another host is given.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from pathlib import Path

import foxglove
from foxglove import Channel, Schema

from transport.addresses import LOOPBACK, host_port
from transport.errors import TransportError
from transport.foxglove import JSON, PROTOBUF, json_schema, schema_of

DEFAULT_HOST = LOOPBACK


def parse_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` -> (host, port); the host is 127.0.0.1 unless given (port 0: a free one)."""
    return host_port(text, "--foxglove", "[HOST:]PORT, e.g. 8765 or 127.0.0.1:8765", 0)


def tls_files(certs_dir, name: str) -> tuple[bytes, bytes]:
    """The PEM certificate and PKCS#8 key ``<name>.pem`` / ``<name>.key`` in ``certs_dir`` (as
    ``patrol secure-config --make-certs`` writes them)."""
    d = Path(certs_dir)
    try:
        return (d / f"{name}.pem").read_bytes(), (d / f"{name}.key").read_bytes()
    except OSError as exc:
        raise TransportError(f"--foxglove-tls {certs_dir}: {exc.strerror}: {exc.filename}") from None


class _Listener(foxglove.websocket.ServerListener):
    def __init__(self, on_subscribe: Callable[[str], None]):
        self._on_subscribe = on_subscribe

    def on_subscribe(self, client, channel) -> None:
        self._on_subscribe(channel.topic)


class LiveServer:
    """See the module docstring. ``port`` 0 picks a free one (``.port`` tells which)."""

    def __init__(self, host: str = DEFAULT_HOST, port: int = 8765, name: str = "substation-patrol",
                 tls: tuple[bytes, bytes] | None = None):
        self.context = foxglove.Context()
        self._channels: dict[str, Channel] = {}
        self._latched: dict[str, dict[str, tuple[bytes, int]]] = {}  # topic -> key -> (data, log time)
        self._recent: dict[str, deque] = {}  # topic -> its last messages (data, log time)
        self._lock = threading.RLock()
        self.subscribed = threading.Event()  # set once a client has subscribed to a channel
        cert, key = tls if tls is not None else (None, None)
        try:
            self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context, server_listener=_Listener(self._resend),
                                                tls_cert=cert, tls_key=key)
        except Exception as exc:  # the SDK's FoxgloveError: address in use, bad certificate
            raise TransportError(f"Foxglove live view on {host}:{port}: {exc}") from None
        self.host, self.port = host, self.server.port
        self.url = f"{'wss' if tls else 'ws'}://{host}:{self.port}"

    def channel(self, topic: str, schema: Schema, encoding: str) -> Channel:
        with self._lock:
            ch = self._channels.get(topic)
            if ch is None:
                ch = self._channels[topic] = Channel(topic, message_encoding=encoding, schema=schema, context=self.context)
            return ch

    def advertise(self, channels: dict) -> None:
        """Make the channels ``{topic: (message encoding, schema name, schema encoding, schema
        data)}`` (a record's), so clients see and can subscribe to them before anything is sent."""
        for topic, (encoding, name, schema_encoding, data) in channels.items():
            self.channel(topic, Schema(name=name, encoding=schema_encoding, data=data), encoding)

    def watched(self, topic: str, schema: Schema, encoding: str) -> bool:
        """Whether a client is subscribed to ``topic`` (its channel made, and so advertised, if
        new): what nobody watches need not be built."""
        ch = self._channels.get(topic) or self.channel(topic, schema, encoding)
        return ch.has_sinks()

    def send(self, topic: str, data: bytes, schema: Schema, encoding: str, log_time: int | None = None) -> None:
        self.channel(topic, schema, encoding).log(data, log_time=time.time_ns() if log_time is None else log_time)

    def publish(self, topic: str, msg, log_time: int | None = None) -> bytes:
        """Send a Foxglove SDK message; returns its bytes."""
        ch = self._channels.get(topic) or self.channel(topic, schema_of(type(msg)), PROTOBUF)
        data = msg.encode()
        ch.log(data, log_time=time.time_ns() if log_time is None else log_time)
        return data

    def publish_json(self, topic: str, data: bytes, schema_name: str, schema_doc: dict, log_time: int | None = None) -> None:
        ch = self._channels.get(topic) or self.channel(topic, json_schema(schema_name, schema_doc), JSON)
        ch.log(data, log_time=time.time_ns() if log_time is None else log_time)

    def latch(self, topic: str, key: str, msg, log_time: int | None = None) -> None:
        """Publish ``msg`` and keep it as ``key``'s latest on ``topic`` for clients that
        subscribe later (None: forget ``key``, publishing nothing)."""
        t = time.time_ns() if log_time is None else log_time
        with self._lock:
            if msg is None:
                self._latched.get(topic, {}).pop(key, None)
                return
            self.keep(topic, key, self.publish(topic, msg, t), t)

    def keep(self, topic: str, key: str, data: bytes, log_time: int) -> None:
        """Keep ``data`` (already sent) as ``key``'s latest on ``topic`` for later subscribers."""
        with self._lock:
            self._latched.setdefault(topic, {})[key] = (data, log_time)

    def recent(self, topic: str, msg, keep: int, log_time: int | None = None) -> None:
        """Publish ``msg`` and keep the last ``keep`` of ``topic`` (in order) for clients that
        subscribe later (a log's recent lines)."""
        t = time.time_ns() if log_time is None else log_time
        data = self.publish(topic, msg, t)
        with self._lock:
            kept = self._recent.setdefault(topic, deque(maxlen=keep))
            kept.append((data, t))

    def _resend(self, topic: str) -> None:
        """A client subscribed: what is latched on the topic, and its recent messages, go out again."""
        self.subscribed.set()
        with self._lock:
            kept = list(self._latched.get(topic, {}).values()) + list(self._recent.get(topic, ()))
            ch = self._channels.get(topic)
        for data, t in kept:
            ch.log(data, log_time=t)

    def close(self) -> None:
        try:
            self.server.stop()
        except Exception:
            pass


LATCHED_SCHEMAS = ("foxglove.Grid", "foxglove.SceneUpdate")  # replayed messages kept for late joiners


def play(server: LiveServer, messages: Iterable[tuple[str, int, bytes]], channels: dict, speed: float = 1.0,
         wait: Callable[[float], bool] = lambda s: bool(time.sleep(s)), clock: Callable[[], float] = time.monotonic,
         progress: Callable[[int], None] = lambda _n: None) -> int:
    """Send recorded ``messages`` ((topic, log time ns, bytes), in log-time order) to the live
    server at ``speed`` x their recorded pace, each on a channel made from ``channels[topic]``
    ((message encoding, schema name, schema encoding, schema data)), with its recorded log time.
    The last map and scene update of each topic are kept for clients that join later.
    ``wait(s)`` sleeps and returns True to stop early. Returns how many were sent."""
    if speed <= 0:
        raise TransportError(f"replay speed must be above 0, got {speed}")
    server.advertise(channels)
    start, first, n = clock(), None, 0
    for topic, t, data in messages:
        first = t if first is None else first
        delay = (t - first) / 1e9 / speed - (clock() - start)
        if delay > 0 and wait(delay):
            break
        server.channel(topic, None, "").log(data, log_time=t)
        if channels[topic][1] in LATCHED_SCHEMAS:
            server.keep(topic, "replay", data, t)
        n += 1
        progress(n)
    return n
