"""VDA 5050 over MQTT (paho-mqtt, MQTT 3.1.1): the topic layout, a vehicle's link, and the bridge
to our Zenoh keys.

Topics are ``uagv/v2/{manufacturer}/{serialNumber}/{topic}`` (interface name ``uagv``, major
version ``v2``); on Zenoh the same under ``patrol/``. QoS and retain as VDA 5050 2.1 gives them:
``connection`` QoS 1 and retained, with a last will (``CONNECTIONBROKEN``, retained) that the
broker sends when a vehicle's link breaks; everything else QoS 0, not retained. Our
``trajectory`` (timed samples beside the order) goes the same way as the order.

``MqttRobotLink`` is a vehicle's side (what ``patrol robot --mqtt`` drives a simulated robot
through). ``MqttBridge`` (``patrol mqtt-bridge``) carries every VDA 5050 topic both ways:
``state``, ``connection``, ``factsheet`` (and ``visualization``) from the broker to Zenoh
(connection and factsheet cached for late subscribers), ``order``, ``instantActions`` and
``trajectory`` from Zenoh to the broker. A vehicle whose ``connection`` says ONLINE gets a
liveliness token on the Zenoh side (the service's way of knowing it is there); OFFLINE or
CONNECTIONBROKEN (its last will) takes the token away.
"""

from __future__ import annotations

import re
import threading
import time
import uuid
from collections.abc import Callable

from transport.addresses import host_port
from transport.errors import TransportError
from transport.keys import PREFIX, parse_robot_key, robot_key

INTERFACE = "uagv/v2"
QOS = {"connection": 1}  # every other topic: 0
RETAINED = {"connection"}
TO_ZENOH = ("state", "connection", "factsheet", "visualization")
FROM_ZENOH = ("order", "instantActions", "trajectory")


def mqtt_topic(manufacturer: str, serial: str, topic: str) -> str:
    return f"{INTERFACE}/{manufacturer}/{serial}/{topic}"


def parse_mqtt_topic(topic: str) -> tuple[str, str, str] | None:
    """(manufacturer, serial, topic) of a VDA 5050 MQTT topic, or None."""
    parts = topic.split("/")
    if len(parts) != 5 or "/".join(parts[:2]) != INTERFACE or not all(parts[2:]):
        return None
    return parts[2], parts[3], parts[4]


def parse_broker(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (or ``PORT``, on 127.0.0.1) of an MQTT broker."""
    return host_port(text, "MQTT broker", "HOST:PORT, e.g. 127.0.0.1:1883", 1)


def _client(name: str):
    import paho.mqtt.client as mqtt

    return mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=name, protocol=mqtt.MQTTv311)


def _connect(client, broker: str, timeout: float = 10.0) -> None:
    """Connect and start the network loop; TransportError naming the broker if it cannot."""
    host, port = parse_broker(broker)
    connected = threading.Event()
    client.on_connect = lambda _c, _u, _f, rc, _p=None: connected.set() if not rc.is_failure else None
    try:
        client.connect(host, port, keepalive=5)
    except OSError as exc:
        raise TransportError(f"MQTT broker {host}:{port}: cannot connect: {exc.strerror or exc}") from None
    client.loop_start()
    if not connected.wait(timeout):
        client.loop_stop()
        raise TransportError(f"MQTT broker {host}:{port}: no CONNACK within {timeout:g} s")


def _disconnect(client) -> None:
    """Say goodbye (DISCONNECT, after what was published before it), then stop the network
    loop: the DISCONNECT wakes the loop, which ends at once, where stopping it first would
    wait out its select (up to 1 s)."""
    client.disconnect()
    client.loop_stop()


class MqttRobotLink:
    """A vehicle's VDA 5050 topics on an MQTT broker (``put`` / ``subscribe`` / ``close``, as
    ``transport.zenoh.RobotLink``). ``will``: the connection message the broker sends, retained,
    if the link breaks (CONNECTIONBROKEN)."""

    def __init__(self, broker: str, manufacturer: str, serial: str, will: bytes, tls=None):
        self.manufacturer, self.serial = manufacturer, serial
        self.client = _client(f"vehicle-{manufacturer}-{serial}")
        if tls is not None:  # (CA, certificate, key): a broker that knows a vehicle by its certificate
            self.client.tls_set(ca_certs=str(tls[0]), certfile=str(tls[1]), keyfile=str(tls[2]))
        self.client.will_set(mqtt_topic(manufacturer, serial, "connection"), will, qos=1, retain=True)
        self.handlers: dict[str, Callable[[bytes], None]] = {}
        self.client.on_message = self._on_message
        _connect(self.client, broker)

    def put(self, topic: str, data: bytes) -> None:
        self.client.publish(mqtt_topic(self.manufacturer, self.serial, topic), data, qos=QOS.get(topic, 0), retain=topic in RETAINED)

    def subscribe(self, handlers: dict) -> None:
        self.handlers.update(handlers)
        for topic in handlers:
            self.client.subscribe(mqtt_topic(self.manufacturer, self.serial, topic), qos=QOS.get(topic, 0))

    def _on_message(self, _client, _userdata, msg) -> None:
        parsed = parse_mqtt_topic(msg.topic)
        handler = self.handlers.get(parsed[2]) if parsed else None
        if handler is not None:
            handler(bytes(msg.payload))

    def break_link(self) -> None:
        """Drop the connection without a goodbye (for tests: the broker sends the last will)."""
        self.client.loop_stop()
        self.client.socket().close()

    def close(self) -> None:
        _disconnect(self.client)


MAX_VEHICLES = 100  # vehicles not of its sites a bridge serves at most (all it serves when it is not told which: ``vehicles``)
STALE_S = 60.0  # ... one of them silent this long gives its place up to a newcomer when the cap is full
TOLD_CAPPED = 100  # vehicles refused for the cap that are named in the log, one line each; after them, one line per 1000


class VehicleCap:
    """Which vehicles a bridge serves (pure: the clock is passed in). The ``known`` ones (its
    sites' robots) always, and never counted against the cap; if ``others``, vehicles it was
    not told of too, at most ``cap`` of them at once: when they are that many, a newcomer takes
    the place of the one silent longest if it has been silent ``stale_s``, and is refused
    otherwise (the caller logs that, loudly)."""

    def __init__(self, known=None, others: bool = True, cap: int = MAX_VEHICLES, stale_s: float = STALE_S):
        self.known, self.others, self.cap, self.stale_s = set(known or ()), others, cap, stale_s
        self.strangers: dict = {}  # vehicle -> when it was last heard, for those served that are not known

    def admit(self, vehicle, now: float) -> tuple[bool, object]:
        """(served, the stranger it replaces or None)."""
        if vehicle in self.known:
            return True, None
        if not self.others:
            return False, None
        if vehicle in self.strangers or len(self.strangers) < self.cap:
            self.strangers[vehicle] = now
            return True, None
        oldest = min(self.strangers, key=lambda v: (self.strangers[v], v))
        if now - self.strangers[oldest] < self.stale_s:
            return False, None
        del self.strangers[oldest]
        self.strangers[vehicle] = now
        return True, oldest

    def forget(self, vehicle) -> None:
        self.strangers.pop(vehicle, None)
_CHUNK = re.compile(r"[A-Za-z0-9_.:-]{1,64}")  # a manufacturer or serial number usable in a Zenoh key
_TO_ZENOH_LIMITS = {"state": "State", "connection": "Connection", "factsheet": "Factsheet", "visualization": "Visualization"}


class MqttBridge:
    """See the module docstring: one MQTT client and one Zenoh session.

    Every message from the broker is handled under its own guard: a topic that is no VDA 5050
    topic of a vehicle it serves, an unusable key, or a payload too large, too deep or not JSON
    is dropped, counted (``counts``) and logged with the reason, and the bridge goes on. It
    serves ``vehicles`` ((manufacturer, serial) pairs, its sites' robots) always and, if
    ``others`` (the default without ``vehicles``), up to ``MAX_VEHICLES`` vehicles it was not told
    of (``VehicleCap``); a vehicle refused for that cap is logged as an ALARM. A vehicle's liveliness token and publishers go when it says OFFLINE (or its last
    will, CONNECTIONBROKEN, comes); when the bridge's own MQTT link drops, every token goes, so
    the service sees the vehicles silent and, if it lasts, lost. ``tls``: (CA, certificate,
    key) files for a broker that wants client certificates."""

    def __init__(self, session, broker: str, log: Callable[[str], None] = lambda _m: None, vehicles=None, tls=None, others: bool | None = None,
                 clock: Callable[[], float] = time.monotonic):
        from transport.zenoh import cached_publisher, late_joiner_subscriber, reliable_publisher

        self.session, self.log, self.clock = session, log, clock
        self._cached, self._reliable = cached_publisher, reliable_publisher
        self.vehicles = None if vehicles is None else {tuple(v) for v in vehicles}
        self.cap = VehicleCap(self.vehicles, others=self.vehicles is None if others is None else others)
        self.publishers: dict[str, object] = {}  # Zenoh key -> its publisher
        self.tokens: dict[tuple[str, str], object] = {}  # (manufacturer, serial) -> its liveliness token
        self.counts = {"to_zenoh": 0, "to_mqtt": 0, "refused": 0, "dropped": 0, "failed": 0, "capped": 0}
        self.told: set = set()  # reasons logged once
        self.capped: set = set()  # vehicles refused for the cap, named in the log
        self._lock = threading.Lock()
        self.client = _client(f"patrol-mqtt-bridge-{uuid.uuid4().hex[:8]}")  # (one id each: a broker drops a client whose id another takes)
        if tls is not None:
            self.client.tls_set(ca_certs=str(tls[0]), certfile=str(tls[1]), keyfile=str(tls[2]))
        self.client.on_message = self._from_mqtt
        self.client.on_disconnect = self._link_lost
        _connect(self.client, broker)
        self.client.on_connect = self._link_up  # (after the first CONNACK: on every reconnect)
        self._subscribe()
        self.subscribers = [(late_joiner_subscriber(session, f"{PREFIX}/*/*/{t}", self._from_zenoh) if t != "instantActions"
                             else session.declare_subscriber(f"{PREFIX}/*/*/{t}", self._from_zenoh)) for t in FROM_ZENOH]

    def _subscribe(self) -> None:
        for topic in TO_ZENOH:
            self.client.subscribe(f"{INTERFACE}/+/+/{topic}", qos=QOS.get(topic, 0))

    def _link_up(self, _client, _userdata, _flags, rc, _props=None) -> None:
        if not rc.is_failure:
            self.log("mqtt-bridge: MQTT link back: subscribed again (the vehicles' retained connection messages bring their tokens back)")
            self._subscribe()

    def _link_lost(self, _client, _userdata, *_args) -> None:
        """The bridge's MQTT link dropped: no vehicle behind it can be heard, so none is alive."""
        self.withdraw("the bridge's MQTT link dropped")

    def withdraw(self, why: str) -> None:
        """Every vehicle's liveliness token goes (``why``)."""
        with self._lock:
            tokens, self.tokens = list(self.tokens.values()), {}
        for token in tokens:
            try:
                token.undeclare()
            except Exception:
                pass
        if tokens:
            self.log(f"mqtt-bridge: {why}: the liveliness of {len(tokens)} vehicle(s) withdrawn")

    def check(self) -> bool:
        """Is the MQTT side up? If not, the vehicles' liveliness goes (a watchdog for the CLI)."""
        up = self.client.is_connected()
        if not up and self.tokens:
            self.withdraw("the bridge's MQTT link is down")
        return up

    def _drop(self, what: str, why: str, kind: str = "") -> None:
        """Count a message dropped; the first of each ``kind`` of reason is logged."""
        self.counts["dropped"] += 1
        kind = kind or why
        if kind not in self.told and len(self.told) < 100:
            self.told.add(kind)
            self.log(f"mqtt-bridge: dropped {what[:120]!r}: {why} (more such are counted, not logged)")

    def _from_mqtt(self, _client, _userdata, msg) -> None:
        """One message from the broker, under its own guard: a bad one is dropped, never fatal."""
        try:
            self._carry(msg.topic, bytes(msg.payload))
        except Exception as exc:  # a bug must not end the bridge's MQTT thread
            self.counts["failed"] += 1
            self.log(f"mqtt-bridge: a message on {msg.topic[:120]!r} failed: {type(exc).__name__}: {exc}")

    def _carry(self, mqtt_key: str, data: bytes) -> None:
        from transport.messages import decode_json

        parsed = parse_mqtt_topic(mqtt_key)
        if parsed is None:
            return self._drop(mqtt_key, "not a VDA 5050 topic uagv/v2/{manufacturer}/{serialNumber}/{topic}")
        manufacturer, serial, topic = parsed
        if topic not in TO_ZENOH:
            return self._drop(mqtt_key, f"topic {topic!r} is not one a vehicle sends")
        if not (_CHUNK.fullmatch(manufacturer) and _CHUNK.fullmatch(serial)):
            return self._drop(mqtt_key, "manufacturer and serialNumber must be 1-64 letters, digits or _.:-")
        vehicle = (manufacturer, serial)
        if self.vehicles is not None and vehicle not in self.vehicles and not self.cap.others:
            return self._drop(mqtt_key, f"{manufacturer}/{serial} is no vehicle of this bridge's sites", "not ours")
        try:
            doc = decode_json(data, _TO_ZENOH_LIMITS[topic])
        except TransportError as exc:
            return self._drop(mqtt_key, str(exc), f"payload {topic}")
        if topic == "connection" and (not isinstance(doc, dict) or (doc.get("manufacturer"), doc.get("serialNumber")) != vehicle):
            self.counts["refused"] += 1  # (a connection message naming another vehicle: carried nowhere, cached nowhere)
            return self._drop(mqtt_key, "its body names another vehicle than its topic", "connection of another")
        key = robot_key(manufacturer, serial, topic)
        with self._lock:
            served, replaced = self.cap.admit(vehicle, self.clock())
        if replaced is not None:
            self._let_go(*replaced, f"silent {STALE_S:g} s, its place given to {manufacturer}/{serial}")
        if not served:
            return self._capped(manufacturer, serial)
        with self._lock:
            pub = self.publishers.get(key)
            if pub is None:
                make = self._cached if topic in ("connection", "factsheet") else self._reliable
                pub = self.publishers[key] = make(self.session, key)
        pub.put(data)
        self.counts["to_zenoh"] += 1
        if topic == "connection":
            self._liveliness(manufacturer, serial, doc)

    def _liveliness(self, manufacturer: str, serial: str, doc) -> None:
        """ONLINE: the vehicle gets a token on the Zenoh side; OFFLINE or CONNECTIONBROKEN: it
        goes, with the vehicle's publishers."""
        from transport.keys import alive_key

        state = doc.get("connectionState") if isinstance(doc, dict) else None
        with self._lock:
            if state == "ONLINE":
                if (manufacturer, serial) not in self.tokens:
                    self.tokens[(manufacturer, serial)] = self.session.liveliness().declare_token(alive_key(manufacturer, serial))
                return
            if state not in ("OFFLINE", "CONNECTIONBROKEN"):
                self.counts["refused"] += 1
                return
        self._let_go(manufacturer, serial, f"is {state}")

    def _let_go(self, manufacturer: str, serial: str, why: str) -> None:
        """A vehicle no longer served (``why``): its token and publishers go."""
        with self._lock:
            token = self.tokens.pop((manufacturer, serial), None)
            pubs = [self.publishers.pop(k) for k in [k for k in self.publishers if k.startswith(robot_key(manufacturer, serial, ""))]]
            self.cap.forget((manufacturer, serial))
        for obj in ([token] if token is not None else []) + pubs:
            try:
                obj.undeclare()
            except Exception:
                pass
        self.log(f"mqtt-bridge: {manufacturer}/{serial} {why}")

    def _capped(self, manufacturer: str, serial: str) -> None:
        """A vehicle refused because the cap on vehicles not of its sites is full: never silent."""
        self.counts["capped"] += 1
        self.counts["dropped"] += 1
        first = (manufacturer, serial) not in self.capped and len(self.capped) < TOLD_CAPPED
        if first or self.counts["capped"] % 1000 == 0:
            self.capped.add((manufacturer, serial))
            self.log(f"ALARM mqtt-bridge: {manufacturer}/{serial} is not served: {len(self.cap.strangers)} vehicles not of this bridge's "
                     f"sites are served already (the cap; {self.counts['capped']} messages refused so far). Name the site's robots "
                     "with --site SITE.yaml: they are always served")

    def _from_zenoh(self, sample) -> None:
        parsed = parse_robot_key(str(sample.key_expr))
        if parsed is None or str(sample.kind).endswith("DELETE"):
            return  # (a cleared order: MQTT keeps none to clear)
        manufacturer, serial, topic = parsed
        self.client.publish(mqtt_topic(manufacturer, serial, topic), sample.payload.to_bytes(), qos=QOS.get(topic, 0), retain=False)
        self.counts["to_mqtt"] += 1

    def close(self) -> None:
        for s in self.subscribers:
            s.undeclare()
        self.client.on_disconnect = None
        with self._lock:
            for token in self.tokens.values():
                token.undeclare()
            self.tokens.clear()
            for pub in self.publishers.values():
                try:
                    pub.undeclare()
                except Exception:
                    pass
        _disconnect(self.client)
