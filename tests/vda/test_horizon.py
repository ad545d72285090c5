"""VDA 5050 base and horizon (``planner.release_ahead_s``): only the next part of each route is
released; the robot never drives past its base; the service extends the base by order updates
as it drives, and a route update stitches where the base ends."""

from __future__ import annotations

import numpy as np
import pytest

from mission.site.loading import load_site
from mission.planning.plan import plan_site
from mission.sim.robot import simulated
from mission.vda.orders import build_order, order_nodes, released_through
from tests.sites import make_site
from transport.messages import Order, decode, timestamp

RELEASE_S = 40.0


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    return load_site(make_site(tmp_path_factory.mktemp("horizon"), points=6, robots=1, planner={"release_ahead_s": RELEASE_S}))


@pytest.fixture(scope="module")
def plan(site):
    return plan_site(site)


def test_only_the_stops_within_the_window_are_released_and_the_rest_is_the_horizon(plan):
    rp = plan.robots[0]
    order, traj = build_order(rp, plan.mission_id, 0, 1, timestamp(0), "m", release_s=RELEASE_S)
    etas = {s.sequenceId: s.eta_s for s in traj.stops}
    released = [n for n in order.nodes if n.released]
    assert 2 <= len(released) < len(order.nodes)  # a base and a horizon
    assert order.nodes[: len(released)] == tuple(released)  # the base is the order's beginning
    assert all(etas[n.sequenceId] <= RELEASE_S for n in released[1:] if n.sequenceId != released[1].sequenceId)  # never ahead of the window
    assert [e.released for e in order.edges] == [n.released for n in order.nodes[1:]]
    # an update extending the base: from the base's end, the trajectory from where it leaves it
    k = released_through(rp, 0, RELEASE_S)  # (the node its base ends at)
    upd, utraj = build_order(rp, plan.mission_id, 1, 2, timestamp(0), "m", release_s=RELEASE_S, from_node=k)
    assert (upd.nodes[0].nodeId, upd.nodes[0].sequenceId) == (released[-1].nodeId, released[-1].sequenceId)
    t0 = order_nodes(rp)[k].depart_s
    assert np.isclose(utraj.x[0], np.interp(t0 + utraj.t[0], rp.timed.trajectory.t, rp.timed.trajectory.x), atol=1e-6)


def test_the_robot_never_drives_past_its_base_and_goes_on_when_it_is_extended(site, plan):
    rp = plan.robots[0]
    r = rp.robot
    sim = simulated(site, r.id, speed=1.0)
    order, traj = build_order(rp, plan.mission_id, 0, 1, timestamp(0), "m", release_s=RELEASE_S)
    assert sim.accept_order(order, 0.0)
    sim.accept_trajectory(traj, 0.0)
    end = [n for n in order.nodes if n.released][-1]
    wait = rp.duration_s  # long enough to have finished the whole route, were it released
    st = sim.state(wait, timestamp(wait))
    assert (st.lastNodeId, st.lastNodeSequenceId) == (end.nodeId, end.sequenceId) and not st.driving  # waiting where the base ends
    assert np.hypot(st.agvPosition.x - end.nodePosition.x, st.agvPosition.y - end.nodePosition.y) < 0.3
    assert [n.released for n in st.nodeStates] == [False] * len(st.nodeStates)
    # an update that does not start where the base ends is refused; one that does is taken
    k = released_through(rp, 0, RELEASE_S)
    bad, _ = build_order(rp, plan.mission_id, 1, 2, timestamp(0), "m", release_s=RELEASE_S, from_node=k - 1)
    assert not sim.accept_order(bad, wait) and "last base node" in sim.errors[-1].errorDescription
    upd, utraj = build_order(rp, plan.mission_id, 1, 3, timestamp(0), "m", release_s=RELEASE_S, from_node=k)
    assert sim.accept_order(upd, wait)
    sim.accept_trajectory(utraj, wait)
    soon = sim.state(wait + 0.5, timestamp(wait + 0.5))  # it goes on from where it waited, without a jump
    assert np.hypot(soon.agvPosition.x - end.nodePosition.x, soon.agvPosition.y - end.nodePosition.y) < 0.5
    nxt = utraj.stops[1]
    later = sim.state(wait + nxt.eta_s + 0.5, timestamp(wait + nxt.eta_s + 0.5))  # ... and reaches the next stop on time
    assert (later.lastNodeId, later.lastNodeSequenceId) == (nxt.nodeId, nxt.sequenceId)


def test_a_patrol_with_a_horizon_runs_to_its_end_over_zenoh_its_base_extended_as_it_drives(site, tmp_path):
    import json

    from mission.audit.check import audit
    from mission.service.client import request_mission
    from tests.running import serving, wait_for
    from transport.record import read

    records = tmp_path / "missions"
    with serving(site, records_dir=records, speed=30.0) as (bus, service, robots, _):
        reply = request_mission(bus.open(), site.config.site, {})
        mid = reply["mission_id"]
        rid = reply["robots"][0]["robot"]
        stops = [x for x in reply["robots"][0]["stops"] if not x.endswith(":start")]
        wait_for(lambda: len(service.core.progress[rid].reached) >= 1, 30, f"{rid} at its first stop")
        # a route update drops the last point: it stitches where the base ends (the robot refuses any other start)
        request_mission(bus.open(), site.config.site, {"mission_id": mid, "points": stops[:-1]})
        assert service.wait_finished(mid, 90)
        reached = [n.id for n in service.core.progress[rid].reached]
        assert set(stops[:-1]) <= set(reached) and stops[-1] not in reached and len(reached) == len(set(reached))
        assert robots[rid].sim.errors == [] and service.core.progress[rid].update_id >= 3  # updated, and the base extended
    (record,) = records.rglob("*.mcap")
    orders = [decode(Order, d) for t, _s, _l, d in read(record).messages if t.endswith(f"/{rid}/order")]
    assert [o.orderUpdateId for o in orders] == list(range(len(orders)))
    for o in orders:  # every order keeps a horizon until its last part is released, and its base is its beginning
        flags = [n.released for n in o.nodes]
        assert flags[0] and flags == sorted(flags, reverse=True)
    assert any(not all(n.released for n in o.nodes) for o in orders)
    events = [json.loads(d)["kind"] for t, _s, _l, d in read(record).messages if t == "patrol/events"]
    assert events.count("base extended") >= 1 and events.count("update") == 1
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    with open(record, "rb") as f:  # base and horizon drawn in the record, one scene per order
        bases = [m for _s, _c, _m, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=["/base"])]
    assert len(bases) == len(orders)
    first = bases[0].entities[0]
    assert first.id == f"base/{rid}" and len(first.lines[0].points) == sum(n.released for n in orders[0].nodes)
    assert len(first.lines) == 2  # the base, and the horizon after it
    assert audit(record).ok
