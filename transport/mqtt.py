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

import json
import threading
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


class MqttRobotLink:
    """A vehicle's VDA 5050 topics on an MQTT broker (``put`` / ``subscribe`` / ``close``, as
    ``transport.zenoh.RobotLink``). ``will``: the connection message the broker sends, retained,
    if the link breaks (CONNECTIONBROKEN)."""

    def __init__(self, broker: str, manufacturer: str, serial: str, will: bytes):
        self.manufacturer, self.serial = manufacturer, serial
        self.client = _client(f"vehicle-{manufacturer}-{serial}")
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
        self.client.loop_stop()
        self.client.disconnect()


class MqttBridge:
    """See the module docstring: one MQTT client and one Zenoh session."""

    def __init__(self, session, broker: str, log: Callable[[str], None] = lambda _m: None):
        from transport.zenoh import cached_publisher, late_joiner_subscriber, reliable_publisher

        self.session, self.log = session, log
        self._cached, self._reliable = cached_publisher, reliable_publisher
        self.publishers: dict[str, object] = {}  # Zenoh key -> its publisher
        self.tokens: dict[tuple[str, str], object] = {}  # (manufacturer, serial) -> its liveliness token
        self.counts = {"to_zenoh": 0, "to_mqtt": 0, "refused": 0}
        self._lock = threading.Lock()
        self.client = _client("patrol-mqtt-bridge")
        self.client.on_message = self._from_mqtt
        _connect(self.client, broker)
        for topic in TO_ZENOH:
            self.client.subscribe(f"{INTERFACE}/+/+/{topic}", qos=QOS.get(topic, 0))
        self.subscribers = [(late_joiner_subscriber(session, f"{PREFIX}/*/*/{t}", self._from_zenoh) if t != "instantActions"
                             else session.declare_subscriber(f"{PREFIX}/*/*/{t}", self._from_zenoh)) for t in FROM_ZENOH]

    def _from_mqtt(self, _client, _userdata, msg) -> None:
        parsed = parse_mqtt_topic(msg.topic)
        if parsed is None:
            return
        manufacturer, serial, topic = parsed
        data = bytes(msg.payload)
        key = robot_key(manufacturer, serial, topic)
        with self._lock:
            pub = self.publishers.get(key)
            if pub is None:
                make = self._cached if topic in ("connection", "factsheet") else self._reliable
                pub = self.publishers[key] = make(self.session, key)
            if topic == "connection":
                self._liveliness(manufacturer, serial, data)
        pub.put(data)
        self.counts["to_zenoh"] += 1

    def _liveliness(self, manufacturer: str, serial: str, data: bytes) -> None:
        """ONLINE: the vehicle gets a token on the Zenoh side; OFFLINE or CONNECTIONBROKEN: it goes."""
        from transport.keys import alive_key

        try:
            state = json.loads(data).get("connectionState")
        except (ValueError, AttributeError):
            self.counts["refused"] += 1
            return
        token = self.tokens.pop((manufacturer, serial), None)
        if state == "ONLINE":
            self.tokens[(manufacturer, serial)] = token or self.session.liveliness().declare_token(alive_key(manufacturer, serial))
        elif token is not None:
            token.undeclare()
            self.log(f"mqtt-bridge: {manufacturer}/{serial} is {state}")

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
        with self._lock:
            for token in self.tokens.values():
                token.undeclare()
            self.tokens.clear()
            for pub in self.publishers.values():
                try:
                    pub.undeclare()
                except Exception:
                    pass
        self.client.loop_stop()
        self.client.disconnect()
