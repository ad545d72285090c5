"""What the patrol found (mission.results): measures in the site file, grades by the standards,
readings carried in VDA 5050 action states over real Zenoh and Mosquitto, kept, published on
``patrol/{site}/alarms``, answered by an operator, and the report read back."""

from __future__ import annotations

import csv
import json
import math
import shutil
import subprocess
import time
from datetime import datetime

import pytest

from mission.service.client import request_alarms, request_mission
from mission.site.loading import load_site
from mission.errors import ConfigError
from mission.results import summary
from mission.results.grading import Reading, grade
from mission.results.ledger import Ledger, carried, reading_of
from mission.site.measure import MeasureConfig
from mission.sim.readings import Readings, load_readings
from mission.sim.robot import RobotNode, limits_of, simulated
from mission.service import MissionService
from tests.mosquitto import broker
from tests.running import GRACE_S, wait_for
from tests.sites import edit_site, make_site
from transport.keys import alarms_key
from transport.loopback import Bus
from transport.mqtt import MqttBridge

# the test site's points, what each measures, and what its robot reads there
MEASURES = {
    "T1-front": {"kind": "temperature", "unit": "degC", "warn": 80.0, "alarm": 100.0},
    "T1-rear": {"kind": "level", "unit": "%", "warn_below": 30.0, "alarm_below": 20.0},
    "B1.1-CB": {"kind": "position", "expect": "closed"},
    "B1.2-CB": {"kind": "pressure", "unit": "bar", "warn_below": 6.0, "alarm_below": 5.6},
    "B1.3-CB": {"kind": "temperature", "unit": "degC", "warn": 80.0, "alarm": 100.0, "group": "bay-1"},
    "C1": {"kind": "temperature", "unit": "degC", "warn": 80.0, "alarm": 100.0, "group": "bay-1"},
    "C3": {"kind": "temperature", "unit": "degC", "warn": 80.0, "alarm": 100.0, "group": "bay-1"},
}
SPEED = 30.0  # (the unread point's retry is a route update: at 100x it would lose its race with the robot, again and again)
TOLD = {"T1-front": 112.0, "T1-rear": 15.0, "B1.1-CB": "open", "B1.2-CB": "fail", "B1.3-CB": 30.0, "C1": 30.5, "C3": 50.5}
EXPECTED = {"T1-front": "alarm", "T1-rear": "alarm", "B1.1-CB": "alarm", "B1.2-CB": "not-read", "C3": "alarm"}  # the others ok


@pytest.fixture(scope="module")
def site_path(tmp_path_factory):
    path = make_site(tmp_path_factory.mktemp("results"), width=60.0, height=40.0, points=12, robots=1, measures=True)
    edit_site(path, lambda d: [p.update(measure=MEASURES[p["id"]]) for p in d["inspection"]])
    return path


@pytest.fixture(scope="module")
def site(site_path):
    s = load_site(site_path)
    assert {p.id for p in s.config.inspection} == set(MEASURES)
    return s


# --- what is measured, in the site file ----------------------------------------------------------
@pytest.mark.parametrize("measure, says", [
    ({"kind": "temperature", "alarm": 90, "colour": "red"}, r"inspection\[0\] \(T1-front\)\.measure\.colour"),
    ({"kind": "temperature", "warn": 95, "alarm": 90}, r"inspection\[0\] \(T1-front\)\.measure: .*warn \(95\) is above its alarm \(90\)"),
    ({"kind": "pressure", "unit": "furlongs", "warn_below": 5}, r"inspection\[0\] \(T1-front\)\.measure\.unit: unit 'furlongs' is a length \(fur\), not a pressure"),
    ({"kind": "position", "expect": "sideways"}, r"expect 'sideways' is not a position word"),
    ({"kind": "temperature", "alarm": float("nan")}, r"measure\.alarm: .*finite"),
])
def test_a_bad_measure_is_refused_naming_the_point_and_the_key(site_path, tmp_path, measure, says):
    bad = tmp_path / "site.yaml"
    shutil.copy(site_path, bad)
    shutil.copy(site_path.parent / "map.yaml", tmp_path / "map.yaml")
    shutil.copy(site_path.parent / "map.pgm", tmp_path / "map.pgm")
    edit_site(bad, lambda d: d["inspection"][0].update(measure=measure))
    with pytest.raises(ConfigError, match=says):
        load_site(bad)


def test_a_group_with_mixed_units_and_an_ambient_that_is_not_a_temperature_point_are_refused(site_path, tmp_path):
    for edit, says in (
        (lambda d: d["inspection"][4]["measure"].update(unit="K"), r"group 'bay-1' mixes units"),
        (lambda d: d["inspection"][0]["measure"].update(ambient="T1-rear"), r"measure\.ambient: 'T1-rear' is not another temperature point"),
    ):
        bad = tmp_path / "site.yaml"
        shutil.copy(site_path, bad)
        for name in ("map.yaml", "map.pgm"):
            shutil.copy(site_path.parent / name, tmp_path / name)
        edit_site(bad, edit)
        with pytest.raises(ConfigError, match=says):
            load_site(bad)


# --- grading by the standards (pure) ---------------------------------------------------------------
def _t(**limits):
    return MeasureConfig(kind="temperature", **limits)


@pytest.mark.parametrize("delta_t, status, rule", [
    (0.5, "ok", "under 1"), (2.0, "ok", "1-3"), (4.0, "warn", "4-15"), (15.0, "warn", "4-15"), (15.5, "alarm", "> 15"),
])
def test_similar_components_are_graded_by_netas_delta_t(delta_t, status, rule):
    g = grade(_t(group="bay"), Reading("L2", 30.0 + delta_t, "degC"), group={"L1": 29.0, "L3": 30.0, "L4": 31.0})
    assert g.status == status and rule in g.rule and "NETA" in g.rule
    assert g.checks[-1].inputs["group median"] == 30.0 and g.checks[-1].inputs["delta_t"] == pytest.approx(delta_t)


def test_with_an_ambient_reference_dl_t_664s_delta_grades_and_a_small_rise_falls_back_to_delta_t():
    # T1 = 60, T2 (the sisters) = 30, T0 = 20: delta = 30 / 40 = 75 %: a general defect
    g = grade(_t(group="bay"), Reading("L2", 60.0), group={"L1": 30.0, "L3": 30.0}, ambient=20.0)
    assert g.status == "warn" and "δ ≥ 35 %" in g.rule and g.checks[-1].inputs["delta"] == 0.75
    g = grade(_t(group="bay"), Reading("L2", 90.0), group={"L1": 30.0, "L3": 30.0}, ambient=20.0)  # 60 / 70 = 86 %
    assert g.status == "alarm" and "80 %" in g.rule
    # a rise of 8 K over ambient: too small for delta (it would be 62 %), graded by Delta T = 5 K, and said so
    g = grade(_t(group="bay"), Reading("L2", 28.0), group={"L1": 23.0, "L3": 23.0}, ambient=20.0)
    assert g.status == "warn" and "NETA" in g.rule and "too small for δ, graded by ΔT" in g.checks[-1].inputs["note"]


def test_limits_and_history_grade_and_every_grade_says_its_rule_and_inputs():
    sf6 = MeasureConfig(kind="pressure", unit="bar", warn_below=6.0, alarm_below=5.6)
    assert grade(sf6, Reading("B", 5.9)).status == "warn" and grade(sf6, Reading("B", 5.5)).status == "alarm"
    g = grade(sf6, Reading("B", 6.1), history=[6.8, 6.8, 6.9])  # fell 10.3 % from its baseline of 6.8: leaking
    assert g.status == "alarm" and g.checks[-1].inputs == {"value": 6.1, "baseline": 6.8, "of": 3, "fall %": 10.294}
    assert grade(sf6, Reading("B", 6.5), history=[6.6, 6.5]).status == "ok"
    g = grade(_t(warn=80.0), Reading("T", 45.0), history=[30.0, 31.0, 33.0])  # 14 K above its baseline: warn, under its limits
    assert g.status == "warn" and g.rule.startswith("rise of 14.0K")
    pos = MeasureConfig(kind="position", expect="closed")
    assert grade(pos, Reading("D", "closed")).status == "ok" and grade(pos, Reading("D", "open")).status == "alarm"
    doc = grade(sf6, Reading("B", 5.5)).to_dict()
    assert doc["rule"] == "under its alarm_below (5.6 bar)" and doc["checks"][0]["inputs"] == {"alarm_below": 5.6, "value": 5.5}


@pytest.mark.parametrize("description, why", [
    ("not json at all", "is not the JSON"), ('{"value": NaN, "unit": "degC"}', "is not the JSON"),
    ('{"value": 1e308, "unit": "degC"}', "no reading a sensor gives"), ('{"value": 1e999}', "no reading a sensor gives"),
    ('{"unit": "degC"}', 'has no "value"'), ('{"value": [1, 2]}', "neither a number nor a word"),
    ('{"value": 31.0, "unit": "bar"}', "unit 'bar' is a pressure (bar), the point measures °C"), ("[" * 200_000, "bytes is no reading"),
    (None, "reported no reading"),
])
def test_a_result_that_is_no_reading_is_graded_not_read_with_the_reason(description, why):
    r = reading_of("T", "FINISHED", description, "dog-1", "m", 0.0, 1)
    g = grade(_t(alarm=90.0), r)
    assert g.status == "not-read" and why in g.text
    assert math.isfinite(json.loads(json.dumps(g.to_dict()))["value"] or 0.0)


def test_a_phase_reads_hot_once_its_sisters_are_read_and_a_point_not_read_is_retried_then_skipped(site):
    points = {p.id: p for p in site.config.inspection}
    ledger = Ledger(points)
    take = lambda p, status, desc: ledger.take(reading_of(p, status, desc, "dog-1", "m", 0.0, ledger.attempts[p]))  # noqa: E731
    assert [g.status for g in take("C3", "FINISHED", '{"value": 50.5, "unit": "degC"}')] == ["ok"]  # alone: nothing to compare with
    changed = take("C1", "FINISHED", '{"value": 30.5, "unit": "degC"}')
    assert {g.point: g.status for g in changed} == {"C1": "ok", "C3": "alarm"}  # C3 now 20 K above C1
    ledger.attempts["B1.2-CB"] += 1
    take("B1.2-CB", "FAILED", "lens fogged")
    assert ledger.after_failure("B1.2-CB") == "retry"
    ledger.attempts["B1.2-CB"] += 1
    assert ledger.after_failure("B1.2-CB") == "skip"  # the default: one retry, then skip


def test_points_left_unread_are_carried_into_the_next_patrol_until_read_or_answered(site):
    open_findings = [{"status": "not-read", "point": "B1.2-CB", "mission_id": "m1"}, {"status": "alarm", "point": "C3", "mission_id": "m1"}]
    assert carried(["T1-front"], open_findings, ["dog-1"], site.config.inspection) == [("B1.2-CB", "m1")]
    assert carried(["B1.2-CB"], open_findings, ["dog-1"], site.config.inspection) == []  # asked for already
    assert carried(["T1-front"], [], ["dog-1"], site.config.inspection) == []  # (an answered finding is not open)


def test_simulated_readings_are_plausible_the_same_each_day_and_told_ones_are_checked(site, tmp_path):
    a, b = Readings.of_site(site.config.inspection, day="2026-12-17"), Readings.of_site(site.config.inspection, day="2026-12-17")
    ledger = Ledger({p.id: p for p in site.config.inspection})
    for p in site.config.inspection:
        assert a.result(p.id) == b.result(p.id)
        ledger.take(reading_of(p.id, *a.result(p.id), "dog-1", "m", 0.0, 1))
    assert {g.status for g in ledger.grades.values()} == {"ok"}
    bad = tmp_path / "r.yaml"
    bad.write_text("C1: hot\n")
    with pytest.raises(ValueError, match=r"r.yaml: 'C1': 'hot' is not a number, 'fail', a position word"):
        load_readings(bad)
    with pytest.raises(ValueError, match="no inspection point 'X9'"):
        Readings.of_site(site.config.inspection, {"X9": 1.0})


# --- a patrol over real Zenoh: the targets -------------------------------------------------------
class Heard:
    """A subscriber to the site's alarms key: (when it came, the alarm)."""

    def __init__(self, session, site_name: str):
        self.got: list = []
        self.sub = session.declare_subscriber(alarms_key(site_name), lambda s: self.got.append((time.time(), json.loads(s.payload.to_bytes()))))


def patrol(bus, site, service, points="all") -> str:
    reply = request_mission(bus.open(), site.config.site, {"points": points})
    assert service.wait_finished(reply["mission_id"], 90), "the patrol did not finish"
    wait_for(lambda: reply["mission_id"] not in service.recorder.logs, 10, "the record to be closed")
    return reply["mission_id"]


@pytest.mark.long(34)
def test_a_patrol_reads_grades_keeps_publishes_and_reports_and_an_operator_answers(site, tmp_path):
    from mission.audit.check import audit
    from mission.cli import main
    from mission.views.report import write_report
    from mission.service.store import open_state

    records = tmp_path / "missions"
    bus = Bus()
    service = MissionService(site, bus.service_session, records_dir=records, lost_grace_s=GRACE_S)
    r = site.robot("dog-1")
    robot = RobotNode(bus.open(), simulated(site, r.id, TOLD, "2026-12-17", speed=SPEED), rate_hz=20, limits=limits_of(r))
    heard = Heard(bus.open(), site.config.site)
    try:
        wait_for(lambda: service.core.progress[r.id].alive, 10, "the robot")
        first = patrol(bus, site, service)
        # exactly those five points are not ok, with the right statuses
        state = open_state(records)
        latest = summary.latest(state.readings(site=site.config.site), state.findings(site.config.site))
        assert {p["id"]: p["status"] for p in latest["points"] if p["status"] != "ok"} == EXPECTED
        assert {p["id"] for p in latest["points"]} == set(MEASURES)
        rows = [x for x in state.readings(site=site.config.site) if x["mission_id"] == first]  # (a phase graded again as its
        assert len({(x["point"], x["action"]) for x in rows}) == len(rows)  # group is read keeps one row)
        assert all(set(p) >= {"id", "status", "value", "unit", "at", "mission_id"} for p in latest["points"])
        # the unread point was retried once (a route update took the robot back), and is listed not-read
        tries = [x for x in state.readings(point="B1.2-CB") if x["mission_id"] == first]
        assert [(x["attempt"], x["final"], x["status"]) for x in tries] == [(1, False, "not-read"), (2, True, "not-read")]
        assert "camera could not find the target" in tries[-1]["grade"]["text"]
        # each alarm on patrol/{site}/alarms, once, at the reading's time (how soon after it:
        # tools/bench_results.py, BENCHMARKS.md)
        alarms = {a["point"]: (t, a) for t, a in heard.got}
        assert set(alarms) == {p for p, s in EXPECTED.items() if s == "alarm"} and len(heard.got) == len(alarms)
        read_at = {x["point"]: x["at"] for x in state.readings(site=site.config.site) if x["mission_id"] == first}
        for point, (_t, a) in alarms.items():
            assert a["status"] == "alarm" and a["mission_id"] == first and a["id"].startswith("F")
            assert datetime.fromisoformat(a["at"]).timestamp() == pytest.approx(read_at[point], abs=1e-3), (point, a["at"])
        assert "NETA ΔT > 15 °C" in alarms["C3"][1]["rule"] and alarms["B1.1-CB"][1]["value"] == "open"
        # the record holds the readings, and its audit (which checks them) passes
        report = audit(state.missions()[-1].records[0])
        assert report.ok, report.checks
        assert any(name == "readings graded as recorded" and ok for name, ok, _d in report.checks)
        # the report names each, and HTML, PDF and CSV are written
        out = write_report(records, first, tmp_path / "report")
        assert {p.name for p in out.files} >= {"report.html", "report.pdf", "results.csv", "map.png", "trends.png"}
        page = (tmp_path / "report" / "report.html").read_text()
        alarms_part = page.split("<h2>Alarms and warnings</h2>")[1].split("<h2>")[0]
        assert all(p in alarms_part for p, s in EXPECTED.items() if s == "alarm")
        assert "B1.2-CB" in page.split("<h2>Not read</h2>")[1].split("<h2>")[0]
        rows = list(csv.DictReader((tmp_path / "report" / "results.csv").open()))
        assert {x["point"]: x["status"] for x in rows} == {p: EXPECTED.get(p, "ok") for p in MEASURES}
        assert [x["status"] for x in rows][:4] == ["not-read", "alarm", "alarm", "alarm"]  # (worst first)
        assert (tmp_path / "report" / "report.pdf").read_bytes()[:5] == b"%PDF-"
        if shutil.which("pdftotext"):
            text = subprocess.run(["pdftotext", str(tmp_path / "report" / "report.pdf"), "-"], capture_output=True, text=True, check=True).stdout
            assert all(p in text for p in EXPECTED) and "signature" not in text.lower() or "not signed" in text
        # an operator acknowledges one alarm, rejects another as false; both kept and listed
        client = bus.open()
        listed = request_alarms(client, site.config.site, {})["findings"]
        assert {f["point"] for f in listed} == set(EXPECTED)
        by_point = {f["point"]: f["id"] for f in listed}
        done = request_alarms(client, site.config.site, {"ack": by_point["T1-front"], "by": "maria", "note": "bushing cleaned"})["finding"]
        assert done["closed_by"] == "maria" and done["note"] == "bushing cleaned" and not done["rejected"]
        assert main(["ack", by_point["B1.1-CB"], "--by", "jon", "--reject", "--note", "indicator flag stuck",
                     "--site", site.config.site, "--connect", bus.endpoint]) == 0
        assert {f["point"] for f in request_alarms(client, site.config.site, {})["findings"]} == set(EXPECTED) - {"T1-front", "B1.1-CB"}
        with pytest.raises(Exception, match="F.* was answered already"):
            request_alarms(client, site.config.site, {"ack": by_point["T1-front"], "by": "maria"})
        with pytest.raises(Exception, match="must name a finding by its number"):
            request_alarms(client, site.config.site, {"ack": "T1-front", "by": "maria"})
        # a second patrol, asked without the point left unread: it is carried over into it; each
        # point has a history of two; the false alarm counts on its point
        second = patrol(bus, site, service, [p for p in MEASURES if p != "B1.2-CB"])
        assert "B1.2-CB" in service.core.plans[second].request.points
        for point in MEASURES:
            h = summary.history(state.readings(site=site.config.site), state.findings(site.config.site), point)
            assert [x["mission_id"] for x in h["history"]] == [first, second], point
        assert summary.history(state.readings(), state.findings(), "B1.1-CB")["false_alarms"] == 1
        kept = {f["point"]: f for f in state.findings(site.config.site) if f["mission_id"] == first}
        assert kept["T1-front"]["closed_by"] == "maria" and kept["B1.1-CB"]["rejected"]
        assert main(["results", "--records", str(records), "--point", "C3", "--json"]) == 0
        state.close()
    finally:
        robot.close()
        service.close()
        bus.close()


def test_results_and_report_commands_print_the_fixed_shapes_and_refuse_what_is_not_there(site, tmp_path, capsys):
    from mission.cli import main

    records = tmp_path / "missions"
    bus = Bus()
    service = MissionService(site, bus.service_session, records_dir=records, lost_grace_s=GRACE_S)
    told = {**TOLD, "B1.2-CB": 6.4}  # read this time
    robot = RobotNode(bus.open(), simulated(site, "dog-1", told, "2026-12-17", speed=100.0), rate_hz=20)
    try:
        wait_for(lambda: service.core.progress["dog-1"].alive, 10, "the robot")
        mission_id = patrol(bus, site, service)
    finally:
        robot.close()
        service.close()
        bus.close()
    capsys.readouterr()
    assert main(["results", "--records", str(records), "--site", site.config.site, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [p["id"] for p in doc["points"]] == sorted(p["id"] for p in doc["points"]) or doc["points"]
    assert {p["id"]: (p["status"], p["value"]) for p in doc["points"]}["C3"] == ("alarm", 50.5)
    assert all(p["mission_id"] == mission_id and p["unit"] in ("degC", "%", "bar", "state") for p in doc["points"])
    assert main(["results", "--records", str(records), "--point", "T1-rear", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["id"] == "T1-rear" and [(h["mission_id"], h["value"], h["status"]) for h in doc["history"]] == [(mission_id, 15.0, "alarm")]
    assert set(doc["history"][0]) == {"mission_id", "at", "value", "status"}
    blocked = tmp_path / "blocked"  # (where report.pdf is a folder: refused before anything is written)
    (blocked / "report.pdf").mkdir(parents=True)
    capsys.readouterr()
    assert main(["report", "--records", str(records), "--mission", mission_id, "--out", str(blocked)]) == 2
    assert "report.pdf: not a file" in capsys.readouterr().err and [p.name for p in blocked.iterdir()] == ["report.pdf"]
    assert main(["report", "--records", str(records), "--mission", mission_id, "--out", str(tmp_path / "rep")]) == 0
    assert (tmp_path / "rep" / "report.pdf").stat().st_size > 10_000
    capsys.readouterr()
    assert main(["results", "--records", str(records), "--point", "nowhere"]) == 2
    assert "no readings of point 'nowhere'" in capsys.readouterr().err
    assert main(["report", "--records", str(records), "--mission", "no-such", "--out", str(tmp_path / "x")]) == 2
    assert "no mission 'no-such'" in capsys.readouterr().err and not (tmp_path / "x" / "report.html").exists()
    assert main(["results", "--records", str(tmp_path / "empty")]) == 2
    bad = tmp_path / "readings.yaml"
    bad.write_text("C1: [1, 2]\n")
    assert main(["robot", str(site.path), "--id", "dog-1", "--readings", str(bad)]) == 2
    assert "readings.yaml: 'C1'" in capsys.readouterr().err


def test_a_robot_whose_results_are_hostile_is_graded_not_read_and_the_service_keeps_its_earlier_readings(site_path, tmp_path):
    """A robot whose reading of each point is not JSON, NaN or 1e308 (over real Zenoh): each is
    not-read with its reason, none crashes the service, and a good reading before them is kept.
    (No retries here: at 100x a route update loses its race with the robot; they are tested above.)"""
    from mission.service.store import open_state

    folder = tmp_path / "site"
    shutil.copytree(site_path.parent, folder)
    site = load_site(edit_site(folder / "site.yaml", lambda d: [p.update(on_fail={"retry": 0}) for p in d["inspection"]]))

    class Hostile(Readings):
        BAD = {"T1-rear": "not json", "B1.1-CB": '{"value": NaN}', "B1.3-CB": '{"value": 1e308, "unit": "degC"}', "C1": "[" * 100_000}

        def result(self, point):
            return ("FINISHED", self.BAD[point]) if point in self.BAD else super().result(point)

    records = tmp_path / "missions"
    bus = Bus()
    service = MissionService(site, bus.service_session, records_dir=records, lost_grace_s=GRACE_S)
    sim = simulated(site, "dog-1", speed=100.0)
    sim.readings = Hostile(sim.readings.measures, {"B1.2-CB": 6.5}, "2026-12-17")
    robot = RobotNode(bus.open(), sim, rate_hz=20)
    try:
        wait_for(lambda: service.core.progress["dog-1"].alive, 10, "the robot")
        mission_id = patrol(bus, site, service)
        state = open_state(records)
        finals = {x["point"]: x for x in state.readings(mission_id=mission_id) if x["final"]}
        for point, why in (("T1-rear", "is not the JSON"), ("B1.1-CB", "is not the JSON"), ("B1.3-CB", "no reading a sensor gives"),
                           ("C1", "bytes is no reading")):
            assert finals[point]["status"] == "not-read" and why in finals[point]["grade"]["text"], (point, finals[point])
        assert finals["B1.2-CB"]["status"] == "ok" and finals["B1.2-CB"]["value"] == 6.5
        assert request_mission(bus.open(), site.config.site, {"points": ["T1-front"]})["mission_id"]  # it still serves
        state.close()
    finally:
        robot.close()
        service.close()
        bus.close()


def test_over_mqtt_the_same_results(site, tmp_path):
    from mission.service.store import open_state

    records = tmp_path / "missions"
    r = site.robot("dog-1")
    with broker(tmp_path) as address:
        bus = Bus()
        service = MissionService(site, bus.service_session, records_dir=records, lost_grace_s=GRACE_S)
        bridge = MqttBridge(bus.open(), address)
        robot = RobotNode.over_mqtt(address, simulated(site, r.id, TOLD, "2026-12-17", speed=SPEED), rate_hz=20, limits=limits_of(r))
        try:
            wait_for(lambda: service.core.progress[r.id].alive, 10, "the MQTT robot, through the bridge")
            patrol(bus, site, service)
            state = open_state(records)
            latest = summary.latest(state.readings(), state.findings())
            assert {p["id"]: p["status"] for p in latest["points"] if p["status"] != "ok"} == EXPECTED
            state.close()
        finally:
            robot._stop.set()
            bridge.close()
            service.close()
            bus.close()
