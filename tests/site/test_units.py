"""Units through pint (mission.site.units) and clean text at site load, on copies of the demo
site: a unit nobody knows, or one that measures something else, is refused naming the file, the
point and the key; readings in another unit are converted before grading (°F against a °C
limit) and one in a unit nobody knows is not read, with the reason; reports, results.csv and
``patrol results`` show units as people write them (°C, MPa, µA); a site file whose text holds
a control or bidi character is refused naming the key and the id."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess

import pytest

from mission.site.loading import load_site
from mission.errors import ConfigError
from mission.results.grading import Reading, grade
from mission.results.ledger import Ledger, reading_of
from mission.site.measure import MeasureConfig
from mission.site.units import convert, shown
from tests.sites import DEMO, demo_copy


def _point(doc: dict, ident: str) -> dict:
    return next(p for p in doc["inspection"] if p["id"] == ident)


# --- units in the site file ------------------------------------------------------------------------
def test_a_unit_nobody_knows_is_refused_naming_the_file_the_point_and_the_key(tmp_path):
    path = demo_copy(tmp_path, lambda d: _point(d, "T3-front")["measure"].update(unit="celcius"))
    with pytest.raises(ConfigError) as err:
        load_site(path)
    assert str(err.value) == f"{path}: inspection[3] (T3-front).measure.unit: unit 'celcius' is not a unit pint knows"


@pytest.mark.parametrize("measure, says", [
    ({"kind": "temperature", "unit": "bar", "alarm": 90}, "unit 'bar' is a pressure (bar), not an absolute temperature"),
    ({"kind": "temperature", "unit": "C", "alarm": 90}, "unit 'C' is a charge (C), not an absolute temperature"),  # (coulomb)
    ({"kind": "temperature", "unit": "delta_degC", "alarm": 90}, "unit 'delta_degC' is a temperature difference"),
    ({"kind": "pressure", "unit": "degC", "warn_below": 5}, "unit 'degC' is a temperature (°C), not a pressure"),
    ({"kind": "current", "unit": "kV", "alarm": 5}, "unit 'kV' is a voltage (kV), not a current"),
    ({"kind": "level", "unit": "ppm", "warn_below": 30}, "unit 'ppm' is no share of full"),
    ({"kind": "level", "unit": "s", "warn_below": 30}, "unit 's' is a time (s), not a length"),
    ({"kind": "count", "unit": "%", "warn": 3}, "unit '%': a count has the unit 'count'"),
    ({"kind": "position", "unit": "count", "expect": "closed"}, "unit 'count': a position has the unit 'state'"),
    ({"kind": "temperature", "unit": "", "alarm": 90}, "an empty unit is no unit"),
])
def test_a_unit_that_does_not_fit_the_kind_is_refused(tmp_path, measure, says):
    path = demo_copy(tmp_path, lambda d: d["inspection"][0].update(measure=measure))
    with pytest.raises(ConfigError, match=r"site\.yaml: inspection\[0\] \(T1-front\)\.measure\.unit: ") as err:
        load_site(path)
    assert says in str(err.value)


def test_units_as_people_write_them_load_and_sisters_in_one_unit_spelled_two_ways_compare(tmp_path):
    def edit(d):
        _point(d, "T1-front")["measure"]["unit"] = "°C"  # (its group's other member, T3-front, says degC)
        _point(d, "C1")["measure"]["unit"] = "℃"  # (its sisters C3 and C4 say degC)
        _point(d, "T3-rear")["measure"] = {"kind": "level", "unit": "mm", "warn_below": 300.0}
        _point(d, "B1.2-CB")["measure"] = {"kind": "pressure", "unit": "MPa", "warn_below": 0.6, "alarm_below": 0.56}
        _point(d, "B1.3-CB")["measure"] = {"kind": "pressure", "unit": "psi", "warn_below": 87.0}
        _point(d, "B1.4-CB")["measure"] = {"kind": "current", "unit": "µA", "warn": 500.0, "alarm": 1000.0}
        _point(d, "B1.6-CB")["measure"] = {"kind": "current", "unit": "uA", "warn": 500.0, "alarm": 1000.0}
        _point(d, "B1.7-CB")["measure"] = {"kind": "temperature", "unit": "K", "alarm": 373.15}
        _point(d, "B1.8-CB")["measure"] = {"kind": "temperature", "unit": "degF", "alarm": 212.0}
        _point(d, "B1.10-CB")["measure"] = {"kind": "count", "warn": 10}  # (no unit: the kind's own, count)
    site = load_site(demo_copy(tmp_path, edit))
    m = {p.id: p.measure for p in site.config.inspection}
    assert (m["T1-front"].unit, m["T3-front"].unit, m["C1"].unit, m["B1.10-CB"].unit) == ("°C", "degC", "℃", "count")  # (as written)
    assert [shown(m[p].unit) for p in ("T1-front", "T3-front", "C1", "T3-rear", "B1.2-CB", "B1.4-CB", "B1.6-CB", "B1.7-CB", "B1.8-CB", "T1-rear")] == [
        "°C", "°C", "°C", "mm", "MPa", "µA", "µA", "K", "°F", "%"]
    assert (shown("kV"), shown("A"), shown("count"), shown("state"), shown(None)) == ("kV", "A", "count", "state", "")


def test_a_site_file_with_a_typo_is_refused_before_pint_and_numpy_load_and_a_measure_alone_checks_its_unit(tmp_path):
    import sys

    from pydantic import ValidationError

    typo = demo_copy(tmp_path, lambda d: d.update(planer=d.pop("planner")))
    probe = ("import sys\nfrom mission.site.loading import load_site\nfrom mission.errors import ConfigError\n"
             f"try:\n    load_site({str(typo)!r})\nexcept ConfigError as exc:\n    print(exc)\n"
             "print('pint' in sys.modules, 'numpy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True, cwd=DEMO.parent.parent.parent).stdout
    assert out.splitlines() == [f"{typo}: planer: unknown key", "False False"]
    with pytest.raises(ValidationError, match="unit 'bar' is a pressure"):
        MeasureConfig(kind="temperature", unit="bar")


def test_every_site_shipped_under_configs_loads():
    sites = sorted((DEMO.parent.parent).rglob("site.yaml"))
    assert sites, "no site under configs/"
    for path in sites:
        assert load_site(path).config.inspection


# --- readings in other units ------------------------------------------------------------------------
def _demo_points(tmp_path):
    return {p.id: p for p in load_site(demo_copy(tmp_path)).config.inspection}


@pytest.mark.parametrize("said, status, value", [
    ('{"value": 230, "unit": "degF"}', "alarm", 110.0),  # (230 read as °C would be an alarm too: see the next two)
    ('{"value": 190, "unit": "degF"}', "warn", 87.7777777778),  # (190 °C would be an alarm)
    ('{"value": 170, "unit": "degF"}', "ok", 76.6666666667),  # (170 °C would be an alarm)
    ('{"value": 32, "unit": "degF"}', "ok", 0.0),  # (an offset scale: 32 °F is 0 °C, not 17.8)
    ('{"value": 353.15, "unit": "K"}', "ok", 80.0),
    ('{"value": 81, "unit": "°C"}', "warn", 81),  # (the site's degC spelled as people write it: the same unit)
    ('{"value": 81}', "warn", 81),  # (no unit: the point's, as the site file says)
])
def test_a_reading_in_another_unit_is_converted_into_the_points_before_grading(tmp_path, said, status, value):
    points = _demo_points(tmp_path)  # T3-front: degC, warn 80, alarm 100
    ledger = Ledger(points)
    ledger.take(reading_of("T3-front", "FINISHED", said, "dog-1", "m", 0.0, 1))
    g = ledger.grades["T3-front"]
    assert (g.status, g.unit) == (status, "degC") and g.value == pytest.approx(value, abs=1e-9)
    if "degF" in said:
        assert g.text.startswith(f"{value:g} °C (read {json.loads(said)['value']} °F): ")
        assert g.checks[0].inputs["read unit"] == "degF"


def test_a_reading_in_a_unit_nobody_knows_or_of_something_else_is_not_read_with_the_reason(tmp_path):
    points = _demo_points(tmp_path)
    ledger = Ledger(points)
    for point, said in (("T3-front", '{"value": 30, "unit": "glorp"}'), ("T1-front", '{"value": 30, "unit": "bar"}'),
                        ("T1-rear", '{"value": 30, "unit": "mm"}'), ("B3.1-CB", '{"value": "closed", "unit": "degC"}'),
                        ("C1", '{"value": 30, "unit": "\\u001b[2J\\u202e"}'), ("C3", '{"value": 1e9, "unit": "MK"}')):
        ledger.take(reading_of(point, "FINISHED", said, "dog-1", "m", 0.0, 1))
    why = {p: g.text for p, g in ledger.grades.items()}
    assert {g.status for g in ledger.grades.values()} == {"not-read"}
    assert why["T3-front"] == "not read: unit 'glorp' is not a unit pint knows"
    assert why["T1-front"] == "not read: unit 'bar' is a pressure (bar), the point measures °C"
    assert why["T1-rear"] == "not read: unit 'mm' is a length (mm), the point measures %"  # (a level in %: no conversion from mm)
    assert why["B3.1-CB"] == "not read: unit 'degC': a position reads a word (state)"
    assert "\x1b" not in why["C1"] and "\u202e" not in why["C1"] and "\\x1b[2J\\u202e" in why["C1"]
    assert why["C3"] == "not read: 1e+09 MK is 1e+15 °C: no reading a sensor gives"  # (a megakelvin: beyond any sensor once converted)


def test_sisters_compare_by_kelvin_on_a_fahrenheit_site_and_an_ambient_in_kelvin_converts():
    f = MeasureConfig(kind="temperature", unit="degF", group="bay")
    # 20 °F over its sisters' median is 11.1 K: NETA's 4-15 °C (warn), not > 15 (alarm)
    g = grade(f, Reading("L2", 120.0), group={"L1": 100.0, "L3": 100.0})
    assert (g.status, g.checks[1].inputs["delta_t"], g.checks[1].inputs["delta_t K"]) == ("warn", 20.0, 11.111)
    assert grade(f, Reading("L2", 128.0), group={"L1": 100.0, "L3": 100.0}).status == "alarm"  # (15.6 K)
    # the trend's rise is in kelvin too: 15 °F over the baseline is 8.3 K, under its 10 K
    assert grade(f, Reading("L2", 115.0), history=[100.0] * 5).checks[-1].rule == "steady against its baseline"
    # an ambient point in K, its sisters in °C: δ from the ambient converted (300 K is 26.85 °C)
    from mission.site.models import PointConfig

    points = {"AMB": PointConfig(id="AMB", pose=(0, 0, 0), measure={"kind": "temperature", "unit": "K"}),
              **{p: PointConfig(id=p, pose=(0, 0, 0), measure={"kind": "temperature", "unit": "degC", "group": "bay", "ambient": "AMB"})
                 for p in ("A", "B", "C")}}
    ledger = Ledger(points)
    for p, v in (("AMB", '{"value": 300.0}'), ("A", '{"value": 50.0}'), ("B", '{"value": 50.0}'), ("C", '{"value": 80.0}')):
        ledger.take(reading_of(p, "FINISHED", v, "dog-1", "m", 0.0, 1))
    hot = ledger.grades["C"].checks[1].inputs
    assert hot["ambient"] == pytest.approx(26.85) and hot["delta"] == pytest.approx(30.0 / (80.0 - 26.85), abs=1e-4)


def test_conversions_are_pints_to_twelve_digits():
    assert [convert(212, "degF", "degC"), convert(-40, "degF", "degC"), convert(0, "degC", "degF"), convert(0, "K", "degC")] == [
        100.0, -40.0, 32.0, -273.15]
    assert [convert(1, "MPa", "bar"), convert(5, "mA", "µA"), convert(1.23456789, "uA", "A"), convert(50, "%", "%")] == [10.0, 5000.0, 1.23456789e-6, 50]
    with pytest.raises(ValueError, match="is a length"):
        convert(1, "mm", "degC")


def test_the_audit_grades_a_converted_reading_again_and_takes_a_rule_as_earlier_records_spelled_it():
    from types import SimpleNamespace

    from mission.results.audit import regraded
    from transport.keys import robot_key

    def record(said: dict, rule: str):
        state = {"actionStates": [{"actionId": "o:2:inspect", "actionType": "inspect", "actionStatus": "FINISHED",
                                   "resultDescription": json.dumps(said)}]}
        doc = {"point": "T3-front", "robot": "dog-1", "attempt": 1, "action": "o:2:inspect", **said,
               "grade": {"status": "alarm", "rule": rule, "checks": [{"inputs": {}}]}}
        return SimpleNamespace(messages=[(robot_key("patrol", "dog-1", "state"), "", 0, json.dumps(state)),
                                         ("patrol/readings", "", 1, json.dumps(doc))])

    measures = {"T3-front": MeasureConfig(kind="temperature", unit="degC", warn=80, alarm=100)}
    assert regraded(record({"value": 230.0, "unit": "degF"}, "over its alarm (100 °C)"), measures) == []  # (110 °C)
    assert regraded(record({"value": 112.0, "unit": "degC"}, "over its alarm (100 degC)"), measures) == []  # (written by 0.2.0)
    assert regraded(record({"value": 112.0, "unit": "degC"}, "over its alarm (90 °C)"), measures) == [
        "T3-front (attempt 1): graded alarm (over its alarm (90 °C)), the rules give alarm (over its alarm (100 °C))"]


# --- a patrol in other units, kept, reported and shown ----------------------------------------------
def test_a_patrol_read_in_fahrenheit_is_kept_audited_reported_and_shown_in_celsius_mpa_and_microamperes(tmp_path, capsys):
    from mission.audit.check import audit
    from mission.cli import main
    from mission.service.client import request_mission
    from mission.views.report import write_report
    from mission.sim.robot import RobotNode, limits_of, simulated
    from mission.service import MissionService
    from mission.service.store import open_state
    from tests.running import GRACE_S, wait_for
    from transport.loopback import Bus

    def edit(d):
        _point(d, "B1.2-CB")["measure"] = {"kind": "pressure", "unit": "MPa", "warn_below": 0.6, "alarm_below": 0.56}
        _point(d, "B2.1-CB")["measure"] = {"kind": "current", "unit": "uA", "warn": 500.0, "alarm": 1000.0}  # (an arrester's leakage)
        _point(d, "T1-rear")["on_fail"] = {"retry": 0}

    site = load_site(demo_copy(tmp_path, edit))
    told = {"T1-front": {"value": 230.0, "unit": "degF"}, "B1.2-CB": 0.55, "T1-rear": {"value": 50.0, "unit": "glorp"}}
    points = ["B1.2-CB", "B2.1-CB", "T1-front", "T1-rear"]
    records = tmp_path / "missions"
    bus = Bus()
    service = MissionService(site, bus.service_session, records_dir=records, lost_grace_s=GRACE_S)
    r = site.robot("dog-1")
    robot = RobotNode(bus.open(), simulated(site, r.id, told, "2026-12-17", speed=100.0), rate_hz=20, limits=limits_of(r))
    try:
        wait_for(lambda: service.core.progress[r.id].alive, 10, "the robot")
        reply = request_mission(bus.open(), site.config.site, {"points": points, "robots": ["dog-1"]})
        assert service.wait_finished(reply["mission_id"], 90), "the patrol did not finish"
        wait_for(lambda: reply["mission_id"] not in service.recorder.logs, 10, "the record to be closed")
    finally:
        robot.close()
        service.close()
        bus.close()
    mission = reply["mission_id"]
    state = open_state(records)
    try:
        kept = {x["point"]: x for x in state.readings(site=site.config.site) if x["mission_id"] == mission}
        record = state.missions()[-1].records[0]
    finally:
        state.close()
    # kept in the point's unit, graded against its limit; the record keeps what the robot said, and audits
    assert (kept["T1-front"]["value"], kept["T1-front"]["unit"], kept["T1-front"]["status"]) == (110.0, "degC", "alarm")
    assert kept["T1-front"]["grade"]["text"] == "110 °C (read 230 °F): over its alarm (100 °C)"
    assert (kept["B1.2-CB"]["value"], kept["B1.2-CB"]["status"]) == (0.55, "alarm")
    assert kept["T1-rear"]["status"] == "not-read" and "unit 'glorp' is not a unit pint knows" in kept["T1-rear"]["grade"]["text"]
    assert audit(record).ok
    # the report: °C, MPa, µA and % as people write them, never degC or uA
    write_report(records, mission, tmp_path / "report")
    page = (tmp_path / "report" / "report.html").read_text(encoding="utf-8")
    assert "110 °C" in page and "(read 230 °F)" in page and "over its alarm (100 °C)" in page and "0.55 MPa" in page
    assert " µA" in page and "alarm &gt; 1000 µA" in page and "warn &lt; 30 %" in page
    assert "degC" not in page and "degF" not in page and "uA" not in page
    rows = {x["point"]: x for x in csv.DictReader((tmp_path / "report" / "results.csv").open(encoding="utf-8"))}
    assert {p: rows[p]["unit"] for p in points} == {"B1.2-CB": "MPa", "B2.1-CB": "µA", "T1-front": "°C", "T1-rear": "%"}
    assert (rows["T1-front"]["value"], rows["T1-front"]["rule"]) == ("110", "over its alarm (100 °C)")
    if shutil.which("pdftotext"):
        text = subprocess.run(["pdftotext", str(tmp_path / "report" / "report.pdf"), "-"], capture_output=True, text=True, check=True).stdout
        assert "110 °C" in text and "µA" in text and "degC" not in text
    # patrol results: shown as people write them on the terminal; the JSON keeps the site's spelling
    capsys.readouterr()
    assert main(["results", "--records", str(records), "--json"]) == 0
    out = capsys.readouterr()
    line = next(x for x in out.err.splitlines() if x.strip().startswith("T1-front"))
    assert " 110 °C " in line and "over its alarm (100 °C)" in line
    assert " µA " in next(x for x in out.err.splitlines() if x.strip().startswith("B2.1-CB"))
    doc = {p["id"]: p for p in json.loads(out.out)["points"]}
    assert (doc["T1-front"]["value"], doc["T1-front"]["unit"], doc["B2.1-CB"]["unit"]) == (110.0, "degC", "uA")
