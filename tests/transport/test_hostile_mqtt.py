"""Hostile MQTT (issue 26, findings 2-4), on a real Mosquitto: a forged state far ahead in
headerId, messages that killed the bridge, a flood of made-up vehicles, a bridge cut from its
broker; and the secured broker ``patrol secure-config`` writes, where a vehicle's certificate
cannot speak as another vehicle."""

from __future__ import annotations

import json
import threading
import time

import pytest

from mission.service.client import request_mission
from mission.site.loading import load_site
from mission.sim.robot import RobotNode, simulated, limits_of
from mission.service import MissionService
from mission.site.nodes import order_of
from tests.mosquitto import broker
from tests.running import GRACE_S, wait_for
from tests.sites import make_site
from transport.loopback import Bus
from transport.messages import encode
from transport.mqtt import MAX_VEHICLES, MqttBridge, mqtt_topic, parse_broker


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    return load_site(make_site(tmp_path_factory.mktemp("mqtt-hostile"), points=3, robots=1))


def _client(address: str, tls=None, name: str = ""):
    import paho.mqtt.client as mqtt

    host, port = parse_broker(address)
    c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=name, protocol=mqtt.MQTTv311)
    if tls is not None:
        c.tls_set(ca_certs=str(tls[0]), certfile=str(tls[1]), keyfile=str(tls[2]))
    c.connect(host, port)
    c.loop_start()
    return c


class Fleet:
    """The service on Zenoh, the bridge, and the site's one robot on MQTT only."""

    def __init__(self, site, address: str, speed: float = 20.0, **bridge):
        r = site.config.robots[0]
        self.bus = Bus()
        self.logs: list[str] = []
        self.service = MissionService(site, self.bus.service_session, lost_grace_s=GRACE_S)
        self.bridge = MqttBridge(self.bus.open(), address, log=self.logs.append, **bridge)
        self.robot = RobotNode.over_mqtt(address, simulated(site, r.id, speed=speed), rate_hz=20,
                                         limits=limits_of(r))
        self.id = r.id
        wait_for(lambda: self.service.core.progress[r.id].alive, 10, "the MQTT robot online through the bridge")

    def close(self) -> None:
        self.robot._stop.set()
        self.bridge.close()
        self.service.close()
        self.bus.close()


def test_a_forged_state_far_ahead_on_an_unsecured_broker_does_not_silence_the_robot(site, tmp_path, caplog):
    caplog.set_level("INFO", logger="patrol.service")
    with broker(tmp_path) as address:
        fleet = Fleet(site, address)
        try:
            reply = request_mission(fleet.bus.open(), site.config.site, {})
            wait_for(lambda: (st := fleet.service.core.progress[fleet.id].last_state) is not None and st.orderId == order_of(reply["mission_id"], fleet.id),
                     10, "the robot on its order")
            real = fleet.service.core.progress[fleet.id].last_state
            forged = real.model_copy(update={"headerId": real.headerId + 90_000,
                                             "agvPosition": real.agvPosition.model_copy(update={"x": real.agvPosition.x + 3.0})})
            attacker = _client(address, name="anonymous")
            attacker.publish(mqtt_topic("patrol", fleet.id, "state"), encode(forged)).wait_for_publish(5)
            assert fleet.service.wait_finished(reply["mission_id"], 60)  # the real robot's stream won
            assert any("its states come from two sources" in r.getMessage() for r in caplog.records if "ALARM" in r.getMessage())
            attacker.loop_stop()
        finally:
            fleet.close()


@pytest.mark.long(18)
def test_forged_states_that_keep_coming_are_an_alarm_at_once_and_nothing_is_dispatched_while_they_last(site, tmp_path, caplog):
    """Finding 6: a copy of the robot's state 5000 ahead in headerId, at (1, 1), every 0.3 s
    through an unsecured broker. The alarm comes while the forger goes on; the service never shows
    the robot at (1, 1); a patrol asked for meanwhile is withheld from it; once the forger stops,
    the robot is trusted again, is sent its order, and the patrol ends finished."""
    caplog.set_level("INFO", logger="patrol.service")
    with broker(tmp_path) as address:
        fleet = Fleet(site, address)
        svc, rid = fleet.service, fleet.id
        try:
            # the robot's ONLINE message starts its headerIds afresh (the stream taken is let go) and may come after its
            # first state (another topic): the forger begins only once a state after the ONLINE is taken, so that it forges
            # beside a stream the service already follows (a robot reports on events and a heartbeat, not 10 times a second)
            # (the ONLINE told to the core lets the stream taken go, then asks for a state: instant actions 1 and 2)
            wait_for(lambda: svc.core.operator.actions >= 2, 10, "the robot's ONLINE")
            gate = svc.core.trust.gates[rid]
            wait_for(lambda: svc.core.progress[rid].last_state is not None and gate.trusted is not None, 20,
                     "the robot's first state after its ONLINE")
            real = svc.core.progress[rid].last_state
            attacker, stop, shown = _client(address, name="anonymous"), threading.Event(), []

            def forge():
                k = 0
                while not stop.is_set():
                    k += 1
                    forged = real.model_copy(update={"headerId": real.headerId + 5000 + k,
                                                     "agvPosition": real.agvPosition.model_copy(update={"x": 1.0, "y": 1.0})})
                    attacker.publish(mqtt_topic("patrol", rid, "state"), encode(forged))
                    st = svc.core.progress[rid].last_state  # (None from a dispatch until a state is taken)
                    shown.append((st.agvPosition.x, st.agvPosition.y) if st is not None else None)
                    stop.wait(0.3)

            forger = threading.Thread(target=forge, daemon=True)
            forger.start()
            try:
                wait_for(lambda: any("ALARM" in r.getMessage() and "two sources" in r.getMessage() for r in caplog.records), 20, "the alarm")
                assert svc.core.trust.withheld(rid)
                mid = request_mission(fleet.bus.open(), site.config.site, {})["mission_id"]
                wait_for(lambda: any("withheld" in r.getMessage() for r in caplog.records), 20, "the order withheld")
                assert fleet.robot.sim.order is None or fleet.robot.sim.order.orderId != order_of(mid, rid)  # (never reached the robot)
                wait_for(lambda: len(shown) >= 8, 20, "a few more forged states")
                assert svc.core.trust.withheld(rid)  # (the forger goes on: so does the doubt)
            finally:
                stop.set()
                forger.join()
                attacker.loop_stop()
            assert (1.0, 1.0) not in shown
            assert svc.wait_finished(mid, 90)
            assert fleet.robot.sim.order.orderId == order_of(mid, rid) and not svc.core.trust.withheld(rid)
            assert any("trusted again" in r.getMessage() for r in caplog.records)
        finally:
            fleet.close()


def test_an_invalid_key_and_a_deep_payload_are_dropped_and_the_bridge_carries_the_patrol_on(site, tmp_path):
    with broker(tmp_path) as address:
        fleet = Fleet(site, address)
        try:
            attacker = _client(address, name="anonymous")
            attacker.publish("uagv/v2/pa*trol/dog-1/state", b'{"headerId": 1}').wait_for_publish(5)
            attacker.publish(mqtt_topic("patrol", fleet.id, "connection"), b"[" * 200_000).wait_for_publish(5)
            attacker.publish(mqtt_topic("patrol", fleet.id, "state"), b"\xff not json").wait_for_publish(5)
            wait_for(lambda: fleet.bridge.counts["dropped"] >= 3, 10, "the bad messages dropped")
            assert fleet.bridge.counts["failed"] == 0
            assert any("Zenoh key" in line or "letters, digits" in line for line in fleet.logs)
            reply = request_mission(fleet.bus.open(), site.config.site, {})
            assert fleet.service.wait_finished(reply["mission_id"], 60)
            attacker.loop_stop()
        finally:
            fleet.close()


def test_made_up_vehicles_get_no_token_and_one_gone_offline_leaves_nothing_behind(site, tmp_path):
    def online(serial: str) -> bytes:
        return json.dumps({"headerId": 1, "timestamp": "2026-12-17T00:00:00.000Z", "version": "2.1.0", "manufacturer": "patrol",
                           "serialNumber": serial, "connectionState": "ONLINE"}).encode()

    # (a broker's queue per client is bounded, 1000 by default: past it, Mosquitto drops what the
    # slower bridge has not taken yet; unbounded here, so that every made-up vehicle reaches both)
    unbounded = lambda port: f"listener {port} 127.0.0.1\nallow_anonymous true\npersistence false\nmax_queued_messages 0\n"  # noqa: E731
    with broker(tmp_path, unbounded) as address:
        with Bus() as bus:
            mine = MqttBridge(bus.open(), address, vehicles=[("patrol", site.config.robots[0].id)])
            anyone = MqttBridge(bus.open(), address)
            try:
                attacker = _client(address, name="anonymous")
                for k in range(3000):
                    attacker.publish(mqtt_topic("patrol", f"fake-{k}", "connection"), online(f"fake-{k}"), qos=1)
                wait_for(lambda: anyone.counts["to_zenoh"] + anyone.counts["dropped"] >= 3000, 30,
                         f"the flood through (mine {mine.counts}, anyone {anyone.counts})")
                assert len(mine.tokens) == 0 and len(mine.publishers) == 0  # not its site's vehicles
                assert len(anyone.tokens) == MAX_VEHICLES and len(anyone.publishers) <= MAX_VEHICLES  # a cap, stated
                # a connection message on fake-1's topic naming another vehicle moves nothing
                attacker.publish(mqtt_topic("patrol", "fake-1", "connection"), online("fake-2").replace(b"ONLINE", b"OFFLINE"),
                                 qos=1).wait_for_publish(5)
                wait_for(lambda: anyone.counts["refused"] >= 1, 5, "the message naming another vehicle refused")
                assert ("patrol", "fake-1") in anyone.tokens
                # one vehicle goes OFFLINE: its token and its publishers go with it
                attacker.publish(mqtt_topic("patrol", "fake-0", "connection"), online("fake-0").replace(b"ONLINE", b"OFFLINE"),
                                 qos=1).wait_for_publish(5)
                wait_for(lambda: ("patrol", "fake-0") not in anyone.tokens, 5, "fake-0's token gone")
                assert not any("/fake-0/" in k for k in anyone.publishers)
                attacker.loop_stop()
            finally:
                mine.close()
                anyone.close()


def test_a_bridge_cut_from_its_broker_takes_the_vehicles_liveliness_with_it(site, tmp_path):
    import subprocess

    with broker(tmp_path) as address:
        fleet = Fleet(site, address)
        try:
            proc = next(p for p in _children("mosquitto"))
            proc.terminate()
            wait_for(lambda: not fleet.service.core.progress[fleet.id].alive, 15, "the robot's liveliness gone on the Zenoh side")
            assert fleet.bridge.tokens == {}
        finally:
            fleet.close()
    del subprocess


def _children(name: str):
    """The processes of this test run called ``name`` (the broker the fixture started)."""
    import os
    import signal as _signal

    class Proc:
        def __init__(self, pid: int):
            self.pid = pid

        def terminate(self) -> None:
            os.kill(self.pid, _signal.SIGTERM)

    me = os.getpid()
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = open(f"/proc/{entry}/stat").read()
        except OSError:
            continue
        if f"({name})" in stat and int(stat.split(") ")[1].split()[1]) == me:
            yield Proc(int(entry))


def test_a_secured_broker_refuses_a_vehicle_speaking_as_another(tmp_path):
    """The broker ``patrol secure-config --make-certs`` configures (its mosquitto.conf, ACL and
    certificates, as written): a vehicle's certificate cannot publish as another vehicle, and
    neither a client without a certificate nor one whose certificate another CA signed gets a
    link: a forger cannot publish at all."""
    from mission.cli import main
    from transport.secure import BRIDGE_CN, make_certs, mqtt_tls

    pytest.importorskip("cryptography", reason="the certificates are made with the 'cryptography' package (test extra)")
    (tmp_path / "site").mkdir()
    site_path = make_site(tmp_path / "site", points=2, robots=2)
    out, certs = tmp_path / "secure", tmp_path / "certs"
    assert main(["secure-config", str(site_path), "--out", str(out), "--certs", str(certs), "--make-certs", "--mqtt-port", "8883"]) == 0
    conf = (out / "mosquitto.conf").read_text()
    assert "listener 8883 127.0.0.1" in conf and "require_certificate true" in conf
    other = make_certs(tmp_path / "other-ca", ["dog-1"])  # (the forger's own CA: a certificate named like the robot)
    (tmp_path / "broker").mkdir()
    with broker(tmp_path / "broker", lambda port: conf.replace("listener 8883 ", f"listener {port} ")) as address:
        got, lock = [], threading.Lock()
        bridge = _client(address, mqtt_tls(certs, BRIDGE_CN), name="bridge-spy")
        bridge.on_message = lambda _c, _u, m: (lock.acquire(), got.append(m.topic), lock.release())
        bridge.subscribe("uagv/v2/+/+/state", qos=0)
        time.sleep(0.5)
        dog1 = _client(address, mqtt_tls(certs, "dog-1"), name="dog-1")
        dog1.publish(mqtt_topic("patrol", "dog-1", "state"), b"{}").wait_for_publish(5)
        dog1.publish(mqtt_topic("patrol", "dog-2", "state"), b"{}").wait_for_publish(5)  # as another vehicle
        wait_for(lambda: "uagv/v2/patrol/dog-1/state" in got, 5, "dog-1's own state at the bridge")
        time.sleep(0.5)
        assert got == ["uagv/v2/patrol/dog-1/state"]  # the broker dropped the one it wrote as dog-2
        # and without a certificate of the site's CA there is no link at all
        import paho.mqtt.client as mqtt
        import ssl

        host, port = parse_broker(address)
        anon = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, protocol=mqtt.MQTTv311)
        anon.tls_set(ca_certs=str(certs / "ca.pem"), cert_reqs=ssl.CERT_REQUIRED)
        with pytest.raises((ssl.SSLError, OSError, ConnectionError)):
            anon.connect(host, port)
            anon.loop_start()
            time.sleep(0.5)
            if not anon.is_connected():
                raise ConnectionError("no certificate, no link")
        anon.loop_stop()
        with pytest.raises((ssl.SSLError, OSError, ConnectionError)):  # (a certificate of another CA: refused at the handshake)
            forger = _client(address, (certs / "ca.pem", other / "dog-1.pem", other / "dog-1.key"), name="forger")
            time.sleep(0.5)
            forger.loop_stop()
            if not forger.is_connected():
                raise ConnectionError("another CA's certificate, no link")
        assert got == ["uagv/v2/patrol/dog-1/state"]
        for c in (bridge, dog1):
            c.loop_stop()
            c.disconnect()


def test_fuzzing_the_blockages_control_and_the_bridge_leaves_them_working(site, tmp_path):
    """A hundred generated messages at each of the three surfaces (tools/fuzz_link.py
    --surfaces sends 10 000): every request refused with a reason, nothing stored, no failure,
    and the MQTT robot's patrol beside them finishes."""
    import logging

    from mission.sim.fuzzing import fuzz_surfaces

    logging.getLogger("patrol").setLevel(logging.ERROR)
    try:
        with broker(tmp_path) as address:
            report = fuzz_surfaces(site, address, n=100, seed=3, speed=20.0, log=lambda _m: None)
    finally:
        logging.getLogger("patrol").setLevel(logging.NOTSET)
    for name in ("blockages queryable", "control queryable"):
        assert set(report[name]) <= {"refused with a reason", "listed, nothing changed"}, (name, report[name])
    assert report["blockages stored"] == {"0": 1}
    assert report["failures"] == {"service": 0, "bridge": 0}
    assert report["bridge (MQTT side)"]["dropped"] > 10  # (and the rest carried: well formed, for the service to judge)
    assert report["the patrol beside it"] == {"finished": 1}


def test_the_vehicle_cap_serves_known_vehicles_always_and_gives_a_silent_strangers_place_to_a_newcomer():
    from transport.mqtt import VehicleCap

    cap = VehicleCap(known={("patrol", "dog-1")}, others=True, cap=3, stale_s=60.0)
    assert [cap.admit(("x", f"fake-{k}"), 0.0) for k in range(3)] == [(True, None)] * 3
    assert cap.admit(("x", "fake-3"), 10.0) == (False, None)  # (full; none silent long enough)
    assert cap.admit(("patrol", "dog-1"), 10.0) == (True, None)  # (a site's own robot: never counted)
    assert cap.admit(("x", "fake-1"), 30.0) == (True, None)  # (served already: heard again)
    assert cap.admit(("x", "fake-3"), 61.0) == (True, ("x", "fake-0"))  # (fake-0 silent 61 s: its place)
    assert cap.admit(("x", "fake-4"), 62.0) == (True, ("x", "fake-2"))
    assert cap.admit(("x", "fake-5"), 63.0) == (False, None)  # (fake-1 was heard at 30 s: silent 33 s only)
    mine = VehicleCap(known={("patrol", "dog-1")}, others=False)
    assert mine.admit(("x", "fake-0"), 0.0) == (False, None) and mine.admit(("patrol", "dog-1"), 0.0) == (True, None)


def test_a_flood_of_made_up_vehicles_never_locks_out_the_sites_own_and_a_refused_vehicle_is_an_alarm(site, tmp_path):
    """Finding 7: 3000 made-up serials fill the cap; the site's own robot, connecting after them,
    is served (its token on the Zenoh side), and a vehicle refused for the cap is named in an
    ALARM line of the bridge's log."""
    def online(serial: str) -> bytes:
        return json.dumps({"headerId": 1, "timestamp": "2026-12-17T00:00:00.000Z", "version": "2.1.0", "manufacturer": "patrol",
                           "serialNumber": serial, "connectionState": "ONLINE"}).encode()

    unbounded = lambda port: f"listener {port} 127.0.0.1\nallow_anonymous true\npersistence false\nmax_queued_messages 0\n"  # noqa: E731
    own = site.config.robots[0].id
    with broker(tmp_path, unbounded) as address:
        with Bus() as bus:
            logs: list[str] = []
            bridge = MqttBridge(bus.open(), address, vehicles=[("patrol", own)], others=True, log=logs.append)
            try:
                attacker = _client(address, name="anonymous")
                for k in range(3000):
                    attacker.publish(mqtt_topic("patrol", f"fake-{k}", "connection"), online(f"fake-{k}"), qos=1)
                attacker.publish(mqtt_topic("patrol", own, "connection"), online(own), qos=1).wait_for_publish(5)
                wait_for(lambda: ("patrol", own) in bridge.tokens, 30, f"the site's own robot served ({bridge.counts})")
                wait_for(lambda: bridge.counts["to_zenoh"] + bridge.counts["dropped"] >= 3001, 30, f"the flood through ({bridge.counts})")
                assert len(bridge.tokens) == MAX_VEHICLES + 1 and bridge.counts["capped"] == 3000 - MAX_VEHICLES
                alarms = [line for line in logs if line.startswith("ALARM mqtt-bridge:")]
                assert alarms and f"patrol/fake-{MAX_VEHICLES} is not served" in alarms[0] and "--site" in alarms[0]
                assert len(alarms) <= 100 + 3  # (named one by one up to a hundred, then one line per thousand)
                attacker.loop_stop()
            finally:
                bridge.close()
