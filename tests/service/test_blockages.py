"""Blockages found at run time: the request format refused clearly, the core's rule for which
running robots a blockage concerns, and over real Zenoh on loopback: a blockage on the robot's
route ahead re-plans it (an update whose trajectory keeps out of it), a blockage on a point
leaves the point out and says so, the mission finishes and audits, and a restarted service
still has the blockages."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mission.audit.check import audit
from mission.service.client import request_blockages
from mission.site.loading import load_site
from mission.errors import RequestError
from mission.planning.plan import plan_site
from mission.service import MissionService
from mission.service import core as c
from mission.service.blockages import parse_blockage_request
from mission.service.core import ServiceCore
from mission.site.nodes import order_of
from planner.polygons import distance
from tests.running import mission, wait_for
from tests.sites import make_site


@pytest.fixture(scope="module")
def site_path(tmp_path_factory):
    return make_site(tmp_path_factory.mktemp("blockages"), points=4, robots=1)


def square(x, y, half):
    return [[x - half, y - half], [x + half, y - half], [x + half, y + half], [x - half, y + half]]


def on_route_ahead(plan, after_s: float, half: float = 1.0):
    """A square on the route, driven after ``after_s``, with no point or start in or near it."""
    rp = plan.robots[0]
    traj = rp.timed.trajectory
    stands = [p.pose[:2] for p in plan.site.config.inspection] + [r.start[:2] for r in plan.site.config.robots]
    far = np.min([np.hypot(traj.x - x, traj.y - y) for x, y in stands], axis=0) > half * 1.5 + 2.0
    k = np.nonzero((traj.t > after_s) & (traj.v > 0.5) & far)[0][len(np.nonzero((traj.t > after_s) & (traj.v > 0.5) & far)[0]) // 2]
    return square(float(traj.x[k]), float(traj.y[k]), half)


@pytest.mark.parametrize("payload, says", [
    (b'{"add": {"id": "x"}}', "add must be"),
    (b'{"add": {"id": "x", "polygon": [[0, 0], [1, 1]]}}', "needs at least 3 points"),
    (b'{"add": {"id": "a b", "polygon": [[0, 0], [1, 0], [0, 1]]}}', "add.id must be"),
    (b'{"clear": 3}', "clear must name"),
    (b'{"drop": "x"}', "must be {}"),
])
def test_bad_blockage_requests_are_refused_clearly(payload, says):
    with pytest.raises(RequestError, match=says):
        parse_blockage_request(payload)
    assert parse_blockage_request(b"") == ("list", None)
    kind, (ident, poly, reason) = parse_blockage_request(b'{"add": {"id": "gate-2", "polygon": [[0, 0], [2, 0], [2, 2]], "reason": "works"}}')
    assert (kind, ident, poly, reason) == ("add", "gate-2", ((0.0, 0.0), (2.0, 0.0), (2.0, 2.0)), "works")


def test_the_core_names_the_running_robots_whose_route_ahead_enters_a_blockage(site_path):
    site = load_site(site_path)
    plan = plan_site(site)
    core = ServiceCore(tuple((r.id, r.manufacturer) for r in site.config.robots))
    core.dispatched(plan, plan.robots, False, 0.0)
    rid = plan.robots[0].robot.id
    ahead = on_route_ahead(plan, 0.0)
    assert c.entering(core, ahead) == {plan.mission_id: (rid,)}
    assert c.entering(core, square(-50.0, -50.0, 1.0)) == {}  # nowhere near
    core.progress[rid].finished = True
    assert c.entering(core, ahead) == {}  # done: nothing to re-plan


def test_a_blockage_mid_mission_re_plans_around_it_cuts_off_a_point_and_survives_a_restart(site_path, tmp_path):
    site = load_site(site_path)
    records = tmp_path / "missions"
    with mission(site, speed=25.0, records_dir=records) as (bus, service, robots, reply, _):
        mid = reply["mission_id"]
        rid = site.config.robots[0].id
        first = reply["robots"][0]["stops"][0]
        wait_for(lambda: any(n.id == first for n in service.core.progress[rid].reached), 60, "the first stop")
        plan = service.core.plans[mid]
        since = next(st.eta_s for st in plan.robots[0].timed.stops if st.id == first)
        poly = on_route_ahead(plan, since + 5.0)
        client = bus.open()
        answer = request_blockages(client, site.config.site, {"add": {"id": "fallen-tree", "polygon": poly, "reason": "a tree on the road"}})
        assert [b["id"] for b in answer["blockages"]] == ["fallen-tree"]
        (upd,) = answer["updated"]
        assert upd["robot"] == rid and upd["order_id"] == order_of(mid, rid) and upd["order_update_id"] >= 1
        new = service.core.plans[mid].robots[0]
        traj = new.timed.trajectory
        assert distance(poly, traj.x, traj.y).min() >= new.robot.radius - 1e-6  # the update goes around it
        sim = robots[rid].sim
        # (at the robot: that update, or, on a busy machine where the robot had passed the node it
        # stitched at and refused it, the one planned again from where it stood, as clear of it)
        wait_for(lambda: sim.trajectory is not None and sim.trajectory.orderUpdateId >= upd["order_update_id"], 60, "the update at the robot")
        driven = sim.trajectory
        assert distance(poly, np.asarray(driven.x), np.asarray(driven.y)).min() >= new.robot.radius - 2e-3  # (its samples to the mm)
        new = service.core.plans[mid].robots[0]
        # a second blockage on a point not yet inspected: that point is left out, and said so
        left = list(new.point_ids[1:])
        assert left, new.stop_ids
        p = site.point(left[-1])
        answer = request_blockages(client, site.config.site, {"add": {"id": "flooded", "polygon": square(p.pose[0], p.pose[1], 1.0)}})
        assert any(u["id"] == p.id and "cut off by the blockages" in u["reason"] for u in answer["unserved"]), answer
        assert p.id not in service.core.plans[mid].robots[0].stop_ids
        assert service.wait_finished(mid, 120)
        listed = request_blockages(client, site.config.site, {})
        assert {b["id"] for b in listed["blockages"]} >= {"fallen-tree"}
    record = next(records.rglob(f"{mid}.mcap"))
    report = audit(record)
    assert report.ok, report.to_dict()
    # a restarted service keeps them, and later plans keep out of them
    from transport.loopback import Bus

    bus = Bus()
    try:
        again = MissionService(site, bus.service_session, records_dir=records)
        try:
            assert [b for b, _p in again.blockages.current()][:1] == ["fallen-tree"]
            cleared = again.blockages.handle(json.dumps({"clear": "fallen-tree"}).encode())
            assert "fallen-tree" not in {b["id"] for b in cleared["blockages"]}
        finally:
            again.close()
    finally:
        bus.close()


def test_the_block_commands_talk_to_the_service_and_refuse_a_bad_polygon(site_path, capsys):
    from mission.cli import main
    from tests.running import serving

    assert main(["block", str(site_path), "--id", "x", "--polygon", "1,2 3,4"]) == 2
    assert "--polygon" in capsys.readouterr().err
    site = load_site(site_path)
    with serving(site) as (bus, service, _robots, _):
        link = ["--connect", bus.endpoint]
        assert main(["block", str(site_path), "--id", "gate", "--polygon", "1,1 3,1 3,3 1,3", "--reason", "works", "--json", *link]) == 0
        reply = json.loads(capsys.readouterr().out)
        assert reply["blockages"] == [{"id": "gate", "polygon": [[1.0, 1.0], [3.0, 1.0], [3.0, 3.0], [1.0, 3.0]], "reason": "works"}]
        assert main(["unblock", str(site_path), "--id", "nope", *link]) == 1  # refused: no such blockage
        assert "no active blockage 'nope'" in capsys.readouterr().err
        assert main(["unblock", str(site_path), "--id", "gate", *link]) == 0 and service.blockages.current() == ()


def test_a_robot_that_finds_its_path_blocked_reports_it_and_is_re_planned_around(site_path, tmp_path):
    from mission.service.client import request_mission
    from mission.sim.motion import OBSTACLE_MARGIN_M
    from mission.sim.robot import RobotNode, simulated
    from transport.loopback import Bus

    site = load_site(site_path)
    r = site.config.robots[0]
    plan = plan_site(site)
    rp = plan.robots[0]
    traj = rp.timed.trajectory
    # a square on the second leg, a few seconds after the robot leaves its first stop
    leave = rp.timed.stops[0].depart_s
    stands = [p.pose[:2] for p in site.config.inspection] + [r.start[:2]]
    far = np.min([np.hypot(traj.x - x, traj.y - y) for x, y in stands], axis=0) > 3.5
    k = np.nonzero((traj.t > leave + 4.0) & (traj.t < leave + 12.0) & (traj.v > 0.5) & far)[0][0]
    poly = square(float(traj.x[k]), float(traj.y[k]), 1.0)
    bus = Bus()
    records = tmp_path / "missions"
    service = MissionService(site, bus.service_session, records_dir=records)
    node = RobotNode(bus.open(), simulated(site, r.id, speed=25.0, obstacle=poly, sees_s=150.0),
                     rate_hz=20)  # (it sees it early: at 25x re-planning takes many seconds of its time)
    try:
        reply = request_mission(bus.open(), site.config.site, {})
        mid = reply["mission_id"]
        wait_for(lambda: service.blockages.current(), 60, "the robot's report to become a blockage")
        ((ident, blocked),) = service.blockages.current()
        assert ident == f"{r.id}-1" and blocked == tuple(tuple(v) for v in poly)
        assert service.wait_finished(mid, 120)  # it drove round, not into it
        final = node.sim.trajectory
        assert final.orderUpdateId >= 1
        assert distance(poly, np.asarray(final.x), np.asarray(final.y)).min() > OBSTACLE_MARGIN_M
    finally:
        node.close()
        service.close()
        bus.close()
    report = audit(next(records.rglob(f"{mid}.mcap")))
    assert report.ok, report.to_dict()


def test_a_service_restarted_after_a_blockage_resumes_the_mission_around_it(site_path, tmp_path):
    from mission.service.client import request_mission
    from tests.running import GRACE_S, start_robot
    from transport.loopback import Bus

    site = load_site(site_path)
    rid = site.config.robots[0].id
    records = tmp_path / "missions"
    bus = Bus()
    robot = None
    try:
        service = MissionService(site, bus.service_session, records_dir=records, lost_grace_s=GRACE_S)
        robot = start_robot(bus, site, rid, speed=25.0)
        reply = request_mission(bus.open(), site.config.site, {})
        mid, first = reply["mission_id"], reply["robots"][0]["stops"][0]
        wait_for(lambda: any(n.id == first for n in service.core.progress[rid].reached), 60, "the first stop")
        plan = service.core.plans[mid]
        poly = on_route_ahead(plan, next(st.eta_s for st in plan.robots[0].timed.stops if st.id == first) + 5.0)
        (upd,) = request_blockages(bus.open(), site.config.site, {"add": {"id": "mud", "polygon": poly}})["updated"]
        service.close()  # the service stops mid-mission; the robot drives on
        again = MissionService(site, bus.service_session, records_dir=records, lost_grace_s=GRACE_S)
        try:
            assert [b for b, _p in again.blockages.current()] == ["mud"]
            resumed = again.core.plans[mid].robots[0]  # re-planned from the stored requests, the blockage in them
            assert again.core.progress[rid].update_id == upd["order_update_id"]
            assert distance(poly, resumed.timed.trajectory.x, resumed.timed.trajectory.y).min() >= resumed.robot.radius - 1e-6
            assert again.wait_finished(mid, 120)
        finally:
            again.close()
    finally:
        if robot is not None:
            robot.close()
        bus.close()
    for part in sorted(records.rglob(f"{mid}*.mcap")):
        report = audit(part)
        assert report.ok, report.to_dict()


def test_a_blockage_drawn_over_where_a_robot_stands_lets_it_out_and_keeps_the_rest(site_path):
    """A lost robot's space, kept out of, may reach over another robot waiting beside it: that
    robot is planned out of it the shortest way (the cells of its own footprint freed, only
    where the blockage blocked them), never left unable to move, and the rest is kept out of."""
    from mission.planning.plan import Start

    site = load_site(site_path)
    plan = plan_site(site)
    traj = plan.robots[0].timed.trajectory
    k = int(np.nonzero(traj.v > 0.5)[0][len(np.nonzero(traj.v > 0.5)[0]) // 3])  # somewhere on its way, driving
    x, y = float(traj.x[k]), float(traj.y[k])
    here = Start("dog-1:via-here", 7, (x, y, float(traj.yaw[k])))
    points = [p.id for p in site.config.inspection]
    over = [("lost-dog-2", square(x + 1.25, y, 1.0))]  # 0.25 m from the robot's centre: its footprint is in it
    again = plan_site(site, points=points, robots=["dog-1"], starts={"dog-1": here}, blockages=over)
    out = again.robots[0].timed.trajectory
    assert (out.x[0], out.y[0]) == pytest.approx((x, y), abs=0.06)
    poly = over[0][1]
    radius = site.robot("dog-1").radius
    near = np.array([distance(poly, px, py) < radius - 1e-6 for px, py in zip(out.x, out.y)])  # its footprint over the blockage
    assert near[0] and not near[np.argmax(~near):].any()  # it starts in it; once out of it, never in it again
    left = int(np.argmax(~near))
    assert np.hypot(out.x[left] - x, out.y[left] - y) < 1.0  # and out by a short way
    assert min(distance(poly, px, py) for px, py in zip(out.x, out.y)) > 0.0  # its centre never inside
