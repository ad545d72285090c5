"""Faults on loopback, each bounded in time: the service killed (SIGKILL) mid-mission and
started again, stopped by SIGTERM, a robot killed and coming back, duplicate and out-of-order
messages. Real processes, real Zenoh sessions, real MCAP files, the real state file."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mission.audit.check import audit
from mission.service.client import request_mission
from mission.site.loading import load_site
from mission.sim.robot import RobotNode, simulated
from mission.service.store import StateStore
from tests.running import ask_when_up, free_endpoint, refused_only_in_a_race, wait_for
from tests.sites import make_site
from transport.messages import encode
from transport.record import read
from transport.zenoh import LinkOptions, open_session

ROOT = Path(__file__).resolve().parents[2]


def serve(site_path, records, endpoint, log_path):
    """``patrol serve`` as its own process, listening on ``endpoint``."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    log = open(log_path, "ab")
    return subprocess.Popen([sys.executable, "-m", "mission.cli", "serve", str(site_path), "--records", str(records), "--listen", endpoint],
                            stdout=log, stderr=log, env=env, cwd=ROOT)


def mission_row(records, mission_id):
    store = StateStore(Path(records) / "state.sqlite")
    try:
        return next((m for m in store.missions() if m.id == mission_id), None)
    finally:
        store.close()


@pytest.fixture(scope="module")
def site_path(tmp_path_factory):
    return make_site(tmp_path_factory.mktemp("faults"), points=6, robots=2)


@pytest.mark.long(45)
def test_service_killed_mid_mission_resumes_and_loses_nothing(site_path, tmp_path):
    site = load_site(site_path)
    endpoint, records, log_path = free_endpoint(), tmp_path / "missions", tmp_path / "serve.log"
    service = serve(site_path, records, endpoint, log_path)
    sessions, robots = [], {}
    try:
        for r in site.config.robots:
            s = open_session(LinkOptions(connect=(endpoint,)))
            sessions.append(s)
            robots[r.id] = RobotNode(s, simulated(site, r.id, speed=5.0), rate_hz=20)
        client = open_session(LinkOptions(connect=(endpoint,)))
        sessions.append(client)
        reply = ask_when_up(client, site.config.site, {})
        mid = reply["mission_id"]
        dog1 = next(r for r in reply["robots"] if r["robot"] == "dog-1")
        wait_for(lambda: robots["dog-1"].sim.last_node[1] >= 2, 60, "dog-1 to reach its first point")
        # a route update before the kill: dog-1 drops its last point (orderUpdateId 1)
        keep = [p for p in json.loads(json.dumps(_points(reply))) if p != dog1["stops"][-2]]
        request_mission(client, site.config.site, {"mission_id": mid, "points": keep})
        dropped = dog1["stops"][-2]  # (orderUpdateIds count the route update and every base extension)
        wait_for(lambda: robots["dog-1"].sim.order.orderUpdateId >= 1 and dropped not in {n.nodeId for n in robots["dog-1"].sim.order.nodes},
                 20, "the update at dog-1")
        time.sleep(1.5)  # states recorded and flushed
        service.send_signal(signal.SIGKILL)
        service.wait(10)
        row = mission_row(records, mid)
        assert row.status == "active" and len(row.revisions) == 2 and len(row.records) == 1
        saved = {r.robot: r.update_id for r in row.robots}  # (what the restarted service sends again)
        assert saved["dog-1"] >= 1
        first_part = Path(row.records[0])
        with pytest.raises(Exception):
            read(first_part)  # cut short by the kill
        # the robots drive on without the service; start it again
        service = serve(site_path, records, endpoint, log_path)
        wait_for(lambda: len(mission_row(records, mid).records) == 2, 60, "the mission to be resumed in a second part")
        # the robots kept their orders (the resent ones are duplicates), and the next update
        # continues the revision sequence: orderUpdateId 2
        keep2 = [p for p in keep if p != keep[-1]]
        assert ask_when_up(client, site.config.site, {"mission_id": mid, "points": keep2})
        wait_for(lambda: any(keep[-1] not in {n.nodeId for n in r.sim.order.nodes} and r.sim.order.orderUpdateId >= 2
                             for r in robots.values()), 20, "update 2 at a robot")
        assert len(mission_row(records, mid).revisions) >= 3
        wait_for(lambda: mission_row(records, mid).status == "finished", 120, "the mission to finish")
        for rid, r in robots.items():
            assert refused_only_in_a_race(r.sim, resent=saved[rid]), r.sim.errors  # no stale, repeated or inconsistent order
        service.send_signal(signal.SIGTERM)
        assert service.wait(20) == 0
        row = mission_row(records, mid)
        first, second = (Path(p) for p in row.records)
        # part 1 was recovered in place: complete, digest valid, and holds the dispatch and the update
        a1 = audit(first)
        assert a1.ok, a1.checks
        events = [json.loads(d) for t, _s, _l, d in read(first).messages if t == "patrol/events"]
        assert [e["kind"] for e in events][:2] == ["dispatch", "dispatch"] and "update" in [e["kind"] for e in events]
        # part 2 continues it and names it; it was closed when the mission ended
        c2 = read(second)
        assert c2.metadata["continues"]["previous"] == first.name
        assert any(json.loads(d)["kind"] == "resumed" for t, _s, _l, d in c2.messages if t == "patrol/events")
        assert audit(second).ok
    finally:
        if service.poll() is None:
            service.kill()
            service.wait(10)
        for r in robots.values():
            r.close()
        for s in sessions:
            s.close()
        print(log_path.read_text(errors="replace")[-3000:])


def _points(reply):
    return [s for r in reply["robots"] for s in r["stops"] if not s.endswith(":start")]


def test_sigterm_closes_the_record_cleanly_and_patrol_missions_lists_it(site_path, tmp_path, capsys):
    from mission.cli import main

    site = load_site(site_path)
    endpoint, records, log_path = free_endpoint(), tmp_path / "missions", tmp_path / "serve.log"
    service = serve(site_path, records, endpoint, log_path)
    client = open_session(LinkOptions(connect=(endpoint,)))
    try:
        reply = ask_when_up(client, site.config.site, {"robots": ["dog-1"]})
        time.sleep(0.5)
        service.send_signal(signal.SIGTERM)
        assert service.wait(20) == 0
    finally:
        if service.poll() is None:
            service.kill()
        client.close()
    row = mission_row(records, reply["mission_id"])
    assert row.status == "active"  # not done: the next start resumes it
    contents = read(Path(row.records[0]))  # complete without recovery
    events = [json.loads(d)["kind"] for t, _s, _l, d in contents.messages if t == "patrol/events"]
    assert events[-1] == "service stopped" and audit(Path(row.records[0])).ok
    assert main(["missions", "--records", str(records), "--site", str(site_path), "--json"]) == 0
    (listed,) = json.loads(capsys.readouterr().out)
    assert listed["mission_id"] == reply["mission_id"] and listed["status"] == "active" and listed["records"] == list(row.records)
    assert main(["missions", "--records", str(records), "--site", "another-site", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == []
    assert main(["missions", "--records", str(tmp_path / "nowhere")]) == 2


def test_duplicate_orders_and_repeated_or_out_of_order_states_change_nothing(site_path):
    from tests.running import mission
    from transport.messages import Order, State, decode
    from transport.zenoh import robot_key

    site = load_site(site_path)
    seen = {"orders": [], "states": []}

    def listen(bus):
        s = bus.open()
        return (s.declare_subscriber(robot_key("patrol", "dog-1", "order"), lambda m: seen["orders"].append(m.payload.to_bytes())),
                s.declare_subscriber(robot_key("patrol", "dog-1", "state"), lambda m: seen["states"].append(m.payload.to_bytes())))

    with mission(site, {"robots": ["dog-1"]}, speed=30.0, before=listen) as (bus, service, robots, reply, _subs):
        sim, prog = robots["dog-1"].sim, service.core.progress["dog-1"]
        wait_for(lambda: len(prog.reached) >= 2 and seen["orders"], 60, "dog-1 to reach two stops")
        order = decode(Order, seen["orders"][-1])
        t_start = sim.t_start
        forger = bus.open()
        pub = forger.declare_publisher(robot_key("patrol", "dog-1", "order"))
        for _ in range(3):  # the same order again: a duplicate, ignored without an error
            pub.put(seen["orders"][-1])
        time.sleep(0.5)
        assert sim.t_start == t_start and sim.order.orderUpdateId == order.orderUpdateId and sim.errors == []
        # states: an early one again (lower headerId, older timestamp) and the latest twice
        states = [decode(State, b) for b in seen["states"]]
        early = next(b for b, st in zip(seen["states"], states) if st.lastNodeSequenceId == 0)
        reached = list(prog.reached)
        spub = forger.declare_publisher(robot_key("patrol", "dog-1", "state"))
        latest = prog.last_state
        spub.put(early)
        spub.put(encode(latest))
        spub.put(encode(latest))
        time.sleep(0.5)
        assert prog.last_state.headerId >= latest.headerId  # not rolled back to the early state
        assert prog.reached[: len(reached)] == reached and len(set(prog.reached)) == len(prog.reached)  # nothing counted twice
        assert service.wait_finished(reply["mission_id"], 60.0)
        assert [r.id for r in prog.reached] == reply["robots"][0]["stops"]  # every stop once, in order


def test_router_restarted_mid_mission_clients_reconnect_and_the_mission_completes(site_path, tmp_path):
    from tests.running import routed

    site = load_site(site_path)
    records = tmp_path / "missions"
    with routed(site, speed=20.0, records_dir=records) as link:
        service, client = link.service, link.client
        reply = ask_when_up(client, site.config.site, {"robots": ["dog-1"]})
        prog = service.core.progress["dog-1"]
        wait_for(lambda: len(prog.reached) >= 1, 60, "dog-1 to reach a stop")
        link.stop_router()  # the router goes away ...
        time.sleep(2.0)
        before = service.counts["states"]
        link.start_router()  # ... and comes back on the same endpoint
        wait_for(lambda: service.counts["states"] > before + 5, 60, "states to flow through the new router")
        assert service.wait_finished(reply["mission_id"], 90.0)
        assert [x.id for x in prog.reached] == reply["robots"][0]["stops"]
        # a lost link is not a lost robot: every liveliness token went, but within the grace
        # period; the mission and its record went on to the end
        assert not prog.lost and not service.core.incomplete
        assert mission_row(records, reply["mission_id"]).status == "finished"
        record = Path(mission_row(records, reply["mission_id"]).records[0])
        kinds = [json.loads(d)["kind"] for t, _s, _l, d in read(record).messages if t == "patrol/events"]
        assert "robot silent" in kinds and "robot lost" not in kinds and kinds[-1] == "finished"
        assert audit(record).ok
        # and the service answers requests again
        assert ask_when_up(client, site.config.site, {"robots": ["dog-1"], "points": [site.config.inspection[0].id]}, timeout=30)["mission_id"]


def test_a_robot_takes_a_second_update_while_the_first_waits_for_its_stitch(site_path):
    """Two route updates in quick succession: the second starts at the first one's next node
    while the robot still dwells at the first one's stitching node."""
    from mission.planning.plan import Start, plan_site
    from mission.vda.orders import build_order

    site = load_site(site_path)
    r = site.robot("dog-1")
    sim = simulated(site, r.id, speed=1.0)
    p0 = plan_site(site, robots=["dog-1"])
    order, traj = build_order(p0.robots[0], p0.mission_id, 0, 1, "2026-12-13T00:00:00.000Z", site.config.site)
    assert sim.accept_order(order, 0.0)
    sim.accept_trajectory(traj, 0.0)
    first = traj.stops[1]
    now = 0.5 * first.eta_s  # on the way to the first point

    def update(k, points):
        node, seq = sim.next_node(now)
        n = next(x for x in sim.order.nodes if (x.nodeId, x.sequenceId) == (node, seq))
        start = Start(node, seq, (n.nodePosition.x, n.nodePosition.y, n.nodePosition.theta or 0.0))
        plan = plan_site(site, points=points, robots=["dog-1"], starts={"dog-1": start}, mission_id=p0.mission_id)
        o, t = build_order(plan.robots[0], p0.mission_id, k, k + 1, "2026-12-13T00:00:00.000Z", site.config.site)
        sim.accept_trajectory(t, now)  # (its trajectory first, as the service sends them)
        assert sim.accept_order(o, now), sim.errors
        sim.accept_trajectory(t, now)  # a repeated trajectory changes nothing
        return o

    rest = list(p0.robots[0].point_ids[1:])
    assert sim.next_node(now)[0] == first.nodeId
    o1 = update(1, rest[:-1])  # stitched at the first point
    now = first.eta_s + 0.5 * (first.depart_s - first.eta_s)  # dwelling there, the update still waiting
    # update 2 stitches at update 1's next node (the robot reaches that one whatever update 2
    # says): it drops another of update 1's points, and the one update 1 dropped
    dropped = [rest[-1], next(p for p in reversed(rest[:-1]) if p != o1.nodes[1].nodeId)]
    kept = [p for p in rest if p not in dropped]
    o2 = update(2, kept)
    assert o2.nodes[0].nodeId == o1.nodes[1].nodeId
    assert sim.errors == [] and len(sim.queued) == 2
    reached = []
    while not sim.finished(now) and now < 10_000:
        now += 0.5
        st = sim.state(now, "2026-12-13T00:00:00.000Z")
        if not reached or reached[-1] != st.lastNodeId:
            reached.append(st.lastNodeId)
    assert sim.finished(now) and sim.queued == [] and sim.trajectory.orderUpdateId == 2
    assert reached[-(len(o2.nodes) - 1):] == [n.nodeId for n in o2.nodes[1:]]  # ends on update 2's route, home last
    assert set(reached) >= set(kept) and not set(reached) & set(dropped)  # the dropped points are not visited


def test_a_lost_robot_with_no_one_to_take_over_leaves_the_mission_incomplete_with_the_reason(site_path, tmp_path):
    from tests.running import mission

    site = load_site(site_path)
    with mission(site, {"robots": ["dog-1"]}, speed=5.0, records_dir=tmp_path / "missions") as (_bus, service, robots, reply, _):
        wait_for(lambda: len(service.core.progress["dog-1"].reached) >= 1, 60, "dog-1 to reach a stop")
        robots.pop("dog-1").close()  # gone, and the mission has no other robot
        row = wait_for(lambda: next((m for m in service.state.missions() if m.status != "active"), None), 30, "the mission to end")
        assert row.id == reply["mission_id"] and row.status == "incomplete"
        assert "dog-1 lost and no other robot to take its points" in row.reason
        assert [r.lost for r in row.robots] == [True]


def test_a_service_started_without_resuming_closes_what_was_left_active(site_path, tmp_path):
    from mission.service import MissionService
    from mission.site.nodes import Node
    from mission.service.store import RobotRow, open_state
    from tests.running import Bus

    site = load_site(site_path)
    store = open_state(tmp_path / "missions")
    store.mission_started("left-over", site.config.site, {"points": "all", "robots": "all"}, 0.0,
                          [RobotRow("dog-1", 0, (Node("a", 2),), (), False, False)])
    store.close()
    bus = Bus()
    service = MissionService(site, bus.service_session, records_dir=tmp_path / "missions", resume=False)
    try:
        (row,) = service.state.missions()
        assert row.status == "incomplete" and row.reason.startswith("not resumed") and service.core.plans == {}
    finally:
        service.close()
        bus.close()
