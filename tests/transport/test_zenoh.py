"""The Zenoh link with real sessions on loopback (free ports, closed at the end): messages valid
against the official VDA 5050 schemas, service and robots end to end, late joiners, updates,
bad requests, robots that disappear."""

from __future__ import annotations

import json
import threading
import time

import jsonschema
import pytest

from mission.service.client import request_mission
from mission.site.loading import load_site
from mission.planning.plan import plan_site
from mission.service import MissionService
from mission.site.nodes import is_point, is_via_node, order_of
from mission.vda.orders import build_order
from planner import PlanningError
from tests.conftest import data_dir, vda_validators
from tests.running import GRACE_S, Bus, audited, mission, refused_only_in_a_race, routed, start_robot, wait_for
from tests.sites import make_site
from transport.errors import TransportError
from transport.messages import (
    Order,
    State,
    TrajectoryMessage,
    decode,
    encode,
    timestamp,
)
from transport.keys import robot_key
from transport.zenoh import PREFIX, LinkOptions, late_joiner_subscriber, session_config


@pytest.fixture(scope="module")
def schemas():
    return vda_validators("order", "state", "connection")


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    return load_site(make_site(tmp_path_factory.mktemp("z"), points=5, robots=2))


@pytest.fixture
def bus():
    b = Bus()
    yield b
    b.close()


class Recorder:
    """Every state (and connection) message seen on the bus, raw."""

    def __init__(self, session):
        self.states, self.connections = [], []
        self.lock = threading.Lock()
        self.subs = [
            session.declare_subscriber(f"{PREFIX}/*/*/state", lambda s: self._add(self.states, s)),
            session.declare_subscriber(f"{PREFIX}/*/*/connection", lambda s: self._add(self.connections, s)),
        ]

    def _add(self, where, sample):
        with self.lock:
            where.append(sample.payload.to_bytes())


def test_session_defaults_listen_on_loopback_only():
    cfg = json.loads(session_config(LinkOptions()).get_json("listen/endpoints"))
    assert cfg == ["tcp/127.0.0.1:0"]
    assert session_config(LinkOptions()).get_json("scouting/multicast/enabled") == "false"
    assert json.loads(session_config(LinkOptions(mode="client", connect=("tcp/127.0.0.1:7447",))).get_json("listen/endpoints")) == []
    with pytest.raises(TransportError, match="mode"):
        session_config(LinkOptions(mode="broker"))


def test_orders_valid_against_the_official_schema(site, schemas):
    plan = plan_site(site)
    for rp in plan.robots:
        order, traj = build_order(rp, plan.mission_id, 0, 1, timestamp(0.0), site.config.site)
        schemas["order"].validate(json.loads(encode(order)))
        assert order.nodes[0].nodeId == f"{rp.robot.id}:start"
        assert [n.sequenceId for n in order.nodes] == list(range(0, 2 * len(order.nodes), 2))
        assert [e.sequenceId for e in order.edges] == list(range(1, 2 * len(order.edges), 2))
        for n in order.nodes[1:]:
            if is_point(n.nodeId):
                (action,) = n.actions
                assert action.blockingType == "HARD" and action.parameter("dwell_s") > 0
            else:  # the way home, and the vias the precedence adds: no action
                assert n.actions == ()
        for e in order.edges:
            k = e.trajectory
            assert k.degree == 1 and len(k.knotVector) == len(k.controlPoints) + 2
            assert e.maxSpeed <= rp.robot.vmax + 1e-9
        assert decode(Order, encode(order)) == order and decode(TrajectoryMessage, encode(traj)) == traj


def test_service_and_two_robots_end_to_end(site, schemas):
    with mission(site, {"points": "all", "robots": "all"}, before=lambda b: Recorder(b.open())) as (_b, service, _r, reply, recorder):
        assert service.wait_finished(reply["mission_id"], 60.0)
        time.sleep(0.3)
    with recorder.lock:
        states = [json.loads(p) for p in recorder.states]
        connections = [json.loads(p) for p in recorder.connections]
    assert len(states) > 20
    for st in states:
        schemas["state"].validate(st)
    for c in connections:
        schemas["connection"].validate(c)
    assert {c["connectionState"] for c in connections} >= {"OFFLINE"}
    for r in reply["robots"]:
        prog = service.core.progress[r["robot"]]
        # every stop reported done, in the planned order
        assert [x.id for x in prog.reached if not is_via_node(x.id)] == r["stops"]
        last = [s for s in states if s["serialNumber"] == r["robot"]][-1]
        # after the order: same orderId, no node or edge states, not driving
        assert last["orderId"] == order_of(reply["mission_id"], r["robot"]) == r["order_id"] and last["nodeStates"] == [] and last["edgeStates"] == [] and last["driving"] is False
        assert all(a["actionStatus"] == "FINISHED" for a in last["actionStates"])


def test_late_robot_receives_its_order(bus, site):
    service = MissionService(site, bus.service_session)
    client = bus.open()
    try:
        time.sleep(0.3)
        reply = request_mission(client, site.config.site, {"robots": ["dog-1"]})
        # a second mission for the same robot is refused while it is out on the first
        with pytest.raises(PlanningError, match=f"dog-1 is out on mission {reply['mission_id']}"):
            request_mission(client, site.config.site, {"robots": ["dog-1"], "points": [site.config.inspection[0].id]})
        time.sleep(0.5)  # dispatched before the robot exists
        robot = start_robot(bus, site, "dog-1")
        try:
            assert service.wait_finished(reply["mission_id"], 60.0)
            again = request_mission(client, site.config.site, {"robots": ["dog-1"], "points": [site.config.inspection[0].id]})
            assert service.wait_finished(again["mission_id"], 60.0)  # back: it takes the next one
        finally:
            robot.close()
    finally:
        service.close()


def test_route_update_removes_a_point_and_stale_or_inconsistent_updates_are_refused(bus, site, schemas):
    service = MissionService(site, bus.service_session)
    recorder = Recorder(bus.open())
    robot = start_robot(bus, site, "dog-1", speed=25.0)
    client = bus.open()
    try:
        time.sleep(0.3)
        reply = request_mission(client, site.config.site, {"robots": ["dog-1"]})
        mid = reply["mission_id"]
        stops = reply["robots"][0]["stops"]
        prog = service.core.progress["dog-1"]
        assert wait_for(lambda: len(prog.reached) >= 1)
        # drop the last inspection point (not reached yet): same orderId, orderUpdateId 1
        dropped = stops[-2]
        keep = [p for p in stops[:-1] if p != dropped]
        update = request_mission(client, site.config.site, {"mission_id": mid, "points": keep})
        assert update["mission_id"] == mid
        assert wait_for(lambda: robot.sim.order.orderUpdateId >= 1)  # (2 when 1 lost the race to its stitching node)
        first = robot.sim.order.nodes[0]  # the update starts at a node of the first order, not at the start
        assert first.sequenceId > 0 and first.nodeId in stops
        assert service.wait_finished(mid, 60.0)
        taken = robot.sim.order.orderUpdateId
        assert refused_only_in_a_race(robot.sim), robot.sim.errors
        assert dropped not in [r.id for r in prog.reached]
        assert [r.id for r in prog.reached][-1] == "dog-1:start"
        # the robot's states carry the update; all of them are valid
        with recorder.lock:
            states = [json.loads(p) for p in recorder.states if b'"dog-1"' in p]
        for st in states:
            schemas["state"].validate(st)
        assert {0, taken} <= {st["orderUpdateId"] for st in states if st["orderId"] == order_of(mid, "dog-1")} <= set(range(taken + 1))
        # a stale update (0 after 1) and an inconsistent one are refused and reported
        order0 = robot.sim.order.model_copy(update={"orderUpdateId": 0})
        pub = service.outbox.publishers["dog-1"][0]
        pub.put(encode(order0))
        assert wait_for(lambda: any("stale" in (e.errorDescription or "") for e in robot.sim.errors))
        wrong = robot.sim.order.model_copy(update={"orderUpdateId": 5, "nodes": robot.sim.order.nodes[1:],
                                                   "edges": robot.sim.order.edges[1:]})
        pub.put(encode(wrong))
        assert wait_for(lambda: any("must start at the next node" in (e.errorDescription or "") for e in robot.sim.errors))
        assert robot.sim.order.orderUpdateId == taken
        assert any(e.errorType == "orderUpdateError" for e in robot.publish_state().errors)
    finally:
        robot.close()
        service.close()


@pytest.mark.long(17)
def test_a_lost_robot_hands_its_points_to_the_other_and_coming_back_goes_home(bus, site, caplog, tmp_path):
    caplog.set_level("INFO", logger="patrol.service")
    service = MissionService(site, bus.service_session, records_dir=tmp_path / "missions", lost_grace_s=GRACE_S)
    robots = {r.id: start_robot(bus, site, r.id, speed=20.0) for r in site.config.robots}
    client = bus.open()
    try:
        time.sleep(0.3)
        reply = request_mission(client, site.config.site, {"points": "all", "robots": "all"})
        mid = reply["mission_id"]
        planned = {r["robot"]: r["stops"] for r in reply["robots"]}
        assert wait_for(lambda: len(service.core.progress["dog-2"].reached) >= 1)
        robots.pop("dog-2").close()  # dog-2 disappears mid-mission
        assert wait_for(lambda: service.core.progress["dog-2"].lost)
        # its points go to dog-1; dog-2's current order becomes "from your next node, home" (both
        # updates out once the service says so: a count of updates would also count the bases
        # extended meanwhile, and one taken after the loss may come too late or too early)
        assert wait_for(lambda: any("dog-2 told to go home when it comes back" in r.getMessage() for r in caplog.records), 30,
                        "dog-2's points handed over and its way home sent")
        # (restarted only once the update is out: one that comes back while it is being sent may
        # take the order before it, refuse the update, and be planned again from where it is)
        r2 = site.robot("dog-2")
        published = []
        watch = late_joiner_subscriber(client, robot_key(r2.manufacturer, r2.id, "order"), lambda s: published.append(decode(Order, s.payload.to_bytes())))
        wait_for(lambda: published and published[-1].orderUpdateId == service.core.progress["dog-2"].update_id, 20, "dog-2's update to be out")
        watch.undeclare()
        back = robots["dog-2"] = start_robot(bus, site, "dog-2", speed=20.0)  # restarted, remembering nothing
        assert wait_for(lambda: back.sim.order is not None and back.sim.order.orderUpdateId == service.core.progress["dog-2"].update_id)
        points = {p.id for p in site.config.inspection}
        assert not {n.nodeId for n in back.sim.order.nodes[1:]} & points and back.sim.order.nodes[-1].nodeId == "dog-2:start"
        assert service.wait_finished(mid, 90.0)
        assert wait_for(lambda: service.core.progress["dog-2"].finished)  # it drove home
        done_by_1 = {r.id for r in service.core.progress["dog-1"].reached}
        done_by_2 = {r.id for r in service.core.progress["dog-2"].reached}
        assert points <= done_by_1 | done_by_2  # nothing is left undone
        assert (set(planned["dog-2"]) & points) - done_by_2 <= done_by_1
        (handed,) = [r.getMessage() for r in caplog.records if "robot dog-2 lost;" in r.getMessage()]
        assert "handed to dog-1 (in its order now)" in handed and "not handed over" not in handed
        # its space was kept out of while it was lost (the re-plan went round it), and freed when it was seen again
        assert any("dog-2 lost at" in r.getMessage() and "lost-dog-2" in r.getMessage() for r in caplog.records)
        assert any("lost-dog-2 cleared" in r.getMessage() for r in caplog.records)
        assert wait_for(lambda: service.state.missions()[0].status == "finished")
        wait_for(lambda: mid not in service.recorder.logs, 10, "the record to be closed")
        assert audited(tmp_path / "missions") == 1  # (a robot lost, its points handed over, back and home: the record audits)
    finally:
        for r in robots.values():
            r.close()
        service.close()


def test_bad_requests_get_error_replies_and_the_service_goes_on(bus, site, tmp_path):
    service = MissionService(site, bus.service_session)
    client = bus.open()
    key = f"patrol/{site.config.site}/missions"
    try:
        time.sleep(0.3)
        for payload, words in (
            (b"{not json", "not valid JSON"),
            (b"\xff\xfe", "not UTF-8"),
            (b'{"points": ["NOPE"]}', "NOPE"),
            (b'{"points": "some"}', "points must be"),
            (b'{"robots": ["dog-1"], "speed": 3}', "unknown key"),
            (b"[" * 100 + b"]" * 100, "nested deeper"),
        ):
            replies = list(client.get(key, payload=payload, timeout=30))
            assert len(replies) == 1 and replies[0].ok is None, payload
            assert words in json.loads(replies[0].err.payload.to_bytes())["error"]
        with pytest.raises(PlanningError, match="refused"):
            request_mission(client, site.config.site, {"points": ["NOPE"]})
        reply = request_mission(client, site.config.site, {"robots": ["dog-2"]})
        assert reply["mission_id"] and reply["robots"][0]["robot"] == "dog-2"
        assert service.counts["errors"] == 7 and service.counts["requests"] == 8
    finally:
        service.close()


def test_a_robot_that_disappears_is_seen_gone(bus, site, caplog):
    caplog.set_level("INFO", logger="patrol.service")
    service = MissionService(site, bus.service_session)
    robot = start_robot(bus, site, "dog-2")
    try:
        deadline = time.monotonic() + 10
        while not service.core.progress["dog-2"].alive and time.monotonic() < deadline:
            time.sleep(0.05)
        assert service.core.progress["dog-2"].alive
        robot.close()
        deadline = time.monotonic() + 10
        while service.core.progress["dog-2"].alive and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not service.core.progress["dog-2"].alive
        assert any("dog-2 is gone" in r.getMessage() for r in caplog.records)
    finally:
        service.close()


@pytest.mark.parametrize("payload", [b"", b"{", b"\xff", b'{"headerId": -1}', b"NaN", b'{"headerId": NaN}', b"[" * 64 + b"]" * 64])
def test_decode_refuses_malformed_states(payload):
    with pytest.raises(TransportError):
        decode(State, payload)


def test_instant_actions_and_generated_schemas(site, schemas):
    from transport.messages import Action, ActionParameter, InstantActions, json_schema

    d = data_dir() / "vda5050-2.1.0"
    official = jsonschema.Draft202012Validator(json.loads((d / "instantActions.schema").read_text()))
    msg = InstantActions(headerId=3, timestamp=timestamp(1.7e9), manufacturer="patrol", serialNumber="dog-1",
                         actions=(Action(actionType="cancelOrder", actionId="c-1", blockingType="HARD"),
                                  Action(actionType="inspect", actionId="i-1", blockingType="HARD",
                                         actionParameters=(ActionParameter(key="dwell_s", value=5.0),))))
    official.validate(json.loads(encode(msg)))
    # our own generated schemas accept what we emit, and reject what is wrong
    plan = plan_site(site, robots=["dog-1"])
    order, traj = build_order(plan.robots[0], plan.mission_id, 0, 1, timestamp(0.0), site.config.site)
    for model, message in ((Order, order), (TrajectoryMessage, traj), (InstantActions, msg)):
        validator = jsonschema.Draft202012Validator(json_schema(model))
        doc = json.loads(encode(message))
        validator.validate(doc)
        doc.pop("headerId")
        assert not validator.is_valid(doc)


def test_mission_through_a_router_with_clients(site):
    with routed(site) as link:
        time.sleep(0.5)
        reply = request_mission(link.client, site.config.site, {"robots": ["dog-1"]})
        assert link.service.wait_finished(reply["mission_id"], 60.0)
