"""Zenoh sessions and declarations: the one place that builds configs and key expressions.

Defaults: peer mode, listening on 127.0.0.1 only, multicast scouting off; multi-host links go
through ``patrol router`` (router mode) with clients connecting to it. Orders, trajectories and
connection messages use zenoh.ext advanced publishers with a cache of the last sample, reliable
and with congestion control BLOCK, so a robot that subscribes late (advanced subscriber with
history) still receives its current order. Robots hold a liveliness token.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import zenoh
import zenoh.ext

from transport.errors import TransportError
from transport.keys import PREFIX, alive_key, alive_pattern, missions_key, robot_key  # noqa: F401  (the link's keys, re-exported)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


@dataclass(frozen=True)
class LinkOptions:
    """How to open a session: mode, endpoints to listen on and to connect to, an optional zenoh
    json5 config file. With a file, the file decides and only the options given here (a mode,
    endpoints) go on top; without one, a peer (or router) listens on an ephemeral port of
    127.0.0.1, never on all interfaces, and multicast scouting is off."""

    mode: str | None = None
    listen: Sequence[str] = field(default_factory=tuple)
    connect: Sequence[str] = field(default_factory=tuple)
    config_file: str | None = None
    namespace: str | None = None  # every key of the session under it on the wire (a site of a mesh)


NAMESPACE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


def session_config(opts: LinkOptions) -> zenoh.Config:
    """A zenoh.Config for ``opts`` (see LinkOptions)."""
    if opts.mode not in (None, "peer", "client", "router"):
        raise TransportError(f"mode must be peer, client or router, got {opts.mode!r}")
    if opts.namespace is not None and (not NAMESPACE.match(opts.namespace) or opts.namespace == "patrol"):
        raise TransportError(f"namespace {opts.namespace!r}: 1-64 letters, digits or _.- (one key chunk, not 'patrol'), e.g. the site's name")
    try:
        cfg = zenoh.Config.from_file(str(opts.config_file)) if opts.config_file else zenoh.Config()
    except Exception as exc:  # zenoh raises its own error types for bad files
        raise TransportError(f"{opts.config_file}: not a usable zenoh config: {exc}") from None
    try:
        if opts.config_file:
            if opts.mode:
                cfg.insert_json5("mode", json.dumps(opts.mode))
            if opts.listen:
                cfg.insert_json5("listen/endpoints", json.dumps(list(opts.listen)))
            if opts.connect:
                cfg.insert_json5("connect/endpoints", json.dumps(list(opts.connect)))
        else:
            mode = opts.mode or "peer"
            cfg.insert_json5("mode", json.dumps(mode))
            cfg.insert_json5("listen/endpoints", json.dumps(list(opts.listen) or ([] if mode == "client" else ["tcp/127.0.0.1:0"])))
            cfg.insert_json5("connect/endpoints", json.dumps(list(opts.connect)))
            cfg.insert_json5("scouting/multicast/enabled", "false")
        cfg.insert_json5("timestamping/enabled", "true")
        if opts.namespace:
            cfg.insert_json5("namespace", json.dumps(opts.namespace))
    except Exception as exc:
        raise TransportError(f"bad zenoh endpoint in {list(opts.listen) + list(opts.connect)}: {exc}") from None
    return cfg


def _plain(exc: Exception) -> str:
    """Zenoh's message without the Rust source locations it carries (`` at /root/...rs:61.``)."""
    text = re.sub(r"\s+at \S+\.rs:\d+\.?", "", str(exc))
    return re.sub(r"[\[\]]", "", text).strip()


def open_session(opts: LinkOptions) -> zenoh.Session:
    try:
        return zenoh.open(session_config(opts))
    except TransportError:
        raise
    except Exception as exc:
        text = _plain(exc)
        if "Address already in use" in text:
            where = next((e for e in opts.listen if e.split("/")[-1] in text), ", ".join(opts.listen) or "its endpoint")
            raise TransportError(f"cannot listen on {where}: the address is already in use (another patrol serve, router or "
                                 "demo there? pick another with --listen)") from None
        raise TransportError(f"cannot open a zenoh session (mode {opts.mode or 'peer'}, listen {list(opts.listen)}, "
                             f"connect {list(opts.connect)}): {text}") from None


def refusal(reply) -> str:
    """What a query's error reply says: the ``error`` of its JSON object (as our queryables
    answer), else its text as it came (Zenoh's own, such as a timeout, or a peer's), shortened."""
    raw = reply.err.payload.to_bytes()
    try:
        doc = json.loads(raw)
    except ValueError:
        doc = None
    if isinstance(doc, dict) and isinstance(doc.get("error"), str):
        return doc["error"]
    return raw.decode(errors="replace")[:300] or "refused, with no reason given"


def sample_is_put(sample) -> bool:
    """A PUT sample (a liveliness token appearing), not a DELETE (one going)."""
    return sample.kind == zenoh.SampleKind.PUT


def sample_connection(sample) -> str:
    """The Zenoh session a sample was published from (its timestamp's id), or "" without one."""
    return str(sample.timestamp.get_id()) if sample.timestamp is not None else ""


def cached_publisher(session: zenoh.Session, key: str):
    """Reliable, BLOCKing publisher that keeps its last sample for late subscribers."""
    return zenoh.ext.declare_advanced_publisher(
        session,
        key,
        cache=zenoh.ext.CacheConfig(max_samples=1),
        publisher_detection=True,
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
    )


def late_joiner_subscriber(session: zenoh.Session, key: str, callback: Callable):
    """Subscriber that also receives the last cached sample of publishers already there."""
    return zenoh.ext.declare_advanced_subscriber(
        session,
        key,
        callback,
        history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
        recovery=zenoh.ext.RecoveryConfig(heartbeat=True),
        subscriber_detection=True,
    )


def reliable_publisher(session: zenoh.Session, key: str):
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE)



def _payload(sample) -> bytes:
    """A sample's bytes; b"" for a DELETE (which a late joiner's cache query gives back as an
    empty sample): the key was cleared."""
    return b"" if str(sample.kind).endswith("DELETE") else sample.payload.to_bytes()


class RobotLink:
    """A vehicle's VDA 5050 topics on a Zenoh session: it ``put``s ``state`` (reliable),
    ``visualization`` (dropped rather than queued when the link is congested: the next one is
    as good), ``connection`` and ``factsheet`` (cached for late subscribers), holds its liveliness token,
    and ``subscribe``s to its ``order`` and ``trajectory`` (late joiner: the cached last one too)
    and ``instantActions`` (never cached: they act once). Callbacks get the bytes (b"": cleared)."""

    CACHED = ("connection", "factsheet")

    def __init__(self, session, manufacturer: str, serial: str):
        self.session, self.manufacturer, self.serial = session, manufacturer, serial
        self.token = session.liveliness().declare_token(alive_key(manufacturer, serial))
        self.publishers = {t: (cached_publisher if t in self.CACHED else reliable_publisher)(session, robot_key(manufacturer, serial, t))
                           for t in ("state", *self.CACHED)}
        self.publishers["visualization"] = session.declare_publisher(robot_key(manufacturer, serial, "visualization"),
                                                                     congestion_control=zenoh.CongestionControl.DROP)
        self.subscribers = []

    def put(self, topic: str, data: bytes) -> None:
        self.publishers[topic].put(data)

    def subscribe(self, handlers: dict) -> None:
        for topic, handler in handlers.items():
            key = robot_key(self.manufacturer, self.serial, topic)
            on = (lambda sample, h=handler: h(_payload(sample)))
            self.subscribers.append(self.session.declare_subscriber(key, on) if topic == "instantActions"
                                    else late_joiner_subscriber(self.session, key, on))

    def close(self) -> None:
        for s in self.subscribers:
            s.undeclare()
        self.token.undeclare()
