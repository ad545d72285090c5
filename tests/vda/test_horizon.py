"""VDA 5050 base and horizon (``planner.release_ahead_s``): only the next part of each route is
released; the robot never drives past its base; the service extends the base by order updates
as it drives, and a route update stitches where the base ends."""

from __future__ import annotations

import numpy as np
import pytest

from mission.site.loading import load_site
from mission.planning.plan import plan_site
from mission.sim.robot import simulated
from mission.vda.orders import build_order, order_message, order_nodes, released_through
from mission.vda.releases import off_route
from tests.sites import make_site
from transport.messages import Order, TrajectoryMessage, decode, timestamp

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
    # the trajectory is the whole route, from node 0, every node's ETA in it
    assert [(s.nodeId, s.sequenceId) for s in traj.stops] == [(n.id, n.seq) for n in order_nodes(rp)]
    assert np.isclose(traj.x[0], rp.timed.trajectory.x[0]) and len(traj.t) == len(rp.timed.trajectory.t)
    # an update extending the base: from the base's end, a release driven on that trajectory (none of its own)
    k = released_through(rp, 0, RELEASE_S)  # (the node its base ends at)
    upd = order_message(rp, plan.mission_id, 1, 2, timestamp(0), "m", release_s=RELEASE_S, from_node=k)
    assert (upd.nodes[0].nodeId, upd.nodes[0].sequenceId) == (released[-1].nodeId, released[-1].sequenceId)
    assert off_route(upd, traj) == ""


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
    upd = order_message(rp, plan.mission_id, 1, 3, timestamp(0), "m", release_s=RELEASE_S, from_node=k)
    assert sim.accept_order(upd, wait)  # (a release: no trajectory comes with it)
    soon = sim.state(wait + 0.5, timestamp(wait + 0.5))  # it goes on from where it waited, without a jump
    assert np.hypot(soon.agvPosition.x - end.nodePosition.x, soon.agvPosition.y - end.nodePosition.y) < 0.5
    at = next(i for i, s in enumerate(traj.stops) if s.sequenceId == end.sequenceId)
    nxt = traj.stops[at + 1]
    t = wait + nxt.eta_s - traj.stops[at].depart_s + 0.5
    later = sim.state(t, timestamp(t))  # ... and reaches the next stop on time
    assert (later.lastNodeId, later.lastNodeSequenceId) == (nxt.nodeId, nxt.sequenceId)
    assert sim.trajectory is traj  # on the trajectory it had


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
        assert flags.count(False) <= site.config.link.horizon_nodes  # (the horizon bounded)
    assert any(not all(n.released for n in o.nodes) for o in orders)
    events = [json.loads(d) for t, _s, _l, d in read(record).messages if t == "patrol/events"]
    kinds = [e["kind"] for e in events]
    assert kinds.count("base extended") >= 1 and kinds.count("update") == 1
    # the trajectory went with the order and with the route update, never with a base extended
    replan = next(int(e["text"].split()[-1]) for e in events if e["kind"] == "update" and e.get("robot") == rid)
    trajs = [decode(TrajectoryMessage, d) for t, _s, _l, d in read(record).messages if t.endswith(f"/{rid}/trajectory")]
    resent = sum(1 for e in events if e["kind"] == "resent" and e.get("robot") == rid)  # (a resend carries the route again)
    assert sorted({tr.orderUpdateId for tr in trajs}) == [0, replan] and len(trajs) == 2 + resent and len(orders) > 2 + resent
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    with open(record, "rb") as f:  # base and horizon drawn in the record, one scene per order
        bases = [m for _s, _c, _m, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=["/base"])]
    assert len(bases) == len(orders)
    first = bases[0].entities[0]
    assert first.id == f"base/{rid}" and len(first.lines[0].points) == sum(n.released for n in orders[0].nodes)
    assert len(first.lines) == 2  # the base, and the horizon after it
    assert audit(record).ok
