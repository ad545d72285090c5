"""Hostile input on the surfaces added last: each finding of issue 26 as a test over the real
Zenoh, Mosquitto and files (each failed before the change). Blockages with absurd coordinates,
forged and malformed MQTT messages, a bridge flooded with made-up vehicles or cut from its
broker, a blockage over everything, site files that are too big, and what the audit makes of a
robot that was not where its plan said."""

from __future__ import annotations

import json
import time

import pytest

from mission.service.client import request_blockages, request_control, request_mission
from mission.site.loading import load_site
from mission.errors import ConfigError, PlanningError
from mission.site.nodes import order_of
from mission.planning.plan import plan_site
from tests.running import serving, wait_for
from tests.sites import edit_site, fresh_copy, make_site

HUGE = [[-1e308, -1e308], [1e308, -1e308], [1e308, 1e308], [-1e308, 1e308]]


@pytest.fixture(scope="module")
def site_dir(tmp_path_factory):
    return make_site(tmp_path_factory.mktemp("hostile"), points=4, robots=2).parent


@pytest.fixture(scope="module")
def site(site_dir):
    return load_site(site_dir / "site.yaml")


# --- 1. a blockage of +-1e308 ---------------------------------------------------------------------
def test_a_blockage_off_the_map_is_refused_stored_nowhere_and_the_next_request_dispatches(site, tmp_path):
    with serving(site, records_dir=tmp_path / "missions") as (bus, service, _robots, _):
        client = bus.open()
        with pytest.raises(PlanningError, match=r"add.polygon point 0 \(-1e\+308, -1e\+308\) lies outside the map"):
            request_blockages(client, site.config.site, {"add": {"id": "big", "polygon": HUGE}})
        assert request_blockages(client, site.config.site, {})["blockages"] == []
        assert service.state.blockages(site.config.site) == []
        reply = request_mission(client, site.config.site, {})
        assert service.wait_finished(reply["mission_id"], 60)


def test_a_poisoned_blockage_in_the_state_file_is_named_and_plans_go_on(site, tmp_path, caplog):
    from mission.service import MissionService
    from mission.service.store import open_state
    from transport.loopback import Bus

    records = tmp_path / "missions"
    state = open_state(records)
    state.blockage_added(site.config.site, "big", HUGE, "written before the check", 0.0)
    state.close()
    caplog.set_level("INFO", logger="patrol.service")
    with Bus() as bus:
        service = MissionService(site, bus.service_session, records_dir=records)
        try:  # it starts, names the bad entry, and plans without it
            assert any("blockage big" in r.getMessage() and "outside the map" in r.getMessage() for r in caplog.records)
            assert service.blockages.current() == ()
        finally:
            service.close()
    # a plan given it directly names it and goes on
    plan = plan_site(site, blockages=[("big", HUGE), ("ok", [[1, 1], [2, 1], [2, 2]])])
    assert [b for b, _why in plan.limits.ignored_blockages] == ["big"]
    assert "ignored_blockages" in json.loads(plan.to_json())["limits"]


# --- 7. smaller: a bow-tie, a server path in a reply, a robot named 5000 times -------------------
def test_a_bow_tie_crosses_itself_and_a_reply_never_names_a_server_path(site, tmp_path):
    bow_tie = [[20, 20], [24, 24], [24, 20], [20, 24]]
    start = site.config.robots[0].start
    box = [[start[0] - 1, start[1] - 1], [start[0] + 1, start[1] - 1], [start[0] + 1, start[1] + 1], [start[0] - 1, start[1] + 1]]
    with serving(site) as (bus, _service, _robots, _):
        client = bus.open()
        with pytest.raises(PlanningError, match="crosses itself"):
            request_blockages(client, site.config.site, {"add": {"id": "bow", "polygon": bow_tie}})
        # a blockage over dog-1's start: a plan for it cannot be made, and says so without a path
        request_blockages(client, site.config.site, {"add": {"id": "over-start", "polygon": box}})
        with pytest.raises(PlanningError) as info:
            request_mission(client, site.config.site, {"robots": ["dog-1"]})
        assert "/" not in str(info.value).split("refused", 1)[-1], info.value
        answer = request_control(client, site.config.site, {"pause": {"robots": ["dog-1"] * 5000}})
        assert [r["robot"] for r in answer["robots"]] == ["dog-1"]


# --- 6. site files: a huge zone, a huge file, a typo ----------------------------------------------
def test_site_files_beyond_their_limits_are_refused_naming_the_key(site_dir, tmp_path):
    from mission.cli import main

    big_zone = fresh_copy(site_dir, tmp_path)
    edit_site(big_zone, lambda d: d.update(zones=[{"id": "huge", "kind": "keepout", "polygon": [[i * 1e-4, i % 3] for i in range(100_000)]}]))
    with pytest.raises(ConfigError, match="bytes, more than the"):
        load_site(big_zone)
    many = fresh_copy(site_dir, tmp_path)
    edit_site(many, lambda d: d.update(zones=[{"id": "many", "kind": "keepout", "polygon": [[10 + 0.001 * i, 20 + (i % 2)] for i in range(1001)]}]))
    with pytest.raises(ConfigError, match=r"zones\[0\].*polygon.*1000"):
        load_site(many)
    bow = fresh_copy(site_dir, tmp_path)
    edit_site(bow, lambda d: d.update(zones=[{"id": "bow", "kind": "keepout", "polygon": [[20, 20], [24, 24], [24, 20], [20, 24]]}]))
    with pytest.raises(ConfigError, match=r"zones\[0\] \(bow\): polygon is not simple: it crosses itself"):
        load_site(bow)
    off = fresh_copy(site_dir, tmp_path)
    edit_site(off, lambda d: d.update(zones=[{"id": "far", "kind": "keepout", "polygon": [[1e6, 0], [1e6 + 1, 0], [1e6, 1]]}]))
    with pytest.raises(ConfigError, match=r"zones\[0\] \(far\).polygon: point 0 .* lies outside the map"):
        load_site(off)
    huge = fresh_copy(site_dir, tmp_path)
    huge.write_text(huge.read_text() + "# " + "x" * 50_000_000 + "\n")
    typo = fresh_copy(site_dir, tmp_path)
    typo.write_text(typo.read_text().replace("planner:", "planer:"))
    for path, says in ((huge, "bytes, more than the"), (typo, "planer: unknown key")):
        assert main(["plan", str(path), "--out", str(tmp_path / "out")]) == 2
    assert not (tmp_path / "out").exists()  # nothing half written


# --- 5. a blockage over everything ------------------------------------------------------------------
@pytest.mark.long(20)
def test_a_blockage_that_leaves_no_way_stops_the_robots_before_it_with_an_alarm(site, tmp_path, caplog):
    from planner.polygons import inside

    caplog.set_level("INFO", logger="patrol.service")
    w, h = site.grid.size_m
    everything = [[0.5, 0.5], [w - 0.5, 0.5], [w - 0.5, h - 0.5], [0.5, h - 0.5]]
    with serving(site, records_dir=tmp_path / "missions", speed=10.0) as (bus, service, robots, _):
        client = bus.open()
        reply = request_mission(client, site.config.site, {})
        mid = reply["mission_id"]
        wait_for(lambda: all(p.last_state is not None and p.last_state.driving for p in service.core.progress.values()), 20, "both driving")
        answer = request_blockages(client, site.config.site, {"add": {"id": "flood", "polygon": everything, "reason": "the yard is flooded"}})
        assert any("behind blockage flood" in u["reason"] for u in answer["unserved"]), answer
        alarms = [r.getMessage() for r in caplog.records if "ALARM" in r.getMessage() and "flood" in r.getMessage()]
        assert any("stops before blockage flood" in a and "points left unserved" in a for a in alarms), alarms
        time.sleep(2.0)
        here = {rid: (r.sim.pose[0], r.sim.pose[1]) for rid, r in robots.items()}
        time.sleep(2.0)  # (20 s of the robots' time)
        for rid, r in robots.items():  # they stand: paused where they were, or held before it
            assert abs(r.sim.pose[0] - here[rid][0]) + abs(r.sim.pose[1] - here[rid][1]) < 0.05, rid
        # cleared: they go on, and the mission ends
        request_blockages(client, site.config.site, {"clear": "flood"})
        assert service.wait_finished(mid, 90)
    del inside


# --- the audit judges what the robots did -----------------------------------------------------------
def test_the_audit_fails_a_record_where_a_robot_was_off_its_plan(site, tmp_path):
    from mission.audit.check import audit
    from mission.vda.reports import FRESH_S
    from transport.messages import encode
    from transport.record import read
    from transport.zenoh import robot_key

    records = tmp_path / "missions"
    with serving(site, records_dir=records, speed=40.0) as (bus, service, robots, _):
        reply = request_mission(bus.open(), site.config.site, {})
        mid = reply["mission_id"]
        wait_for(lambda: (st := service.core.progress["dog-2"].last_state) is not None and st.orderId == order_of(mid, "dog-2"), 20, "dog-2 on the mission")
        real = service.core.progress["dog-2"].last_state
        w, h = site.grid.size_m  # (on the map, far from dog-2's routes: its corner opposite the gate)
        forged = real.model_copy(update={"headerId": real.headerId + 90_000,
                                         "agvPosition": real.agvPosition.model_copy(update={"x": w - 2.0, "y": h - 2.0})})
        forger = bus.open()
        time.sleep(0.5)  # (its session knows the service's subscription)
        # while dog-2's own states are heard, a second source is held back (kept as refused, or a
        # doubt); once its link has been silent a while (a new stream is then taken: a restart?)
        # the forgery is believed, and only the audit can tell
        robots["dog-2"].mute(FRESH_S + 3.0)
        time.sleep(FRESH_S + 1.5)  # (its last state may reach the service late on a loaded machine)
        forger.put(robot_key("patrol", "dog-2", "state"), encode(forged))
        assert service.wait_finished(mid, 90)  # the real stream wins (its own stream again once the forger is silent)
    (record,) = records.rglob("*.mcap")
    report = audit(record)
    checks = {name: (ok, detail) for name, ok, detail in report.checks}
    ok, detail = checks["robots followed their plans"]
    assert not ok and "dog-2 reported" in detail and "m off its planned routes" in detail and "after the dispatch" in detail
    assert not report.ok
    del read
