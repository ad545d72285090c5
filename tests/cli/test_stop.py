"""Stopping: ``patrol serve``, ``robot``, ``router`` and ``mqtt-bridge``, each a process of its
own on free ports of 127.0.0.1, end on SIGTERM or SIGINT with status 0, having closed what they
hold: the service its records (whole) and its state (the next start resumes from it), every
process its port (a second one starts on it at once). How fast is measured by
``tools/bench_stop.py``, not here: a loaded machine must not fail these."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from mission.service.client import request_mission
from mission.site.loading import load_site
from mission.sim.robot import RobotNode, simulated
from mission.service.store import STATE_FILE, StateStore
from tests.running import ask_when_up, wait_for
from tests.sites import make_site
from transport.keys import alive_key, robot_key
from transport.loopback import free_endpoint
from transport.messages import Connection, decode
from transport.record import read
from transport.zenoh import LinkOptions, late_joiner_subscriber, open_session

ROOT = Path(__file__).resolve().parents[2]
DEMO = ROOT / "configs" / "sites" / "demo" / "site.yaml"
GONE_S = 30.0  # how long a stop may take here before it counts as hung (the machine may be loaded)


class Patrol:
    """A ``patrol`` command as a process of its own, its output in ``name``.log."""

    def __init__(self, folder: Path, name: str, *args):
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        self.log = folder / f"{name}.log"
        with open(self.log, "ab") as out:
            self.popen = subprocess.Popen([sys.executable, "-m", "mission.cli", *map(str, args)], stdout=out, stderr=out, env=env, cwd=ROOT)

    def said(self) -> str:
        return self.log.read_text(errors="replace")

    def wait_up(self, timeout: float = 120.0) -> None:
        """Until it says it runs ("Ctrl-C to stop"); AssertionError with its output if it ends first."""
        def up():
            assert self.popen.poll() is None, f"it ended with status {self.popen.returncode}: {self.said()[-2000:]}"
            return "Ctrl-C to stop" in self.said()

        wait_for(up, timeout, f"{self.log.stem} to start")

    def stop(self, sig) -> int:
        """Send ``sig``; its exit status (AssertionError if it lives on)."""
        self.popen.send_signal(sig)
        try:
            return self.popen.wait(GONE_S)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"{self.log.stem} still runs {GONE_S:.0f} s after {signal.Signals(sig).name}: {self.said()[-2000:]}") from None

    def __enter__(self):
        return self

    def __exit__(self, *_exc):
        if self.popen.poll() is None:
            self.popen.kill()
            self.popen.wait(10)


@pytest.fixture(scope="module")
def site_path(tmp_path_factory):
    return make_site(tmp_path_factory.mktemp("stop"), points=4, robots=1)


def mission_rows(records: Path) -> list:
    store = StateStore(records / STATE_FILE)
    try:
        return list(store.missions())
    finally:
        store.close()


@pytest.mark.long(18)
def test_serve_stopped_mid_patrol_closes_its_record_whole_and_the_next_start_on_its_port_resumes_it(site_path, tmp_path):
    site = load_site(site_path)
    endpoint, records = free_endpoint(), tmp_path / "missions"
    sessions = [open_session(LinkOptions(connect=(endpoint,))) for _ in range(2)]
    client, robot_session = sessions
    robot = RobotNode(robot_session, simulated(site, "dog-1", speed=2.0), rate_hz=10)
    try:
        with Patrol(tmp_path, "serve", "serve", site_path, "--records", records, "--listen", endpoint) as serve:
            reply = ask_when_up(client, site.config.site, {})
            wait_for(lambda: robot.sim.order is not None, 30, "the order at dog-1")
            assert serve.stop(signal.SIGTERM) == 0, serve.said()[-2000:]
        (row,) = mission_rows(records)
        assert row.id == reply["mission_id"] and row.status == "active"  # (not done: the next start resumes it)
        events = [e for t, _s, _l, e in read(Path(row.records[0])).messages if t == "patrol/events"]  # (every CRC checked)
        assert b"service stopped" in events[-1]
        with Patrol(tmp_path, "serve-again", "serve", site_path, "--records", records, "--listen", endpoint) as again:
            again.wait_up()  # (on the same port at once)
            wait_for(lambda: len(mission_rows(records)[0].records) == 2, 60, "the mission resumed in a second part")
            assert again.stop(signal.SIGINT) == 0, again.said()[-2000:]
        (row,) = mission_rows(records)
        assert row.status == "active" and all(read(Path(p)).messages for p in row.records)
    finally:
        robot.close()
        for s in sessions:
            s.close()


def test_serve_stopped_while_it_plans_cuts_the_request_short_and_dispatches_nothing(tmp_path):
    site = load_site(DEMO)  # (its patrol takes about a second to plan)
    endpoint, records = free_endpoint(), tmp_path / "missions"
    client = open_session(LinkOptions(connect=(endpoint,)))
    answer: list = []

    def ask():
        try:
            answer.append(request_mission(client, site.config.site, {}, timeout=GONE_S))
        except Exception as exc:
            answer.append(exc)

    try:
        with Patrol(tmp_path, "serve", "serve", DEMO, "--records", records, "--listen", endpoint) as serve:
            serve.wait_up()
            wait_for(lambda: _answers(client, site.config.site), 60, "the service's queryables")
            asking = threading.Thread(target=ask)
            asking.start()
            time.sleep(0.3)  # (the request is being planned)
            assert serve.stop(signal.SIGTERM) == 0, serve.said()[-2000:]
            asking.join(GONE_S)
        (got,) = answer
        assert isinstance(got, Exception) and "the service is stopping" in str(got), got
        assert mission_rows(records) == [] and list(records.rglob("*.mcap")) == []
    finally:
        client.close()


def _answers(session, site_name: str) -> bool:
    """Whether the service answers its blockages queryable (it is up, its queryables declared)."""
    from mission.service.client import request_blockages

    try:
        return "blockages" in request_blockages(session, site_name, {}, timeout=5.0)
    except Exception:
        return False


def test_robot_stopped_says_offline_and_a_second_starts_on_its_port(site_path, tmp_path):
    site = load_site(site_path)
    r = site.robot("dog-1")
    hub, own = free_endpoint(), free_endpoint()
    session = open_session(LinkOptions(listen=(hub,)))
    said: list = []
    sub = late_joiner_subscriber(session, robot_key(r.manufacturer, r.id, "connection"),
                                 lambda sample: said.append(decode(Connection, sample.payload.to_bytes()).connectionState))
    try:
        for n, sig in enumerate((signal.SIGTERM, signal.SIGINT)):
            with Patrol(tmp_path, f"robot-{n}", "robot", site_path, "--id", r.id, "--connect", hub, "--listen", own) as robot:
                robot.wait_up()
                wait_for(lambda n=n: said.count("ONLINE") > n, 30, "its ONLINE")
                assert robot.stop(sig) == 0, robot.said()[-2000:]
            wait_for(lambda n=n: said.count("OFFLINE") > n, 10, "its OFFLINE")  # (sent before its session closed)
    finally:
        sub.undeclare()
        session.close()


def test_router_stopped_lets_a_second_start_on_its_port(tmp_path):
    endpoint = free_endpoint()
    for n, sig in enumerate((signal.SIGTERM, signal.SIGINT)):
        with Patrol(tmp_path, f"router-{n}", "router", "--listen", endpoint) as router:
            router.wait_up()
            open_session(LinkOptions(mode="client", connect=(endpoint,))).close()  # (a client links to it: it listens there)
            assert router.stop(sig) == 0, router.said()[-2000:]


def test_mqtt_bridge_stopped_takes_its_vehicles_liveliness_and_a_second_brings_it_back(site_path, tmp_path):
    from tests.mosquitto import broker

    site = load_site(site_path)
    r = site.robot("dog-1")
    hub, own = free_endpoint(), free_endpoint()
    with broker(tmp_path) as address:
        session = open_session(LinkOptions(listen=(hub,)))
        vehicle = RobotNode.over_mqtt(address, simulated(site, r.id), rate_hz=10)

        def alive() -> bool:
            return any(reply.ok is not None for reply in session.liveliness().get(alive_key(r.manufacturer, r.id), timeout=1.0))

        try:
            for n, sig in enumerate((signal.SIGTERM, signal.SIGINT)):
                with Patrol(tmp_path, f"bridge-{n}", "mqtt-bridge", "--broker", address, "--site", site_path, "--connect", hub,
                            "--listen", own) as bridge:
                    bridge.wait_up()
                    wait_for(alive, 30, "the vehicle's liveliness through the bridge")
                    assert bridge.stop(sig) == 0, bridge.said()[-2000:]
                wait_for(lambda: not alive(), 10, "the vehicle's liveliness to go with the bridge")
        finally:
            vehicle.close()
            session.close()
