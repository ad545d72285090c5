"""Operator control: cancel, pause and resume as VDA 5050 instant actions. The rules through
the pure core with simulated robots in simulated time (no sockets), then the wiring over real
Zenoh on loopback with ``patrol cancel / pause / resume``."""

from __future__ import annotations

import numpy as np
import pytest

from mission.site.loading import load_site
from mission.errors import PlanningError, RequestError
from mission.planning.plan import plan_site
from mission.service import core as c
from mission.service.control import parse_control_request
from tests.coreloop import NOW, Fleet, kinds, stops, without_precedence
from tests.sites import make_site
from transport.messages import InstantActions, timestamp


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    return load_site(make_site(tmp_path_factory.mktemp("control"), points=4, robots=2))


@pytest.fixture(scope="module")
def plan(site):
    return without_precedence(plan_site(site))  # (how pausing holds the others: tests/traffic/test_precedence.py)


def carry_out(fleet, decisions, t):
    """What the adapter would do with the core's Instant decisions: the robots get the actions."""
    for d in kinds(decisions, c.Instant):
        msg = InstantActions(headerId=1, timestamp=timestamp(NOW + t), manufacturer="patrol", serialNumber=d.robot,
                             actions=[{"actionType": k, "actionId": i, "blockingType": "HARD"} for k, i in d.actions])
        fleet.sims[d.robot].instant_actions(msg.actions, t)


def pose(fleet, robot, t):
    p = fleet.state(robot, t).agvPosition
    return np.array([p.x, p.y])


def test_a_cancel_mid_edge_stops_the_robot_where_it_is_and_ends_the_mission_cancelled(site, plan):
    fleet = Fleet(site, plan)
    rid = plan.robots[0].robot.id
    mid_edge = stops(plan.robots[0])[0].eta_s / 2  # driving to its first stop
    fleet.run([r.robot.id for r in plan.robots], mid_edge)
    out = fleet.core.operator.cancel(plan.mission_id, [rid])
    assert [(d.robot, d.actions[0][0]) for d in kinds(out, c.Instant)] == [(rid, "cancelOrder")]
    with pytest.raises(RequestError, match="nothing left to cancel"):  # a repeated cancel sends nothing more
        fleet.core.operator.cancel(plan.mission_id, [rid])
    carry_out(fleet, out, mid_edge)
    here = pose(fleet, rid, mid_edge)
    out = fleet.report(rid, mid_edge + 1.0)
    (note,) = [d for d in kinds(out, c.Note) if d.kind == "cancelled"]
    assert "stopped at" in note.text and kinds(out, c.ClearOrder) and kinds(out, c.Finished)
    st = fleet.state(rid, mid_edge + 30.0)  # it stays where it stopped, with nothing of the order left
    assert np.allclose(pose(fleet, rid, mid_edge + 30.0), here) and not st.driving and not st.nodeStates and not st.edgeStates
    assert {a.actionStatus for a in st.actionStates if a.actionType == "inspect"} == {"FAILED"}
    assert fleet.core.busy([rid]) == {}  # free for the next patrol
    with pytest.raises(PlanningError, match="no robot of it can take an update now .done, cancelled"):
        fleet.core.updates.begin(plan.mission_id, "all", [rid])
    # the other robot finishes; the mission ends cancelled, saying where the robot stopped
    other = plan.robots[1].robot.id
    out = fleet.run([other], max(rp.duration_s for rp in plan.robots) + 5.0)
    (ended,) = kinds(out, c.Ended)
    assert ended.status == c.CANCELLED and rid in ended.note and "stopped at" in ended.note
    # a new mission for it begins where it stands
    starts = c.where(fleet.core, [rid, other], {r.id: r.start for r in site.config.robots})
    assert list(starts) == [rid] and starts[rid].node_id == f"{rid}:here" and np.allclose(starts[rid].pose[:2], here, atol=1e-3)


def test_a_cancel_at_a_node_and_of_a_mission_that_is_not_running(site, plan):
    fleet = Fleet(site, plan)
    rid = plan.robots[0].robot.id
    at_node = stops(plan.robots[0])[0].eta_s + 0.5  # inspecting its first point
    fleet.run([rid], at_node)
    out = fleet.core.operator.cancel(plan.mission_id, "all")
    assert sorted(d.robot for d in kinds(out, c.Instant)) == sorted(r.robot.id for r in plan.robots)
    carry_out(fleet, out, at_node)
    out = fleet.report(rid, at_node + 0.5) + fleet.report(plan.robots[1].robot.id, at_node + 0.5)
    assert len([d for d in kinds(out, c.Note) if d.kind == "cancelled"]) == 2
    assert kinds(out, c.Ended)[0].status == c.CANCELLED
    with pytest.raises(RequestError, match="no running mission"):
        fleet.core.operator.cancel(plan.mission_id, "all")
    with pytest.raises(RequestError, match="no running mission 'nope'"):
        fleet.core.operator.cancel("nope", "all")


def test_pause_stands_the_robot_still_and_resume_goes_on_later_by_the_pause(site, plan):
    fleet = Fleet(site, plan)
    rp = plan.robots[0]
    rid = rp.robot.id
    t = stops(rp)[0].eta_s / 2
    fleet.run([rid], t)
    out = fleet.core.operator.pause([rid])
    assert [d.actions[0][0] for d in kinds(out, c.Instant) if d.robot == rid] == ["startPause"]
    assert fleet.core.operator.pause([rid]) == []  # paused already: nothing more
    carry_out(fleet, out, t)
    here = pose(fleet, rid, t)
    out = fleet.report(rid, t + 0.5)
    assert [d.kind for d in kinds(out, c.Note)] == ["paused"] and fleet.core.operator.is_paused(rid)
    for later in (t + 10.0, t + 60.0):  # it stands still, and says so
        st = fleet.state(rid, later)
        assert st.paused and not st.driving and np.allclose(pose(fleet, rid, later), here)
    out = fleet.core.operator.resume([rid])
    assert [d.actions[0][0] for d in kinds(out, c.Instant)] == ["stopPause"]
    carry_out(fleet, out, t + 60.0)
    out = fleet.report(rid, t + 60.5)
    (shifted,) = kinds(out, c.Shifted)
    assert shifted.robot == rid and shifted.delay_s == pytest.approx(60.0, abs=0.6)
    # it goes on from where it stood, on its plan 60 s later
    sim = fleet.sims[rid]
    assert np.allclose(pose(fleet, rid, t + 60.0 + 1e-6), here, atol=0.05)
    traj = rp.timed.trajectory
    later = t + 60.0 + 5.0
    assert np.allclose(pose(fleet, rid, later), [np.interp(t + 5.0, traj.t, traj.x), np.interp(t + 5.0, traj.t, traj.y)], atol=0.05)
    assert not sim.state(later, timestamp(NOW + later)).paused
    with pytest.raises(RequestError, match="unknown robot 'ghost'"):
        fleet.core.operator.pause(["ghost"])


@pytest.mark.parametrize("payload, says", [
    (b'{"cancel": {}}', "mission_id"),
    (b'{"cancel": {"mission_id": "m", "robots": "dog-1"}}', "robots"),
    (b'{"pause": {"robots": "all"}}', "list of robot ids"),
    (b'{"pause": {"robots": ["dog-1"], "mission_id": "m"}}', "takes robots"),
    (b'{"stop": {}}', "must be"),
    (b'[1]', "must be"),
])
def test_bad_control_requests_are_refused_clearly(payload, says):
    with pytest.raises(RequestError, match=says):
        parse_control_request(payload)


def _position(service, robot):
    st = service.core.progress[robot].last_state
    return np.array([st.agvPosition.x, st.agvPosition.y])


def test_cancel_pause_and_resume_over_zenoh_with_the_cli(site, tmp_path, capsys):
    """``patrol pause`` stands a robot still (its position unchanged meanwhile), ``patrol
    resume`` lets it go on, ``patrol cancel`` stops the mission: ``cancelled`` in ``patrol
    missions`` and in its record (which audits and says where each robot stopped); a new patrol
    at once takes the robots from where they stand, to its end."""
    import json
    import time

    from mission.audit.check import audit
    from mission.cli import main
    from mission.service.client import request_mission
    from mission.service.store import open_state
    from tests.running import refused_only_in_a_race, serving, wait_for
    from transport.record import read

    records = tmp_path / "missions"
    with serving(site, records_dir=records, speed=12.0) as (bus, service, robots, _):
        time.sleep(0.3)
        reply = request_mission(bus.open(), site.config.site, {})
        mid = reply["mission_id"]
        dog1, dog2 = (r["robot"] for r in reply["robots"])
        wait_for(lambda: (st := service.core.progress[dog1].last_state) is not None and st.driving, 20, f"{dog1} to drive")
        link = ["--site", site.config.site, "--connect", bus.endpoint]
        assert main(["pause", *link, "--robots", dog1]) == 0
        assert f"{dog1}: paused" in capsys.readouterr().err
        here, before = _position(service, dog1), service.core.progress[dog1].last_state
        time.sleep(1.0)  # (it may take updates meanwhile: a base extended at the gate it stands at; it stays where it is)
        after = service.core.progress[dog1].last_state
        assert np.allclose(_position(service, dog1), here) and after.paused, [
            (st.headerId, st.orderUpdateId, st.lastNodeId, st.agvPosition.x, st.agvPosition.y) for st in (before, after)]
        assert main(["resume", *link, "--robots", dog1]) == 0
        assert f"{dog1}: running" in capsys.readouterr().err
        homes = {r.id: np.array(r.start[:2]) for r in site.config.robots}
        wait_for(lambda: np.linalg.norm(_position(service, dog1) - here) > 0.5 and np.linalg.norm(_position(service, dog2) - homes[dog2]) > 0.5,
                 20, "both robots to drive on, away from their starts")
        assert main(["cancel", *link, "--mission", mid, "--json"]) == 0
        out = capsys.readouterr()
        done = {r["robot"]: r for r in json.loads(out.out)["robots"]}
        assert {r["status"] for r in done.values()} == {"cancelled"} and all("stopped at" in r["detail"] for r in done.values())
        stopped = {r: _position(service, r) for r in (dog1, dog2)}
        assert main(["cancel", *link, "--mission", mid]) == 1  # nothing left to cancel: refused, said why
        assert "no running mission" in capsys.readouterr().err
        assert service.wait_finished(mid, 5.0)
        # a new patrol at once: the robots start where they stopped, and finish it
        again = request_mission(bus.open(), site.config.site, {"points": [site.config.inspection[0].id]})
        plan = service.core.plans[again["mission_id"]]
        for rp in plan.robots:
            assert np.linalg.norm(stopped[rp.robot.id] - homes[rp.robot.id]) > 0.5
            assert rp.start.node_id == f"{rp.robot.id}:here" and np.allclose(rp.start.pose[:2], stopped[rp.robot.id], atol=1e-3)
        assert service.wait_finished(again["mission_id"], 120)
        for r in robots.values():  # (nothing refused but the one race a route update may lose)
            assert refused_only_in_a_race(r.sim), r.sim.errors
    state = open_state(records)
    rows = {m.id: m for m in state.missions()}
    assert rows[mid].status == "cancelled" and "stopped at" in rows[mid].reason
    outcomes = [(r["point"], r["status"]) for r in state.readings(mission_id=mid) if r["final"]]
    assert len(outcomes) == len({p for p, _s in outcomes})  # each point of it one outcome (not the cancel's, then a failure's)
    state.close()
    assert rows[again["mission_id"]].status == "finished"
    (record,) = [p for p in records.rglob("*.mcap") if p.stem == mid]
    report = audit(record)
    assert report.ok, report.checks
    assert all(r.cancelled.startswith("stopped at") for r in report.robots)  # the audit says where each stopped
    events = [json.loads(d) for t, _s, _l, d in read(record).messages if t == "patrol/events"]
    assert {e["robot"] for e in events if e["kind"] == "cancelled"} == {dog1, dog2}
    assert [e["kind"] for e in events if e["robot"] == dog1].count("paused") == 1
    actions = [json.loads(d) for t, _s, _l, d in read(record).messages if t.endswith(f"/{dog1}/instantActions")]
    assert [a["actions"][0]["actionType"] for a in actions] == ["startPause", "stopPause", "cancelOrder"]
    assert audit(next(p for p in records.rglob("*.mcap") if p.stem == again["mission_id"])).ok  # re-planned from where they stood


@pytest.fixture(scope="module")
def schemas():
    from tests.conftest import vda_validators

    return vda_validators("factsheet", "instantActions", "state")


def test_the_robots_factsheet_and_instant_action_states_are_valid_vda5050(site, plan, schemas):
    import json

    from mission.sim.robot import factsheet, limits_of
    from transport.messages import encode

    r = site.config.robots[0]
    fs = factsheet(r.id, r.manufacturer, 1, timestamp(NOW), **limits_of(r))
    schemas["factsheet"].validate(json.loads(encode(fs)))
    fleet = Fleet(site, plan)
    rid = plan.robots[0].robot.id
    out = fleet.core.operator.pause([rid]) + fleet.core.operator.cancel(plan.mission_id, [rid])
    for d in kinds(out, c.Instant):
        msg = InstantActions(headerId=1, timestamp=timestamp(NOW), manufacturer="patrol", serialNumber=d.robot,
                             actions=[{"actionType": k, "actionId": i, "blockingType": "HARD"} for k, i in d.actions])
        schemas["instantActions"].validate(json.loads(encode(msg)))
    carry_out(fleet, out, 1.0)
    fleet.sims[rid].instant_actions(InstantActions(headerId=2, timestamp=timestamp(NOW), manufacturer="patrol", serialNumber=rid,
                                                   actions=[{"actionType": "dance", "actionId": "x", "blockingType": "NONE"}]).actions, 1.0)
    st = fleet.state(rid, 2.0)
    schemas["state"].validate(json.loads(encode(st)))
    status = {a.actionType: (a.actionStatus, a.resultDescription) for a in st.actionStates}
    assert status["startPause"][0] == "FINISHED" and status["cancelOrder"][0] == "FINISHED" and st.paused
    assert status["dance"] == ("FAILED", "unsupported action type 'dance'")


def test_a_factsheet_below_the_sites_limits_refuses_the_robot_naming_the_keys(site, tmp_path):
    """A vehicle whose factsheet says it is slower than the site's vmax for it gets no orders:
    a request for it is refused naming the site's key and the factsheet's; the others go on."""
    from mission.service.client import request_mission
    from mission.errors import PlanningError
    from mission.site.factsheets import problems
    from mission.sim.robot import factsheet, limits_of
    from tests.running import serving, start_robot, wait_for

    slow, fine = site.config.robots[0], site.config.robots[1]
    fs = factsheet(slow.id, slow.manufacturer, 1, timestamp(NOW), **{**limits_of(slow, slow.vmax / 2), "actions": ("inspect",)})
    said = problems(site, slow.id, fs)
    assert said[0] == f"site.yaml: robots[0] ({slow.id}).vmax {slow.vmax:g} exceeds the vehicle's factsheet physicalParameters.speedMax {slow.vmax / 2:g}"
    assert any("no 'cancelOrder' (INSTANT)" in p for p in said)
    assert problems(site, fine.id, factsheet(fine.id, fine.manufacturer, 1, timestamp(NOW), **limits_of(fine))) == []

    with serving(site) as (bus, service, robots, _):
        wait_for(lambda: len(service.control.factsheets) == 2, 10, "both factsheets")
        robots[slow.id].close()
        robots[slow.id] = start_robot(bus, site, slow.id, speed_max=slow.vmax / 2)  # the vehicle swapped for a slower one
        wait_for(lambda: slow.id in service.control.unfit, 10, "the slower vehicle's factsheet")
        client = bus.open()
        with pytest.raises(PlanningError, match=rf"robots\[0\] \({slow.id}\)\.vmax .* exceeds the vehicle's factsheet physicalParameters\.speedMax"):
            request_mission(client, site.config.site, {})
        reply = request_mission(client, site.config.site, {"robots": [fine.id]})
        assert service.wait_finished(reply["mission_id"], 60)
        assert robots[slow.id].sim.order is None  # it never got one


def test_an_order_and_an_update_lost_on_the_way_are_sent_again(site, monkeypatch):
    """Orders the robot's state does not echo in time are resent, the same orderUpdateId: a lost
    first order, then a lost update; the mission ends with every point, nothing refused."""
    import time

    from mission.service.client import request_mission
    from tests.running import refused_only_in_a_race, serving, wait_for

    monkeypatch.setattr(c, "ACK_TIMEOUT_S", 0.5)
    with serving(site, speed=20.0) as (bus, service, robots, _):
        rid = site.config.robots[0].id
        robots[rid].drop_orders = 1  # its first order is lost
        time.sleep(0.3)
        reply = request_mission(bus.open(), site.config.site, {"robots": [rid]})
        mid = reply["mission_id"]
        wait_for(lambda: service.core.progress[rid].resends >= 1 and robots[rid].sim.order is not None, 10, "the order sent again")
        assert robots[rid].sim.order.orderUpdateId == 0 and robots[rid].received["order"] >= 2
        wait_for(lambda: len(service.core.progress[rid].reached) >= 1, 20, f"{rid} to reach a stop")
        robots[rid].drop_orders = 1  # and now an update is lost
        stops = [s for s in reply["robots"][0]["stops"] if not s.endswith(":start")]
        request_mission(bus.open(), site.config.site, {"mission_id": mid, "points": stops[:-1]})
        wait_for(lambda: robots[rid].sim.order.orderUpdateId >= 1, 10, "the update sent again")
        assert robots[rid].received["order"] >= 4  # the first order twice, the update lost and then sent again
        assert service.wait_finished(mid, 60) and refused_only_in_a_race(robots[rid].sim), robots[rid].sim.errors
        assert stops[-1] not in {n.id for n in service.core.progress[rid].reached}


def test_a_robot_that_says_online_is_asked_for_its_state_and_factsheet_and_gets_its_order_again(site, plan):
    fleet = Fleet(site, plan)
    rid = plan.robots[0].robot.id
    out = fleet.core.online(rid, "conn-2")
    (asked,) = kinds(out, c.Instant)
    assert [k for k, _i in asked.actions] == ["stateRequest", "factsheetRequest"]
    assert kinds(out, c.Resend) == [c.Resend(plan.mission_id, rid, 0)]  # its current order, where no cache keeps it
    fleet.run([rid], plan.robots[0].duration_s + 5.0)
    assert fleet.core.progress[rid].finished and kinds(fleet.core.online(rid, "conn-3"), c.Resend) == []  # done: nothing to send
