"""VDA 5050 over MQTT: a real Mosquitto broker on loopback, ``patrol mqtt-bridge`` between it
and the Zenoh side, and a simulated robot that speaks MQTT only."""

from __future__ import annotations

import json
import threading

import pytest

from mission.service.client import request_mission
from mission.site.loading import load_site
from mission.sim.robot import RobotNode, simulated, limits_of
from mission.service import MissionService
from tests.conftest import vda_validators
from tests.mosquitto import broker
from tests.running import GRACE_S, wait_for
from tests.sites import make_site
from transport.errors import TransportError
from transport.loopback import Bus
from transport.mqtt import MqttBridge, mqtt_topic, parse_broker, parse_mqtt_topic


def test_topics_follow_the_standards_layout_and_a_bad_broker_address_is_refused():
    assert mqtt_topic("patrol", "dog-1", "order") == "uagv/v2/patrol/dog-1/order"
    assert parse_mqtt_topic("uagv/v2/patrol/dog-1/state") == ("patrol", "dog-1", "state")
    assert parse_mqtt_topic("uagv/v1/patrol/dog-1/state") is None and parse_mqtt_topic("uagv/v2/patrol/state") is None
    assert parse_broker("localhost:1883") == ("localhost", 1883) and parse_broker("1884") == ("127.0.0.1", 1884)
    with pytest.raises(TransportError, match="HOST:PORT"):
        parse_broker("localhost")


@pytest.fixture(scope="module")
def schemas():
    return vda_validators("order", "state", "connection", "instantActions", "factsheet")


class Spy:
    """An MQTT client that keeps every VDA 5050 message on the broker: (topic, payload, retain, qos)."""

    def __init__(self, address: str, pattern: str = "uagv/#"):
        import paho.mqtt.client as mqtt

        host, port = parse_broker(address)
        self.got, self.lock, ready = [], threading.Lock(), threading.Event()
        self.client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, protocol=mqtt.MQTTv311)
        self.client.on_message = lambda _c, _u, m: self._take(m)
        self.client.on_subscribe = lambda *_a: ready.set()
        self.client.connect(host, port)
        self.client.loop_start()
        self.client.subscribe(pattern, qos=1)
        assert ready.wait(5)

    def _take(self, m) -> None:
        with self.lock:
            self.got.append((m.topic, bytes(m.payload), bool(m.retain), m.qos))

    def close(self) -> None:
        self.client.loop_stop()
        self.client.disconnect()


def test_a_patrol_dispatched_on_zenoh_is_driven_by_an_mqtt_only_robot(tmp_path, schemas):
    site = load_site(make_site(tmp_path / "site", points=3, robots=1))
    r = site.config.robots[0]
    with broker(tmp_path) as address:
        spy = Spy(address)
        bus = Bus()
        service = MissionService(site, bus.service_session, lost_grace_s=GRACE_S)
        bridge = MqttBridge(bus.open(), address)
        robot = RobotNode.over_mqtt(address, simulated(site, r.id, speed=30.0), rate_hz=20,
                                    limits=limits_of(r))
        try:
            wait_for(lambda: service.core.progress[r.id].alive and r.id in service.control.factsheets, 10,
                     "the MQTT robot to be online and its factsheet read, through the bridge")
            reply = request_mission(bus.open(), site.config.site, {})
            assert service.wait_finished(reply["mission_id"], 60)
            assert [n.id for n in service.core.progress[r.id].reached] == reply["robots"][0]["stops"]
            assert robot.sim.errors == [] and bridge.counts["to_mqtt"] >= 2 and bridge.counts["to_zenoh"] > 10
            # on its ONLINE the service asked it for its state and its factsheet, through the bridge
            asked = [a["actionType"] for t, p, _r, _q in spy.got if t.endswith("/instantActions") for a in json.loads(p)["actions"]]
            assert {"stateRequest", "factsheetRequest"} <= set(asked)
            # the connection message is retained on the broker: a client that comes later gets it
            late = Spy(address, mqtt_topic(r.manufacturer, r.id, "connection"))
            wait_for(lambda: late.got, 5, "the retained connection message")
            topic, payload, retained, qos = late.got[0]
            assert retained and json.loads(payload)["connectionState"] == "ONLINE"
            late.close()
            # its link breaks: the broker sends its last will, and the service sees it gone
            robot.link.break_link()
            wait_for(lambda: not service.core.progress[r.id].alive, 15, "the robot's liveliness to go on the Zenoh side")
            wait_for(lambda: any(t.endswith("/connection") and json.loads(p)["connectionState"] == "CONNECTIONBROKEN" for t, p, _r, _q in spy.got),
                     5, "the last will")
        finally:
            robot._stop.set()
            bridge.close()
            service.close()
            bus.close()
            spy.close()
    kinds = {}
    for topic, payload, retained, qos in spy.got:  # every VDA 5050 message on the broker is valid
        kind = parse_mqtt_topic(topic)[2]
        kinds[kind] = kinds.get(kind, 0) + 1
        if kind in schemas:
            schemas[kind].validate(json.loads(payload))
        assert qos == (1 if kind == "connection" else 0) and (retained == (kind == "connection") or not retained)
    assert {"order", "state", "connection", "factsheet", "trajectory"} <= set(kinds) and kinds["state"] > 10
