"""Live re-plans of a patrol with a precedence (two robots sharing a corridor), over real Zenoh
on loopback: a route update the robot refuses is planned again from where the robot stands,
at once, and the robot goes on with it (it was dropped after 10 s of waiting for an
acknowledgement that never comes)."""

from __future__ import annotations

import pytest

from mission.site.loading import load_site
from mission.service.client import request_mission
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
