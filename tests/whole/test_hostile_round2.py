"""Hostile input, round 2 (issue 34): what a deliberate attacker sends through the report's CSV,
a site's status to the control room, and text meant for a terminal. Pure where the rule is pure;
the control room's wiring over real Zenoh sessions on loopback."""

from __future__ import annotations

import csv
import io
import json

import pytest

from mission.cli import main
from mission.views.report import Report, Row, csv_cell, csv_text
from mission.sites.status import MAX_STATUS_BYTES, fleet_view, read_status
from mission.site.text import printable
from transport.keys import fleet_key, service_key
from transport.loopback import Bus


def _row(point="B1.2-CB", name="SF6 density", value=6.4, status="ok", robot="dog-1", text="", unit="bar"):
    return Row(point, name, "pressure", value, unit, "warn_below 6", status, "limits", text, robot, "2026-12-23T08:00:00Z", 1, "")


# --- CSV (OWASP: CSV injection) ----------------------------------------------------------------------
@pytest.mark.parametrize("hostile", ["=1+1", "=HYPERLINK(\"http://x\",\"y\")", "+cmd|' /C calc'!A0", "@SUM(1+1)", "-2+3", "\tx", "\rx"])
def test_a_cell_a_spreadsheet_would_run_is_neutralised_and_numbers_stay_numbers(hostile):
    assert csv_cell(hostile) == "'" + hostile
    assert csv_cell(-3.5) == "-3.5" and csv_cell(6.4) == "6.4" and csv_cell(0) == "0"
    assert csv_cell(float("nan")) == "" and csv_cell(float("inf")) == "" and csv_cell(None) == ""
    assert csv_cell("closed") == "closed" and csv_cell("a=b") == "a=b"


def test_results_csv_holds_no_formula_whatever_the_robot_and_the_site_file_say():
    rows = (_row(point="=HYPERLINK(\"http://evil\",\"x\")", name="+cmd|' /C calc'!A0"), _row(value="=1+1", robot="@SUM(1+1)"),
            _row(value=-3.5, status="warn"))
    report = Report("site", "m", "finished", "", "2026-12-23", ("dog-1",), rows, (), ())
    cells = list(csv.reader(io.StringIO(csv_text(report))))[1:]
    assert all(not c.startswith(("=", "+", "@", "\t", "\r")) for row in cells for c in row)
    assert cells[0][0] == "'=HYPERLINK(\"http://evil\",\"x\")" and cells[0][1] == "'+cmd|' /C calc'!A0"
    assert cells[1][3] == "'=1+1" and cells[1][8] == "'@SUM(1+1)"
    assert cells[2][3] == "-3.5"  # a negative reading is a number


# --- text for a terminal ------------------------------------------------------------------------------
def test_text_for_a_terminal_shows_control_and_bidi_characters_as_escapes():
    assert printable("dog-1\x1b[2J\x1b[31m") == "dog-1\\x1b[2J\\x1b[31m"
    assert printable("a\x00b\x07c\u202ed") == "a\\x00b\\x07c\\u202ed"
    assert printable("B1.2-CB: 112 °C, ΔT 4") == "B1.2-CB: 112 °C, ΔT 4"  # (what people write stays as it is)


def test_a_robots_reason_reaches_the_log_and_the_report_as_words_only():
    from mission.results.ledger import reading_of

    r = reading_of("C3", "FAILED", "lens\x00 fogged\x1b[2J\x07 \u202eup", "dog-1", "m", 0.0, 1, "a")
    assert r.value is None and r.reason == "lens fogged[2J u" + "p"
    assert reading_of("C3", "FAILED", "\x1b\x00", "dog-1", "m", 0.0, 1).reason == "the robot could not read it"  # (nothing left of it)


@pytest.mark.parametrize("by, note", [("\x1b[2Jmaria", ""), ("maria", "ok\x00"), ("ma\u202eria", ""), ("maria\nroot", "")])
def test_an_operator_name_or_note_with_control_characters_is_refused(by, note):
    from mission.errors import RequestError
    from mission.service.alarms import parse_alarms_request

    with pytest.raises(RequestError, match="no control characters"):
        parse_alarms_request(json.dumps({"ack": "F1", "by": by, "note": note}).encode())
    assert parse_alarms_request(json.dumps({"ack": "F1", "by": "María", "note": "line one\nline two"}).encode())[1][1] == "María"


# --- the control room survives every site -------------------------------------------------------------
GOOD = {"site": "good", "alive": True, "missions": [], "robots": [{"id": "dog-1", "alive": True, "state": "idle", "last_node": ""}],
        "alarms": [], "next": []}


@pytest.mark.parametrize("raw, says", [
    (b'{"site": "evil"}', "missions"),
    (b'{"site": "evil", "missions": "x", "robots": []}', "missions"),
    (b'{"site": "evil", "missions": [], "robots": [{"id": 7, "alive": true, "state": "idle"}]}', "robots.0.id"),
    (b'[1, 2]', "the document"),
    (b'{"site": ', "not JSON"),
    (json.dumps({**GOOD, "site": "other"}).encode(), "names site 'other'"),
    (b'{"site": "evil", "pad": "' + b"x" * MAX_STATUS_BYTES + b'"}', "bytes, over"),
])
def test_a_malformed_site_status_is_refused_saying_why(raw, says):
    site = "good" if b'"other"' in raw else "evil"
    doc, why = read_status(site, raw)
    assert doc is None and says in why, why


def test_one_malformed_site_is_listed_as_malformed_and_the_others_are_shown():
    assert read_status("good", json.dumps(GOOD).encode()) == (GOOD, "")
    view = fleet_view({"good": "", "evil": ""}, {"good": ("", GOOD)}, malformed={"evil": ("", "its status does not follow the schema")})
    evil, good = view["sites"]
    assert evil["site"] == "evil" and evil["malformed"] and evil["missions"] == [] and evil["alive"]
    assert good["robots"] == GOOD["robots"] and "malformed" not in good


def test_patrol_fleet_shows_every_site_though_one_answers_garbage_and_prints_no_escape_sequence(capsys):
    bus = Bus()
    evil, good = bus.open(), bus.open()
    hostile = {**GOOD, "robots": [{"id": "dog\x1b[2J\x1b[31m", "alive": True, "state": "idle\u202e"}]}
    decls = [evil.liveliness().declare_token(service_key("evil1")),
             evil.declare_queryable(fleet_key("evil1"), lambda q: q.reply(fleet_key("evil1"), json.dumps({"site": "evil1"}))),
             good.liveliness().declare_token(service_key("good")),
             good.declare_queryable(fleet_key("good"), lambda q: q.reply(fleet_key("good"), json.dumps(hostile)))]
    try:
        capsys.readouterr()
        assert main(["fleet", "--connect", bus.endpoint, "--json", "--expect", "evil1,good"]) == 0
        sites = {s["site"]: s for s in json.loads(capsys.readouterr().out)["sites"]}
        assert set(sites) == {"evil1", "good"}
        assert "missions" in sites["evil1"]["malformed"] and sites["good"]["robots"][0]["id"] == "dog\x1b[2J\x1b[31m"
        assert main(["fleet", "--connect", bus.endpoint]) == 0
        err = capsys.readouterr().err
        assert "\x1b" not in err and "\u202e" not in err and "dog\\x1b[2J\\x1b[31m" in err
        assert "evil1: MALFORMED (alive)" in err
    finally:
        for d in decls:
            d.undeclare()
        bus.close()


# --- start-up and stop ----------------------------------------------------------------------------------
def _stored(records, *statements) -> None:
    """Rows written straight into the state file of ``records`` (as a crash or a disk might leave
    them): each (SQL, rows of its arguments)."""
    import sqlite3

    from mission.service.store import STATE_FILE, open_state

    open_state(records).close()
    db = sqlite3.connect(records / STATE_FILE)
    for sql, rows in statements:
        db.executemany(sql, rows)
    db.commit()
    db.close()


def test_a_damaged_stored_blockage_is_set_aside_the_service_starts_and_an_operator_can_clear_it(tmp_path, caplog):
    from mission.service.client import request_blockages
    from mission.site.loading import load_site
    from mission.service import MissionService
    from mission.service.store import open_state
    from tests.sites import make_site

    site = load_site(make_site(tmp_path / "site", points=2, robots=1))
    records = tmp_path / "missions"
    _stored(records, ("INSERT INTO blockages VALUES (?, ?, ?, ?, ?)", [
        (site.config.site, "torn", "{not json", "", 0.0),
        (site.config.site, "huge", "[[-1e308, -1e308], [1e308, -1e308], [1e308, 1e308]]", "", 0.0),
        (site.config.site, "fine", "[[1.0, 1.0], [2.0, 1.0], [2.0, 2.0]]", "a pallet", 0.0)]))
    caplog.set_level("INFO", logger="patrol.service")
    bus = Bus()
    service = MissionService(site, bus.service_session, records_dir=records)
    try:
        said = " ".join(r.getMessage() for r in caplog.records)
        assert "blockage torn in the state file cannot be planned around and is left out" in said and "patrol unblock torn" in said
        assert "blockage huge" in said
        client = bus.open()
        assert [b["id"] for b in request_blockages(client, site.config.site, {})["blockages"]] == ["fine"]
        for ident in ("torn", "huge"):
            assert request_blockages(client, site.config.site, {"clear": ident})["cleared"]["id"] == ident
    finally:
        service.close()
        bus.close()
    state = open_state(records)
    try:
        assert [b["id"] for b in state.blockages(site.config.site)] == ["fine"]  # both set-aside rows gone, the good one kept
    finally:
        state.close()


def test_active_missions_whose_stored_rows_are_torn_are_set_aside_and_the_service_starts_without_them(tmp_path, caplog):
    """A revision that is not JSON, a robot's progress that cannot be read, a reading whose grade
    is torn: each mission is ended incomplete saying why, the service starts and answers, and
    nothing readable is lost."""
    from mission.service.client import request_mission
    from mission.site.loading import load_site
    from mission.service import MissionService
    from mission.service.store import open_state
    from tests.sites import make_site

    site = load_site(make_site(tmp_path / "site", points=2, robots=1))
    name, records = site.config.site, tmp_path / "missions"
    good = '{"robots": "all", "points": "all"}'
    _stored(records, ("INSERT INTO missions VALUES (?, ?, 'active', '', ?, ?)", [("m-torn-request", name, 1.0, 1.0), ("m-torn-robot", name, 2.0, 2.0)]),
            ("INSERT INTO revisions VALUES (?, 0, ?, 0.0)", [("m-torn-request", "{not json"), ("m-torn-robot", good)]),
            ("INSERT INTO robots VALUES ('m-torn-robot', 'dog-1', 0, '[\"A#2\", 7]', '[]', 0, 0, -1)", [()]),
            ("INSERT INTO readings VALUES (?, ?, 'P1', 'dog-1', 1, 5.0, ?, 'degC', 'ok', '', ?, 1, '')",
             [("m-old", name, "41.5", '{"status": "ok"}'), ("m-old", name, "42.0", "{torn")]))
    caplog.set_level("INFO", logger="patrol.service")
    bus = Bus()
    service = MissionService(site, bus.service_session, records_dir=records)
    try:
        said = " ".join(r.getMessage() for r in caplog.records)
        assert "mission m-torn-request cannot be resumed: its stored state is damaged: a revision's request is not a JSON object" in said
        assert "mission m-torn-robot cannot be resumed: its stored state is damaged: robot 'dog-1''s progress cannot be read" in said
        reply = request_mission(bus.open(), name, {})  # (it serves: a new patrol is planned and dispatched)
        assert reply["mission_id"] in service.core.plans
    finally:
        service.close()
        bus.close()
    state = open_state(records)
    try:
        rows = {m.id: m for m in state.missions()}
        assert rows["m-torn-request"].status == "incomplete" and "damaged" in rows["m-torn-request"].reason
        assert rows["m-torn-robot"].status == "incomplete" and "progress cannot be read" in rows["m-torn-robot"].reason
        assert [r["value"] for r in state.readings(mission_id="m-old")] == [41.5]  # (the torn one left out, and counted)
        assert state.damaged_readings == {("m-old", "P1", 1)}
    finally:
        state.close()


def test_a_service_that_cannot_start_exits_with_the_reason_and_holds_no_port(tmp_path):
    import os
    import socket
    import subprocess
    import sys
    from pathlib import Path

    from tests.sites import make_site
    from transport.loopback import free_endpoint

    root = Path(__file__).resolve().parents[2]
    site = make_site(tmp_path / "site", points=2, robots=1)
    records = tmp_path / "missions"
    records.mkdir()
    (records / "state.sqlite").write_bytes(b"this is no sqlite file" * 100)
    endpoint = free_endpoint()
    env = dict(os.environ, PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    done = subprocess.run([sys.executable, "-m", "mission.cli", "serve", str(site), "--records", str(records), "--listen", endpoint],
                          capture_output=True, text=True, env=env, cwd=root, timeout=120)
    assert done.returncode != 0 and "state.sqlite" in done.stderr and "Traceback" not in done.stderr, done.stderr[-2000:]
    port = int(endpoint.rsplit(":", 1)[1])
    with socket.socket() as s:  # (the port is free again: nothing of the process is left)
        s.bind(("127.0.0.1", port))


def test_a_service_whose_state_holds_a_torn_row_starts_and_stops_on_sigterm(tmp_path):
    """Before, the torn row raised while the service was half built: its session stayed open and
    the process lived on, ignoring SIGTERM, holding its port."""
    import os
    import signal
    import sqlite3
    import subprocess
    import sys
    import time
    from pathlib import Path

    import yaml

    from mission.service.store import STATE_FILE, open_state
    from tests.sites import make_site
    from transport.loopback import free_endpoint

    root = Path(__file__).resolve().parents[2]
    site = make_site(tmp_path / "site", points=2, robots=1)
    records = tmp_path / "missions"
    open_state(records).close()
    db = sqlite3.connect(records / STATE_FILE)
    db.execute("INSERT INTO blockages VALUES (?, ?, ?, ?, ?)", (yaml.safe_load(site.read_text())["site"], "torn", "{not json", "", 0.0))
    db.commit()
    db.close()
    env = dict(os.environ, PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    log = tmp_path / "serve.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "mission.cli", "serve", str(site), "--records", str(records), "--listen", free_endpoint()],
                                stdout=out, stderr=out, env=env, cwd=root)
    try:
        deadline = time.monotonic() + 120
        while "Ctrl-C to stop" not in log.read_text(errors="replace"):
            assert proc.poll() is None and time.monotonic() < deadline, log.read_text(errors="replace")[-2000:]
            time.sleep(0.1)
        assert "blockage torn in the state file cannot be planned around and is left out" in log.read_text()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)


# --- only valid values are shown as values ------------------------------------------------------------
def test_a_value_graded_not_read_is_shown_nowhere_as_a_value():
    from mission.results import summary

    def reading(point, value, status, at):
        return {"mission_id": "m", "site": "s", "point": point, "robot": "dog-1", "attempt": 1, "at": at, "value": value, "unit": "degC",
                "status": status, "rule": "r", "grade": {"text": ""}, "final": True, "action": ""}

    rows = [reading("T1", 1e308, "not-read", 1.0), reading("T2", float("nan"), "ok", 2.0), reading("T3", 41.5, "ok", 3.0)]
    shown = {p["id"]: p["value"] for p in summary.latest(rows, [])["points"]}
    assert shown == {"T1": None, "T2": None, "T3": 41.5}
    assert [h["value"] for h in summary.history(rows, [], "T1")["history"]] == [None]


def test_the_report_shows_units_as_people_write_them():
    from mission.views.report import html
    from mission.site.units import shown as unit_shown

    assert (unit_shown("degC"), unit_shown("uA"), unit_shown("bar"), unit_shown(None)) == ("°C", "µA", "bar", "")
    report = Report("site", "m", "finished", "", "2026-12-23", ("dog-1",), (_row(value=41.5, unit="degC"),), (), ())
    page = html(report, {})
    assert "41.5 °C" in page and "degC" not in page


# --- two claimants are a conflict -------------------------------------------------------------------------
def test_a_service_tells_its_own_claim_from_a_second_process_and_from_another_sites_service():
    from mission.sites.status import claim_conflict

    assert claim_conflict("a", "z1", {("a", "z1")}) == ""
    twin = claim_conflict("a", "z1", {("a", "z1"), ("a", "z2")})
    assert "site a is served by another process too (claimant z2)" in twin and "the service of" not in twin
    other = claim_conflict("a", "z1", {("a", "z1"), ("b", "z3")})
    assert "the service of site b is on this site's keys" in other and "--namespace" in other


def test_a_site_two_services_answer_for_is_a_conflict_listing_each_and_a_site_without_namespace_is_warned_of():
    from mission.sites.status import claims_seen

    seen = claims_seen([("", "patrol/a/service"), ("", "patrol/a/service/z1"), ("x", "patrol/a/service/z2"), ("", "patrol/b/service"),
                        ("c", "patrol/c/service/z9"), ("", "patrol/bad")])
    assert seen == {"a": {"": {"z1"}, "x": {"z2"}}, "b": {"": {""}}, "c": {"c": {"z9"}}}
    claimants = [{"namespace": "", "claimant": "z1", "status": "answered"}, {"namespace": "x", "claimant": "z2", "status": "no answer"}]
    view = {s["site"]: s for s in fleet_view({"a": "", "b": "", "c": "c"}, {"b": ("", {**GOOD, "site": "b"}), "c": ("c", {**GOOD, "site": "c"})},
                                              conflicts={"a": claimants})["sites"]}
    assert view["a"]["conflict"] == claimants and view["a"]["robots"] == [] and "2 services answer for this site" in view["a"]["note"]
    assert "without a namespace" in view["b"]["warning"] and view["b"]["robots"] == GOOD["robots"]  # (listed, not left out)
    assert "warning" not in view["c"] and "warning" not in view["a"]


def _site(tmp_path, name):
    from mission.site.loading import load_site
    from tests.sites import make_site

    folder = tmp_path / name
    folder.mkdir()
    return load_site(make_site(folder, points=2, robots=1, site=name))


def test_two_services_for_one_site_alarm_withhold_every_order_and_the_control_room_lists_both(tmp_path, capsys, caplog):
    from mission.service.client import request_mission
    from mission.service import MissionService
    from tests.running import wait_for

    caplog.set_level("INFO", logger="patrol.service")
    site = _site(tmp_path, "yard")
    with Bus() as bus:
        first = MissionService(site, bus.service_session)
        second = MissionService(site, bus.open())  # (started by mistake beside it, no namespace)
        try:
            assert "served by another process too" in second.core.trust.site_doubt  # (known before it could dispatch)
            wait_for(lambda: sum("ALARM site yard is served by another process too" in r.getMessage() for r in caplog.records) == 2, 10,
                     "the first service to see the second, and both to say so")
            assert first.core.trust.site_doubt
            capsys.readouterr()
            assert main(["fleet", "--connect", bus.endpoint, "--json"]) == 3
            (entry,) = json.loads(capsys.readouterr().out)["sites"]
            zids = sorted(str(s.endpoint.claimant) for s in (first, second))
            assert sorted(c["claimant"] for c in entry["conflict"]) == zids and entry["robots"] == []
            assert all(c["status"] == "answered" and c["robots"] == ["dog-1"] for c in entry["conflict"])
            assert main(["fleet", "--connect", bus.endpoint]) == 3
            err = capsys.readouterr().err
            assert "yard: CONFLICT" in err and all(z in err for z in zids)
            request_mission(bus.open(), "yard", {})  # (whichever of the two plans it, neither sends it)
            wait_for(lambda: any("withheld" in r.getMessage() for r in caplog.records), 20, "the order withheld")
            assert not any(r.getMessage().startswith("dispatch ") and "withheld" not in r.getMessage() for r in caplog.records)
        finally:
            second.close()
        wait_for(lambda: any("trusted again" in r.getMessage() and "keys are its own again" in r.getMessage() for r in caplog.records), 10,
                 "the first service on its own again")
        assert not first.core.trust.site_doubt
        first.close()


def test_two_sites_without_namespaces_on_one_link_are_both_listed_warned_of_and_dispatch_nothing(tmp_path, capsys):
    from mission.service import MissionService
    from tests.running import wait_for

    a, b = _site(tmp_path, "north"), _site(tmp_path, "south")
    with Bus() as bus:
        services = [MissionService(a, bus.service_session), MissionService(b, bus.open())]
        try:
            wait_for(lambda: all(s.core.trust.site_doubt for s in services), 10, "both services to see the other")
            assert "the service of site south is on this site's keys" in services[0].core.trust.site_doubt
            assert "the service of site north is on this site's keys" in services[1].core.trust.site_doubt
            assert services[0].core.trust.withheld("dog-1") and services[1].core.trust.withheld("dog-1")
            capsys.readouterr()
            main(["fleet", "--connect", bus.endpoint, "--json"])
            sites = {s["site"]: s for s in json.loads(capsys.readouterr().out)["sites"]}
            assert set(sites) == {"north", "south"} and all("without a namespace" in s["warning"] for s in sites.values())
            assert all(s["robots"][0]["id"] == "dog-1" for s in sites.values())
        finally:
            for s in services:
                s.close()
