"""The three cases issue 33 measured from outside, on loopback, with real Zenoh sessions, real
processes and real MCAP records: the stock demo's record audits; a request repeated right after
its patrol is finished only once the robot drove it again, and both records audit; a robot
process killed mid-patrol leaves every point it was asked for with one outcome of that mission,
and the mission incomplete. (The rules themselves are tested without sockets: tests/service/test_truth.py.)"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from mission.audit.check import audit
from mission.cli import main
from mission.service.client import request_mission
from mission.site.loading import load_site
from mission.site.nodes import order_of
from mission.service import MissionService
from mission.service.store import open_state
from tests.running import GRACE_S, ask_when_up, serving, wait_for
from tests.sites import make_site
from transport.keys import alarms_key
from transport.loopback import Bus
from transport.record import read

ROOT = Path(__file__).resolve().parents[2]


def status_of(records: Path, mission_id: str) -> str:
    state = open_state(records)
    try:
        return next((m.status for m in state.missions() if m.id == mission_id), "")
    finally:
        state.close()


def not_read(records: Path, mission_id: str) -> set:
    """The points the state file holds a not-read outcome of for ``mission_id``."""
    state = open_state(records)
    try:
        return {r["point"] for r in state.readings(mission_id=mission_id) if r["status"] == "not-read"}
    finally:
        state.close()


def outcomes(records: Path, mission_id: str, capsys) -> dict:
    """Point -> the statuses ``patrol results --point ID --json`` lists under ``mission_id``."""
    state = open_state(records)
    try:
        points = sorted({r["point"] for r in state.readings(mission_id=mission_id)})
    finally:
        state.close()
    out = {}
    for p in points:
        capsys.readouterr()
        assert main(["results", "--records", str(records), "--point", p, "--json"]) == 0
        out[p] = [h["status"] for h in json.loads(capsys.readouterr().out)["history"] if h["mission_id"] == mission_id]
    return out


@pytest.mark.long(22)
def test_every_record_the_stock_demo_writes_audits(tmp_path, capsys):
    records = tmp_path / "missions"
    code = main(["demo", "--speed", "300", "--out", str(tmp_path / "out"), "--records", str(records)])
    err = capsys.readouterr().err
    assert code == 0, err[-3000:]
    parts = sorted(records.rglob("*.mcap"))
    assert parts
    for part in parts:
        assert main(["audit", str(part)]) == 0, capsys.readouterr().out[-3000:]
    # (two robots: each its own orderId, so no inspect actionId is reported by both)
    contents = read(parts[0])
    ids = {}
    for topic, _seq, _log, data in contents.messages:
        if topic.endswith("/state"):
            st = json.loads(data)
            for a in st.get("actionStates", ()):
                if a["actionId"].endswith(":inspect"):
                    ids.setdefault(a["actionId"], set()).add(st["serialNumber"])
    assert len(ids) == 30 and all(len(robots) == 1 for robots in ids.values())
    assert all(aid.startswith(order_of(parts[0].stem, next(iter(robots))) + ":") for aid, robots in ids.items())


def test_a_request_repeated_after_its_patrol_is_finished_only_once_the_robot_drove_it(tmp_path, capsys):
    site = load_site(make_site(tmp_path / "site", points=4, robots=1))
    records = tmp_path / "missions"
    speed = 40.0
    ask = {"points": [p.id for p in site.config.inspection], "robots": ["dog-1"]}
    with serving(site, records, speed=speed) as (bus, service, _robots, _):
        client = bus.open()
        first = ask_when_up(client, site.config.site, ask)
        wait_for(lambda: status_of(records, first["mission_id"]) == "finished", 90, "the first patrol to finish")
        again = request_mission(client, site.config.site, ask)  # the same points, the same robot, right after
        assert again["mission_id"] != first["mission_id"]
        # at dispatch nothing of it is reached: the robot's last node belongs to the order before
        assert service.core.progress["dog-1"].order_id == order_of(again["mission_id"], "dog-1")
        wait_for(lambda: status_of(records, again["mission_id"]) in ("finished", "incomplete", "cancelled"), 90, "the second patrol to end")
        wait_for(lambda: again["mission_id"] not in service.recorder.logs, 10, "its record to be closed")
        etas = {st.id: st.eta_s for st in service.core.plans[again["mission_id"]].robots[0].timed.stops}
    state = open_state(records)
    try:
        rows = {m.id: m for m in state.missions()}
        readings = state.readings(mission_id=again["mission_id"])
    finally:
        state.close()
    second = rows[again["mission_id"]]
    assert second.status == "finished", second.reason
    # it was driven: it took the robot at least half the plan's time at its speed, and every point
    # was read once, under the second mission, before it ended
    planned_s = max(r["duration_s"] for r in again["robots"])
    assert second.updated_at - second.started_at >= 0.5 * planned_s / speed
    assert sorted(r["point"] for r in readings) == sorted(ask["points"])
    assert all(second.started_at + 0.5 * etas[r["point"]] / speed <= r["at"] <= second.updated_at for r in readings)
    # and patrol missions counts for each the stops reached under its own orders: all of them, once
    assert main(["missions", "--records", str(records), "--json"]) == 0
    listed = {m["mission_id"]: m for m in json.loads(capsys.readouterr().out)}
    for m in (first["mission_id"], again["mission_id"]):
        (robot,) = listed[m]["robots"]
        assert robot["reached"] == robot["stops"] == len(ask["points"]) + 1 and robot["finished"]  # (+ the way home)
    for m in (first["mission_id"], again["mission_id"]):
        for part in rows[m].records:
            report = audit(Path(part))
            assert report.ok, [c for c in report.checks if not c[1]]


@pytest.mark.long(22)
def test_a_robot_killed_mid_patrol_leaves_each_point_one_outcome_and_the_mission_incomplete(tmp_path, capsys):
    site_path = make_site(tmp_path / "site", points=4, robots=1)
    doc = yaml.safe_load(site_path.read_text())
    for p in doc["inspection"]:  # (every point's policy: an alarm when a patrol ends without it)
        p["on_fail"] = {"retry": 0, "then": "skip", "alarm": True}
    site_path.write_text(yaml.safe_dump(doc, sort_keys=False))
    site = load_site(site_path)
    records = tmp_path / "missions"
    bus = Bus()
    service = MissionService(site, bus.service_session, records_dir=records, lost_grace_s=GRACE_S)
    heard: list = []
    listener = bus.open().declare_subscriber(alarms_key(site.config.site), lambda s: heard.append(json.loads(s.payload.to_bytes())))
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    robot = subprocess.Popen([sys.executable, "-m", "mission.cli", "robot", str(site_path), "--id", "dog-1", "--speed", "3",
                              "--rate", "20", "--connect", bus.endpoint], env=env, cwd=ROOT,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_for(lambda: service.core.progress["dog-1"].alive, 60, "the robot process to be up")
        reply = ask_when_up(bus.open(), site.config.site, {"robots": ["dog-1"]})
        mid = reply["mission_id"]
        asked = [s for s in reply["robots"][0]["stops"] if not s.endswith(":start")]
        wait_for(lambda: service.core.findings.grades(mid), 60, "the robot to read its first point")
        robot.send_signal(signal.SIGKILL)
        robot.wait(10)
        wait_for(lambda: status_of(records, mid) not in ("", "active"), 60, "the mission to end")
        wait_for(lambda: mid not in service.recorder.logs, 10, "its record to be closed")
        wait_for(lambda: (got := {a["point"] for a in heard if a["status"] == "not-read"}) and got == not_read(records, mid), 20,
                 "the alarms of the points not read")
    finally:
        listener.undeclare()
        if robot.poll() is None:
            robot.kill()
            robot.wait(10)
        service.close()
        bus.close()
    state = open_state(records)
    try:
        row = next(m for m in state.missions() if m.id == mid)
    finally:
        state.close()
    found = outcomes(records, mid, capsys)
    assert sorted(found) == sorted(asked)  # every point asked for has an outcome of this mission ...
    assert all(len(s) == 1 for s in found.values()), found  # ... exactly one
    unread = sorted(p for p, (s,) in found.items() if s == "not-read")
    assert unread and len(unread) < len(asked)  # it read the first point, then it was gone
    assert row.status == "incomplete" and all(p in row.reason for p in unread), row.reason
    assert sorted(a["point"] for a in heard if a["mission_id"] == mid and a["status"] == "not-read") == unread  # (their policy: alarm)
    for part in row.records:
        report = audit(Path(part))
        assert report.ok, [c for c in report.checks if not c[1]]
