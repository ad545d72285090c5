"""The Foxglove live view: ``patrol serve --foxglove`` watched by a plain WebSocket client
(``websockets``, subprotocol ``foxglove.sdk.v1``) during a real mission on loopback, a client
that joins late, and ``patrol replay --foxglove`` of a new and an old record."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from mission.audit.check import max_deviation
from mission.cli import main
from mission.site.loading import load_site
from mission.sim.robot import RobotNode, simulated
from tests.foxglove_client import FoxgloveClient
from tests.running import ask_when_up, free_endpoint, wait_for
from tests.sites import make_site
from transport.errors import TransportError
from transport.live import parse_address
from transport.record import read
from transport.zenoh import LinkOptions, open_session

ROOT = Path(__file__).resolve().parents[2]
OLD_RECORD = Path(__file__).parents[1] / "data" / "v0-record.mcap"


def test_an_address_is_a_port_or_host_and_port():
    assert parse_address("8765") == ("127.0.0.1", 8765)
    assert parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert parse_address("[::1]:9000") == ("::1", 9000)
    for bad in ("host", "70000", "127.0.0.1:"):
        with pytest.raises(TransportError, match="--foxglove"):
            parse_address(bad)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _on_route(poses, line) -> float:
    return max_deviation({"x": [p.x for p in line], "y": [p.y for p in line]}, [p[0] for p in poses], [p[1] for p in poses])


def test_serve_with_foxglove_shows_the_patrol_live_and_a_late_client_still_gets_the_map(tmp_path):
    site_path = make_site(tmp_path / "site", points=4, robots=2)
    site = load_site(site_path)
    endpoint, records, log_path = free_endpoint(), tmp_path / "missions", tmp_path / "serve.log"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    with open(log_path, "wb") as log:
        service = subprocess.Popen([sys.executable, "-m", "mission.cli", "serve", str(site_path), "--records", str(records),
                                    "--listen", endpoint, "--foxglove", "127.0.0.1:0"], stdout=log, stderr=log, env=env, cwd=ROOT)
    sessions, robots, clients = [], [], []
    try:
        url = wait_for(lambda: (m := re.search(r"ws://127\.0\.0\.1:\d+", log_path.read_text())) and m.group(0), 60, "the live view")
        early = FoxgloveClient(url)
        clients.append(early)
        early.until(lambda: {"/map", "/zones", "/tf"} <= set(early.topics()), 10, "the site's channels")
        assert early.info["op"] == "serverInfo" and site.config.site in early.info["name"]
        names = {t: c["schemaName"] for t, c in early.topics().items()}
        assert (names["/map"], names["/zones"], names["/tf"]) == ("foxglove.Grid", "foxglove.SceneUpdate", "foxglove.FrameTransform")
        assert early.topics()["/map"]["encoding"] == "protobuf"
        for r in site.config.robots:
            s = open_session(LinkOptions(connect=(endpoint,)))
            sessions.append(s)
            robots.append(RobotNode(s, simulated(site, r.id, speed=20.0), rate_hz=20))
        client = open_session(LinkOptions(connect=(endpoint,)))
        sessions.append(client)
        reply = ask_when_up(client, site.config.site, {})  # (asked again only where no service answered: a retry after a timeout would be a second mission)
        wanted = {"/routes", "/log", "/robots/dog-1/pose", "/robots/dog-1/progress"}
        early.until(lambda: wanted <= set(early.topics()), 20, "the mission's channels")
        early.subscribe("/map", "/routes", "/tf", "/log", "/robots/dog-1/pose", "/robots/dog-1/progress")
        early.until(lambda: len(early.of("/robots/dog-1/pose")) >= 20, 30, "dog-1's poses")
        # a client that joins now still gets the map, the zones and the routes
        late = FoxgloveClient(url)
        clients.append(late)
        late.until(lambda: {"/map", "/routes", "/log"} <= set(late.topics()), 10, "the channels (late client)")
        late.subscribe("/map", "/routes", "/log")
        (_, grid), = late.until(lambda: late.of("/map"), 5, "the map (late client)")
        assert (grid.column_count, len(grid.data) // grid.column_count) == (site.grid.occ.shape[1], site.grid.occ.shape[0])
        assert {e.id for _t, u in late.until(lambda: late.of("/routes"), 5, "the routes (late client)") for e in u.entities} == {"route/dog-1", "route/dog-2"}
        early.until(lambda: any(m["stops_done"] >= 1 for _t, m in early.of("/robots/dog-1/progress")), 60, "dog-1 to reach a stop")
        # ... and the service's recent log lines, the dispatch among them (sent before it came)
        late.until(lambda: any("dispatch" in m.message for _t, m in late.of("/log")), 5, "the recent log lines (late client)")
    finally:
        for c in clients:
            c.close()
        for r in robots:
            r.close()
        for s in sessions:
            s.close()
        service.send_signal(signal.SIGTERM)
        code = service.wait(20)
    assert code == 0, log_path.read_text()[-2000:]
    # the route as drawn, and the pose moving along it
    route = next(e for _t, u in early.of("/routes") for e in u.entities if e.id == "route/dog-1")
    assert [t.text.split(" ETA ")[0] for t in route.texts] == [f"{i} {s}" for i, s in enumerate(reply["robots"][0]["stops"], start=1)]
    assert all(re.fullmatch(r"\d\d:\d\d:\d\d", t.text.split(" ETA ")[1]) for t in route.texts)  # local clock times
    poses = [(m.pose.position.x, m.pose.position.y) for _t, m in early.of("/robots/dog-1/pose")]
    assert _on_route(poses, route.lines[0].points) < 0.3
    assert np.hypot(poses[-1][0] - poses[0][0], poses[-1][1] - poses[0][1]) > 1.0  # it moved
    times = [t for t, _m in early.of("/robots/dog-1/pose")]
    assert times == sorted(times)
    frames = {(m.parent_frame_id, m.child_frame_id) for _t, m in early.of("/tf")}
    assert {("world", "map"), ("map", "dog-1")} <= frames
    progress = [m for _t, m in early.of("/robots/dog-1/progress")]
    assert progress[-1]["mission_id"] == reply["mission_id"] and progress[-1]["stops"] == len(reply["robots"][0]["stops"])
    assert any(re.search(r"dog-1 reached \S+ \(1/", m.message) for _t, m in early.of("/log"))  # the service's log lines
    # the record of that mission plays back to Foxglove: every pose, in order, at the asked pace
    (record,) = records.rglob("*.mcap")
    _replays_in_order(record, speed=2.0, topic="/robots/dog-1/pose")


def _try(call):
    try:
        return call()
    except Exception:
        return None


def _watch(port: int, topic: str, out: dict) -> None:
    """A client of the replay's server (in a thread): subscribes to ``topic`` and the map,
    notes when each frame arrives, until the server goes away."""
    client = out["client"] = wait_for(lambda: _try(lambda: FoxgloveClient(f"ws://127.0.0.1:{port}")), 20, "the replay's server")
    client.until(lambda: topic in client.topics() and "/map" in client.topics(), 10, "the recorded channels")
    client.subscribe(topic, "/map")
    arrived = out["arrived"] = []
    try:
        while True:
            n = len(client.frames)
            client.pump(0.05)
            arrived += [time.monotonic()] * (len(client.frames) - n)
    except Exception:  # the server went away: the replay is over
        return


def _replays_in_order(record: Path, speed: float, topic: str) -> None:
    port, out = _free_port(), {}
    watcher = threading.Thread(target=_watch, args=(port, topic, out), daemon=True)
    watcher.start()
    assert main(["replay", str(record), "--foxglove", str(port), "--speed", str(speed), "--settle", "0.3"]) == 0
    watcher.join(10)
    client = out["client"]
    client.close()
    recorded = [(t, data) for top, _s, t, data in sorted(read(record).messages, key=lambda m: m[2]) if top == topic]
    got = client.of(topic)
    assert [t for t, _m in got] == [t for t, _d in recorded]  # every pose, in order, with its recorded time
    assert client.of("/map")
    span = (recorded[-1][0] - recorded[0][0]) / 1e9 / speed
    pose_arrivals = [a for a, (top, _t, _m) in zip(out["arrived"], client.frames) if top == topic]
    assert pose_arrivals[-1] - pose_arrivals[0] >= 0.8 * span  # paced, not dumped at once


def test_a_record_from_before_the_sdk_replays_to_foxglove():
    _replays_in_order(OLD_RECORD, speed=0.5, topic="/robots/dog-1/pose")


def test_the_live_view_over_tls_takes_the_certificates_secure_config_makes(tmp_path):
    import ssl

    pytest.importorskip("cryptography")
    from mission.views.live import open_live_view
    from transport.secure import SERVICE_CN, make_certs

    certs = make_certs(tmp_path / "certs", [SERVICE_CN])
    site = load_site(make_site(tmp_path / "site", points=2, robots=1))
    view = open_live_view(site, "127.0.0.1:0", certs)
    try:
        assert view.server.url.startswith("wss://127.0.0.1:")
        trust = ssl.create_default_context(cafile=str(certs / "ca.pem"))
        client = FoxgloveClient(view.server.url, ssl=trust)
        try:
            client.until(lambda: "/map" in client.topics(), 10, "the map's channel over TLS")
            client.subscribe("/map")
            client.until(lambda: client.of("/map"), 5, "the map over TLS")
        finally:
            client.close()
        with pytest.raises(Exception):  # a client that does not trust the site's CA gets nothing
            FoxgloveClient(view.server.url, ssl=ssl.create_default_context())
        with pytest.raises(Exception):  # nor one that does not speak TLS
            FoxgloveClient(view.server.url.replace("wss://", "ws://"))
    finally:
        view.close()
    with pytest.raises(TransportError, match="mission-service.pem"):
        open_live_view(site, "127.0.0.1:0", tmp_path / "nowhere")


def test_the_foxglove_layout_shows_what_the_live_view_publishes_for_the_demo_site():
    """configs/foxglove/patrol.json: every topic its panels name is one the demo site's live view
    publishes, and its 3D panel is on the map frame."""
    from mission.views.live import LiveView
    from transport.live import LiveServer

    layout = json.loads((ROOT / "configs" / "foxglove" / "patrol.json").read_text())
    panels = layout["configById"]
    site = load_site(ROOT / "configs" / "sites" / "demo" / "site.yaml")
    view = LiveView(site, LiveServer("127.0.0.1", 0))
    try:
        from mission.planning.plan import plan_site
        from mission.sim.robot import simulated
        from mission.vda.orders import build_order
        from transport.messages import timestamp

        plan = plan_site(site)
        view.plan_written(plan)
        for rp in plan.robots:
            order, traj = build_order(rp, plan.mission_id, 0, 1, timestamp(0), site.config.site)
            sim = simulated(site, rp.robot.id)
            sim.accept_order(order, 0.0)
            sim.accept_trajectory(traj, 0.0)
            view.received(f"patrol/uagv/v2/{rp.robot.manufacturer}/{rp.robot.id}/state", sim.state(1.0, timestamp(1.0)))
            view.sent(f"patrol/uagv/v2/{rp.robot.manufacturer}/{rp.robot.id}/order", order)
        view.hold("dog-2", (20.0, 10.0), (("S1", 22.0, 10.0),), "at dog-2:via-1: dog-1 has not left S1 at (22.0, 10.0)")
        from mission.results.grading import Reading, grade

        r = Reading("T3-front", 112.0, "degC")
        view.reading("dog-1", r, grade(site.point("T3-front").measure, r), True, (77.0, 43.0))
        published = set(view.server._channels)
    finally:
        view.close()
    three_d = panels["3D!patrol"]
    assert three_d["followTf"] == "map" and set(three_d["topics"]) <= published
    named = {p["topicPath"].strip('"') for k, p in panels.items() if "topicPath" in p} | {panels["RosOut!log"]["topicToRender"]}
    assert named <= published | {"/log"}, named - published
    ids = set()

    def leaves(node):
        if isinstance(node, str):
            ids.add(node)
        else:
            leaves(node["first"])
            leaves(node["second"])

    leaves(layout["layout"])
    assert ids == set(panels)


def test_a_held_robot_is_drawn_where_it_waits_and_removed_when_it_goes_on():
    """``/holds``: a red ring where the precedence holds a robot, a line to the space it waits
    for, whom it waits for; a late client gets it too; gone once the robot is let go."""
    from mission.views.live import LiveView
    from tests.foxglove_client import FoxgloveClient
    from transport.live import LiveServer

    site = load_site(ROOT / "configs" / "sites" / "demo" / "site.yaml")
    view = LiveView(site, LiveServer("127.0.0.1", 0))
    try:
        view.hold("dog-2", (20.0, 10.0), (("S1", 22.0, 10.0),), "at dog-2:via-1: dog-1 has not left S1 at (22.0, 10.0)")
        client = FoxgloveClient(view.server.url)
        try:
            client.until(lambda: "/holds" in client.topics(), 5, "the /holds channel")
            client.subscribe("/holds")
            (_t, update), *_ = client.until(lambda: client.of("/holds"), 5, "the hold (late client)")
            (entity,) = update.entities
            assert entity.id == "hold/dog-2" and "dog-1 has not left S1" in entity.texts[0].text
            ring, link = entity.lines
            assert (link.points[0].x, link.points[1].x) == (20.0, 22.0) and len(ring.points) == 24
            view.unhold("dog-2")
            gone = client.until(lambda: [u for _t, u in client.of("/holds") if u.deletions], 5, "the hold removed")
            assert gone[0].deletions[0].id == "hold/dog-2"
        finally:
            client.close()
    finally:
        view.close()


def test_a_point_read_is_shown_coloured_by_its_grade_to_a_late_client_too():
    """``/findings``: each point read, a sphere coloured by its grade with the value and rule."""
    from mission.views.live import LiveView
    from mission.results.grading import Reading, grade
    from mission.site.measure import MeasureConfig
    from tests.foxglove_client import FoxgloveClient
    from transport.live import LiveServer

    site = load_site(ROOT / "configs" / "sites" / "demo" / "site.yaml")
    view = LiveView(site, LiveServer("127.0.0.1", 0))
    try:
        r = Reading("T3-front", 112.0, "degC")
        view.reading("dog-1", r, grade(MeasureConfig(kind="temperature", warn=80, alarm=100), r), True, (77.0, 43.0))
        client = FoxgloveClient(view.server.url)
        try:
            client.until(lambda: "/findings" in client.topics(), 5, "the /findings channel")
            client.subscribe("/findings")
            (_t, update), *_ = client.until(lambda: client.of("/findings"), 5, "the finding (late client)")
            (entity,) = update.entities
            assert entity.id == "finding/T3-front" and entity.spheres[0].pose.position.x == 77.0
            assert entity.spheres[0].color.r > 0.8 > entity.spheres[0].color.g  # red: an alarm
            assert "T3-front ALARM: 112 °C: over its alarm (100 °C)" == entity.texts[0].text
        finally:
            client.close()
    finally:
        view.close()
