"""Live re-plans of a patrol with a precedence (two robots sharing a corridor), over real Zenoh
on loopback: a route update the robot refuses is planned again from where the robot stands,
at once, and the robot goes on with it (it was dropped after 10 s of waiting for an
acknowledgement that never comes); a blockage across one robot's next legs re-plans that
robot alone, round it, yielding to the other, whose orders keep their nodes and edges."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from mission.site.loading import load_site
from mission.service import core as c
from mission.service.client import request_blockages, request_mission
from mission.vda.orders import order_message, order_nodes
from planner.polygons import distance
from transport.keys import robot_key
from transport.messages import Order, decode
from tests.running import mission, wait_for
from tests.sites import traffic_site

SPEED = 10.0  # (slow enough that the update and its retry come before dog-2 is through)


@pytest.fixture(scope="module")
def corridor(tmp_path_factory):
    return load_site(traffic_site(tmp_path_factory.mktemp("corridor"), "corridor"))


def kinds_of(service) -> dict:
    """(robot, orderUpdateId) -> the kind of each order the service publishes ('update', 'extend', ...), as it publishes it."""
    kinds, publish = {}, service.outbox.publish

    def spy(mission_id, sent, ids, kind):
        for rp in sent:
            kinds.setdefault((rp.robot.id, ids[rp.robot.id]), kind)
        return publish(mission_id, sent, ids, kind)

    service.outbox.publish = spy
    return kinds


def refuse_first_update(sim, kinds: dict) -> list:
    """The simulated vehicle refuses the first route update it gets (an orderUpdateError, as a
    vehicle reports one), and that update again whenever it is sent again; returns the list the
    refused orderUpdateId goes into."""
    refused, take = [], sim.accept_order

    def accept(order, now):
        first = not refused and sim.order is not None and order.orderId == sim.order.orderId \
            and order.orderUpdateId > sim.order.orderUpdateId and kinds.get((sim.serial, order.orderUpdateId)) == "update"
        if first or (refused and order.orderUpdateId == refused[0]):
            refused[:] = [order.orderUpdateId]
            sim._refuse("orderUpdateError", order, "refused for the test")
            return False
        return take(order, now)

    sim.accept_order = accept
    return refused


@pytest.mark.long(21)
def test_a_refused_update_with_a_precedence_is_planned_again_from_where_the_robot_stands(corridor):
    site = corridor
    with mission(site, speed=SPEED) as (bus, service, robots, reply, _):
        mid = reply["mission_id"]
        assert service.core.plans[mid].fleet.passages  # (a precedence: each robot is released a gate at a time)
        kinds = kinds_of(service)
        sim = robots["dog-2"].sim
        refused = refuse_first_update(sim, kinds)
        wait_for(lambda: service.core.progress["dog-2"].held is not None, 60, "dog-2 held before the corridor")
        with service.lock:
            points = service.core.outstanding(["dog-2"])
        assert points
        request_mission(bus.open(), site.config.site, {"mission_id": mid, "robots": ["dog-2"], "points": points})
        wait_for(lambda: refused, 30, "dog-2's refusal")
        # planned again, from where dog-2 stands: an update it takes
        wait_for(lambda: sim.order.orderUpdateId > refused[0] and kinds.get(("dog-2", sim.order.orderUpdateId)) in ("update", "extend"),
                 30, "an update after the refused one, taken")
        assert service.wait_finished(mid, 120)
        with service.lock:
            prog = service.core.progress["dog-2"]
            assert not prog.dropped and not prog.lost, prog.dropped
            assert all(service.core.findings.outcome(mid, p) is not None for p in points)
            assert {n.id for n in prog.reached} >= set(points)  # (it went on and read them itself)
        assert {e.errorDescription for e in sim.errors} == {"refused for the test"}
        assert any(k == "update" and u > refused[0] for (r, u), k in kinds.items() if r == "dog-2")


def square(x, y, half):
    return [[x - half, y - half], [x + half, y - half], [x + half, y + half], [x - half, y + half]]


class Closest:
    """The robots' closest approach, their simulated poses sampled every 10 ms until ``stop``."""

    def __init__(self, robots):
        self.d, self.done = np.inf, threading.Event()
        self.thread = threading.Thread(target=self._run, args=(robots,), daemon=True)
        self.thread.start()

    def _run(self, robots):
        while not self.done.wait(0.01):
            (a, b) = [node.sim.pose[:2] for node in robots.values()]
            self.d = min(self.d, float(np.hypot(a[0] - b[0], a[1] - b[1])))

    def stop(self) -> float:
        self.done.set()
        self.thread.join()
        return self.d


@pytest.mark.long(29)
def test_a_blockage_across_one_robots_next_legs_re_plans_it_alone_and_the_other_keeps_its_orders(corridor, tmp_path):
    """dog-2 at W1 in the west room, a blockage across its leg to W2 (on no other route): the
    update goes to dog-2 alone, round it, with gates that make it wait for dog-1 where their
    routes still meet; dog-1 gets no route update, and every order it gets after is its plan's,
    node for node and edge for edge; they never touch, every point has its outcome and the
    record audits."""
    from mission.audit.check import audit

    site, records = corridor, tmp_path / "missions"
    with mission(site, speed=5.0, records_dir=records) as (bus, service, robots, reply, _):
        mid = reply["mission_id"]
        kinds = kinds_of(service)
        orders: list = []
        watch = bus.open()
        r1 = site.robot("dog-1")
        watch.declare_subscriber(robot_key(r1.manufacturer, r1.id, "order"), lambda s: orders.append(decode(Order, s.payload.to_bytes())))
        closest = Closest(robots)
        wait_for(lambda: any(n.id == "W1" for n in service.core.progress["dog-2"].reached), 60, "dog-2 at W1")
        with service.lock:
            plan = service.core.plans[mid]
            one = {rp.robot.id: rp for rp in plan.robots}
            traj = one["dog-2"].timed.trajectory
            w1, w2 = (next(st for st in one["dog-2"].timed.stops if st.id == p) for p in ("W1", "W2"))
            k = int(np.searchsorted(traj.t, (w1.depart_s + w2.eta_s) / 2))
            poly = square(float(traj.x[k]), float(traj.y[k]), 0.3)
            assert c.entering(service.core, poly) == {mid: ("dog-2",)}
            seen = len(orders)
        answer = request_blockages(bus.open(), site.config.site, {"add": {"id": "fallen-tree", "polygon": poly, "reason": "a tree"}})
        assert [u["robot"] for u in answer["updated"]] == ["dog-2"]
        with service.lock:
            now = {rp.robot.id: rp for rp in service.core.plans[mid].robots}
        assert now["dog-1"] is one["dog-1"]  # (its plan as it was: nodes, edges, trajectory)
        new = now["dog-2"].timed.trajectory
        assert distance(poly, new.x, new.y).min() >= site.robot("dog-2").radius - 1e-6  # (round the blockage)
        assert now["dog-2"].gates  # (it yields to dog-1 where their routes still meet)
        assert service.wait_finished(mid, 120)
        d = closest.stop()
        assert d >= site.robot("dog-1").radius + site.robot("dog-2").radius, d
        assert not [u for (r, u), k in kinds.items() if r == "dog-1" and k == "update"]
        full = order_message(one["dog-1"], mid, 0, 0, "2026-12-24T00:00:00.000Z", site.config.site)
        nodes = {(n.sequenceId, n.nodeId, n.nodePosition.x, n.nodePosition.y) for n in full.nodes}
        edges = {(e.sequenceId, e.edgeId, e.startNodeId, e.endNodeId) for e in full.edges}
        later = orders[seen:]
        assert later  # (its bases extended after the blockage, gate by gate)
        for o in later:
            assert {(n.sequenceId, n.nodeId, n.nodePosition.x, n.nodePosition.y) for n in o.nodes} <= nodes
            assert {(e.sequenceId, e.edgeId, e.startNodeId, e.endNodeId) for e in o.edges} <= edges
        assert len(order_nodes(one["dog-1"])) == len(full.nodes)
        with service.lock:
            asked = set(service.core.findings.requested.get(mid, {})) or {p.id for p in site.config.inspection}
            assert all(service.core.findings.outcome(mid, p) is not None for p in asked)
    report = audit(next(records.rglob(f"{mid}.mcap")))
    assert report.ok, report.to_dict()
