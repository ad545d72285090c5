"""The link on a diet (issue 38, item 2), pure: the trajectory goes once per route and a base
release is driven on it (``mission.vda.releases``); a route update without its trajectory is
refused, clearly; a late joiner takes the cached order with the route's trajectory; the robot
sends states on events and a heartbeat, its position on ``visualization``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mission.planning.plan import plan_site
from mission.sim.robot import RobotNode, simulated, what_changed
from mission.site.loading import load_site
from mission.vda.orders import order_message, order_nodes, released_through, trajectory_message
from mission.vda.releases import off_route
from mission.vda.reports import parse_stamp
from tests.conftest import vda_validators
from tests.sites import make_site
from transport.messages import NodePosition, Visualization, decode, encode, timestamp

RELEASE_S = 30.0


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    return load_site(make_site(tmp_path_factory.mktemp("releases"), points=6, robots=1, planner={"release_ahead_s": RELEASE_S}))


@pytest.fixture(scope="module")
def plan(site):
    return plan_site(site)


def messages(plan, update: int, from_node: int = 0, horizon=None):
    rp = plan.robots[0]
    return (order_message(rp, plan.mission_id, update, 1, timestamp(0), "m", release_s=RELEASE_S, from_node=from_node, horizon=horizon),
            trajectory_message(rp, plan.mission_id, 0, 1, timestamp(0), "m"))


def test_a_release_lies_on_the_route_and_anything_else_does_not(plan):
    rp = plan.robots[0]
    order, traj = messages(plan, 0)
    k = released_through(rp, 0, RELEASE_S)
    release, _ = messages(plan, 1, from_node=k, horizon=3)
    assert off_route(order, traj) == "" and off_route(release, traj) == ""
    assert sum(not n.released for n in release.nodes) <= 3  # (the horizon bounded)
    moved = release.model_copy(update={"nodes": (release.nodes[0], release.nodes[1].model_copy(update={
        "nodePosition": NodePosition(x=release.nodes[1].nodePosition.x + 1.0, y=release.nodes[1].nodePosition.y, mapId="m")}),
        *release.nodes[2:])})
    assert "1.00 m off the trajectory" in off_route(moved, traj)
    renamed = release.model_copy(update={"nodes": (release.nodes[0], release.nodes[1].model_copy(update={"nodeId": "elsewhere"}),
                                                    *release.nodes[2:])})
    assert "not on the trajectory" in off_route(renamed, traj)
    assert "after update" in off_route(order, traj.model_copy(update={"orderUpdateId": 2}))
    assert "of order" in off_route(order.model_copy(update={"orderId": "other"}), traj)


def test_a_base_release_sends_no_trajectory_and_the_robot_drives_on_through_it(site, plan):
    rp = plan.robots[0]
    sim = simulated(site, rp.robot.id)
    order, traj = messages(plan, 0)
    assert sim.accept_order(order, 0.0)
    sim.accept_trajectory(traj, 0.0)
    nodes = order_nodes(rp)
    k = released_through(rp, 0, RELEASE_S)
    end = rp.duration_s
    st = sim.state(end, timestamp(end))
    assert (st.lastNodeId, st.lastNodeSequenceId) == (nodes[k].id, nodes[k].seq)  # waiting where its base ends
    updates = 0
    while k < len(nodes) - 1:  # every base release, and no trajectory with any
        updates += 1
        release, _ = messages(plan, updates, from_node=k, horizon=2)
        assert not sim.waits_for_trajectory(release) and sim.accept_order(release, end), sim.errors
        assert sim.trajectory is traj and not sim.queued
        k = released_through(rp, k, RELEASE_S)
        end += rp.duration_s
        st = sim.state(end, timestamp(end))
        assert (st.lastNodeId, st.lastNodeSequenceId) == (nodes[k].id, nodes[k].seq), f"update {updates}"
    assert updates >= 2 and sim.errors == [] and st.nodeStates == () and not st.driving  # through to the end
    assert {a.actionStatus for a in st.actionStates} == {"FINISHED"} and len(st.actionStates) == 6  # every point inspected


def test_a_route_update_needs_its_trajectory_and_is_refused_without_one(site, plan):
    rp = plan.robots[0]
    sim = simulated(site, rp.robot.id)
    order, traj = messages(plan, 0)
    sim.accept_order(order, 0.0)
    sim.accept_trajectory(traj, 0.0)
    k = released_through(rp, 0, RELEASE_S)
    release, _ = messages(plan, 1, from_node=k)
    other = release.model_copy(update={"nodes": (release.nodes[0], release.nodes[1].model_copy(update={"nodeId": "elsewhere"}),
                                                  *release.nodes[2:])})
    assert sim.waits_for_trajectory(other)
    assert not sim.accept_order(other, 5.0)
    why = sim.errors[-1]
    assert why.errorType == "orderUpdateError" and "not on the route it drives" in why.errorDescription
    assert "no trajectory came for it" in why.errorDescription
    # its own trajectory first (as the service sends them): taken, over at its stitching node
    mine = traj.model_copy(update={"orderUpdateId": 1, "stops": tuple(
        s.model_copy(update={"nodeId": "elsewhere"}) if s.sequenceId == release.nodes[1].sequenceId else s for s in traj.stops)})
    sim.accept_trajectory(mine, 5.0)
    assert not sim.waits_for_trajectory(other) and sim.accept_order(other, 5.0)
    assert [q for _s, q in sim.queued] == [mine]


def test_a_late_joiner_takes_the_cached_order_with_the_routes_trajectory(site, plan):
    rp = plan.robots[0]
    nodes = order_nodes(rp)
    k = released_through(rp, 0, RELEASE_S)
    release, traj = messages(plan, 3, from_node=k)  # (the cache: update 3, the trajectory of update 0)
    for first in ("order", "trajectory"):
        sim = simulated(site, rp.robot.id)
        if first == "order":
            assert sim.accept_order(release, 0.0)
            sim.accept_trajectory(traj, 0.0)
        else:
            sim.accept_trajectory(traj, 0.0)
            assert sim.accept_order(release, 0.0)
        assert sim.trajectory is traj
        st = sim.state(0.0, timestamp(0))
        assert (st.lastNodeId, st.lastNodeSequenceId) == (nodes[k].id, nodes[k].seq)  # at the order's first node
        assert np.hypot(st.agvPosition.x - nodes[k].x, st.agvPosition.y - nodes[k].y) < 0.05
        nxt = nodes[k + 1]
        t = nxt.eta_s - nodes[k].depart_s + 0.5
        assert sim.state(t, timestamp(t)).lastNodeSequenceId == nxt.seq  # and drives on from there, on time


class FakeLink:
    def __init__(self):
        self.sent: list[tuple[str, bytes]] = []

    def put(self, topic, data):
        self.sent.append((topic, data))

    def subscribe(self, _handlers):
        pass

    def close(self):
        pass


def test_states_come_on_events_and_heartbeats_and_positions_on_visualization(site, plan):
    official = vda_validators("visualization", "state")
    rp = plan.robots[0]
    now = [0.0]
    speed, heartbeat_s, vis_hz, tick = 10.0, 20.0, 1.0, 0.02  # (a look every 0.2 robot seconds)
    link = FakeLink()
    node = RobotNode(None, simulated(site, rp.robot.id, speed=speed), rate_hz=1e-6, clock=lambda: now[0], wall=lambda: 1.7e9 + now[0], link=link,
                     heartbeat_s=heartbeat_s, visualization_hz=vis_hz)
    try:
        order, traj = messages(plan, 0, horizon=None)
        whole = order.model_copy(update={"nodes": tuple(n.model_copy(update={"released": True}) for n in order.nodes),
                                         "edges": tuple(e.model_copy(update={"released": True}) for e in order.edges)})
        node._on_trajectory(encode(traj))
        node._on_order(encode(whole))
        looks = 0
        while now[0] * speed < rp.duration_s + 60.0:
            now[0] += tick
            node._cycle()
            looks += 1
    finally:
        node.close()
    states = [(k, json.loads(d)) for k, (t, d) in enumerate(link.sent) if t == "state"]
    vis = [json.loads(d) for t, d in link.sent if t == "visualization"]
    assert len(states) < looks / 20  # not a state per look (10 Hz of old): a few hundred looks, a few dozen states
    # every state is an event beside the one before, or a heartbeat
    sim_states = [decode(type(node.last_sent), json.dumps(s).encode()) for _k, s in states]
    first = sim_states[0].headerId  # (a look that sends nothing uses no headerId)
    assert [s.headerId for s in sim_states] == list(range(first, first + len(sim_states)))
    for a, b in zip(sim_states, sim_states[1:]):  # (a heartbeat: heartbeat_s of robot time after the state before)
        assert what_changed(a, b) or (parse_stamp(b.timestamp) - parse_stamp(a.timestamp)) * speed >= heartbeat_s - 1e-3
    beats = node.sent["heartbeat"]
    assert node.sent["event"] + node.sent["asked"] + beats == len(states) and beats >= 1
    assert beats <= (rp.duration_s + 60.0) / heartbeat_s + 1
    # every node it passed is the last node of some state: nothing happened unreported
    last = {(s["lastNodeId"], s["lastNodeSequenceId"]) for _k, s in states}
    assert {(n.id, n.seq) for n in order_nodes(rp)} <= last
    assert states[-1][1]["nodeStates"] == [] and states[-1][1]["driving"] is False
    # positions at the set rate of robot time, each valid against the official schema, headerIds their own
    assert abs(len(vis) - (rp.duration_s + 60.0) * vis_hz) <= 2
    assert [v["headerId"] for v in vis] == list(range(1, len(vis) + 1))
    for v in vis[:: max(1, len(vis) // 20)]:
        assert not list(official["visualization"].iter_errors(v))
        decode(Visualization, json.dumps(v).encode())
    for _k, s in states[:: max(1, len(states) // 10)]:
        assert not list(official["state"].iter_errors(s))


def test_what_makes_a_state_an_event(site, plan):
    sim = simulated(site, plan.robots[0].robot.id)
    order, traj = messages(plan, 0)
    sim.accept_order(order, 0.0)
    sim.accept_trajectory(traj, 0.0)
    a = sim.state(3.0, timestamp(3.0))
    b = sim.state(3.5, timestamp(3.5))
    assert a.agvPosition != b.agvPosition and what_changed(a, b) == ""  # moving alone is no event
    assert what_changed(None, a) == "first state"
    assert what_changed(a, a.model_copy(update={"driving": not a.driving})) == "driving"
    assert what_changed(a, a.model_copy(update={"lastNodeSequenceId": 2})) == "lastNodeSequenceId"
