"""The link on a diet over real Zenoh (issue 38, item 2): a patrol kept apart by precedence runs
to its end with each robot's trajectory sent once while its base is released many times; the
cached order and trajectory a late joiner gets match; the robots' states come on events and
heartbeats, not at a steady 10 Hz, and their positions on ``visualization``, valid against the
official schema."""

from __future__ import annotations

import json
import threading
import time
from collections import Counter

import pytest

from mission.site.loading import load_site
from mission.vda.releases import off_route
from tests.conftest import vda_validators
from tests.running import audited, serving, wait_for
from tests.sites import traffic_site
from transport.keys import parse_robot_key, robot_key
from transport.messages import Order, TrajectoryMessage, decode
from transport.zenoh import late_joiner_subscriber, sample_is_put

SPEED = 25.0


@pytest.fixture(scope="module")
def corridor(tmp_path_factory):
    return load_site(traffic_site(tmp_path_factory.mktemp("corridor"), "corridor"))


class Watch:
    """Every robot message put on the bus: counted per (robot, topic), the payloads kept."""

    def __init__(self, session):
        self.count, self.kept, self.lock = Counter(), {}, threading.Lock()
        self.sub = session.declare_subscriber("patrol/uagv/**", self.on)

    def on(self, sample):
        parsed = parse_robot_key(str(sample.key_expr))
        if parsed is None or not sample_is_put(sample):  # (a DELETE: the cache cleared at the robot's end)
            return
        with self.lock:
            self.count[(parsed[1], parsed[2])] += 1
            self.kept.setdefault((parsed[1], parsed[2]), []).append(sample.payload.to_bytes())


def resends(records, mission: str, robot: str) -> int:
    """How many times the mission's record says the robot's order was sent again."""
    from transport.record import read

    (path,) = records.rglob(f"{mission}.mcap")
    events = [json.loads(d) for t, _s, _l, d in read(path).messages if t == "patrol/events"]
    return sum(1 for e in events if e["kind"] == "resent" and e.get("robot") == robot)


def cached(session, robot, topic, model):
    """What a late joiner gets from the cache on the robot's ``topic`` key."""
    got = []
    sub = late_joiner_subscriber(session, robot_key(robot.manufacturer, robot.id, topic), lambda s: got.append(s.payload.to_bytes()))
    try:
        wait_for(lambda: got, 10, f"the cached {topic} of {robot.id}")
    finally:
        sub.undeclare()
    return decode(model, got[-1])


def test_a_patrol_by_precedence_sends_each_route_once_and_states_on_events(corridor, tmp_path):
    from mission.service.client import request_mission

    official = vda_validators("visualization", "order")
    records = tmp_path / "missions"
    with serving(corridor, records_dir=records, speed=SPEED) as (bus, service, robots, _):
        watch = Watch(bus.open())
        time.sleep(0.5)
        watch.count.clear()
        t0 = time.monotonic()
        reply = request_mission(bus.open(), corridor.config.site, {})
        mid = reply["mission_id"]
        r = corridor.config.robots[0]
        wait_for(lambda: service.core.progress[r.id].update_id >= 2, 60, f"{r.id}'s base released twice")
        late = bus.open()  # a late joiner: the cached order (a later update) and the cached trajectory (the route's) go together
        order, traj = cached(late, r, "order", Order), cached(late, r, "trajectory", TrajectoryMessage)
        assert order.orderUpdateId > traj.orderUpdateId == 0 and off_route(order, traj) == ""
        assert service.wait_finished(mid, 180)
        wall_s = time.monotonic() - t0
        time.sleep(0.5)
        with service.lock:
            assert service.core.passage.counts["holds"] >= 1  # (the precedence was at work)
    # (the record closed: how often it says each robot's order was sent again)
    for rid, node in robots.items():
        assert node.sim.errors == [], node.sim.errors
        orders, trajs = watch.count[(rid, "order")], watch.count[(rid, "trajectory")]
        resent = resends(records, mid, rid)  # (a resend of an order not acknowledged in time carries the route again)
        assert trajs == 1 + resent and orders >= 3 + resent, (rid, orders, trajs, resent)  # its base released again and again, its route sent once
        assert {decode(TrajectoryMessage, d).orderUpdateId for d in watch.kept[(rid, "trajectory")]} == {0}
        states, looks = watch.count[(rid, "state")], wall_s * node.rate_hz
        assert states < looks / 3, (rid, states, looks)  # (at a steady rate it sent one a look)
        # (states on events, far more than heartbeats: a heartbeat is due only after link.state_heartbeat_s of the
        # robot's time without an event, which a patrol this busy may never have; tests/vda/test_releases.py times them)
        assert node.sent["event"] > node.sent["heartbeat"]
        vis = [json.loads(v) for v in watch.kept[(rid, "visualization")]]
        assert len(vis) > states
        for v in vis[:: max(1, len(vis) // 10)]:
            assert not list(official["visualization"].iter_errors(v))
        for o in watch.kept[(rid, "order")]:
            assert not list(official["order"].iter_errors(json.loads(o)))
    assert audited(records) >= 1


def test_a_visualization_moves_the_robot_between_its_states_only_from_its_own_source(tmp_path):
    """The service's core, pure: a visualization from the source the robot's states come on brings
    its position up to date (and what hangs on it follows: an order not acknowledged sent again);
    one from another source, out of order, made before the last state, or before any state is
    not taken."""
    from mission.planning.plan import plan_site
    from mission.service import core as c
    from tests.coreloop import NOW, Fleet, without_precedence
    from tests.sites import make_site
    from transport.messages import AgvPosition, Visualization, timestamp

    site = load_site(make_site(tmp_path, points=3, robots=1))
    plan = without_precedence(plan_site(site))
    fleet = Fleet(site, plan)
    rid = plan.robots[0].robot.id
    core = fleet.core

    def vis(header, x, t, conn="conn"):
        v = Visualization(headerId=header, timestamp=timestamp(NOW + t), manufacturer="patrol", serialNumber=rid,
                          agvPosition=AgvPosition(x=x, y=4.0, theta=0.0, mapId="m", positionInitialized=True))
        return core.visualization(rid, v, conn, NOW + t)

    assert kinds_of(vis(1, 5.0, 0.1), c.Refuse)  # (no state yet: nobody to take it from)
    fleet.report(rid, 1.0)
    assert not kinds_of(vis(1, 5.0, 1.2), c.Refuse) and core.progress[rid].last_state.agvPosition.x == 5.0
    assert kinds_of(vis(2, 9.0, 1.3, conn="forger"), c.Refuse) and core.progress[rid].last_state.agvPosition.x == 5.0
    vis(1, 7.0, 1.4)  # (out of order: the same headerId again)
    assert core.progress[rid].last_state.agvPosition.x == 5.0
    vis(3, 6.0, 1.5)
    assert core.progress[rid].last_state.agvPosition.x == 6.0
    assert kinds_of(vis(2**32, 50.0, 1.5), c.Refuse)  # (a headerId far ahead is refused, as a state's is, and blinds nothing)
    vis(4, 6.05, 1.5)
    assert core.progress[rid].last_state.agvPosition.x == 6.05
    # one made before the last state but come after it (a cancel's state overtook it) moves nothing
    fleet.report(rid, 2.0)
    at = core.progress[rid].last_state.agvPosition.x
    vis(5, at + 0.5, 1.9)
    assert core.progress[rid].last_state.agvPosition.x == at
    vis(6, at + 0.5, 2.1)
    assert core.progress[rid].last_state.agvPosition.x == at + 0.5
    # an update the robot's state has not echoed is sent again on a visualization, its states being quiet
    prog = core.progress[rid]
    prog.update_id, prog.sent_at = prog.update_id + 1, NOW + 1.5
    assert kinds_of(vis(7, 6.1, 1.5 + c.ACK_TIMEOUT_S + 0.1), c.Resend)


def kinds_of(decisions, kind):
    return [d for d in decisions if isinstance(d, kind)]
